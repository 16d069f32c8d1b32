"""``tools/compare_metrics.py``: two runs of a sweep compared job by job."""

from __future__ import annotations

import json

import pytest
from test_profile_step import load_tool

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick


def write(root, name, **metrics):
    folder = root / name / "seed=0"
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(metrics))


def test_it_finds_what_changed_and_what_left_its_interval(tmp_path, capsys):
    compare = load_tool("compare_metrics")
    before, after = tmp_path / "before", tmp_path / "after"
    nav = {"returns": [[1.0, 2.0]], "lengths": [[3, 4]], "auc_mean": 0.5,
           "auc_ci95": [0.4, 0.6]}
    write(before, "agent=a", **nav)
    write(after, "agent=a,kernels=torch", **nav)  # the same, under an extra override
    write(before, "agent=b", **nav)
    write(after, "agent=b,kernels=torch", **{**nav, "auc_mean": 0.59, "lengths": [[3, 5]]})
    write(before, "model=m", rms_mean=[0.3, 0.2], rms_ci95=[[0.25, 0.15], [0.35, 0.25]])
    write(after, "model=m,kernels=torch", rms_mean=[0.3, 0.26],
          rms_ci95=[[0.25, 0.15], [0.35, 0.25]])
    # within the intervals: b's AUC 0.59 is inside [0.4, 0.6]; m's 0.26 is above 0.25
    assert compare.main([str(before), str(after), "--ignore", "kernels=torch"]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("ok  agent=a") and "curves identical" in lines[0]
    assert lines[1].startswith("ok  agent=b") and "curves changed" in lines[1]
    assert lines[2].startswith("BAD model=m") and "outside the 95% interval at 1" in lines[2]
    assert lines[-1] == "3 jobs before, 3 after; problems: 1"
    # bit for bit: a alone is identical; b changed its AUC and lengths, m its RMS
    assert compare.main([str(before), str(after), "--ignore", "kernels=torch", "--exact"]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[:3] == ["ok  agent=a/seed=0: identical",
                         "BAD agent=b/seed=0: changed: lengths, auc_mean",
                         "BAD model=m/seed=0: changed: rms_mean"]
    # a job on one side only is a problem too
    assert compare.main([str(before), str(after)]) == 1
    assert "MISSING agent=a/seed=0: only in before" in capsys.readouterr().out


def test_provenance_is_left_out(tmp_path, capsys):
    compare = load_tool("compare_metrics")
    nav = {"returns": [[1.0, 2.0]], "lengths": [[3, 4]], "auc_mean": 0.5,
           "auc_ci95": [0.4, 0.6], "status": "complete"}
    write(tmp_path / "before", "agent=a", **nav,
          provenance={"started": "2026-12-16T10:00:00Z", "wall_s": 3.0, "host": "one"})
    write(tmp_path / "after", "agent=a", **nav,
          provenance={"started": "2026-12-17T09:00:00Z", "wall_s": 5.5, "host": "two"})
    assert compare.main([str(tmp_path / "before"), str(tmp_path / "after"), "--exact"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "ok  agent=a/seed=0: identical"
