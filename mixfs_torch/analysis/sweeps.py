"""A sweep's jobs grouped into settings, the rows of every table, and two settings' runs paired.

A *setting* is one row of a table and one curve of a figure: an agent (its identity, classes
and source digests included: two never pool) with one value of every grouping key, by default
the keys the sweep varies (``data.Sweep.swept``). Jobs that ran the same agent on the same
config are one setting whatever key tells them apart (Fig. 5's Q(0) is Fig. 4's). Its runs are
its distinct (seed, run) pairs: a pair that several of its jobs hold has the same bases and
random streams (``mixfs_torch.seeding``), so it is their mean, counted once, and every table
says so beneath it (``averaged_lines``). Only complete jobs make rows; every other job, and
every run a job dropped, is named under the table with why (``print_left_out``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mixfs_torch.analysis import data, style
from mixfs_torch.analysis.data import (  # noqa: F401  (the verbs name them as sweeps.*)
    ACCURACY,
    COMPLETE,
    DELETED,
    NAVIGATION,
    UNSET,
    Job,
    Sweep,
    SweepError,
    _Marker,
    freeze,
)
from mixfs_torch.identity import label

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LeftOut:
    """A job, or some of its runs, that no row holds, and why."""

    where: Path | str
    why: str
    status: str = ""

    def __str__(self) -> str:
        return f"{self.where}: {self.why}"


def left_out_lines(left_out: Sequence[LeftOut], jobs: int | None = None) -> str:
    """The lines under a table: each job, or runs of a job, that no row holds (each once); with
    ``jobs``, how many of them there are and their statuses."""
    left_out = list({str(item): item for item in left_out}.values())
    head = "Not in the table"
    counted = [item.status for item in left_out if item.status]
    if jobs is not None and counted:
        parts = [f"{counted.count(s)} {s}" for s in dict.fromkeys(counted)]
        head += f" ({len(counted)} of {jobs} jobs: {', '.join(parts)})"
    return "\n".join([f"{head}:", *(f"- {item}" for item in left_out)])


def print_left_out(left_out: Sequence[LeftOut], jobs: int | None = None) -> None:
    """``left_out_lines`` after a blank line, where there are any."""
    if left_out:
        print()
        print(left_out_lines(left_out, jobs))


def format_values(values: Sequence[Any]) -> str:
    """A setting's values of one key as a table cell: ``0.1``, ``true``, ``fig4 / fig5``."""
    return " / ".join(v if isinstance(v, str) else repr(v) if isinstance(v, _Marker)
                      else json.dumps(v) for v in values)


def sort_key(values: Sequence[Any]) -> tuple:
    """Numbers by value, then everything else by its text."""
    return tuple((0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool)
                 else (1, 0.0, format_values([v])) for v in values)


def runs_text(ids: Iterable[tuple[int, int]]) -> str:
    """(seed, run) pairs as ``seed 0: runs 0, 2 to 24; seed 1: run 3``."""
    ids, parts = list(ids), []
    for seed in sorted({s for s, _ in ids}):
        runs = sorted(r for s, r in ids if s == seed)
        spans = [[runs[0], runs[0]]]
        for run in runs[1:]:
            if run == spans[-1][1] + 1:
                spans[-1][1] = run
            else:
                spans.append([run, run])
        text = ", ".join(f"{a}" if a == b else f"{a} to {b}" for a, b in spans)
        parts.append(f"seed {seed}: run{'s' if len(runs) > 1 else ''} {text}")
    return "; ".join(parts)


def load(dirs: Iterable[str | Path], kind: str | None = None,
         left_out: list[LeftOut] | None = None) -> Sweep:
    """The jobs of the sweep (or job) directories ``dirs`` (``data.read``), those with metrics
    of ``kind`` where given. Every job not complete, and every run a job dropped, goes into
    ``left_out`` with why (or is logged, where it is None). Fails where the directories hold no
    job, nothing can be read, or no job is complete."""
    sweep = data.read(list(dirs))
    found = sweep.kind
    if kind is not None and found is not None and found != kind:
        first = next(j for j in sweep.jobs if j.kind == found)
        raise SweepError(f"these are {found} jobs ({first.path}, ...); read them with python -m "
                         f"mixfs_torch.analysis {'fig2' if found == ACCURACY else 'navigation'}")
    notes = []
    for job in (j for j in sweep.jobs if j.status != COMPLETE):
        why = f"{job.status}: {job.reason}" if job.reason else job.status
        if job.status == data.NOT_STARTED:
            why = f"not started ({' '.join(job.overrides) or 'no overrides'})"
        elif job.reason.startswith(job.status):
            why = job.reason
        notes.append(LeftOut(job.folder, why, job.status))
    for job in sweep.complete():
        if dropped := (job.metrics or {}).get("dropped_runs") or []:
            runs = job.config.get("runs")
            what = "; ".join(f"run {d.get('run')}: {data.nonfinite(d)}" if isinstance(d, dict)
                             else str(d) for d in dropped)
            of = f" of its {runs}" if isinstance(runs, int) else ""
            notes.append(LeftOut(job.path, f"{len(dropped)}{of} runs dropped by the job itself "
                                           f"(on_nonfinite=drop; {what}); the others are kept"))
    if not sweep.complete():
        if not sweep.jobs:
            raise SweepError(f"{', '.join(map(str, sweep.roots))}: no job or sweep in it: no "
                             "metrics.json, .hydra/ or multirun.yaml in it or in any folder "
                             "below it; is this a Hydra multirun directory or a job's?")
        if all(j.status == data.UNREADABLE for j in sweep.jobs):
            raise SweepError("nothing here can be read: " + "; ".join(j.reason
                                                                     for j in sweep.jobs))
        raise SweepError("no complete job: " + "; ".join(map(str, notes)))
    if left_out is None:
        for item in notes:
            log.warning("%s", item)
    else:
        left_out.extend(notes)
    return sweep


# --- grouping -----------------------------------------------------------------------------------

@dataclass
class Setting:
    """The complete jobs of one setting and their rows of ``load``'s frame: ``name`` the
    identity's label in its sweep (``data.labels``), ``values`` each grouping key's values over
    the jobs, ``shown`` the keys its label names, ``shade`` its place among the settings of its
    identity (``style.agent_style``)."""

    identity: dict[str, Any]
    jobs: list[Job] = field(default_factory=list)
    values: dict[str, tuple] = field(default_factory=dict)
    shown: tuple[str, ...] = ()
    shade: tuple[int, int] = (0, 1)
    frame: Any = None  # pd.DataFrame
    name: str = ""

    @property
    def label(self) -> str:
        """``name``, then ``key=value`` of the keys ``shown``: ``Dyna-MG(MixFS), alpha=0.1``."""
        return ", ".join([self.name or label(self.identity),
                          *(f"{k}={format_values(self.values[k])}" for k in self.shown)])

    @property
    def look(self) -> dict[str, str]:
        """``{"color", "linestyle"}`` of its curve."""
        return style.agent_style(self.identity, *self.shade)

    def table(self, value: str) -> pd.DataFrame:
        """``value`` (``return`` by ``episode``, ``rms`` by ``N_smp1``) per (seed, run) pair,
        the mean over the jobs that hold it; fails where the jobs' lengths differ."""
        x = "episode" if value == "return" else "N_smp1"
        rows = self.frame.dropna(subset=[x])
        lengths = rows.groupby(["job", "seed", "run"], sort=False).size()
        per_job = lengths.groupby(level="job", sort=False).min()
        files = {j.id: j.file for j in self.jobs}
        if per_job.nunique() > 1:
            raise SweepError(f"{self.label}: the jobs disagree on the number of {x}s: "
                             + ", ".join(f"{files[j]} has {n}" for j, n in per_job.items()))
        return rows.pivot_table(index=["seed", "run"], columns=x, values=value, aggfunc="mean")

    def stack(self, key: str) -> np.ndarray:
        """``metrics[key]`` (``returns`` ``[R, E]``, ``rms_runs`` ``[R, N]``) as ``table``'s."""
        return self.table("return" if key == "returns" else "rms").to_numpy(dtype=np.float64)

    def run_ids(self, key: str = "returns") -> list[tuple[int, int]]:
        """``(seed, run)`` of every row of ``stack(key)``."""
        index = self.table("return" if key == "returns" else "rms").index
        return [(int(s), int(r)) for s, r in index]

    @property
    def n_samples(self) -> np.ndarray:
        return self.table("rms").columns.to_numpy(dtype=np.float64)

    def shared(self) -> dict[tuple[int, int], list[str]]:
        """The (seed, run) pairs that several of its jobs hold, with those jobs' ids."""
        pairs = self.frame[["job", "seed", "run"]].dropna().drop_duplicates()
        held = pairs.groupby(["seed", "run"], sort=True)["job"].agg(list)
        return {(int(s), int(r)): jobs for (s, r), jobs in held.items() if len(jobs) > 1}


def averaged_text(lines: Sequence[str]) -> str:
    """``averaged_lines`` under their heading."""
    return "\n".join(["Runs that several jobs of a row hold (the same seed and run index: the "
                      "same basis and random streams) are each their mean, counted once:",
                      *(f"- {line}" for line in lines)])


def averaged_lines(settings: Sequence[Setting], sweep: Sweep) -> list[str]:
    """A line for every setting whose jobs share runs: which jobs, and which runs."""
    lines = []
    for s in settings:
        if not (shared := s.shared()):
            continue
        ids = list(dict.fromkeys(j for jobs in shared.values() for j in jobs))
        jobs = [j for j in s.jobs if j.id in ids]
        apart = [k for k in sweep.swept if len({freeze(j.value(k)) for j in jobs}) > 1]
        names = ([", ".join(f"{k}={format_values([j.value(k)])}" for k in apart) for j in jobs]
                 if apart else [j.id for j in jobs])
        lines.append(f"{s.label}: {len(jobs)} jobs ({'; '.join(names)}) hold the same "
                     f"{len(shared)} runs ({runs_text(shared)})")
    return lines


def print_notes(settings: Sequence[Setting], sweep: Sweep, left_out: Sequence[LeftOut]) -> None:
    """Under a table: the runs that several jobs of its rows hold, and every job no row holds."""
    averaged = averaged_lines(settings, sweep)
    if averaged:
        print(f"\n{averaged_text(averaged)}")
    print_left_out(left_out, jobs=len(sweep.jobs))


def identity_fields(kind: str | None) -> list[str]:
    """The identity fields of a kind of job, as ``--group-by`` and ``--pair`` take them after
    ``agent.``: ``planner``, ``model``, ..., ``model_class``, ``model_source``."""
    own = data.AGENT_FIELDS if kind == NAVIGATION else ("model", "update_rule")
    parts = data.CODE_PARTS[kind or NAVIGATION]
    return [*own, *(f"{part}_{name}" for part in parts for name in ("class", "source"))]


def check_keys(sweep: Sweep, jobs: Sequence[Job], keys: Iterable[str], option: str) -> None:
    """Fail where no job of ``jobs`` has a value for one of ``keys`` (of ``option``), naming
    the keys that can be given."""
    for key in keys:
        if all(j.value(key) is UNSET for j in jobs):
            raise SweepError(
                f"{option}: no job has a value for {key!r}; give a key of the jobs' "
                "overrides, a dotted config key or an identity field (agent."
                + ", agent.".join(identity_fields(sweep.kind))
                + "); the keys that vary across these jobs: "
                + (", ".join(sweep.swept) or "none"))


def split_by(jobs: Sequence[Job], key: str) -> list[tuple[Any, list[Job]]]:
    """``(value, jobs)`` per value of ``key`` (``Job.value``), in ``sort_key``'s order."""
    parts: dict[str, tuple[Any, list[Job]]] = {}
    for job in jobs:
        value = job.value(key)
        parts.setdefault(freeze(value), (value, []))[1].append(job)
    return sorted(parts.values(), key=lambda part: sort_key([part[0]]))


def group_settings(sweep: Sweep, keys: Sequence[str] = (),
                   jobs: Sequence[Job] | None = None) -> list[Setting]:
    """The complete jobs (or ``jobs``) grouped by identity and values of ``keys``, two groups
    of one agent that ran the same configs (``Job.fingerprint``) one; in the tables' order
    (``style.order``, then the values)."""
    import pandas as pd

    jobs = list(sweep.complete() if jobs is None else jobs)
    info = pd.DataFrame({"job": [j.id for j in jobs],
                         "identity": [freeze(j.identity) for j in jobs],
                         "point": [freeze([j.value(k) for k in keys]) for j in jobs],
                         "ran": [j.fingerprint(keys) for j in jobs]})
    ran = info.groupby(["identity", "point"], sort=False)["ran"].agg(frozenset)
    info["alike"] = [ran[i, p] for i, p in zip(info["identity"], info["point"], strict=True)]
    by_id, frame, settings = {j.id: j for j in jobs}, sweep.frame, []
    for members in info.groupby(["identity", "alike"], sort=False)["job"].agg(list):
        part = [by_id[j] for j in members]
        values = {k: tuple({freeze(v): v for v in (j.value(k) for j in part)}.values())
                  for k in keys}
        rows = frame[frame["job"].isin(members) & (frame["status"] == COMPLETE)]
        settings.append(Setting(dict(part[0].identity), part, values, frame=rows,
                                name=sweep.label(part[0].identity)))
    for s in settings:  # the keys that tell a setting from another of the same agent
        s.shown = tuple(k for k in keys if any(
            o.identity == s.identity and freeze(o.values[k]) != freeze(s.values[k])
            for o in settings))
    settings.sort(key=lambda s: (style.order(s.identity),
                                 tuple(sort_key(s.values[k]) for k in keys)))
    for i, s in enumerate(settings):
        s.shade = (sum(o.identity == s.identity for o in settings[:i]),
                   sum(o.identity == s.identity for o in settings))
        if len(s.jobs) > 1:
            log.info("%s: runs of %d jobs pooled (%s)", s.label, len(s.jobs),
                     ", ".join(str(j.path) for j in s.jobs))
            if differ := data.config_differences(s.jobs):
                log.warning("%s: the pooled jobs' configs differ in %s, though their metrics "
                            "say they are the same agent", s.label, ", ".join(differ))
    return settings


def group_agents(sweep: Sweep, jobs: Sequence[Job] | None = None) -> list[Setting]:
    """The complete jobs (or ``jobs``) grouped by identity alone."""
    return group_settings(sweep, (), jobs)


def settings(sweep: Sweep, group_by: str | None = None) -> tuple[list[str], list[Setting]]:
    """The grouping keys (``--group-by``'s, each known to some complete job, else the keys the
    sweep varies) and the settings they make of the complete jobs."""
    keys = sweep.swept
    if group_by is not None:
        keys = [k.strip() for k in group_by.split(",")]
        if any(not k for k in keys) or len(set(keys)) < len(keys):
            raise SweepError(f"--group-by {group_by!r}: give distinct keys separated by commas "
                             "(alpha,model.lambda_x)")
        check_keys(sweep, sweep.complete(), keys, "--group-by")
    return keys, group_settings(sweep, keys)


def _setting_labels(sweep: Sweep) -> dict[str, str]:
    """Each complete job's default setting (by the keys the sweep varies), by job id."""
    return {j.id: s.label for s in group_settings(sweep, sweep.swept) for j in s.jobs}


def observations(sweep: Sweep) -> pd.DataFrame:
    """``load``'s frame: ``data.observation_frame`` with every job's ``setting``."""
    frame = sweep.frame.copy()
    frame["setting"] = frame["job"].map(_setting_labels(sweep)).astype(object)
    return frame


def job_rows(sweep: Sweep) -> pd.DataFrame:
    """``jobs``' frame: ``data.job_frame`` with every job's ``setting``."""
    return data.job_frame(sweep, _setting_labels(sweep))


def last_episodes(jobs: Iterable[Job], override: int | None = None) -> int:
    """The "last episodes" window: ``override``, else the jobs' ``config.last_episodes``, which
    must then be the same in all of them."""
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


def pair_runs(first: Setting, second: Setting, key: str,
              where: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Rows ``(i, j)`` of ``first.stack(key)`` and ``second.stack(key)`` whose runs have the
    same (seed, run index), and so the same basis and random streams, in ``first``'s order;
    None where they share none."""
    import pandas as pd

    a, b = first.run_ids(key), second.run_ids(key)
    j = pd.MultiIndex.from_tuples(b, names=["seed", "run"]).get_indexer(
        pd.MultiIndex.from_tuples(a, names=["seed", "run"]))
    i = np.flatnonzero(j >= 0)
    if not i.size:
        log.warning("%s: the two share no run (seed, run index); no paired difference", where)
        return None
    if i.size < max(len(a), len(b)):
        log.warning("%s: only %d runs pair up (same seed and run index); the paired difference "
                    "uses those", where, i.size)
    return i, j[i]
