"""Where a navigation step's time goes: wall time per batched step of each part, for one agent.

    python tools/profile_step.py                          # Dyna-MG(Simple), 25 runs x 300 episodes
    python tools/profile_step.py --agent dyna_mixfs --episodes 100
    python tools/profile_step.py --exp                    # also: exp of near and of far arguments

Each part is timed where it is called (a part called inside another, like the transition
matrix inside the planner, counts in both). The numerical guard runs every ``GUARD_EVERY``
steps (``guard_every``), as in a job. Timings on a shared machine vary by 10 to 20%; compare parts
of one run.
"""

from __future__ import annotations

import argparse
import collections
import functools
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def profile(agent: str, episodes: int, runs: int, kernels: str = "compiled") -> None:
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.agent import DynaMG, LinearQ
    from mixfs_torch.envs.maze2d import BatchedMaze2D
    from mixfs_torch.experiments.control import Rollout, rollout_from_config
    from mixfs_torch.features import NGnet
    from mixfs_torch.models import DynamicsModel, MixFS, RewardModel, SimpleDynamics

    torch.set_num_threads(1)
    spent: dict[str, float] = collections.defaultdict(float)
    parts = [(DynaMG, "plan"), (DynaMG, "_sweep_sequential"), (DynaMG, "put_features"),
             (DynamicsModel, "transition_matrix"), (SimpleDynamics, "update"), (MixFS, "update"),
             (RewardModel, "update"), (LinearQ, "update"), (LinearQ, "act"), (NGnet, "forward"),
             (BatchedMaze2D, "step"), (Rollout, "nonfinite")]
    originals = []
    for cls, name in parts:
        original = getattr(cls, name)
        originals.append((cls, name, original))

        @functools.wraps(original)
        def timed(*args, _f=original, _key=f"{cls.__name__}.{name}", **kwargs):
            t0 = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_key] += time.perf_counter() - t0

        setattr(cls, name, timed)
    try:
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("navigate", overrides=[f"agent={agent}", f"episodes={episodes}",
                                                 f"runs={runs}", f"kernels={kernels}"])
        nav = rollout_from_config(cfg, torch.device("cpu"), torch.float64)
        t0 = time.perf_counter()
        while not nav.finished:
            nav.step()
            if nav.steps % cfg.guard_every == 0:
                nav.nonfinite()
        total = time.perf_counter() - t0
    finally:
        for cls, name, original in originals:
            setattr(cls, name, original)
    print(f"{agent}, {runs} runs x {episodes} episodes: {total:.2f} s, {nav.steps} batched "
          f"steps, {total / nav.steps * 1e3:.3f} ms per step")
    print("| part | s | us per step |")
    print("| --- | ---: | ---: |")
    for key, seconds in sorted(spent.items(), key=lambda kv: -kv[1]):
        if seconds:
            print(f"| {key} | {seconds:.2f} | {seconds / nav.steps * 1e6:.0f} |")


def exp_paths() -> None:
    """``exp`` of 102,400 float64 numbers (one run-batch of a transition matrix) by range."""
    import torch

    torch.set_num_threads(1)
    print("| exp argument range | us per [25, 64, 64] |")
    print("| --- | ---: |")
    for lo, hi in ((-1.0, 0.0), (-700.0, -690.0), (-708.0, -707.0), (-745.0, -709.0),
                   (-1000.0, -800.0)):
        x = torch.empty(25, 64, 64, dtype=torch.float64).uniform_(lo, hi)
        seconds = min(timeit.repeat(x.exp, number=20, repeat=3)) / 20
        print(f"| U({lo:g}, {hi:g}) | {seconds * 1e6:,.0f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="dyna_simple",
                        help="q0 | dyna_simple | dyna_mixfs | dyna_mixfs_autograd")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--runs", type=int, default=25)
    parser.add_argument("--kernels", default="compiled", help="compiled | torch")
    parser.add_argument("--exp", action="store_true", help="also time exp by argument range")
    args = parser.parse_args(argv)
    profile(args.agent, args.episodes, args.runs, args.kernels)
    if args.exp:
        exp_paths()


if __name__ == "__main__":
    main()
