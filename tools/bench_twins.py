"""What each compiled twin saves: whole jobs with it and with it switched off, alternating.

    python tools/bench_twins.py                        # every twin below, 3 repeats
    python tools/bench_twins.py --twins fused --repeats 5

A twin is switched off alone: after the job's kernels are attached, the part that holds it gets
``kernels = None`` and runs its torch code (the definition) while everything else stays
compiled. Each job is a whole process as ``make run`` starts it (start-up, TensorBoard and the
pictures included); the jobs of one repeat alternate, their order turned each repeat, so that
the sides see the same machine. Printed per twin: the medians with and without it, the time it
saves as a share of the job with it, the child processes' CPU time the same way, and whether
the job's ``metrics.json`` came out the same.
"""

from __future__ import annotations

import argparse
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
#: rollout, "" the rollout itself; "writer": TensorBoard's checksum)
TWINS = {
    "records": ([], "Kernels.record (Rollout.step's bookkeeping)", [""]),
    "maze": ([], "Kernels.maze_step (BatchedMaze2D.step)", ["task"]),
    "crc": ([], "Kernels.masked_crc32c (TensorBoard's checksum)", ["writer"]),
    "fused": ([], "Kernels.dyna_learn against its compiled parts one by one", ["agent"]),
    "random_backups": (["agent=dyna_random_mixfs"], "Kernels.random_backups (DynaRandom.plan)",
                       ["agent.planner"]),
    "mixfs3": (["agent=dyna_mixfs3"], "Kernels.mixfs_update and mixfs_refresh (MixFS3)",
               ["agent.model"]),
}

#: the child: the navigate app as ``python -m mixfs_torch.navigate``, with parts switched off
CHILD = """
import runpy, sys
from mixfs_torch.experiments import control
off = {off!r}
build, writer, job_kernels = control.rollout_from_config, control.Writer, []

def switched(*args, **kwargs):
    rollout = build(*args, **kwargs)
    job_kernels.append(rollout.kernels)
    for path in off:
        if path == "writer":
            continue
        part = rollout
        for name in filter(None, path.split(".")):
            part = getattr(part, name)
        part.kernels = None
    return rollout

def writer_of_job(*args, kernels=None, **kwargs):  # the job's kernels, whatever the rollout's
    return writer(*args, kernels=None if "writer" in off else job_kernels[0], **kwargs)

control.rollout_from_config, control.Writer = switched, writer_of_job
sys.argv = ["mixfs_torch.navigate", *{overrides!r}]
runpy.run_module("mixfs_torch.navigate", run_name="__main__", alter_sys=True)
"""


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--twins", nargs="+", default=list(TWINS), choices=list(TWINS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1, help="untimed jobs first")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for every job (repeatable)")
    args = parser.parse_args(argv)
    # the jobs: each distinct job with everything compiled, and each twin's job without it
    sides = {}
    for name in args.twins:
        overrides, _, off = TWINS[name]
        job = tuple([*overrides, *args.set])
        sides.setdefault((job, ()), None)
        sides[job, tuple(off)] = None
    order = list(sides)
    samples: dict[tuple, list[tuple[float, float]]] = {side: [] for side in order}
    metrics: dict[tuple, dict] = {}
    for _ in range(args.warmup):  # the caches: files, the compiled library
        run_job([*args.set], [])
    for repeat in range(args.repeats):
        turn = order[repeat % len(order):] + order[:repeat % len(order)]
        for side in turn if repeat % 2 == 0 else turn[::-1]:
            wall, cpu, result = run_job(list(side[0]), list(side[1]))
            samples[side].append((wall, cpu))
            metrics.setdefault(side, result)
    print(f"whole jobs, median of {args.repeats} (start-up included), alternating"
          + (f"; {' '.join(args.set)}" if args.set else "") + ":")
    print("| twin | job | with it | without it | saved | share | CPU with | CPU without | "
          "CPU share | same metrics.json |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name in args.twins:
        overrides, what, off = TWINS[name]
        job = tuple([*overrides, *args.set])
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


if __name__ == "__main__":
    main()
