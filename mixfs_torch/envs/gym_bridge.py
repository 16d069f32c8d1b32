"""Any Gymnasium env with a ``Box`` observation and ``Discrete`` actions as a batched task.

``R`` copies of ``gymnasium.make(id, **kwargs)`` (so ``module:EnvName-v0`` imports the user's
module first, as ``gymnasium.make`` does), stepped one after another: a bridge for trying a task,
not a fast path (write a batched twin for that, as ``BatchedMountainCar`` is). Run ``r``'s copy
is seeded once, at its first reset, with a seed drawn from run ``r``'s own stream; later resets
are unseeded, as Gymnasium intends. Terminated and truncated are Gymnasium's; ``action_repeat``
as for Mountain Car: one decision is held for that many Gymnasium steps, its reward their sum,
and it stops at the first step that ends the episode.

The reward (``reward``, ``choices.RewardSignal``): ``gymnasium`` passes the env's own on to the
learner; ``failure`` gives it the failure signal of Barto, Sutton and Anderson (1983) instead:
-1 for the decision whose last Gymnasium step terminated the episode, 0 for every other (a
truncation by the env's ``TimeLimit`` included). The env's own rewards of each decision stay in
``task_reward`` (the batched task protocol's optional member), so an episode's score, its
``returns``, is the env's own return either way (CartPole-v1's: the episode's length), and
``settings()`` says which signal the learner had.

Resuming: ``state_dict`` holds what Gymnasium lets a bridge read of a copy: its
``unwrapped.state`` (where the env keeps one), its random generator and its ``TimeLimit``
step count. For the classic-control envs (``MountainCar-v0``, ``CartPole-v1``, ``Acrobot-v1``)
that is the whole state, and a resumed job continues bit for bit; an env with other hidden
state continues from a state as close as those allow.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from mixfs_torch.choices import RewardSignal
from mixfs_torch.envs.base import TASK_STREAM
from mixfs_torch.rules import BadValue, check_args
from mixfs_torch.seeding import run_generators


def _make(id: str, kwargs: dict[str, Any]):
    import gymnasium

    try:
        return gymnasium.make(id, **kwargs)
    except TypeError as err:
        if kwargs:  # the env's constructor refused an argument it was given
            raise BadValue("kwargs", kwargs, f"keyword arguments {id} takes ({err})") from None
        raise BadValue("id", id, f"an id Gymnasium can make ({err})") from None
    except (gymnasium.error.Error, ModuleNotFoundError, ImportError, AttributeError,
            ValueError) as err:
        raise BadValue("id", id, f"an id Gymnasium can make with env.kwargs ({err})") from None


class GymBridge:
    """``R`` copies of a Gymnasium env behind the batched task protocol.

    Args:
        runs: ``R``.
        id: any Gymnasium id, passed as is (``CartPole-v1``, ``my_module:MyEnv-v0``).
        kwargs: its keyword arguments.
        action_repeat: Gymnasium steps per decision.
        reward: what the learner learns from: ``gymnasium`` (the env's reward) or ``failure``
            (-1 on termination, 0 otherwise).
        low, high: the box the features cover, ``[D]`` each; by default the observation space's
            bounds, which must then be finite.
        seed, first_run: whose streams the copies' seeds come from (``mixfs_torch.seeding``).
        dtype, device: of the observations and rewards.
    """

    name = "gym"

    def __init__(self, runs: int, *, id: str, kwargs: dict[str, Any] | None = None,
                 action_repeat: int = 1, reward: RewardSignal | str = RewardSignal.gymnasium,
                 low: list[float] | None = None,
                 high: list[float] | None = None, seed: int = 0, first_run: int = 0,
                 dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu") -> None:
        import gymnasium

        from mixfs_torch.schema import CommonConfig, GymConfig

        check_args(CommonConfig, runs=runs, seed=seed, first_run=first_run)
        check_args(GymConfig, id=id, action_repeat=action_repeat, reward=reward, low=low,
                   high=high)
        self.id, self.kwargs = id, dict(kwargs or {})
        self.reward = RewardSignal(reward)
        #: the env's own rewards of the last decision ``[R]``, where the learner has another
        #: signal (the batched task protocol): what an episode's score sums
        self.task_reward: torch.Tensor | None = None
        self.runs, self.action_repeat = runs, int(action_repeat)
        self.dtype, self.device = dtype, torch.device(device)
        first = _make(id, self.kwargs)
        space, actions = first.observation_space, first.action_space
        if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
            first.close()
            raise BadValue("id", id, f"an env with a 1-D Box observation space; {id}'s is "
                                     f"{space}")
        if not isinstance(actions, gymnasium.spaces.Discrete):
            first.close()
            raise BadValue("id", id, f"an env with a Discrete action space; {id}'s is {actions}")
        self.n_actions, self.state_dim = int(actions.n), int(space.shape[0])
        self._action_start = int(actions.start)
        self.low, self.high = (self._bound(name, given, bound) for name, given, bound in
                               (("low", low, space.low), ("high", high, space.high)))
        self.envs = [first, *(_make(id, self.kwargs) for _ in range(runs - 1))]
        self._seeds = [int(torch.randint(0, 2**31 - 1, (1,), generator=g))
                       for g in run_generators(seed, runs, first_run, stream=TASK_STREAM)]
        self._seeded = [False] * runs
        self._obs = torch.zeros(runs, self.state_dim, dtype=dtype, device=self.device)
        self.reset()

    def _bound(self, name: str, given: list[float] | None, bound: np.ndarray) -> torch.Tensor:
        if given is not None:
            if len(given) != self.state_dim:
                raise BadValue(name, list(given), f"one number per observation axis "
                                                  f"({self.state_dim})")
            return torch.tensor(given, dtype=self.dtype, device=self.device)
        infinite = [i for i, b in enumerate(bound.tolist()) if not math.isfinite(b)]
        if infinite:
            raise BadValue(name, None, f"the box the features cover: {self.id}'s observation "
                                       f"space is unbounded on axes {infinite}, so give env.low "
                                       "and env.high")
        return torch.tensor(bound.tolist(), dtype=self.dtype, device=self.device)

    def _put(self, r: int, obs: Any) -> None:
        self._obs[r] = torch.as_tensor(np.asarray(obs, dtype=np.float64), dtype=self.dtype)

    def reset(self, done: torch.Tensor | None = None) -> torch.Tensor:
        runs = range(self.runs) if done is None else done.nonzero().flatten().tolist()
        for r in runs:
            seed = None if self._seeded[r] else self._seeds[r]
            obs, _ = self.envs[r].reset(seed=seed)
            self._seeded[r] = True
            self._put(r, obs)
        return self._obs.clone()

    def step(self, action: torch.Tensor, active: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        reward = torch.zeros(self.runs, dtype=self.dtype, device=self.device)
        terminated = torch.zeros(self.runs, dtype=torch.bool, device=self.device)
        truncated = torch.zeros_like(terminated)
        actions = (action + self._action_start).tolist()
        moving = range(self.runs) if active is None else active.nonzero().flatten().tolist()
        rewards, ends, limits = [], [], []
        for r in moving:
            total, term, trunc = 0.0, False, False
            for _ in range(self.action_repeat):
                obs, rew, term, trunc, _ = self.envs[r].step(actions[r])
                total += float(rew)
                if term or trunc:
                    break
            self._put(r, obs)
            rewards.append(total)
            ends.append(bool(term))
            limits.append(bool(trunc))
        if moving:
            index = torch.tensor(list(moving), device=self.device)
            reward[index] = torch.tensor(rewards, dtype=self.dtype, device=self.device)
            terminated[index] = torch.tensor(ends, device=self.device)
            truncated[index] = torch.tensor(limits, device=self.device)
        if self.reward is RewardSignal.failure:
            self.task_reward = reward
            reward = torch.zeros_like(reward).masked_fill_(terminated, -1.0)
        return self._obs.clone(), reward, terminated, truncated

    # --- stepping from any state (the protocol's optional step_from) --------------------------

    def _probe_env(self) -> Any:
        """A copy of the env of its own, made once, for ``step_from``: the runs' copies are
        never touched."""
        if getattr(self, "_probe", None) is None:
            self._probe = _make(self.id, self.kwargs)
            self._probe.reset(seed=0)
        return self._probe

    def cannot_step_from(self) -> str | None:
        """Why this env cannot be stepped from any state, or None: the bridge sets a state as
        the env's ``unwrapped.state``, so that must exist and be the observation itself (the
        classic-control ``CartPole-v1`` and ``MountainCar-v0``; ``Acrobot-v1`` observes the
        cosines and sines of its angles, not its state)."""
        inner = self._probe_env().unwrapped
        state = getattr(inner, "state", None)
        if state is None or np.shape(state) != (self.state_dim,):
            return (f"{self.id} cannot be stepped from any state through the bridge: it has no "
                    f"unwrapped.state of its observation's shape ({self.state_dim}) to set")
        obs, _ = self._probe.reset(seed=0)
        if not np.allclose(np.asarray(obs, dtype=np.float64),
                           np.asarray(inner.state, dtype=np.float64), rtol=1e-6, atol=1e-6):
            return (f"{self.id} cannot be stepped from any state through the bridge: its "
                    "observation is not its unwrapped.state")
        return None

    def step_from(self, x: torch.Tensor, action: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision from any states (the protocol's optional ``step_from``): ``x [R, N,
        D]``, ``action [R, N]`` -> ``x_next [R, N, D]``, ``reward [R, N]``, ``terminated [R,
        N]``. Each state is set as the probe copy's ``unwrapped.state`` and stepped there
        (``unwrapped``: no ``TimeLimit``, so nothing is truncated), ``action_repeat`` times or
        until it terminates. Where ``cannot_step_from`` gives a reason this is refused. An env
        whose steps draw random numbers gives one outcome from the probe's own generator."""
        reason = self.cannot_step_from()
        if reason is not None:
            raise ValueError(reason)
        inner = self._probe_env().unwrapped
        states = x.detach().to(torch.float64).cpu().reshape(-1, x.shape[-1]).numpy()
        actions = (action.reshape(-1) + self._action_start).tolist()
        out, rewards, ends = np.empty_like(states), [], []
        for n, (state, a) in enumerate(zip(states, actions, strict=True)):
            inner.state = state.copy()
            if hasattr(inner, "steps_beyond_terminated"):
                inner.steps_beyond_terminated = None  # CartPole: a fresh step, not one past the end
            total, term, obs = 0.0, False, state
            for _ in range(self.action_repeat):
                obs, rew, term, _, _ = inner.step(a)
                total += float(rew)
                if term:
                    break
            out[n] = np.asarray(obs, dtype=np.float64)
            rewards.append(total)
            ends.append(bool(term))
        like = {"dtype": self.dtype, "device": self.device}
        return (torch.as_tensor(out, **like).view(x.shape),
                torch.tensor(rewards, **like).view(action.shape),
                torch.tensor(ends, device=self.device).view(action.shape))

    def settings(self) -> dict[str, Any]:
        return {"env": self.name, "id": self.id, "kwargs": self.kwargs,
                "action_repeat": self.action_repeat, "reward": self.reward.value,
                "low": self.low.tolist(),
                "high": self.high.tolist()}

    # --- resuming -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {"obs": self._obs.clone(), "seeded": list(self._seeded),
                "envs": [_env_state(env) for env in self.envs]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._obs = state["obs"].to(dtype=self.dtype, device=self.device).clone()
        self._seeded = list(state["seeded"])
        for env, saved in zip(self.envs, state["envs"], strict=True):
            _set_env_state(env, saved)


def _time_limit(env: Any) -> Any:
    while env is not None and not hasattr(env, "_elapsed_steps"):
        env = getattr(env, "env", None)
    return env


def _env_state(env: Any) -> dict[str, Any]:
    """What can be read of a copy: ``unwrapped.state``, the random generator, the step count."""
    inner, limit = env.unwrapped, _time_limit(env)
    state: dict[str, Any] = {}
    if getattr(inner, "state", None) is not None:
        state["state"] = torch.as_tensor(np.asarray(inner.state, dtype=np.float64))
    if getattr(inner, "_np_random", None) is not None:
        state["np_random"] = inner._np_random.bit_generator.state
    if limit is not None:
        state["elapsed_steps"] = limit._elapsed_steps
    return state


def _set_env_state(env: Any, state: dict[str, Any]) -> None:
    inner, limit = env.unwrapped, _time_limit(env)
    if "state" in state:
        inner.state = state["state"].numpy().copy()
    if "np_random" in state:
        generator = np.random.Generator(getattr(np.random, state["np_random"]["bit_generator"])())
        generator.bit_generator.state = state["np_random"]
        inner.np_random = generator  # Gymnasium's setter
    if limit is not None and "elapsed_steps" in state:
        limit._elapsed_steps = state["elapsed_steps"]
