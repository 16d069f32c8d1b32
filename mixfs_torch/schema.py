"""Structured configs: the type of every key, checked by Hydra when the config is composed.

The values (and the comments that explain them) live in ``conf/``; these dataclasses only say
what each key is, so that a misspelt key, a word where a number belongs or an unknown choice
fails before a job starts. Ranges (``alpha > 0``, ``0 <= gamma < 1``, ...) are checked by
``validate`` in each experiment, still before any work.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from mixfs_torch.choices import PlanOrder, UpdateRule


class DType(str, Enum):
    float32 = "float32"
    float64 = "float64"


class OnNonFinite(str, Enum):
    """What a navigation job does when a run's parameters become NaN or infinite."""

    stop = "stop"  # save metrics.json and a checkpoint, then stop with an error
    drop = "drop"  # leave that run out and go on with the others


class MapName(str, Enum):
    wall = "wall"
    open = "open"


# --- groups -----------------------------------------------------------------------------------

@dataclass
class SimpleModel:
    _target_: str = MISSING
    alpha: float = MISSING
    constrain: bool = MISSING


@dataclass
class MixFSModel:
    _target_: str = MISSING
    alpha: float = MISSING
    update_rule: UpdateRule = MISSING
    lambda_x: float = MISSING
    constrain: bool = MISSING


@dataclass
class DynaMGPlanner:
    _target_: str = MISSING
    n_plan: int = MISSING
    th1: float = MISSING
    th2: float = MISSING
    gamma: float = MISSING
    alpha: float = MISSING
    order: PlanOrder = MISSING


@dataclass
class NoPlanner:
    _target_: Optional[str] = None


@dataclass
class Line1DSystem:
    _target_: str = MISSING
    slope: float = MISSING
    offset: float = MISSING
    low: float = MISSING
    high: float = MISSING
    sample_low: float = MISSING
    sample_high: float = MISSING
    grid_step: float = MISSING


# lists of points are list[Any]: OmegaConf does not turn the integers of a nested list into
# floats ([[0, -1, 0, 0.5]] would be refused); validate() checks that every entry is a number

@dataclass
class Line1DFeatures:
    centres: list[Any] = MISSING
    sigma: float = MISSING


@dataclass
class Line1DEnv:
    system: Line1DSystem = field(default_factory=Line1DSystem)
    features: Line1DFeatures = field(default_factory=Line1DFeatures)


@dataclass
class GridFeatures:
    n_per_axis: list[int] = MISSING
    std_scale: float = MISSING
    noise: float = MISSING


@dataclass
class Maze2DEnv:
    _target_: str = MISSING
    map: MapName = MISSING
    walls: Optional[list[Any]] = None
    start: list[float] = MISSING
    goal: list[float] = MISSING
    goal_radius: float = MISSING
    substep: float = MISSING
    n_substeps: int = MISSING
    max_steps: int = MISSING
    goal_reward: float = MISSING
    out_reward: float = MISSING
    action_cost: float = MISSING
    bound: float = MISSING
    features: GridFeatures = field(default_factory=GridFeatures)


# --- primary configs --------------------------------------------------------------------------

@dataclass
class Common:
    runs: int = MISSING
    seed: int = MISSING
    first_run: int = MISSING
    alpha: float = MISSING
    device: str = MISSING
    dtype: DType = MISSING
    threads: Optional[int] = MISSING
    tensorboard: bool = MISSING
    per_run_curves: bool = MISSING
    model: Any = MISSING
    env: Any = MISSING


@dataclass
class AccuracyConfig(Common):
    n_samples: list[int] = MISSING


@dataclass
class Sources:
    states: list[Any] = MISSING
    rewards: list[float] = MISSING
    seed_queue: bool = MISSING
    priority: Optional[float] = None


@dataclass
class NavigateConfig(Common):
    episodes: int = MISSING
    gamma: float = MISSING
    tau: float = MISSING
    n_plan: int = MISSING
    th1: float = MISSING
    th2: float = MISSING
    reward_sources: bool = MISSING
    sources: Sources = field(default_factory=Sources)
    planner: Any = MISSING
    log_every: int = MISSING
    checkpoint_every: int = MISSING
    on_nonfinite: OnNonFinite = MISSING
    resume: Optional[str] = None


def register() -> None:
    """Put the schemas in Hydra's ConfigStore (the yaml files name them in their defaults)."""
    cs = ConfigStore.instance()
    cs.store(name="accuracy_schema", node=AccuracyConfig)
    cs.store(name="navigate_schema", node=NavigateConfig)
    cs.store(group="model", name="simple_schema", node=SimpleModel)
    cs.store(group="model", name="mixfs_schema", node=MixFSModel)
    cs.store(group="planner", name="dyna_mg_schema", node=DynaMGPlanner)
    cs.store(group="planner", name="none_schema", node=NoPlanner)
    cs.store(group="env", name="line1d_schema", node=Line1DEnv)
    cs.store(group="env", name="maze2d_schema", node=Maze2DEnv)


register()
