"""Structured configs: the type of every key and the rule its value must keep.

The values (and the comments that explain them) live in ``conf/``; these dataclasses say what
each key is. Hydra checks the types while it composes a config (a misspelt key or a word where a
number belongs fails there); every value is then checked against its rule before any work
(``mixfs_torch.config.validate``), and the components check their own arguments against the
same fields (``rules.check_args``). A rule is stated here once; a top-level key that feeds a
group key (``th1`` feeds ``planner.th1``) takes that key's rule with ``same_as``.

One value, one key: a group key that copies a top-level one (``mirrors``) must keep its value,
so ``planner.th2=0.9`` is refused, naming ``th2`` as the key to set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from hydra.core.config_store import ConfigStore

from mixfs_torch.choices import (
    DTYPES,
    MAPS,
    KernelPath,
    OnNonFinite,
    Optimizer,
    PlanOrder,
    ResumeCode,
    RewardSignal,
    UpdateRule,
)
from mixfs_torch.rules import (
    below,
    count_or_counts,
    counts,
    device,
    importable,
    integer,
    key,
    number,
    number_list,
    number_pair,
    one_of,
    one_per,
    optimizer_for,
    optional,
    point,
    point_inside,
    points,
    same_as,
    segments,
    text,
)

STEP_SIZE = number(0, low_open=True)  # alpha of every on-line update
POSITIVE = number(0, low_open=True)
CLASS = importable()

# --- groups -----------------------------------------------------------------------------------


@dataclass
class SimpleConfig:
    _target_: str = key(CLASS)
    alpha: float = key(STEP_SIZE, mirrors="alpha")
    constrain: bool = key()


@dataclass
class MixFSConfig:
    _target_: str = key(CLASS)
    alpha: float = key(STEP_SIZE, mirrors="alpha")
    update_rule: str = key(one_of(UpdateRule))
    lambda_x: float = key(number(0))
    constrain: bool = key()
    # the autograd rule's optimizer (models.optim) and its settings
    optimizer: str = key(optimizer_for(Optimizer, "sgd"))
    lr: float = key(STEP_SIZE)
    betas: list[float] = key(number_pair(0, 1))
    eps: float = key(POSITIVE)
    rms_decay: float = key(number(0, 1, high_open=True))


@dataclass
class MixFS3Config(MixFSConfig):
    a_rate: float = key(number(0))  # A learns at a_rate * alpha


@dataclass
class DynaMGConfig:
    _target_: str = key(CLASS)
    n_plan: int = key(integer(0), mirrors="n_plan")
    th1: float = key(number(0, 1), mirrors="th1")
    th2: float = key(number(0, 1), mirrors="th2")
    gamma: float = key(number(0, 1, high_open=True), mirrors="gamma")
    alpha: float = key(STEP_SIZE, mirrors="alpha")
    order: str = key(one_of(PlanOrder))


@dataclass
class DynaRandomConfig:
    _target_: str = key(CLASS)
    n_plan: int = key(integer(0), mirrors="n_plan")
    gamma: float = key(number(0, 1, high_open=True), mirrors="gamma")
    alpha: float = key(STEP_SIZE, mirrors="alpha")
    seed: int = key(integer(0), mirrors="seed")  # its draws come from the run's own stream
    first_run: int = key(integer(0), mirrors="first_run")


@dataclass
class NoPlannerConfig:
    _target_: Optional[str] = None


@dataclass
class Line1DSystemConfig:
    _target_: str = key(CLASS)
    slope: float = key(number())
    offset: float = key(number())
    low: float = key(below("high"))
    high: float = key(number())
    sample_low: float = key(below("sample_high"))
    sample_high: float = key(number())
    grid_step: float = key(POSITIVE)


# lists of points are list[Any]: OmegaConf does not turn the integers of a nested list into
# floats ([[0, -1, 0, 0.5]] would be refused); their rules check that every entry is a number

@dataclass
class Line1DFeaturesConfig:
    centres: list[Any] = key(points(dim=1))
    sigma: float = key(POSITIVE)  # the variance of every unit


@dataclass
class Line1DConfig:
    system: Line1DSystemConfig = key(factory=Line1DSystemConfig)
    features: Line1DFeaturesConfig = key(factory=Line1DFeaturesConfig)


@dataclass
class GridFeaturesConfig:
    n_per_axis: Any = key(count_or_counts(2))
    std_scale: float = key(POSITIVE)
    noise: float = key(number(0))
    max_units: int = key(integer(1))  # n_per_axis^D at most: the K x K matrices must fit


@dataclass
class Maze2DConfig:
    _target_: str = key(CLASS)
    map: str = key(one_of(MAPS))
    walls: Optional[list[Any]] = key(segments(MAPS), None, required=False)
    start: list[float] = key(point_inside("bound", 2))
    goal: list[float] = key(point(2))
    goal_radius: float = key(number(0))
    substep: float = key(POSITIVE)
    n_substeps: int = key(integer(1))
    max_steps: int = key(integer(1))
    goal_reward: float = key(number())
    out_reward: float = key(number())
    action_cost: float = key(number())
    bound: float = key(POSITIVE)
    features: GridFeaturesConfig = key(factory=GridFeaturesConfig)


@dataclass
class MountainCarConfig:
    _target_: str = key(CLASS)
    action_repeat: int = key(integer(1))
    max_steps: int = key(integer(1))
    features: GridFeaturesConfig = key(factory=GridFeaturesConfig)


@dataclass
class GymConfig:
    _target_: str = key(CLASS)
    id: str = key(text())
    kwargs: Any = key()  # add keys as +env.kwargs.size=5 (Hydra adds new keys with +)
    action_repeat: int = key(integer(1))
    reward: str = key(one_of(RewardSignal))  # what the learner learns from (choices.RewardSignal)
    low: Optional[list[Any]] = key(number_list(), None, required=False)
    high: Optional[list[Any]] = key(number_list(), None, required=False)
    features: GridFeaturesConfig = key(factory=GridFeaturesConfig)


# --- primary configs --------------------------------------------------------------------------

@dataclass
class CommonConfig:
    runs: int = key(integer(1))
    seed: int = key(integer(0))
    first_run: int = key(integer(0))
    alpha: float = key(STEP_SIZE)
    device: str = key(device())
    dtype: str = key(one_of(DTYPES))
    threads: Optional[int] = key(optional(integer(1)))
    kernels: str = key(one_of(KernelPath))
    tensorboard: bool = key()
    per_run_curves: bool = key()
    model: Any = key()
    env: Any = key()


@dataclass
class AccuracyConfig(CommonConfig):
    n_samples: list[int] = key(counts(1))


@dataclass
class SourcesConfig:
    states: list[Any] = key(points())
    rewards: list[float] = key(one_per("states", "the reward of each source state"))
    seed_queue: bool = key()
    priority: Optional[float] = key(optional(POSITIVE), None, required=False)


@dataclass
class ControlConfig(CommonConfig):
    episodes: int = key(integer(1))
    gamma: float = same_as(DynaMGConfig, "gamma")
    tau: float = key(POSITIVE)
    n_plan: int = same_as(DynaMGConfig, "n_plan")
    th1: float = same_as(DynaMGConfig, "th1")
    th2: float = same_as(DynaMGConfig, "th2")
    reward_sources: bool = key()
    sources: SourcesConfig = key(factory=SourcesConfig)
    planner: Any = key()
    log_every: int = key(integer(1))
    image_every: int = key(integer(0))
    model_error_every: int = key(integer(0))
    checkpoint_every: int = key(integer(1))
    guard_every: int = key(integer(1))
    last_episodes: int = key(integer(1))
    progress_every: int = key(integer(1))
    progress_seconds: float = key(number(0))  # 0: no lines by wall time
    keep_checkpoint: bool = key()
    on_nonfinite: str = key(one_of(OnNonFinite))
    resume: Optional[str] = None  # auto, or a job's folder (checked when the job starts)
    # a resumed job whose own code changed since its checkpoint: refuse | continue
    resume_code: str = key(one_of(ResumeCode))


#: the schema of each config group's options, by the name its yaml files give in their defaults
GROUPS: dict[str, dict[str, type]] = {
    "model": {"simple_schema": SimpleConfig, "mixfs_schema": MixFSConfig,
              "mixfs3_schema": MixFS3Config},
    "planner": {"dyna_mg_schema": DynaMGConfig, "dyna_random_schema": DynaRandomConfig,
                "none_schema": NoPlannerConfig},
    "env": {"line1d_schema": Line1DConfig, "maze2d_schema": Maze2DConfig,
            "mountain_car_schema": MountainCarConfig, "gym_schema": GymConfig},
}
PRIMARY: dict[str, type] = {"accuracy_schema": AccuracyConfig,
                            "control_schema": ControlConfig}
#: the env options each app takes, by their schemas: another app's env is refused by name
ENVS: dict[type, tuple[type, ...]] = {
    AccuracyConfig: (Line1DConfig,),
    ControlConfig: (Maze2DConfig, MountainCarConfig, GymConfig),
}


def register() -> None:
    """Put the schemas in Hydra's ConfigStore (the yaml files name them in their defaults)."""
    cs = ConfigStore.instance()
    for name, node in PRIMARY.items():
        cs.store(name=name, node=node)
    for group, options in GROUPS.items():
        for name, node in options.items():
            cs.store(group=group, name=name, node=node)


register()
