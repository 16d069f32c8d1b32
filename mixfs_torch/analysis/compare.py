"""Compare two navigation sweeps agent by agent, run by run (e.g. Fig. 4 against Fig. 5).

    python -m mixfs_torch.analysis.compare outputs/multirun/fig4 outputs/multirun/fig5

An agent of one sweep is compared with the agent of the other that has the same planner, model
and update rule (their classes and sources too), whether or not either starts from reward
sources. Runs are paired by seed and
run index (``sweeps.pair_runs``): both share the basis and the random streams of (seed, run); a
run that several jobs of one agent hold is their mean, counted once.
For every such agent it prints a Markdown table of the paired AUC difference (second minus
first) with its bootstrap interval over pairs, the runs that improved, the median episode of the
first goal, and the first episode where the 10-episode moving average of the mean return passes
``--level``; all over the paired runs only. The jobs of either sweep that no row holds, and
the agents of one sweep that the other lacks, are named under the table.
"""

from __future__ import annotations

import argparse

import numpy as np

from mixfs_torch.analysis import data, style, sweeps
from mixfs_torch.stats import bootstrap_ci


def first_goal(returns: np.ndarray) -> np.ndarray:
    """Per run, the first episode (1-based) with a positive return, i.e. the goal reached."""
    reached = returns > 0
    return np.where(reached.any(axis=1), reached.argmax(axis=1) + 1, returns.shape[1] + 1)


def passes(returns: np.ndarray, level: float, window: int = 10) -> int | None:
    """The episode (1-based) where the moving average of the mean return first exceeds level;
    None if it never does (or the runs are shorter than one window)."""
    if returns.shape[1] < window:  # np.convolve would swap its arguments
        return None
    smooth = np.convolve(returns.mean(axis=0), np.ones(window) / window, mode="valid")
    above = np.nonzero(smooth > level)[0]
    return int(above[0]) + window if above.size else None


def plain(identity: dict) -> dict:
    """The agent without its reward sources: what the two sweeps' agents are paired by."""
    return {**identity, "reward_sources": False}


def by_agent(root: str, left_out: list[sweeps.LeftOut] | None = None
             ) -> dict[tuple, sweeps.Setting]:
    """The agents of one sweep by ``plain`` identity (their classes and sources included: two
    classes are two agents); the jobs that no row holds go into ``left_out``."""
    found: dict[tuple, sweeps.Setting] = {}
    for agent in sweeps.group_agents(sweeps.load([root], sweeps.NAVIGATION, left_out)):
        key = tuple(sorted(plain(agent.identity).items()))
        if key in found:
            raise sweeps.SweepError(f"{root}: {found[key].label} and {agent.label} are both in "
                                    "it; compare a sweep without reward sources with one with them")
        found[key] = agent
    return found


def rows(first: dict[tuple, sweeps.Setting], second: dict[tuple, sweeps.Setting],
         level: float) -> list[list[str]]:
    """One table row per agent in both sweeps, in the tables' order, each named by its label
    among the agents of both (``data.labels``)."""
    names = data.labels(dict(k) for k in {*first, *second})
    body = []
    for key in sorted(set(first) & set(second), key=lambda k: style.order(dict(k))):
        a_agent, b_agent = first[key], second[key]
        name = names[sweeps.freeze(dict(key))]
        a, b = a_agent.stack("returns"), b_agent.stack("returns")
        if a.shape[1] != b.shape[1]:
            raise sweeps.SweepError(f"{name}: {a.shape[1]} episodes in one sweep, {b.shape[1]} in "
                                    "the other; the AUC difference needs the same episodes")
        pairs = sweeps.pair_runs(a_agent, b_agent, "returns", name)
        if pairs is None:
            raise sweeps.SweepError(f"{name}: no run of one sweep pairs with a run of the other "
                                    "(same seed and run index)")
        n_a, n_b = len(a), len(b)
        a, b = a[pairs[0]], b[pairs[1]]  # [P, E] each: row p of one is row p of the other
        diff = b.mean(axis=1) - a.mean(axis=1)  # [P]
        lo, hi = bootstrap_ci(diff)
        runs = str(diff.size)
        if diff.size < max(n_a, n_b):  # a run dropped in one sweep: say how many each has
            runs += f" (of {n_a} / {n_b})"
        body.append([name, runs, style.mean_interval(diff.mean(), lo, hi),
                     f"{int((diff > 0).sum())}/{diff.size}",
                     f"{np.median(first_goal(a)):g} / {np.median(first_goal(b)):g}",
                     f"{passes(a, level)} / {passes(b, level)}"])
    return body


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m mixfs_torch.analysis.compare",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("first", help="the sweep compared against (e.g. Fig. 4)")
    parser.add_argument("second", help="the other sweep (e.g. Fig. 5)")
    parser.add_argument("--level", type=float, default=0.8,
                        help="return level for the 'passes' column (default 0.8)")
    args = parser.parse_args(argv)
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        first, second = by_agent(args.first, left_out), by_agent(args.second, left_out)
        body = rows(first, second, args.level)
    except sweeps.SweepError as err:
        sweeps.refuse(parser, err)
    if not body:
        sweeps.refuse(parser, "no agent is in both sweeps")
    for root, agents, other in ((args.first, first, second), (args.second, second, first)):
        left_out += [sweeps.LeftOut(root, f"{agent.label}: in this sweep only, nothing to pair "
                                          "it with")
                     for key, agent in agents.items() if key not in other]
    print(style.markdown_table(
        ["agent", "runs", "AUC difference (second - first), 95% CI", "runs improved",
         "median first goal (first / second)", f"MA10 passes {args.level:g} (first / second)"],
        body, right={1}))
    sweeps.print_left_out(left_out)


if __name__ == "__main__":
    main()
