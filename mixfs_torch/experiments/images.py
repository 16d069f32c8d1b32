"""Pictures of what a job has learned, in TensorBoard while it learns.

``images/value_function``: run 0's value function ``max_a Q(x, a)`` over the task's 2-D state,
with the maze's walls and goal (Mountain Car's goal line) and one greedy path from the task's
start. It is one panel of the README's value figures, drawn by the same code
(``analysis.navigation.draw_value_panel``), on any task that figure draws: the maze
(``maze2d``), Mountain Car (``mountain_car``) and a Gymnasium env with a 2-D state through the
bridge (``gym``). matplotlib draws it, and comes with the ``plot`` extra, not with the package.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from mixfs_torch.analysis import navigation
from mixfs_torch.analysis.style import label
from mixfs_torch.experiments.hooks import Hook
from mixfs_torch.logging import Writer

if TYPE_CHECKING:
    from mixfs_torch.experiments.control import Loop

log = logging.getLogger(__name__)

TAG = "images/value_function"
GRID = 101  # states per axis of the value map, as in the README's figures
DPI = 100  # the maze's picture is 460 x 400 pixels, a box task's 560 x 440


def cannot_draw(task: dict[str, Any]) -> str | None:
    """Why the value picture cannot be drawn for ``task`` (its ``settings()``), or None where
    it can: a maze, or a ``mountain_car`` or ``gym`` task whose state box is 2-D."""
    env = task.get("env")
    if env == "maze2d":
        return None
    if env not in ("mountain_car", "gym"):
        return (f"the task is {env!r}; the value picture draws 'maze2d', 'mountain_car' and "
                "'gym' tasks")
    dims = len(task.get("low") or ())
    if dims != 2:
        return (f"{navigation.task_name(task)} has a {dims}-D state; the value picture maps "
                "max_a Q over a 2-D state only")
    return None


def value_figure(task: dict[str, Any], theta, features, title: str, grid: int = GRID,
                 dpi: int = DPI):
    """One run's value panel (``navigation.draw_value_panel``: ``theta [A, K]``, ``features``
    an NGnet of that run alone) with its legend, on a figure of its own with matplotlib's Agg
    canvas (never pyplot's: a job's backend and open figures are left alone)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    maze = task.get("env") == "maze2d"
    fig = Figure(figsize=(4.6, 4.0) if maze else (5.6, 4.4), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    navigation.draw_value_panel(ax, task, theta, features, title, grid)
    if maze:  # where the README's figures place the legend
        ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    else:
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=3,
                   fontsize=8, framealpha=0.8)
    return fig


def render(fig) -> np.ndarray:
    """A figure on an Agg canvas as an RGB picture ``[H, W, 3]`` of ``np.uint8``."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def value_image(task: dict[str, Any], theta, features, title: str, grid: int = GRID,
                dpi: int = DPI, layout: list | None = None) -> np.ndarray:
    """``value_figure`` rendered: ``[H, W, 3]``, ``np.uint8``.

    ``layout``: where an earlier picture of the task put its axes (a list; an empty one is
    filled by this picture): the figure is drawn with those places instead of being laid out
    again, which costs as much as drawing it.
    """
    fig = value_figure(task, theta, features, title, grid, dpi)
    if layout:
        fig.set_layout_engine("none")
        for ax, place in zip(fig.axes, layout, strict=True):
            ax.set_position(place)
        return render(fig)
    image = render(fig)
    if layout is not None:
        layout.extend(ax.get_position() for ax in fig.axes)
    return image


class ValueImage(Hook):
    """``images/value_function`` every ``every`` episodes and once at the end (0: never).

    The step is the episodes every kept run has finished (``loop.rollout.slowest``): the
    picture comes once that count reaches the next multiple of ``every``, after the numerical
    guard has looked at the learner, and at the end unless the last one already shows the
    final learner. It draws run 0 (``loop.rollout.agent.q.theta[0]`` on run 0's basis) on
    ``task``, the task's ``settings()``; ``name`` (default: the agent's label) titles it. The
    later pictures keep the first one's layout (``layout``), so the panel stays where it was.

    A task the picture cannot draw (``cannot_draw``) gets one info line, and a job without
    matplotlib one warning, at the start; neither writes anything. Nor does a job whose run 0
    the guard dropped, from then on. A picture that fails to draw is a warning, and the job
    goes on without pictures: none is worth stopping a job for.
    """

    def __init__(self, writer: Writer, every: int, task: dict[str, Any],
                 name: str | None = None, grid: int = GRID) -> None:
        self.writer, self.every, self.task = writer, int(every), dict(task)
        self.name, self.grid = name, int(grid)
        self.on = self.every > 0
        self._next, self._written = 0, -1
        self.layout: list = []  # the first picture's places of the axes, for the later ones

    def on_fit_start(self, loop: Loop) -> None:
        if not self.on:
            return
        reason = cannot_draw(self.task)
        if reason is not None:
            log.info("no %s: %s", TAG, reason)
            self.on = False
            return
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            log.warning("%s needs matplotlib: pip install -e '.[plot]'", TAG)
            self.on = False
            return
        if self.name is None:
            self.name = label(loop.rollout.agent.identity())
        self._next = self._after(loop.rollout.slowest)  # a resumed job: the next one to come

    def _after(self, episodes: int) -> int:
        return (episodes // self.every + 1) * self.every

    def due(self, loop: Loop) -> bool:
        return self.on and loop.rollout.slowest >= self._next

    def on_step_end(self, loop: Loop) -> None:
        if self.due(loop):
            self._next = self._after(loop.rollout.slowest)
            self.write(loop)

    def on_fit_end(self, loop: Loop) -> None:
        if self.on and self._written != loop.rollout.slowest:
            self.write(loop)

    def write(self, loop: Loop) -> None:
        """Draw run 0 now and write it at the step ``loop.rollout.slowest``."""
        run, step = loop.rollout, loop.rollout.slowest
        if bool(run.dropped[0]):
            log.info("no more %s: run 0 was dropped", TAG)
            self.on = False
            return
        theta, features = navigation.one_run(run.agent.q.theta, run.features.centres,
                                             run.features.covariances, 0)
        try:
            image = value_image(self.task, theta, features,
                                f"{self.name}, run 0, episode {step}", self.grid,
                                layout=self.layout)
        except Exception:
            log.warning("%s could not be drawn at episode %d; the job goes on without it",
                        TAG, step, exc_info=True)
            self.on = False
            return
        self.writer.image(TAG, image, step)
        self._written = step
