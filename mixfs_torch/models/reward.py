"""The reward model ``R ~ b_a . phi(x)`` (eq. 5) and reward sources (section 5.3)."""

from __future__ import annotations

import torch
from torch import nn

from mixfs_torch.features import NGnet
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.models.base import Transition, gather_actions, learned, pair_index
from mixfs_torch.rules import BadValue, check_args


@has_twin
class RewardModel(nn.Module):
    """Linear reward model ``b [R, A, K]``, zero at the start.

    Update (Alg. 1 line 14): ``b_a += alpha (R - b_a . phi) phi``.
    """

    b: torch.Tensor

    def __init__(self, features: NGnet, n_actions: int, alpha: float) -> None:
        from mixfs_torch.schema import ControlConfig

        check_args(ControlConfig, alpha=alpha)
        super().__init__()
        self.features = features
        self.alpha = float(alpha)
        self.has_sources = False  # whether b started from reward sources
        self.kernels = None  # the compiled twin of update (mixfs_torch.kernels)
        r, k, _ = features.centres.shape
        self.b = learned(torch.zeros(r, n_actions, k, dtype=features.centres.dtype,
                                     device=features.centres.device))

    def predict(self, phi: torch.Tensor, action: torch.Tensor | int) -> torch.Tensor:
        """``[R, ..., K]`` features and ``[R, ...]`` actions -> ``[R, ...]`` rewards."""
        return (gather_actions(self.b, action, phi.dim() - 2) * phi).sum(-1)

    def forward(self, phi: torch.Tensor, action: torch.Tensor | int) -> torch.Tensor:
        """``predict``: the predicted reward."""
        return self.predict(phi, action)

    @torch.no_grad()
    def update(self, transition: Transition) -> None:
        tr = transition
        if self.kernels is not None:
            self.kernels.reward_update(self.b, tr.phi, tr.action, tr.reward, tr.active,
                                       self.alpha)
            return
        pairs = pair_index(tr.action, self.b.shape[1])
        b = self.b.view(-1, self.b.shape[2])
        error = ((tr.reward - (b.index_select(0, pairs) * tr.phi).sum(-1))
                 * (self.alpha * tr.active.to(b.dtype)))
        b.index_add_(0, pairs, error.unsqueeze(-1) * tr.phi)

    @torch.no_grad()
    def set_reward_sources(self, states: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        """Embed reward sources ``{(x_i, R_i)}`` as prior knowledge (eqs. 13-14).

        ``b_a = pinv([phi(x_1) ... phi(x_N)]^T) [R_1 ... R_N]^T`` for every action, in every run
        (each with its own basis). ``states [N, D]``, ``rewards [N]``. Returns the index of each
        source's largest feature, ``[R, N]``, where the planner's queue is seeded.
        """
        runs, dim = self.b.shape[0], self.features.state_dim
        if states.dim() != 2 or states.shape[0] < 1 or states.shape[1] != dim:
            raise BadValue("states", states.tolist(),
                           f"a non-empty list of points of the task's {dim} coordinates")
        if rewards.shape != (states.shape[0],):
            raise BadValue("rewards", rewards.tolist(), "one number per source state")
        phi = self.features(states.to(self.b).expand(runs, *states.shape))  # [R, N, K]
        b = (torch.linalg.pinv(phi) @ rewards.to(self.b).unsqueeze(-1)).squeeze(-1)  # [R, K]
        self.b.copy_(b.unsqueeze(1).expand_as(self.b))
        self.has_sources = True
        return phi.argmax(dim=-1)
