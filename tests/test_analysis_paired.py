"""``python -m mixfs_torch.analysis paired`` on synthetic sweeps of Dyna-Random and MixFS3.

The jobs are written here as the apps write them (identity fields, ``overrides``, ``config``),
with returns and RMS values made by hand; every expected number is worked out here with numpy
from the same values, and every interval with ``mixfs_torch.stats.bootstrap_ci`` of the per-run
differences, as the tool's are.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mixfs_torch.analysis import paired, summaries
from mixfs_torch.stats import bootstrap_ci

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False}
AGENTS = {
    "q0": Q0,
    "dyna_mixfs": {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
                   "reward_sources": False},
    "dyna_mixfs3": {"planner": "dyna_mg", "model": "mixfs3", "update_rule": "two_step",
                    "reward_sources": False},
    "dyna_random_mixfs": {"planner": "dyna_random", "model": "mixfs", "update_rule": "two_step",
                          "reward_sources": False},
}
PLANNERS = {"none": None, "dyna_mg": "mixfs_torch.agent.DynaMG",
            "dyna_random": "mixfs_torch.agent.DynaRandom"}
MODELS = {"mixfs": "mixfs_torch.models.MixFS", "mixfs3": "mixfs_torch.models.MixFS3"}
EPISODES = 30


def navigation_job(root: Path, agent: str, returns, seed: int = 0, reward_sources: bool = False,
                   runs_kept=None) -> Path:
    """A job of ``agent=<agent> reward_sources=... seed=...``; without ``runs_kept`` every run of
    ``returns [R, E]`` was kept."""
    returns = np.asarray(returns, dtype=np.float64)
    kept = list(range(len(returns))) if runs_kept is None else list(runs_kept)
    runs = max(kept) + 1
    identity = {**AGENTS[agent], "reward_sources": reward_sources and agent != "q0"}
    job = root / f"agent={agent},reward_sources={reward_sources}" / f"seed={seed}"
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps({
        "status": "complete", "agent": identity, "task": {"env": "maze2d", "map": "wall"},
        "returns": returns.tolist(), "runs_kept": kept,
        "dropped_runs": [{"run": k, "step": 7, "episode": 1, "tensors": ["theta"]}
                         for k in range(runs) if k not in kept],
        "overrides": [f"agent={agent}", f"reward_sources={reward_sources}", f"seed={seed}"],
        "config": {"seed": seed, "first_run": 0, "runs": runs, "episodes": returns.shape[1],
                   "last_episodes": 20, "reward_sources": reward_sources,
                   "planner": {"_target_": PLANNERS[identity["planner"]]},
                   "model": {"_target_": MODELS.get(identity["model"]),
                             "update_rule": identity["update_rule"]}}}))
    return job


def accuracy_job(root: Path, model: str, update_rule: str, rms_runs, n_samples) -> Path:
    rms_runs = np.asarray(rms_runs, dtype=np.float64)
    override = model if update_rule == "two_step" else f"{model}_{update_rule}"
    job = root / f"model={override}" / "seed=0"
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps({
        "model": model, "update_rule": update_rule, "task": {"env": "line1d"},
        "n_samples": list(n_samples), "rms_runs": rms_runs.tolist(),
        "overrides": [f"model={override}", "seed=0"],
        "config": {"seed": 0, "first_run": 0, "runs": len(rms_runs),
                   "model": {"_target_": MODELS[model], "update_rule": update_rule}}}))
    return job


def hand_made(base: float, runs: int = 4) -> np.ndarray:
    """``[runs, EPISODES]``: run r returns ``base + 0.1 r`` over the first 20 episodes, then
    ``0.3 r`` more: runs that differ, a last window that differs from the AUC."""
    r = np.arange(runs)[:, None]
    late = np.r_[np.zeros(20), np.ones(EPISODES - 20)]
    return base + 0.1 * r + 0.3 * r * late + np.zeros((runs, EPISODES))


# --- reading the output --------------------------------------------------------------------------

def blocks(out: str) -> dict[str, dict]:
    """Per ``## heading`` of the output: its bullet lines and its table's rows by quantity."""
    found, current = {}, None
    for line in out.splitlines():
        if line.startswith("## "):
            current = found[line[3:]] = {"lines": [], "rows": {}}
        elif current is None:
            continue
        elif line.startswith("- "):
            current["lines"].append(line[2:])
        elif line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[0] != "quantity" and not cells[0].startswith("---"):
                current["rows"][cells[0]] = cells[1:]
        elif not line:
            continue
        else:
            current = None  # the note after the tables
    return found


def mean_ci(values: np.ndarray) -> tuple[float, float, float]:
    """The mean of per-run values and its 95% percentile-bootstrap interval."""
    lo, hi = bootstrap_ci(values)
    return float(values.mean()), float(lo), float(hi)


def cell(values: np.ndarray, fmt: str = "{:.4f}") -> str:
    """``mean [lo, hi]`` of per-run values as the tool writes it."""
    mean, lo, hi = mean_ci(values)
    return f"{fmt.format(mean)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def expected_rows(a: np.ndarray, b: np.ndarray, last: int) -> dict[str, list[str]]:
    """The table of ``b - a`` for paired returns ``[P, E]`` each."""
    rows = {}
    for quantity, per_run in (("AUC (mean return, all episodes)", lambda r: r.mean(axis=1)),
                              (f"mean return, last {last} episodes",
                               lambda r: r[:, -last:].mean(axis=1))):
        first, second = per_run(a), per_run(b)
        diff = second - first
        ties = int((diff == 0).sum())
        rows[quantity] = [cell(first), cell(second), cell(diff),
                          f"{int((diff > 0).sum())}/{diff.size}"
                          + (f" ({ties} ties)" if ties else "")]
    return rows


def run(capsys, *argv: str) -> dict[str, dict]:
    paired.main([*map(str, argv)])
    return blocks(capsys.readouterr().out)


# --- navigation sweeps ---------------------------------------------------------------------------

@pytest.fixture
def search_control(tmp_path) -> tuple[Path, dict[str, np.ndarray]]:
    """Dyna-MG(MixFS) against Dyna-Random(MixFS) (and Q(0), Dyna-MG(MixFS3)); each agent's
    runs in two jobs, seeds 0 and 1, of 2 runs each."""
    root = tmp_path / "sweep"
    returns = {"q0": hand_made(-0.5), "dyna_mixfs": hand_made(0.1),
               "dyna_mixfs3": hand_made(0.3) ** 2}
    # Dyna-Random: better than Dyna-MG in some runs, worse in others, the same in one
    returns["dyna_random_mixfs"] = returns["dyna_mixfs"] + np.array(
        [[0.2], [-0.1], [0.0], [0.05]]) * np.r_[np.ones(10), np.full(EPISODES - 10, 2.0)]
    for agent, r in returns.items():
        navigation_job(root, agent, r[:2], seed=0)
        navigation_job(root, agent, r[2:], seed=1)
    return root, returns


def test_paired_differences_against_numpy(search_control, capsys):
    root, returns = search_control
    found = run(capsys, root, "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs")
    (heading,) = found
    assert heading == "Dyna-MG(MixFS) vs Dyna-Random(MixFS)"
    block = found[heading]
    assert block["lines"] == [
        "first: Dyna-MG(MixFS) (agent=dyna_mixfs), 4 runs",
        "second: Dyna-Random(MixFS) (agent=dyna_random_mixfs), 4 runs",
        "paired by seed and run index, 4 runs (seed 0: runs 0 to 1; seed 1: runs 0 to 1)"]
    # rows in job order: seed 0's runs 0 and 1, then seed 1's: the hand-made rows 0 to 3
    expected = expected_rows(returns["dyna_mixfs"], returns["dyna_random_mixfs"], last=20)
    assert block["rows"] == expected
    assert expected["AUC (mean return, all episodes)"][3] == "2/4 (1 ties)"


def test_selectors_by_identity_fields_select_the_same_agents(search_control, capsys):
    root, returns = search_control
    by_override = run(capsys, root, "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs")
    by_fields = run(capsys, root, "--pair", "agent.planner=dyna_mg,agent.model=mixfs",
                    "agent.planner=dyna_random,agent.model=mixfs")
    strip = [{**b, "lines": [line.split(" (")[0] for line in b["lines"][:2]]}
             for found in (by_override, by_fields) for b in found.values()]
    assert strip[0] == strip[1]


def test_last_and_several_pairs(search_control, capsys):
    root, returns = search_control
    found = run(capsys, root, "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs",
                "--pair", "agent.model=mixfs3", "agent=q0", "--last", "5")
    assert list(found) == ["Dyna-MG(MixFS) vs Dyna-Random(MixFS)", "Dyna-MG(MixFS3) vs Q(0)"]
    assert found["Dyna-MG(MixFS) vs Dyna-Random(MixFS)"]["rows"] == expected_rows(
        returns["dyna_mixfs"], returns["dyna_random_mixfs"], last=5)
    assert found["Dyna-MG(MixFS3) vs Q(0)"]["rows"] == expected_rows(
        returns["dyna_mixfs3"], returns["q0"], last=5)


def test_by_reward_sources_compares_each_pair_without_and_with_them(tmp_path, capsys):
    root = tmp_path / "sweep"
    returns = {}
    for sources in (False, True):
        for agent, base in (("dyna_mixfs", 0.1), ("dyna_random_mixfs", 0.15)):
            returns[agent, sources] = (hand_made(base + 0.4 * sources)
                                       * (1 + 0.5 * sources * np.arange(4)[:, None]))
            navigation_job(root, agent, returns[agent, sources], reward_sources=sources)
    found = run(capsys, root, "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs", "--by",
                "reward_sources")
    assert list(found) == [
        "Dyna-MG(MixFS) vs Dyna-Random(MixFS), reward_sources=false",
        "Dyna-MG(MixFS) + reward sources vs Dyna-Random(MixFS) + reward sources, "
        "reward_sources=true"]
    for block, sources in zip(found.values(), (False, True), strict=True):
        assert block["rows"] == expected_rows(returns["dyna_mixfs", sources],
                                              returns["dyna_random_mixfs", sources], last=20)
    # without --by the selector holds both: the error says which, and how to split them
    with pytest.raises(SystemExit):
        paired.main([str(root), "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs"])
    err = capsys.readouterr().err
    assert ("FIRST 'agent=dyna_mixfs' matches 2 agents: Dyna-MG(MixFS); Dyna-MG(MixFS) + "
            "reward sources") in err and "--by" in err


def test_a_dropped_run_pairs_by_its_run_index(tmp_path, capsys):
    """Dyna-Random dropped run 1: its rows are runs 0, 2 and 3, paired with Dyna-MG's 0, 2, 3."""
    root = tmp_path / "sweep"
    first = hand_made(0.1)
    second = first + np.array([[0.2], [9.0], [-0.1], [0.3]])  # run 1 is the one dropped
    navigation_job(root, "dyna_mixfs", first)
    navigation_job(root, "dyna_random_mixfs", second[[0, 2, 3]], runs_kept=[0, 2, 3])
    found = run(capsys, root, "--pair", "agent=dyna_mixfs", "agent=dyna_random_mixfs")
    (block,) = found.values()
    assert block["lines"][1:] == [
        "second: Dyna-Random(MixFS) (agent=dyna_random_mixfs), 3 runs",
        "paired by seed and run index, 3 runs (seed 0: runs 0, 2 to 3)"]
    assert block["rows"] == expected_rows(first[[0, 2, 3]], second[[0, 2, 3]], last=20)
    # by position the last pair would be run 3 against run 2: not what the tool computed
    assert block["rows"] != expected_rows(first[:3], second[[0, 2, 3]], last=20)


# --- accuracy sweeps -----------------------------------------------------------------------------

def test_accuracy_rms_lower_is_better(tmp_path, capsys):
    n = [10, 50, 100, 500]
    two_step = np.array([[0.3, 0.1, 0.05, 0.02]]) * (1 + 0.1 * np.arange(5)[:, None])  # [R, N]
    autograd = two_step + np.array([[-0.01], [0.02], [-0.03], [-0.005], [0.0]])
    accuracy_job(tmp_path / "acc", "mixfs3", "two_step", two_step, n)
    accuracy_job(tmp_path / "acc", "mixfs3", "autograd", autograd, n)
    found = run(capsys, tmp_path / "acc", "--pair", "agent.update_rule=two_step",
                "agent.update_rule=autograd", "--at", "10,100,400")
    block = found["MixFS3 vs MixFS3 (autograd)"]
    assert block["lines"][2] == "paired by seed and run index, 5 runs (seed 0: runs 0 to 4)"
    expected = {}
    for quantity, k in (("RMS at N_smp1 = 10", 0), ("RMS at N_smp1 = 100", 2),
                        ("RMS at N_smp1 = 400 (N=500)", 3)):
        diff = autograd[:, k] - two_step[:, k]
        # four decimals, as the ablation's table, unless a number is below 1e-3 in size
        fmt = summaries.number_format([*mean_ci(two_step[:, k]), *mean_ci(autograd[:, k])])
        expected[quantity] = [cell(two_step[:, k], fmt), cell(autograd[:, k], fmt),
                              cell(diff, summaries.number_format(mean_ci(diff))),
                              f"{int((diff < 0).sum())}/5 (1 ties)"]
    assert block["rows"] == expected
    assert expected["RMS at N_smp1 = 10"][3] == "3/5 (1 ties)"  # lower RMS is better


# --- errors --------------------------------------------------------------------------------------

@pytest.mark.parametrize(("argv", "message"), [
    (["--pair", "agent.model=mixfs4", "agent=q0"],
     "FIRST 'agent.model=mixfs4' matches no agent: no job has agent.model=mixfs4 (their "
     "agent.model: mixfs / mixfs3 / null)"),
    (["--pair", "agent=q0", "agent.planner=dyna_random,agent.model=mixfs3"],
     "SECOND 'agent.planner=dyna_random,agent.model=mixfs3' matches no agent: no job has "
     "agent.model=mixfs3 among those with agent.planner=dyna_random (their agent.model: mixfs)"),
    (["--pair", "agent.planner=dyna_mg", "agent=q0"],
     "FIRST 'agent.planner=dyna_mg' matches 2 agents: Dyna-MG(MixFS); Dyna-MG(MixFS3)"),
    (["--pair", "colour=red", "agent=q0"], "--pair: no job has a value for 'colour'"),
    (["--pair", "agent", "agent=q0"], "--pair 'agent': give key=value[,key=value]"),
    (["--pair", "agent=q0,agent=q0", "agent=dyna_mixfs"], "a key is given twice"),
    (["--pair", "agent=q0", "agent.planner=none"], "select the same agent: Q(0)"),
    (["--pair", "agent=q0", "agent=dyna_mixfs", "--by", "agent"], "--pair 'agent=q0' fixes it"),
    (["--pair", "agent=q0", "agent=dyna_mixfs", "--by", "colour"],
     "--by: no job has a value for 'colour'"),
    (["--pair", "agent=q0", "agent=dyna_mixfs", "--at", "10"], "--at is for accuracy sweeps"),
])
def test_selector_errors(search_control, capsys, argv, message):
    root, _ = search_control
    with pytest.raises(SystemExit) as stop:
        paired.main([str(root), *argv])
    assert stop.value.code == 2
    assert message in capsys.readouterr().err


def test_by_a_value_that_one_of_the_two_lacks_is_an_error(tmp_path, capsys):
    """Q(0) has no reward sources: at agent.reward_sources=true there is no Q(0) to pair with."""
    root = tmp_path / "sweep"
    for sources in (False, True):
        navigation_job(root, "q0", hand_made(-0.5), reward_sources=sources)
        navigation_job(root, "dyna_mixfs", hand_made(0.1), reward_sources=sources)
    with pytest.raises(SystemExit):
        paired.main([str(root), "--pair", "agent=q0", "agent=dyna_mixfs", "--by",
                     "agent.reward_sources"])
    assert ("FIRST 'agent=q0' matches no agent with agent.reward_sources=true: no job has "
            "agent=q0 (their agent: dyna_mixfs)") in capsys.readouterr().err
    # by the config key reward_sources, Q(0) has both values
    found = run(capsys, root, "--pair", "agent=q0", "agent=dyna_mixfs", "--by", "reward_sources")
    assert list(found) == ["Q(0) vs Dyna-MG(MixFS), reward_sources=false",
                           "Q(0) vs Dyna-MG(MixFS) + reward sources, reward_sources=true"]


# --- the entry point -----------------------------------------------------------------------------

def test_the_entry_point_lists_the_paired_verbs_each_by_its_first_sentence(capsys, monkeypatch):
    """``python -m mixfs_torch.analysis --help``: a line per verb, the whole first sentence of
    its description (not cut at an abbreviation's period, no ``%`` that argparse would read)."""
    from mixfs_torch.analysis import ablation, cli, compare, suite

    monkeypatch.setenv("COLUMNS", "400")  # one line per verb
    with pytest.raises(SystemExit) as stop:
        cli.main(["--help"])
    assert stop.value.code == 0
    lines = [" ".join(line.split()) for line in capsys.readouterr().out.splitlines()]
    for verb, module in (("compare", compare), ("paired", paired), ("suite", suite),
                         ("ablation", ablation)):
        (line,) = [line for line in lines if line.startswith(f"{verb} ")]
        sentence = line[len(verb) + 1:]
        assert sentence.endswith(".") and module.DESCRIPTION.startswith(sentence)
        assert module.DESCRIPTION[len(sentence):len(sentence) + 1] in ("", " ")
        assert not sentence.endswith(("e.g.", "Fig.", "Figs.", "Alg."))
