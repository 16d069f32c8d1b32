"""Benchmarks: wall time of the paper's multiruns and per-agent step rates.

    python tools/bench.py                 # everything below
    python tools/bench.py fig2            # the Fig. 2 multirun, process start-up included
    python tools/bench.py fig4            # the Fig. 4 multirun, its jobs in parallel and in turn
    python tools/bench.py agents          # real steps per second per agent, R = 1 and R = 25
    python tools/bench.py agents --agents dyna_simple dyna_mixfs --set planner.order=parallel
    python tools/bench.py tasks           # Mountain Car: the torch twin against the bridge
    python tools/bench.py jobs --against ../other-checkout   # whole jobs and presets, side by side
    python tools/bench.py large --against ../other-checkout  # the large-K jobs' step rates
    python tools/bench.py large --large-jobs maze --repeats 5  # one of them
    python tools/bench.py cores           # one job on two threads against two jobs at once
    python tools/bench.py float32         # a job in float32 against float64: time and AUC
    python tools/bench.py fixed           # a job's fixed costs: its pictures, one picture,
                                          # TensorBoard's checksum, the process's end

Each figure is the median over ``--repeats`` runs; ratios are taken within one invocation, since
the machines this runs on are shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def time_command(args: list[str], repeats: int, cwd: Path = ROOT) -> list[float]:
    """Wall times of ``python ARGS`` run in the checkout ``cwd`` (whose package it imports)."""
    return [run_job(args, cwd)[0] for _ in range(repeats)]


def run_job(args: list[str], cwd: Path = ROOT) -> tuple[float, dict | None]:
    """One ``python ARGS`` in ``cwd``: its wall time and, for a single job, its metrics."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, *args, f"hydra.sweep.dir={tmp}/sweep",
                        f"hydra.run.dir={tmp}/run"], cwd=cwd, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        seconds = time.perf_counter() - t0
        metrics = Path(tmp) / "run" / "metrics.json"
        return seconds, json.loads(metrics.read_text()) if metrics.exists() else None


#: whole processes, as a user runs them: single jobs (25 runs x 300 episodes, map ``wall``)
#: and two multirun presets, whose jobs run in parallel, one core each
JOBS = {"Q(0) (fig4)": ["-m", "mixfs_torch.navigate", "agent=q0"],
        "Dyna-MG(Simple) (fig4)": ["-m", "mixfs_torch.navigate", "agent=dyna_simple"],
        "Dyna-MG(MixFS) (fig4)": ["-m", "mixfs_torch.navigate", "agent=dyna_mixfs"],
        "Dyna-MG(MixFS3)": ["-m", "mixfs_torch.navigate", "agent=dyna_mixfs3"],
        "Dyna-Random(MixFS)": ["-m", "mixfs_torch.navigate", "agent=dyna_random_mixfs"],
        "experiment=fig4 (3 jobs)": ["-m", "mixfs_torch.navigate", "-m", "experiment=fig4"],
        "experiment=mountain_car (3 jobs)": ["-m", "mixfs_torch.control", "-m",
                                             "experiment=mountain_car"]}


def bench_jobs(repeats: int, against: Path | None, names: list[str]) -> None:
    """Each job's wall time here and, with ``against``, in that checkout too: the two
    alternate, job by job, so that both see the same machine."""
    sides = {"this": ROOT, **({"against": against} if against else {})}
    times: dict[tuple[str, str], list[float]] = {}
    for _ in range(repeats):
        for name in names:
            for side, cwd in sides.items():
                times.setdefault((name, side), []).append(run_job(JOBS[name], cwd)[0])
    print(f"whole-process wall time, median of {repeats} (start-up included)"
          + (f"; against = {against}" if against else "") + ":")
    if against:
        print("| job | against | this | speed-up |")
        print("| --- | ---: | ---: | ---: |")
    else:
        print("| job | this |")
        print("| --- | ---: |")
    for name in names:
        here = statistics.median(times[name, "this"])
        if against:
            there = statistics.median(times[name, "against"])
            print(f"| {name} | {there:.2f} s | {here:.2f} s | {there / here:.2f}x |")
        else:
            print(f"| {name} | {here:.2f} s |")


#: jobs past the paper's 64 units, each ``(command, K, D)``: the maze on a finer grid and the
#: classic-control tasks through the Gymnasium bridge, float64, dense features, one thread
CARTPOLE = ["env=gym", "env.id=CartPole-v1", "env.low=[-2.4,-3,-0.21,-3]",
            "env.high=[2.4,3,0.21,3]"]
LARGE = {"maze, 24 per axis, 10 runs x 30 episodes":
         (["-m", "mixfs_torch.navigate", "env.features.n_per_axis=24", "runs=10",
           "episodes=30"], 576, 2),
         "CartPole-v1, 5 per axis, 5 runs x 10 episodes":
         (["-m", "mixfs_torch.control", *CARTPOLE, "env.features.n_per_axis=5", "runs=5",
           "episodes=10"], 625, 4),
         "Acrobot-v1, 3 per axis, 2 runs x 3 episodes":
         (["-m", "mixfs_torch.control", "env=gym", "env.id=Acrobot-v1",
           "env.features.n_per_axis=3", "runs=2", "episodes=3"], 729, 6)}
END_LINE = re.compile(r"AUC (\S+) .* real steps in [\d.]+ s \((\d+) per second\)")


def run_rate(args: list[str], cwd: Path) -> tuple[float, float]:
    """One job in ``cwd``: its real steps per second and its AUC, from its end line."""
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run([sys.executable, *args, "tensorboard=false", "threads=1",
                               f"hydra.run.dir={tmp}/run"], cwd=cwd, check=True,
                              capture_output=True, text=True)
    found = END_LINE.search(done.stdout + done.stderr)
    if found is None:
        raise RuntimeError(f"no end line in the output of {args}")
    auc, rate = found.groups()  # the rate, not steps over the seconds rounded to 0.1 s
    return float(rate), float(auc)


def bench_large(repeats: int, against: Path | None, agent: str,
                tasks: list[str] | None = None) -> None:
    """Real steps per second (the end line's: the loop's, start-up left out) of the large
    jobs here and, with ``against``, in that checkout, alternating job by job; and each job's
    AUC on both (the same seeds: the arithmetic's order may differ, the curves should not).
    ``tasks``: the jobs whose name starts with one of these (``maze``, ``CartPole``, ...)."""
    sides = {"this": ROOT, **({"against": against} if against else {})}
    rates: dict[tuple[str, str], list[float]] = {}
    aucs: dict[tuple[str, str], float] = {}
    jobs = {name: spec for name, spec in LARGE.items()
            if not tasks or any(name.lower().startswith(t.lower()) for t in tasks)}
    for _ in range(repeats):
        for name, (job, _, _) in jobs.items():
            for side, cwd in sides.items():
                rate, aucs[name, side] = run_rate([*job, f"agent={agent}"], cwd)
                rates.setdefault((name, side), []).append(rate)
    print(f"{agent}: real steps per second, median of {repeats}"
          + (f"; against = {against}" if against else "") + ":")
    print("| job | K | D | " + ("against | this | speed-up | AUC against | AUC this |"
                              if against else "this | AUC |"))
    print("| --- | ---: | ---: | " + ("---: | " * (5 if against else 2)))
    for name, (_, k, d) in jobs.items():
        here = statistics.median(rates[name, "this"])
        if against:
            there = statistics.median(rates[name, "against"])
            print(f"| {name} | {k} | {d} | {there:,.0f} | {here:,.0f} | {here / there:.1f}x | "
                  f"{aucs[name, 'against']:.4f} | {aucs[name, 'this']:.4f} |")
        else:
            print(f"| {name} | {k} | {d} | {here:,.0f} | {aucs[name, 'this']:.4f} |")


def bench_cores(repeats: int, agents: list[str]) -> None:
    """Both cores for one job (``threads=2``: the compiled kernels split the runs) against
    two jobs at once, one core each: the time to finish two jobs' worth of work."""
    print(f"two jobs' worth of work on two cores, median of {repeats} (start-up included):")
    print("| agent | one job, threads=1 | one job, threads=2 | two jobs in turn, threads=2 | "
          "two jobs at once, threads=1 |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for agent in agents:
        job = ["-m", "mixfs_torch.navigate", f"agent={agent}"]
        one = statistics.median(time_command([*job, "threads=1"], repeats))
        two = statistics.median(time_command([*job, "threads=2"], repeats))
        together = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                procs = [subprocess.Popen([sys.executable, *job, "threads=1",
                                           f"hydra.run.dir={tmp}/{n}"], cwd=ROOT,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                         for n in range(2)]
                if any(p.wait() for p in procs):
                    raise RuntimeError(f"a job of {agent} failed")
            together.append(time.perf_counter() - t0)
        print(f"| {agent} | {one:.2f} s | {two:.2f} s | {2 * two:.2f} s | "
              f"{statistics.median(together):.2f} s |")


def bench_float32(repeats: int, agents: list[str]) -> None:
    """A job in float32 against the same job in float64: wall time and the AUC it reaches."""
    print(f"float32 against float64, median of {repeats} (start-up included):")
    print("| agent | float64 | float32 | speed-up | AUC float64 | AUC float32 | same curves |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- |")
    for agent in agents:
        job = ["-m", "mixfs_torch.navigate", f"agent={agent}", "tensorboard=false"]
        runs = {dtype: [run_job([*job, f"dtype={dtype}"]) for _ in range(repeats)]
                for dtype in ("float64", "float32")}
        t64, t32 = (statistics.median(t for t, _ in runs[d]) for d in ("float64", "float32"))
        m64, m32 = runs["float64"][0][1], runs["float32"][0][1]
        same = "yes" if m64["lengths"] == m32["lengths"] else "no"
        print(f"| {agent} | {t64:.2f} s | {t32:.2f} s | {t64 / t32:.2f}x | "
              f"{m64['auc_mean']:.4f} | {m32['auc_mean']:.4f} | {same} |")


def bench_fixed(repeats: int) -> None:
    """What a job spends besides its steps, and what this project does about it: the value
    pictures (whole processes with and without them, alternating), one picture computed
    (``drawing.value_panel``), drawn (``drawing.picture``) and written (PNG, ``Writer.image``),
    TensorBoard's record
    checksum (its own, in Python), and the end of a process with torch with and
    without the garbage collector frozen (``app.quick_exit``)."""
    import os
    import timeit

    from profile_step import rollout
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c

    from mixfs_torch import drawing
    from mixfs_torch.logging import Writer

    names = ["experiment=fig4 (3 jobs)", "Dyna-MG(MixFS) (fig4)"]
    times: dict[tuple[str, str], list[float]] = {}
    for _ in range(repeats):
        for name in names:
            for every in ("50", "0"):
                times.setdefault((name, every), []).append(
                    run_job([*JOBS[name], f"image_every={every}"])[0])
    print(f"the value pictures, whole-process wall time, median of {repeats}:")
    print("| job | image_every=50 | image_every=0 |")
    print("| --- | ---: | ---: |")
    for name in names:
        print(f"| {name} | {statistics.median(times[name, '50']):.2f} s | "
              f"{statistics.median(times[name, '0']):.2f} s |")

    _, nav = rollout("dyna_mixfs", 25, 30)
    while not nav.finished:  # a learner with a value map and a path worth drawing
        nav.step()
    task = nav.task.settings()
    theta, features = drawing.one_run(nav.agent.q.theta, nav.features.centres,
                                      nav.features.covariances, 0)
    panel = drawing.value_panel(task, theta, features)
    number = 10
    computed = min(timeit.repeat(lambda: drawing.value_panel(task, theta, features),
                                 number=number, repeat=repeats)) / number
    image = drawing.picture(task, panel, "the first")
    drawn = min(timeit.repeat(lambda: drawing.picture(task, panel, "drawn"), number=number,
                              repeat=repeats)) / number
    with tempfile.TemporaryDirectory() as tmp:
        writer = Writer(tmp)  # as a job's
        written = min(timeit.repeat(lambda: writer.image("bench", image, 0), number=number,
                                    repeat=repeats)) / number
        writer.close()
    print(f"one value picture (maze), best of {repeats}: panel computed {1e3 * computed:.1f} ms"
          f", drawn {1e3 * drawn:.1f} ms, written as PNG {1e3 * written:.1f} ms")

    data = os.urandom(150_000)  # about one value picture's record
    python = min(timeit.repeat(lambda: masked_crc32c(data), number=1, repeat=repeats))
    print(f"TensorBoard's checksum of 150 KB (its own, in Python), best of {repeats}: "
          f"{1e3 * python:.2f} ms")

    ends = {}
    for frozen in (False, True):
        code = ("import gc, sys, time, torch, mixfs_torch.experiments.control\n"
                f"{'gc.freeze()' if frozen else 'pass'}\nprint(time.time(), flush=True)")
        ends[frozen] = []
        for _ in range(repeats):
            proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT,
                                    stdout=subprocess.PIPE, text=True)
            printed = float(proc.stdout.readline())
            proc.wait()
            ends[frozen].append(time.time() - printed)
    print(f"the end of a process that imported torch and the control loop, median of "
          f"{repeats}: {statistics.median(ends[False]):.2f} s, with the garbage collector "
          f"frozen {statistics.median(ends[True]):.2f} s")


def bench_multirun(name: str, app: str, repeats: int, extra: tuple[str, ...] = (),
                   what: str = "") -> None:
    times = time_command(["-m", app, "-m", f"experiment={name}", *extra], repeats)
    print(f"{name}{what}: multirun wall time median {statistics.median(times):.2f} s "
          f"(min {min(times):.2f}, max {max(times):.2f}, {repeats} repeats, start-up included)")


def steps_per_second(app: str, overrides: list[str], repeats: int) -> float:
    """Real steps per second summed over runs of ``app``'s job with ``overrides``, in process
    (no start-up), one thread: the median of ``repeats`` jobs."""
    import torch
    from hydra import compose, initialize_config_dir

    from mixfs_torch.experiments.control import rollout_from_config

    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(app, overrides=overrides)
    samples = []
    for _ in range(repeats):
        rollout = rollout_from_config(cfg, torch.device("cpu"), torch.float64)
        t0 = time.perf_counter()
        while not rollout.finished:
            rollout.step()
        samples.append(int(rollout.real_steps) / (time.perf_counter() - t0))
    return statistics.median(samples)


def bench_agents(repeats: int, episodes: int, overrides: list[str],
                 agents: list[str]) -> None:
    """Real steps per second summed over runs, per agent, with R = 1 and R = 25."""
    rows = []
    for agent in agents:
        rates = {runs: steps_per_second("navigate", [f"agent={agent}", f"runs={runs}",
                                                     f"episodes={episodes}", *overrides],
                                        repeats)
                 for runs in (1, 25)}
        rows.append((agent, rates[1], rates[25]))
    extra = f", {' '.join(overrides)}" if overrides else ""
    print(f"real steps per second summed over runs ({episodes} episodes, median of {repeats}"
          f"{extra}):")
    print("| agent | R = 1 | R = 25 | ratio |")
    print("| --- | ---: | ---: | ---: |")
    for agent, r1, r25 in rows:
        print(f"| {agent} | {r1:,.0f} | {r25:,.0f} | {r25 / r1:.1f}x |")


#: Mountain Car as the twin and through the bridge, with the same
#: action repeat and discount
TASKS = {"twin (env=mountain_car)": ["env=mountain_car"],
         "bridge (env=gym env.id=MountainCar-v0)": ["env=gym", "env.id=MountainCar-v0",
                                                    "env.action_repeat=4", "gamma=0.99"]}


def bench_tasks(repeats: int, episodes: int, overrides: list[str], runs: int = 25) -> None:
    """Real steps per second summed over runs of Dyna-MG(MixFS) on Mountain Car, the batched
    twin against the bridge's one Gymnasium env per run."""
    rates = {name: steps_per_second("control", [*task, "agent=dyna_mixfs", f"runs={runs}",
                                                f"episodes={episodes}", *overrides], repeats)
             for name, task in TASKS.items()}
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
    # no ``choices``: with them argparse (3.11) refuses an empty ``*`` and this default alike
    what = ["fig2", "fig4", "agents", "tasks", "jobs", "large", "cores", "float32", "fixed"]
    parser.add_argument("what", nargs="*", metavar="{" + ",".join(what) + "}",
                        help="default: fig2 fig4 agents tasks")
    parser.add_argument("--against", type=Path, default=None,
                        help="another checkout (e.g. a git worktree of main) to time the jobs in")
    parser.add_argument("--jobs", nargs="+", default=list(JOBS), choices=list(JOBS),
                        metavar="JOB", help=f"the jobs of 'jobs' (default all: {list(JOBS)})")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--agent", default="dyna_mixfs", help="the agent of 'large'")
    parser.add_argument("--large-jobs", nargs="+", default=None, metavar="TASK",
                        help="the jobs of 'large' whose name starts with these (maze, cartpole, "
                             "acrobot; default all)")
    parser.add_argument("--episodes", type=int, default=50,
                        help="episodes per run for the steps-per-second tables")
    parser.add_argument("--agents", nargs="+",
                        default=["q0", "dyna_simple", "dyna_mixfs", "dyna_mixfs3",
                                 "dyna_random_mixfs"],
                        help="the agents of the steps-per-second table")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for the steps-per-second tables (repeatable)")
    args = parser.parse_args(argv)
    args.what = args.what or ["fig2", "fig4", "agents", "tasks"]
    if set(args.what) - set(what):
        parser.error(f"what: one of {what}, not {args.what}")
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
    if "jobs" in args.what:
        bench_jobs(args.repeats, args.against, args.jobs)
    if "large" in args.what:
        bench_large(args.repeats, args.against, args.agent, args.large_jobs)
    if "cores" in args.what:
        bench_cores(args.repeats, ["dyna_simple", "dyna_mixfs"])
    if "float32" in args.what:
        bench_float32(args.repeats, ["dyna_simple", "dyna_mixfs"])
    if "fixed" in args.what:
        bench_fixed(args.repeats)


if __name__ == "__main__":
    main()
