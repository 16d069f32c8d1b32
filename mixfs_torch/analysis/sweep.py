"""Any sweep as a table: one row per setting, best first.

    python -m mixfs_torch.navigate -m alpha=0.05,0.1 seed=0,1 hydra.sweep.dir=outputs/multirun/alpha
    python -m mixfs_torch.analysis.sweep outputs/multirun/alpha --plot alpha.png

A setting is an agent with one value of each key the sweep varies (``sweeps.settings``): by
default the keys of the jobs' overrides whose value is not the same in every job, seed
excepted, since a setting pools its seeds' runs; ``--group-by`` names the keys instead. Each row
gives those keys' values, the agent's label and the runs pooled, then, for navigation jobs, the
area under the curve (a run's mean return over all episodes) and the mean return over the last
episodes (the jobs' ``config.last_episodes``, or ``--last``), sorted by the AUC (best first);
for accuracy jobs, the mean RMS at N_smp1 = ``--at``, sorted by the RMS at the last of them
(lowest first). Every number is a mean over runs with its 95% percentile-bootstrap interval.
Every job is in a row or in a line after the table that says why not (stopped, failed or
unfinished, or holding runs that another job of its setting holds), and so are the runs a job
dropped itself. ``--plot`` draws one curve per setting with its band.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from mixfs_torch.analysis import fig2, navigation, style, sweeps

log = logging.getLogger(__name__)


def _label_header(name: str, keys: list[str]) -> str:
    """``agent`` (or ``model``) over the labels, ``label`` where a key has that name."""
    return "label" if name in keys else name


def navigation_table(curves: list[dict], keys: list[str], last: int) -> str:
    """A row per setting of ``navigation.learning_curves``: its keys' values, its agent, its
    runs, its AUC and its mean return over the last ``last`` episodes; best AUC first."""
    header = [*keys, _label_header("agent", keys), "runs", "AUC [95% CI]",
              f"last {last} episodes [95% CI]"]
    fmt = navigation.return_format(curves)
    rows = []
    for c in sorted(curves, key=lambda c: -c["auc"][0]):
        last_cell = style.mean_interval(*c["last"], fmt=fmt)
        if c["last_n"] != last:  # fewer episodes than the window: all of them
            last_cell += f" (last {c['last_n']})"
        rows.append([*(sweeps.format_values(c["agent"].values[k]) for k in keys),
                     style.label(c["agent"].identity), str(len(c["returns"])),
                     style.mean_interval(*c["auc"], fmt=fmt), last_cell])
    return style.markdown_table(header, rows, right={len(keys) + 1})


def accuracy_table(curves: list[dict], keys: list[str], at: tuple[int, ...]) -> str:
    """A row per setting of ``fig2.accuracy_curves``: its keys' values, its model, its runs and
    the mean RMS at each N of ``at``; lowest RMS at the last of them first."""
    header = [*keys, _label_header("model", keys), "runs", *(f"N_smp1 = {n}" for n in at)]
    fmt = fig2.number_format(curves)
    rows = []
    for c in sorted(curves, key=lambda c: c["mean"][fig2.nearest(c, at[-1])]):
        rows.append([*(sweeps.format_values(c["agent"].values[k]) for k in keys),
                     style.label(c["agent"].identity), str(len(c["rms"])),
                     *fig2.rms_cells(c, at, fmt)])
    return style.markdown_table(header, rows, right={len(keys) + 1})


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
                    "that vary across its jobs, seed excepted, or of --group-by), with the "
                    "runs pooled over seeds and jobs; navigation jobs: the AUC and the mean "
                    "return over the last episodes (the jobs' config.last_episodes, or --last), "
                    "best AUC first; accuracy jobs: the mean RMS at the N_smp1 of --at, lowest "
                    "RMS at the last of them first. Each a mean over runs with its 95% "
                    "bootstrap interval. Jobs that no row holds are listed after the table, "
                    "with the reason.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories (or job directories), all of "
                             "navigation jobs or all of accuracy jobs")
    sweeps.add_group_by_option(parser)
    navigation.add_episode_options(parser)
    parser.add_argument("--at", metavar="N[,N...]",
                        help="accuracy sweeps: the N_smp1 of the table's columns (default: "
                             + ",".join(map(str, fig2.TABLE_N)) + ")")
    parser.add_argument("--plot", type=Path, metavar="OUT.png",
                        help="also draw one curve per setting with its 95%% bootstrap band: "
                             "the return per episode, or the RMS against N_smp1")
    parser.add_argument("--title", help="the figure's title (default: the keys of the sweep)")
    args = navigation.check_episode_options(parser, parser.parse_args(argv))
    at = parse_at(parser, args.at)
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        jobs = sweeps.load_jobs(args.dirs, left_out=left_out)
        kind = jobs[0].kind
        if kind == sweeps.NAVIGATION and args.at is not None:
            parser.error("--at is for accuracy sweeps; these are navigation jobs")
        if kind == sweeps.ACCURACY:
            for given, option in ((args.last is not None, "--last"), (args.smooth, "--smooth")):
                if given:
                    parser.error(f"{option} is for navigation sweeps; these are accuracy jobs")
        keys, settings = sweeps.settings(jobs, args.group_by, left_out)
        if kind == sweeps.NAVIGATION:
            last = sweeps.last_episodes([j for s in settings for j in s.jobs], args.last)
            curves = navigation.learning_curves(settings, last)
            text = navigation_table(curves, keys, last)
        else:
            curves = fig2.accuracy_curves(settings)
            text = accuracy_table(curves, keys, at)
    except sweeps.SweepError as e:
        parser.error(str(e))
    print(text)
    if left_out:
        print()
        print(sweeps.left_out_lines(left_out))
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
