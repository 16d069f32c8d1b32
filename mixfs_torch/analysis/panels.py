"""The value panel painted on a matplotlib axes, for the README's value figures.

A panel (``drawing.ValuePanel``: one run's ``max_a Q`` over a task's 2-D state with one greedy
path) is computed by ``drawing.value_panel``, which uses torch; painting it here needs only
numpy and matplotlib (imported where a panel is painted). The analysis commands' figures paint
it here (``paint_value_panel``); a job's TensorBoard picture shows the same panel, drawn with
Pillow (``drawing.picture``).
"""

from __future__ import annotations

import numpy as np

from mixfs_torch.drawing import ValuePanel, colour_range

MOUNTAIN_CAR_ACTIONS = ("push left", "no push", "push right")
ACTION_MARKERS = ("<", "o", ">")  # Mountain Car's actions on the trajectory, as their push points
VALUE_LABEL = r"$\mathrm{max}_a\,Q(x, a)$"


def outline():
    import matplotlib.patheffects as pe

    return [pe.Stroke(linewidth=3.2, foreground="black"), pe.Normal()]


def paint_maze_panel(ax, maze: dict, panel: ValuePanel, title: str, color=None) -> None:
    """A maze's panel on ``ax``: the value map over the area, the walls, the goal, the greedy
    path from the start, titled ``title`` and how the path ended."""
    from matplotlib.patches import Circle, Rectangle

    b = float(maze.get("bound", 1.0))
    path = panel.states
    vmin, vmax = colour_range(panel.value)
    image = ax.imshow(panel.value, origin="lower", extent=(-b, b, -b, b), cmap="viridis",
                      vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.figure.colorbar(image, ax=ax, shrink=0.8, pad=0.02, label=VALUE_LABEL)
    for x1, y1, x2, y2 in maze["walls"]:
        ax.plot([x1, x2], [y1, y2], color="black", lw=4, solid_capstyle="round")
    ax.add_patch(Circle(maze["goal"], maze["goal_radius"], facecolor="gold", alpha=0.6,
                        edgecolor="black", lw=1.2, label="goal"))
    ax.plot(path[:, 0], path[:, 1], color="white", lw=1.8, marker=".", ms=5,
            path_effects=outline(), label="greedy path")
    ax.plot(*maze["start"], marker="o", ms=8, color="white", mec="black", ls="none",
            label="start")
    ax.plot(*path[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
            label="path's end")
    ax.add_patch(Rectangle((-b, -b), 2 * b, 2 * b, fill=False, edgecolor="black", lw=1.5))
    margin = 0.06 * b  # a path that leaves the area ends one sub-step outside it
    ax.set_xlim(-b - margin, b + margin)
    ax.set_ylim(-b - margin, b + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    shade = {} if color is None else {"color": color}  # None: matplotlib's title colour
    ax.set_title(f"{title}\ngreedy path: {panel.how}", fontsize=8.5, **shade)


def paint_box_panel(ax, task: dict, panel: ValuePanel, title: str, color=None) -> None:
    """The panel of a task with a 2-D state box ``[low, high]`` on ``ax``: the value map over
    the box and the greedy trajectory, titled ``title`` and how it ended; Mountain Car's goal
    line (``panel.goal_line``), its pushes marked."""
    from matplotlib.patches import Rectangle

    low, high = (np.asarray(task[k], dtype=np.float64) for k in ("low", "high"))
    mountain_car = panel.goal_line is not None
    vmin, vmax = colour_range(panel.value)
    image = ax.imshow(panel.value, origin="lower", extent=(low[0], high[0], low[1], high[1]),
                      cmap="viridis", vmin=vmin, vmax=vmax, interpolation="nearest",
                      aspect="auto")
    ax.figure.colorbar(image, ax=ax, shrink=0.9, pad=0.02, label=VALUE_LABEL)
    if mountain_car:
        ax.axvline(panel.goal_line, color="gold", lw=2.2, path_effects=outline(),
                   label=f"goal: position {panel.goal_line:g}")
    x = panel.states
    ax.plot(x[:, 0], x[:, 1], color="white", lw=1.6, path_effects=outline(),
            label="greedy trajectory")
    if mountain_car:  # the state at each decision, shaped as its push
        for a, (name, marker) in enumerate(zip(MOUNTAIN_CAR_ACTIONS, ACTION_MARKERS,
                                               strict=True)):
            at = x[:-1][panel.actions == a]
            ax.plot(at[:, 0], at[:, 1], marker=marker, ms=4.5 if a == 1 else 5.5,
                    color="white", mec="black", mew=0.7, ls="none", label=name)
    ax.plot(*x[0], marker="o", ms=8, color="white", mec="black", ls="none",
            label="start ({:.3g}, {:.3g})".format(*x[0]).replace("-", "−"))
    ax.plot(*x[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
            label="trajectory's end")
    span = high - low
    ax.add_patch(Rectangle(tuple(low), *span, fill=False, edgecolor="black", lw=1.5))
    margin = 0.03 * span  # the end of a trajectory may lie on the box's edge
    ax.set_xlim(low[0] - margin[0], high[0] + margin[0])
    ax.set_ylim(low[1] - margin[1], high[1] + margin[1])
    names = ("position", "velocity") if mountain_car else ("$x_1$", "$x_2$")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    shade = {} if color is None else {"color": color}  # None: matplotlib's title colour
    ax.set_title(f"{title}\ngreedy trajectory: {panel.how}", fontsize=8.5, **shade)


def paint_value_panel(ax, task: dict, panel: ValuePanel, title: str, color=None) -> None:
    """The panel of ``task`` (a maze's, or a 2-D box's) on ``ax``."""
    paint = paint_maze_panel if task.get("env") == "maze2d" else paint_box_panel
    paint(ax, task, panel, title, color)

