"""A job names the code that made it: the class of each part, and for a class from outside the
package its file and the sha256 of its source files (``mixfs_torch.identity``), in
``metrics.json``, ``provenance.code`` and TensorBoard's HParams; the labels made from them; and a
resume whose code changed since its checkpoint, refused or, asked to, continued.

The classes of one's own are written into the test's folder and imported from there, as a user's
module is; each digest is computed here from the files' text by the rule, by hand."""

from __future__ import annotations

import hashlib
import json
import signal
import sys
from pathlib import Path

import helpers
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from mixfs_torch import identity as ident
from mixfs_torch.app import Job
from mixfs_torch.config import ConfigError
from mixfs_torch.experiments import accuracy
from mixfs_torch.experiments.control import Rollout, same_code, train
from mixfs_torch.experiments.hooks import Stopped
from mixfs_torch.identity import label
from mixfs_torch.provenance import Provenance

CLIP = '''from mixfs_torch.models import MixFS


class ClipMixFS(MixFS):
    """MixFS whose planner sees every transition-matrix entry clipped at 0.5."""

    def transition_matrix(self, action=None, transposed=False, lazy=False):
        F = super().transition_matrix(action, transposed, lazy)
        return None if F is None else F.clamp(max=0.5)
'''
DYNA_MG = "mixfs_torch.agent.dyna_mg.DynaMG"
MIXFS = "mixfs_torch.models.mixfs.MixFS"


def digest(*files: Path) -> str:
    """The rule, by hand: sha256 over the files sorted by path, each its path, a NUL byte, its
    text and a NUL byte."""
    h = hashlib.sha256()
    for file in sorted(files, key=str):
        h.update(str(file).encode() + b"\0" + file.read_text().encode() + b"\0")
    return h.hexdigest()


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """``write(name, text)`` puts a module of one's own into the test's folder, importable by
    ``name`` (dropped from ``sys.modules`` again at the end); returns its resolved path."""
    folder = tmp_path / "user"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))

    def write(name: str, text: str) -> Path:
        path = folder / f"{name}.py"
        path.write_text(text)
        monkeypatch.delitem(sys.modules, name, raising=False)
        return path.resolve()

    yield write


def tiny(*overrides: str, **values):
    return helpers.compose("navigate", *overrides,
                           **{"runs": 1, "episodes": 2, "tensorboard": False, **values})


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def hparams(job: Path):
    (event_file,) = job.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    raw = events.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    return plugin_data_pb2.HParamsPluginData.FromString(raw).session_start_info.hparams


# --- the identity fields of a job ---------------------------------------------------------------

@pytest.mark.quick
def test_a_job_names_its_classes_files_and_source_digests(tmp_path, user_module):
    path = user_module("my_models", CLIP)
    own = train(tiny("model._target_=my_models.ClipMixFS", tensorboard=True), tmp_path / "own")
    package = train(tiny(), tmp_path / "package")
    q0 = train(tiny("agent=q0"), tmp_path / "q0")

    written = read(tmp_path / "own" / "metrics.json")
    assert written["agent"] == own["agent"]
    agent = {k: v for k, v in written["agent"].items() if k != "kernels"}
    assert agent == {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
                     "reward_sources": False,
                     "planner_class": DYNA_MG, "planner_source": None, "planner_file": None,
                     "model_class": "my_models.ClipMixFS", "model_source": digest(path),
                     "model_file": str(path)}
    assert written["provenance"]["code"] == {
        "planner": [{"class": DYNA_MG, "source": None, "file": None}],
        "model": [{"class": "my_models.ClipMixFS", "source": digest(path), "file": str(path)}]}
    logged = hparams(tmp_path / "own")  # where the identity goes in TensorBoard
    assert logged["agent"].string_value == "Dyna-MG(ClipMixFS)"
    assert logged["agent.model_class"].string_value == "my_models.ClipMixFS"
    assert logged["agent.model_source"].string_value == digest(path)
    assert logged["agent.model_file"].string_value == str(path)
    assert logged["agent.planner_class"].string_value == DYNA_MG

    assert {k: package["agent"][k] for k in ident.fields("model") + ident.fields("planner")} == {
        "model_class": MIXFS, "model_source": None, "model_file": None,
        "planner_class": DYNA_MG, "planner_source": None, "planner_file": None}
    assert package["provenance"]["code"]["model"] == [{"class": MIXFS, "source": None,
                                                       "file": None}]
    assert all(q0["agent"][k] is None for k in ident.fields("model") + ident.fields("planner"))

    assert (label(own["agent"]), label(package["agent"]), label(q0["agent"])) == (
        "Dyna-MG(ClipMixFS)", "Dyna-MG(MixFS)", "Q(0)")
    assert label(own["agent"], qualified=True) == "Dyna-MG(my_models.ClipMixFS)"
    assert label(package["agent"], qualified=True) == "Dyna-MG(MixFS)"
    # the job ran the class of the file: the planner's matrix is MixFS's clipped at 0.5
    clipped = helpers.rollout(tiny("model._target_=my_models.ClipMixFS")).agent.model
    plain = helpers.rollout(tiny()).agent.model
    assert type(clipped).__name__ == "ClipMixFS"
    assert float(plain.transition_matrix().max()) > 0.5  # a unit's own entry, before learning
    # (up to round-off: MixFS steps compiled, its subclass on torch)
    torch.testing.assert_close(clipped.transition_matrix(),
                               plain.transition_matrix().clamp(max=0.5), rtol=1e-12, atol=1e-15)


def test_an_accuracy_job_of_ones_own_class(tmp_path, user_module):
    path = user_module("my_models", CLIP)
    cfg = helpers.compose("accuracy", "model._target_=my_models.ClipMixFS", runs=1,
                          n_samples=[10, 20])
    metrics = accuracy.train(cfg, tmp_path / "job")
    assert read(tmp_path / "job" / "metrics.json")["model_class"] == "my_models.ClipMixFS"
    assert (metrics["model"], metrics["model_class"], metrics["model_source"],
            metrics["model_file"]) == ("mixfs", "my_models.ClipMixFS", digest(path), str(path))
    assert metrics["provenance"]["code"] == {
        "model": [{"class": "my_models.ClipMixFS", "source": digest(path), "file": str(path)}]}
    assert label(metrics) == "ClipMixFS"
    assert label(metrics, qualified=True) == "my_models.ClipMixFS"
    logged = hparams(tmp_path / "job")
    assert logged["model"].string_value == "ClipMixFS"
    assert logged["model_source"].string_value == digest(path)

    package = accuracy.train(helpers.compose("accuracy", runs=1, n_samples=[10]))
    assert (package["model_class"], package["model_source"], package["model_file"]) == (
        MIXFS, None, None)
    assert label(package) == "MixFS"


@pytest.mark.quick
def test_the_digest_covers_every_class_of_ones_own_in_the_mro(user_module):
    """An edit to a base class of one's own changes the digest as much as one to the class."""
    base = user_module("my_base", CLIP.replace("ClipMixFS", "Clipped"))
    top = user_module("my_top", "from my_base import Clipped\n\n\nclass Top(Clipped):\n"
                                "    pass\n")
    import my_top

    fields = ident.code_fields("model", my_top.Top)
    assert fields == {"model_class": "my_top.Top", "model_source": digest(base, top),
                      "model_file": str(top)}
    assert ident.source_files(my_top.Top) == sorted([base, top], key=str)
    # the package's classes, torch's nn.Module, abc's and object are left out
    assert ident.source_digest([top]) == digest(top) != fields["model_source"]


@pytest.mark.quick
def test_labels_name_a_class_of_ones_own_by_its_name():
    def agent(planner="dyna_mg", model="mixfs", rule="two_step", sources=False, **classes):
        return {"planner": planner, "model": model, "update_rule": rule,
                "reward_sources": sources, **classes}

    own = {"model_class": "my_models.ClipMixFS", "model_source": "ab" * 32,
           "model_file": "/x/my_models.py"}
    assert label(agent(rule="autograd", sources=True, **own)) == \
        "Dyna-MG(ClipMixFS, autograd) + reward sources"
    assert label(agent(planner_class="my_planners.MyPlanner")) == "MyPlanner(MixFS)"
    assert label(agent(planner_class="my_planners.MyPlanner"), qualified=True) == \
        "my_planners.MyPlanner(MixFS)"
    assert label(agent(planner="dyna_random", model="simple", rule=None,
                       planner_class="mixfs_torch.agent.dyna_random.DynaRandom",
                       model_class="mixfs_torch.models.simple.SimpleDynamics")) == \
        "Dyna-Random(Simple)"
    # a metrics.json from before the classes were recorded: named as it was
    assert label(agent()) == label(agent(), qualified=True) == "Dyna-MG(MixFS)"
    assert label(agent(planner="none", model=None, rule=None)) == "Q(0)"
    assert label({"model": "mixfs", "update_rule": "autograd", **own}) == "ClipMixFS (autograd)"
    assert label({"model": "mixfs3", "update_rule": "two_step"}) == "MixFS3"


# --- a resume whose code changed ----------------------------------------------------------------

STEP = Rollout.step
STOPPED_JOB = ["runs=1", "episodes=6", "checkpoint_every=2", "tensorboard=false",
               "model._target_=my_models.ClipMixFS"]


def stop_part_way(tmp_path: Path, monkeypatch) -> Path:
    """A job of ``STOPPED_JOB`` stopped by SIGTERM after 5 batched steps (its checkpoint and
    its partial metrics.json written), as the in-process test of a signal stops one."""
    def step(self):
        done = STEP(self)
        if self.steps == 5:  # what the kernel does on SIGTERM: call the installed handler
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        return done

    job = tmp_path / "job"
    with monkeypatch.context() as patch:
        patch.setattr(Rollout, "step", step)
        with pytest.raises(Stopped):
            train(helpers.compose("navigate", *STOPPED_JOB), job=Job(job, STOPPED_JOB))
    assert read(job / "metrics.json")["status"] == "stopped by SIGTERM"
    return job


def test_resume_refuses_a_job_whose_code_changed_unless_asked_to_go_on(tmp_path, user_module,
                                                                      monkeypatch):
    path = user_module("my_models", CLIP)
    job = stop_part_way(tmp_path, monkeypatch)
    then = digest(path)
    checkpoint = (job / "checkpoint.pt").read_bytes()

    user_module("my_models", CLIP + "\n# the class edited after the job started\n")
    now = digest(path)
    assert now != then
    refused = helpers.run_main("navigate", f"resume={job}", cwd=tmp_path)
    assert refused.returncode == 2, refused.stderr
    assert "Traceback" not in refused.stderr
    (line,) = [x for x in refused.stderr.splitlines() if "is not allowed" in x]
    assert line.endswith(
        f"config key 'resume' = '{job}' is not allowed: the job in {job}: the model's code "
        f"changed since its checkpoint (my_models.ClipMixFS: source {then[:12]} then, "
        f"{now[:12]} now); resume_code=continue goes on with the new code")
    assert (job / "checkpoint.pt").read_bytes() == checkpoint  # nothing of the job touched
    assert read(job / "metrics.json")["status"] == "stopped by SIGTERM"

    user_module("my_models", path.read_text())  # imported afresh
    done = helpers.run_main("navigate", f"resume={job}", "resume_code=continue", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "resume_code=continue: it goes on with the new code" in done.stderr
    metrics = read(job / "metrics.json")
    assert metrics["status"] == "complete"
    assert metrics["agent"]["model_source"] == now
    assert metrics["provenance"]["code"]["model"] == [
        {"class": "my_models.ClipMixFS", "source": then, "file": str(path)},
        {"class": "my_models.ClipMixFS", "source": now, "file": str(path)}]
    assert metrics["provenance"]["code"]["planner"] == [
        {"class": DYNA_MG, "source": None, "file": None}]
    assert metrics["overrides"] == STOPPED_JOB  # how it was continued is not the job's
    assert "resume_code=continue" in metrics["provenance"]["resumed"][0]["command"]


def test_resume_with_the_same_code_adds_no_entry(tmp_path, user_module, monkeypatch):
    path = user_module("my_models", CLIP)
    job = stop_part_way(tmp_path, monkeypatch)
    user_module("my_models", CLIP)  # imported afresh, the same text
    metrics = train(helpers.compose("navigate", f"resume={job}"))
    assert metrics["status"] == "complete"
    assert metrics["provenance"]["code"]["model"] == [
        {"class": "my_models.ClipMixFS", "source": digest(path), "file": str(path)}]


@pytest.mark.quick
def test_another_class_under_the_same_target_is_refused_naming_both():
    """A class path that differs (the target now an alias of another class) is a change too,
    for a package class as well: its digest is none."""
    made = Provenance("cpu", "a command")
    made.add_code({"model": {"class": "my_models.ClipMixFS", "source": "a" * 64,
                             "file": "/x/my_models.py"},
                   "planner": {"class": DYNA_MG, "source": None, "file": None}})
    later = Provenance("cpu", "another", earlier=made.record)
    now = {"planner": {"class": "mixfs_torch.agent.dyna_mg.Moved", "source": None,
                       "file": None},
           "model": {"class": "my_models.OtherClip", "source": "b" * 64,
                     "file": "/x/my_models.py"}}
    with pytest.raises(ConfigError) as err:
        same_code(later, now, "/x/job", "refuse", Path("/x/job"))
    assert str(err.value).splitlines() == [
        "config key 'resume' = '/x/job' is not allowed: the job in /x/job: the planner's class "
        f"changed since its checkpoint ({DYNA_MG} then, mixfs_torch.agent.dyna_mg.Moved now; "
        "source none then, none now); resume_code=continue goes on with the new code",
        "config key 'resume' = '/x/job' is not allowed: the job in /x/job: the model's class "
        "changed since its checkpoint (my_models.ClipMixFS then, my_models.OtherClip now; "
        f"source {'a' * 12} then, {'b' * 12} now); resume_code=continue goes on with the new "
        "code"]
    same_code(later, now, "/x/job", "continue", Path("/x/job"))
    later.add_code(now)
    assert [e["class"] for e in later.record["code"]["model"]] == ["my_models.ClipMixFS",
                                                                   "my_models.OtherClip"]
    assert made.record["code"]["model"][-1]["class"] == "my_models.ClipMixFS"  # not shared
