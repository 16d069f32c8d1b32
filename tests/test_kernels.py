"""The compiled kernels (``mixfs_torch.kernels``) against the torch path, their reference.

The kernels are not bit for bit the torch code (their own ``exp``, one division per
normalisation, sums in their own order), so the two are held to 1e-12 on every learned tensor:
on random problems, after a fixed sequence of real transitions, and along short jobs of every
model and planner. The maze's kernel keeps its reference's arithmetic and is checked bit for bit.
"""

from __future__ import annotations

import copy
import ctypes
import logging
import math
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import compose, rollout

from mixfs_torch import config, kernels
from mixfs_torch.config import runtime
from mixfs_torch.experiments.control import job_kernels, train
from mixfs_torch.features import NGnet
from mixfs_torch.models import DynamicsModel, MixFS
from mixfs_torch.models.base import Transition

# every test here is of the compiled path: skipped where no C compiler builds the kernels
pytestmark = pytest.mark.usefixtures("compiled_kernels")

AGENTS = ["q0", "dyna_simple", "dyna_mixfs", "dyna_mixfs3", "dyna_random_mixfs",
          "dyna_random_simple"]
#: the same agents with the models' other constraint setting (Simple constrained, MixFS not)
VARIANTS = [("dyna_simple", "model.constrain=true"), ("dyna_mixfs", "model.constrain=false"),
            ("dyna_mixfs3", "model.constrain=false")]
TOL = 1e-12


def learned(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Every floating tensor a module holds (parameters, buffers, caches), by name."""
    return {name: t for name, t in [*module.named_parameters(), *module.named_buffers()]
            if t.is_floating_point()}


def assert_close(a: torch.nn.Module, b: torch.nn.Module, tol: float = TOL) -> None:
    for module in (*a.modules(), *b.modules()):
        if isinstance(module, DynamicsModel):
            module.transition_matrix()  # F made current (a compiled refresh writes F^T alone)
    ta, tb = learned(a), learned(b)
    assert ta.keys() == tb.keys()
    for name in ta:
        gap = (ta[name] - tb[name]).abs().max().item() if ta[name].numel() else 0.0
        assert gap <= tol, f"{name}: the two paths differ by {gap:.3g}"


def torch_twin(part):
    """A deep copy of ``part`` that steps by the torch path."""
    twin = copy.deepcopy(part)
    kernels.attach(twin, kernels=None)
    return twin


def job_cfg(agent: str, *extra: str, runs: int = 3, episodes: int = 4, **values):
    return compose("navigate", f"agent={agent}", *extra, runs=runs, episodes=episodes,
                   tensorboard=False, **values)


# --- the exp of the kernels ---------------------------------------------------------------------

@pytest.mark.quick
def test_exp_below_zero_is_within_two_ulp_of_the_libm_exp():
    fn = ctypes.CDLL(str(kernels.build())).exp_below_zero_f64
    fn.argtypes, fn.restype = [ctypes.c_double], ctypes.c_double
    g = torch.Generator().manual_seed(0)
    xs = [0.0, -1e-300, -0.5 * math.log(2), -708.0, -707.99,
          *(-708.0 * torch.rand(3000, generator=g, dtype=torch.float64)).tolist(),
          *(-torch.rand(1000, generator=g, dtype=torch.float64)).tolist()]
    for x in xs:
        exact = math.exp(x)
        assert abs(fn(x) - exact) <= 2 * math.ulp(exact), x


# --- each kernel on random problems ------------------------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_features_agree_with_the_torch_ngnet(compiled_kernels, seed):
    cfg = job_cfg("q0", f"seed={seed}", runs=4)
    features = rollout(cfg).features
    reference = torch_twin(features)
    g = torch.Generator().manual_seed(seed)
    # 19 states a run: two blocks of 8 (made together) and 3 one by one; also outside the map
    x = torch.rand(4, 19, 2, generator=g, dtype=torch.float64) * 1.4 - 0.2
    assert features.kernels is compiled_kernels and reference.kernels is None
    got, want = features(x), reference(x)
    assert got.shape == want.shape == (4, 19, features.n_units)
    assert (got - want).abs().max() <= TOL
    torch.testing.assert_close(got.sum(-1), torch.ones(4, 19, dtype=torch.float64))
    alone = torch.cat([features(x[:, n:n + 1]) for n in range(19)], dim=1)
    assert torch.equal(got, alone)  # a state's features, whatever states come with it


def recorded_transitions(cfg, steps: int) -> list[Transition]:
    """The first ``steps`` transitions of ``cfg``'s job on the torch path, as its learner saw
    them (cloned): a fixed sequence to feed to fresh learners."""
    ro = rollout(cfg.copy())
    kernels.attach(ro.task, ro.features, ro.agent, ro, kernels=None)
    seen, learn = [], ro.agent.learn

    def keep(tr: Transition):
        seen.append(Transition(**{k: v.clone() for k, v in vars(tr).items()}))
        return learn(tr)

    ro.agent.learn = keep
    for _ in range(steps):
        ro.step()
    return seen


@pytest.fixture(scope="module")
def sequences():
    """``sequences(agent, extra)``: the first 400 transitions of that job
    (``recorded_transitions``), recorded once for the fused and the part-by-part test; each
    test gets clones of its own."""
    done: dict[tuple[str, str], list[Transition]] = {}

    def get(agent: str, extra: str) -> list[Transition]:
        if (agent, extra) not in done:
            done[agent, extra] = recorded_transitions(job_cfg(agent, extra, runs=5,
                                                              episodes=100), 400)
        return [Transition(**{k: v.clone() for k, v in vars(tr).items()})
                for tr in done[agent, extra]]

    return get


@pytest.fixture(scope="module")
def references(sequences):
    """``references(agent, extra)``: a fresh torch-path learner of that job after its sequence
    (``sequences``), and Q's TD error at each step; learned once for the fused and the
    part-by-part test, which only read it."""
    done: dict[tuple[str, str], tuple[torch.nn.Module, list[torch.Tensor]]] = {}

    def get(agent: str, extra: str) -> tuple[torch.nn.Module, list[torch.Tensor]]:
        if (agent, extra) not in done:
            reference = rollout(job_cfg(agent, extra, runs=5, episodes=100,
                                        kernels="torch")).agent
            assert reference.q.kernels is None and not reference.fused()
            with torch.inference_mode():
                deltas = [reference.learn(tr).clone() for tr in sequences(agent, extra)]
            done[agent, extra] = reference, deltas
        return done[agent, extra]

    return get


@pytest.mark.xdist_group("kernels-sequences")  # one worker: each sequence recorded once
@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("agent, extra", [*[(a, "seed=3") for a in AGENTS], *VARIANTS])
def test_a_fixed_sequence_of_transitions_gives_the_same_learner(compiled_kernels, sequences,
                                                                references, agent, extra, fused):
    """A job's first 400 transitions, the same for both paths, into fresh learners (Q, the
    model, the reward model, the planner's queue): every tensor within 1e-12 at the end, and
    Q's TD errors at every step. The compiled learner learns in one call (``fused``, where
    its parts allow: Dyna-MG with Simple, MixFS or MixFS3) or part by part."""
    compiled = rollout(job_cfg(agent, extra, runs=5, episodes=100)).agent
    reference, deltas = references(agent, extra)
    assert compiled.q.kernels is compiled_kernels
    if not fused:
        compiled.kernels = None
    assert compiled.fused() is (fused and agent.startswith("dyna_mixfs") or
                                fused and agent == "dyna_simple")
    with torch.inference_mode():
        for step, (tr, delta) in enumerate(zip(sequences(agent, extra), deltas, strict=True)):
            assert (compiled.learn(tr) - delta).abs().max() <= TOL, step
    assert_close(compiled, reference)
    if compiled.plans:
        for transposed in (False, True):
            gap = (compiled.model.transition_matrix(transposed=transposed)
                   - reference.model.transition_matrix(transposed=transposed)).abs().max()
            assert gap <= TOL
        assert torch.equal(compiled.model.recomputed, reference.model.recomputed)
        assert torch.equal(compiled.planner.updates, reference.planner.updates)
        assert int(compiled.planner.updates.sum()) > 0  # the planner did plan


@pytest.mark.quick
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_planner_agrees_on_a_random_problem(seed):
    """Random theta, reward model and queue over a learned model: one ``plan`` of each path
    leaves the same theta, queue and backup counts."""
    ro = rollout(job_cfg("dyna_mixfs", f"seed={seed}", runs=6))
    for _ in range(30):
        ro.step()
    g = torch.Generator().manual_seed(seed)
    agent = ro.agent
    with torch.no_grad():
        agent.q.theta.copy_(torch.randn(agent.q.theta.shape, generator=g, dtype=torch.float64))
        agent.reward.b.copy_(torch.randn(agent.reward.b.shape, generator=g, dtype=torch.float64))
        queue = torch.rand(agent.planner.queue.shape, generator=g, dtype=torch.float64)
        agent.planner.queue.copy_(torch.where(queue > 0.6, queue, 0.0))
    active = torch.tensor([True, False, True, True, False, True])
    twin, before = torch_twin(agent), agent.planner.updates.clone()
    for a in (agent, twin):
        a.planner.plan(a.q.theta, a.model.transition_matrix, a.reward.b, active)
    assert_close(agent, twin)
    assert torch.equal(agent.planner.updates, twin.planner.updates)
    assert torch.equal(agent.planner.queue == 0, twin.planner.queue == 0)
    backups = agent.planner.updates - before
    assert (backups[~active] == 0).all() and (backups[active] > 0).all()  # who waits, waits


@pytest.mark.quick
def test_the_maze_kernel_is_its_reference_bit_for_bit(compiled_kernels):
    """The maze's kernel keeps the reference's arithmetic: positions, rewards and endings
    equal exactly, over random actions in every map, including runs that wait."""
    for where in ("env.map=wall", "env.map=open",
                  "env.walls=[[0.2,0.45,0.8,0.45],[0.6,0.05,0.6,0.3],[0.3,0.6,0.3,0.95]]"):
        ro = rollout(job_cfg("q0", where, runs=8))
        task, twin = ro.task, torch_twin(ro.task)
        assert task.kernels is compiled_kernels and twin.kernels is None
        g = torch.Generator().manual_seed(5)
        for _ in range(300):
            action = torch.randint(4, (8,), generator=g)
            active = torch.rand(8, generator=g) < 0.8
            got, want = task.step(action, active), twin.step(action, active)
            for a, b in zip(got, want, strict=True):
                assert torch.equal(a, b)
            assert torch.equal(task.t, twin.t)
            done = got[2] | got[3]
            task.reset(done), twin.reset(done)


# --- whole jobs ---------------------------------------------------------------------------------

@pytest.mark.parametrize("agent, extra", [*[(a, "seed=0") for a in AGENTS], *VARIANTS])
def test_a_short_job_agrees_with_the_torch_path(compiled_kernels, agent, extra):
    """Both paths of one job, stepped together: the same actions and episodes at every step,
    and the learner within 1e-12 at the end."""
    compiled = rollout(job_cfg(agent, extra))
    reference = rollout(job_cfg(agent, extra, kernels="torch"))
    assert reference.kernels is None and compiled.kernels is compiled_kernels
    steps = 0
    while not compiled.finished:
        done = compiled.step(), reference.step()
        assert torch.equal(*done) and torch.equal(compiled.x, reference.x), steps
        steps += 1
    assert reference.finished
    assert torch.equal(compiled.lengths, reference.lengths)
    assert (compiled.returns - reference.returns).abs().max() <= TOL
    assert int(compiled.real_steps) == int(reference.real_steps)
    assert_close(compiled.agent, reference.agent)


@pytest.mark.quick
def test_a_finished_run_costs_nothing_and_changes_nothing():
    """The job's tail: a run that has finished its episodes is skipped by every kernel, so
    its learner stays as it was, and the others step on as they would without it."""
    ro = rollout(job_cfg("dyna_mixfs", runs=3, episodes=50))
    while bool(ro.active.all()):
        ro.step()
    gone = int((~ro.active).nonzero()[0])
    frozen = {name: t[gone].clone() for name, t in learned(ro.agent).items()
              if t.dim() and t.shape[0] == 3}
    while not ro.finished:
        ro.step()
    for name, t in frozen.items():
        assert torch.equal(learned(ro.agent)[name][gone], t), name


def test_runs_of_a_batch_equal_the_same_runs_alone():
    """Run by run, a batched job (its finished runs skipped) equals each run as a job of its
    own (``first_run`` picks its seeds), with no tail at all."""
    batch = train(job_cfg("dyna_mixfs", runs=3, episodes=6))
    for r in range(3):
        alone = train(job_cfg("dyna_mixfs", f"first_run={r}", runs=1, episodes=6))
        assert alone["lengths"][0] == batch["lengths"][r]
        assert alone["returns"][0] == pytest.approx(batch["returns"][r], abs=TOL)


# --- the fallback and the plumbing ---------------------------------------------------------------

def test_without_a_compiler_the_job_says_so_and_runs_the_torch_path(tmp_path, monkeypatch,
                                                                   caplog):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("MIXFS_TORCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(kernels, "_loaded", {})
    monkeypatch.setattr(kernels, "_said", set())
    with caplog.at_level(logging.WARNING, logger="mixfs_torch.kernels"):
        assert kernels.load(torch.float64) is None
        ro = rollout(job_cfg("dyna_mixfs"))
        kernels.load(torch.float64)
    said = [r.getMessage() for r in caplog.records if "could not be built" in r.getMessage()]
    assert len(said) == 1 and "no C compiler" in said[0] and "kernels=torch" in said[0]
    assert ro.kernels is None and ro.agent.model.kernels is None
    fallback = train(job_cfg("dyna_mixfs"))
    assert fallback["lengths"] == train(job_cfg("dyna_mixfs", kernels="torch"))["lengths"]
    assert not list((tmp_path / "cache").glob("*.so"))


def test_threads_null_means_one_kernel_thread_and_torchs_default_in_every_job(compiled_kernels):
    """A job with ``threads: null`` after one with ``threads: 4`` in the same process: the
    kernels' one thread and torch's own thread count, not the 4 of the job before; that job's
    kernels keep their 4 (each count is an object of its own)."""
    before = torch.get_num_threads()
    try:
        four = job_cfg("dyna_mixfs", threads=4)
        runtime(four)
        kernels_four = job_kernels(four, torch.device("cpu"), torch.float64)
        assert kernels_four.threads == 4 and torch.get_num_threads() == 4
        null = job_cfg("dyna_mixfs", threads=None)
        runtime(null)
        kernels_null = job_kernels(null, torch.device("cpu"), torch.float64)
        assert kernels_null is compiled_kernels and kernels_null.threads == 1
        assert torch.get_num_threads() == config._TORCH_THREADS[0] and kernels_four.threads == 4
        assert pickle.loads(pickle.dumps(kernels_four)) is kernels_four
    finally:
        torch.set_num_threads(before)


#: a compiler for the test below: it writes the library it is given into the output named
#: after -o slowly, a few kilobytes at a time, so that a half-written file lasts long enough to
#: be seen
SLOW_COMPILER = """
import os, sys, time
out, data = sys.argv[sys.argv.index("-o") + 1], open(os.environ["LIBRARY"], "rb").read()
with open(out, "wb") as f:
    for at in range(0, len(data), 8192):
        f.write(data[at:at + 8192])
        f.flush()
        time.sleep(0.02)
"""
#: a job's start: the kernels loaded (built where the cache has none) and one of them run
BUILDER = """
import torch
from mixfs_torch import kernels
k = kernels.load(torch.float64)
x = torch.rand(2, 3, 2, dtype=torch.float64)
assert torch.allclose(k.features(torch.rand(2, 7, 5, dtype=torch.float64), x).sum(-1),
                      torch.ones(2, 3, dtype=torch.float64))
print(kernels.build())
"""


def test_parallel_builds_never_leave_a_half_written_library_in_the_cache(tmp_path):
    """Three jobs start at once on a new cache, each building the library with a compiler that
    takes a second to write it: whenever the cache has the library's name, it holds the whole
    library; each job loads and runs it, and the cache keeps the library and nothing else."""
    library = kernels.build()
    compiler = tmp_path / "slow-cc"
    compiler.write_text(f"#!{sys.executable}\n{SLOW_COMPILER}")
    compiler.chmod(0o755)
    cache = tmp_path / "cache"
    env = {**os.environ, "CC": str(compiler), "MIXFS_TORCH_CACHE": str(cache),
           "LIBRARY": str(library)}
    jobs = [subprocess.Popen([sys.executable, "-c", BUILDER], env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(3)]
    whole, seen = library.read_bytes(), 0
    while any(job.poll() is None for job in jobs):
        for path in cache.glob("mixfs_kernels-*.so"):
            assert path.read_bytes() == whole, f"{path.name} was seen half-written"
            seen += 1
        time.sleep(0.005)
    outputs = [job.communicate() for job in jobs]
    for job, (_, err) in zip(jobs, outputs, strict=True):
        assert job.returncode == 0, err[-2000:]
    assert seen  # the library was there while the jobs ran (it is before they load it)
    built = {out.strip() for out, _ in outputs}
    assert len(built) == 1 and [p.name for p in cache.iterdir()] == [Path(built.pop()).name]


@pytest.mark.quick
def test_attach_refuses_another_dtype_and_skips_a_changed_model(compiled_kernels):
    """(Every way a part can differ from its twin's code: ``test_twins.py``.)"""
    ro = rollout(job_cfg("dyna_mixfs"))
    f32 = kernels.load(torch.float32)
    with pytest.raises(ValueError, match="float64"):
        kernels.attach(ro.agent, kernels=f32)

    class Tweaked(MixFS):  # other equations than the kernels know
        def _transition_columns(self, runs, actions):
            return super()._transition_columns(runs, actions)

    model = Tweaked(ro.features, 4, 0.1)
    kernels.attach(model, kernels=compiled_kernels)
    assert model.kernels is None and "subclass" in kernels.twins.refusal(model)


@pytest.mark.quick
def test_a_module_with_kernels_copies_and_pickles(compiled_kernels):
    ro = rollout(job_cfg("dyna_mixfs"))
    for copied in (copy.deepcopy(ro.agent), pickle.loads(pickle.dumps(ro.agent))):
        assert copied.model.kernels is compiled_kernels
        assert_close(copied, ro.agent, tol=0.0)


def skewed(basis: NGnet) -> NGnet:
    """``basis`` with every covariance sheared: full matrices, every monomial in use."""
    d = basis.state_dim
    shear = torch.eye(d, dtype=torch.float64) + 0.3 * torch.ones(d, d, dtype=torch.float64).triu(1)
    return NGnet(basis.centres, shear @ basis.covariances @ shear.T)


#: grids whose sizes leave a block of the refresh's columns part full (K not a multiple of 8),
#: in 1 to 6 dimensions (2D + 1 monomials in use, each count compiled as a constant), with
#: full covariances (D^2 + D + 1 in use: 7 compiled as a constant, 21 not), and a fine 1-D
#: grid whose far units lie more than 700 below a column's largest log-density
SHAPES = {"1-D, 43 units, far units": ([43], False), "2-D, 5 x 5": ([5, 5], False),
          "3-D, 27": ([3, 3, 3], False), "4-D, 3 x 2 x 2 x 2": ([3, 2, 2, 2], False),
          "6-D, 2^6": ([2] * 6, False), "2-D, 5 x 5, full covariances": ([5, 5], True),
          "4-D, 3 x 2 x 2 x 2, full covariances": ([3, 2, 2, 2], True), "one unit": ([1], False)}


@pytest.mark.quick
@pytest.mark.parametrize("shape", SHAPES)
def test_the_update_and_refresh_agree_at_any_size_dimension_and_covariance(compiled_kernels, shape):
    """MixFS's update and transition matrix, compiled and torch, after 30 random transitions
    of 3 runs and 2 actions: within 1e-12, on grids that reach every branch of the compiled
    features (the constant and the variable monomial counts, a part-full block of columns, the
    chunks of far units left without their exps)."""
    axes, full = SHAPES[shape]
    d = len(axes)
    gens = [torch.Generator().manual_seed(r) for r in range(3)]
    basis = (NGnet.from_centres([[0.2]], 0.5, runs=3) if axes == [1]
             else NGnet.grid(3, axes, [-1.0] * d, [1.0] * d, generators=gens))
    basis = skewed(basis) if full else basis
    compiled = MixFS(basis, 2, 0.1)
    kernels.attach(compiled, kernels=compiled_kernels)
    reference = torch_twin(compiled)
    assert compiled.kernels is compiled_kernels and reference.kernels is None
    g = torch.Generator().manual_seed(7)
    x = torch.rand(3, d, generator=g, dtype=torch.float64) * 2 - 1
    with torch.inference_mode():
        for _ in range(30):
            x_next = (x + 0.3 * torch.randn(3, d, generator=g, dtype=torch.float64)).clamp(-1, 1)
            tr = Transition(x=x, phi=basis(x), action=torch.randint(2, (3,), generator=g),
                            reward=torch.zeros(3, dtype=torch.float64), x_next=x_next,
                            phi_next=basis(x_next), active=torch.ones(3, dtype=torch.bool))
            compiled.update(tr)
            reference.update(tr)
            for transposed in (True, False):
                gap = (compiled.transition_matrix(transposed=transposed)
                       - reference.transition_matrix(transposed=transposed)).abs().max()
                assert gap <= TOL
            x = x_next
    assert_close(compiled, reference)
    if shape.endswith("far units"):  # the case it stands for: whole chunks of a column are 0
        column = compiled.transition_matrix(transposed=True)[0, 0, 0] - compiled.dF[0, 0, :, 0]
        assert int((column == 0).sum()) >= 8


@pytest.mark.quick
def test_the_untransposed_matrix_follows_a_compiled_refresh():
    """The compiled refresh writes F^T only; F, asked for, is its transpose."""
    ro = rollout(job_cfg("dyna_mixfs"))
    for _ in range(20):
        ro.step()
    model = ro.agent.model
    model.forget_cache()
    Ft = model.transition_matrix(transposed=True).clone()
    assert bool(model._behind.all())
    assert torch.equal(model.transition_matrix(), Ft.transpose(-1, -2))
    assert torch.equal(model.transition_matrix(action=2), Ft[:, 2].transpose(-1, -2))
    assert not bool(model._behind.any())


def test_the_autograd_rule_amplifies_a_last_bit_change_on_the_torch_path_alone():
    """Why its navigation jobs are not kept to their curves across paths: 1e-17 added to dF
    grows in theta by more than eight orders of magnitude within 90 steps (the two-step rule's
    learner, the same job otherwise, keeps it below 1e-12)."""
    gaps = {}
    for agent in ("dyna_mixfs_autograd", "dyna_mixfs"):
        cfg = job_cfg(agent, kernels="torch", runs=25, episodes=300)
        a, b = rollout(cfg), rollout(cfg)
        with torch.no_grad():
            b.agent.model.dF.add_(1e-17 * torch.randn(b.agent.model.dF.shape,
                                                      generator=torch.Generator().manual_seed(0),
                                                      dtype=torch.float64))
        for _ in range(90):
            a.step(), b.step()
        gaps[agent] = (a.agent.q.theta - b.agent.q.theta).abs().max().item()
    assert gaps["dyna_mixfs_autograd"] > 1e-9
    assert gaps["dyna_mixfs"] < 1e-12


def test_the_autograd_rule_with_compiled_parts_agrees_until_its_chaos_grows(compiled_kernels):
    """The autograd rule's model steps on torch (its twin has the two-step rule only); Q, the
    reward model and the planner are compiled. Its learner amplifies any last-bit difference
    (a 1e-17 change in dF reaches 1e-8 in theta within 90 steps on the torch path alone), so
    the two paths are held to 1e-12 over the first 40 transitions of a job, where the planner
    already plans."""
    cfg = job_cfg("dyna_mixfs_autograd", "seed=3", runs=5, episodes=100)
    sequence = recorded_transitions(cfg, 40)
    compiled = rollout(cfg).agent
    reference = rollout(job_cfg("dyna_mixfs_autograd", "seed=3", runs=5, episodes=100,
                                kernels="torch")).agent
    assert not compiled.fused() and compiled.model.kernels is None
    assert compiled.planner.kernels is compiled_kernels and compiled.q.kernels is compiled_kernels
    for tr in sequence:
        compiled.learn(tr), reference.learn(tr)
    assert_close(compiled, reference)
    assert int(compiled.planner.updates.sum()) > 0

