"""MG prioritized sweeping over a dense per-run queue (Alg. 1 lines 15-24, eqs. 6-7)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from mixfs_torch.choices import PlanOrder
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.rules import check_args


def fixed_transition_matrix(F: torch.Tensor) -> Callable[..., torch.Tensor]:
    """Fixed matrices ``F [R, A, K, K]`` in the form ``DynaMG.plan`` asks for them, like a
    model's ``transition_matrix(transposed=False, lazy=False)`` method (for planning on a given
    model; ``lazy``, which the compiled planner passes, changes nothing: ``F`` is at hand)."""
    F_t = F.transpose(-1, -2).contiguous()

    def transition_matrix(transposed: bool = False, lazy: bool = False) -> torch.Tensor:
        return F_t if transposed else F

    return transition_matrix


@has_twin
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
    name = "dyna_mg"  # what metrics.json's agent.planner calls it

    def __init__(self, runs: int, n_units: int, n_plan: int, th1: float, th2: float,
                 gamma: float, alpha: float, order: PlanOrder | str = PlanOrder.sequential,
                 dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        from mixfs_torch.schema import DynaMGConfig  # the rule of every argument

        check_args(DynaMGConfig, n_plan=n_plan, th1=th1, th2=th2, gamma=gamma, alpha=alpha,
                   order=order)
        super().__init__()
        self.n_plan, self.th1, self.th2 = int(n_plan), float(th1), float(th2)
        self.gamma, self.alpha = float(gamma), float(alpha)
        self.order = PlanOrder(order)
        self.register_buffer("queue", torch.zeros(runs, n_units, dtype=dtype, device=device))
        # planning updates of theta per run, for the logs
        self.register_buffer("updates", torch.zeros(runs, dtype=torch.long, device=device))
        self.register_buffer("_units", torch.arange(n_units, device=device))
        self.register_buffer("_runs", torch.arange(runs, device=device))
        self._offset_cache: tuple | None = None
        self.kernels = None  # compiled twins of put_features and plan (mixfs_torch.kernels)

    def put(self, index: torch.Tensor, priority: torch.Tensor) -> None:
        """Queue ``index [R, M]`` with ``priority [R, M]``, keeping the larger priority."""
        self.queue.scatter_reduce_(1, index, priority, reduce="amax")

    def put_features(self, phi: torch.Tensor, delta: torch.Tensor, active: torch.Tensor) -> None:
        """Alg. 1 lines 15-17: every ``i`` with ``phi[i] > th1`` gets ``|delta phi[i]|``.

        All ``i`` of all runs in one ``maximum``:
        ``queue[r, i] = max(queue[r, i], |delta_n phi_n[i]|)`` where ``phi_n[i] > th1`` and the
        run is active, with ``phi [R, K] = phi_n``, ``delta [R] = delta_n`` (the TD error of
        line 10) and ``active [R]``; elsewhere the put is of priority 0, which changes nothing.
        """
        if self.kernels is not None:
            self.kernels.put_features(self.queue, phi, delta, active, self.th1)
            return
        priority = (delta.unsqueeze(-1) * phi).abs()
        keep = (phi > self.th1) & active.unsqueeze(-1)
        torch.maximum(self.queue, torch.where(keep, priority, 0.0), out=self.queue)

    def plan(self, theta: torch.Tensor, transition_matrix: Callable[..., torch.Tensor],
             b: torch.Tensor, active: torch.Tensor) -> None:
        """Up to ``n_plan`` pops (Alg. 1 lines 18-24), updating ``theta [R, A, K]`` in place.

        ``transition_matrix()`` gives ``F [R, A, K, K]`` and ``transition_matrix(transposed=True)``
        its contiguous transpose (a model's ``transition_matrix`` method); they are asked for only
        once some run has something to pop (section 3.3.1).

        Each active run pops its highest-priority feature ``i``; for every ``j != i`` (in
        increasing order) with ``max_a F_a[i, j] > th2`` and ``a = argmax_a F_a[i, j]``:
        ``delta = b_a[j] + gamma max_a' theta_a' . F_a[:, j] - theta_a[j]``,
        ``theta_a[j] += alpha delta``, and ``j`` is queued with ``|delta F_a[i, j]|``.

        The pop (lines 19-20) and ``pred(i)`` (eqs. 6-7) are shared by every order; the sweep
        over ``pred(i)`` (lines 21-24) is ``_sweep_sequential``, ``_sweep_parallel`` or
        ``_sweep_reference``. Per pop, for every run at once:

        - ``i [R]``: ``i_r = argmax_k queue[r, k]``, ``priority [R]`` its priority;
          ``live [R]``: the run is active and ``priority > 0`` (its queue is not empty);
        - ``rows``: ``F`` as ``[R A K(i), K(j)]``, row ``(r A + a) K + i`` is ``F_a[i, :]``;
          ``columns``: ``F^T`` as ``[R A K(j), K(i)]``, row ``(r A + a) K + j`` is
          ``F_a e_j = F_a[:, j]``; ``first_row [R, A] = (r A + a) K``;
        - ``F_i [R, K(j)] = max_a F_a[i, j]`` and ``a_best [R, K(j)]`` its ``argmax_a``;
        - ``pred [R, K(j)]``: ``(j, a_best[r, j]) in pred(i_r)``, i.e. ``j != i_r`` and
          ``F_i[r, j] > th2``, and only where the run is live.
        """
        if self.kernels is not None and self.order is PlanOrder.sequential:
            # as the torch loop below: no pop, no matrix, where n_plan is 0
            if self.n_plan > 0 and self.kernels.any_queued(self.queue, active):
                F_t = transition_matrix(transposed=True)
                # F's rows where the model has them at hand, else the kernel reads F^T's columns
                self.kernels.plan(theta, transition_matrix(lazy=True), F_t, b, self.queue,
                                  active, self.updates, self.n_plan, self.th2, self.gamma,
                                  self.alpha)
            return
        (r, n_actions, k), queue = theta.shape, self.queue
        rows = None
        for _ in range(self.n_plan):
            priority, i = queue.max(dim=1)
            live = (priority > 0) & active
            if rows is None:
                if not bool(live.any()):
                    break
                # F as [R * A * K(i), K(j)] and F^T as [R * A * K(j), K(i)]: one row per gather
                F = transition_matrix()
                rows = F.reshape(-1, k)
                columns = transition_matrix(transposed=True).reshape(-1, k)
                first_row, run_offset, units = self._offsets(r, n_actions, k)
            # pop: the popped priority becomes 0 where the run is live, and stays where it waits
            i1 = i.unsqueeze(1)
            queue.scatter_(1, i1, torch.where(live, 0.0, priority).unsqueeze(1))
            F_i = rows.index_select(0, (first_row + i1).view(-1)).view(r, n_actions, k)
            F_i, a_best = F_i.max(dim=1)  # max_a F_a[i, j] and its argmax, [R, K(j)]
            # a run that is not live has no predecessors, nor is i its own
            pred = (F_i > self.th2) & live.unsqueeze(1)
            pred.scatter_(1, i1, False)
            if self.order is PlanOrder.sequential:
                swept = self._sweep_sequential(theta, columns, b, pred, F_i, a_best,
                                               run_offset, units)
            else:
                if self.order is PlanOrder.parallel:
                    self._sweep_parallel(theta, columns, b, pred, F_i, a_best, run_offset, units)
                else:
                    self._sweep_reference(theta, F, b, i, pred, a_best)
                swept = False  # it does not know without a sync; the check below makes one
            if not swept and not bool(live.any()):
                break  # nothing live now means nothing live in the pops left either

    def _offsets(self, r: int, n_actions: int, k: int) -> tuple[torch.Tensor, ...]:
        """Index arithmetic that depends only on the shapes, made once: the first row of each
        ``(r, a)`` block of ``F`` as rows, ``[R, A]``; each run's offset ``r A K`` in
        ``theta.view(-1)``, ``[R, 1]``; and the units ``0 .. K-1``."""
        key = (r, n_actions, k, self._runs.device)
        if self._offset_cache is None or self._offset_cache[0] != key:
            actions = torch.arange(n_actions, device=self._runs.device)
            run_offset = (self._runs * (n_actions * k)).unsqueeze(1)
            self._offset_cache = (key, (run_offset + actions * k, run_offset, self._units))
        return self._offset_cache[1]

    def _sweep_sequential(self, theta, columns, b, pred, F_i, a_best, run_offset,
                          units) -> bool:
        """Alg. 1 lines 21-24 in Alg. 1's order, one short loop of small steps per pop.

        Each run's predecessors ``j_1 < j_2 < ... < j_n``, with ``a_n = a_best[j_n]``, are
        distinct, so ``theta_{a_n}[j_n]`` changes only at its own update, and an update before
        ``n`` moves ``theta_a' . F_{a_n} e_{j_n}`` only through that one entry::

            gamma theta_a' . F_{a_n} e_{j_n} (seen by n)
                = gamma theta_a' . F_{a_n} e_{j_n} (before the sweep)
                  + sum over m < n with a_m = a' of  alpha gamma delta_m F_{a_n}[j_m, j_n]
            delta_n = b_{a_n}[j_n] - theta_{a_n}[j_n] + max_a' (the line above)

        and the updates ``theta_{a_n}[j_n] += alpha delta_n`` and the puts
        ``|delta_n F_{a_n}[i, j_n]|`` are made at the end, all at once. Variables (``n``, ``m``
        index predecessors, padded to the largest count ``n_max`` of any run):

        - ``order[r, n] = j_n``, ``a[r, n] = a_n``, ``padding [R, n]``: past the run's last;
        - ``flat[r, n]``: the place of ``theta_{a_n}[j_n]`` in ``theta.view(-1)``;
        - ``col[r, n, :] = F_{a_n}[:, j_n] = F_{a_n} e_{j_n}``;
        - ``q[r, n, a'] = gamma theta_a' . F_{a_n} e_{j_n}``, kept current by the loop;
        - ``coupling[r, n, m] = alpha gamma F_{a_n}[j_m, j_n]``;
        - ``base[r, n] = b_{a_n}[j_n] - theta_{a_n}[j_n]``; ``delta [R, n] = delta_n``.

        Returns whether some run had a predecessor. ``_sweep_reference`` is its plain twin.
        """
        count = pred.sum(1)
        n_max = int(count.max())
        if n_max == 0:
            return False
        (r, _, k), gamma = theta.shape, self.gamma
        # each run's predecessors j_1 < j_2 < ... (padded with K after the last), and all that
        # the sweep itself does not change about them, gathered once
        order = torch.where(pred, units, k).topk(n_max, dim=1, largest=False).values
        padding = order == k
        order.clamp_(max=k - 1)
        a = a_best.gather(1, order)  # [R, n]
        flat = a * k + order + run_offset  # (r, a_n, j_n) in theta.view(-1), b.view(-1)
        col = columns.index_select(0, flat.view(-1)).view(r, n_max, k)  # F_a e_j, the successors
        # gamma theta_a' . F_a e_j before the sweep, [R, n, A]
        q = torch.bmm(gamma * col, theta.transpose(1, 2))
        # an update of theta_a[j_m] moves theta_a . F e_j_n by alpha delta_m F[r, a_n, j_m, j_n]
        coupling = (self.alpha * gamma) * col.gather(
            2, order.unsqueeze(1).expand(r, n_max, n_max))  # [R, n, m]
        base = (b - theta).view(-1).take(flat)  # b_a[j] - theta_a[j]: theta_a[j] changes once
        q_rows, base_n = q.unbind(1), base.unbind(1)
        coupling_m = coupling.unsqueeze(-1).unbind(2)  # [R, n, 1] each
        a_m = a.view(r, 1, n_max, 1).expand(r, n_max, n_max, 1).unbind(2)
        deltas = []
        for n in range(n_max):
            delta = base_n[n] + q_rows[n].amax(-1)
            deltas.append(delta)
            if n + 1 < n_max:
                # later predecessors see this update (Alg. 1's order), through action a_n of q
                q.scatter_add_(2, a_m[n], delta.view(r, 1, 1) * coupling_m[n])
        delta = torch.stack(deltas, 1).masked_fill_(padding, 0.0)  # the padding does nothing
        theta.view(-1).index_add_(0, flat.view(-1), (self.alpha * delta).view(-1))
        self.queue.scatter_reduce_(1, order, (delta * F_i.gather(1, order)).abs(), "amax")
        self.updates.add_(count)
        return True

    def _sweep_parallel(self, theta, columns, b, pred, F_i, a_best, run_offset, units) -> None:
        """Lines 21-24 for all of ``pred(i)`` at once, from the ``theta`` before the pop (an
        approximation of Alg. 1's order): for every ``j`` with ``a = a_best[j]``,
        ``delta_j = b_a[j] + gamma max_a' theta_a' . F_a e_j - theta_a[j]`` (0 where ``j`` is
        not a predecessor), ``theta_a[j] += alpha delta_j``, put ``|delta_j F_a[i, j]|``.

        - ``flat[r, j]``: the place of ``theta_{a_j}[j]`` (and ``b_{a_j}[j]``) in ``.view(-1)``;
        - ``col[r, j, :] = F_{a_j}[:, j] = F_{a_j} e_j``, ``[R, K(j), K]``;
        - ``q_next[r, j] = max_a' theta_a' . F_{a_j} e_j``; ``delta [R, K(j)] = delta_j``.
        """
        (r, _, k) = theta.shape
        flat = a_best * k + units + run_offset  # (r, a_j, j) in theta.view(-1), b.view(-1)
        col = columns.index_select(0, flat.view(-1)).view(r, k, k)  # F_a e_j, [R, j, K]
        q_next = (col @ theta.transpose(1, 2)).amax(-1)  # [R, K(j)]
        delta = ((b - theta).view(-1).take(flat) + self.gamma * q_next) * pred
        theta.view(-1).index_add_(0, flat.view(-1), (self.alpha * delta).view(-1))
        torch.maximum(self.queue, (delta * F_i).abs() * pred, out=self.queue)
        self.updates.add_(pred.sum(1))

    def _sweep_reference(self, theta, F, b, i, pred, a_best) -> None:
        """Alg. 1 lines 21-24 as they read, the plain twin of ``_sweep_sequential`` (slow).

        For ``j = 0, 1, .., K-1`` in increasing order, in every run where ``(j, a)`` is in
        ``pred(i)`` with ``a = a_best[j]``::

            delta = b_a[j] + gamma max_a' theta_a' . F_a e_j - theta_a[j]
            theta_a[j] += alpha delta
            put j with priority |delta F_a[i, j]|     (keeping the larger one)

        so each update is seen by the next ``j``. The runs go together, ``j`` by ``j``; where
        ``pred[r, j]`` is false (every ``j`` of a run that is not live) nothing changes.
        ``theta [R, A, K]``, ``F [R, A, K, K]``, ``b [R, A, K]``; ``i [R]``, ``pred [R, K]``
        and ``a_best [R, K]`` from the pop.
        """
        runs, queue = self._runs, self.queue
        for j in range(theta.shape[-1]):
            is_pred, a = pred[:, j], a_best[:, j]  # [R] each
            F_a_e_j = F[runs, a, :, j]  # [R, K]
            q_next = (theta @ F_a_e_j.unsqueeze(-1)).squeeze(-1).amax(-1)  # max over a', [R]
            theta_a_j = theta[runs, a, j]
            delta = b[runs, a, j] + self.gamma * q_next - theta_a_j
            theta[runs, a, j] = torch.where(is_pred, theta_a_j + self.alpha * delta, theta_a_j)
            priority = (delta * F[runs, a, i, j]).abs()
            queue[:, j] = torch.where(is_pred, torch.maximum(queue[:, j], priority), queue[:, j])
            self.updates.add_(is_pred)
