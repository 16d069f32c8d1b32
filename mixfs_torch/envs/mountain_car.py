"""Mountain Car for all runs at once: a torch twin of Gymnasium's ``MountainCar-v0``.

The physics are Gymnasium's, in float64 whatever the job's dtype, computed in the same order
(``v += (a - 1) force + cos(3 p) (-gravity)``, ``v`` clipped, ``p += v``, ``p`` clipped, the
left wall stops a car that hits it, the goal is ``p >= 0.5`` and ``v >= 0``), so a run follows
Gymnasium's env to float64 round-off (torch's ``cos`` and the C library's may differ in the last
bit) for the same start state and actions. Reward -1 per Gymnasium step; the 200-step limit
truncates as Gymnasium's ``TimeLimit`` does (also on the step that reaches the goal).

One decision of the agent applies its action for ``action_repeat`` Gymnasium steps; its reward
is their sum, and it stops at the first step that terminates or truncates the episode.
"""

from __future__ import annotations

from typing import Any

import torch

from mixfs_torch.envs.base import TASK_STREAM
from mixfs_torch.rules import check_args
from mixfs_torch.seeding import RunStreams, run_generators

MIN_POSITION, MAX_POSITION, MAX_SPEED = -1.2, 0.6, 0.07
GOAL_POSITION, GOAL_VELOCITY = 0.5, 0.0
FORCE, GRAVITY = 0.001, 0.0025
START_LOW, START_HIGH = -0.6, -0.4


def gym_step(p: torch.Tensor, v: torch.Tensor, push: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """One Gymnasium step of Mountain Car's physics, in its order (float64): ``v += push +
    cos(3 p) (-gravity)`` clipped, ``p += v`` clipped, and the left wall stops a car that hits
    it. Returns ``(p', v')``."""
    v_new = (v + (push + torch.cos(3 * p) * (-GRAVITY))).clamp(-MAX_SPEED, MAX_SPEED)
    p_new = (p + v_new).clamp(MIN_POSITION, MAX_POSITION)
    v_new = torch.where((p_new == MIN_POSITION) & (v_new < 0), 0.0, v_new)
    return p_new, v_new


class BatchedMountainCar:
    """``R`` mountain cars, one per run, behind the batched task protocol.

    State: ``position [R]``, ``velocity [R]`` (float64) and ``t [R]``, the Gymnasium steps of
    the current episode. Start: ``p ~ U(-0.6, -0.4)`` from run ``r``'s own stream, ``v = 0``.
    Observations ``[R, 2]`` = ``(p, v)`` in the job's dtype; the box is ``[-1.2, -0.07]`` to
    ``[0.6, 0.07]``.

    Args:
        runs: ``R``.
        action_repeat: Gymnasium steps per decision (the ``mountain_car`` config: 4).
        max_steps: Gymnasium steps before truncation (``MountainCar-v0``: 200).
        seed, first_run: whose streams the start states come from (``mixfs_torch.seeding``).
        dtype, device: of the observations and rewards.
    """

    name = "mountain_car"
    n_actions = 3  # 0 push left, 1 no push, 2 push right
    state_dim = 2

    def __init__(self, runs: int, *, action_repeat: int = 1, max_steps: int = 200,
                 seed: int = 0, first_run: int = 0, dtype: torch.dtype = torch.float64,
                 device: str | torch.device = "cpu") -> None:
        from mixfs_torch.schema import CommonConfig, MountainCarConfig

        check_args(CommonConfig, runs=runs, seed=seed, first_run=first_run)
        check_args(MountainCarConfig, action_repeat=action_repeat, max_steps=max_steps)
        self.runs, self.action_repeat, self.max_steps = runs, int(action_repeat), int(max_steps)
        self.dtype, self.device = dtype, torch.device(device)
        self.low = torch.tensor([MIN_POSITION, -MAX_SPEED], dtype=dtype, device=self.device)
        self.high = torch.tensor([MAX_POSITION, MAX_SPEED], dtype=dtype, device=self.device)
        self._starts = RunStreams(run_generators(seed, runs, first_run, stream=TASK_STREAM),
                                  dtype=torch.float64, device=self.device)
        zeros = torch.zeros(runs, dtype=torch.float64, device=self.device)
        self.position, self.velocity = zeros.clone(), zeros.clone()
        self.t = torch.zeros(runs, dtype=torch.long, device=self.device)
        self.reset()

    def observation(self) -> torch.Tensor:
        """``(p, v)`` of every run, ``[R, 2]``, in the job's dtype."""
        return torch.stack((self.position, self.velocity), dim=-1).to(self.dtype)

    def reset(self, done: torch.Tensor | None = None) -> torch.Tensor:
        """Every run in ``done [R]`` (all for ``None``) to ``p ~ U(-0.6, -0.4)``, ``v = 0``."""
        mask = torch.ones(self.runs, dtype=torch.bool, device=self.device) if done is None \
            else done
        u = self._starts.next(mask)  # each reset run advances its own stream by one
        start = START_LOW + (START_HIGH - START_LOW) * u  # numpy's uniform(low, high)
        self.position = torch.where(mask, start, self.position)
        self.velocity = torch.where(mask, 0.0, self.velocity)
        self.t = torch.where(mask, 0, self.t)
        return self.observation()

    def step(self, action: torch.Tensor, active: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision of every run: ``action_repeat`` Gymnasium steps, or fewer where one of
        them ends the episode. Returns ``(p, v) [R, 2]``, the summed reward ``[R]`` and the
        ``terminated``, ``truncated`` flags ``[R]``; an inactive run stays, with reward 0."""
        if action.shape != (self.runs,):
            raise ValueError(f"action must be [R] = [{self.runs}], got {list(action.shape)}")
        going = torch.ones_like(self.t, dtype=torch.bool) if active is None else active.clone()
        push = (action - 1).to(torch.float64) * FORCE
        terminated = torch.zeros_like(going)
        truncated = torch.zeros_like(going)
        steps = torch.zeros_like(self.t)
        p, v = self.position, self.velocity
        for _ in range(self.action_repeat):
            p_new, v_new = gym_step(p, v, push)
            p, v = torch.where(going, p_new, p), torch.where(going, v_new, v)
            self.t = self.t + going
            steps += going
            ends = going & (p >= GOAL_POSITION) & (v >= GOAL_VELOCITY)
            limit = going & (self.t >= self.max_steps)
            terminated |= ends
            truncated |= limit
            going = going & ~ends & ~limit
        self.position, self.velocity = p, v
        reward = -steps.to(self.dtype)  # -1 per Gymnasium step
        return self.observation(), reward, terminated, truncated

    def step_from(self, x: torch.Tensor, action: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision from any states, the cars' own state untouched (the protocol's optional
        ``step_from``): ``x [R, N, 2]`` = ``(p, v)``, ``action [R, N]`` (long) -> ``x_next
        [R, N, 2]``, ``reward [R, N]`` and ``terminated [R, N]``.

        ``step``'s physics (``gym_step``), ``action_repeat`` Gymnasium steps, stopping at the one
        that reaches the goal. The task has no noise: this is the one outcome. A state has no
        episode count, so nothing is truncated.
        """
        if x.shape[:-1] != action.shape or x.shape[-1] != 2:
            raise ValueError(f"x must be [R, N, 2] and action [R, N], got {list(x.shape)} and "
                             f"{list(action.shape)}")
        p, v = x[..., 0].to(torch.float64), x[..., 1].to(torch.float64)
        push = (action - 1).to(torch.float64) * FORCE
        going = torch.ones_like(p, dtype=torch.bool)
        steps = torch.zeros_like(p)
        for _ in range(self.action_repeat):
            p_new, v_new = gym_step(p, v, push)
            p, v = torch.where(going, p_new, p), torch.where(going, v_new, v)
            steps += going
            going = going & ~((p >= GOAL_POSITION) & (v >= GOAL_VELOCITY))
        terminated = ~going
        return torch.stack((p, v), dim=-1).to(self.dtype), -steps.to(self.dtype), terminated

    def settings(self) -> dict[str, Any]:
        return {"env": self.name, "action_repeat": self.action_repeat,
                "max_steps": self.max_steps, "low": self.low.tolist(), "high": self.high.tolist()}

    def state_dict(self) -> dict[str, Any]:
        return {"position": self.position.clone(), "velocity": self.velocity.clone(),
                "t": self.t.clone(), "starts": self._starts.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.position = state["position"].to(torch.float64).to(self.device).clone()
        self.velocity = state["velocity"].to(torch.float64).to(self.device).clone()
        self.t = state["t"].to(self.device).clone()
        self._starts.load_state_dict(state["starts"])
