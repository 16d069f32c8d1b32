"""What a job does around its steps, one small class each: logging, checkpoints, the numerical
guard, the progress bar, the results, stopping on a signal.

The loop (``experiments.control.Loop``) calls every hook at the same points: ``on_fit_start``
once (also after a resume); ``due`` after every batched step (whether it has something to write:
the numerical guard then looks at the learner first, so nothing non-finite leaves the job);
``on_step_end`` after every step the guard has not taken back; ``on_fit_end`` once every run has
done its episodes (``loop.result`` filled in), or ``on_stop`` when the job stops early (with the
partial metrics); ``teardown`` last, whatever happened.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Container, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch

from mixfs_torch.app import JobStopped, request_stop
from mixfs_torch.choices import OnNonFinite
from mixfs_torch.logging import Writer, save_checkpoint, write_json

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
FINAL_STATE = "final_state.pt"


@dataclass
class Progress:
    """How far a job has come beyond the learner's own state (it goes into the checkpoint): the
    episodes TensorBoard has shown, the episodes of the slowest kept run at which the next
    checkpoint is due (0: set at the start), and the runs the guard dropped (``run``, ``step``,
    ``episode``, ``tensors``)."""

    episodes_logged: int = 0
    next_checkpoint: int = 0
    dropped_runs: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Progress:
        """From ``asdict(progress)`` as a checkpoint holds it (also the older ``tb_logged``)."""
        state = dict(state)
        if "tb_logged" in state:
            state["episodes_logged"] = state.pop("tb_logged")
        return cls(**state)


class Stopped(JobStopped):
    """The job got SIGINT or SIGTERM; its checkpoint lets ``resume=<run dir>`` continue it."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.exit_code = 128 + signum
        self.status = f"stopped by {signal.Signals(signum).name}"


class NonFiniteError(JobStopped, FloatingPointError):
    """A run's learner state became NaN or infinite (``on_nonfinite=stop``)."""

    status = "stopped: non-finite"


class Loop(Protocol):
    """What a hook sees of the job (``experiments.control.Loop``, named by this protocol so that
    no hook imports the module that runs it): the ``rollout``, the job's ``progress``, what it
    was asked and where it came from (``record``) and its metrics once it ends (``result``)."""

    rollout: Any
    progress: Progress
    record: dict[str, Any]
    result: dict[str, Any] | None


class Hook:
    """A hook that does nothing; subclasses override the calls they need."""

    def on_fit_start(self, loop: Loop) -> None:
        pass

    def due(self, loop: Loop) -> bool:
        return False

    def on_step_end(self, loop: Loop) -> None:
        pass

    def on_fit_end(self, loop: Loop) -> None:
        pass

    def on_stop(self, loop: Loop, stop: JobStopped) -> None:
        pass

    def teardown(self, loop: Loop) -> None:
        pass


# --- the numerical guard -------------------------------------------------------------------------

def clone_state(state: Any, into: Any = None, share: Container[int] = ()) -> Any:
    """A copy of a state dict that later steps do not change. ``into``: an earlier copy whose
    tensors take the new values where they fit, so a copy made again and again takes no new
    memory (fresh pages cost more than the copy). ``share``: the storages (``data_ptr``) of
    tensors taken as they are; the containers are made anew."""
    if isinstance(state, torch.Tensor):
        if state.untyped_storage().data_ptr() in share:
            return state
        if isinstance(into, torch.Tensor) and into is not state and into.shape == state.shape \
                and into.dtype == state.dtype and into.device == state.device:
            return into.copy_(state)
        return state.clone()
    if isinstance(state, dict):
        into = into if isinstance(into, dict) else {}
        return {k: clone_state(v, into.get(k), share) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        into = into if isinstance(into, (list, tuple)) and len(into) == len(state) else \
            [None] * len(state)
        return type(state)(clone_state(v, w, share) for v, w in zip(state, into, strict=True))
    return state


class NumericalGuard(Hook):
    """Finds the exact step where a run's learned tensors stopped being finite.

    A look is a sum over every learned tensor: the guard looks every ``every`` steps and before
    anything leaves the job (``check``, whenever some hook is due). It keeps a copy of a state
    it found finite, made again every ``keep_every`` steps (default ``8 * every``: a copy costs
    a checkpoint). On a hit it goes back to that copy and replays the steps one at a time (bit
    for bit on a CPU; up to the hit's step, as a GPU may not replay exactly), looking after
    each, so it names the step where the value appeared. ``mode``: ``stop`` raises
    ``NonFiniteError``; ``drop`` leaves the run out (``loop.progress.dropped_runs``), goes on.
    """

    def __init__(self, every: int, mode: OnNonFinite | str = OnNonFinite.stop,
                 keep_every: int | None = None) -> None:
        self.every, self.mode = int(every), OnNonFinite(mode)
        self.keep_every = 8 * self.every if keep_every is None else int(keep_every)
        self._step, self._state = -1, None  # the copy and its step
        self._looked = -1  # the step of the last look

    def on_fit_start(self, loop: Loop) -> None:
        self._remember(loop)

    def due(self, loop: Loop) -> bool:
        run = loop.rollout
        return run.steps - self._looked >= self.every or run.finished

    def check(self, loop: Loop) -> bool:
        """Look now; False where the job went back to an earlier step (what was due then comes
        again later)."""
        run = loop.rollout
        bad, hit, went_back = run.nonfinite(), run.steps, False
        if bad and hit > self._step + 1:
            run.load_state_dict(clone_state(self._state))
            went_back, bad = True, {}
            while not bad and run.steps < hit:
                run.step()
                bad = run.nonfinite()
        if bad:
            self._handle(loop, bad)
        if bad or went_back or run.steps - self._step >= self.keep_every:
            self._remember(loop)
        self._looked = run.steps
        return not went_back

    def _remember(self, loop: Loop) -> None:
        self._step = loop.rollout.steps
        self._state = clone_state(loop.rollout.state_dict(), into=self._state)
        self._looked = self._step

    def _handle(self, loop: Loop, bad: dict[int, list[str]]) -> None:
        run = loop.rollout
        for r, names in sorted(bad.items()):
            where = (f"run {r} became non-finite at batched step {run.steps} (episode "
                     f"{int(run.episode[r])}) in {', '.join(names)}")
            if self.mode is OnNonFinite.stop:
                log.error("%s; stopping", where)
                raise NonFiniteError(where)
            log.warning("%s; dropping the run and going on with the others", where)
            loop.progress.dropped_runs.append({"run": r, "step": run.steps,
                                               "episode": int(run.episode[r]), "tensors": names})
        run.drop(sorted(bad))


# --- what leaves the job -------------------------------------------------------------------------

class TensorBoard(Hook):
    """Learning curves, speed and the planner's work in TensorBoard; HParams at the end.

    Each episode every kept run has finished: ``charts/episodic_return`` and ``.../length``, the
    mean over runs (and each run's, ``.../run_XX``, with the writer's ``per_run``). Every
    ``log_every`` batched steps: ``time/steps_per_second`` (real steps summed over runs),
    ``planner/updates``, ``planner/queue_size`` (Dyna-MG) and ``model/feature_rms`` (Fig. 2's RMS
    on those steps' real transitions). At the end, ``hparams`` with ``metrics(result)`` (none,
    and no HParams, where no run completed).
    """

    def __init__(self, writer: Writer, log_every: int, hparams: dict[str, Any] | None = None,
                 metrics: Callable[[dict[str, Any]], dict[str, float]] | None = None) -> None:
        self.writer, self.log_every = writer, int(log_every)
        self.hparams, self.metrics = hparams, metrics
        self._time, self._real = 0.0, 0

    def on_fit_start(self, loop: Loop) -> None:
        self._time, self._real = time.perf_counter(), int(loop.rollout.real_steps)

    def due(self, loop: Loop) -> bool:
        run = loop.rollout
        return run.steps % self.log_every == 0 or run.slowest > loop.progress.episodes_logged

    def on_step_end(self, loop: Loop) -> None:
        run = loop.rollout
        if run.slowest > loop.progress.episodes_logged:
            self._episodes(loop)
        if run.steps % self.log_every == 0:
            now, real = time.perf_counter(), int(run.real_steps)
            self.writer.scalar("time/steps_per_second", (real - self._real) / (now - self._time),
                               run.steps)
            self._time, self._real = now, real
            if run.agent.plans:
                self._learner(run)

    def _learner(self, run: Any) -> None:
        """What the planner and the model are doing, every ``log_every`` steps."""
        planner, kept = run.agent.planner, ~run.dropped
        self.writer.scalar("planner/updates", planner.updates[kept].double().mean(), run.steps)
        queue = getattr(planner, "queue", None)
        if queue is not None:
            self.writer.scalar("planner/queue_size", (queue[kept] > 0).sum(-1).double().mean(),
                               run.steps)
        rms = run.agent.feature_rms().double().cpu()
        seen = (kept.cpu() & rms.isfinite()).nonzero().flatten().tolist()
        if seen:
            values = {"model/feature_rms": float(rms[seen].mean())}
            if self.writer.per_run:
                values.update({f"model/feature_rms/run_{r:02d}": float(rms[r]) for r in seen})
            self.writer.scalars(values, run.steps)

    def _episodes(self, loop: Loop) -> None:
        run, first, ready = loop.rollout, loop.progress.episodes_logged, loop.rollout.slowest
        kept = ~run.dropped
        runs = kept.nonzero().flatten().tolist()
        returns = run.returns[kept, first:ready].double().cpu()
        lengths = run.lengths[kept, first:ready].double().cpu()
        mean_return, mean_length = returns.mean(0).tolist(), lengths.mean(0).tolist()
        returns, lengths = returns.T.tolist(), lengths.T.tolist()
        for n, episode in enumerate(range(first, ready)):
            values = {"charts/episodic_return": mean_return[n],
                      "charts/episodic_length": mean_length[n]}
            if self.writer.per_run:
                values.update({f"charts/episodic_return/run_{r:02d}": v
                               for r, v in zip(runs, returns[n], strict=True)})
                values.update({f"charts/episodic_length/run_{r:02d}": v
                               for r, v in zip(runs, lengths[n], strict=True)})
            self.writer.scalars(values, episode)
        loop.progress.episodes_logged = ready

    def on_fit_end(self, loop: Loop) -> None:
        if self.hparams is None or self.metrics is None or not loop.result:
            return
        values = self.metrics(loop.result)
        if values:
            self.writer.hparams(self.hparams, values)

    def teardown(self, loop: Loop) -> None:
        self.writer.close()


class Checkpoint(Hook):
    """``checkpoint.pt`` every ``every`` episodes (of the slowest kept run), when the job stops
    early, and at the end unless ``keep`` is false (then a finished job removes it): the job's
    ``record``, the learner's whole state, the progress and the keys ``extra(loop)`` gives
    (``holds``: whether the file on disk is of this very moment).

    The last one is written on a thread of its own while the job computes its metrics (about
    0.3 s saved at 576 units and 10 runs): that moment's contents, every tensor copied except
    the learned parameters, which nothing changes after the last step. ``on_fit_end``,
    ``holds`` and ``on_stop`` wait for it and raise what writing it raised.
    """

    def __init__(self, path: str | Path, every: int, keep: bool = True,
                 extra: Callable[[Loop], Mapping[str, Any] | None] | None = None) -> None:
        self.path, self.every, self.keep = Path(path), int(every), bool(keep)
        self.extra = extra
        self._saved_at: int | None = None  # the batched step of the checkpoint on disk
        self._writing: threading.Thread | None = None  # the last checkpoint, being written
        self._failed: BaseException | None = None  # what writing it raised

    def on_fit_start(self, loop: Loop) -> None:
        if loop.progress.next_checkpoint <= 0:
            loop.progress.next_checkpoint = self.every

    def due(self, loop: Loop) -> bool:
        return loop.rollout.slowest >= loop.progress.next_checkpoint

    def on_step_end(self, loop: Loop) -> None:
        last = self.keep and loop.rollout.finished
        if self.due(loop):
            loop.progress.next_checkpoint += self.every
            if not last:
                self.save(loop)
        if last:
            self._save_behind(loop)

    def on_fit_end(self, loop: Loop) -> None:
        if self.keep:
            if not self.holds(loop):  # the job ended on a step no on_step_end saw
                self.save(loop)
        else:
            self.path.unlink(missing_ok=True)
            self._saved_at = None

    def on_stop(self, loop: Loop, stop: JobStopped) -> None:
        self.wait()
        self.save(loop)

    def teardown(self, loop: Loop) -> None:
        try:
            self.wait()
        except Exception:  # the job is failing already: say this one, raise that one
            log.exception("writing %s failed", self.path)

    def save(self, loop: Loop) -> None:
        save_checkpoint(self.path, self._contents(loop))
        self._saved_at = loop.rollout.steps

    def _contents(self, loop: Loop) -> dict[str, Any]:
        extra = self.extra(loop) if self.extra is not None else None
        return {**(extra or {}), **loop.record, "rollout": loop.rollout.state_dict(),
                "progress": asdict(loop.progress)}

    def _save_behind(self, loop: Loop) -> None:
        """``save`` on a thread: this moment's contents, the learned parameters not copied."""
        self.wait()
        learned = {p.untyped_storage().data_ptr() for p in loop.rollout.agent.parameters()}
        contents = clone_state(self._contents(loop), share=learned)

        def write() -> None:
            try:
                save_checkpoint(self.path, contents)
            except BaseException as failed:  # raised where the job waits for the file
                self._failed = failed

        self._saved_at = loop.rollout.steps
        self._writing = threading.Thread(target=write, name="checkpoint")
        self._writing.start()

    def wait(self) -> None:
        """Wait for the checkpoint being written, if any, and raise what writing it raised."""
        if self._writing is not None:
            self._writing.join()
            self._writing = None
        if self._failed is not None:
            failed, self._failed, self._saved_at = self._failed, None, None
            raise failed

    def holds(self, loop: Loop) -> bool:
        """Whether the file on disk was saved at the loop's present step, ``extra``'s keys
        with it (once it is written)."""
        self.wait()
        return self._saved_at == loop.rollout.steps and self.path.is_file()


class Results(Hook):
    """``metrics.json`` in ``out`` at the end (and, partial, when the job stops early), with
    ``final_state.pt``: every run's ``theta`` and basis, what the maze figure draws."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)

    def on_fit_end(self, loop: Loop) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        run = loop.rollout
        torch.save({"theta": run.agent.q.theta.cpu(), "centres": run.features.centres.cpu(),
                    "covariances": run.features.covariances.cpu()}, self.out / FINAL_STATE)
        write_json(self.out / METRICS, loop.result)

    def on_stop(self, loop: Loop, stop: JobStopped) -> None:
        write_json(self.out / METRICS, loop.result)


class WallClock(Hook):
    """Keeps the wall time of the job's provenance up to date: after each step in which an
    episode ended (a checkpoint is due only then) and as the job ends or stops."""

    def __init__(self, provenance: Any) -> None:
        self.provenance = provenance

    def on_step_end(self, loop: Loop) -> None:
        if loop.rollout.ended:
            self.provenance.tick()

    def on_fit_end(self, loop: Loop) -> None:
        self.provenance.tick()

    def on_stop(self, loop: Loop, stop: JobStopped) -> None:
        self.provenance.tick()


class StopOnSignal(Hook):
    """SIGINT and SIGTERM become a stop between two steps: the job saves what it has and raises
    ``Stopped``, whose message says how to continue (``hint``). In a sweep (``stop_file``), a
    signal also asks the whole sweep to stop, and another process's stop (its file, looked for
    every ``LOOK_EVERY`` steps) stops this job too.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    LOOK_EVERY = 16

    def __init__(self, hint: str | None = None, stop_file: Path | None = None) -> None:
        self.hint, self.stop_file = hint, stop_file
        self.caught: list[signal.Signals] = []
        self._previous: dict[signal.Signals, Any] = {}

    def _handler(self, signum: int, _frame: Any) -> None:
        self.caught.append(signal.Signals(signum))
        request_stop(self.stop_file, signal.Signals(signum).name)

    def on_fit_start(self, loop: Loop) -> None:
        for sig in self.SIGNALS:
            try:
                self._previous[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread (some launchers): no graceful stop there
                pass

    def due(self, loop: Loop) -> bool:
        if not self.caught and self.stop_file is not None and \
                loop.rollout.steps % self.LOOK_EVERY == 0 and self.stop_file.is_file():
            self.caught.append(signal.Signals[self.stop_file.read_text().strip() or "SIGTERM"])
        return bool(self.caught)

    def on_step_end(self, loop: Loop) -> None:
        if self.caught:
            sig = self.caught[0]
            hint = f"; continue with:\n  {self.hint}" if self.hint else ""
            raise Stopped(f"stopped by {sig.name} at batched step {loop.rollout.steps}{hint}",
                          sig.value)

    def teardown(self, loop: Loop) -> None:
        for sig, old in self._previous.items():
            signal.signal(sig, old)
        self._previous.clear()


class ProgressBar(Hook):
    """What the job is doing, for the person waiting on it: a start line and an end line (the
    AUC, the runs kept, the speed) in the log, and between them a bar of the episodes done on a
    terminal, or off one (nohup, Slurm) a line each time every kept run has done ``every`` more.
    """

    def __init__(self, name: str, what: str = "", overrides: Sequence[str] = (),
                 out: Path | None = None, every: int = 50, kernels: str = "") -> None:
        self.name, self.what, self.overrides, self.out = name, what, list(overrides), out
        self.kernels = kernels  # which path each part steps on, in words (kernels.describe)
        self.every = int(every)
        self._bar = None
        self._time, self._real, self._said = 0.0, 0, 0

    def on_fit_start(self, loop: Loop) -> None:
        from tqdm.auto import tqdm

        run = loop.rollout
        where = f", in {self.out}" if self.out is not None else ""
        again = (f", continuing at batched step {run.steps} ({run.slowest} episodes done by "
                 f"every run)") if run.steps else ""
        paths = f"; kernels: {self.kernels}" if self.kernels else ""
        log.info("start: %s%s, %d runs x %d episodes, overrides [%s]%s%s%s", self.name,
                 self.what, run.runs, run.episodes, " ".join(self.overrides), where, again, paths)
        self._bar = tqdm(total=run.runs * run.episodes, initial=run.episodes_done,
                         desc=f"{self.name} x{run.runs} runs", unit="ep", disable=None,
                         leave=False)
        self._time, self._real = time.perf_counter(), int(run.real_steps)
        self._said = run.slowest // self.every

    def on_step_end(self, loop: Loop) -> None:
        run = loop.rollout
        if not run.ended:
            return
        if not self._bar.disable:
            self._bar.update(run.episodes_done - self._bar.n)
        elif run.slowest // self.every > self._said:
            self._said = run.slowest // self.every
            elapsed = time.perf_counter() - self._time
            log.info("%s: %d of %d episodes done by every run, %.0f real steps per second, "
                     "%.0f s", self.name, run.slowest, run.episodes,
                     (int(run.real_steps) - self._real) / max(elapsed, 1e-9), elapsed)

    def on_fit_end(self, loop: Loop) -> None:
        run, result = loop.rollout, loop.result
        elapsed = time.perf_counter() - self._time
        real = int(run.real_steps)
        where = f", in {self.out}" if self.out is not None else ""
        log.info("end: %s: AUC %s over %d of %d runs x %d episodes; %d real steps in %.1f s "
                 "(%.0f per second)%s", self.name, auc_text(result), len(result["runs_kept"]),
                 run.runs, run.episodes, real, elapsed, (real - self._real) / max(elapsed, 1e-9),
                 where)

    def teardown(self, loop: Loop) -> None:
        if self._bar is not None:
            self._bar.close()


class Heartbeat(Hook):
    """A line every ``seconds`` of wall time (0: none), whatever the episodes do, so that a job
    whose episodes take minutes says it is alive: its steps, episodes and speed since it (or its
    resume) started, and the time left at the pace of the episodes done since then
    (``time_left``). ``clock``: the wall time in seconds (``time.perf_counter``, or a test's).
    """

    def __init__(self, name: str, seconds: float = 30.0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.name, self.seconds, self.clock = name, float(seconds), clock
        self._start = self._next = 0.0
        self._steps = self._real = self._done = 0

    def on_fit_start(self, loop: Loop) -> None:
        run = loop.rollout
        self._start = self.clock()
        self._next = self._start + self.seconds
        self._steps, self._real, self._done = run.steps, int(run.real_steps), run.episodes_done

    def on_step_end(self, loop: Loop) -> None:
        if self.seconds <= 0:
            return
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.seconds
        log.info("%s", self.line(loop.rollout, now))

    def line(self, run: Any, now: float) -> str:
        """What the job says at wall time ``now``."""
        elapsed = max(now - self._start, 1e-9)
        real, total = int(run.real_steps) - self._real, run.runs * run.episodes
        left = time_left(elapsed, run.episodes_done - self._done, episodes_left(run))
        when = ("no episode has ended yet, so no estimate of the time left" if left is None
                else f"about {duration_text(left)} left")
        return (f"{self.name}: alive at batched step {run.steps}, {run.episodes_done} of "
                f"{total} episodes done over all runs, {real / elapsed:.0f} real steps per "
                f"second ({(run.steps - self._steps) / elapsed:.1f} batched), "
                f"{duration_text(elapsed)} so far, {when}")


def episodes_left(run: Any) -> int:
    """The episodes the kept runs still have to do (a dropped run has none left)."""
    left = (run.episodes - run.episode).clamp(min=0)
    return int(torch.where(run.dropped, 0, left).sum())


def time_left(elapsed: float, done: int, left: int) -> float | None:
    """``elapsed * left / done``: the time the ``left`` episodes take at the pace of the ``done``
    ones (None where none is done)."""
    return None if done <= 0 else elapsed * left / done


def duration_text(seconds: float) -> str:
    """``42 s``, ``7.5 min``, ``2.3 h``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def auc_text(metrics: dict[str, Any]) -> str:
    """``0.5894  95% CI [0.5591, 0.6189]``, or why there is none."""
    if metrics["auc_mean"] is None:
        return "none (no run completed)"
    lo, hi = metrics["auc_ci95"]
    return f"{metrics['auc_mean']:.4f}  95% CI [{lo:.4f}, {hi:.4f}]"
