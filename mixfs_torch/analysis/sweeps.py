"""Finished jobs and sweeps: loading them, grouping them into agents, pairing their runs.

A sweep directory holds one job directory per sweep point, at any depth (``<dir>/model=simple/
seed=0``, or numbered ``<dir>/0``), each with the ``metrics.json`` its app wrote. Two kinds of
job exist, each saying what it is:

- accuracy (``python -m mixfs_torch.accuracy``, Fig. 2): ``model``, ``update_rule``,
  ``n_samples [N]``, ``rms_runs [R][N]``;
- navigation (``python -m mixfs_torch.navigate``, Figs. 4 and 5): ``agent`` (``planner``,
  ``model``, ``update_rule``, ``reward_sources``), ``task``, ``returns [R][E]``, ``runs_kept``,
  and ``final_state.pt`` beside it.

Jobs of the same identity are one agent whose runs were split over several jobs: their runs are
concatenated (a batched job of ``R`` runs equals ``R`` one-run jobs, see ``mixfs_torch.seeding``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mixfs_torch.analysis import style

log = logging.getLogger(__name__)

ACCURACY = "accuracy"
NAVIGATION = "navigation"
_COMMAND = {ACCURACY: "python -m mixfs_torch.analysis.fig2",
            NAVIGATION: "python -m mixfs_torch.analysis.navigation"}
AGENT_FIELDS = ("planner", "model", "update_rule", "reward_sources")


class SweepError(ValueError):
    """Jobs that the analysis cannot read; the message says which file and why."""


@dataclass
class Job:
    """One job directory and its ``metrics.json``."""

    path: Path
    metrics: dict

    @property
    def file(self) -> Path:
        return self.path / "metrics.json"

    @property
    def config(self) -> dict:
        return self.metrics.get("config") or {}

    @property
    def kind(self) -> str:
        if "rms_runs" in self.metrics:
            return ACCURACY
        if "returns" in self.metrics:
            return NAVIGATION
        raise SweepError(f"{self.file}: neither 'rms_runs' (an accuracy job) nor 'returns' (a "
                         "navigation job) is in it")

    @property
    def identity(self) -> dict[str, Any]:
        """What the job ran: its ``agent`` (navigation) or ``{"model", "update_rule"}``
        (accuracy), as ``metrics.json`` says it."""
        if self.kind == NAVIGATION:
            return dict(self.metrics["agent"])
        return {"model": self.metrics["model"], "update_rule": self.metrics.get("update_rule")}

    @property
    def label(self) -> str:
        return style.label(self.identity)

    def check_identity(self) -> None:
        """Fail, naming the file, where ``metrics.json`` does not say what the job ran."""
        older = (" It was written before metrics.json said what its job ran (it has a 'label'); "
                 "run the job again to get the identity fields." if "label" in self.metrics
                 else "")
        if self.kind == NAVIGATION:
            agent = self.metrics.get("agent")
            if not isinstance(agent, dict):
                raise SweepError(f"{self.file}: no 'agent' (what the agent is: "
                                 f"{', '.join(AGENT_FIELDS)}).{older}")
            missing = [f for f in AGENT_FIELDS if f not in agent]
            if missing:
                raise SweepError(f"{self.file}: its 'agent' has no {', '.join(missing)}")
        elif not isinstance(self.metrics.get("model"), str):
            raise SweepError(f"{self.file}: no 'model' (what the accuracy job learned: the "
                             f"model and its update_rule).{older}")

    def run_ids(self, key: str) -> list[tuple[int, int]] | None:
        """``(seed, run index)`` of every row of ``metrics[key]``, or None where the config does
        not say. Row ``k`` is run ``first_run + k`` (``mixfs_torch.seeding``), or
        ``first_run + runs_kept[k]`` where the job dropped runs (``on_nonfinite=drop``)."""
        c = self.config
        if not all(isinstance(c.get(k), int) for k in ("seed", "first_run")):
            return None
        rows = len(self.metrics[key])
        kept = self.metrics.get("runs_kept")
        if kept is None:
            kept = range(rows)
        elif len(kept) != rows:
            raise SweepError(f"{self.file}: runs_kept names {len(kept)} runs but '{key}' has "
                             f"{rows}")
        return [(c["seed"], c["first_run"] + int(k)) for k in kept]

    def ran(self) -> set[tuple[int, int]] | None:
        """``(seed, run index)`` of every run the job started, where its config says."""
        c = self.config
        if not all(isinstance(c.get(k), int) for k in ("seed", "first_run", "runs")):
            return None
        return {(c["seed"], c["first_run"] + r) for r in range(c["runs"])}


@dataclass
class Agent:
    """The jobs of one identity, their runs stacked along axis 0."""

    identity: dict[str, Any]
    jobs: list[Job] = field(default_factory=list)

    @property
    def label(self) -> str:
        return style.label(self.identity)

    def stack(self, key: str) -> np.ndarray:
        """``metrics[key]`` of every job, ``[R_job, T]`` each, concatenated to ``[R, T]``."""
        parts = []
        for job in self.jobs:
            try:
                part = np.asarray(job.metrics[key], dtype=np.float64)
            except KeyError:
                raise SweepError(f"{job.file}: no '{key}'") from None
            except ValueError:
                raise SweepError(f"{job.file}: '{key}' is ragged; every run needs the same "
                                 "number of entries") from None
            if part.ndim != 2 or part.shape[0] == 0:
                raise SweepError(f"{job.file}: '{key}' must be a non-empty list of runs, each "
                                 f"a list, got shape {part.shape}")
            parts.append(part)
        if len({p.shape[1] for p in parts}) > 1:
            raise SweepError(f"{self.label}: the jobs disagree on the length of '{key}': "
                             + ", ".join(f"{j.path} has {p.shape[1]}"
                                         for j, p in zip(self.jobs, parts, strict=True)))
        return np.concatenate(parts, axis=0)

    def run_ids(self, key: str) -> list[tuple[int, int]] | None:
        """``(seed, run index)`` of every row of ``stack(key)``, or None where a job's config
        does not say (``Job.run_ids``)."""
        ids = []
        for job in self.jobs:
            part = job.run_ids(key)
            if part is None:
                return None
            ids += part
        return ids


# --- loading ------------------------------------------------------------------------------------

def _job_dirs(root: Path) -> list[Path]:
    """The job directories under ``root`` (``root`` itself if it is one), in job order.

    A sweep folder holds one folder per setting and in it one per seed
    (``model=simple/seed=0``), or plain numbered job folders: every folder below ``root`` that
    holds a ``metrics.json`` is a job, at any depth. A leaf folder without one (a job that did
    not finish) is skipped with a warning.
    """
    if not root.is_dir():
        raise SweepError(f"{root}: not a directory")
    if (root / "metrics.json").is_file():
        return [root]

    def position(p: Path) -> tuple:
        return tuple((not part.isdigit(), int(part) if part.isdigit() else 0, part)
                     for part in p.relative_to(root).parts)

    found, unfinished = [], []
    for sub in sorted((p for p in root.rglob("*") if p.is_dir()), key=position):
        if any(part.startswith(".") for part in sub.relative_to(root).parts):
            continue
        if (sub / "metrics.json").is_file():
            found.append(sub)
        elif not any(c.is_dir() and not c.name.startswith(".") for c in sub.iterdir()):
            unfinished.append(sub)
    for sub in unfinished:
        log.warning("%s: no metrics.json, skipped (unfinished or failed job?)", sub)
    if not found:
        raise SweepError(f"{root}: no metrics.json in it or in any of its subdirectories; "
                         "is this a finished Hydra multirun directory?")
    return found


def load_jobs(roots: Iterable[str | Path], kind: str) -> list[Job]:
    """Every job under the sweep directories ``roots``; all of them must be of ``kind`` and say
    what they ran."""
    jobs, seen = [], set()
    for root in roots:
        for path in _job_dirs(Path(root)):
            if path.resolve() in seen:
                log.warning("%s: given twice, read once", path)
                continue
            seen.add(path.resolve())
            try:
                metrics = json.loads((path / "metrics.json").read_text())
            except json.JSONDecodeError as e:
                raise SweepError(f"{path / 'metrics.json'}: not valid JSON ({e})") from None
            if not isinstance(metrics, dict):
                raise SweepError(f"{path / 'metrics.json'}: not a JSON object")
            jobs.append(Job(path, metrics))
    kinds = {job.kind for job in jobs}
    if len(kinds) > 1:
        per_kind = {k: [str(j.path) for j in jobs if j.kind == k] for k in sorted(kinds)}
        raise SweepError("accuracy and navigation jobs are mixed: "
                         + "; ".join(f"{k}: {', '.join(p)}" for k, p in per_kind.items()))
    (found,) = kinds
    if found != kind:
        raise SweepError(f"these are {found} jobs ({jobs[0].path}, ...); read them with "
                         f"{_COMMAND[found]}")
    for job in jobs:
        job.check_identity()
    return jobs


# --- grouping -----------------------------------------------------------------------------------

def group_agents(jobs: list[Job]) -> list[Agent]:
    """The jobs grouped by identity, in the tables' order (``style.order``).

    A job whose runs (seed and run index) another job of the same agent already holds is left
    out, so that the Q(0) job of Fig. 5, the same agent as Fig. 4's, is not counted twice.
    """
    agents: dict[tuple, Agent] = {}
    for job in jobs:
        identity = job.identity
        agent = agents.setdefault(tuple(sorted(identity.items())), Agent(identity))
        ids = job.ran()
        if ids is not None and any(ids & (j.ran() or set()) for j in agent.jobs):
            log.warning("%s: %s holds runs (same seed and run index) that another job of this "
                        "agent holds; left out", agent.label, job.path)
            continue
        agent.jobs.append(job)
    for agent in agents.values():
        if len(agent.jobs) > 1:
            log.info("%s: runs of %d jobs pooled (%s)", agent.label, len(agent.jobs),
                     ", ".join(str(j.path) for j in agent.jobs))
            differ = _config_differences([j.config for j in agent.jobs])
            if differ:
                log.warning("%s: the pooled jobs' configs differ in %s, though their metrics "
                            "say they are the same agent", agent.label, ", ".join(differ))
    return sorted(agents.values(), key=lambda a: style.order(a.identity))


# keys in which the jobs of one agent may differ: they say which runs a job holds and how it
# ran, not what the agent is
_RUN_KEYS = {"seed", "first_run", "runs", "device", "dtype", "threads", "hydra", "tensorboard",
             "per_run_curves", "log_every", "checkpoint_every", "guard_every", "resume"}


def _flatten(config: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in config.items():
        if key in _RUN_KEYS:
            continue
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _config_differences(configs: list[dict]) -> list[str]:
    """The dotted keys whose values are not the same in all ``configs``."""
    flat = [_flatten(c) for c in configs]
    keys = sorted(set().union(*flat))
    return [k for k in keys if any(f.get(k, "<unset>") != flat[0].get(k, "<unset>") for f in flat)]


def last_episodes(jobs: Iterable[Job], override: int | None = None) -> int:
    """The window of the "last episodes" summaries: ``override`` if given, else the jobs'
    ``config.last_episodes``, which must then be the same in all of them."""
    if override is not None:
        return override
    found: dict[Any, list[Job]] = {}
    for job in jobs:
        found.setdefault(job.config.get("last_episodes"), []).append(job)
    if None in found:
        raise SweepError(f"{found[None][0].file}: no config.last_episodes; give the window "
                         "with --last N")
    if len(found) > 1:
        raise SweepError("the jobs disagree on config.last_episodes: "
                         + "; ".join(f"{n} in {', '.join(str(j.path) for j in js)}"
                                     for n, js in found.items())
                         + "; give the window with --last N")
    (window,) = found
    return int(window)


# --- pairing ------------------------------------------------------------------------------------

def pair_runs(first: Agent, second: Agent, key: str,
              where: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Rows ``(i, j)`` of ``first.stack(key)`` and ``second.stack(key)`` such that run ``i[p]``
    and run ``j[p]`` have the same (seed, run index), in the order of ``first``'s rows.

    Two such runs share their basis and their random streams (``mixfs_torch.seeding``), so their
    difference removes what the runs share. Dropped runs (``runs_kept``) pair by their run index,
    not by their row. Where the configs do not say which runs a job holds, runs are paired by
    position if both have as many; otherwise (or with no run in common) there is no pairing.
    """
    first_ids, second_ids = first.run_ids(key), second.run_ids(key)
    n_first, n_second = len(first.stack(key)), len(second.stack(key))
    if first_ids is not None and second_ids is not None:
        index = {run: j for j, run in enumerate(second_ids)}
        pairs = [(i, index[run]) for i, run in enumerate(first_ids) if run in index]
        if not pairs:
            log.warning("%s: the two share no run (seed, run index); no paired difference", where)
            return None
        if len(pairs) < max(n_first, n_second):
            log.warning("%s: only %d runs pair up (same seed and run index); the paired "
                        "difference uses those", where, len(pairs))
        i, j = zip(*pairs, strict=True)
        return np.array(i), np.array(j)
    if n_first == n_second:
        log.warning("%s: the jobs' configs do not name seed and first_run; runs are paired by "
                    "position", where)
        return np.arange(n_first), np.arange(n_second)
    log.warning("%s: runs cannot be paired (no seed and first_run in the configs, %d vs %d "
                "runs); no paired difference", where, n_first, n_second)
    return None


def setup_logging() -> None:
    """Messages of the command-line tools as ``LEVEL: text`` on stderr."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
