"""What each app's command line may say: an unknown key (also with ``+``), an option of
another app and a group the app does not take are refused before a job starts, with the nearest
real key or the options there are; ``--help`` lists only what the app takes."""

from __future__ import annotations

import helpers
import pytest

from mixfs_torch.config import ConfigError, validate
from mixfs_torch.refusals import refusals

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

# app, overrides, a line the refusal must hold
REFUSED = [
    ("navigate", ["alpah=0.05"],
     "config key 'alpah' (in 'alpah=0.05') is not a key of navigate; the nearest is 'alpha'"),
    ("navigate", ["+alpah=0.05"],
     "config key 'alpah' (in '+alpah=0.05') is not a key of navigate; the nearest is 'alpha'"),
    ("navigate", ["++gama=0.5"],
     "config key 'gama' (in '++gama=0.5') is not a key of navigate; the nearest is 'gamma'"),
    ("navigate", ["env.features.n_per_axs=3"],
     "config key 'env.features.n_per_axs' (in 'env.features.n_per_axs=3') is not a key of "
     "navigate; the nearest is 'env.features.n_per_axis'"),
    ("navigate", ["model=simple", "model.lambda_x=0.5"],
     "config key 'model.lambda_x' (in 'model.lambda_x=0.5') is not a key of model=simple; the "
     "nearest is 'model.alpha'"),
    ("navigate", ["agent=dyna_simple", "+model.lambda_x=0.5"],
     "config key 'model.lambda_x' (in '+model.lambda_x=0.5') is not a key of model=simple"),
    ("navigate", ["env=line1d"],
     "env=line1d is not an option of navigate: env takes acrobot, cartpole, gym, maze2d, "
     "mountain_car"),
    ("control", ["experiment=fig2"], "experiment=fig2 is not an option of control: "),
    ("accuracy", ["env=maze2d"], "env=maze2d is not an option of accuracy: env takes line1d"),
    ("accuracy", ["agent=q0"],
     "'agent=q0': agent is not a group of accuracy; its groups are env, experiment, model, "
     "optimizer"),
    ("accuracy", ["n_sample=[10]"],
     "config key 'n_sample' (in 'n_sample=[10]') is not a key of accuracy; the nearest is "
     "'n_samples'"),
]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Every refused case, and a sweep with an unknown key, run by the apps' own ``main`` when
    a test asks (``helpers.AppCases``), by their place in the list."""
    base = tmp_path_factory.mktemp("cli")
    cases = [{"app": app, "dir": str(base / f"job{n}"),
              "overrides": [*overrides, f"hydra.run.dir={base / f'job{n}'}"]}
             for n, (app, overrides, _) in enumerate(REFUSED)]
    cases.append({"app": "navigate", "dir": str(base / "sweep"),
                  "overrides": ["-m", "alpha=0.05,0.1", "th3=0.1", "runs=1", "episodes=1",
                                f"hydra.sweep.dir={base / 'sweep'}"]})
    cases += [{"app": app, "dir": str(base / "none"), "overrides": ["--help"]}
              for app in ("navigate", "accuracy")]
    return helpers.AppCases(dict(enumerate(cases)), base)


@pytest.mark.parametrize("n", range(len(REFUSED)),
                         ids=[f"{a} {' '.join(o)}" for a, o, _ in REFUSED])
def test_a_bad_key_or_option_exits_2_naming_it_before_any_job(results, n):
    result, (_, _, line) = results[n], REFUSED[n]
    assert result["code"] == 2, result["stderr"]
    assert line in result["stderr"]
    assert "Traceback" not in result["stderr"] and result["stdout"] == ""
    assert not result["job_dir_left"]


def test_a_sweep_with_an_unknown_key_launches_nothing(results):
    result = results[len(REFUSED)]
    assert result["code"] == 2
    assert "config key 'th3' (in 'th3=0.1') is not a key of navigate; the nearest is" in \
        result["stderr"]
    assert not result["job_dir_left"]  # not even the sweep's folder


def test_help_lists_only_what_the_app_takes(results):
    navigate, accuracy = (results[n]["stdout"] for n in (len(REFUSED) + 1, len(REFUSED) + 2))
    for out in (navigate, accuracy):
        groups = out.split("== Configuration groups ==")[1].split("== Config ==")[0]
        assert "_schema" not in groups
    groups = {line.split(": ")[0]: line.split(": ")[1].split(", ")
              for line in navigate.splitlines() if ": " in line and line.split(": ")[0] in
              ("agent", "env", "experiment", "model", "optimizer", "planner")}
    assert groups["env"] == ["acrobot", "cartpole", "gym", "maze2d", "mountain_car"]
    assert groups["planner"] == ["dyna_mg", "dyna_random", "none"]
    assert "fig4" in groups["experiment"] and "fig2" not in groups["experiment"]
    assert "beyond_paper_accuracy" not in groups["experiment"]
    assert "ablation_update_rule" in groups["experiment"]  # a preset both apps take
    lines = accuracy.split("== Config ==")[0].splitlines()
    assert "env: line1d" in lines
    assert not [line for line in lines if line.startswith(("agent:", "planner:"))]
    experiments = next(line for line in lines if line.startswith("experiment:"))
    assert "fig2" in experiments and "fig4" not in experiments
    assert "ablation_update_rule" in experiments


def test_options_of_a_config_dir_of_ones_own_are_left_to_hydra():
    assert refusals("navigate", ["experiment=null", "agent=null"]) == []
    assert refusals("navigate", ["experiment=mine"]) == [
        "experiment=mine is not an option of navigate: experiment takes ablation_autograd, "
        "ablation_update_rule, beyond_paper, beyond_paper_mountain_car, classic_control, fig4, "
        "fig5, "
        "mountain_car, mountain_car_bridge"]
    assert refusals("navigate", ["hydra.searchpath=[file://elsewhere]",
                                     "experiment=mine"]) == []
    assert refusals("navigate", ["experiment=mine"], elsewhere=True) == []
    # another app's option is refused all the same
    assert refusals("navigate", ["experiment=fig2"], elsewhere=True) != []
    # a primary config of one's own is Hydra's to check
    assert refusals("my_own_app", ["alpah=0.05"]) == []


def test_keys_under_an_open_dictionary_stay_free():
    assert refusals("control", ["env=gym", "env.id=my_module:MyEnv-v0",
                                    "+env.kwargs.size=5", "+env.kwargs.shape.width=2"]) == []
    validate(helpers.compose("control", "env=gym", "+env.kwargs.size=5"))


def test_what_the_command_line_cannot_show_is_refused_when_the_config_is_checked():
    # a key added where no option of the group has it, through a choice made elsewhere
    with pytest.raises(ConfigError, match=r"^config key 'model\.lambda_x' is not a key of "
                                          r"model; the nearest is 'model\.alpha'$"):
        validate(helpers.compose("navigate", "agent=dyna_simple", "+model.lambda_x=0.5"))
    with pytest.raises(ConfigError, match="^config key 'env' is not allowed: this app takes "
                                          "env=line1d, not a task of Maze2DConfig$"):
        validate(helpers.compose("accuracy", "env=maze2d"))
    # a resumed job's config is what ran: a key today's schema lacks does not stop it
    from omegaconf import OmegaConf

    from mixfs_torch import schema

    plain = OmegaConf.create({**OmegaConf.to_container(helpers.compose("navigate")),
                              "retired_key": 1})
    validate(plain, schema.ControlConfig)
