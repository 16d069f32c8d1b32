"""Two runs of the same sweeps, job by job: are the results the same, or inside the intervals?

    python tools/compare_metrics.py BEFORE AFTER          # AUC, RMS within BEFORE's 95% intervals
    python tools/compare_metrics.py BEFORE AFTER --exact  # every number, bit for bit

``BEFORE`` and ``AFTER`` are folders of sweeps (e.g. each ``hydra.sweep.dir`` of the presets
run before and after a change). Jobs are matched by their path below the folder; an override
that only AFTER's command had (say ``kernels=torch``) is dropped from its folder names with
``--ignore kernels=torch``. Only results are compared (``NUMBERS``): a job's ``provenance``
(its commit, versions, start, wall time, host) says how it ran and is left out. Each job gets
one line; the last line counts the problems, and the exit status is 1 where there are any.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

#: what a job's metrics.json says of its results (never its provenance)
NUMBERS = ("returns", "lengths", "auc_mean", "auc_ci95", "runs_kept", "dropped_runs",
           "rms_mean", "rms_ci95", "rms_runs", "status")


def jobs(root: Path, ignore: list[str]) -> dict[str, Path]:
    """``{job's folder below root (the ignored overrides dropped): its metrics.json}``."""
    found = {}
    for path in root.rglob("metrics.json"):
        name = str(path.parent.relative_to(root))
        for override in ignore:
            name = name.replace(f"{override},", "").replace(f",{override}", "")
        found[name] = path
    return found


def compare(before: dict, after: dict, exact: bool) -> tuple[bool, str]:
    """``(fine, what)``: one job's results after against before."""
    if exact:
        changed = [key for key in NUMBERS if before.get(key) != after.get(key)]
        return not changed, "identical" if not changed else f"changed: {', '.join(changed)}"
    if "auc_mean" in before:
        lo, hi = before["auc_ci95"]
        value, inside = after["auc_mean"], lo <= after["auc_mean"] <= hi
        curves = "identical" if before["lengths"] == after["lengths"] else "changed"
        return inside, (f"AUC {before['auc_mean']:.6f} -> {value:.6f} (95% [{lo:.4f}, "
                        f"{hi:.4f}]), curves {curves}")
    lows, highs = before["rms_ci95"]
    outside = sum(not lo <= v <= hi for v, lo, hi in zip(after["rms_mean"], lows, highs,
                                                          strict=True))
    gap = max(abs(a - b) for a, b in zip(before["rms_mean"], after["rms_mean"], strict=True))
    return not outside, (f"RMS at {len(lows)} points: largest change {gap:.3g}, outside the "
                         f"95% interval at {outside}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--exact", action="store_true", help="every number, bit for bit")
    parser.add_argument("--ignore", action="append", default=[], metavar="KEY=VALUE",
                        help="an override in AFTER's folder names only (repeatable)")
    args = parser.parse_args(argv)
    before, after = jobs(args.before, []), jobs(args.after, args.ignore)
    problems = 0
    for name in sorted(before.keys() | after.keys()):
        if name not in before or name not in after:
            print(f"MISSING {name}: only in {'before' if name in before else 'after'}")
            problems += 1
            continue
        fine, what = compare(json.loads(before[name].read_text()),
                             json.loads(after[name].read_text()), args.exact)
        print(f"{'ok ' if fine else 'BAD'} {name}: {what}")
        problems += not fine
    print(f"{len(before)} jobs before, {len(after)} after; problems: {problems}")
    return int(problems > 0)


if __name__ == "__main__":
    sys.exit(main())
