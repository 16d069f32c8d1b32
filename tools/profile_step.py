"""Where a navigation step's time goes, and how far each part is from this core's floor.

    python tools/profile_step.py                          # Dyna-MG(Simple), 25 runs x 300 episodes
    python tools/profile_step.py --agent dyna_mixfs --episodes 100 --kernels torch
    python tools/profile_step.py --exp                    # also: exp of near and of far arguments
    python tools/profile_step.py --account                # R = 1, 25, 200 (docs/performance.md)
    python tools/profile_step.py --growth                 # MixFS's cost against K, 2-D and 4-D

Each part is timed where it is called (a part called inside another, like the transition
matrix inside the planner, counts in both), each by its own kernel: a job's compiled learn runs
them as one call, a little faster. The numerical guard runs every ``GUARD_EVERY``
steps (``guard_every``), as in a job. Timings on a shared machine vary by 10 to 20%; compare parts
of one run.

``--account`` prints, per agent and number of runs, each part's arithmetic per run-step (flops,
exps, bytes), the time it would take at this core's measured peaks (a large float64 matmul, a
large ``exp``, a large copy; the larger of the compute and the memory time) and the time it
takes on the compiled path.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def timed(parts: list[tuple[type, str]]):
    """Wall time spent in each ``(class, method)`` while the block runs: ``{"Class.method": s}``."""
    spent: dict[str, float] = collections.defaultdict(float)
    originals = []
    for cls, name in parts:
        original = cls.__dict__[name]
        originals.append((cls, name, original))

        @functools.wraps(original)
        def wrapper(*args, _f=original, _key=f"{cls.__name__}.{name}", **kwargs):
            t0 = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                spent[_key] += time.perf_counter() - t0

        setattr(cls, name, wrapper)
    try:
        yield spent
    finally:
        for cls, name, original in originals:
            setattr(cls, name, original)


def parts() -> list[tuple[type, str]]:
    """The methods a Dyna step calls, each a part of its time."""
    from mixfs_torch.agent import DynaMG, LinearQ
    from mixfs_torch.envs.maze2d import BatchedMaze2D
    from mixfs_torch.features import NGnet
    from mixfs_torch.models import DynamicsModel, MixFS, RewardModel, SimpleDynamics

    return [(DynaMG, "plan"), (DynaMG, "put_features"), (DynamicsModel, "transition_matrix"),
            (SimpleDynamics, "update"), (MixFS, "update"), (RewardModel, "update"),
            (LinearQ, "update"), (LinearQ, "act"), (NGnet, "forward"), (BatchedMaze2D, "step")]


def rollout(agent: str, runs: int, episodes: int, *overrides: str):
    """``(cfg, Rollout)`` of a maze job of ``agent`` on the CPU in float64, one thread."""
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.experiments.control import rollout_from_config

    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("navigate", overrides=[f"agent={agent}", f"episodes={episodes}",
                                             f"runs={runs}", *overrides])
    return cfg, rollout_from_config(cfg, torch.device("cpu"), torch.float64)


def step_through(nav, guard_every: int) -> float:
    """Step ``nav`` to its end, the guard's sentinel every ``guard_every`` steps as in a job;
    returns the seconds it took."""
    t0 = time.perf_counter()
    while not nav.finished:
        nav.step()
        if nav.steps % guard_every == 0:
            nav.nonfinite()
    return time.perf_counter() - t0


def profile(agent: str, episodes: int, runs: int, kernels: str = "compiled") -> None:
    from mixfs_torch.agent import DynaMG
    from mixfs_torch.experiments.control import Rollout

    cfg, nav = rollout(agent, runs, episodes, f"kernels={kernels}")
    nav.agent.kernels = None  # each part by its own kernel (or torch), so that each is timed
    with timed([*parts(), (DynaMG, "_sweep_sequential"), (Rollout, "nonfinite")]) as spent:
        total = step_through(nav, cfg.guard_every)
    print(f"{agent}, {runs} runs x {episodes} episodes: {total:.2f} s, {nav.steps} batched "
          f"steps, {total / nav.steps * 1e3:.3f} ms per step")
    print("| part | s | us per step |")
    print("| --- | ---: | ---: |")
    for key, seconds in sorted(spent.items(), key=lambda kv: -kv[1]):
        if seconds:
            print(f"| {key} | {seconds:.2f} | {seconds / nav.steps * 1e6:.0f} |")


# --- the account: each part's arithmetic, its floor at the core's peak, and its time -----------

def measure_peaks(size: int = 1024, n_exp: int = 4_000_000) -> dict[str, float]:
    """This core's peaks (one thread, float64): a ``size`` x ``size`` matmul's flop/s, a large
    ``exp``'s exps/s (arguments in [-700, 0], NGnet's range) and a large copy's bytes/s."""
    import torch

    torch.set_num_threads(1)
    a, b = torch.randn(size, size, dtype=torch.float64), torch.randn(size, size,
                                                                     dtype=torch.float64)
    x = torch.rand(n_exp, dtype=torch.float64) * -700.0
    big, small = torch.rand(16_000_000, dtype=torch.float64), torch.rand(250_000,
                                                                         dtype=torch.float64)
    out, out_small = torch.empty_like(big), torch.empty_like(small)

    def best(fn, number: int) -> float:
        fn()
        return min(timeit.repeat(fn, number=number, repeat=5)) / number

    return {"flops": 2 * size ** 3 / best(lambda: a @ b, 3),
            "exps": n_exp / best(x.exp, 5),
            "bytes": 2 * 8 * big.numel() / best(lambda: out.copy_(big), 3),
            "bytes_cached": 2 * 8 * small.numel() / best(lambda: out_small.copy_(small), 200)}


def cache_bytes() -> int:
    """The last-level cache's size (32 MiB where the system does not say)."""
    sizes = []
    for index in Path("/sys/devices/system/cpu/cpu0/cache").glob("index*"):
        try:
            text = (index / "size").read_text().strip()
        except OSError:
            continue
        units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
        sizes.append(int(text[:-1]) * units[text[-1]] if text[-1] in units else int(text))
    return max(sizes, default=32 << 20)


def arithmetic(part: str, cfg, counts: dict[str, float]) -> tuple[float, float, float]:
    """``(flops, exps, bytes)`` per run-step of ``part``: the equations' operations (a compare
    counts as a flop) and the distinct float64 data they read or write, from the sizes (``K``
    units, ``A`` actions, ``D`` state dimensions, ``M = D^2 + D + 1`` monomials) and the job's
    counts per run-step (``pairs`` refreshed, ``pops``, ``backups``)."""
    k, a, d = counts["K"], counts["A"], counts["D"]
    m, w = d * d + d + 1, counts["walls"]
    feature = (2 * m * k + 4 * k, k, 8 * (m * k + k + d))  # one state's NGnet features
    model = cfg.model.get("_target_", "").rsplit(".", 1)[-1] if "model" in cfg else ""
    constrain = bool(cfg.model.get("constrain", False)) if "model" in cfg else False
    if part == "features":
        return feature
    if part == "Q and reward model":  # act (softmax over A), TD update, reward model update
        return (2 * a * k + 3 * a + 2 * a * k + 4 * k + 4 * k, a, 8 * (2 * a * k + 6 * k))
    if part == "model update":
        if model.startswith("MixFS"):  # eq. 9's prediction (its own features), 2 steps of Alg. 2
            return (4 * k * k + 4 * d * k + feature[0], k,
                    8 * (2 * k * k + 2 * d * k) + feature[2])
        mirror = 0 if constrain else 2 * k * k  # unconstrained, F^T is kept in step
        return (4 * k * k + k, 0, 8 * (2 * k * k + mirror))
    if part == "transition-matrix refresh":
        pairs = counts["pairs"]
        if model.startswith("MixFS"):  # K columns of features, dF added, section 3.3.2
            per = (k * (feature[0] + 2 * d) + k * k + (3 * k * k if constrain else 0),
                   k * k, 8 * (2 * k * k + d * k) + feature[2])
        else:
            # unconstrained, F^T is kept in step by the updates: a refresh only marks it fresh
            per = (3 * k * k, 0, 8 * 3 * k * k) if constrain else (0, 0, 0)
        return tuple(pairs * v for v in per)
    if part == "pops and sweep":
        pops, backups = counts["pops"], counts["backups"]
        return (pops * (k + a * k) + backups * (2 * a * k + a + 4), 0,
                8 * (pops * (k + a * k) + backups * (k + 2)))
    if part == "queue puts":
        return (3 * k, 0, 8 * 2 * k)
    if part == "maze":  # per sub-step: the move against every wall, the area and goal tests
        return (counts["substeps"] * (20 * w + 12), 0, 8 * (2 + 11 * w))
    return (0.0, 0.0, 0.0)


#: the account's rows: each part and the wrapped methods whose time it is
ROWS = {"features": ["NGnet.forward"],
        "Q and reward model": ["LinearQ.act", "LinearQ.update", "RewardModel.update"],
        "model update": ["SimpleDynamics.update", "MixFS.update"],
        "transition-matrix refresh": ["DynamicsModel.transition_matrix"],
        "pops and sweep": ["DynaMG.plan", "DynaRandom.plan"],
        "queue puts": ["DynaMG.put_features"],
        "maze": ["BatchedMaze2D.step"]}


def account(agent: str, runs: int, episodes: int, peaks: dict[str, float]) -> dict:
    """One agent's account at ``runs`` runs, on the compiled path: each part's arithmetic,
    floor and time per run-step (``print_account`` prints it)."""
    import torch

    from mixfs_torch import kernels
    from mixfs_torch.agent import DynaRandom

    cfg, nav = rollout(agent, runs, episodes)
    nav.agent.kernels = None  # each part by its own kernel, so that each is timed
    pops = torch.zeros(runs, dtype=torch.long)
    plan = kernels.Kernels.plan
    with timed([*parts(), (DynaRandom, "plan")]) as spent:
        kernels.Kernels.plan = functools.partialmethod(plan, pops=pops)
        try:
            total = step_through(nav, cfg.guard_every)
        finally:
            kernels.Kernels.plan = plan
    run_steps = int(nav.real_steps)
    _, fused = rollout(agent, runs, episodes)  # as a job steps
    total_fused = step_through(fused, cfg.guard_every)
    agent_ = nav.agent
    state = sum(t.numel() * t.element_size() for t in [*agent_.parameters(), *agent_.buffers()])
    in_cache = state <= cache_bytes()
    bandwidth = peaks["bytes_cached" if in_cache else "bytes"]
    counts = {"K": nav.features.n_units, "A": nav.task.n_actions, "D": nav.x.shape[1],
              "walls": len(nav.task.task.walls), "substeps": nav.task.task.n_substeps,
              "pairs": (int(agent_.model.recomputed.sum()) / run_steps) if agent_.plans else 0,
              "pops": int(pops.sum()) / run_steps,
              "backups": (int(agent_.planner.updates.sum()) / run_steps) if agent_.plans else 0}
    nested = spent.get("DynamicsModel.transition_matrix", 0.0)
    info = (f"R = {runs}: {episodes} episodes, {run_steps:,} run-steps in {nav.steps:,} batched "
            f"steps; per run-step {counts['pairs']:.2f} matrices refreshed, {counts['pops']:.2f} "
            f"pops, {counts['backups']:.2f} backups; learner {state / 2 ** 20:.1f} MiB, "
            f"{'in' if in_cache else 'beyond'} the cache")
    rows, accounted = {}, 0.0
    for row, keys in ROWS.items():
        seconds = sum(spent.get(key, 0.0) for key in keys)
        if row == "pops and sweep":
            seconds -= nested  # the refresh the planner asks for is its own row
        if seconds <= 0:
            continue
        accounted += seconds
        flops, exps, nbytes = arithmetic(row, cfg, counts)
        floor = max(flops / peaks["flops"] + exps / peaks["exps"], nbytes / bandwidth)
        rows[row] = (flops, exps, nbytes, floor * 1e6, seconds / run_steps * 1e6)
    return {"info": info, "rows": rows, "rest": (total - accounted) / run_steps * 1e6,
            "total": total / run_steps * 1e6,
            "fused": total_fused / int(fused.real_steps) * 1e6}


def print_account(agent: str, results: dict[int, dict]) -> None:
    """One agent's account: each part's arithmetic and floor per run-step (at the middle
    number of runs), and its measured time per run-step at each number of runs."""
    sizes = sorted(results)
    middle = results[sizes[len(sizes) // 2]]
    print(f"\n{agent} (arithmetic and floor at R = {sizes[len(sizes) // 2]}; times in us per "
          "run-step, on the compiled path)")
    for runs in sizes:
        print(f"- {results[runs]['info']}")
    heads = " | ".join(f"R = {runs}" for runs in sizes)
    print(f"| part | flops | exps | bytes | floor | {heads} | / floor |")
    print("| --- | ---: | ---: | ---: | ---: | " + "---: | " * len(sizes) + "---: |")
    for row, (flops, exps, nbytes, floor, us) in middle["rows"].items():
        times = " | ".join(f"{results[runs]['rows'].get(row, (0,) * 5)[4]:.2f}"
                           for runs in sizes)
        ratio = f"{us / floor:.1f}x" if floor else "-"
        print(f"| {row} | {flops:,.0f} | {exps:,.0f} | {nbytes:,.0f} | {floor:.2f} | {times} | "
              f"{ratio} |")
    rest = " | ".join(f"{results[runs]['rest']:.2f}" for runs in sizes)
    print(f"| bookkeeping (loop, records, streams, guard, Python) | | | | | {rest} | |")
    total = " | ".join(f"{results[runs]['total']:.2f}" for runs in sizes)
    print(f"| **step, part by part** | | | | | {total} | |")
    fused = " | ".join(f"{results[runs]['fused']:.2f}" for runs in sizes)
    print(f"| **step, as a job runs** | | | | | {fused} | |")


# --- how the cost grows with the number of units ----------------------------------------------

#: ``(D, K, app, overrides)``: the maze (2-D) and CartPole through the Gymnasium bridge (4-D,
#: its failure signal) on grids of about the same sizes
GROWTH = [(2, n * n, "navigate", [f"env.features.n_per_axis={n}"]) for n in (8, 12, 16, 24, 32)] \
    + [(4, k, "control", ["env=cartpole", f"env.features.n_per_axis={axes}"])
       for k, axes in ((64, "[4,4,2,2]"), (144, "[4,4,3,3]"), (256, "4"), (576, "[6,6,4,4]"),
                       (1024, "[8,8,4,4]"))]


def growth_row(app: str, overrides: list[str], runs: int, steps: int,
               peaks: dict[str, float]) -> dict:
    """Dyna-MG(MixFS) on ``app`` with ``overrides``, ``runs`` runs, after 5 batched steps to
    warm up: the time per run-step of ``steps`` batched steps as a job takes them (the fused
    learn), then of ``steps`` more with each part by its own kernel (the matrix refreshed
    whole), each part's time per run-step, and the floors of the two that grow as K^2 (the
    update and the refresh)."""
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.envs.gym_bridge import GymBridge
    from mixfs_torch.experiments.control import rollout_from_config
    from mixfs_torch.memory import footprint

    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(app, overrides=["agent=dyna_mixfs", f"runs={runs}", "episodes=100000",
                                      "tensorboard=false", *overrides])
    nav = rollout_from_config(cfg, torch.device("cpu"), torch.float64)
    for _ in range(5):
        nav.step()
    # first as a job steps: the learn in one call, which computes only the rows of a changed
    # MixFS matrix that the pops read
    start, t0 = int(nav.real_steps), time.perf_counter()
    for _ in range(steps):
        nav.step()
    fused = (time.perf_counter() - t0) / (int(nav.real_steps) - start) * 1e6
    nav.agent.kernels = None  # then each part by its own kernel, so that each is timed
    model = nav.agent.model
    model.transition_matrix()  # the matrices whole, as the parts' refresh keeps them
    refreshed, start = int(model.recomputed.sum()), int(nav.real_steps)
    with timed([*parts(), (GymBridge, "step")]) as spent:
        t0 = time.perf_counter()
        for _ in range(steps):
            nav.step()
        total = time.perf_counter() - t0
    run_steps = int(nav.real_steps) - start
    k, a = nav.features.n_units, nav.task.n_actions
    pairs = (int(model.recomputed.sum()) - refreshed) / run_steps
    us = {name: seconds / run_steps * 1e6 for name, seconds in spent.items()}
    refresh = us.get("DynamicsModel.transition_matrix", 0.0)
    bandwidth = peaks["bytes"]
    # the update reads and writes dF_a; the refresh reads dF_a and writes F_a^T, and takes
    # K^2 exps (the K x K Gaussians of its columns): the floors at this core's peaks
    update_floor = 8 * 2 * k * k / bandwidth * 1e6
    # ... and its K columns' features cost at least what K states' features do (NGnet.forward's
    # kernel: the log-densities, exps and sums of K x K Gaussians, nothing else)
    states = torch.rand(1, k, nav.x.shape[1], dtype=torch.float64) * 2 - 1
    coefficients = nav.features.coefficients[:1]
    fast = nav.features.kernels
    if fast is None:
        raise SystemExit("--growth measures the compiled kernels, and they did not build here")
    columns = min(timeit.repeat(lambda: fast.features(coefficients, states), number=3,
                                repeat=5)) / 3
    refresh_floor = pairs * max(columns, 8 * 2 * k * k / bandwidth) * 1e6
    need = footprint(cfg.model, k, a)
    return {"K": k, "A": a, "fused": fused, "step": total / run_steps * 1e6,
            "update": us.get("MixFS.update", 0.0), "update floor": update_floor,
            "refresh": refresh, "refresh floor": refresh_floor,
            "pops": us.get("DynaMG.plan", 0.0) - refresh, "pairs": pairs,
            "per run": need.per_run}


def print_growth(runs: int, steps: int) -> None:
    """The cost table of docs/performance.md: time per run-step against K in 2-D and 4-D, each
    growing part against its floor, and the largest K that 25 runs fit in memory."""
    from mixfs_torch.memory import OVERHEAD, available, size_text

    peaks = measure_peaks()
    print(f"a 128 MB copy at {peaks['bytes'] / 1e9:.1f} GB/s; Dyna-MG(MixFS), {runs} runs, "
          f"{steps} batched steps each, float64, one thread; us per run-step")
    print("floors: the update reads and writes dF_a (at the copy's rate); the refresh reads dF_a "
          "and writes F_a^T, and computes K states' features (NGnet's kernel's time)")
    print("| D | K | step, fused | step, by parts | model update | its floor | whole refresh | "
          "its floor | pops | memory per run |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    room, largest = available(), {}
    for d, _, app, overrides in GROWTH:
        row = growth_row(app, overrides, runs, steps, peaks)
        print(f"| {d} | {row['K']} | {row['fused']:,.0f} | {row['step']:,.0f} | "
              f"{row['update']:,.0f} | "
              f"{row['update floor']:,.0f} | {row['refresh']:,.0f} | "
              f"{row['refresh floor']:,.0f} | {row['pops']:,.0f} | "
              f"{size_text(row['per run'])} |", flush=True)
        largest[row["A"]] = row["per run"] / row["K"] ** 2  # bytes per run per unit^2
    if room is not None:
        for a, per_unit2 in sorted(largest.items()):
            k = int(((room - OVERHEAD) / 25 / per_unit2) ** 0.5)
            print(f"- 25 runs with {a} actions fit in {size_text(room)} up to K = {k:,}")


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
    parser.add_argument("--account", action="store_true",
                        help="the account per agent and number of runs instead")
    parser.add_argument("--agents", nargs="+", default=["q0", "dyna_simple", "dyna_mixfs",
                                                        "dyna_mixfs3", "dyna_random_mixfs"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1, 25, 200],
                        help="the numbers of runs of the account")
    parser.add_argument("--growth", action="store_true",
                        help="Dyna-MG(MixFS)'s cost against K in 2-D and 4-D instead")
    parser.add_argument("--steps", type=int, default=40,
                        help="batched steps per size of --growth (4 runs each)")
    args = parser.parse_args(argv)
    if args.growth:
        print_growth(4, args.steps)
        return
    if args.account:
        peaks = measure_peaks()
        print(f"peaks of one core: {peaks['flops'] / 1e9:.1f} GFLOP/s (float64 matmul), "
              f"{peaks['exps'] / 1e9:.2f} G exp/s (float64), {peaks['bytes'] / 1e9:.1f} GB/s "
              f"(a 128 MB copy), {peaks['bytes_cached'] / 1e9:.1f} GB/s (a 2 MB copy, in the "
              f"cache); last-level cache {cache_bytes() / 2 ** 20:.0f} MiB")
        for agent in args.agents:
            print_account(agent, {runs: account(agent, runs, args.episodes, peaks)
                                  for runs in args.sizes})
        return
    profile(args.agent, args.episodes, args.runs, args.kernels)
    if args.exp:
        exp_paths()


if __name__ == "__main__":
    main()
