"""The planner's transition matrix against the task, while a job learns (``MatrixError``: the
scalars ``model/matrix_error`` and ``model/matrix_error_visited`` of ``models.matrix_error`` and
the picture ``images/model_error``) and after it (``ModelState``: ``model_state.pt``, what
``python -m mixfs_torch.analysis model-error JOB_DIR`` reads).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch

from mixfs_torch import drawing
from mixfs_torch.drawing import GRID, cannot_draw, error_panel, grid_features
from mixfs_torch.experiments.hooks import Checkpoint, Hook, Loop
from mixfs_torch.experiments.images import after, draw
from mixfs_torch.identity import label
from mixfs_torch.logging import Writer, link_file, save_checkpoint
from mixfs_torch.models.matrix_error import cannot_step_from, summaries

log = logging.getLogger(__name__)

TAGS = ("model/matrix_error", "model/matrix_error_visited")
IMAGE_TAG = "images/model_error"
MODEL_STATE = "model_state.pt"


class MatrixError(Hook):
    """``model/matrix_error`` and ``model/matrix_error_visited`` (the means over the kept runs,
    and each run's with the writer's ``per_run``) every ``every`` episodes, and run 0's
    ``images/model_error`` (``drawing.error_panel``) every ``image_every`` (0: never), and at the
    end, at the index of the last episode every kept run has finished. None for a job without a
    model or on a task that cannot be stepped from any state (``cannot_step_from``); no picture
    where ``cannot_draw``.
    """

    def __init__(self, writer: Writer, every: int, image_every: int, task: dict[str, Any],
                 name: str | None = None, grid: int = GRID) -> None:
        self.writer, self.every, self.image_every = writer, int(every), int(image_every)
        self.task, self.name, self.grid = dict(task), name, int(grid)
        self.on = self.every > 0 or self.image_every > 0
        self.pictures = self.image_every > 0
        self._next = self._next_image = 0
        self._scalars_at = self._picture_at = -1  # the episodes last written
        self._phi: torch.Tensor | None = None  # run 0's features on the picture's map

    def on_fit_start(self, loop: Loop) -> None:
        if not self.on:
            return
        run = loop.rollout
        if not run.agent.plans or cannot_step_from(run.task) is not None:
            self.on = False  # nothing to measure (the job says why: control.train)
            return
        if self.pictures:
            why = cannot_draw(self.task) or drawing.missing()
            if why is not None:
                log.info("no %s: %s", IMAGE_TAG, why)
                self.pictures = False
        if self.name is None:
            self.name = label(run.agent.identity())
        self._next = after(run.slowest, self.every)
        self._next_image = after(run.slowest, self.image_every)

    def due(self, loop: Loop) -> bool:
        return self.on and any(self._due(loop))

    def _due(self, loop: Loop) -> tuple[bool, bool]:
        """Whether the scalars, and whether the picture, are due now."""
        slowest = loop.rollout.slowest
        return (self.every > 0 and slowest >= self._next,
                self.pictures and slowest >= self._next_image)

    def on_step_end(self, loop: Loop) -> None:
        if not self.due(loop):
            return
        scalars, picture = self._due(loop)
        slowest = loop.rollout.slowest
        if scalars:
            self._next = after(slowest, self.every)
        if picture:
            self._next_image = after(slowest, self.image_every)
        self.write(loop, scalars, picture)

    def on_fit_end(self, loop: Loop) -> None:
        last = loop.rollout.slowest - 1
        if self.on:
            self.write(loop, self.every > 0 and self._scalars_at != last,
                       self.pictures and self._picture_at != last)

    def write(self, loop: Loop, scalars: bool = True, picture: bool = False) -> None:
        """The scalars (where ``scalars``) and the picture (where ``picture``) now, at the index
        of the last episode every kept run has finished."""
        if not (scalars or picture):
            return
        run, step = loop.rollout, loop.rollout.slowest - 1
        errors = run.matrix_errors(keep=True)  # [R, A, K]
        plain, visited = summaries(errors, run.agent.feature_mass)
        if scalars:
            kept = (~run.dropped).cpu()
            values: dict[str, float] = {}
            for tag, per_run in zip(TAGS, (plain, visited), strict=True):
                if per_run is None:
                    continue
                per_run = per_run.double().cpu()
                seen = (kept & per_run.isfinite()).nonzero().flatten().tolist()
                if not seen:
                    continue
                values[tag] = float(per_run[seen].mean())
                if self.writer.per_run:
                    values.update({f"{tag}/run_{r:02d}": float(per_run[r]) for r in seen})
            self.writer.scalars(values, step)
            self._scalars_at = step
        if picture and not bool(run.dropped[0]):
            self._picture(run, errors, plain, visited, step)
            self._picture_at = step

    def _picture(self, run: Any, errors: torch.Tensor, plain: torch.Tensor,
                 visited: torch.Tensor | None, step: int) -> None:
        if self._phi is None:  # run 0's features on the map, once: its basis is fixed
            _, features = drawing.one_run(run.agent.q.theta, run.features.centres,
                                          run.features.covariances)
            self._phi = grid_features(self.task, features, self.grid)
        caption = f"matrix error {float(plain[0]):.4f}"
        if visited is not None:
            caption += f", weighted by the visits {float(visited[0]):.4f}"
        self.pictures = draw(self.writer, IMAGE_TAG, self.task, lambda: error_panel(
            self.task, errors[0].cpu().double(), None, caption, self.grid, self._phi),
            f"{self.name}, run 0, episode {step}", step, drawing.ERROR_NAME)


def model_state(loop: Loop) -> dict[str, Any] | None:
    """What ``model_state.pt`` holds, on the CPU: the dynamics model's state dict (``model``),
    ``feature_mass [R, A, K]``, the basis and ``runs_kept``; None for an agent without a model."""
    agent = loop.rollout.agent
    if not agent.plans:
        return None
    mass = agent.feature_mass
    return {"model": {k: v.cpu() for k, v in agent.model.state_dict().items()},
            "feature_mass": None if mass is None else mass.cpu(),
            "centres": loop.rollout.features.centres.cpu(),
            "covariances": loop.rollout.features.covariances.cpu(),
            "runs_kept": (~loop.rollout.dropped).nonzero().flatten().tolist()}


class ModelState(Hook):
    """``model_state.pt`` (``model_state``) in ``out`` at the end and when the job stops early,
    whatever ``keep_checkpoint`` says; nothing for a job without a model.

    ``checkpoint``: the job's ``Checkpoint`` hook, saving ``model_state``'s keys beside its own
    and running before this one. Where its file on disk is of the same moment, ``model_state.pt``
    is a hard link to it, not a copy of the model's tensors (about 0.3 s less at 576 units and 10
    runs); where there are no hard links, or no fresh checkpoint, the file is written.
    """

    def __init__(self, out: str | Path, checkpoint: Checkpoint | None = None) -> None:
        self.path = Path(out) / MODEL_STATE
        self.checkpoint = checkpoint

    def on_fit_end(self, loop: Loop) -> None:
        self.save(loop)

    def on_stop(self, loop: Loop, stop: Any) -> None:
        self.save(loop)

    def save(self, loop: Loop) -> None:
        if not loop.rollout.agent.plans:
            return
        ck = self.checkpoint
        if ck is not None and ck.extra is model_state and ck.holds(loop) and \
                link_file(ck.path, self.path):
            return
        save_checkpoint(self.path, model_state(loop))
