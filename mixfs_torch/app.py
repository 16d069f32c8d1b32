"""What the Hydra entry points share: the config directory, what a job knows of how it was
started, clean exits, clean directories, and stopping a whole sweep.

A single job that gets a bad value exits with status 2, one that is stopped by SIGINT or
SIGTERM with 130 or 143, after saving a checkpoint; the message says how to continue. In a
sweep, a bad value fails only its job; a signal stops the whole sweep: the running jobs save a
checkpoint and stop, no further job starts, and the launching process exits with 130 or 143 and
one message with the command that continues the sweep (``resume=auto``). The jobs of a sweep
learn of a stop through a file in the sweep's folder (``STOP_FILE``), so that it reaches jobs in
other processes (joblib) or on other machines (submitit) as well.

Nothing here imports torch: the launching process of a sweep runs this module's callback.
"""

from __future__ import annotations

import atexit
import functools
import gc
import json
import logging
import os
import shlex
import shutil
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from mixfs_torch.config import ConfigError

log = logging.getLogger(__name__)

#: the primary configs, the groups and the presets (an absolute path, so that the console
#: scripts, which import the apps instead of running them as ``-m``, find them too)
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "conf")

#: in a sweep's folder while the sweep is being stopped; it holds the signal's name
STOP_FILE = ".stop"
#: in a sweep's folder: one line (a JSON object) for each of its jobs that was refused or raised
FAILED_FILE = "failed.jsonl"
#: the keys that say how a job is continued, not what it is: left out of the overrides a job
#: records and compares (``resume=auto``, ``resume_code=continue``)
RESUME_KEYS = ("resume", "resume_code")


class BadConfig(CompactHydraException):
    """A sweep's job whose config has a bad value: Hydra marks that job failed, runs the others,
    and at the end shows this message alone (no traceback)."""


class JobStopped(RuntimeError):
    """A job that stopped early on purpose (a signal, a numerical guard); ``exit_code`` is what
    the process returns, after the job saved what it had."""

    exit_code = 1


def hydra_value(value: Any) -> str:
    """``value`` as an override's value that Hydra's parser reads back as the same string
    (``=``, ``,``, brackets and blanks escaped)."""
    text = str(value)
    for char in "\\()[]{}:=, ":
        text = text.replace(char, "\\" + char)
    return text


def override(key: str, value: Any) -> str:
    """One ``key=value`` argument, safe to paste into a shell and for Hydra to parse."""
    return shlex.quote(f"{key}={hydra_value(value)}")


def _program(argv: list[str]) -> tuple[list[str], list[str]]:
    """``argv`` as the person typed it, split into the program and its arguments:
    ``python -m mixfs_torch.navigate`` for a module run, the console script's name for a
    script."""
    program = Path(argv[0])
    if program.parent.name == "mixfs_torch" and program.suffix == ".py":
        return ["python", "-m", f"mixfs_torch.{program.stem}"], list(argv[1:])
    return [program.name], list(argv[1:])


def command_line(argv: list[str], hydra_cfg: Any = None) -> str:
    """The command line that started this process, ready to paste; in a process that a launcher
    started (submitit), the command that runs its job, from Hydra's record (``hydra_cfg``)."""
    program, args = _program(argv)
    ours = program[:2] == ["python", "-m"] or program[0].startswith("mixfs-")
    name = None if hydra_cfg is None else OmegaConf.select(hydra_cfg, "job.name", default=None)
    if not ours and name is not None:
        program = ["python", "-m", f"mixfs_torch.{name}"]
        flags = ["-m"] if hydra_cfg.mode == RunMode.MULTIRUN else []
        args = [*flags, *(o for o in hydra_cfg.overrides.hydra if not o.startswith("hydra.mode=")),
                *hydra_cfg.overrides.task]
    return " ".join([*program, *map(shlex.quote, args)])


def continue_command(argv: list[str], where: dict[str, Path]) -> str:
    """The command that continues a stopped sweep: ``argv`` with ``resume=auto`` and its folder
    pinned (``where``: ``{"hydra.sweep.dir": ...}``), ready to paste."""
    program, args = _program(argv)
    dropped = ("resume=", *(f"{key}=" for key in where))
    args = [a for a in args if not a.startswith(dropped)]
    return " ".join([*program, *map(shlex.quote, args), "resume=auto",
                     *(override(key, path) for key, path in where.items())])


@dataclass
class Job:
    """What a job knows of how it was started.

    Attributes:
        output_dir: where Hydra put the job (None: a job called from Python without one).
        overrides: Hydra's list of the job's overrides (``["alpha=0.1", "seed=1"]``), which
            ``metrics.json`` records.
        sweep_dir: the sweep's folder, in a sweep.
        pinned: whether the command named the job's folder (``hydra.run.dir`` or
            ``hydra.sweep.dir``); a job whose folder has a fresh timestamp looks for its earlier
            folder on ``resume=auto``.
        argv: the command line, for the message that says how to continue.
        command: the command line that started it (``command_line``), for its provenance.
        number: the job's number in its sweep (Hydra's ``hydra.job.num``).
    """

    output_dir: Path | None = None
    overrides: list[str] = field(default_factory=list)
    sweep_dir: Path | None = None
    pinned: bool = True
    argv: list[str] = field(default_factory=lambda: list(sys.argv))
    command: str = field(default_factory=lambda: command_line(sys.argv))
    number: int | None = None
    _log_moved: bool = False

    @classmethod
    def from_hydra(cls) -> Job:
        hydra_cfg = HydraConfig.get()
        sweep = hydra_cfg.mode == RunMode.MULTIRUN
        pin = "hydra.sweep.dir=" if sweep else "hydra.run.dir="
        return cls(output_dir=Path(hydra_cfg.runtime.output_dir),
                   overrides=list(hydra_cfg.overrides.task),
                   sweep_dir=Path(hydra_cfg.sweep.dir) if sweep else None,
                   pinned=any(o.startswith(pin) for o in hydra_cfg.overrides.hydra),
                   command=command_line(sys.argv, hydra_cfg),
                   number=OmegaConf.select(hydra_cfg, "job.num", default=None) if sweep
                   else None)

    @property
    def stop_file(self) -> Path | None:
        return None if self.sweep_dir is None else self.sweep_dir / STOP_FILE

    def stopping(self) -> str | None:
        """The signal's name when the job's sweep is being stopped, else None."""
        stop = self.stop_file
        if stop is None or not stop.is_file():
            return None
        return stop.read_text().strip() or "SIGTERM"

    def continue_hint(self, run_dir: Path) -> str:
        """The command that continues this job (or its sweep) after a stop."""
        if self.sweep_dir is not None:
            return continue_command(self.argv, {"hydra.sweep.dir": self.sweep_dir})
        program, _ = _program(self.argv)
        return " ".join([*program, override("resume", run_dir)])

    def previous_dir(self) -> Path | None:
        """The folder this job had in an earlier run of the same command, for ``resume=auto``
        when the command did not name one: the newest sibling of Hydra's timestamped folder
        whose job had the same overrides (``resume`` aside)."""
        if self.output_dir is None or self.pinned:
            return None
        wanted = sorted(without_resume(self.overrides))
        if self.sweep_dir is not None:
            here, inside = self.sweep_dir, self.output_dir.relative_to(self.sweep_dir)
        else:
            here, inside = self.output_dir, Path()
        if not here.parent.is_dir():
            return None
        for sibling in sorted(here.parent.iterdir(), reverse=True):
            candidate = sibling / inside
            recorded = candidate / ".hydra" / "overrides.yaml"
            if sibling == here or not recorded.is_file():
                continue
            try:
                theirs = sorted(without_resume(OmegaConf.load(recorded)))
            except Exception:  # noqa: BLE001  (a record that cannot be read is no job's)
                log.warning("%s cannot be read: that folder is not looked at", recorded)
                continue
            if theirs == wanted:
                return candidate
        return None

    def use_dir(self, run_dir: Path) -> None:
        """The job runs in ``run_dir``, not where Hydra put it: its log goes to that job's own
        log, and Hydra's fresh folder is removed at the end (``leave``)."""
        if self.output_dir is None or run_dir.resolve() == self.output_dir.resolve():
            return
        root = logging.getLogger()
        for handler in list(root.handlers):
            if isinstance(handler, logging.FileHandler) and \
                    Path(handler.baseFilename).parent.resolve() == self.output_dir.resolve():
                root.removeHandler(handler)
                handler.close()
                moved = logging.FileHandler(run_dir / Path(handler.baseFilename).name, mode="a")
                moved.setFormatter(handler.formatter)
                moved.setLevel(handler.level)
                root.addHandler(moved)
        self._log_moved = True

    def leave(self) -> None:
        """Remove Hydra's folder for this run where the job ran elsewhere."""
        if self._log_moved and self.output_dir is not None:
            top = self.sweep_dir if self.sweep_dir is not None else self.output_dir.parent
            remove_if_empty(self.output_dir, top)


def without_resume(overrides: Any) -> list[str]:
    """``overrides`` without those of ``RESUME_KEYS``."""
    keys = tuple(f"{key}=" for key in RESUME_KEYS)
    return [str(o) for o in overrides if not str(o).lstrip("+~").startswith(keys)]


@functools.cache  # registered once per process
def quick_exit() -> None:
    """At the end of the process, freeze what is left for the garbage collector: its last
    collection would walk torch's objects once more, about 0.2 s of every job's process (and
    of each of a sweep's workers); what is still alive then is freed by the process's end."""
    atexit.register(gc.freeze)


def run_job(cfg: DictConfig, train: Callable[..., dict[str, Any] | None]) -> dict[str, Any] | None:
    """``train(cfg, job=...)``, which checks every value before any work.

    A bad value logs one line per bad key, naming it, its value and what is allowed; the output
    directory Hydra made for the job is removed again when it holds nothing but Hydra's own
    record. A single job then exits with status 2, and a job that stops on purpose with its
    ``exit_code`` (130 for SIGINT, 143 for SIGTERM). In a sweep, a bad value is raised as
    ``BadConfig``: Hydra marks that one job failed, runs the others, and prints the message
    without a traceback at the end (with its own status, 1). A sweep's job that a signal stopped
    returns None, and so does one that would start while its sweep is being stopped: the
    launching process then exits (``SweepStop``).
    """
    hydra_cfg = HydraConfig.get()
    job = Job.from_hydra()
    sweep = job.sweep_dir is not None
    quick_exit()
    if sweep and job.stopping():
        log.info("the sweep is being stopped: job %d does not start", hydra_cfg.job.num)
        remove_if_empty(job.output_dir, job.sweep_dir)
        return None
    try:
        return train(cfg, job=job)
    except ConfigError as err:
        for line in str(err).splitlines():
            log.error("%s", line)
        remove_if_empty(job.output_dir, job.sweep_dir if sweep else job.output_dir.parent)
        if sweep:
            record_failure(job, "; ".join(str(err).splitlines()))
            raise BadConfig(f"job {hydra_cfg.job.num} ({hydra_cfg.job.override_dirname}): "
                            f"{err}") from None
        sys.exit(2)
    except JobStopped as err:
        if sweep and job.stopping():
            log.warning("job %d %s; its checkpoint is saved", hydra_cfg.job.num, err)
            return None  # the launching process says how to continue (SweepStop)
        log.error("%s", err)
        if sweep:
            raise
        sys.exit(err.exit_code)
    except Exception as err:
        if sweep:
            first = next(iter(str(err).splitlines()), "")
            record_failure(job, f"{type(err).__name__}: {first}" if first
                           else type(err).__name__)
        raise
    finally:
        job.leave()


def record_failure(job: Job, reason: str) -> None:
    """One line in the sweep's ``FAILED_FILE`` for a job that was refused or raised: its
    number, its overrides and the reason (the analysis reads it: ``analysis.data``). A line is
    one write to a file opened for appending, so jobs in other processes add theirs whole.

    A job refused again for the reason its last line gives (each ``resume=auto`` of a sweep
    with a job whose checkpoint cannot be read) adds no line: the file says each failure once,
    with the time it was first seen."""
    if job.sweep_dir is None:
        return
    from mixfs_torch.provenance import utc_now

    overrides = without_resume(job.overrides)
    if _last_failure(job.sweep_dir / FAILED_FILE, overrides) == reason:
        return
    line = json.dumps({"job": job.number, "overrides": overrides,
                       "status": "failed", "reason": reason, "at": utc_now()})
    job.sweep_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(job.sweep_dir / FAILED_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(fd, (line + "\n").encode())
    finally:
        os.close(fd)


def _last_failure(file: Path, overrides: list[str]) -> str | None:
    """The reason of the last line of ``file`` for the job of ``overrides`` (None: none)."""
    if not file.is_file():
        return None
    wanted, reason = sorted(overrides), None
    for line in file.read_text(errors="replace").splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(item, dict) and sorted(without_resume(item.get("overrides") or [])) == \
                wanted:
            reason = item.get("reason")
    return reason


def read_metrics(path: Path) -> dict[str, Any] | None:
    """A job's ``metrics.json`` for its resume: None where there is none, and where it cannot
    be read (truncated, not JSON, not a JSON object), which the log says, naming the file: such
    a job continues from its checkpoint, which writes the file anew (``resume=auto``: a job
    without one starts again)."""
    if not path.is_file():
        return None
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        log.warning("%s cannot be read (%s: %s): taken as no metrics (the job continues "
                    "from its checkpoint, where it has one)", path, type(err).__name__, err)
        return None
    if not isinstance(metrics, dict):
        log.warning("%s is not a JSON object: taken as no metrics (the job continues from its "
                    "checkpoint, where it has one)", path)
        return None
    return metrics


def remove_if_empty(output_dir: Path | None, top: Path) -> None:
    """Remove a job directory that holds only ``.hydra/`` and the job's log, and the folders
    above it, up to ``top``, that this leaves empty."""
    if output_dir is None or not output_dir.is_dir():
        return
    logging.shutdown()  # release the log file before it goes
    leftovers = [p for p in output_dir.iterdir()
                 if p.name != ".hydra" and not (p.suffix == ".log" and p.stat().st_size < 4096)]
    if leftovers:
        return
    shutil.rmtree(output_dir, ignore_errors=True)
    parent, top = output_dir.parent.resolve(), top.resolve()
    while parent != top and top in parent.parents and not any(parent.iterdir()):
        parent.rmdir()
        parent = parent.parent


class SweepStop(Callback):
    """Stops a whole sweep on SIGINT or SIGTERM (a Hydra callback; conf/hydra/default.yaml).

    In the launching process, from the sweep's start to its end, a signal writes the sweep's
    stop file: the running jobs see it (or the signal itself), save a checkpoint and stop, and
    no job starts after it. When the launcher is done, the process exits with ``128 + signal``
    and one message: how many jobs are complete and the command that continues the sweep.
    """

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}
        self._stop: Path | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        self._stop = sweep_dir / STOP_FILE
        self._stop.unlink(missing_ok=True)  # from a sweep stopped before, now resumed
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: no graceful stop there
                pass

    def _handler(self, signum: int, _frame: Any) -> None:
        request_stop(self._stop, signal.Signals(signum).name)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        for sig, old in self._previous.items():
            signal.signal(sig, old)
        if self._stop is None or not self._stop.is_file():
            return
        name = self._stop.read_text().strip() or "SIGTERM"
        self._stop.unlink(missing_ok=True)
        sweep_dir = self._stop.parent
        done = sum(1 for p in sweep_dir.rglob("metrics.json")
                   if '"status": "complete"' in p.read_text(errors="replace"))
        message = (f"sweep stopped by {name}: complete jobs {done}; the running ones saved a "
                   f"checkpoint, and no job started after. Continue with:\n  "
                   f"{continue_command(sys.argv, {'hydra.sweep.dir': sweep_dir})}")
        log.error("%s", message)
        sys.stderr.write(message + "\n")
        sys.exit(128 + signal.Signals[name].value)


def request_stop(stop_file: Path | None, name: str) -> None:
    """Ask the sweep whose stop file this is to stop (a no-op outside a sweep)."""
    if stop_file is not None and not stop_file.is_file():
        stop_file.parent.mkdir(parents=True, exist_ok=True)
        stop_file.write_text(name)
