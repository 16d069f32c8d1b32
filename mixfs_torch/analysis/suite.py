"""``suite``: does the paper's ordering, MixFS over Simple over Q(0), hold on the classic-control
tasks, of more than two dimensions?"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

from mixfs_torch.analysis import cli, data, navigation, paired, style, sweeps

DESCRIPTION = (
    "The classic-control suite's report: per task, the agents' table, the paired differences "
    "along MixFS > Simple > Q(0) (and MixFS3 - MixFS) with their verdicts, and a figure. The "
    "tasks are the jobs' task records; a table gives the AUC and the last episodes' mean with "
    "95% bootstrap intervals over runs. A link holds where the paired AUC difference's interval "
    "lies above 0, is reversed below, not shown around 0. Scores are the tasks' own returns, "
    "higher is better. Only the package's agents are linked: one of one's own class (a subclass "
    "of MixFS) is a row of its task's table that no link compares. Every job that is not "
    "complete is named under the report.")
#: the agents, by their identity fields ``(planner, model)``, in the suite's words
AGENTS = {"Q(0)": ("none", None), "Simple": ("dyna_mg", "simple"),
          "MixFS": ("dyna_mg", "mixfs"), "MixFS3": ("dyna_mg", "mixfs3")}
#: the comparisons ``(first, second)``, each second - first: the paper's ordering, then the
#: authors' later variant against MixFS
LINKS = (("Q(0)", "Simple"), ("Simple", "MixFS"), ("Q(0)", "MixFS"), ("MixFS", "MixFS3"))
ORDERING = LINKS[:2]  # MixFS > Simple > Q(0)


@dataclass
class Task:
    """One task: its agents by suite name, all agents' curves, the links both of whose ran."""

    name: str
    settings: dict[str, sweeps.Setting]
    curves: list[dict]
    pairs: dict[tuple[str, str], list[dict]]  # per link, paired.differences' rows


def task_name(task: dict, config: dict) -> str:
    """``CartPole-v1 (failure signal), 5^4 = 625 units``: the task, the learner's signal where it
    is not the env's own, and the NGnet grid."""
    name = navigation.task_name(task) + (" (failure signal)" if task.get("reward") == "failure"
                                         else "")
    grid = (config.get("env") or {}).get("features", {}).get("n_per_axis")
    dim = len(task["low"]) if isinstance(task.get("low"), list) else None
    if isinstance(grid, int) and dim:
        return f"{name}, {grid}^{dim} = {grid**dim} units"
    if isinstance(grid, list):
        return f"{name}, {' x '.join(map(str, grid))} = {math.prod(grid)} units"
    return name


def agent_name(identity: dict) -> str | None:
    """The suite's name of an agent, None for any other: reward sources, the autograd rule and
    a class from outside the package make other agents."""
    if (identity.get("reward_sources") or identity.get("update_rule") == "autograd"
            or not paired.package_agent(identity)):
        return None
    key = (identity.get("planner"), identity.get("model"))
    return next((name for name, fields in AGENTS.items() if fields == key), None)


def tasks(sweep: data.Sweep, last: int | None) -> list[Task]:
    """The complete jobs by task, each task with its agents, curves and links."""
    by_task: dict[str, list] = {}
    for job in sweep.complete():
        by_task.setdefault(sweeps.freeze(job.metrics["task"]), []).append(job)
    found = []
    for jobs in by_task.values():
        settings = sweeps.group_agents(sweep, jobs)
        window = sweeps.last_episodes(jobs, last)
        named = {agent_name(s.identity): s for s in settings}
        named.pop(None, None)
        found.append(Task(task_name(jobs[0].metrics["task"], jobs[0].config), named,
                          navigation.learning_curves(settings, window),
                          {(a, b): paired.differences(named[a], named[b], window, ())[0]
                           for a, b in LINKS if a in named and b in named}))
    return sorted(found, key=lambda t: t.name)


def verdict(rows: list[dict]) -> str:
    """Where the paired AUC difference's 95% interval lies: above 0, below it, or around it."""
    auc = rows[0]["diff"]
    return "holds" if auc["lo"] > 0 else "reversed" if auc["hi"] < 0 else "not shown"


def report(task: Task) -> str:
    """A task's heading, its agents' table, its paired differences and its verdicts."""
    lines = [f"## {task.name}", "", navigation.table(task.curves, task.curves[0]["last_n"]), ""]
    if task.pairs:
        body = [[f"{b} - {a}", r["quantity"], paired.interval(r["diff"], r["fmt"]),
                 f"{r['diff']['better']}/{r['diff']['pairs']}", verdict(rows) if i == 0 else ""]
                for (a, b), rows in task.pairs.items() for i, r in enumerate(rows)]
        lines += [style.markdown_table(["difference (paired)", "quantity", "mean [95% CI]",
                                        "second better in", "verdict (AUC)"], body, right={3}),
                  ""]
    held = [verdict(task.pairs[link]) for link in ORDERING if link in task.pairs]
    if len(held) == len(ORDERING):
        ordering = ("holds" if held == ["holds", "holds"] else
                    "does not hold" if "reversed" in held else "is not shown")
        lines.append(f"The paper's ordering, MixFS > Simple > Q(0) by AUC, {ordering} here "
                     f"(Simple - Q(0): {held[0]}; MixFS - Simple: {held[1]}).")
    else:
        missing = sorted({a for link in ORDERING for a in link} - set(task.settings))
        lines.append("The paper's ordering cannot be read here: the sweep lacks "
                     + ", ".join(missing) + ".")
    return "\n".join(lines)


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
        navigation.draw_returns(ax, task.curves, smooth)
        ax.set_title(task.name, fontsize=9)
        ax.set_ylabel("score per episode (the task's own return)")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle("The classic-control suite: " + style.BAND_TITLE + (
        f", each run a moving average over {smooth} episodes" if smooth > 1 else ""),
        fontsize=10)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def add_arguments(parser) -> None:
    cli.add_dirs(parser, "the suite (its multirun directory, or several)")
    parser.add_argument("--out", type=Path, metavar="OUT.png",
                        help="the figure (PNG): a panel per task")
    cli.add_episodes(parser)


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    sweep = sweeps.load(args.dirs, data.NAVIGATION, left_out)
    found = tasks(sweep, args.last)
    print("\n\n".join(map(report, found)))
    print("\n## Summary\n")
    print(style.markdown_table(["task", *(f"{b} > {a}" for a, b in LINKS)], [
        [t.name, *(verdict(t.pairs[link]) if link in t.pairs else "(not run)" for link in LINKS)]
        for t in found]))
    print()
    print(NOTE)
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if args.out is not None:
        plot(found, args.out, args.smooth)
        print(f"\nwrote {args.out}")


main = cli.alias("suite")

if __name__ == "__main__":
    sys.exit(main())
