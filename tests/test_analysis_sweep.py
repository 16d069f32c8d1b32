"""python -m mixfs_torch.analysis sweep and ``--group-by`` on synthetic sweeps.

The jobs are written here as the apps write them now, each with ``overrides`` (Hydra's task
overrides of the job). Every expected mean is worked out here with numpy from the returns (or
RMS values) the test wrote; the intervals are ``mixfs_torch.stats.bootstrap_ci`` of the same
runs, as the tables' are, or worked out by hand where a few runs make them exact.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from mixfs_torch.analysis import cli, fig2, navigation, style, sweep, sweeps
from mixfs_torch.stats import bootstrap_ci

Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False}
SIMPLE = {"planner": "dyna_mg", "model": "simple", "update_rule": None, "reward_sources": False}
MIXFS = {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
         "reward_sources": False}
AGENTS = {"q0": Q0, "dyna_simple": SIMPLE, "dyna_mixfs": MIXFS}
EPISODES = 30
PNG = b"\x89PNG\r\n\x1a\n"


def planner_config(identity: dict, alpha: float) -> dict:
    if identity["planner"] == "none":
        return {"_target_": None}
    return {"_target_": "mixfs_torch.agent.DynaMG", "n_plan": 5, "th1": 0.2, "th2": 0.3,
            "alpha": alpha}


def model_config(identity: dict, alpha: float, lambda_x: float) -> dict:
    if identity["model"] == "simple":
        return {"_target_": "mixfs_torch.models.SimpleDynamics", "alpha": alpha,
                "constrain": False}
    return {"_target_": "mixfs_torch.models.MixFS", "alpha": alpha, "update_rule": "two_step",
            "lambda_x": lambda_x, "constrain": True}


def navigation_job(job: Path, returns, overrides: list[str] | None, agent: dict = MIXFS,
                   seed: int = 0, alpha: float = 0.1, lambda_x: float = 0.0,
                   reward_sources: bool = False, status: str = "complete",
                   runs_kept=None, episodes: int = EPISODES) -> Path:
    """A navigation job as the app writes it (``overrides=None``: as it wrote them before it
    listed its overrides). ``returns`` is ``[R][E]``, ragged for a stopped job."""
    returns = [list(map(float, r)) for r in returns]
    kept = list(range(len(returns))) if runs_kept is None else list(runs_kept)
    runs = max(kept) + 1 if kept else len(returns)
    identity = {**agent, "reward_sources": reward_sources and agent["planner"] != "none"}
    metrics = {
        "status": status, "agent": identity, "task": {"env": "maze2d", "map": "wall"},
        "returns": returns, "lengths": [[100] * len(r) for r in returns],
        "auc_mean": None, "auc_ci95": [None, None], "runs_kept": kept,
        "dropped_runs": [{"run": k, "step": 7, "episode": 1, "tensors": ["theta"]}
                         for k in range(runs) if k not in kept],
        "config": {"seed": seed, "first_run": 0, "runs": runs, "episodes": episodes,
                   "last_episodes": 20, "alpha": alpha, "reward_sources": reward_sources,
                   "planner": planner_config(agent, alpha),
                   "model": model_config(agent if agent["model"] else MIXFS, alpha, lambda_x),
                   "device": "cpu", "tensorboard": True}}
    if overrides is not None:
        metrics["overrides"] = overrides
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps(metrics))
    return job


def accuracy_job(job: Path, model: str, rms_runs, overrides: list[str] | None,
                 seed: int = 0, alpha: float = 0.1) -> Path:
    rms_runs = np.asarray(rms_runs, dtype=np.float64)
    identity = {"mixfs": ("mixfs", "two_step"), "simple": ("simple", None)}[model]
    metrics = {"model": identity[0], "update_rule": identity[1], "task": {"env": "line1d"},
               "n_samples": list(range(10, 10 * rms_runs.shape[1] + 1, 10)),
               "rms_runs": rms_runs.tolist(),
               "config": {"seed": seed, "first_run": 0, "runs": len(rms_runs), "alpha": alpha,
                          "model": {"_target_": model, "alpha": alpha}}}
    if overrides is not None:
        metrics["overrides"] = overrides
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps(metrics))
    return job


def run(capsys, *args: str) -> tuple[list[list[str]], list[str], list[str]]:
    """``python -m mixfs_torch.analysis sweep ARGS``: the table's header, its body rows (cells)
    and the lines after it."""
    sweep.main([str(a) for a in args])
    out = capsys.readouterr().out.splitlines()
    table = [[c.strip() for c in line.strip("|").split("|")] for line in out
             if line.startswith("|")]
    return table[0], table[2:], [line for line in out if line.startswith("- ")]


def parse_cell(cell: str) -> tuple[float, float, float]:
    mean, interval = cell.split(" [")
    lo, hi = interval.split("]")[0].split(", ")
    return float(mean), float(lo), float(hi)


def summary(per_run: np.ndarray) -> tuple[float, float, float]:
    """What a table cell should say of ``per_run [R]``, rounded as the cell is."""
    lo, hi = bootstrap_ci(per_run)
    return tuple(round(float(v), 4) for v in (per_run.mean(), lo, hi))


@pytest.fixture
def alpha_sweep(tmp_path) -> tuple[Path, dict[float, np.ndarray]]:
    """alpha = 0.05, 0.1 x seed = 0, 1, three runs each; alpha = 0.1 learns better. Returns the
    sweep dir and, per alpha, the returns of its runs, seed 0's then seed 1's ``[6, E]``."""
    rng = np.random.default_rng(0)
    returns = {}
    for alpha, base in ((0.05, -0.4), (0.1, 0.2)):
        parts = []
        for seed in (0, 1):
            r = base + 0.1 * rng.standard_normal((3, EPISODES)) + np.linspace(0, 0.5, EPISODES)
            navigation_job(tmp_path / "sweep" / f"alpha={alpha}" / f"seed={seed}", r,
                           [f"alpha={alpha}", f"seed={seed}", "runs=3", f"episodes={EPISODES}"],
                           seed=seed, alpha=alpha)
            parts.append(r)
        returns[alpha] = np.concatenate(parts)
    return tmp_path / "sweep", returns


# --- the table -------------------------------------------------------------------------------

@pytest.mark.quick
def test_a_2x2_sweep_gives_a_row_per_setting_pooling_its_seeds(alpha_sweep, capsys):
    root, returns = alpha_sweep
    header, rows, notes = run(capsys, root)
    assert header == ["alpha", "agent", "runs", "AUC [95% CI]", "last 20 episodes [95% CI]"]
    assert [row[0] for row in rows] == ["0.1", "0.05"]  # the best AUC first
    assert notes == []
    for row in rows:
        r = returns[float(row[0])]
        assert row[1:3] == ["Dyna-MG(MixFS)", "6"]
        auc, last = parse_cell(row[3]), parse_cell(row[4])
        assert auc == pytest.approx(summary(r.mean(axis=1)), abs=1e-4)
        assert last == pytest.approx(summary(r[:, -20:].mean(axis=1)), abs=1e-4)
        assert auc[1] < auc[0] < auc[2]  # six different runs: a real interval


def test_csv_and_json_give_the_rows_at_full_precision(alpha_sweep, capsys):
    import csv
    import io
    import json

    root, returns = alpha_sweep
    sweep.main([str(root), "--csv"])
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    sweep.main([str(root), "--json"])
    records = json.loads(capsys.readouterr().out)
    assert [r["alpha"] for r in rows] == ["0.1", "0.05"] and [r["alpha"] for r in records] == [
        0.1, 0.05]
    for row, record in zip(rows, records, strict=True):
        r = returns[record["alpha"]]
        assert row["agent"] == record["agent"] == "Dyna-MG(MixFS)"
        assert row["runs"] == "6" and record["runs"] == 6 and record["status"] == "complete"
        lo, hi = bootstrap_ci(r.mean(axis=1))
        assert (record["AUC"], record["AUC_lo"], record["AUC_hi"]) == pytest.approx(
            (r.mean(), lo, hi), rel=1e-12)
        assert float(row["AUC"]) == record["AUC"]  # every digit, in both
        lo, hi = bootstrap_ci(r[:, -20:].mean(axis=1))
        assert (record["last20_return"], record["last20_return_lo"],
                record["last20_return_hi"]) == pytest.approx((r[:, -20:].mean(), lo, hi),
                                                             rel=1e-12)
        assert record["job"] == ";".join(f"alpha={record['alpha']}/seed={s}" for s in (0, 1))


def test_last_sets_the_window_and_the_header_says_it(alpha_sweep, capsys):
    root, returns = alpha_sweep
    header, rows, _ = run(capsys, root, "--last", "5")
    assert header[-1] == "last 5 episodes [95% CI]"
    row = next(r for r in rows if r[0] == "0.05")
    assert parse_cell(row[4]) == pytest.approx(
        summary(returns[0.05][:, -5:].mean(axis=1)), abs=1e-4)


def test_a_stopped_job_is_reported_not_dropped_silently(alpha_sweep, capsys):
    root, returns = alpha_sweep
    job = root / "alpha=0.05" / "seed=1"
    (job / "metrics.json").unlink()
    job.rmdir()
    navigation_job(job, [[0.0] * 12, [0.0] * 13, [0.0] * 12], ["alpha=0.05", "seed=1"], seed=1,
                   alpha=0.05, status="stopped by SIGTERM")
    _, rows, notes = run(capsys, root)
    row = next(r for r in rows if r[0] == "0.05")
    assert row[2] == "3"  # seed 0's runs only
    assert parse_cell(row[3])[0] == pytest.approx(returns[0.05][:3].mean(), abs=1e-4)
    (note,) = notes
    assert str(job) in note and "stopped by SIGTERM after 12 to 13 of 30 episodes" in note


def test_a_job_without_metrics_is_reported(alpha_sweep, capsys):
    root, _ = alpha_sweep
    failed = root / "alpha=0.2" / "seed=0"
    (failed / ".hydra").mkdir(parents=True)  # Hydra's record, and nothing else
    _, rows, notes = run(capsys, root)
    assert len(rows) == 2
    (note,) = notes
    assert note.startswith(f"- {failed}: unfinished: no metrics.json") and "failed" in note


@pytest.mark.quick
def test_runs_held_twice_are_one_run_and_dropped_runs_are_reported(alpha_sweep, capsys):
    root, returns = alpha_sweep
    # the same seed and runs as alpha=0.1/seed=0, in another folder of the same setting
    twice = navigation_job(root / "rerun" / "alpha=0.1" / "seed=0", np.zeros((3, EPISODES)),
                           ["alpha=0.1", "seed=0"])
    # a job that dropped its run 1 (on_nonfinite=drop)
    dropped = navigation_job(root / "alpha=0.2" / "seed=0", np.ones((2, EPISODES)),
                             ["alpha=0.2", "seed=0"], alpha=0.2, runs_kept=[0, 2])
    _, rows, notes = run(capsys, root)
    by_alpha = {row[0]: row for row in rows}
    # seed 0's three runs are each the mean of the first job's and the rerun's zeros
    held = returns[0.1].copy()
    held[:3] /= 2
    assert by_alpha["0.1"][2] == "6"
    assert parse_cell(by_alpha["0.1"][3]) == pytest.approx(summary(held.mean(axis=1)), abs=1e-4)
    assert by_alpha["0.2"][2] == "2"
    # the table says where it averaged (which jobs, which runs), and the runs a job dropped
    averaged, note = notes
    assert averaged == ("- Dyna-MG(MixFS), alpha=0.1: 2 jobs (alpha=0.1/seed=0; "
                        "rerun/alpha=0.1/seed=0) hold the same 3 runs (seed 0: runs 0 to 2)")
    assert str(dropped) in note
    assert "1 of its 3 runs dropped" in note and "run 1: non-finite theta" in note
    assert str(twice) not in note  # in a row, not left out


# --- --group-by ------------------------------------------------------------------------------

@pytest.fixture
def grid_sweep(tmp_path) -> tuple[Path, dict[tuple[float, float], np.ndarray]]:
    """alpha = 0.05, 0.1 x model.lambda_x = 0, 0.5 x seed = 0, 1; two runs per job, each
    setting's returns a constant of its own."""
    returns = {}
    for i, alpha in enumerate((0.05, 0.1)):
        for j, lambda_x in enumerate((0.0, 0.5)):
            value = 0.1 * i + 0.01 * j
            for seed in (0, 1):
                navigation_job(tmp_path / "grid" / f"alpha={alpha},model.lambda_x={lambda_x}"
                               / f"seed={seed}", np.full((2, EPISODES), value + 0.001 * seed),
                               [f"alpha={alpha}", f"model.lambda_x={lambda_x}", f"seed={seed}"],
                               seed=seed, alpha=alpha, lambda_x=lambda_x)
            returns[alpha, lambda_x] = value + 0.001 * np.repeat([0, 1], 2)
    return tmp_path / "grid", returns


def test_group_by_two_keys_gives_four_rows(grid_sweep, capsys):
    root, returns = grid_sweep
    for args in ((), ("--group-by", "alpha,model.lambda_x")):  # the default: both vary
        header, rows, notes = run(capsys, root, *args)
        assert header[:3] == ["alpha", "model.lambda_x", "agent"]
        assert [(r[0], r[1]) for r in rows] == [("0.1", "0.5"), ("0.1", "0.0"),
                                               ("0.05", "0.5"), ("0.05", "0.0")]
        for row in rows:
            assert row[3] == "4"
            expected = summary(returns[float(row[0]), float(row[1])])
            assert parse_cell(row[4]) == pytest.approx(expected, abs=1e-4)
        assert notes == []


def test_group_by_one_key_pools_the_other_counting_each_run_once(grid_sweep, capsys, caplog):
    root, _ = grid_sweep
    with caplog.at_level(logging.WARNING):
        header, rows, _ = run(capsys, root, "--group-by", "alpha")
    assert header[:2] == ["alpha", "agent"]
    # the two lambda_x jobs of a seed hold the same two runs: four runs per alpha, not eight.
    # alpha = 0.05: lambda_x 0 returns 0.001 seed, 0.5 returns 0.01 + 0.001 seed; each run is
    # their mean, 0.005 + 0.001 seed: runs 0.005, 0.005, 0.006, 0.006. A resample of four has
    # mean 0.005 + 0.00025 k, k ~ Bin(4, 1/2): P(k = 0) = 1/16 > 2.5%, so the interval is
    # [0.005, 0.006] (eight runs, counted twice, would give P(k = 0) = 1/256 and a narrower one)
    assert [(r[0], r[2]) for r in rows] == [("0.1", "4"), ("0.05", "4")]
    assert parse_cell(rows[1][3]) == pytest.approx((0.0055, 0.005, 0.006), abs=1e-9)
    assert parse_cell(rows[0][3]) == pytest.approx((0.1055, 0.105, 0.106), abs=1e-9)
    # the pooled jobs differ in what they ran, and the log says so
    assert "differ in model.lambda_x" in caplog.text


def test_navigation_labels_name_the_keys_the_label_does_not_say(grid_sweep, capsys):
    root, _ = grid_sweep
    navigation.main([str(root), "--table-only"])
    labels = [line.split("|")[1].strip() for line in capsys.readouterr().out.splitlines()[2:]]
    assert labels == [f"Dyna-MG(MixFS), alpha={a}, model.lambda_x={x}"
                      for a in (0.05, 0.1) for x in (0.0, 0.5)]


def test_labels_leave_out_what_the_agent_says_and_shades_tell_settings_apart(tmp_path):
    for agent in ("q0", "dyna_mixfs"):
        for alpha in (0.05, 0.1):
            navigation_job(tmp_path / "m" / f"agent={agent},alpha={alpha}" / "seed=0",
                           np.zeros((1, 5)), [f"agent={agent}", f"alpha={alpha}"],
                           agent=AGENTS[agent], alpha=alpha)
    keys, settings = sweeps.settings(sweeps.load([tmp_path / "m"]))
    assert keys == ["agent", "alpha"]
    assert [s.label for s in settings] == [
        "Q(0), alpha=0.05", "Q(0), alpha=0.1", "Dyna-MG(MixFS), alpha=0.05",
        "Dyna-MG(MixFS), alpha=0.1"]
    looks = [s.look["color"] for s in settings]
    assert len(set(looks)) == 4
    assert settings[0].look != style.agent_style(Q0)  # a shade of Q(0)'s grey


def test_unknown_or_bad_group_by_keys_are_clear_errors(grid_sweep, capsys):
    root, _ = grid_sweep
    for main in (sweep.main, lambda argv: navigation.main([*argv, "--table-only"])):
        with pytest.raises(SystemExit) as exit_info:
            main([str(root), "--group-by", "alpah"])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert "no job has a value for 'alpah'" in err
        assert "the keys that vary across these jobs: alpha, model.lambda_x" in err
    with pytest.raises(SystemExit):
        sweep.main([str(root), "--group-by", "alpha,,alpha"])
    assert "distinct keys" in capsys.readouterr().err


def test_group_by_an_identity_field(tmp_path, capsys):
    for i, agent in enumerate(("q0", "dyna_simple", "dyna_mixfs")):
        navigation_job(tmp_path / "m" / f"agent={agent}" / "seed=0", np.full((2, 5), float(i)),
                       [f"agent={agent}"], agent=AGENTS[agent])
    header, rows, _ = run(capsys, tmp_path / "m", "--group-by", "agent.model")
    assert header[0] == "agent.model"
    assert [(r[0], r[1]) for r in rows] == [("mixfs", "Dyna-MG(MixFS)"),
                                           ("simple", "Dyna-MG(Simple)"), ("null", "Q(0)")]


# --- Figs. 4 and 5: the default grouping keeps today's three agents ----------------------------

def fig_sweep(root: Path, fig: str) -> None:
    """A Fig. 4 (or 5) sweep as ``-m experiment=fig4`` writes it: one job per agent."""
    for i, agent in enumerate(("q0", "dyna_simple", "dyna_mixfs")):
        navigation_job(root / f"agent={agent},experiment={fig}" / "seed=0",
                       np.full((2, 10), i + (0.5 if fig == "fig5" and i else 0.0)),
                       [f"agent={agent}", f"experiment={fig}"],
                       agent=AGENTS[agent], reward_sources=fig == "fig5")


def test_a_fig4_sweep_gives_its_three_agents(tmp_path, capsys):
    fig_sweep(tmp_path / "fig4", "fig4")
    header, rows, notes = run(capsys, tmp_path / "fig4")
    assert header[:2] == ["agent", "label"]
    assert [(r[0], r[1], r[2]) for r in rows] == [("dyna_mixfs", "Dyna-MG(MixFS)", "2"),
                                                 ("dyna_simple", "Dyna-MG(Simple)", "2"),
                                                 ("q0", "Q(0)", "2")]
    assert notes == []
    navigation.main([str(tmp_path / "fig4"), "--table-only"])
    table = capsys.readouterr().out.splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == [
        "Q(0)", "Dyna-MG(Simple)", "Dyna-MG(MixFS)"]


def test_fig4_and_fig5_together_hold_q0_once(tmp_path, capsys):
    fig_sweep(tmp_path / "fig4", "fig4")
    fig_sweep(tmp_path / "fig5", "fig5")
    navigation.main([str(tmp_path / "fig4"), str(tmp_path / "fig5"), "--table-only"])
    out = capsys.readouterr().out.splitlines()
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in out[2:]
            if line.startswith("|")]
    assert [(r[0], r[1], r[3]) for r in rows] == [
        ("Q(0)", "2", "0.0000"),
        ("Dyna-MG(Simple)", "2", "1.0000"), ("Dyna-MG(Simple) + reward sources", "2", "1.5000"),
        ("Dyna-MG(MixFS)", "2", "2.0000"), ("Dyna-MG(MixFS) + reward sources", "2", "2.5000")]
    # Q(0)'s Fig. 5 job repeats its Fig. 4 runs: each run once, and the table says so
    assert "- Q(0): 2 jobs (experiment=fig4; experiment=fig5) hold the same 2 runs (seed 0: " \
           "runs 0 to 1)" in out
    _, rows, notes = run(capsys, tmp_path / "fig4", tmp_path / "fig5")
    assert sum(r.count("Q(0)") for r in rows) == 1
    (q0,) = [r for r in rows if "Q(0)" in r]
    assert q0[:3] == ["q0", "fig4 / fig5", "Q(0)"] and q0[3] == "2"
    assert notes == ["- Q(0): 2 jobs (experiment=fig4; experiment=fig5) hold the same 2 runs "
                     "(seed 0: runs 0 to 1)"]


def test_the_figure_tools_name_a_stopped_job_under_the_table(alpha_sweep, capsys):
    root, returns = alpha_sweep
    navigation_job(root / "alpha=0.05" / "seed=2", [[0.0] * 4, [0.0] * 5], ["alpha=0.05",
                   "seed=2"], seed=2, alpha=0.05, status="stopped by SIGINT")
    navigation.main([str(root), "--table-only"])
    out = capsys.readouterr().out.splitlines()
    rows = [line.split("|") for line in out[2:] if line.startswith("|")]
    assert [(r[1].strip(), r[2].strip()) for r in rows] == [
        ("Dyna-MG(MixFS), alpha=0.05", "6"), ("Dyna-MG(MixFS), alpha=0.1", "6")]
    assert out[len(rows) + 3] == "Not in the table (1 of 5 jobs: 1 stopped):"
    assert out[-1].startswith(f"- {root / 'alpha=0.05' / 'seed=2'}: stopped by SIGINT after 4 "
                              "to 5 of 30 episodes; 'resume=")


# --- accuracy sweeps -------------------------------------------------------------------------

def test_an_accuracy_sweep_table(tmp_path, capsys):
    rng = np.random.default_rng(1)
    rms = {}
    for model, scale in (("simple", 0.3), ("mixfs", 0.1)):
        parts = []
        for seed in (0, 1):
            r = scale * (1 + 0.2 * rng.random((3, 50))) / np.sqrt(np.arange(1, 51))
            accuracy_job(tmp_path / "acc" / f"model={model}" / f"seed={seed}", model, r,
                         [f"model={model}", f"seed={seed}"], seed=seed)
            parts.append(r)
        rms[model] = np.concatenate(parts)
    header, rows, _ = run(capsys, tmp_path / "acc", "--at", "10,100,500")
    assert header == ["model", "label", "runs", "N_smp1 = 10", "N_smp1 = 100", "N_smp1 = 500"]
    assert [(r[0], r[1], r[2]) for r in rows] == [("mixfs", "MixFS", "6"),
                                                 ("simple", "Simple", "6")]  # lowest first
    for row in rows:
        r = rms[row[0]]
        assert parse_cell(row[3]) == pytest.approx(summary(r[:, 0]), abs=1e-4)
        assert parse_cell(row[4]) == pytest.approx(summary(r[:, 9]), abs=1e-4)
        # evaluated up to N = 500 exactly
        assert parse_cell(row[5]) == pytest.approx(summary(r[:, 49]), abs=1e-4)
    fig2.main([str(tmp_path / "acc"), "--table-only"])
    assert [line.split("|")[1].strip() for line in capsys.readouterr().out.splitlines()[2:]] \
        == ["Simple", "MixFS"]


def test_options_of_the_other_kind_are_errors(alpha_sweep, tmp_path, capsys):
    root, _ = alpha_sweep
    with pytest.raises(SystemExit):
        sweep.main([str(root), "--at", "10"])
    assert "--at is for accuracy sweeps" in capsys.readouterr().err
    accuracy_job(tmp_path / "acc" / "0", "mixfs", np.ones((1, 3)), ["model=mixfs"])
    with pytest.raises(SystemExit):
        sweep.main([str(tmp_path / "acc"), "--last", "5"])
    assert "--last is for navigation sweeps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sweep.main([str(tmp_path / "acc"), "--at", "10,x"])
    assert "--at '10,x'" in capsys.readouterr().err


def test_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "python -m mixfs_torch.analysis sweep" in out and "--group-by" in out
    assert "agent.model" in out
    # the entry point lists the verb with its description's first sentence
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for verb, line in (("sweep", "Any sweep as a table: one row per setting, best first."),
                       ("fig2", "The models' accuracy on the 1-D system: Figure 2"),
                       ("navigation", "Learning curves of control jobs: Figures 4 and 5")):
        assert f"{verb} {line}" in out


# --- --plot ----------------------------------------------------------------------------------

def test_plot_writes_a_png_of_either_kind(alpha_sweep, tmp_path, capsys):
    root, _ = alpha_sweep
    out = tmp_path / "figures" / "alpha.png"
    run(capsys, root, "--plot", out, "--smooth", "3")
    assert out.read_bytes()[:8] == PNG and out.stat().st_size > 10_000
    accuracy_job(tmp_path / "acc" / "model=simple" / "seed=0", "simple",
                 np.full((2, 20), 0.2), ["model=simple"])
    accuracy_job(tmp_path / "acc" / "model=mixfs" / "seed=0", "mixfs",
                 np.full((2, 20), 0.05), ["model=mixfs"])
    out = tmp_path / "acc.png"
    run(capsys, tmp_path / "acc", "--plot", out)
    assert out.read_bytes()[:8] == PNG and out.stat().st_size > 10_000


# --- overrides -------------------------------------------------------------------------------

def test_bad_overrides_name_the_file(tmp_path, capsys):
    job = navigation_job(tmp_path / "m" / "0", np.zeros((1, 3)), ["alpha=[0.1"])
    with pytest.raises(SystemExit):
        sweep.main([str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert str(job / "metrics.json") in err and "its overrides cannot be read" in err


def test_run_keys_and_hydra_keys_never_group(tmp_path):
    for seed in (0, 1):
        for device in ("cpu", "cuda"):
            navigation_job(tmp_path / "m" / f"{device}-{seed}", np.zeros((1, 3)),
                           [f"seed={seed}", f"device={device}", "hydra/launcher=local"],
                           seed=seed)
    assert sweeps.load([tmp_path / "m"], left_out=[]).swept == []


@pytest.mark.slow
def test_the_docs_sweep_gives_the_docs_table(tmp_path, capsys):
    """The sweep of docs/usage.md (and the README), run as it says, prints the table that page
    shows, to the last digit (the app's own ``main`` with that command line, in this
    process)."""
    import helpers

    page = (helpers.ROOT / "docs" / "usage.md").read_text().splitlines()
    shown = [line for line in page[page.index("## Sweeps"):] if line.startswith("|")][:4]
    assert shown[0].startswith("| alpha | agent ")
    done = helpers.run_main("navigate", "-m", "alpha=0.05,0.1", "seed=0,1", "runs=5",
                            "episodes=50", f"hydra.sweep.dir={tmp_path / 'alpha'}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    sweep.main([str(tmp_path / "alpha"), "--smooth", "5"])
    assert capsys.readouterr().out.splitlines() == shown
