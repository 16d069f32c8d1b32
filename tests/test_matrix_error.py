"""The planner's transition matrix against the task: the true columns against the tasks stepped
by hand, a model that is the truth has error 0, the visited weighting against a hand count,
the scalars and the picture read back from the event files, and the inspection afterwards."""

from __future__ import annotations

import json
import math
import pickle

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import DynaAgent, LinearQ
from mixfs_torch.envs import BatchedMaze2D, BatchedMountainCar
from mixfs_torch.envs.maze2d import Maze2DTask
from mixfs_torch.experiments.control import train
from mixfs_torch.features import NGnet
from mixfs_torch.models import SimpleDynamics
from mixfs_torch.models.matrix_error import (
    cannot_step_from,
    column_errors,
    matrix_errors,
    planner_columns,
    summaries,
    true_columns,
)

SIGMA = 0.05  # the hand bases' variance: sigma * I for every unit


def hand_phi(x, centres, sigma=SIGMA) -> np.ndarray:
    """Eq. (3) for equal isotropic covariances, by hand: the determinants cancel."""
    d2 = ((np.asarray(centres) - np.asarray(x)) ** 2).sum(-1)
    g = np.exp(-d2 / (2 * sigma))
    return g / g.sum()


def moved(x, y, dx, dy, n=10):
    """``n`` sub-steps added one by one, as the maze adds them."""
    for _ in range(n):
        x, y = x + dx, y + dy
    return x, y


# --- the true columns against the tasks stepped by hand -----------------------------------------

@pytest.mark.quick
def test_the_maze_columns_are_the_features_one_action_on_and_zero_where_it_ends():
    # an open area: from (0, 0) right 10 x 0.03 to (0.3, 0); from (-0.5, 0.5) up to (-0.5, 0.8);
    # from (0.9, 0.5) right it leaves the area at the 4th sub-step and from (0.5, 0) it enters
    # the goal disc (radius 0.15 around (0.75, 0)) at the 4th: both end, so their columns are 0
    centres = [[0.0, 0.0], [-0.5, 0.5], [0.9, 0.5], [0.5, 0.0]]
    features = NGnet.from_centres(centres, SIGMA)
    truth = true_columns(BatchedMaze2D(1, map="open"), features)  # [1, A, K, K]
    assert truth.shape == (1, 4, 4, 4)
    right, up = 3, 0
    np.testing.assert_allclose(truth[0, right, 0], hand_phi(moved(0.0, 0.0, 0.03, 0.0), centres),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(truth[0, up, 1], hand_phi(moved(-0.5, 0.5, 0.0, 0.03), centres),
                               rtol=1e-12, atol=1e-15)
    assert torch.equal(truth[0, right, 2], torch.zeros(4, dtype=torch.float64))
    assert torch.equal(truth[0, right, 3], torch.zeros(4, dtype=torch.float64))
    # every column that does not end is a distribution over the units
    ends = truth.sum(-1) == 0
    assert ends.sum() >= 2 and torch.allclose(truth.sum(-1)[~ends], torch.ones(1).double())


@pytest.mark.quick
def test_the_maze_columns_with_a_wall_follow_the_reference_act_from_each_centre():
    cfg = helpers.compose("navigate", runs=2, episodes=1, tensorboard=False)
    run = helpers.rollout(cfg)
    truth = true_columns(run.task, run.features)
    reference = Maze2DTask(map="wall")
    centres = run.features.centres
    for r in range(2):
        for a in range(4):
            for i in range(0, centres.shape[1], 7):
                x, y, _, ended = reference.act(*centres[r, i].tolist(), a)
                expected = torch.zeros(centres.shape[1], dtype=torch.float64) if ended else \
                    run.features(torch.tensor([[[x, y]]] * 2, dtype=torch.float64))[r, 0]
                torch.testing.assert_close(truth[r, a, i], expected, rtol=0, atol=1e-13)


def hand_mountain_car(p, v, action, repeat):
    """Gymnasium's MountainCar-v0 step, ``repeat`` times with the math module, stopping at the
    goal: ``(p, v, terminated)``."""
    for _ in range(repeat):
        v += (action - 1) * 0.001 + math.cos(3 * p) * (-0.0025)
        v = min(max(v, -0.07), 0.07)
        p = min(max(p + v, -1.2), 0.6)
        if p == -1.2 and v < 0:
            v = 0.0
        if p >= 0.5 and v >= 0:
            return p, v, True
    return p, v, False


@pytest.mark.quick
@pytest.mark.parametrize("repeat", [1, 4])
def test_the_mountain_car_columns_are_one_decision_of_its_physics(repeat):
    states = [(-0.5, 0.0), (0.40, 0.03), (-1.19, -0.05), (0.1, -0.02)]
    task = BatchedMountainCar(1, action_repeat=repeat)
    x = torch.tensor([[s for s in states for _ in range(3)]], dtype=torch.float64)  # [1, 12, 2]
    action = torch.tensor([[0, 1, 2] * len(states)])
    before = task.state_dict()
    x_next, reward, terminated = task.step_from(x, action)
    for n, ((p, v), a) in enumerate(zip([s for s in states for _ in range(3)],
                                        [0, 1, 2] * len(states), strict=True)):
        hp, hv, ended = hand_mountain_car(p, v, a, repeat)
        assert x_next[0, n].tolist() == pytest.approx([hp, hv], abs=1e-15)
        assert bool(terminated[0, n]) == ended
    assert bool(terminated.any()) == (repeat == 4)  # from (0.40, 0.03) four steps reach the goal
    for key, value in before.items():  # the cars' own state is untouched
        if isinstance(value, torch.Tensor):
            assert torch.equal(task.state_dict()[key], value)
    # and the columns: the features there, zero where the decision ends
    centres = [list(s) for s in states]
    sigma = [0.01, 1e-4]
    features = NGnet.from_centres(centres, sigma)
    truth = true_columns(task, features)
    for i, (p, v) in enumerate(states):
        for a in range(3):
            hp, hv, ended = hand_mountain_car(p, v, a, repeat)
            g = np.exp(-0.5 * (((np.array(centres) - [hp, hv]) ** 2) / sigma).sum(-1))
            expected = np.zeros(4) if ended else g / g.sum()
            np.testing.assert_allclose(truth[0, a, i], expected, rtol=1e-9, atol=1e-12)


@pytest.mark.quick
def test_a_task_without_step_from_has_no_matrix_error():
    from protocol_example import Corridor

    assert "step_from" in cannot_step_from(Corridor(runs=1))
    assert cannot_step_from(BatchedMaze2D(1)) is None


# --- the error and its summaries --------------------------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("constrain", [False, True])
def test_a_simple_model_whose_matrix_is_the_truth_has_error_zero(constrain):
    cfg = helpers.compose("navigate", runs=2, episodes=1, tensorboard=False)
    run = helpers.rollout(cfg)
    truth = true_columns(run.task, run.features)  # [R, A, K(i), K(j)]
    model = SimpleDynamics(run.features, 4, alpha=0.1, constrain=constrain)
    with torch.no_grad():
        model.F.copy_(truth.transpose(-1, -2))  # F_a[j, i] = phi_j(T(c_i, a))
    model.forget_cache()
    errors = column_errors(model, truth)
    assert errors.shape == (2, 4, run.features.n_units)
    # a true column is a distribution or zero: the constraint leaves it (to its last bits)
    assert float(errors.max()) <= (1e-15 if constrain else 0.0)
    model.F.data[1, 2, :, 5] += torch.tensor([0.3, 0.4] + [0.0] * 62, dtype=torch.float64)
    model.forget_cache()
    errors = column_errors(model, truth)
    if not constrain:  # one column off by (0.3, 0.4): its error is 0.5, every other one 0
        assert float(errors[1, 2, 5]) == pytest.approx(0.5, abs=1e-15)
        errors[1, 2, 5] = 0.0
        assert float(errors.max()) == 0.0


class NoisyMaze:
    """The maze with Gaussian noise on each outcome of ``step_from``, drawn from a stream that
    ``restart`` sets back to its start."""

    noisy_steps = True

    def __init__(self, task):
        self.task, self.n_actions = task, task.n_actions
        self.restart()

    def restart(self):
        self.stream = torch.Generator().manual_seed(7)

    def step_from(self, x, action):
        x_next, reward, terminated = self.task.step_from(x, action)
        noise = torch.randn(x_next.shape, generator=self.stream, dtype=x_next.dtype)
        return x_next + 0.01 * noise, reward, terminated


@pytest.mark.parametrize("noisy", [False, True])
def test_the_errors_made_one_action_at_a_time_are_the_whole_tensors(noisy):
    cfg = helpers.compose("navigate", runs=2, episodes=1, tensorboard=False)
    run = helpers.rollout(cfg)
    task = NoisyMaze(run.task) if noisy else run.task
    truth = true_columns(task, run.features)  # noisy: the mean of 16 outcomes per column
    model = SimpleDynamics(run.features, 4, alpha=0.1, constrain=False)
    with torch.no_grad():
        model.F.copy_(truth.transpose(-1, -2))
        model.F.data[1, 2, :, 5] += torch.tensor([0.3, 0.4] + [0.0] * 62, dtype=torch.float64)
    model.forget_cache()
    if noisy:
        task.restart()  # the blocks must draw the noise the whole tensor drew
    errors = matrix_errors(model, task, run.features)
    assert float(errors[1, 2, 5]) == pytest.approx(0.5, abs=1e-15)  # the one column off
    errors[1, 2, 5] = 0.0
    assert float(errors.max()) == 0.0


@pytest.mark.quick
def test_the_summaries_by_hand():
    errors = torch.tensor([[[1.0, 3.0], [2.0, 5.0]], [[4.0, 4.0], [0.0, 8.0]]])  # [R, A, K]
    mass = torch.tensor([[[1.0, 0.0], [3.0, 0.0]], [[0.0, 0.5], [0.0, 1.5]]])
    plain, visited = summaries(errors, mass)
    assert plain.tolist() == [11 / 4, 16 / 4]
    assert visited.tolist() == [(1 * 1 + 3 * 2) / 4, (0.5 * 4 + 1.5 * 8) / 2]
    assert summaries(errors, None)[1] is None


@pytest.mark.quick
def test_the_feature_mass_is_the_hand_count_of_the_steps_taken():
    # theta = 0: the policy is uniform, so u picks action floor(4 u) (inverse-CDF sampling)
    agent = DynaAgent(LinearQ(3, 4, 2, 0.1, 0.9, 0.1))
    stepping = torch.tensor([True, False, True])
    agent.count_feature_mass(lambda: stepping)
    phi1 = torch.tensor([[0.2, 0.8], [0.5, 0.5], [1.0, 0.0]], dtype=torch.float64)
    phi2 = torch.tensor([[0.6, 0.4], [0.1, 0.9], [0.3, 0.7]], dtype=torch.float64)
    a1 = agent.act(phi1, torch.tensor([0.1, 0.6, 0.9], dtype=torch.float64))
    stepping = torch.tensor([True, True, False])
    a2 = agent.act(phi2, torch.tensor([0.1, 0.3, 0.55], dtype=torch.float64))
    assert a1.tolist() == [0, 2, 3] and a2.tolist() == [0, 1, 2]
    expected = torch.zeros(3, 4, 2, dtype=torch.float64)
    expected[0, 0] = torch.tensor([0.2 + 0.6, 0.8 + 0.4], dtype=torch.float64)  # 0 twice
    expected[1, 1] = torch.tensor([0.1, 0.9], dtype=torch.float64)  # waited, then took 1
    expected[2, 3] = torch.tensor([1.0, 0.0], dtype=torch.float64)  # took 3, then waited
    assert torch.equal(agent.feature_mass, expected)
    assert DynaAgent(LinearQ(3, 4, 2, 0.1, 0.9, 0.1)).feature_mass is None
    # a copy keeps the mass, and counts only once told where the stepping runs come from
    copied = pickle.loads(pickle.dumps(agent))
    copied.act(phi1, torch.tensor([0.1, 0.6, 0.9], dtype=torch.float64))
    assert torch.equal(copied.feature_mass, expected)


def test_a_jobs_feature_mass_counts_each_real_step_once(tmp_path):
    # the features of a state sum to 1, so a run's mass sums to its real steps
    cfg = helpers.compose("navigate", runs=3, episodes=4, tensorboard=False,
                          on_nonfinite="stop")
    metrics = train(cfg, output_dir=tmp_path)
    state = torch.load(tmp_path / "model_state.pt", weights_only=True)
    steps = [sum(lengths) for lengths in metrics["lengths"]]
    assert state["feature_mass"].sum(dim=(1, 2)).tolist() == pytest.approx(steps, rel=1e-12)
    errors = metrics["model_errors"]
    assert set(errors) == {"feature_rms", "state_error", "matrix_error", "matrix_error_visited"}
    assert all(0 < e < 2 for e in errors["matrix_error"] + errors["matrix_error_visited"])


MODEL_STATE_KEYS = {"model", "feature_mass", "centres", "covariances", "runs_kept"}


@pytest.mark.parametrize("links", [True, False])
def test_model_state_is_a_second_name_of_the_kept_checkpoint(tmp_path, monkeypatch, links):
    import os

    if not links:  # a file system without hard links: the file is written instead
        def refuse(*args, **kwargs):
            raise OSError("no hard links here")

        monkeypatch.setattr(os, "link", refuse)
    cfg = helpers.compose("navigate", runs=2, episodes=3, tensorboard=False)
    train(cfg, output_dir=tmp_path)
    checkpoint, state_file = tmp_path / "checkpoint.pt", tmp_path / "model_state.pt"
    assert os.path.samefile(checkpoint, state_file) is links
    state = torch.load(state_file, weights_only=True)
    assert MODEL_STATE_KEYS <= set(state)
    saved = torch.load(checkpoint, weights_only=True)["rollout"]["agent"]
    for name, value in state["model"].items():  # the model's tensors, as the learner kept them
        assert torch.equal(value, saved[f"model.{name}"]), name
    assert not list(tmp_path.glob(".model_state.pt.*"))  # no link left behind


def test_without_a_kept_checkpoint_model_state_is_its_own_file(tmp_path):
    cfg = helpers.compose("navigate", runs=2, episodes=3, tensorboard=False,
                          keep_checkpoint=False)
    train(cfg, output_dir=tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()
    state = torch.load(tmp_path / "model_state.pt", weights_only=True)
    assert set(state) == MODEL_STATE_KEYS
    assert state["runs_kept"] == [0, 1]


def test_measuring_the_matrix_changes_nothing_the_model_keeps():
    cfg = helpers.compose("navigate", runs=2, episodes=1, tensorboard=False)
    run = helpers.rollout(cfg)
    for _ in range(40):
        run.step()
    model = run.agent.model
    model.dF.data[0, 1, 3, 3] += 0.01  # a stale pair
    model._stale[0, 1] = True
    assert bool(model._partial.any())  # the fused learn computed only the rows it read
    kept = {k: v.clone() for k, v in model.state_dict().items()}
    read = (~model._partial).unsqueeze(-1) | model._rows_ok  # [R, A, K]: the rows read
    cache = model._matrix_t.clone()
    columns = planner_columns(model)
    for k, v in kept.items():
        assert torch.equal(model.state_dict()[k], v), k
    assert torch.equal(model._matrix_t[read], cache[read])  # what the planner read stays
    # the stale pair is computed anew, every other one is the cache the planner read
    assert torch.equal(columns[1], model._matrix_t[1])
    assert float((columns[0, 1] - model._matrix_t[0, 1]).abs().max()) > 0
    fresh = model.transition_matrix(transposed=True)
    torch.testing.assert_close(columns, fresh, rtol=0, atol=1e-14)


# --- in TensorBoard and metrics.json, and afterwards --------------------------------------------

def events(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    reader = EventAccumulator(str(folder), size_guidance={"images": 0, "scalars": 0})
    reader.Reload()
    return reader


def test_the_tags_read_back_from_the_event_files(tmp_path):
    cfg = helpers.compose("navigate", runs=2, episodes=7, tensorboard=True, image_every=3,
                          model_error_every=2)
    metrics = train(cfg, output_dir=tmp_path)
    reader = events(tmp_path)
    tags = reader.Tags()
    for tag in ("model/matrix_error", "model/matrix_error_visited"):
        # after 2, 4 and 6 episodes of every run, and at the end (episode index 6)
        assert [e.step for e in reader.Scalars(tag)] == [1, 3, 5, 6]
        assert {f"{tag}/run_00", f"{tag}/run_01"} <= set(tags["scalars"])
    last = reader.Scalars("model/matrix_error")[-1].value
    assert last == pytest.approx(np.mean(metrics["model_errors"]["matrix_error"]), rel=1e-6)
    last = reader.Scalars("model/matrix_error_visited/run_01")[-1].value
    assert last == pytest.approx(metrics["model_errors"]["matrix_error_visited"][1], rel=1e-6)
    # the picture: after 3 and 6 episodes, and at the end
    assert [e.step for e in reader.Images("images/model_error")] == [2, 5, 6]


@pytest.mark.parametrize("tensorboard", [True, False])
def test_a_task_that_cannot_be_stepped_from_states_logs_neither_and_says_so(tmp_path, caplog,
                                                                           tensorboard):
    caplog.set_level("INFO")
    cfg = helpers.compose("control", "env=gym", "env.id=Acrobot-v1",
                          "env.features.n_per_axis=[2,2,2,2,2,2]", runs=1, episodes=1,
                          tensorboard=tensorboard)
    metrics = train(cfg, output_dir=tmp_path)
    said = [r.getMessage() for r in caplog.records if "model/matrix_error" in r.getMessage()]
    assert len(said) == 1 and "cannot be stepped" in said[0], said
    if tensorboard:
        assert not [t for t in events(tmp_path).Tags()["scalars"] if "matrix_error" in t]
        assert "images/model_error" not in events(tmp_path).Tags()["images"]
    assert metrics["model_errors"]["matrix_error"] is None
    assert metrics["model_errors"]["matrix_error_visited"] is None


def test_the_inspection_afterwards_gives_the_jobs_numbers(tmp_path, capsys):
    from mixfs_torch.analysis import model_error

    cfg = helpers.compose("navigate", "model=simple", runs=2, episodes=3, tensorboard=False,
                          keep_checkpoint=False)
    metrics = train(cfg, output_dir=tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()
    assert model_error.main([str(tmp_path), "--run", "1"]) == 0
    out = capsys.readouterr().out
    plain = metrics["model_errors"]["matrix_error"]
    visited = metrics["model_errors"]["matrix_error_visited"]
    assert f"  1  {plain[1]:12.4f}  {visited[1]:20.4f}" in out
    assert f"{np.mean(plain):.4f}  95% CI" in out
    from PIL import Image

    assert Image.open(tmp_path / "model_error.png").size == (396, 356)


def test_the_load_frame_has_the_model_errors(tmp_path):
    from mixfs_torch.analysis import load

    cfg = helpers.compose("navigate", runs=2, episodes=2, tensorboard=False)
    metrics = train(cfg, output_dir=tmp_path)
    frame = load(tmp_path)
    for key in ("feature_rms", "state_error", "matrix_error", "matrix_error_visited"):
        by_run = frame.groupby("run")[f"model_errors.{key}"].first().tolist()
        assert by_run == metrics["model_errors"][key]
    json.dumps(metrics)  # plain values


@pytest.mark.quick
def test_the_bridge_steps_cartpole_from_states_as_gymnasium_does():
    import gymnasium

    from mixfs_torch.envs import GymBridge

    box = {"low": [-2.4, -3.0, -0.21, -3.0], "high": [2.4, 3.0, 0.21, 3.0]}
    task = GymBridge(1, id="CartPole-v1", action_repeat=2, **box)
    before = task.state_dict()["envs"][0]["state"].clone()
    x = torch.tensor([[[0.0, 0.1, 0.02, -0.1], [0.5, 0.0, 0.2, 2.0]]], dtype=torch.float64)
    action = torch.tensor([[1, 0]])
    x_next, reward, terminated = task.step_from(x, action)
    env = gymnasium.make("CartPole-v1").unwrapped
    env.reset(seed=1)
    for n, a in enumerate(action[0].tolist()):
        env.state, total = x[0, n].numpy().copy(), 0.0
        for _ in range(2):
            obs, r, ended, _, _ = env.step(a)
            total += r
            if ended:
                break
        assert x_next[0, n].tolist() == pytest.approx(obs.astype(np.float64).tolist(), abs=0)
        assert bool(terminated[0, n]) == ended and float(reward[0, n]) == total
    assert terminated[0].tolist() == [False, True]  # the pole past 12 degrees: the end
    assert torch.equal(task.state_dict()["envs"][0]["state"], before)  # the run's copy untouched
    assert cannot_step_from(task) is None


@pytest.mark.quick
def test_the_predecessor_links_by_hand():
    from mixfs_torch.analysis.model_error import predecessors

    # columns[r, a, j, i] = F_a[i, j]: from unit j to unit i under action a
    columns, truth = torch.zeros(1, 2, 2, 2), torch.zeros(1, 2, 2, 2)
    columns[0, 0, 0, 1] = 0.5  # 0 -> 1 under action 0: a link
    columns[0, 1, 1, 1] = 0.9  # 1 -> 1: no unit is its own predecessor
    columns[0, 1, 1, 0] = 0.2  # 1 -> 0, below th2
    truth[0, 1, 0, 1] = 0.4  # 0 -> 1, under the other action: the same link
    truth[0, 0, 1, 0] = 0.6  # 1 -> 0
    found = predecessors(columns, truth, 0.3)
    assert found["links"].tolist() == [1] and found["true_links"].tolist() == [2]
    assert found["recall"].tolist() == [0.5] and found["precision"].tolist() == [1.0]
    assert predecessors(columns, truth, None) is None
    # without the true columns: the matrix's own links alone
    alone = predecessors(columns, None, 0.3)
    assert alone["links"].tolist() == [1] and alone["recall"] is None


@pytest.mark.parametrize("agent", ["model=mixfs", "model=mixfs_autograd"])
def test_measuring_every_episode_leaves_the_jobs_numbers_as_they_are(tmp_path, agent):
    # the autograd rule turns a change of one last bit into other curves within 100 steps
    cfg = {"runs": 2, "episodes": 6}
    measured = train(helpers.compose("navigate", agent, "kernels=torch", tensorboard=True,
                                     model_error_every=1, image_every=1, **cfg),
                     output_dir=tmp_path / "measured")
    plain = train(helpers.compose("navigate", agent, "kernels=torch", tensorboard=False, **cfg),
                  output_dir=tmp_path / "plain")
    for key in ("returns", "lengths", "model_errors"):
        assert measured[key] == plain[key], key


def test_a_model_with_a_matrix_of_its_own_is_measured_as_its_planner_sees_it():
    from own_model_example import HalfMatrix

    from mixfs_torch.models import MixFS

    cfg = helpers.compose("navigate", runs=2, episodes=1, tensorboard=False)
    run = helpers.rollout(cfg)
    plain, half = MixFS(run.features, 4, 0.1), HalfMatrix(run.features, 4, 0.1)
    with torch.no_grad():
        for p, q in zip(plain.parameters(), half.parameters(), strict=True):
            p.copy_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1),
                                       dtype=p.dtype))
            q.copy_(p)
    torch.testing.assert_close(planner_columns(half), planner_columns(plain) / 2, rtol=0,
                               atol=1e-15)


@pytest.mark.quick
def test_spearman_by_hand():
    from mixfs_torch.analysis.summaries import spearman

    # no ties: 1 - 6 sum d^2 / (n (n^2 - 1)) = 1 - 6 * 2 / 60
    assert float(spearman(np.array([1.0, 2, 3, 4]), np.array([1.0, 3, 2, 4]))) == \
        pytest.approx(0.8, abs=1e-15)
    # a tie shares its mean rank: ranks (0.5, 0.5, 2) and (0, 1, 2), Pearson 1.5 / sqrt(3)
    rows = spearman(np.array([[1.0, 1, 2], [3.0, 2, 1]]), np.array([[1.0, 2, 3], [1.0, 2, 3]]))
    assert rows.tolist() == pytest.approx([1.5 / math.sqrt(3), -1.0], abs=1e-15)
    assert np.isnan(spearman(np.array([1.0, 1.0]), np.array([1.0, 2.0])))


def test_which_error_predicts_planning_from_two_tiny_sweeps(tmp_path, capsys):
    from mixfs_torch.analysis import planning_errors

    for agent in ("dyna_simple", "dyna_mixfs", "q0"):
        train(helpers.compose("navigate", f"agent={agent}", runs=3, episodes=2,
                              tensorboard=False), output_dir=tmp_path / agent)
    broken = tmp_path / "broken"  # a job whose metrics.json cannot be read
    broken.mkdir()
    (broken / "metrics.json").write_text("{not json")
    assert planning_errors.main([str(tmp_path / name) for name in
                                 ("dyna_simple", "dyna_mixfs", "q0", "broken")]
                                + ["--structure", "--out", str(tmp_path / "errors.png")]) == 0
    out = capsys.readouterr().out
    assert "| no             | Simple" in out and "| no             | MixFS, two-step" in out
    assert "Simple vs MixFS" in out and "predecessor_recall" in out
    assert (tmp_path / "errors.png").stat().st_size > 0
    # the two jobs no row holds are named under the tables, each with why
    left = out[out.index("Not in the table"):].splitlines()
    assert left[0] == "Not in the table (2 of 4 jobs: 1 unreadable, 1 complete):"
    assert left[1].startswith(f"- {broken}: unreadable") and "metrics.json" in left[1]
    assert left[2] == f"- {tmp_path / 'q0'}: its agent (Q(0)) has no model, so no model errors"
    assert "Q(0)" not in out[:out.index("Not in the table")]
