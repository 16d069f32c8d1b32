"""Dynamics and reward models against steps worked out by hand on 2-unit examples, each on
both paths (``kernel_path``: the torch definition and the compiled twins; the autograd rule
has no twin, and stays on torch)."""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, RewardModel, SimpleDynamics, Transition, constrain_columns

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
ALPHA = 0.1

# Every run has its own 1-D basis of two units: (centres, variances).
BASES = [((-1.0, 1.0), (0.5, 0.8)), ((-0.5, 1.5), (0.3, 0.6))]


def phi_hand(x: float, run: int) -> np.ndarray:
    """Eq. (3) by hand for run ``run``'s basis."""
    mus, variances = BASES[run]
    g = [math.exp(-((x - m) ** 2) / (2 * v)) / math.sqrt(2 * math.pi * v)
         for m, v in zip(mus, variances, strict=True)]
    return np.array(g) / sum(g)


def basis(runs: int) -> NGnet:
    centres = torch.tensor([[[m] for m in BASES[r][0]] for r in range(runs)], dtype=F64)
    covs = torch.tensor([[[[v]] for v in BASES[r][1]] for r in range(runs)], dtype=F64)
    return NGnet(centres, covs)


# Three steps per run: (x, x', reward). Each run repeats its action once, so the second step
# starts from non-zero parameters, then switches action (where A = 2).
STEPS = [
    {"x": [0.3, -0.7], "x_next": [0.9, -0.2], "reward": [1.0, -0.5]},
    {"x": [-0.4, 0.6], "x_next": [0.1, 1.1], "reward": [0.3, 2.0]},
    {"x": [1.2, 0.1], "x_next": [0.5, -0.4], "reward": [-1.0, 0.7]},
]


def step_actions(step: int, n_actions: int) -> list[int]:
    last = n_actions - 1
    return [last, 0] if step < 2 else [0, last]


def transition(step: int, runs: int, n_actions: int, active=None, terminal=()) -> Transition:
    """Step ``step`` as a Transition whose features come from ``phi_hand``; runs in
    ``terminal`` have the zero target ``phi'`` (as in linear Dyna) while ``x'`` stays the real
    state."""
    s = STEPS[step]
    phi_next = [np.zeros(2) if r in terminal else phi_hand(s["x_next"][r], r)
                for r in range(runs)]
    return Transition(
        x=torch.tensor([[s["x"][r]] for r in range(runs)], dtype=F64),
        phi=torch.tensor(np.stack([phi_hand(s["x"][r], r) for r in range(runs)]), dtype=F64),
        action=torch.tensor(step_actions(step, n_actions)[:runs]),
        reward=torch.tensor(s["reward"][:runs], dtype=F64),
        x_next=torch.tensor([[s["x_next"][r]] for r in range(runs)], dtype=F64),
        phi_next=torch.tensor(np.stack(phi_next), dtype=F64),
        active=torch.ones(runs, dtype=torch.bool) if active is None
        else torch.tensor(active[:runs]),
    )


RUNS_ACTIONS = [(1, 1), (1, 2), (2, 1), (2, 2)]
#: each kind on each path it has
KINDS_ON_PATHS = [*[(k, p) for k in ("simple", "two_step", "reward")
                    for p in ("torch", "compiled")], ("autograd", "torch")]


# --- Simple: F_a += alpha (phi' - F_a phi) phi^T ------------------------------------------------

@pytest.mark.parametrize("runs, n_actions", RUNS_ACTIONS)
def test_simple_update_matches_hand(runs, n_actions, kernel_path):
    model = helpers.on_path(kernel_path, SimpleDynamics(basis(runs), n_actions, ALPHA))
    F = np.zeros((runs, n_actions, 2, 2))
    for step in range(3):
        s = STEPS[step]
        for r in range(runs):
            a = step_actions(step, n_actions)[r]
            phi, phi_next = phi_hand(s["x"][r], r), phi_hand(s["x_next"][r], r)
            F[r, a] += ALPHA * np.outer(phi_next - F[r, a] @ phi, phi)
        model.update(transition(step, runs, n_actions))
        np.testing.assert_allclose(model.F.numpy(), F, rtol=1e-12, atol=1e-15)
    assert np.abs(F).max() > 1e-3


# --- reward: b_a += alpha (R - b_a . phi) phi -----------------------------------------------------

@pytest.mark.parametrize("runs, n_actions", RUNS_ACTIONS)
def test_reward_update_matches_hand(runs, n_actions, kernel_path):
    model = helpers.on_path(kernel_path, RewardModel(basis(runs), n_actions, ALPHA))
    b = np.zeros((runs, n_actions, 2))
    for step in range(3):
        s = STEPS[step]
        for r in range(runs):
            a = step_actions(step, n_actions)[r]
            phi = phi_hand(s["x"][r], r)
            b[r, a] += ALPHA * (s["reward"][r] - b[r, a] @ phi) * phi
        model.update(transition(step, runs, n_actions))
        np.testing.assert_allclose(model.b.numpy(), b, rtol=1e-12, atol=1e-15)
    phi = torch.tensor(np.stack([phi_hand(0.2, r) for r in range(runs)]), dtype=F64)
    expected = [b[r, 0] @ phi[r].numpy() for r in range(runs)]
    np.testing.assert_allclose(model.predict(phi, torch.zeros(runs, dtype=torch.long)).numpy(),
                               expected, rtol=1e-12)


# --- MixFS two-step: Alg. 2 --------------------------------------------------------------------

def alg2_hand(dF, W, d, x, x_next, phi_next, run):
    """One step of Alg. 2 with scalars and 2-vectors (D = 1, K = 2); returns dF', W', d'."""
    phi = phi_hand(x, run)
    x_pred = x + W @ phi + d  # line 1
    phi_pred = dF @ phi + phi_hand(x_pred, run)  # line 2
    W_new = W + ALPHA * (x_next - x_pred) * phi  # line 3
    d_new = d + ALPHA * (x_next - x_pred)  # line 4
    dF_new = dF + ALPHA * np.outer(phi_next - phi_pred, phi)  # line 5
    return dF_new, W_new, d_new


@pytest.mark.parametrize("terminal", [(), (0,)], ids=["bootstrap", "terminal"])
@pytest.mark.parametrize("runs, n_actions", RUNS_ACTIONS)
def test_mixfs_two_step_matches_alg2_by_hand(runs, n_actions, terminal, kernel_path):
    model = helpers.on_path(kernel_path,
                            MixFS(basis(runs), n_actions, ALPHA, update_rule="two_step"))
    dF = np.zeros((runs, n_actions, 2, 2))
    W = np.zeros((runs, n_actions, 2))  # D = 1: W_a is 1 x K, kept as a K-vector here
    d = np.zeros((runs, n_actions))
    for step in range(3):
        s = STEPS[step]
        term = terminal if step == 1 else ()
        for r in range(runs):
            a = step_actions(step, n_actions)[r]
            phi_next = np.zeros(2) if r in term else phi_hand(s["x_next"][r], r)
            dF[r, a], W[r, a], d[r, a] = alg2_hand(dF[r, a], W[r, a], d[r, a], s["x"][r],
                                                   s["x_next"][r], phi_next, r)
        model.update(transition(step, runs, n_actions, terminal=term))
        np.testing.assert_allclose(model.dF.numpy(), dF, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(model.W.numpy()[:, :, 0], W, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(model.d.numpy()[:, :, 0], d, rtol=1e-12, atol=1e-15)
    assert np.abs(W[0, n_actions - 1]).min() > 1e-3  # the state part really learned


def test_mixfs_predict_is_eq_10():
    model = MixFS(basis(2), 2, ALPHA)
    rng = np.random.default_rng(0)
    dF, W, d = rng.normal(size=(2, 2, 2, 2)), rng.normal(size=(2, 2, 1, 2)), rng.normal(
        size=(2, 2, 1))
    model.dF.copy_(torch.tensor(dF))
    model.W.copy_(torch.tensor(W))
    model.d.copy_(torch.tensor(d))
    xs = [0.25, -0.8]
    phi = torch.tensor(np.stack([phi_hand(xs[r], r) for r in range(2)]), dtype=F64)
    pred = model.predict(phi, torch.tensor([[xs[0]], [xs[1]]], dtype=F64), torch.tensor([1, 0]))
    for r, a in ((0, 1), (1, 0)):
        p = phi_hand(xs[r], r)
        expected = dF[r, a] @ p + phi_hand(xs[r] + W[r, a, 0] @ p + d[r, a, 0], r)
        np.testing.assert_allclose(pred[r].numpy(), expected, rtol=1e-12)


@pytest.mark.parametrize("kind, path", KINDS_ON_PATHS)
def test_the_step_size_keeps_float64(kind, path):
    # one step from zero with phi = e_0, phi' = e_1, x' - x = 1, R = 1: every changed entry is
    # alpha times an exact 1 (or exactly computable), so float64 must give 0.1 to the last bit
    model = make_model(kind, runs=1, n_actions=1, path=path)
    tr = Transition(x=torch.zeros(1, 1, dtype=F64), phi=torch.tensor([[1.0, 0.0]], dtype=F64),
                    action=torch.zeros(1, dtype=torch.long), reward=torch.ones(1, dtype=F64),
                    x_next=torch.ones(1, 1, dtype=F64),
                    phi_next=torch.tensor([[0.0, 1.0]], dtype=F64),
                    active=torch.ones(1, dtype=torch.bool))
    model.update(tr)
    if kind == "simple":
        assert model.F[0, 0, 1, 0].item() == 0.1
    elif kind == "reward":
        assert model.b[0, 0, 0].item() == 0.1
    else:
        # dF's step: alpha (phi' - phi(x~')) phi^T with x~' = x = 0, by hand
        phi0 = phi_hand(0.0, 0)
        expected = ALPHA * (np.array([0.0, 1.0]) - phi0)
        assert model.dF[0, 0, :, 0].tolist() == pytest.approx(expected.tolist(), rel=1e-15)
        if kind == "two_step":
            assert model.d[0, 0, 0].item() == 0.1  # alpha (x' - x~') = 0.1 * 1


# --- every model: inactive runs and untaken actions stay unchanged ------------------------------

def make_model(kind: str, runs: int, n_actions: int, path: str = "torch"):
    """A model of ``kind`` on ``path`` (the autograd rule has the torch path only)."""
    if path == "compiled" and helpers.compiled_kernels() is None:
        pytest.skip("no C compiler builds the kernels here")
    if kind == "simple":
        model = SimpleDynamics(basis(runs), n_actions, ALPHA)
    elif kind == "reward":
        model = RewardModel(basis(runs), n_actions, ALPHA)
    else:
        model = MixFS(basis(runs), n_actions, ALPHA, update_rule=kind)
    return helpers.on_path(path, model)


def parameters(model) -> dict[str, torch.Tensor]:
    names = {SimpleDynamics: ["F"], RewardModel: ["b"], MixFS: ["dF", "W", "d"]}[type(model)]
    return {n: getattr(model, n).clone() for n in names}


KINDS = ["simple", "two_step", "autograd", "reward"]


@pytest.mark.parametrize("kind, path", KINDS_ON_PATHS)
def test_inactive_runs_stay_unchanged(kind, path):
    model = make_model(kind, runs=2, n_actions=2, path=path)
    model.update(transition(0, 2, 2))
    before = parameters(model)
    model.update(transition(1, 2, 2, active=[True, False]))
    after = parameters(model)
    for name in before:
        torch.testing.assert_close(after[name][1], before[name][1], rtol=0, atol=0)
    assert any(not torch.equal(after[n][0], before[n][0]) for n in before)


@pytest.mark.parametrize("kind, path", KINDS_ON_PATHS)
def test_only_the_taken_action_changes(kind, path):
    model = make_model(kind, runs=2, n_actions=3, path=path)
    tr = transition(0, 2, 3)
    tr.action = torch.tensor([1, 2])
    before = parameters(model)
    model.update(tr)
    after = parameters(model)
    for r, taken in ((0, 1), (1, 2)):
        for a in range(3):
            changed = any(not torch.equal(after[n][r, a], before[n][r, a]) for n in before)
            assert changed == (a == taken), (r, a)


# --- MixFS autograd: one SGD step through phi ---------------------------------------------------

def random_parameters(model: MixFS, seed: int) -> None:
    rng = np.random.default_rng(seed)
    model.dF.copy_(torch.tensor(rng.normal(scale=0.3, size=model.dF.shape)))
    model.W.copy_(torch.tensor(rng.normal(scale=0.5, size=model.W.shape)))
    model.d.copy_(torch.tensor(rng.normal(scale=0.3, size=model.d.shape)))


@pytest.mark.parametrize("lambda_x", [0.0, 0.7])
def test_autograd_dF_step_equals_the_two_step_rule(lambda_x):
    two = MixFS(basis(2), 2, ALPHA, update_rule="two_step")
    auto = MixFS(basis(2), 2, ALPHA, update_rule="autograd", lambda_x=lambda_x)
    random_parameters(two, seed=1)
    random_parameters(auto, seed=1)
    tr = transition(0, 2, 2)
    two.update(tr)
    auto.update(tr)
    torch.testing.assert_close(auto.dF, two.dF, rtol=1e-12, atol=1e-15)
    # the state part learns from a different error: the rules do differ there
    assert not torch.allclose(auto.W, two.W)


def loss_hand(dF, W, d, x, x_next, phi_next, run, lambda_x):
    """``0.5 |phi' - f_a(phi, x)|^2 + lambda_x 0.5 |x' - x~'|^2``, by hand."""
    phi = phi_hand(x, run)
    x_pred = x + W @ phi + d
    err = phi_next - (dF @ phi + phi_hand(x_pred, run))
    return 0.5 * err @ err + lambda_x * 0.5 * (x_next - x_pred) ** 2


def central_difference(f, params: list[np.ndarray], eps: float = 1e-6) -> list[np.ndarray]:
    grads = []
    for p in params:
        g = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + eps
            up = f()
            p[idx] = old - eps
            down = f()
            p[idx] = old
            g[idx] = (up - down) / (2 * eps)
        grads.append(g)
    return grads


@pytest.mark.parametrize("lambda_x", [0.0, 0.7])
def test_autograd_step_matches_a_finite_difference_gradient(lambda_x):
    model = MixFS(basis(2), 2, ALPHA, update_rule="autograd", lambda_x=lambda_x)
    random_parameters(model, seed=2)
    start = {n: v.numpy().copy() for n, v in parameters(model).items()}
    model.update(transition(0, 2, 2))
    s = STEPS[0]
    for r in range(2):
        a = step_actions(0, 2)[r]
        dF, W, d = start["dF"][r, a].copy(), start["W"][r, a, 0].copy(), start["d"][r, a].copy()
        phi_next = phi_hand(s["x_next"][r], r)

        def f(dF=dF, W=W, d=d, r=r, phi_next=phi_next):
            return loss_hand(dF, W, d[0], s["x"][r], s["x_next"][r], phi_next, r, lambda_x)

        g_dF, g_W, g_d = central_difference(f, [dF, W, d])
        assert np.abs(g_W).max() > 1e-3  # the gradient through phi is not trivially zero
        np.testing.assert_allclose(model.dF[r, a].numpy(), dF - ALPHA * g_dF, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.W[r, a, 0].numpy(), W - ALPHA * g_W, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.d[r, a].numpy(), d - ALPHA * g_d, rtol=0, atol=1e-9)


# --- the feature transition matrix (eq. 9, section 3.3) ------------------------------------------

def constrain_hand(F: np.ndarray) -> np.ndarray:
    """Section 3.3.2 on ``F [K(j), K(i)]``, written as the paper's loops."""
    F = F.copy()
    k = F.shape[0]
    for i in range(k):
        for j in range(k):
            F[j, i] = min(max(F[j, i], 0.0), 1.0)
    for i in range(k):
        total = sum(F[j, i] for j in range(k))
        if total > 1:
            for j in range(k):
                F[j, i] /= total
    return F


# raw columns chosen to hit every branch: col 0 has a negative entry (sum 0.7 after clipping),
# col 1 an entry > 1 (clipped to 1, then the sum 1.3 is normalised), col 2 sums to 1.5
RAW = np.array([[-0.3, 1.4, 0.6],
                [0.5, 0.3, 0.5],
                [0.2, -0.1, 0.4]])
CONSTRAINED = np.array([[0.0, 1 / 1.3, 0.4],
                        [0.5, 0.3 / 1.3, 0.5 / 1.5],
                        [0.2, 0.0, 0.4 / 1.5]])


def test_constraint_by_hand():
    np.testing.assert_allclose(constrain_hand(RAW), CONSTRAINED, rtol=1e-15)
    got = constrain_columns(torch.tensor(RAW).expand(2, 3, 3, 3))
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(got[idx].numpy(), CONSTRAINED, rtol=1e-14)


THREE = ((-1.0, 0.0, 1.5), (0.4, 0.3, 0.5))  # a 1-D basis of 3 units: centres, variances


def phi3(x: float) -> np.ndarray:
    g = [math.exp(-((x - m) ** 2) / (2 * v)) / math.sqrt(v) for m, v in zip(*THREE, strict=True)]
    return np.array(g) / sum(g)


@pytest.mark.parametrize("constrain", [False, True])
def test_mixfs_transition_matrix_by_hand(constrain, kernel_path):
    """``F[j, i] = dF[j, i] + phi(mu_i + W[:, i] + d)[j]`` (eq. 9), with dF chosen so that the
    raw matrix is RAW."""
    centres, variances = THREE
    W, d = np.array([0.2, -0.3, 0.4]), 0.15
    phi_part = np.stack([phi3(centres[i] + W[i] + d) for i in range(3)], axis=1)  # [j, i]
    dF = RAW - phi_part
    net = NGnet(torch.tensor([[[m] for m in centres]], dtype=F64),
                torch.tensor([[[[v]] for v in variances]], dtype=F64))
    model = helpers.on_path(kernel_path, MixFS(net, 1, ALPHA, constrain=constrain))
    model.dF[0, 0] = torch.tensor(dF)
    model.W[0, 0, 0] = torch.tensor(W)
    model.d[0, 0, 0] = d
    # every action at once (the compiled refresh on that path), then the one action
    expected = CONSTRAINED if constrain else RAW
    np.testing.assert_allclose(model.transition_matrix()[0, 0].numpy(), expected,
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.transition_matrix(transposed=True)[0, 0].numpy(),
                               expected.T, rtol=1e-12, atol=1e-15)
    model.forget_cache()
    F = model.transition_matrix(0)
    assert F.shape == (1, 3, 3)
    np.testing.assert_allclose(F[0].numpy(), expected, rtol=1e-12, atol=1e-15)


def predicted_columns(model, centres: torch.Tensor, action: int) -> torch.Tensor:
    """``[R, K(j), K(i)]``: column ``i`` is ``model.predict(e_i, mu_i, a)``."""
    cols = []
    runs, k, _ = centres.shape
    for i in range(k):
        e_i = torch.zeros(runs, k, dtype=F64)
        e_i[:, i] = 1.0
        cols.append(model.predict(e_i, centres[:, i], action))
    return torch.stack(cols, dim=-1)


@pytest.mark.parametrize("kind", ["two_step", "simple_constrained"])
def test_transition_matrix_columns_are_predictions_then_constrained(kind, kernel_path):
    rng = np.random.default_rng(3)
    runs, n_actions, k, dim = 2, 2, 4, 2
    centres = torch.tensor(rng.uniform(-1, 1, size=(runs, k, dim)))
    a = rng.normal(size=(runs, k, dim, dim)) * 0.5
    covs = torch.tensor(a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(dim))
    net = NGnet(centres, covs)
    if kind == "simple_constrained":
        model = SimpleDynamics(net, n_actions, ALPHA, constrain=True)
        model.F.copy_(torch.tensor(rng.normal(scale=0.8, size=model.F.shape)))
    else:
        model = MixFS(net, n_actions, ALPHA)
        model.dF.copy_(torch.tensor(rng.normal(scale=0.8, size=model.dF.shape)))
        model.W.copy_(torch.tensor(rng.normal(scale=0.5, size=model.W.shape)))
        model.d.copy_(torch.tensor(rng.normal(scale=0.3, size=model.d.shape)))
    helpers.on_path(kernel_path, model)
    F = model.transition_matrix()
    assert F.shape == (runs, n_actions, k, k)
    raw_seen = []
    for act in range(n_actions):
        raw = predicted_columns(model, centres, act).numpy()
        raw_seen.append(raw)
        for r in range(runs):
            np.testing.assert_allclose(F[r, act].numpy(), constrain_hand(raw[r]),
                                       rtol=1e-12, atol=1e-15)
    raw_all = np.stack(raw_seen)
    # the case exercises every branch of the constraint
    assert raw_all.min() < 0 and raw_all.max() > 1 and raw_all.sum(axis=-2).max() > 1
    assert F.min() >= 0 and F.max() <= 1
    assert F.sum(dim=-2).max() <= 1 + 1e-12


@pytest.mark.parametrize("kind, path", [
    *[(k, p) for k in ("simple", "two_step") for p in ("torch", "compiled")],
    ("autograd", "torch")])
def test_transition_matrix_is_recomputed_only_where_parameters_changed(kind, path):
    model = make_model(kind, runs=2, n_actions=2, path=path)
    first = model.transition_matrix().clone()
    assert model.recomputed.tolist() == [[1, 1], [1, 1]]
    model.transition_matrix()
    model.transition_matrix(0)
    model.transition_matrix(1)
    assert model.recomputed.tolist() == [[1, 1], [1, 1]]  # nothing changed, nothing recomputed

    tr = transition(0, 2, 2, active=[False, True])
    tr.action = torch.tensor([0, 0])
    model.update(tr)
    F = model.transition_matrix().clone()
    assert model.recomputed.tolist() == [[1, 1], [2, 1]]  # only (run 1, action 0)
    assert torch.equal(F[0], first[0]) and torch.equal(F[1, 1], first[1, 1])
    assert not torch.equal(F[1, 0], first[1, 0])
    # and the recomputed matrix is eq. (9) for the new parameters
    raw = predicted_columns(model, model.features.centres, 0)[1].numpy()
    expected = constrain_hand(raw) if model.constrain else raw
    np.testing.assert_allclose(F[1, 0].numpy(), expected, rtol=1e-12, atol=1e-15)

    # asking for one action recomputes only that action's stale pairs
    tr = transition(1, 2, 2)
    tr.action = torch.tensor([1, 0])
    model.update(tr)
    model.transition_matrix(0)
    assert model.recomputed.tolist() == [[1, 1], [3, 1]]
    model.transition_matrix(1)
    assert model.recomputed.tolist() == [[1, 2], [3, 1]]
    model.transition_matrix()
    assert model.recomputed.tolist() == [[1, 2], [3, 1]]


def test_simple_transition_matrix_is_F_as_learned(kernel_path):
    model = helpers.on_path(kernel_path, SimpleDynamics(basis(2), 2, ALPHA))
    F0 = torch.tensor([[-0.4, 1.7], [0.9, 0.8]], dtype=F64)  # negative, > 1, a column sum > 1
    model.F[0, 1] = F0
    torch.testing.assert_close(model.transition_matrix(1)[0], F0, rtol=0, atol=0)
    for step in range(3):
        model.update(transition(step, 2, 2))
        torch.testing.assert_close(model.transition_matrix(), model.F, rtol=0, atol=0)
    constrained = helpers.on_path(kernel_path, SimpleDynamics(basis(1), 1, ALPHA, constrain=True))
    constrained.F[0, 0] = F0
    expected = constrain_hand(F0.numpy())
    np.testing.assert_allclose(expected, [[0.0, 1 / 1.8], [0.9, 0.8 / 1.8]], rtol=1e-15)
    np.testing.assert_allclose(constrained.transition_matrix()[0, 0].numpy(), expected, rtol=1e-15)
    np.testing.assert_allclose(constrained.transition_matrix(transposed=True)[0, 0].numpy(),
                               expected.T, rtol=1e-15)


# --- reward sources (section 5.3, eqs. 13-14) -----------------------------------------------------

def test_one_reward_source():
    # N = 1: pinv of the row phi^T is phi / |phi|^2, so b = R phi / |phi|^2 and phi . b = R
    model = RewardModel(basis(2), 3, ALPHA)
    model.update(transition(0, 2, 3))  # whatever was learned before is replaced
    idx = model.set_reward_sources(torch.tensor([[0.4]], dtype=F64), torch.tensor([2.5]))
    for r in range(2):
        phi = phi_hand(0.4, r)
        expected = 2.5 * phi / (phi @ phi)
        for a in range(3):
            np.testing.assert_allclose(model.b[r, a].numpy(), expected, rtol=1e-12)
        assert float(model.b[r, 0] @ torch.tensor(phi)) == pytest.approx(2.5, rel=1e-12)
        assert idx[r].tolist() == [int(np.argmax(phi))]


def test_two_reward_sources_with_two_units():
    # N = K = 2: [phi(x_1) phi(x_2)]^T is square, so b is its inverse applied to R (by hand)
    model = RewardModel(basis(2), 2, ALPHA)
    xs, rewards = [0.3, -0.9], [1.0, -0.5]
    idx = model.set_reward_sources(torch.tensor([[x] for x in xs], dtype=F64),
                                   torch.tensor(rewards, dtype=F64))
    for r in range(2):
        (p, q), (s, t) = phi_hand(xs[0], r), phi_hand(xs[1], r)  # rows of the 2 x 2 system
        det = p * t - q * s
        b = np.array([t * rewards[0] - q * rewards[1], -s * rewards[0] + p * rewards[1]]) / det
        for a in range(2):
            np.testing.assert_allclose(model.b[r, a].numpy(), b, rtol=1e-10)
        for x, reward in zip(xs, rewards, strict=True):
            assert float(model.b[r, 1].numpy() @ phi_hand(x, r)) == pytest.approx(reward,
                                                                                  rel=1e-10)
        assert idx[r].tolist() == [int(np.argmax(phi_hand(x, r))) for x in xs]
    assert idx.tolist() == [[1, 0], [0, 0]]  # 0.3 is nearer run 0's unit at 1, run 1's at -0.5


def test_two_reward_sources_with_three_units_take_the_least_norm_solution():
    centres, variances = THREE
    net = NGnet(torch.tensor([[[m] for m in centres]], dtype=F64),
                torch.tensor([[[[v]] for v in variances]], dtype=F64))
    model = RewardModel(net, 2, ALPHA)
    xs, rewards = [0.1, 1.2], np.array([1.0, 0.25])
    idx = model.set_reward_sources(torch.tensor([[x] for x in xs], dtype=F64),
                                   torch.tensor(rewards, dtype=F64))
    phi = np.stack([phi3(x) for x in xs])  # [N, K], full row rank
    b = phi.T @ np.linalg.solve(phi @ phi.T, rewards)  # pinv of a wide matrix
    for a in range(2):
        np.testing.assert_allclose(model.b[0, a].numpy(), b, rtol=1e-10)
    np.testing.assert_allclose(phi @ model.b[0, 0].numpy(), rewards, rtol=1e-10)
    assert idx.tolist() == [[1, 2]]


# --- the transition-matrix cache: derived state ------------------------------------------------

@pytest.mark.parametrize("kind", ["simple_constrained", "two_step"])
def test_the_cache_is_not_saved_and_is_rebuilt_after_loading(kind):
    rng = np.random.default_rng(5)

    def fresh():
        if kind == "simple_constrained":
            return SimpleDynamics(basis(2), 2, ALPHA, constrain=True)
        return MixFS(basis(2), 2, ALPHA)

    model = fresh()
    for name, p in parameters(model).items():
        getattr(model, name).copy_(torch.tensor(rng.normal(scale=0.5, size=p.shape)))
    F, F_t = model.transition_matrix().clone(), model.transition_matrix(transposed=True).clone()
    state = model.state_dict()
    assert not [key for key in state if "matrix" in key]
    loaded = fresh()
    loaded.transition_matrix()  # a cache of the zero parameters, which loading must drop
    loaded.load_state_dict(state)
    assert torch.equal(loaded.transition_matrix(), F)
    assert torch.equal(loaded.transition_matrix(transposed=True), F_t)
    assert torch.equal(F_t, F.transpose(-1, -2))


def test_simple_keeps_its_transpose_in_step_bit_for_bit(kernel_path):
    model = helpers.on_path(kernel_path, SimpleDynamics(basis(2), 2, ALPHA))
    g = torch.Generator().manual_seed(3)
    model.F.copy_(torch.randn(2, 2, 2, 2, generator=g, dtype=F64))  # before any planning
    assert torch.equal(model.transition_matrix(transposed=True), model.F.transpose(-1, -2))
    for n in range(30):
        tr = transition(n % 3, 2, 2, active=[True, n % 4 != 0])
        tr.action = torch.tensor([n % 2, (n // 2) % 2])
        model.update(tr)
        # every update moved F^T the same way as F, without a copy
        assert torch.equal(model.transition_matrix(transposed=True), model.F.transpose(-1, -2))
    model.F.mul_(2.0)  # written directly: forget_cache() makes the transpose follow
    model.forget_cache()
    assert torch.equal(model.transition_matrix(transposed=True), model.F.transpose(-1, -2))
