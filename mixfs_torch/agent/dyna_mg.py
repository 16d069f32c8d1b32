"""MG prioritized sweeping over a dense per-run queue (Alg. 1 lines 15-24, eqs. 6-7, SPEC 6)."""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum

import torch
from torch import nn


class PlanOrder(str, Enum):
    """``sequential``: Alg. 1's order, each predecessor's update seen by the next (the default,
    and the definition). ``parallel``: all predecessors of a popped feature from the same
    ``theta`` at once, a faster approximation."""

    sequential = "sequential"
    parallel = "parallel"


class DynaMG(nn.Module):
    """The planner of linear Dyna-MG, for every run at once.

    The queue is a dense ``[R, K]`` tensor of priorities, 0 meaning "not queued"; it is agent
    state and survives episode ends. Putting an index that is already queued keeps the larger
    priority. The planner sees the model only through its transition matrices ``F [R, A, K, K]``
    (``F[r, a, i, j]``: from feature ``j`` to ``i``) and the reward model through ``b [R, A, K]``.

    Args:
        runs, n_units: ``R``, ``K``.
        n_plan: pops per real step, ``N_plan`` (0: Q(0)-learning).
        th1: a feature enters the queue after a real step where ``phi_n[i] > th1``.
        th2: ``(j, a)`` is a predecessor of ``i`` where ``F_a[i, j] > th2`` (eq. 7).
        gamma, alpha: as in Q(0).
        order: see ``PlanOrder``.
    """

    queue: torch.Tensor
    updates: torch.Tensor

    def __init__(self, runs: int, n_units: int, n_plan: int, th1: float, th2: float,
                 gamma: float, alpha: float, order: PlanOrder | str = PlanOrder.sequential,
                 dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        super().__init__()
        if n_plan < 0:
            raise ValueError(f"n_plan must be >= 0, got {n_plan}")
        for name, value in (("th1", th1), ("th2", th2)):
            if not 0 <= value <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        self.n_plan, self.th1, self.th2 = int(n_plan), float(th1), float(th2)
        self.gamma, self.alpha = float(gamma), float(alpha)
        self.order = PlanOrder(order)
        self.register_buffer("queue", torch.zeros(runs, n_units, dtype=dtype, device=device))
        # planning updates of theta per run, for the logs
        self.register_buffer("updates", torch.zeros(runs, dtype=torch.long, device=device))
        self.register_buffer("_units", torch.arange(n_units, device=device))
        self.register_buffer("_runs", torch.arange(runs, device=device))

    def put(self, index: torch.Tensor, priority: torch.Tensor) -> None:
        """Queue ``index [R, M]`` with ``priority [R, M]``, keeping the larger priority."""
        self.queue.scatter_reduce_(1, index, priority, reduce="amax")

    def put_features(self, phi: torch.Tensor, delta: torch.Tensor, active: torch.Tensor) -> None:
        """Alg. 1 lines 15-17: every ``i`` with ``phi[i] > th1`` gets ``|delta phi[i]|``."""
        priority = (delta.unsqueeze(-1) * phi).abs()
        keep = (phi > self.th1) & active.unsqueeze(-1)
        torch.maximum(self.queue, torch.where(keep, priority, 0.0), out=self.queue)

    def plan(self, theta: torch.Tensor, transition_matrix: Callable[[], torch.Tensor],
             b: torch.Tensor, active: torch.Tensor) -> None:
        """Up to ``n_plan`` pops (Alg. 1 lines 18-24), updating ``theta [R, A, K]`` in place.

        ``transition_matrix()`` gives ``F [R, A, K, K]``; it is asked for only once some run has
        something to pop (section 3.3.1).

        Each active run pops its highest-priority feature ``i``; for every ``j != i`` (in
        increasing order) with ``max_a F_a[i, j] > th2`` and ``a = argmax_a F_a[i, j]``:
        ``delta = b_a[j] + gamma max_a' theta_a' . F_a[:, j] - theta_a[j]``,
        ``theta_a[j] += alpha delta``, and ``j`` is queued with ``|delta F_a[i, j]|``.
        """
        runs = self._runs
        F = None
        for _ in range(self.n_plan):
            priority, i = self.queue.max(dim=1)
            live = (priority > 0) & active
            if not bool(live.any()):
                break
            if F is None:
                F = transition_matrix()
            self.queue[runs, i] = torch.where(live, 0.0, priority)
            F_i, a_best = F[runs, :, i, :].max(dim=1)  # [R, K(j)]: max_a F_a[i, j], argmax
            pred = (F_i > self.th2) & (self._units != i.unsqueeze(1)) & live.unsqueeze(1)
            if self.order is PlanOrder.sequential:
                self._sweep_sequential(theta, F, b, pred, F_i, a_best)
            else:
                self._sweep_parallel(theta, F, b, pred, F_i, a_best)

    def _sweep_sequential(self, theta, F, b, pred, F_i, a_best) -> None:
        count = pred.sum(1)
        n_max = int(count.max())
        if n_max == 0:
            return
        runs, (r, n_actions, k) = self._runs, theta.shape
        # each run's predecessors j_1 < j_2 < ... (padded after the last), and all that the sweep
        # itself does not change about them, gathered once
        order = torch.where(pred, self._units, k).sort(dim=1).values[:, :n_max].clamp(max=k - 1)
        ok = (self._units[:n_max] < count.unsqueeze(1)).to(theta.dtype)  # [R, n]
        a = a_best.gather(1, order)  # [R, n]
        flat = (runs.unsqueeze(1) * n_actions + a) * k + order  # (r, a_n, j_n) in theta, b
        # columns F_a e_j as [R, n, K]: entry l of column n is F[r, a_n, l, j_n]
        columns = F.reshape(-1).take((flat - order).unsqueeze(-1) * k
                                     + self._units * k + order.unsqueeze(-1))
        q = columns @ theta.transpose(1, 2)  # [R, n, A]: theta_a' . F_a e_j before the sweep
        # an update of theta_a[j_m] moves theta_a . F e_j_n by alpha delta_m F[r, a_n, j_m, j_n]
        coupling = columns.gather(2, order.unsqueeze(1).expand(r, n_max, n_max))  # [R, n, m]
        base = b.reshape(-1)[flat] - theta.reshape(-1)[flat]  # theta_a[j] changes once only
        deltas = torch.zeros_like(ok)
        for n in range(n_max):
            delta = (base[:, n] + self.gamma * q[:, n].amax(-1)) * ok[:, n]
            deltas[:, n] = delta
            # later predecessors see this update (Alg. 1's order), through action a_n of q
            q.scatter_add_(2, a[:, n].view(r, 1, 1).expand(r, n_max, 1),
                           (self.alpha * delta).view(r, 1, 1) * coupling[:, :, n:n + 1])
        theta.view(-1).index_add_(0, flat.reshape(-1), (self.alpha * deltas).reshape(-1))
        self.queue.view(-1).scatter_reduce_(
            0, (runs.unsqueeze(1) * k + order).reshape(-1),
            (deltas * F_i.gather(1, order)).abs().reshape(-1), "amax")
        self.updates += count

    def _sweep_parallel(self, theta, F, b, pred, F_i, a_best) -> None:
        runs = self._runs.unsqueeze(1)
        j = self._units.unsqueeze(0)
        columns = F[runs, a_best, :, j]  # [R, K(j), K]
        q_next = (columns @ theta.transpose(1, 2)).amax(-1)  # [R, K(j)]
        theta_aj = theta[runs, a_best, j]
        delta = (b[runs, a_best, j] + self.gamma * q_next - theta_aj) * pred
        theta[runs, a_best, j] = theta_aj + self.alpha * delta
        torch.maximum(self.queue, (delta * F_i).abs() * pred, out=self.queue)
        self.updates += pred.sum(1)
