"""tools/compare_navigation.py: the per-run pairing of two navigation sweeps."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import compare_navigation as cmp  # noqa: E402


def test_first_goal_is_the_first_positive_return_and_one_past_the_end_if_none():
    returns = np.array([[-0.5, -0.3, 0.97, 0.98],
                        [0.99, -0.5, -0.5, -0.5],
                        [-0.5, -0.5, -0.5, -0.3]])
    assert cmp.first_goal(returns).tolist() == [3, 1, 5]


def test_passes_is_the_end_of_the_first_window_whose_mean_exceeds_the_level():
    # mean over runs: 0, 0, 1, 1, 1; windows of 2: 0, 0.5, 1, 1 -> first above 0.6 ends at 4
    returns = np.array([[0.0, 0.0, 1.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0, 1.0]])
    assert cmp.passes(returns, 0.6, window=2) == 4
    assert cmp.passes(returns, 1.5, window=2) is None


def test_the_table_pairs_runs_of_the_same_agent(tmp_path, capsys):
    import json

    def job(path: Path, label: str, returns: list[list[float]], sources: bool) -> None:
        path.mkdir(parents=True)
        config = {"reward_sources": sources, "seed": 0, "first_run": 0, "runs": len(returns),
                  "planner": {"_target_": "mixfs_torch.agent.DynaMG"}, "n_plan": 5}
        (path / "metrics.json").write_text(json.dumps(
            {"label": label, "returns": returns, "lengths": [[1] * len(r) for r in returns],
             "config": config}))

    job(tmp_path / "a" / "0", "Dyna-MG(MixFS)", [[0.0, 0.0], [0.0, 1.0]], False)
    job(tmp_path / "b" / "0", "Dyna-MG(MixFS)", [[1.0, 1.0], [0.0, 1.0]], True)
    cmp.main([str(tmp_path / "a"), str(tmp_path / "b")])
    out = capsys.readouterr().out
    # run 0 improves by 1.0, run 1 by 0: mean difference 0.5, one run of two improved
    assert "Dyna-MG(MixFS)" in out and "0.5000" in out and "1/2" in out
