"""The batched task protocol: what the learner's loop knows of a task.

A task holds all ``R`` runs' environments at once. The loop (``mixfs_torch.experiments.control``)
and the features (an NGnet grid over the task's box) use nothing else, so any class
with these members is a task: the maze (``BatchedMaze2D``), Mountain Car
(``BatchedMountainCar``), any Gymnasium env through the bridge (``GymBridge``), or your own.

A builder makes one from the config as ``Task(runs=R, seed=s, first_run=f, dtype=..., device=...,
**env_config)``; run ``r`` draws everything random it needs (its start states, its noise) from
its own stream, ``run_generators(s, R, f, stream=TASK_STREAM)[r]``, so that a run's trajectory
does not depend on how many other runs share the batch.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

#: the stream (``mixfs_torch.seeding.run_generators``) a task draws its randomness from; the
#: basis uses 0 and the agent's actions 1
TASK_STREAM = 2


@runtime_checkable
class BatchedTask(Protocol):
    """All runs' environments at once.

    Attributes:
        n_actions: the number of discrete actions ``A``.
        state_dim: ``D``.
        low, high: ``[D]`` each, finite: the box the features cover.

    Optional: ``fixed_start = True`` says that every episode starts from the same state, so the
    loop computes that state's features once instead of at every episode's start. And
    ``task_reward``: a task whose learner learns from another signal than the task's own reward
    (the bridge's failure signal) keeps the task's own rewards of the last ``step`` there,
    ``[R]`` (None where they are the rewards ``step`` returned): an episode's score, its
    ``returns``, sums them.

    Optional: ``step_from(x, action)``, one decision from any states, ``x [R, N, D]`` and
    ``action [R, N]`` (long) -> ``x_next [R, N, D]``, ``reward [R, N]``, ``terminated [R, N]``
    (bool), as ``step`` would give them from those states at an episode's first decision (so
    nothing is truncated), leaving the task's own state (its runs' states, counters and random
    streams) as it was. What the planner's transition matrix is measured against
    (``mixfs_torch.models.matrix_error``): a task without it (or whose ``cannot_step_from`` is
    a reason, as a Gymnasium env's whose state the bridge cannot set) has no matrix error. A
    task with noise in its steps draws it from a generator of its own, never from a run's
    ``TASK_STREAM``, and says so with ``noisy_steps = True``: the matrix error then averages
    ``step_from``'s outcomes (``matrix_error.NOISE_SAMPLES`` of them).
    """

    n_actions: int
    state_dim: int
    low: torch.Tensor
    high: torch.Tensor

    def reset(self, done: torch.Tensor | None = None) -> torch.Tensor:
        """Send the runs where ``done [R]`` (all for ``None``) to a start state; returns every
        run's state ``[R, D]``."""

    def step(self, action: torch.Tensor, active: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision of every run: ``action [R]`` (long) -> ``x_next [R, D]``, ``reward [R]``,
        ``terminated [R]`` and ``truncated [R]`` (bool). A run that is not ``active`` does not
        move and gets reward 0 and no flag."""

    def settings(self) -> dict[str, Any]:
        """The task's name (``"env"``) and settings, plain values (``metrics.json``'s
        ``task``)."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit (states, step counters, random streams)."""

    def load_state_dict(self, state: dict[str, Any]) -> None:
        ...
