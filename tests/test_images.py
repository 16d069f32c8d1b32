"""The job's picture ``images/value_function`` in TensorBoard: written at the expected episodes,
run 0's value panel with the goal where the task has it; nothing for a task without a 2-D
state, nor without Pillow; no matplotlib. Its drawing (``drawing.picture``), against pixels
worked out by hand from the layout (the map's corner at (8, 36), 300 x 300 pixels for the
maze's area, 400 x 300 for a box): viridis's published colours where a known value map puts
them, the walls, the goal, the path's ends, the box's edge and the colour bar."""

from __future__ import annotations

import io
import logging
import sys

import helpers
import numpy as np
import pytest

from mixfs_torch import drawing
from mixfs_torch.drawing import ValuePanel
from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments import images
from mixfs_torch.experiments.control import Loop
from mixfs_torch.logging import Writer

GOLD = np.array([255, 215, 0])  # matplotlib's "gold", the goal's colour
RED = np.array([214, 39, 40])  # matplotlib's "tab:red", the path's end
# viridis at 0, 0.5 and 1, as published with the colour map (#440154, #21918c, #fde725)
VIRIDIS_LOW, VIRIDIS_MID, VIRIDIS_HIGH = (68, 1, 84), (33, 145, 140), (253, 231, 37)
CARTPOLE = ("env=gym", "env.id=CartPole-v1", "env.low=[-2.4,-3,-0.21,-3]",
            "env.high=[2.4,3,0.21,3]", "env.features.n_per_axis=3")
# a maze as a task's settings() give it, and Mountain Car's box
MAZE = {"env": "maze2d", "bound": 1.0, "walls": [[-0.1, 1.0, 0.1, -0.2]], "start": [-0.8, 0.1],
        "goal": [0.75, 0.0], "goal_radius": 0.1}
CAR = {"env": "mountain_car", "low": [-1.2, -0.07], "high": [0.6, 0.07], "action_repeat": 4,
       "max_steps": 200}


def job(tmp_path, *overrides: str, every: int = 2, episodes: int = 4, after=()):
    """A tiny job with the TensorBoard hooks as a job has them (one writer for the curves and
    the picture, ``after`` the hooks that follow them); returns its rollout, its picture hook
    and its event file's reader."""
    # Q(0): the picture reads only theta, and this agent learns one fastest
    cfg = helpers.compose("control", "agent=q0", *overrides, runs=2, episodes=episodes,
                          tensorboard=True)
    run = helpers.rollout(cfg)
    writer = Writer(tmp_path)
    picture = images.ValueImage(writer, every, run.task.settings())
    try:
        Loop(run, [H.TensorBoard(writer, cfg.log_every), picture, *after],
             H.NumericalGuard(cfg.guard_every, cfg.on_nonfinite)).fit()
    except H.JobStopped:
        pass
    writer.close()
    return run, picture, read(tmp_path)


def read(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder), size_guidance={"images": 0})
    events.Reload()
    return events


def decode(event) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(event.encoded_image_string)).convert("RGB"))


def at(task: dict, picture: np.ndarray, x: float, y: float) -> np.ndarray:
    """The colour of ``picture`` at the state ``(x, y)``, as integers."""
    col, row = drawing.Frame.of(task).pixel(x, y)
    return picture[int(row), int(col)].astype(int)


def is_viridis(colour: np.ndarray, tol: int = 0) -> bool:
    return int(np.abs(drawing.VIRIDIS.astype(int) - colour).max(axis=1).min()) <= tol


def final_picture(run, picture) -> np.ndarray:
    """The picture of the job's final learner, as the hook titles it."""
    theta, features = drawing.one_run(run.agent.q.theta, run.features.centres,
                                      run.features.covariances, 0)
    panel = drawing.value_panel(run.task.settings(), theta, features, images.GRID)
    return drawing.picture(run.task.settings(), panel,
                           f"{picture.name}, run 0, episode {run.slowest - 1}")


# --- the job's pictures --------------------------------------------------------------------------

# at the index of the last episode done, the step of its charts/episodic_return: a job of 4
# episodes logs those at 0 to 3, and with every=2 its pictures after episodes 2 and 4 at 1 and 3
@pytest.mark.parametrize(("every", "steps"), [(2, [1, 3]), (3, [2, 3]), (0, [])])
def test_a_maze_job_writes_run_0s_value_function(tmp_path, every, steps):
    run, picture, events = job(tmp_path, every=every)
    shown = events.Images(images.TAG) if steps else []
    assert [e.step for e in shown] == steps
    assert images.TAG in events.Tags()["images"] or not steps
    if not steps:
        return
    # 8 + 300 + 10 + 14 + 64 pixels across (margin, map, gap, colour bar, its words), and
    # 36 + 300 + 20 down (the title's two lines, the map, the axes' line)
    assert {(e.width, e.height) for e in shown} == {(396, 356)}
    last = decode(shown[-1])
    # the final learner's panel, drawn again (PNG is lossless)
    np.testing.assert_array_equal(last, final_picture(run, picture))
    # the goal's ring is gold 1.5 pixels inside its radius (0.15: 22.5 pixels), 150 pixels a
    # unit of the state
    task = run.task.settings()
    (gx, gy), radius = task["goal"], task["goal_radius"]
    np.testing.assert_array_equal(at(task, last, gx + radius - 1.5 / 150, gy), GOLD)
    # and a corner of the area, far from the goal and the path, is the value map itself
    assert is_viridis(at(task, last, 0.9, -0.9))


@pytest.mark.parametrize("env", [("env=mountain_car",),
                                 ("env=gym", "env.id=MountainCar-v0", "env.action_repeat=4")],
                         ids=["twin", "bridge"])
def test_a_mountain_car_job_writes_its_value_function(tmp_path, env):
    run, picture, events = job(tmp_path, *env)
    shown = events.Images(images.TAG)
    assert [e.step for e in shown] == [1, 3]
    assert {(e.width, e.height) for e in shown} == {(496, 356)}
    last = decode(shown[-1])
    np.testing.assert_array_equal(last, final_picture(run, picture))
    # the goal line p = 0.5 in gold, near the top of the box, away from the trajectory
    np.testing.assert_array_equal(at(run.task.settings(), last, 0.5, 0.06), GOLD)


def test_a_task_without_a_2d_state_writes_no_picture(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger=images.__name__):
        _, picture, events = job(tmp_path, *CARTPOLE, episodes=2, every=1)
    assert events.Tags()["images"] == []
    said = [r for r in caplog.records if r.name == images.__name__]
    assert len(said) == 1 and said[0].levelno == logging.INFO
    assert "4-D state" in said[0].getMessage() and not picture.on


def test_a_job_draws_its_pictures_without_matplotlib(tmp_path, caplog, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    with caplog.at_level(logging.INFO, logger=images.__name__):
        _, _, events = job(tmp_path, episodes=2, every=1)
    assert [e.step for e in events.Images(images.TAG)] == [0, 1]
    assert [r for r in caplog.records if r.name == images.__name__] == []


def test_without_pillow_the_job_warns_once_and_writes_no_picture(tmp_path, caplog,
                                                                  monkeypatch):
    monkeypatch.setitem(sys.modules, "PIL", None)  # import PIL now fails
    with caplog.at_level(logging.INFO, logger=images.__name__):
        _, picture, events = job(tmp_path, episodes=2, every=1)
    assert events.Tags()["images"] == []
    said = [r for r in caplog.records if r.name == images.__name__]
    assert [(r.levelno, r.getMessage()) for r in said] == [
        (logging.WARNING, "images/value_function needs Pillow: pip install 'pillow>=10.1'")]
    assert not picture.on


class StopAt(H.Hook):
    """Stops the job once every run has done ``episodes`` episodes."""

    def __init__(self, episodes: int) -> None:
        self.episodes = episodes

    def on_step_end(self, loop) -> None:
        if loop.rollout.slowest >= self.episodes:
            raise H.JobStopped("stopped by the test")


def test_a_stopped_job_has_written_the_picture_of_its_last_step(tmp_path):
    # the stop comes in the step that draws the picture after episode 2 (at its index 1)
    run, _, events = job(tmp_path, every=2, episodes=4, after=[StopAt(2)])
    assert run.slowest == 2 and not run.finished
    assert [e.step for e in events.Images(images.TAG)] == [1]


def test_a_writer_without_tensorboard_records_no_picture(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where TensorBoard's writer would make its runs/ folder
    writer = Writer(None)
    writer.image(images.TAG, np.zeros((4, 5, 3), dtype=np.uint8), 0)
    writer.close()
    assert writer._tb is None
    assert list(tmp_path.iterdir()) == []  # no event file, no folder




# --- the colours -----------------------------------------------------------------------------

@pytest.mark.quick
def test_the_colour_table_is_viridis():
    colours = drawing.VIRIDIS
    assert colours.shape == (256, 3) and colours.dtype == np.uint8
    assert tuple(colours[0]) == VIRIDIS_LOW
    assert tuple(colours[128]) == VIRIDIS_MID
    assert tuple(colours[255]) == VIRIDIS_HIGH
    colormaps = pytest.importorskip("matplotlib").colormaps
    reference = colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255
    assert np.abs(colours - reference).max() <= 0.5  # each rounded to the nearest byte


@pytest.mark.quick
def test_values_pick_their_colours_as_matplotlib_does():
    # floor(256 v) on [0, 1], the ends clipped; not finite: the background
    value = np.array([0.0, 1 / 256, 0.5 - 1e-9, 0.5, 0.999, 1.0, -3.0, 7.0, np.nan, np.inf])
    assert drawing.colour_index(value, 0.0, 1.0).tolist() == [
        0, 1, 127, 128, 255, 255, 0, 255, drawing.BAD, drawing.BAD]
    assert tuple(drawing.COLOURS[drawing.BAD]) == (255, 255, 255)
    # and on another range, against matplotlib's own mapping where it is installed
    mpl = pytest.importorskip("matplotlib")
    values = np.random.default_rng(0).uniform(-2.0, 5.0, 1000)
    norm = mpl.colors.Normalize(-1.5, 4.0)
    expected = mpl.colormaps["viridis"](norm(values), bytes=True)[:, :3].astype(int)
    got = drawing.COLOURS[drawing.colour_index(values, -1.5, 4.0)].astype(int)
    assert np.abs(got - expected).max() <= 1  # matplotlib's bytes are truncated, ours rounded


# --- the drawing, pixel by pixel -----------------------------------------------------------------

def panel(value, states, how="no goal within 3 actions", actions=None, goal_line=None):
    return ValuePanel(np.asarray(value, dtype=np.float64),
                      None if states is None else np.asarray(states, dtype=np.float64),
                      how, None if actions is None else np.asarray(actions), goal_line)


@pytest.mark.quick
def test_a_known_value_map_shows_its_colours_where_its_cells_are():
    # a 4 x 4 map of 0..15 but for 7.5 at row 1, column 3; row i at the i-th x2 from below,
    # so cell (i, j) spans x1 in [-1 + j / 2, -1 + (j + 1) / 2] and x2 in [-1 + i / 2,
    # -1 + (i + 1) / 2]: on 300 x 300 pixels from (8, 36), columns 8 + 75 j to 82 + 75 j and
    # rows 36 + 75 (3 - i) to 110 + 75 (3 - i)
    value = np.arange(16.0).reshape(4, 4)
    value[1, 3] = 7.5
    picture = drawing.picture({**MAZE, "walls": []}, panel(value, None, "a known map"), "map")
    assert picture.shape == (356, 396, 3) and picture.dtype == np.uint8
    # the range 0..15 onto viridis's 256 colours: floor(256 v / 15), 15 clipped to 255
    np.testing.assert_array_equal(picture[36 + 75 * 3 + 40, 8 + 40], VIRIDIS_LOW)  # v = 0
    np.testing.assert_array_equal(picture[36 + 40, 8 + 75 * 3 + 40], VIRIDIS_HIGH)  # v = 15
    np.testing.assert_array_equal(picture[36 + 75 * 2 + 10, 8 + 75 * 3 + 70], VIRIDIS_MID)
    for i in range(4):
        for j in range(4):
            cell = picture[36 + 75 * (3 - i):111 + 75 * (3 - i), 8 + 75 * j:83 + 75 * j]
            cell = cell.reshape(-1, 3)
            shown = np.unique(cell, axis=0)
            index = min(int(256 * value[i, j] / 15), 255)
            if np.hypot(-0.75 + j / 2 - 0.75, -0.75 + i / 2) < 0.3:  # the goal's ring is here
                assert (cell == drawing.VIRIDIS[index]).all(axis=1).mean() > 0.8
            else:
                assert shown.tolist() == [drawing.VIRIDIS[index].tolist()], (i, j)


@pytest.mark.quick
def test_the_maze_shows_its_walls_goal_edge_and_path_ends():
    states = [MAZE["start"], [-0.5, 0.1], [-0.5, -0.5]]
    picture = drawing.picture(MAZE, panel(np.full((11, 11), 0.3), states), "flat")
    # a flat map is its colour scale's middle (0.3 - 0.5 .. 0.3 + 0.5), viridis's #21918c
    np.testing.assert_array_equal(picture[36 + 30, 8 + 250], VIRIDIS_MID)  # (0.667, 0.8)
    # the wall (-0.1, 1) -> (0.1, -0.2), 4 pixels wide: at its middle (0, 0.4), column
    # 8 + 150 and row 36 + 0.6 / 2 * 300, and 1 pixel either side of it
    for dc in (-1, 0, 1):
        np.testing.assert_array_equal(picture[126, 158 + dc], [0, 0, 0])
    np.testing.assert_array_equal(picture[126, 158 + 5], VIRIDIS_MID)
    # the goal (0.75, 0), radius 0.1: a ring of 15 pixels around column 270.5, row 186, gold
    # from 12 to 15 pixels out with a black pixel either side; the map inside it
    np.testing.assert_array_equal(picture[186, 270 + 14], GOLD)
    np.testing.assert_array_equal(picture[186 - 14, 270], GOLD)
    np.testing.assert_array_equal(picture[186, 270 + 17], VIRIDIS_MID)
    np.testing.assert_array_equal(picture[186, 270], VIRIDIS_MID)
    # the area's edge: black just outside the map (column 7, row 35), white beyond it
    np.testing.assert_array_equal(picture[100, 7], [0, 0, 0])
    np.testing.assert_array_equal(picture[35, 100], [0, 0, 0])
    np.testing.assert_array_equal(picture[100, 5], [255, 255, 255])
    # the start's white dot at (-0.8, 0.1): column 8 + 0.2 * 150 = 38, row 36 + 0.9 * 150 = 171
    np.testing.assert_array_equal(picture[171, 38], [255, 255, 255])
    # the end's red dot at (-0.5, -0.5): column 83, row 261; the path's white line between
    np.testing.assert_array_equal(picture[261, 83], RED)
    np.testing.assert_array_equal(picture[216, 83], [255, 255, 255])  # (-0.5, -0.2)


@pytest.mark.quick
def test_the_colour_bar_runs_from_the_lowest_colour_to_the_highest():
    picture = drawing.picture(MAZE, panel(np.linspace(0, 1, 121).reshape(11, 11), None), "ramp")
    # right of the map: 10 pixels of gap, then 14 of bar, columns 318 to 331, rows 36 to 335
    bar = picture[36:336, 318:332].astype(int)
    assert (bar == bar[:, :1]).all()  # one colour a row
    np.testing.assert_array_equal(bar[0, 0], VIRIDIS_HIGH)
    np.testing.assert_array_equal(bar[-1, 0], VIRIDIS_LOW)
    # row r (from the top) at the share (300 - r - 1/2) / 300 of the colour scale
    np.testing.assert_array_equal(bar[150, 0], drawing.VIRIDIS[int(256 * 149.5 / 300)])
    np.testing.assert_array_equal(picture[100, 317], [0, 0, 0])  # its frame
    # its range's two ends are written beside it: dark pixels right of its top and bottom
    assert picture[36:48, 334:360].min() < 100 and picture[324:336, 334:360].min() < 100


@pytest.mark.quick
def test_a_value_that_is_not_finite_shows_the_background():
    value = np.zeros((2, 2))
    value[0, 0], value[1, 1] = np.nan, 1.0
    task = {**MAZE, "walls": []}
    picture = drawing.picture(task, panel(value, None), "not finite")
    np.testing.assert_array_equal(at(task, picture, -0.5, -0.5), [255, 255, 255])
    np.testing.assert_array_equal(at(task, picture, -0.5, 0.5), VIRIDIS_LOW)  # the finite 0
    np.testing.assert_array_equal(at(task, picture, 0.5, -0.5), VIRIDIS_LOW)
    np.testing.assert_array_equal(at(task, picture, 0.5, 0.5), VIRIDIS_HIGH)


@pytest.mark.quick
def test_mountain_car_shows_its_goal_line_and_trajectory():
    states = [[-0.5, 0.0], [-0.6, -0.02], [-0.9, 0.03], [-0.2, 0.04]]
    picture = drawing.picture(CAR, panel(np.zeros((5, 5)), states, actions=[0, 1, 2],
                                         goal_line=0.5), "pushes")
    assert picture.shape == (356, 496, 3)
    # p = 0.5 on 400 pixels over [-1.2, 0.6]: column 8 + 1.7 / 1.8 * 400 = 385.8, in gold
    np.testing.assert_array_equal(picture[300, 385], GOLD)
    np.testing.assert_array_equal(picture[300, 380], VIRIDIS_MID)
    # the start (-0.5, 0): column 8 + 0.7 / 1.8 * 400 = 163.6, row 36 + 150; the end red
    np.testing.assert_array_equal(picture[186, 163], [255, 255, 255])
    np.testing.assert_array_equal(at(CAR, picture, -0.2, 0.04), RED)
    np.testing.assert_array_equal(at(CAR, picture, 0.0, -0.05), VIRIDIS_MID)
    # the box's edge, and the margin beyond it
    np.testing.assert_array_equal(picture[186, 7], [0, 0, 0])
    np.testing.assert_array_equal(picture[186, 4], [255, 255, 255])
