"""Pictures of what a job has learned, in TensorBoard while it learns.

``images/value_function``: run 0's value function ``max_a Q(x, a)`` over the task's 2-D state,
with the maze's walls and goal (Mountain Car's goal line) and one greedy path from the task's
start. It is one panel of the README's value figures, drawn by the same code
(``analysis.navigation.draw_value_panel``), on any task that figure draws: the maze
(``maze2d``), Mountain Car (``mountain_car``) and a Gymnasium env with a 2-D state through the
bridge (``gym``). matplotlib draws it, and comes with the ``plot`` extra, not with the package;
a helper process draws it while the job steps on (``experiments.painter``).
"""

from __future__ import annotations

import importlib.util
import logging
from typing import TYPE_CHECKING, Any

from mixfs_torch.analysis import navigation, panels
from mixfs_torch.analysis.panels import render  # noqa: F401  (the picture of a figure)
from mixfs_torch.analysis.style import label
from mixfs_torch.experiments.hooks import Hook
from mixfs_torch.experiments.painter import Painter, PainterError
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
    canvas (``panels.value_figure``)."""
    return panels.value_figure(task, navigation.value_panel(task, theta, features, grid),
                               title, dpi)


class ValueImage(Hook):
    """``images/value_function`` every ``every`` episodes and once at the end (0: never).

    The picture comes once the episodes every kept run has finished (``loop.rollout.slowest``)
    reach the next multiple of ``every``, at the index of the last of them (the step of its
    ``charts/episodic_return``: episode 49 for the first 50), after the numerical
    guard has looked at the learner, and at the end unless the last one already shows the
    final learner. It shows run 0 (``loop.rollout.agent.q.theta[0]`` on run 0's basis) on
    ``task``, the task's ``settings()``; ``name`` (default: the agent's label) titles it. The
    later pictures keep the first one's layout (``layout``), so the panel stays where it was.

    The job computes each panel (``navigation.value_panel``: milliseconds) and, with ``helper``
    (the default), a helper process draws it (``painter.Painter``) while the job steps on; the
    job writes each picture at its own step once it is drawn, and waits for the last ones at
    the end or when it stops, so none is lost to the helper. Without ``helper``, or once the
    helper cannot go on (a warning), the job draws them itself: the same pictures. A job's
    config chooses with ``images_by`` (``control.helper_draws``).

    A task the picture cannot draw (``cannot_draw``) gets one info line, and a job without
    matplotlib one warning, at the start; neither writes anything. Nor does a job whose run 0
    the guard dropped, from then on. A picture that fails to draw is a warning, and the job
    goes on without pictures: none is worth stopping a job for.
    """

    def __init__(self, writer: Writer, every: int, task: dict[str, Any],
                 name: str | None = None, grid: int = GRID, helper: bool = True) -> None:
        self.writer, self.every, self.task = writer, int(every), dict(task)
        self.name, self.grid, self.helper = name, int(grid), bool(helper)
        self.on = self.every > 0
        self._next, self._written = 0, -1
        self.painter: Painter | None = None
        self._pictures: panels.Pictures | None = None  # where the job draws them itself
        self._layout: list = []  # the helper's

    @property
    def layout(self) -> list:
        """The first picture's places of the axes, which the later ones keep."""
        return self._pictures.layout if self._pictures is not None else self._layout

    def on_fit_start(self, loop: Loop) -> None:
        if not self.on:
            return
        reason = cannot_draw(self.task)
        if reason is not None:
            log.info("no %s: %s", TAG, reason)
            self.on = False
            return
        if importlib.util.find_spec("matplotlib") is None:
            log.warning("%s needs matplotlib: pip install -e '.[plot]'", TAG)
            self.on = False
            return
        if self.name is None:
            self.name = label(loop.rollout.agent.identity())
        self._next = self._after(loop.rollout.slowest)  # a resumed job: the next one to come
        if self.helper:
            try:
                self.painter = Painter(DPI)
            except OSError as e:
                log.warning("%s: no helper process (%s); the job draws the pictures itself",
                            TAG, e)

    def _after(self, episodes: int) -> int:
        return (episodes // self.every + 1) * self.every

    def due(self, loop: Loop) -> bool:
        return self.on and loop.rollout.slowest >= self._next

    def on_step_end(self, loop: Loop) -> None:
        if self.due(loop):
            self._next = self._after(loop.rollout.slowest)
            self.write(loop)
        if self.painter is not None and self.painter.pending:
            self._collect(wait=False)

    def on_fit_end(self, loop: Loop) -> None:
        if self.on and self._written != loop.rollout.slowest - 1:
            self.write(loop)
        self._collect(wait=True)

    def on_stop(self, loop: Loop, stop) -> None:
        self._collect(wait=True)  # what is drawn so far, written before the job saves

    def teardown(self, loop: Loop) -> None:
        if self.painter is not None:
            self.painter.close()
            self.painter = None

    def write(self, loop: Loop) -> None:
        """Draw run 0 now (or have it drawn) and write it at the index of the last episode every
        kept run has finished, ``loop.rollout.slowest - 1``: the step of that episode's scalars
        (``charts/episodic_return`` runs 0 to E - 1)."""
        run, step = loop.rollout, loop.rollout.slowest - 1
        if bool(run.dropped[0]):
            log.info("no more %s: run 0 was dropped", TAG)
            self.on = False
            return
        theta, features = navigation.one_run(run.agent.q.theta, run.features.centres,
                                             run.features.covariances, 0)
        title = f"{self.name}, run 0, episode {step}"
        try:
            panel = navigation.value_panel(self.task, theta, features, self.grid)
        except Exception:
            self._cannot_draw(step)
            return
        if self.painter is not None:
            self.painter.draw(step, self.task, panel, title)
        elif not self._draw_here(step, panel, title):
            return
        self._written = step

    def _collect(self, wait: bool) -> None:
        """Write the pictures the helper has drawn (``wait``: all it still has to draw)."""
        if self.painter is None:
            return
        try:
            drawn = self.painter.finish() if wait else self.painter.done()
        except PainterError as e:
            log.warning("%s: the helper process could not go on; the job draws the pictures "
                        "itself from now on:\n%s", TAG, e)
            left = self.painter.unanswered()
            self._pictures = panels.Pictures(self.task, DPI, self.painter.layout)
            self.painter.close()
            self.painter = None
            for ask in left:  # drawn here instead, so that none is lost
                if not self._draw_here(ask["key"], panels.ValuePanel(**ask["panel"]),
                                       ask["title"]):
                    return
            return
        for step, image in drawn:
            self.writer.image(TAG, image, step)
        self._layout = self.painter.layout

    def _draw_here(self, step: int, panel: panels.ValuePanel, title: str) -> bool:
        if self._pictures is None:
            self._pictures = panels.Pictures(self.task, DPI)
        try:
            image = self._pictures.draw(panel, title)
        except Exception:
            self._cannot_draw(step)
            return False
        self.writer.image(TAG, image, step)
        return True

    def _cannot_draw(self, step: int) -> None:
        log.warning("%s could not be drawn at episode %d; the job goes on without it",
                    TAG, step, exc_info=True)
        self.on = False
