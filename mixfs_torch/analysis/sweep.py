"""Any sweep as a table: one row per setting, best first. A setting is an agent with one value
of each key the sweep varies (seed excepted), or of --group-by; its runs are pooled over seeds
and jobs, a run that several of its jobs hold counted once, as their mean. Control jobs: the AUC
and the mean return over the last episodes (the jobs' config.last_episodes, or --last), best
AUC first; accuracy jobs: the mean RMS at the N_smp1 of --at, lowest RMS at the last of them
first. Each a mean over runs with its 95% bootstrap interval. Every job of the sweep that no row
holds is listed after the table, with its status (stopped, failed, unreadable, unfinished, not
started) and why; two agents whose labels would agree are two rows, labelled with their
classes' import paths.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

from mixfs_torch.analysis import cli, data, fig2, navigation, summaries, sweeps

DESCRIPTION = " ".join(__doc__.split())  # one paragraph: its first sentence is the help line
log = logging.getLogger(__name__)


def _number(value: Any) -> float | None:
    value = float(value)
    return None if math.isnan(value) else value


def _value(values: tuple) -> Any:
    """A row's value of a key as data: the value, or the text of several (``fig4 / fig5``)."""
    if len(values) == 1 and not isinstance(values[0], sweeps._Marker):
        return json.dumps(values[0]) if isinstance(values[0], list | dict) else values[0]
    return sweeps.format_values(values)


def records(curves: list[dict], keys: list[str], last: int, at: tuple[int, ...],
            sweep: sweeps.Sweep) -> list[dict[str, Any]]:
    """The table's rows (``curves``, ranked) as records at full precision, each interval's ends
    beside its mean (``_lo``, ``_hi``), ``status`` ``complete`` and the jobs' ids; then one for
    every job of the sweep that no row holds, with its status, its keys' values and why."""
    control = sweep.kind == sweeps.NAVIGATION
    name = "agent" if control else "model"
    name = "label" if name in keys else name
    rows = []
    for c in curves:
        row: dict[str, Any] = {k: _value(c["agent"].values[k]) for k in keys}
        row.update({name: c["agent"].name, "runs": len(c["returns" if control else "rms"])})
        columns = [("AUC", c["auc"], {}), (f"last{last}_return", c["last"], {})] if control else []
        for n in () if control else at:
            i = summaries.nearest(c["n"], n)
            columns.append((f"RMS_{n}", (c["mean"][i], c["lo"][i], c["hi"][i]),
                            {f"RMS_{n}_N_smp1": int(c["n"][i])}))
        for column, triple, more in columns:
            ends = (column, f"{column}_lo", f"{column}_hi")
            row.update({**dict(zip(ends, map(_number, triple), strict=True)), **more})
        if control:
            row["last_episodes"] = c["last_n"]
        row.update(status=data.COMPLETE, job=";".join(j.id for j in c["agent"].jobs))
        rows.append(row)
    used = {j.id for c in curves for j in c["agent"].jobs}
    for job in (j for j in sweep.jobs if j.id not in used):
        row = {k: _value((job.value(k),)) for k in keys}
        row.update({name: sweep.label(job.identity) if job.metrics is not None else None,
                    "runs": None, "status": job.status, "job": job.id,
                    "reason": job.reason or None})
        rows.append(row)
    columns = list(dict.fromkeys(k for row in rows for k in row))
    return [{c: row.get(c) for c in columns} for row in rows]


def print_records(rows: list[dict[str, Any]], as_json: bool) -> None:
    if as_json:
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return
    writer = csv.DictWriter(sys.stdout, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in r.items()} for r in rows)


def parse_at(parser, text: str | None) -> tuple[int, ...]:
    """The N_smp1 of ``--at TEXT`` (``10,100``), ``fig2.TABLE_N`` where it is not given."""
    if text is None:
        return fig2.TABLE_N
    try:
        at = tuple(int(n) for n in text.split(","))
    except ValueError:
        parser.error(f"--at {text!r}: give numbers of samples separated by commas (10,100)")
    if min(at) < 1:
        parser.error(f"--at {text!r}: every N_smp1 must be >= 1")
    return at


def add_arguments(parser) -> None:
    cli.add_dirs(parser, "control jobs, or all of accuracy jobs")
    cli.add_group_by(parser)
    cli.add_episodes(parser)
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


def run(args) -> None:
    at = parse_at(args.parser, args.at)
    left_out: list[sweeps.LeftOut] = []
    sweep = sweeps.load(args.dirs, left_out=left_out)
    control = sweep.kind == sweeps.NAVIGATION
    if control and args.at is not None:
        args.parser.error("--at is for accuracy sweeps; these are navigation jobs")
    for given, option in ((args.last is not None, "--last"), (args.smooth, "--smooth")):
        if given and not control:
            args.parser.error(f"{option} is for navigation sweeps; these are accuracy jobs")
    keys, settings = sweeps.settings(sweep, args.group_by)
    last = 0
    if control:
        last = sweeps.last_episodes([j for s in settings for j in s.jobs], args.last)
        curves = navigation.learning_curves(settings, last)
        ranked = sorted(curves, key=lambda c: -c["auc"][0])
        text = navigation.table(ranked, last, keys)
    else:
        curves = fig2.accuracy_curves(settings)
        ranked = sorted(curves, key=lambda c: c["mean"][summaries.nearest(c["n"], at[-1])])
        text = fig2.table(ranked, at, keys)
    if args.csv or args.json:
        print_records(records(ranked, keys, last, at, sweep), args.json)
    else:
        print(text)
        sweeps.print_notes(settings, sweep, left_out)
    if args.plot is None:
        return
    title = args.title or ("sweep over " + ", ".join(keys) if keys else "sweep")
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    if control:
        navigation.plot_curves(curves, args.plot, title, args.smooth)
    else:
        fig2.plot(curves, args.plot, title)
    log.info("wrote %s", args.plot)


main = cli.alias("sweep")

if __name__ == "__main__":
    sys.exit(main())
