"""An independent planner: Alg. 1's planning (lines 15-24 with eqs. 6-7) for one run, written
here from the paper's lines with plain Python lists and a priority queue of its own (a heap),
sharing no code with the package, against the package's exact orders (``sequential`` and
``reference``) on both paths. The random problems are built to hold what the hand examples hold
one at a time: ties in the queue's maximum and in ``argmax_a``, transition entries exactly at
``th2``, features exactly at ``th1``, ``th1 = 0``, ``th2 = 0``, exact zeros, a run that waits,
one unit, one action. The ``parallel`` order is an approximation by design: its own tests are in
``test_planner_orders.py`` and ``test_agent.py``.

Where the paper leaves a choice open, the oracle takes the package's documented one
(docs/design.md): a put of an index already queued keeps the larger priority, and a put of
priority 0 queues nothing; ties go to the lowest index, in the queue and in ``argmax_a``; the
predecessors of a pop are swept in increasing ``j``.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import DynaMG, fixed_transition_matrix

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
GAMMA, ALPHA = 0.9, 0.1


# --- the oracle ------------------------------------------------------------------------------

class PQueue:
    """The paper's PQueue: ``put(i, p)`` and ``pop()``, which removes and returns the element of
    the highest priority. A heap of ``(-priority, i)``, so that of equal priorities the lowest
    index comes first; an entry whose priority was raised since is skipped when it surfaces."""

    def __init__(self, priorities: list[float]) -> None:
        self.priority: dict[int, float] = {}
        self.heap: list[tuple[float, int]] = []
        for i, p in enumerate(priorities):
            self.put(i, p)

    def put(self, i: int, p: float) -> None:
        if p <= 0.0:
            return  # priority 0 is no element
        if p > self.priority.get(i, 0.0):
            self.priority[i] = p
            heapq.heappush(self.heap, (-p, i))

    def empty(self) -> bool:
        return not self.priority

    def pop(self) -> int:
        while True:
            p, i = heapq.heappop(self.heap)
            if self.priority.get(i) == -p:
                del self.priority[i]
                return i

    def dense(self, k: int) -> list[float]:
        return [self.priority.get(i, 0.0) for i in range(k)]


@dataclass
class Seen:
    """What a sweep met, to show that the problems hold the boundaries they are built for."""

    queue_ties: int = 0  # pops whose highest priority was held by more than one index
    argmax_ties: int = 0  # predecessors whose max_a F_a[i, j] more than one action has
    at_th2: int = 0  # (i, j) with max_a F_a[i, j] exactly th2, j != i: not predecessors
    self_above_th2: int = 0  # a popped i with max_a F_a[i, i] > th2: not its own predecessor
    zero_puts: int = 0  # backups whose priority |delta F_a[i, j]| is exactly 0
    popped: list[int] = field(default_factory=list)


def pred(F: list, i: int, th2: float, seen: Seen) -> list[tuple[int, int]]:
    """Eqs. 6-7: every ``(j, a)`` with ``j != i``, ``a = argmax_a' F_a'[i, j]`` and
    ``F_a[i, j] > th2``, ``j`` in increasing order."""
    found = []
    for j in range(len(F[0])):
        column = [F_a[i][j] for F_a in F]
        a = max(range(len(F)), key=column.__getitem__)  # max gives the first of equal ones
        if j == i:
            seen.self_above_th2 += column[a] > th2
            continue
        if column[a] == th2:
            seen.at_th2 += 1
        if column[a] > th2:
            found.append((j, a))
            seen.argmax_ties += column.count(column[a]) > 1
    return found


def put_features(queue: PQueue, phi: list[float], delta: float, th1: float) -> None:
    """Alg. 1 lines 15-17."""
    for i, p in enumerate(phi):
        if p > th1:
            queue.put(i, abs(delta * p))


def plan(theta: list, F: list, b: list, queue: PQueue, n_plan: int, th2: float,
         gamma: float = GAMMA, alpha: float = ALPHA) -> tuple[int, Seen]:
    """Alg. 1 lines 18-24 on one run's ``theta[a][k]``, ``F[a][i][j]`` (from ``j`` to ``i``),
    ``b[a][k]``, in place; returns the number of backups and what the sweeps met."""
    k, updates, seen = len(theta[0]), 0, Seen()
    for _ in range(n_plan):  # line 18
        if queue.empty():  # line 19
            break
        top = max(queue.priority.values())
        seen.queue_ties += sum(p == top for p in queue.priority.values()) > 1
        i = queue.pop()  # line 20
        seen.popped.append(i)
        for j, a in pred(F, i, th2, seen):  # line 21
            F_a_e_j = [F[a][m][j] for m in range(k)]
            best = max(sum(w * f for w, f in zip(theta_a, F_a_e_j, strict=True))
                       for theta_a in theta)
            delta = b[a][j] + gamma * best - theta[a][j]  # line 22
            theta[a][j] = theta[a][j] + alpha * delta  # line 23
            priority = abs(delta * F[a][i][j])
            seen.zero_puts += priority == 0.0
            queue.put(j, priority)  # line 24
            updates += 1
    return updates, seen


# --- the problems ------------------------------------------------------------------------------

@dataclass
class Problem:
    theta: np.ndarray  # [R, A, K]
    F: np.ndarray  # [R, A, K(i), K(j)]
    b: np.ndarray  # [R, A, K]
    queue: np.ndarray  # [R, K]
    active: list[bool]
    n_plan: int
    th2: float


def problem(seed: int, runs: int, n_actions: int, k: int, n_plan: int, th2: float) -> Problem:
    """F's entries from a few values, th2 among them, an action copying another's entries at
    random (ties in argmax_a), some diagonals above th2; queued priorities from a few values
    (ties in the maximum); one run with theta and b zero (backups of delta 0); the last run
    waits."""
    g = np.random.default_rng(seed)
    values = np.array(sorted({0.0, th2, 0.1, 0.25, 0.5, 0.75, 1.0}))
    F = g.choice(values, size=(runs, n_actions, k, k))
    for a in range(1, n_actions):
        copied = g.random((runs, k, k)) < 0.3
        F[:, a][copied] = F[:, a - 1][copied]
    theta = g.normal(0, 0.5, (runs, n_actions, k))
    b = g.normal(0, 0.5, (runs, n_actions, k))
    queue = g.choice([0.0, 0.2, 0.5, 0.9, 0.9], size=(runs, k))
    queue[:, 0] = 0.9  # something to pop in every run
    if runs > 1:
        theta[1] = b[1] = 0.0
    active = [True] * runs
    if runs > 2:
        active[-1] = False
    return Problem(theta, F, b, queue, active, n_plan, th2)


# (seed, runs, A, K, n_plan, th2)
SHAPES = [
    (0, 3, 2, 6, 5, 0.3), (1, 3, 3, 9, 12, 0.3), (2, 3, 2, 7, 5, 0.0), (3, 3, 4, 5, 8, 0.5),
    (4, 3, 1, 6, 5, 0.25), (5, 2, 3, 1, 3, 0.0), (6, 3, 2, 2, 4, 0.3), (7, 3, 3, 8, 1, 0.75),
    (8, 3, 2, 6, 0, 0.3), (9, 3, 2, 10, 30, 0.0),
]
PROBLEMS = [problem(*shape) for shape in SHAPES]
IDS = [f"seed{s[0]}-R{s[1]}-A{s[2]}-K{s[3]}-plan{s[4]}-th2_{s[5]}" for s in SHAPES]

#: the condition is a string, so that it is judged when the test runs, not on import
_NO_KERNELS = pytest.mark.skipif("helpers.compiled_kernels() is None",
                                 reason="no C compiler builds the kernels here")
#: the package's exact orders on the paths each has
EXACT = [pytest.param("sequential", "torch", id="sequential-torch"),
         pytest.param("sequential", "compiled", id="sequential-compiled", marks=_NO_KERNELS),
         pytest.param("reference", "torch", id="reference-torch")]


def by_oracle(p: Problem) -> tuple[np.ndarray, np.ndarray, list[int], list[Seen]]:
    theta, queue, updates, seen = p.theta.copy(), p.queue.copy(), [], []
    for r in range(len(p.active)):
        if not p.active[r]:
            updates.append(0)
            seen.append(Seen())
            continue
        th = theta[r].tolist()
        q = PQueue(queue[r].tolist())
        n, s = plan(th, p.F[r].tolist(), p.b[r].tolist(), q, p.n_plan, p.th2)
        theta[r], queue[r] = th, q.dense(len(queue[r]))
        updates.append(n)
        seen.append(s)
    return theta, queue, updates, seen


def by_package(p: Problem, order: str, path: str, th1: float = 0.2):
    runs, n_actions, k = p.theta.shape
    planner = helpers.on_path(path, DynaMG(runs, k, p.n_plan, th1, p.th2, GAMMA, ALPHA,
                                           order=order))
    planner.queue.copy_(torch.tensor(p.queue))
    theta = torch.tensor(p.theta)
    return planner, theta


@pytest.mark.parametrize("order, path", EXACT)
@pytest.mark.parametrize("p", PROBLEMS, ids=IDS)
def test_the_exact_orders_plan_as_the_oracle(p, order, path):
    want_theta, want_queue, want_updates, _ = by_oracle(p)
    planner, theta = by_package(p, order, path)
    planner.plan(theta, fixed_transition_matrix(torch.tensor(p.F)), torch.tensor(p.b),
                 torch.tensor(p.active))
    np.testing.assert_allclose(theta.numpy(), want_theta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(planner.queue.numpy(), want_queue, rtol=1e-12, atol=1e-12)
    assert planner.updates.tolist() == want_updates
    # what is not queued is exactly 0, on both sides
    np.testing.assert_array_equal(planner.queue.numpy() == 0, want_queue == 0)


def test_the_problems_hold_the_boundaries_they_are_built_for():
    """Without these, an oracle that agrees would say nothing about the boundaries."""
    seen = [s for p in PROBLEMS for s in by_oracle(p)[3]]
    total = {name: sum(getattr(s, name) for s in seen)
             for name in ("queue_ties", "argmax_ties", "at_th2", "self_above_th2", "zero_puts")}
    assert all(count >= 3 for count in total.values()), total
    # th2 = 0 with exact zeros in F: entries of 0 are not predecessors, in some pop
    zero = [p for p in PROBLEMS if p.th2 == 0.0 and p.n_plan > 0]
    assert len(zero) >= 2 and all((p.F == 0).any() for p in zero)
    # one unit has no predecessor (j != i), one action has no argmax to choose
    assert any(p.F.shape[2] == 1 for p in PROBLEMS) and any(p.F.shape[1] == 1 for p in PROBLEMS)
    # a run of theta = b = 0 plans backups of delta 0 only, which queue nothing: its queue
    # loses what it popped and gains nothing
    _, queue, updates, seen = by_oracle(PROBLEMS[0])
    assert updates[1] > 0 and seen[1].zero_puts == updates[1]
    assert queue[1].tolist() == [0.0 if i in seen[1].popped else q
                                 for i, q in enumerate(PROBLEMS[0].queue[1])]


# --- lines 15-17 and then 18-24, as a learn step does them ----------------------------------

PHI_CASES = [
    # (phi per run, delta per run, th1): features exactly at th1 are not queued; th1 = 0 queues
    # every positive feature, however small, and no zero one
    ([[0.2, 0.5, 0.3, 0.0, 0.0, 0.0], [0.1, 0.2, 0.2, 0.5, 0.0, 0.0],
      [0.0, 0.0, 0.0, 0.0, 0.6, 0.4]], [0.7, -1.3, 0.4], 0.2),
    ([[0.0, 1e-300, 0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
      [0.25, 0.25, 0.25, 0.25, 0.0, 0.0]], [2.0, -0.5, 1.0], 0.0),
    ([[0.5, 0.5, 0.0, 0.0, 0.0, 0.0], [0.0, 0.5, 0.5, 0.0, 0.0, 0.0],
      [0.3, 0.3, 0.2, 0.2, 0.0, 0.0]], [0.9, 0.0, 0.3], 0.5),  # all at th1; delta 0
]


@pytest.mark.parametrize("order, path", EXACT)
@pytest.mark.parametrize("case", range(len(PHI_CASES)))
def test_put_features_then_plan_as_the_oracle(case, order, path):
    phi, delta, th1 = PHI_CASES[case]
    p = problem(11 + case, runs=3, n_actions=2, k=6, n_plan=6, th2=0.25)
    p.active = [True, True, True]
    p.queue[:] = 0.0  # only what the step puts
    planner, theta = by_package(p, order, path, th1=th1)
    active = torch.ones(3, dtype=torch.bool)
    planner.put_features(torch.tensor(phi, dtype=F64), torch.tensor(delta, dtype=F64), active)
    for r in range(3):
        q = PQueue([0.0] * 6)
        put_features(q, phi[r], delta[r], th1)
        np.testing.assert_array_equal(planner.queue[r].numpy(), q.dense(6))  # exact: |d p|
        p.queue[r] = q.dense(6)
    want_theta, want_queue, want_updates, _ = by_oracle(p)
    planner.plan(theta, fixed_transition_matrix(torch.tensor(p.F)), torch.tensor(p.b), active)
    np.testing.assert_allclose(theta.numpy(), want_theta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(planner.queue.numpy(), want_queue, rtol=1e-12, atol=1e-12)
    assert planner.updates.tolist() == want_updates


def test_the_oracle_itself_on_the_papers_lines():
    """The oracle on a case small enough to follow by hand: K = 3, A = 2, th2 = 0.5.
    Queue (0.5, 0.5, 0): the tie pops 0 first. Row 0: F_0[0, :] = (1, 0.5, 0.75),
    F_1[0, :] = (0, 0.5, 0.75): j = 1 is exactly th2 (not a predecessor), j = 2 ties at 0.75
    (a = 0). theta = 0 and b_0[2] = 1: delta = 1, theta_0[2] = 0.1, put 2 with 0.75.
    Next pop: 2 (0.75 over 0.5). Row 2: F_a[2, 0] = 0, F_a[2, 1] = 0.6 at a = 1 (F_0 has 0.2):
    F_1 e_1 = (0.5, 0, 0.6), so max_a theta_a . F_1 e_1 = 0.06, delta = b_1[1] + 0.054 - 0
    = 0.054 with b_1[1] = 0, theta_1[1] = 0.0054, put 1 with 0.0324 (0.5 stays)."""
    F = [[[1.0, 0.5, 0.75], [0.0, 0.0, 0.0], [0.0, 0.2, 0.0]],
         [[0.0, 0.5, 0.75], [0.0, 0.0, 0.0], [0.0, 0.6, 0.0]]]
    theta = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    b = [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]
    queue = PQueue([0.5, 0.5, 0.0])
    updates, seen = plan(theta, F, b, queue, 2, 0.5)
    assert seen.popped == [0, 2] and updates == 2
    assert seen.at_th2 == 1 and seen.argmax_ties == 1 and seen.queue_ties == 1
    np.testing.assert_allclose(theta, [[0.0, 0.0, 0.1], [0.0, 0.0054, 0.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(queue.dense(3), [0.0, 0.5, 0.0], rtol=0, atol=1e-15)


def test_the_oracle_shares_no_code_with_the_package():
    import inspect
    import sys

    source = inspect.getsource(sys.modules[__name__])
    oracle = source[source.index("# --- the oracle"):source.index("# --- the problems")]
    assert "mixfs_torch" not in oracle and "torch." not in oracle
    assert "DynaMG" not in oracle and "kernels" not in oracle
