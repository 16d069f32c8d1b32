"""Learning curves of control jobs: Figures 4 and 5 (paper section 5), or any control task.
Plots the mean return per episode per agent with 95% bootstrap bands over runs, and prints a
Markdown table of the area under the curve (the mean return over all episodes) and the mean
return over the last episodes (the jobs' config.last_episodes, or --last). A row and a curve
stand for an agent with one value of each key the sweep varies (--group-by names the keys);
every job that no row holds is named under the table, with its status and why.
"""

from __future__ import annotations

import json
import logging
import sys
import textwrap
from pathlib import Path

import numpy as np

from mixfs_torch import drawing
from mixfs_torch.analysis import cli, data, style, summaries, sweeps
from mixfs_torch.analysis.data import SweepError
from mixfs_torch.drawing import is_mountain_car, one_run, task_name

DESCRIPTION = " ".join(__doc__.split())  # one paragraph: its first sentence is the help line
MAZE_TITLE = "Learning curves of the navigation task"  # the curves' title for the maze
log = logging.getLogger(__name__)


def tasks(curves: list[dict]) -> list[dict]:
    """The distinct ``task``s (``metrics["task"]``) of every job of ``curves``, in order."""
    found: dict[str, dict] = {}
    for task in (j.metrics.get("task") for c in curves for j in c["agent"].jobs):
        task = task if isinstance(task, dict) else {}
        found.setdefault(json.dumps(task, sort_keys=True, default=str), task)
    return list(found.values())


def step_limit(task: dict) -> int | None:
    """The Gymnasium steps after which a Mountain Car episode is truncated (a return of
    ``-step_limit``: no goal), None for other tasks."""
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


def learning_curves(settings: list[sweeps.Setting], last: int) -> list[dict]:
    """Per setting (``agent``): ``returns [R, E]`` (``Setting.stack``), and ``auc`` and ``last``
    (over a run's last ``last_n`` episodes, ``last`` or fewer), each ``(mean, lo, hi)``."""
    curves = []
    for agent in settings:
        returns = agent.stack("returns")
        end, last_n = summaries.last_mean(returns, last)
        curves.append({"agent": agent, "label": agent.label, "returns": returns,
                       "auc": summaries.mean_ci(summaries.auc(returns)),
                       "last": summaries.mean_ci(end), "last_n": last_n})
    return curves


def table(curves: list[dict], last: int, keys: list[str] | None = None) -> str:
    """The Markdown table of ``learning_curves``; with ``keys`` (the ``sweep`` verb's) the keys'
    values first and each interval in its mean's cell. Two decimals where returns reach 100."""
    fmt = summaries.number_format(np.concatenate([c["returns"].ravel() for c in curves]),
                                  large=100)
    rows = []
    for c in curves:
        (r, e), fewer = c["returns"].shape, "" if c["last_n"] == last else f" (last {c['last_n']})"
        auc, end = (summaries.interval(*c[k], fmt) for k in ("auc", "last"))
        if keys is None:  # each mean and its interval "[lo, hi]" in cells of their own
            (auc_mean, auc_ci), (end_mean, end_ci) = auc.split(" ", 1), end.split(" ", 1)
            rows.append([c["label"], str(r), str(e), auc_mean, auc_ci, end_mean + fewer, end_ci])
        else:
            rows.append([*(sweeps.format_values(c["agent"].values[k]) for k in keys),
                         c["agent"].name, str(r), auc, end + fewer])
    if keys is None:
        return style.markdown_table(["agent", "runs", "episodes", "AUC mean", "AUC 95% CI",
                                     f"last {last} mean", f"last {last} 95% CI"], rows,
                                    right={1, 2, 3, 5})
    header = [*keys, "label" if "agent" in keys else "agent", "runs", "AUC [95% CI]",
              f"last {last} episodes [95% CI]"]
    return style.markdown_table(header, rows, right={len(keys) + 1})


def draw_returns(ax, curves: list[dict], smooth: int, names: list[str] | None = None,
                 lw: float = 1.5) -> None:
    """The learning curves on ``ax``, each run smoothed over ``smooth`` episodes before the mean
    over runs; legend entries ``names`` (default: label and runs)."""
    names = names or [f"{c['label']} ({len(c['returns'])} runs)" for c in curves]
    for c, name, look in zip(curves, names, style.looks(curves), strict=True):
        x = np.arange(1, c["returns"].shape[1] + 1)
        style.band(ax, x, summaries.moving_average(c["returns"], smooth), look, name, lw=lw)
    ax.set_xlim(1, max(c["returns"].shape[1] for c in curves))
    ax.set_xlabel("episode")
    ax.grid(True, alpha=0.3)


def plot_curves(curves: list[dict], out: Path, title: str, smooth: int) -> None:
    """The learning curves' figure, the legend below; Mountain Car's line of no goal."""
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
    if floor is not None:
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


# --- the value figure ------------------------------------------------------------------------

MAZE_KEYS = ("walls", "start", "goal", "goal_radius")  # what the figure draws of a maze
BOX_KEYS = {"mountain_car": ("low", "high", "action_repeat", "max_steps"),  # what a rollout
            "gym": ("low", "high", "id", "action_repeat")}  # of a box task needs
MOUNTAIN_CAR_ACTIONS = ("push left", "no push", "push right")
ACTION_MARKERS = ("<", "o", ">")  # Mountain Car's actions on the trajectory, as their push points
VALUE_LABEL = r"$\mathrm{max}_a\,Q(x, a)$"


def load_final_state(job: data.Job, run: int = 0):
    """``(theta [A, K], features)`` of one run of ``job``: its Q(x, a) = theta[a] . phi(x)."""
    import torch

    path = job.path / "final_state.pt"
    if not path.is_file():
        raise SweepError(f"{path}: missing; the value figure needs the agents' final state")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # a torn or foreign file: one line, as for a missing one
        raise SweepError(f"{path}: cannot be read ({error})") from error
    missing = {"theta", "centres", "covariances"} - set(state)
    if missing:
        raise SweepError(f"{path}: no {', '.join(sorted(missing))}")
    return one_run(state["theta"], state["centres"], state["covariances"], run)


def value_panels(curves: list[dict]) -> tuple[str, list[tuple], list[str]]:
    """The value figure's kind (``"maze"`` or ``"box"``), ``(curve, task, theta, features)`` of
    each agent's first job's run 0, and a line per agent without a readable final state (the
    others are drawn); checked before anything is drawn."""
    kinds, found, missing = {}, [], []
    for c in curves:
        job = c["agent"].jobs[0]
        task = job.metrics.get("task") if isinstance(job.metrics.get("task"), dict) else {}
        env = task.get("env")
        if env != "maze2d" and env not in BOX_KEYS:
            raise SweepError(f"{job.file}: the task is {env!r}; the value figure draws "
                             "'maze2d', 'mountain_car' and 'gym' tasks")
        lacks = [k for k in BOX_KEYS.get(env, MAZE_KEYS) if k not in task]
        if lacks:
            raise SweepError(f"{job.file}: the task has no {', '.join(lacks)}")
        dims = {2} if env == "maze2d" else {len(task["low"]), len(task["high"])}
        if dims != {2}:
            raise SweepError(
                f"{job.file}: the task {task_name(task)} has a "
                f"{'/'.join(map(str, sorted(dims)))}-D state box; the value figure maps max_a Q "
                "over a 2-D box only (the maze, Mountain Car, a Gymnasium env with 2 "
                "observations): leave out --values for this sweep")
        kinds.setdefault("maze" if env == "maze2d" else "box", job)
        try:
            found.append((c, task, *load_final_state(job)))
        except SweepError as error:
            missing.append(f"{c['label']}: {error}")
    if len(kinds) > 1:
        raise SweepError(f"{kinds['maze'].file} is a maze job and {kinds['box'].file} "
                         "is not: draw the value figure of each task on its own")
    if not found:
        raise SweepError("no agent has a final state to draw: " + "; ".join(missing))
    return next(iter(kinds)), found, missing


def paint_panel(ax, task: dict, panel: drawing.ValuePanel, title: str, color=None) -> None:
    """One agent's value panel (``drawing.value_panel``) on ``ax``: ``max_a Q``, the maze's
    walls and goal or Mountain Car's goal line and pushes, the greedy path, titled ``title``
    and how the path ended (a job's TensorBoard picture: ``drawing.picture``)."""
    import matplotlib.patheffects as pe
    from matplotlib.patches import Circle, Rectangle

    outline = [pe.Stroke(linewidth=3.2, foreground="black"), pe.Normal()]
    maze, car = task.get("env") == "maze2d", panel.goal_line is not None
    low, high = drawing.state_box(task)
    span, x, path = high - low, panel.states, "path" if maze else "trajectory"
    image = ax.imshow(panel.value, origin="lower", extent=(low[0], high[0], low[1], high[1]),
                      cmap="viridis", interpolation="nearest", aspect="equal" if maze else "auto",
                      **dict(zip(("vmin", "vmax"), drawing.colour_range(panel.value), strict=True)))
    ax.figure.colorbar(image, ax=ax, shrink=0.8 if maze else 0.9, pad=0.02, label=VALUE_LABEL)
    if maze:
        for x1, y1, x2, y2 in task["walls"]:
            ax.plot([x1, x2], [y1, y2], color="black", lw=4, solid_capstyle="round")
        ax.add_patch(Circle(task["goal"], task["goal_radius"], facecolor="gold", alpha=0.6,
                            edgecolor="black", lw=1.2, label="goal"))
    if car:
        ax.axvline(panel.goal_line, color="gold", lw=2.2, path_effects=outline,
                   label=f"goal: position {panel.goal_line:g}")
    ax.plot(x[:, 0], x[:, 1], color="white", path_effects=outline, label=f"greedy {path}",
            **({"lw": 1.8, "marker": ".", "ms": 5} if maze else {"lw": 1.6}))
    if car:  # the state at each decision, shaped as its push
        for a, (name, marker) in enumerate(zip(MOUNTAIN_CAR_ACTIONS, ACTION_MARKERS,
                                               strict=True)):
            at = x[:-1][panel.actions == a]
            ax.plot(at[:, 0], at[:, 1], marker=marker, ms=4.5 if a == 1 else 5.5,
                    color="white", mec="black", mew=0.7, ls="none", label=name)
    start = "start" if maze else "start ({:.3g}, {:.3g})".format(*x[0]).replace("-", "−")
    ax.plot(*(task["start"] if maze else x[0]), marker="o", ms=8, color="white", mec="black",
            ls="none", label=start)
    ax.plot(*x[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
            label=f"{path}'s end")
    ax.add_patch(Rectangle(tuple(low), *span, fill=False, edgecolor="black", lw=1.5))
    margin = 0.03 * span  # a path may end on the box's edge, or one sub-step outside the maze
    ax.set_xlim(low[0] - margin[0], high[0] + margin[0])
    ax.set_ylim(low[1] - margin[1], high[1] + margin[1])
    names = ("position", "velocity") if car else ("$x_1$", "$x_2$")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(f"{title}\ngreedy {path}: {panel.how}", fontsize=8.5,
                 **({} if color is None else {"color": color}))


def fit_title(title: str, chars: int) -> str:
    """``title`` in lines of at most ``chars``, broken after its first colon if that is enough."""
    if len(title) <= chars:
        return title
    head, sep, tail = title.partition(": ")
    if sep and max(len(head) + 1, len(tail)) <= chars:
        return f"{head}:\n{tail}"
    return textwrap.fill(title, chars)


def plot_values(values: tuple[str, list[tuple], list[str]], out: Path, title: str,
                grid: int = drawing.GRID, env_factory=None) -> None:
    """The figure of ``value_panels``, a ``paint_panel`` per agent on a ``grid x grid`` map; a
    box task's legend below the panels, where it hides no part of a value map."""
    style.use_agg()
    import matplotlib.pyplot as plt

    kind, found, _ = values
    n = len(found)
    cols = n if n <= 4 else min(4, -(-n // 2))
    rows = -(-n // cols)
    width = 4.6 * cols if kind == "maze" else max(4.6 * cols, 7.0)  # room for the legend
    fig, axes = plt.subplots(rows, cols, layout="constrained", squeeze=False, figsize=(
        width, 4.0 * rows if kind == "maze" else 3.7 * rows + 0.6))
    try:
        colours = [look["color"] for look in style.looks([c for c, *_ in found])]
        for ax, (c, task, theta, features), colour in zip(axes.flat, found, colours,
                                                          strict=False):
            panel = drawing.value_panel(task, theta, features, grid, env_factory)
            paint_panel(ax, task, panel, c["label"], colour)
        for ax in axes.flat[n:]:
            ax.set_visible(False)
        if kind == "maze":
            axes.flat[0].legend(loc="lower left", fontsize=7, framealpha=0.8)
            fig.suptitle(title)
        else:
            fig.legend(*axes.flat[0].get_legend_handles_labels(), loc="outside lower center",
                       ncols=4 if width > 9 else 3, fontsize=8, framealpha=0.8)
            fig.suptitle(fit_title(title, int(11 * width)))  # about 11 characters an inch
        fig.savefig(out, dpi=style.DPI)
    finally:
        plt.close(fig)


# --- the verb --------------------------------------------------------------------------------

def add_arguments(parser) -> None:
    cli.add_dirs(parser, "the control app's jobs (python -m mixfs_torch.control, or .navigate)")
    cli.add_figure(parser, "fig4.png", title="figure title, e.g. \"Fig. 4: map wall\" (default: "
                   f"from the task, \"{MAZE_TITLE}\" for the maze)")
    parser.add_argument("--values", "--maze", type=Path, metavar="PNG", dest="values",
                        help="also draw each agent's value function max_a Q and greedy path "
                             "(run 0) over the task's 2-D state box into this PNG: the maze "
                             "with its walls (--maze is this option's name for the maze), "
                             "Mountain Car from p = -0.5, v = 0 with its goal line, a "
                             "Gymnasium env from reset(seed=0); an agent without a final "
                             "state is named under the table")
    cli.add_episodes(parser)
    cli.add_group_by(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figures")


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    sweep = sweeps.load(args.dirs, sweeps.NAVIGATION, left_out=left_out)
    last = sweeps.last_episodes(sweep.complete(), args.last)
    settings = sweeps.settings(sweep, args.group_by)[1]
    curves = learning_curves(settings, last)
    # before anything is drawn: a task without a value figure fails here
    values = None if args.values is None or args.table_only else value_panels(curves)
    print(table(curves, last))
    sweeps.print_notes(settings, sweep, left_out)
    if values and values[2]:
        print(f"\nNot in the value figure {args.values}:", *(f"- {m}" for m in values[2]),
              sep="\n")
    if args.table_only:
        return
    for out in filter(None, (args.out, args.values)):
        out.parent.mkdir(parents=True, exist_ok=True)
    title = args.title or curves_title(curves)
    plot_curves(curves, args.out, title, args.smooth)
    log.info("wrote %s", args.out)
    if values is not None:
        found = tasks(curves)
        name = title if values[0] == "maze" else args.title or (
            task_name(found[0]) if len(found) == 1 else "the tasks")
        path = "path" if values[0] == "maze" else "trajectory"
        plot_values(values, args.values, f"{name}: value function and greedy {path} of run 0")
        log.info("wrote %s", args.values)


main = cli.alias("navigation")

if __name__ == "__main__":
    sys.exit(main())
