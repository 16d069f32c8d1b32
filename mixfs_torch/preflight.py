"""Every job of a sweep checked before the first one starts.

A multirun (``-m``) is refused whole when any of its jobs would be: ``SweepCheck``, a Hydra
callback (``conf/hydra/default.yaml``), composes every job of the grid in the launching process
and makes each refusal the job itself would make before its first step (every value's rule, the
task's and the features' own checks, the units limit, the memory estimate). If any job is
refused, nothing starts: the command exits with status 2 and one line per refused job, naming
its number, its overrides and the rules it breaks (after the first ten, a count by key), and no
folder is made. The check is the same for every launcher (the basic one, ``local``,
``local_submitit`` and ``slurm``, before it submits), because it runs before the launcher
is asked for anything.

Where the jobs run on other machines (``hydra/launcher=slurm``), what depends on the machine
(whether a GPU is visible, the memory free) is the job's machine's: it is checked as each job
starts there, and the launching process checks the rest. A sweeper other than Hydra's basic one
(an optimiser's) chooses its jobs as it goes: each of them is checked as it starts.
Slurm's launcher on a machine outside a Slurm cluster (no ``srun``) is refused in one line
once the values pass (``cannot_submit``), and ``--check`` says so under its own line.

``python -m mixfs_torch.navigate --check ...`` (with or without ``-m``) checks the job or every
job of the sweep and stops there: exit status 0 where every one is allowed, 2 with the refusals
otherwise; nothing runs and no folder is made.

A grid of thousands of jobs is checked in seconds: the configs of jobs that differ only in
values (``th2=0.1,0.2,..``, not in a group such as ``model=``) are composed once, and each job's
values are set on a copy of that config as Hydra sets them (``OmegaConf.update`` of each plain
``key=value``); a job with any other kind of override is composed whole. The task and the
features are made once per distinct task config, for one run on the CPU.
"""

from __future__ import annotations

import copy
import itertools
import json
import logging
import re
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

log = logging.getLogger(__name__)

#: set by ``--check`` on the command line (``cli.checked``): check the jobs, run none
CHECK_ONLY = False
#: refused jobs listed one by one before the rest are counted by key
SHOWN = 10
#: the sweeper whose grid is known before it starts (Hydra's basic sweeper)
BASIC_SWEEPER = "BasicSweeper"
#: launchers whose jobs run on other machines: the machine's own checks are left to the job
ELSEWHERE = ("SlurmLauncher",)


# --- the grid ---------------------------------------------------------------------------------

def points(overrides: Sequence[Any]) -> list[list[str]]:
    """The jobs of a sweep as Hydra's basic sweeper makes them, from its parsed ``overrides``
    (the preset's ``hydra.sweeper.params`` first, then the command line's): a later override of
    a key replaces an earlier one in its place, each sweep gives one ``key=value`` per value,
    and the jobs are the product of the keys' values, in order (job ``n`` is the product's
    ``n``-th). A sweep that is not a list or a range (an interval) is refused (``ValueError``),
    as the basic sweeper refuses it."""
    per_key: dict[str, list[str]] = {}
    for o in overrides:
        key = o.get_key_element()
        if not o.is_sweep_override():
            per_key[key] = [f"{key}={o.get_value_element_as_str()}"]
        elif o.is_discrete_sweep():
            per_key[key] = [f"{key}={value}" for value in o.sweep_string_iterator()]
        else:
            raise ValueError(f"{o.input_line}: a sweep of lists and ranges only (Hydra's basic "
                             "sweeper does not take an interval)")
    return [list(job) for job in itertools.product(*per_key.values())]


def override_dirname(overrides: Sequence[Any], exclude_keys: Sequence[str], item_sep: str,
                     kv_sep: str) -> str:
    """``hydra.job.override_dirname`` of a job with the parsed ``overrides``: their texts but
    those of ``exclude_keys``, sorted, joined by ``item_sep``, each ``=`` written ``kv_sep``."""
    lines = sorted(o.input_line for o in overrides if o.key_or_group not in exclude_keys)
    return item_sep.join(lines).replace("=", kv_sep)


def sweep_overrides(config: DictConfig) -> list[str]:
    """What Hydra's basic sweeper expands for the sweep of ``config`` (its master config, or
    the ``multirun.yaml`` it saved): ``hydra.sweeper.params`` as ``key=value``, then the
    command line's overrides."""
    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    return [f"{k}={v}" for k, v in params.items()] + \
        list(OmegaConf.select(config, "hydra.overrides.task") or [])


# --- checking every job -----------------------------------------------------------------------

@dataclass
class Refused:
    """One job that would be refused: its number in the sweep, its overrides and the lines."""

    number: int
    overrides: list[str]
    lines: list[str]

    def text(self, shown: Sequence[str]) -> str:
        named = [o for o in self.overrides if o.split("=", 1)[0].lstrip("+~") in shown] or \
            self.overrides
        return f"job {self.number} ({' '.join(named)}): {'; '.join(self.lines)}"


@dataclass
class Check:
    """The check of one sweep's jobs: ``check(job_cfg, here)`` is the app's (what a job refuses
    before its first step), ``here`` whether the jobs run on this machine."""

    config: DictConfig
    check: Callable[[DictConfig, bool, dict], None]
    here: bool = True
    _made: dict = field(default_factory=dict)  # what the app's check makes once per task
    _hydra: DictConfig | None = None  # the config ``HydraConfig`` holds now

    def refusals(self, jobs: Sequence[Sequence[str]]) -> list[Refused]:
        """The jobs (each a list of overrides) that would be refused, in order."""
        from hydra.core.override_parser.overrides_parser import OverridesParser

        from mixfs_torch.config import ConfigError
        from mixfs_torch.refusals import type_refusals

        loader = GlobalHydra.instance().config_loader()
        parser = OverridesParser.create(config_loader=loader)
        groups = _groups(loader)
        config_name = self.config.hydra.job.config_name
        composed: dict[tuple[str, ...], DictConfig | BaseException] = {}
        saved = HydraConfig.instance().cfg
        found = []
        try:
            for number, job in enumerate(jobs):
                parsed = parser.parse_overrides(list(job))
                lines = type_refusals(config_name, parsed)
                if not lines:
                    try:
                        self.check(self._config(job, parsed, groups, composed), self.here,
                                   self._made)
                    except ConfigError as err:
                        lines = str(err).splitlines()
                    except Exception as err:  # noqa: BLE001  (Hydra's composition, say)
                        lines = [_first_line(err)]
                if lines:
                    found.append(Refused(number, [o for o in job if not o.startswith("hydra")],
                                         lines))
        finally:
            HydraConfig.instance().cfg, self._hydra = saved, None
        return found

    def _config(self, job: Sequence[str], parsed: list, groups: set[str],
                composed: dict) -> DictConfig:
        """The job's config as its launcher composes it, with ``HydraConfig`` set to it: the
        config of the job's group choices composed once, its plain values set on a copy."""
        values = [o for o in parsed if _plain_value(o, groups)]
        rest = tuple(o.input_line for o in parsed if o not in values)
        if rest not in composed:
            try:
                composed[rest] = self._compose(list(rest))
            except Exception as err:  # noqa: BLE001  (said by the job that needs it)
                composed[rest] = err
        base = composed[rest]
        if isinstance(base, BaseException):
            raise base
        sweep_config, task = base
        cfg = copy.deepcopy(task)
        try:
            for o in values:
                OmegaConf.update(cfg, o.key_or_group, o.value(), merge=True)
        except Exception:  # noqa: BLE001  (a key that is not there: compose it as Hydra does)
            sweep_config, cfg = self._compose(list(job))
        if sweep_config is not self._hydra:  # (it copies Hydra's part: once per composition)
            HydraConfig.instance().set_config(sweep_config)
            self._hydra = sweep_config
        return cfg

    def _compose(self, overrides: list[str]) -> tuple[DictConfig, DictConfig]:
        """Hydra's config of a job of this sweep (as its launcher makes it), and the job's own
        part of it."""
        loader = GlobalHydra.instance().config_loader()
        sweep_config = loader.load_sweep_config(self.config, overrides)
        task = copy.deepcopy(sweep_config)
        with read_write(task), open_dict(task):
            del task["hydra"]
        return sweep_config, task


def _groups(loader: Any) -> set[str]:
    """Every config group of the search path, nested ones as ``hydra/launcher``."""
    found: set[str] = set()
    todo = [""]
    while todo:
        parent = todo.pop()
        for name in loader.list_groups(parent):
            full = f"{parent}/{name}" if parent else name
            found.add(full)
            todo.append(full)
    return found


def _plain_value(o: Any, groups: set[str]) -> bool:
    """A ``key=value`` that sets a value (no ``+``, ``~``, package or group, not Hydra's)."""
    return not (o.is_add() or o.is_force_add() or o.is_delete() or o.package is not None
                or o.is_hydra_override() or o.key_or_group in groups)


def _first_line(err: BaseException) -> str:
    """The first line that says what is wrong: the cause's, where Hydra wraps it."""
    seen: BaseException | None = err
    while seen is not None and seen.__cause__ is not None:
        seen = seen.__cause__
    text = str(seen or err).strip().splitlines()
    return text[0] if text else type(err).__name__


def report(refused: Sequence[Refused], total: int, shown: Sequence[str]) -> str:
    """The refusal of a sweep: a heading, one line per refused job (the first ``SHOWN``), and
    the rest counted by the keys they break."""
    lines = [f"the sweep is refused before any job starts: {len(refused)} of its {total} jobs "
             "would be refused"]
    lines += [r.text(shown) for r in refused[:SHOWN]]
    rest = refused[SHOWN:]
    if rest:
        keys = Counter(k for r in rest for k in dict.fromkeys(_KEY.findall("; ".join(r.lines))))
        by_key = ", ".join(f"{n} for '{k}'" for k, n in keys.most_common())
        lines.append(f"... and {len(rest)} more jobs refused" + (f": {by_key}" if by_key else ""))
    return "\n".join(lines)


_KEY = re.compile(r"config key '([^']+)'")


def _swept(jobs: Sequence[Sequence[str]]) -> list[str]:
    """The keys that take more than one value across the jobs."""
    values: dict[str, set[str]] = {}
    for job in jobs:
        for o in job:
            key, _, value = o.partition("=")
            values.setdefault(key.lstrip("+~"), set()).add(value)
    return [k for k, v in values.items() if len(v) > 1]


# --- the callback -----------------------------------------------------------------------------

#: the check of what a job of each app refuses before its first step, by its primary schema
CHECKS: Mapping[str, str] = {"ControlConfig": "mixfs_torch.experiments.control:preflight",
                             "AccuracyConfig": "mixfs_torch.experiments.accuracy:preflight"}


class SweepCheck(Callback):
    """Refuses a multirun whose grid holds a job that would be refused, before any job starts
    (a Hydra callback; ``conf/hydra/default.yaml`` lists it first)."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        started = time.perf_counter()
        sweeper = str(OmegaConf.select(config, "hydra.sweeper._target_") or "")
        check = _app_check(config)
        unknown = (f"the sweeper {sweeper} chooses its jobs as it goes: each is checked as it "
                   "starts" if not sweeper.endswith(BASIC_SWEEPER) else
                   "a primary config of one's own: each job is checked as it starts"
                   if check is None else None)
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
        cannot = cannot_submit(launcher)  # said once the values are checked, where they can be
        if unknown is not None:
            if CHECK_ONLY:
                _refuse(f"{unknown}, so --check cannot check them")
            if cannot:
                _refuse(cannot)
            log.info("%s", unknown)
            return
        from hydra.core.override_parser.overrides_parser import OverridesParser

        loader = GlobalHydra.instance().config_loader()
        try:
            given = OverridesParser.create(config_loader=loader).parse_overrides(
                sweep_overrides(config))
            jobs = points(given)
        except Exception as err:  # noqa: BLE001  (Hydra's sweeper says it again, its way)
            _refuse(f"the sweep cannot be expanded: {_first_line(err)}")
        here = not launcher.endswith(ELSEWHERE)
        refused = Check(config, check, here).refusals(jobs)
        seconds = time.perf_counter() - started
        if refused:
            _refuse(report(refused, len(jobs), _swept(jobs)))
        where = "" if here else (" (what depends on the machine, a GPU and the memory, is "
                                 "checked as each job starts where it runs)")
        said = f"{len(jobs)} job{'s' if len(jobs) != 1 else ''} checked before the first " \
               f"starts: every value allowed ({seconds:.1f} s){where}"
        if CHECK_ONLY:
            sys.stdout.write(f"{said}; --check: none is run\n"
                             + (f"{cannot}\n" if cannot else ""))
            sys.exit(0)
        if cannot:
            _refuse(cannot)
        log.info("%s", said)


def cannot_submit(launcher: str) -> str | None:
    """Why the launcher ``launcher`` (its ``_target_``) cannot send jobs from this machine, in
    one line; None where it can. Slurm's launcher submits through Slurm, which a machine
    outside a cluster lacks (submitit's own test: ``srun`` on the ``PATH``); every other
    launcher of the package runs its jobs here."""
    if not launcher.endswith(ELSEWHERE):
        return None
    from submitit import SlurmExecutor

    if SlurmExecutor.affinity() > 0:
        return None
    return ("hydra/launcher=slurm: this machine is not in a Slurm cluster (no srun on its PATH), "
            "so no job can be submitted from here; run the sweep on the cluster, or here with "
            "hydra/launcher=local (or hydra/launcher=local_submitit, the cluster's path on this "
            "machine)")


def _app_check(config: DictConfig) -> Callable[[DictConfig, bool, dict], None] | None:
    """The app's check, by the primary schema of ``config``; None for a config of one's own."""
    import importlib

    kind = OmegaConf.get_type(config)
    target = CHECKS.get(getattr(kind, "__name__", ""))
    if target is None:
        return None
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _refuse(text: str) -> None:
    """The refusal on stderr, and exit status 2: nothing has started."""
    sys.stderr.write(text + "\n")
    sys.exit(2)


def json_key(*parts: Any) -> str:
    """A key for what is made once per distinct config: the parts as sorted JSON."""
    plain = [OmegaConf.to_container(p, resolve=True) if OmegaConf.is_config(p) else p
             for p in parts]
    return json.dumps(plain, sort_keys=True, default=str)
