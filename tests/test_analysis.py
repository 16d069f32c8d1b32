"""mixfs_torch.analysis on synthetic sweep directories with known numbers.

The jobs are written here as the apps write them (identity fields, ``task``, ``config``), and
every expected number is worked out in the test: by hand where a 95% percentile-bootstrap
interval of a few runs is exact (the resampled means' 2.5% and 97.5% quantiles fall on known
values), with numpy otherwise.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from mixfs_torch import drawing
from mixfs_torch.analysis import (
    ablation,
    cli,
    compare,
    data,
    fig2,
    navigation,
    paired,
    style,
    summaries,
    sweeps,
)
from mixfs_torch.identity import label

Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False}
SIMPLE = {"planner": "dyna_mg", "model": "simple", "update_rule": None, "reward_sources": False}
MIXFS = {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
         "reward_sources": False}
AUTOGRAD = {**MIXFS, "update_rule": "autograd"}
TASK = {"env": "maze2d", "map": "wall", "walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1],
        "goal": [0.75, 0.0], "goal_radius": 0.15, "bound": 1.0, "substep": 0.03,
        "n_substeps": 10, "max_steps": 100, "goal_reward": 1.0, "out_reward": -0.5,
        "action_cost": -0.003}


def sources(agent: dict) -> dict:
    return {**agent, "reward_sources": True}


# --- jobs as the apps write them -----------------------------------------------------------------

def write_job(job: Path, metrics: dict) -> Path:
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps(metrics))
    return job


def edit_metrics(job: Path, **changes) -> None:
    metrics = json.loads((job / "metrics.json").read_text())
    metrics.update(changes)
    (job / "metrics.json").write_text(json.dumps(metrics))


def accuracy_job(job: Path, model: str, update_rule: str | None, rms_runs, n_samples=None,
                 first_run: int = 0, config: dict | None = None) -> Path:
    rms_runs = np.asarray(rms_runs, dtype=np.float64)
    if n_samples is None:
        n_samples = list(range(10, 10 * rms_runs.shape[1] + 1, 10))
    return write_job(job, {
        "model": model, "update_rule": update_rule, "task": {"env": "line1d"},
        "n_samples": list(n_samples), "rms_mean": rms_runs.mean(0).tolist(),
        "rms_ci95": [rms_runs.min(0).tolist(), rms_runs.max(0).tolist()],
        "rms_runs": rms_runs.tolist(),
        "config": {"seed": 0, "first_run": first_run, "runs": len(rms_runs), **(config or {})}})


def navigation_job(job: Path, agent: dict, returns, seed: int = 0, first_run: int = 0,
                   runs_kept=None, theta_seed: int = 0, **config) -> Path:
    """A navigation job; its agent has a random Q on a 3 x 3 NGnet over the area. Without
    ``runs_kept`` every run of ``returns`` was kept."""
    returns = np.asarray(returns, dtype=np.float64)
    r = returns.shape[0]
    kept = list(range(r)) if runs_kept is None else list(runs_kept)
    runs = max(kept) + 1 if kept else r
    auc = returns.mean(1)
    cfg = {"seed": seed, "first_run": first_run, "runs": runs, "episodes": returns.shape[1],
           "last_episodes": 20, "reward_sources": agent["reward_sources"], **config}
    write_job(job, {
        "status": "complete", "agent": agent, "task": TASK, "returns": returns.tolist(),
        "lengths": np.full_like(returns, 100).tolist(), "auc_mean": auc.mean(),
        "auc_ci95": [auc.min(), auc.max()], "runs_kept": kept,
        "dropped_runs": [{"run": k, "step": 7, "episode": 1, "tensors": ["theta"]}
                         for k in range(runs) if k not in kept],
        "config": cfg})
    g = torch.linspace(-1, 1, 3)
    centres = torch.stack(torch.meshgrid(g, g, indexing="ij"), -1).reshape(1, 9, 2).repeat(r, 1, 1)
    covariances = (0.3 * torch.eye(2)).expand(r, 9, 2, 2).clone()
    theta = torch.randn(r, 4, 9, generator=torch.Generator().manual_seed(theta_seed))
    torch.save({"theta": theta, "centres": centres, "covariances": covariances},
               job / "final_state.pt")
    return job


def table_rows(out: str, key_cells: int = 1) -> dict:
    """The body rows of the Markdown table in ``out``, by their first ``key_cells`` cells."""
    lines = [line for line in out.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    if key_cells == 1:
        return {row[0]: row[1:] for row in cells}
    return {tuple(row[:key_cells]): row[key_cells:] for row in cells}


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

@pytest.mark.quick
def test_fig2_table_means_and_intervals(tmp_path, capsys):
    multirun = tmp_path / "multirun"
    # Simple: three runs with constant RMS 0.1, 0.2, 0.3. A resample of three runs has mean 0.1
    # with probability 1/27 > 2.5% (and 0.3 likewise), so the interval is [0.1, 0.3] exactly
    accuracy_job(multirun / "0", "simple", None, np.repeat([[0.1], [0.2], [0.3]], 200, axis=1))
    # MixFS: all runs equal -> the interval collapses onto the mean
    accuracy_job(multirun / "1", "mixfs", "two_step", np.full((4, 200), 0.05))
    (multirun / "multirun.yaml").write_text("hydra: {}\n")
    out_png = tmp_path / "fig2.png"
    fig2.main([str(multirun), "--out", str(out_png)])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Simple", "MixFS"]
    assert rows["Simple"][0] == "3" and rows["MixFS"][0] == "4"
    assert rows["Simple"][1:] == ["0.2000 [0.1000, 0.3000]"] * 4
    assert rows["MixFS"][1:] == ["0.0500 [0.0500, 0.0500]"] * 4
    assert out_png.stat().st_size > 10_000
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig2_nearest_n_is_marked(tmp_path, capsys):
    # evaluated at N = 10 .. 200 only, with RMS = 1 / N: N = 500 and 2000 fall back to N = 200
    n = np.arange(10, 201, 10)
    accuracy_job(tmp_path / "m" / "0", "mixfs", "autograd", [1.0 / n, 1.0 / n], n.tolist())
    fig2.main([str(tmp_path / "m"), "--table-only", "--out", str(tmp_path / "no.png")])
    cells = table_rows(capsys.readouterr().out)["MixFS (autograd)"][1:]
    assert parse_cell(cells[0]) == pytest.approx((0.1, 0.1, 0.1))
    assert parse_cell(cells[1]) == pytest.approx((0.01, 0.01, 0.01))
    # the smallest value, 1 / 200 = 0.005, is above 1e-3: four decimals throughout
    assert cells[2] == cells[3] == "0.0050 [0.0050, 0.0050] (N=200)"
    assert not cells[1].endswith(")")
    assert not (tmp_path / "no.png").exists()


def test_jobs_of_one_identity_pool_their_runs(tmp_path, capsys):
    accuracy_job(tmp_path / "a" / "0", "simple", None, np.full((2, 5), 1.0))
    accuracy_job(tmp_path / "b" / "0", "simple", None, np.full((3, 5), 2.0), first_run=2)
    fig2.main([str(tmp_path / "a"), str(tmp_path / "b"), "--table-only"])
    row = table_rows(capsys.readouterr().out)["Simple"]
    assert row[0] == "5"
    # five runs 1, 1, 2, 2, 2: mean 1.6; a resample's mean is 1 + k / 5 with k ~ Bin(5, 0.6),
    # P(k = 0) = 0.01 < 2.5% <= P(k <= 1) = 0.087 and P(k <= 4) = 0.922 < 97.5%
    assert row[1] == "1.6000 [1.2000, 2.0000]"


def test_a_run_that_two_jobs_hold_is_one_run_their_mean(tmp_path, capsys):
    accuracy_job(tmp_path / "a" / "0", "simple", None, np.full((2, 5), 1.0))
    accuracy_job(tmp_path / "b" / "0", "simple", None, np.full((2, 5), 2.0))  # the same runs
    fig2.main([str(tmp_path / "a"), str(tmp_path / "b"), "--table-only"])
    out = capsys.readouterr().out
    # two runs (seed 0, runs 0 and 1), each the mean of 1 and 2
    row = table_rows(out)["Simple"]
    assert row[0] == "2" and row[1] == "1.5000 [1.5000, 1.5000]"
    assert "- Simple: 2 jobs (a/0; b/0) hold the same 2 runs (seed 0: runs 0 to 1)" in out


# --- Figs. 4 and 5 ---------------------------------------------------------------------------

def test_navigation_table_and_curves(tmp_path, capsys):
    episodes = np.arange(50, dtype=np.float64)
    ramp = np.stack([episodes / 50 + r for r in range(3)])  # run r: e / 50 + r
    navigation_job(tmp_path / "m" / "0", Q0, np.full((5, 50), -0.5))
    navigation_job(tmp_path / "m" / "1", MIXFS, ramp)
    out_png = tmp_path / "fig4.png"
    navigation.main([str(tmp_path / "m"), "--out", str(out_png), "--smooth", "5",
                     "--title", "Fig. 4 (synthetic)"])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Q(0)", "Dyna-MG(MixFS)"]
    # run r's AUC is mean(e / 50) + r = 0.49 + r; its last 20 episodes' mean 39.5 / 50 + r.
    # Three runs: the interval runs from the smallest to the largest run (see the Fig. 2 test)
    assert rows["Dyna-MG(MixFS)"] == ["3", "50", "1.4900", "[0.4900, 2.4900]",
                                      "1.7900", "[0.7900, 2.7900]"]
    assert rows["Q(0)"] == ["5", "50", "-0.5000", "[-0.5000, -0.5000]",
                            "-0.5000", "[-0.5000, -0.5000]"]
    assert out_png.stat().st_size > 10_000


@pytest.mark.quick
def test_navigation_recomputes_rather_than_trusting_stored_numbers(tmp_path, capsys):
    job = navigation_job(tmp_path / "m" / "0", SIMPLE, np.full((2, 30), 0.25))
    edit_metrics(job, auc_mean=99.0, auc_ci95=[98.0, 100.0])
    navigation.main([str(tmp_path / "m"), "--table-only"])
    assert table_rows(capsys.readouterr().out)["Dyna-MG(Simple)"][2] == "0.2500"


def test_the_last_episodes_window_is_the_jobs_and_last_overrides_it(tmp_path, capsys):
    returns = np.tile(np.arange(1.0, 31.0), (2, 1))  # episode e returns e, in both runs
    navigation_job(tmp_path / "m" / "0", SIMPLE, returns, last_episodes=5)
    navigation.main([str(tmp_path / "m"), "--table-only"])
    header, _, row = capsys.readouterr().out.splitlines()
    assert "last 5 mean" in header
    assert row.split("|")[6].strip() == "28.0000"  # (26 + ... + 30) / 5
    navigation.main([str(tmp_path / "m"), "--table-only", "--last", "10"])
    header, _, row = capsys.readouterr().out.splitlines()
    assert "last 10 mean" in header
    assert row.split("|")[6].strip() == "25.5000"  # (21 + ... + 30) / 10
    navigation.main([str(tmp_path / "m"), "--table-only", "--last", "50"])
    header, _, row = capsys.readouterr().out.splitlines()
    assert "last 50 mean" in header
    assert row.split("|")[6].strip() == "15.5000 (last 30)"  # fewer episodes: all 30 of them


def test_jobs_that_disagree_on_the_window_are_an_error(tmp_path, capsys):
    navigation_job(tmp_path / "m" / "0", SIMPLE, np.zeros((2, 30)), last_episodes=5)
    navigation_job(tmp_path / "m" / "1", MIXFS, np.zeros((2, 30)), last_episodes=10)
    with pytest.raises(SystemExit) as exit_info:
        navigation.main([str(tmp_path / "m"), "--table-only"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "disagree on config.last_episodes" in err and "--last N" in err
    navigation.main([str(tmp_path / "m"), "--table-only", "--last", "3"])
    assert "last 3 mean" in capsys.readouterr().out


def test_a_window_shorter_than_the_runs_is_marked(tmp_path, capsys):
    returns = np.tile(np.arange(1.0, 11.0), (2, 1))
    navigation_job(tmp_path / "m" / "0", SIMPLE, returns)  # 10 episodes, the window is 20
    navigation.main([str(tmp_path / "m"), "--table-only"])
    assert table_rows(capsys.readouterr().out)["Dyna-MG(Simple)"][4] == "5.5000 (last 10)"


def test_moving_average():
    x = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 2.0, 2.0, 2.0, 2.0]])
    smooth = summaries.moving_average(x, 2)
    assert smooth == pytest.approx(np.array([[1.0, 1.5, 2.5, 3.5, 4.5], [2.0] * 5]))
    assert summaries.moving_average(x, 0) is x


def test_reward_sources_are_their_own_agent(tmp_path):
    navigation_job(tmp_path / "fig4" / "0", MIXFS, np.zeros((2, 10)))
    navigation_job(tmp_path / "fig5" / "0", sources(MIXFS), np.ones((2, 10)))
    agents = sweeps.group_agents(sweeps.load([tmp_path / "fig5", tmp_path / "fig4"],
                                             sweeps.NAVIGATION))
    assert [a.label for a in agents] == ["Dyna-MG(MixFS)", "Dyna-MG(MixFS) + reward sources"]
    styles = [style.agent_style(a.identity) for a in agents]
    assert styles[0] == {"color": "tab:red", "linestyle": "-"}
    assert styles[1] == {"color": "tab:red", "linestyle": "--"}


def test_colours_follow_the_model():
    colour = {name: style.agent_style(identity)["color"] for name, identity in {
        "Q(0)": Q0, "Simple": {"model": "simple", "update_rule": None},
        "Dyna-MG(Simple)": SIMPLE, "MixFS": {"model": "mixfs", "update_rule": "two_step"},
        "Dyna-MG(MixFS)": MIXFS, "MixFS (autograd)": {"model": "mixfs", "update_rule": "autograd"},
        "Dyna-MG(MixFS, autograd)": AUTOGRAD}.items()}
    assert colour["Simple"] == colour["Dyna-MG(Simple)"]
    assert colour["MixFS"] == colour["Dyna-MG(MixFS)"]
    assert colour["MixFS (autograd)"] == colour["Dyna-MG(MixFS, autograd)"]
    assert len({colour["Q(0)"], colour["Simple"], colour["MixFS"], colour["MixFS (autograd)"]}) == 4
    # a model the project does not know still gets a colour, the same every time
    other = {"planner": "dyna_mg", "model": "linear", "update_rule": None}
    assert style.agent_style(other) == style.agent_style(dict(other))


@pytest.mark.quick
def test_identity_comes_from_the_fields_never_from_a_label(tmp_path, capsys):
    """A job whose fields say MixFS/autograd is grouped, ordered and coloured as such, whatever
    a stray label says; and two jobs with the same label but different fields stay apart."""
    first = navigation_job(tmp_path / "m" / "0", AUTOGRAD, np.full((2, 10), 0.5))
    edit_metrics(first, label="Q(0)")
    second = navigation_job(tmp_path / "m" / "1", Q0, np.full((2, 10), -0.5), seed=1)
    edit_metrics(second, label="Q(0)")
    navigation_job(tmp_path / "m" / "2", MIXFS, np.zeros((2, 10)), seed=2)
    agents = sweeps.group_agents(sweeps.load([tmp_path / "m"], sweeps.NAVIGATION))
    # an old metrics.json's classes are unknown: None, for every agent alike
    unknown = {f"{part}_{name}": None for part in ("planner", "model")
               for name in ("class", "source")}
    assert [a.identity for a in agents] == [{**i, **unknown} for i in (Q0, MIXFS, AUTOGRAD)]
    assert style.agent_style(agents[2].identity)["color"] == "tab:purple"
    assert style.agent_style(agents[0].identity)["color"] == "0.45"
    navigation.main([str(tmp_path / "m"), "--table-only"])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Q(0)", "Dyna-MG(MixFS)", "Dyna-MG(MixFS, autograd)"]
    assert rows["Dyna-MG(MixFS, autograd)"][2] == "0.5000"
    assert rows["Q(0)"][2] == "-0.5000"


def test_the_rows_keep_the_papers_order():
    identities = [sources(AUTOGRAD), AUTOGRAD, sources(MIXFS), SIMPLE, MIXFS, Q0,
                  sources(SIMPLE)]
    assert [label(i) for i in sorted(identities, key=style.order)] == [
        "Q(0)", "Dyna-MG(Simple)", "Dyna-MG(Simple) + reward sources", "Dyna-MG(MixFS)",
        "Dyna-MG(MixFS) + reward sources", "Dyna-MG(MixFS, autograd)",
        "Dyna-MG(MixFS, autograd) + reward sources"]


# the agents of a comparison of search control (Dyna-Random) and of MixFS3
MIXFS3 = {**MIXFS, "model": "mixfs3"}
MIXFS3_AUTOGRAD = {**MIXFS3, "update_rule": "autograd"}
RANDOM_SIMPLE = {**SIMPLE, "planner": "dyna_random"}
RANDOM_MIXFS = {**MIXFS, "planner": "dyna_random"}


def test_labels_of_dyna_random_and_mixfs3():
    assert [label(i) for i in (RANDOM_SIMPLE, RANDOM_MIXFS, MIXFS3, MIXFS3_AUTOGRAD,
                                     sources(RANDOM_MIXFS))] == [
        "Dyna-Random(Simple)", "Dyna-Random(MixFS)", "Dyna-MG(MixFS3)",
        "Dyna-MG(MixFS3, autograd)", "Dyna-Random(MixFS) + reward sources"]
    # an accuracy job's model
    assert label({"model": "mixfs3", "update_rule": "two_step"}) == "MixFS3"
    assert label({"model": "mixfs3", "update_rule": "autograd"}) == "MixFS3 (autograd)"


def test_the_models_colour_and_the_planners_line_tell_every_agent_apart():
    plain = [Q0, SIMPLE, MIXFS, MIXFS3, RANDOM_SIMPLE, RANDOM_MIXFS]
    agents = plain + [sources(i) for i in plain[1:]]
    looks = [tuple(style.agent_style(i).values()) for i in agents]
    assert len(set(looks)) == len(agents)
    # what the figures drew before keeps its look
    assert {label(i): style.agent_style(i) for i in (Q0, SIMPLE, sources(MIXFS))} == {
        "Q(0)": {"color": "0.45", "linestyle": "-"},
        "Dyna-MG(Simple)": {"color": "tab:blue", "linestyle": "-"},
        "Dyna-MG(MixFS) + reward sources": {"color": "tab:red", "linestyle": "--"}}
    # the model keeps fixing the colour, whichever planner; Dyna-Random dots the line, and
    # reward sources still dash it
    for dyna_mg, random in ((SIMPLE, RANDOM_SIMPLE), (MIXFS, RANDOM_MIXFS)):
        assert style.agent_style(random)["color"] == style.agent_style(dyna_mg)["color"]
        assert style.agent_style(random)["linestyle"] == ":"
        assert style.agent_style(sources(random))["linestyle"] == "-."
    colours = {style.agent_style(i)["color"] for i in (Q0, SIMPLE, MIXFS, AUTOGRAD)}
    for model in (MIXFS3, MIXFS3_AUTOGRAD):  # colours of their own, the same with any planner
        assert style.agent_style(model)["color"] not in colours
        colours.add(style.agent_style(model)["color"])
        assert (style.agent_style({"model": model["model"], "update_rule": model["update_rule"]})
                == style.agent_style(model))
    # a model the project does not know never takes a known model's colour
    assert style.agent_style({**SIMPLE, "model": "linear"})["color"] not in colours


def test_a_class_of_ones_own_never_looks_like_the_package_agent_it_derives_from(tmp_path):
    """A subclass of MixFS outside the package (``my_models.ClipMixFS``) is another agent: a
    colour of its own, none of the package's models', the same every time; the package's
    MixFS keeps its red."""
    code = {"planner_class": "mixfs_torch.agent.dyna_mg.DynaMG", "planner_source": None,
            "planner_file": None}
    package = {**MIXFS, **code, "model_class": "mixfs_torch.models.mixfs.MixFS",
               "model_source": None, "model_file": None}
    clip = {**package, "model_class": "my_models.ClipMixFS", "model_source": "d5da3110",
            "model_file": "/elsewhere/my_models.py"}
    navigation_job(tmp_path / "m" / "0", package, np.zeros((2, 5)))
    navigation_job(tmp_path / "m" / "1", clip, np.zeros((2, 5)))
    looks = {a.label: a.look for a in sweeps.group_agents(sweeps.load([tmp_path / "m"]))}
    assert looks["Dyna-MG(MixFS)"] == {"color": "tab:red", "linestyle": "-"}
    assert looks["Dyna-MG(ClipMixFS)"] != looks["Dyna-MG(MixFS)"]
    known = {style.agent_style(i)["color"] for i in (Q0, SIMPLE, MIXFS, AUTOGRAD, MIXFS3,
                                                      MIXFS3_AUTOGRAD)}
    assert looks["Dyna-MG(ClipMixFS)"]["color"] not in known
    assert style.agent_style(dict(clip)) == looks["Dyna-MG(ClipMixFS)"]  # stable
    # a planner of one's own too: the model's colour would hide that it is another agent
    planner = {**package, "planner_class": "my_planners.MyDynaMG", "planner_source": "0b1c"}
    assert style.agent_style(planner)["color"] not in known


def test_no_two_curves_of_a_figure_look_the_same():
    """Two classes of one's own whose colours happen to meet: the second curve of the figure
    takes another colour; the first, and the package's agents, keep theirs."""
    clip = {**MIXFS, "model_class": "my_models.ClipMixFS", "model_source": "0"}
    meets = next({**clip, "model_source": str(k)} for k in range(1, 1000)
                 if style.agent_style({**clip, "model_source": str(k)})
                 == style.agent_style(clip))
    curves = [{"agent": types.SimpleNamespace(look=style.agent_style(i))}
              for i in (MIXFS, clip, meets)]
    looks = style.looks(curves)
    assert looks[:2] == [style.agent_style(MIXFS), style.agent_style(clip)]
    assert len({tuple(look.values()) for look in looks}) == 3
    assert style.looks(curves[:1] * 2)[1] != style.agent_style(MIXFS)  # one agent drawn twice


def test_the_rows_order_planner_then_model_then_reward_sources():
    expected = [Q0, SIMPLE, sources(SIMPLE), MIXFS, sources(MIXFS), AUTOGRAD, MIXFS3,
                sources(MIXFS3), MIXFS3_AUTOGRAD, RANDOM_SIMPLE, sources(RANDOM_SIMPLE),
                RANDOM_MIXFS, sources(RANDOM_MIXFS)]
    shuffled = [expected[k] for k in np.random.default_rng(0).permutation(len(expected))]
    assert ([label(i) for i in sorted(shuffled, key=style.order)]
            == [label(i) for i in expected])
    models = [{"model": m, "update_rule": r} for m, r in (
        ("simple", None), ("mixfs", "two_step"), ("mixfs", "autograd"), ("mixfs3", "two_step"),
        ("mixfs3", "autograd"))]
    assert sorted(reversed(models), key=style.order) == models


def test_maze_figure_with_a_stand_in_environment(tmp_path):
    for i, agent in enumerate([Q0, SIMPLE, MIXFS]):
        navigation_job(tmp_path / "m" / str(i), agent, np.zeros((2, 10)), theta_seed=i)
    curves = navigation.learning_curves(
        sweeps.group_agents(sweeps.load([tmp_path / "m"], sweeps.NAVIGATION)), last=20)
    out_png = tmp_path / "maze.png"
    navigation.plot_values(navigation.value_panels(curves), out_png, "synthetic", grid=41,
                           env_factory=StandInMaze)
    assert out_png.stat().st_size > 10_000

    job = curves[0]["agent"].jobs[0]
    theta, features = navigation.load_final_state(job)
    # theta = 1 for "right" only: the greedy path goes right from the start into the goal
    theta = torch.zeros_like(theta)
    theta[3] = 1.0
    trajectory = drawing.greedy_trajectory(theta, features, job.metrics["task"], StandInMaze)
    path, how = trajectory.states, trajectory.how
    assert path[0] == pytest.approx(TASK["start"])
    # x1: -0.8 + 0.3 k reaches 0.7, within 0.15 of the goal at 0.75, after k = 5 actions
    assert path[-1][0] == pytest.approx(0.7, abs=1e-6) and how == "reached the goal in 5 actions"
    assert len(path) == 6


def test_maze_figure_with_the_reference_environment(tmp_path):
    navigation_job(tmp_path / "m" / "0", MIXFS, np.zeros((1, 5)))
    out_png = tmp_path / "maze.png"
    navigation.main([str(tmp_path / "m"), "--out", str(tmp_path / "fig.png"),
                     "--maze", str(out_png)])
    assert out_png.stat().st_size > 10_000


def test_maze_figure_needs_a_task_with_a_value_figure(tmp_path, capsys):
    job = navigation_job(tmp_path / "m" / "0", MIXFS, np.zeros((1, 5)))
    edit_metrics(job, task={"env": "line1d"})
    with pytest.raises(SystemExit):
        navigation.main([str(tmp_path / "m"), "--out", str(tmp_path / "fig.png"),
                         "--maze", str(tmp_path / "maze.png")])
    assert "the task is 'line1d'; the value figure draws 'maze2d', 'mountain_car' and 'gym' " \
           "tasks" in capsys.readouterr().err
    assert not (tmp_path / "fig.png").exists()  # it fails before anything is drawn


# --- errors ------------------------------------------------------------------------------------

def test_a_directory_without_metrics_is_an_error(tmp_path, capsys):
    (tmp_path / "m" / "0").mkdir(parents=True)
    with pytest.raises(SystemExit) as exit_info:
        fig2.main([str(tmp_path / "m")])
    assert exit_info.value.code == 2
    # one line: what the folder lacks
    (line,) = capsys.readouterr().err.splitlines()
    assert "m: no job or sweep in it: no metrics.json, .hydra/ or multirun.yaml" in line
    with pytest.raises(sweeps.SweepError, match="not a directory"):
        sweeps.load([tmp_path / "missing"], sweeps.ACCURACY)


def test_unfinished_jobs_are_skipped_with_a_warning(tmp_path, caplog):
    accuracy_job(tmp_path / "m" / "0", "simple", None, np.ones((2, 3)))
    (tmp_path / "m" / "1").mkdir()
    with caplog.at_level(logging.WARNING):
        sweep = sweeps.load([tmp_path / "m"], sweeps.ACCURACY)
    assert [j.path.name for j in sweep.complete()] == ["0"]
    assert [j.status for j in sweep.jobs] == ["complete", "unfinished"]
    assert "1: unfinished: no metrics.json" in caplog.text


def test_mixed_or_wrong_kind_of_jobs_is_an_error(tmp_path, capsys):
    accuracy_job(tmp_path / "m" / "0", "simple", None, np.ones((2, 3)))
    navigation_job(tmp_path / "m" / "1", Q0, np.zeros((2, 3)))
    with pytest.raises(sweeps.SweepError, match="mixed"):
        sweeps.load([tmp_path / "m"], sweeps.ACCURACY)
    navigation_job(tmp_path / "nav" / "0", Q0, np.zeros((2, 3)))
    with pytest.raises(SystemExit):
        fig2.main([str(tmp_path / "nav")])
    # names the verb that reads them (the entry point's, or its module's alias)
    assert re.search(r"python -m mixfs_torch\.analysis[ .]navigation", capsys.readouterr().err)


@pytest.mark.parametrize("kind", ["navigation", "accuracy"])
def test_an_old_metrics_json_is_a_clear_error(tmp_path, capsys, kind):
    """Before identity fields, a job said what it was in a display label only."""
    if kind == "navigation":
        job = write_job(tmp_path / "m" / "0", {
            "label": "Dyna-MG(MixFS)", "returns": [[0.0, 1.0]], "maze": TASK,
            "config": {"seed": 0, "first_run": 0, "runs": 1}})
        main = navigation.main
    else:
        job = write_job(tmp_path / "m" / "0", {
            "label": "MixFS", "n_samples": [10, 20], "rms_runs": [[0.2, 0.1]],
            "config": {"seed": 0, "first_run": 0, "runs": 1}})
        main = fig2.main
    with pytest.raises(SystemExit) as exit_info:
        main([str(tmp_path / "m"), "--table-only"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert str(job / "metrics.json") in err
    assert ("no 'agent'" if kind == "navigation" else "no 'model'") in err
    assert "run the job again" in err


def test_ragged_returns_are_an_error(tmp_path):
    """A complete job whose runs have done different numbers of episodes cannot be read: it is
    ``unreadable``, with why, and where it is the only job nothing can be read."""
    job = navigation_job(tmp_path / "m" / "0", Q0, np.zeros((2, 2)))
    edit_metrics(job, returns=[[0.0, 1.0], [0.0]])
    (found,) = data.read(tmp_path / "m").jobs
    assert found.status == "unreadable" and "returns are ragged (1 to 2 episodes)" in found.reason
    with pytest.raises(sweeps.SweepError, match="ragged"):
        sweeps.load([tmp_path / "m"], sweeps.NAVIGATION)


@pytest.mark.parametrize("tool", [fig2, navigation, paired])
def test_help(tool, capsys):
    with pytest.raises(SystemExit) as exit_info:
        tool.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    verb = {v: k for k, v in cli.VERBS.items()}[tool.__name__.rsplit(".", 1)[-1]]
    assert "MULTIRUN_DIR" in out and f"python -m mixfs_torch.analysis {verb}" in out


def test_pooling_jobs_with_different_configs_warns(tmp_path, caplog):
    for i, alpha in enumerate([0.1, 0.1, 0.2]):
        accuracy_job(tmp_path / "m" / str(i), "mixfs", "two_step", np.ones((1, 3)),
                     first_run=i, config={"model": {"alpha": alpha}})
    with caplog.at_level(logging.WARNING):
        agents = sweeps.group_agents(sweeps.load([tmp_path / "m"], sweeps.ACCURACY))
    assert len(agents) == 1 and len(agents[0].jobs) == 3
    assert "differ in model.alpha," in caplog.text and "first_run" not in caplog.text


def test_fig4_and_fig5_together(tmp_path, capsys):
    """Q(0) is one agent (its Fig. 5 job repeats Fig. 4's runs); the Dyna agents are two each."""
    for fig, with_sources in (("fig4", False), ("fig5", True)):
        for i, agent in enumerate([Q0, MIXFS]):
            # Q(0) has no reward model: its identity says no reward sources, whatever the config,
            # and its Fig. 5 runs are its Fig. 4 runs
            identity = sources(agent) if with_sources and agent is MIXFS else agent
            navigation_job(tmp_path / fig / str(i), identity,
                           np.full((2, 10), float(with_sources and agent is MIXFS)),
                           reward_sources=with_sources)
    navigation.main([str(tmp_path / "fig4"), str(tmp_path / "fig5"), "--table-only"])
    out = capsys.readouterr().out
    rows = table_rows(out)
    assert list(rows) == ["Q(0)", "Dyna-MG(MixFS)", "Dyna-MG(MixFS) + reward sources"]
    assert rows["Q(0)"][0] == "2" and rows["Q(0)"][2] == "0.0000"  # its two runs, each once
    assert rows["Dyna-MG(MixFS) + reward sources"][2] == "1.0000"
    assert "- Q(0): 2 jobs (fig4/0; fig5/0) hold the same 2 runs (seed 0: runs 0 to 1)" in out


# --- pairing -----------------------------------------------------------------------------------

def test_pair_runs_pairs_two_sweeps_by_seed_and_run_index(tmp_path):
    """The second sweep dropped run 1 and holds its runs in two jobs, runs 2-3 first."""
    returns = np.arange(4.0)[:, None] + np.zeros((4, 3))  # run r returns r
    navigation_job(tmp_path / "a" / "0", MIXFS, returns)
    navigation_job(tmp_path / "b" / "0", sources(MIXFS), 10 + returns[2:], first_run=2)
    navigation_job(tmp_path / "b" / "1", sources(MIXFS), 10 + returns[[0]], runs_kept=[0],
                   runs=2)
    (first,) = sweeps.group_agents(sweeps.load([tmp_path / "a"], sweeps.NAVIGATION))
    (second,) = sweeps.group_agents(sweeps.load([tmp_path / "b"], sweeps.NAVIGATION))
    assert second.run_ids("returns") == [(0, 0), (0, 2), (0, 3)]  # sorted, whatever the jobs
    i, j = sweeps.pair_runs(first, second, "returns", "test")
    # first's rows are runs 0..3; second's rows are runs 0, 2, 3; run 1 has no partner
    assert i.tolist() == [0, 2, 3] and j.tolist() == [0, 1, 2]
    a, b = first.stack("returns"), second.stack("returns")
    assert (b[j] - a[i]).tolist() == [[10.0] * 3] * 3


def test_a_job_that_does_not_say_which_runs_it_holds_is_an_error(tmp_path, capsys):
    job = navigation_job(tmp_path / "a" / "0", MIXFS, np.zeros((2, 3)))
    edit_metrics(job, config={"last_episodes": 20})
    with pytest.raises(SystemExit):
        navigation.main([str(tmp_path / "a"), "--table-only"])
    assert f"{job / 'metrics.json'}: no config.seed" in capsys.readouterr().err


# --- compare -----------------------------------------------------------------------------------

def test_first_goal_is_the_first_positive_return_and_one_past_the_end_if_none():
    returns = np.array([[-0.5, -0.3, 0.97, 0.98],
                        [0.99, -0.5, -0.5, -0.5],
                        [-0.5, -0.5, -0.5, -0.3]])
    assert compare.first_goal(returns).tolist() == [3, 1, 5]


def test_passes_is_the_end_of_the_first_window_whose_mean_exceeds_the_level():
    # mean over runs: 0, 0, 1, 1, 1; windows of 2: 0, 0.5, 1, 1 -> first above 0.6 ends at 4
    returns = np.array([[0.0, 0.0, 1.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0, 1.0]])
    assert compare.passes(returns, 0.6, window=2) == 4
    assert compare.passes(returns, 1.5, window=2) is None


def test_compare_pairs_runs_of_the_same_agent(tmp_path, capsys):
    navigation_job(tmp_path / "a" / "0", MIXFS, [[0.0, 0.0], [0.0, 1.0]])
    navigation_job(tmp_path / "b" / "0", sources(MIXFS), [[1.0, 1.0], [0.0, 1.0]])
    compare.main([str(tmp_path / "a"), str(tmp_path / "b")])
    rows = table_rows(capsys.readouterr().out)
    # run 0 improves by 1.0, run 1 by 0: mean difference 0.5; a resample of the two has mean 0,
    # 0.5 or 1 (each end with probability 1/4), so the interval is [0, 1]. First goals: never
    # (3, one past the end) and 2, median 2.5; then 1 and 2, median 1.5. Two episodes are
    # shorter than one window of 10: no moving average passes
    assert rows == {"Dyna-MG(MixFS)": ["2", "0.5000 [0.0000, 1.0000]", "1/2", "2.5 / 1.5",
                                       "None / None"]}


def test_compare_pairs_a_dropped_run_by_its_run_index(tmp_path, capsys):
    """Fig. 5 dropped run 1: its runs 0 and 2 pair with Fig. 4's runs 0 and 2, not 0 and 1."""
    fig4 = np.array([[0.0] * 12, [0.5] * 12, [0.2] * 12])  # AUCs 0, 0.5, 0.2
    navigation_job(tmp_path / "a" / "0", SIMPLE, fig4)
    navigation_job(tmp_path / "b" / "0", sources(SIMPLE), [[0.3] * 12, [0.2] * 12],
                   runs_kept=[0, 2])
    compare.main([str(tmp_path / "a"), str(tmp_path / "b"), "--level", "0.15"])
    (row,) = table_rows(capsys.readouterr().out).values()
    # differences: run 0: 0.3 - 0 = 0.3, run 2: 0.2 - 0.2 = 0 (by position, run 1 would give
    # 0.2 - 0.5 = -0.3); mean 0.15, interval [0, 0.3] (two pairs)
    assert row[:3] == ["2 (of 3 / 2)", "0.1500 [0.0000, 0.3000]", "1/2"]
    # over the paired runs only: Fig. 4's first goals never (13) and 1, median 7 (all three runs
    # would give 1); its mean return 0.1 never passes 0.15 (all three: 0.233 would), Fig. 5's
    # 0.25 does at the end of the first window of 10
    assert row[3:] == ["7 / 1", "None / 10"]


def test_compare_rows_follow_the_papers_order_and_q0_pairs_with_itself(tmp_path, capsys):
    for fig in ("a", "b"):
        with_sources = fig == "b"
        for i, agent in enumerate([MIXFS, Q0, SIMPLE]):
            identity = sources(agent) if with_sources and agent is not Q0 else agent
            navigation_job(tmp_path / fig / str(i), identity, np.full((2, 12), -0.5))
    compare.main([str(tmp_path / "a"), str(tmp_path / "b")])
    rows = table_rows(capsys.readouterr().out)
    assert list(rows) == ["Q(0)", "Dyna-MG(Simple)", "Dyna-MG(MixFS)"]
    assert rows["Q(0)"][:3] == ["2", "0.0000 [0.0000, 0.0000]", "0/2"]
    assert rows["Q(0)"][3] == "13 / 13"  # never reached the goal: one past the 12 episodes


# --- the update-rule ablation ------------------------------------------------------------------

N = [10, 50, 100, 500, 2000]
EPISODES = 40
R = 4
D = np.array([-0.01, -0.02, -0.03, 0.02])  # autograd's run r is the two-step run r plus D[r]
RMS = np.array([[0.3, 0.2, 0.1, 0.05, 0.02]]) * (1 + 0.1 * np.arange(R)[:, None])  # [R, N]
GAIN = 0.05 * (np.arange(R) + 1)  # autograd's extra return per episode, last 20 episodes


def ablation_returns(base: float) -> np.ndarray:
    """``[R, EPISODES]``: run r returns ``base + 0.1 r`` in the first half, ``+ 0.2`` after."""
    half = np.r_[np.zeros(EPISODES // 2), np.full(EPISODES // 2, 0.2)]
    return base + 0.1 * np.arange(R)[:, None] + half


@pytest.fixture
def ablation_sweeps(tmp_path) -> tuple[Path, Path]:
    acc, nav = tmp_path / "accuracy", tmp_path / "navigate"
    accuracy_job(acc / "model=mixfs" / "seed=0", "mixfs", "two_step", RMS, N)
    # autograd's runs come in two jobs, in the order 2, 3, 0, 1: pairing must follow the run
    # index, not the position
    auto = RMS + D[:, None]
    accuracy_job(acc / "first_run=2,model=mixfs_autograd" / "seed=0", "mixfs", "autograd",
                 auto[2:], N, first_run=2)
    accuracy_job(acc / "model=mixfs_autograd" / "seed=0", "mixfs", "autograd", auto[:2], N)
    (acc / "multirun.yaml").write_text("hydra: {}\n")
    for with_sources in (False, True):
        base = 0.5 if with_sources else -0.5
        two_step = ablation_returns(base)
        autograd = two_step.copy()
        autograd[:, -20:] += GAIN[:, None]
        two_step_agent, autograd_agent = ((sources(a) if with_sources else a)
                                          for a in (MIXFS, AUTOGRAD))
        navigation_job(nav / f"model=mixfs,reward_sources={with_sources}" / "seed=0",
                       two_step_agent, two_step)
        navigation_job(nav / f"model=mixfs_autograd,reward_sources={with_sources}" / "seed=0",
                       autograd_agent, autograd)
    return acc, nav


@pytest.mark.quick
def test_ablation_table_means_and_paired_differences(ablation_sweeps, tmp_path, capsys):
    out_png = tmp_path / "docs" / "ablation.png"
    ablation.main([str(ablation_sweeps[0]), str(ablation_sweeps[1]), "--out", str(out_png)])
    rows = table_rows(capsys.readouterr().out, key_cells=2)
    assert len(rows) == 4 + 2 * 2

    for n in (10, 100, 500, 2000):
        k = N.index(n)
        runs, two_step, autograd, pairs, diff, better = rows[("Fig. 2 (1-D)",
                                                              f"RMS at N_smp1 = {n}")]
        assert (runs, pairs) == ("4 / 4", "4")
        assert parse_cell(two_step)[0] == pytest.approx(RMS[:, k].mean(), abs=1e-4)
        assert parse_cell(autograd)[0] == pytest.approx((RMS[:, k] + D).mean(), abs=1e-4)
        # the pairs' differences are D whatever n: mean -0.01 (by position it would be 0), and
        # a resample of four has mean D.min() or D.max() with probability 1/256 < 2.5% each
        mean, lo, hi = parse_cell(diff)
        assert mean == pytest.approx(D.mean(), abs=1e-4)
        assert D.min() < lo < mean < hi < D.max()
        assert better == "3/4"  # autograd's RMS is lower in runs 0, 1, 2

    for task, base in (("Fig. 4 (maze)", -0.5), ("Fig. 5 (maze, reward sources)", 0.5)):
        two_step = ablation_returns(base)
        auc = rows[(task, "AUC (mean return, all episodes)")]
        last = rows[(task, "mean return, last 20 episodes")]
        assert auc[0] == last[0] == "4 / 4"
        assert parse_cell(auc[1])[0] == pytest.approx(two_step.mean(), abs=1e-4)
        assert parse_cell(auc[2])[0] == pytest.approx(two_step.mean() + GAIN.mean() / 2,
                                                      abs=1e-4)
        assert parse_cell(auc[4])[0] == pytest.approx(GAIN.mean() / 2, abs=1e-4)
        assert parse_cell(last[1])[0] == pytest.approx(two_step[:, -20:].mean(), abs=1e-4)
        mean, lo, hi = parse_cell(last[4])
        assert mean == pytest.approx(GAIN.mean(), abs=1e-4)
        assert GAIN.min() < lo < mean < hi < GAIN.max()
        assert auc[5] == last[5] == "4/4"
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out_png.stat().st_size > 30_000


def test_ablation_equal_runs_give_a_zero_difference_and_ties(ablation_sweeps, capsys):
    acc, nav = ablation_sweeps
    for job in ("first_run=2,model=mixfs_autograd", "model=mixfs_autograd"):
        shutil.rmtree(acc / job)
    accuracy_job(acc / "model=mixfs_autograd" / "seed=0", "mixfs", "autograd", RMS, N)
    ablation.main([str(acc), str(nav), "--table-only"])
    row = table_rows(capsys.readouterr().out, key_cells=2)[("Fig. 2 (1-D)", "RMS at N_smp1 = 10")]
    assert parse_cell(row[4]) == (0.0, 0.0, 0.0)
    assert row[5] == "0/4 (4 ties)"


def test_ablation_swapped_or_incomplete_sweeps_are_clear_errors(ablation_sweeps, capsys):
    acc, nav = ablation_sweeps
    with pytest.raises(SystemExit):
        ablation.main([str(nav), str(acc), "--table-only"])
    assert "holds navigation jobs, not accuracy jobs" in capsys.readouterr().err
    for model in ("mixfs", "mixfs_autograd"):
        shutil.rmtree(nav / f"model={model},reward_sources=True")
    with pytest.raises(SystemExit):
        ablation.main([str(acc), str(nav), "--table-only"])
    assert "reward_sources=false,true" in capsys.readouterr().err
    shutil.rmtree(nav / "model=mixfs_autograd,reward_sources=False")
    with pytest.raises(SystemExit):
        ablation.main([str(acc), str(nav), "--table-only"])
    assert "no MixFS agent with the autograd rule" in capsys.readouterr().err


def test_ablation_dropped_runs_pair_by_their_run_index(ablation_sweeps, capsys):
    """A job that dropped run 1 (on_nonfinite=drop) lists the others under runs_kept."""
    acc, nav = ablation_sweeps
    job = nav / "model=mixfs_autograd,reward_sources=False"
    shutil.rmtree(job)
    autograd = ablation_returns(-0.5)
    autograd[:, -20:] += GAIN[:, None]
    kept = [0, 2, 3]
    navigation_job(job / "seed=0", AUTOGRAD, autograd[kept], runs_kept=kept)
    ablation.main([str(acc), str(nav), "--table-only"])
    row = table_rows(capsys.readouterr().out, key_cells=2)[
        ("Fig. 4 (maze)", "mean return, last 20 episodes")]
    assert (row[0], row[3]) == ("4 / 3", "3")
    assert parse_cell(row[4])[0] == pytest.approx(GAIN[kept].mean(), abs=1e-4)


def test_ablation_reads_the_rule_from_the_fields(ablation_sweeps, capsys):
    """The accuracy jobs' stray labels say the opposite rule; the fields decide."""
    acc, nav = ablation_sweeps
    edit_metrics(acc / "model=mixfs" / "seed=0", label="MixFS (autograd)")
    for job in ("first_run=2,model=mixfs_autograd", "model=mixfs_autograd"):
        edit_metrics(acc / job / "seed=0", label="MixFS")
    ablation.main([str(acc), str(nav), "--table-only"])
    row = table_rows(capsys.readouterr().out, key_cells=2)[("Fig. 2 (1-D)", "RMS at N_smp1 = 10")]
    assert parse_cell(row[1])[0] == pytest.approx(RMS[:, 0].mean(), abs=1e-4)
    assert parse_cell(row[4])[0] == pytest.approx(D.mean(), abs=1e-4)
