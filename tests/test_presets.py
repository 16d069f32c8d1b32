"""What the presets are: every agent preset says in metrics.json what it is, and every experiment
preset runs, tiny, through its app's own ``main`` with the command line a user gives it (in
this process: ``helpers.run_main``)."""

from __future__ import annotations

import json

import helpers
import pytest
import torch

from mixfs_torch import kernels
from mixfs_torch.experiments.control import train

AGENT_DIR, EXPERIMENT_DIR = helpers.ROOT / "conf" / "agent", helpers.ROOT / "conf" / "experiment"

# what each agent preset is (as the README and docs/results.md name them), written out:
# metrics.json's "agent"
AGENTS = {
    "q0": {"planner": "none", "model": None, "update_rule": None},
    "dyna_mixfs3": {"planner": "dyna_mg", "model": "mixfs3", "update_rule": "two_step"},
    "dyna_random_simple": {"planner": "dyna_random", "model": "simple", "update_rule": None},
    "dyna_random_mixfs": {"planner": "dyna_random", "model": "mixfs", "update_rule": "two_step"},
    "dyna_simple": {"planner": "dyna_mg", "model": "simple", "update_rule": None},
    "dyna_mixfs": {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step"},
    "dyna_mixfs_autograd": {"planner": "dyna_mg", "model": "mixfs", "update_rule": "autograd"},
}
# the classes that make each part, by their import paths (the package's own: no source digest
# and no file in the record)
MODEL_CLASSES = {"simple": "mixfs_torch.models.simple.SimpleDynamics",
                 "mixfs": "mixfs_torch.models.mixfs.MixFS",
                 "mixfs3": "mixfs_torch.models.mixfs.MixFS3"}
PLANNER_CLASSES = {"dyna_mg": "mixfs_torch.agent.dyna_mg.DynaMG",
                   "dyna_random": "mixfs_torch.agent.dyna_random.DynaRandom"}


def classes(agent: dict) -> dict:
    """The class fields of metrics.json's ``agent`` for ``agent`` (None where it has no part)."""
    return {"model_class": MODEL_CLASSES.get(agent["model"]), "model_source": None,
            "model_file": None, "planner_class": PLANNER_CLASSES.get(agent["planner"]),
            "planner_source": None, "planner_file": None}


@pytest.mark.quick
def test_every_agent_preset_is_in_the_table():
    assert sorted(p.stem for p in AGENT_DIR.glob("*.yaml")) == sorted(AGENTS)


@pytest.mark.parametrize("sources", [False, True], ids=["plain", "reward_sources"])
@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_metrics_say_what_the_agent_and_the_task_are(tmp_path, agent, sources):
    cfg = helpers.compose("navigate", f"agent={agent}", f"reward_sources={str(sources).lower()}",
                          runs=2, episodes=1, tensorboard=False)
    train(cfg, tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    # Q(0) has no reward model for sources to set: it is the same agent either way
    expected = {**AGENTS[agent], "reward_sources": sources and agent != "q0",
                **classes(AGENTS[agent])}
    assert {k: v for k, v in metrics["agent"].items() if k != "kernels"} == expected
    # which path each part ran: every part compiled where the kernels build, but the autograd
    # rule's model (its twin has the two-step rule only); the learn is one compiled call where
    # Dyna-MG's planner and every other part are compiled
    path = "torch" if kernels.load(torch.float64) is None else "compiled"
    parts = {"features": path, "q": path, "task": path}
    if agent == "q0":
        parts.update(reward=None, model=None, planner=None, learn="torch")
    else:
        model = "torch" if agent == "dyna_mixfs_autograd" else path
        fused = model == path == "compiled" and AGENTS[agent]["planner"] == "dyna_mg"
        parts.update(reward=path, model=model, planner=path,
                     learn="compiled" if fused else "torch")
    assert metrics["agent"]["kernels"] == parts
    assert metrics["task"] == {
        "env": "maze2d", "map": "wall", "walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1],
        "goal": [0.75, 0.0], "goal_radius": 0.15, "bound": 1.0, "substep": 0.03,
        "n_substeps": 10, "max_steps": 100, "goal_reward": 1.0, "out_reward": -0.5,
        "action_cost": -0.003}
    assert "label" not in metrics  # names are made from these fields, for figures only


def test_a_custom_maze_is_recorded_as_drawn(tmp_path):
    cfg = helpers.compose("navigate", "agent=q0", "env.map=open",
                          "env.walls=[[0,-1,0,0.5],[0.3,0.3,0.6,0.3]]", runs=1, episodes=1,
                          tensorboard=False)
    metrics = train(cfg, tmp_path)
    assert metrics["task"]["walls"] == [[0.0, -1.0, 0.0, 0.5], [0.3, 0.3, 0.6, 0.3]]


BEYOND = ["q0", "dyna_simple", "dyna_mixfs", "dyna_mixfs3", "dyna_random_simple",
          "dyna_random_mixfs"]
# every experiment preset, the apps it is for, and the agents its sweep makes
PRESETS = {
    "fig2": {"accuracy": [("simple", None), ("mixfs", "two_step"), ("mixfs", "autograd")]},
    "fig4": {"navigate": ["q0", "dyna_simple", "dyna_mixfs"]},
    "fig5": {"navigate": ["q0", "dyna_simple", "dyna_mixfs"]},
    "ablation_update_rule": {"accuracy": [("mixfs", "two_step"), ("mixfs", "autograd")],
                             "navigate": ["dyna_mixfs", "dyna_mixfs_autograd"]},
    "mountain_car": {"control": ["q0", "dyna_simple", "dyna_mixfs"]},
    "mountain_car_bridge": {"control": ["q0", "dyna_simple", "dyna_mixfs"]},
    "beyond_paper": {"control": [*BEYOND, *BEYOND]},  # without and with reward sources
    "beyond_paper_mountain_car": {"control": BEYOND},
    "ablation_autograd": {"accuracy": [("mixfs", "autograd")] * 8,
                          "navigate": ["dyna_mixfs_autograd"] * 8},
    # CartPole-v1, Acrobot-v1 and Mountain Car, each with four agents
    "classic_control": {"control": [a for a in ("q0", "dyna_simple", "dyna_mixfs",
                                                "dyna_mixfs3") for _ in range(3)]},
    "beyond_paper_accuracy": {"accuracy": [("simple", None), ("mixfs", "two_step"),
                                           ("mixfs", "autograd"), ("mixfs3", "two_step"),
                                           ("mixfs3", "autograd")]},
}
TASKS = {"mountain_car": {"mountain_car"}, "mountain_car_bridge": {"gym"},
         "beyond_paper_mountain_car": {"mountain_car"},
         "classic_control": {"gym", "mountain_car"}}  # the rest: their app's


@pytest.mark.quick
def test_every_experiment_preset_is_in_the_table():
    assert sorted(p.stem for p in EXPERIMENT_DIR.glob("*.yaml")) == sorted(PRESETS)


@pytest.mark.slow
@pytest.mark.parametrize("preset, app", [(p, a) for p, apps in PRESETS.items() for a in apps])
def test_every_experiment_preset_runs_tiny(tiny_sweep, preset, app):
    sweep = tiny_sweep(app, f"experiment={preset}")  # exit status 0, or the fixture fails
    jobs = [json.loads(p.read_text()) for p in sorted(sweep.rglob("metrics.json"))]
    if app == "accuracy":
        found = sorted((m["model"], m["update_rule"]) for m in jobs)
        expected = sorted(PRESETS[preset][app])
    else:
        found = sorted((m["agent"]["planner"], m["agent"]["model"], m["agent"]["update_rule"])
                       for m in jobs)
        expected = sorted((AGENTS[a]["planner"], AGENTS[a]["model"], AGENTS[a]["update_rule"])
                          for a in PRESETS[preset][app])
        sources = {"fig5": {True}, "beyond_paper": {False, True}}.get(preset, {False})
        assert {m["agent"]["reward_sources"] for m in jobs if m["agent"]["model"]} == sources
        assert {m["task"]["env"] for m in jobs} == TASKS.get(preset, {"maze2d"})
        if preset == "classic_control":  # each task's discount; CartPole's failure signal
            assert {m["config"]["gamma"] for m in jobs} == {0.99}
            assert sorted((m["task"].get("id", ""), m["task"].get("reward", ""))
                          for m in jobs) == sorted([("Acrobot-v1", "gymnasium"),
                                                    ("CartPole-v1", "failure"), ("", "")] * 4)
        if preset.startswith("mountain_car"):
            assert {m["config"]["gamma"] for m in jobs} == {0.99}  # Mountain Car's discount
            assert {m["task"]["action_repeat"] for m in jobs} == {4}
    assert found == expected


def suite_config(*overrides: str):
    """The suite's config of one job, Hydra's own set aside where its resolver finds it."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    cfg = helpers.compose("control", "experiment=classic_control", *overrides, hydra=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def test_the_suite_sets_each_tasks_episodes_in_one_place():
    from omegaconf import OmegaConf

    from mixfs_torch.config import ConfigError, validate

    table = OmegaConf.load(EXPERIMENT_DIR / "classic_control.yaml")._get_node("episodes")
    written = str(table._value())  # the preset's one line, read here as a user reads it
    for env in ("cartpole", "acrobot", "mountain_car"):
        count = int(written.split(f"{env}:", 1)[1].split(",")[0].rstrip("}"))
        assert suite_config(f"env={env}", "agent=q0").episodes == count
    assert suite_config("env=acrobot", "episodes=7").episodes == 7  # the command line's, for all
    with pytest.raises(ConfigError, match=r"^config key 'episodes' cannot be resolved: this "
                                          r"preset sets a value for env=cartpole, env=acrobot, "
                                          r"env=mountain_car only, not env=gym"):
        validate(suite_config("env=gym"))
