"""Pictures of what a job has learned, in TensorBoard while it learns: ``images/value_function``,
run 0's ``max_a Q(x, a)`` over the task's 2-D state with its greedy path, the panel of the
README's value figures (``drawing.value_panel``), drawn with NumPy and Pillow
(``drawing.picture``): a few milliseconds a picture, and no matplotlib.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from mixfs_torch import drawing
from mixfs_torch.drawing import GRID, ValuePanel, cannot_draw
from mixfs_torch.experiments.hooks import Hook, Loop
from mixfs_torch.identity import label
from mixfs_torch.logging import Writer

log = logging.getLogger(__name__)

TAG = "images/value_function"


class ValueImage(Hook):
    """``images/value_function`` of run 0 on ``task`` (its ``settings()``), titled ``name``
    (default: the agent's label), every ``every`` episodes of the slowest kept run and at the end
    unless the last one shows the final learner (0: never), at the index of the last episode
    every kept run has finished (the step of its ``charts/episodic_return``).

    A task the picture cannot draw (``cannot_draw``) gets one info line, a job without Pillow
    one warning, at the start, and then no picture; nor does a job whose run 0 was dropped.
    """

    def __init__(self, writer: Writer, every: int, task: dict[str, Any],
                 name: str | None = None, grid: int = GRID) -> None:
        self.writer, self.every, self.task = writer, int(every), dict(task)
        self.name, self.grid = name, int(grid)
        self.on = self.every > 0
        self._next, self._written = 0, -1

    def on_fit_start(self, loop: Loop) -> None:
        if not self.on:
            return
        reason = cannot_draw(self.task)
        if reason is not None:
            log.info("no %s: %s", TAG, reason)
            self.on = False
            return
        lacking = drawing.missing()
        if lacking is not None:
            log.warning("%s needs %s", TAG, lacking)
            self.on = False
            return
        if self.name is None:
            self.name = label(loop.rollout.agent.identity())
        self._next = after(loop.rollout.slowest, self.every)  # resumed: the next one to come

    def due(self, loop: Loop) -> bool:
        return self.on and loop.rollout.slowest >= self._next

    def on_step_end(self, loop: Loop) -> None:
        if self.due(loop):
            self._next = after(loop.rollout.slowest, self.every)
            self.write(loop)

    def on_fit_end(self, loop: Loop) -> None:
        if self.on and self._written != loop.rollout.slowest - 1:
            self.write(loop)

    def write(self, loop: Loop) -> None:
        """Draw run 0 now, at the index of the last episode every kept run has finished."""
        run, step = loop.rollout, loop.rollout.slowest - 1
        if bool(run.dropped[0]):
            log.info("no more %s: run 0 was dropped", TAG)
            self.on = False
            return
        theta, features = drawing.one_run(run.agent.q.theta, run.features.centres,
                                          run.features.covariances, 0)
        self.on = draw(self.writer, TAG, self.task, lambda: drawing.value_panel(
            self.task, theta, features, self.grid), f"{self.name}, run 0, episode {step}", step)
        self._written = step


def after(episodes: int, every: int) -> int:
    """The next multiple of ``every`` past ``episodes``: when a picture is due (0: never)."""
    return (episodes // every + 1) * every if every > 0 else 0


def draw(writer: Writer, tag: str, task: dict[str, Any], panel: Callable[[], ValuePanel],
         title: str, step: int, bar: str = drawing.VALUE_NAME) -> bool:
    """Compute ``panel()``, draw it (``drawing.picture``) and write it as ``tag`` at ``step``;
    False where that fails, a warning: no picture is worth stopping a job for."""
    try:
        image = drawing.picture(task, panel(), title, bar)
    except Exception:
        log.warning("%s could not be drawn at episode %d; the job goes on without it", tag,
                    step, exc_info=True)
        return False
    writer.image(tag, image, step)
    return True
