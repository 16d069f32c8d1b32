"""Sweeps through the launcher presets of conf/hydra/launcher, with two tiny jobs each.

Every job lands in ``<sweep dir>/<overrides but the seed>/seed=N``, writes ``metrics.json`` and
logs HParams into its own TensorBoard run; the joblib jobs run outside the launching process.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import helpers
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

import mixfs_torch  # noqa: F401  (registers the config resolver and schemas, as the apps do)

# one worker for them all under xdist: each sweep runs once for the tests that read it
pytestmark = pytest.mark.xdist_group("sweeps")

# app -> (overrides of a tiny job, the metrics its HParams log)
APPS = {
    "accuracy": (["runs=2", "n_samples=[10,20]"], ["hparams/final_rms"]),
    "navigate": (["runs=1", "episodes=2"], ["hparams/auc", "hparams/last20_return"]),
}
SEEDS = (0, 1)
LAUNCHERS = ("local", "local_submitit")


class Sweep:
    """A finished ``-m`` run of ``app`` through ``hydra/launcher=launcher``."""

    def __init__(self, app: str, launcher: str, sweep_dir: Path) -> None:
        self.app, self.launcher, self.dir = app, launcher, sweep_dir
        overrides, self.metric = APPS[app]
        cmd = [sys.executable, "-m", f"mixfs_torch.{app}", "-m", f"hydra/launcher={launcher}",
               f"seed={','.join(map(str, SEEDS))}", *overrides, f"hydra.sweep.dir={sweep_dir}"]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
        # Popen, not run: the launching process's pid is part of what is checked
        proc = subprocess.Popen(cmd, cwd=sweep_dir.parent, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.stdout, self.stderr = proc.communicate(timeout=300)
        self.pid, self.returncode = proc.pid, proc.returncode
        self.cmd = " ".join(cmd)

    def check_ok(self) -> None:
        assert self.returncode == 0, f"{self.cmd} failed:\n{self.stderr[-3000:]}"

    def jobs(self) -> dict[str, Path]:
        """Each job's directory, by its path relative to the sweep dir."""
        return {p.parent.relative_to(self.dir).as_posix(): p.parent
                for p in self.dir.rglob("metrics.json")}

    def event_file(self, job: Path) -> Path:
        (path,) = job.glob("events.out.tfevents.*")
        return path


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """``sweep(app, launcher)``: that sweep, run once for this module."""
    done: dict[tuple[str, str], Sweep] = {}

    def get(app: str, launcher: str) -> Sweep:
        if (app, launcher) not in done:
            base = tmp_path_factory.mktemp(f"{app}-{launcher}")
            done[app, launcher] = Sweep(app, launcher, base / "sweep")
        return done[app, launcher]

    return get


both = pytest.mark.parametrize("launcher", LAUNCHERS)
apps = pytest.mark.parametrize("app", list(APPS))


@both
@apps
def test_the_seeds_of_one_setting_land_side_by_side(sweep, app, launcher):
    s = sweep(app, launcher)
    s.check_ok()
    setting = ",".join(sorted(APPS[app][0]))  # Hydra sorts the overrides in the name
    jobs = s.jobs()
    assert sorted(jobs) == [f"{setting}/seed={seed}" for seed in SEEDS], sorted(jobs)
    # nothing else beside the setting's folder but Hydra's record (and submitit's hidden one)
    assert {p.name for p in s.dir.iterdir() if not p.name.startswith(".")} == {
        setting, "multirun.yaml"}
    for seed in SEEDS:
        metrics = json.loads((jobs[f"{setting}/seed={seed}"] / "metrics.json").read_text())
        assert metrics["config"]["seed"] == seed


@both
@apps
def test_each_job_logs_hparams_with_a_metric(sweep, app, launcher):
    s = sweep(app, launcher)
    s.check_ok()
    assert len(s.jobs()) == len(SEEDS)
    for name, job in s.jobs().items():
        events = EventAccumulator(str(s.event_file(job)))
        events.Reload()
        content = events.PluginTagToContent("hparams")  # KeyError: no HParams in this run
        data = {tag: plugin_data_pb2.HParamsPluginData.FromString(raw)
                for tag, raw in content.items()}
        experiment = data["_hparams_/experiment"].experiment
        assert [m.name.tag for m in experiment.metric_infos] == s.metric, name
        assert data["_hparams_/session_start_info"].session_start_info.hparams, name
        for metric in s.metric:
            (value,) = events.Scalars(metric)
            assert math.isfinite(value.value), f"{name}: {metric} = {value.value}"


@both
@apps
def test_the_sweep_reads_back_with_every_job_and_its_command(sweep, app, launcher):
    from mixfs_torch.analysis import jobs

    s = sweep(app, launcher)
    s.check_ok()
    found = jobs(s.dir)
    assert found["job"].tolist() == sorted(s.jobs())  # seed 0's job, then seed 1's
    assert found["status"].tolist() == ["complete"] * len(SEEDS)
    assert found["number"].tolist() == list(range(len(SEEDS)))
    for command, seed in zip(found["provenance.command"], SEEDS, strict=True):
        # the command that started the job: the sweep's own, or where a launcher started the
        # job's process (submitit), the command of that job
        assert command.startswith(f"python -m mixfs_torch.{app} -m ")
        assert f"seed={seed}" in command or f"seed={','.join(map(str, SEEDS))}" in command


def _pid(event_file: Path) -> int:
    """The writer's pid, from ``events.out.tfevents.<time>.<host>.<pid>.<n>``."""
    return int(event_file.name.rsplit(".", 2)[1])


@apps
def test_joblib_jobs_run_in_processes_of_their_own(sweep, app):
    s = sweep(app, "local")
    s.check_ok()
    pids = [_pid(s.event_file(job)) for job in s.jobs().values()]
    assert len(pids) == len(SEEDS)
    assert s.pid not in pids, "a job ran inside the launching process"
    assert len(set(pids)) == len(pids), f"two jobs shared the worker process {pids}"


# --- the configs alone: no job runs ---------------------------------------------------------

def _hydra_cfg(app: str, overrides: list[str]):
    return helpers.compose(app, *overrides, hydra=True).hydra


@pytest.mark.parametrize(("app", "overrides", "subdir"), [
    *[(app, overrides, subdir) for app in APPS for overrides, subdir in [
        (["seed=3"], "seed=3"),  # a sweep over seeds alone stays inside the sweep dir
        ([], "seed=0"),
        (["seed=3", "runs=2", "model=simple"], "model=simple,runs=2/seed=3"),
    ]],
    # the experiment is part of the name, so that experiment=a,b never share a folder
    ("accuracy", ["experiment=fig2", "seed=1"], "experiment=fig2/seed=1"),
    ("navigate", ["experiment=fig4", "seed=1"], "experiment=fig4/seed=1"),
])
def test_job_folder_is_named_after_its_overrides_then_the_seed(tmp_path, app,
                                                                overrides, subdir):
    hydra_cfg = _hydra_cfg(app, overrides)
    # how Hydra's run_job makes a job's output dir from the sweep dir and subdir
    job_dir = os.path.abspath(os.path.join(tmp_path, str(hydra_cfg.sweep.subdir)))
    assert job_dir == str(tmp_path / subdir)


@apps
def test_launcher_presets_compose(app):
    local = _hydra_cfg(app, ["hydra/launcher=local"]).launcher
    assert local._target_.endswith("JoblibLauncher")
    assert (local.n_jobs, local.backend) == (2, "loky")
    slurm = _hydra_cfg(app, ["hydra/launcher=slurm", "hydra.sweep.dir=/sweep"]).launcher
    assert slurm._target_.endswith("SlurmLauncher")
    assert slurm.partition is None and (slurm.cpus_per_task, slurm.nodes) == (1, 1)
    assert slurm.submitit_folder == "/sweep/.submitit/%j"
    here = _hydra_cfg(app, ["hydra/launcher=local_submitit"]).launcher
    assert here._target_.endswith("submitit_launcher.LocalLauncher")
    assert here.cpus_per_task == 1
