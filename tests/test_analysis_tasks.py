"""python -m mixfs_torch.analysis navigation on tasks beyond the maze: Mountain Car and
Gymnasium envs.

The jobs are written here as the control app writes them (``task``, ``returns``, ``terminated``,
``final_state.pt``), each with a ``theta`` chosen by hand so that its greedy policy is known.
Every trajectory is checked against ``simulate``, MountainCar-v0's formulas in plain Python floats,
which shares no code with the environments.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium
import matplotlib.figure
import numpy as np
import pytest
import torch

from mixfs_torch import drawing
from mixfs_torch.analysis import navigation

Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False}
MIXFS = {"planner": "dyna_mg", "model": "mixfs", "update_rule": "two_step",
         "reward_sources": False}
LOW, HIGH = [-1.2, -0.07], [0.6, 0.07]
MOUNTAIN_CAR = {"env": "mountain_car", "action_repeat": 4, "max_steps": 200, "low": LOW,
                "high": HIGH}
GYM_MOUNTAIN_CAR = {"env": "gym", "id": "MountainCar-v0", "kwargs": {}, "action_repeat": 4,
                    "low": LOW, "high": HIGH}
CART_POLE = {"env": "gym", "id": "CartPole-v1", "kwargs": {}, "action_repeat": 1,
             "low": [-2.4, -3.0, -0.21, -3.0], "high": [2.4, 3.0, 0.21, 3.0]}
MAZE = {"env": "maze2d", "map": "wall", "walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1],
        "goal": [0.75, 0.0], "goal_radius": 0.15, "bound": 1.0, "substep": 0.03,
        "n_substeps": 10, "max_steps": 100, "goal_reward": 1.0, "out_reward": -0.5,
        "action_cost": -0.003}
LEFT, NO_PUSH, RIGHT = 0, 1, 2
PNG = b"\x89PNG\r\n\x1a\n"


def simulate(policy, p: float, v: float, repeat: int = 4, max_steps: int = 200):
    """Mountain Car by hand: ``policy(p, v)`` held for ``repeat`` Gymnasium steps per decision.
    Returns ``(p, v, steps, terminated, truncated, actions)``."""
    steps, actions = 0, []
    while True:
        a = policy(p, v)
        actions.append(a)
        for _ in range(repeat):
            v = min(max(v + (a - 1) * 0.001 - 0.0025 * math.cos(3 * p), -0.07), 0.07)
            p = min(max(p + v, -1.2), 0.6)
            if p == -1.2 and v < 0:
                v = 0.0
            steps += 1
            terminated, truncated = p >= 0.5 and v >= 0, steps >= max_steps
            if terminated or truncated:
                return p, v, steps, terminated, truncated, actions


# --- jobs as the control app writes them --------------------------------------------------------

def grid_basis(low, high, n: int = 3, runs: int = 2):
    """An ``n x n`` NGnet over the box: centres ``[R, K, 2]``, covariances ``[R, K, 2, 2]``."""
    axes = [torch.linspace(lo, hi, n, dtype=torch.float64) for lo, hi in zip(low, high,
                                                                            strict=True)]
    centres = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(1, n * n, 2)
    std = torch.tensor([(hi - lo) / (n - 1) * 0.4 for lo, hi in zip(low, high, strict=True)],
                       dtype=torch.float64)
    covariances = torch.diag(std**2).expand(runs, n * n, 2, 2).clone()
    return centres.repeat(runs, 1, 1), covariances


def velocity_sign_basis(runs: int = 2):
    """Two units, at ``v = -0.035`` and ``v = +0.035`` (the same position and covariance): the
    second unit's feature is the larger exactly where ``v > 0``, and both are 1/2 at ``v = 0``."""
    centres = torch.tensor([[[-0.3, -0.035], [-0.3, 0.035]]], dtype=torch.float64)
    covariances = torch.diag(torch.tensor([0.5**2, 0.02**2], dtype=torch.float64))
    return centres.repeat(runs, 1, 1), covariances.expand(runs, 2, 2, 2).clone()


def always(action: int, n_units: int, n_actions: int = 3, runs: int = 2) -> torch.Tensor:
    """``theta [R, A, K]``: ``Q(x, action) = sum_k phi_k = 1``, every other action 0."""
    theta = torch.zeros(runs, n_actions, n_units, dtype=torch.float64)
    theta[:, action] = 1.0
    return theta


def control_job(job: Path, task: dict, theta: torch.Tensor, basis, agent: dict = MIXFS,
                returns=None) -> Path:
    """A control job on ``task`` whose agent's Q is ``theta . phi`` on ``basis``."""
    centres, covariances = basis
    r = theta.shape[0]
    returns = np.full((r, 10), -200.0) if returns is None else np.asarray(returns, float)
    job.mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps({
        "status": "complete", "agent": agent, "task": task, "returns": returns.tolist(),
        "lengths": np.full_like(returns, 50).tolist(),
        "terminated": (returns > -200).tolist(), "runs_kept": list(range(r)),
        "dropped_runs": [], "overrides": [f"env={task['env']}"],
        "config": {"seed": 0, "first_run": 0, "runs": r, "episodes": returns.shape[1],
                   "last_episodes": 20, "reward_sources": False, "env": task}}))
    torch.save({"theta": theta, "centres": centres, "covariances": covariances},
               job / "final_state.pt")
    return job


def trajectory_of(job: Path, env_factory=None) -> drawing.Trajectory:
    (loaded,) = navigation.sweeps.load([job], navigation.sweeps.NAVIGATION).complete()
    theta, features = navigation.load_final_state(loaded)
    return drawing.greedy_trajectory(theta, features, loaded.metrics["task"], env_factory)


@pytest.fixture
def saved_figures(monkeypatch) -> list:
    """Every figure the analysis saves, to read its labels back."""
    figures = []
    save = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kwargs):
        figures.append(fig)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return figures


# --- Mountain Car's greedy trajectory -----------------------------------------------------------

@pytest.mark.quick
def test_pushing_right_from_rest_never_reaches_the_goal(tmp_path):
    """The car is too weak to climb the right hill at once: pushing right from p = -0.5, v = 0
    swings it back and forth, and the episode is truncated at 200 Gymnasium steps."""
    job = control_job(tmp_path / "m" / "0", MOUNTAIN_CAR, always(RIGHT, 9),
                      grid_basis(LOW, HIGH))
    trajectory = trajectory_of(job)
    p, v, steps, terminated, truncated, actions = simulate(lambda p, v: RIGHT, -0.5, 0.0)
    assert (steps, terminated, truncated) == (200, False, True)
    assert trajectory.how == "truncated after 200 Gymnasium steps"
    assert (trajectory.steps, trajectory.terminated, trajectory.truncated) == (200, False, True)
    assert trajectory.states[0] == pytest.approx(drawing.MOUNTAIN_CAR_START, abs=0)
    assert trajectory.actions.tolist() == actions == [RIGHT] * 50  # 200 steps, 4 a decision
    assert trajectory.states.shape == (51, 2)
    assert trajectory.states[-1] == pytest.approx([p, v], abs=1e-12)
    assert trajectory.states[:, 0].max() < 0.5


@pytest.mark.quick
def test_pumping_energy_reaches_the_goal(tmp_path):
    """Push the way the car moves (left at rest): the swing grows until the car is over the
    hill, in the Gymnasium steps ``simulate`` counts."""
    theta = torch.zeros(2, 3, 2, dtype=torch.float64)
    theta[:, LEFT, 0] = 1.0  # Q(x, left) = phi_0, largest where v < 0
    theta[:, RIGHT, 1] = 1.0  # Q(x, right) = phi_1, largest where v > 0; a tie goes left
    job = control_job(tmp_path / "m" / "0", MOUNTAIN_CAR, theta, velocity_sign_basis())
    trajectory = trajectory_of(job)
    p, v, steps, terminated, truncated, actions = simulate(
        lambda p, v: RIGHT if v > 0 else LEFT, -0.5, 0.0)
    assert terminated and not truncated and steps < 200
    assert trajectory.how == f"reached the goal in {steps} Gymnasium steps"
    assert trajectory.steps == steps and trajectory.terminated
    assert trajectory.actions.tolist() == actions and len(actions) == math.ceil(steps / 4)
    assert trajectory.states[-1] == pytest.approx([p, v], abs=1e-12)
    assert trajectory.states[-1][0] >= 0.5


@pytest.mark.quick
def test_the_value_map_is_max_q_with_velocity_along_the_rows(tmp_path):
    theta = torch.zeros(2, 3, 2, dtype=torch.float64)
    theta[:, RIGHT, 1] = 1.0  # max_a Q = phi_1: depends on v only, grows with it, 1/2 at v = 0
    job = control_job(tmp_path / "m" / "0", MOUNTAIN_CAR, theta, velocity_sign_basis())
    (loaded,) = navigation.sweeps.load([job], navigation.sweeps.NAVIGATION).complete()
    value = drawing.value_map(*navigation.load_final_state(loaded), MOUNTAIN_CAR, grid=21)
    assert value.shape == (21, 21)
    assert value == pytest.approx(np.repeat(value[:, :1], 21, axis=1), abs=1e-12)
    assert np.all(np.diff(value[:, 0]) > 0)
    assert value[10] == pytest.approx(0.5, abs=1e-12)  # row 10 of 21 is v = 0


# --- the figures and the table of a Mountain Car sweep ------------------------------------------

@pytest.mark.parametrize("option", ["--values", "--maze"])
def test_mountain_car_figures_and_table(tmp_path, capsys, saved_figures, option):
    runs = np.array([[-200.0] * 5 + [-150.0] * 5, [-200.0] * 5 + [-100.0] * 5])
    control_job(tmp_path / "m" / "0", MOUNTAIN_CAR, always(RIGHT, 9), grid_basis(LOW, HIGH),
                agent=Q0, returns=np.full((2, 10), -200.0))
    control_job(tmp_path / "m" / "1", MOUNTAIN_CAR, always(RIGHT, 9), grid_basis(LOW, HIGH),
                returns=runs)
    curves_png, values_png = tmp_path / "curves.png", tmp_path / "values.png"
    navigation.main([str(tmp_path / "m"), "--out", str(curves_png), option, str(values_png)])
    for png in (curves_png, values_png):
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000

    # whole Gymnasium steps: two decimals; run means -175 and -150, last 20 = all 10 episodes
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in capsys.readouterr().out.splitlines()[2:]}
    assert rows["Dyna-MG(MixFS)"] == ["2", "10", "-162.50", "[-175.00, -150.00]",
                                      "-162.50 (last 10)", "[-175.00, -150.00]"]
    assert rows["Q(0)"][2:4] == ["-200.00", "[-200.00, -200.00]"]

    curves, values = saved_figures
    ax = curves.axes[0]
    assert ax.get_title() == "Learning curves on Mountain Car (action repeat 4)"
    assert ax.get_ylabel() == "return per episode = −(Gymnasium steps)"
    assert "−200: no goal within 200 steps" in ax.get_legend_handles_labels()[1]
    assert values.get_suptitle().replace("\n", " ") == (
        "Mountain Car (action repeat 4): value function and greedy trajectory of run 0")
    panels = [ax for ax in values.axes if ax.get_xlabel()]  # not the colour bars
    assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in panels] == [("position",
                                                                       "velocity")] * 2
    assert [ax.get_title() for ax in panels] == [
        "Q(0)\ngreedy trajectory: truncated after 200 Gymnasium steps",
        "Dyna-MG(MixFS)\ngreedy trajectory: truncated after 200 Gymnasium steps"]
    assert "goal: position 0.5" in panels[0].get_legend_handles_labels()[1]


def test_an_agent_without_a_final_state_is_named_and_the_others_drawn(tmp_path, capsys,
                                                                      saved_figures):
    for i, agent in enumerate((Q0, MIXFS)):
        control_job(tmp_path / "m" / str(i), MOUNTAIN_CAR, always(RIGHT, 9),
                    grid_basis(LOW, HIGH), agent=agent)
    (tmp_path / "m" / "0" / "final_state.pt").unlink()
    values_png = tmp_path / "values.png"
    args = [str(tmp_path / "m"), "--out", str(tmp_path / "curves.png"), "--values",
            str(values_png)]
    assert navigation.main(args) == 0
    out = capsys.readouterr().out
    assert [line.split("|")[1].strip() for line in out.splitlines()[2:4]] == [
        "Q(0)", "Dyna-MG(MixFS)"]  # both in the table
    assert (f"- Q(0): {tmp_path / 'm' / '0' / 'final_state.pt'}: missing; the value figure "
            "needs the agents' final state") in out.splitlines()
    assert values_png.read_bytes()[:8] == PNG
    panels = [ax for ax in saved_figures[1].axes if ax.get_xlabel()]  # not the colour bars
    assert [ax.get_title().split("\n")[0] for ax in panels] == ["Dyna-MG(MixFS)"]
    # with no final state at all there is no value figure to draw: one line, status 2
    (tmp_path / "m" / "1" / "final_state.pt").unlink()
    with pytest.raises(SystemExit) as exit_info:
        navigation.main(args)
    assert exit_info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "no agent has a final state to draw" in line


# --- Gymnasium envs -----------------------------------------------------------------------------

def test_a_gym_mountain_car_job(tmp_path, saved_figures):
    """MountainCar-v0 through the bridge: the trajectory starts from ``reset(seed=0)`` and
    follows MountainCar-v0's formulas from Gymnasium's own start state, with the action repeated
    4 times."""
    job = control_job(tmp_path / "m" / "0", GYM_MOUNTAIN_CAR, always(RIGHT, 9),
                      grid_basis(LOW, HIGH))
    env = gymnasium.make("MountainCar-v0")
    obs, _ = env.reset(seed=0)
    start = float(env.unwrapped.state[0])  # float64; obs is it rounded to float32
    trajectory = trajectory_of(job)
    p, v, steps, _, truncated, actions = simulate(lambda p, v: RIGHT, start, 0.0)
    assert trajectory.states[0] == pytest.approx(obs.astype(np.float64), abs=0)
    assert trajectory.how == "truncated after 200 Gymnasium steps" and truncated
    assert trajectory.actions.tolist() == actions
    assert trajectory.states[-1] == pytest.approx([p, v], abs=1e-6)  # float32 observations

    values_png = tmp_path / "values.png"
    navigation.main([str(tmp_path / "m"), "--out", str(tmp_path / "curves.png"),
                     "--values", str(values_png)])
    assert values_png.read_bytes()[:8] == PNG
    panel = saved_figures[1].axes[0]
    assert (panel.get_xlabel(), panel.get_ylabel()) == ("position", "velocity")
    assert saved_figures[0].axes[0].get_title() == "Learning curves on MountainCar-v0 " \
                                                   "(action repeat 4)"


class Drift2D(gymnasium.Env):
    """A 2-D Gymnasium env with its own meaning: action 1 moves x1 by +0.1, action 0 moves x2;
    it terminates where x1 >= 0.45."""

    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
    action_space = gymnasium.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.zeros(2)
        return self.x.copy(), {}

    def step(self, action):
        self.x[0 if action == 1 else 1] += 0.1
        return self.x.copy(), -1.0, bool(self.x[0] >= 0.45), False, {}


DRIFT_ID = "mixfs_torch_tests/Drift2D-v0"
if DRIFT_ID not in gymnasium.registry:
    gymnasium.register(DRIFT_ID, entry_point=Drift2D, max_episode_steps=50)


def test_a_two_dimensional_gym_job(tmp_path, saved_figures):
    """Action repeat 2 stops at the step that terminates: x1 reaches 0.5 in 5 Gymnasium steps,
    3 decisions. Termination is not called a goal, and the axes are x1 and x2."""
    task = {"env": "gym", "id": DRIFT_ID, "kwargs": {}, "action_repeat": 2,
            "low": [-1.0, -1.0], "high": [1.0, 1.0]}
    job = control_job(tmp_path / "m" / "0", task, always(1, 9, n_actions=2),
                      grid_basis(task["low"], task["high"]), returns=np.full((2, 10), -5.0))
    trajectory = trajectory_of(job)
    assert trajectory.how == "terminated after 5 Gymnasium steps"
    assert trajectory.actions.tolist() == [1, 1, 1]
    assert trajectory.states[:, 0] == pytest.approx([0.0, 0.2, 0.4, 0.5])

    navigation.main([str(tmp_path / "m"), "--out", str(tmp_path / "curves.png"),
                     "--values", str(tmp_path / "values.png")])
    curves, values = saved_figures
    assert curves.axes[0].get_ylabel() == "return per episode"
    panel = values.axes[0]
    assert (panel.get_xlabel(), panel.get_ylabel()) == ("$x_1$", "$x_2$")
    assert panel.get_title().endswith("terminated after 5 Gymnasium steps")


def test_a_state_box_that_is_not_2d_has_no_value_figure(tmp_path, capsys):
    control_job(tmp_path / "m" / "0", CART_POLE, always(0, 9, n_actions=2),
                grid_basis([0.0, 0.0], [1.0, 1.0]), returns=np.full((2, 10), 20.0))
    curves_png = tmp_path / "curves.png"
    with pytest.raises(SystemExit) as exit_info:
        navigation.main([str(tmp_path / "m"), "--out", str(curves_png),
                         "--values", str(tmp_path / "values.png")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "CartPole-v1 has a 4-D state box" in err and "leave out --values" in err
    assert not curves_png.exists()  # it fails before anything is drawn
    navigation.main([str(tmp_path / "m"), "--out", str(curves_png)])  # the curves alone
    assert curves_png.read_bytes()[:8] == PNG


def test_maze_and_other_tasks_do_not_share_a_value_figure(tmp_path, capsys):
    basis = grid_basis([-1.0, -1.0], [1.0, 1.0])
    control_job(tmp_path / "m" / "0", MAZE, always(3, 9, n_actions=4), basis,
                returns=np.zeros((2, 10)))
    control_job(tmp_path / "m" / "1", MOUNTAIN_CAR, always(RIGHT, 9), grid_basis(LOW, HIGH),
                agent=Q0)
    with pytest.raises(SystemExit):
        navigation.main([str(tmp_path / "m"), "--values", str(tmp_path / "values.png")])
    assert "draw the value figure of each task on its own" in capsys.readouterr().err


def test_what_the_titles_say_of_a_task():
    assert navigation.is_mountain_car(MOUNTAIN_CAR) and navigation.is_mountain_car(
        GYM_MOUNTAIN_CAR)
    assert not navigation.is_mountain_car(CART_POLE) and not navigation.is_mountain_car(MAZE)
    assert not navigation.is_mountain_car({"env": "gym", "id": "no_such_module:Env-v0"})
    assert navigation.step_limit(MOUNTAIN_CAR) == navigation.step_limit(GYM_MOUNTAIN_CAR) == 200
    assert navigation.step_limit(CART_POLE) is None
    assert navigation.task_name(MOUNTAIN_CAR) == "Mountain Car (action repeat 4)"
    assert navigation.task_name(CART_POLE) == "CartPole-v1"
