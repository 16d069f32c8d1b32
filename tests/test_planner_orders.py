"""The planner's orders (Alg. 1 lines 18-24): ``reference``, the sweep written out as
Alg. 1 reads, holds ``sequential``, the fast one, equal; ``parallel`` is an approximation that
differs from both where the order matters.

The hand example's expected values are worked out here from Alg. 1's formulas, not taken from
the library.
"""

from __future__ import annotations

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import DynaMG, PlanOrder, fixed_transition_matrix

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
GAMMA, ALPHA, TH1, TH2 = 0.9, 0.1, 0.2, 0.3
# sequential accumulates theta_a' . F_a e_j through the coupling tensor, reference recomputes
# it: the same sums in another order, equal up to round-off
RTOL, ATOL = 1e-12, 1e-14


def t(values) -> torch.Tensor:
    return torch.tensor(values, dtype=F64)


def plan(order, theta, F, b, queue, active, n_plan=5, alpha=ALPHA, path="torch"):
    """``plan`` on copies, on ``path`` (the compiled twin has the sequential order only);
    returns theta, the queue and the updates per run."""
    runs, k = np.shape(queue)
    planner = helpers.on_path(path, DynaMG(runs, k, n_plan, TH1, TH2, GAMMA, alpha, order=order))
    planner.queue.copy_(t(queue))
    theta = t(theta)
    planner.plan(theta, fixed_transition_matrix(t(F)), t(b), torch.tensor(active))
    return theta.numpy(), planner.queue.numpy(), planner.updates.tolist()


def test_reference_is_a_choice_of_the_config():
    assert PlanOrder("reference") is PlanOrder.reference
    assert DynaMG(1, 3, 1, TH1, TH2, GAMMA, ALPHA, order="reference").order is PlanOrder.reference


# --- a hand example: 2 runs, A = 2, K = 3, one pop each ----------------------------------------
# F[r][a][i][j]: from feature j to feature i; theta[r][a][k], b[r][a][k], queue[r][k].
F_HAND = [
    [[[0.1, 0.0, 0.2], [0.6, 0.9, 0.1], [0.3, 0.1, 0.0]],
     [[0.0, 0.2, 0.8], [0.4, 0.0, 0.5], [0.2, 0.3, 0.1]]],
    [[[0.0, 0.5, 0.1], [0.2, 0.0, 0.7], [0.9, 0.3, 0.0]],
     [[0.3, 0.1, 0.0], [0.0, 0.6, 0.2], [0.35, 0.8, 0.4]]],
]
THETA_HAND = [[[0.5, -0.2, 0.3], [0.1, 0.4, -0.6]],
              [[-0.2, 0.3, 0.1], [0.4, -0.1, 0.2]]]
B_HAND = [[[0.2, 0.0, 0.1], [-0.1, 0.3, 0.4]],
          [[0.5, 0.1, 0.0], [0.0, -0.3, 0.2]]]
QUEUE_HAND = [[0.1, 0.9, 0.0], [0.0, 0.3, 0.7]]
ALPHA_HAND = 0.5

# Run 0 pops i = 1. Row 1: F_0[1, :] = (0.6, 0.9, 0.1), F_1[1, :] = (0.4, 0.0, 0.5).
#   j = 0: max(0.6, 0.4) = 0.6 > th2 at a = 0; j = 1 is i; j = 2: max(0.1, 0.5) = 0.5 at a = 1.
#   j = 0, a = 0, F_0 e_0 = (0.1, 0.6, 0.3):
#     theta_0 . F_0 e_0 = 0.05 - 0.12 + 0.09 = 0.02, theta_1 . F_0 e_0 = 0.01 + 0.24 - 0.18 = 0.07
#     delta = b_0[0] + 0.9 * 0.07 - theta_0[0] = 0.2 + 0.063 - 0.5 = -0.237
#     theta_0[0] = 0.5 + 0.5 * -0.237 = 0.3815; put 0 with |-0.237 * 0.6| = 0.1422 > 0.1 queued
#   j = 2, a = 1, F_1 e_2 = (0.8, 0.5, 0.1):
#     theta_0 . F_1 e_2 = 0.8 theta_0[0] - 0.1 + 0.03: 0.2352 after j = 0's update (0.33 before)
#     theta_1 . F_1 e_2 = 0.08 + 0.2 - 0.06 = 0.22
#     in order:  delta = 0.4 + 0.9 * 0.2352 + 0.6 = 1.21168, theta_1[2] = -0.6 + 0.60584 = 0.00584
#     parallel:  delta = 0.4 + 0.9 * 0.33 + 0.6 = 1.297, theta_1[2] = -0.6 + 0.6485 = 0.0485
#     put 2 with |delta * 0.5|: 0.60584 (in order) or 0.6485 (parallel)
# Run 1 pops i = 2. Row 2: G_0[2, :] = (0.9, 0.3, 0.0), G_1[2, :] = (0.35, 0.8, 0.4).
#   j = 0: 0.9 at a = 0; j = 1: 0.8 at a = 1; j = 2 is i (G_1[2, 2] = 0.4 > th2 all the same).
#   j = 0, a = 0, G_0 e_0 = (0.0, 0.2, 0.9):
#     theta_0 . G_0 e_0 = 0.06 + 0.09 = 0.15, theta_1 . G_0 e_0 = -0.02 + 0.18 = 0.16
#     delta = 0.5 + 0.9 * 0.16 + 0.2 = 0.844, theta_0[0] = -0.2 + 0.422 = 0.222
#     put 0 with |0.844 * 0.9| = 0.7596
#   j = 1, a = 1, G_1 e_1 = (0.1, 0.6, 0.8):
#     theta_0 . G_1 e_1 = 0.1 theta_0[0] + 0.18 + 0.08: 0.2822 after j = 0's update (0.24 before)
#     theta_1 . G_1 e_1 = 0.04 - 0.06 + 0.16 = 0.14
#     in order:  delta = -0.3 + 0.9 * 0.2822 + 0.1 = 0.05398, theta_1[1] = -0.1 + 0.02699
#     parallel:  delta = -0.3 + 0.9 * 0.24 + 0.1 = 0.016, theta_1[1] = -0.1 + 0.008
#     put 1 with |delta * 0.8| = 0.043184 or 0.0128: the 0.3 queued stays
IN_ORDER = ([[[0.3815, -0.2, 0.3], [0.1, 0.4, 0.00584]],
             [[0.222, 0.3, 0.1], [0.4, -0.07301, 0.2]]],
            [[0.1422, 0.0, 0.60584], [0.7596, 0.3, 0.0]])
PARALLEL = ([[[0.3815, -0.2, 0.3], [0.1, 0.4, 0.0485]],
             [[0.222, 0.3, 0.1], [0.4, -0.092, 0.2]]],
            [[0.1422, 0.0, 0.6485], [0.7596, 0.3, 0.0]])
HAND = {"reference": IN_ORDER, "sequential": IN_ORDER, "parallel": PARALLEL}

#: the condition is a string, so that it is judged when the test runs, not on import
_NO_KERNELS = pytest.mark.skipif("helpers.compiled_kernels() is None",
                                 reason="no C compiler builds the kernels here")
#: every order on the torch path, and the sequential one on the compiled path too
ORDERS_ON_PATHS = [pytest.param("reference", "torch", id="reference-torch"),
                   pytest.param("sequential", "torch", id="sequential-torch"),
                   pytest.param("sequential", "compiled", id="sequential-compiled",
                                marks=_NO_KERNELS),
                   pytest.param("parallel", "torch", id="parallel-torch")]


@pytest.mark.parametrize("order, path", ORDERS_ON_PATHS)
def test_one_pop_per_run_by_hand(order, path):
    theta, queue, updates = plan(order, THETA_HAND, F_HAND, B_HAND, QUEUE_HAND, [True, True],
                                 n_plan=1, alpha=ALPHA_HAND, path=path)
    want_theta, want_queue = HAND[order]
    np.testing.assert_allclose(theta, want_theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(queue, want_queue, rtol=0, atol=1e-12)
    assert updates == [2, 2]


def test_parallel_differs_from_reference_where_the_order_matters():
    ref = plan("reference", THETA_HAND, F_HAND, B_HAND, QUEUE_HAND, [True, True], n_plan=1,
               alpha=ALPHA_HAND)
    par = plan("parallel", THETA_HAND, F_HAND, B_HAND, QUEUE_HAND, [True, True], n_plan=1,
               alpha=ALPHA_HAND)
    assert np.abs(ref[0] - par[0]).max() > 0.01  # theta_1[2] of run 0: 0.00584 against 0.0485
    assert np.abs(ref[1] - par[1]).max() > 0.01


@pytest.mark.parametrize("order, path", [p for p in ORDERS_ON_PATHS if p.values[0] != "parallel"])
def test_an_inactive_run_is_left_as_it_was(order, path):
    theta, queue, updates = plan(order, THETA_HAND, F_HAND, B_HAND, QUEUE_HAND,
                                 [True, False], n_plan=1, alpha=ALPHA_HAND, path=path)
    np.testing.assert_array_equal(theta[1], THETA_HAND[1])
    np.testing.assert_array_equal(queue[1], QUEUE_HAND[1])
    np.testing.assert_allclose(theta[0], IN_ORDER[0][0], rtol=0, atol=1e-12)
    assert updates == [2, 0]


# --- random problems: reference and sequential agree ------------------------------------------

def random_problem(seed, k, runs=3, n_actions=4):
    """Entries of F in [0, 1], so most features have several predecessors above th2; about a
    third of the queue empty."""
    g = np.random.default_rng(seed)
    theta = g.normal(0, 0.5, (runs, n_actions, k))
    F = g.uniform(0, 1, (runs, n_actions, k, k))
    b = g.normal(0, 0.5, (runs, n_actions, k))
    queue = g.uniform(0.05, 1.0, (runs, k)) * (g.random((runs, k)) < 0.6)
    queue[:, 0] = 0.5  # no run starts empty unless a case says so
    return theta, F, b, queue


# (seed, K, active, a run whose queue is empty)
CASES = [
    (0, 12, [True, True, True], None),
    (1, 14, [True, False, True], None),
    (2, 16, [False, True, True], 2),
    (3, 18, [True, True, False], 0),
    (4, 20, [True, True, True], 1),
]


@pytest.mark.parametrize("path", [pytest.param("torch"),
                                  pytest.param("compiled", marks=_NO_KERNELS)])
@pytest.mark.parametrize("seed, k, active, empty", CASES)
def test_reference_and_sequential_agree_on_random_problems(seed, k, active, empty, path):
    theta, F, b, queue = random_problem(seed, k)
    if empty is not None:
        queue[empty] = 0.0
    ref = plan("reference", theta, F, b, queue, active)
    seq = plan("sequential", theta, F, b, queue, active, path=path)
    np.testing.assert_allclose(ref[0], seq[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(ref[1], seq[1], rtol=RTOL, atol=ATOL)
    assert ref[2] == seq[2]
    for r in range(3):
        if active[r] and r != empty:
            assert ref[2][r] > 5 * 2  # five pops, each with several predecessors
        else:  # a run that waits or has nothing queued does nothing
            assert ref[2][r] == 0
            np.testing.assert_array_equal(ref[0][r], theta[r])
            np.testing.assert_array_equal(ref[1][r], queue[r])
    # the case is one where the order matters
    par = plan("parallel", theta, F, b, queue, active)
    assert np.abs(par[0] - ref[0]).max() > 1e-3
