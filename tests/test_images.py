"""The job's picture ``images/value_function`` in TensorBoard: written at the expected episodes,
run 0's value panel with the goal where the task has it; nothing for a task without a 2-D
state, nor without Pillow's font; no matplotlib. Its drawing (``experiments.raster``): viridis's
colours at the places a known value map puts them, the walls, the goal, the path's ends, the
colour bar, and a frame whose fixed parts stay as they are from one picture to the next."""

from __future__ import annotations

import io
import logging
import sys

import helpers
import numpy as np
import pytest

from mixfs_torch.analysis import navigation
from mixfs_torch.analysis.panels import ValuePanel
from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments import images, raster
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


def at(frame: raster.Frame, picture: np.ndarray, x: float, y: float) -> np.ndarray:
    """The colour of ``picture`` at the state ``(x, y)``, as integers."""
    col, row = frame.pixel(x, y)
    return picture[int(row), int(col)].astype(int)


def is_viridis(colour: np.ndarray, tol: int = 3) -> bool:
    return int(np.abs(raster.VIRIDIS.astype(int) - colour).max(axis=1).min()) <= tol


def final_picture(run, picture) -> np.ndarray:
    """The picture of the job's final learner, as the hook titles it, on a frame of its own."""
    theta, features = navigation.one_run(run.agent.q.theta, run.features.centres,
                                         run.features.covariances, 0)
    panel = navigation.value_panel(run.task.settings(), theta, features, images.GRID)
    return raster.Frame(run.task.settings()).draw(
        panel, f"{picture.name}, run 0, episode {run.slowest - 1}")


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
    assert {(e.width, e.height) for e in shown} == {(460, 400)}
    last = decode(shown[-1])
    assert last.shape == (400, 460, 3)
    # the final learner's panel, as a frame of its own draws it (PNG is lossless)
    np.testing.assert_array_equal(last, final_picture(run, picture))
    # the goal's disc: gold at alpha 0.6 over a colour of the value map
    task, frame = run.task.settings(), picture.frame
    under = (at(frame, last, *task["goal"]) - 0.6 * GOLD) / 0.4
    assert is_viridis(under, tol=4), under
    # and a corner of the area, far from the goal and the path, is the value map itself
    assert is_viridis(at(frame, last, 0.9, -0.9), tol=0)


@pytest.mark.parametrize("env", [("env=mountain_car",),
                                 ("env=gym", "env.id=MountainCar-v0", "env.action_repeat=4")],
                         ids=["twin", "bridge"])
def test_a_mountain_car_job_writes_its_value_function(tmp_path, env):
    run, picture, events = job(tmp_path, *env)
    shown = events.Images(images.TAG)
    assert [e.step for e in shown] == [1, 3]
    assert {(e.width, e.height) for e in shown} == {(560, 440)}
    last = decode(shown[-1])
    np.testing.assert_array_equal(last, final_picture(run, picture))
    # the goal line p = 0.5 in gold, near the top of the box, away from the trajectory
    np.testing.assert_allclose(at(picture.frame, last, 0.5, 0.06), GOLD, atol=3)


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


# --- colours and ticks ---------------------------------------------------------------------------

@pytest.mark.quick
def test_the_colour_table_is_viridis():
    colours = raster.VIRIDIS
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
    assert raster.colour_index(value, 0.0, 1.0).tolist() == [
        0, 1, 127, 128, 255, 255, 0, 255, raster.BAD, raster.BAD]
    assert tuple(raster.COLOURS[raster.BAD]) == (255, 255, 255)
    # and on another range, against matplotlib's own mapping where it is installed
    mpl = pytest.importorskip("matplotlib")
    values = np.random.default_rng(0).uniform(-2.0, 5.0, 1000)
    norm = mpl.colors.Normalize(-1.5, 4.0)
    expected = mpl.colormaps["viridis"](norm(values), bytes=True)[:, :3].astype(int)
    got = raster.COLOURS[raster.colour_index(values, -1.5, 4.0)].astype(int)
    assert np.abs(got - expected).max() <= 1  # matplotlib's bytes are truncated, ours rounded


@pytest.mark.parametrize(("lo", "hi", "most", "ticks", "labels"), [
    (-0.0027, 0.0068, 6, [-0.002, 0.0, 0.002, 0.004, 0.006],
     ["-0.002", "0.000", "0.002", "0.004", "0.006"]),
    (-1.06, 1.06, 6, [-1.0, -0.5, 0.0, 0.5, 1.0], ["-1.0", "-0.5", "0.0", "0.5", "1.0"]),
    (-1.254, 0.654, 8, [-1.25, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5],
     ["-1.25", "-1.00", "-0.75", "-0.50", "-0.25", "0.00", "0.25", "0.50"]),
    (-0.0742, 0.0742, 8, [-0.06, -0.04, -0.02, 0.0, 0.02, 0.04, 0.06],
     ["-0.06", "-0.04", "-0.02", "0.00", "0.02", "0.04", "0.06"]),
    (-12.3, 0.0, 6, [-12.5 + 2.5 * k for k in range(1, 6)],
     ["-10.0", "-7.5", "-5.0", "-2.5", "0.0"]),
    (3.0, 3.0, 6, [3.0], ["3"]),
])
def test_the_ticks_are_round_numbers_in_the_range(lo, hi, most, ticks, labels):
    got = raster.nice_ticks(lo, hi, most)
    np.testing.assert_allclose(got, ticks, atol=1e-12)
    assert raster.tick_labels(got) == labels


# --- the drawing ---------------------------------------------------------------------------------

def panel(value, states, how="no goal within 3 actions", actions=None, goal_line=None):
    return ValuePanel(np.asarray(value, dtype=np.float64), np.asarray(states, dtype=np.float64),
                      how, None if actions is None else np.asarray(actions), goal_line)


@pytest.mark.quick
def test_a_known_value_map_shows_its_colours_where_its_cells_are():
    # a 4 x 4 map of 0..15, row i at the i-th x2 from below: cell (i, j) spans
    # x1 in [-1 + j / 2, -1 + (j + 1) / 2] and x2 in [-1 + i / 2, -1 + (i + 1) / 2]
    maze = {**MAZE, "walls": []}
    value = np.arange(16.0).reshape(4, 4)
    frame = raster.Frame(maze)
    path = [[-0.95, -0.95], [-0.95, -0.9]]
    picture = frame.draw(panel(value, path), "a known map")
    assert picture.shape == (400, 460, 3) and picture.dtype == np.uint8
    for i in range(4):
        for j in range(4):
            x1, x2 = -1 + (j + 0.5) / 2, -1 + (i + 0.5) / 2
            if np.hypot(x1 - 0.75, x2) < 0.2:  # under the goal's disc
                continue
            index = min(int(256 * value[i, j] / 15), 255)  # 0..15 onto viridis's 256
            for dx, dy in [(0, 0), (0.2, 0.2), (-0.2, -0.2)]:  # anywhere inside the cell
                marks = [MAZE["start"], *path]  # the start's dot, the path's dots and end
                if min(np.hypot(x1 + dx - a, x2 + dy - b) for a, b in marks) < 0.1:
                    continue
                np.testing.assert_array_equal(at(frame, picture, x1 + dx, x2 + dy),
                                              raster.VIRIDIS[index], err_msg=f"cell {i}, {j}")
    # the area's edge is the black border; the margin beyond it, inside the axes, is white
    for x, y in [(-1.0, 0.3), (1.0, 0.3), (0.3, -1.0), (0.3, 1.0)]:
        assert at(frame, picture, x, y).max() <= 40, (x, y)
    for x, y in [(-1.045, 0.3), (1.045, 0.3), (0.3, 1.045)]:
        np.testing.assert_array_equal(at(frame, picture, x, y), [255, 255, 255])


def test_the_maze_shows_its_walls_goal_and_path_ends():
    # a flat map is its colour scale's middle, viridis's #21918c
    frame = raster.Frame(MAZE)
    states = [MAZE["start"], [-0.5, 0.1], [-0.5, -0.5]]
    picture = frame.draw(panel(np.full((11, 11), 0.3), states), "flat")
    assert is_viridis(at(frame, picture, 0.5, 0.6), tol=0)
    np.testing.assert_array_equal(at(frame, picture, 0.5, 0.6), VIRIDIS_MID)
    # the goal disc: gold at 0.6 over that colour; its centre and the wall's middle
    np.testing.assert_allclose(at(frame, picture, 0.75, 0.0),
                               0.6 * GOLD + 0.4 * np.array(VIRIDIS_MID), atol=2)
    for t in (0.2, 0.5, 0.8):  # along the wall (-0.1, 1) -> (0.1, -0.2)
        assert at(frame, picture, -0.1 + 0.2 * t, 1.0 - 1.2 * t).max() <= 10
    # the start's white dot, the end's red X, the path's white line between them
    np.testing.assert_array_equal(at(frame, picture, *MAZE["start"]), [255, 255, 255])
    np.testing.assert_allclose(at(frame, picture, -0.5, -0.5), RED, atol=3)
    np.testing.assert_allclose(at(frame, picture, -0.5, -0.2), [255, 255, 255], atol=3)


def test_the_colour_bar_runs_from_the_lowest_colour_to_the_highest():
    frame = raster.Frame(MAZE)
    picture = frame.draw(panel(np.linspace(0, 1, 121).reshape(11, 11), [[0, 0.5]]), "ramp")
    left, top, width, height = frame.layout.bar
    bar = picture[top:top + height, left:left + width].astype(int)
    assert (bar == bar[:, :1]).all()  # one colour a row
    np.testing.assert_array_equal(bar[0, 0], VIRIDIS_HIGH)
    np.testing.assert_array_equal(bar[-1, 0], VIRIDIS_LOW)
    # row r (from the top) at the share (height - r - 1/2) / height of the colour scale
    shares = [(height - r - 0.5) / height for r in range(height)]
    np.testing.assert_array_equal(bar[:, 0], raster.VIRIDIS[[int(256 * a) for a in shares]])


def test_a_value_that_is_not_finite_shows_the_background():
    frame = raster.Frame({**MAZE, "walls": []})
    value = np.zeros((2, 2))
    value[0, 0], value[1, 1] = np.nan, 1.0
    picture = frame.draw(panel(value, [[0.9, 0.9]]), "not finite")
    np.testing.assert_array_equal(at(frame, picture, -0.5, -0.5), [255, 255, 255])
    np.testing.assert_array_equal(at(frame, picture, -0.5, 0.5), VIRIDIS_LOW)  # the finite 0
    np.testing.assert_array_equal(at(frame, picture, 0.5, -0.5), VIRIDIS_LOW)
    np.testing.assert_allclose(at(frame, picture, 0.5, 0.55), VIRIDIS_HIGH, atol=0)


def test_mountain_car_shows_its_goal_line_and_pushes():
    frame = raster.Frame(CAR)
    states = [[-0.5, 0.0], [-0.6, -0.02], [-0.9, 0.03], [-0.2, 0.04]]
    picture = frame.draw(panel(np.zeros((5, 5)), states, actions=[0, 1, 2], goal_line=0.5),
                         "pushes")
    assert picture.shape == (440, 560, 3)
    np.testing.assert_allclose(at(frame, picture, 0.5, -0.05), GOLD, atol=3)
    np.testing.assert_array_equal(at(frame, picture, 0.0, -0.05), VIRIDIS_MID)
    # the marks' insides are white, the end red
    for x, y in states[1:3]:
        np.testing.assert_allclose(at(frame, picture, x, y), [255, 255, 255], atol=3)
    np.testing.assert_allclose(at(frame, picture, -0.2, 0.04), RED, atol=3)
    # the box's edge, and the margin beyond it
    assert at(frame, picture, -1.2, 0.0).max() <= 40
    np.testing.assert_array_equal(at(frame, picture, -1.225, 0.0), [255, 255, 255])


def changing(frame: raster.Frame, shape) -> np.ndarray:
    """Where a picture may change from one panel to the next: the title, the axes' inside and
    the colour bar's ticks and numbers."""
    lay = frame.layout
    mask = np.zeros(shape[:2], dtype=bool)
    mask[:36] = True
    left, top, w, h = lay.axes
    mask[top:top + h, left:left + w] = True
    bl, bt, bw, bh = lay.bar
    mask[bt - 8:bt + bh + 8, bl + bw + 1:bl + bw + 46] = True
    return mask


def test_the_frames_fixed_parts_stay_from_one_picture_to_the_next():
    frame = raster.Frame(MAZE)
    first = frame.draw(panel(np.zeros((11, 11)), [MAZE["start"], [0.5, -0.5]],
                             "reached the goal in 1 actions"), "Q(0), run 0, episode 50")
    ramp = np.add.outer(np.linspace(-3, 2, 21), np.linspace(0, 0.2, 21))
    second = frame.draw(panel(ramp, [MAZE["start"], [-0.8, -0.6], [0.3, -0.6]]),
                        "Dyna-MG(MixFS), run 0, episode 300")
    fixed = ~changing(frame, first.shape)
    np.testing.assert_array_equal(first[fixed], second[fixed])
    assert (first[~fixed] != second[~fixed]).any()  # and what changes did
    # the walls lie over the map, the same in both
    for t in (0.2, 0.5, 0.8):
        x, y = -0.1 + 0.2 * t, 1.0 - 1.2 * t
        np.testing.assert_array_equal(at(frame, first, x, y), at(frame, second, x, y))
    # nothing of a picture stays in the next: the first again is the first
    again = frame.draw(panel(np.zeros((11, 11)), [MAZE["start"], [0.5, -0.5]],
                             "reached the goal in 1 actions"), "Q(0), run 0, episode 50")
    np.testing.assert_array_equal(again, first)


def test_a_box_panel_that_starts_elsewhere_lays_the_frame_out_again():
    states = np.array([[-0.5, 0.0], [-0.4, 0.01]])
    frame = raster.Frame(CAR)
    first = frame.draw(panel(np.zeros((5, 5)), states, actions=[2], goal_line=0.5), "a")
    moved = frame.draw(panel(np.zeros((5, 5)), states + [0.1, 0.0], actions=[2],
                             goal_line=0.5), "a")
    fresh = raster.Frame(CAR).draw(panel(np.zeros((5, 5)), states + [0.1, 0.0], actions=[2],
                                         goal_line=0.5), "a")
    np.testing.assert_array_equal(moved, fresh)  # the legend names the new start
    legend = slice(frame.layout.legend_top, None)
    assert (first[legend] != moved[legend]).any()
