"""The models as PyTorch modules: their learned tensors are parameters, the autograd rule steps
through torch.optim's rules one slice at a time, an older checkpoint still loads, and the
README's torch.func example runs."""

from __future__ import annotations

import json
import shutil

import func_example
import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import LinearQ
from mixfs_torch.experiments.control import train
from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, MixFS3, RewardModel, SimpleDynamics, Transition
from mixfs_torch.models.optim import torch_optimizer

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64
FIXTURES = helpers.ROOT / "tests" / "fixtures"


def basis(runs=2):
    return NGnet.grid(runs, [3, 3], [-1.0, -1.0], [1.0, 1.0], noise=0.0)


def transitions(runs, n, n_actions, seed, features=None):
    features = features or basis(runs)
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        x = torch.rand(runs, 2, generator=g, dtype=F64) * 2 - 1
        x_next = (x + 0.3 * (torch.rand(runs, 2, generator=g, dtype=F64) - 0.5)).clamp(-1, 1)
        out.append(Transition(x=x, phi=features(x), action=torch.randint(0, n_actions, (runs,),
                                                                         generator=g),
                              reward=torch.rand(runs, generator=g, dtype=F64),
                              x_next=x_next, phi_next=features(x_next),
                              active=torch.rand(runs, generator=g) > 0.2))
    return features, out


# --- parameters ----------------------------------------------------------------------------------

@pytest.mark.parametrize("make, names", [
    (lambda f: SimpleDynamics(f, 4, 0.1), {"F": (2, 4, 9, 9)}),
    (lambda f: MixFS(f, 4, 0.1), {"dF": (2, 4, 9, 9), "W": (2, 4, 2, 9), "d": (2, 4, 2)}),
    (lambda f: MixFS3(f, 4, 0.1), {"dF": (2, 4, 9, 9), "W": (2, 4, 2, 9), "d": (2, 4, 2),
                                   "A": (2, 4, 2, 2)}),
    (lambda f: RewardModel(f, 4, 0.1), {"b": (2, 4, 9)}),
    (lambda f: LinearQ(2, 4, 9, 0.1, 0.9, 0.1), {"theta": (2, 4, 9)}),
], ids=["simple", "mixfs", "mixfs3", "reward", "q"])
def test_parameters_are_exactly_the_learned_tensors(make, names):
    module = make(basis())
    params = dict(module.named_parameters())
    assert {n: tuple(p.shape) for n, p in params.items()} == names  # the run dimension first
    assert not any(p.requires_grad for p in params.values())  # they learn by their own rules
    for name in names:  # checkpoints keep their keys
        assert name in module.state_dict()
    # the caches are buffers outside the state dict
    assert not any(n.startswith("_matrix") for n in module.state_dict())


def test_forward_is_predict():
    features, trs = transitions(2, 5, 4, seed=0)
    model = MixFS3(features, 4, 0.1)
    for tr in trs:
        model.update(tr)
    tr = trs[0]
    assert torch.equal(model(tr.phi, tr.x, tr.action), model.predict(tr.phi, tr.x, tr.action))
    reward = RewardModel(features, 4, 0.1)
    assert torch.equal(reward(tr.phi, tr.action), reward.predict(tr.phi, tr.action))


@pytest.mark.parametrize("kind", ["simple", "mixfs", "mixfs3", "reward", "q"])
def test_the_rules_leave_no_graph_and_ignore_requires_grad(kind):
    features, trs = transitions(2, 20, 4, seed=1)
    make = {"simple": lambda: SimpleDynamics(features, 4, 0.1),
            "mixfs": lambda: MixFS(features, 4, 0.1),
            "mixfs3": lambda: MixFS3(features, 4, 0.1),
            "reward": lambda: RewardModel(features, 4, 0.1),
            "q": lambda: LinearQ(2, 4, 9, 0.1, 0.9, 0.1)}[kind]
    plain, tracked = make(), make().requires_grad_()
    for tr in trs:
        for module in (plain, tracked):
            if kind == "q":
                module.update(tr.phi, tr.action, tr.reward, tr.phi_next, tr.active)
            else:
                module.update(tr)
    for (name, a), b in zip(plain.named_parameters(), tracked.parameters(), strict=True):
        assert b.requires_grad and b.grad_fn is None and b.grad is None, name
        assert torch.equal(a, b), name  # the same numbers with or without requires_grad
        assert a.abs().sum() > 0, name


def test_gradients_and_hooks_work_as_on_any_module():
    features, trs = transitions(2, 10, 4, seed=2)
    model = MixFS(features, 4, 0.1)
    for tr in trs:
        model.update(tr)
    model.requires_grad_()
    seen = []
    model.W.register_hook(lambda g: seen.append(g.shape))
    tr = trs[0]
    loss = (model(tr.phi, tr.x, tr.action) - tr.phi_next).square().sum()
    loss.backward()
    assert seen == [torch.Size([2, 4, 2, 9])]
    # only the taken action's slice of each run has a gradient
    for r in range(2):
        for a in range(4):
            assert bool(model.dF.grad[r, a].any()) == (a == int(tr.action[r]))
    optim = torch.optim.SGD(model.parameters(), lr=0.1)  # torch.optim can be pointed at it
    before = model.dF.detach().clone()
    optim.step()
    assert not torch.equal(model.dF.detach(), before)


# --- the autograd rule's optimizers -------------------------------------------------------------

def test_sgd_with_lr_alpha_is_the_autograd_rule_bit_for_bit():
    features, trs = transitions(3, 30, 4, seed=3)
    model = MixFS(features, 4, 0.1, update_rule="autograd", optimizer="sgd")  # lr = alpha
    params = {n: p.detach().clone() for n, p in model.named_parameters()}
    for tr in trs:
        # the plain autograd rule: one SGD step of size alpha on the action's slice, the gradient
        # by autograd
        pairs = torch.arange(3) * 4 + tr.action
        slices = {n: p.view(-1, *p.shape[2:]).index_select(0, pairs) for n, p in params.items()}
        grads, _ = model.loss_gradient(tr, slices)
        model.update(tr)
        step = 0.1 * tr.active.to(F64)
        for name, p in params.items():
            g = grads[name]
            p.view(-1, *p.shape[2:]).index_add_(0, pairs,
                                                -step.view(-1, *[1] * (g.dim() - 1)) * g)
    for name, p in params.items():
        assert torch.equal(getattr(model, name), p), name


def phi_1d(x: float) -> np.ndarray:
    g = np.exp(-((x - np.array([-1.0, 1.0])) ** 2) / (2 * 0.5))
    return g / g.sum()


def dphi_1d(x: float) -> np.ndarray:
    """d phi / d x for the two units: phi_k (dlog G_k - sum_j phi_j dlog G_j)."""
    dlog = -(x - np.array([-1.0, 1.0])) / 0.5
    p = phi_1d(x)
    return p * (dlog - p @ dlog)


def one_run(x, x_next, action):
    def t(v):
        return torch.tensor(np.array([v]), dtype=F64)

    return Transition(x=t([x]), phi=t(phi_1d(x)), action=torch.tensor([action]),
                      reward=torch.zeros(1, dtype=F64), x_next=t([x_next]),
                      phi_next=t(phi_1d(x_next)), active=torch.tensor([True]))


def test_adam_by_hand_two_steps_and_the_other_action_untouched():
    lr, (b1, b2), eps = 0.05, (0.9, 0.999), 1e-8
    model = MixFS(NGnet.from_centres([[-1.0], [1.0]], 0.5), 2, 0.1, update_rule="autograd",
                  optimizer="adam", lr=lr, betas=(b1, b2), eps=eps)
    p = {"dF": np.zeros((2, 2)), "W": np.zeros((1, 2)), "d": np.zeros(1)}
    m = {n: np.zeros_like(v) for n, v in p.items()}
    v = {n: np.zeros_like(v) for n, v in p.items()}
    for t, (x, x_next) in enumerate(((0.3, 0.8), (-0.4, 0.1)), start=1):
        model.update(one_run(x, x_next, action=1))
        # the loss 0.5 |phi' - dF phi - phi(x + W phi + d)|^2 and its gradient, by hand
        phi, target = phi_1d(x), phi_1d(x_next)
        x_pred = x + float((p["W"] @ phi)[0]) + float(p["d"][0])
        r = target - p["dF"] @ phi - phi_1d(x_pred)
        dx = -(r @ dphi_1d(x_pred))  # d loss / d x~'
        grads = {"dF": -np.outer(r, phi), "W": dx * phi[None, :], "d": np.array([dx])}
        for n in p:  # torch.optim.Adam's rule
            m[n] = b1 * m[n] + (1 - b1) * grads[n]
            v[n] = b2 * v[n] + (1 - b2) * grads[n] ** 2
            m_hat, v_hat = m[n] / (1 - b1 ** t), v[n] / (1 - b2 ** t)
            p[n] = p[n] - lr * m_hat / (np.sqrt(v_hat) + eps)
    for n in p:
        np.testing.assert_allclose(getattr(model, n)[0, 1].numpy(), p[n], rtol=1e-10,
                                   atol=1e-14, err_msg=n)
        # action 0 was never taken: its slice and its moments are as they started
        assert not getattr(model, n)[0, 0].any(), n
        assert not getattr(model, f"_optim_m_{n}")[0, 0].any() and \
            not getattr(model, f"_optim_v_{n}")[0, 0].any()
    assert model._optim_steps.tolist() == [[0, 2]]


@pytest.mark.parametrize("kind", ["sgd", "adam", "rmsprop"])
def test_each_slice_follows_torch_optim_on_that_slice_alone(kind):
    # run r's action a: torch.optim stepping a copy of that slice only when it is taken
    features, trs = transitions(2, 40, 3, seed=4)
    settings = {"lr": 0.02, "betas": (0.8, 0.99), "eps": 1e-6, "rms_decay": 0.9}
    model = MixFS3(features, 3, 0.1, update_rule="autograd", a_rate=0.5, optimizer=kind,
                   **settings)
    names = ("dF", "W", "d", "A")
    copies = {(r, a): {n: getattr(model, n)[r, a].detach().clone().requires_grad_()
                       for n in names} for r in range(2) for a in range(3)}
    optims = {}
    for key, leaves in copies.items():
        groups = [{"params": [leaves[n]], "lr": settings["lr"] * (0.5 if n == "A" else 1.0)}
                  for n in names]
        optims[key] = torch_optimizer(kind, groups, settings["lr"], settings["betas"],
                                      settings["eps"], settings["rms_decay"])
    for tr in trs:
        pairs = torch.arange(2) * 3 + tr.action
        slices = {n: getattr(model, n).view(-1, *getattr(model, n).shape[2:])
                  .index_select(0, pairs) for n in names}
        grads, _ = model.loss_gradient(tr, slices)
        model.update(tr)
        for r in range(2):
            if not bool(tr.active[r]):
                continue
            key = (r, int(tr.action[r]))
            for n in names:
                copies[key][n].grad = grads[n][r].clone()
            optims[key].step()
    for (r, a), leaves in copies.items():
        for n in names:
            torch.testing.assert_close(getattr(model, n)[r, a], leaves[n].detach(), rtol=1e-9,
                                       atol=1e-12, msg=f"{kind} {n} run {r} action {a}")


def test_the_optimizers_state_is_in_checkpoints_and_resumes(tmp_path):
    from mixfs_torch.logging import load_checkpoint, save_checkpoint

    cfg = helpers.compose("control", "agent=dyna_mixfs_autograd", "optimizer=adam", runs=2,
                          episodes=4, tensorboard=False)
    whole = helpers.rollout(cfg)
    for _ in range(25):
        whole.step()
    state = whole.state_dict()
    assert {"model._optim_m_dF", "model._optim_v_W", "model._optim_steps"} <= set(state["agent"])
    save_checkpoint(tmp_path / "c.pt", {"rollout": state})
    again = helpers.rollout(cfg)
    again.load_state_dict(load_checkpoint(tmp_path / "c.pt")["rollout"])
    for run in (whole, again):
        while not run.finished:
            run.step()
    assert torch.equal(again.agent.model.dF, whole.agent.model.dF)
    assert torch.equal(again.agent.model._optim_v_dF, whole.agent.model._optim_v_dF)
    assert torch.equal(again.returns, whole.returns)


def test_adam_and_rmsprop_need_the_autograd_rule():
    from mixfs_torch.rules import BadValue

    with pytest.raises(BadValue, match="only with update_rule=autograd"):
        MixFS(basis(), 4, 0.1, optimizer="adam")


# --- an older checkpoint -------------------------------------------------------------------------

def test_a_checkpoint_from_before_the_parameters_loads_and_resumes(tmp_path):
    # a job (Dyna-MG(MixFS, autograd), 1 run x 6 episodes) stopped by SIGTERM at its batched step
    # 20, saved when the learned tensors were buffers; and the curves of the same job run through
    job = tmp_path / "job"
    job.mkdir()
    shutil.copy(FIXTURES / "checkpoint_before_parameters.pt", job / "checkpoint.pt")
    uninterrupted = json.loads((FIXTURES / "uninterrupted_before_parameters.json").read_text())
    metrics = train(helpers.compose("control", f"resume={job}"))
    assert metrics["status"] == "complete"
    assert metrics["returns"] == uninterrupted["returns"]
    assert metrics["lengths"] == uninterrupted["lengths"]


# --- torch.func ----------------------------------------------------------------------------------

def test_the_readme_func_example_runs_and_its_jacobians_are_right():
    jac, by_state = func_example.by_parameter, func_example.by_state
    model, x, action = func_example.model, func_example.x, func_example.action
    phi = func_example.features(x)[0]  # [K]
    k, a = phi.shape[0], int(action)
    # d f_k / d dF[0, a', j, i] = [a' = a] [j = k] phi_i: eq. (10) is linear in dF
    expected = torch.zeros(1, k, 1, 4, k, k, dtype=F64)
    for row in range(k):
        expected[0, row, 0, a, row] = phi
    torch.testing.assert_close(jac["dF"], expected)
    assert not jac["W"][0, :, 0, [b for b in range(4) if b != a]].any()
    # the state Jacobian against central differences
    eps = 1e-6
    for dim in range(2):
        step = torch.zeros_like(x)
        step[0, dim] = eps
        diff = (func_example.next_features(dict(model.named_parameters()), x + step)
                - func_example.next_features(dict(model.named_parameters()), x - step))
        torch.testing.assert_close(by_state[0, :, 0, dim], diff[0] / (2 * eps), rtol=1e-6,
                                   atol=1e-8)


def test_the_readme_shows_the_func_example_as_it_is():
    text = (helpers.ROOT / "README.md").read_text()
    begin, end = "<!-- torch.func example -->", "<!-- /torch.func example -->"
    assert begin in text and end in text, "README.md has no torch.func example block"
    block = text.split(begin, 1)[1].split(end, 1)[0].strip()
    block = block.removeprefix("```python").removesuffix("```").strip()
    assert block == (helpers.ROOT / "tests" / "func_example.py").read_text().strip()

