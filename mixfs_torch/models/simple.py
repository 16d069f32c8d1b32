"""The Simple dynamics model: a linear model in feature space (Alg. 1 lines 13-14, eq. 4)."""

from __future__ import annotations

import torch

from mixfs_torch.features import NGnet
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.models.base import (
    DynamicsModel,
    Errors,
    Transition,
    gather_actions,
    learned,
    matvec,
    pair_index,
)


@has_twin
class SimpleDynamics(DynamicsModel):
    """``phi' ~ F_a phi(x)`` with ``F [R, A, K, K]``, zero at the start.

    Update (Alg. 1 line 13): ``F_a += alpha (phi' - F_a phi) phi^T``. Its transition matrix is
    ``F_a`` as learned; ``constrain=True`` applies section 3.3.2 to it as well.
    Unconstrained, the planner's transposed copy takes each update too instead of being copied
    again: after writing ``F`` directly once the model has planned, call ``forget_cache()``.
    """

    F: torch.Tensor
    name = "simple"

    def __init__(self, features: NGnet, n_actions: int, alpha: float,
                 constrain: bool = False) -> None:
        super().__init__(features, n_actions, alpha, constrain)
        r, k, _ = features.centres.shape
        self.F = learned(torch.zeros(r, n_actions, k, k, dtype=features.centres.dtype,
                                     device=features.centres.device))
        # the (run, action) pairs where the transposed cache is a copy of F kept in step
        self.register_buffer("_mirrored", torch.zeros(r, n_actions, dtype=torch.bool,
                                                      device=features.centres.device),
                             persistent=False)

    def predict(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        return matvec(gather_actions(self.F, action, phi.dim() - 2), phi)

    @torch.no_grad()
    def update(self, transition: Transition) -> Errors:
        """Alg. 1 line 13, ``F_a += alpha (phi' - F_a phi) phi^T``, for every active run.

        ``pairs [R]``: the block ``r A + a_n`` of ``F`` seen as ``[R A, K, K]``; ``step [R, 1]``:
        ``alpha``, or 0 for a run that waits; ``error [R, K] = alpha (phi' - F_a phi)``. ``F_a``
        takes ``error phi^T`` and, unconstrained, the planner's ``F_a^T`` takes the transposed
        outer product ``phi error^T``: the same products ``error[j] phi[i]`` added to the same
        entries, so ``F^T`` stays the transpose of ``F`` exactly.
        """
        tr, k = transition, self.n_units
        if self.kernels is not None:
            return Errors(self.kernels.simple_update(
                self.F, None if self.constrain else self._matrix_t, tr.phi, tr.action,
                tr.phi_next, tr.active, self.alpha, self._stale))
        pairs = pair_index(tr.action, self.n_actions)
        F = self.F.view(-1, k, k)
        step = self.alpha * tr.active.unsqueeze(-1).to(F.dtype)  # [R, 1]: 0 for the runs that wait
        residual = tr.phi_next - matvec(F.index_select(0, pairs), tr.phi)
        error = residual * step
        F.index_add_(0, pairs, error.unsqueeze(-1) * tr.phi.unsqueeze(-2))
        if not self.constrain:
            # F^T takes the same step, the same products transposed: it stays F^T bit for bit
            # without a transposing copy of F per step
            self._matrix_t.view(-1, k, k).index_add_(
                0, pairs, tr.phi.unsqueeze(-1) * error.unsqueeze(-2))
        self._mark_changed(pairs, tr.active)
        return Errors(residual.square().sum(-1) * tr.active)

    def _transition_columns(self, runs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        k = self.n_units
        return self.F.view(-1, k, k).index_select(0, runs * self.n_actions + actions)

    @property
    def _keeps_matrix(self) -> bool:
        return self.constrain  # unconstrained, the matrix is F itself

    def _current_matrix(self) -> torch.Tensor:
        return self._matrix if self.constrain else self.F

    def compiled_state(self) -> dict:
        """What the fused learn (``Kernels.dyna_learn``) reads and writes of the model."""
        return {"kind": 0, "constrain": self.constrain, "alpha": self.alpha, "F": self.F,
                "stale": self._stale, "mirrored": self._mirrored, "recomputed": self.recomputed,
                "matrix": self._matrix if self.constrain else None, "matrix_t": self._matrix_t,
                "behind": self._behind}

    def _refresh_compiled(self, count: bool = True) -> None:
        if not count:
            return  # Simple's matrices are never partial
        self.kernels.simple_refresh(self.F, self._stale, self._mirrored, self.recomputed,
                                    self.constrain, self._matrix if self.constrain else None,
                                    self._matrix_t)

    def _refresh(self, stale: torch.Tensor, action: int | None) -> None:
        if self.constrain:
            super()._refresh(stale, action)
            return
        # F^T follows F through update(); it is copied only where it never was a copy of F
        mirrored = self._mirrored if action is None else self._mirrored[:, action:action + 1]
        todo = stale & ~mirrored
        if bool(todo.any()):
            _, _, pairs = self._where(todo, action)
            k = self.n_units
            self._matrix_t.view(-1, k, k).index_copy_(
                0, pairs, self.F.view(-1, k, k).index_select(0, pairs).transpose(-1, -2))
            mirrored |= todo

    def forget_cache(self) -> None:
        super().forget_cache()
        self._mirrored.fill_(False)
