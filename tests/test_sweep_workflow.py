"""A sweep from launch to table: one value per key, what a job was asked, a whole sweep stopped by
a signal and continued with ``resume=auto``, ``resume=<dir>`` without stray folders, and what a
job says while it runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import helpers
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from mixfs_torch.analysis import jobs
from mixfs_torch.app import Job
from mixfs_torch.config import ConfigError
from mixfs_torch.experiments.control import train
from mixfs_torch.provenance import without_provenance

APP = [sys.executable, "-m", "mixfs_torch.navigate"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def tiny(*overrides: str, **values):
    values = {"runs": 2, "episodes": 2, "tensorboard": False, **values}
    return helpers.compose("navigate", *overrides, **values)


# --- one value, one key --------------------------------------------------------------------------

@pytest.mark.quick
def test_the_top_level_key_is_the_value_everywhere(tmp_path):
    metrics = train(tiny("th2=0.9", "alpha=0.05"), tmp_path)
    config = metrics["config"]
    assert config["th2"] == config["planner"]["th2"] == 0.9
    assert config["alpha"] == config["planner"]["alpha"] == config["model"]["alpha"] == 0.05
    nav = helpers.rollout(tiny("th2=0.9", "alpha=0.05"))
    assert nav.agent.planner.th2 == 0.9 and nav.agent.model.alpha == 0.05
    assert nav.agent.q.alpha == 0.05 and nav.agent.reward.alpha == 0.05


@pytest.mark.quick
@pytest.mark.parametrize("copy, key", [("planner.th2=0.9", "th2"), ("model.alpha=0.05", "alpha"),
                                       ("planner.n_plan=2", "n_plan")])
def test_overriding_a_copy_is_refused_naming_the_key_to_use(tmp_path, copy, key):
    with pytest.raises(ConfigError, match=rf"'{copy.split('=')[0]}' = .* it is set by "
                                          rf"'{key}' .* give {key}="):
        train(tiny(copy), tmp_path / "job")
    assert not (tmp_path / "job").exists()


# --- what a job was asked ------------------------------------------------------------------------

def test_metrics_and_checkpoint_record_the_overrides(tmp_path):
    overrides = ["alpha=0.05", "seed=1", "env.walls=[[0,-1,0,0.5]]"]
    cfg = tiny(*overrides, "tensorboard=true")
    metrics = train(cfg, job=Job(tmp_path, overrides=overrides))
    assert metrics["overrides"] == overrides == read(tmp_path / "metrics.json")["overrides"]
    from mixfs_torch.logging import load_checkpoint

    assert load_checkpoint(tmp_path / "checkpoint.pt")["overrides"] == overrides

    # HParams: every overridden key, the identity, the task, both metrics
    (event_file,) = tmp_path.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    data = {tag: plugin_data_pb2.HParamsPluginData.FromString(raw)
            for tag, raw in events.PluginTagToContent("hparams").items()}
    logged = data["_hparams_/session_start_info"].session_start_info.hparams
    assert logged["alpha"].number_value == 0.05 and logged["seed"].number_value == 1
    assert json.loads(logged["env.walls"].string_value) == [[0, -1, 0, 0.5]]
    assert json.loads(logged["task.walls"].string_value) == [[0.0, -1.0, 0.0, 0.5]]
    assert logged["agent.model"].string_value == "mixfs"
    assert logged["agent.planner"].string_value == "dyna_mg"
    assert logged["agent"].string_value == "Dyna-MG(MixFS)"
    tags = [m.name.tag for m in data["_hparams_/experiment"].experiment.metric_infos]
    assert tags == ["hparams/auc", "hparams/last20_return"]
    last = [sum(r[-20:]) / len(r[-20:]) for r in metrics["returns"]]
    (value,) = events.Scalars("hparams/last20_return")
    assert value.value == pytest.approx(sum(last) / len(last), rel=1e-6)


def test_keep_checkpoint_false_removes_it_from_a_finished_job(tmp_path):
    train(tiny("keep_checkpoint=false"), tmp_path)
    assert (tmp_path / "metrics.json").is_file() and not (tmp_path / "checkpoint.pt").exists()


# --- stopping and continuing a whole sweep -------------------------------------------------------

def start_sweep(tmp_path: Path, sweep: Path, *args: str) -> subprocess.Popen:
    err = open(tmp_path / f"{sweep.name}.err", "a")  # noqa: SIM115 (closed by the test's end)
    return subprocess.Popen([*APP, "-m", *args, f"hydra.sweep.dir={sweep}"], cwd=tmp_path,
                            env=ENV, stdout=subprocess.DEVNULL, stderr=err)


def run_sweep(tmp_path: Path, sweep: Path, *args: str) -> subprocess.CompletedProcess:
    """The sweep run to its end by the app's own ``main``, in this process."""
    return helpers.run_main("navigate", "-m", *args, f"hydra.sweep.dir={sweep}", cwd=tmp_path)


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be stopped"
    assert path.exists(), f"{path} never appeared"


def job_metrics(sweep: Path) -> dict[str, dict]:
    """Each job's metrics.json but its provenance (how it ran, not what it gave)."""
    return {p.parent.name: without_provenance(read(p)) for p in sorted(sweep.rglob("metrics.json"))}


@pytest.mark.parametrize("launcher, sig, seeds", [("basic", signal.SIGINT, (0, 1)),
                                                  ("local", signal.SIGTERM, (0, 1, 2))],
                         ids=["basic-SIGINT", "joblib-SIGTERM"])
def test_a_signal_stops_the_whole_sweep_and_resume_auto_finishes_it(tmp_path, launcher, sig,
                                                                      seeds):
    args = [f"hydra/launcher={launcher}", f"seed={','.join(map(str, seeds))}", "runs=2",
            "episodes=150", "checkpoint_every=5"]
    stopped, whole = tmp_path / "stopped", tmp_path / "whole"
    proc = start_sweep(tmp_path, stopped, *args)
    setting = stopped / "checkpoint_every=5,episodes=150,runs=2"
    wait_for(setting / "seed=0" / "checkpoint.pt", proc)  # the first job is well under way
    proc.send_signal(sig)
    assert proc.wait(timeout=120) == 128 + sig.value
    err = (tmp_path / "stopped.err").read_text()
    assert "Traceback" not in err, err
    assert f"sweep stopped by {sig.name}" in err
    command = err.split("Continue with:\n", 1)[1].splitlines()[0].strip()
    assert command.endswith(f"resume=auto hydra.sweep.dir={stopped}")
    assert not (setting / f"seed={seeds[-1]}").exists()  # the last job never started
    statuses = {name: m["status"] for name, m in job_metrics(stopped).items()}
    assert f"stopped by {sig.name}" in statuses.values()
    # read back, the sweep holds every job it planned, each with its status
    found = jobs(stopped)
    assert found["job"].tolist() == [f"{setting.name}/seed={s}" for s in seeds]
    assert found["status"].iloc[-1] == "not started" and "stopped" in set(found["status"])
    assert set(found["status"]) <= {"complete", "stopped", "not started"}
    reasons = found[found["status"] == "stopped"]["reason"]
    assert all(r.startswith(f"stopped by {sig.name} after ") for r in reasons)

    again = run_sweep(tmp_path, stopped, *args, "resume=auto")
    assert again.returncode == 0, again.stderr[-3000:]
    done = run_sweep(tmp_path, whole, *args)
    assert done.returncode == 0, done.stderr[-3000:]
    resumed, never = job_metrics(stopped), job_metrics(whole)
    assert sorted(resumed) == [f"seed={s}" for s in seeds]
    assert resumed == never
    assert set(jobs(stopped)["status"]) == {"complete"}
    assert not (stopped / ".stop").exists()


def test_resume_auto_of_a_finished_sweep_keeps_every_job(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["hydra/launcher=basic", "seed=0,1", "runs=1", "episodes=2"]
    assert run_sweep(tmp_path, sweep, *args).returncode == 0
    before = {p: p.stat().st_mtime_ns for p in sweep.rglob("metrics.json")}
    again = run_sweep(tmp_path, sweep, *args, "resume=auto")
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("is complete: nothing to do") == 2
    assert {p: p.stat().st_mtime_ns for p in sweep.rglob("metrics.json")} == before


# --- resume=<dir> --------------------------------------------------------------------------------

def app(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    """The job run by the app's own ``main`` in this process, from ``tmp_path``."""
    return helpers.run_main("navigate", *overrides, cwd=tmp_path)


def test_resume_of_a_dir_refuses_cleanly_and_leaves_no_stray_folder(tmp_path):
    first = app(tmp_path, "runs=1", "episodes=3")
    assert first.returncode == 0, first.stderr
    (job,) = (tmp_path / "outputs" / "navigate").iterdir()
    stopped = tmp_path / "stopped"  # a stopped job: its checkpoint, no complete metrics
    stopped.mkdir()
    (stopped / "checkpoint.pt").write_bytes((job / "checkpoint.pt").read_bytes())
    cases = [
        # a finished job: a notice, nothing to do, status 0
        ([f"resume={job}"], 0, "is complete: nothing to do"),
        # no checkpoint there
        ([f"resume={tmp_path / 'nothing'}"], 2, "config key 'resume' = "),
        # an override that would change the job
        ([f"resume={stopped}", "episodes=50"], 2, "config key 'episodes' = 50 is not allowed: "
                                                  "resume continues the job"),
    ]
    for overrides, code, said in cases:
        done = app(tmp_path, *overrides)
        assert done.returncode == code, done.stderr
        assert said in done.stderr and "Traceback" not in done.stderr
        assert [p.name for p in (tmp_path / "outputs" / "navigate").iterdir()] == [job.name]
    # the stopped job continues where it was, in its own folder, logging into its own log
    done = app(tmp_path, f"resume={stopped}")
    assert done.returncode == 0, done.stderr
    assert read(stopped / "metrics.json")["status"] == "complete"
    assert "resuming" in (stopped / "navigate.log").read_text()
    assert [p.name for p in (tmp_path / "outputs" / "navigate").iterdir()] == [job.name]


def test_resume_auto_finds_the_folder_of_the_same_command(tmp_path):
    first = app(tmp_path, "runs=1", "episodes=3", "seed=4")
    assert first.returncode == 0, first.stderr
    time.sleep(1.1)  # Hydra's folders are named by the second
    again = app(tmp_path, "runs=1", "episodes=3", "seed=4", "resume=auto")
    assert again.returncode == 0, again.stderr
    assert "is complete: nothing to do" in again.stderr
    assert len(list((tmp_path / "outputs" / "navigate").iterdir())) == 1
    other = app(tmp_path, "runs=1", "episodes=3", "seed=5", "resume=auto")  # not that job
    assert other.returncode == 0 and "is complete" not in other.stderr
    assert len(list((tmp_path / "outputs" / "navigate").iterdir())) == 2


# --- what a job says -----------------------------------------------------------------------------

def test_without_a_terminal_the_job_logs_start_progress_and_end(tmp_path):
    done = app(tmp_path, "runs=2", "episodes=6", "progress_every=2", "agent=q0",
               f"hydra.run.dir={tmp_path / 'job'}")
    assert done.returncode == 0, done.stderr
    log = done.stderr
    assert (f"start: Q(0) on maze2d (map wall), 2 runs x 6 episodes, overrides [runs=2 "
            f"episodes=6 progress_every=2 agent=q0], in {tmp_path / 'job'}") in log
    for n in (2, 4, 6):
        assert f"Q(0): {n} of 6 episodes done by every run" in log
    assert "end: Q(0): AUC " in log and log.rstrip().endswith(f"in {tmp_path / 'job'}")
    assert "overrides: runs=2 episodes=6 progress_every=2 agent=q0" in done.stdout
