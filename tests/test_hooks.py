"""The job's loop and each of its hooks alone: the guard finds the exact step, a checkpoint
resumes bit for bit, the logger writes the expected tags, a signal stops the job cleanly, and
the loop runs a task it was never told about."""

from __future__ import annotations

import json
import math
import signal
from dataclasses import asdict
from types import SimpleNamespace

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.agent import DynaAgent, LinearQ
from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments.control import Loop, Setup, build, train
from mixfs_torch.features import NGnet
from mixfs_torch.logging import load_checkpoint, save_checkpoint

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick


def tiny(*overrides: str, runs: int = 3, episodes: int = 6):
    return helpers.compose("navigate", *overrides, runs=runs, episodes=episodes,
                           tensorboard=False)


class Recorder(H.Hook):
    """Records what the loop calls, with the batched step it was at."""

    def __init__(self, due_at=()):
        self.calls, self.due_at = [], set(due_at)

    def on_fit_start(self, loop):
        self.calls.append(("start", loop.rollout.steps))

    def due(self, loop):
        return loop.rollout.steps in self.due_at

    def on_step_end(self, loop):
        if loop.rollout.steps in self.due_at:
            self.calls.append(("write", loop.rollout.steps))

    def on_fit_end(self, loop):
        self.calls.append(("end", loop.rollout.steps))

    def on_stop(self, loop, stop):
        self.calls.append(("stop", loop.rollout.steps, type(stop).__name__))

    def teardown(self, loop):
        self.calls.append(("teardown", loop.rollout.steps))


# --- the numerical guard, on a stand-in learner --------------------------------------------------

class Counter:
    """A stand-in rollout: ``x`` counts the steps and becomes NaN at step ``bad``; it finishes
    after ``total`` steps. Its state is ``(steps, x)``, so going back and stepping again replays
    exactly."""

    def __init__(self, total: int, bad: int | None = None) -> None:
        self.total, self.bad, self.steps, self.x, self.taken = total, bad, 0, 0.0, []
        self.dropped_runs: list[int] = []

    finished = property(lambda self: self.steps >= self.total)
    episode = property(lambda self: torch.zeros(1, dtype=torch.long))

    def step(self):
        self.steps += 1
        self.taken.append(self.steps)
        self.x = math.nan if self.steps == self.bad else self.x + 1

    def nonfinite(self):
        return {} if math.isfinite(self.x) or self.dropped_runs else {0: ["x"]}

    def state_dict(self):
        return {"steps": self.steps, "x": self.x}

    def load_state_dict(self, state):
        self.steps, self.x = state["steps"], state["x"]

    def drop(self, runs):
        self.dropped_runs += list(runs)

    def metrics(self, status, dropped_runs):
        return {"status": status, "dropped_runs": dropped_runs}


@pytest.mark.parametrize("bad, every, keep_every, replayed", [
    (23, 10, 10, [21, 22, 23]),  # found at the look of step 25, the job's end
    (23, 10, 20, [21, 22, 23]),  # the copy of step 20 (the one of step 10 was not made)
    (23, 10, None, range(1, 24)),  # copies every 80 steps: the one of the start
    (7, 100, None, range(1, 8)),  # found at the end, replayed from the start
    (20, 10, 10, range(11, 21)),  # found at its own step, which the guard cannot know: replayed
    (20, 10, None, range(1, 21)),
    (5, 1, 1, []),  # a look and a copy every step: found where it happened, nothing to replay
    (5, 1, None, range(1, 6)),  # a look every step, the copy of the start
])
def test_the_guard_goes_back_and_names_the_exact_step(bad, every, keep_every, replayed):
    run, seen = Counter(total=25, bad=bad), Recorder()
    with pytest.raises(H.NonFiniteError, match=f"at batched step {bad} "):
        Loop(run, [seen], H.NumericalGuard(every, "stop", keep_every)).fit()
    # the steps up to the look that found it, then the replay from the last finite state
    looked = -(-bad // every) * every if bad % every else bad
    looked = min(looked, 25)
    assert run.taken == [*range(1, looked + 1), *replayed]
    assert ("stop", bad, "NonFiniteError") in seen.calls
    assert seen.calls[-1] == ("teardown", bad)


def test_a_copy_made_again_takes_the_new_values_into_the_earlier_copys_tensors():
    live = {"model": {"dF": torch.arange(6.0).view(2, 3)}, "counts": [torch.tensor([1, 2])],
            "step": 4}
    first = H.clone_state(live)
    memory = first["model"]["dF"].data_ptr()
    live["model"]["dF"].add_(10.0)  # the learner steps on, in place
    live["counts"][0].mul_(3)
    live["step"] = 9
    assert first["model"]["dF"].tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]
    again = H.clone_state(live, into=first)
    assert again["model"]["dF"].data_ptr() == memory  # no new memory
    assert again["model"]["dF"].tolist() == [[10.0, 11.0, 12.0], [13.0, 14.0, 15.0]]
    assert again["counts"][0].tolist() == [3, 6] and again["step"] == 9
    live["model"]["dF"].zero_()  # and the copy is still the learner's own no more
    assert float(again["model"]["dF"].sum()) == 75.0
    live["model"]["dF"] = torch.zeros(3, 3)  # a tensor that does not fit: a fresh copy
    resized = H.clone_state(live, into=again)
    assert resized["model"]["dF"].shape == (3, 3)
    assert resized["model"]["dF"].data_ptr() != live["model"]["dF"].data_ptr()


def test_in_drop_mode_the_guard_records_the_run_and_the_job_goes_on():
    run = Counter(total=25, bad=13)
    loop = Loop(run, [], H.NumericalGuard(10, "drop"))
    result = loop.fit()
    assert run.dropped_runs == [0]
    assert result["dropped_runs"] == [{"run": 0, "step": 13, "episode": 0, "tensors": ["x"]}]
    assert run.taken[-1] == 25  # and stepped on to the end


def test_the_guard_looks_before_any_hook_writes():
    # a write due at step 5 of a job whose state went bad at step 3: the guard (every 100 steps)
    # looks first, so the write never happens with a non-finite state
    run, seen = Counter(total=25, bad=3), Recorder(due_at={5})
    with pytest.raises(H.NonFiniteError, match="batched step 3 "):
        Loop(run, [seen], H.NumericalGuard(100, "stop")).fit()
    assert ("write", 5) not in seen.calls


def test_a_clean_job_calls_each_hook_in_order():
    run, seen = Counter(total=12), Recorder(due_at={4, 9})
    Loop(run, [seen], H.NumericalGuard(5, "stop")).fit()
    assert seen.calls == [("start", 0), ("write", 4), ("write", 9), ("end", 12),
                          ("teardown", 12)]


# --- the guard in a real job ---------------------------------------------------------------------

def test_the_guard_finds_a_nan_in_a_real_learner_at_its_step(monkeypatch):
    cfg = tiny("agent=dyna_mixfs", "on_nonfinite=stop")
    nav = helpers.rollout(cfg)
    step = type(nav).step

    def poisoned(self):
        done = step(self)
        if self.steps == 30:
            self.agent.model.dF[1].view(-1)[0] = math.nan
        return done

    monkeypatch.setattr(type(nav), "step", poisoned)
    with pytest.raises(H.NonFiniteError) as err:
        Loop(nav, [], H.NumericalGuard(1000, "stop")).fit()
    assert "run 1 became non-finite at batched step 30 " in str(err.value)
    assert "model.dF" in str(err.value)
    assert nav.steps == 30


# --- checkpoints ---------------------------------------------------------------------------------

class CopyFirstCheckpoint(H.Hook):
    """Keeps the first periodic checkpoint as it was when written."""

    def __init__(self, path):
        self.path, self.first = path, None

    def on_step_end(self, loop):
        if self.first is None and self.path.exists():
            self.first = load_checkpoint(self.path)


def test_a_checkpoint_resumes_bit_for_bit(tmp_path):
    cfg = tiny("agent=dyna_mixfs", episodes=8)
    record = {"overrides": ["episodes=8"], "config": {"episodes": 8}}
    path = tmp_path / H.CHECKPOINT
    whole = helpers.rollout(cfg)
    keep = CopyFirstCheckpoint(path)
    Loop(whole, [H.Checkpoint(path, 3), keep], H.NumericalGuard(32), record).fit()
    first = keep.first
    assert first["config"] == record["config"] and first["overrides"] == record["overrides"]
    assert first["progress"]["next_checkpoint"] == 6
    at = first["rollout"]["steps"]
    assert 0 < at < whole.steps and int(first["rollout"]["episode"].min()) == 3

    again = helpers.rollout(cfg)
    again.load_state_dict(first["rollout"])
    progress = H.Progress.from_state(first["progress"])
    seen = Recorder()
    result = Loop(again, [seen], H.NumericalGuard(32), record, progress).fit()
    assert seen.calls[0] == ("start", at)
    assert again.steps == whole.steps
    assert torch.equal(again.returns, whole.returns) and torch.equal(again.lengths, whole.lengths)
    assert torch.equal(again.agent.q.theta, whole.agent.q.theta)
    assert torch.equal(again.agent.model.dF, whole.agent.model.dF)
    assert result["returns"] == whole.metrics("complete", [])["returns"]
    # the final checkpoint holds the end
    assert load_checkpoint(path)["rollout"]["steps"] == whole.steps


class ChangeAfterTheLastStep(H.Hook):
    """After the last step (in ``on_fit_end``, which runs before the checkpoint's), counts 100
    more planning updates in every run, then lets the held-back write go on."""

    def __init__(self, go):
        self.go, self.updates = go, None

    def on_step_end(self, loop):
        if loop.rollout.finished:
            self.updates = loop.rollout.agent.planner.updates.clone()

    def on_fit_end(self, loop):
        loop.rollout.agent.planner.updates += 100
        self.go.set()


def test_the_last_checkpoint_is_the_last_steps_state_though_written_while_the_job_ends(
        tmp_path, monkeypatch):
    import threading

    go, written = threading.Event(), []

    def held_back(path, state):  # the write waits until the state has been changed
        assert go.wait(timeout=30)
        save_checkpoint(path, state)
        written.append(threading.current_thread().name)

    monkeypatch.setattr(H, "save_checkpoint", held_back)
    path = tmp_path / H.CHECKPOINT
    run = helpers.rollout(tiny("agent=dyna_mixfs", episodes=3))
    change = ChangeAfterTheLastStep(go)
    Loop(run, [change, H.Checkpoint(path, 1000)], H.NumericalGuard(32), {}).fit()
    assert written == ["checkpoint"]  # the one save, on its own thread
    saved = load_checkpoint(path)["rollout"]
    assert torch.equal(saved["agent"]["planner.updates"], change.updates)
    assert torch.equal(run.agent.planner.updates, change.updates + 100)
    # the learned parameters are written as they are: nothing changes them after the last step
    assert torch.equal(saved["agent"]["model.dF"], run.agent.model.dF)


def test_a_last_checkpoint_that_fails_to_write_fails_the_job(tmp_path, monkeypatch):
    def full(path, state):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(H, "save_checkpoint", full)
    run = helpers.rollout(tiny("agent=dyna_simple", episodes=2))
    with pytest.raises(OSError, match="No space left"):
        Loop(run, [H.Checkpoint(tmp_path / H.CHECKPOINT, 1000)], H.NumericalGuard(32),
             {}).fit()
    assert not (tmp_path / H.CHECKPOINT).exists()


def test_progress_round_trips_and_reads_the_older_name():
    progress = H.Progress(episodes_logged=4, next_checkpoint=50,
                          dropped_runs=[{"run": 1, "step": 9, "episode": 0, "tensors": ["q"]}])
    assert H.Progress.from_state(asdict(progress)) == progress
    older = {"tb_logged": 4, "next_checkpoint": 50, "dropped_runs": []}
    assert H.Progress.from_state(older) == H.Progress(4, 50, [])


# --- TensorBoard ---------------------------------------------------------------------------------

class FakeWriter:
    per_run = True

    def __init__(self):
        self.points, self.hparams_given, self.closed = [], None, 0

    def scalar(self, tag, value, step):
        self.points.append((tag, step, float(value)))

    def scalars(self, values, step):
        self.points += [(tag, step, float(v)) for tag, v in values.items()]

    def hparams(self, hparams, metrics):
        self.hparams_given = (hparams, metrics)

    def close(self):
        self.closed += 1


def fake_loop(steps, slowest, returns, lengths, updates, real_steps):
    rollout = SimpleNamespace(
        steps=steps, slowest=slowest, returns=torch.tensor(returns, dtype=torch.float64),
        lengths=torch.tensor(lengths), dropped=torch.tensor([False, True, False]),
        real_steps=torch.tensor(real_steps),
        agent=SimpleNamespace(plans=True, planner=SimpleNamespace(updates=torch.tensor(updates)),
                              feature_rms=lambda: torch.tensor([0.1, 9.0, 0.3],
                                                               dtype=torch.float64)))
    return SimpleNamespace(rollout=rollout, progress=H.Progress(), result=None)


def test_the_logger_writes_each_finished_episode_and_the_speed_tags():
    returns = [[1.0, -0.5, 0.2], [9.0, 9.0, 9.0], [0.5, 0.5, 0.0]]  # run 1 was dropped
    lengths = [[10, 30, 5], [1, 1, 1], [20, 40, 7]]
    loop = fake_loop(steps=150, slowest=0, returns=returns, lengths=lengths,
                     updates=[3, 100, 5], real_steps=0)
    writer = FakeWriter()
    hook = H.TensorBoard(writer, log_every=100, hparams={"alpha": 0.1},
                         metrics=lambda result: {"hparams/auc": result["auc_mean"]})
    hook.on_fit_start(loop)
    assert not hook.due(loop)
    loop.rollout.steps, loop.rollout.slowest = 200, 2  # two episodes done by every kept run
    loop.rollout.real_steps = torch.tensor(450)
    assert hook.due(loop)
    hook.on_step_end(loop)
    points = {(tag, step): value for tag, step, value in writer.points}
    assert points[("charts/episodic_return", 0)] == pytest.approx((1.0 + 0.5) / 2)
    assert points[("charts/episodic_return", 1)] == pytest.approx((-0.5 + 0.5) / 2)
    assert points[("charts/episodic_length", 1)] == pytest.approx((30 + 40) / 2)
    assert points[("charts/episodic_return/run_00", 1)] == -0.5
    assert points[("charts/episodic_length/run_02", 0)] == 20
    assert not any("run_01" in tag for tag, _ in points)  # the dropped run is left out
    assert ("charts/episodic_return", 2) not in points  # not finished by every kept run yet
    assert points[("planner/updates", 200)] == pytest.approx(4.0)  # the kept runs': 3 and 5
    assert points[("model/feature_rms", 200)] == pytest.approx((0.1 + 0.3) / 2)
    assert points[("model/feature_rms/run_02", 200)] == pytest.approx(0.3)
    assert ("model/feature_rms/run_01", 200) not in points
    assert ("planner/queue_size", 200) not in points  # a planner without a queue
    assert ("time/steps_per_second", 200) in points
    assert loop.progress.episodes_logged == 2
    writer.points.clear()
    hook.on_step_end(loop)  # nothing new: nothing written again but the step's learner tags
    assert {tag.split("/run_")[0] for tag, *_ in writer.points} <= {
        "time/steps_per_second", "planner/updates", "model/feature_rms"}

    loop.result = {"auc_mean": 0.25}
    hook.on_fit_end(loop)
    hook.teardown(loop)
    assert writer.hparams_given == ({"alpha": 0.1}, {"hparams/auc": 0.25})
    assert writer.closed == 1


def test_tensorboard_in_a_job_matches_its_metrics(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    metrics = train(tiny("agent=q0", "tensorboard=true", "log_every=5", episodes=3), tmp_path)
    (event_file,) = tmp_path.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"charts/episodic_return", "charts/episodic_length", "time/steps_per_second",
            "charts/episodic_return/run_02", "hparams/auc"} <= tags
    assert "planner/updates" not in tags  # Q(0) does not plan
    np.testing.assert_allclose([p.value for p in events.Scalars("charts/episodic_return")],
                               np.mean(metrics["returns"], axis=0), rtol=1e-6)
    # the records carry TensorBoard's own checksum: the job replaced nothing of TensorBoard's
    from tensorboard.compat.tensorflow_stub import pywrap_tensorflow
    from tensorboard.summary.writer import record_writer

    assert record_writer.masked_crc32c is pywrap_tensorflow.masked_crc32c


# --- a signal ------------------------------------------------------------------------------------

def test_a_signal_stops_between_two_steps_and_hands_the_handler_back(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    hook = H.StopOnSignal(hint=f"python -m mixfs_torch.navigate resume={tmp_path}")
    loop = SimpleNamespace(rollout=SimpleNamespace(steps=17))
    hook.on_fit_start(loop)
    assert not hook.due(loop)
    signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)  # what the kernel does on SIGTERM
    assert hook.due(loop)
    with pytest.raises(H.Stopped) as stop:
        hook.on_step_end(loop)
    assert stop.value.exit_code == 143 and stop.value.status == "stopped by SIGTERM"
    assert str(stop.value) == ("stopped by SIGTERM at batched step 17; continue with:\n  "
                               f"python -m mixfs_torch.navigate resume={tmp_path}")
    hook.teardown(loop)
    assert signal.getsignal(signal.SIGTERM) == before


def test_in_a_sweep_a_signal_asks_every_job_to_stop_through_the_stop_file(tmp_path):
    stop_file = tmp_path / ".stop"
    first, second = H.StopOnSignal(stop_file=stop_file), H.StopOnSignal(stop_file=stop_file)
    loop = SimpleNamespace(rollout=SimpleNamespace(steps=16 * 3))
    first.on_fit_start(loop)
    signal.getsignal(signal.SIGINT)(signal.SIGINT, None)  # this job's process gets the signal
    first.teardown(loop)
    assert stop_file.read_text() == "SIGINT"
    # another job (another process, another machine) sees the file at its next look
    loop.rollout.steps = 16 * 3 + 1
    assert not second.due(loop)  # it looks every LOOK_EVERY steps
    loop.rollout.steps = 16 * 4
    assert second.due(loop)
    with pytest.raises(H.Stopped) as stop:
        second.on_step_end(loop)
    assert stop.value.exit_code == 130 and stop.value.status == "stopped by SIGINT"


def test_a_stop_writes_partial_metrics_and_a_checkpoint(tmp_path, monkeypatch):
    cfg = tiny("agent=q0", runs=2, episodes=50)
    nav = helpers.rollout(cfg)
    stopper = H.StopOnSignal()

    class SignalAt(H.Hook):
        def on_step_end(self, loop):
            if loop.rollout.steps == 40:
                stopper.caught.append(signal.SIGINT)

    hooks = [SignalAt(), H.Checkpoint(tmp_path / H.CHECKPOINT, 1000), H.Results(tmp_path),
             stopper]
    with pytest.raises(H.Stopped) as stop:
        Loop(nav, hooks, H.NumericalGuard(32)).fit()
    assert stop.value.exit_code == 130
    metrics = json.loads((tmp_path / H.METRICS).read_text())
    assert metrics["status"] == "stopped by SIGINT" and metrics["auc_mean"] is None
    # caught in step 40 by a hook before the stopper, which stops at the end of that step
    assert load_checkpoint(tmp_path / H.CHECKPOINT)["rollout"]["steps"] == 40
    assert not (tmp_path / H.FINAL_STATE).exists()


# --- the loop does not know the task -------------------------------------------------------------

class Corridor:
    """A task the package does not know: a 1-D corridor ``[-1, 1]``, action 0 steps left and 1
    right by 0.25, the goal past 0.9 (+1, terminated), -0.01 per step, truncated after 12."""

    name, n_actions, state_dim = "corridor", 2, 1

    def __init__(self, runs, dtype, device):
        like = {"dtype": dtype, "device": device}
        self.low, self.high = torch.tensor([-1.0], **like), torch.tensor([1.0], **like)
        self.x = torch.zeros(runs, 1, **like)
        self.t = torch.zeros(runs, dtype=torch.long, device=device)

    def reset(self, done=None):
        if done is None:
            self.x, self.t = torch.zeros_like(self.x), torch.zeros_like(self.t)
        else:
            self.x = torch.where(done.unsqueeze(-1), 0.0, self.x)
            self.t = torch.where(done, 0, self.t)
        return self.x

    def step(self, action, active):
        move = torch.where(active, (action.to(self.x.dtype) - 0.5) * 0.5, 0.0)
        self.x = (self.x + move.unsqueeze(-1)).clamp(-1.0, 1.0)
        terminated = (self.x[:, 0] > 0.9) & active
        self.t = self.t + active
        truncated = (self.t >= 12) & ~terminated & active
        reward = torch.where(active, -0.01 + terminated.to(self.x.dtype), 0.0)
        return self.x, reward, terminated, truncated

    def settings(self):
        return {"env": self.name, "step": 0.25}

    def state_dict(self):
        return {"x": self.x.clone(), "t": self.t.clone()}

    def load_state_dict(self, state):
        self.x, self.t = state["x"].clone(), state["t"].clone()


def corridor(cfg, device, dtype) -> Setup:
    task = Corridor(cfg.runs, dtype, device)
    features = NGnet.grid(cfg.runs, [5], low=[-1.0], high=[1.0], noise=0.0, dtype=dtype,
                          device=device)
    q = LinearQ(cfg.runs, task.n_actions, features.n_units, 0.5, 0.9, 0.1, dtype, device)
    return Setup(task, features, DynaAgent(q))


def test_the_loop_runs_any_task_its_builder_makes(tmp_path):
    metrics = train(tiny("tensorboard=true", runs=4, episodes=30), tmp_path, builder=corridor)
    assert metrics["task"] == {"env": "corridor", "step": 0.25}
    assert metrics["agent"]["planner"] == "none"
    returns = np.array(metrics["returns"])
    assert returns.shape == (4, 30)
    # every episode ends at the goal (+1 - 0.01 n) or is truncated after 12 steps (-0.12)
    lengths = np.array(metrics["lengths"])
    goal = np.isclose(returns, 1 - 0.01 * lengths)
    assert np.all(goal | (np.isclose(returns, -0.12) & (lengths == 12)))
    assert goal[:, -10:].mean() > 0.9  # Q(0) learns to walk right


def test_the_maze_builder_takes_the_number_of_actions_from_the_task():
    setup = build(tiny("agent=dyna_simple"), helpers.CPU, helpers.F64)
    assert setup.task.n_actions == 4
    assert setup.agent.q.theta.shape == (3, setup.task.n_actions, 64)
    assert setup.agent.model.F.shape == (3, 4, 64, 64)
    assert setup.task.low.tolist() == [-1.0, -1.0] and setup.task.high.tolist() == [1.0, 1.0]
