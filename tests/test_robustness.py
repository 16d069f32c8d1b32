"""A navigation job that is stopped and resumed, checkpoints that never run code, atomic writes,
the numerical guard (stop | drop) and clean exits on a bad config value."""

from __future__ import annotations

import json
import math
import os
import pickle
import shlex
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import helpers
import pytest
import torch

from mixfs_torch.config import ConfigError, validate
from mixfs_torch.experiments.control import Rollout, summary, train
from mixfs_torch.experiments.hooks import CHECKPOINT, NonFiniteError, Stopped
from mixfs_torch.logging import load_checkpoint, save_checkpoint, write_json
from mixfs_torch.provenance import without_provenance

ROOT = helpers.ROOT
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
APP = [sys.executable, "-m", "mixfs_torch.navigate"]


def compose_cfg(*overrides: str):
    return helpers.compose("navigate", *overrides)


def app(*overrides: str) -> subprocess.CompletedProcess:
    """The job run by the app's own ``main`` in this process (a stopped job's own process is
    ``APP``)."""
    return helpers.run_main("navigate", *overrides, cwd=ROOT)


def read_json(path: Path):
    return json.loads(path.read_text())


STEP = Rollout.step


def patch_step(monkeypatch, after_step):
    """``Rollout.step`` that calls ``after_step(nav)`` once each batched step is done (a later
    call replaces an earlier one)."""
    def step(self):
        done = STEP(self)
        after_step(self)
        return done

    monkeypatch.setattr(Rollout, "step", step)


# --- SIGTERM, checkpoint and resume ------------------------------------------------------------

SIGTERM_JOB = ["runs=2", "episodes=60", "checkpoint_every=5"]


def test_sigterm_then_resume_gives_the_uninterrupted_job(tmp_path):
    a, b, r = tmp_path / "a", tmp_path / "b", tmp_path / "r"
    logs = {name: open(tmp_path / f"{name}.err", "w") for name in ("a", "b")}
    stopped = subprocess.Popen([*APP, *SIGTERM_JOB, f"hydra.run.dir={a}"], cwd=ROOT, env=ENV,
                               stdout=subprocess.DEVNULL, stderr=logs["a"])
    # the uninterrupted twin runs alongside, on the other core
    whole = subprocess.Popen([*APP, *SIGTERM_JOB, f"hydra.run.dir={b}"], cwd=ROOT, env=ENV,
                             stdout=subprocess.DEVNULL, stderr=logs["b"])
    try:
        # the first checkpoint proves the loop (and its signal handler) is running
        deadline = time.monotonic() + 60
        while (not (a / CHECKPOINT).exists() and stopped.poll() is None
               and time.monotonic() < deadline):
            time.sleep(0.05)
        assert stopped.poll() is None, "the job finished before it could be stopped"
        stopped.send_signal(signal.SIGTERM)
        assert stopped.wait(timeout=60) == 143, (tmp_path / "a.err").read_text()
        assert whole.wait(timeout=120) == 0, (tmp_path / "b.err").read_text()
    finally:
        for proc in (stopped, whole):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for f in logs.values():
            f.close()

    at_stop = read_json(a / "metrics.json")
    assert at_stop["status"] == "stopped by SIGTERM"
    assert at_stop["auc_mean"] is None
    done = [len(run) for run in at_stop["returns"]]
    assert min(done) >= 5 and sum(done) < 2 * 60, done  # stopped after a checkpoint, unfinished
    steps_at_stop = load_checkpoint(a / CHECKPOINT)["rollout"]["steps"]
    assert steps_at_stop > 0
    assert f"resume={a}" in (tmp_path / "a.err").read_text()

    resumed = app(f"resume={a}", f"hydra.run.dir={r}")
    assert resumed.returncode == 0, resumed.stderr
    assert f"at batched step {steps_at_stop}" in resumed.stderr  # continued, not restarted

    after, uninterrupted = read_json(a / "metrics.json"), read_json(b / "metrics.json")
    assert after["status"] == "complete"
    assert without_provenance(after) == without_provenance(uninterrupted)
    for part, full in zip(at_stop["returns"], uninterrupted["returns"], strict=True):
        assert part == full[:len(part)]


@pytest.mark.quick
@pytest.mark.parametrize("agent", ["q0", "dyna_simple", "dyna_mixfs"])
def test_navigation_state_round_trip_continues_bit_for_bit(tmp_path, agent):
    cfg = compose_cfg("runs=2", "episodes=6", f"agent={agent}")
    validate(cfg)
    nav = helpers.rollout(cfg)
    for _ in range(40):
        nav.step()
    assert not nav.finished
    save_checkpoint(tmp_path / CHECKPOINT, {"rollout": nav.state_dict()})

    fresh = helpers.rollout(cfg)
    for _ in range(7):  # whatever state it had is overwritten by the load
        fresh.step()
    fresh.load_state_dict(load_checkpoint(tmp_path / CHECKPOINT)["rollout"])
    assert fresh.steps == 40

    taken = {id(nav): 0, id(fresh): 0}
    for n in (nav, fresh):
        while not n.finished:
            n.step()
            taken[id(n)] += 1
    assert taken[id(fresh)] == taken[id(nav)] > 0
    assert fresh.steps == nav.steps
    assert torch.equal(fresh.returns, nav.returns)
    assert torch.equal(fresh.lengths, nav.lengths)
    assert torch.equal(fresh.agent.q.theta, nav.agent.q.theta)
    assert int(fresh.real_steps) == int(nav.real_steps)


def test_sigterm_in_process_saves_and_resume_continues(tmp_path, monkeypatch):
    overrides = ["runs=2", "episodes=6", "checkpoint_every=2", "tensorboard=false"]
    (tmp_path / "b").mkdir()
    steps = []
    patch_step(monkeypatch, lambda nav: steps.append(nav.steps))
    whole = train(compose_cfg(*overrides), tmp_path / "b")
    total = len(steps)

    k = total // 2
    steps.clear()
    sigterm_before = signal.getsignal(signal.SIGTERM)

    def deliver_sigterm(nav):
        steps.append(nav.steps)
        if nav.steps == k:  # what the kernel does on SIGTERM: call the installed handler
            handler = signal.getsignal(signal.SIGTERM)
            assert callable(handler), "train() installed no SIGTERM handler"
            handler(signal.SIGTERM, None)

    patch_step(monkeypatch, deliver_sigterm)
    (tmp_path / "a").mkdir()
    with pytest.raises(Stopped) as err:
        train(compose_cfg(*overrides), tmp_path / "a")
    assert err.value.exit_code == 143
    assert f"resume={tmp_path / 'a'}" in str(err.value)
    assert signal.getsignal(signal.SIGTERM) == sigterm_before  # handler given back
    assert read_json(tmp_path / "a" / "metrics.json")["status"] == "stopped by SIGTERM"
    assert load_checkpoint(tmp_path / "a" / CHECKPOINT)["rollout"]["steps"] == k

    steps.clear()
    patch_step(monkeypatch, lambda nav: steps.append(nav.steps))
    resumed = train(compose_cfg(f"resume={tmp_path / 'a'}"))
    assert steps == list(range(k + 1, total + 1))  # only the steps that were left
    assert without_provenance(resumed) == without_provenance(whole)
    assert without_provenance(read_json(tmp_path / "a" / "metrics.json")) == \
        without_provenance(read_json(tmp_path / "b" / "metrics.json"))


def test_train_creates_its_output_dir(tmp_path):
    out = tmp_path / "new" / "job"
    metrics = train(compose_cfg("runs=2", "episodes=2", "agent=q0", "tensorboard=false"), out)
    assert read_json(out / "metrics.json") == metrics
    assert (out / "final_state.pt").is_file()


# --- checkpoints hold data, never code ---------------------------------------------------------

class RunsCode:
    """Unpickling this calls ``os.system``: a file that would run code when it is opened."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(str(self.marker))}",)


def craft(path: Path, marker: Path, how: str) -> None:
    payload = {"navigation": {"steps": 3, "x": RunsCode(marker)}, "theta": torch.zeros(2, 3)}
    if how == "torch.save":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))


def assert_same(a, b) -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        assert type(a) is type(b) and a == b


@pytest.mark.quick
def test_save_checkpoint_loads_back(tmp_path):
    state = {
        "config": {"runs": 2, "alpha": 0.1, "resume": None, "reward_sources": False,
                   "env": {"map": "wall", "walls": [[-0.1, 1.0, 0.1, -0.2]]}},
        "navigation": {"theta": torch.randn(2, 4, 9, dtype=torch.float64), "steps": 7,
                       "active": torch.tensor([True, False]),
                       "generators": [torch.Generator().manual_seed(0).get_state()]},
        "progress": {"tb_logged": 2, "dropped_runs": [{"run": 1, "step": 3,
                                                       "tensors": ["q.theta"]}]},
    }
    save_checkpoint(tmp_path / CHECKPOINT, state)
    assert_same(load_checkpoint(tmp_path / CHECKPOINT), state)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


@pytest.mark.quick
@pytest.mark.parametrize("how", ["torch.save", "pickle"])
def test_crafted_checkpoint_is_refused_without_running_it(tmp_path, how):
    marker = tmp_path / "code-ran"
    craft(tmp_path / "evil.pt", marker, how)
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(tmp_path / "evil.pt")
    assert not marker.exists()
    # the control: an unguarded load of the same file does run its code
    if how == "torch.save":
        torch.load(tmp_path / "evil.pt", weights_only=False)
    else:
        pickle.loads((tmp_path / "evil.pt").read_bytes())
    assert marker.exists()


def test_resume_refuses_a_crafted_checkpoint(tmp_path):
    job, marker = tmp_path / "job", tmp_path / "code-ran"
    job.mkdir()
    craft(job / CHECKPOINT, marker, "torch.save")
    with pytest.raises(pickle.UnpicklingError):
        train(compose_cfg(f"resume={job}"))
    assert not marker.exists()

    result = app(f"resume={job}", f"hydra.run.dir={tmp_path / 'r'}")
    assert result.returncode != 0, result.stderr
    assert "Weights only load failed" in result.stderr or "UnpicklingError" in result.stderr
    assert not marker.exists()
    assert sorted(p.name for p in job.iterdir()) == [CHECKPOINT]  # nothing written there

    # a directory without a checkpoint is a bad value of resume, refused by name
    with pytest.raises(ConfigError, match=f"'resume' = '{tmp_path / 'empty'}'"):
        train(compose_cfg(f"resume={tmp_path / 'empty'}"))


# --- atomic writes -----------------------------------------------------------------------------

class HalfWriter:
    """A file whose ``write`` puts down half the bytes, then fails (a full disk, a Ctrl-C)."""

    def __init__(self, f, exc: BaseException) -> None:
        self._f, self._exc = f, exc

    def write(self, data):
        self._f.write(data[:len(data) // 2])
        self._f.flush()
        raise self._exc

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self._f.close()


@pytest.mark.quick
@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"), KeyboardInterrupt()],
                         ids=["OSError", "KeyboardInterrupt"])
@pytest.mark.parametrize("where", ["write", "replace"])
def test_crash_mid_write_leaves_the_old_file_whole(tmp_path, monkeypatch, where, exc):
    path = tmp_path / "metrics.json"
    old = {"status": "stopped by SIGTERM", "returns": [[-0.5, -0.503]], "auc_mean": None}
    new = {"status": "complete", "returns": [[-0.5, -0.503, 0.9] * 200], "auc_mean": 0.1}
    write_json(path, old)
    seen: list[Path] = []
    if where == "write":
        real_fdopen = os.fdopen

        def fdopen(fd, *args, **kwargs):
            f = real_fdopen(fd, *args, **kwargs)
            seen.append(Path(f"/proc/self/fd/{fd}").resolve())  # the temporary file
            return HalfWriter(f, exc)

        monkeypatch.setattr(os, "fdopen", fdopen)
    else:
        def replace(src, dst):
            seen.append(Path(src))
            raise exc

        monkeypatch.setattr(os, "replace", replace)

    with pytest.raises(type(exc)):
        write_json(path, new)
    monkeypatch.undo()

    assert seen and seen[0].parent == tmp_path and seen[0] != path  # a temporary file was used
    assert read_json(path) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]  # no temp file left
    write_json(path, new)
    assert read_json(path) == new


@pytest.mark.quick
def test_atomic_write_gives_the_usual_file_permissions(tmp_path):
    plain = tmp_path / "plain.json"
    plain.write_text("{}\n")
    write_json(tmp_path / "metrics.json", {"status": "complete"})
    save_checkpoint(tmp_path / CHECKPOINT, {"steps": 1})
    usual = stat.S_IMODE(plain.stat().st_mode)
    for name in ("metrics.json", CHECKPOINT):
        got = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert got == usual, f"{name}: mode {got:o}, a file opened with open() gets {usual:o}"


# --- the numerical guard -----------------------------------------------------------------------

NAN_AT = 30  # the batched step after which a NaN is injected into run 1


def poison(tensors: list[str]):
    """Set entry 0 of run 1 of each named agent tensor to NaN after step ``NAN_AT``."""
    def after_step(nav: Rollout) -> None:
        if nav.steps == NAN_AT:
            state = nav.agent.state_dict(keep_vars=True)
            for name in tensors:
                state[name].data[1].view(-1)[0] = math.nan
    return after_step


@pytest.mark.quick
@pytest.mark.parametrize("agent, tensor", [("q0", "q.theta"), ("dyna_mixfs", "model.dF")])
def test_guard_stop_names_run_step_and_tensor(tmp_path, monkeypatch, agent, tensor):
    cfg = compose_cfg("runs=3", "episodes=6", f"agent={agent}", "on_nonfinite=stop",
                      "tensorboard=false")
    patch_step(monkeypatch, poison([tensor]))
    with pytest.raises(NonFiniteError) as err:
        train(cfg, tmp_path)
    message = str(err.value)
    assert isinstance(err.value, FloatingPointError)
    assert read_json(tmp_path / "metrics.json")["status"] == "stopped: non-finite"
    state = load_checkpoint(tmp_path / CHECKPOINT)["rollout"]
    assert not bool(torch.isfinite(state["agent"][tensor][1]).all())
    assert "run 1 " in message and tensor in message, message
    assert "run 0 " not in message and "run 2 " not in message, message
    # the step at which the tensor went bad, not a later one
    assert f"batched step {NAN_AT} " in message, message
    assert state["steps"] == NAN_AT


@pytest.mark.parametrize("mode", ["stop", "drop"])
def test_a_hit_between_two_checks_is_replayed_to_its_exact_step(tmp_path, monkeypatch, mode):
    # the guard looks only every guard_every steps (and before anything is written); a NaN
    # that appears in between is found later, and the job goes back and steps to it again
    cfg = compose_cfg("runs=3", "episodes=6", "agent=dyna_mixfs", f"on_nonfinite={mode}",
                      "tensorboard=false", "log_every=10000", "checkpoint_every=100",
                      "guard_every=10000")
    clean = train(cfg)
    taken: list[int] = []
    inject = poison(["model.dF"])

    def after_step(nav: Rollout) -> None:
        taken.append(nav.steps)
        inject(nav)

    patch_step(monkeypatch, after_step)
    if mode == "stop":
        with pytest.raises(NonFiniteError) as err:
            train(cfg, tmp_path)
        assert f"batched step {NAN_AT} " in str(err.value)
        assert load_checkpoint(tmp_path / CHECKPOINT)["rollout"]["steps"] == NAN_AT
    else:
        metrics = train(cfg, tmp_path)
        [dropped] = metrics["dropped_runs"]
        assert (dropped["run"], dropped["step"]) == (1, NAN_AT)
        assert metrics["returns"] == [clean["returns"][0], clean["returns"][2]]
    assert taken.count(NAN_AT) == 2  # step 30 twice: going past it, then in the replay
    assert max(taken) > NAN_AT + 1  # the job went on before the guard looked


@pytest.mark.quick
@pytest.mark.parametrize("agent, tensors", [("q0", ["q.theta"]),
                                            ("dyna_mixfs", ["q.theta", "model.dF"])])
def test_guard_drop_keeps_the_other_runs(tmp_path, monkeypatch, agent, tensors):
    cfg = compose_cfg("runs=3", "episodes=6", f"agent={agent}", "on_nonfinite=drop",
                      "tensorboard=false")
    clean = train(cfg)
    patch_step(monkeypatch, poison(tensors))
    metrics = train(cfg, tmp_path)

    assert read_json(tmp_path / "metrics.json") == metrics
    assert metrics["status"] == "complete"
    assert metrics["runs_kept"] == [0, 2]
    [dropped] = metrics["dropped_runs"]
    assert (dropped["run"], dropped["step"]) == (1, NAN_AT)
    assert set(tensors) <= set(dropped["tensors"])
    assert [len(r) for r in metrics["returns"]] == [6, 6]
    assert [len(r) for r in metrics["lengths"]] == [6, 6]
    # run 1 going bad changes nothing in runs 0 and 2
    assert metrics["returns"] == [clean["returns"][0], clean["returns"][2]]
    auc = [sum(run) / len(run) for run in metrics["returns"]]
    assert metrics["auc_mean"] == pytest.approx(sum(auc) / len(auc), abs=1e-12)
    lo, hi = metrics["auc_ci95"]
    assert lo <= metrics["auc_mean"] <= hi


def test_guard_drop_of_every_run_still_writes_its_metrics(tmp_path, monkeypatch):
    cfg = compose_cfg("runs=2", "episodes=4", "agent=q0", "on_nonfinite=drop")

    def poison_all(nav: Rollout) -> None:
        if nav.steps == 10:
            nav.agent.q.theta[:, 0, 0] = math.nan

    patch_step(monkeypatch, poison_all)
    try:
        train(cfg, tmp_path)
    except NonFiniteError:  # stopping once no run is left is fine too
        pass
    metrics = read_json(tmp_path / "metrics.json")
    assert metrics["runs_kept"] == []
    assert [d["run"] for d in metrics["dropped_runs"]] == [0, 1]
    assert metrics["auc_mean"] is None
    summary(metrics)  # what the app prints at the end


# --- a bad config value: exit 2, one line naming the key, no job directory left ----------------

@pytest.mark.parametrize("override, key", [("alpha=-1", "alpha"), ("runs=0", "runs"),
                                           ("gamma=1.0", "gamma"), ("th2=2", "th2"),
                                           ("env.walls=[[0,0,1]]", "env.walls"),
                                           ("env.walls=[[0.5,0.0,1.0]]", "env.walls")])
def test_bad_value_exits_2_naming_the_key(tmp_path, override, key):
    job = tmp_path / "job"
    result = app(override, f"hydra.run.dir={job}")
    assert result.returncode == 2, result.stderr
    assert any(f"'{key}'" in line for line in result.stderr.splitlines()), result.stderr
    assert "Traceback" not in result.stderr
    assert result.stdout == ""
    assert not job.exists()


@pytest.mark.quick
def test_walls_may_be_written_with_integers():
    cfg = compose_cfg("env.walls=[[0,-1,0,0.5]]")
    validate(cfg)
    assert list(cfg.env.walls[0]) == [0.0, -1.0, 0.0, 0.5]
