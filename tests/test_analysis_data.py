"""``mixfs_torch.analysis.load`` and ``jobs``: a sweep's results as a tidy frame, every job of
its record with its status.

The jobs are written here as the apps write them (``metrics.json``, ``failed.jsonl``) with a
sweep record holding what the data module reads of Hydra's ``multirun.yaml``; every expected
row, value and job is listed by hand.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import helpers
import numpy as np
import pandas as pd
import pytest

from mixfs_torch.analysis import data, jobs, load, sweep

MIXFS = {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
         "reward_sources": False}
Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False}
KERNELS = {"features": "compiled", "q": "compiled", "reward": "compiled", "model": "torch",
           "planner": "compiled", "task": "compiled", "learn": "torch"}
PROVENANCE = {"git": {"commit": "0" * 40, "dirty": False},
              "versions": {"python": "3.11.7", "torch": "2.13.0"}, "host": "box",
              "device": "cpu", "command": "python -m mixfs_torch.navigate", "resumed": [],
              "started": "2026-12-16T10:00:00Z", "wall_s": 1.5}


def control_job(folder: Path, returns, overrides: list[str], agent: dict = MIXFS, seed: int = 0,
                first_run: int = 0, runs_kept=None, status: str = "complete",
                **config) -> Path:
    """A control job's folder as the app writes it; ``returns [R][E]`` (ragged when stopped)."""
    returns = [list(map(float, r)) for r in returns]
    kept = list(range(len(returns))) if runs_kept is None else list(runs_kept)
    runs = max(kept) + 1 if kept else len(returns)
    metrics = {
        "status": status, "agent": {**agent, "kernels": KERNELS},
        "task": {"env": "maze2d", "map": "wall", "walls": [[-0.1, 1.0, 0.1, -0.2]]},
        "returns": returns, "lengths": [[7] * len(r) for r in returns],
        "terminated": [[True] * len(r) for r in returns], "runs_kept": kept,
        "dropped_runs": [{"run": k, "step": 4, "episode": 0, "tensors": ["theta"]}
                         for k in range(runs) if k not in kept],
        "overrides": overrides,
        "config": {"seed": seed, "first_run": first_run, "runs": runs,
                   "episodes": max(map(len, returns)), "last_episodes": 20, **config},
        "provenance": PROVENANCE}
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def sweep_record(root: Path, task: list[str], params: dict[str, str] | None = None) -> None:
    """What the data module reads of Hydra's multirun.yaml: the sweeper, its parameters, the
    sweep's overrides and how a job's folder is named (the project's conf/hydra/default.yaml)."""
    root.mkdir(parents=True, exist_ok=True)
    record = {
        "hydra": {"sweep": {"dir": str(root),
                            "subdir": "./${hydra.job.override_dirname}/seed=${seed}"},
                  "sweeper": {"_target_": "hydra._internal.core_plugins.basic_sweeper."
                                          "BasicSweeper", "max_batch_size": None,
                              "params": params},
                  "overrides": {"hydra": [f"hydra.sweep.dir={root}", "hydra.mode=MULTIRUN"],
                                "task": task},
                  "job": {"name": "navigate", "override_dirname": "", "num": "???",
                          "config": {"override_dirname": {"kv_sep": "=", "item_sep": ",",
                                                          "exclude_keys": ["seed", "resume"]}}}},
        "seed": 0, "runs": 25, "episodes": 300, "alpha": 0.1}
    from omegaconf import OmegaConf

    OmegaConf.save(OmegaConf.create(record), root / "multirun.yaml")


# --- the frame of observations -------------------------------------------------------------------

@pytest.mark.quick
def test_a_row_per_job_run_and_episode_with_the_global_run_index(tmp_path):
    control_job(tmp_path / "s" / "alpha=0.05" / "seed=0", [[1, 2, 3], [4, 5, 6]],
                ["alpha=0.05", "seed=0"], alpha=0.05)
    # runs 2 to 4 of seed 0 (first_run=2), the job dropped its second run (run 3)
    control_job(tmp_path / "s" / "alpha=0.1" / "seed=0", [[0, 0, 1], [1, 1, 1]],
                ["alpha=0.1", "seed=0", "first_run=2"], first_run=2, runs_kept=[0, 2],
                alpha=0.1)
    df = load(tmp_path / "s")
    assert list(df.columns[:8]) == ["job", "status", "seed", "run", "episode", "return",
                                    "length", "terminated"]
    assert len(df) == 6 + 6 + 1
    first = df[df["job"] == "alpha=0.05/seed=0"]
    assert first["run"].tolist() == [0, 0, 0, 1, 1, 1]
    assert first["episode"].tolist() == [0, 1, 2, 0, 1, 2]
    assert first["return"].tolist() == [1, 2, 3, 4, 5, 6]
    assert set(first["status"]) == {"complete"} and set(first["alpha"]) == {0.05}
    second = df[df["job"] == "alpha=0.1/seed=0"]
    kept = second[second["status"] == "complete"]
    assert kept["run"].tolist() == [2, 2, 2, 4, 4, 4]
    (dropped,) = (row for _, row in second[second["status"] == "dropped"].iterrows())
    assert dropped["run"] == 3 and pd.isna(dropped["episode"]) and pd.isna(dropped["return"])
    assert "non-finite theta at step 4" in dropped["reason"]
    # the keys that differ, the identity, the task and the provenance, in every row
    assert set(df["first_run"]) == {0, 2} and "episodes" not in df
    assert set(df["agent.planner"]) == {"dyna_mg"} and set(df["agent.kernels.model"]) == {"torch"}
    assert set(df["task.walls"]) == {"[[-0.1, 1.0, 0.1, -0.2]]"}
    assert set(df["provenance.git.commit"]) == {"0" * 40}
    assert set(df["provenance.wall_s"]) == {1.5}
    assert df["seed"].dtype == "Int64" and df["return"].dtype == "float64"
    # a run's AUC, the mean of its episodes: alpha 0.05's runs 2 and 5
    auc = df[df["status"] == "complete"].groupby(["alpha", "run"])["return"].mean()
    assert auc.loc[0.05].tolist() == [2.0, 5.0] and auc.loc[0.1].tolist() == [1 / 3, 1.0]


def test_an_accuracy_job_gives_a_row_per_run_and_n_smp1(tmp_path):
    folder = tmp_path / "acc" / "model=mixfs" / "seed=1"
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps({
        "model": "mixfs", "update_rule": "two_step", "kernels": {"features": "compiled",
                                                                 "model": "compiled"},
        "task": {"env": "line1d"}, "n_samples": [10, 20], "rms_runs": [[0.3, 0.2], [0.5, 0.4]],
        "overrides": ["model=mixfs", "seed=1"],
        "config": {"seed": 1, "first_run": 3, "runs": 2}}))
    df = load(folder)
    assert list(df.columns[:6]) == ["job", "status", "seed", "run", "N_smp1", "rms"]
    assert df[["seed", "run", "N_smp1", "rms"]].values.tolist() == [
        [1, 3, 10, 0.3], [1, 3, 20, 0.2], [1, 4, 10, 0.5], [1, 4, 20, 0.4]]
    assert set(df["job"]) == {"seed=1"}  # a job folder given alone: its name
    assert set(df["agent.model"]) == {"mixfs"} and set(df["agent.update_rule"]) == {"two_step"}
    assert set(df["agent.kernels.features"]) == {"compiled"}


# --- every job of a sweep, with its status --------------------------------------------------------

@pytest.fixture
def record_sweep(tmp_path) -> Path:
    """``-m agent=q0,dyna_mixfs`` (the preset's sweeper parameters) ``alpha=0.05,0.1,0.2
    runs=2 episodes=3``: six jobs, one finished, one stopped, one refused, one that left a
    folder and nothing else, two never started."""
    root = tmp_path / "sweep"
    sweep_record(root, ["alpha=0.05,0.1,0.2", "runs=2", "episodes=3"], {"agent": "q0,dyna_mixfs"})
    control_job(root / "agent=q0,alpha=0.05,episodes=3,runs=2" / "seed=0", [[1, 1, 1], [3, 3, 3]],
                ["agent=q0", "alpha=0.05", "runs=2", "episodes=3"], agent=Q0, alpha=0.05)
    control_job(root / "agent=q0,alpha=0.1,episodes=3,runs=2" / "seed=0", [[1], [2, 2]],
                ["agent=q0", "alpha=0.1", "runs=2", "episodes=3"], agent=Q0,
                status="stopped by SIGINT", alpha=0.1, episodes=3)
    (root / "failed.jsonl").write_text(json.dumps({
        "job": 2, "overrides": ["agent=q0", "alpha=0.2", "runs=2", "episodes=3"],
        "status": "failed", "reason": "config key 'alpha' = 0.2 is not allowed: a test"}) + "\n")
    (root / "agent=dyna_mixfs,alpha=0.05,episodes=3,runs=2" / "seed=0" / ".hydra").mkdir(
        parents=True)
    (root / "agent=dyna_mixfs,alpha=0.05,episodes=3,runs=2" / "seed=0" / ".hydra" /
     "overrides.yaml").write_text("- agent=dyna_mixfs\n- alpha=0.05\n- runs=2\n- episodes=3\n")
    return root


@pytest.mark.quick
def test_every_job_the_record_plans_is_listed_with_its_status(record_sweep):
    found = jobs(record_sweep)
    # Hydra's basic sweeper: the sweeper's parameters, then the command line's, in product order
    assert found["job"].tolist() == [
        "agent=q0,alpha=0.05,episodes=3,runs=2/seed=0",
        "agent=q0,alpha=0.1,episodes=3,runs=2/seed=0",
        "agent=q0,alpha=0.2,episodes=3,runs=2/seed=0",
        "agent=dyna_mixfs,alpha=0.05,episodes=3,runs=2/seed=0",
        "agent=dyna_mixfs,alpha=0.1,episodes=3,runs=2/seed=0",
        "agent=dyna_mixfs,alpha=0.2,episodes=3,runs=2/seed=0"]
    assert found["status"].tolist() == ["complete", "stopped", "failed", "unfinished",
                                        "not started", "not started"]
    assert found["number"].tolist() == [0, 1, 2, 3, 4, 5]
    assert found["agent"].tolist() == ["q0"] * 3 + ["dyna_mixfs"] * 3
    assert found["alpha"].tolist() == [0.05, 0.1, 0.2] * 2
    reasons = found.set_index("job")["reason"]
    assert reasons.iloc[1].startswith("stopped by SIGINT after 1 to 2 of 3 episodes; ")
    assert reasons.iloc[2] == "config key 'alpha' = 0.2 is not allowed: a test"
    assert reasons.iloc[3].startswith("no metrics.json")
    assert found["overrides"].iloc[5] == "agent=dyna_mixfs alpha=0.2 runs=2 episodes=3"

    df = load(record_sweep)
    # the stopped job's episodes are there, with its status; a job without any is one row
    stopped = df[df["status"] == "stopped"]
    assert stopped[["run", "episode", "return"]].values.tolist() == [[0, 0, 1.0], [1, 0, 2.0],
                                                                     [1, 1, 2.0]]
    for status in ("failed", "unfinished", "not started"):
        rows = df[df["status"] == status]
        assert rows["run"].isna().all() and rows["return"].isna().all()
    assert df.groupby("status", sort=False)["job"].nunique().to_dict() == {
        "complete": 1, "stopped": 1, "failed": 1, "unfinished": 1, "not started": 2}


def test_the_table_accounts_for_every_job_and_keeps_the_swept_columns(record_sweep, capsys):
    sweep.main([str(record_sweep)])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split("|")[1:4] == [" agent ", " alpha ", " label "]
    (row,) = [line for line in out[2:] if line.startswith("|")]
    assert [c.strip() for c in row.split("|")[1:5]] == ["q0", "0.05", "Q(0)", "2"]
    where = record_sweep
    assert out[out.index("Not in the table (5 of 6 jobs: 1 stopped, 1 failed, 1 unfinished, "
                         "2 not started):") + 1:] == [
        f"- {where}/agent=q0,alpha=0.1,episodes=3,runs=2/seed=0: stopped by SIGINT after 1 to 2 "
        f"of 3 episodes; 'resume={where}/agent\\=q0\\,alpha\\=0.1\\,episodes\\=3\\,runs\\=2/"
        "seed\\=0' continues it (or resume=auto with the sweep's command)",
        f"- {where}/agent=q0,alpha=0.2,episodes=3,runs=2/seed=0: failed: config key 'alpha' = "
        "0.2 is not allowed: a test",
        f"- {where}/agent=dyna_mixfs,alpha=0.05,episodes=3,runs=2/seed=0: unfinished: no "
        "metrics.json: the job failed or has not finished (see its log)",
        f"- {where}/agent=dyna_mixfs,alpha=0.1,episodes=3,runs=2/seed=0: not started "
        "(agent=dyna_mixfs alpha=0.1 runs=2 episodes=3)",
        f"- {where}/agent=dyna_mixfs,alpha=0.2,episodes=3,runs=2/seed=0: not started "
        "(agent=dyna_mixfs alpha=0.2 runs=2 episodes=3)"]


def test_csv_and_json_carry_the_rows_and_every_status(record_sweep, capsys):
    import csv
    import io

    sweep.main([str(record_sweep), "--csv"])
    out = capsys.readouterr().out
    rows = list(csv.DictReader(io.StringIO(out)))
    assert list(rows[0]) == ["agent", "alpha", "label", "runs", "AUC", "AUC_lo", "AUC_hi",
                             "last20_return", "last20_return_lo", "last20_return_hi",
                             "last_episodes", "status", "job", "reason"]
    assert [(r["agent"], r["alpha"], r["status"]) for r in rows] == [
        ("q0", "0.05", "complete"), ("q0", "0.1", "stopped"), ("q0", "0.2", "failed"),
        ("dyna_mixfs", "0.05", "unfinished"), ("dyna_mixfs", "0.1", "not started"),
        ("dyna_mixfs", "0.2", "not started")]
    # the finished row: runs 1 and 3 (AUCs 1 and 3): mean 2, a resample of two is 1, 2 or 3,
    # each end with probability 1/4: the interval [1, 3]; full precision
    first = rows[0]
    assert (first["runs"], first["AUC"], first["AUC_lo"], first["AUC_hi"]) == (
        "2", "2.0", "1.0", "3.0")
    assert first["last_episodes"] == "3" and first["job"].endswith("/seed=0")
    assert all(r["AUC"] == "" for r in rows[1:])
    sweep.main([str(record_sweep), "--json"])
    records = json.loads(capsys.readouterr().out)
    assert [r["status"] for r in records] == [r["status"] for r in rows]
    assert records[0]["AUC"] == 2.0 and records[1]["AUC"] is None


def test_a_sweep_record_read_without_hydra_folders_plans_the_jobs(tmp_path):
    root = tmp_path / "s"
    sweep_record(root, ["seed=0,1", "+tag=a\\=b"])
    assert [j.overrides for j in data.read(root).jobs] == [["seed=0", "+tag=a\\=b"],
                                                           ["seed=1", "+tag=a\\=b"]]
    assert [j.id for j in data.read(root).jobs] == ["+tag=a\\=b/seed=0", "+tag=a\\=b/seed=1"]


def test_several_directories_keep_their_jobs_apart(tmp_path):
    for name in ("a", "b"):
        control_job(tmp_path / name / "seed=0", [[float(name == "b")]], ["seed=0"])
    df = load([tmp_path / "a", tmp_path / "b"])
    assert df["job"].tolist() == ["a/seed=0", "b/seed=0"] and df["return"].tolist() == [0, 1]
    assert df["sweep"].tolist() == [str(tmp_path / "a"), str(tmp_path / "b")]


# --- no pandas in a job --------------------------------------------------------------------------

def test_a_job_imports_no_pandas():
    """The job's value pictures import the analysis' reading of jobs (``data``, through
    ``sweeps``), which imports pandas only when a frame is made."""
    done = subprocess.run([sys.executable, "-c", (
        "import sys, mixfs_torch.experiments.control, mixfs_torch.experiments.images, "
        "mixfs_torch.experiments.accuracy, mixfs_torch.navigate, mixfs_torch.accuracy; "
        "print(sorted(m for m in ('pandas',) if m in sys.modules))")],
        capture_output=True, text=True, timeout=300, cwd=helpers.ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_docs_show_the_load_example_and_it_runs(tmp_path, monkeypatch, capsys):
    """docs/analysis.md's example, on a sweep of alpha = 0.05, 0.1 x seed = 0, 1 (two runs
    each) in which each run returns a constant."""
    block = helpers.doc_block(helpers.ROOT / "docs" / "analysis.md", "load example")
    example = (helpers.ROOT / "tests" / "load_example.py").read_text().strip()
    assert block == example
    root = tmp_path / "outputs" / "multirun" / "alpha"
    for alpha in (0.05, 0.1):
        for seed in (0, 1):
            control_job(root / f"alpha={alpha}" / f"seed={seed}",
                        np.full((2, 4), alpha + seed + np.arange(2)[:, None]),
                        [f"alpha={alpha}", f"seed={seed}"], seed=seed, alpha=alpha)
    monkeypatch.chdir(tmp_path)
    exec(compile(example, "load_example.py", "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out.split()
    # alpha 0.05: runs return 0.05, 1.05 (seed 0) and 1.05, 2.05 (seed 1): mean 1.05, 4 runs
    assert out[-6:] == ["0.05", "1.05", "4", "0.10", "1.10", "4"]
