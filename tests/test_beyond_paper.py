"""MixFS3 and Dyna-Random (uniform random search control) against hand computations, and the
learner's own diagnostics: the model's one-step feature RMS on the real transitions."""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch import kernels
from mixfs_torch.agent import PLANNER_STREAM, DynaRandom, fixed_transition_matrix
from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, MixFS3, Transition, constrain_columns
from mixfs_torch.seeding import run_generators, run_seed

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
MUS, VAR = [-1.0, 1.0], 0.5  # two units on a line, one variance


def phi_hand(x: float) -> np.ndarray:
    """Eq. (3) for the two units (equal variances: the density factor cancels)."""
    g = np.array([math.exp(-((x - m) ** 2) / (2 * VAR)) for m in MUS])
    return g / g.sum()


def one_run(x, x_next, action=0, active=True) -> Transition:
    phi, target = phi_hand(x), phi_hand(x_next)

    def t(v):
        return torch.tensor(np.array([v]), dtype=F64)

    return Transition(x=t([x]), phi=t(phi), action=torch.tensor([action]),
                      reward=torch.zeros(1, dtype=F64), x_next=t([x_next]), phi_next=t(target),
                      active=torch.tensor([active]))


# --- MixFS3 -------------------------------------------------------------------------------------

def test_mixfs3_two_step_by_hand(kernel_path):
    alpha, a_rate = 0.5, 0.3
    model = helpers.on_path(kernel_path, MixFS3(NGnet.from_centres([[m] for m in MUS], VAR), 1,
                                                alpha, a_rate=a_rate))
    dF, W, d, A = np.zeros((2, 2)), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 1))
    for x, x_next in ((0.4, 0.9), (-0.2, 0.5), (0.7, -0.3)):
        model.update(one_run(x, x_next))
        # MixFS3's two-step rule: predictions before the update, then W, d, A from the state
        # error, dF from the feature error
        phi, target = phi_hand(x), phi_hand(x_next)
        x_pred = x + A @ [x] + W @ phi + d
        phi_pred = dF @ phi + phi_hand(float(x_pred[0]))
        e = x_next - x_pred
        W, d, A = W + alpha * np.outer(e, phi), d + alpha * e, A + a_rate * alpha * np.outer(e, [x])
        dF = dF + alpha * np.outer(target - phi_pred, phi)
    assert A[0, 0] != 0  # the second and third steps used a non-zero A
    for name, hand in (("dF", dF), ("W", W), ("d", d), ("A", A)):
        np.testing.assert_allclose(getattr(model, name)[0, 0].numpy(), hand, rtol=1e-12,
                                   atol=1e-15, err_msg=name)
    # the transition matrix's columns (eq. 9): dF_a e_i + phi(mu_i + A_a mu_i + W_a e_i + d_a)
    columns = np.stack([dF[:, i] + phi_hand(float((MUS[i] + A @ [MUS[i]] + W[:, i] + d)[0]))
                        for i in range(2)], axis=1)
    np.testing.assert_allclose(model.transition_matrix()[0, 0].numpy(),
                               np.clip(columns, 0, 1) / np.maximum(np.clip(columns, 0, 1).sum(0),
                                                                   1), rtol=1e-12, atol=1e-15)
    # the prediction is eq. (10) with the linear state term
    x = 0.1
    expected = dF @ phi_hand(x) + phi_hand(float((x + A @ [x] + W @ phi_hand(x) + d)[0]))
    got = model.predict(torch.tensor(phi_hand(x)[None], dtype=F64), torch.tensor([[x]], dtype=F64),
                        0)
    np.testing.assert_allclose(got[0].numpy(), expected, rtol=1e-12)


def random_transitions(runs, n, k_dim, n_actions, seed):
    g = torch.Generator().manual_seed(seed)
    features = NGnet.grid(runs, [3] * k_dim, [-1.0] * k_dim, [1.0] * k_dim, noise=0.0)
    out = []
    for _ in range(n):
        x = torch.rand(runs, k_dim, generator=g, dtype=F64) * 2 - 1
        x_next = (x + 0.3 * (torch.rand(runs, k_dim, generator=g, dtype=F64) - 0.5)).clamp(-1, 1)
        out.append(Transition(x=x, phi=features(x), action=torch.randint(0, n_actions, (runs,),
                                                                         generator=g),
                              reward=torch.zeros(runs, dtype=F64), x_next=x_next,
                              phi_next=features(x_next),
                              active=torch.rand(runs, generator=g) > 0.2))
    return features, out


@pytest.mark.parametrize("rule", ["two_step", "autograd"])
def test_mixfs3_with_a_rate_zero_is_mixfs_bit_for_bit(rule):
    features, transitions = random_transitions(3, 40, 2, 4, seed=1)
    mixfs = MixFS(features, 4, 0.1, update_rule=rule)
    mixfs3 = MixFS3(features, 4, 0.1, update_rule=rule, a_rate=0.0)
    for tr in transitions:
        a, b = mixfs.update(tr), mixfs3.update(tr)
        assert torch.equal(a.feature_sq, b.feature_sq) and torch.equal(a.state, b.state)
    for name in ("dF", "W", "d"):
        assert torch.equal(getattr(mixfs, name), getattr(mixfs3, name)), name
    assert not mixfs3.A.any()
    assert torch.equal(mixfs.transition_matrix(), mixfs3.transition_matrix())
    tr = transitions[0]
    assert torch.equal(mixfs.predict(tr.phi, tr.x, tr.action), mixfs3.predict(tr.phi, tr.x,
                                                                                tr.action))


def test_mixfs3_transition_matrix_columns_are_direct_predictions():
    features, transitions = random_transitions(2, 30, 2, 3, seed=2)
    model = MixFS3(features, 3, 0.2, a_rate=0.5)
    for tr in transitions:
        model.update(tr)
    assert model.A.abs().max() > 1e-3
    F = model.transition_matrix()  # [R, A, K(j), K(i)]
    k = features.n_units
    for r in range(2):
        for a in range(3):
            for i in range(k):
                # column i of eq. (9): f_a(e_i, mu_i)
                #   = dF_a e_i + phi(mu_i + A_a mu_i + W_a e_i + d_a)
                mu = features.centres[r, i]
                point = (mu + model.A[r, a] @ mu + model.W[r, a, :, i] + model.d[r, a])
                phi = features(point.expand(2, 1, 2), runs=torch.tensor([r, r]))[0, 0]
                column = model.dF[r, a, :, i] + phi
                expected = constrain_columns(column.unsqueeze(-1))[:, 0]
                torch.testing.assert_close(F[r, a, :, i], expected, rtol=1e-12, atol=1e-15)


def test_mixfs3_autograd_gradient_of_a_matches_finite_differences():
    features, transitions = random_transitions(2, 5, 2, 2, seed=3)
    model = MixFS3(features, 2, 0.1, update_rule="autograd", a_rate=0.5)
    for tr in transitions[:4]:
        model.update(tr)
    tr = transitions[4]
    pairs = tr.action + torch.arange(2) * 2
    p = {n: getattr(model, n).view(-1, *getattr(model, n).shape[2:]).index_select(0, pairs)
         for n in ("dF", "W", "d", "A")}
    p["A"] = p["A"] + 0.05  # away from zero, so that the state term matters
    grads, _ = model.loss_gradient(tr, p)
    eps = 1e-6
    for idx in np.ndindex(2, 2):
        bumped = []
        for sign in (1, -1):
            q = {n: t.clone() for n, t in p.items()}
            q["A"][:, idx[0], idx[1]] += sign * eps
            bumped.append(model.loss(tr, q)[0])
        numeric = (bumped[0] - bumped[1]) / (2 * eps)  # [R]
        torch.testing.assert_close(grads["A"][:, idx[0], idx[1]], numeric, rtol=1e-5, atol=1e-9)


def test_mixfs3_learns_a_at_a_rate_times_alpha_in_the_autograd_rule():
    features, transitions = random_transitions(1, 1, 2, 1, seed=4)
    tr = transitions[0]
    tr.active[:] = True
    model = MixFS3(features, 1, 0.1, update_rule="autograd", a_rate=0.25)
    model.A[:] = 0.1  # so that dA is not zero at the first step
    p = {n: getattr(model, n)[:, 0].clone() for n in ("dF", "W", "d", "A")}
    grads, _ = model.loss_gradient(tr, p)
    before = model.A.clone()
    model.update(tr)
    torch.testing.assert_close(model.A[:, 0] - before[:, 0], -0.1 * 0.25 * grads["A"],
                               rtol=1e-12, atol=1e-15)


# --- Dyna-Random -------------------------------------------------------------------------------

def test_one_random_backup_by_hand(kernel_path):
    # K = 4, A = 2, one run, n_plan = 1; the draw is the first number of the run's planner stream
    gamma, alpha = 0.9, 0.5
    F = np.array([[[0.1, 0.0, 0.2, 0.3], [0.5, 0.1, 0.0, 0.2], [0.3, 0.6, 0.1, 0.0],
                   [0.0, 0.2, 0.6, 0.4]],
                  [[0.0, 0.3, 0.1, 0.2], [0.2, 0.0, 0.7, 0.1], [0.6, 0.4, 0.0, 0.3],
                   [0.1, 0.2, 0.1, 0.3]]])  # F[a, i, j]: from j to i
    theta = np.array([[0.2, -0.1, 0.4, 0.3], [0.5, 0.1, -0.2, 0.6]])
    b = np.array([[0.0, 0.1, 0.2, 0.0], [0.3, 0.0, 0.1, 0.2]])
    planner = helpers.on_path(kernel_path, DynaRandom(1, 4, 1, gamma, alpha, seed=7))
    th = torch.tensor(theta[None], dtype=F64)
    planner.plan(th, fixed_transition_matrix(torch.tensor(F[None], dtype=F64)),
                 torch.tensor(b[None], dtype=F64), torch.tensor([True]))
    # the run's draw, from its own stream: j = floor(u K)
    u = torch.rand(1, generator=torch.Generator().manual_seed(run_seed(7, 0, PLANNER_STREAM)),
                   dtype=F64)
    j = int(u * 4)
    hand = theta.copy()
    for a in (0, 1):  # in increasing order, each seeing the previous update
        q_next = max(hand[a2] @ F[a][:, j] for a2 in (0, 1))
        delta = b[a, j] + gamma * q_next - hand[a, j]
        hand[a, j] += alpha * delta
    np.testing.assert_allclose(th[0].numpy(), hand, rtol=1e-13)
    assert planner.updates.tolist() == [2]
    changed = np.argwhere(th[0].numpy() != theta)
    assert {tuple(c) for c in changed} <= {(0, j), (1, j)}


def test_the_order_of_the_actions_matters(kernel_path):
    # action 1's backup sees action 0's update: with theta_0[j] raised first, the max over a'
    # that action 1 bootstraps from is larger than from the theta before the step
    F = torch.full((1, 2, 2, 2), 0.5, dtype=F64)
    b = torch.tensor([[[1.0, 1.0], [0.0, 0.0]]], dtype=F64)
    theta = torch.zeros(1, 2, 2, dtype=F64)
    planner = helpers.on_path(kernel_path, DynaRandom(1, 2, 1, 0.9, 1.0, seed=0))
    planner.plan(theta, fixed_transition_matrix(F), b, torch.tensor([True]))
    j = int(torch.nonzero(theta[0, 0]).flatten()[0])
    assert theta[0, 0, j] == 1.0  # b_0[j] + 0.9 * 0 - 0
    assert theta[0, 1, j] == pytest.approx(0.9 * 0.5 * 1.0)  # sees theta_0[j] = 1 through F_1 e_j


def test_each_runs_draws_come_from_its_own_stream():
    k, draws = 16, 12
    F = torch.rand(3, 2, k, k, generator=torch.Generator().manual_seed(0), dtype=F64)
    b = torch.zeros(3, 2, k, dtype=F64)
    theta = torch.zeros(3, 2, k, dtype=F64)
    planner = DynaRandom(3, k, draws, 0.9, 0.1, seed=5, first_run=2)
    planner.plan(theta, fixed_transition_matrix(F), b, torch.tensor([True, False, True]))
    gens = run_generators(5, 3, 2, stream=PLANNER_STREAM)
    for r in (0, 2):
        js = (torch.rand(draws, generator=gens[r], dtype=F64) * k).long().tolist()
        assert planner.draws.pointer[r] == draws
        # the draws of the run alone: the batch changes nothing
        alone = DynaRandom(1, k, draws, 0.9, 0.1, seed=5, first_run=2 + r)
        assert (alone.draws.next() * k).long().tolist() == js[:1]
    assert planner.draws.pointer[1] == 0  # an inactive run draws nothing and plans nothing
    assert planner.updates.tolist() == [2 * draws, 0, 2 * draws]


def test_dyna_random_with_no_backups_is_q0():
    runs = [helpers.rollout(helpers.compose("control", *planner, "n_plan=0", runs=2, episodes=3,
                                            tensorboard=False))
            for planner in (["planner=dyna_random"], ["planner=none"])]
    for run in runs:
        while not run.finished:
            run.step()
    assert torch.equal(runs[0].returns, runs[1].returns)
    assert torch.equal(runs[0].agent.q.theta, runs[1].agent.q.theta)


def test_dyna_random_resumes_bit_for_bit(tmp_path):
    from mixfs_torch.logging import load_checkpoint, save_checkpoint

    cfg = helpers.compose("control", "agent=dyna_random_mixfs", runs=2, episodes=4,
                          tensorboard=False)
    whole = helpers.rollout(cfg)
    for _ in range(25):
        whole.step()
    save_checkpoint(tmp_path / "c.pt", {"rollout": whole.state_dict()})
    again = helpers.rollout(cfg)
    again.load_state_dict(load_checkpoint(tmp_path / "c.pt")["rollout"])
    for run in (whole, again):
        while not run.finished:
            run.step()
    assert torch.equal(again.agent.q.theta, whole.agent.q.theta)
    assert torch.equal(again.returns, whole.returns)


# --- the learner in the logs ---------------------------------------------------------------------

def test_feature_rms_is_the_rms_of_the_predictions_before_each_update(monkeypatch):
    nav = helpers.rollout(helpers.compose("control", "agent=dyna_simple", runs=3, episodes=2,
                                          tensorboard=False))
    model = nav.agent.model
    seen = []
    update = type(model).update

    def spy(self, tr):
        prediction = self.predict(tr.phi, tr.x, tr.action)  # before the step
        seen.append(((tr.phi_next - prediction).square().numpy(), tr.active.numpy().copy()))
        return update(self, tr)

    monkeypatch.setattr(type(model), "update", spy)
    # the kernels were attached before the spy replaced the method: attached again, the model
    # (its update replaced) and so the learn step on torch, through the spy
    kernels.attach(nav.agent, kernels=model.kernels)
    assert not nav.agent.fused() and model.kernels is None
    for _ in range(30):
        nav.step()
    rms = nav.agent.feature_rms().numpy()
    squares = np.stack([s for s, _ in seen])  # [steps, R, K]
    active = np.stack([a for _, a in seen]).astype(float)  # [steps, R]
    k = squares.shape[-1]
    hand = np.sqrt((squares.sum(-1) * active).sum(0) / (active.sum(0) * k))
    np.testing.assert_allclose(rms, hand, rtol=1e-12)
    # read once: the next window starts empty
    assert np.isnan(nav.agent.feature_rms().numpy()).all()


def test_the_logs_show_the_model_and_the_planner(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from mixfs_torch.experiments.control import train

    metrics = train(helpers.compose("control", "agent=dyna_mixfs", "log_every=10", runs=2,
                                    episodes=10, tensorboard=True), tmp_path)
    assert sum(map(sum, metrics["lengths"])) > 2 * 30  # the job lasted beyond three logs
    (event_file,) = tmp_path.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"model/feature_rms", "model/feature_rms/run_00", "model/feature_rms/run_01",
            "planner/queue_size", "planner/updates"} <= tags
    points = events.Scalars("model/feature_rms")
    assert [p.step for p in points][:3] == [10, 20, 30]
    assert all(0 < p.value < 1 for p in points)
    assert all(0 <= p.value <= 64 for p in events.Scalars("planner/queue_size"))
