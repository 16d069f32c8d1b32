"""Compare two navigation sweeps agent by agent, run by run (e.g. Fig. 4 against Fig. 5).

    python tools/compare_navigation.py outputs/multirun/fig4 outputs/multirun/fig5

For every agent label found in both sweeps it prints a Markdown table of: the paired AUC
difference (second minus first), where run r of one sweep is paired with run r of the other.
Both share the basis and the random streams of (seed, run). It also prints the bootstrap
interval of that difference, the runs that improved, the median episode of the first goal, and
the first episode where the 10-episode moving average of the mean return passes ``--level``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]

import runs  # noqa: E402

from mixfs_torch.stats import bootstrap_ci  # noqa: E402


def first_goal(returns: np.ndarray) -> np.ndarray:
    """Per run, the first episode (1-based) with a positive return, i.e. the goal reached."""
    reached = returns > 0
    return np.where(reached.any(axis=1), reached.argmax(axis=1) + 1, returns.shape[1] + 1)


def passes(returns: np.ndarray, level: float, window: int = 10) -> int | None:
    """The episode (1-based) where the moving average of the mean return first exceeds level."""
    smooth = np.convolve(returns.mean(axis=0), np.ones(window) / window, mode="valid")
    above = np.nonzero(smooth > level)[0]
    return int(above[0]) + window if above.size else None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", help="the sweep compared against (e.g. Fig. 4)")
    parser.add_argument("second", help="the other sweep (e.g. Fig. 5)")
    parser.add_argument("--level", type=float, default=0.8,
                        help="return level for the 'passes' column (default 0.8)")
    args = parser.parse_args(argv)
    runs.setup_logging()
    def agents(root: str) -> dict[str, np.ndarray]:
        # the agent, whether or not it starts from reward sources: pairs are the same agent
        return {a.label.replace(" + reward sources", ""): a.stack("returns")
                for a in runs.group_agents(runs.load_jobs([root], runs.NAVIGATION))}

    try:
        first, second = agents(args.first), agents(args.second)
    except runs.RunsError as err:
        parser.error(str(err))
    rows = []
    for label in sorted(set(first) & set(second), key=runs.label_order):
        a, b = first[label], second[label]
        if a.shape != b.shape:
            parser.error(f"{label}: {a.shape} runs x episodes in one sweep, {b.shape} in the "
                         "other; pairing needs the same runs")
        diff = b.mean(axis=1) - a.mean(axis=1)
        lo, hi = bootstrap_ci(diff)
        rows.append([label, str(a.shape[0]), runs.mean_interval(diff.mean(), lo, hi),
                     f"{int((diff > 0).sum())}/{diff.size}",
                     f"{np.median(first_goal(a)):g} / {np.median(first_goal(b)):g}",
                     f"{passes(a, args.level)} / {passes(b, args.level)}"])
    if not rows:
        parser.error("no agent label is in both sweeps")
    print(runs.markdown_table(
        ["agent", "runs", "AUC difference (second - first), 95% CI", "runs improved",
         "median first goal (first / second)", f"MA10 passes {args.level:g} (first / second)"],
        rows, right={1}))


if __name__ == "__main__":
    main()
