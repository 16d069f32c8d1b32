"""tools/plot_ablation.py on synthetic sweep directories with known numbers."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import plot_ablation  # noqa: E402

N = [10, 50, 100, 500, 2000]
EPISODES = 40
RULE = {"MixFS": "two_step", "MixFS (autograd)": "autograd",
        "Dyna-MG(MixFS)": "two_step", "Dyna-MG(MixFS, autograd)": "autograd"}


def write_job(job: Path, label: str, key: str, per_run, first_run: int = 0, runs_kept=None,
              **config) -> None:
    """A job as the apps write it: ``metrics.json`` with the runs and the resolved config."""
    per_run = np.asarray(per_run, dtype=np.float64)
    model = {"_target_": "mixfs_torch.models.MixFS", "update_rule": RULE[label]}
    metrics = {"label": label, key: per_run.tolist(),
               "config": {"seed": 0, "first_run": first_run, "runs": len(per_run),
                          "model": model, **config}}
    if runs_kept is not None:
        metrics["runs_kept"] = runs_kept
    if key == "rms_runs":
        metrics["n_samples"] = N
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps(metrics))


# run r of the two-step rule; autograd's run r is it plus D[r]
R = 4
D = np.array([-0.01, -0.02, -0.03, 0.02])
RMS = np.array([[0.3, 0.2, 0.1, 0.05, 0.02]]) * (1 + 0.1 * np.arange(R)[:, None])  # [R, N]


def returns(base: float) -> np.ndarray:
    """``[R, EPISODES]``: run r returns ``base + 0.1 r`` in the first half, ``+ 0.2`` after."""
    half = np.r_[np.zeros(EPISODES // 2), np.full(EPISODES // 2, 0.2)]
    return base + 0.1 * np.arange(R)[:, None] + half


@pytest.fixture
def sweeps(tmp_path) -> tuple[Path, Path]:
    acc, nav = tmp_path / "accuracy", tmp_path / "navigate"
    write_job(acc / "model=mixfs" / "seed=0", "MixFS", "rms_runs", RMS)
    # autograd's runs come in two jobs, in the order 2, 3, 0, 1: pairing must follow the run
    # index, not the position
    auto = RMS + D[:, None]
    write_job(acc / "first_run=2,model=mixfs_autograd" / "seed=0", "MixFS (autograd)", "rms_runs",
              auto[2:], first_run=2)
    write_job(acc / "model=mixfs_autograd" / "seed=0", "MixFS (autograd)", "rms_runs", auto[:2])
    (acc / "multirun.yaml").write_text("hydra: {}\n")
    for sources in (False, True):
        base = 0.5 if sources else -0.5
        two_step = returns(base)
        autograd = two_step.copy()
        autograd[:, -20:] += 0.05 * (np.arange(R)[:, None] + 1)  # better late: + 0.05 (r + 1)
        write_job(nav / f"model=mixfs,reward_sources={sources}" / "seed=0", "Dyna-MG(MixFS)",
                  "returns", two_step, reward_sources=sources)
        write_job(nav / f"model=mixfs_autograd,reward_sources={sources}" / "seed=0",
                  "Dyna-MG(MixFS, autograd)", "returns", autograd, reward_sources=sources)
    return acc, nav


def table_rows(out: str) -> dict[tuple[str, str], list[str]]:
    """The body rows of the Markdown table in ``out``, by (task, quantity)."""
    lines = [line for line in out.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    return {(row[0], row[1]): row[2:] for row in cells}


def parse_cell(cell: str) -> tuple[float, float, float]:
    mean, interval = cell.split(" [")
    lo, hi = interval.split("]")[0].split(", ")
    return float(mean), float(lo), float(hi)


def test_table_means_and_paired_differences(sweeps, tmp_path, capsys):
    out_png = tmp_path / "docs" / "ablation.png"
    plot_ablation.main([str(sweeps[0]), str(sweeps[1]), "--out", str(out_png)])
    rows = table_rows(capsys.readouterr().out)
    assert len(rows) == 4 + 2 * 2

    for n in (10, 100, 500, 2000):
        k = N.index(n)
        runs_, two_step, autograd, pairs, diff, better = rows[("Fig. 2 (1-D)",
                                                               f"RMS at N_smp1 = {n}")]
        assert (runs_, pairs) == ("4 / 4", "4")
        assert parse_cell(two_step)[0] == pytest.approx(RMS[:, k].mean(), abs=1e-4)
        assert parse_cell(autograd)[0] == pytest.approx((RMS[:, k] + D).mean(), abs=1e-4)
        mean, lo, hi = parse_cell(diff)
        assert mean == pytest.approx(D.mean(), abs=1e-4)  # -0.01; by position it would be 0
        assert D.min() - 1e-4 <= lo < mean < hi <= D.max() + 1e-4
        assert better == "3/4"  # autograd's RMS is lower in runs 0, 1, 2

    gain = 0.05 * (np.arange(R) + 1)  # autograd's extra return per episode, last 20 episodes
    for task, base in (("Fig. 4 (maze)", -0.5), ("Fig. 5 (maze, reward sources)", 0.5)):
        two_step = returns(base)
        auc = rows[(task, "AUC (mean return, all episodes)")]
        last = rows[(task, "mean return, last 20 episodes")]
        assert auc[0] == last[0] == "4 / 4"
        assert parse_cell(auc[1])[0] == pytest.approx(two_step.mean(), abs=1e-4)
        assert parse_cell(auc[2])[0] == pytest.approx(two_step.mean() + gain.mean() / 2,
                                                      abs=1e-4)
        assert parse_cell(auc[4])[0] == pytest.approx(gain.mean() / 2, abs=1e-4)
        assert parse_cell(last[1])[0] == pytest.approx(two_step[:, -20:].mean(), abs=1e-4)
        mean, lo, hi = parse_cell(last[4])
        assert mean == pytest.approx(gain.mean(), abs=1e-4)
        assert gain.min() - 1e-4 <= lo < mean < hi <= gain.max() + 1e-4
        assert auc[5] == last[5] == "4/4"
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out_png.stat().st_size > 30_000


def test_equal_runs_give_a_zero_difference_and_ties(sweeps, capsys):
    acc, nav = sweeps
    for job in ("first_run=2,model=mixfs_autograd", "model=mixfs_autograd"):
        shutil.rmtree(acc / job)
    write_job(acc / "model=mixfs_autograd" / "seed=0", "MixFS (autograd)", "rms_runs", RMS)
    plot_ablation.main([str(acc), str(nav), "--table-only"])
    row = table_rows(capsys.readouterr().out)[("Fig. 2 (1-D)", "RMS at N_smp1 = 10")]
    assert parse_cell(row[4]) == (0.0, 0.0, 0.0)
    assert row[5] == "0/4 (4 ties)"


def test_swapped_or_incomplete_sweeps_are_clear_errors(sweeps, capsys):
    acc, nav = sweeps
    with pytest.raises(SystemExit):
        plot_ablation.main([str(nav), str(acc), "--table-only"])
    assert "holds navigation jobs, not accuracy jobs" in capsys.readouterr().err
    for model in ("mixfs", "mixfs_autograd"):
        shutil.rmtree(nav / f"model={model},reward_sources=True")
    with pytest.raises(SystemExit):
        plot_ablation.main([str(acc), str(nav), "--table-only"])
    assert "reward_sources=false,true" in capsys.readouterr().err
    shutil.rmtree(nav / "model=mixfs_autograd,reward_sources=False")
    with pytest.raises(SystemExit):
        plot_ablation.main([str(acc), str(nav), "--table-only"])
    assert "no MixFS agent with the autograd rule" in capsys.readouterr().err


def test_dropped_runs_pair_by_their_run_index(sweeps, capsys):
    """A job that dropped run 1 (on_nonfinite=drop) lists the others under runs_kept."""
    acc, nav = sweeps
    job = nav / "model=mixfs_autograd,reward_sources=False"
    shutil.rmtree(job)
    autograd = returns(-0.5)
    gain = 0.05 * (np.arange(R) + 1)
    autograd[:, -20:] += gain[:, None]
    kept = [0, 2, 3]
    write_job(job / "seed=0", "Dyna-MG(MixFS, autograd)", "returns", autograd[kept],
              runs_kept=kept, reward_sources=False)
    plot_ablation.main([str(acc), str(nav), "--table-only"])
    row = table_rows(capsys.readouterr().out)[("Fig. 4 (maze)", "mean return, last 20 episodes")]
    assert (row[0], row[3]) == ("4 / 3", "3")
    assert parse_cell(row[4])[0] == pytest.approx(gain[kept].mean(), abs=1e-4)
