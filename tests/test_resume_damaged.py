"""``resume`` of a sweep whose files were damaged: a job whose ``metrics.json`` is cut short or not
JSON continues from its intact checkpoint and completes; a job whose checkpoint cannot be read is
refused in one line naming the file, never with a traceback, and ``failed.jsonl`` says so once
however often the sweep is resumed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import helpers
import pytest
import torch

from mixfs_torch.app import FAILED_FILE, Job, read_metrics, record_failure
from mixfs_torch.config import ConfigError
from mixfs_torch.experiments.control import UnreadableCheckpoint, starting_point
from mixfs_torch.provenance import without_provenance

pytestmark = pytest.mark.xdist_group("resume_damaged")  # one finished sweep, copied by each

ARGS = ["hydra/launcher=basic", "seed=0,1", "runs=1", "episodes=3", "tensorboard=false"]
SETTING = "episodes=3,runs=1,tensorboard=False"


def run_sweep(sweep: Path, *args: str):
    return helpers.run_main("navigate", "-m", *ARGS, *args, f"hydra.sweep.dir={sweep}",
                            cwd=sweep.parent)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    sweep = tmp_path_factory.mktemp("finished") / "sweep"
    done = run_sweep(sweep)
    assert done.returncode == 0, done.stderr[-3000:]
    return sweep


@pytest.fixture
def sweep(finished, tmp_path) -> Path:
    copy = tmp_path / "sweep"
    shutil.copytree(finished, copy)
    return copy


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def cut(path: Path) -> None:
    """``path`` cut to half its bytes, as a full disk or a copy that stopped leaves it."""
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


BROKEN_METRICS = {
    "truncated": cut,
    "not JSON": lambda p: p.write_text("this is not JSON\n"),
    "binary": lambda p: p.write_bytes(b"\x80\x81\xfe\xff" * 8),
    "not an object": lambda p: p.write_text("[1, 2, 3]\n"),
}


@pytest.mark.parametrize("damage", list(BROKEN_METRICS))
def test_a_broken_metrics_json_beside_an_intact_checkpoint_is_resumed(sweep, finished, damage):
    job = sweep / SETTING / "seed=0"
    BROKEN_METRICS[damage](job / "metrics.json")
    done = run_sweep(sweep, "resume=auto")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert f"{job / 'metrics.json'} " in done.stderr  # the warning names the file
    assert f"resuming {job}" in done.stderr
    assert "is complete: nothing to do" in done.stderr  # seed=1, as it was
    # it completes, as it did before its metrics.json broke
    for seed in (0, 1):
        again, first = (read(root / SETTING / f"seed={seed}" / "metrics.json")
                        for root in (sweep, finished))
        assert again["status"] == "complete"
        assert without_provenance(again) == without_provenance(first)
    assert not (sweep / FAILED_FILE).exists()


def _wrong_shape(path: Path) -> None:
    torch.save({"theta": torch.zeros(2, 3)}, path)


DAMAGED_CHECKPOINTS = {
    "truncated": cut,
    "empty": lambda p: p.write_bytes(b""),
    "not a checkpoint": lambda p: p.write_text('{"status": "stopped"}\n'),
    "no job's state": _wrong_shape,
}


@pytest.mark.parametrize("damage", list(DAMAGED_CHECKPOINTS))
def test_a_damaged_checkpoint_is_refused_in_one_line_once(sweep, finished, damage):
    job = sweep / SETTING / "seed=1"
    cut(job / "metrics.json")  # so that the checkpoint is what the resume reads
    DAMAGED_CHECKPOINTS[damage](job / "checkpoint.pt")
    checkpoint = job / "checkpoint.pt"
    said = ("cannot be read as a job's checkpoint (", f"; {checkpoint.stat().st_size} bytes); "
            "remove it to start the job again")
    for _ in range(2):  # each resume of the sweep
        done = run_sweep(sweep, "resume=auto")
        assert done.returncode != 0  # a refused job of a sweep: Hydra's own status
        assert "Traceback" not in done.stderr
        refused = [line for line in done.stderr.splitlines()
                   if line.startswith("job 1 (") and "is not allowed" in line]
        assert len(refused) == 1, done.stderr[-3000:]
        assert f"config key 'resume' = 'auto' is not allowed: {checkpoint} {said[0]}" in \
            refused[0] and refused[0].endswith(said[1])
        if damage == "no job's state":
            assert "(it holds no config, progress, rollout;" in refused[0]
        # the other job is left as it was, complete
        assert read(sweep / SETTING / "seed=0" / "metrics.json") == \
            read(finished / SETTING / "seed=0" / "metrics.json")
    (line,) = (sweep / FAILED_FILE).read_text().splitlines()  # once, however often resumed
    assert json.loads(line)["reason"].endswith(said[1])

    # the job alone, by its folder: the clean exit, status 2, the same line
    alone = helpers.run_main("navigate", f"resume='{job}'",
                             f"hydra.run.dir={sweep.parent / 'alone'}", cwd=sweep.parent)
    assert alone.returncode == 2, alone.stderr[-3000:]
    assert "Traceback" not in alone.stderr
    (line,) = [x for x in alone.stderr.splitlines() if "is not allowed" in x]
    assert f"config key 'resume' = '{job}' is not allowed: {checkpoint} {said[0]}" in line
    assert line.endswith(said[1])
    assert not (sweep.parent / "alone").exists()


# --- the pieces, alone ---------------------------------------------------------------------------

@pytest.mark.quick
def test_read_metrics_takes_a_broken_file_as_none(tmp_path, caplog):
    path = tmp_path / "metrics.json"
    assert read_metrics(path) is None  # none there
    for damage in BROKEN_METRICS.values():
        path.write_text('{"status": "complete", "returns": [[0.5, 1.0]]}\n')
        damage(path)
        assert read_metrics(path) is None
    assert all(str(path) in r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    path.write_text('{"status": "stopped"}')
    assert read_metrics(path) == {"status": "stopped"}


@pytest.mark.quick
def test_an_unreadable_checkpoint_is_a_config_error_and_an_unpickling_error(tmp_path):
    import pickle

    job = tmp_path / "job"
    job.mkdir()
    (job / "checkpoint.pt").write_bytes(b"\x00" * 10)
    cfg = helpers.compose("navigate", f"resume={job}")
    with pytest.raises(UnreadableCheckpoint) as err:
        starting_point(cfg, Job(tmp_path / "hydra"))
    assert isinstance(err.value, ConfigError) and isinstance(err.value, pickle.UnpicklingError)
    (line,) = str(err.value).splitlines()
    assert line.startswith(f"config key 'resume' = '{job}' is not allowed: "
                           f"{job / 'checkpoint.pt'} cannot be read as a job's checkpoint (")
    assert line.endswith("; 10 bytes); remove it to start the job again")


@pytest.mark.quick
def test_a_failure_said_again_for_the_same_reason_adds_no_line(tmp_path):
    job = Job(tmp_path / "a", overrides=["seed=1", "resume=auto"], sweep_dir=tmp_path, number=1)
    other = Job(tmp_path / "b", overrides=["seed=2"], sweep_dir=tmp_path, number=2)
    for reason in ("the reason", "the reason", "another reason", "another reason"):
        record_failure(job, reason)
    record_failure(other, "the reason")
    record_failure(job, "the reason")  # after another reason: said again
    lines = [json.loads(x) for x in (tmp_path / FAILED_FILE).read_text().splitlines()]
    assert [(x["job"], x["overrides"], x["reason"]) for x in lines] == [
        (1, ["seed=1"], "the reason"), (1, ["seed=1"], "another reason"),
        (2, ["seed=2"], "the reason"), (1, ["seed=1"], "the reason")]


@pytest.mark.quick
def test_resume_auto_passes_over_a_folder_whose_record_cannot_be_read(tmp_path):
    """The search for the folder the same command gave a job before (a command that named
    none) skips a sibling whose Hydra record is broken, and finds the readable one."""
    def folder(name: str, overrides: str) -> Path:
        record = tmp_path / name / ".hydra" / "overrides.yaml"
        record.parent.mkdir(parents=True)
        record.write_text(overrides)
        return tmp_path / name

    same = folder("2026-12-14_11-00-00", "- seed=4\n")
    folder("2026-12-14_11-00-01", "- seed=4\n  ] not: [yaml\n")  # newer, and broken
    now = folder("2026-12-14_11-00-02", "- seed=4\n- resume=auto\n")
    job = Job(now, overrides=["seed=4", "resume=auto"], pinned=False)
    assert job.previous_dir() == same
