"""Pictures of what a job has learned, in TensorBoard while it learns.

``images/value_function``: run 0's value function ``max_a Q(x, a)`` over the task's 2-D state,
with the maze's walls and goal (Mountain Car's goal line) and one greedy path from the task's
start, the panel of the README's value figures, on any task that figure draws: the maze
(``maze2d``), Mountain Car (``mountain_car``) and a Gymnasium env with a 2-D state through the
bridge (``gym``). The job computes the panel (``drawing.value_panel``) and draws it itself, with
NumPy and Pillow (``drawing.picture``): a few milliseconds a picture, and no matplotlib.
"""

from __future__ import annotations

import logging
from typing import Any

from mixfs_torch import drawing
from mixfs_torch.drawing import GRID, cannot_draw
from mixfs_torch.experiments.hooks import Hook, Loop
from mixfs_torch.identity import label
from mixfs_torch.logging import Writer

log = logging.getLogger(__name__)

TAG = "images/value_function"


class ValueImage(Hook):
    """``images/value_function`` every ``every`` episodes and once at the end (0: never).

    The picture comes once the episodes every kept run has finished (``loop.rollout.slowest``)
    reach the next multiple of ``every``, at the index of the last of them (the step of its
    ``charts/episodic_return``: episode 49 for the first 50), after the numerical
    guard has looked at the learner, and at the end unless the last one already shows the
    final learner. It shows run 0 (``loop.rollout.agent.q.theta[0]`` on run 0's basis) on
    ``task``, the task's ``settings()``; ``name`` (default: the agent's label) titles it. The
    job draws each picture between two steps (``drawing.picture``) and writes it at once.

    A task the picture cannot draw (``cannot_draw``) gets one info line, and a job without
    Pillow (``drawing.missing``) one warning, at the start; neither writes anything. Nor
    does a job whose run 0 the guard dropped, from then on. A picture that fails to draw is a
    warning, and the job goes on without pictures: none is worth stopping a job for.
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
        if self.on and self._written != loop.rollout.slowest - 1:
            self.write(loop)

    def write(self, loop: Loop) -> None:
        """Draw run 0 now and write it at the index of the last episode every kept run has
        finished, ``loop.rollout.slowest - 1``: the step of that episode's scalars
        (``charts/episodic_return`` runs 0 to E - 1)."""
        run, step = loop.rollout, loop.rollout.slowest - 1
        if bool(run.dropped[0]):
            log.info("no more %s: run 0 was dropped", TAG)
            self.on = False
            return
        theta, features = drawing.one_run(run.agent.q.theta, run.features.centres,
                                          run.features.covariances, 0)
        try:
            panel = drawing.value_panel(self.task, theta, features, self.grid)
            image = drawing.picture(self.task, panel, f"{self.name}, run 0, episode {step}")
        except Exception:
            log.warning("%s could not be drawn at episode %d; the job goes on without it",
                        TAG, step, exc_info=True)
            self.on = False
            return
        self.writer.image(TAG, image, step)
        self._written = step
