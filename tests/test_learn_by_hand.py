"""The hand-worked examples through ``DynaAgent.learn``, for Simple and for MixFS: on the
compiled path the whole learn is one call (``Kernels.dyna_learn``, a job's default on a CPU),
on the torch path each part in turn. Which path ran is asserted each time. The expected values
are those of the hand examples (``test_agent.py``, ``test_planner_orders.py``,
``test_models.py``) and of the independent planner (``test_planner_oracle.py``); none is taken
from either path.

How a planner example goes through a learn step: the agent has one unit more than the example
(the last, a spectator: zero in theta, b and the queue, and in its row and column of F) and
learns from a transition that changes nothing but the planner's state: from that unit
(``phi = e_m``, at its centre) to a termination (``phi' = 0``) with reward 0. Then
``delta = 0`` (theta unchanged, nothing queued: a put of priority 0) and every model's error is
0 (F, b, dF, W and d unchanged), so the step's pops meet exactly the example's theta, F, b and
queue.

MixFS's matrix is ``F_a[j, i] = dF_a[j, i] + phi(mu_i + W_a[:, i] + d_a)[j]`` (eq. 9). With
``W = d = 0`` and a basis of narrow units (variance 1e-4, one apart on a line), ``phi(mu_i)`` is
``e_i`` exactly, on both paths (checked below): ``dF = F - I`` gives the example's F, exactly
off the diagonal (where the thresholds are met) and to 1e-16 on it.
"""

from __future__ import annotations

import copy

import helpers
import numpy as np
import pytest
import test_agent as agent_hand
import test_models as model_hand
import test_planner_oracle as oracle
import test_planner_orders as orders_hand
import torch

from mixfs_torch import kernels
from mixfs_torch.agent import DynaAgent, DynaMG, LinearQ
from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, RewardModel, SimpleDynamics, Transition

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
GAMMA, ALPHA, TAU = 0.9, 0.1, 0.1
NARROW = 1e-4  # the units' variance: one apart, their features at a centre are exactly one-hot
TOL = 1e-12

#: (model, constrained): Simple as the paper's Alg. 1 has it; MixFS unconstrained, so that the
#: examples' entries at th2 stay exact; MixFS constrained, the paper's (the examples' columns
#: sum to 1, to within an ulp)
MODELS = [("simple", False), ("mixfs", False), ("mixfs", True)]
MODEL_IDS = ["simple", "mixfs", "mixfs-constrained"]


def t(values) -> torch.Tensor:
    return torch.tensor(values, dtype=F64)


def narrow_basis(k: int, runs: int) -> NGnet:
    return NGnet.from_centres([[float(i)] for i in range(k)], NARROW, runs=runs)


def one_hot_near(x: float, k: int) -> np.ndarray:
    """The narrow basis's features of ``x`` (not near a midpoint): its nearest unit's one-hot."""
    phi = np.zeros(k)
    phi[min(max(round(x), 0), k - 1)] = 1.0
    return phi


def make_agent(model: str, path: str, runs: int, n_actions: int, k: int, n_plan: int,
               th1: float, th2: float, plan_alpha: float = ALPHA, constrain: bool = False,
               features: NGnet | None = None) -> DynaAgent:
    """Q, the reward model, ``model`` and Dyna-MG's planner, on ``path``; on the compiled path
    the learn is the one fused call."""
    features = narrow_basis(k, runs) if features is None else features
    q = LinearQ(runs, n_actions, k, ALPHA, GAMMA, TAU)
    dynamics = (SimpleDynamics if model == "simple" else MixFS)(features, n_actions, ALPHA,
                                                                constrain=constrain)
    planner = DynaMG(runs, k, n_plan, th1, th2, GAMMA, plan_alpha)
    agent = helpers.on_path(path, DynaAgent(q, dynamics, RewardModel(features, n_actions, ALPHA),
                                            planner))
    ran = "compiled" if path == "compiled" else "torch"
    assert kernels.paths(None, features, agent) == {
        "features": ran, "q": ran, "reward": ran, "model": ran, "planner": ran, "task": None,
        "learn": ran}
    assert agent.fused() is (path == "compiled")
    return agent


# --- the planner's examples, through a learn that changes nothing else -------------------------

def padded(values, shape) -> torch.Tensor:
    """``values`` with zeros after them up to ``shape`` (the spectator's entries)."""
    values = np.asarray(values, dtype=float)
    out = np.zeros(shape)
    out[tuple(slice(0, n) for n in values.shape)] = values
    return torch.tensor(out)


def learn_a_plan(model: str, constrain: bool, path: str, theta, F, b, queue, active, n_plan,
                 th2, plan_alpha, th1=0.2):
    """One learn step of a transition that leaves everything but the planner as it is (the
    module's docstring), from the example's theta ``[R, A, K]``, ``F [R, A, K(i), K(j)]``,
    ``b`` and ``queue [R, K]``: the example's theta, queue and backups after it."""
    runs, n_actions, k = np.shape(theta)
    m = k  # the spectator
    agent = make_agent(model, path, runs, n_actions, k + 1, n_plan, th1, th2, plan_alpha,
                       constrain=constrain)
    shape = (runs, n_actions, k + 1)
    with torch.no_grad():
        agent.q.theta.copy_(padded(theta, shape))
        agent.reward.b.copy_(padded(b, shape))
        agent.planner.queue.copy_(padded(queue, (runs, k + 1)))
        F_full = padded(F, (*shape, k + 1))
        if model == "simple":
            agent.model.F.copy_(F_full)
        else:
            agent.model.dF.copy_(F_full - torch.eye(k + 1, dtype=F64))
    agent.model.forget_cache()
    # the premises: the model's matrix is the example's, and the basis one-hot at the centres
    check = copy.deepcopy(agent)
    centres = check.model.features.centres
    assert torch.equal(check.model.features(centres), torch.eye(k + 1, dtype=F64).expand(
        runs, k + 1, k + 1))
    gap = (check.model.transition_matrix() - F_full).abs().max().item()
    assert gap <= (1e-15 if constrain else 2e-16), gap
    before = {name: value.clone() for name, value in agent.state_dict().items()
              if name.startswith(("model.", "reward.")) and value.is_floating_point()
              and not name.startswith("model._")}
    tr = Transition(x=t([[float(m)]] * runs), phi=padded([[0.0] * k + [1.0]] * runs,
                                                          (runs, k + 1)),
                    action=torch.zeros(runs, dtype=torch.long), reward=torch.zeros(runs,
                                                                                  dtype=F64),
                    x_next=t([[float(m)]] * runs), phi_next=torch.zeros(runs, k + 1, dtype=F64),
                    active=torch.tensor(active))
    delta = agent.learn(tr)
    assert not delta.any()
    for name, value in before.items():  # the models learned nothing from it
        assert torch.equal(agent.state_dict()[name], value), name
    theta_after, queue_after = agent.q.theta.numpy(), agent.planner.queue.numpy()
    assert not theta_after[..., m].any() and not queue_after[:, m].any()
    return theta_after[..., :m], queue_after[:, :m], agent.planner.updates.tolist()


@pytest.mark.parametrize("model, constrain", MODELS, ids=MODEL_IDS)
def test_the_one_pop_example_through_learn(model, constrain, kernel_path):
    theta, queue, updates = learn_a_plan(
        model, constrain, kernel_path, [agent_hand.THETA_HAND], [agent_hand.F_HAND],
        [agent_hand.B_HAND], [agent_hand.QUEUE_HAND], [True], n_plan=1, th2=0.3,
        plan_alpha=agent_hand.ALPHA_HAND)
    want_theta, want_queue = agent_hand.HAND_RESULT["sequential"]
    np.testing.assert_allclose(theta[0], want_theta, rtol=0, atol=TOL)
    np.testing.assert_allclose(queue[0], want_queue, rtol=0, atol=TOL)
    assert updates == [2]  # j = 1 and j = 2; j = 3's 0.3 is th2 itself, j = 0 is i


@pytest.mark.parametrize("model, constrain", MODELS, ids=MODEL_IDS)
def test_the_requeued_pops_example_through_learn(model, constrain, kernel_path):
    theta, queue, _ = learn_a_plan(
        model, constrain, kernel_path, [agent_hand.THETA_HAND], [agent_hand.F_HAND],
        [agent_hand.B_HAND], [agent_hand.QUEUE_HAND], [True], n_plan=3, th2=0.3,
        plan_alpha=agent_hand.ALPHA_HAND)
    want_theta, want_queue, popped, _ = agent_hand.plan_by_hand(
        agent_hand.THETA_HAND, agent_hand.F_HAND, agent_hand.B_HAND, agent_hand.QUEUE_HAND, 3,
        0.3, GAMMA, agent_hand.ALPHA_HAND)
    assert popped == [0, 3, 2]
    np.testing.assert_allclose(theta[0], want_theta, rtol=0, atol=TOL)
    np.testing.assert_allclose(queue[0], want_queue, rtol=0, atol=TOL)


@pytest.mark.parametrize("active", [[True, True], [True, False], [False, True]])
@pytest.mark.parametrize("model, constrain", MODELS[:2], ids=MODEL_IDS[:2])
def test_the_two_runs_example_through_learn(model, constrain, active, kernel_path):
    h = orders_hand
    theta, queue, updates = learn_a_plan(model, constrain, kernel_path, h.THETA_HAND, h.F_HAND,
                                         h.B_HAND, h.QUEUE_HAND, active, n_plan=1, th2=h.TH2,
                                         plan_alpha=h.ALPHA_HAND)
    want_theta, want_queue = h.IN_ORDER
    for r in range(2):
        if active[r]:  # the example's pop
            np.testing.assert_allclose(theta[r], want_theta[r], rtol=0, atol=TOL)
            np.testing.assert_allclose(queue[r], want_queue[r], rtol=0, atol=TOL)
            assert updates[r] == 2
        else:  # a run that waits is left exactly as it was
            np.testing.assert_array_equal(theta[r], h.THETA_HAND[r])
            np.testing.assert_array_equal(queue[r], h.QUEUE_HAND[r])
            assert updates[r] == 0


PLANNING = [p for p in oracle.PROBLEMS if p.n_plan > 0]  # n_plan = 0 is Q(0): no learn to fuse


@pytest.mark.parametrize("model, constrain", MODELS[:2], ids=MODEL_IDS[:2])
@pytest.mark.parametrize("p", PLANNING, ids=[i for i, p in zip(oracle.IDS, oracle.PROBLEMS,
                                                               strict=True) if p.n_plan > 0])
def test_the_oracles_problems_through_learn(p, model, constrain, kernel_path):
    """Ties, entries exactly at th2, th2 = 0, exact zeros, one unit, one action, a run that
    waits, through the learn: as the independent planner has them."""
    want_theta, want_queue, want_updates, _ = oracle.by_oracle(p)
    theta, queue, updates = learn_a_plan(model, constrain, kernel_path, p.theta, p.F, p.b,
                                         p.queue, p.active, p.n_plan, p.th2, oracle.ALPHA)
    np.testing.assert_allclose(theta, want_theta, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(queue, want_queue, rtol=TOL, atol=TOL)
    np.testing.assert_array_equal(queue == 0, want_queue == 0)
    assert updates == want_updates


# --- Q, the models and the queue's puts, through the learn ------------------------------------

PHI_2 = [0.0, 0.25, 0.25, 0.5]
X, X_NEXT = [0.2, 2.4], [1.1, 3.6]  # the narrow basis's states: units 0, 2 and then 1, 3


@pytest.mark.parametrize("model", ["simple", "mixfs"])
@pytest.mark.parametrize("case", range(3))
def test_q_the_models_and_the_puts_through_learn(case, model, kernel_path):
    """Q's two-run examples (``test_agent``) as one learn step, from models at zero, with
    th1 = 0.1 and two pops. The models' steps by hand: Simple's ``F_a += alpha phi' phi^T``,
    MixFS's Alg. 2 with the narrow basis (``x~' = x``, ``phi(x~')`` its nearest unit's one-hot),
    the reward model's ``b_a += alpha R phi``. The puts: run 0's ``phi[0] = 0.1`` is th1 itself
    and is not queued, its 1 and 2 are, and both are popped; run 1's 3 is popped first, then of
    the tie between 1 and 2 (``|delta| 0.25`` each) the lower index. Every entry of F off the
    diagonal stays below th2, so the pops have no predecessors."""
    theta, actions, rewards, phi_next = agent_hand.Q0_CASES[case]
    phi = [agent_hand.PHI, PHI_2]
    agent = make_agent(model, kernel_path, runs=2, n_actions=2, k=4, n_plan=2, th1=0.1,
                       th2=0.3)
    with torch.no_grad():
        agent.q.theta.copy_(t(theta))
    tr = Transition(x=t([[x] for x in X]), phi=t(phi), action=torch.tensor(actions),
                    reward=t(rewards), x_next=t([[x] for x in X_NEXT]), phi_next=t(phi_next),
                    active=torch.tensor([True, True]))
    delta = agent.learn(tr)
    for r in range(2):
        a, p, p_next = actions[r], np.array(phi[r]), np.array(phi_next[r])
        d, new_theta = agent_hand.q0_by_hand(theta[r], phi[r], a, rewards[r], phi_next[r])
        assert float(delta[r]) == pytest.approx(d, abs=TOL)
        np.testing.assert_allclose(agent.q.theta[r].numpy(), new_theta, rtol=0, atol=TOL)
        b = np.zeros((2, 4))
        b[a] = ALPHA * rewards[r] * p
        np.testing.assert_allclose(agent.reward.b[r].numpy(), b, rtol=0, atol=TOL)
        if model == "simple":
            F = np.zeros((2, 4, 4))
            F[a] = ALPHA * np.outer(p_next, p)
            np.testing.assert_allclose(agent.model.F[r].numpy(), F, rtol=0, atol=TOL)
            error = p_next
        else:
            error = p_next - one_hot_near(X[r], 4)  # x~' = x: W = d = 0, dF phi = 0
            dF, W, dd = np.zeros((2, 4, 4)), np.zeros((2, 4)), np.zeros(2)
            dF[a] = ALPHA * np.outer(error, p)
            W[a] = ALPHA * (X_NEXT[r] - X[r]) * p
            dd[a] = ALPHA * (X_NEXT[r] - X[r])
            np.testing.assert_allclose(agent.model.dF[r].numpy(), dF, rtol=0, atol=TOL)
            np.testing.assert_allclose(agent.model.W[r, :, 0].numpy(), W, rtol=0, atol=TOL)
            np.testing.assert_allclose(agent.model.d[r, :, 0].numpy(), dd, rtol=0, atol=TOL)
        assert float(agent._job_feature_sq[r]) == pytest.approx(error @ error, abs=TOL)
    d1 = abs(float(delta[1]))
    assert d1 > 0
    np.testing.assert_allclose(agent.planner.queue.numpy(),
                               [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.25 * d1, 0.0]],
                               rtol=0, atol=TOL)
    assert agent.planner.updates.tolist() == [0, 0]
    assert agent.model.recomputed.tolist() == [[1, 1], [1, 1]]  # the pops asked for F once


@pytest.mark.parametrize("model", ["simple", "mixfs"])
@pytest.mark.parametrize("runs, n_actions", model_hand.RUNS_ACTIONS)
def test_the_models_examples_through_learn(runs, n_actions, model, kernel_path):
    """``test_models``' three steps per run (its 2-unit basis, its Alg. 2 by hand) as learn
    steps, with Q and the reward model by hand beside them; th1 = 1 queues nothing, so no
    step plans, and no transition matrix is ever computed (section 3.3.1)."""
    agent = make_agent(model, kernel_path, runs, n_actions, k=2, n_plan=5, th1=1.0, th2=0.3,
                       features=model_hand.basis(runs))
    theta = np.zeros((runs, n_actions, 2))
    b = np.zeros((runs, n_actions, 2))
    F, dF = np.zeros((runs, n_actions, 2, 2)), np.zeros((runs, n_actions, 2, 2))
    W, d = np.zeros((runs, n_actions, 2)), np.zeros((runs, n_actions))
    for step in range(3):
        s = model_hand.STEPS[step]
        term = (0,) if step == 1 else ()  # run 0's second step ends its episode
        tr = model_hand.transition(step, runs, n_actions, terminal=term)
        delta = agent.learn(tr)
        for r in range(runs):
            a = model_hand.step_actions(step, n_actions)[r]
            phi = model_hand.phi_hand(s["x"][r], r)
            phi_next = np.zeros(2) if r in term else model_hand.phi_hand(s["x_next"][r], r)
            want, theta[r] = agent_hand.q0_by_hand(theta[r].tolist(), phi.tolist(), a,
                                                   s["reward"][r], phi_next.tolist())
            assert float(delta[r]) == pytest.approx(want, abs=TOL)
            b[r, a] += ALPHA * (s["reward"][r] - b[r, a] @ phi) * phi
            F[r, a] += ALPHA * np.outer(phi_next - F[r, a] @ phi, phi)
            dF[r, a], W[r, a], d[r, a] = model_hand.alg2_hand(
                dF[r, a], W[r, a], d[r, a], s["x"][r], s["x_next"][r], phi_next, r)
        np.testing.assert_allclose(agent.q.theta.numpy(), theta, rtol=0, atol=TOL)
        np.testing.assert_allclose(agent.reward.b.numpy(), b, rtol=0, atol=TOL)
        if model == "simple":
            np.testing.assert_allclose(agent.model.F.numpy(), F, rtol=0, atol=TOL)
        else:
            np.testing.assert_allclose(agent.model.dF.numpy(), dF, rtol=0, atol=TOL)
            np.testing.assert_allclose(agent.model.W.numpy()[..., 0, :], W, rtol=0, atol=TOL)
            np.testing.assert_allclose(agent.model.d.numpy()[..., 0], d, rtol=0, atol=TOL)
    assert np.abs(theta).max() > 1e-3 and np.abs(W).max() > 1e-3  # the examples do learn
    assert not agent.planner.queue.any() and not agent.model.recomputed.any()


@pytest.mark.parametrize("model", ["simple", "mixfs"])
def test_one_unit_and_one_action_through_learn(model, kernel_path):
    """K = 1, A = 1: phi = phi' = (1). delta = R + (gamma - 1) theta, theta += alpha delta;
    Simple's F += alpha (1 - F); MixFS's dF += alpha (1 - dF - 1) stays 0 from 0, its state
    part learns x' - (x + W + d); the one feature is queued with |delta|, popped, and has no
    predecessor (it is i)."""
    agent = make_agent(model, kernel_path, runs=1, n_actions=1, k=1, n_plan=5, th1=0.2,
                       th2=0.0)
    theta = F = W = d = 0.0
    for step, (x, x_next, reward) in enumerate([(0.3, 0.5, 1.0), (0.5, 0.2, -0.5),
                                                 (0.2, 0.9, 0.25)]):
        tr = Transition(x=t([[x]]), phi=t([[1.0]]), action=torch.zeros(1, dtype=torch.long),
                        reward=t([reward]), x_next=t([[x_next]]), phi_next=t([[1.0]]),
                        active=torch.tensor([True]))
        delta = float(agent.learn(tr)[0])
        want = reward + (GAMMA - 1.0) * theta
        assert delta == pytest.approx(want, abs=TOL), step
        theta += ALPHA * want
        F += ALPHA * (1.0 - F)
        error = x_next - (x + W + d)
        W, d = W + ALPHA * error, d + ALPHA * error
        assert float(agent.q.theta[0, 0, 0]) == pytest.approx(theta, abs=TOL)
        if model == "simple":
            assert float(agent.model.F[0, 0, 0, 0]) == pytest.approx(F, abs=TOL)
        else:
            assert float(agent.model.dF[0, 0, 0, 0]) == 0.0
            assert float(agent.model.W[0, 0, 0, 0]) == pytest.approx(W, abs=TOL)
            assert float(agent.model.d[0, 0, 0]) == pytest.approx(d, abs=TOL)
        assert not agent.planner.queue.any()  # queued, then popped
        assert agent.planner.updates.tolist() == [0]


# --- a run that finishes mid-batch -----------------------------------------------------------

@pytest.mark.parametrize("agent", ["dyna_simple", "dyna_mixfs"])
def test_a_run_that_finishes_mid_batch(agent, kernel_path):
    """Three runs of the maze, episodes cut at 4 actions, so that they end at different
    steps: each run's episodes are recorded as its own steps say (lengths counted here from
    the active flags before each step and the ends after it; a return is -0.003 per action,
    +1 at the goal or -0.5 outside), a finished run steps no more and its learner stays as it
    was, and the job ends when the last run has its episodes."""
    episodes = 5
    cfg = helpers.compose("navigate", f"agent={agent}", "env.max_steps=4", "env.map=open",
                          f"kernels={kernel_path}", runs=3, episodes=episodes,
                          tensorboard=False)
    ro = helpers.rollout(cfg)
    assert kernels.paths(ro.task, ro.features, ro.agent)["learn"] == (
        "compiled" if kernel_path == "compiled" else "torch")
    lengths = [[] for _ in range(3)]
    current, frozen, finished_at, steps = [0, 0, 0], {}, {}, 0
    while not ro.finished:
        active = ro.active.clone()
        done = ro.step()
        steps += 1
        for r in range(3):
            if r in frozen:  # finished: nothing of it moves
                assert not active[r] and not done[r]
                for name, value in frozen[r].items():
                    assert torch.equal(ro.agent.state_dict()[name][r], value), name
                continue
            current[r] += int(active[r])
            if done[r]:
                lengths[r].append(current[r])
                current[r] = 0
                if len(lengths[r]) == episodes:
                    finished_at[r] = steps
                    # all it learned (the models' cache flags aside: a refresh that another
                    # run's pops ask for makes its matrices current too)
                    frozen[r] = {n: v[r].clone() for n, v in ro.agent.state_dict().items()
                                 if v.dim() and v.shape[0] == 3
                                 and not n.endswith(("_stale", "recomputed"))}
                    assert not bool(ro.active[r])
        assert ro.slowest == min(len(x) for x in lengths)
    assert len(set(finished_at.values())) > 1, finished_at  # they did finish apart
    assert ro.lengths.tolist() == lengths
    assert int(ro.real_steps) == sum(map(sum, lengths))
    assert ro.episode.tolist() == [episodes] * 3 and ro.episodes_done == 3 * episodes
    for r in range(3):
        for e in range(episodes):
            ret, n = float(ro.returns[r, e]), lengths[r][e]
            ends = {"goal": 1.0 - 0.003 * n, "out": -0.5 - 0.003 * n}
            if n == 4:
                ends["truncated"] = -0.003 * n
            matched = [k for k, v in ends.items() if abs(ret - v) < 1e-9]
            assert len(matched) == 1, (r, e, ret, n)
            assert bool(ro.terminations[r, e]) == (matched[0] != "truncated")
