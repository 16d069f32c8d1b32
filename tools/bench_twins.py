"""What each compiled twin saves: jobs with it and with it switched off, alternating.

    python tools/bench_twins.py                        # every twin below, both ways, 3 repeats
    python tools/bench_twins.py jobs --twins fused --repeats 5
    python tools/bench_twins.py steps                  # the step loops alone, interleaved

A twin is switched off alone: after the job's kernels are attached, the part that holds it gets
``kernels = None`` and runs its torch code (the definition) while everything else stays
compiled.

``jobs``: whole processes as ``make run`` starts them (start-up, TensorBoard and the pictures
included); the jobs of one repeat alternate, their order turned each repeat. Printed per twin:
the medians with and without it, the time it saves as a share of the job with it, the
processes' CPU time the same way, and whether the job's ``metrics.json`` came out the same.

``steps``: the same job twice in one process, with the twin and without, stepped in turn (the
first to step swaps every step), each step timed on its side: on a shared machine both sides see
the same moments, so the difference is the twin's to within far less than between whole
processes. Printed: each side's step loop (median of the repeats), what the twin saves, and
that as a share of the whole job's wall time (``jobs``' median, where it ran; else the step loop
with the twin, a lower bound of the job's).

``checks``: what the kernels' argument checks cost (``mixfs_torch.kernels.arguments``), the
same way as ``steps``: the job's step loop with the kernels as they are, and with kernels
whose wrappers pass their arrays' addresses unchecked (``Unchecked``), stepped in turn.

    python tools/bench_twins.py checks --repeats 5
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (the job's overrides, what it is, the parts switched off: attribute paths from the
#: rollout, "" the rollout itself)
TWINS = {
    "records": ([], "Kernels.record (Rollout.step's bookkeeping)", [""]),
    "maze": ([], "Kernels.maze_step (BatchedMaze2D.step)", ["task"]),
    "fused": ([], "Kernels.dyna_learn against its compiled parts one by one", ["agent"]),
    "random_backups": (["agent=dyna_random_mixfs"], "Kernels.random_backups (DynaRandom.plan)",
                       ["agent.planner"]),
    # without them the learn is not fused either (DynaAgent.fused)
    "mixfs3": (["agent=dyna_mixfs3"], "Kernels.mixfs_update and mixfs_refresh (MixFS3)",
               ["agent.model"]),
}

#: the child of ``jobs``: the navigate app as ``python -m mixfs_torch.navigate``, with parts
#: switched off
CHILD = """
import runpy, sys
from mixfs_torch.experiments import control
from tools.bench_twins import switch_off
off, build = {off!r}, control.rollout_from_config

def switched(*args, **kwargs):
    rollout = build(*args, **kwargs)
    for path in off:
        switch_off(rollout, path)
    return rollout

control.rollout_from_config = switched
sys.argv = ["mixfs_torch.navigate", *{overrides!r}]
runpy.run_module("mixfs_torch.navigate", run_name="__main__", alter_sys=True)
"""


def switch_off(rollout, path: str) -> None:
    """``kernels = None`` on the part at ``path`` (attribute names from the rollout)."""
    part = rollout
    for name in filter(None, path.split(".")):
        part = getattr(part, name)
    part.kernels = None


def run_job(overrides: list[str], off: list[str]) -> tuple[float, float, dict]:
    """One job in a process of its own: its wall time, its CPU time (the process and those it
    waited for) and its metrics."""
    with tempfile.TemporaryDirectory() as tmp:
        code = CHILD.format(off=off, overrides=[*overrides, f"hydra.run.dir={tmp}/run"])
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        # run in ROOT, whose package ``-c`` imports first
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        metrics = json.loads((Path(tmp) / "run" / "metrics.json").read_text())
        return wall, cpu, metrics


def bench_jobs(names: list[str], repeats: int, extra: list[str], warmup: int) -> dict:
    """Whole jobs, alternating; prints the table and returns each job's median wall time with
    every twin, by its overrides."""
    sides = {}
    for name in names:
        overrides, _, off = TWINS[name]
        job = tuple([*overrides, *extra])
        sides.setdefault((job, ()), None)
        sides[job, tuple(off)] = None
    order = list(sides)
    samples: dict[tuple, list[tuple[float, float]]] = {side: [] for side in order}
    metrics: dict[tuple, dict] = {}
    for _ in range(warmup):  # the caches: files, the compiled library
        run_job([*extra], [])
    for repeat in range(repeats):
        turn = order[repeat % len(order):] + order[:repeat % len(order)]
        for side in turn if repeat % 2 == 0 else turn[::-1]:
            wall, cpu, result = run_job(list(side[0]), list(side[1]))
            samples[side].append((wall, cpu))
            metrics.setdefault(side, result)
    print(f"whole jobs, median of {repeats} (start-up included), alternating"
          + (f"; {' '.join(extra)}" if extra else "") + ":")
    print("| twin | job | with it | without it | saved | share | CPU with | CPU without | "
          "CPU share | same metrics.json |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name in names:
        overrides, what, off = TWINS[name]
        job = tuple([*overrides, *extra])
        on, without = samples[job, ()], samples[job, tuple(off)]
        wall_on, wall_off = (statistics.median(t for t, _ in s) for s in (on, without))
        cpu_on, cpu_off = (statistics.median(c for _, c in s) for s in (on, without))
        same = "yes" if metrics[job, ()] == metrics[job, tuple(off)] else "no"
        print(f"| {what} | {' '.join(job) or 'defaults'} | {wall_on:.2f} s | {wall_off:.2f} s | "
              f"{wall_off - wall_on:+.2f} s | {(wall_off - wall_on) / wall_on:+.1%} | "
              f"{cpu_on:.2f} s | {cpu_off:.2f} s | {(cpu_off - cpu_on) / cpu_on:+.1%} | {same} |")
    print("\nevery sample (wall s / CPU s):")
    for side in order:
        job, off = side
        print(f"- {' '.join(job) or 'defaults'}, off {list(off) or 'nothing'}: "
              + ", ".join(f"{w:.2f}/{c:.2f}" for w, c in samples[side]))
    return {job: statistics.median(t for t, _ in samples[job, off])
            for job, off in order if not off}


class Unchecked:
    """A function's argument check that checks nothing: its sizes are its first call's
    (checked), and every call gives its arrays' addresses alone, a view made contiguous, as the
    wrappers did before they checked their arguments. Right only where a function's sizes stay
    those of its first call, as in one job's step loop."""

    def __init__(self, checks) -> None:
        self.checks, self.sizes = checks, None

    def check(self, tensors, flags=()):
        if self.sizes is None:
            self.sizes = self.checks.check(tensors, flags)[0]
        arrays = [None if t is None else t.contiguous() for t in tensors]
        return self.sizes, [None if t is None else t.data_ptr() for t in arrays], arrays


def unchecked(checked):
    """A copy of the ``Kernels`` ``checked`` on the same library, its checks ``Unchecked``."""
    from mixfs_torch import kernels

    bare = object.__new__(kernels.Kernels)
    fresh = kernels.arguments.checks(checked._params, checked.dtype)
    bare.__dict__.update(checked.__dict__,
                         _checks={name: Unchecked(c) for name, c in fresh.items()})
    return bare


def interleaved(overrides: list[str], off: list[str],
                checks: bool = False) -> tuple[float, float, bool]:
    """One job's step loop twice, with the twin and with ``off`` switched off (``checks``:
    with the kernels' argument checks and without), stepped in turn (the guard's sentinel every
    ``guard_every`` steps, as in a job): each side's seconds, and whether the two ended with
    the same records."""
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from mixfs_torch import kernels
    from mixfs_torch.experiments.control import rollout_from_config

    torch.set_num_threads(1)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("navigate", overrides=overrides)
    sides = [rollout_from_config(cfg, torch.device("cpu"), torch.float64) for _ in range(2)]
    for path in off:
        switch_off(sides[1], path)
    if checks:
        bare = unchecked(sides[1].kernels)
        kernels.attach(sides[1].task, sides[1].features, sides[1].agent, kernels=bare)
        kernels.attach(sides[1], kernels=bare)
    spent = [0.0, 0.0]
    gc.collect()
    gc.freeze()  # as a job does
    while not all(side.finished for side in sides):
        turn = (0, 1) if sides[0].steps % 2 == 0 else (1, 0)
        for i in turn:
            side = sides[i]
            if side.finished:
                continue
            t0 = time.perf_counter()
            side.step()
            if side.steps % cfg.guard_every == 0:
                side.nonfinite()
            spent[i] += time.perf_counter() - t0
    gc.unfreeze()
    same = all(torch.equal(getattr(sides[0], name), getattr(sides[1], name))
               for name in ("returns", "lengths", "terminations"))
    return spent[0], spent[1], same


def bench_steps(names: list[str], repeats: int, extra: list[str], jobs: dict) -> None:
    rows = []
    for name in names:
        overrides, what, off = TWINS[name]
        runs = [interleaved([*overrides, *extra], off) for _ in range(repeats)]
        on, without = (statistics.median(r[i] for r in runs) for i in (0, 1))
        saved = statistics.median(r[1] - r[0] for r in runs)
        whole = jobs.get(tuple([*overrides, *extra]))
        rows.append((what, " ".join([*overrides, *extra]) or "defaults", on, without, saved,
                     saved / (whole or on), "job" if whole else "step loop",
                     all(r[2] for r in runs)))
    print(f"\nthe step loops, the two sides stepped in turn, median of {repeats}"
          + (f"; {' '.join(extra)}" if extra else "") + ":")
    print("| twin | job | loop with it | loop without it | saved | share of the job | "
          "of | same records |")
    print("| --- | --- | ---: | ---: | ---: | ---: | --- | --- |")
    for what, job, on, without, saved, share, of, same in rows:
        print(f"| {what} | {job} | {on:.2f} s | {without:.2f} s | {saved:+.2f} s | "
              f"{share:+.1%} | {of} | {'yes' if same else 'no'} |")


def bench_checks(repeats: int, extra: list[str]) -> None:
    runs = [interleaved(extra, [], checks=True) for _ in range(repeats)]
    checked, bare = (statistics.median(r[i] for r in runs) for i in (0, 1))
    cost = statistics.median(r[0] - r[1] for r in runs)
    print(f"\nthe step loop with the kernels' argument checks and without, stepped in turn, "
          f"median of {repeats}" + (f"; {' '.join(extra)}" if extra else "") + ":")
    print("| job | loop checked | loop unchecked | the checks cost | share of the loop | "
          "same records |")
    print("| --- | ---: | ---: | ---: | ---: | --- |")
    print(f"| {' '.join(extra) or 'defaults'} | {checked:.3f} s | {bare:.3f} s | "
          f"{cost:+.3f} s | {cost / bare:+.2%} | {'yes' if all(r[2] for r in runs) else 'no'} |")
    print("every repeat (checked / unchecked s): "
          + ", ".join(f"{a:.3f}/{b:.3f}" for a, b, _ in runs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="*", metavar="{jobs,steps,checks}",
                        help="whole jobs, the step loops (default both), the argument checks")
    parser.add_argument("--twins", nargs="+", default=list(TWINS), choices=list(TWINS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1, help="untimed jobs first")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for every job (repeatable)")
    args = parser.parse_args(argv)
    args.what = args.what or ["jobs", "steps"]
    sys.path.insert(0, str(ROOT))  # the steps of this checkout's package, as the jobs' are
    if set(args.what) - {"jobs", "steps", "checks"}:
        parser.error(f"what: jobs, steps or checks, not {args.what}")
    jobs = bench_jobs(args.twins, args.repeats, args.set, args.warmup) \
        if "jobs" in args.what else {}
    if "steps" in args.what:
        bench_steps(args.twins, args.repeats, args.set, jobs)
    if "checks" in args.what:
        bench_checks(args.repeats, args.set)


if __name__ == "__main__":
    main()
