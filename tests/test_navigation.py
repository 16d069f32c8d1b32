"""Figs. 4 and 5's experiment (section 5): the config, the job, the app, learning."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import helpers
import numpy as np
import pytest
import torch
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from mixfs_torch import kernels
from mixfs_torch.agent import DynaMG, PlanOrder
from mixfs_torch.config import ConfigError
from mixfs_torch.envs.maze2d import MAPS
from mixfs_torch.experiments.control import train
from mixfs_torch.identity import label
from mixfs_torch.models import MixFS, SimpleDynamics, UpdateRule
from mixfs_torch.provenance import without_provenance

F64 = torch.float64
KEYS = {"status", "agent", "task", "returns", "lengths", "auc_mean", "auc_ci95", "runs_kept",
        "dropped_runs", "config"}
GOAL, OUT, COST = 1.0, -0.5, -0.003  # the maze's rewards


def compose_cfg(*overrides: str, runs=2, episodes=2, tensorboard=False):
    """The real navigation config, shrunk where the overrides do not set the key themselves."""
    return helpers.compose("navigate", *overrides, runs=runs, episodes=episodes,
                           tensorboard=tensorboard)


def run_job(cfg, out: Path) -> tuple[dict, dict]:
    """``train`` into ``out`` (made first, as Hydra does); the returned and the written metrics."""
    out.mkdir(parents=True, exist_ok=True)
    returned = train(cfg, output_dir=out)
    return returned, json.loads((out / "metrics.json").read_text())


def identity(agent: dict) -> dict:
    """metrics.json's ``agent`` without ``kernels``, which says the path each part ran
    (``expected_paths``)."""
    return {k: v for k, v in agent.items() if k != "kernels"}


def expected_paths(model, rule, order) -> dict:
    """``agent.kernels`` of a maze job, written out: every part compiled where the kernels
    build (the maze too), except the parts whose twin does not honour a setting (MixFS's
    autograd rule, the planner's parallel and reference orders); the learn is one compiled call
    only where every part is compiled. Q(0) has no reward model, model or planner."""
    built = kernels.load(torch.float64) is not None
    path = "compiled" if built else "torch"
    if model is None:
        return {"features": path, "q": path, "reward": None, "model": None, "planner": None,
                "task": path, "learn": "torch"}
    model_path = "torch" if rule is UpdateRule.autograd else path
    planner_path = path if order == "sequential" else "torch"
    fused = model_path == planner_path == "compiled"
    return {"features": path, "q": path, "reward": path, "model": model_path,
            "planner": planner_path, "task": path, "learn": "compiled" if fused else "torch"}


def final_theta(out: Path) -> torch.Tensor:
    return torch.load(out / "final_state.pt", weights_only=True)["theta"]


def outcome(ret: float, length: int, max_steps: int = 100) -> str:
    """Which end an episode had, from its return and length: every action costs 0.003, the last
    one included, and the goal (+1) or leaving the area (-0.5) is added to the last one."""
    kinds = {"goal": GOAL + COST * length, "out": OUT + COST * length}
    if length == max_steps:
        kinds["truncated"] = COST * length
    found = [k for k, v in kinds.items() if abs(ret - v) < 1e-9]
    assert len(found) == 1, (ret, length)
    return found[0]


# --- every option composes, builds and runs -----------------------------------------------------

# (overrides, label, model class, MixFS update rule, planner order)
OPTIONS = [
    (["agent=q0"], "Q(0)", None, None, None),
    (["agent=dyna_simple"], "Dyna-MG(Simple)", SimpleDynamics, None, "sequential"),
    (["agent=dyna_mixfs"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step, "sequential"),
    (["agent=dyna_mixfs_autograd"], "Dyna-MG(MixFS, autograd)", MixFS, UpdateRule.autograd,
     "sequential"),
    (["planner=none"], "Q(0)", None, None, None),
    (["planner=dyna_mg", "model=simple"], "Dyna-MG(Simple)", SimpleDynamics, None, "sequential"),
    (["model=mixfs"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step, "sequential"),
    (["model=mixfs_autograd"], "Dyna-MG(MixFS, autograd)", MixFS, UpdateRule.autograd,
     "sequential"),
    (["planner.order=parallel"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step, "parallel"),
    (["planner.order=reference"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step, "reference"),
    (["n_plan=0"], "Q(0)", None, None, None),
    (["env=maze2d", "env.map=wall"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step,
     "sequential"),
    (["env.map=open", "agent=dyna_simple"], "Dyna-MG(Simple)", SimpleDynamics, None,
     "sequential"),
    (["env.walls=[[0.0,-0.5,0.0,0.5],[0.3,0.3,0.6,0.3]]"], "Dyna-MG(MixFS)", MixFS,
     UpdateRule.two_step, "sequential"),
    (["experiment=fig4"], "Dyna-MG(MixFS)", MixFS, UpdateRule.two_step, "sequential"),
    (["experiment=fig5"], "Dyna-MG(MixFS) + reward sources", MixFS, UpdateRule.two_step,
     "sequential"),
    (["experiment=fig4", "agent=q0"], "Q(0)", None, None, None),
    (["experiment=fig5", "agent=dyna_simple"], "Dyna-MG(Simple) + reward sources",
     SimpleDynamics, None, "sequential"),
]


@pytest.mark.parametrize("overrides, name, model, rule, order", OPTIONS,
                         ids=[",".join(o[0]) for o in OPTIONS])
def test_every_option_composes_builds_and_runs(tmp_path, overrides, name, model,
                                               rule, order):
    cfg = compose_cfg(*overrides, tensorboard=True)
    agent = helpers.rollout(cfg).agent
    if model is None:
        assert not agent.plans and agent.model is None and agent.reward is None
    else:
        assert type(agent.model) is model and agent.plans
        assert isinstance(agent.planner, DynaMG) and agent.planner.order is PlanOrder(order)
        assert agent.planner.n_plan == 5 and agent.planner.th1 == 0.2 and agent.planner.th2 == 0.3
        if rule is not None:
            assert agent.model.update_rule is rule
    if "experiment=fig5" in overrides:
        assert cfg.reward_sources is True
    elif "experiment=fig4" in overrides:
        assert cfg.reward_sources is False and cfg.env.map == "wall"

    out = tmp_path / "job"
    returned, metrics = run_job(cfg, out)
    assert KEYS <= metrics.keys() and label(metrics["agent"]) == name
    assert returned["agent"] == metrics["agent"]
    # the package's own classes, by their import paths (no file, no digest: mixfs_torch.identity)
    classes = {MixFS: "mixfs_torch.models.mixfs.MixFS",
               SimpleDynamics: "mixfs_torch.models.simple.SimpleDynamics"}
    assert identity(metrics["agent"]) == {
        "planner": "none" if model is None else "dyna_mg",
        "model": None if model is None else model.name,
        "update_rule": None if rule is None else rule.value,
        "reward_sources": model is not None and "experiment=fig5" in overrides,
        "planner_class": None if model is None else "mixfs_torch.agent.dyna_mg.DynaMG",
        "planner_source": None, "planner_file": None,
        "model_class": classes.get(model), "model_source": None, "model_file": None}
    assert metrics["agent"]["kernels"] == expected_paths(model, rule, order)
    assert metrics["task"]["env"] == "maze2d" and metrics["task"]["map"] == cfg.env.map
    walls = MAPS[cfg.env.map] if cfg.env.walls is None else cfg.env.walls
    np.testing.assert_allclose(np.reshape(metrics["task"]["walls"], (-1, 4)),
                               np.reshape(np.array(walls, dtype=float), (-1, 4)))
    assert metrics["config"]["runs"] == 2 and metrics["config"]["episodes"] == 2
    returns, lengths = metrics["returns"], metrics["lengths"]
    assert [len(row) for row in returns] == [2, 2] and [len(row) for row in lengths] == [2, 2]
    assert all(1 <= n <= 100 for row in lengths for n in row)
    for row_r, row_l in zip(returns, lengths, strict=True):
        for ret, n in zip(row_r, row_l, strict=True):
            outcome(ret, n)
    state = torch.load(out / "final_state.pt", weights_only=True)
    assert state["theta"].shape == (2, 4, 64) and torch.isfinite(state["theta"]).all()
    assert state["centres"].shape == (2, 64, 2)
    assert list(out.glob("events.out.tfevents.*"))


@pytest.mark.quick
def test_defaults_are_the_papers():
    cfg = helpers.compose("navigate")
    assert (cfg.runs, cfg.episodes, cfg.gamma, cfg.alpha, cfg.tau) == (25, 300, 0.9, 0.1, 0.1)
    assert (cfg.n_plan, cfg.th1, cfg.th2, cfg.reward_sources) == (5, 0.2, 0.3, False)
    assert cfg.env.map == "wall" and list(cfg.env.start) == [-0.8, 0.1]
    assert list(cfg.env.goal) == [0.75, 0.0] and cfg.env.goal_radius == 0.15
    assert cfg.env.max_steps == 100 and cfg.env.action_cost == COST
    assert (cfg.env.goal_reward, cfg.env.out_reward) == (GOAL, OUT)
    assert cfg.model._target_.endswith("MixFS") and cfg.planner.order == "sequential"
    assert [list(s) for s in cfg.sources.states] == [[0.75, 0.0]]
    assert list(cfg.sources.rewards) == [1.0]


# --- what a job reports --------------------------------------------------------------------------

@pytest.mark.quick
def test_auc_is_the_mean_over_runs_of_each_runs_mean_return(tmp_path):
    returned, metrics = run_job(compose_cfg("env.map=open", runs=4, episodes=5), tmp_path / "j")
    returns = metrics["returns"]
    assert len(returns) == 4 and all(len(row) == 5 for row in returns)
    by_hand = sum(sum(row) / len(row) for row in returns) / len(returns)
    assert metrics["auc_mean"] == pytest.approx(by_hand, abs=1e-12)
    lo, hi = metrics["auc_ci95"]
    assert lo <= by_hand <= hi and lo < hi
    assert returned["auc_mean"] == metrics["auc_mean"]


@pytest.mark.quick
@pytest.mark.parametrize("overrides, runs, episodes, max_steps, kinds", [
    # a job that learns to reach the goal on the open map: goal and out episodes
    (["agent=dyna_mixfs", "env.map=open"], 3, 40, 100, {"goal", "out"}),
    # short episodes: truncations beside the episodes that leave the area
    (["agent=q0", "env.max_steps=5"], 3, 10, 5, {"truncated", "out"}),
])
def test_returns_are_consistent_with_lengths(tmp_path, overrides, runs, episodes,
                                             max_steps, kinds):
    _, metrics = run_job(compose_cfg(*overrides, runs=runs, episodes=episodes), tmp_path / "j")
    seen = set()
    for row_r, row_l in zip(metrics["returns"], metrics["lengths"], strict=True):
        assert len(row_r) == len(row_l) == episodes  # each run did exactly its episodes
        for ret, n in zip(row_r, row_l, strict=True):
            assert 1 <= n <= max_steps
            seen.add(outcome(ret, n, max_steps))
    assert kinds <= seen, seen


# --- runs are a tensor dimension, and seeds decide everything -----------------------------------

BATCH_AGENTS = {
    "q0": ["agent=q0"],
    # a lower th2 and reward sources, so that the planner does sweep in these few episodes
    "dyna_simple": ["agent=dyna_simple", "th2=0.05", "reward_sources=true"],
    "dyna_mixfs": ["agent=dyna_mixfs", "th2=0.05", "reward_sources=true"],
}


@pytest.mark.parametrize("agent", list(BATCH_AGENTS))
def test_a_batch_of_runs_equals_single_run_jobs(tmp_path, agent):
    overrides = [*BATCH_AGENTS[agent], "dtype=float64", "seed=2"]
    _, batched = run_job(compose_cfg(*overrides, runs=3, episodes=6), tmp_path / "batch")
    theta = final_theta(tmp_path / "batch")
    bitwise = []
    for r in range(3):
        out = tmp_path / f"run{r}"
        _, single = run_job(compose_cfg(*overrides, f"first_run={r}", runs=1, episodes=6), out)
        theta_r = final_theta(out)[0]
        assert single["lengths"][0] == batched["lengths"][r]
        np.testing.assert_allclose(single["returns"][0], batched["returns"][r], rtol=0,
                                   atol=1e-12)
        assert torch.allclose(theta_r, theta[r], rtol=0, atol=1e-10)
        bitwise.append(torch.equal(theta_r, theta[r]))
    assert batched["returns"][0] != batched["returns"][1]
    # Q(0) agrees bit for bit; the models' batched matrix products may round differently with
    # the batch size (MixFS's theta agrees to about 1e-16 here), hence allclose above
    if agent == "q0":
        assert all(bitwise)


@pytest.mark.quick
def test_the_planner_does_sweep_in_the_batched_jobs():
    # the point of the Dyna variants of the test above: planning changed theta there
    for agent in ("dyna_simple", "dyna_mixfs"):
        nav = helpers.rollout(compose_cfg(*BATCH_AGENTS[agent], "seed=2", runs=3, episodes=6))
        while not nav.finished:
            nav.step()
        assert (nav.agent.planner.updates > 0).all(), agent


@pytest.mark.quick
def test_same_seed_same_metrics_json(tmp_path):
    overrides = ["agent=dyna_mixfs", "seed=3"]
    _, a = run_job(compose_cfg(*overrides, episodes=4), tmp_path / "a")
    _, b = run_job(compose_cfg(*overrides, episodes=4), tmp_path / "b")
    assert without_provenance(a) == without_provenance(b)
    assert a["provenance"]["command"] == b["provenance"]["command"]  # how each ran, beside
    assert torch.equal(final_theta(tmp_path / "a"), final_theta(tmp_path / "b"))
    _, c = run_job(compose_cfg("agent=dyna_mixfs", "seed=4", episodes=4), tmp_path / "c")
    assert c["returns"] != a["returns"]


# --- reward sources (section 5.3, eqs. 13-14) ---------------------------------------------------

def goal_features(nav, states) -> torch.Tensor:
    x = torch.tensor(states, dtype=F64).expand(nav.runs, len(states), 2)
    return nav.features(x)  # [R, N, K]


@pytest.mark.parametrize("agent", ["dyna_simple", "dyna_mixfs"])
def test_reward_sources_embed_the_goal_and_seed_the_queue(agent):
    nav = helpers.rollout(compose_cfg(f"agent={agent}", "reward_sources=true", runs=3))
    b, queue = nav.agent.reward.b, nav.agent.planner.queue  # [R, A, K], [R, K]
    phi = goal_features(nav, [[0.75, 0.0]])[:, 0]  # [R, K]
    np.testing.assert_allclose((b * phi.unsqueeze(1)).sum(-1).numpy(), np.ones((3, 4)),
                               rtol=0, atol=1e-10)
    for r in range(3):
        top = int(phi[r].argmax())
        assert queue[r].nonzero().flatten().tolist() == [top]
        assert float(queue[r, top]) == 1.0  # |R_1|
    plain = helpers.rollout(compose_cfg(f"agent={agent}", runs=3)).agent
    assert not plain.reward.b.any() and not plain.planner.queue.any()


def test_several_reward_sources_and_their_priority():
    states, rewards = [[0.75, 0.0], [-0.6, -0.7]], [1.0, -0.5]
    nav = helpers.rollout(compose_cfg("agent=dyna_mixfs", "reward_sources=true",
                                 f"sources.states={states}", f"sources.rewards={rewards}",
                                 "sources.priority=0.25", runs=2))
    phi = goal_features(nav, states)  # [R, 2, K]
    b = nav.agent.reward.b
    for r in range(2):
        for a in range(4):
            np.testing.assert_allclose((phi[r] @ b[r, a]).numpy(), rewards, rtol=0, atol=1e-10)
        tops = sorted(phi[r].argmax(-1).tolist())
        assert nav.agent.planner.queue[r].nonzero().flatten().tolist() == tops
        np.testing.assert_array_equal(nav.agent.planner.queue[r, tops].numpy(), [0.25, 0.25])
    quiet = helpers.rollout(compose_cfg("agent=dyna_mixfs", "reward_sources=true",
                                   "sources.seed_queue=false", runs=2))
    assert quiet.agent.reward.b.any() and not quiet.agent.planner.queue.any()


@pytest.mark.quick
def test_q0_ignores_reward_sources(tmp_path):
    nav = helpers.rollout(compose_cfg("agent=q0", "reward_sources=true"))
    assert nav.agent.reward is None and nav.agent.planner is None
    _, with_sources = run_job(compose_cfg("agent=q0", "reward_sources=true", episodes=4),
                              tmp_path / "a")
    _, without = run_job(compose_cfg("agent=q0", episodes=4), tmp_path / "b")
    assert with_sources["returns"] == without["returns"]
    assert with_sources["agent"] == without["agent"]
    assert identity(without["agent"]) == {
        "planner": "none", "model": None, "update_rule": None, "reward_sources": False,
        "planner_class": None, "planner_source": None, "planner_file": None,
        "model_class": None, "model_source": None, "model_file": None}
    assert torch.equal(final_theta(tmp_path / "a"), final_theta(tmp_path / "b"))


# --- a bad value fails before any work, naming the key ------------------------------------------

BAD = [("alpha=-1", "alpha"), ("gamma=1", "gamma"), ("th1=1.5", "th1"), ("th2=-0.1", "th2"),
       ("tau=0", "tau"), ("runs=0", "runs"), ("episodes=0", "episodes"),
       ("n_plan=-1", "n_plan"), ("env.map=foo", "env.map"), ("env.walls=[[0,0,1]]", "env.walls"),
       ("env.walls=[[0.0,0.0,1.0]]", "env.walls"), ("planner.order=random", "planner.order")]


@pytest.mark.parametrize("override, key", BAD, ids=[b[0] for b in BAD])
def test_a_bad_value_fails_before_any_work_naming_the_key(tmp_path, override, key):
    out = tmp_path / "job"
    try:
        cfg = compose_cfg(override, tensorboard=True)
    except (HydraException, OmegaConfBaseException) as err:  # refused by the schema already
        assert key in f"{err} {err.__cause__}"
    else:
        with pytest.raises(ConfigError, match=f"'{key}'"):
            train(cfg, output_dir=out)
    assert not (out / "metrics.json").exists()
    assert not out.exists()  # not even a TensorBoard file


@pytest.mark.quick
def test_an_unknown_planner_is_refused_by_hydra():
    with pytest.raises(HydraException, match="planner"):
        compose_cfg("planner=foo")


@pytest.mark.quick
def test_a_job_without_tensorboard_creates_its_output_dir(tmp_path):
    out = tmp_path / "not_yet"
    train(compose_cfg(tensorboard=False), output_dir=out)
    assert (out / "metrics.json").exists() and (out / "final_state.pt").exists()


@pytest.mark.quick
def test_walls_and_sources_with_integer_coordinates_are_accepted(tmp_path):
    # any list of segments can be given as walls; validate() itself accepts ints as numbers
    cfg = compose_cfg("env.walls=[[0,-1,0,0.5]]", "reward_sources=true",
                      "sources.states=[[0.75,0]]")
    nav = helpers.rollout(cfg)
    assert nav.task.walls.tolist() == [[0.0, -1.0, 0.0, 0.5]]


# --- the app ------------------------------------------------------------------------------------

def run_app(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    return helpers.run_app("navigate", tmp_path, *overrides, timeout=180)


def test_the_app_end_to_end(tmp_path):
    done = run_app(tmp_path, "runs=2", "episodes=3")
    assert done.returncode == 0, done.stderr
    assert "Dyna-MG(MixFS): 2 runs x 3 episodes" in done.stdout
    assert "AUC" in done.stdout
    job = tmp_path / "job"
    metrics = json.loads((job / "metrics.json").read_text())
    assert KEYS <= metrics.keys() and np.array(metrics["returns"]).shape == (2, 3)
    assert f"{metrics['auc_mean']:.4f}" in done.stdout
    assert (job / "final_state.pt").exists()
    assert list(job.glob("events.out.tfevents.*"))
    assert (job / ".hydra" / "config.yaml").exists()


def test_the_app_refuses_a_bad_value(tmp_path):
    done = run_app(tmp_path, "runs=2", "episodes=3", "gamma=1")
    assert done.returncode != 0
    assert "'gamma'" in done.stderr
    assert not (tmp_path / "job" / "metrics.json").exists()


# --- the agent learns (section 5.2): Dyna-MG(MixFS) reaches the goal on the open map ----------

@pytest.mark.slow
def test_dyna_mg_mixfs_learns_to_reach_the_goal(full):
    # full: 25 runs x 100 episodes, the goal in most of the last 20 (about 6 s here);
    # reduced: 3 runs x 60 episodes, the goal in most of the last 10 (about 2 s here)
    runs, episodes, tail = (25, 100, 20) if full else (3, 60, 10)
    cfg = compose_cfg("agent=dyna_mixfs", "env.map=open", runs=runs, episodes=episodes)
    t0 = time.perf_counter()
    returns = np.array(train(cfg)["returns"])
    elapsed = time.perf_counter() - t0
    assert returns.shape == (runs, episodes)
    goal = returns > 0  # only an episode that reached the goal has a positive return
    assert goal[:, -tail:].mean() > 0.5, (goal[:, -tail:].mean(axis=1), elapsed)
    assert goal[:, -tail:].mean() > goal[:, :tail].mean()  # it learned: more than at first
    assert np.median(goal[:, -tail:].mean(axis=1)) > 0.5  # and most runs did, not a few


def test_tensorboard_has_each_episode_per_run_and_the_mean(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "job"
    metrics = train(compose_cfg("agent=dyna_mixfs", runs=3, episodes=4, tensorboard=True), out)
    (event_file,) = out.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    returns = np.array(metrics["returns"])  # [runs, episodes]
    lengths = np.array(metrics["lengths"])
    for tag, table in (("charts/episodic_return", returns), ("charts/episodic_length", lengths)):
        mean = events.Scalars(tag)
        assert [p.step for p in mean] == [0, 1, 2, 3]
        np.testing.assert_allclose([p.value for p in mean], table.mean(0), rtol=1e-6)
        for r in range(3):
            points = events.Scalars(f"{tag}/run_{r:02d}")
            assert [p.step for p in points] == [0, 1, 2, 3]
            np.testing.assert_allclose([p.value for p in points], table[r], rtol=1e-6)
