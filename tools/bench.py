"""Benchmarks: wall time of the paper's multiruns and per-agent step rates.

    python tools/bench.py                 # everything below
    python tools/bench.py fig2            # the Fig. 2 multirun, process start-up included
    python tools/bench.py fig4            # the Fig. 4 multirun, its jobs in parallel and in turn
    python tools/bench.py agents          # real steps per second per agent, R = 1 and R = 25
    python tools/bench.py agents --agents dyna_simple dyna_mixfs --set planner.order=parallel
    python tools/bench.py tasks           # Mountain Car: the torch twin against the bridge

Each figure is the median over ``--repeats`` runs; ratios are taken within one invocation, since
the machines this runs on are shared and noisy.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def time_command(args: list[str], repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, *args, f"hydra.sweep.dir={tmp}/sweep",
                            f"hydra.run.dir={tmp}/run"], cwd=ROOT, check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times.append(time.perf_counter() - t0)
    return times


def bench_multirun(name: str, app: str, repeats: int, extra: tuple[str, ...] = (),
                   what: str = "") -> None:
    times = time_command(["-m", app, "-m", f"experiment={name}", *extra], repeats)
    print(f"{name}{what}: multirun wall time median {statistics.median(times):.2f} s "
          f"(min {min(times):.2f}, max {max(times):.2f}, {repeats} repeats, start-up included)")


def bench_agents(repeats: int, episodes: int, overrides: list[str],
                 agents: list[str]) -> None:
    """Real steps per second summed over runs, per agent, with R = 1 and R = 25."""
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.experiments.control import rollout_from_config

    torch.set_num_threads(1)
    rows = []
    for agent in agents:
        rates = {}
        for runs in (1, 25):
            with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
                cfg = compose("navigate", overrides=[f"agent={agent}", f"runs={runs}",
                                                      f"episodes={episodes}", *overrides])
            samples = []
            for _ in range(repeats):
                nav = rollout_from_config(cfg, torch.device("cpu"), torch.float64)
                t0 = time.perf_counter()
                while not nav.finished:
                    nav.step()
                samples.append(int(nav.real_steps) / (time.perf_counter() - t0))
            rates[runs] = statistics.median(samples)
        rows.append((agent, rates[1], rates[25]))
    extra = f", {' '.join(overrides)}" if overrides else ""
    print(f"real steps per second summed over runs ({episodes} episodes, median of {repeats}"
          f"{extra}):")
    print("| agent | R = 1 | R = 25 | ratio |")
    print("| --- | ---: | ---: | ---: |")
    for agent, r1, r25 in rows:
        print(f"| {agent} | {r1:,.0f} | {r25:,.0f} | {r25 / r1:.1f}x |")


#: Mountain Car as the twin (SPEC 8.3) and through the bridge (SPEC 8.4), with the same
#: action repeat and discount
TASKS = {"twin (env=mountain_car)": ["env=mountain_car"],
         "bridge (env=gym env.id=MountainCar-v0)": ["env=gym", "env.id=MountainCar-v0",
                                                    "env.action_repeat=4", "gamma=0.99"]}


def bench_tasks(repeats: int, episodes: int, overrides: list[str], runs: int = 25) -> None:
    """Real steps per second summed over runs of Dyna-MG(MixFS) on Mountain Car, the batched
    twin against the bridge's one Gymnasium env per run."""
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.experiments.control import rollout_from_config

    torch.set_num_threads(1)
    rates = {}
    for name, task in TASKS.items():
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("control", overrides=[*task, "agent=dyna_mixfs", f"runs={runs}",
                                                f"episodes={episodes}", *overrides])
        samples = []
        for _ in range(repeats):
            rollout = rollout_from_config(cfg, torch.device("cpu"), torch.float64)
            t0 = time.perf_counter()
            while not rollout.finished:
                rollout.step()
            samples.append(int(rollout.real_steps) / (time.perf_counter() - t0))
        rates[name] = statistics.median(samples)
    extra = f", {' '.join(overrides)}" if overrides else ""
    print(f"Dyna-MG(MixFS) on Mountain Car, real steps (decisions) per second summed over "
          f"R = {runs} runs ({episodes} episodes, median of {repeats}{extra}):")
    print("| task | steps per second | ratio to the twin |")
    print("| --- | ---: | ---: |")
    twin = next(iter(rates.values()))
    for name, rate in rates.items():
        print(f"| {name} | {rate:,.0f} | {rate / twin:.2f}x |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="*", default=["fig2", "fig4", "agents", "tasks"],
                        choices=["fig2", "fig4", "agents", "tasks"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=50,
                        help="episodes per run for the steps-per-second tables")
    parser.add_argument("--agents", nargs="+",
                        default=["q0", "dyna_simple", "dyna_mixfs", "dyna_mixfs3",
                                 "dyna_random_mixfs"],
                        help="the agents of the steps-per-second table")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for the steps-per-second tables (repeatable)")
    args = parser.parse_args(argv)
    if "fig2" in args.what:
        bench_multirun("fig2", "mixfs_torch.accuracy", args.repeats)
    if "fig4" in args.what:
        # the preset runs its three jobs in parallel, one core each; and one after the other
        bench_multirun("fig4", "mixfs_torch.navigate", args.repeats,
                       what=" (jobs in parallel, the preset)")
        bench_multirun("fig4", "mixfs_torch.navigate", args.repeats,
                       ("hydra/launcher=basic",), " (jobs one after the other)")
    if "agents" in args.what:
        bench_agents(args.repeats, args.episodes, args.set, args.agents)
    if "tasks" in args.what:
        bench_tasks(args.repeats, args.episodes, args.set)


if __name__ == "__main__":
    main()
