"""Any sweep as a table: one row per setting, best first.

    python -m mixfs_torch.navigate -m alpha=0.05,0.1 seed=0,1 hydra.sweep.dir=outputs/multirun/alpha
    python -m mixfs_torch.analysis.sweep outputs/multirun/alpha --plot alpha.png
    python -m mixfs_torch.analysis.sweep outputs/multirun/alpha --csv > alpha.csv

A setting is an agent with one value of each key the sweep varies (``sweeps.settings``): by
default the keys of the sweep's overrides (its record's, ``multirun.yaml``, and its jobs') whose
value is not the same in every job, seed excepted, since a setting pools its seeds' runs;
``--group-by`` names the keys instead. Each row gives those keys' values, the agent's label and
its runs (the distinct seeds and run indices of its complete jobs: a run that several of its
jobs hold is their mean, counted once), then, for control jobs, the area under the curve (a
run's mean return over all episodes) and the mean return over the last episodes (the jobs'
``config.last_episodes``, or ``--last``), sorted by the AUC (best first); for accuracy jobs,
the mean RMS at N_smp1 = ``--at``, sorted by the RMS at the last of them (lowest first). Every
number is a mean over runs with its 95% percentile-bootstrap interval.

Every job of the sweep is in a row or in a line after the table that gives its status
(stopped, failed, unreadable, unfinished, not started) and why, and so are the runs a job
dropped itself; a key the sweep varies stays a column even where one value alone is complete.
Two agents whose labels would agree (two classes named ``ClipMixFS``) are two rows, labelled
with their classes' import paths. ``--csv`` and ``--json`` print the same rows as data, with
full precision, a ``status`` column (``complete`` for a row; a job that is in none has a row of
its own with its status and ``reason``) and the ``job`` ids, and no other text. ``--plot``
draws one curve per setting with its band.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

from mixfs_torch.analysis import data, fig2, navigation, style, sweeps

log = logging.getLogger(__name__)


def _label_header(name: str, keys: list[str]) -> str:
    """``agent`` (or ``model``) over the labels, ``label`` where a key has that name."""
    return "label" if name in keys else name


def navigation_rows(curves: list[dict], keys: list[str], last: int) -> list[dict[str, Any]]:
    """A row per setting of ``navigation.learning_curves``, best AUC first: its keys' values,
    its agent, its runs, its AUC and its mean return over the last ``last`` episodes (each
    ``(mean, lo, hi)``), the episodes that window holds, its jobs."""
    rows = []
    for c in sorted(curves, key=lambda c: -c["auc"][0]):
        setting = c["agent"]
        rows.append({"values": setting.values, "agent": setting.name,
                     "runs": len(c["returns"]), "AUC": c["auc"], "last": c["last"],
                     "last_episodes": c["last_n"], "jobs": [j.id for j in setting.jobs]})
    return rows


def navigation_table(curves: list[dict], keys: list[str], last: int) -> str:
    """The Markdown table of ``navigation_rows``."""
    header = [*keys, _label_header("agent", keys), "runs", "AUC [95% CI]",
              f"last {last} episodes [95% CI]"]
    fmt = navigation.return_format(curves)
    body = []
    for r in navigation_rows(curves, keys, last):
        last_cell = style.mean_interval(*r["last"], fmt=fmt)
        if r["last_episodes"] != last:  # fewer episodes than the window: all of them
            last_cell += f" (last {r['last_episodes']})"
        body.append([*(sweeps.format_values(r["values"][k]) for k in keys), r["agent"],
                     str(r["runs"]), style.mean_interval(*r["AUC"], fmt=fmt), last_cell])
    return style.markdown_table(header, body, right={len(keys) + 1})


def accuracy_rows(curves: list[dict], keys: list[str], at: tuple[int, ...]) -> list[dict]:
    """A row per setting of ``fig2.accuracy_curves``, lowest RMS at the last N of ``at`` first:
    its keys' values, its model, its runs, the mean RMS ``(mean, lo, hi)`` at each N of ``at``
    (the nearest N evaluated), its jobs."""
    rows = []
    for c in sorted(curves, key=lambda c: c["mean"][fig2.nearest(c, at[-1])]):
        setting = c["agent"]
        at_n = {}
        for n in at:
            i = fig2.nearest(c, n)
            at_n[n] = (int(c["n"][i]), (c["mean"][i], c["lo"][i], c["hi"][i]))
        rows.append({"values": setting.values, "agent": setting.name,
                     "runs": len(c["rms"]), "rms": at_n, "jobs": [j.id for j in setting.jobs]})
    return rows


def accuracy_table(curves: list[dict], keys: list[str], at: tuple[int, ...]) -> str:
    """The Markdown table of ``accuracy_rows``."""
    header = [*keys, _label_header("model", keys), "runs", *(f"N_smp1 = {n}" for n in at)]
    fmt = fig2.number_format(curves)
    rows = []
    for c in sorted(curves, key=lambda c: c["mean"][fig2.nearest(c, at[-1])]):
        rows.append([*(sweeps.format_values(c["agent"].values[k]) for k in keys),
                     c["agent"].name, str(len(c["rms"])),
                     *fig2.rms_cells(c, at, fmt)])
    return style.markdown_table(header, rows, right={len(keys) + 1})


# --- --csv and --json ----------------------------------------------------------------------------

def _number(value: Any) -> float | None:
    value = float(value)
    return None if math.isnan(value) else value


def _value(values: tuple) -> Any:
    """A row's value of a key as data: the value, or the text of several (``fig4 / fig5``)."""
    if len(values) == 1 and not isinstance(values[0], sweeps._Marker):
        value = values[0]
        return json.dumps(value) if isinstance(value, list | dict) else value
    return sweeps.format_values(values)


def data_rows(kind: str, rows: list[dict], keys: list[str], last: int, at: tuple[int, ...],
              sweep, used: set[str]) -> list[dict[str, Any]]:
    """The table's rows as records (``status`` ``complete``), then a record for every job of
    the sweep that no row holds, with its status, its keys' values and its ``reason``."""
    name = _label_header("agent" if kind == sweeps.NAVIGATION else "model", keys)
    records = []
    for r in rows:
        record: dict[str, Any] = {k: _value(r["values"][k]) for k in keys}
        record.update({name: r["agent"], "runs": r["runs"]})
        if kind == sweeps.NAVIGATION:
            for column, triple in (("AUC", r["AUC"]), (f"last{last}_return", r["last"])):
                record.update({column: _number(triple[0]), f"{column}_lo": _number(triple[1]),
                               f"{column}_hi": _number(triple[2])})
            record["last_episodes"] = r["last_episodes"]
        else:
            for n in at:
                _, triple = r["rms"][n]
                record.update({f"RMS_{n}": _number(triple[0]), f"RMS_{n}_lo": _number(triple[1]),
                               f"RMS_{n}_hi": _number(triple[2])})
                record[f"RMS_{n}_N_smp1"] = r["rms"][n][0]
        record.update(status=data.COMPLETE, job=";".join(r["jobs"]))
        records.append(record)
    for job in sweep.jobs:
        if job.id in used:
            continue
        record = {k: _value((job.value(k),)) for k in keys}
        record.update({name: sweep.label(job.identity) if job.metrics is not None else None,
                       "runs": None, "status": job.status, "job": job.id,
                       "reason": job.reason or None})
        records.append(record)
    columns = list(dict.fromkeys(k for record in records for k in record))
    return [{c: record.get(c) for c in columns} for record in records]


def print_data(records: list[dict[str, Any]], as_json: bool) -> None:
    if as_json:
        json.dump(records, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return
    writer = csv.DictWriter(sys.stdout, fieldnames=list(records[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in r.items()} for r in records)


def parse_at(parser: argparse.ArgumentParser, text: str | None) -> tuple[int, ...]:
    if text is None:
        return fig2.TABLE_N
    try:
        at = tuple(int(n) for n in text.split(","))
    except ValueError:
        parser.error(f"--at {text!r}: give numbers of samples separated by commas (10,100)")
    if not at or min(at) < 1:
        parser.error(f"--at {text!r}: every N_smp1 must be >= 1")
    return at


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.sweep",
        description="A Markdown table of a sweep: one row per setting (the values of the keys "
                    "the sweep varies, seed excepted, or of --group-by), with the runs pooled "
                    "over seeds and jobs (a run that several jobs of a row hold counted once, "
                    "as their mean); control jobs: the AUC and the mean return over the last "
                    "episodes (the jobs' config.last_episodes, or --last), best AUC first; "
                    "accuracy jobs: the mean RMS at the N_smp1 of --at, lowest RMS at the last "
                    "of them first. Each a mean over runs with its 95% bootstrap interval. "
                    "Every job of the sweep that no row holds is listed after the table, with "
                    "its status (stopped, failed, unreadable, unfinished, not started) and "
                    "why.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories (or job directories), all of "
                             "control jobs or all of accuracy jobs")
    sweeps.add_group_by_option(parser)
    navigation.add_episode_options(parser)
    parser.add_argument("--at", metavar="N[,N...]",
                        help="accuracy sweeps: the N_smp1 of the table's columns (default: "
                             + ",".join(map(str, fig2.TABLE_N)) + ")")
    output = parser.add_mutually_exclusive_group()
    output.add_argument("--csv", action="store_true",
                        help="print the rows as CSV instead, with a header, full precision, "
                             "each interval's ends (_lo, _hi), a status column (a job that no "
                             "row holds has a row of its own) and the jobs' ids; no other text")
    output.add_argument("--json", action="store_true",
                        help="the same rows as --csv, as a JSON list of objects")
    parser.add_argument("--plot", type=Path, metavar="OUT.png",
                        help="also draw one curve per setting with its 95%% bootstrap band: "
                             "the return per episode, or the RMS against N_smp1")
    parser.add_argument("--title", help="the figure's title (default: the keys of the sweep)")
    args = navigation.check_episode_options(parser, parser.parse_args(argv))
    at = parse_at(parser, args.at)
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        sweep = sweeps.load(args.dirs, left_out=left_out)
        kind = sweep.kind
        if kind == sweeps.NAVIGATION and args.at is not None:
            parser.error("--at is for accuracy sweeps; these are navigation jobs")
        if kind == sweeps.ACCURACY:
            for given, option in ((args.last is not None, "--last"), (args.smooth, "--smooth")):
                if given:
                    parser.error(f"{option} is for navigation sweeps; these are accuracy jobs")
        keys, settings = sweeps.settings(sweep, args.group_by)
        last = 0
        if kind == sweeps.NAVIGATION:
            last = sweeps.last_episodes([j for s in settings for j in s.jobs], args.last)
            curves = navigation.learning_curves(settings, last)
            rows = navigation_rows(curves, keys, last)
            text = navigation_table(curves, keys, last)
        else:
            curves = fig2.accuracy_curves(settings)
            rows = accuracy_rows(curves, keys, at)
            text = accuracy_table(curves, keys, at)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    if args.csv or args.json:
        used = {j.id for s in settings for j in s.jobs}
        print_data(data_rows(kind, rows, keys, last, at, sweep, used), args.json)
    else:
        print(text)
        averaged = sweeps.averaged_lines(settings, sweep)
        if averaged:
            print()
            print(sweeps.averaged_text(averaged))
        sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if args.plot is None:
        return
    title = args.title or ("sweep over " + ", ".join(keys) if keys else "sweep")
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    if kind == sweeps.NAVIGATION:
        navigation.plot_curves(curves, args.plot, title, args.smooth)
    else:
        fig2.plot(curves, args.plot, title)
    log.info("wrote %s", args.plot)


if __name__ == "__main__":
    main()
