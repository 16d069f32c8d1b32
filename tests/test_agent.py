"""The learner (section 2): linear Q, the Boltzmann policy, Q(0), the Dyna-MG
planner and the real step that ties them together.

Every expected value is computed here, by hand or by a few lines of plain Python that follow
Alg. 1 line by line; none is the library's own output. Each example runs on both paths
(``kernel_path``: the torch definition and the compiled twins); the same examples through
``DynaAgent.learn``, fused, are in ``test_learn_by_hand.py``.
"""

from __future__ import annotations

import copy
import math

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import DynaAgent, DynaMG, LinearQ, PlanOrder, fixed_transition_matrix
from mixfs_torch.features import NGnet
from mixfs_torch.models import RewardModel, SimpleDynamics, Transition

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
GAMMA, ALPHA, TAU = 0.9, 0.1, 0.1


def t(values, dtype=F64) -> torch.Tensor:
    return torch.tensor(values, dtype=dtype)


def make_q(theta, alpha=ALPHA, gamma=GAMMA, tau=TAU, path="torch") -> LinearQ:
    theta = t(theta)
    r, a, k = theta.shape
    q = LinearQ(r, a, k, alpha, gamma, tau, F64, "cpu")
    q.theta.copy_(theta)
    return helpers.on_path(path, q)


# --- Q(0): Alg. 1 lines 9-11 ----------------------------------------------------------------------

def q0_by_hand(theta, phi, action, reward, phi_next, alpha=ALPHA, gamma=GAMMA):
    """One run: ``delta = R + gamma max_a theta_a . phi' - theta_an . phi``,
    ``theta_an += alpha delta phi``; plain lists in, plain lists out."""
    dot = lambda u, v: sum(x * y for x, y in zip(u, v, strict=True))  # noqa: E731
    delta = reward + gamma * max(dot(row, phi_next) for row in theta) - dot(theta[action], phi)
    new = [list(row) for row in theta]
    new[action] = [w + alpha * delta * p for w, p in zip(theta[action], phi, strict=True)]
    return delta, new


THETA_A = [[0.5, -0.2, 0.1, 0.3], [-0.4, 0.6, 0.2, -0.1]]     # [A=2, K=4]
THETA_B = [[-0.3, -0.1, -0.6, -0.2], [-0.5, -0.4, 0.1, -0.3]]  # Q(phi', a) < 0 for both a
PHI = [0.1, 0.6, 0.3, 0.0]
PHI_NEXT = [0.0, 0.2, 0.5, 0.3]
ZERO = [0.0, 0.0, 0.0, 0.0]


def test_q0_step_by_hand_one_run(kernel_path):
    # written out once: Q(phi', 0) = -0.04 + 0.05 + 0.09 = 0.10, Q(phi', 1) = 0.12 + 0.10 - 0.03
    # = 0.19, Q(phi, 1) = -0.04 + 0.36 + 0.06 = 0.38, so delta = -0.003 + 0.9 * 0.19 - 0.38
    q = make_q([THETA_A], path=kernel_path)
    delta = q.update(t([PHI]), torch.tensor([1]), t([-0.003]), t([PHI_NEXT]),
                     torch.tensor([True]))
    assert delta.shape == (1,)
    assert float(delta[0]) == pytest.approx(-0.212, abs=1e-12)
    expected = [THETA_A[0], [w + 0.1 * -0.212 * p for w, p in zip(THETA_A[1], PHI, strict=True)]]
    np.testing.assert_allclose(q.theta[0].numpy(), expected, rtol=0, atol=1e-12)


Q0_CASES = [
    # (theta per run, action per run, reward per run, phi' per run)
    ([THETA_A, THETA_B], [1, 0], [-0.003, 0.997], [PHI_NEXT, ZERO]),  # bootstrapped, terminal
    ([THETA_B, THETA_A], [0, 1], [-0.503, -0.003], [PHI_NEXT, PHI_NEXT]),  # max Q(phi') < 0
    ([THETA_B, THETA_B], [1, 1], [-0.503, -0.503], [ZERO, PHI_NEXT]),  # terminal vs bootstrapped
]


@pytest.mark.parametrize("case", Q0_CASES)
def test_q0_step_by_hand_two_runs(case, kernel_path):
    theta, actions, rewards, phi_next = case
    q = make_q(theta, path=kernel_path)
    phi = [PHI, [0.0, 0.25, 0.25, 0.5]]
    delta = q.update(t(phi), torch.tensor(actions), t(rewards), t(phi_next),
                     torch.tensor([True, True]))
    for r in range(2):
        d, new = q0_by_hand(theta[r], phi[r], actions[r], rewards[r], phi_next[r])
        assert float(delta[r]) == pytest.approx(d, abs=1e-12)
        np.testing.assert_allclose(q.theta[r].numpy(), new, rtol=0, atol=1e-12)
    if phi_next[0] == ZERO:
        # the terminal target is R alone: no bootstrap from the (negative) values of phi'
        assert float(delta[0]) == pytest.approx(rewards[0] - np.dot(theta[0][actions[0]], PHI))


def test_q0_inactive_runs_are_unchanged(kernel_path):
    q = make_q([THETA_A, THETA_B, THETA_A], path=kernel_path)
    before = q.theta.clone()
    delta = q.update(t([PHI, PHI, PHI]), torch.tensor([1, 0, 0]), t([-0.5, 1.0, -0.5]),
                     t([PHI_NEXT, PHI_NEXT, ZERO]), torch.tensor([False, True, False]))
    assert torch.equal(q.theta[0], before[0]) and torch.equal(q.theta[2], before[2])
    assert float(delta[0]) == 0.0 and float(delta[2]) == 0.0
    d, new = q0_by_hand(THETA_B, PHI, 0, 1.0, PHI_NEXT)
    assert float(delta[1]) == pytest.approx(d, abs=1e-12)
    np.testing.assert_allclose(q.theta[1].numpy(), new, rtol=0, atol=1e-12)


def test_values_are_theta_dot_phi_with_the_run_dimension():
    q = make_q([THETA_A, THETA_B])
    phi = t([[PHI, PHI_NEXT, ZERO], [PHI_NEXT, PHI, PHI]])  # [R=2, N=3, K]
    values = q.values(phi)
    assert values.shape == (2, 3, 2)
    theta = [THETA_A, THETA_B]
    for r in range(2):
        for n in range(3):
            for a in range(2):
                assert float(values[r, n, a]) == pytest.approx(
                    np.dot(theta[r][a], phi[r, n].tolist()), abs=1e-14)
    assert q.values(phi[:, 0]).shape == (2, 2)


def test_theta_starts_at_zero():
    q = LinearQ(3, 4, 5, ALPHA, GAMMA, TAU)
    assert q.theta.shape == (3, 4, 5) and not q.theta.any()


# --- the Boltzmann policy: pi(a | x) ~ exp(Q(x, a) / tau), inverse CDF of one uniform ----------

THETA_POLICY = [[0.10, 0.30, -0.20], [0.00, 0.10, 0.05], [-0.10, -0.05, 0.20],
                [0.20, 0.00, 0.10]]  # [A=4, K=3]
PHI_POLICY = [0.2, 0.5, 0.3]


def boltzmann_by_hand(theta=THETA_POLICY, phi=PHI_POLICY, tau=TAU) -> np.ndarray:
    q = [sum(w * p for w, p in zip(row, phi, strict=True)) for row in theta]
    e = [math.exp(v / tau) for v in q]
    return np.array([x / sum(e) for x in e])


def test_boltzmann_frequencies_match_softmax_q_over_tau(kernel_path):
    p = boltzmann_by_hand()
    assert p.min() > 0.05 and p.max() < 0.6  # a policy worth testing: no action dominates
    n = 100_000
    q = make_q([THETA_POLICY] * n, path=kernel_path)
    phi = t([PHI_POLICY]).expand(n, 3)
    u = torch.rand(n, generator=torch.Generator().manual_seed(7), dtype=F64)
    actions = q.act(phi, u)
    assert actions.shape == (n,) and actions.dtype == torch.long
    freq = np.bincount(actions.numpy(), minlength=4) / n
    np.testing.assert_allclose(freq, p, atol=5 * np.sqrt(p * (1 - p) / n).max())
    # evenly spaced uniforms: each action's count is its probability to within one
    grid = (torch.arange(n, dtype=F64) + 0.5) / n
    counts = np.bincount(q.act(phi, grid).numpy(), minlength=4)
    assert np.all(np.abs(counts - n * p) <= 1), (counts, n * p)


def test_inverse_cdf_picks_the_first_action_whose_cumulative_probability_exceeds_u(kernel_path):
    c = np.cumsum(boltzmann_by_hand())  # 4 actions
    eps = 1e-9
    us = [0.0, c[0] - eps, c[0] + eps, c[1] - eps, c[1] + eps, c[2] - eps, c[2] + eps,
          np.nextafter(1.0, 0.0)]
    expected = [0, 0, 1, 1, 2, 2, 3, 3]
    q = make_q([THETA_POLICY] * len(us), path=kernel_path)
    got = q.act(t([PHI_POLICY]).expand(len(us), 3), t(us))
    assert got.tolist() == expected


def test_inverse_cdf_at_exact_boundaries(kernel_path):
    # equal values: the cumulative probabilities are exactly 1/4, 1/2, 3/4, 1 in floats, and a
    # uniform equal to one of them is not below it, so it picks the next action
    us = [0.0, 0.25, 0.5, 0.75, np.nextafter(0.25, 0.0), np.nextafter(0.75, 0.0),
          np.nextafter(1.0, 0.0)]
    q = make_q([[[0.0, 0.0]] * 4] * len(us), path=kernel_path)
    got = q.act(t([[0.5, 0.5]]).expand(len(us), 2), t(us))
    assert got.tolist() == [0, 1, 2, 3, 0, 2, 3]


def test_a_runs_action_depends_only_on_its_own_uniform(kernel_path):
    q = make_q([THETA_POLICY] * 3, path=kernel_path)
    phi = t([PHI_POLICY]).expand(3, 3)
    a = q.act(phi, t([0.1, 0.5, 0.9]))
    b = q.act(phi, t([0.95, 0.5, 0.01]))
    assert int(a[1]) == int(b[1])


# --- the planner: Alg. 1 lines 15-24, eqs. 6-7 ----------------------------------------------------

def make_planner(runs=1, k=4, n_plan=1, th1=0.2, th2=0.3, gamma=GAMMA, alpha=ALPHA,
                 order="sequential", queue=None, path="torch") -> DynaMG:
    planner = DynaMG(runs, k, n_plan, th1, th2, gamma, alpha, order=order)
    if queue is not None:
        planner.queue.copy_(t(queue))
    return helpers.on_path(path, planner)


#: the planner's orders and paths: the compiled twin has the sequential order only
ORDER_PATHS = [("sequential", "torch"), ("sequential", "compiled"), ("parallel", "torch")]


def order_path(order, path):
    """A parametrization over ``ORDER_PATHS``, skipped where ``path`` cannot run here."""
    marks = []
    if path == "compiled" and helpers.compiled_kernels() is None:
        marks = [pytest.mark.skip(reason="no C compiler builds the kernels here")]
    return pytest.param(order, path, id=f"{order}-{path}", marks=marks)


ORDERS_ON_PATHS = [order_path(o, p) for o, p in ORDER_PATHS]


def test_put_keeps_the_larger_priority():
    planner = make_planner(runs=2, k=5)
    planner.put(torch.tensor([[1, 2], [0, 4]]), t([[0.3, 0.5], [0.2, 0.1]]))
    planner.put(torch.tensor([[1, 2], [4, 3]]), t([[0.6, 0.2], [0.05, 0.7]]))
    np.testing.assert_array_equal(planner.queue.numpy(),
                                  [[0.0, 0.6, 0.5, 0.0, 0.0], [0.2, 0.0, 0.0, 0.7, 0.1]])


def test_put_features_queues_only_phi_above_th1_with_abs_delta_phi(kernel_path):
    # run 0: phi[1] = th1 exactly is not queued (strictly greater); phi[2], phi[3] are, with
    # |delta phi|; the existing 0.7 at 0 (phi below th1) stays, 0.4 at 3 beats 0.15, 0.1 at 2
    # loses to 0.225. Run 1 is inactive, run 2 has delta = 0.
    planner = make_planner(runs=3, queue=[[0.7, 0.0, 0.1, 0.4], [0.0, 0.3, 0.0, 0.0],
                                          [0.0, 0.0, 0.2, 0.0]], path=kernel_path)
    phi = t([[0.05, 0.2, 0.45, 0.3], [0.1, 0.1, 0.7, 0.1], [0.0, 0.0, 0.9, 0.1]])
    planner.put_features(phi, t([-0.5, 2.0, 0.0]), torch.tensor([True, False, True]))
    np.testing.assert_allclose(planner.queue.numpy(),
                               [[0.7, 0.0, 0.225, 0.4], [0.0, 0.3, 0.0, 0.0],
                                [0.0, 0.0, 0.2, 0.0]], rtol=0, atol=1e-15)


def columns_to_matrix(columns) -> list[list[float]]:
    """``F_a`` from its columns: column ``j`` is ``F_a e_j``, where feature ``j`` goes, so that
    ``F_a[i][j]`` is the probability of going from ``j`` to ``i``."""
    return np.array(columns, dtype=float).T.tolist()


# The hand example of one pop, K = 4, A = 2, popping i = 0. Row 0 of F_a (into feature 0):
#   j = 0: is i itself (F0[0, 0] = 0.9 > th2 but excluded by i != j, eq. 6)
#   j = 1: max(0.2, 0.7) at a = 1: a predecessor through action 1
#   j = 2: max(0.6, 0.4) at a = 0: through action 0 (action 1 is above th2 too, but not argmax)
#   j = 3: max(0.1, 0.3) = 0.3 is not > th2: excluded
F_HAND = [
    columns_to_matrix([[0.9, 0.1, 0.0, 0.0], [0.2, 0.3, 0.5, 0.0], [0.6, 0.4, 0.0, 0.0],
                       [0.1, 0.0, 0.2, 0.7]]),
    columns_to_matrix([[0.5, 0.5, 0.0, 0.0], [0.7, 0.2, 0.0, 0.1], [0.4, 0.0, 0.6, 0.0],
                       [0.3, 0.0, 0.0, 0.7]]),
]
THETA_HAND = [[0.2, 0.1, -0.3, 0.4], [0.1, 0.5, 0.2, -0.2]]
B_HAND = [[0.0, 0.1, 0.3, -0.1], [0.2, 1.0, -0.2, 0.05]]
QUEUE_HAND = [0.9, 0.5, 0.1, 0.8]  # pops 0; 1 and 2 are queued already, 3 too (not a pred.)
ALPHA_HAND = 0.5

# j = 1, a = 1, F1 e_1 = (0.7, 0.2, 0, 0.1):
#   theta_0 . F1 e_1 = 0.14 + 0.02 + 0.04 = 0.20, theta_1 . F1 e_1 = 0.07 + 0.10 - 0.02 = 0.15
#   delta_1 = b_1[1] + 0.9 * 0.20 - theta_1[1] = 1.0 + 0.18 - 0.5 = 0.68
#   theta_1[1] = 0.5 + 0.5 * 0.68 = 0.84; priority |0.68 * F1[0, 1]| = 0.476 < 0.5 queued: 0.5
# j = 2, a = 0, F0 e_2 = (0.6, 0.4, 0, 0):
#   theta_0 . F0 e_2 = 0.12 + 0.04 = 0.16
#   theta_1 . F0 e_2 = 0.06 + 0.4 * theta_1[1]: 0.396 after j = 1's update, 0.26 before it
#   sequential: delta_2 = 0.3 + 0.9 * 0.396 + 0.3 = 0.9564, theta_0[2] = -0.3 + 0.4782 = 0.1782
#   parallel:   delta_2 = 0.3 + 0.9 * 0.260 + 0.3 = 0.8340, theta_0[2] = -0.3 + 0.4170 = 0.1170
#   priority |delta_2 * F0[0, 2]| = 0.57384 (sequential) or 0.5004 (parallel), over 0.1 queued
HAND_RESULT = {
    "sequential": ([[0.2, 0.1, 0.1782, 0.4], [0.1, 0.84, 0.2, -0.2]], [0.0, 0.5, 0.57384, 0.8]),
    "parallel": ([[0.2, 0.1, 0.117, 0.4], [0.1, 0.84, 0.2, -0.2]], [0.0, 0.5, 0.5004, 0.8]),
}


@pytest.mark.parametrize("order, path", ORDERS_ON_PATHS)
def test_one_pop_by_hand(order, path):
    planner = make_planner(n_plan=1, alpha=ALPHA_HAND, order=order, queue=[QUEUE_HAND],
                           path=path)
    theta = t([THETA_HAND])
    calls = []

    def transition_matrix(transposed=False, lazy=False):
        calls.append(transposed)
        F = t([F_HAND])
        return F.transpose(-1, -2).contiguous() if transposed else F

    planner.plan(theta, transition_matrix, t([B_HAND]), torch.tensor([True]))
    expected_theta, expected_queue = HAND_RESULT[order]
    np.testing.assert_allclose(theta[0].numpy(), expected_theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(planner.queue[0].numpy(), expected_queue, rtol=0, atol=1e-12)
    assert planner.updates.tolist() == [2]  # j = 1 and j = 2
    assert sorted(calls) == [False, True]  # F and its transpose, each asked for once


def test_sequential_and_parallel_differ_noticeably_on_the_hand_example():
    seq, par = HAND_RESULT["sequential"][0][0][2], HAND_RESULT["parallel"][0][0][2]
    assert abs(seq - par) > 0.05
    assert DynaMG(1, 4, 1, 0.2, 0.3, GAMMA, ALPHA).order is PlanOrder.sequential  # the default


def test_a_predecessors_new_priority_replaces_a_smaller_one(kernel_path):
    # j = 1's new priority beats an existing smaller one (the other half of the "larger" rule)
    planner = make_planner(n_plan=1, alpha=ALPHA_HAND, queue=[[0.9, 0.3, 0.1, 0.8]],
                           path=kernel_path)
    theta = t([THETA_HAND])
    planner.plan(theta, fixed_transition_matrix(t([F_HAND])), t([B_HAND]), torch.tensor([True]))
    assert float(planner.queue[0, 1]) == pytest.approx(0.476, abs=1e-12)


def plan_by_hand(theta, F, b, queue, n_plan, th2, gamma, alpha, order="sequential"):
    """Alg. 1 lines 18-24 for one run, on plain lists: ``theta[a][k]``, ``F[a][i][j]``,
    ``b[a][k]``, ``queue[k]`` (0: not queued). Returns theta, queue, the popped features and
    the number of updates."""
    theta, queue = copy.deepcopy(theta), list(queue)
    n_actions, k = len(theta), len(queue)
    popped, updates = [], 0
    for _ in range(n_plan):
        if max(queue) <= 0:
            break
        i = queue.index(max(queue))
        queue[i] = 0.0
        popped.append(i)
        pred = []
        for j in range(k):
            column = [F[a][i][j] for a in range(n_actions)]
            a = column.index(max(column))
            if j != i and column[a] > th2:
                pred.append((j, a))
        seen = theta if order == "sequential" else copy.deepcopy(theta)
        for j, a in pred:
            q_next = max(sum(seen[a2][m] * F[a][m][j] for m in range(k))
                         for a2 in range(n_actions))
            delta = b[a][j] + gamma * q_next - seen[a][j]
            theta[a][j] += alpha * delta
            queue[j] = max(queue[j], abs(delta * F[a][i][j]))
            updates += 1
    return theta, queue, popped, updates


def random_problem(seed, runs, n_actions=3, k=7, queued=3):
    """Planner inputs with several predecessors per feature (F entries up to 0.8 > th2)."""
    g = np.random.default_rng(seed)
    theta = g.normal(0, 0.5, (runs, n_actions, k))
    F = g.uniform(0, 0.8, (runs, n_actions, k, k))
    b = g.normal(0, 0.5, (runs, n_actions, k))
    queue = np.zeros((runs, k))
    for r in range(runs):
        queue[r, g.choice(k, queued, replace=False)] = g.uniform(0.1, 1.0, queued)
    return theta, F, b, queue


@pytest.mark.parametrize("order, path", ORDERS_ON_PATHS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_n_plan_pops_match_alg_1_by_hand(order, path, seed):
    theta, F, b, queue = random_problem(seed, runs=1)
    planner = make_planner(k=7, n_plan=5, order=order, queue=queue, path=path)
    th = t(theta)
    planner.plan(th, fixed_transition_matrix(t(F)), t(b), torch.tensor([True]))
    want_theta, want_queue, popped, updates = plan_by_hand(
        theta[0].tolist(), F[0].tolist(), b[0].tolist(), queue[0].tolist(), 5, 0.3, GAMMA,
        ALPHA, order)
    assert len(popped) == 5 and updates > 5  # each pop had predecessors
    np.testing.assert_allclose(th[0].numpy(), want_theta, rtol=0, atol=1e-13)
    np.testing.assert_allclose(planner.queue[0].numpy(), want_queue, rtol=0, atol=1e-13)
    assert int(planner.updates[0]) == updates


def test_the_two_orders_differ_over_several_pops():
    theta, F, b, queue = random_problem(0, runs=1)
    seq, _, _, _ = plan_by_hand(theta[0].tolist(), F[0].tolist(), b[0].tolist(),
                                queue[0].tolist(), 5, 0.3, GAMMA, ALPHA, "sequential")
    par, _, _, _ = plan_by_hand(theta[0].tolist(), F[0].tolist(), b[0].tolist(),
                                queue[0].tolist(), 5, 0.3, GAMMA, ALPHA, "parallel")
    assert np.abs(np.array(seq) - np.array(par)).max() > 1e-3


def test_n_plan_pops_in_priority_order(kernel_path):
    # no predecessors anywhere (F = 0): each pop only removes the highest-priority feature
    planner = make_planner(k=5, n_plan=3, queue=[[0.3, 0.9, 0.5, 0.7, 0.1]], path=kernel_path)
    theta = t([[[0.1] * 5, [0.2] * 5]])
    before = theta.clone()
    zero = fixed_transition_matrix(torch.zeros(1, 2, 5, 5, dtype=F64))
    planner.plan(theta, zero, t([[[0.0] * 5] * 2]), torch.tensor([True]))
    np.testing.assert_array_equal(planner.queue.numpy(), [[0.3, 0.0, 0.0, 0.0, 0.1]])
    assert torch.equal(theta, before) and planner.updates.tolist() == [0]
    # fewer entries than n_plan: the queue empties and planning stops
    planner = make_planner(k=5, n_plan=5, queue=[[0.0, 0.2, 0.0, 0.4, 0.0]], path=kernel_path)
    zero = fixed_transition_matrix(torch.zeros(1, 2, 5, 5, dtype=F64))
    planner.plan(theta, zero, t([[[0.0] * 5] * 2]), torch.tensor([True]))
    assert not planner.queue.any()


def test_pops_follow_priority_through_requeued_predecessors(kernel_path):
    # after the first pop the queue is (0, 0.5, 0.57384, 0.8): 3 comes next (it has no
    # predecessors but itself), then 2, re-queued by the first pop, ahead of 1
    theta, F, b = [THETA_HAND], [F_HAND], [B_HAND]
    planner = make_planner(n_plan=3, alpha=ALPHA_HAND, queue=[QUEUE_HAND], path=kernel_path)
    th = t(theta)
    planner.plan(th, fixed_transition_matrix(t(F)), t(b), torch.tensor([True]))
    want_theta, want_queue, popped, _ = plan_by_hand(THETA_HAND, F_HAND, B_HAND, QUEUE_HAND, 3,
                                                     0.3, GAMMA, ALPHA_HAND)
    assert popped == [0, 3, 2]
    np.testing.assert_allclose(th[0].numpy(), want_theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(planner.queue[0].numpy(), want_queue, rtol=0, atol=1e-12)


def test_an_empty_queue_plans_nothing_and_never_asks_for_the_transition_matrix(kernel_path):
    def transition_matrix(transposed=False, lazy=False):
        raise AssertionError("the transition matrix was asked for with nothing to pop")

    planner = make_planner(runs=2, n_plan=5, path=kernel_path)
    theta = t([THETA_HAND, THETA_HAND])
    before = theta.clone()
    planner.plan(theta, transition_matrix, t([B_HAND, B_HAND]), torch.tensor([True, True]))
    assert torch.equal(theta, before) and planner.updates.tolist() == [0, 0]
    # something queued only in a run that waits: still nothing to pop
    planner.queue[1, 2] = 0.5
    planner.plan(theta, transition_matrix, t([B_HAND, B_HAND]), torch.tensor([True, False]))
    assert torch.equal(theta, before) and float(planner.queue[1, 2]) == 0.5


def test_n_plan_zero_plans_nothing(kernel_path):
    planner = make_planner(n_plan=0, queue=[QUEUE_HAND], path=kernel_path)
    theta = t([THETA_HAND])
    # the torch path never asks for F; the compiled one looks at the queue, not at n_plan,
    # before it asks (a learn never gets here: with n_plan = 0 the agent does not plan)
    matrix = (lambda transposed=False, lazy=False: pytest.fail("asked for F")) \
        if kernel_path == "torch" else fixed_transition_matrix(t([F_HAND]))
    planner.plan(theta, matrix, t([B_HAND]), torch.tensor([True]))
    assert torch.equal(theta, t([THETA_HAND]))
    np.testing.assert_array_equal(planner.queue[0].numpy(), QUEUE_HAND)


@pytest.mark.parametrize("order, path", ORDERS_ON_PATHS)
def test_inactive_runs_do_not_plan(order, path):
    theta, F, b, queue = random_problem(3, runs=2)
    planner = make_planner(runs=2, k=7, n_plan=5, order=order, queue=queue, path=path)
    th = t(theta)
    planner.plan(th, fixed_transition_matrix(t(F)), t(b), torch.tensor([True, False]))
    np.testing.assert_array_equal(th[1].numpy(), theta[1])
    np.testing.assert_array_equal(planner.queue[1].numpy(), queue[1])
    assert int(planner.updates[1]) == 0
    want_theta, want_queue, _, _ = plan_by_hand(theta[0].tolist(), F[0].tolist(),
                                                b[0].tolist(), queue[0].tolist(), 5, 0.3,
                                                GAMMA, ALPHA, order)
    np.testing.assert_allclose(th[0].numpy(), want_theta, rtol=0, atol=1e-13)
    np.testing.assert_allclose(planner.queue[0].numpy(), want_queue, rtol=0, atol=1e-13)


@pytest.mark.parametrize("order, path", ORDERS_ON_PATHS)
def test_a_batch_of_three_planners_equals_three_single_ones(order, path):
    theta, F, b, queue = random_problem(4, runs=3)
    queue[1] = 0.0  # one run with nothing to pop, beside two that plan
    batched = make_planner(runs=3, k=7, n_plan=5, order=order, queue=queue, path=path)
    th = t(theta)
    batched.plan(th, fixed_transition_matrix(t(F)), t(b), torch.ones(3, dtype=torch.bool))
    for r in range(3):
        single = make_planner(runs=1, k=7, n_plan=5, order=order, queue=queue[r:r + 1],
                              path=path)
        th_r = t(theta[r:r + 1])
        single.plan(th_r, fixed_transition_matrix(t(F[r:r + 1])), t(b[r:r + 1]),
                    torch.ones(1, dtype=torch.bool))
        torch.testing.assert_close(th[r], th_r[0], rtol=0, atol=1e-14)
        torch.testing.assert_close(batched.queue[r], single.queue[0], rtol=0, atol=1e-14)
        assert int(batched.updates[r]) == int(single.updates[0])
    assert int(batched.updates[1]) == 0 and int(batched.updates[0]) > 0
    np.testing.assert_array_equal(th[1].numpy(), theta[1])  # the empty run is left as it was
    np.testing.assert_array_equal(batched.queue[1].numpy(), queue[1])


def test_bad_planner_values_are_refused():
    with pytest.raises(ValueError, match="n_plan"):
        DynaMG(1, 4, -1, 0.2, 0.3, GAMMA, ALPHA)
    with pytest.raises(ValueError, match="th1"):
        DynaMG(1, 4, 5, 1.5, 0.3, GAMMA, ALPHA)
    with pytest.raises(ValueError, match="th2"):
        DynaMG(1, 4, 5, 0.2, -0.1, GAMMA, ALPHA)
    with pytest.raises(ValueError):
        DynaMG(1, 4, 5, 0.2, 0.3, GAMMA, ALPHA, order="random")


# --- the real step: Alg. 1 lines 9-24 ------------------------------------------------------------

def small_agent(runs=2, plan=True, path="torch"):
    features = NGnet.from_centres([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], 0.25,
                                  runs=runs)
    q = LinearQ(runs, 2, 4, ALPHA, GAMMA, TAU)
    if not plan:
        return helpers.on_path(path, DynaAgent(q)), features
    model = SimpleDynamics(features, 2, ALPHA)
    reward = RewardModel(features, 2, ALPHA)
    agent = DynaAgent(q, model, reward, DynaMG(runs, 4, 5, 0.2, 0.3, GAMMA, ALPHA))
    helpers.on_path(path, agent)
    assert agent.fused() is (path == "compiled")  # every part compiled: the learn is one call
    return agent, features


def transition(features, x, action, reward, x_next, terminated, active):
    x, x_next = t(x), t(x_next)
    phi_next = features(x_next)
    target = torch.where(torch.tensor(terminated).unsqueeze(-1), 0.0, phi_next)
    return Transition(x=x, phi=features(x), action=torch.tensor(action), reward=t(reward),
                      x_next=x_next, phi_next=target, active=torch.tensor(active))


def test_learn_is_q0_then_models_then_queue_then_plan(kernel_path):
    agent, features = small_agent(path=kernel_path)
    g = torch.Generator().manual_seed(1)
    agent.q.theta.copy_(torch.randn(2, 2, 4, generator=g, dtype=F64) * 0.3)
    agent.model.F.copy_(torch.rand(2, 2, 4, 4, generator=g, dtype=F64))
    agent.reward.b.copy_(torch.randn(2, 2, 4, generator=g, dtype=F64) * 0.3)
    tr = transition(features, [[-0.9, 0.1], [0.1, 0.9]], [1, 0], [-0.003, 1.0],
                    [[-0.6, 0.1], [0.2, 0.7]], [False, True], [True, True])
    by_hand = copy.deepcopy(agent)
    delta = agent.learn(tr)
    want = by_hand.q.update(tr.phi, tr.action, tr.reward, tr.phi_next, tr.active)
    errors = by_hand.model.update(tr)
    by_hand.reward.update(tr)
    by_hand.planner.put_features(tr.phi, want, tr.active)
    by_hand.planner.plan(by_hand.q.theta, by_hand.model.transition_matrix, by_hand.reward.b,
                         tr.active)
    torch.testing.assert_close(delta, want, rtol=0, atol=0)
    for name, value in by_hand.state_dict().items():
        if name.startswith("_job"):  # the agent's account of its model's errors, below
            continue
        torch.testing.assert_close(agent.state_dict()[name], value, rtol=0, atol=0, msg=name)
    assert torch.equal(agent._job_feature_sq, errors.feature_sq)
    assert torch.equal(agent._job_steps, tr.active.to(F64))
    assert int(agent.planner.updates.sum()) > 0  # the example does plan


def test_without_a_planner_learn_is_q0(kernel_path):
    agent, features = small_agent(plan=False, path=kernel_path)
    tr = transition(features, [[-0.9, 0.1], [0.1, 0.9]], [1, 0], [-0.003, 1.0],
                    [[-0.6, 0.1], [0.2, 0.7]], [False, False], [True, True])
    q = copy.deepcopy(agent.q)
    delta = agent.learn(tr)
    torch.testing.assert_close(delta, q.update(tr.phi, tr.action, tr.reward, tr.phi_next,
                                               tr.active))
    torch.testing.assert_close(agent.q.theta, q.theta)
    assert not agent.plans


def test_a_step_with_nothing_queued_never_computes_a_transition_matrix(kernel_path):
    # theta = 0, b = 0 and reward 0: delta = 0, so nothing enters the queue (priority 0)
    agent, features = small_agent(path=kernel_path)
    tr = transition(features, [[-0.9, 0.1], [0.1, 0.9]], [1, 0], [0.0, 0.0],
                    [[-0.6, 0.1], [0.2, 0.7]], [False, False], [True, True])
    agent.learn(tr)
    assert not agent.planner.queue.any()
    assert not agent.model.recomputed.any()  # section 3.3.1: lazy
    tr.reward = t([0.5, 0.0])
    agent.learn(tr)
    assert agent.planner.queue[1].sum() == 0 and int(agent.model.recomputed.sum()) > 0


def test_n_plan_0_pops_nothing_and_asks_for_no_matrix(kernel_path):
    planner = make_planner(n_plan=0, queue=[QUEUE_HAND], path=kernel_path)
    theta = t([THETA_HAND])

    def transition_matrix(transposed=False, lazy=False):
        raise AssertionError("n_plan = 0 asked for the transition matrix")

    planner.plan(theta, transition_matrix, t([B_HAND]), torch.tensor([True]))
    assert theta.tolist() == [THETA_HAND] and planner.queue.tolist() == [QUEUE_HAND]
    assert planner.updates.tolist() == [0]


def test_the_fused_learn_with_n_plan_0_refreshes_no_matrix():
    """The fused call by itself (``learn`` does not plan with ``n_plan = 0``, ``plans``): the
    learn's parts without the pops; the step's features are queued, and no matrix is
    refreshed."""
    if helpers.compiled_kernels() is None:
        pytest.skip("no C compiler builds the kernels here")
    agent, features = small_agent(path="compiled")
    agent.planner.n_plan = 0
    tr = transition(features, [[-0.9, 0.1], [0.1, 0.9]], [1, 0], [0.5, 1.0],
                    [[-0.6, 0.1], [0.2, 0.7]], [False, False], [True, True])
    by_hand = copy.deepcopy(agent)
    agent._learn_fused(tr)
    delta = by_hand.q.update(tr.phi, tr.action, tr.reward, tr.phi_next, tr.active)
    by_hand.model.update(tr)
    by_hand.reward.update(tr)
    by_hand.planner.put_features(tr.phi, delta, tr.active)  # and no plan
    for name, value in by_hand.state_dict().items():
        if not name.startswith("_job"):
            torch.testing.assert_close(agent.state_dict()[name], value, rtol=0, atol=0, msg=name)
    assert agent.planner.queue.any()  # something to pop, but no pops
    assert agent.model._stale.all() and not agent.model.recomputed.any()


def test_a_planner_without_models_is_refused():
    q = LinearQ(1, 2, 4, ALPHA, GAMMA, TAU)
    with pytest.raises(ValueError, match="model"):
        DynaAgent(q, planner=DynaMG(1, 4, 5, 0.2, 0.3, GAMMA, ALPHA))


# --- the queue is agent state: it survives the end of an episode ----------------------------------

def test_the_queue_survives_an_episode_end():
    nav = helpers.rollout(helpers.compose("navigate", "agent=dyna_mixfs", runs=2, episodes=4))
    planner = nav.agent.planner
    at_reset, at_put = [], []
    reset, put_features = nav.task.reset, planner.put_features

    def spy_reset(mask=None):
        before = planner.queue.clone()
        position = reset(mask)
        at_reset.append((before, planner.queue.clone()))
        return position

    def spy_put_features(phi, delta, active):
        at_put.append(planner.queue.clone())
        put_features(phi, delta, active)

    nav.task.reset, planner.put_features = spy_reset, spy_put_features
    carried = 0  # episode ends with something queued for the run that ended
    while not nav.finished:
        done = nav.step()
        if not bool(done.any()):
            continue
        after = planner.queue.clone()
        before_reset, after_reset = at_reset[-1]
        assert torch.equal(before_reset, after_reset)  # the environment's reset leaves it
        assert torch.equal(after_reset, after)
        carried += int((after[done] > 0).any(dim=1).sum())
        if not nav.finished:
            nav.step()
            assert torch.equal(at_put[-1], after)  # the next episode starts from that queue
    assert carried >= 1
    assert int(nav.episode.min()) == 4
