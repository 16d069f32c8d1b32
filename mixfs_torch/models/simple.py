"""The Simple dynamics model: a linear model in feature space (Alg. 1 lines 13-14, eq. 4)."""

from __future__ import annotations

import torch

from mixfs_torch.features import NGnet
from mixfs_torch.models.base import DynamicsModel, Transition, gather_actions, matvec


class SimpleDynamics(DynamicsModel):
    """``phi' ~ F_a phi(x)`` with ``F [R, A, K, K]``, zero at the start.

    Update (Alg. 1 line 13): ``F_a += alpha (phi' - F_a phi) phi^T``. Its transition matrix is
    ``F_a`` as learned; ``constrain=True`` applies section 3.3.2 to it as well (SPEC 5).
    """

    F: torch.Tensor
    label = "Simple"

    def __init__(self, features: NGnet, n_actions: int, alpha: float,
                 constrain: bool = False) -> None:
        super().__init__(features, n_actions, alpha, constrain)
        r, k, _ = features.centres.shape
        self.register_buffer("F", torch.zeros(r, n_actions, k, k, dtype=features.centres.dtype,
                                              device=features.centres.device))

    def predict(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        return matvec(gather_actions(self.F, action, phi.dim() - 2), phi)

    def update(self, transition: Transition) -> None:
        tr, k = transition, self.n_units
        pairs = self._pairs(tr.action)
        F = self.F.view(-1, k, k)
        step = self.alpha * tr.active.unsqueeze(-1).to(F.dtype)  # [R, 1]: 0 for the runs that wait
        error = (tr.phi_next - matvec(F.index_select(0, pairs), tr.phi)) * step
        F.index_add_(0, pairs, error.unsqueeze(-1) * tr.phi.unsqueeze(-2))
        self._mark_changed(pairs, tr.active)

    def _transition_columns(self, runs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.F[runs, actions]

    @property
    def _keeps_matrix(self) -> bool:
        return self.constrain  # unconstrained, the matrix is F itself

    def _refresh(self, stale: torch.Tensor, action: int | None) -> None:
        if self.constrain:
            super()._refresh(stale, action)

    def _current_matrix(self) -> torch.Tensor:
        return self._matrix if self.constrain else self.F
