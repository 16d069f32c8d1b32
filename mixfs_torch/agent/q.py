"""Linear action values (eq. 1), the Boltzmann policy and Q(0)-learning (Alg. 1 lines 9-11)."""

from __future__ import annotations

import torch
from torch import nn

from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.models.base import learned, pair_index
from mixfs_torch.rules import check_args


@has_twin
class LinearQ(nn.Module):
    """``Q(x, a) = theta_a . phi(x)`` with ``theta [R, A, K]``, zero at the start.

    Args:
        runs, n_actions, n_units: ``R``, ``A``, ``K``.
        alpha: step size of Q(0).
        gamma: discount factor.
        tau: temperature of the Boltzmann policy.
    """

    theta: torch.Tensor

    def __init__(self, runs: int, n_actions: int, n_units: int, alpha: float, gamma: float,
                 tau: float, dtype: torch.dtype = torch.float64,
                 device: torch.device | str = "cpu") -> None:
        from mixfs_torch.schema import ControlConfig  # the rule of every argument

        check_args(ControlConfig, alpha=alpha, gamma=gamma, tau=tau)
        super().__init__()
        self.alpha, self.gamma, self.tau = float(alpha), float(gamma), float(tau)
        self.theta = learned(torch.zeros(runs, n_actions, n_units, dtype=dtype, device=device))
        self.kernels = None  # compiled twins of act and update (mixfs_torch.kernels)

    def values(self, phi: torch.Tensor) -> torch.Tensor:
        """``phi [R, ..., K] -> Q [R, ..., A]``."""
        r, a, k = self.theta.shape
        flat = phi.reshape(r, -1, k)
        return (flat @ self.theta.transpose(1, 2)).reshape(*phi.shape[:-1], a)

    def forward(self, phi: torch.Tensor) -> torch.Tensor:
        """``values``: ``Q(x, a)`` for every action."""
        return self.values(phi)

    def act(self, phi: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Boltzmann actions ``pi(a | x) ~ exp(Q(x, a) / tau)`` from one uniform per run.

        ``phi [R, K]``, ``u [R]`` in ``[0, 1)`` -> ``[R]`` (long): the first action whose
        cumulative probability exceeds ``u`` (inverse-CDF sampling, so a run's action depends
        only on its own stream).
        """
        if self.kernels is not None:
            return self.kernels.act(self.theta, phi, u, self.tau)
        probs = torch.softmax(self.values(phi) / self.tau, dim=-1)  # [R, A]
        below = probs.cumsum(-1) <= u.unsqueeze(-1)
        return below.sum(-1).clamp(max=probs.shape[-1] - 1)

    def greedy(self, phi: torch.Tensor) -> torch.Tensor:
        return self.values(phi).argmax(-1)

    @torch.no_grad()
    def update(self, phi: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
               phi_next: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """One Q(0) step for every active run; returns the TD error ``delta [R]``.

        ``delta = R + gamma max_a theta_a . phi' - theta_{a_n} . phi`` and
        ``theta_{a_n} += alpha delta phi`` (Alg. 1 lines 10-11). ``phi_next`` is the target:
        the zero vector where the episode terminated, as in linear Dyna. Waiting runs get
        ``delta = 0``.
        """
        if self.kernels is not None:
            return self.kernels.q_update(self.theta, phi, action, reward, phi_next, active,
                                         self.alpha, self.gamma)
        pairs = pair_index(action, self.theta.shape[1])
        theta = self.theta.view(-1, self.theta.shape[2])
        q_next = (self.theta @ phi_next.unsqueeze(-1)).squeeze(-1).amax(-1)  # [R]
        q_now = (theta.index_select(0, pairs) * phi).sum(-1)  # [R]
        delta = (reward + self.gamma * q_next - q_now) * active
        theta.index_add_(0, pairs, (self.alpha * delta).unsqueeze(-1) * phi)
        return delta
