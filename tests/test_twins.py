"""What steps compiled (``mixfs_torch.kernels.twins``): only the code each compiled twin was
written against. A subclass, an edited or replaced method, an attribute of the object that
replaces one, a constructor argument or a setting the twin does not know: each sends its part
to the torch path, the job says so, and its results are the torch path's.

Each case is held to the torch path's result (``kernels=torch``), the definition, within 1e-9,
on the learner the two paths reach from the same transitions, or along a short job.
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import textwrap
import types

import helpers
import own_model_example
import pytest
import torch
from helpers import compose, rollout

from mixfs_torch import kernels
from mixfs_torch.agent import DynaMG
from mixfs_torch.experiments.control import train
from mixfs_torch.kernels import twins
from mixfs_torch.models import MixFS
from mixfs_torch.models.base import Transition

# every test here is of the compiled path: skipped where no C compiler builds the kernels
pytestmark = pytest.mark.usefixtures("compiled_kernels")
TOL = 1e-9
#: the agents whose parts, between them, are every class with a twin
AGENTS = ("dyna_simple", "dyna_mixfs", "dyna_mixfs3", "dyna_random_mixfs")


def job_cfg(*overrides: str, runs: int = 3, episodes: int = 4, **values):
    return compose("navigate", *overrides, runs=runs, episodes=episodes, tensorboard=False,
                   **values)


def parts_of(ro) -> dict[str, object]:
    """Every object of a job that has a twin, by its twin's part."""
    agent = ro.agent
    found = {"features": ro.features, "q": agent.q, "reward": agent.reward,
             "model": agent.model, "planner": agent.planner, "agent": agent, "task": ro.task,
             "records": ro}
    return {name: obj for name, obj in found.items() if twins.part_of(obj) == name}


def recorded(cfg, steps: int) -> list[Transition]:
    """The first ``steps`` transitions of a job on the torch path, to feed learners."""
    ro = rollout(cfg)
    kernels.attach(ro.task, ro.features, ro.agent, ro, kernels=None)
    seen = []
    for _ in range(steps):
        x, phi = ro.x.clone(), ro.phi.clone()
        learn = ro.agent.learn
        # the transition the agent learns from, caught on its way in
        ro.agent.learn = lambda tr, keep=seen, learn=learn: keep.append(
            Transition(**{k: v.clone() for k, v in vars(tr).items()})) or learn(tr)
        ro.step()
        del ro.agent.learn
        assert torch.equal(seen[-1].x, x) and torch.equal(seen[-1].phi, phi)
    return seen


def close(a: list, b: list) -> bool:
    """Two jobs' curves (lists of runs' lists) within 1e-9."""
    return bool((torch.tensor(a) - torch.tensor(b)).abs().max() <= TOL)


def learn_all(agent, sequence) -> torch.Tensor:
    with torch.inference_mode():
        return torch.stack([agent.learn(tr) for tr in sequence])


def assert_learners_agree(a, b, tol: float = TOL) -> None:
    a.model.transition_matrix(), b.model.transition_matrix()  # F current on both
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            assert (x - y).abs().max() <= tol, name


# --- the registry --------------------------------------------------------------------------------

@pytest.mark.quick
def test_the_registry_has_the_fingerprints_of_the_code_as_it_is():
    """Whoever changes a method that has a twin changes the twin, then its fingerprint
    (``python -m mixfs_torch.kernels.twins`` prints them)."""
    assert twins.current() == twins.FINGERPRINTS


@pytest.mark.quick
def test_every_twin_names_a_decorated_class_its_constructor_and_existing_kernels():
    exported = kernels.signatures()
    for twin in twins.TWINS:
        module, name = twin.cls.rsplit(".", 1)
        cls = getattr(importlib.import_module(module), name)
        assert twins.registered_base(cls) is cls, twin.cls
        taken = list(inspect.signature(cls.__init__).parameters)[1:]
        assert sorted(taken) == sorted(twin.settings), twin.cls
        assert twin.kernels and set(twin.kernels) <= set(exported), twin.cls


@pytest.mark.quick
def test_a_fingerprint_ignores_docstrings_and_comments_but_not_code():
    def one(x):
        """Once."""
        return x + 1  # a comment

    def two(x):
        # another comment
        return x + 1

    def three(x):
        return x + 2

    assert twins.fingerprint(one) == twins.fingerprint(two) != twins.fingerprint(three)


# --- the job as written: all compiled ------------------------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("agent", AGENTS)
def test_the_package_as_it_is_steps_compiled_and_says_so(compiled_kernels, agent):
    ro = rollout(job_cfg(f"agent={agent}"))
    for name, obj in parts_of(ro).items():
        assert twins.refusal(obj) is None and obj.kernels is compiled_kernels, name
    paths = kernels.paths(ro.task, ro.features, ro.agent)
    assert set(paths.values()) == {"compiled"} or agent.startswith("dyna_random")
    assert paths["learn"] == ("torch" if agent.startswith("dyna_random") else "compiled")
    text = kernels.describe(ro.task, ro.features, ro.agent, asked=True)
    assert text.startswith("compiled for NGnet, LinearQ, RewardModel") and "torch" not in text


def test_metrics_and_the_start_line_say_which_path_each_part_ran(tmp_path, caplog):
    cfg = job_cfg("agent=dyna_mixfs", "model._target_=own_model_example.HalfMatrix",
                  runs=2, episodes=2)
    with caplog.at_level(logging.INFO):
        train(cfg, tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["agent"]["kernels"] == {
        "features": "compiled", "q": "compiled", "reward": "compiled", "model": "torch",
        "planner": "compiled", "task": "compiled", "learn": "torch"}
    start = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("start:"))
    assert re.search(r"kernels: compiled for NGnet, LinearQ, RewardModel, DynaMG, "
                     r"BatchedMaze2D; torch for HalfMatrix \(HalfMatrix is a subclass of "
                     r"MixFS", start), start
    q0 = train(job_cfg("agent=q0", runs=2, episodes=2))
    assert q0["agent"]["kernels"] == {"features": "compiled", "q": "compiled", "reward": None,
                                      "model": None, "planner": None, "task": "compiled",
                                      "learn": "torch"}
    asked_torch = train(job_cfg("agent=dyna_mixfs", "kernels=torch", runs=2, episodes=2))
    assert set(asked_torch["agent"]["kernels"].values()) == {"torch"}


# --- a subclass that overrides a member, in turn -------------------------------------------------

def _override(base: type, member: str, calls: list[str]) -> object:
    """A subclass's own version of ``member``: the same behaviour through ``super()``, counted."""
    original = twins._lookup(base, member)
    if isinstance(original, property):
        return property(lambda self: (calls.append(member), original.fget(self))[1])
    if callable(original):
        def own(self, *args, **kwargs):
            calls.append(member)
            return original(self, *args, **kwargs)

        return own
    return type(original)(original)  # a class attribute: an equal copy of its own


def job_classes(model: str, planner: str) -> dict[str, str]:
    return {"features": "mixfs_torch.features.NGnet", "q": "mixfs_torch.agent.q.LinearQ",
            "reward": "mixfs_torch.models.reward.RewardModel", "model": model,
            "planner": planner, "agent": "mixfs_torch.agent.agent.DynaAgent",
            "task": "mixfs_torch.envs.maze2d.BatchedMaze2D",
            "records": "mixfs_torch.experiments.control.Rollout"}


#: the class of each part of each agent's job, written out (and held to the jobs by the test
#: below): the cases are known without building a job when this file is imported
JOB_CLASSES = {
    "dyna_simple": job_classes("mixfs_torch.models.simple.SimpleDynamics",
                               "mixfs_torch.agent.dyna_mg.DynaMG"),
    "dyna_mixfs": job_classes("mixfs_torch.models.mixfs.MixFS", "mixfs_torch.agent.dyna_mg.DynaMG"),
    "dyna_mixfs3": job_classes("mixfs_torch.models.mixfs.MixFS3",
                               "mixfs_torch.agent.dyna_mg.DynaMG"),
    "dyna_random_mixfs": job_classes("mixfs_torch.models.mixfs.MixFS",
                                     "mixfs_torch.agent.dyna_random.DynaRandom"),
}
CASES = sorted({(agent, part, member)
                for agent in AGENTS
                for part, cls in JOB_CLASSES[agent].items()
                for member in twins.BY_CLASS[cls].members})


@pytest.fixture(scope="module")
def job_configs() -> dict[str, object]:
    """Each agent's job config (``job_cfg``), composed once for the tests that build a job of
    it; a job only reads its config."""
    return {agent: job_cfg(f"agent={agent}") for agent in AGENTS}


@pytest.mark.parametrize("agent", AGENTS)
def test_the_cases_are_every_part_with_a_twin_of_each_agents_job(agent):
    ro = rollout(job_cfg(f"agent={agent}"))
    assert {part: twins._path(type(obj)) for part, obj in parts_of(ro).items()} == \
        JOB_CLASSES[agent]


@pytest.mark.xdist_group("twins-overrides")  # one worker: each agent's config composed once
@pytest.mark.parametrize("agent, part, member", CASES)
def test_a_subclass_overriding_any_member_steps_on_torch(compiled_kernels, job_configs, agent,
                                                         part, member):
    """Each member of each twin overridden in turn, on an object of a real job: it steps on the
    torch path, and so does the learn (no fused call), whatever the member."""
    ro = rollout(job_configs[agent])
    obj = parts_of(ro)[part]
    base, calls = type(obj), []
    obj.__class__ = type(f"Own{base.__name__}", (base,), {member: _override(base, member, calls)})
    kernels.attach(ro.task, ro.features, ro.agent, ro, kernels=compiled_kernels)
    assert obj.kernels is None
    assert "is a subclass of" in twins.refusal(obj)
    # the learn is one call only of the code it repeats: Q, the models, the planner, and the
    # features where MixFS's kernels evaluate them; the task and the records are not in it
    learner = part in ("q", "reward", "model", "planner", "agent") or (
        part == "features" and isinstance(ro.agent.model, MixFS))
    assert ro.agent.fused() is (not learner and not agent.startswith("dyna_random"))
    # declaring that it keeps the base's code does not let an override through
    obj.__class__ = type(f"Own{base.__name__}", (base,),
                         {member: _override(base, member, calls), "compiled_as": base})
    kernels.attach(obj, kernels=compiled_kernels)
    assert obj.kernels is None and f"overrides {member}" in twins.refusal(obj)


@pytest.mark.quick
def test_a_subclass_that_declares_it_keeps_everything_steps_compiled(compiled_kernels):
    class Tapped(MixFS):
        """MixFS with a counter of its own, and none of MixFS's stepping code changed."""

        compiled_as = MixFS
        steps_seen = 0

    ro = rollout(job_cfg("agent=dyna_mixfs"))
    ro.agent.model.__class__ = Tapped
    kernels.attach(ro.agent, kernels=compiled_kernels)
    assert ro.agent.model.kernels is compiled_kernels and ro.agent.fused()

    class Below(Tapped):  # the declaration is not inherited
        pass

    ro.agent.model.__class__ = Below
    kernels.attach(ro.agent, kernels=compiled_kernels)
    assert ro.agent.model.kernels is None and not ro.agent.fused()


# --- the cases, held to the torch path ---------------------------------------------------

class HalvedTranspose(MixFS):
    """The planner sees half of F (the public ``transition_matrix`` overridden)."""

    def transition_matrix(self, action=None, transposed=False, lazy=False):
        F = super().transition_matrix(action, transposed, lazy)
        return None if F is None else 0.5 * F


class OwnRefresh(MixFS):
    """A refresh of one's own: the columns recomputed and halved."""

    def _refresh(self, stale, action):
        super()._refresh(stale, action)
        self._matrix_t.mul_(0.5)
        self._matrix.mul_(0.5)


class NoBackups(DynaMG):
    """A sequential sweep of one's own: no backup at all, the queue emptied by the pops."""

    def _sweep_sequential(self, theta, columns, b, pred, F_i, a_best, run_offset, units):
        return bool(pred.any())


def _patched_next_state(self, x, phi, p):
    return x + p["d"]  # the state part without W


@pytest.mark.parametrize("case", ["transition_matrix", "refresh", "sweep", "patched_object",
                                  "patched_after_attach"])
def test_a_changed_part_gives_the_torch_paths_learner_through_learn(compiled_kernels, case):
    """The same 300 transitions into a default-path agent and a ``kernels=torch`` agent with
    the same change: the changed part runs torch on the default path (not the fused learn), and
    the two learners agree within 1e-9; the unchanged agent differs from both."""
    cfg = job_cfg("agent=dyna_mixfs", "seed=2", runs=4, episodes=100)
    sequence = recorded(cfg, 300)
    default, reference, plain = (rollout(cfg).agent, rollout(job_cfg(
        "agent=dyna_mixfs", "seed=2", "kernels=torch", runs=4, episodes=100)).agent,
        rollout(cfg).agent)
    assert default.fused() and plain.fused()
    for agent in (default, reference):
        if case in ("transition_matrix", "refresh"):
            agent.model.__class__ = HalvedTranspose if case == "transition_matrix" else OwnRefresh
        elif case == "sweep":
            agent.planner.__class__ = NoBackups
        elif case == "patched_object":
            agent.model._next_state = types.MethodType(_patched_next_state, agent.model)
    if case == "patched_after_attach":  # the job's kernels are on: the object goes back
        for agent in (default, reference):
            agent.model._next_state = types.MethodType(_patched_next_state, agent.model)
    else:
        kernels.attach(default, kernels=compiled_kernels)
    changed = default.planner if case == "sweep" else default.model
    assert changed.kernels is None and not default.fused()
    assert default.q.kernels is compiled_kernels  # the rest stays compiled
    delta = learn_all(default, sequence), learn_all(reference, sequence)
    assert (delta[0] - delta[1]).abs().max() <= TOL
    assert_learners_agree(default, reference)
    learn_all(plain, sequence)
    assert (plain.q.theta - default.q.theta).abs().max() > 1e-3  # the change mattered


def test_the_readme_examples_run_on_the_default_path_as_on_torch():
    """``HalfMatrix`` and ``OnePop`` by their class paths in a job: the same episodes as
    ``kernels=torch``, and not those of the plain agent."""
    own = ("model._target_=own_model_example.HalfMatrix",
           "planner._target_=own_model_example.OnePop")
    runs = {}
    for name, extra in (("default", ()), ("torch", ("kernels=torch",)), ("plain", None)):
        overrides = own if extra is not None else ()
        runs[name] = train(job_cfg("agent=dyna_mixfs", *overrides, *(extra or ()), runs=3,
                                   episodes=15))
    assert runs["default"]["lengths"] == runs["torch"]["lengths"]
    assert close(runs["default"]["returns"], runs["torch"]["returns"])
    assert runs["default"]["lengths"] != runs["plain"]["lengths"]
    assert runs["default"]["agent"]["kernels"]["model"] == "torch"
    assert runs["default"]["agent"]["kernels"]["planner"] == "torch"
    assert isinstance(rollout(job_cfg(*own)).agent.planner, own_model_example.OnePop)


@pytest.mark.quick
def test_the_readme_shows_the_own_model_example_as_it_is():
    text = (helpers.ROOT / "README.md").read_text()
    begin, end = "<!-- own model example -->", "<!-- /own model example -->"
    assert begin in text and end in text, "README.md has no own model example block"
    block = text.split(begin, 1)[1].split(end, 1)[0].strip()
    block = block.removeprefix("```python").removesuffix("```").strip()
    assert block == (helpers.ROOT / "tests" / "own_model_example.py").read_text().strip()


# --- the code itself edited: a copy of the package -----------------------------------------------

_EDITED_JOB = textwrap.dedent("""
    import json, logging, sys
    import mixfs_torch
    from omegaconf import open_dict
    from helpers import compose
    from mixfs_torch.experiments.control import train

    assert mixfs_torch.__file__.startswith(sys.argv[1]), mixfs_torch.__file__
    logging.basicConfig(level=logging.INFO)
    found = {}
    for path in ("compiled", "torch"):
        cfg = compose("navigate", "agent=dyna_mixfs", f"kernels={path}", runs=3, episodes=20,
                      tensorboard=False)
        with open_dict(cfg):
            cfg.model.learn_W = False
        found[path] = train(cfg)
    print(json.dumps(found))
""")


def test_an_edited_method_and_a_new_setting_in_the_package_itself_step_on_torch(tmp_path):
    """MixFS edited in its own file, as a researcher tries a change: a new constructor flag
    ``learn_W`` that ``update`` honours. The default path runs MixFS on torch, says why, and
    gives the ``kernels=torch`` job's episodes; W stays 0 as the edited code says."""
    copy = tmp_path / "src"
    shutil.copytree(helpers.ROOT / "mixfs_torch", copy / "mixfs_torch",
                    ignore=shutil.ignore_patterns("__pycache__"))
    source = copy / "mixfs_torch" / "models" / "mixfs.py"
    text = source.read_text()
    text, n_sig = re.subn(r"rms_decay: float = 0\.99\) -> None:",
                          "rms_decay: float = 0.99, learn_W: bool = True) -> None:", text)
    text, n_init = re.subn(r"(\n        self\.lambda_x = float\(lambda_x\)\n)",
                           r"\1        self.learn_W = bool(learn_W)\n", text)
    text, n_step = re.subn(
        r"(\n( +)for name, increment in self\._state_steps\(state_error, tr\)\.items\(\):.*\n)",
        r"\1\2    if name == 'W' and not self.learn_W:\n\2        continue\n", text)
    assert (n_sig, n_init, n_step) == (1, 1, 1), "MixFS's code moved: update the edit"
    source.write_text(text)
    schema = copy / "mixfs_torch" / "schema.py"  # the new key, as the configs take it
    text, n_key = re.subn(r"(\n    rms_decay: float = key\(.*\)\n)",
                          r"\1    learn_W: bool = True\n", schema.read_text(), count=1)
    assert n_key == 1, "MixFSConfig moved: update the edit"
    schema.write_text(text)
    env = {**os.environ, "PYTHONPATH": f"{copy}{os.pathsep}{helpers.ROOT / 'tests'}"}
    done = subprocess.run([sys.executable, "-c", _EDITED_JOB, str(copy)], env=env,
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.splitlines()[-1])
    compiled, reference = found["compiled"], found["torch"]
    assert compiled["agent"]["kernels"]["model"] == "torch"
    assert compiled["agent"]["kernels"]["learn"] == "torch"
    assert compiled["agent"]["kernels"]["q"] == "compiled"
    assert "MixFS.__init__, update is not the code its compiled twin was written against" \
        in done.stderr
    assert compiled["lengths"] == reference["lengths"]
    assert close(compiled["returns"], reference["returns"])
    assert close(compiled["model_errors"]["state_error"],
                 reference["model_errors"]["state_error"])
    plain = train(job_cfg("agent=dyna_mixfs", runs=3, episodes=20))
    # the edit mattered: W = 0 predicts the states worse
    state = {name: torch.tensor(m["model_errors"]["state_error"])
             for name, m in (("plain", plain), ("edited", compiled))}
    assert bool((state["edited"] > state["plain"] + 1e-6).all()), state


@pytest.mark.quick
def test_a_setting_the_twin_does_not_honour_sends_its_part_to_torch(compiled_kernels):
    ro = rollout(job_cfg("agent=dyna_mixfs", "planner.order=parallel"))
    assert ro.agent.planner.kernels is None and not ro.agent.fused()
    assert twins.refusal(ro.agent.planner) == "order=parallel, and the twin has sequential only"
    ro = rollout(job_cfg("agent=dyna_mixfs_autograd"))
    assert ro.agent.model.kernels is None and ro.agent.planner.kernels is compiled_kernels


# --- every option of the configs, on both paths --------------------------------------------------

OPTIONS = [f"{group}={path.stem}" for group in ("agent", "model", "planner")
           for path in sorted((helpers.ROOT / "conf" / group).glob("*.yaml"))]


@pytest.mark.parametrize("option", OPTIONS)
def test_every_option_of_the_configs_gives_the_torch_paths_curves(option):
    """A short job of each agent, model and planner preset, both paths stepped together: the
    same episodes and returns within 1e-9. The autograd rule, which turns last-bit differences
    into other curves within some hundred steps, is held to 1e-9 over its first 40 steps."""
    compiled, reference = rollout(job_cfg(option)), rollout(job_cfg(option, "kernels=torch"))
    agent = compiled.agent
    chaotic = agent.plans and getattr(agent.model, "update_rule", None) is not None \
        and agent.model.update_rule.value == "autograd"
    steps = 0
    while not compiled.finished and not (chaotic and steps == 40):
        done = compiled.step(), reference.step()
        assert torch.equal(*done), steps
        steps += 1
    assert (compiled.agent.q.theta - reference.agent.q.theta).abs().max() <= TOL
    assert torch.equal(compiled.lengths, reference.lengths)
    assert (compiled.returns - reference.returns).abs().max() <= TOL
    assert compiled.finished or chaotic


@pytest.mark.quick
def test_a_class_changed_after_the_kernels_were_attached_leaves_the_fused_learn(monkeypatch):
    """A method the fused learn skips, replaced on its class in a running process: the learn
    calls the parts in turn again, so the replacement runs."""
    ro = rollout(job_cfg("agent=dyna_mixfs"))
    assert ro.agent.fused()
    seen, update = [], MixFS.update
    monkeypatch.setattr(MixFS, "update", lambda self, tr: seen.append(1) or update(self, tr))
    assert not ro.agent.fused()
    ro.step()
    assert seen == [1]
