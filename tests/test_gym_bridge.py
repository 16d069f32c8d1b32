"""The Gymnasium bridge: each run steps like a copy of the env made and seeded by
hand, with action repeat and inactive runs; every refusal ends the app cleanly, naming its key;
checkpoints continue bit for bit where the env's state can be read, and what happens where it
cannot; and a short job through the bridge beside the Mountain Car twin.

The test envs live in ``corridor_env`` (this folder), reached by the id
``corridor_env:Corridor-v0`` as a user's own module would be.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import corridor_env
import gymnasium
import helpers
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from mixfs_torch.config import validate
from mixfs_torch.envs import TASK_STREAM, BatchedTask, GymBridge
from mixfs_torch.experiments.control import train
from mixfs_torch.experiments.hooks import CHECKPOINT
from mixfs_torch.logging import load_checkpoint, save_checkpoint
from mixfs_torch.rules import BadValue
from mixfs_torch.seeding import run_generators

CORRIDOR = "corridor_env:Corridor-v0"
TESTS = helpers.ROOT / "tests"
#: CartPole's space is unbounded in two axes: the bridge needs a box
CART_POLE_BOX = {"low": [-2.4, -3, -0.21, -3], "high": [2.4, 3, 0.21, 3]}


def drawn_seeds(seed: int, runs: int, first_run: int = 0) -> list[int]:
    """The seed of each run's copy: the first draw from the run's task stream."""
    return [int(torch.randint(0, 2**31 - 1, (1,), generator=g))
            for g in run_generators(seed, runs, first_run, stream=TASK_STREAM)]


def as_obs(obs) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs, dtype=np.float64))


@pytest.mark.quick
def test_the_corridor_is_a_sound_gymnasium_env():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for id in (CORRIDOR, "corridor_env:HiddenCorridor-v0", "corridor_env:CorridorCells-v0"):
            check_env(gymnasium.make(id).unwrapped, skip_render_check=True)
    env = gymnasium.make(CORRIDOR)
    assert env.spec.max_episode_steps == corridor_env.MAX_STEPS
    starts = {float(env.reset(seed=s)[0][0]) for s in range(5)}
    assert len(starts) == 5  # the start comes from the env's generator


@pytest.mark.quick
@pytest.mark.parametrize("action_repeat", [1, 3])
def test_each_run_steps_like_a_copy_seeded_by_hand(action_repeat):
    runs, seed, first_run = 3, 5, 2
    bridge = GymBridge(runs, id=CORRIDOR, action_repeat=action_repeat, seed=seed,
                       first_run=first_run)
    assert isinstance(bridge, BatchedTask)
    assert (bridge.n_actions, bridge.state_dim) == (3, 1)
    assert bridge.low.tolist() == [0.0] and bridge.high.tolist() == [3.0]
    copies = [gymnasium.make(CORRIDOR) for _ in range(runs)]
    for copy, s in zip(copies, drawn_seeds(seed, runs, first_run), strict=True):
        copy.reset(seed=s)  # the bridge's first reset, when it was made
    # every later reset is unseeded, in the bridge and by hand
    x = bridge.reset()
    assert torch.equal(x, torch.stack([as_obs(c.reset()[0]) for c in copies]))

    choices = torch.Generator().manual_seed(1)
    onwards = torch.tensor([0.0, 0.5, 0.8])
    seen = {"terminated": 0, "truncated": 0, "inactive": 0}
    for _ in range(300):
        action = torch.randint(0, 3, (runs,), generator=choices)
        # run 0 walks at random, the others mostly onwards
        action = torch.where(torch.rand(runs, generator=choices) < onwards, 2, action)
        active = torch.rand(runs, generator=choices) < 0.8
        before = x
        x, reward, terminated, truncated = bridge.step(action, active)
        assert x.dtype == reward.dtype == torch.float64
        for r, copy in enumerate(copies):
            if not active[r]:
                assert torch.equal(x[r], before[r]) and reward[r] == 0
                assert not terminated[r] and not truncated[r]
                seen["inactive"] += 1
                continue
            total = 0.0
            for _ in range(action_repeat):  # stopping at the first step that ends the episode
                obs, rew, ends, limit, _ = copy.step(int(action[r]))
                total += rew
                if ends or limit:
                    break
            assert torch.equal(x[r], as_obs(obs))
            assert float(reward[r]) == total
            assert (bool(terminated[r]), bool(truncated[r])) == (ends, limit)
            seen["terminated"] += ends
            seen["truncated"] += limit
        done = terminated | truncated
        if done.any():
            x = bridge.reset(done)
            for r in done.nonzero().flatten().tolist():
                assert torch.equal(x[r], as_obs(copies[r].reset()[0]))
    assert min(seen.values()) >= 5, seen


@pytest.mark.quick
def test_a_runs_copy_does_not_depend_on_the_batch():
    batch = GymBridge(3, id=CORRIDOR, seed=4)
    alone = [GymBridge(1, id=CORRIDOR, seed=4, first_run=r) for r in range(3)]
    actions = torch.tensor([2, 0, 1])
    for _ in range(3):  # (not yet at the end of the corridor)
        x = batch.step(actions, torch.ones(3, dtype=torch.bool))[0]
        for r, single in enumerate(alone):
            assert torch.equal(x[r], single.step(actions[r:r + 1], torch.tensor([True]))[0][0])
    other = GymBridge(3, id=CORRIDOR, seed=5).reset()
    assert not torch.equal(other, GymBridge(3, id=CORRIDOR, seed=4).reset())


@pytest.mark.quick
def test_low_and_high_come_from_the_space_or_the_config():
    car = GymBridge(1, id="MountainCar-v0")
    space = gymnasium.make("MountainCar-v0").observation_space
    assert car.low.tolist() == space.low.tolist() and car.high.tolist() == space.high.tolist()
    pole = GymBridge(1, id="CartPole-v1", **CART_POLE_BOX)
    assert pole.low.tolist() == [-2.4, -3, -0.21, -3] and pole.state_dim == 4
    with pytest.raises(BadValue, match=r"^low = None is not allowed: .*unbounded on axes \[1, 3\]"):
        GymBridge(1, id="CartPole-v1")


@pytest.mark.quick
def test_env_kwargs_reach_every_copy():
    bridge = GymBridge(2, id=CORRIDOR, kwargs={"length": 5.0})
    assert bridge.high.tolist() == [5.0]
    assert all(env.unwrapped.length == 5.0 for env in bridge.envs)
    assert bridge.settings()["kwargs"] == {"length": 5.0}


# --- refusals, through the app as a user runs it -------------------------------------------------

#: what the app refuses: the key it names, what it says is allowed, and the overrides (beside
#: env=gym, whose id is MountainCar-v0)
REFUSALS = {
    "non-Discrete actions": ("env.id", "a Discrete action space", ["env.id=Pendulum-v1"]),
    "a Discrete observation": ("env.id", "a 1-D Box observation space",
                               ["env.id=corridor_env:CorridorCells-v0"]),
    "an unbounded space": ("env.low", "unbounded on axes [1, 3], so give env.low and env.high",
                           ["env.id=CartPole-v1"]),
    "a grid over max_units": ("env.features.n_per_axis", "8 x 8 x 8 x 8 x 8 x 8 = 262144",
                              ["env.id=Acrobot-v1"]),
    "max_units below the grid": ("env.features.n_per_axis", "at most max_units = 15",
                                 ["env.features.n_per_axis=4", "env.features.max_units=15"]),
    "an unknown id": ("env.id", "an id Gymnasium can make", ["env.id=NoSuchEnv-v0"]),
    "an unknown module": ("env.id", "No module named 'no_such_module'",
                          ["env.id=no_such_module:Corridor-v0"]),
    "low of the wrong length": ("env.low", "one number per observation axis (2)",
                                ["env.low=[-1.2]"]),
    "high of the wrong length": ("env.high", "one number per observation axis (2)",
                                 ["env.high=[0.6,0.07,1]"]),
    "kwargs the env does not take": ("env.kwargs", "keyword arguments corridor_env:Corridor-v0 "
                                     "takes (Corridor.__init__() got an unexpected keyword "
                                     "argument 'width'", [f"env.id={CORRIDOR}",
                                                          "+env.kwargs={width: 2}"]),
}

def with_tests_on_path() -> dict[str, str]:
    """The environment of a user whose own env module is importable (here: ``corridor_env``)."""
    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Every case of ``REFUSALS`` run by the app's own ``main`` with its command line when its
    test asks (``helpers.AppCases``; this folder, and so ``corridor_env``, is on the path)."""
    base = tmp_path_factory.mktemp("refusals")
    return helpers.AppCases({case: {"app": "control", "dir": str(base / f"job{n}"),
                                    "overrides": ["env=gym", *overrides, "runs=1", "episodes=1",
                                                  "tensorboard=false",
                                                  f"hydra.run.dir={base / f'job{n}'}"]}
                             for n, (case, (_, _, overrides)) in enumerate(REFUSALS.items())},
                            base)


@pytest.mark.parametrize("case", list(REFUSALS))
def test_every_refusal_ends_the_app_cleanly_naming_its_key(refused, case):
    key, allowed, _ = REFUSALS[case]
    result = refused[case]
    assert result["code"] == 2, result["stderr"]
    lines = [line for line in result["stderr"].splitlines() if f"config key '{key}' = " in line]
    assert len(lines) == 1 and "is not allowed: " in lines[0], result["stderr"]
    assert allowed in lines[0].split("is not allowed: ", 1)[1], lines[0]
    assert "Traceback" not in result["stderr"]
    assert result["stdout"] == ""
    assert not result["job_dir_left"]


def test_a_users_env_module_runs_through_the_app(tmp_path):
    done = subprocess.run([sys.executable, "-m", "mixfs_torch.control", "env=gym",
                           f"env.id={CORRIDOR}", "agent=dyna_mixfs", "runs=2", "episodes=3",
                           "tensorboard=false", f"hydra.run.dir={tmp_path / 'job'}"],
                          cwd=tmp_path, env=with_tests_on_path(), capture_output=True, text=True,
                          timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads((tmp_path / "job" / "metrics.json").read_text())
    assert metrics["task"]["id"] == CORRIDOR and metrics["status"] == "complete"
    assert all(len(r) == 3 for r in metrics["returns"])


# --- checkpoints ---------------------------------------------------------------------------------

def run_side_by_side(bridges: list[GymBridge], decisions: int, choices: torch.Generator) -> int:
    """The bridges stepped with the same actions, through resets; asserts they stay equal and
    returns how many episodes ended."""
    ended, runs = 0, bridges[0].runs
    for _ in range(decisions):
        action = torch.randint(0, bridges[0].n_actions, (runs,), generator=choices)
        active = torch.rand(runs, generator=choices) < 0.9
        first, *others = (bridge.step(action, active) for bridge in bridges)
        for out in others:
            for x, y in zip(first, out, strict=True):
                assert torch.equal(x, y)
        done = first[2] | first[3]
        if done.any():
            first, *others = (bridge.reset(done) for bridge in bridges)
            assert all(torch.equal(first, x) for x in others)
            ended += int(done.sum())
    return ended


@pytest.mark.quick
@pytest.mark.parametrize("id, settings", [("MountainCar-v0", {"action_repeat": 4}),
                                          (CORRIDOR, {}), ("CartPole-v1", CART_POLE_BOX)])
def test_a_bridge_state_dict_continues_bit_for_bit(tmp_path, id, settings):
    choices = torch.Generator().manual_seed(0)
    a = GymBridge(3, id=id, seed=1, **settings)
    run_side_by_side([a], 40, choices)
    save_checkpoint(tmp_path / "task.pt", {"env": a.state_dict()})  # through the safe loader
    b = GymBridge(3, id=id, seed=2, **settings)  # its own state is overwritten
    b.load_state_dict(load_checkpoint(tmp_path / "task.pt")["env"])
    assert run_side_by_side([a, b], 150, choices) > 0  # through episode ends and unseeded resets


def test_an_env_whose_state_the_bridge_cannot_read_continues_from_its_own(tmp_path):
    """The bridge saves what Gymnasium lets it read of a copy: ``unwrapped.state``, its random
    generator and ``TimeLimit``'s step count. ``HiddenCorridor`` keeps its position elsewhere:
    a loaded bridge returns the saved observation, its copies' generators and step counts are
    the saved ones, but each copy moves on from the position it had itself, so the job does
    not continue bit for bit (a checkpoint holds data, never an env's code or pickled object)."""
    hidden = "corridor_env:HiddenCorridor-v0"
    a = GymBridge(2, id=hidden, seed=1)
    onwards, both = torch.tensor([2, 2]), torch.tensor([True, True])
    a.step(onwards, both)
    save_checkpoint(tmp_path / "task.pt", {"env": a.state_dict()})
    a_before = a._obs.clone()
    b = GymBridge(2, id=hidden, seed=2)
    b.load_state_dict(load_checkpoint(tmp_path / "task.pt")["env"])
    assert torch.equal(b._obs, a._obs)  # what the loop sees at the load
    assert [e._elapsed_steps for e in b.envs] == [e._elapsed_steps for e in a.envs] == [1, 1]
    assert "state" not in a.state_dict()["envs"][0]
    own = torch.tensor([[e.unwrapped.position] for e in b.envs], dtype=torch.float64)
    assert not torch.equal(own, a._obs)
    x_a, x_b = a.step(onwards, both)[0], b.step(onwards, both)[0]
    assert not torch.equal(x_a, x_b)
    # the same slips (the generators were restored), from the copies' own positions
    torch.testing.assert_close(x_b - own, x_a - a_before, rtol=0, atol=1e-12)


def test_a_rollout_through_the_bridge_resumes_bit_for_bit(tmp_path):
    cfg = helpers.compose("control", "env=gym", "env.id=MountainCar-v0", "env.action_repeat=4",
                          "gamma=0.99", "agent=dyna_mixfs", runs=2, episodes=4,
                          tensorboard=False)
    validate(cfg)
    whole = helpers.rollout(cfg)
    for _ in range(70):
        whole.step()
    assert int(whole.episode.min()) >= 1 and not whole.finished
    save_checkpoint(tmp_path / CHECKPOINT, {"rollout": whole.state_dict()})
    again = helpers.rollout(cfg)
    again.load_state_dict(load_checkpoint(tmp_path / CHECKPOINT)["rollout"])
    for run in (whole, again):
        while not run.finished:
            run.step()
    assert again.steps == whole.steps
    for name in ("returns", "lengths", "terminations", "real_steps"):
        assert torch.equal(getattr(again, name), getattr(whole, name)), name
    assert torch.equal(again.agent.q.theta, whole.agent.q.theta)
    assert torch.equal(again.task.state_dict()["obs"], whole.task.state_dict()["obs"])


# --- the bridge beside the twin ------------------------------------------------------------------

@pytest.mark.parametrize("task", [("env=mountain_car",),
                                  ("env=gym", "env.id=MountainCar-v0", "env.action_repeat=4",
                                   "gamma=0.99")], ids=["twin", "bridge"])
def test_mountain_car_through_the_bridge_and_the_twin_both_learn_in_range(tmp_path, task):
    # they cannot agree run for run (their starts come from different generators); a preset
    # compares them over many runs
    runs, episodes = 2, 4
    metrics = train(helpers.compose("control", *task, "agent=dyna_mixfs", runs=runs,
                                    episodes=episodes, tensorboard=False), tmp_path / "job")
    assert metrics["status"] == "complete" and metrics["config"]["gamma"] == 0.99
    assert metrics["task"]["action_repeat"] == 4
    returns, lengths = np.array(metrics["returns"]), np.array(metrics["lengths"])
    terminated = np.array(metrics["terminated"])
    assert returns.shape == lengths.shape == (runs, episodes)
    assert ((returns >= -200) & (returns <= -1)).all()
    # a decision is up to 4 Gymnasium steps, each rewarded -1; a truncated episode took 200
    assert (lengths == np.ceil(-returns / 4)).all()
    assert (returns[~terminated] == -200).all()


# --- the failure signal ------------------------------------------------------------------------

#: a corridor in which going onward (action 2) always ends it: a stride of 3 from a start in
#: [0, 1), clipped at the end, 3; staying (1) or going back (0) never does
SHORT = {"id": CORRIDOR, "kwargs": {"stride": 3.0, "slip": 0.0}}


@pytest.mark.quick
def test_the_failure_signal_is_minus_one_on_termination_and_the_score_the_envs_own():
    # by hand: a Gymnasium step that does not reach the end is rewarded -0.01, the one that
    # does 1.0; with action_repeat 4 a decision sums its steps', and stops at the end
    bridge = GymBridge(2, **SHORT, action_repeat=4, reward="failure")
    assert bridge.settings()["reward"] == "failure"
    both = torch.tensor([True, True])
    # run 0 stays (4 steps), run 1 goes onward (1 step, terminated)
    _, reward, terminated, truncated = bridge.step(torch.tensor([1, 2]), both)
    assert reward.tolist() == [0.0, -1.0]
    assert bridge.task_reward.tolist() == pytest.approx([-0.04, 1.0], abs=1e-15)
    assert terminated.tolist() == [False, True] and not truncated.any()
    bridge.reset(terminated)
    # run 0: steps 5 to 20, the last one truncated by the TimeLimit (20 steps): still 0, as is
    # every step of a run that does not move
    for n in range(4):
        _, reward, terminated, truncated = bridge.step(torch.tensor([0, 1]),
                                                       torch.tensor([True, False]))
        assert reward.tolist() == [0.0, 0.0]
        assert bridge.task_reward.tolist() == pytest.approx([-0.04, 0.0], abs=1e-15)
        assert truncated.tolist() == [n == 3, False] and not terminated.any()


@pytest.mark.quick
def test_gymnasiums_reward_leaves_the_learner_the_envs_own():
    bridge = GymBridge(2, **SHORT, action_repeat=4)
    _, reward, _, _ = bridge.step(torch.tensor([1, 2]), torch.tensor([True, True]))
    assert reward.tolist() == pytest.approx([-0.04, 1.0], abs=1e-15)
    assert bridge.task_reward is None and bridge.settings()["reward"] == "gymnasium"


@pytest.mark.parametrize("signal", ["failure", "gymnasium"])
def test_a_job_scores_the_envs_return_and_learns_from_its_signal(tmp_path, signal):
    """Dyna-MG(Simple) in the short corridor: each episode is ``L - 1`` steps of staying or going
    back, each -0.01, then one onward step, 1.0 (or 20 steps without one: -0.2, truncated), so
    its score is ``1 - 0.01 (L - 1)`` or -0.2 whatever the signal. The reward model's ``b_a``
    learns from the signal: under the failure signal actions 0 and 1 are always rewarded 0 and
    their ``b_a`` stay exactly 0, and action 2's learns -1; under Gymnasium's they learn -0.01
    and action 2's +1."""
    cfg = helpers.compose("control", "env=gym", f"env.id={CORRIDOR}",
                          "+env.kwargs={stride: 3.0, slip: 0.0}", f"env.reward={signal}",
                          "agent=dyna_simple", runs=2, episodes=6, tensorboard=False)
    metrics = train(cfg, tmp_path / "job")
    assert metrics["task"]["reward"] == signal
    returns, lengths = np.array(metrics["returns"]), np.array(metrics["lengths"])
    terminated = np.array(metrics["terminated"])
    assert terminated.any() and (lengths[~terminated] == corridor_env.MAX_STEPS).all()
    np.testing.assert_allclose(returns, np.where(terminated, 1 - 0.01 * (lengths - 1), -0.2),
                               rtol=0, atol=1e-12)
    rollout = helpers.rollout(cfg)
    while not rollout.finished:
        rollout.step()
    b = rollout.agent.reward.b  # [R, A, K]
    np.testing.assert_array_equal(rollout.returns.numpy(), returns)  # the job's own runs
    if signal == "failure":
        assert (b[:, :2] == 0).all() and b[:, 2].sum() < 0
    else:
        assert (b[:, :2] != 0).any() and b[:, :2].sum() < 0 and b[:, 2].sum() > 0
