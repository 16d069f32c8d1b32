"""Finished jobs and sweeps: loading them, grouping them into settings, pairing their runs.

A sweep directory holds one job directory per sweep point, at any depth (``<dir>/alpha=0.1/
seed=0``, or numbered ``<dir>/0``), each with the ``metrics.json`` its app wrote. Two kinds of
job exist, each saying what it is:

- accuracy (``python -m mixfs_torch.accuracy``, Fig. 2): ``model``, ``update_rule``,
  ``n_samples [N]``, ``rms_runs [R][N]``;
- navigation (``python -m mixfs_torch.navigate``, Figs. 4 and 5): ``status`` (``complete``, or
  ``stopped by SIGTERM`` with the episodes each run did), ``agent`` (``planner``, ``model``,
  ``update_rule``, ``reward_sources``), ``task``, ``returns [R][E]``, ``runs_kept``, and
  ``final_state.pt`` beside it.

Both list ``overrides``, Hydra's task overrides of the job (``["alpha=0.1", "seed=1"]``); jobs
written before they did have none, and the keys a sweep varies are then read from the
differences of their configs.

A *setting* is what one row of a table and one curve of a figure stand for: an agent (its
identity) with one value of every grouping key, by default the keys that vary across the jobs
(``varying_keys``; seed excepted). The jobs of one setting are its runs split over several jobs
(seeds, ``first_run``): their runs are concatenated (a batched job of ``R`` runs equals ``R``
one-run jobs, see ``mixfs_torch.seeding``). Nothing is left out silently: a stopped job, a job
folder without ``metrics.json``, a job whose runs another job of its setting already holds, and
the runs a job dropped itself are each recorded as a ``LeftOut`` that says why.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mixfs_torch.analysis import style
from mixfs_torch.app import override

log = logging.getLogger(__name__)

ACCURACY = "accuracy"
NAVIGATION = "navigation"
_COMMAND = {ACCURACY: "python -m mixfs_torch.analysis.fig2",
            NAVIGATION: "python -m mixfs_torch.analysis.navigation"}
AGENT_FIELDS = ("planner", "model", "update_rule", "reward_sources")

# keys in which the jobs of one setting may differ: they say which runs a job holds and how it
# ran, not what the agent is; never a grouping key unless asked for (--group-by)
RUN_KEYS = {"seed", "first_run", "runs", "device", "dtype", "threads", "hydra", "tensorboard",
            "per_run_curves", "log_every", "checkpoint_every", "guard_every", "resume",
            "progress_every", "keep_checkpoint"}
# the config keys the identity fields are read from: where two jobs' identities are equal these
# say nothing more (Q(0) has no reward sources whatever ``reward_sources`` says)
IDENTITY_KEYS = {NAVIGATION: ("planner._target_", "model._target_", "model.update_rule",
                              "reward_sources"),
                 ACCURACY: ("model._target_", "model.update_rule")}


class _Marker:
    """A value no job wrote: shown as its text."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


UNSET = _Marker("(unset)")  # a key the job has no value for
DELETED = _Marker("(deleted)")  # a key the job deleted (``~key``)


class SweepError(ValueError):
    """Jobs that the analysis cannot read; the message says which file and why."""


@dataclass(frozen=True)
class LeftOut:
    """A job, or some of its runs, that no row holds, and why."""

    path: Path
    why: str

    def __str__(self) -> str:
        return f"{self.path}: {self.why}"


def _leave_out(found: list[LeftOut], left_out: list[LeftOut] | None) -> None:
    """Hand ``found`` to the caller's ``left_out`` list, or log each as a warning."""
    if left_out is not None:
        left_out.extend(found)
        return
    for item in found:
        log.warning("%s", item)


def left_out_lines(left_out: Sequence[LeftOut]) -> str:
    """The lines printed after a table: each job, or runs of a job, that no row holds."""
    return "\n".join(["Not in the table:", *(f"- {item}" for item in left_out)])


@dataclass(frozen=True)
class Override:
    """One of Hydra's task overrides, as a job's ``overrides`` lists it: ``key=value`` (a
    value or a group's choice, ``model=simple``), ``+key=value`` (added), ``++key=value``
    (added or replaced), ``~key`` or ``~key=value`` (deleted)."""

    key: str
    value: str | None
    op: str = ""  # "", "+", "++" or "~"

    @classmethod
    def parse(cls, text: str) -> Override:
        op = next((p for p in ("++", "+", "~") if text.startswith(p)), "")
        key, sep, value = text[len(op):].partition("=")
        key = key.strip()
        if not key or (not sep and op != "~"):
            raise ValueError(f"{text!r} is not an override (key=value, +key=value, "
                             "++key=value or ~key)")
        return cls(key, value.strip() if sep else None, op)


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
    def status(self) -> str:
        """``complete``, or why the job stopped (``stopped by SIGTERM``); a job that does not
        say is complete (accuracy jobs)."""
        return str(self.metrics.get("status", "complete"))

    @property
    def overrides(self) -> dict[str, Override] | None:
        """The job's overrides by key, or None where ``metrics.json`` lists none (a job written
        before jobs recorded them)."""
        raw = self.metrics.get("overrides")
        if raw is None:
            return None
        if not isinstance(raw, list) or not all(isinstance(o, str) for o in raw):
            raise SweepError(f"{self.file}: 'overrides' must be a list of strings "
                             f"(key=value), got {raw!r}")
        try:
            return {o.key: o for o in map(Override.parse, raw)}
        except ValueError as e:
            raise SweepError(f"{self.file}: {e}") from None

    def value(self, key: str) -> Any:
        """The job's value of ``key``: an identity field (``agent.model``; an accuracy job's
        ``model`` is ``agent.model`` too), else the config's value (``alpha``,
        ``model.lambda_x``: what the job ran with, whichever way it was set), else the value of
        its override (a group or a preset: ``agent=q0``, ``experiment=fig4``), else ``UNSET``
        (a job that took a group's default has no override of it)."""
        if key.startswith("agent."):
            identity = self.identity
            if key.removeprefix("agent.") in identity:
                return identity[key.removeprefix("agent.")]
        found = _lookup(self.config, key)
        if found is not UNSET and not isinstance(found, dict):
            return found
        override = (self.overrides or {}).get(key)
        if override is not None:
            return DELETED if override.op == "~" else override.value
        return UNSET

    def what_ran(self, keep: Iterable[str] = ()) -> str:
        """The config but the run keys (``RUN_KEYS``, less ``keep``) and the keys the identity
        already says (``IDENTITY_KEYS``), with the identity: equal for two jobs that ran the same
        agent on the same task, whichever runs they hold."""
        flat = _flatten(self.config, RUN_KEYS - {_top(k) for k in keep})
        for key in IDENTITY_KEYS[self.kind]:
            flat.pop(key, None)
        return _freeze({"identity": self.identity, "config": flat})

    def dropped(self) -> LeftOut | None:
        """The runs the job dropped itself (``on_nonfinite=drop``), if any."""
        dropped = self.metrics.get("dropped_runs") or []
        if not dropped:
            return None
        runs = self.config.get("runs")
        of = f" of its {runs}" if isinstance(runs, int) else ""
        what = "; ".join(
            f"run {d.get('run')}: non-finite {', '.join(d.get('tensors') or ['values'])} at "
            f"step {d.get('step')}" if isinstance(d, dict) else str(d) for d in dropped)
        return LeftOut(self.path, f"{len(dropped)}{of} runs dropped by the job itself "
                                  f"(on_nonfinite=drop; {what}); the others are kept")

    def stopped(self) -> LeftOut:
        """Why a job that did not complete is left out: its status and the episodes it did."""
        done = sorted({len(r) for r in self.metrics.get("returns") or []})
        episodes = self.config.get("episodes")
        if not done:
            what = "with no run"
        else:
            what = "after " + (f"{done[0]}" if len(done) == 1 else f"{done[0]} to {done[-1]}")
            what += f" of {episodes} episodes" if isinstance(episodes, int) else " episodes"
        return LeftOut(self.path, f"{self.status} {what}, skipped: its runs are cut short; "
                                  f"{override('resume', self.path)} continues it (or "
                                  "resume=auto with the sweep's command)")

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
            # which path each part stepped on is how the job ran, not what it ran
            return {k: v for k, v in self.metrics["agent"].items() if k != "kernels"}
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
    """The jobs of one setting: an agent (its identity) and one value of every grouping key,
    their runs stacked along axis 0.

    ``values`` holds each grouping key's values over the setting's jobs (one, unless jobs that
    ran the same were told apart by a key that changed nothing for this agent); ``shown`` the
    keys its label names besides the identity; ``shade`` its place among the settings of the
    same identity, which tells them apart by colour (``style.agent_style``).
    """

    identity: dict[str, Any]
    jobs: list[Job] = field(default_factory=list)
    values: dict[str, tuple] = field(default_factory=dict)
    shown: tuple[str, ...] = ()
    shade: tuple[int, int] = (0, 1)

    @property
    def label(self) -> str:
        """The identity's label, then ``key=value`` of the grouping keys it does not say
        (``Dyna-MG(MixFS), alpha=0.1``)."""
        return ", ".join([style.label(self.identity),
                          *(f"{k}={format_values(self.values[k])}" for k in self.shown)])

    @property
    def look(self) -> dict[str, str]:
        """``{"color", "linestyle"}`` of its curve."""
        return style.agent_style(self.identity, *self.shade)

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

def _job_dirs(root: Path) -> tuple[list[Path], list[Path]]:
    """The job directories under ``root`` (``root`` itself if it is one), in job order, and the
    leaf folders without a ``metrics.json`` (jobs that failed or have not finished).

    A sweep folder holds one folder per setting and in it one per seed
    (``model=simple/seed=0``), or plain numbered job folders: every folder below ``root`` that
    holds a ``metrics.json`` is a job, at any depth.
    """
    if not root.is_dir():
        raise SweepError(f"{root}: not a directory")
    if (root / "metrics.json").is_file():
        return [root], []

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
    if not found:
        for sub in unfinished:
            log.warning("%s", _unfinished(sub))
        raise SweepError(f"{root}: no metrics.json in it or in any of its subdirectories; "
                         "is this a finished Hydra multirun directory?")
    return found, unfinished


def _unfinished(path: Path) -> LeftOut:
    why = "no metrics.json, skipped: the job failed or has not finished"
    if (path / "checkpoint.pt").is_file():
        why += f"; a checkpoint.pt is there, so {override('resume', path)} continues it"
    return LeftOut(path, why)


def load_jobs(roots: Iterable[str | Path], kind: str | None = None,
              left_out: list[LeftOut] | None = None) -> list[Job]:
    """Every complete job under the sweep directories ``roots``; all of them must be of ``kind``
    (if given: ``ACCURACY`` or ``NAVIGATION``; else whichever they are) and say what they ran.

    Folders without ``metrics.json``, stopped jobs and the runs a job dropped itself go into
    ``left_out``, or are logged as warnings where it is None.
    """
    jobs, seen, notes = [], set(), []
    for root in roots:
        found, unfinished = _job_dirs(Path(root))
        notes += [_unfinished(sub) for sub in unfinished]
        for path in found:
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
    (found_kind,) = kinds
    if kind is not None and found_kind != kind:
        raise SweepError(f"these are {found_kind} jobs ({jobs[0].path}, ...); read them with "
                         f"{_COMMAND[found_kind]}")
    complete = []
    for job in jobs:
        if job.status != "complete":
            notes.append(job.stopped())
            continue
        job.check_identity()
        job.overrides  # noqa: B018  (fails here, naming the file, if they cannot be read)
        dropped = job.dropped()
        if dropped is not None:
            notes.append(dropped)
        complete.append(job)
    if not complete:
        raise SweepError("no complete job: " + "; ".join(map(str, notes)))
    _leave_out(notes, left_out)
    return complete


# --- grouping -----------------------------------------------------------------------------------

def _top(key: str) -> str:
    """The first part of a key: ``hydra`` of ``hydra/launcher`` and of ``hydra.job.name``."""
    return re.split(r"[./@]", key, maxsplit=1)[0]


def _lookup(config: dict, key: str) -> Any:
    """``config``'s value at the dotted ``key``, or ``UNSET``."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return UNSET
        node = node[part]
    return node


def _freeze(value: Any) -> str:
    """A value as a hashable, comparable key (lists and dicts included)."""
    return json.dumps(value, sort_keys=True, default=repr)


def format_values(values: Sequence[Any]) -> str:
    """A setting's values of one key as a table cell: ``0.1``, ``true``, ``fig4 / fig5``."""
    return " / ".join(v if isinstance(v, str) else repr(v) if isinstance(v, _Marker)
                      else json.dumps(v) for v in values)


def _sort_key(values: Sequence[Any]) -> tuple:
    """Numbers by value, then everything else by its text."""
    return tuple((0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool)
                 else (1, 0.0, format_values([v])) for v in values)


def _fixed_by_identity(jobs: list[Job], key: str) -> bool:
    """Whether all jobs of one identity have the same value of ``key``: the label says it."""
    seen: dict[str, str] = {}
    return all(seen.setdefault(_freeze(j.identity), _freeze(j.value(key)))
               == _freeze(j.value(key)) for j in jobs)


def varying_keys(jobs: list[Job]) -> list[str]:
    """The keys whose value is not the same in every job, in the order the jobs' overrides
    give them: the default grouping. The run keys (``RUN_KEYS``: seed, first_run, runs, device,
    ...) are never among them: the runs are what a setting pools.

    Jobs written before ``metrics.json`` listed their overrides have none; for them the keys
    are the dotted config keys whose values differ (with a warning), less those that the label
    says already: the keys the identity is read from (``IDENTITY_KEYS``) and any that is the
    same in all jobs of one identity (``agent=dyna_simple`` changes ``model.*`` and
    ``planner.*`` together), and any whose value is a shorter key's wherever it is set
    (``model.alpha`` and ``planner.alpha`` are ``${alpha}``).
    """
    keys: dict[str, None] = {}
    for job in jobs:
        for key in job.overrides or {}:
            if _top(key) not in RUN_KEYS:
                keys.setdefault(key)
    old = [j for j in jobs if j.overrides is None]
    if old:
        log.warning("%d of %d jobs (%s%s) have no 'overrides' in their metrics.json (written "
                    "before jobs recorded them): the keys that vary are read from the "
                    "differences of their configs", len(old), len(jobs), old[0].path,
                    ", ..." if len(old) > 1 else "")
        said = IDENTITY_KEYS[old[0].kind]
        columns = [[_freeze(j.value(k)) for j in jobs] for k in keys]
        unset = _freeze(UNSET)
        differ = _config_differences([j.config for j in jobs])
        for key in sorted(differ, key=lambda k: k.count(".")):  # alpha before model.alpha
            column = [_freeze(j.value(key)) for j in jobs]
            # a key that follows another wherever it is set is its interpolation (${alpha})
            follows = any(all(v in (w, unset) for v, w in zip(column, other, strict=True))
                          for other in columns)
            if key not in said and not _fixed_by_identity(jobs, key) and not follows:
                keys.setdefault(key)
                columns.append(column)
    return [k for k in keys if len({_freeze(j.value(k)) for j in jobs}) > 1]


GROUP_BY_HELP = (
    "comma-separated keys whose values make the rows and curves: keys of the jobs' overrides "
    "as Hydra lists them (alpha, agent, experiment, model), dotted config keys "
    "(model.lambda_x, env.map), or the identity fields agent.planner, agent.model, "
    "agent.update_rule and agent.reward_sources (an accuracy job's model and update_rule are "
    "agent.model and agent.update_rule); rows always keep agents apart, and jobs that ran the "
    "same agent on the same config are one row whichever key tells them apart. Default: the "
    "keys whose value is not the same in every job, the run keys (seed, first_run, runs, "
    "device, ...) excepted")


def add_group_by_option(parser) -> None:
    """``--group-by KEY[,KEY]``, which every tool that makes a row per setting takes."""
    parser.add_argument("--group-by", metavar="KEY[,KEY]", help=GROUP_BY_HELP)


def grouping_keys(jobs: list[Job], group_by: str | None = None) -> list[str]:
    """The keys of ``--group-by`` (``"alpha,model.lambda_x"``), each known to some job, or by
    default ``varying_keys(jobs)``."""
    if group_by is None:
        return varying_keys(jobs)
    keys = [k.strip() for k in group_by.split(",")]
    if any(not k for k in keys) or len(set(keys)) < len(keys):
        raise SweepError(f"--group-by {group_by!r}: give distinct keys separated by commas "
                         "(alpha,model.lambda_x)")
    check_keys(jobs, keys, "--group-by")
    return keys


def check_keys(jobs: list[Job], keys: Iterable[str], option: str) -> None:
    """Fail where no job has a value for one of ``keys`` (of the command-line ``option``),
    naming the keys that can be given."""
    for key in keys:
        if all(j.value(key) is UNSET for j in jobs):
            raise SweepError(
                f"{option}: no job has a value for {key!r}; give a key of the jobs' "
                "overrides, a dotted config key or an identity field (agent."
                + ", agent.".join(AGENT_FIELDS if jobs[0].kind == NAVIGATION
                                  else ("model", "update_rule"))
                + "); the keys that vary across these jobs: "
                + (", ".join(varying_keys(jobs)) or "none"))


def split_by(jobs: list[Job], key: str) -> list[tuple[Any, list[Job]]]:
    """The jobs split by their value of ``key`` (``Job.value``): ``(value, jobs)`` per value,
    numbers by value, then everything else by its text."""
    parts: dict[str, tuple[Any, list[Job]]] = {}
    for job in jobs:
        value = job.value(key)
        parts.setdefault(_freeze(value), (value, []))[1].append(job)
    return sorted(parts.values(), key=lambda part: _sort_key([part[0]]))


def group_settings(jobs: list[Job], keys: Sequence[str] = (),
                   left_out: list[LeftOut] | None = None) -> list[Agent]:
    """The jobs grouped into settings: by identity and by their values of ``keys``; in the
    tables' order (``style.order``, then the values).

    Jobs that ran the same agent on the same config (``Job.what_ran``) are one setting, whatever
    key tells them apart: Fig. 5's Q(0) (``experiment=fig5``) is Fig. 4's. A job whose runs (seed
    and run index) another job of its setting already holds goes into ``left_out`` (or is
    logged, where it is None), if it ran the same config, so that no run is counted twice.
    """
    buckets: dict[tuple, list[Job]] = {}
    for job in jobs:
        point = (_freeze(job.identity), tuple(_freeze(job.value(k)) for k in keys))
        buckets.setdefault(point, []).append(job)
    ran = {id(j): j.what_ran(keys) for j in jobs}
    alike: dict[tuple, list[Job]] = {}
    for (identity, _), part in buckets.items():
        alike.setdefault((identity, frozenset(ran[id(j)] for j in part)), []).extend(part)
    settings = []
    for part in alike.values():
        values = {k: tuple({_freeze(v): v for v in (j.value(k) for j in part)}.values())
                  for k in keys}
        settings.append(Agent(dict(part[0].identity), list(part), values))
    for s in settings:  # the keys that tell a setting from another of the same agent
        s.shown = tuple(k for k in keys if any(
            o.identity == s.identity and _freeze(o.values[k]) != _freeze(s.values[k])
            for o in settings))
    settings.sort(key=lambda s: (style.order(s.identity),
                                 tuple(_sort_key(s.values[k]) for k in keys)))
    notes = []
    for i, s in enumerate(settings):
        s.shade = (sum(o.identity == s.identity for o in settings[:i]),
                   sum(o.identity == s.identity for o in settings))
        part, s.jobs = s.jobs, []
        for job in part:
            # the same runs of the same config; pooled over a key left out of --group-by, runs
            # with the same seed and run index are different runs
            ids = job.ran()
            other = next((j for j in s.jobs if ids is not None and ids & (j.ran() or set())
                          and ran[id(j)] == ran[id(job)]), None)
            if other is not None:
                notes.append(LeftOut(job.path, (
                    f"left out: {s.label} has its runs (same seed and run index: "
                    f"{_runs_text(ids & other.ran())}) from {other.path} already")))
                continue
            s.jobs.append(job)
        if len(s.jobs) > 1:
            log.info("%s: runs of %d jobs pooled (%s)", s.label, len(s.jobs),
                     ", ".join(str(j.path) for j in s.jobs))
            differ = _config_differences([j.config for j in s.jobs])
            if differ:
                log.warning("%s: the pooled jobs' configs differ in %s, though their metrics "
                            "say they are the same agent", s.label, ", ".join(differ))
    _leave_out(notes, left_out)
    return settings


def group_agents(jobs: list[Job], left_out: list[LeftOut] | None = None) -> list[Agent]:
    """The jobs grouped by identity alone (``group_settings`` with no key)."""
    return group_settings(jobs, (), left_out)


def settings(jobs: list[Job], group_by: str | None = None,
             left_out: list[LeftOut] | None = None) -> tuple[list[str], list[Agent]]:
    """The grouping keys (``--group-by``, or the keys that vary) and the settings they make."""
    keys = grouping_keys(jobs, group_by)
    return keys, group_settings(jobs, keys, left_out)


def _runs_text(ids: set[tuple[int, int]]) -> str:
    """``seed 0, runs 0 to 2`` (per seed)."""
    parts = []
    for seed in sorted({s for s, _ in ids}):
        runs = sorted(r for s, r in ids if s == seed)
        span = (f"run {runs[0]}" if len(runs) == 1
                else f"runs {runs[0]} to {runs[-1]}" if runs[-1] - runs[0] + 1 == len(runs)
                else "runs " + ", ".join(map(str, runs)))
        parts.append(f"seed {seed}, {span}")
    return "; ".join(parts)


def _flatten(config: dict, skip: Iterable[str] = RUN_KEYS, prefix: str = "") -> dict:
    flat = {}
    for key, value in config.items():
        if key in skip:
            continue
        if isinstance(value, dict):
            flat.update(_flatten(value, skip, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _config_differences(configs: list[dict]) -> list[str]:
    """The dotted keys whose values are not the same in all ``configs``, the run keys
    (``RUN_KEYS``) excepted."""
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
    for agent, ids in ((first, first_ids), (second, second_ids)):
        if ids is not None and len(set(ids)) < len(ids):
            raise SweepError(f"{where}: {agent.label} holds two runs with the same seed and "
                             "run index (jobs of different configs pooled); pairing needs one "
                             "of each")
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
