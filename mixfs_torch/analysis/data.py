"""A sweep's jobs read from disk, whatever state they are in, and their results as data.

``mixfs_torch.analysis.load(path)`` (a sweep directory, a job directory, or a list of them)
gives one row per (job, run, episode) of control jobs (``python -m
mixfs_torch.navigate|control``): ``job``, ``status``, ``seed``, ``run`` (the global run index,
``first_run`` + the run's place in its batch), ``episode`` (from 0), ``return``, ``length``,
``terminated``; and one row per (job, run, ``N_smp1``) of accuracy jobs (``python -m
mixfs_torch.accuracy``) with ``rms``. Beside them, in every row: every key that takes more than
one value across the jobs that have it, under its dotted name (``alpha``, ``th1``,
``model.lambda_x``, and the groups and presets of the overrides: ``agent``, ``experiment``;
``differing_keys`` says which), the agent's ``label`` and the ``setting`` (the row of the tables
that holds the job: ``mixfs_torch.analysis.sweeps``), the identity fields (``agent.planner``,
``agent.model``, ``agent.update_rule``, ``agent.reward_sources``, and for each part built from a
``_target_`` its code: ``agent.model_class``, ``agent.model_source``, ``agent.model_file``,
``agent.planner_class``, ...; ``agent.kernels.*``), the task (``task.env``, ``task.map``, ...), a
control job's model errors per run (``model_errors.feature_rms``, ``model_errors.state_error``,
``model_errors.matrix_error``, ``model_errors.matrix_error_visited``: ``metrics.json``'s
``model_errors``, the same number on each of a run's rows; missing where the job has none), the
job's provenance (``provenance.git.commit``, ``provenance.versions.torch``, ``provenance.code.*``,
...), and ``reason``, ``sweep``, ``path``, ``overrides``, ``number``. A list or a dict is a cell
as its JSON text.

**What a job is** (``Job.identity``): a control job's ``agent`` record, an accuracy job's
``model`` and ``update_rule``, each with the class and source digest of every part built from a
``_target_`` (``mixfs_torch.identity``); None for a ``metrics.json`` written before those were
recorded, which is read as before. The folders of the code (``*_file``) say where it was, not
what it is: they are columns, never part of what tells two agents apart. Two jobs whose classes
or source digests differ are two agents, wherever their labels would agree; where two different
agents get the same label, both are labelled with their classes' import paths
(``identity.label(..., qualified=True)``), and where that is the same too (one class whose
source changed), the fields they differ in follow (``labels``).

**Nothing vanishes.** ``jobs`` gives one row per job with the same columns but the observations;
every job a sweep launched or would launch is there, read from Hydra's record of the sweep
(``multirun.yaml``: its overrides and the preset's sweeper parameters, expanded as Hydra's
basic sweeper expands them), with its ``status`` (``STATUSES``), in the words the jobs write:

- ``complete``: ``metrics.json``'s own status of a job that did all its episodes (an accuracy
  job, which writes its ``metrics.json`` only at the end, writes none: it is complete);
- ``stopped``: ``metrics.json``'s status begins with it (``stopped by SIGINT``, ``stopped:
  non-finite``): the job stopped early and saved the episodes done, which ``load`` holds
  (``reason`` has the job's own words and how many episodes); ``resume=`` continues it;
- ``failed``: the status of its line in the sweep's ``failed.jsonl``: it was refused (a bad
  config value) or raised; ``reason`` is that line's;
- ``unreadable``: a file of it cannot be read (a truncated or non-JSON ``metrics.json``, one
  without what the job ran, arrays of the wrong shape); ``reason`` names the file and what the
  parser said. The other jobs are read as usual.

and two words of the frame's own, for jobs that wrote nothing: ``unfinished`` (its folder has
no ``metrics.json``: it is running, or ended without a word) and ``not started`` (the sweep
never got to it). A run the job itself dropped (``on_nonfinite=drop``, ``metrics.json``'s
``dropped_runs``) is one row with ``status`` ``dropped`` and no episode; a job without
observations is one row with no run. The tables count complete jobs only
(``df[df.status == "complete"]``).

**The columns.** A key is a column where it takes more than one value among the jobs that have
it: a key that one part has and another lacks (Simple has no ``model.lambda_x``) is no column
unless it varies among the jobs that have it, and is empty where a job lacks it. A dotted key
that copies a top-level one (``planner.th2`` is ``${th2}``, ``model.lr`` is ``${alpha}``: the
same value in every job that has it) is left out beside it.

Nothing here imports pandas at import time (the jobs import the analysis package for their
value pictures): the frames import it when they are made.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mixfs_torch.app import FAILED_FILE, without_resume
from mixfs_torch.identity import FIELDS, PARTS, label, short

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)

ACCURACY = "accuracy"
NAVIGATION = "navigation"  # a control job's kind (python -m mixfs_torch.navigate or .control)
AGENT_FIELDS = ("planner", "model", "update_rule", "reward_sources")
#: the parts each kind of job builds from a ``_target_``, whose code its identity names
CODE_PARTS = {NAVIGATION: PARTS, ACCURACY: ("model",)}
#: the identity fields that say where a part's code was, not what it is
CODE_FILES = frozenset(f"{part}_file" for part in PARTS)

# keys in which the jobs of one setting may differ: they say which runs a job holds and how it
# ran, not what the agent is; never a grouping key unless asked for (--group-by)
RUN_KEYS = {"seed", "first_run", "runs", "device", "dtype", "threads", "hydra", "tensorboard",
            "per_run_curves", "log_every", "checkpoint_every", "guard_every", "resume",
            "resume_code", "progress_every", "progress_seconds", "keep_checkpoint"}
# the config keys the identity fields are read from: where two jobs' identities are equal these
# say nothing more (Q(0) has no reward sources whatever ``reward_sources`` says)
IDENTITY_KEYS = {NAVIGATION: ("planner._target_", "model._target_", "model.update_rule",
                              "reward_sources"),
                 ACCURACY: ("model._target_", "model.update_rule")}

# the statuses, in the jobs' own words (this module's docstring)
COMPLETE, STOPPED, FAILED, UNREADABLE = "complete", "stopped", "failed", "unreadable"
UNFINISHED, NOT_STARTED, DROPPED = "unfinished", "not started", "dropped"
STATUSES = (COMPLETE, STOPPED, FAILED, UNREADABLE, UNFINISHED, NOT_STARTED)
SWEEP_RECORD = "multirun.yaml"

OBSERVATIONS = {NAVIGATION: ["seed", "run", "episode", "return", "length", "terminated"],
                ACCURACY: ["seed", "run", "N_smp1", "rms"]}
INTEGERS = ("seed", "run", "episode", "length", "N_smp1")
#: the prefix of the model's errors per run (``metrics.json``'s ``model_errors``): a column
#: ``model_errors.feature_rms``, ``.state_error``, ``.matrix_error``, ``.matrix_error_visited``
MODEL_ERRORS = "model_errors"
#: the columns every job has, whatever it holds
JOB_COLUMNS = ("job", "status", "label", "setting")
WHERE_COLUMNS = ("reason", "sweep", "path", "overrides", "number")


class SweepError(ValueError):
    """Jobs that the analysis cannot read or use; the message says which file and why."""


class _Marker:
    """A value no job wrote: shown as its text."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


UNSET = _Marker("(unset)")  # a key the job has no value for
DELETED = _Marker("(deleted)")  # a key the job deleted (``~key``)


def top(key: str) -> str:
    """The first part of a key: ``hydra`` of ``hydra/launcher`` and of ``hydra.job.name``."""
    return re.split(r"[./@]", key, maxsplit=1)[0]


def freeze(value: Any) -> str:
    """A value as a hashable, comparable key (lists and dicts included)."""
    return json.dumps(value, sort_keys=True, default=repr)


# --- one job ----------------------------------------------------------------------------------

@dataclass(eq=False)  # a job is itself: two folders with equal records are two jobs
class Job:
    """One job of a sweep, found on disk or only planned by the sweep's record.

    ``id`` is its folder below the directory it was loaded from (``alpha=0.1/seed=0``), or for a
    job that never made one, the folder it would have had; ``overrides`` Hydra's task overrides
    of the job (``resume=`` left out); ``metrics`` its ``metrics.json`` (None where it has none,
    or where a file of it cannot be read: ``unreadable``); ``kind`` ``NAVIGATION`` or
    ``ACCURACY`` (None without metrics); ``arrays`` its observations, checked as it was read
    (``OBSERVATIONS``' columns, and the model's errors per row).
    """

    id: str
    sweep: Path
    overrides: list[str]
    status: str
    reason: str = ""
    path: Path | None = None
    number: int | None = None
    metrics: dict | None = None
    parsed: dict[str, tuple[str, Any]] = field(default_factory=dict)  # key -> (op, value)
    kind: str | None = None
    arrays: dict[str, np.ndarray] | None = None

    @property
    def file(self) -> Path:
        return (self.path if self.path is not None else self.sweep / self.id) / "metrics.json"

    @property
    def config(self) -> dict:
        return (self.metrics or {}).get("config") or {}

    @property
    def record(self) -> dict[str, Any]:
        """The identity as ``metrics.json`` writes it (a control job's ``agent`` without
        ``kernels``; an accuracy job's ``model``, ``update_rule`` and its model's code), every
        part's ``<part>_class``, ``_source`` and ``_file`` None where the file predates them;
        empty for a job without metrics."""
        if self.metrics is None:
            return {}
        if self.kind == NAVIGATION:
            found = {k: v for k, v in self.metrics["agent"].items() if k != "kernels"}
        else:
            found = {"model": self.metrics["model"], "update_rule": self.metrics.get("update_rule")}
            found.update({f"model_{name}": self.metrics.get(f"model_{name}") for name in FIELDS})
        for part in CODE_PARTS[self.kind]:
            for name in FIELDS:
                found.setdefault(f"{part}_{name}", None)
        return found

    @property
    def identity(self) -> dict[str, Any]:
        """What the job ran: ``record`` without the code's files (``CODE_FILES``), which say
        where the code was, not what it is."""
        return {k: v for k, v in self.record.items() if k not in CODE_FILES}

    @property
    def kernels(self) -> dict[str, Any]:
        if self.metrics is None:
            return {}
        where = self.metrics.get("agent") if self.kind == NAVIGATION else self.metrics
        return dict((where or {}).get("kernels") or {})

    def value(self, key: str) -> Any:
        """The job's value of ``key``: an identity field (``agent.model``, ``agent.model_class``;
        an accuracy job's ``model`` is ``agent.model`` too), else the config's value (``alpha``,
        ``model.lambda_x``: what the job ran with, whichever way it was set), else its
        override's value (a group or a preset: ``agent=q0``, ``experiment=fig4``; for a job
        that never ran, every key it was given), else ``UNSET``."""
        if key.startswith("agent."):
            record = self.record
            if key.removeprefix("agent.") in record:
                return record[key.removeprefix("agent.")]
        found = _lookup(self.config, key)
        if found is not UNSET and not isinstance(found, dict):
            return found
        if key in self.parsed:
            op, value = self.parsed[key]
            return DELETED if op == "~" else value
        return UNSET

    def check(self) -> None:
        """Fail, naming the file, where a job with metrics does not say what it ran or which
        runs it holds."""
        if self.kind == NAVIGATION:
            agent = self.metrics.get("agent")
            if not isinstance(agent, dict) or any(f not in agent for f in AGENT_FIELDS):
                raise SweepError(f"{self.file}: no 'agent' with {', '.join(AGENT_FIELDS)} (what "
                                 "the job ran); a metrics.json of an older version: run the job "
                                 "again")
        elif not isinstance(self.metrics.get("model"), str):
            raise SweepError(f"{self.file}: no 'model' (what the accuracy job learned); a "
                             "metrics.json of an older version: run the job again")
        if not isinstance(self.metrics.get("config", {}), dict):
            raise SweepError(f"{self.file}: 'config' is not a JSON object")
        for key in ("seed", "first_run"):
            if not isinstance(self.config.get(key), int):
                raise SweepError(f"{self.file}: no config.{key}, which says which runs the "
                                 "job holds")

    def fingerprint(self, keep: Iterable[str] = ()) -> str:
        """The config but the run keys (``RUN_KEYS``, less ``keep``) and the keys the identity
        already says, with the identity: equal for two jobs that ran the same agent on the same
        task, whichever runs they hold."""
        flat = _flatten(self.config, RUN_KEYS - {top(k) for k in keep})
        for key in IDENTITY_KEYS[self.kind]:
            flat.pop(key, None)
        return freeze({"identity": self.identity, "config": flat})


def _kind(metrics: dict, file: Path) -> str:
    if "rms_runs" in metrics:
        return ACCURACY
    if "returns" in metrics:
        return NAVIGATION
    raise SweepError(f"{file}: neither 'rms_runs' (an accuracy job) nor 'returns' (a control "
                     "job) is in it")


# --- a job's observations, checked as it is read ------------------------------------------------

def _numbers(value: Any, dtype: Any, what: str, file: Path) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise SweepError(f"{file}: {what} cannot be read as numbers ({e})") from None


def _rows(rows: Any, dtype: Any, what: str, file: Path) -> list[np.ndarray]:
    """``metrics[what]``, a list of runs, each a list of numbers (a stopped job's are ragged)."""
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        raise SweepError(f"{file}: {what} must be a list of runs, each a list of numbers")
    return [_numbers(r, dtype, what, file).reshape(-1) for r in rows]


def _concatenate(rows: Sequence[np.ndarray], dtype: Any) -> np.ndarray:
    """Ragged rows, one after another."""
    return np.concatenate(rows) if rows else np.zeros(0, dtype=dtype)


def _kept(job: Job, rows: int) -> np.ndarray:
    kept = job.metrics.get("runs_kept")
    if kept is None:
        return np.arange(rows)
    kept = _numbers(kept, np.int64, "runs_kept", job.file).reshape(-1)
    if len(kept) != rows:
        raise SweepError(f"{job.file}: runs_kept names {len(kept)} runs but the job holds {rows}")
    return kept


def _arrays(job: Job) -> dict[str, np.ndarray]:
    """The job's observations as columns (``OBSERVATIONS``, and ``model_errors.*`` per row);
    fails, naming the file, where its arrays do not fit together."""
    metrics, file = job.metrics, job.file
    seed, first = job.config["seed"], job.config["first_run"]
    if job.kind == ACCURACY:
        rms = _numbers(metrics["rms_runs"], np.float64, "rms_runs", file)  # [R, N]
        n = _numbers(metrics.get("n_samples"), np.int64, "n_samples", file).reshape(-1)
        if rms.ndim != 2 or rms.shape[1] != n.size:
            raise SweepError(f"{file}: rms_runs must be a list of runs, each with one RMS per "
                             f"n_samples ({n.size})")
        runs = first + _kept(job, len(rms))
        return {"seed": np.full(rms.size, seed, dtype=np.int64), "run": np.repeat(runs, n.size),
                "N_smp1": np.tile(n, len(rms)), "rms": rms.reshape(-1)}
    returns = _rows(metrics["returns"], np.float64, "returns", file)
    counts = np.array([len(r) for r in returns], dtype=np.int64)
    if job.status == COMPLETE and len(set(counts.tolist())) > 1:
        raise SweepError(f"{file}: its runs' returns are ragged ({counts.min()} to "
                         f"{counts.max()} episodes) though the job is complete")
    runs = first + _kept(job, len(returns))
    found = {"seed": np.full(int(counts.sum()), seed, dtype=np.int64),
             "run": np.repeat(runs, counts),
             "episode": _concatenate([np.arange(c) for c in counts], np.int64),
             "return": _concatenate(returns, np.float64)}
    for key, column, dtype in (("lengths", "length", np.int64),
                               ("terminated", "terminated", bool)):
        rows = metrics.get(key)
        if isinstance(rows, list) and [len(r) if isinstance(r, list) else -1
                                       for r in rows] == counts.tolist():
            found[column] = _concatenate(_rows(rows, dtype, key, file), dtype)
    # the model's errors, one number per run (metrics.json's model_errors), on each of its rows
    errors = metrics.get("model_errors") or {}
    for key, values in (errors.items() if isinstance(errors, dict) else ()):
        if isinstance(values, list) and len(values) == len(returns):
            per_run = _numbers([np.nan if v is None else v for v in values], np.float64,
                               f"model_errors.{key}", file)
            found[f"{MODEL_ERRORS}.{key}"] = np.repeat(per_run, counts)
    return found


# --- reading a sweep --------------------------------------------------------------------------

class _Overrides:
    """Hydra's parser of overrides, made once (it is slow to make)."""

    parser = None

    @classmethod
    def parse(cls, texts: Sequence[str], where: Path | str) -> list:
        from hydra.core.override_parser.overrides_parser import OverridesParser
        from hydra.errors import HydraException

        if cls.parser is None:
            cls.parser = OverridesParser.create()
        try:
            return cls.parser.parse_overrides(list(texts))
        except HydraException as e:
            raise SweepError(f"{where}: its overrides cannot be read: {e}") from None


def _op(override) -> str:
    return ("~" if override.is_delete() else "++" if override.is_force_add()
            else "+" if override.is_add() else "")


def _parsed(overrides: Sequence[str], where: Path | str) -> dict[str, tuple[str, Any]]:
    found = {}
    for o in _Overrides.parse(overrides, where):
        found[o.key_or_group] = (_op(o), None if o.is_delete() else o.value())
    return found


def _position(path: Path, root: Path) -> tuple:
    return tuple((not part.isdigit(), int(part) if part.isdigit() else 0, part)
                 for part in path.relative_to(root).parts)


def _is_job(path: Path) -> bool:
    """Whether ``path`` is a job's folder by what it holds: a ``metrics.json`` or Hydra's
    ``.hydra/`` record."""
    return (path / "metrics.json").is_file() or (path / ".hydra").is_dir()


def _folders(root: Path) -> list[Path]:
    """The job folders under ``root``: every folder that holds a ``metrics.json`` or Hydra's
    ``.hydra/`` record, and every leaf folder (a job that left nothing else), at any depth."""
    if _is_job(root):
        return [root]
    found = []
    for sub in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: _position(p, root)):
        if any(part.startswith(".") for part in sub.relative_to(root).parts):
            continue
        inner = [c for c in sub.iterdir() if c.is_dir() and not c.name.startswith(".")]
        if _is_job(sub) or not inner:
            if not any(sub.is_relative_to(f) for f in found):
                found.append(sub)
    return found


def _read_metrics(path: Path) -> dict | None:
    file = path / "metrics.json"
    if not file.is_file():
        return None
    try:
        metrics = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SweepError(f"{file}: not valid JSON ({e})") from None
    except OSError as e:
        raise SweepError(f"{file}: cannot be read ({e})") from None
    if not isinstance(metrics, dict):
        raise SweepError(f"{file}: not a JSON object")
    return metrics


def _recorded_overrides(path: Path, metrics: dict | None) -> list[str]:
    """A job folder's overrides: its ``metrics.json``'s, else Hydra's ``.hydra/overrides.yaml``."""
    raw = (metrics or {}).get("overrides")
    record = path / ".hydra" / "overrides.yaml"
    if raw is None and record.is_file():
        from omegaconf import OmegaConf

        try:
            raw = OmegaConf.to_container(OmegaConf.load(record))
        except Exception as e:  # noqa: BLE001  (any parser's error: the file is named)
            raise SweepError(f"{record}: cannot be read ({e})") from None
        where = record
    else:
        where = path / "metrics.json"
    if raw is None:
        return []
    if not isinstance(raw, list) or not all(isinstance(o, str) for o in raw):
        raise SweepError(f"{where}: 'overrides' must be a list of strings (key=value), got "
                         f"{raw!r}")
    return without_resume(raw)


def _stopped_reason(path: Path, metrics: dict) -> str:
    done = sorted({len(r) for r in metrics.get("returns") or [] if isinstance(r, list)})
    episodes = (metrics.get("config") or {}).get("episodes")
    if not done:
        what = "with no run"
    else:
        what = "after " + (f"{done[0]}" if len(done) == 1 else f"{done[0]} to {done[-1]}")
        what += f" of {episodes} episodes" if isinstance(episodes, int) else " episodes"
    from mixfs_torch.app import override

    return (f"{metrics.get('status')} {what}; {override('resume', path)} continues it (or "
            "resume=auto with the sweep's command)")


def _found(path: Path, root: Path, name: str) -> Job:
    """The job in the folder ``path``, with its status; ``unreadable`` (and no metrics) where a
    file of it cannot be read."""
    job = Job(id=name, sweep=root, overrides=[], status=COMPLETE, path=path)
    try:
        metrics = _read_metrics(path)
    except SweepError as e:
        job.status, job.reason, metrics = UNREADABLE, str(e), None
    try:
        job.overrides = _recorded_overrides(path, metrics)
        job.parsed = _parsed(job.overrides, path / "metrics.json")
    except SweepError as e:
        job.overrides, job.parsed = [], {}
        if job.status != UNREADABLE:
            job.status, job.reason = UNREADABLE, str(e)
    if job.status == UNREADABLE:
        return job
    if metrics is not None:
        status = metrics.get("status", COMPLETE)
        if status != COMPLETE:
            job.status, job.reason = STOPPED, _stopped_reason(path, metrics)
        job.metrics = metrics
        try:
            job.kind = _kind(metrics, job.file)
            job.check()
            job.arrays = _arrays(job)
        except SweepError as e:
            job.metrics, job.kind, job.arrays = None, None, None
            job.status, job.reason = UNREADABLE, str(e)
    elif (path / "checkpoint.pt").is_file():
        from mixfs_torch.app import override

        job.status = STOPPED
        job.reason = (f"no metrics.json but a checkpoint.pt: stopped without a word (killed?); "
                      f"{override('resume', path)} continues it")
    else:
        job.status = UNFINISHED
        job.reason = "no metrics.json: the job failed or has not finished (see its log)"
    return job


def _job_number(path: Path) -> int | None:
    """The job's number in its sweep, from Hydra's record in its folder."""
    from omegaconf import OmegaConf

    if not (path / ".hydra" / "hydra.yaml").is_file():
        return None
    try:
        num = OmegaConf.select(OmegaConf.load(path / ".hydra" / "hydra.yaml"), "hydra.job.num")
    except Exception:  # noqa: BLE001  (a record that cannot be read names no number)
        return None
    return num if isinstance(num, int) else None


def planned(record: Path) -> tuple[list[list[str]], Any]:
    """Every job the sweep of ``record`` (its ``multirun.yaml``) launched or would launch, as
    Hydra's basic sweeper makes them: the preset's sweeper parameters, then the sweep's own
    overrides, each sweep expanded, in their product's order (the jobs' numbers); and the
    record's config. ``resume=`` is left out."""
    from omegaconf import OmegaConf

    from mixfs_torch.preflight import BASIC_SWEEPER, points, sweep_overrides

    try:
        cfg = OmegaConf.load(record)
    except Exception as e:  # noqa: BLE001  (any parser's error: the file is named)
        raise SweepError(f"{record}: cannot be read ({e})") from None
    sweeper = OmegaConf.select(cfg, "hydra.sweeper._target_") or ""
    if not sweeper.endswith(BASIC_SWEEPER):
        log.warning("%s: the sweeper is %s, not Hydra's basic sweeper: its jobs are the folders "
                    "found, and jobs it did not start are not known", record, sweeper)
        return [], cfg
    parsed = _Overrides.parse(sweep_overrides(cfg), record)
    try:
        batch = points(parsed)
    except Exception as e:  # noqa: BLE001  (a sweep the basic sweeper cannot expand)
        raise SweepError(f"{record}: its sweep cannot be expanded: {e}") from None
    return [without_resume(job) for job in batch], cfg


def _planned_folder(cfg: Any, overrides: list[str], number: int) -> str | None:
    """The folder, below the sweep's, that Hydra gives the job of ``overrides``: the record's
    ``hydra.sweep.subdir`` with the job's override_dirname, number and top-level values."""
    from omegaconf import OmegaConf

    from mixfs_torch.preflight import override_dirname

    try:
        job_cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
        dirname = job_cfg.hydra.job.config.override_dirname
        parsed = _Overrides.parse(overrides, "the sweep's record")
        job_cfg.hydra.job.override_dirname = override_dirname(
            parsed, list(dirname.exclude_keys), dirname.item_sep, dirname.kv_sep)
        job_cfg.hydra.job.num = number
        for o in parsed:
            if not o.is_hydra_override() and not o.is_delete() and \
                    OmegaConf.select(job_cfg, o.key_or_group) is not None and \
                    not OmegaConf.is_config(OmegaConf.select(job_cfg, o.key_or_group)):
                OmegaConf.update(job_cfg, o.key_or_group, o.value())
        return str(Path(str(OmegaConf.select(job_cfg, "hydra.sweep.subdir"))))
    except Exception:  # noqa: BLE001  (a subdir with interpolations this cannot resolve)
        return None


def _failures(root: Path) -> dict[tuple[str, ...], dict]:
    """The last line ``failed.jsonl`` holds for each job (by its sorted overrides)."""
    file = root / FAILED_FILE
    found: dict[tuple[str, ...], dict] = {}
    if not file.is_file():
        return found
    for number, line in enumerate(file.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            log.warning("%s, line %d: not a JSON object; skipped", file, number)
            continue
        if isinstance(item, dict) and isinstance(item.get("overrides") or [], list):
            found[tuple(sorted(without_resume(item.get("overrides") or [])))] = item
        else:
            log.warning("%s, line %d: not a job's line (no list of overrides); skipped", file,
                        number)
    return found


def read_root(root: Path) -> list[Job]:
    """Every job of the sweep (or job) directory ``root``, in the sweep's order: the jobs its
    record plans (each matched with its folder by its overrides, or with the line its failure
    left, or not started), then any other job folder below it. A directory that holds no job
    (no ``metrics.json``, ``.hydra/``, sweep record or ``failed.jsonl`` in it or below it)
    has none, whatever folders it holds."""
    if not root.is_dir():
        raise SweepError(f"{root}: not a directory")
    folders = _folders(root)
    single = folders == [root]
    record = root / SWEEP_RECORD
    if not single and not record.is_file() and not (root / FAILED_FILE).is_file() and \
            not any(_is_job(f) for f in folders):
        return []  # folders, but none of them a job's
    jobs = [_found(path, root, path.name if single else path.relative_to(root).as_posix())
            for path in folders]
    failures = {} if single else _failures(root)
    by_overrides: dict[tuple[str, ...], list[Job]] = {}
    for job in jobs:
        by_overrides.setdefault(tuple(sorted(job.overrides)), []).append(job)
    ordered: list[Job] = []
    if not single and record.is_file():
        plan, cfg = planned(record)
        for number, overrides in enumerate(plan):
            key = tuple(sorted(overrides))
            here = [j for j in by_overrides.get(key, []) if j not in ordered]
            if here:
                for job in here:
                    job.number = number
                ordered += here
                continue
            folder = _planned_folder(cfg, overrides, number) or " ".join(overrides)
            job = Job(id=folder, sweep=root, overrides=overrides, status=NOT_STARTED,
                      number=number, parsed=_parsed(overrides, record))
            if key in failures:
                job.status = FAILED
                job.reason = str(failures[key].get("reason") or "failed, without a reason")
            ordered.append(job)
    for job in jobs:
        if job not in ordered:  # a folder the record does not plan (or there is no record)
            job.number = None if single or job.path is None else _job_number(job.path)
            ordered.append(job)
    for job in ordered:
        key = tuple(sorted(job.overrides))
        if job.status == UNFINISHED and key in failures:
            job.status = FAILED
            job.reason = str(failures[key].get("reason") or "failed, without a reason")
    return ordered


@dataclass
class Sweep:
    """The jobs of one or more sweep (or job) directories, and the keys their sweep varies.

    ``swept``: the keys of the jobs' overrides (a sweep's record included) whose value is not
    the same in every job, the run keys (``RUN_KEYS``: seed, first_run, runs, device, ...)
    excepted: the default grouping of the tables. ``kind``: the kind of the jobs that have
    metrics (``NAVIGATION``: control jobs, or ``ACCURACY``), None where none has.
    """

    jobs: list[Job]
    roots: list[Path]
    _frame: Any = field(default=None, repr=False)
    _labels: Any = field(default=None, repr=False)

    @property
    def frame(self) -> pd.DataFrame:
        """``observation_frame`` of these jobs (made once), without their settings: what the
        settings' rows are taken from."""
        if self._frame is None:
            self._frame = observation_frame(self)
        return self._frame

    @property
    def kind(self) -> str | None:
        kinds = {j.kind for j in self.jobs if j.metrics is not None}
        if len(kinds) > 1:
            per_kind = {k: [j.id for j in self.jobs if j.kind == k] for k in sorted(kinds)}
            raise SweepError("accuracy and control jobs are mixed: " + "; ".join(
                f"{'navigation' if k == NAVIGATION else k}: {', '.join(p)}"
                for k, p in per_kind.items()))
        return next(iter(kinds), None)

    def complete(self) -> list[Job]:
        """The jobs that did all their episodes (all their samples): what the tables hold."""
        return [j for j in self.jobs if j.status == COMPLETE]

    def label(self, identity: Mapping[str, Any]) -> str:
        """An identity's label among the identities of every job here (``labels``)."""
        if self._labels is None:
            self._labels = labels(j.identity for j in self.jobs if j.metrics is not None)
        return self._labels.get(freeze(dict(identity))) or label(identity)

    @property
    def swept(self) -> list[str]:
        keys: dict[str, None] = {}
        for job in self.jobs:
            for key in job.parsed:
                if top(key) not in RUN_KEYS:
                    keys.setdefault(key)
        return [k for k in keys if len({freeze(j.value(k)) for j in self.jobs}) > 1]

    def differing(self) -> list[str]:
        """The dotted config keys that take more than one value among the jobs that have them,
        ``seed`` aside (it has a column of its own), less the copies of a top-level key (the
        module's docstring)."""
        flat = [_flatten(j.config, ()) for j in self.jobs if j.metrics is not None]
        keys = list(dict.fromkeys(k for f in flat for k in f))
        values = {k: [freeze(f[k]) if k in f else None for f in flat] for k in keys}
        varying = [k for k in keys if k != "seed" and len(set(values[k]) - {None}) > 1]
        tops = [k for k in varying if "." not in k]

        def copies(key: str, of: str) -> bool:
            return all(v is None or v == w for v, w in zip(values[key], values[of], strict=True))

        return [k for k in varying if "." not in k or not any(copies(k, t) for t in tops)]


def read(paths: str | Path | Iterable[str | Path]) -> Sweep:
    """The jobs of the sweep (or job) directories ``paths``, each read once, their ids made
    unique by the directory's name where several are given. A job whose files cannot be read is
    ``unreadable``, the others read as usual; a directory without any job gives none."""
    roots = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not roots:
        raise SweepError("no directory given")
    found, seen = [], set()
    for root in roots:
        for job in read_root(root):
            if job.path is not None:
                if job.path.resolve() in seen:
                    log.warning("%s: given twice, read once", job.path)
                    continue
                seen.add(job.path.resolve())
            if len(roots) > 1:
                job.id = f"{root.name}/{job.id}" if job.path != root else job.id
            found.append(job)
    sweep = Sweep(found, roots)
    sweep.kind  # noqa: B018  (fails here where the kinds are mixed)
    return sweep


# --- labels -------------------------------------------------------------------------------------

def _field_text(name: str, value: Any) -> str:
    if name.endswith("_source") and isinstance(value, str):
        return short(value)
    return value if isinstance(value, str) else json.dumps(value)


def labels(identities: Iterable[Mapping[str, Any]]) -> dict[str, str]:
    """Each distinct identity's label among ``identities``, by ``freeze(identity)``:
    ``identity.label``; where two different identities get the same label, each its qualified
    label (``Dyna-MG(my_models.ClipMixFS)``); where those are the same too (one class whose
    source changed; a class unknown to an older ``metrics.json``), each followed by the fields
    they differ in (``Dyna-MG(my_models.ClipMixFS), agent.model_source=1f0c2a9d4e3b``: a
    source digest by its first 12 hex digits)."""
    distinct = {freeze(dict(i)): dict(i) for i in identities}
    plain = {key: label(i) for key, i in distinct.items()}
    found = {}
    for key, identity in distinct.items():
        same = [k for k in distinct if plain[k] == plain[key]]
        if len(same) == 1:
            found[key] = plain[key]
            continue
        name = label(identity, qualified=True)
        twins = [k for k in same if label(distinct[k], qualified=True) == name]
        if len(twins) > 1:
            apart = [f for f in identity
                     if len({freeze(distinct[k].get(f)) for k in twins}) > 1]
            name += "".join(f", agent.{f}={_field_text(f, identity.get(f))}" for f in apart)
        found[key] = name
    return found


# --- the frames -------------------------------------------------------------------------------

def _cell(value: Any) -> Any:
    """A value as a frame's cell: a scalar as it is, a list or a dict as its JSON, no value as
    missing."""
    if value is UNSET:
        return None
    if value is DELETED:
        return "(deleted)"
    if isinstance(value, list | dict | tuple):
        return json.dumps(value)
    return value


def _flat_dict(prefix: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        return {prefix: _cell(value)}
    found = {}
    for k, v in value.items():
        found.update(_flat_dict(f"{prefix}.{k}", v))
    return found


def differing_keys(sweep: Sweep) -> list[str]:
    """The keys that are the frame's columns of values: the keys the sweep varies
    (``Sweep.swept``), then the config keys that take more than one value
    (``Sweep.differing``)."""
    return list(dict.fromkeys([*sweep.swept, *sweep.differing()]))


def job_frame(sweep: Sweep, settings: Mapping[str, str] | None = None) -> pd.DataFrame:
    """One row per job: ``job``, ``status``, the keys that vary (``differing_keys``), its
    ``label`` (``Sweep.label``) and ``setting`` (``settings``: the label of the tables' row
    that holds it, by job id; None for a job in none), the identity fields, the task, the
    provenance, and ``reason``, ``sweep``, ``path``, ``overrides``, ``number`` (its place in its
    sweep)."""
    import pandas as pd

    keys = differing_keys(sweep)
    settings = settings or {}
    rows = []
    for job in sweep.jobs:
        row: dict[str, Any] = {"job": job.id, "status": job.status}
        row.update({k: _cell(job.value(k)) for k in keys})
        row.update(label=sweep.label(job.identity) if job.metrics is not None else None,
                   setting=settings.get(job.id))
        row.update({f"agent.{k}": _cell(v) for k, v in job.record.items()})
        row.update({f"agent.kernels.{k}": _cell(v) for k, v in job.kernels.items()})
        task = (job.metrics or {}).get("task")
        if isinstance(task, dict):
            row.update({f"task.{k}": _cell(v) for k, v in task.items()})
        provenance = (job.metrics or {}).get("provenance")
        if isinstance(provenance, dict):
            row.update(_flat_dict("provenance", provenance))
        row.update({"reason": job.reason, "sweep": str(job.sweep),
                    "path": None if job.path is None else str(job.path),
                    "overrides": " ".join(job.overrides), "number": job.number})
        rows.append(row)
    frame = pd.DataFrame(rows, columns=None if rows else [*JOB_COLUMNS, *WHERE_COLUMNS])
    frame["number"] = frame["number"].astype("Int64")
    return frame


def _observations(job: Job) -> pd.DataFrame | None:
    """The job's rows of observations (``Job.arrays``), None where it has none."""
    import pandas as pd

    return None if job.arrays is None else pd.DataFrame(job.arrays)


def _dropped(job: Job) -> pd.DataFrame | None:
    """One row per run the job dropped itself (``on_nonfinite=drop``)."""
    import pandas as pd

    dropped = (job.metrics or {}).get("dropped_runs") or []
    dropped = [d for d in dropped if isinstance(d, dict) and isinstance(d.get("run"), int)]
    if not dropped:
        return None
    reasons = [f"non-finite {', '.join(d.get('tensors') or ['values'])} at step {d.get('step')}"
               for d in dropped]
    return pd.DataFrame({"seed": job.config["seed"],
                         "run": [job.config["first_run"] + d["run"] for d in dropped],
                         "status": DROPPED, "reason": reasons})


def observation_frame(sweep: Sweep, jobs: pd.DataFrame | None = None) -> pd.DataFrame:
    """The frame of ``sweep``'s observations: each job's (or one row without any) with the job's
    columns (``job_frame``, or ``jobs``); ``mixfs_torch.analysis.load``'s but the ``setting``,
    which the grouping adds (``sweeps.observations``)."""
    import pandas as pd

    jobs = job_frame(sweep) if jobs is None else jobs
    kind = sweep.kind or NAVIGATION
    parts, dropped = [], []
    for job in sweep.jobs:
        part = _observations(job)
        if part is not None and len(part):
            parts.append(part.assign(job=job.id))
        extra = _dropped(job)
        if extra is not None:
            dropped.append(extra.assign(job=job.id))
    columns = OBSERVATIONS[kind]
    obs = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["job", *columns])
    frame = jobs.merge(obs, on="job", how="left")
    if dropped:
        extra = pd.concat(dropped, ignore_index=True)
        extra = jobs.drop(columns=["status", "reason"]).merge(extra, on="job", how="right")
        frame = pd.concat([frame, extra], ignore_index=True)
    for column in columns:
        if column not in frame:
            frame[column] = None
    order = pd.Categorical(frame["job"], categories=list(dict.fromkeys(jobs["job"])),
                           ordered=True)
    sort = ["_order", *(c for c in ("seed", "run", "episode", "N_smp1") if c in columns)]
    frame = (frame.assign(_order=order).sort_values(sort, kind="stable", na_position="last")
             .drop(columns="_order").reset_index(drop=True))
    for column in columns:
        if column in INTEGERS:
            frame[column] = frame[column].astype("Int64")
        elif column == "terminated":
            frame[column] = frame[column].astype("boolean")
        else:
            frame[column] = frame[column].astype("float64")
    front = ["job", "status", *columns]
    return frame[[*front, *(c for c in frame.columns if c not in front)]]


# --- helpers shared with the tables -----------------------------------------------------------

def _lookup(config: dict, key: str) -> Any:
    """``config``'s value at the dotted ``key``, or ``UNSET``."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return UNSET
        node = node[part]
    return node


def _flatten(config: dict, skip: Iterable[str] = RUN_KEYS, prefix: str = "") -> dict:
    flat = {}
    skip = set(skip)
    for key, value in config.items():
        if key in skip:
            continue
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, skip, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def config_differences(jobs: Sequence[Job]) -> list[str]:
    """The dotted config keys whose values are not the same in all ``jobs``, the run keys
    (``RUN_KEYS``) excepted."""
    flat = [_flatten(j.config) for j in jobs]
    keys = sorted(set().union(*flat))
    return [k for k in keys
            if len({freeze(f.get(k, "<unset>")) for f in flat}) > 1]
