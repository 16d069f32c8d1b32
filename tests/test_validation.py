"""One validation layer: every key of every config group, given a value its rule refuses through
the command line, ends the job cleanly (status 2, one line naming the full key, no traceback,
no job directory), whether the command line's check refuses it before Hydra composes anything
or the job's own check (``config.validate``) does, which refuses each of them too; and the
rules themselves say what they say.

The cases are made from the schema (``mixfs_torch.schema``): every key that has a rule, with
each value the rule gives as refused (``Rule.outside``), under every option of every group.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import typing

import helpers
import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from mixfs_torch import rules, schema
from mixfs_torch.config import ConfigError, keys, validate

# the options of each group under each app, and what shrinks a job that would wrongly start
APPS = {
    "navigate": (schema.ControlConfig, {"model": ["simple", "mixfs", "mixfs3"],
                                        "planner": ["dyna_mg", "dyna_random", "none"],
                                        "env": ["maze2d", "mountain_car", "gym"]},
                 {"runs": "1", "episodes": "1", "tensorboard": "false"}),
    "accuracy": (schema.AccuracyConfig, {"model": ["simple", "mixfs", "mixfs3"],
                                         "env": ["line1d"]},
                 {"runs": "1", "n_samples": "[10]", "tensorboard": "false"}),
}


def keyed_rules(cls: type, prefix: str = "", groups: dict | None = None):
    """``(group choices, full key, rule)`` of every ruled key under ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind, full = hints[f.name], prefix + f.name
        if dataclasses.is_dataclass(kind):
            yield from keyed_rules(kind, f"{full}.", groups)
        elif groups and f.name in groups:
            for option in groups[f.name]:
                sub = schema.GROUPS[f.name][f"{option}_schema"]
                for choice, key, rule in keyed_rules(sub, f"{full}."):
                    yield [f"{f.name}={option}", *choice], key, rule
        if f.metadata.get("rule") is not None:
            yield [], full, f.metadata["rule"]


CASES = [(app, choice, key, value)
         for app, (primary, groups, _) in APPS.items()
         for choice, key, rule in keyed_rules(primary, groups=groups)
         for value in rule.outside]


def case_id(case) -> str:
    app, choice, key, value = case
    return " ".join([app, *choice, f"{key}={value}"])


@pytest.mark.quick
def test_the_cases_cover_every_group_and_the_keys_that_were_missed():
    keys_seen = {(app, key) for app, _, key, _ in CASES}
    for group_key in ("planner.th1", "planner.n_plan", "model.alpha", "env.start", "env.walls",
                      "env.max_steps", "env.goal_radius", "sources.priority", "th1",
                      "planner.order", "model.update_rule", "guard_every", "last_episodes"):
        assert ("navigate", group_key) in keys_seen, group_key
    for group_key in ("model.lambda_x", "env.system.grid_step", "env.features.sigma",
                      "n_samples"):
        assert ("accuracy", group_key) in keys_seen, group_key
    assert len(CASES) > 100


# --- through the command line, as a user runs it --------------------------------------------------

@pytest.fixture(scope="module")
def app_results(tmp_path_factory):
    """Every case, by its id, run by the apps' own ``main`` with its command line when its test
    asks (``helpers.AppCases``)."""
    base = tmp_path_factory.mktemp("cases")
    jobs = {}
    for n, (app, choice, key, value) in enumerate(CASES):
        shrink = [f"{k}={v}" for k, v in APPS[app][2].items() if k != key]
        job_dir = base / f"job{n}"
        jobs[case_id(CASES[n])] = {"app": app, "dir": str(job_dir),
                                   "overrides": [*choice, f"{key}={value}", *shrink,
                                                 f"hydra.run.dir={job_dir}"]}
    return helpers.AppCases(jobs, base)


@pytest.mark.parametrize("case", CASES, ids=map(case_id, CASES))
def test_every_refused_value_ends_the_job_cleanly_naming_its_key(app_results, case):
    _, _, key, value = case
    result = app_results[case_id(case)]
    assert result["code"] == 2, result["stderr"]
    lines = [line for line in result["stderr"].splitlines() if f"config key '{key}' = " in line]
    assert lines and "is not allowed: " in lines[0], result["stderr"]
    assert "Traceback" not in result["stderr"]
    assert result["stdout"] == ""
    assert not result["job_dir_left"]


@pytest.fixture(scope="module")
def composed_choices():
    """Each app's config under each choice of group options of the cases, composed once when
    a case first asks for it."""
    return {}


@pytest.mark.parametrize("case", CASES, ids=map(case_id, CASES))
def test_every_refused_value_is_refused_by_the_jobs_own_check(composed_choices, case):
    """The same cases given to ``config.validate``, the check a job makes of its composed config
    (the command line's check, above, refuses most of them before Hydra composes anything):
    the value set into the composed config as an override sets it, each refused naming its
    key."""
    app, choice, key, value = case
    if (app, *choice) not in composed_choices:
        composed_choices[(app, *choice)] = helpers.compose(app, *choice)
    cfg = copy.deepcopy(composed_choices[(app, *choice)])
    parsed = OverridesParser.create().parse_override(f"{key}={value}").value()
    OmegaConf.update(cfg, key, parsed, merge=True)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert any(line.startswith(f"config key '{key}' = ") and "is not allowed: " in line
               for line in str(err.value).splitlines()), str(err.value)


# --- the same rule however the value arrives -----------------------------------------------------

@pytest.mark.quick
def test_a_top_level_key_and_the_group_key_it_feeds_are_both_named():
    with pytest.raises(ConfigError) as err:
        validate(helpers.compose("navigate", "th1=5"))
    assert str(err.value).splitlines() == [
        "config key 'th1' = 5.0 is not allowed: a number in [0, 1]",
        "config key 'planner.th1' = 5.0 (set by 'th1') is not allowed: a number in [0, 1]"]
    # the copy of a top-level key is refused as such: one value, one key
    with pytest.raises(ConfigError) as err:
        validate(helpers.compose("navigate", "planner.th1=5"))
    assert str(err.value) == ("config key 'planner.th1' = 5.0 is not allowed: it is set by 'th1' "
                              "(= 0.2): one value, one key; give th1=5.0 instead")


@pytest.mark.quick
def test_a_preset_value_is_checked_like_a_command_line_one(tmp_path):
    preset = tmp_path / "conf"
    (preset / "experiment").mkdir(parents=True)
    (preset / "experiment" / "bad.yaml").write_text("# @package _global_\nsources:\n"
                                                    "  priority: -3\n")
    cfg = helpers.compose("navigate", f"hydra.searchpath=[file://{preset}]", "experiment=bad")
    with pytest.raises(ConfigError, match="'sources.priority' = -3.0 is not allowed: null, or "
                                          "a number > 0"):
        validate(cfg)


@pytest.mark.quick
def test_the_constructors_refuse_in_the_same_words():
    from mixfs_torch.agent import DynaMG

    with pytest.raises(rules.BadValue, match=r"^th1 = 5 is not allowed: a number in \[0, 1\]$"):
        DynaMG(1, 4, 5, th1=5, th2=0.3, gamma=0.9, alpha=0.1)
    with pytest.raises(ConfigError, match="^config key 'planner.th1' = 5 is not allowed: "
                                          r"a number in \[0, 1\]$"):
        with keys("planner."):
            DynaMG(1, 4, 5, th1=5, th2=0.3, gamma=0.9, alpha=0.1)


@pytest.mark.quick
def test_a_value_only_the_task_can_judge_is_refused_by_its_key(tmp_path):
    # the source points' dimension is the task's: refused while the job is built, before a step
    from mixfs_torch.experiments.control import train

    cfg = helpers.compose("navigate", "reward_sources=true", "sources.states=[[0.5,0,1]]",
                          runs=1, episodes=1)
    with pytest.raises(ConfigError, match="'sources.states' = .* the task's 2 coordinates"):
        train(cfg, tmp_path / "job")
    assert not (tmp_path / "job").exists()


# --- the rules -----------------------------------------------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("rule, good, bad", [
    (rules.number(0, 1), [0, 0.5, 1], [-0.1, 1.1, float("nan"), True, "0.5"]),
    (rules.number(0, 1, high_open=True), [0, 0.99], [1, -1e-9]),
    (rules.number(0, low_open=True), [1e-12, 3], [0, -1, float("inf")]),
    (rules.integer(1), [1, 7], [0, -1, 1.0, True]),
    (rules.one_of(["a", "b"]), ["a", "b"], ["c", None]),
    (rules.optional(rules.integer(1)), [None, 2], [0]),
    (rules.segments(), [None, [], [[0, 0, 1, 1]]], [[[0, 0, 0, 0]], [[0, 0, 1]], [0.5]]),
    (rules.points(), [[[1.0, 2.0]], [[0, 0], [1, 1]]], [[], [[0, 0], [1]], [[float("nan")]]]),
])
def test_rules_pass_what_they_allow_and_refuse_the_rest(rule, good, bad):
    for value in good:
        assert rule.ok(value), value
    for value in bad:
        assert not rule.ok(value), value


@pytest.mark.quick
def test_rules_with_siblings_read_them():
    inside = rules.point_inside("bound", 2)
    assert inside.ok([0.5, -0.5], bound=1.0) and not inside.ok([0.5, -1.5], bound=1.0)
    assert inside.words(bound=2.0) == "a point of 2 numbers, each in [-2.0, 2.0]"
    with pytest.raises(rules.BadValue, match=r"walls\[1\] = \[0, 0, 0, 0\]"):
        rules.segments().check("walls", [[0, 0, 1, 1], [0, 0, 0, 0]])


@pytest.mark.quick
def test_every_choice_rule_is_its_table():
    from mixfs_torch.choices import DTYPES, MAPS, OnNonFinite, PlanOrder, UpdateRule

    def allowed(cls, name):
        return rules.rule_of(cls, name)

    for cls, name, table in ((schema.DynaMGConfig, "order", [o.value for o in PlanOrder]),
                             (schema.MixFSConfig, "update_rule", [u.value for u in UpdateRule]),
                             (schema.Maze2DConfig, "map", list(MAPS)),
                             (schema.CommonConfig, "dtype", list(DTYPES)),
                             (schema.ControlConfig, "on_nonfinite",
                              [o.value for o in OnNonFinite])):
        rule = allowed(cls, name)
        assert all(rule.ok(choice) for choice in table) and not rule.ok("no_such_choice")


@pytest.mark.quick
def test_a_resumed_config_is_checked_against_the_schema():
    plain = OmegaConf.create(OmegaConf.to_container(helpers.compose("navigate", "runs=0")))
    with pytest.raises(ConfigError, match="'runs' = 0"):
        validate(plain, schema.ControlConfig)
    with pytest.raises(TypeError, match="structured config"):
        validate(plain)


def test_a_class_path_that_does_not_import_says_the_modules_own_error(tmp_path):
    """``_target_`` of a module that fails to import: its own error line, the file and line of
    a syntax error, before any job starts."""
    (tmp_path / "broken_import.py").write_text("import no_such_package\nclass Model: pass\n")
    (tmp_path / "broken_syntax.py").write_text("class Model:\n    def f(self) return 1\n")
    (tmp_path / "fine.py").write_text("VALUE = 1\n")
    rule, paths = rules.importable(), ("broken_import.Model", "broken_syntax.Model",
                                       "fine.Model", "fine.VALUE", "Model")
    sys.path.insert(0, str(tmp_path))
    try:
        said = {path: rule.words(path) for path in paths}
        assert not any(rule.ok(path) for path in said)
    finally:
        sys.path.remove(str(tmp_path))
    assert said["broken_import.Model"].endswith(
        "(importing broken_import failed: ModuleNotFoundError: No module named "
        "'no_such_package')")
    assert f"SyntaxError: expected ':' ({tmp_path / 'broken_syntax.py'}, line 2)" in \
        said["broken_syntax.Model"]
    assert said["fine.Model"].endswith("(module fine has no Model)")
    assert said["fine.VALUE"].endswith("(fine.VALUE is not a class)")
    assert "a module and a class" in said["Model"]
    done = helpers.run_app("navigate", tmp_path, "model._target_=broken_import.Model",
                           "runs=1", "episodes=1")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "No module named 'no_such_package'" in done.stderr
    assert not (tmp_path / "job").exists()
