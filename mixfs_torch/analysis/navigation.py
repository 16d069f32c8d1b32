"""Figs. 4 and 5: learning curves of the 2-D navigation task (paper section 5), and of any
other control task (Mountain Car, a Gymnasium env).

    python -m mixfs_torch.analysis.navigation outputs/multirun/fig4 --out outputs/fig4.png \\
        --maze outputs/maze_fig4.png
    python -m mixfs_torch.analysis.navigation outputs/multirun/mountain_car \\
        --out mountain_car.png --values mountain_car_values.png

Plots the mean return per episode over runs per agent with its 95% percentile-bootstrap band and
prints a Markdown table of the area under the curve (the mean return over all episodes) and the
mean return over the last episodes (the jobs' ``config.last_episodes``, or ``--last``), each with
its interval. ``--values`` (``--maze``, its name for the maze) also draws, per agent, run 0's
value function ``max_a Q(x, a)`` over the task's state box and its greedy path from a start
state: in the maze from the maze's start, on Mountain Car from ``p = -0.5, v = 0``, in a
Gymnasium env from its ``reset(seed=0)``; the task's state box must be 2-D. A curve and a row
stand for a setting: an agent with one value of each key the sweep varies (``--group-by`` names
the keys; ``sweeps.settings``), its runs the distinct seeds and run indices of its jobs. Every
job that no row holds (stopped, failed, unreadable, ...) is named under the table.
"""

from __future__ import annotations

import argparse
import json
import logging
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mixfs_torch import drawing
from mixfs_torch.analysis import panels, style, sweeps
from mixfs_torch.drawing import is_mountain_car, one_run, task_name

if TYPE_CHECKING:
    from mixfs_torch.analysis import data

log = logging.getLogger(__name__)

# --- what the jobs ran on ---------------------------------------------------------------------

MAZE_TITLE = "Learning curves of the navigation task"  # the curves' title for the maze
def tasks(curves: list[dict]) -> list[dict]:
    """The distinct ``task``s (``metrics["task"]``) of every job of ``curves``, in order."""
    found: dict[str, dict] = {}
    for c in curves:
        for job in c["agent"].jobs:
            task = job.metrics.get("task")
            task = task if isinstance(task, dict) else {}
            found.setdefault(json.dumps(task, sort_keys=True, default=str), task)
    return list(found.values())


def step_limit(task: dict) -> int | None:
    """The Gymnasium steps after which a Mountain Car episode is truncated, None for other
    tasks (a return of ``-step_limit`` is an episode that never reached the goal)."""
    if not is_mountain_car(task):
        return None
    if task.get("env") == "mountain_car":
        return task.get("max_steps")
    import gymnasium

    limit = (task.get("kwargs") or {}).get("max_episode_steps")
    return limit if limit is not None else gymnasium.spec(task["id"]).max_episode_steps


def curves_title(curves: list[dict]) -> str:
    """The curves' default title: the maze's (``MAZE_TITLE``) or the task's name."""
    found = tasks(curves)
    if all(t.get("env") == "maze2d" for t in found):
        return MAZE_TITLE
    return f"Learning curves on {task_name(found[0])}" if len(found) == 1 else "Learning curves"


def return_format(curves: list[dict]) -> str:
    """Four decimals; two where returns reach 100 in size (Mountain Car counts whole Gymnasium
    steps, -200 to about -100, and four decimals would only add noise)."""
    largest = max(float(np.abs(c["returns"]).max()) for c in curves)
    return "{:.4f}" if largest < 100 else "{:.2f}"


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over up to ``n`` episodes along the last axis (shorter at the start)."""
    if n <= 1:
        return x
    c = np.cumsum(x, axis=-1)
    c[..., n:] = c[..., n:] - c[..., :-n]
    return c / np.minimum(np.arange(1, x.shape[-1] + 1), n)


def learning_curves(settings: list[sweeps.Setting], last: int) -> list[dict]:
    """Per setting: the setting (``agent``), ``returns [R, E]`` (a row per distinct seed and run
    index: ``Setting.table``) and the table's summaries, each ``(mean, lo, hi)`` over runs:
    ``auc`` (a run's mean return over all episodes) and ``last`` (over its last ``last``
    episodes, or all of them if it has fewer: ``last_n``)."""
    curves = []
    for agent in settings:
        returns = agent.stack("returns")
        last_n = min(last, returns.shape[1])
        curves.append({"agent": agent, "label": agent.label, "returns": returns,
                       "auc": style.mean_ci(returns.mean(axis=1)),
                       "last": style.mean_ci(returns[:, -last_n:].mean(axis=1)),
                       "last_n": last_n})
    return curves


def table(curves: list[dict], last: int) -> str:
    header = ["agent", "runs", "episodes", "AUC mean", "AUC 95% CI",
              f"last {last} mean", f"last {last} 95% CI"]
    fmt = return_format(curves)
    rows = []
    for c in curves:
        r, e = c["returns"].shape
        (auc, auc_lo, auc_hi), (end, end_lo, end_hi) = c["auc"], c["last"]
        rows.append([c["label"], str(r), str(e),
                     fmt.format(auc), f"[{fmt.format(auc_lo)}, {fmt.format(auc_hi)}]",
                     fmt.format(end)
                     + ("" if c["last_n"] == last else f" (last {c['last_n']})"),
                     f"[{fmt.format(end_lo)}, {fmt.format(end_hi)}]"])
    return style.markdown_table(header, rows, right={1, 2, 3, 5})


def draw_returns(ax, curves: list[dict], smooth: int, names: list[str] | None = None,
                 lw: float = 1.5) -> None:
    """The learning curves on ``ax``, each run smoothed over ``smooth`` episodes before the mean
    over runs, with their legend entries ``names`` (default: label and runs)."""
    names = names or [f"{c['label']} ({len(c['returns'])} runs)" for c in curves]
    for c, name in zip(curves, names, strict=True):
        e = c["returns"].shape[1]
        style.band(ax, np.arange(1, e + 1), moving_average(c["returns"], smooth),
                   c["agent"].look, name, lw=lw)
    ax.set_xlim(1, max(c["returns"].shape[1] for c in curves))
    ax.set_xlabel("episode")
    ax.grid(True, alpha=0.3)


def plot_curves(curves: list[dict], out: Path, title: str, smooth: int) -> None:
    style.use_agg()
    import matplotlib.pyplot as plt

    found = tasks(curves)
    mountain_car = all(map(is_mountain_car, found))
    limits = {step_limit(t) for t in found} if mountain_car else set()
    floor = limits.pop() if len(limits) == 1 and None not in limits else None
    floor_label = "" if floor is None else f"−{floor}: no goal within {floor} steps"
    longest = max(len(floor_label), *(len(c["label"]) for c in curves))
    entries = len(curves) + (floor is not None)
    ncols = min(entries, 3 if longest <= 18 else 2 if longest <= 34 else 1)
    legend_rows = -(-entries // ncols) + (2 if smooth > 1 else 1)  # entries and title
    fig, ax = plt.subplots(figsize=(7.2, 4.3 + 0.25 * legend_rows), layout="constrained")
    draw_returns(ax, curves, smooth)
    if floor is not None:  # where a curve sits when no run reached the goal
        ax.axhline(-floor, color="0.35", ls=":", lw=1.2, label=floor_label)
    ax.set_ylabel("return per episode = −(Gymnasium steps)" if mountain_car
                  else "return per episode")
    ax.set_title(title)
    legend_title = style.BAND_TITLE
    if smooth > 1:
        legend_title += f"\neach run a moving average over its last {smooth} episodes"
    # below the axes: a learning curve fills its panel somewhere, whatever the agents did
    fig.legend(title=legend_title, loc="outside lower center", ncols=ncols, fontsize=9,
               title_fontsize=9)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


# --- the maze figure -------------------------------------------------------------------------

def load_final_state(job: data.Job, run: int = 0):
    """``(theta [A, K], features)`` of one run of ``job``: its Q(x, a) = theta[a] . phi(x)."""
    import torch

    path = job.path / "final_state.pt"
    if not path.is_file():
        raise sweeps.SweepError(f"{path}: missing; the value figure needs the agents' final state")
    state = torch.load(path, weights_only=True)
    missing = {"theta", "centres", "covariances"} - set(state)
    if missing:
        raise sweeps.SweepError(f"{path}: no {', '.join(sorted(missing))}")
    return one_run(state["theta"], state["centres"], state["covariances"], run)


MAZE_KEYS = ("walls", "start", "goal", "goal_radius")  # what the figure draws from ``task``


def maze_task(job: data.Job) -> dict:
    """The job's task (``metrics["task"]``), which must be a maze: its walls, start, goal and
    every constant of the environment."""
    task = job.metrics.get("task")
    if not isinstance(task, dict):
        raise sweeps.SweepError(f"{job.file}: no 'task'")
    if task.get("env") != "maze2d":
        raise sweeps.SweepError(f"{job.file}: the task is {task.get('env')!r}; the maze figure "
                                "draws 'maze2d' tasks only")
    missing = [k for k in MAZE_KEYS if k not in task]
    if missing:
        raise sweeps.SweepError(f"{job.file}: the task has no {', '.join(missing)}")
    return task


def draw_maze_panel(ax, maze: dict, theta, features, title: str, grid: int = 101,
                    env_factory=None, color=None) -> None:
    """One agent's maze panel on ``ax``: ``max_a Q`` of one run (``theta [A, K]``, ``features``
    of one run) on a ``grid x grid`` map of the area, the walls, the goal and the greedy path
    from the start (``drawing.greedy_trajectory``), titled ``title`` and how the path ended."""
    panel = drawing.maze_panel(maze, theta, features, grid, env_factory)
    panels.paint_maze_panel(ax, maze, panel, title, color)


def plot_maze(curves: list[dict], out: Path, title: str, grid: int = 101,
              env_factory=None) -> None:
    """One panel per agent (``draw_maze_panel``): run 0's ``max_a Q`` on a ``grid x grid`` map,
    the maze, its path."""
    style.use_agg()
    import matplotlib.pyplot as plt

    panels = []
    for c in curves:
        job = c["agent"].jobs[0]
        panels.append((c, maze_task(job), *load_final_state(job)))

    n = len(panels)
    cols = n if n <= 4 else min(4, -(-n // 2))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.0 * rows), layout="constrained",
                             squeeze=False)
    try:
        for ax, (c, maze, theta, features) in zip(axes.flat, panels, strict=False):
            draw_maze_panel(ax, maze, theta, features, c["label"], grid, env_factory,
                            color=c["agent"].look["color"])
        for ax in axes.flat[n:]:
            ax.set_visible(False)
        axes.flat[0].legend(loc="lower left", fontsize=7, framealpha=0.8)
        fig.suptitle(title)
        fig.savefig(out, dpi=style.DPI)
    finally:
        plt.close(fig)


# --- the value figure of any task with a 2-D state box ---------------------------------------

def box_task(job: data.Job) -> dict:
    """The job's task, which must be one the value figure can roll out (``mountain_car``,
    ``gym``) on a 2-D state box ``[low, high]``."""
    task = job.metrics.get("task")
    if not isinstance(task, dict):
        raise sweeps.SweepError(f"{job.file}: no 'task'")
    env = task.get("env")
    if env not in ("mountain_car", "gym"):
        raise sweeps.SweepError(f"{job.file}: the task is {env!r}; the value figure draws "
                                "'maze2d', 'mountain_car' and 'gym' tasks")
    need = ("action_repeat", "max_steps") if env == "mountain_car" else ("id", "action_repeat")
    missing = [k for k in ("low", "high", *need) if k not in task]
    if missing:
        raise sweeps.SweepError(f"{job.file}: the task has no {', '.join(missing)}")
    dims = {len(task["low"]), len(task["high"])}
    if dims != {2}:
        raise sweeps.SweepError(
            f"{job.file}: the task {task_name(task)} has a {'/'.join(map(str, sorted(dims)))}-D "
            "state box; the value figure maps max_a Q over a 2-D box only (the maze, Mountain "
            "Car, a Gymnasium env with 2 observations): leave out --values for this sweep")
    return task


def value_figure(curves: list[dict]) -> str:
    """Which value figure the agents' tasks get: ``"maze"`` (``plot_maze``) or ``"box"``
    (``plot_box_values``); fails, naming the file, where a task has neither (checked before
    anything is drawn)."""
    kinds = {}
    for c in curves:
        job = c["agent"].jobs[0]
        if (job.metrics.get("task") or {}).get("env") == "maze2d":
            maze_task(job)
            kinds.setdefault("maze", job)
        else:
            box_task(job)
            kinds.setdefault("box", job)
    if len(kinds) > 1:
        raise sweeps.SweepError(f"{kinds['maze'].file} is a maze job and {kinds['box'].file} "
                                "is not: draw the value figure of each task on its own")
    return next(iter(kinds))


def fit_title(title: str, chars: int) -> str:
    """``title`` in lines of at most ``chars`` characters, broken after its first colon where
    that is enough."""
    if len(title) <= chars:
        return title
    head, sep, tail = title.partition(": ")
    if sep and max(len(head) + 1, len(tail)) <= chars:
        return f"{head}:\n{tail}"
    return textwrap.fill(title, chars)


def draw_box_panel(ax, task: dict, theta, features, title: str, grid: int = 101,
                   env_factory=None, color=None) -> None:
    """One agent's panel of a task with a 2-D state box (``box_task``) on ``ax``: ``max_a Q`` of
    one run (``theta [A, K]``, ``features`` of one run) on a ``grid x grid`` map of the box and
    its greedy trajectory (``drawing.greedy_trajectory``), titled ``title`` and how the
    trajectory ended; Mountain Car's goal line ``p = 0.5``, its pushes marked."""
    panel = drawing.box_panel(task, theta, features, grid, env_factory)
    panels.paint_box_panel(ax, task, panel, title, color)


def draw_value_panel(ax, task: dict, theta, features, title: str, grid: int = 101,
                     env_factory=None, color=None) -> None:
    """One agent's panel of the value figure on ``ax``, whatever its task: one run's
    ``max_a Q(x, a) = theta[a] . phi(x)`` (``theta [A, K]``, ``features`` an NGnet of that run
    alone: ``one_run``) over the task's 2-D state (``task``: ``metrics["task"]``, the task's
    ``settings()``), with the maze's walls and goal (``draw_maze_panel``) or a box's goal line
    (``draw_box_panel``) and one greedy path, titled ``title`` (in ``color``) and how the path
    ended. The README's value figures (``plot_maze``, ``plot_box_values``) are these panels;
    the job's TensorBoard picture (``experiments.images``) shows the same panel, drawn with
    Pillow (``drawing.picture``)."""
    draw = draw_maze_panel if task.get("env") == "maze2d" else draw_box_panel
    draw(ax, task, theta, features, title, grid, env_factory, color)


def plot_box_values(curves: list[dict], out: Path, title: str, grid: int = 101,
                    env_factory=None) -> None:
    """One panel per agent (``draw_box_panel``): run 0's ``max_a Q`` on a ``grid x grid`` map
    of the task's state box and its greedy trajectory; Mountain Car's goal line ``p = 0.5``,
    its pushes marked."""
    style.use_agg()
    import matplotlib.pyplot as plt

    panels = []
    for c in curves:
        job = c["agent"].jobs[0]
        panels.append((c, box_task(job), *load_final_state(job)))

    n = len(panels)
    cols = n if n <= 4 else min(4, -(-n // 2))
    rows = -(-n // cols)
    width = max(4.6 * cols, 7.0)  # one panel still needs room for the legend and the title
    fig, axes = plt.subplots(rows, cols, figsize=(width, 3.7 * rows + 0.6),
                             layout="constrained", squeeze=False)
    try:
        for ax, (c, task, theta, features) in zip(axes.flat, panels, strict=False):
            draw_box_panel(ax, task, theta, features, c["label"], grid, env_factory,
                           color=c["agent"].look["color"])
        for ax in axes.flat[n:]:
            ax.set_visible(False)
        # below the panels: a value map fills its panel, and a legend would hide part of it
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=4 if width > 9 else 3,
                   fontsize=8, framealpha=0.8)
        fig.suptitle(fit_title(title, int(11 * width)))  # about 11 characters an inch
        fig.savefig(out, dpi=style.DPI)
    finally:
        plt.close(fig)


def plot_values(curves: list[dict], out: Path, title: str, grid: int = 101,
                env_factory=None) -> None:
    """The value figure of the agents' task: ``plot_maze`` for the maze, ``plot_box_values``
    for any other task with a 2-D state box (``value_figure``)."""
    draw = plot_maze if value_figure(curves) == "maze" else plot_box_values
    draw(curves, out, title, grid=grid, env_factory=env_factory)


def add_episode_options(parser: argparse.ArgumentParser) -> None:
    """``--smooth N`` and ``--last N``, which every tool that draws learning curves takes."""
    parser.add_argument("--smooth", type=int, default=0, metavar="N",
                        help="show a trailing moving average over N episodes of each learning "
                             "curve (default: off; the table is never smoothed)")
    parser.add_argument("--last", type=int, metavar="N",
                        help="episodes at the end that the table's 'last episodes' numbers "
                             "average (default: the jobs' config.last_episodes)")


def check_episode_options(parser: argparse.ArgumentParser,
                          args: argparse.Namespace) -> argparse.Namespace:
    if args.smooth < 0:
        parser.error(f"--smooth must be >= 0, got {args.smooth}")
    if args.last is not None and args.last < 1:
        parser.error(f"--last must be >= 1, got {args.last}")
    return args


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.navigation",
        description="Figs. 4 and 5 (paper section 5), or any control task: mean return per "
                    "episode per agent with 95% bootstrap bands over runs; prints a Markdown "
                    "table of the area under the curve and the mean return over the last "
                    "episodes (the jobs' config.last_episodes, or --last).")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories of the control app's jobs "
                             "(python -m mixfs_torch.control, or .navigate), or job "
                             "directories")
    parser.add_argument("--out", type=Path, default=Path("fig4.png"),
                        help="PNG of the learning curves (default: %(default)s)")
    parser.add_argument("--title",
                        help="figure title, e.g. \"Fig. 4: map wall\" (default: from the task, "
                             f"\"{MAZE_TITLE}\" for the maze)")
    parser.add_argument("--values", "--maze", type=Path, metavar="PNG", dest="values",
                        help="also draw each agent's value function max_a Q and greedy path "
                             "(run 0) over the task's 2-D state box into this PNG: the maze "
                             "with its walls (--maze is this option's name for the maze), "
                             "Mountain Car from p = -0.5, v = 0 with its goal line, a "
                             "Gymnasium env from reset(seed=0)")
    add_episode_options(parser)
    sweeps.add_group_by_option(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figures")
    args = check_episode_options(parser, parser.parse_args(argv))
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        sweep = sweeps.load(args.dirs, sweeps.NAVIGATION, left_out=left_out)
        last = sweeps.last_episodes(sweep.complete(), args.last)
        settings = sweeps.settings(sweep, args.group_by)[1]
        curves = learning_curves(settings, last)
        # before anything is drawn: a task without a value figure fails here
        kind = None if args.values is None or args.table_only else value_figure(curves)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    print(table(curves, last))
    averaged = sweeps.averaged_lines(settings, sweep)
    if averaged:
        print()
        print(sweeps.averaged_text(averaged))
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if args.table_only:
        return
    for out in (args.out, args.values):
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
    title = args.title or curves_title(curves)
    plot_curves(curves, args.out, title, args.smooth)
    log.info("wrote %s", args.out)
    if args.values is not None:
        if kind == "maze":
            values_title = f"{title}: value function and greedy path of run 0"
        else:
            found = tasks(curves)
            name = args.title or (task_name(found[0]) if len(found) == 1 else "the tasks")
            values_title = f"{name}: value function and greedy trajectory of run 0"
        try:
            plot_values(curves, args.values, values_title)
        except sweeps.SweepError as e:
            sweeps.refuse(parser, e)
        log.info("wrote %s", args.values)


if __name__ == "__main__":
    main()
