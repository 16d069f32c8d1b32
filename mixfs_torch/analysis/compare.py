"""``compare``: two navigation sweeps, agent by agent and run by run."""

from __future__ import annotations

import sys

import numpy as np

from mixfs_torch.analysis import cli, data, style, summaries, sweeps

DESCRIPTION = (
    "Two navigation sweeps compared agent by agent, run by run: the paired AUC difference, the "
    "first goal and when the mean return passes a level. An agent of one (Fig. 4, say) pairs "
    "with the agent of the other (Fig. 5) of the same planner, model and update rule "
    "(classes and sources included), with or without reward sources, and its runs by seed and "
    "run index. Per agent, over the paired runs: the AUC difference second - first with its 95% "
    "bootstrap interval over the pairs, the runs improved, the median episode of the first "
    "goal, and the first episode where the 10-episode moving average of the mean return "
    "passes --level. The jobs no row holds, and the agents one sweep lacks, are named under "
    "the table.")


def first_goal(returns: np.ndarray) -> np.ndarray:
    """Per run, the first episode (from 1) with a positive return; one past the last if none."""
    reached = returns > 0
    return np.where(reached.any(axis=1), reached.argmax(axis=1) + 1, returns.shape[1] + 1)


def passes(returns: np.ndarray, level: float, window: int = 10) -> int | None:
    """The episode (from 1) that ends the first ``window`` episodes over which the mean return
    averages above ``level``; None where none does."""
    above = np.flatnonzero(
        summaries.moving_average(returns.mean(axis=0), window)[window - 1:] > level)
    return int(above[0]) + window if above.size else None


def plain(agent: sweeps.Setting) -> dict:
    """The agent without its reward sources: what the two sweeps' agents pair by."""
    return {**agent.identity, "reward_sources": False}


def by_agent(root: str, left_out: list[sweeps.LeftOut]) -> dict[str, sweeps.Setting]:
    """A sweep's agents by ``plain`` identity (two classes are two agents)."""
    found: dict[str, sweeps.Setting] = {}
    for agent in sweeps.group_agents(sweeps.load([root], data.NAVIGATION, left_out)):
        key = sweeps.freeze(plain(agent))
        if key in found:
            raise data.SweepError(f"{root}: {found[key].label} and {agent.label} are both in "
                                  "it; compare a sweep without reward sources with one with them")
        found[key] = agent
    return found


def add_arguments(parser) -> None:
    parser.add_argument("first", help="the sweep compared against (e.g. Fig. 4)")
    parser.add_argument("second", help="the other sweep (e.g. Fig. 5)")
    parser.add_argument("--level", type=float, default=0.8,
                        help="return level for the 'passes' column (default 0.8)")


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    first, second = by_agent(args.first, left_out), by_agent(args.second, left_out)
    # each agent by its label among the agents of both, in the tables' order
    names = data.labels(map(plain, {**first, **second}.values()))
    body = []
    for key in sorted(first.keys() & second.keys(), key=lambda k: style.order(plain(first[k]))):
        a, b = first[key].stack("returns"), second[key].stack("returns")
        if a.shape[1] != b.shape[1]:
            raise data.SweepError(f"{names[key]}: {a.shape[1]} episodes in one sweep, "
                                  f"{b.shape[1]} in the other; the AUC difference needs the "
                                  "same episodes")
        pairs = sweeps.pair_runs(first[key], second[key], "returns", names[key])
        if pairs is None:
            raise data.SweepError(f"{names[key]}: no run of one sweep pairs with a run of the "
                                  "other (same seed and run index)")
        runs = str(len(pairs[0])) + (f" (of {len(a)} / {len(b)})"  # a run dropped in one
                                     if len(pairs[0]) < max(len(a), len(b)) else "")
        a, b = a[pairs[0]], b[pairs[1]]  # [P, E] each: row p of one is row p of the other
        d = summaries.paired_difference(summaries.auc(a), summaries.auc(b))
        body.append([names[key], runs, summaries.interval(d["mean"], d["lo"], d["hi"]),
                     f"{d['better']}/{d['pairs']}",
                     f"{np.median(first_goal(a)):g} / {np.median(first_goal(b)):g}",
                     f"{passes(a, args.level)} / {passes(b, args.level)}"])
    if not body:
        raise data.SweepError("no agent is in both sweeps")
    for root, agents, other in ((args.first, first, second), (args.second, second, first)):
        left_out += [sweeps.LeftOut(root, f"{a.label}: in this sweep only, nothing to pair it "
                                          "with") for key, a in agents.items() if key not in other]
    print(style.markdown_table(
        ["agent", "runs", "AUC difference (second - first), 95% CI", "runs improved",
         "median first goal (first / second)", f"MA10 passes {args.level:g} (first / second)"],
        body, right={1}))
    sweeps.print_left_out(left_out)


main = cli.alias("compare")

if __name__ == "__main__":
    sys.exit(main())
