"""The value panel's drawing: what ``navigation`` has computed (``ValuePanel``), on a matplotlib
axes.

A value panel is one run's ``max_a Q`` over a task's 2-D state with one greedy path; computing
it needs the learner (``navigation.value_panel``, which uses torch), drawing it needs only numpy
and matplotlib. This module is the second half, kept apart so that a process that only draws
(``experiments.painter``, the helper that draws a job's TensorBoard pictures) never imports
torch. The README's value figures and the job's pictures are drawn here.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

MOUNTAIN_CAR_ACTIONS = ("push left", "no push", "push right")
ACTION_MARKERS = ("<", "o", ">")  # Mountain Car's actions on the trajectory, as their push points
VALUE_LABEL = r"$\mathrm{max}_a\,Q(x, a)$"


@dataclass
class ValuePanel:
    """One run's value panel, computed: ``value [grid, grid]`` (``max_a Q``, row ``i`` at the
    ``i``-th ``x2``, ``imshow(origin="lower")``'s order), the greedy path's states ``[T + 1, D]``,
    how it ended (``how``), and for a box task its actions ``[T]`` and Mountain Car's goal
    position (``goal_line``; None elsewhere)."""

    value: np.ndarray
    states: np.ndarray
    how: str
    actions: np.ndarray | None = None
    goal_line: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain fields (numpy arrays, strings, numbers), for a process that does not import
        this package's other modules."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def colour_range(value: np.ndarray) -> tuple[float, float]:
    """The colour scale of one panel: reward sources lift an agent's values well above the
    others', so each panel has its own."""
    vmin, vmax = float(value.min()), float(value.max())
    if vmax - vmin < 1e-12:  # an untrained agent: a flat map still needs a colour range
        vmin, vmax = vmin - 0.5, vmax + 0.5
    return vmin, vmax


def outline():
    import matplotlib.patheffects as pe

    return [pe.Stroke(linewidth=3.2, foreground="black"), pe.Normal()]


@dataclass
class Painted:
    """What of a painted panel changes with the learner: the value map (its colour bar follows
    it), the greedy path, its end, its marks (Mountain Car's pushes), the title, and the first
    state (a box panel's legend names it)."""

    image: Any
    path: Any
    end: Any
    title: Any
    how: str
    marks: tuple = ()
    start: tuple | None = None


def paint_maze_panel(ax, maze: dict, panel: ValuePanel, title: str, color=None) -> Painted:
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
    (line,) = ax.plot(path[:, 0], path[:, 1], color="white", lw=1.8, marker=".", ms=5,
                      path_effects=outline(), label="greedy path")
    ax.plot(*maze["start"], marker="o", ms=8, color="white", mec="black", ls="none",
            label="start")
    (end,) = ax.plot(*path[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
                     label="path's end")
    ax.add_patch(Rectangle((-b, -b), 2 * b, 2 * b, fill=False, edgecolor="black", lw=1.5))
    margin = 0.06 * b  # a path that leaves the area ends one sub-step outside it
    ax.set_xlim(-b - margin, b + margin)
    ax.set_ylim(-b - margin, b + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    shade = {} if color is None else {"color": color}  # None: matplotlib's title colour
    text = ax.set_title(f"{title}\ngreedy path: {panel.how}", fontsize=8.5, **shade)
    return Painted(image, line, end, text, "greedy path")


def paint_box_panel(ax, task: dict, panel: ValuePanel, title: str, color=None) -> Painted:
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
    (line,) = ax.plot(x[:, 0], x[:, 1], color="white", lw=1.6, path_effects=outline(),
                      label="greedy trajectory")
    marks = []
    if mountain_car:  # the state at each decision, shaped as its push
        for a, (name, marker) in enumerate(zip(MOUNTAIN_CAR_ACTIONS, ACTION_MARKERS,
                                               strict=True)):
            at = x[:-1][panel.actions == a]
            marks += ax.plot(at[:, 0], at[:, 1], marker=marker, ms=4.5 if a == 1 else 5.5,
                             color="white", mec="black", mew=0.7, ls="none", label=name)
    ax.plot(*x[0], marker="o", ms=8, color="white", mec="black", ls="none",
            label="start ({:.3g}, {:.3g})".format(*x[0]).replace("-", "−"))
    (end,) = ax.plot(*x[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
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
    text = ax.set_title(f"{title}\ngreedy trajectory: {panel.how}", fontsize=8.5, **shade)
    return Painted(image, line, end, text, "greedy trajectory", tuple(marks),
                   tuple(map(float, x[0])))


def paint_value_panel(ax, task: dict, panel: ValuePanel, title: str, color=None) -> Painted:
    """The panel of ``task`` (a maze's, or a 2-D box's) on ``ax``."""
    paint = paint_maze_panel if task.get("env") == "maze2d" else paint_box_panel
    return paint(ax, task, panel, title, color)


def repaint(painted: Painted, panel: ValuePanel, title: str) -> bool:
    """Show ``panel`` in place of what ``painted`` shows: the same artists, their data changed.
    False (and nothing changed) where the panel differs in more than that: its path starts
    elsewhere (a box panel's legend names the start)."""
    x = panel.states
    if painted.start is not None and tuple(map(float, x[0])) != painted.start:
        return False
    painted.image.set_data(panel.value)
    painted.image.set_clim(*colour_range(panel.value))  # the colour bar follows
    painted.path.set_data(x[:, 0], x[:, 1])
    for a, mark in enumerate(painted.marks):
        at = x[:-1][panel.actions == a]
        mark.set_data(at[:, 0], at[:, 1])
    painted.end.set_data([x[-1, 0]], [x[-1, 1]])
    painted.title.set_text(f"{title}\n{painted.how}: {panel.how}")
    return True


def value_figure(task: dict, panel: ValuePanel, title: str, dpi: int = 100):
    """One panel with its legend, on a figure of its own with matplotlib's Agg canvas (never
    pyplot's: the process's backend and open figures are left alone)."""
    return _figure(task, panel, title, dpi)[0]


def _figure(task: dict, panel: ValuePanel, title: str, dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    maze = task.get("env") == "maze2d"
    fig = Figure(figsize=(4.6, 4.0) if maze else (5.6, 4.4), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    painted = paint_value_panel(ax, task, panel, title)
    if maze:  # where the README's figures place the legend
        ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    else:
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=3,
                   fontsize=8, framealpha=0.8)
    return fig, painted


def render(fig) -> np.ndarray:
    """A figure on an Agg canvas as an RGB picture ``[H, W, 3]`` of ``np.uint8``."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def picture(task: dict, panel: ValuePanel, title: str, dpi: int = 100) -> np.ndarray:
    """``value_figure`` rendered: ``[H, W, 3]``, ``np.uint8`` (a one-off ``Pictures``)."""
    return Pictures(task, dpi).draw(panel, title)


def places(fig) -> list:
    """Where ``fig``'s axes are: a list of corners ``[[x0, y0], [x1, y1]]`` in figure
    coordinates, one per axes (``Pictures.layout``)."""
    return [ax.get_position().get_points().tolist() for ax in fig.axes]


def use_layout(fig, layout: list) -> None:
    """Place ``fig``'s axes where ``layout`` (``places``) says, and lay it out no more."""
    from matplotlib.transforms import Bbox

    fig.set_layout_engine("none")
    for ax, corners in zip(fig.axes, layout, strict=True):
        ax.set_position(Bbox(np.asarray(corners, dtype=np.float64)))


class Pictures:
    """One task's pictures, one after another, drawn on one figure.

    The first is laid out, or placed where ``layout`` (``places``) says; each later one changes
    what a learner changes (``repaint``: the value map and its colour bar, the path, the title)
    and draws the figure again. The pixels are those of a figure built anew and placed in that
    layout (``value_figure``, ``use_layout``); the cost is about half, since nothing is built
    or laid out again.
    """

    def __init__(self, task: dict, dpi: int = 100, layout: list | None = None) -> None:
        self.task, self.dpi = task, int(dpi)
        self.layout: list = list(layout) if layout else []
        self._fig = self._painted = None

    def draw(self, panel: ValuePanel, title: str) -> np.ndarray:
        if self._fig is not None and repaint(self._painted, panel, title):
            return render(self._fig)
        self._fig, self._painted = _figure(self.task, panel, title, self.dpi)
        if self.layout:
            use_layout(self._fig, self.layout)
            return render(self._fig)
        image = render(self._fig)
        self.layout = places(self._fig)
        use_layout(self._fig, self.layout)  # where it is now, for good
        return image
