"""Small Gymnasium envs for the bridge's tests, registered when this module is imported, so that
``gymnasium.make("corridor_env:Corridor-v0")`` imports it first and finds them (Gymnasium's
``module:Id`` convention).

- ``Corridor-v0``: a walk along ``[0, 3]`` with a ``Box`` observation and ``Discrete`` actions,
  random starts and slips from the env's own generator, termination at the end of the corridor
  and truncation after 20 steps (``TimeLimit``). Its whole state is ``state`` and its generator,
  which the bridge can read and restore.
- ``HiddenCorridor-v0``: the same walk, its position kept where the bridge cannot read it.
- ``CorridorCells-v0``: the same walk over cells, with a ``Discrete`` observation space, which the
  bridge refuses.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

MAX_STEPS = 20


class Corridor(gymnasium.Env):
    """A walk along ``[0, length]``: 0 steps back, 1 stays, 2 steps forward by ``stride``, each
    step slipping by ``U(-slip, slip)``; the start is ``U(0, 1)``. Reaching ``length``
    terminates with reward 1; every other step costs 0.01."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, length: float = 3.0, stride: float = 0.5, slip: float = 0.1) -> None:
        self.length, self.stride, self.slip = float(length), float(stride), float(slip)
        self.observation_space = spaces.Box(0.0, self.length, shape=(1,), dtype=np.float64)
        self.action_space = spaces.Discrete(3)
        self.state: np.ndarray | None = None

    def _start(self) -> float:
        return float(self.np_random.uniform(0.0, 1.0))

    def _move(self, position: float, action: int) -> float:
        slip = self.np_random.uniform(-self.slip, self.slip)
        return float(np.clip(position + (int(action) - 1) * self.stride + slip, 0.0,
                             self.length))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.state = np.array([self._start()])
        return self.state.copy(), {}

    def step(self, action: int):
        self.state = np.array([self._move(float(self.state[0]), action)])
        terminated = bool(self.state[0] >= self.length)
        return self.state.copy(), 1.0 if terminated else -0.01, terminated, False, {}


class HiddenCorridor(Corridor):
    """``Corridor`` with its position in an attribute of its own, not in ``state``: a bridge
    that reads ``unwrapped.state`` finds nothing to save."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.position = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        gymnasium.Env.reset(self, seed=seed)
        self.position = self._start()
        return np.array([self.position]), {}

    def step(self, action: int):
        self.position = self._move(self.position, action)
        terminated = self.position >= self.length
        return np.array([self.position]), 1.0 if terminated else -0.01, terminated, False, {}


class CorridorCells(gymnasium.Env):
    """The corridor as cells ``0 .. n - 1``: its observation space is ``Discrete(n)``."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, n: int = 6) -> None:
        self.n = int(n)
        self.observation_space = spaces.Discrete(self.n)
        self.action_space = spaces.Discrete(2)
        self.cell = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.cell = int(self.np_random.integers(0, 2))
        return self.cell, {}

    def step(self, action: int):
        self.cell = min(max(self.cell + (1 if action else -1), 0), self.n - 1)
        terminated = self.cell == self.n - 1
        return self.cell, 1.0 if terminated else 0.0, terminated, False, {}


for _name in ("Corridor", "HiddenCorridor", "CorridorCells"):
    if f"{_name}-v0" not in gymnasium.registry:  # registering twice would warn
        gymnasium.register(id=f"{_name}-v0", entry_point=f"{__name__}:{_name}",
                           max_episode_steps=MAX_STEPS)
