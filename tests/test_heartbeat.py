"""A long job says it is alive: a line every ``progress_seconds`` of wall time, with its speed
and the time it has left, before any episode has ended too; driven by a clock of the test's
own, so nothing sleeps."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import helpers
import pytest
import torch

from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments.control import Loop

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick


class Clock:
    """Wall time that moves only when the test says."""

    def __init__(self, now: float = 0.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def fake_run(runs=2, episodes=3):
    return SimpleNamespace(runs=runs, episodes=episodes, steps=0, real_steps=torch.tensor(0),
                           episodes_done=0, episode=torch.zeros(runs, dtype=torch.long),
                           dropped=torch.zeros(runs, dtype=torch.bool))


def lines(caplog):
    return [r.getMessage() for r in caplog.records if "alive at" in r.getMessage()]


def test_a_line_comes_every_period_of_wall_time_with_speed_and_time_left(caplog):
    caplog.set_level(logging.INFO, logger=H.__name__)
    clock, run = Clock(100.0), fake_run()
    loop = SimpleNamespace(rollout=run)
    beat = H.Heartbeat("Q(0)", seconds=30, clock=clock)
    beat.on_fit_start(loop)

    def step(now, steps, real, episode):
        clock.now, run.steps, run.real_steps = now, steps, torch.tensor(real)
        run.episode = torch.tensor(episode)
        run.episodes_done = sum(episode)
        beat.on_step_end(loop)

    step(110.0, 10, 20, [0, 0])
    assert lines(caplog) == []  # 10 s of 30
    step(131.0, 40, 80, [0, 0])
    # 31 s: 80 / 31 = 2.58 real steps per second, 40 / 31 = 1.29 batched; no episode has ended
    assert lines(caplog) == ["Q(0): alive at batched step 40, 0 of 6 episodes done over all "
                             "runs, 3 real steps per second (1.3 batched), 31 s so far, no "
                             "episode has ended yet, so no estimate of the time left"]
    step(160.0, 69, 138, [1, 0])  # the next line is due at 131 + 30 = 161
    assert len(lines(caplog)) == 1
    step(161.0, 70, 140, [1, 0])
    # 61 s for 1 episode, 2 + 3 = 5 left: 305 s; 140 / 61 = 2.30, 70 / 61 = 1.15
    assert lines(caplog)[-1] == ("Q(0): alive at batched step 70, 1 of 6 episodes done over "
                                 "all runs, 2 real steps per second (1.1 batched), 61 s so "
                                 "far, about 5.1 min left")


def test_the_time_left_counts_the_kept_runs_and_the_episodes_since_a_resume():
    run = fake_run(runs=3, episodes=10)
    run.steps, run.real_steps, run.episodes_done = 500, torch.tensor(1000), 12
    run.episode = torch.tensor([4, 5, 3])
    clock, loop = Clock(0.0), SimpleNamespace(rollout=run)
    beat = H.Heartbeat("MixFS", seconds=30, clock=clock)
    beat.on_fit_start(loop)  # a resumed job: 12 episodes were done before it
    run.episode, run.episodes_done = torch.tensor([6, 7, 3]), 16
    run.dropped = torch.tensor([False, False, True])  # run 2 left out: nothing left for it
    # 4 episodes in 40 s, 4 + 3 = 7 left: 70 s
    assert H.episodes_left(run) == 7
    assert beat.line(run, 40.0).endswith("40 s so far, about 70 s left")
    assert H.time_left(40.0, 4, 7) == pytest.approx(70.0)
    assert H.time_left(40.0, 0, 7) is None
    assert [H.duration_text(s) for s in (42.4, 450.0, 9000.0)] == ["42 s", "7.5 min", "2.5 h"]


def test_no_lines_where_seconds_is_zero(caplog):
    caplog.set_level(logging.INFO, logger=H.__name__)
    clock, run = Clock(), fake_run()
    beat = H.Heartbeat("Q(0)", seconds=0, clock=clock)
    beat.on_fit_start(SimpleNamespace(rollout=run))
    clock.now = 1e6
    beat.on_step_end(SimpleNamespace(rollout=run))
    assert lines(caplog) == []


def test_a_job_says_it_is_alive_before_its_first_episode_ends(caplog):
    """A real loop whose clock moves 10 s a step: a line every third step (at 30, 60, ... s),
    the first ones before any episode of the maze (more than 3 steps from its start to the
    goal) has ended."""
    caplog.set_level(logging.INFO, logger=H.__name__)
    rollout = helpers.rollout(helpers.compose("navigate", "agent=q0", runs=2, episodes=2,
                                              tensorboard=False))
    ticks = iter(range(0, 10**6, 10))
    beat = H.Heartbeat("Q(0)", seconds=30, clock=lambda: float(next(ticks)))
    Loop(rollout, [beat]).fit()
    said = lines(caplog)
    assert len(said) == rollout.steps // 3 >= 1
    assert said[0].startswith("Q(0): alive at batched step 3, 0 of 4 episodes done")
    assert said[0].endswith("30 s so far, no episode has ended yet, so no estimate of the "
                            "time left")
