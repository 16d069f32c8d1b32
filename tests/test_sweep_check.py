"""Refuse before running: every job of a sweep is checked before the first starts, a value of
the wrong type is refused like any other, and ``--check`` checks without running.

The refusals expected here are the rules' own words (``mixfs_torch.rules``) and the counts of
the grids given, worked out by hand; the grid's expansion is held to Hydra's basic sweeper
itself, so that a change of Hydra's shows here.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import helpers
import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser

from mixfs_torch import cli, preflight
from mixfs_torch.config import ConfigError
from mixfs_torch.refusals import type_refusals

SMALL = ["runs=1", "episodes=1", "tensorboard=false"]


def run_main(app: str, tmp_path: Path, *args: str) -> tuple[int, str, str]:
    """The app's ``main`` with ``args`` as its command line, in this process, run from
    ``tmp_path``: its exit status, stdout and stderr."""
    done = helpers.run_main(app, *args, cwd=tmp_path)
    return done.returncode, done.stdout, done.stderr


# --- the whole grid before the first job ------------------------------------------------------

def test_one_bad_point_refuses_the_sweep_before_any_job_in_a_real_process(tmp_path):
    sweep = tmp_path / "sweep"
    done = subprocess.run([sys.executable, "-m", "mixfs_torch.navigate", "-m",
                           "th2=0.1,0.2,1.5,0.3", *SMALL, f"hydra.sweep.dir={sweep}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [
        "the sweep is refused before any job starts: 1 of its 4 jobs would be refused",
        "job 2 (th2=1.5): config key 'th2' = 1.5 is not allowed: a number in [0, 1]; config key "
        "'planner.th2' = 1.5 (set by 'th2') is not allowed: a number in [0, 1]"]
    assert done.stdout == ""
    assert not sweep.exists() and list(tmp_path.iterdir()) == []  # no folder, no outputs/


@pytest.mark.parametrize("launcher", ["basic", "local", "local_submitit"])
def test_every_launcher_is_refused_before_it_starts_a_job(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    code, out, err = run_main("navigate", tmp_path, "-m", f"hydra/launcher={launcher}",
                              "agent=q0,dyna_simple", "tau=0.1,-1", *SMALL,
                              f"hydra.sweep.dir={sweep}")
    assert code == 2 and out == ""
    lines = err.strip().splitlines()[-3:]
    assert lines == [
        "the sweep is refused before any job starts: 2 of its 4 jobs would be refused",
        "job 1 (agent=q0 tau=-1): config key 'tau' = -1.0 is not allowed: a number > 0",
        "job 3 (agent=dyna_simple tau=-1): config key 'tau' = -1.0 is not allowed: a number > 0"]
    assert not sweep.exists()


def test_slurm_is_checked_before_it_submits_leaving_the_machine_to_the_job(tmp_path):
    """The jobs of ``hydra/launcher=slurm`` run elsewhere: a GPU this machine lacks is the
    job's machine's to have, but every other rule holds before anything is submitted."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = tmp_path / "sweep"
    code, _, err = run_main("navigate", tmp_path, "-m", "hydra/launcher=slurm", "device=cuda",
                            "th1=0.5,2", *SMALL, f"hydra.sweep.dir={sweep}")
    assert code == 2, err
    assert "job 1 (th1=2): config key 'th1' = 2.0 is not allowed: a number in [0, 1]" in err
    assert "device" not in err and not sweep.exists()
    code, out, err = run_main("navigate", tmp_path, "--check", "-m", "hydra/launcher=slurm",
                              "device=cuda", "th1=0.5,0.6", *SMALL)
    assert code == 0, err
    assert out.startswith("2 jobs checked before the first starts: every value allowed")
    assert "checked as each job starts where it runs" in out


def test_slurm_outside_a_cluster_is_refused_in_one_line_once_its_values_pass(tmp_path):
    """Where no ``srun`` is on the ``PATH`` (submitit's own test of a Slurm cluster), the Slurm
    launcher cannot submit: one line naming what is missing and the launchers that run here,
    exit status 2, no folder; a bad value is still said first, and ``--check`` says the line
    under its own, exit 0 (values can be checked away from the cluster)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    if shutil.which("srun"):
        pytest.skip("this machine is in a Slurm cluster: the launcher submits from here")
    sweep = tmp_path / "sweep"
    code, out, err = run_main("navigate", tmp_path, "-m", "hydra/launcher=slurm",
                              "th1=0.5,0.6", *SMALL, f"hydra.sweep.dir={sweep}")
    assert code == 2 and out == "" and "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        "hydra/launcher=slurm: this machine is not in a Slurm cluster (no srun on its PATH), so "
        "no job can be submitted from here; run the sweep on the cluster, or here with "
        "hydra/launcher=local (or hydra/launcher=local_submitit, the cluster's path on this "
        "machine)")
    assert not sweep.exists()
    code, _, err = run_main("navigate", tmp_path, "-m", "hydra/launcher=slurm", "th1=0.5,2",
                            *SMALL, f"hydra.sweep.dir={sweep}")
    assert code == 2 and "job 1 (th1=2)" in err and "srun" not in err
    code, out, _ = run_main("navigate", tmp_path, "--check", "-m", "hydra/launcher=slurm",
                            "th1=0.5,0.6", *SMALL)
    assert code == 0
    assert out.splitlines()[1].startswith("hydra/launcher=slurm: this machine is not in a Slurm")


def test_here_a_device_is_checked_against_this_machine(tmp_path):
    import torch

    from mixfs_torch.experiments.control import preflight as check

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: device=cuda is allowed here")
    cfg = helpers.compose("navigate", "device=cuda", runs=1, episodes=1)
    check(cfg, here=False)  # elsewhere: the job's machine decides
    with pytest.raises(ConfigError, match="'device' = 'cuda' is not allowed: cpu, or cuda"):
        check(cfg, here=True)


def test_what_only_the_task_or_the_memory_can_judge_is_refused_before_any_job(
        tmp_path, monkeypatch):
    """The units limit (the features), the source points' dimension (the task) and the memory
    estimate, each refused for its own jobs, with nothing started."""
    from mixfs_torch import memory

    # MixFS in the maze at 8 x 8 units: 4 actions x 4 matrices of 64 x 64 float64, 512 KiB a
    # run; with 512 MiB kept for the rest, 600 MiB free takes (600 - 512) MiB / 512 KiB = 176
    monkeypatch.setattr(memory, "available", lambda device="cpu": 600 * 2**20)
    sweep = tmp_path / "sweep"
    code, _, err = run_main(
        "navigate", tmp_path, "-m", "env.features.n_per_axis=8,40", "runs=1,200",
        "reward_sources=true", "sources.states=[[0.5,0.5]],[[0.5,0,1]]", "episodes=1",
        f"hydra.sweep.dir={sweep}")
    assert code == 2 and not sweep.exists()
    lines = err.strip().splitlines()
    heading = "the sweep is refused before any job starts: 7 of its 8 jobs would be refused"
    refused = lines[lines.index(heading) + 1:]
    units = ("config key 'env.features.n_per_axis' = [40, 40] is not allowed: at most "
             "max_units = 1024 units in all, but 40 x 40 = 1600")
    runs = ("config key 'runs' = 200 is not allowed: the job needs about 612 MiB and 600 MiB "
            "is available: 200 runs x 512 KiB per run")
    states = ("config key 'sources.states' = [[0.5, 0.0, 1.0]] is not allowed: a non-empty list "
              "of points of the task's 2 coordinates")
    expected = [  # the features first, then the memory, then the sources, as a job checks them
        (1, "env.features.n_per_axis=8 runs=1 sources.states=[[0.5,0,1]]", states),
        (2, "env.features.n_per_axis=8 runs=200 sources.states=[[0.5,0.5]]", runs),
        (3, "env.features.n_per_axis=8 runs=200 sources.states=[[0.5,0,1]]", runs),
        (4, "env.features.n_per_axis=40 runs=1 sources.states=[[0.5,0.5]]", units),
        (5, "env.features.n_per_axis=40 runs=1 sources.states=[[0.5,0,1]]", units),
        (6, "env.features.n_per_axis=40 runs=200 sources.states=[[0.5,0.5]]", units),
        (7, "env.features.n_per_axis=40 runs=200 sources.states=[[0.5,0,1]]", units)]
    assert len(refused) == len(expected)
    for line, (number, overrides, reason) in zip(refused, expected, strict=True):
        assert line.startswith(f"job {number} ({overrides}): {reason}"), line
    assert "at most 176 runs fit (runs=176)" in refused[1]


def test_a_long_list_is_summarised_after_the_first_ten(tmp_path):
    # 40 values of th2 by two of gamma: th2 above 1 at 20 of them (both gammas), gamma 1
    # refused at all 40: 60 jobs, the first ten at gamma 1 with th2 = 0.05, .., 0.5
    th2 = ",".join(f"{0.05 * n:g}" for n in range(1, 41))
    code, _, err = run_main("navigate", tmp_path, "--check", "-m", f"th2={th2}",
                            "gamma=0.9,1")
    assert code == 2
    lines = err.strip().splitlines()
    start = lines.index("the sweep is refused before any job starts: 60 of its 80 jobs would "
                        "be refused")
    shown = lines[start + 1:start + 11]
    assert [s.split(" (", 1)[0] for s in shown] == [f"job {n}" for n in range(1, 21, 2)]
    assert shown[0].startswith("job 1 (th2=0.05 gamma=1): config key 'gamma' = 1.0 is not "
                               "allowed: a number in [0, 1)")
    # the other 50: gamma = 1 at th2 = 0.55, .., 2 (30 jobs), th2 above 1 at both gammas (40)
    assert lines[start + 11:] == ["... and 50 more jobs refused: 40 for 'th2', 40 for "
                                  "'planner.th2', 30 for 'gamma', 30 for 'planner.gamma'"]


def test_a_job_refused_as_it_starts_fails_only_itself(tmp_path, capsys):
    """What the sweep's check cannot know (a constructor of one's own refusing a value the
    schema allows) is refused as the job starts: that job fails, the others run, and the
    analysis lists it with the reason."""
    (tmp_path / "picky.py").write_text(
        "from mixfs_torch.models import SimpleDynamics\n"
        "from mixfs_torch.rules import BadValue\n\n"
        "class Picky(SimpleDynamics):\n"
        "    def __init__(self, features, n_actions, alpha, **kw):\n"
        "        if alpha > 0.15:\n"
        "            raise BadValue('alpha', alpha, 'at most 0.15 for this model')\n"
        "        super().__init__(features, n_actions, alpha, **kw)\n")
    sweep = tmp_path / "sweep"
    done = subprocess.run([sys.executable, "-m", "mixfs_torch.navigate", "-m",
                           "hydra/launcher=basic", "model=simple", "model._target_=picky.Picky",
                           "alpha=0.2,0.1", *SMALL, f"hydra.sweep.dir={sweep}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(
                              p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p)})
    assert done.returncode != 0
    assert "config key 'model.alpha' = 0.2 is not allowed: at most 0.15" in done.stderr
    assert "Traceback" not in done.stderr
    finished = sorted(p.parent.parent.name for p in sweep.rglob("metrics.json"))
    # (Hydra's sweeper writes the value of a plain override as Python does: False)
    assert finished == ["alpha=0.1,episodes=1,model._target_=picky.Picky,model=simple,runs=1,"
                        "tensorboard=False"]
    (line,) = (sweep / "failed.jsonl").read_text().splitlines()
    record = json.loads(line)
    assert (record["job"], record["status"]) == (0, "failed")
    assert record["reason"] == "config key 'model.alpha' = 0.2 is not allowed: at most 0.15 " \
        "for this model"
    from mixfs_torch.analysis import sweep as table

    table.main([str(sweep)])
    out = capsys.readouterr().out.splitlines()
    assert out[-2:] == [
        "Not in the table (1 of 2 jobs: 1 failed):",
        f"- {sweep}/alpha=0.2,episodes=1,model._target_=picky.Picky,model=simple,runs=1,"
        "tensorboard=False/seed=0: failed: config key 'model.alpha' = 0.2 is not allowed: at "
        "most 0.15 for this model"]


# --- --check ----------------------------------------------------------------------------------

@pytest.mark.quick
def test_check_runs_nothing_and_says_so(tmp_path):
    code, out, err = run_main("navigate", tmp_path, "--check", "th2=0.5")
    assert (code, err.strip().splitlines()[-1:]) == (0, [])
    assert out.startswith("1 job checked before the first starts: every value allowed (")
    assert out.rstrip().endswith("; --check: none is run")
    code, out, _ = run_main("accuracy", tmp_path, "--check", "-m", "experiment=fig2")
    assert code == 0 and out.startswith("3 jobs checked before the first starts")
    code, out, err = run_main("navigate", tmp_path, "--check", "-m", "th2=2,0.5")
    assert code == 2 and out == ""
    assert "job 0 (th2=2): config key 'th2' = 2.0 is not allowed" in err
    # a plain value that its rule refuses is refused by the command line's check, in a job or
    # a sweep
    code, out, err = run_main("navigate", tmp_path, "--check", "-m", "th2=2")
    assert (code, out, err) == (2, "", "config key 'th2' = 2.0 is not allowed: a number in "
                                       "[0, 1]\n")
    assert list(tmp_path.iterdir()) == []  # nothing made: no outputs/


def test_the_presets_pass_their_own_check(tmp_path):
    counts = {}
    for app, preset in (("navigate", "fig4"), ("navigate", "fig5"),
                        ("control", "classic_control"), ("accuracy", "ablation_update_rule")):
        code, out, err = run_main(app, tmp_path, "--check", "-m", f"experiment={preset}")
        assert code == 0, err
        counts[preset] = int(out.split(" ", 1)[0])
    # Q(0), Simple and MixFS; the suite's 3 tasks by 4 agents; the ablation's two rules
    assert counts == {"fig4": 3, "fig5": 3, "classic_control": 12,
                      "ablation_update_rule": 2}


# --- a value of the wrong type ----------------------------------------------------------------

def test_a_wrong_type_is_one_line_and_status_2_in_a_real_process(tmp_path):
    done = helpers.run_app("navigate", tmp_path, "runs=abc")
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr == "config key 'runs' = 'abc' is not allowed: an integer >= 1\n"
    assert not (tmp_path / "job").exists()


@pytest.mark.quick
@pytest.mark.parametrize("app, overrides, lines", [
    ("navigate", ["episodes=1.5"], ["config key 'episodes' = 1.5 is not allowed: an integer "
                                    ">= 1"]),
    ("navigate", ["alpha=fast"], ["config key 'alpha' = 'fast' is not allowed: a number > 0"]),
    ("navigate", ["tensorboard=maybe"], ["config key 'tensorboard' = 'maybe' is not allowed: "
                                         "true or false"]),
    ("navigate", ["threads=two"], ["config key 'threads' = 'two' is not allowed: null, or an "
                                   "integer >= 1"]),
    ("navigate", ["model.alpha=fast"], ["config key 'model.alpha' = 'fast' is not allowed: a "
                                        "number > 0"]),
    ("navigate", ["env.goal=abc"], ["config key 'env.goal' = 'abc' is not allowed: a point of "
                                    "2 finite numbers"]),
    ("navigate", ["sources.rewards=[1,x]"], ["config key 'sources.rewards' = [1, 'x'] is not "
                                             "allowed: a list of numbers"]),
    ("navigate", ["-m", "runs=2,abc,1.5"], [
        "config key 'runs' = 'abc' (in 'runs=2,abc,1.5') is not allowed: an integer >= 1",
        "config key 'runs' = 1.5 (in 'runs=2,abc,1.5') is not allowed: an integer >= 1"]),
    ("accuracy", ["n_samples=[10,ten]"], ["config key 'n_samples' = [10, 'ten'] is not "
                                          "allowed: a non-empty list of integers >= 1"]),
    ("control", ["env=gym", "env.action_repeat=once"], [
        "config key 'env.action_repeat' = 'once' is not allowed: an integer >= 1"]),
])
def test_a_wrong_type_is_refused_like_any_other_value(tmp_path, app, overrides, lines):
    code, out, err = run_main(app, tmp_path, *overrides)
    assert (code, out, err.splitlines()) == (2, "", lines)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.quick
def test_values_of_the_right_type_pass_the_type_check():
    parser = OverridesParser.create()
    given = ["runs=5", "episodes=10", "alpha=1", "tensorboard=true", "threads=null",
             "model.alpha=0.2", "env.goal=[0.5,0]", "seed=0,1,2"]
    assert type_refusals("navigate", parser.parse_overrides(given)) == []
    # a value that its type takes but its rule refuses is the rule's to refuse, later: in the
    # job, or in the command line's check before Hydra (``rules=True``)
    assert type_refusals("navigate", parser.parse_overrides(["runs=0"])) == []
    assert type_refusals("navigate", parser.parse_overrides(["runs=0"]), rules=True) == [
        "config key 'runs' = 0 is not allowed: an integer >= 1"]


# --- the grid, as Hydra's basic sweeper makes it ----------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("given", [
    ["a=1,2", "b=x", "c=range(0,3)"],
    ["agent=q0,dyna_simple", "seed=0,1", "agent=dyna_mixfs"],  # the later agent replaces
    ["+x=1,2", "~y", "z=[1,2]", "w='a,b'", "hydra.launcher.n_jobs=1,2"],
    [],
])
def test_the_grid_is_the_basic_sweepers(given):
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    parsed = OverridesParser.create().parse_overrides(given)
    (hydra_jobs,) = BasicSweeper.split_arguments(parsed, None)
    assert preflight.points(parsed) == hydra_jobs


@pytest.mark.quick
def test_the_grid_by_hand():
    parsed = OverridesParser.create().parse_overrides(["a=1,2", "b=x", "c=range(0,2)"])
    assert preflight.points(parsed) == [
        list(job) for job in itertools.product(["a=1", "a=2"], ["b=x"], ["c=0", "c=1"])]
    with pytest.raises(ValueError, match="lists and ranges only"):
        preflight.points(OverridesParser.create().parse_overrides(["a=interval(0,1)"]))


@pytest.mark.quick
@pytest.mark.parametrize("given, exclude", [
    (["th2=0.3", "seed=3", "runs=1", "+x=1", "agent=q0"], ["seed", "resume"]),
    (["b=2", "a=1", "c=[1,2]", "d='x y'"], []),
    ([], ["seed"]),
])
def test_override_dirname_is_hydras(given, exclude):
    from hydra._internal.config_loader_impl import get_overrides_dirname

    parsed = OverridesParser.create().parse_overrides(given)
    for item_sep, kv_sep in ((",", "="), ("/", ":")):
        assert preflight.override_dirname(parsed, exclude, item_sep, kv_sep) == \
            get_overrides_dirname(parsed, exclude, item_sep, kv_sep)
    by_hand = {"th2=0.3": "+x=1,agent=q0,runs=1,th2=0.3", "b=2": "a=1,b=2,c=[1,2],d='x y'"}
    if given and given[0] in by_hand:
        assert preflight.override_dirname(parsed, exclude, ",", "=") == by_hand[given[0]]


@pytest.mark.quick
def test_hydras_command_line_is_read_as_the_apps_expect():
    """``cli.hydra_arguments`` is the one use of Hydra's internal parser: what it reads."""
    parsed = cli.hydra_arguments(["-m", "--config-name", "mine", "--config-dir", "there",
                                  "th2=0.5", "seed=1,2"])
    assert (parsed.multirun, parsed.config_name, parsed.config_dir, parsed.overrides,
            parsed.shell_completion) == (True, "mine", "there", ["th2=0.5", "seed=1,2"], False)
    assert cli.hydra_arguments(["-sc", "install=bash"]).shell_completion
