"""What a job's picture costs to draw: ``drawing.picture`` against the drawing it replaced
(``experiments/raster.py`` of an earlier commit, read from git), in the same process.

    python tools/bench_pictures.py                  # against the commit named by BEFORE
    python tools/bench_pictures.py --before REV --repeats 15 --number 20

Each panel (the maze's value panel with a 60-step path, Mountain Car's with 50 decisions, the
maze's error panel: 101 x 101 maps, as a job's) is drawn ``number`` times by each drawing in
turn, ``repeats`` rounds, the two alternating within a round; the table gives each one's median
over the rounds of the time per picture. The earlier drawing laid its frame out at a task's
first picture and redrew only what changed after it: ``before, redrawn`` is a picture on a
frame already laid out (what a job's later pictures cost), ``before, laid out`` one with its
frame (a job's first). Neither includes computing the panel or encoding the PNG.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BEFORE = "de06dad"  # the last commit with experiments/raster.py
OLD = "mixfs_torch/experiments/raster.py"

MAZE = {"env": "maze2d", "bound": 1.0, "walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1],
        "goal": [0.75, 0.0], "goal_radius": 0.1}
CAR = {"env": "mountain_car", "low": [-1.2, -0.07], "high": [0.6, 0.07], "action_repeat": 4,
       "max_steps": 200}


def earlier_drawing(rev: str) -> types.ModuleType:
    """``experiments/raster.py`` as it was at ``rev``, as a module of its own."""
    text = subprocess.run(["git", "show", f"{rev}:{OLD}"], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout
    # its panels came from the analysis then; they live in mixfs_torch.drawing now
    text = text.replace("from mixfs_torch.analysis.panels import ValuePanel, colour_range",
                        "from mixfs_torch.drawing import ValuePanel, colour_range")
    module = types.ModuleType("raster_before")
    sys.modules[module.__name__] = module  # its dataclasses look their module up
    exec(compile(text, f"{rev}:{OLD}", "exec"), module.__dict__)
    return module


def panels():
    """``(name, task, panel, bar)`` of each benchmarked picture."""
    from mixfs_torch import drawing

    rng = np.random.default_rng(0)
    ramp = np.add.outer(np.linspace(-1, 1, 101), np.linspace(0, 0.5, 101))
    value = ramp + 0.05 * rng.standard_normal((101, 101))
    steps = np.cumsum(0.05 * rng.standard_normal((60, 2)), axis=0)
    path = np.clip(np.array(MAZE["start"]) + np.vstack([[0, 0], steps]), -1.0, 1.0)
    car = np.array([-0.5, 0.0]) + np.cumsum(np.vstack([[0, 0], rng.standard_normal((50, 2))])
                                            * [0.02, 0.002], axis=0)
    actions = rng.integers(0, 3, 50)
    return [
        ("maze, value", MAZE, drawing.ValuePanel(value, path, "no goal within 60 actions"),
         drawing.VALUE_NAME),
        ("Mountain Car, value", CAR, drawing.ValuePanel(
            -50 * value, car, "truncated after 200 Gymnasium steps", actions, 0.5),
         drawing.VALUE_NAME),
        ("maze, error", MAZE, drawing.ValuePanel(value, None, "matrix error 0.3242"),
         drawing.ERROR_NAME),
    ]


def per_picture(draw, number: int) -> float:
    start = time.perf_counter()
    for _ in range(number):
        draw()
    return (time.perf_counter() - start) / number


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", default=BEFORE, metavar="REV",
                        help="the commit whose raster.py is the earlier drawing "
                             "(default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=15, help="rounds (default: %(default)s)")
    parser.add_argument("--number", type=int, default=20,
                        help="pictures per drawing and round (default: %(default)s)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from mixfs_torch import drawing

    old = earlier_drawing(args.before)
    print(f"one picture, median of {args.repeats} rounds of {args.number}, the drawings "
          f"alternating (before: {OLD} at {args.before}):")
    print("| picture | size before | size now | before, laid out | before, redrawn | now | "
          "now / redrawn |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: |")
    for name, task, panel, bar in panels():
        label = old.VALUE_LABEL if bar == drawing.VALUE_NAME else (("error", False),)
        frame = old.Frame(task, bar_label=label)
        before = frame.draw(panel, name)
        now = drawing.picture(task, panel, name, bar)
        draws = {"laid out": lambda t=task, p=panel, n=name, b=label:
                 old.Frame(t, bar_label=b).draw(p, n),
                 "redrawn": lambda f=frame, p=panel, n=name: f.draw(p, n),
                 "now": lambda t=task, p=panel, n=name, b=bar: drawing.picture(t, p, n, b)}
        times: dict[str, list[float]] = {k: [] for k in draws}
        for _ in range(args.repeats):
            for key, draw in draws.items():
                times[key].append(per_picture(draw, args.number))
        laid, redrawn, new = (1e3 * statistics.median(times[k]) for k in times)
        print(f"| {name} | {before.shape[1]} x {before.shape[0]} | {now.shape[1]} x "
              f"{now.shape[0]} | {laid:.2f} ms | {redrawn:.2f} ms | {new:.2f} ms | "
              f"{new / redrawn:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
