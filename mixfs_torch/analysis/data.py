"""A sweep's results as data: one row per observation, one column per variable.

    from mixfs_torch.analysis import load

    df = load("outputs/multirun/alpha")   # a sweep directory, a job directory, or a list of them

``load`` gives one row per (job, run, episode) of control jobs (``python -m
mixfs_torch.navigate|control``): ``job``, ``status``, ``seed``, ``run`` (the global run index,
``first_run`` + the run's place in its batch), ``episode`` (from 0), ``return``, ``length``,
``terminated``; and one row per (job, run, ``N_smp1``) of accuracy jobs (``python -m
mixfs_torch.accuracy``) with ``rms``. Beside them, in every row: the agent's and the task's
identity fields (``agent.planner``, ``agent.model``, ``agent.update_rule``,
``agent.reward_sources``, ``agent.kernels.*``, ``task.env``, ``task.map``, ...), a control
job's model errors per run (``model_errors.feature_rms``, ``model_errors.state_error``,
``model_errors.matrix_error``, ``model_errors.matrix_error_visited``: ``metrics.json``'s
``model_errors``, the same number on each of a run's rows; missing where the job has none),
every key that takes more than one value across the jobs under its dotted name (``alpha``, ``th1``,
``model.lambda_x``, and the groups and presets of the overrides: ``agent``, ``experiment``),
the job's provenance (``provenance.git.commit``, ``provenance.versions.torch``,
``provenance.started``, ``provenance.wall_s``, ...), and ``sweep``, ``path``, ``overrides``,
``reason``. A list or a dict is a cell as its JSON text.

Nothing vanishes. ``jobs`` gives one row per job with the same columns but the observations;
every job a sweep launched or would launch is there, read from Hydra's record of the sweep
(``multirun.yaml``: its overrides and the preset's sweeper parameters, expanded as Hydra's
basic sweeper expands them), with its ``status``:

- ``finished``: it did all its episodes (an accuracy job: all its samples);
- ``stopped``: it stopped early (a signal, a non-finite value) and saved the episodes done,
  which ``load`` holds (``reason`` says how many); ``resume=`` continues it;
- ``failed``: it was refused (a bad config value) or raised; ``reason`` is the line a sweep's
  job leaves in the sweep's ``failed.jsonl``;
- ``unfinished``: its folder has no ``metrics.json``: it is running, or ended without a word;
- ``not started``: the sweep never got to it.

A job without observations is one row of ``load`` with no run; a run the job itself dropped
(``on_nonfinite=drop``) is one row with ``status`` ``dropped`` and no episode. The tables count
finished jobs only (``df[df.status == "finished"]``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mixfs_torch.analysis import sweeps
from mixfs_torch.analysis.sweeps import (
    ACCURACY,
    AGENT_FIELDS,
    DELETED,
    NAVIGATION,
    RUN_KEYS,
    UNSET,
    SweepError,
)
from mixfs_torch.app import FAILED_FILE
from mixfs_torch.identity import label

log = logging.getLogger(__name__)

FINISHED, STOPPED, FAILED = "finished", "stopped", "failed"
UNFINISHED, NOT_STARTED, DROPPED = "unfinished", "not started", "dropped"
STATUSES = (FINISHED, STOPPED, FAILED, UNFINISHED, NOT_STARTED)
SWEEP_RECORD = "multirun.yaml"

OBSERVATIONS = {NAVIGATION: ["seed", "run", "episode", "return", "length", "terminated"],
                ACCURACY: ["seed", "run", "N_smp1", "rms"]}
INTEGERS = ("seed", "run", "episode", "length", "N_smp1")
#: the prefix of the model's errors per run (``metrics.json``'s ``model_errors``): a column
#: ``model_errors.feature_rms``, ``.state_error``, ``.matrix_error``, ``.matrix_error_visited``
MODEL_ERRORS = "model_errors"


# --- one job ----------------------------------------------------------------------------------

@dataclass(eq=False)  # a job is itself: two folders with equal records are two jobs
class Job:
    """One job of a sweep, found on disk or only planned by the sweep's record.

    ``id`` is its folder below the directory it was loaded from (``alpha=0.1/seed=0``), or for a
    job that never made one, the folder it would have had; ``overrides`` Hydra's task overrides
    of the job (``resume=`` left out); ``metrics`` its ``metrics.json`` (None where it has none).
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

    @property
    def file(self) -> Path:
        return (self.path if self.path is not None else self.sweep / self.id) / "metrics.json"

    @property
    def config(self) -> dict:
        return (self.metrics or {}).get("config") or {}

    @property
    def kind(self) -> str | None:
        if self.metrics is None:
            return None
        if "rms_runs" in self.metrics:
            return ACCURACY
        if "returns" in self.metrics:
            return NAVIGATION
        raise SweepError(f"{self.file}: neither 'rms_runs' (an accuracy job) nor 'returns' (a "
                         "control job) is in it")

    @property
    def identity(self) -> dict[str, Any]:
        """What the job ran, as ``metrics.json`` says it: a control job's ``agent`` (without
        ``kernels``, which says how it ran, not what), an accuracy job's ``model`` and
        ``update_rule``; empty for a job without metrics."""
        if self.metrics is None:
            return {}
        if self.kind == NAVIGATION:
            return {k: v for k, v in self.metrics["agent"].items() if k != "kernels"}
        return {"model": self.metrics["model"], "update_rule": self.metrics.get("update_rule")}

    @property
    def kernels(self) -> dict[str, Any]:
        if self.metrics is None:
            return {}
        where = self.metrics.get("agent") if self.kind == NAVIGATION else self.metrics
        return dict((where or {}).get("kernels") or {})

    @property
    def label(self) -> str:
        return label(self.identity)

    def value(self, key: str) -> Any:
        """The job's value of ``key``: an identity field (``agent.model``; an accuracy job's
        ``model`` is ``agent.model`` too), else the config's value (``alpha``,
        ``model.lambda_x``: what the job ran with, whichever way it was set), else its
        override's value (a group or a preset: ``agent=q0``, ``experiment=fig4``; for a job
        that never ran, every key it was given), else ``UNSET``."""
        if key.startswith("agent."):
            identity = self.identity
            if key.removeprefix("agent.") in identity:
                return identity[key.removeprefix("agent.")]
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
        for key in ("seed", "first_run"):
            if not isinstance(self.config.get(key), int):
                raise SweepError(f"{self.file}: no config.{key}, which says which runs the "
                                 "job holds")

    def fingerprint(self, keep: Iterable[str] = ()) -> str:
        """The config but the run keys (``RUN_KEYS``, less ``keep``) and the keys the identity
        already says, with the identity: equal for two jobs that ran the same agent on the same
        task, whichever runs they hold."""
        flat = _flatten(self.config, RUN_KEYS - {sweeps.top(k) for k in keep})
        for key in sweeps.IDENTITY_KEYS[self.kind]:
            flat.pop(key, None)
        return sweeps.freeze({"identity": self.identity, "config": flat})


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


def _without_resume(overrides: Iterable[str]) -> list[str]:
    return [str(o) for o in overrides if not str(o).lstrip("+~").startswith("resume=")]


def _position(path: Path, root: Path) -> tuple:
    return tuple((not part.isdigit(), int(part) if part.isdigit() else 0, part)
                 for part in path.relative_to(root).parts)


def _folders(root: Path) -> list[Path]:
    """The job folders under ``root``: every folder that holds a ``metrics.json`` or Hydra's
    ``.hydra/`` record, and every leaf folder (a job that left nothing else), at any depth."""
    if (root / "metrics.json").is_file() or (root / ".hydra").is_dir():
        return [root]
    found = []
    for sub in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: _position(p, root)):
        if any(part.startswith(".") for part in sub.relative_to(root).parts):
            continue
        inner = [c for c in sub.iterdir() if c.is_dir() and not c.name.startswith(".")]
        if (sub / "metrics.json").is_file() or (sub / ".hydra").is_dir() or not inner:
            if not any(sub.is_relative_to(f) for f in found):
                found.append(sub)
    return found


def _read_metrics(path: Path) -> dict | None:
    file = path / "metrics.json"
    if not file.is_file():
        return None
    try:
        metrics = json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise SweepError(f"{file}: not valid JSON ({e})") from None
    if not isinstance(metrics, dict):
        raise SweepError(f"{file}: not a JSON object")
    return metrics


def _recorded_overrides(path: Path, metrics: dict | None) -> list[str]:
    """A job folder's overrides: its ``metrics.json``'s, else Hydra's ``.hydra/overrides.yaml``."""
    raw = (metrics or {}).get("overrides")
    if raw is None and (path / ".hydra" / "overrides.yaml").is_file():
        from omegaconf import OmegaConf

        raw = list(OmegaConf.load(path / ".hydra" / "overrides.yaml"))
    if raw is None:
        return []
    if not isinstance(raw, list) or not all(isinstance(o, str) for o in raw):
        raise SweepError(f"{path / 'metrics.json'}: 'overrides' must be a list of strings "
                         f"(key=value), got {raw!r}")
    return _without_resume(raw)


def _stopped_reason(path: Path, metrics: dict) -> str:
    done = sorted({len(r) for r in metrics.get("returns") or []})
    episodes = (metrics.get("config") or {}).get("episodes")
    if not done:
        what = "with no run"
    else:
        what = "after " + (f"{done[0]}" if len(done) == 1 else f"{done[0]} to {done[-1]}")
        what += f" of {episodes} episodes" if isinstance(episodes, int) else " episodes"
    from mixfs_torch.app import override

    return (f"{metrics.get('status')} {what}; {override('resume', path)} continues it (or "
            "resume=auto with the sweep's command)")


def _found(path: Path, root: Path, label: str) -> Job:
    metrics = _read_metrics(path)
    overrides = _recorded_overrides(path, metrics)
    job = Job(id=label, sweep=root, overrides=overrides, status=FINISHED, path=path,
              metrics=metrics, parsed=_parsed(overrides, path / "metrics.json"))
    if metrics is not None:
        job.check()
        if job.kind == NAVIGATION and metrics.get("status", "complete") != "complete":
            job.status, job.reason = STOPPED, _stopped_reason(path, metrics)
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

    cfg = OmegaConf.load(record)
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
    return [_without_resume(job) for job in batch], cfg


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
        found[tuple(sorted(_without_resume(item.get("overrides") or [])))] = item
    return found


def read_root(root: Path) -> list[Job]:
    """Every job of the sweep (or job) directory ``root``, in the sweep's order: the jobs its
    record plans (each matched with its folder by its overrides, or with the line its failure
    left, or not started), then any other job folder below it."""
    if not root.is_dir():
        raise SweepError(f"{root}: not a directory")
    folders = _folders(root)
    single = folders == [root]
    jobs = [_found(path, root, path.name if single else path.relative_to(root).as_posix())
            for path in folders]
    failures = {} if single else _failures(root)
    by_overrides: dict[tuple[str, ...], list[Job]] = {}
    for job in jobs:
        by_overrides.setdefault(tuple(sorted(job.overrides)), []).append(job)
    ordered: list[Job] = []
    record = root / SWEEP_RECORD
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

    @property
    def frame(self) -> pd.DataFrame:
        """``load``'s frame of these jobs (made once)."""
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

    def finished(self) -> list[Job]:
        return [j for j in self.jobs if j.status == FINISHED]

    @property
    def swept(self) -> list[str]:
        keys: dict[str, None] = {}
        for job in self.jobs:
            for key in job.parsed:
                if sweeps.top(key) not in RUN_KEYS:
                    keys.setdefault(key)
        return [k for k in keys if len({sweeps.freeze(j.value(k)) for j in self.jobs}) > 1]

    def differing(self) -> list[str]:
        """The dotted config keys whose values are not the same in every job with a config,
        ``seed`` aside (it has a column of its own)."""
        flat = [_flatten(j.config, ()) for j in self.jobs if j.metrics is not None]
        if not flat:
            return []
        keys = list(dict.fromkeys(k for f in flat for k in f))
        return [k for k in keys if k != "seed" and
                len({sweeps.freeze(f.get(k, UNSET)) for f in flat}) > 1]


def read(paths: str | Path | Iterable[str | Path]) -> Sweep:
    """The jobs of the sweep (or job) directories ``paths``, each read once, their ids made
    unique by the directory's name where several are given."""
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


def job_frame(sweep: Sweep) -> pd.DataFrame:
    """One row per job: ``job``, ``status``, the keys that vary (``swept``, then the other
    config keys that differ), the identity fields, the task, the provenance, and ``reason``,
    ``sweep``, ``path``, ``overrides``, ``number`` (its place in its sweep)."""
    keys = list(dict.fromkeys([*sweep.swept, *sweep.differing()]))
    rows = []
    for job in sweep.jobs:
        row: dict[str, Any] = {"job": job.id, "status": job.status}
        row.update({k: _cell(job.value(k)) for k in keys})
        identity = job.identity
        row.update({f"agent.{k}": _cell(v) for k, v in identity.items()})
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
    frame = pd.DataFrame(rows)
    if "number" in frame:
        frame["number"] = frame["number"].astype("Int64")
    return frame


def _observations(job: Job) -> pd.DataFrame | None:
    """The job's rows of observations (``OBSERVATIONS``), None where it has none."""
    metrics = job.metrics
    if metrics is None:
        return None
    seed, first = job.config["seed"], job.config["first_run"]
    if job.kind == ACCURACY:
        rms = np.asarray(metrics["rms_runs"], dtype=np.float64)  # [R, N]
        n = np.asarray(metrics["n_samples"])
        if rms.ndim != 2 or rms.shape[1] != n.size:
            raise SweepError(f"{job.file}: rms_runs must be a list of runs, each with one RMS "
                             f"per n_samples ({n.size})")
        runs = first + _kept(job, len(rms))
        return pd.DataFrame({"seed": seed, "run": np.repeat(runs, n.size),
                             "N_smp1": np.tile(n, len(rms)), "rms": rms.reshape(-1)})
    returns = metrics["returns"]
    counts = np.array([len(r) for r in returns], dtype=np.int64)  # a stopped job's are ragged
    runs = first + _kept(job, len(returns))
    frame = pd.DataFrame({"seed": seed, "run": np.repeat(runs, counts),
                          "episode": _concatenate([np.arange(c) for c in counts], np.int64),
                          "return": _concatenate(returns, np.float64)})
    for key, column, dtype in (("lengths", "length", np.int64),
                               ("terminated", "terminated", bool)):
        if key in metrics and [len(r) for r in metrics[key]] == counts.tolist():
            frame[column] = _concatenate(metrics[key], dtype)
        else:  # a job that does not record it
            frame[column] = None
    # the model's errors, one number per run (metrics.json's model_errors), on each of its rows
    for key, values in (metrics.get("model_errors") or {}).items():
        if isinstance(values, list) and len(values) == len(returns):
            frame[f"{MODEL_ERRORS}.{key}"] = np.repeat(np.asarray(values, dtype=np.float64),
                                                       counts)
    return frame


def _concatenate(rows: Sequence, dtype: Any) -> np.ndarray:
    """Ragged rows, one after another."""
    parts = [np.asarray(r, dtype=dtype).reshape(-1) for r in rows]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)


def _kept(job: Job, rows: int) -> np.ndarray:
    kept = job.metrics.get("runs_kept")
    if kept is None:
        return np.arange(rows)
    if len(kept) != rows:
        raise SweepError(f"{job.file}: runs_kept names {len(kept)} runs but the job holds {rows}")
    return np.asarray(kept, dtype=np.int64)


def _dropped(job: Job) -> pd.DataFrame | None:
    """One row per run the job dropped itself (``on_nonfinite=drop``)."""
    dropped = (job.metrics or {}).get("dropped_runs") or []
    runs = [d.get("run") for d in dropped if isinstance(d, dict) and isinstance(d.get("run"), int)]
    if not runs:
        return None
    reasons = [f"non-finite {', '.join(d.get('tensors') or ['values'])} at step {d.get('step')}"
               for d in dropped if isinstance(d, dict) and isinstance(d.get("run"), int)]
    return pd.DataFrame({"seed": job.config["seed"],
                         "run": [job.config["first_run"] + r for r in runs],
                         "status": DROPPED, "reason": reasons})


def observation_frame(sweep: Sweep, jobs: pd.DataFrame | None = None) -> pd.DataFrame:
    """``load``'s frame of ``sweep``: each job's observations (or one row without any) with the
    job's columns (``job_frame``)."""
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


def load(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """The results of the sweep (or job) directories ``paths`` as one tidy frame: a row per
    (job, run, episode) of control jobs, per (job, run, N_smp1) of accuracy jobs, with every
    job's status, identity, varying keys and provenance beside (this module's docstring)."""
    return observation_frame(read(paths))


def jobs(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """One row per job of the sweep (or job) directories ``paths``: every job their sweeps
    launched or would launch, with its ``status`` and ``reason``, its overrides, the keys that
    vary, its identity and its provenance."""
    return job_frame(read(paths))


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
            if len({sweeps.freeze(f.get(k, "<unset>")) for f in flat}) > 1]

