"""Time the check of a whole sweep before its first job (``--check -m``), as a user runs it.

    python tools/bench_sweep_check.py [--jobs 2000] [--repeats 3]

The grid is ``th2`` over ``--jobs`` values from 0 to 2 by ``2 / jobs``: the half above 1 is
refused (``th2`` is a number in [0, 1]), so the check goes through every job and refuses the
sweep. Prints each run's wall time (the process's, torch's import and Hydra's start included),
the median, and the check's own time per job that the process reports is not: the wall time
less that of a one-job check, divided by the jobs.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


def check(jobs: int) -> tuple[float, int, str]:
    """One ``--check -m`` over ``jobs`` values of ``th2``: wall seconds, exit status, the
    refusal's heading."""
    grid = f"th2=range(0,2,{2 / jobs!r})" if jobs > 1 else "th2=0.5"
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mixfs_torch.navigate", "--check", "-m", grid],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - start
    said = (done.stderr or done.stdout).strip().splitlines()
    return seconds, done.returncode, said[0] if said else ""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    one, whole = [], []
    for _ in range(args.repeats):  # alternated, so that the machine's drift meets both
        one.append(check(1)[0])
        seconds, code, heading = check(args.jobs)
        whole.append(seconds)
        print(f"{args.jobs} jobs: {seconds:.1f} s (exit {code}: {heading}); one job: "
              f"{one[-1]:.1f} s")
    base, total = statistics.median(one), statistics.median(whole)
    print(f"median: {total:.1f} s for {args.jobs} jobs, {base:.1f} s for one; "
          f"{1000 * (total - base) / (args.jobs - 1):.1f} ms per further job")


if __name__ == "__main__":
    main()
