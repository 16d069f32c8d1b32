"""The planner's transition matrix against the task: what the planner believes at every unit.

The planner reads a model only through its transition matrix (eq. 9): column ``i`` of ``F_a``
is the model's next feature vector from ``phi = e_i`` at the unit's centre ``c_i``, also at
units the runs rarely visit. Its truth is ``phi(T(c_i, a))``: the features one decision (its
action repeat) after the unit's centre, and the zero vector where that decision terminates the
episode, as the model's own learning target is (``Transition.phi_next``). A task gives it
through the batched task protocol's optional ``step_from`` (``envs.base``); every run has its
own basis, so the truth is per run too: ``true_columns`` is ``[R, A, K(i), K(j)]``, row ``i``
the true column of unit ``i`` (the layout of the planner's ``F^T``).

The error of unit ``i`` and action ``a`` is the Euclidean norm of the column's difference,
``|F_a e_i - phi(T(c_i, a))|`` (``column_errors``, ``[R, A, K]``), the same norm as the
one-step feature error on the real transitions (``model/feature_rms`` takes its RMS over the
components instead). Two summaries per run (``summaries``):

- ``matrix_error``: the mean over all units and actions, every (unit, action) alike;
- ``matrix_error_visited``: the mean weighted by each (unit, action)'s feature mass on the
  real transitions so far, ``sum_n phi_i(x_n) [a_n = a]`` (``DynaAgent.feature_mass``): the
  columns the runs' own steps lean on. NaN for a run without a step.

The planner's matrix is computed here as the planner would (``planner_columns``): the model's
cache gains at most the rows a compiled planner had not read yet, with the values it would
compute for them, so measuring it changes nothing the job computes. A task with noise
in its steps (``noisy_steps = True``) gets the mean of ``NOISE_SAMPLES`` outcomes of
``step_from`` per column; the bundled tasks (the maze, Mountain Car, the classic-control envs
through the bridge) have none, and their columns are exact.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import torch

from mixfs_torch.features import NGnet
from mixfs_torch.models.base import DynamicsModel, constrain_columns

#: outcomes of ``step_from`` averaged per column for a task with ``noisy_steps = True``
NOISE_SAMPLES = 16


def cannot_step_from(task: Any) -> str | None:
    """Why the matrix error cannot be measured on ``task``, or None where it can: the task
    must have the protocol's optional ``step_from``, and no ``cannot_step_from`` reason of
    its own (the Gymnasium bridge gives one for an env whose state it cannot set)."""
    if not callable(getattr(task, "step_from", None)):
        return (f"the task ({type(task).__name__}) cannot be stepped from any state (it has no "
                "step_from, the batched task protocol's optional method)")
    reason = getattr(task, "cannot_step_from", None)
    if callable(reason):
        reason = reason()
    return reason if isinstance(reason, str) and reason else None


@torch.no_grad()
def true_columns(task: Any, features: NGnet, samples: int | None = None) -> torch.Tensor:
    """``phi(T(c_i, a))`` of every run's unit ``i`` and action ``a``, zero where the decision
    terminates: ``[R, A, K(i), K(j)]``, in the features' dtype.

    ``samples``: outcomes averaged per column (default: 1, or ``NOISE_SAMPLES`` for a task
    with ``noisy_steps``).
    """
    runs, k, _ = features.centres.shape
    truth = features.centres.new_empty(runs, int(task.n_actions), k, k)
    for a, block in true_blocks(task, features, samples):
        truth[:, a] = block
    return truth


@torch.no_grad()
def true_blocks(task: Any, features: NGnet, samples: int | None = None
                ) -> Iterator[tuple[int, torch.Tensor]]:
    """``true_columns`` one action at a time: ``(a, [R, K(i), K(j)])`` for each action ``a`` in
    increasing order, each block the same values as the whole tensor's ``[:, a]``. The task is
    stepped once, from every centre and action together (its random draws, for a noisy task,
    are then the whole tensor's); only the features, ``R A K^2`` values, are made a block at
    a time, so that ``R K^2`` of them are in memory at once."""
    centres = features.centres  # [R, K, D]
    runs, k, dim = centres.shape
    n_actions = int(task.n_actions)
    if samples is None:
        samples = NOISE_SAMPLES if getattr(task, "noisy_steps", False) else 1
    x = centres.unsqueeze(1).expand(runs, n_actions, k, dim).reshape(runs, n_actions * k, dim)
    action = torch.arange(n_actions, device=centres.device).repeat_interleave(k)
    action = action.expand(runs, n_actions * k).contiguous()
    outcomes = []  # per sample: the next states [R, A, K, D] and where they end [R, A, K, 1]
    for _ in range(int(samples)):
        x_next, _, terminated = task.step_from(x, action)
        outcomes.append((x_next.to(dtype=centres.dtype, device=centres.device).view(
            runs, n_actions, k, -1), terminated.to(centres.device).view(runs, n_actions, k, 1)))
    for a in range(n_actions):
        if len(outcomes) == 1:  # the one outcome, with no sum to keep
            x_next, terminated = outcomes[0]
            yield a, features(x_next[:, a].contiguous()).masked_fill_(terminated[:, a], 0.0)
            continue
        total = centres.new_zeros(runs, k, k)
        for x_next, terminated in outcomes:
            total += torch.where(terminated[:, a], 0.0, features(x_next[:, a].contiguous()))
        yield a, total / samples


@torch.no_grad()
def planner_columns(model: DynamicsModel) -> torch.Tensor:
    """The planner's ``F^T [R, A, K(i), K(j)]``, row ``i`` being ``F_a e_i``, a tensor of its
    own.

    For a model whose ``transition_matrix`` is the base class's: the model's cache of ``F^T``
    where it is fresh (what the planner read last, after the model's last update, its rows
    that a compiled planner had not read completed in the cache: ``complete_cache``), and eq.
    (9) with the constraint of section 3.3.2 where the model applies it, computed from the
    parameters (``_transition_columns``), for the pairs whose cache is stale. The model's
    parameters, the rows its planner read and its ``recomputed`` counts are left as they are,
    so measuring changes nothing a job computes. A model with a ``transition_matrix`` of its
    own is asked for it, since that is what its planner sees (its cache is then refreshed as
    the planner would refresh it).
    """
    if type(model).transition_matrix is not DynamicsModel.transition_matrix:
        return model.transition_matrix(transposed=True).clone()
    model.complete_cache()  # the rows a compiled planner has not read yet: the same values
    columns = model._matrix_t.clone()  # [R, A, K(i), K(j)]
    stale = model._stale
    if bool(stale.any()):
        run, action = stale.nonzero(as_tuple=True)
        F = model._transition_columns(run, action)  # [B, K(j), K(i)]
        if model.constrain:
            F = constrain_columns(F, inplace=True)
        columns[run, action] = F.transpose(-1, -2)
    return columns


@torch.no_grad()
def column_errors(model: DynamicsModel, truth: torch.Tensor) -> torch.Tensor:
    """``|F_a e_i - phi(T(c_i, a))|``, the Euclidean norm over ``j``, ``[R, A, K(i)]``, against
    the true columns ``truth [R, A, K, K]`` (``true_columns``)."""
    return _errors(model, ((a, truth[:, a]) for a in range(truth.shape[1])), own=False)


@torch.no_grad()
def matrix_errors(model: DynamicsModel, task: Any, features: NGnet,
                  samples: int | None = None) -> torch.Tensor:
    """``column_errors`` against the task's true columns made one action at a time
    (``true_blocks``) and not kept: the same values, with ``R K^2`` true entries in memory at
    once instead of ``R A K^2`` (at 576 units, 10 runs and 4 actions, 27 MB instead of 106)."""
    return _errors(model, true_blocks(task, features, samples), own=True)


def _errors(model: DynamicsModel, blocks: Iterable[tuple[int, torch.Tensor]],
            own: bool) -> torch.Tensor:
    """The errors ``[R, A, K]`` against the true columns given by action, ``(a, [R, K, K])``:
    the model's fresh cache read in place, or a copy of ``planner_columns`` where some pair is
    stale or the model has a ``transition_matrix`` of its own. ``own``: the blocks are the
    caller's to overwrite (each difference is then made in its block: ``|t - c|`` is ``|c -
    t|`` to the bit)."""
    if type(model).transition_matrix is DynamicsModel.transition_matrix and \
            not bool(model._stale.any()):
        model.complete_cache()
        columns = model._matrix_t  # the fresh cache, read, not copied
    else:
        columns = planner_columns(model)
    errors = columns.new_empty(columns.shape[:-1])
    for a, block in blocks:
        difference = block.sub_(columns[:, a]) if own else columns[:, a] - block
        errors[:, a] = difference.norm(dim=-1)
    return errors


def summaries(errors: torch.Tensor, mass: torch.Tensor | None
              ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(matrix_error [R], matrix_error_visited [R])`` of ``errors [R, A, K]``: the plain mean
    over units and actions, and the mean weighted by ``mass [R, A, K]`` (NaN for a run
    without mass; None without ``mass``)."""
    plain = errors.mean(dim=(1, 2))
    if mass is None:
        return plain, None
    weight = mass.to(errors.dtype)
    return plain, (weight * errors).sum(dim=(1, 2)) / weight.sum(dim=(1, 2))
