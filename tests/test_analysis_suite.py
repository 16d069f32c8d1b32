"""``python -m mixfs_torch.analysis suite`` on a synthetic suite: two tasks, four agents, returns
made by hand so that each link of the ordering holds, is reversed or is not shown by
construction; the paired means are worked out here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mixfs_torch.analysis import suite

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

IDENTITIES = {
    "q0": {"planner": "none", "model": None, "update_rule": None},
    "dyna_simple": {"planner": "dyna_mg", "model": "simple", "update_rule": None},
    "dyna_mixfs": {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step"},
    "dyna_mixfs3": {"planner": "dyna_mg", "model": "mixfs3", "update_rule": "two_step"},
}
TARGETS = {"none": None, "dyna_mg": "mixfs_torch.agent.DynaMG"}
MODELS = {None: None, "simple": "mixfs_torch.models.SimpleDynamics",
          "mixfs": "mixfs_torch.models.MixFS", "mixfs3": "mixfs_torch.models.MixFS3"}
CARTPOLE = {"env": "gym", "id": "CartPole-v1", "action_repeat": 1, "reward": "failure",
            "low": [-2.4, -3.0, -0.21, -3.0], "high": [2.4, 3.0, 0.21, 3.0]}
ACROBOT = {"env": "gym", "id": "Acrobot-v1", "action_repeat": 1, "reward": "gymnasium",
           "low": [-1.0] * 4 + [-12.6, -28.3], "high": [1.0] * 4 + [12.6, 28.3]}
RUNS, EPISODES = 4, 6


def job(root: Path, env: str, task: dict, n_per_axis: int, agent: str, returns) -> None:
    identity = {**IDENTITIES[agent], "reward_sources": False}
    folder = root / f"agent={agent},env={env}" / "seed=0"
    folder.mkdir(parents=True)
    returns = np.asarray(returns, dtype=np.float64)
    (folder / "metrics.json").write_text(json.dumps({
        "status": "complete", "agent": identity, "task": task, "returns": returns.tolist(),
        "runs_kept": list(range(RUNS)), "dropped_runs": [],
        "overrides": [f"env={env}", f"agent={agent}"],
        "config": {"seed": 0, "first_run": 0, "runs": RUNS, "episodes": EPISODES,
                   "last_episodes": 2, "reward_sources": False,
                   "env": {"id": task["id"], "features": {"n_per_axis": n_per_axis}},
                   "planner": {"_target_": TARGETS[identity["planner"]]},
                   "model": {"_target_": MODELS[identity["model"]],
                             "update_rule": identity["update_rule"]}}}))


def runs(base: float, spread=(0.0, 1.0, 2.0, 3.0)) -> np.ndarray:
    """``[RUNS, EPISODES]``: run r scores ``base + spread[r]`` in every episode."""
    return base + np.asarray(spread)[:, None] + np.zeros((RUNS, EPISODES))


@pytest.fixture
def sweep_dir(tmp_path):
    root = tmp_path / "classic_control"
    # CartPole: MixFS3 = MixFS + 5 > Simple + 10 = Q(0) + 20, in every run: every link holds
    for agent, base in (("q0", 20.0), ("dyna_simple", 30.0), ("dyna_mixfs", 40.0),
                        ("dyna_mixfs3", 45.0)):
        job(root, "cartpole", CARTPOLE, 5, agent, runs(base))
    # Acrobot: Simple = Q(0) - 50 in every run (reversed); MixFS - Simple = +1, -1, +1, -1 run
    # by run (mean 0, not shown); MixFS3 absent
    job(root, "acrobot", ACROBOT, 3, "q0", runs(-400.0))
    job(root, "acrobot", ACROBOT, 3, "dyna_simple", runs(-450.0))
    job(root, "acrobot", ACROBOT, 3, "dyna_mixfs", runs(-450.0, (1.0, 0.0, 3.0, 2.0)))
    return root


def test_the_verdicts_follow_the_differences_made_by_hand(sweep_dir):
    from mixfs_torch.analysis import sweeps

    found = {t.name: t for t in suite.tasks(sweeps.load([sweep_dir]), None)}
    assert sorted(found) == ["Acrobot-v1, 3^6 = 729 units",
                             "CartPole-v1 (failure signal), 5^4 = 625 units"]
    pole, bot = (found["CartPole-v1 (failure signal), 5^4 = 625 units"],
                 found["Acrobot-v1, 3^6 = 729 units"])
    assert {link: suite.verdict(p) for link, p in pole.pairs.items()} == {
        ("Q(0)", "Simple"): "holds", ("Simple", "MixFS"): "holds", ("Q(0)", "MixFS"): "holds",
        ("MixFS", "MixFS3"): "holds"}
    auc = pole.pairs["Q(0)", "Simple"][0]["diff"]  # the AUC's paired difference
    assert (auc["mean"], auc["lo"], auc["hi"]) == pytest.approx((10.0, 10.0, 10.0))
    assert {link: suite.verdict(p) for link, p in bot.pairs.items()} == {
        ("Q(0)", "Simple"): "reversed", ("Simple", "MixFS"): "not shown",
        ("Q(0)", "MixFS"): "reversed"}
    auc = bot.pairs["Simple", "MixFS"][0]["diff"]
    assert auc["mean"] == pytest.approx(0.0) and auc["lo"] < 0 < auc["hi"]
    assert bot.pairs["Q(0)", "MixFS"][0]["diff"]["mean"] == pytest.approx(-50.0)


def test_the_report_says_where_the_ordering_holds(sweep_dir, tmp_path, capsys):
    out = tmp_path / "suite.png"
    suite.main([str(sweep_dir), "--out", str(out)])
    text = capsys.readouterr().out
    assert ("The paper's ordering, MixFS > Simple > Q(0) by AUC, holds here (Simple - Q(0): "
            "holds; MixFS - Simple: holds).") in text
    assert ("The paper's ordering, MixFS > Simple > Q(0) by AUC, does not hold here (Simple - "
            "Q(0): reversed; MixFS - Simple: not shown).") in text
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
             if line.startswith("|")]
    assert ["task", "Simple > Q(0)", "MixFS > Simple", "MixFS > Q(0)", "MixFS3 > MixFS"] in cells
    assert ["Acrobot-v1, 3^6 = 729 units", "reversed", "not shown", "reversed",
            "(not run)"] in cells
    assert ["MixFS - Simple", "AUC (mean return, all episodes)", "10.0000 [10.0000, 10.0000]",
            "4/4", "holds"] in cells
    assert out.stat().st_size > 0
