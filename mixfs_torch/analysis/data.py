"""A sweep's jobs read from disk, whatever state they are in, and their results as frames.

``load``'s frame has a row per (job, run, episode) of control jobs (``seed``, ``run``:
``first_run`` + its place in the batch, ``episode``, ``return``, ``length``, ``terminated``) or
per (job, run, ``N_smp1``) of accuracy jobs (``rms``), ``jobs``' a row per job, beside: every key
that takes more than one value among the jobs that have it (empty where a job lacks it; a
dotted key that copies a top-level one, ``model.lr`` = ``${alpha}``, left out), ``label``,
``setting``, the identity fields (``agent.model_class``, ``agent.model_source``, ...), ``task.*``,
``model_errors.*`` per run, ``provenance.*``, ``reason``, ``sweep``, ``path``, ``overrides`` and
``number``; a list or a dict as its JSON text. Two classes, or two sources of one, are two
agents (``Job.identity``), labelled apart where their labels would agree (``labels``).

Every job a sweep's ``multirun.yaml`` plans is there with its ``status`` (``STATUSES``) and
``reason``: ``complete``, ``stopped`` (resumable), ``failed`` (its line in ``failed.jsonl``),
``unreadable`` (the reason names the file; the others are read as usual), ``unfinished`` (no
``metrics.json``) or ``not started``; a run the job dropped is a row ``dropped``. pandas is
imported when a frame is made, never at import (the jobs import this package).
"""

from __future__ import annotations

import functools
import json
import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mixfs_torch.app import FAILED_FILE, override, without_resume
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
# what says which runs a job holds and how it ran, not what the agent is: jobs of one setting
# may differ in these, and they group only when asked (--group-by)
RUN_KEYS = {"seed", "first_run", "runs", "device", "dtype", "threads", "hydra", "tensorboard",
            "per_run_curves", "log_every", "checkpoint_every", "guard_every", "resume",
            "resume_code", "progress_every", "progress_seconds", "keep_checkpoint"}
# the config keys the identity is read from: nothing more where two identities are equal
IDENTITY_KEYS = {NAVIGATION: ("planner._target_", "model._target_", "model.update_rule",
                              "reward_sources"),
                 ACCURACY: ("model._target_", "model.update_rule")}

COMPLETE, STOPPED, FAILED, UNREADABLE = "complete", "stopped", "failed", "unreadable"
UNFINISHED, NOT_STARTED, DROPPED = "unfinished", "not started", "dropped"
STATUSES = (COMPLETE, STOPPED, FAILED, UNREADABLE, UNFINISHED, NOT_STARTED)
OBSERVATIONS = {NAVIGATION: ["seed", "run", "episode", "return", "length", "terminated"],
                ACCURACY: ["seed", "run", "N_smp1", "rms"]}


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


def nonfinite(dropped: Mapping[str, Any]) -> str:
    """Why a job dropped a run (an item of its ``dropped_runs``)."""
    return (f"non-finite {', '.join(dropped.get('tensors') or ['values'])} at step "
            f"{dropped.get('step')}")


# --- one job ----------------------------------------------------------------------------------

@dataclass(eq=False)  # a job is itself: two folders with equal records are two jobs
class Job:
    """A job found on disk, or only planned: ``id`` its folder below the directory read (or the
    one it would have had), ``overrides`` without ``resume=``, ``parsed`` their values by key
    (``DELETED`` for ``~key``), ``metrics`` None where it has none or is unreadable, ``arrays``
    its observations as columns."""

    id: str
    sweep: Path
    overrides: list[str]
    status: str
    reason: str = ""
    path: Path | None = None
    number: int | None = None
    metrics: dict | None = None
    parsed: dict[str, Any] = field(default_factory=dict)
    kind: str | None = None  # NAVIGATION or ACCURACY, None without metrics
    arrays: dict[str, np.ndarray] | None = None

    @property
    def folder(self) -> Path:
        return self.path if self.path is not None else self.sweep / self.id

    @property
    def file(self) -> Path:
        return self.folder / "metrics.json"

    @property
    def config(self) -> dict:
        return (self.metrics or {}).get("config") or {}

    @property
    def record(self) -> dict[str, Any]:
        """The identity as ``metrics.json`` writes it but ``kernels``, a part's ``_class``,
        ``_source`` and ``_file`` None where the file predates them."""
        if self.metrics is None:
            return {}
        if self.kind == NAVIGATION:
            found = {k: v for k, v in self.metrics["agent"].items() if k != "kernels"}
        else:
            found = {"model": self.metrics["model"], "update_rule": self.metrics.get("update_rule")}
            found.update({f"model_{name}": self.metrics.get(f"model_{name}") for name in FIELDS})
        return found | {f"{p}_{name}": None for p in CODE_PARTS[self.kind] for name in FIELDS
                        if f"{p}_{name}" not in found}

    @property
    def identity(self) -> dict[str, Any]:
        """What the job ran: ``record`` without where the code was (``CODE_FILES``)."""
        return {k: v for k, v in self.record.items() if k not in CODE_FILES}

    @property
    def kernels(self) -> dict[str, Any]:
        where = (self.metrics or {}).get("agent") if self.kind == NAVIGATION else self.metrics
        return dict((where or {}).get("kernels") or {})

    def value(self, key: str) -> Any:
        """The job's value of ``key``: an identity field (``agent.model``: an accuracy job's
        ``model`` too), else what its config ran with, else its override's (a group, or any key
        of a job that never ran), else ``UNSET``."""
        if key.startswith("agent.") and (name := key[6:]) in (record := self.record):
            return record[name]
        found: Any = self.config
        for part in key.split("."):  # the config's value at the dotted key
            found = found.get(part, UNSET) if isinstance(found, dict) else UNSET
        if found is not UNSET and not isinstance(found, dict):
            return found
        return self.parsed.get(key, UNSET)

    def check(self) -> None:
        """Fail, naming the file, where the metrics do not say what the job ran or which runs
        it holds."""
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
        """The identity and the config but the run keys (less ``keep``) and the identity's
        keys: equal for two jobs that ran the same agent on the same task."""
        flat = _flatten(self.config, RUN_KEYS - {top(k) for k in keep})
        for key in IDENTITY_KEYS[self.kind]:
            flat.pop(key, None)
        return freeze({"identity": self.identity, "config": flat})


def _numbers(value: Any, dtype: Any, what: str, file: Path) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise SweepError(f"{file}: {what} cannot be read as numbers ({e})") from None


def _rows(rows: Any, dtype: Any, what: str, file: Path) -> tuple[np.ndarray, list[int]]:
    """``metrics[what]``, runs of numbers (ragged where a job stopped), one after another, and
    each run's length."""
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        raise SweepError(f"{file}: {what} must be a list of runs, each a list of numbers")
    rows = [_numbers(r, dtype, what, file).reshape(-1) for r in rows]
    return (np.concatenate(rows) if rows else np.zeros(0, dtype=dtype)), [len(r) for r in rows]


def _arrays(job: Job) -> dict[str, np.ndarray]:
    """The job's observations as columns; fails, naming the file, where they do not fit."""
    metrics, file = job.metrics, job.file
    if job.kind == ACCURACY:
        rms = _numbers(metrics["rms_runs"], np.float64, "rms_runs", file)  # [R, N]
        n = _numbers(metrics.get("n_samples"), np.int64, "n_samples", file).reshape(-1)
        if rms.ndim != 2 or rms.shape[1] != n.size:
            raise SweepError(f"{file}: rms_runs must be a list of runs, each with one RMS per "
                             f"n_samples ({n.size})")
        counts = np.full(len(rms), n.size)
    else:
        returns, counts = _rows(metrics["returns"], np.float64, "returns", file)
        counts = np.array(counts, dtype=np.int64)
        if job.status == COMPLETE and len(set(counts.tolist())) > 1:
            raise SweepError(f"{file}: its runs' returns are ragged ({counts.min()} to "
                             f"{counts.max()} episodes) though the job is complete")
    kept = metrics.get("runs_kept")
    kept = (np.arange(len(counts)) if kept is None
            else _numbers(kept, np.int64, "runs_kept", file).reshape(-1))
    if len(kept) != len(counts):
        raise SweepError(f"{file}: runs_kept names {len(kept)} runs but the job holds "
                         f"{len(counts)}")
    found = {"seed": np.full(int(counts.sum()), job.config["seed"], dtype=np.int64),
             "run": np.repeat(job.config["first_run"] + kept, counts)}
    if job.kind == ACCURACY:
        return {**found, "N_smp1": np.tile(n, len(rms)), "rms": rms.reshape(-1)}
    found["episode"] = np.concatenate([np.arange(c) for c in counts] or [np.zeros(0, np.int64)])
    found["return"] = returns
    for key, column, dtype in (("lengths", "length", np.int64),
                               ("terminated", "terminated", bool)):
        rows = metrics.get(key)
        if isinstance(rows, list) and [len(r) if isinstance(r, list) else -1
                                       for r in rows] == counts.tolist():
            found[column] = _rows(rows, dtype, key, file)[0]
    errors = metrics.get("model_errors") or {}  # a number per run, on each of its rows
    for key, values in (errors.items() if isinstance(errors, dict) else ()):
        if isinstance(values, list) and len(values) == len(counts):
            per_run = _numbers([np.nan if v is None else v for v in values], np.float64,
                               f"model_errors.{key}", file)
            found[f"model_errors.{key}"] = np.repeat(per_run, counts)
    return found


# --- reading a sweep --------------------------------------------------------------------------

@functools.cache
def _override_parser() -> Any:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create()  # once: it is slow to make


def _parse(texts: Sequence[str], where: Path | str) -> list:
    from hydra.errors import HydraException

    try:
        return _override_parser().parse_overrides(list(texts))
    except HydraException as e:
        raise SweepError(f"{where}: its overrides cannot be read: {e}") from None


def _values(overrides: Sequence[Any]) -> dict[str, Any]:
    return {o.key_or_group: DELETED if o.is_delete() else o.value() for o in overrides}


def _yaml(file: Path) -> Any:
    from omegaconf import OmegaConf

    try:
        return OmegaConf.load(file)
    except Exception as e:  # noqa: BLE001  (any parser's error: the file is named)
        raise SweepError(f"{file}: cannot be read ({e})") from None


def _is_job(path: Path) -> bool:
    return (path / "metrics.json").is_file() or (path / ".hydra").is_dir()


def _folders(root: Path) -> list[Path]:
    """The job folders under ``root``, at any depth: every folder with a ``metrics.json`` or a
    ``.hydra/``, and every leaf folder (a job that left nothing else)."""
    if _is_job(root):
        return [root]
    found = []
    for sub in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: tuple(
            (not part.isdigit(), int(part) if part.isdigit() else 0, part)
            for part in p.relative_to(root).parts)):
        if any(part.startswith(".") for part in sub.relative_to(root).parts):
            continue
        inner = [c for c in sub.iterdir() if c.is_dir() and not c.name.startswith(".")]
        if (_is_job(sub) or not inner) and not any(sub.is_relative_to(f) for f in found):
            found.append(sub)
    return found


def _read_metrics(file: Path) -> dict | None:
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


def _found(path: Path, root: Path, name: str) -> Job:
    """The job in the folder ``path`` with its status, and its overrides from its
    ``metrics.json`` or else Hydra's ``.hydra/overrides.yaml``."""
    from omegaconf import OmegaConf

    job = Job(id=name, sweep=root, overrides=[], status=COMPLETE, path=path)
    try:
        metrics = _read_metrics(job.file)
    except SweepError as e:
        job.status, job.reason, metrics = UNREADABLE, str(e), None
    try:
        raw, where = (metrics or {}).get("overrides"), job.file
        if raw is None and (path / ".hydra" / "overrides.yaml").is_file():
            where = path / ".hydra" / "overrides.yaml"
            raw = OmegaConf.to_container(_yaml(where))
        if raw is not None and (not isinstance(raw, list)
                                or not all(isinstance(o, str) for o in raw)):
            raise SweepError(f"{where}: 'overrides' must be a list of strings (key=value), "
                             f"got {raw!r}")
        job.overrides = without_resume(raw or [])
        job.parsed = _values(_parse(job.overrides, job.file))
    except SweepError as e:
        job.overrides, job.parsed = [], {}
        if job.status != UNREADABLE:
            job.status, job.reason = UNREADABLE, str(e)
    if job.status == UNREADABLE:
        return job
    if metrics is None:
        if (path / "checkpoint.pt").is_file():
            job.status = STOPPED
            job.reason = (f"no metrics.json but a checkpoint.pt: stopped without a word "
                          f"(killed?); {override('resume', path)} continues it")
        else:
            job.status = UNFINISHED
            job.reason = "no metrics.json: the job failed or has not finished (see its log)"
        return job
    if metrics.get("status", COMPLETE) != COMPLETE:
        done = sorted({len(r) for r in metrics.get("returns") or [] if isinstance(r, list)})
        episodes = (metrics.get("config") or {}).get("episodes")
        what = "with no run"
        if done:
            what = f"after {done[0]}" + (f" to {done[-1]}" if len(done) > 1 else "") + (
                f" of {episodes} episodes" if isinstance(episodes, int) else " episodes")
        job.status = STOPPED
        job.reason = (f"{metrics.get('status')} {what}; "
                      f"{override('resume', path)} continues it (or resume=auto with the "
                      "sweep's command)")
    try:
        job.metrics, job.kind = metrics, ACCURACY if "rms_runs" in metrics else NAVIGATION
        if "rms_runs" not in metrics and "returns" not in metrics:
            raise SweepError(f"{job.file}: neither 'rms_runs' (an accuracy job) nor 'returns' "
                             "(a control job) is in it")
        job.check()
        job.arrays = _arrays(job)
    except SweepError as e:
        job.metrics, job.kind, job.arrays = None, None, None
        job.status, job.reason = UNREADABLE, str(e)
    return job


def planned(record: Path) -> tuple[list[list[str]], Any]:
    """Every job the sweep of ``record`` (its ``multirun.yaml``) launched or would launch, as
    Hydra's basic sweeper makes them, in their numbers' order, without ``resume=``; and the
    record's config."""
    from omegaconf import OmegaConf

    from mixfs_torch.preflight import BASIC_SWEEPER, points, sweep_overrides

    cfg = _yaml(record)
    sweeper = OmegaConf.select(cfg, "hydra.sweeper._target_") or ""
    if not sweeper.endswith(BASIC_SWEEPER):
        log.warning("%s: the sweeper is %s, not Hydra's basic sweeper: its jobs are the folders "
                    "found, and jobs it did not start are not known", record, sweeper)
        return [], cfg
    parsed = _parse(sweep_overrides(cfg), record)
    try:
        batch = points(parsed)
    except Exception as e:  # noqa: BLE001  (a sweep the basic sweeper cannot expand)
        raise SweepError(f"{record}: its sweep cannot be expanded: {e}") from None
    return [without_resume(job) for job in batch], cfg


def _planned_folder(cfg: Any, parsed: list, number: int) -> str | None:
    """The folder below the sweep's that Hydra gives the job of the ``parsed`` overrides (the
    record's ``hydra.sweep.subdir``), None where it cannot be resolved here."""
    from omegaconf import OmegaConf

    from mixfs_torch.preflight import override_dirname

    try:
        job_cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
        dirname = job_cfg.hydra.job.config.override_dirname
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
    """The last line of ``failed.jsonl`` for each job, by its sorted overrides."""
    file, found = root / FAILED_FILE, {}
    for number, line in enumerate(file.read_text().splitlines() if file.is_file() else [], 1):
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


def _number(path: Path) -> int | None:
    """The job's number in its sweep, from Hydra's record in its folder."""
    from omegaconf import OmegaConf

    try:
        num = OmegaConf.select(OmegaConf.load(path / ".hydra" / "hydra.yaml"), "hydra.job.num")
    except Exception:  # noqa: BLE001  (no record, or one that cannot be read, names no number)
        return None
    return num if isinstance(num, int) else None


def read_root(root: Path) -> list[Job]:
    """Every job of the sweep (or job) directory ``root`` in the sweep's order: the jobs its
    record plans (matched with their folders by their overrides), then the other folders;
    none where no ``metrics.json``, ``.hydra/``, sweep record or ``failed.jsonl`` is there."""
    if not root.is_dir():
        raise SweepError(f"{root}: not a directory")
    folders = _folders(root)
    single, record = folders == [root], root / "multirun.yaml"
    if not single and not record.is_file() and not (root / FAILED_FILE).is_file() and \
            not any(_is_job(f) for f in folders):
        return []
    jobs = [_found(path, root, path.name if single else path.relative_to(root).as_posix())
            for path in folders]
    failures = {} if single else _failures(root)
    by_overrides: dict[tuple[str, ...], list[Job]] = {}
    for job in jobs:
        by_overrides.setdefault(tuple(sorted(job.overrides)), []).append(job)
    ordered: list[Job] = []
    plan, cfg = planned(record) if not single and record.is_file() else ([], None)
    for number, overrides in enumerate(plan):
        here = [j for j in by_overrides.get(tuple(sorted(overrides)), []) if j not in ordered]
        if not here:  # a job that left no folder
            parsed = _parse(overrides, record)
            here = [Job(id=_planned_folder(cfg, parsed, number) or " ".join(overrides),
                        sweep=root, overrides=overrides, status=NOT_STARTED,
                        parsed=_values(parsed))]
        for job in here:
            job.number = number
        ordered += here
    for job in (j for j in jobs if j not in ordered):  # folders the record does not plan
        job.number = None if single else _number(job.path)
        ordered.append(job)
    for job in ordered:  # a job that wrote nothing, and the sweep's failed.jsonl says why
        failure = failures.get(tuple(sorted(job.overrides)))
        if job.status in (UNFINISHED, NOT_STARTED) and failure is not None:
            job.status = FAILED
            job.reason = str(failure.get("reason") or "failed, without a reason")
    return ordered


@dataclass
class Sweep:
    """The jobs of one or more sweep (or job) directories; ``frame`` their observations
    (``observation_frame``, made once), ``kind`` that of the jobs with metrics."""

    jobs: list[Job]
    roots: list[Path]

    @functools.cached_property
    def frame(self) -> pd.DataFrame:
        return observation_frame(self)

    @functools.cached_property
    def _labels(self) -> dict[str, str]:
        return labels(j.identity for j in self.jobs if j.metrics is not None)

    @property
    def kind(self) -> str | None:
        kinds = {j.kind for j in self.jobs if j.metrics is not None}
        if len(kinds) > 1:
            raise SweepError("accuracy and control jobs are mixed: " + "; ".join(
                f"{k}: {', '.join(j.id for j in self.jobs if j.kind == k)}" for k in sorted(kinds)))
        return next(iter(kinds), None)

    def complete(self) -> list[Job]:
        """The jobs that did all their episodes (all their samples): what the tables hold."""
        return [j for j in self.jobs if j.status == COMPLETE]

    def label(self, identity: Mapping[str, Any]) -> str:
        """An identity's label among those of every job here (``labels``)."""
        return self._labels.get(freeze(dict(identity))) or label(identity)

    @property
    def swept(self) -> list[str]:
        """The keys of the jobs' overrides whose value is not the same in every job, the run
        keys excepted: the tables' default grouping."""
        keys = dict.fromkeys(k for j in self.jobs for k in j.parsed if top(k) not in RUN_KEYS)
        return [k for k in keys if len({freeze(j.value(k)) for j in self.jobs}) > 1]

    def differing(self) -> list[str]:
        """The dotted config keys but ``seed`` that take more than one value among the jobs
        that have them, less those that copy a top-level key wherever both are."""
        flat = [_flatten(j.config, ()) for j in self.jobs if j.metrics is not None]
        keys = list(dict.fromkeys(k for f in flat for k in f))
        values = {k: [freeze(f[k]) if k in f else None for f in flat] for k in keys}
        varying = [k for k in keys if k != "seed" and len(set(values[k]) - {None}) > 1]
        tops = [k for k in varying if "." not in k]
        return [k for k in varying if "." not in k or not any(
            all(v is None or v == w for v, w in zip(values[k], values[t], strict=True))
            for t in tops)]


def read(paths: str | Path | Iterable[str | Path]) -> Sweep:
    """The jobs of the sweep (or job) directories ``paths``, each read once, their ids
    prefixed by the directory's name where several are given."""
    roots = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not roots:
        raise SweepError("no directory given")
    found, seen = [], set()
    for root in roots:
        for job in read_root(root):
            if job.path is not None and job.path.resolve() in seen:
                log.warning("%s: given twice, read once", job.path)
                continue
            if job.path is not None:
                seen.add(job.path.resolve())
            if len(roots) > 1 and job.path != root:
                job.id = f"{root.name}/{job.id}"
            found.append(job)
    sweep = Sweep(found, roots)
    sweep.kind  # noqa: B018  (fails here where the kinds are mixed)
    return sweep


def labels(identities: Iterable[Mapping[str, Any]]) -> dict[str, str]:
    """Each distinct identity's label, by ``freeze(identity)``: ``identity.label``; where two
    share it, their qualified labels (``Dyna-MG(my_models.ClipMixFS)``); where those agree too
    (a class whose source changed), each followed by the fields they differ in
    (``, agent.model_source=1f0c2a9d4e3b``: a digest by its first 12 hex digits)."""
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
        apart = [f for f in identity if len(twins) > 1
                 and len({freeze(distinct[k].get(f)) for k in twins}) > 1]
        for f in apart:
            v = identity.get(f)
            name += f", agent.{f}=" + (json.dumps(v) if not isinstance(v, str)
                                       else short(v) if f.endswith("_source") else v)
        found[key] = name
    return found


# --- the frames -------------------------------------------------------------------------------

def _cell(value: Any) -> Any:
    """A value as a frame's cell: a list or a dict as its JSON text, ``UNSET`` as missing."""
    if isinstance(value, _Marker):
        return None if value is UNSET else value.text
    return json.dumps(value) if isinstance(value, list | dict | tuple) else value


def _flat_dict(prefix: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        return {prefix: _cell(value)}
    return {k: v for key, inner in value.items()
            for k, v in _flat_dict(f"{prefix}.{key}", inner).items()}


def job_frame(sweep: Sweep, settings: Mapping[str, str] | None = None) -> pd.DataFrame:
    """``jobs``' frame, a row per job, its ``setting`` from ``settings`` (by job id; None for a
    job that no row holds)."""
    import pandas as pd

    keys = list(dict.fromkeys([*sweep.swept, *sweep.differing()]))
    rows = []
    for job in sweep.jobs:
        metrics = job.metrics or {}
        row = {"job": job.id, "status": job.status, **{k: _cell(job.value(k)) for k in keys},
               "label": sweep.label(job.identity) if job.metrics is not None else None,
               "setting": (settings or {}).get(job.id),
               **{f"agent.{k}": _cell(v) for k, v in job.record.items()},
               **{f"agent.kernels.{k}": _cell(v) for k, v in job.kernels.items()}}
        if isinstance(metrics.get("task"), dict):
            row.update({f"task.{k}": _cell(v) for k, v in metrics["task"].items()})
        if isinstance(metrics.get("provenance"), dict):
            row.update(_flat_dict("provenance", metrics["provenance"]))
        rows.append({**row, "reason": job.reason, "sweep": str(job.sweep),
                     "path": None if job.path is None else str(job.path),
                     "overrides": " ".join(job.overrides), "number": job.number})
    frame = pd.DataFrame(rows, columns=None if rows else [
        "job", "status", "label", "setting", "reason", "sweep", "path", "overrides", "number"])
    frame["number"] = frame["number"].astype("Int64")
    return frame


def observation_frame(sweep: Sweep) -> pd.DataFrame:
    """``load``'s frame but the ``setting`` (``sweeps.observations``): each job's observations
    (or one row without any), and a row per run it dropped, beside its ``job_frame`` row."""
    import pandas as pd

    jobs = job_frame(sweep)
    columns = OBSERVATIONS[sweep.kind or NAVIGATION]
    parts, dropped = [], []
    for job in sweep.jobs:
        if job.arrays is not None and len(part := pd.DataFrame(job.arrays)):
            parts.append(part.assign(job=job.id))
        runs = [d for d in (job.metrics or {}).get("dropped_runs") or []
                if isinstance(d, dict) and isinstance(d.get("run"), int)]
        if runs:
            dropped.append(pd.DataFrame({
                "seed": job.config["seed"], "run": [job.config["first_run"] + d["run"]
                                                    for d in runs],
                "status": DROPPED, "reason": [nonfinite(d) for d in runs], "job": job.id}))
    obs = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["job", *columns])
    frame = jobs.merge(obs, on="job", how="left")
    if dropped:
        extra = jobs.drop(columns=["status", "reason"]).merge(
            pd.concat(dropped, ignore_index=True), on="job", how="right")
        frame = pd.concat([frame, extra], ignore_index=True)
    frame = frame.assign(**{c: None for c in columns if c not in frame})
    order = pd.Categorical(frame["job"], categories=list(dict.fromkeys(jobs["job"])),
                           ordered=True)
    sort = ["_order", *(c for c in ("seed", "run", "episode", "N_smp1") if c in columns)]
    frame = (frame.assign(_order=order).sort_values(sort, kind="stable", na_position="last")
             .drop(columns="_order").reset_index(drop=True))
    for column in columns:
        frame[column] = frame[column].astype(
            "boolean" if column == "terminated" else "float64" if column in ("return", "rms")
            else "Int64")
    front = ["job", "status", *columns]
    return frame[[*front, *(c for c in frame.columns if c not in front)]]


# --- helpers shared with the tables -----------------------------------------------------------

def _flatten(config: dict, skip: Iterable[str] = RUN_KEYS, prefix: str = "") -> dict:
    flat, skip = {}, set(skip)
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
    excepted."""
    flat = [_flatten(j.config) for j in jobs]
    return [k for k in sorted(set().union(*flat))
            if len({freeze(f.get(k, "<unset>")) for f in flat}) > 1]
