"""``BatchedMountainCar``, the torch twin of Gymnasium's ``MountainCar-v0``: step for
step against Gymnasium's env, with and without action repeat, through resets and truncation;
its start states; the batched task protocol; a job stopped and resumed; and Dyna-MG(MixFS)
learning to reach the goal."""

from __future__ import annotations

import json
import signal
from collections import Counter

import gymnasium
import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.config import validate
from mixfs_torch.envs.mountain_car import BatchedMountainCar
from mixfs_torch.experiments.control import Rollout, train
from mixfs_torch.experiments.hooks import CHECKPOINT, FINAL_STATE, METRICS, Stopped
from mixfs_torch.logging import load_checkpoint, save_checkpoint
from mixfs_torch.provenance import without_provenance

#: the largest difference allowed between the twin's float64 state and Gymnasium's: torch's
#: ``cos`` and the C library's may differ in the last bit, and an episode adds up such bits
#: (measured: at most 1.4e-15 over 200 steps)
STATE_TOL = 1e-12

#: run r pushes the way it moves (which pumps the car up to the goal) with this probability,
#: and picks a random action otherwise: run 0 never reaches the goal, the last ones mostly do
PUMP = np.array([0.0, 0.4, 0.7, 0.9, 1.0])
RUNS = len(PUMP)

def gymnasium_copies(task: BatchedMountainCar) -> list[gymnasium.Env]:
    """One ``MountainCar-v0`` per run, each put at the twin's start."""
    envs = [gymnasium.make("MountainCar-v0") for _ in range(task.runs)]
    for r in range(task.runs):
        restart(envs[r], task, r)
    return envs


def restart(env: gymnasium.Env, task: BatchedMountainCar, r: int) -> None:
    """A new Gymnasium episode (its step count to 0), from the state of the twin's run ``r``."""
    env.reset(seed=r)
    env.unwrapped.state = np.array([float(task.position[r]), float(task.velocity[r])])


def step_gymnasium(env: gymnasium.Env, action: int, repeat: int):
    """``repeat`` Gymnasium steps of ``action``, stopping at the first that ends the episode;
    the last observation, the summed reward and the flags."""
    total = 0.0
    for _ in range(repeat):
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        if terminated or truncated:
            break
    return obs, total, terminated, truncated


def follow_gymnasium(action_repeat: int, decisions: int, active_share: float = 0.85):
    """The twin (float32 observations, float64 physics) and one Gymnasium env per run, driven by
    the same actions; every decision's observation, reward and flags compared, and every ended
    episode restarted in both. Returns what happened (``Counter``) and the largest state
    difference."""
    rng = np.random.default_rng(0)
    task = BatchedMountainCar(RUNS, action_repeat=action_repeat, seed=3, dtype=torch.float32)
    envs = gymnasium_copies(task)
    seen, worst = Counter(), 0.0
    for _ in range(decisions):
        velocity = task.velocity.numpy()
        pump = np.where(velocity >= 0, 2, 0)
        action = np.where(rng.random(RUNS) < PUMP, pump, rng.integers(0, 3, RUNS))
        active = rng.random(RUNS) < active_share
        before = torch.stack((task.position, task.velocity), dim=-1).to(torch.float32)
        t_before = task.t.clone()
        x, reward, terminated, truncated = task.step(torch.as_tensor(action),
                                                     torch.as_tensor(active))
        assert x.dtype == reward.dtype == torch.float32
        for r in range(RUNS):
            if not active[r]:  # it does not move, and gets no reward and no flag
                assert torch.equal(x[r], before[r]) and int(task.t[r]) == int(t_before[r])
                assert reward[r] == 0 and not terminated[r] and not truncated[r]
                seen["inactive"] += 1
                continue
            obs, total, ends, limit = step_gymnasium(envs[r], int(action[r]), action_repeat)
            state = np.asarray(envs[r].unwrapped.state, dtype=np.float64)
            worst = max(worst, abs(float(task.position[r]) - state[0]),
                        abs(float(task.velocity[r]) - state[1]))
            assert worst <= STATE_TOL
            # Gymnasium rounds its float64 state to float32: at most one float32 bit apart
            assert (np.abs(x[r].numpy() - obs) <= np.spacing(np.abs(obs))).all(), (x[r], obs)
            assert float(reward[r]) == total
            assert bool(terminated[r]) == ends and bool(truncated[r]) == limit
            seen["terminated"] += ends
            seen["truncated"] += limit
            seen["left wall"] += state[0] == -1.2
        done = terminated | truncated
        if done.any():
            task.reset(done)
            for r in done.nonzero().flatten().tolist():
                restart(envs[r], task, r)
    return seen, worst


@pytest.mark.quick
@pytest.mark.parametrize("action_repeat, decisions", [(1, 2500), (4, 700)])
def test_the_twin_steps_like_gymnasium(action_repeat, decisions):
    seen, worst = follow_gymnasium(action_repeat, decisions)
    assert worst <= STATE_TOL
    # the runs went through every case: the goal, the 200-step limit, the left wall, waiting
    assert seen["terminated"] >= 10 and seen["truncated"] >= 10, seen
    assert seen["left wall"] > 0 and seen["inactive"] > 0, seen


@pytest.mark.quick
@pytest.mark.parametrize("action_repeat", [1, 4])
def test_the_step_that_reaches_the_goal_at_the_limit_is_both(action_repeat):
    # Gymnasium's TimeLimit truncates on its 200th step even where that step reaches the goal
    task = BatchedMountainCar(2, action_repeat=action_repeat)
    task.position = torch.tensor([0.49, 0.49], dtype=torch.float64)
    task.velocity = torch.tensor([0.05, 0.05], dtype=torch.float64)
    task.t = torch.tensor([199, 150])
    envs = [gymnasium.make("MountainCar-v0") for _ in range(2)]
    for r, env in enumerate(envs):
        restart(env, task, r)
        env._elapsed_steps = int(task.t[r])  # the outermost wrapper is the TimeLimit
    x, reward, terminated, truncated = task.step(torch.tensor([2, 2]), torch.tensor([True, True]))
    for r, env in enumerate(envs):
        obs, total, ends, limit = step_gymnasium(env, 2, action_repeat)
        assert (bool(terminated[r]), bool(truncated[r]), float(reward[r])) == (ends, limit, total)
    assert terminated.tolist() == [True, True] and truncated.tolist() == [True, False]
    assert reward.tolist() == [-1.0, -1.0] and task.t.tolist() == [200, 151]


# --- the start states ----------------------------------------------------------------------------

@pytest.mark.quick
def test_starts_are_uniform_in_gymnasiums_range_with_zero_velocity():
    task = BatchedMountainCar(500, seed=1)
    starts = []
    for _ in range(4):
        task.step(torch.full((500,), 2), torch.ones(500, dtype=torch.bool))  # away from the start
        x = task.reset()
        assert torch.equal(x[:, 1], torch.zeros(500, dtype=torch.float64))
        assert torch.equal(task.t, torch.zeros(500, dtype=torch.long))
        starts.append(x[:, 0])
    p = torch.cat(starts)
    assert bool(((p >= -0.6) & (p < -0.4)).all())
    assert abs(float(p.mean()) + 0.5) < 0.005  # U(-0.6, -0.4), over the whole range
    assert float(p.min()) < -0.599 and float(p.max()) > -0.401
    assert len(set(p.tolist())) == len(p)  # each reset draws anew


@pytest.mark.quick
def test_a_runs_starts_come_from_its_own_stream():
    # run r of a batch equals run 0 of a batch of one with first_run=r, whichever runs reset
    masks = [torch.tensor(m) for m in ([True, False, True], [False, True, True], [True] * 3,
                                       [False, False, True])]
    batch = BatchedMountainCar(3, seed=7)
    alone = [BatchedMountainCar(1, seed=7, first_run=r) for r in range(3)]
    for mask in masks:
        x = batch.reset(mask)
        for r, single in enumerate(alone):
            if mask[r]:
                single.reset()
            assert torch.equal(x[r], single.observation()[0])
    seven = BatchedMountainCar(3, seed=7).position
    assert torch.equal(BatchedMountainCar(3, seed=7).position, seven)
    assert not (BatchedMountainCar(3, seed=8).position == seven).any()


# --- the protocol ------------------------------------------------------------------------------

@pytest.mark.quick
def test_the_twin_is_a_batched_task_with_gymnasiums_box():
    from mixfs_torch.envs import BatchedMountainCar as exported
    from mixfs_torch.envs import BatchedTask

    assert exported is BatchedMountainCar
    task = BatchedMountainCar(runs=3)  # everything else defaulted
    assert isinstance(task, BatchedTask)
    assert (task.n_actions, task.state_dim, task.action_repeat, task.max_steps) == (3, 2, 1, 200)
    assert task.low.tolist() == [-1.2, -0.07] and task.high.tolist() == [0.6, 0.07]
    space = gymnasium.make("MountainCar-v0").observation_space
    np.testing.assert_array_equal(task.low.numpy().astype(np.float32), space.low)
    np.testing.assert_array_equal(task.high.numpy().astype(np.float32), space.high)
    assert task.reset().shape == (3, 2) and task.reset().dtype == torch.float64
    assert task.settings() == {"env": "mountain_car", "action_repeat": 1, "max_steps": 200,
                               "low": [-1.2, -0.07], "high": [0.6, 0.07]}
    with pytest.raises(ValueError, match=r"action must be \[R\] = \[3\]"):
        task.step(torch.zeros(2, dtype=torch.long), torch.ones(3, dtype=torch.bool))


@pytest.mark.quick
def test_the_twins_state_dict_continues_bit_for_bit(tmp_path):
    a = BatchedMountainCar(4, action_repeat=4, seed=2)
    actions = torch.Generator().manual_seed(0)

    def decide():
        return torch.randint(0, 3, (4,), generator=actions), torch.rand(4, generator=actions) < 0.8

    def go(task, action, active):
        out = task.step(action, active)
        done = out[2] | out[3]
        return (*out, task.reset(done)) if done.any() else out

    for _ in range(60):
        go(a, *decide())
    save_checkpoint(tmp_path / "task.pt", {"env": a.state_dict()})
    b = BatchedMountainCar(4, action_repeat=4, seed=99)  # its own state is overwritten
    b.load_state_dict(load_checkpoint(tmp_path / "task.pt")["env"])
    for _ in range(120):  # through resets: the start streams were saved too
        decision = decide()
        for x, y in zip(go(a, *decision), go(b, *decision), strict=True):
            assert torch.equal(x, y)
    assert torch.equal(a.t, b.t)


# --- checkpoint and resume of a job --------------------------------------------------------------

STEP = Rollout.step


def mountain_car(*overrides: str, runs: int = 2, episodes: int = 5):
    return helpers.compose("control", "env=mountain_car", "agent=dyna_mixfs", *overrides,
                           runs=runs, episodes=episodes, tensorboard=False)


def test_every_episode_starts_from_its_own_features():
    # Mountain Car's starts are random, so each new episode's features are those of its own
    # start, not the first start's (which only a task with one start state, the maze, keeps:
    # it says ``fixed_start``); a resumed job therefore equals the uninterrupted one
    # (``test_a_mountain_car_rollout_resumes_bit_for_bit``)
    rollout = helpers.rollout(mountain_car())
    first, restarts = rollout.phi.clone(), 0
    while not rollout.finished:
        done = rollout.step()
        if done.any():
            assert torch.equal(rollout.phi, rollout.features(rollout.x))
            restarted = done & rollout.active
            restarts += int(restarted.sum())
            assert not (rollout.phi[restarted] == first[restarted]).all(dim=1).any()
    assert restarts >= 4


def test_a_mountain_car_rollout_resumes_bit_for_bit(tmp_path):
    cfg = mountain_car()
    validate(cfg)
    whole = helpers.rollout(cfg)
    for _ in range(70):  # past the first episode's end, before the job's
        whole.step()
    assert int(whole.episode.min()) >= 1 and not whole.finished
    save_checkpoint(tmp_path / CHECKPOINT, {"rollout": whole.state_dict()})
    again = helpers.rollout(cfg)
    for _ in range(9):  # whatever state it had is overwritten by the load
        again.step()
    again.load_state_dict(load_checkpoint(tmp_path / CHECKPOINT)["rollout"])
    assert again.steps == 70
    for run in (whole, again):
        while not run.finished:
            run.step()
    assert again.steps == whole.steps
    for name in ("returns", "lengths", "terminations", "real_steps"):
        assert torch.equal(getattr(again, name), getattr(whole, name)), name
    assert torch.equal(again.agent.q.theta, whole.agent.q.theta)
    assert torch.equal(again.agent.model.dF, whole.agent.model.dF)
    for key, value in whole.task.state_dict().items():
        if key != "starts":
            assert torch.equal(again.task.state_dict()[key], value), key


def test_a_stopped_mountain_car_job_resumes_to_the_same_end(tmp_path, monkeypatch):
    overrides = ("checkpoint_every=1",)
    steps = []

    def count(self):
        done = STEP(self)
        steps.append(self.steps)
        return done

    monkeypatch.setattr(Rollout, "step", count)
    whole = train(mountain_car(*overrides), tmp_path / "whole")
    total, k = len(steps), len(steps) // 2 + 7  # stopped inside an episode

    def deliver_sigterm(self):
        done = STEP(self)
        if self.steps == k:  # what the kernel does on SIGTERM: call the installed handler
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)
        return done

    monkeypatch.setattr(Rollout, "step", deliver_sigterm)
    with pytest.raises(Stopped):
        train(mountain_car(*overrides), tmp_path / "stopped")
    assert load_checkpoint(tmp_path / "stopped" / CHECKPOINT)["rollout"]["steps"] == k

    steps.clear()
    monkeypatch.setattr(Rollout, "step", count)
    resumed = train(mountain_car(*overrides, f"resume={tmp_path / 'stopped'}"))
    assert steps == list(range(k + 1, total + 1))  # only the steps that were left
    assert without_provenance(resumed) == without_provenance(whole)
    read = [without_provenance(json.loads((tmp_path / job / METRICS).read_text()))
            for job in ("stopped", "whole")]
    assert read[0] == read[1] and read[0]["status"] == "complete"
    final = [torch.load(tmp_path / job / FINAL_STATE) for job in ("stopped", "whole")]
    assert torch.equal(final[0]["theta"], final[1]["theta"])


# --- learning ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_dyna_mg_mixfs_learns_to_reach_the_goal(full):
    # Dyna-MG(MixFS) first reaches the goal after 20 to 60 episodes and ends about half of its
    # episodes there by episode 80, nearly all by episode 240.
    # full: 25 runs x 300 episodes (the preset's), most runs at the goal in half their last 20
    # episodes (about 50 s here); reduced: 4 runs x 100 episodes, at the goal in at least a
    # quarter of their last 20 (about 10 s here)
    runs, episodes, share = (25, 300, 0.5) if full else (4, 100, 0.25)
    metrics = train(mountain_car(runs=runs, episodes=episodes))
    returns, terminated = np.array(metrics["returns"]), np.array(metrics["terminated"])
    assert returns.shape == terminated.shape == (runs, episodes)
    assert ((returns >= -200) & (returns <= -1)).all()
    assert (returns[~terminated] == -200).all()  # truncated: 200 Gymnasium steps
    at_goal = terminated[:, -20:].mean(axis=1)
    assert (at_goal >= share).mean() >= 0.75, at_goal
    assert terminated[:, :20].mean() < 0.1  # it learned: at first it hardly ever gets there
    assert returns[:, -20:].mean() > returns[:, :20].mean() + 10
