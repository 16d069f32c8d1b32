"""The models' accuracy on the 1-D system: Figure 2 (paper section 4). Plots the mean RMS of the
predicted next feature vector per model against N_smp1 with 95% bootstrap bands over runs, and
prints a Markdown table of the mean RMS at N_smp1 = 10, 100, 500, 2000 with its interval. A row
and a curve stand for a model with one value of each key the sweep varies (--group-by names the
keys); every job that no row holds is named under the table, with its status and why.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np

from mixfs_torch.analysis import cli, style, summaries, sweeps

DESCRIPTION = " ".join(__doc__.split())  # one paragraph: its first sentence is the help line
TABLE_N = (10, 100, 500, 2000)
log = logging.getLogger(__name__)


def accuracy_curves(settings: list[sweeps.Setting]) -> list[dict]:
    """Per model: its setting (``agent``), ``n [N]``, the RMS of every run ``rms [R, N]`` (a
    row per distinct seed and run index) and the mean over runs with its interval,
    ``mean, lo, hi [N]``."""
    curves = []
    for setting in settings:
        table = setting.table("rms")  # [R, N]
        rms = table.to_numpy(dtype=np.float64)
        if np.isnan(rms).any():
            raise sweeps.SweepError(f"{setting.label}: the jobs were evaluated at different "
                                    "n_samples")
        mean, lo, hi = summaries.mean_ci(rms)
        curves.append({"agent": setting, "label": setting.label, "rms": rms, "mean": mean,
                       "n": table.columns.to_numpy(dtype=np.float64), "lo": lo, "hi": hi})
    return curves


def rms_cells(curve: dict, at: tuple[int, ...], fmt: str) -> list[str]:
    """Mean RMS ``mean [lo, hi]`` at each N of ``at``, or at the nearest N it has, marked."""
    cells = []
    for n in at:
        i = summaries.nearest(curve["n"], n)
        cells.append(summaries.interval(curve["mean"][i], curve["lo"][i], curve["hi"][i], fmt)
                     + ("" if curve["n"][i] == n else f" (N={curve['n'][i]:g})"))
    return cells


def table(curves: list[dict], at: tuple[int, ...] = TABLE_N,
          keys: list[str] | None = None) -> str:
    """The Markdown table of ``accuracy_curves``: per model its runs and ``rms_cells``; with
    ``keys`` (the ``sweep`` verb's table) the keys' values first. Scientific notation where an
    interval reaches below 1e-3 (``summaries.number_format`` of the intervals' low ends)."""
    fmt = summaries.number_format(np.concatenate([c["lo"] for c in curves]))
    rows = [[*(sweeps.format_values(c["agent"].values[k]) for k in keys or ()),
             c["label"] if keys is None else c["agent"].name, str(c["rms"].shape[0]),
             *rms_cells(c, at, fmt)] for c in curves]
    header = [*(keys or ()), "label" if "model" in (keys or ()) else "model", "runs",
              *(f"N_smp1 = {n}" for n in at)]
    return style.markdown_table(header, rows, right={len(keys or ()) + 1})


def draw_accuracy(ax, curves: list[dict], names: list[str] | None = None,
                  log_x: bool = True, log_y: bool = True) -> None:
    """The RMS curves on ``ax``, with their legend entries ``names`` (default: label and runs)."""
    names = names or [f"{c['label']} ({c['rms'].shape[0]} runs)" for c in curves]
    for c, name, look in zip(curves, names, style.looks(curves), strict=True):
        style.band(ax, c["n"], c["rms"], look, name, lw=1.8)
    if log_x:
        ax.set_xscale("log")
        style.plain_log_ticks(ax.xaxis)
    else:
        ax.set_xlim(0, max(c["n"].max() for c in curves))
    if log_y:
        ax.set_yscale("log")
        style.plain_log_ticks(ax.yaxis)
    ax.set_xlabel(r"number of samples $N_{smp1}$")
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.1)


def plot(curves: list[dict], out: Path, title: str, log_x: bool = True,
         log_y: bool = True) -> None:
    style.use_agg()
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
    draw_accuracy(ax, curves, log_x=log_x, log_y=log_y)
    ax.set_ylabel("RMS of predicted next feature vector")
    ax.set_title(title)
    ax.legend(title=style.BAND_TITLE)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def add_arguments(parser) -> None:
    cli.add_dirs(parser, "accuracy jobs")
    cli.add_figure(parser, "fig2.png", title="figure title (default: %(default)s)")
    parser.set_defaults(title="Fig. 2: accuracy of the dynamics models (1-D task)")
    parser.add_argument("--linear-x", action="store_true",
                        help="linear N_smp1 axis instead of the default logarithmic one, which "
                             "gives the few-sample end its share of the width")
    parser.add_argument("--linear-y", action="store_true",
                        help="linear RMS axis instead of the default logarithmic one")
    cli.add_group_by(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figure")


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    sweep = sweeps.load(args.dirs, sweeps.ACCURACY, left_out=left_out)
    settings = sweeps.settings(sweep, args.group_by)[1]
    curves = accuracy_curves(settings)
    print(table(curves))
    sweeps.print_notes(settings, sweep, left_out)
    if not args.table_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        plot(curves, args.out, args.title, log_x=not args.linear_x, log_y=not args.linear_y)
        log.info("wrote %s", args.out)


main = cli.alias("fig2")

if __name__ == "__main__":
    sys.exit(main())
