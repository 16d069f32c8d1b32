"""Dyna with uniform random search control: Dyna-MG's backup at random features.

The control for the question "is it the prioritized sweeping that makes Dyna-MG work, or would
any planning do?": the same backups through the same transition matrices and reward model, at
features drawn uniformly instead of popped from a queue.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.rules import check_args
from mixfs_torch.seeding import RunStreams, run_generators

#: the stream (``mixfs_torch.seeding.run_generators``) a planner draws from; the basis uses 0,
#: the actions 1, the task 2
PLANNER_STREAM = 3


@has_twin
class DynaRandom(nn.Module):
    """Dyna-Random for every run at once.

    After each real step's updates, ``n_plan`` times: each active run draws ``j`` uniformly from
    ``0 .. K-1`` from its own stream, and for every action ``a`` in increasing order::

        delta = b_a[j] + gamma max_a' theta_a' . F_a[:, j] - theta_a[j]
        theta_a[j] += alpha delta

    each action seeing the previous ones' updates. No queue; ``th1`` and ``th2`` are not used.
    The transition matrices are asked for only once some run plans.

    Args:
        runs, n_units: ``R``, ``K``.
        n_plan: random backups per real step (0: Q(0)-learning).
        gamma, alpha: as in Q(0).
        generators: one ``torch.Generator`` per run; by default those of ``(seed, first_run + r)``
            and ``PLANNER_STREAM`` (``mixfs_torch.seeding``).
    """

    updates: torch.Tensor
    name = "dyna_random"  # what metrics.json's agent.planner calls it

    def __init__(self, runs: int, n_units: int, n_plan: int, gamma: float, alpha: float,
                 seed: int = 0, first_run: int = 0,
                 generators: Sequence[torch.Generator] | None = None,
                 dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        from mixfs_torch.schema import DynaRandomConfig  # the rule of every argument

        check_args(DynaRandomConfig, n_plan=n_plan, gamma=gamma, alpha=alpha)
        super().__init__()
        self.n_plan, self.gamma, self.alpha = int(n_plan), float(gamma), float(alpha)
        self.n_units = int(n_units)
        generators = list(generators) if generators is not None else run_generators(
            seed, runs, first_run, stream=PLANNER_STREAM)
        self.draws = RunStreams(generators, dtype=torch.float64, device=device)
        self.register_buffer("updates", torch.zeros(runs, dtype=torch.long, device=device))
        self.register_buffer("_runs", torch.arange(runs, device=device), persistent=False)
        self.kernels = None  # the compiled twin of the backups (mixfs_torch.kernels)

    def put(self, index: torch.Tensor, priority: torch.Tensor) -> None:
        """Dyna-MG's queue put (reward sources seed it); uniform search control keeps no queue."""

    def put_features(self, phi: torch.Tensor, delta: torch.Tensor, active: torch.Tensor) -> None:
        """Dyna-MG's queue insert (Alg. 1 lines 15-17); uniform search control keeps no queue."""

    def plan(self, theta: torch.Tensor, transition_matrix: Callable[..., torch.Tensor],
             b: torch.Tensor, active: torch.Tensor) -> None:
        """``n_plan`` random backups of ``theta [R, A, K]`` in place, for every active run.

        ``transition_matrix(transposed=True)`` gives ``F^T [R, A, K(j), K]``, whose row
        ``(r, a, j)`` is ``F_a e_j``, the successor distribution of ``j``; ``b [R, A, K]``.
        """
        if self.n_plan == 0 or not bool(active.any()):
            return
        runs, n_actions, k = theta.shape
        columns = transition_matrix(transposed=True)
        if self.kernels is not None:
            j = torch.stack([(self.draws.next(active) * k).long().clamp_(max=k - 1)
                             for _ in range(self.n_plan)], dim=1)  # [R, n_plan]
            self.kernels.random_backups(theta, columns, b, j, active, self.updates, self.gamma,
                                        self.alpha)
            return
        for _ in range(self.n_plan):
            # j ~ U{0 .. K-1} from each active run's own stream
            j = (self.draws.next(active) * k).long().clamp_(max=k - 1)  # [R]
            for a in range(n_actions):
                col = columns[self._runs, a, j]  # F_a e_j, [R, K]
                # max_a' theta_a' . F_a e_j
                q_next = (theta @ col.unsqueeze(-1)).squeeze(-1).amax(-1)
                now = theta[self._runs, a, j]
                delta = b[self._runs, a, j] + self.gamma * q_next - now
                theta[self._runs, a, j] = torch.where(active, now + self.alpha * delta, now)
            self.updates.add_(active * n_actions)

    def get_extra_state(self) -> dict[str, Any]:
        return {"draws": self.draws.state_dict()}  # the streams, for checkpoints

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.draws.load_state_dict(state["draws"])
