"""Time ``BatchedMaze2D.step`` on map ``wall`` with random actions, finished runs reset.

    python tools/bench_maze2d.py [--steps 2000] [--repeats 7] [--threads 1] [--device cpu]

Prints, per number of runs, the median over repeats of: the median and the mean microseconds per
step (the step alone: drawing actions and resetting are not timed); the median over the steps in
which no robot's move touched a wall, and over those in which some did (those robots are redone
sub-step by sub-step); and the share of steps of the second kind.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

from mixfs_torch.envs import BatchedMaze2D


def bench(runs: int, steps: int, repeats: int, device: str) -> dict[str, float]:
    """Medians over ``repeats`` of the step statistics printed by ``main``."""
    generator = torch.Generator().manual_seed(runs)
    rows = []
    for _ in range(repeats):
        env = BatchedMaze2D(runs, map="wall", device=device)
        actions = torch.randint(0, 4, (steps, runs), generator=generator).to(device)
        free, redone = [], []
        for action in actions:
            before = env.sequential_steps
            t0 = time.perf_counter()
            _, _, terminated, truncated = env.step(action)
            if device != "cpu":
                torch.cuda.synchronize()
            (redone if env.sequential_steps > before else free).append(time.perf_counter() - t0)
            env.reset(terminated | truncated)
        times = free + redone
        rows.append({
            "median": statistics.median(times) * 1e6,
            "mean": statistics.fmean(times) * 1e6,
            "free": statistics.median(free) * 1e6 if free else math.nan,
            "redone": statistics.median(redone) * 1e6 if redone else math.nan,
            "share": len(redone) / steps,
        })
    return {key: statistics.median(row[key] for row in rows) for key in rows[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"BatchedMaze2D.step, map 'wall', {args.device}, {args.threads} thread(s), "
          f"{args.steps} steps x {args.repeats} repeats")
    print(f"{'runs':>5} {'median us':>10} {'mean us':>8} {'no wall us':>11} {'wall us':>8} "
          f"{'wall steps':>10}")
    for runs in (1, 25):
        r = bench(runs, args.steps, args.repeats, args.device)
        print(f"{runs:>5} {r['median']:>10.1f} {r['mean']:>8.1f} {r['free']:>11.1f} "
              f"{r['redone']:>8.1f} {r['share']:>10.1%}")


if __name__ == "__main__":
    main()
