"""Where a result came from: every ``metrics.json`` (and TensorBoard's text tab) records the
commit, the package versions, the start, the wall time, the host, the device and the command;
a resumed job keeps its first start and lists its resumptions."""

from __future__ import annotations

import json
import platform
import signal
import socket
import subprocess
import time
from datetime import datetime, timezone

import gymnasium
import helpers
import hydra
import numpy
import pytest
import tensorboard
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import mixfs_torch
from mixfs_torch import provenance
from mixfs_torch.analysis import load
from mixfs_torch.app import Job
from mixfs_torch.experiments import accuracy, control
from mixfs_torch.experiments.hooks import Stopped

KEYS = {"git", "versions", "started", "resumed", "wall_s", "host", "device", "command", "code"}


def git(*args: str) -> str | None:
    done = subprocess.run(["git", "-C", str(helpers.ROOT / "mixfs_torch"), *args],
                          capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else None


def when(text: str) -> float:
    assert text.endswith("Z") and "T" in text  # ISO 8601, UTC
    return datetime.strptime(text, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc).timestamp()


def tiny(*overrides: str):
    return helpers.compose("navigate", *overrides, runs=2, episodes=3, tensorboard=True)


@pytest.mark.quick
def test_a_control_job_records_where_it_came_from(tmp_path):
    before = time.time()
    job = Job(tmp_path, overrides=["runs=2"], command="python -m mixfs_torch.navigate runs=2")
    metrics = control.train(tiny(), job=job)
    elapsed = time.time() - before
    written = json.loads((tmp_path / "metrics.json").read_text())
    made = written["provenance"]
    assert set(made) == KEYS and made == metrics["provenance"]
    commit = git("rev-parse", "HEAD")
    if commit is None:  # a copy of the package outside a repository
        assert made["git"] is None
    else:
        status = git("status", "--porcelain", "--untracked-files=no")
        assert made["git"] == {"commit": commit, "dirty": bool(status)}
    assert made["versions"] == {
        "python": platform.python_version(), "torch": torch.__version__,
        "numpy": numpy.__version__, "hydra-core": hydra.__version__,
        "gymnasium": gymnasium.__version__, "tensorboard": tensorboard.__version__,
        "mixfs_torch": mixfs_torch.__version__}
    assert before - 1 <= when(made["started"]) <= before + elapsed
    assert 0 < made["wall_s"] <= elapsed and made["resumed"] == []
    assert (made["host"], made["device"]) == (socket.gethostname(), "cpu")
    assert made["command"] == "python -m mixfs_torch.navigate runs=2"
    # the package's classes, named by the package's version and git state: no file, no digest
    assert made["code"] == {
        "planner": [{"class": "mixfs_torch.agent.dyna_mg.DynaMG", "source": None, "file": None}],
        "model": [{"class": "mixfs_torch.models.mixfs.MixFS", "source": None, "file": None}]}
    # TensorBoard's text tab, and load's columns
    (event_file,) = tmp_path.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    assert "provenance/text_summary" in events.Tags()["tensors"]
    text = events.Tensors("provenance/text_summary")[0].tensor_proto.string_val[0].decode()
    assert f"|host|{socket.gethostname()}|" in text
    assert f"|versions.torch|{torch.__version__}|" in text
    df = load(tmp_path)
    assert set(df["provenance.host"]) == {socket.gethostname()}
    assert set(df["provenance.versions.torch"]) == {torch.__version__}
    assert set(df["provenance.wall_s"]) == {made["wall_s"]}


def test_a_resumed_job_keeps_its_first_start_and_sums_its_wall_time(tmp_path, monkeypatch):
    step = control.Rollout.step

    def stop_at_step_20(self):
        done = step(self)
        if self.steps == 20:  # what the kernel does on SIGTERM: call the installed handler
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        return done

    monkeypatch.setattr(control.Rollout, "step", stop_at_step_20)
    with pytest.raises(Stopped):
        control.train(tiny("episodes=30"), tmp_path)
    first = json.loads((tmp_path / "metrics.json").read_text())["provenance"]
    assert first["resumed"] == [] and first["wall_s"] > 0
    monkeypatch.setattr(control.Rollout, "step", step)
    time.sleep(1.1)  # a later second: the resumption's start is not the first start
    before = time.time()
    resumed = control.train(tiny(f"resume={tmp_path}"), job=Job(command="resume it"))
    elapsed = time.time() - before
    made = resumed["provenance"]
    assert made["started"] == first["started"] and made["git"] == first["git"]
    (segment,) = made["resumed"]
    assert set(segment) == {"started", "host", "git", "command"}
    assert when(first["started"]) < when(segment["started"]) <= before + elapsed
    assert segment["command"] == "resume it" and segment["host"] == socket.gethostname()
    # the first segment's seconds (as its checkpoint holds them) and this one's
    assert first["wall_s"] < made["wall_s"] <= first["wall_s"] + elapsed + 0.01
    assert json.loads((tmp_path / "metrics.json").read_text())["provenance"] == made


def test_an_accuracy_job_records_it_too(tmp_path):
    cfg = helpers.compose("accuracy", runs=2, n_samples=[10, 20], tensorboard=False)
    metrics = accuracy.train(cfg, job=Job(tmp_path, command="python -m mixfs_torch.accuracy"))
    made = json.loads((tmp_path / "metrics.json").read_text())["provenance"]
    assert set(made) == KEYS and made == metrics["provenance"]
    assert made["command"] == "python -m mixfs_torch.accuracy" and made["wall_s"] > 0
    assert made["code"] == {
        "model": [{"class": "mixfs_torch.models.mixfs.MixFS", "source": None, "file": None}]}


@pytest.mark.quick
def test_outside_a_repository_git_is_null(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "PACKAGE_DIR", tmp_path)
    assert provenance.git_state() is None


def test_comparisons_of_results_leave_it_out():
    a = {"returns": [[1.0]], "provenance": {"wall_s": 1.0}}
    assert provenance.without_provenance(a) == {"returns": [[1.0]]}
    assert provenance.without_provenance({**a, "provenance": {"wall_s": 2.0}}) == \
        provenance.without_provenance(a)
