"""The figure scripts in tools/ on synthetic multirun directories with known numbers."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import plot_fig2  # noqa: E402
import plot_navigation  # noqa: E402
import runs  # noqa: E402

MAZE = {"walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1], "goal": [0.75, 0.0],
        "goal_radius": 0.15, "bound": 1.0}


def write_job(job: Path, metrics: dict) -> Path:
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps(metrics))
    return job


def accuracy_job(job: Path, label: str, rms_runs, n_samples=None) -> Path:
    rms_runs = np.asarray(rms_runs, dtype=np.float64)
    if n_samples is None:
        n_samples = list(range(10, 10 * rms_runs.shape[1] + 1, 10))
    return write_job(job, {"label": label, "n_samples": n_samples,
                           "rms_mean": rms_runs.mean(0).tolist(), "rms_runs": rms_runs.tolist(),
                           "config": {"runs": len(rms_runs)}})


def navigation_job(job: Path, label: str, returns, reward_sources: bool = False,
                   seed: int = 0) -> Path:
    """A navigation job whose agent has a random Q on a 3 x 3 NGnet over the area."""
    returns = np.asarray(returns, dtype=np.float64)
    r = returns.shape[0]
    auc = returns.mean(1)
    write_job(job, {"label": label, "returns": returns.tolist(),
                    "lengths": np.full_like(returns, 100).tolist(), "auc_mean": auc.mean(),
                    "auc_ci95": [auc.min(), auc.max()], "maze": MAZE,
                    "config": {"reward_sources": reward_sources}})
    g = torch.linspace(-1, 1, 3)
    centres = torch.stack(torch.meshgrid(g, g, indexing="ij"), -1).reshape(1, 9, 2).repeat(r, 1, 1)
    covariances = (0.3 * torch.eye(2)).expand(r, 9, 2, 2).clone()
    theta = torch.randn(r, 4, 9, generator=torch.Generator().manual_seed(seed))
    torch.save({"theta": theta, "centres": centres, "covariances": covariances},
               job / "final_state.pt")
    return job


def table_rows(out: str) -> dict[str, list[str]]:
    """The body rows of the Markdown table in ``out``, by their first cell."""
    lines = [line for line in out.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    return {row[0]: row[1:] for row in cells}


def parse_cell(cell: str) -> tuple[float, float, float]:
    mean, interval = cell.split(" [")
    lo, hi = interval.split("]")[0].split(", ")
    return float(mean), float(lo), float(hi)


class StandInMaze:
    """The Maze2DEnv API in a few lines: 0.3 per action, no walls, goal and area end it."""

    MOVES = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]], dtype=np.float64) * 0.3

    def __init__(self, maze: dict, max_steps: int = 100) -> None:
        self.maze, self.max_steps = maze, max_steps

    def reset(self, seed=None):
        self.x, self.t = np.asarray(self.maze["start"], dtype=np.float64), 0
        return self.x.astype(np.float32), {}

    def step(self, action):
        self.x = self.x + self.MOVES[action]
        self.t += 1
        goal = np.linalg.norm(self.x - self.maze["goal"]) <= self.maze["goal_radius"]
        out = bool(np.any(np.abs(self.x) > 1))
        terminated = goal or out
        return (self.x.astype(np.float32), 1.0 if goal else -0.5 if out else -0.003, terminated,
                not terminated and self.t >= self.max_steps, {})

    def close(self) -> None:
        pass


# --- Fig. 2 ----------------------------------------------------------------------------------

def test_fig2_table_means_and_intervals(tmp_path, capsys):
    multirun = tmp_path / "multirun"
    # Simple: three runs with constant RMS 0.1, 0.2, 0.3 -> mean 0.2 at every N
    accuracy_job(multirun / "0", "Simple", np.repeat([[0.1], [0.2], [0.3]], 200, axis=1))
    # MixFS: all runs equal -> the interval collapses onto the mean
    accuracy_job(multirun / "1", "MixFS", np.full((4, 200), 0.05))
    (multirun / "multirun.yaml").write_text("hydra: {}\n")
    out_png = tmp_path / "fig2.png"
    plot_fig2.main([str(multirun), "--out", str(out_png)])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Simple", "MixFS"]
    assert rows["Simple"][0] == "3" and rows["MixFS"][0] == "4"
    for cell in rows["Simple"][1:]:
        mean, lo, hi = parse_cell(cell)
        assert mean == pytest.approx(0.2) and lo <= mean <= hi and hi - lo > 0.01
    for cell in rows["MixFS"][1:]:
        assert parse_cell(cell) == pytest.approx((0.05, 0.05, 0.05))
    assert out_png.stat().st_size > 10_000
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig2_nearest_n_is_marked(tmp_path, capsys):
    # evaluated at N = 10 .. 200 only, with RMS = 1 / N: N = 500 and 2000 fall back to N = 200
    n = np.arange(10, 201, 10)
    accuracy_job(tmp_path / "m" / "0", "MixFS (autograd)", [1.0 / n, 1.0 / n], n.tolist())
    plot_fig2.main([str(tmp_path / "m"), "--table-only", "--out", str(tmp_path / "no.png")])
    cells = table_rows(capsys.readouterr().out)["MixFS (autograd)"][1:]
    assert parse_cell(cells[0])[0] == pytest.approx(0.1)
    assert parse_cell(cells[1])[0] == pytest.approx(0.01)
    assert cells[2].endswith("(N=200)") and cells[3].endswith("(N=200)")
    assert not cells[1].endswith(")")
    assert not (tmp_path / "no.png").exists()


def test_jobs_with_one_label_pool_their_runs(tmp_path, capsys):
    accuracy_job(tmp_path / "a" / "0", "Simple", np.full((2, 5), 1.0))
    accuracy_job(tmp_path / "b" / "0", "Simple", np.full((3, 5), 2.0))
    plot_fig2.main([str(tmp_path / "a"), str(tmp_path / "b"), "--table-only"])
    row = table_rows(capsys.readouterr().out)["Simple"]
    assert row[0] == "5"
    assert parse_cell(row[1])[0] == pytest.approx((2 * 1.0 + 3 * 2.0) / 5)


# --- Figs. 4 and 5 ---------------------------------------------------------------------------

def test_navigation_table_and_curves(tmp_path, capsys):
    episodes = np.arange(50, dtype=np.float64)
    ramp = np.stack([episodes / 50 + r for r in range(3)])  # run r: e / 50 + r
    navigation_job(tmp_path / "m" / "0", "Q(0)", np.full((5, 50), -0.5))
    navigation_job(tmp_path / "m" / "1", "Dyna-MG(MixFS)", ramp)
    out_png = tmp_path / "fig4.png"
    plot_navigation.main([str(tmp_path / "m"), "--out", str(out_png), "--smooth", "5",
                          "--title", "Fig. 4 (synthetic)"])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Q(0)", "Dyna-MG(MixFS)"]
    runs_, n_episodes, auc, auc_ci, last, last_ci = rows["Dyna-MG(MixFS)"]
    assert (runs_, n_episodes) == ("3", "50")
    assert float(auc) == pytest.approx(ramp.mean(), abs=1e-4)
    assert float(last) == pytest.approx(ramp[:, -20:].mean(), abs=1e-4)
    for mean, ci in ((auc, auc_ci), (last, last_ci)):
        lo, hi = parse_cell(f"{mean} {ci}")[1:]
        assert lo <= float(mean) <= hi and hi - lo > 0.1
    assert rows["Q(0)"][2:] == ["-0.5000", "[-0.5000, -0.5000]", "-0.5000", "[-0.5000, -0.5000]"]
    assert out_png.stat().st_size > 10_000


def test_navigation_recomputes_rather_than_trusting_stored_numbers(tmp_path, capsys):
    job = navigation_job(tmp_path / "m" / "0", "Dyna-MG(Simple)", np.full((2, 30), 0.25))
    metrics = json.loads((job / "metrics.json").read_text())
    metrics.update(auc_mean=99.0, auc_ci95=[98.0, 100.0])
    (job / "metrics.json").write_text(json.dumps(metrics))
    plot_navigation.main([str(tmp_path / "m"), "--table-only"])
    assert table_rows(capsys.readouterr().out)["Dyna-MG(Simple)"][2] == "0.2500"


def test_moving_average():
    x = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 2.0, 2.0, 2.0, 2.0]])
    smooth = plot_navigation.moving_average(x, 2)
    assert smooth == pytest.approx(np.array([[1.0, 1.5, 2.5, 3.5, 4.5], [2.0] * 5]))
    assert plot_navigation.moving_average(x, 0) is x


def test_reward_sources_become_their_own_agent(tmp_path):
    navigation_job(tmp_path / "fig4" / "0", "Dyna-MG(MixFS)", np.zeros((2, 10)))
    navigation_job(tmp_path / "fig5" / "0", "Dyna-MG(MixFS)", np.ones((2, 10)), True)
    jobs = runs.load_jobs([tmp_path / "fig5", tmp_path / "fig4"], runs.NAVIGATION)
    agents = runs.group_agents(jobs)
    assert [a.label for a in agents] == ["Dyna-MG(MixFS)", "Dyna-MG(MixFS) + reward sources"]
    styles = [runs.agent_style(a.label) for a in agents]
    assert styles[0]["color"] == styles[1]["color"] and styles[1]["linestyle"] == "--"


def test_colours_follow_the_model():
    colour = {label: runs.agent_style(label)["color"] for label in
              ["Q(0)", "Simple", "Dyna-MG(Simple)", "MixFS", "Dyna-MG(MixFS)",
               "MixFS (autograd)", "Dyna-MG(MixFS, autograd)"]}
    assert colour["Simple"] == colour["Dyna-MG(Simple)"]
    assert colour["MixFS"] == colour["Dyna-MG(MixFS)"]
    assert colour["MixFS (autograd)"] == colour["Dyna-MG(MixFS, autograd)"]
    assert len({colour["Q(0)"], colour["Simple"], colour["MixFS"], colour["MixFS (autograd)"]}) == 4


def test_maze_figure_with_a_stand_in_environment(tmp_path, capsys):
    for i, label in enumerate(["Q(0)", "Dyna-MG(Simple)", "Dyna-MG(MixFS)"]):
        navigation_job(tmp_path / "m" / str(i), label, np.zeros((2, 10)), seed=i)
    curves = plot_navigation.learning_curves(
        runs.group_agents(runs.load_jobs([tmp_path / "m"], runs.NAVIGATION)))
    out_png = tmp_path / "maze.png"
    plot_navigation.plot_maze(curves, out_png, "synthetic", grid=41, env_factory=StandInMaze)
    assert out_png.stat().st_size > 10_000

    theta, features = plot_navigation.load_final_state(curves[0]["agent"].jobs[0])
    # theta = 1 for "right" only: the greedy path goes right from the start into the goal
    theta = torch.zeros_like(theta)
    theta[3] = 1.0
    path, how = plot_navigation.greedy_path(theta, features, MAZE, StandInMaze)
    assert path[0] == pytest.approx(MAZE["start"])
    assert path[-1][0] == pytest.approx(0.7, abs=1e-6) and how.startswith("reached the goal")
    assert len(path) == 6  # start and 5 actions of 0.3 each


def test_maze_figure_with_the_reference_environment(tmp_path):
    pytest.importorskip("mixfs_torch.envs.maze2d")
    navigation_job(tmp_path / "m" / "0", "Dyna-MG(MixFS)", np.zeros((1, 5)))
    out_png = tmp_path / "maze.png"
    plot_navigation.main([str(tmp_path / "m"), "--out", str(tmp_path / "fig.png"),
                          "--maze", str(out_png)])
    assert out_png.stat().st_size > 10_000


# --- errors ------------------------------------------------------------------------------------

def test_a_directory_without_metrics_is_an_error(tmp_path, capsys):
    (tmp_path / "m" / "0").mkdir(parents=True)
    with pytest.raises(SystemExit) as exit_info:
        plot_fig2.main([str(tmp_path / "m")])
    assert exit_info.value.code == 2
    assert "no metrics.json" in capsys.readouterr().err
    with pytest.raises(runs.RunsError, match="not a directory"):
        runs.load_jobs([tmp_path / "missing"], runs.ACCURACY)


def test_unfinished_jobs_are_skipped_with_a_warning(tmp_path, caplog, capsys):
    accuracy_job(tmp_path / "m" / "0", "Simple", np.ones((2, 3)))
    (tmp_path / "m" / "1").mkdir()
    with caplog.at_level(logging.WARNING):
        jobs = runs.load_jobs([tmp_path / "m"], runs.ACCURACY)
    assert [j.path.name for j in jobs] == ["0"]
    assert "no metrics.json, skipped" in caplog.text


def test_mixed_or_wrong_kind_of_jobs_is_an_error(tmp_path, capsys):
    accuracy_job(tmp_path / "m" / "0", "Simple", np.ones((2, 3)))
    navigation_job(tmp_path / "m" / "1", "Q(0)", np.zeros((2, 3)))
    with pytest.raises(runs.RunsError, match="mixed"):
        runs.load_jobs([tmp_path / "m"], runs.ACCURACY)
    navigation_job(tmp_path / "nav" / "0", "Q(0)", np.zeros((2, 3)))
    with pytest.raises(SystemExit):
        plot_fig2.main([str(tmp_path / "nav")])
    assert "tools/plot_navigation.py" in capsys.readouterr().err


def test_ragged_returns_are_an_error(tmp_path):
    write_job(tmp_path / "m" / "0", {"label": "Q(0)", "returns": [[0.0, 1.0], [0.0]]})
    agents = runs.group_agents(runs.load_jobs([tmp_path / "m"], runs.NAVIGATION))
    with pytest.raises(runs.RunsError, match="ragged"):
        plot_navigation.learning_curves(agents)


@pytest.mark.parametrize("script", [plot_fig2, plot_navigation])
def test_help(script, capsys):
    with pytest.raises(SystemExit) as exit_info:
        script.main(["--help"])
    assert exit_info.value.code == 0
    assert "MULTIRUN_DIR" in capsys.readouterr().out


def test_pooling_jobs_with_different_configs_warns(tmp_path, caplog):
    for i, (seed, alpha) in enumerate([(0, 0.1), (1, 0.1), (2, 0.2)]):
        job = accuracy_job(tmp_path / "m" / str(i), "MixFS", np.ones((1, 3)))
        metrics = json.loads((job / "metrics.json").read_text())
        metrics["config"] = {"seed": seed, "model": {"alpha": alpha}}
        (job / "metrics.json").write_text(json.dumps(metrics))
    with caplog.at_level(logging.WARNING):
        runs.group_agents(runs.load_jobs([tmp_path / "m"], runs.ACCURACY))
    assert "differ in model.alpha;" in caplog.text and "seed" not in caplog.text


def test_fig4_and_fig5_together(tmp_path, capsys):
    """Q(0) is one agent (its Fig. 5 job repeats Fig. 4's runs); the Dyna agents are two each."""
    for fig, sources in (("fig4", False), ("fig5", True)):
        for i, (label, planner) in enumerate([("Q(0)", None), ("Dyna-MG(MixFS)", "DynaMG")]):
            job = navigation_job(tmp_path / fig / str(i), label, np.full((2, 10), float(sources)))
            metrics = json.loads((job / "metrics.json").read_text())
            metrics["config"] = {"reward_sources": sources, "seed": 0, "first_run": 0, "runs": 2,
                                 "planner": {"_target_": planner}}
            (job / "metrics.json").write_text(json.dumps(metrics))
    plot_navigation.main([str(tmp_path / "fig4"), str(tmp_path / "fig5"), "--table-only"])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Q(0)", "Dyna-MG(MixFS)", "Dyna-MG(MixFS) + reward sources"]
    assert rows["Q(0)"][0] == "2"
    assert rows["Dyna-MG(MixFS) + reward sources"][2] == "1.0000"


def test_profile_step_times_every_part_of_a_short_job(capsys):
    import profile_step

    profile_step.main(["--agent", "dyna_mixfs", "--episodes", "2", "--runs", "2"])
    out = capsys.readouterr().out
    head, *rows = [line for line in out.splitlines() if line.startswith("| ") and "---" not in line]
    assert head == "| part | s | us per step |"
    spent = {row.split(" | ")[0][2:]: float(row.split(" | ")[1]) for row in rows}
    # the parts a Dyna step calls, each seen; a part inside another costs no more than it
    for part in ("DynaMG.plan", "MixFS.update", "BatchedMaze2D.step", "NGnet.forward",
                 "LinearQ.act", "LinearQ.update", "RewardModel.update"):
        assert part in spent, out
    assert spent["DynaMG._sweep_sequential"] <= spent["DynaMG.plan"]
    total = float(out.split(": ")[1].split(" s,")[0])
    assert spent["DynaMG.plan"] <= total
    # the wrappers are removed again
    from mixfs_torch.agent import DynaMG
    assert not hasattr(DynaMG.plan, "__wrapped__")
