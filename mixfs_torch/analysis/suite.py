"""The classic-control suite: does the paper's ordering, MixFS over Simple over Q(0), hold on
tasks of more than two dimensions?

    python -m mixfs_torch.control -m experiment=classic_control \\
        hydra.sweep.dir=outputs/multirun/classic_control
    python -m mixfs_torch.analysis.suite outputs/multirun/classic_control \\
        --out outputs/classic_control.png

Per task (the jobs' ``task`` record: CartPole-v1, Acrobot-v1, Mountain Car), the agents' table
(the AUC, a run's mean score over all its episodes, and the mean over its last episodes, each
with its 95% percentile-bootstrap interval over runs), then the paired differences along the
ordering (``LINKS``: Simple - Q(0), MixFS - Simple, MixFS - Q(0), and MixFS3 - MixFS), runs
paired by seed and run index (``paired.compare``), and a verdict for each link: ``holds``
where the paired AUC difference's interval lies above 0, ``reversed`` where it lies below,
``not shown`` where it holds 0. A score is the task's own return (CartPole's: its length, also
where the learner had the failure signal; Acrobot's and Mountain Car's: minus their steps), so
higher is better on every task. The figure has a panel of learning curves per task. The
links compare the package's own agents: an agent of one's own class (a subclass of MixFS, which
says ``model: mixfs``) is a row of its task's table, labelled by its class, that no link
compares. Every job that is not complete is named under the report.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

from mixfs_torch.analysis import navigation, paired, style, sweeps
from mixfs_torch.identity import PARTS, of_package

#: the agents, by their identity fields (``metrics.json``'s ``agent``), in the suite's words
AGENTS = {"Q(0)": ("none", None), "Simple": ("dyna_mg", "simple"),
          "MixFS": ("dyna_mg", "mixfs"), "MixFS3": ("dyna_mg", "mixfs3")}
#: the comparisons, ``(first, second)``: each row is second - first; the first three are the
#: paper's ordering, the last the authors' later variant against MixFS
LINKS = (("Q(0)", "Simple"), ("Simple", "MixFS"), ("Q(0)", "MixFS"), ("MixFS", "MixFS3"))
ORDERING = LINKS[:2]  # MixFS > Simple > Q(0)


@dataclass
class Task:
    """One task of the suite: its name, its jobs' agents (``{name: setting}``), their curves
    (``navigation.learning_curves``), and the paired comparisons that both of whose agents ran
    (``{link: paired.Pair}``)."""

    name: str
    settings: dict[str, sweeps.Setting]
    curves: list[dict]
    pairs: dict[tuple[str, str], paired.Pair]


def task_name(task: dict, config: dict) -> str:
    """``CartPole-v1 (failure signal), 5^4 = 625 units``: the task, the learner's signal where it
    is not the env's own, and the NGnet grid."""
    name = navigation.task_name(task)
    if task.get("reward") == "failure":
        name += " (failure signal)"
    grid = (config.get("env") or {}).get("features", {}).get("n_per_axis")
    dim = len(task["low"]) if isinstance(task.get("low"), list) else None
    if isinstance(grid, int) and dim:
        name += f", {grid}^{dim} = {grid**dim} units"
    elif isinstance(grid, list):
        name += f", {' x '.join(map(str, grid))} = {math.prod(grid)} units"
    return name


def agent_name(identity: dict) -> str | None:
    """The suite's name of an agent (``AGENTS``), None for any other (which the tables show by
    its label but no link compares); reward sources, the autograd rule and a class from
    outside the package (a subclass of MixFS of one's own, whatever ``model`` it says) are
    other agents."""
    if identity.get("reward_sources") or identity.get("update_rule") == "autograd":
        return None
    if not all(of_package(identity.get(f"{part}_class")) for part in PARTS):
        return None
    key = (identity.get("planner"), identity.get("model"))
    return next((name for name, fields in AGENTS.items() if fields == key), None)


def tasks(sweep: sweeps.Sweep, last: int | None) -> list[Task]:
    """The sweep's finished jobs by task, each with its agents, curves and paired comparisons."""
    by_task: dict[str, list] = {}
    for job in sweep.complete():
        by_task.setdefault(sweeps.freeze(job.metrics["task"]), []).append(job)
    found = []
    for jobs in by_task.values():
        settings = sweeps.group_agents(sweep, jobs)
        window = sweeps.last_episodes(jobs, last)
        curves = navigation.learning_curves(settings, window)
        named = {agent_name(s.identity): s for s in settings}
        named.pop(None, None)
        pairs = {}
        for first, second in LINKS:
            if first in named and second in named:
                selectors = (paired.Selector.parse(f"agent={first}"),
                             paired.Selector.parse(f"agent={second}"))
                pairs[first, second] = paired.compare(named[first], named[second], selectors,
                                                      "", window, ())
        found.append(Task(task_name(jobs[0].metrics["task"], jobs[0].config), named, curves,
                          pairs))
    found.sort(key=lambda t: t.name)
    return found


def verdict(pair: paired.Pair) -> str:
    """``holds``, ``reversed`` or ``not shown``: where the paired AUC difference's 95% interval
    lies, above 0, below it, or around it."""
    _, lo, hi = pair.rows[0]["diff"]
    return "holds" if lo > 0 else "reversed" if hi < 0 else "not shown"


def report(task: Task, last: int | None) -> str:
    """A task's heading, its agents' table, its paired differences and its verdicts."""
    window = task.curves[0]["last_n"] if task.curves else last
    lines = [f"## {task.name}", "", navigation.table(task.curves, window), ""]
    if task.pairs:
        body = []
        for (first, second), pair in task.pairs.items():
            for r in pair.rows:
                body.append([f"{second} - {first}", r["quantity"],
                             style.mean_interval(*r["diff"], r["diff_fmt"]),
                             f"{r['better']}/{r['pairs']}", verdict(pair)
                             if r is pair.rows[0] else ""])
        lines.append(style.markdown_table(
            ["difference (paired)", "quantity", "mean [95% CI]", "second better in",
             "verdict (AUC)"], body, right={3}))
        lines.append("")
    held = [verdict(task.pairs[link]) for link in ORDERING if link in task.pairs]
    if len(held) == len(ORDERING):
        ordering = ("holds" if held == ["holds", "holds"] else
                    "does not hold" if "reversed" in held else "is not shown")
        lines.append(f"The paper's ordering, MixFS > Simple > Q(0) by AUC, {ordering} here "
                     f"(Simple - Q(0): {held[0]}; MixFS - Simple: {held[1]}).")
    else:
        lines.append("The paper's ordering cannot be read here: the sweep lacks "
                     + ", ".join(sorted({a for link in ORDERING for a in link} -
                                        set(task.settings))) + ".")
    return "\n".join(lines)


def summary(found: list[Task]) -> str:
    """One row per task: the verdict of every link."""
    header = ["task", *(f"{b} > {a}" for a, b in LINKS)]
    rows = [[t.name, *(verdict(t.pairs[link]) if link in t.pairs else "(not run)"
                       for link in LINKS)] for t in found]
    return style.markdown_table(header, rows)


NOTE = """\
Scores are the tasks' own returns (CartPole-v1: the episode's length, at most 500, whatever
signal the learner had; Acrobot-v1 and Mountain Car: minus their steps), higher is better.
Means over runs [95% percentile-bootstrap interval]; a paired difference is between runs with
the same seed and run index, its interval over the pairs. A verdict reads the AUC's paired
interval: holds (above 0), reversed (below 0), not shown (it holds 0)."""


def plot(found: list[Task], out: Path, smooth: int) -> None:
    """A panel of learning curves per task, side by side."""
    style.use_agg()
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(found), figsize=(4.6 * len(found), 4.4),
                             layout="constrained", squeeze=False)
    for ax, task in zip(axes[0], found, strict=True):
        navigation.draw_returns(ax, task.curves, smooth,
                                names=[f"{c['label']} ({len(c['returns'])} runs)"
                                       for c in task.curves])
        ax.set_title(task.name, fontsize=9)
        ax.set_ylabel("score per episode (the task's own return)")
        ax.legend(fontsize=7, loc="best")
    title = "The classic-control suite: " + style.BAND_TITLE
    if smooth > 1:
        title += f", each run a moving average over {smooth} episodes"
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.suite",
        description="The classic-control suite's results: per task, the agents' AUC and last "
                    "episodes with 95%% intervals, the paired differences along MixFS > Simple "
                    "> Q(0) (and MixFS3 - MixFS) with their verdicts, and a figure.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="the suite's multirun directory (or several, or job directories)")
    parser.add_argument("--out", type=Path, help="the figure (PNG): a panel per task")
    parser.add_argument("--smooth", type=int, default=1, metavar="N",
                        help="the figure's moving average over N episodes (default 1: none)")
    parser.add_argument("--last", type=int, metavar="N",
                        help="the episodes at the end that the 'last' numbers average "
                             "(default: the jobs' config.last_episodes)")
    args = parser.parse_args(argv)
    if args.last is not None and args.last < 1:
        parser.error(f"--last must be >= 1, got {args.last}")
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        sweep = sweeps.load(args.dirs, kind=sweeps.NAVIGATION, left_out=left_out)
        found = tasks(sweep, args.last)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    print("\n\n".join(report(t, args.last) for t in found))
    print()
    print("## Summary")
    print()
    print(summary(found))
    print()
    print(NOTE)
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if args.out is not None:
        plot(found, args.out, max(args.smooth, 1))
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
