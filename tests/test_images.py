"""The job's picture ``images/value_function`` in TensorBoard: written at the expected episodes,
the README's value panel pixel for pixel, the goal where the task has it; nothing for a task
without a 2-D state, nor without matplotlib. The helper process that draws them: the same
pictures, none lost when it fails or the job stops, no torch in it, Ctrl-C left to the job, and
who draws where (``images_by``)."""

from __future__ import annotations

import io
import logging
import os
import sys

import helpers
import numpy as np
import pytest

from mixfs_torch.analysis import navigation, panels
from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments import images, painter
from mixfs_torch.experiments.control import Loop
from mixfs_torch.logging import Writer

pytest.importorskip("matplotlib")

GOLD = np.array([1.0, 215 / 255, 0.0])  # matplotlib's "gold", the goal's colour
CARTPOLE = ("env=gym", "env.id=CartPole-v1", "env.low=[-2.4,-3,-0.21,-3]",
            "env.high=[2.4,3,0.21,3]", "env.features.n_per_axis=3")


def job(tmp_path, *overrides: str, every: int = 2, episodes: int = 4, helper: bool = True,
        after=()):
    """A tiny job with the TensorBoard hooks as a job has them (one writer for the curves and
    the picture, ``after`` the hooks that follow them); returns its rollout, its picture hook
    and its event file's reader."""
    # Q(0): the picture reads only theta, and this agent learns one fastest
    cfg = helpers.compose("control", "agent=q0", *overrides, runs=2, episodes=episodes,
                          tensorboard=True)
    run = helpers.rollout(cfg)
    writer = Writer(tmp_path)
    picture = images.ValueImage(writer, every, run.task.settings(), helper=helper)
    try:
        Loop(run, [H.TensorBoard(writer, cfg.log_every), picture, *after],
             H.NumericalGuard(cfg.guard_every, cfg.on_nonfinite)).fit()
    except H.JobStopped:
        pass
    return run, picture, read(tmp_path)


def read(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder), size_guidance={"images": 0})
    events.Reload()
    return events


def pictures(events) -> dict[int, np.ndarray]:
    return {e.step: decode(e) for e in events.Images(images.TAG)}


def decode(event) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(event.encoded_image_string)).convert("RGB"))


def pixel(fig, picture: np.ndarray, x: float, y: float) -> np.ndarray:
    """The colour of ``picture`` (``fig`` rendered) at the data point ``(x, y)``, in [0, 1]."""
    col, row = fig.axes[0].transData.transform((x, y))
    return picture[int(picture.shape[0] - row), int(col)] / 255


def final_picture(run, picture, pictures: int):
    """The value figure of the job's final learner, as the hook titles it and, where it is not
    the job's only picture (``pictures``), in the layout of the first one, and its pixels."""
    theta, features = navigation.one_run(run.agent.q.theta, run.features.centres,
                                         run.features.covariances, 0)
    fig = images.value_figure(run.task.settings(), theta, features,
                              f"{picture.name}, run 0, episode {run.slowest - 1}")
    if pictures > 1:
        panels.use_layout(fig, picture.layout)
    return fig, images.render(fig)


def is_viridis(colour: np.ndarray, tol: float = 0.03) -> bool:
    from matplotlib import colormaps

    table = colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]
    return float(np.abs(table - colour).max(axis=1).min()) < tol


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
    # the last picture is the README's value panel of the final learner, pixel for pixel
    fig, expected = final_picture(run, picture, len(shown))
    last = decode(shown[-1])
    assert last.shape == (400, 460, 3)
    np.testing.assert_array_equal(last, expected)
    # the goal's disc: gold at alpha 0.6 over a colour of the value map
    task = run.task.settings()
    under = (pixel(fig, last, *task["goal"]) - 0.6 * GOLD) / 0.4
    assert is_viridis(under), under
    # and a corner of the area, far from the goal and the path, is the value map itself
    assert is_viridis(pixel(fig, last, 0.9, -0.9))


@pytest.mark.parametrize("env", [("env=mountain_car",),
                                 ("env=gym", "env.id=MountainCar-v0", "env.action_repeat=4")],
                         ids=["twin", "bridge"])
def test_a_mountain_car_job_writes_its_value_function(tmp_path, env):
    run, picture, events = job(tmp_path, *env)
    shown = events.Images(images.TAG)
    assert [e.step for e in shown] == [1, 3]
    assert {(e.width, e.height) for e in shown} == {(560, 440)}
    fig, expected = final_picture(run, picture, len(shown))
    last = decode(shown[-1])
    np.testing.assert_array_equal(last, expected)
    # the goal line p = 0.5 in gold, near the top of the box, away from the trajectory
    np.testing.assert_allclose(pixel(fig, last, 0.5, 0.06), GOLD, atol=0.02)


def test_a_task_without_a_2d_state_writes_no_picture(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger=images.__name__):
        _, picture, events = job(tmp_path, *CARTPOLE, episodes=2, every=1)
    assert events.Tags()["images"] == []
    said = [r for r in caplog.records if r.name == images.__name__]
    assert len(said) == 1 and said[0].levelno == logging.INFO
    assert "4-D state" in said[0].getMessage() and not picture.on


def test_without_matplotlib_the_job_warns_once_and_writes_no_picture(tmp_path, caplog,
                                                                      monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    with caplog.at_level(logging.INFO, logger=images.__name__):
        _, _, events = job(tmp_path, episodes=2, every=1)
    assert events.Tags()["images"] == []
    said = [r for r in caplog.records if r.name == images.__name__]
    assert [(r.levelno, r.getMessage()) for r in said] == [
        (logging.WARNING, "images/value_function needs matplotlib: pip install -e '.[plot]'")]


def test_the_helper_draws_the_pictures_the_job_would_draw(tmp_path):
    _, hooked, helped = job(tmp_path / "helper", every=1)
    _, _, alone = job(tmp_path / "alone", every=1, helper=False)
    drawn, expected = pictures(helped), pictures(alone)
    assert list(drawn) == [0, 1, 2, 3] == list(expected)
    for step in expected:
        np.testing.assert_array_equal(drawn[step], expected[step])
    assert hooked.painter is None  # ended with the job


def test_a_helper_that_fails_leaves_every_picture_to_the_job(tmp_path, caplog, monkeypatch):
    # a helper that ends at once, before it has drawn anything
    monkeypatch.setattr(images, "Painter",
                        lambda dpi: painter.Painter(dpi, [sys.executable, "-c", "pass"]))
    with caplog.at_level(logging.WARNING, logger=images.__name__):
        _, _, helped = job(tmp_path / "helper", every=1)
    said = [r.getMessage() for r in caplog.records if r.name == images.__name__]
    assert len(said) == 1 and "the job draws the pictures itself" in said[0]
    _, _, alone = job(tmp_path / "alone", every=1, helper=False)
    drawn, expected = pictures(helped), pictures(alone)
    assert list(drawn) == [0, 1, 2, 3] == list(expected)
    for step in expected:
        np.testing.assert_array_equal(drawn[step], expected[step])


class StopAt(H.Hook):
    """Stops the job once every run has done ``episodes`` episodes."""

    def __init__(self, episodes: int) -> None:
        self.episodes = episodes

    def on_step_end(self, loop) -> None:
        if loop.rollout.slowest >= self.episodes:
            raise H.JobStopped("stopped by the test")


def test_a_stopped_job_writes_the_picture_still_being_drawn(tmp_path):
    # the stop comes in the step that asks for the picture after episode 2 (at its index 1),
    # long before a helper can have drawn it
    run, _, events = job(tmp_path, every=2, episodes=4, after=[StopAt(2)])
    assert run.slowest == 2 and not run.finished
    assert [e.step for e in events.Images(images.TAG)] == [1]


def fresh_panel(grid: int = 11):
    """A maze task and the value panel of an untrained learner on it."""
    run = helpers.rollout(helpers.compose("control", "agent=q0", runs=1, episodes=1))
    task = run.task.settings()
    theta, features = navigation.one_run(run.agent.q.theta, run.features.centres,
                                         run.features.covariances, 0)
    return task, navigation.value_panel(task, theta, features, grid)


def test_the_helper_draws_without_torch_and_ends_with_its_job():
    task, panel = fresh_panel()
    # the helper as Painter starts it, and then a look at what it imported
    script = painter.helper_command()[1]
    check = (f"import runpy, sys; runpy.run_path({script!r}, run_name='__main__'); "
             "sys.exit(3 if {'torch', 'mixfs_torch', 'gymnasium'} & set(sys.modules) else 0)")
    helper = painter.Painter(command=[sys.executable, "-c", check])
    for key in ("a", "b"):
        helper.draw(key, task, panel, f"picture {key}")
    drawn = helper.finish()
    assert [key for key, _ in drawn] == ["a", "b"] and helper.pending == 0
    assert len(helper.layout) == 2  # the panel's axes and its colour bar
    np.testing.assert_array_equal(drawn[0][1], panels.picture(task, panel, "picture a"))
    helper.close()
    assert helper._proc.wait(timeout=30) == 0  # it ended, and imported neither package


def test_a_helper_closed_with_pictures_to_draw_is_killed():
    task, panel = fresh_panel()
    helper = painter.Painter()
    helper.draw(0, task, panel, "picture")
    helper.close()
    assert helper._proc.returncode is not None and helper._proc.returncode != 0


def test_a_writer_without_tensorboard_records_no_picture():
    Writer(None).image(images.TAG, np.zeros((4, 5, 3), dtype=np.uint8), 0)  # no error, no file


def hydra_job(monkeypatch, tmp_path, mode: str, launcher: str):
    """``Job.from_hydra()`` of a job that Hydra started in ``mode`` with ``launcher``."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from mixfs_torch import app

    fake = OmegaConf.create({"mode": RunMode[mode], "runtime": {"output_dir": str(tmp_path)},
                             "overrides": {"task": [], "hydra": []},
                             "sweep": {"dir": str(tmp_path)}, "launcher": {"_target_": launcher}})
    monkeypatch.setattr(HydraConfig, "get", staticmethod(lambda: fake))
    return app.Job.from_hydra()


BASIC = "hydra._internal.core_plugins.basic_launcher.BasicLauncher"
JOBLIB = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"


@pytest.mark.parametrize(("mode", "launcher", "by", "helper"), [
    ("RUN", BASIC, "auto", True),          # a single job leaves the other cores idle
    ("MULTIRUN", BASIC, "auto", True),     # one job after another
    ("MULTIRUN", JOBLIB, "auto", False),   # jobs at once: every core is a job's
    ("MULTIRUN", JOBLIB, "helper", True),
    ("RUN", BASIC, "job", False),
])
def test_auto_leaves_the_pictures_to_the_job_where_a_sweep_runs_jobs_at_once(
        monkeypatch, tmp_path, mode, launcher, by, helper):
    from mixfs_torch.experiments.control import helper_draws

    job = hydra_job(monkeypatch, tmp_path, mode, launcher)
    cfg = helpers.compose("control", "agent=q0", images_by=by)
    assert helper_draws(cfg, job) is helper


def test_ctrl_c_is_left_to_the_job_and_the_helper_draws_on():
    import signal
    import time

    task, panel = fresh_panel()
    helper = painter.Painter()
    helper.draw("before", task, panel, "picture")
    assert [key for key, _ in helper.finish()] == ["before"]  # it is up and serving
    os.kill(helper._proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends it
    time.sleep(0.2)
    helper.draw("after", task, panel, "picture")
    assert [key for key, _ in helper.finish()] == ["after"]
    helper.close()
    assert helper._proc.wait(timeout=30) == 0
