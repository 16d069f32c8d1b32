"""Fig. 2: RMS of the predicted next feature vector against N_smp1 (1-D task, paper section 4).

    python -m mixfs_torch.analysis.fig2 outputs/multirun/fig2 --out outputs/fig2.png

Plots the mean RMS over runs per model with its 95% percentile-bootstrap band, and prints a
Markdown table of the mean RMS at N_smp1 = 10, 100, 500, 2000 with its interval. A curve and a
row stand for a setting: a model with one value of each key the sweep varies (``--group-by``
names the keys; ``sweeps.settings``), its runs the distinct seeds and run indices of its jobs.
Every job that no row holds (stopped, failed, unreadable, ...) is named under the table.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from mixfs_torch.analysis import style, sweeps

log = logging.getLogger(__name__)

TABLE_N = (10, 100, 500, 2000)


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
        mean, lo, hi = style.mean_ci(rms)
        curves.append({"agent": setting, "label": setting.label,
                       "n": table.columns.to_numpy(dtype=np.float64), "rms": rms,
                       "mean": mean, "lo": lo, "hi": hi})
    return curves


def number_format(curves: list[dict]) -> str:
    """Four decimals, or scientific notation where an interval reaches below 1e-3."""
    smallest = min(float(np.abs(c["lo"]).min()) for c in curves)
    return "{:.4f}" if smallest >= 1e-3 else "{:.3e}"


def nearest(curve: dict, n: int) -> int:
    """The index of the N closest to ``n`` at which ``curve`` was evaluated."""
    return int(np.argmin(np.abs(curve["n"] - n)))


def rms_cells(curve: dict, at: tuple[int, ...], fmt: str) -> list[str]:
    """Mean RMS ``mean [lo, hi]`` at each N of ``at``, or at the nearest N it has."""
    cells = []
    for n in at:
        i = nearest(curve, n)
        cell = style.mean_interval(curve["mean"][i], curve["lo"][i], curve["hi"][i], fmt)
        if curve["n"][i] != n:  # not evaluated there: say which N the cell is from
            cell += f" (N={curve['n'][i]:g})"
        cells.append(cell)
    return cells


def table(curves: list[dict], at: tuple[int, ...] = TABLE_N) -> str:
    """Mean RMS ``mean [lo, hi]`` per model at each N of ``at``, or at the nearest N it has."""
    header = ["model", "runs", *(f"N_smp1 = {n}" for n in at)]
    fmt = number_format(curves)
    rows = [[c["label"], str(c["rms"].shape[0]), *rms_cells(c, at, fmt)] for c in curves]
    return style.markdown_table(header, rows, right={1})


def draw_accuracy(ax, curves: list[dict], names: list[str] | None = None,
                  log_x: bool = True, log_y: bool = True) -> None:
    """The RMS curves on ``ax``, with their legend entries ``names`` (default: label and runs)."""
    names = names or [f"{c['label']} ({c['rms'].shape[0]} runs)" for c in curves]
    for c, name in zip(curves, names, strict=True):
        style.band(ax, c["n"], c["rms"], c["agent"].look, name, lw=1.8)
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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.fig2",
        description="Fig. 2 (paper section 4): mean RMS of the predicted next feature vector "
                    "per model against N_smp1, with 95% bootstrap bands over runs; prints a "
                    "Markdown table of the mean RMS at N_smp1 = "
                    + ", ".join(map(str, TABLE_N)) + ".")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories of accuracy jobs (or job directories)")
    parser.add_argument("--out", type=Path, default=Path("fig2.png"),
                        help="PNG to write (default: %(default)s)")
    parser.add_argument("--title", default="Fig. 2: accuracy of the dynamics models (1-D task)",
                        help="figure title (default: %(default)s)")
    parser.add_argument("--linear-x", action="store_true",
                        help="linear N_smp1 axis instead of the default logarithmic one, which "
                             "gives the few-sample end its share of the width")
    parser.add_argument("--linear-y", action="store_true",
                        help="linear RMS axis instead of the default logarithmic one")
    sweeps.add_group_by_option(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figure")
    args = parser.parse_args(argv)
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        sweep = sweeps.load(args.dirs, sweeps.ACCURACY, left_out=left_out)
        settings = sweeps.settings(sweep, args.group_by)[1]
        curves = accuracy_curves(settings)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    print(table(curves))
    averaged = sweeps.averaged_lines(settings, sweep)
    if averaged:
        print()
        print(sweeps.averaged_text(averaged))
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if not args.table_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        plot(curves, args.out, args.title, log_x=not args.linear_x, log_y=not args.linear_y)
        log.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
