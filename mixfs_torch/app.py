"""What the Hydra entry points share: the config directory, clean exits, clean directories."""

from __future__ import annotations

import logging
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.types import RunMode
from omegaconf import DictConfig

from mixfs_torch.config import ConfigError

log = logging.getLogger(__name__)

#: the primary configs, the groups and the presets (an absolute path, so that the console
#: scripts, which import the apps instead of running them as ``-m``, find them too)
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "conf")


class BadConfig(CompactHydraException):
    """A sweep's job whose config has a bad value: Hydra marks that job failed, runs the others,
    and at the end shows this message alone (no traceback)."""


class JobStopped(RuntimeError):
    """A job that stopped early on purpose (a signal, a numerical guard); ``exit_code`` is what
    the process returns, after the job saved what it had."""

    exit_code = 1


def run_job(cfg: DictConfig, train: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """``train(cfg, output_dir)``, which checks every value before any work.

    A bad value logs one line per bad key, naming it, its value and what is allowed; the output
    directory Hydra made for the job is removed again when it holds nothing but Hydra's own
    record. A single job then exits with status 2, and a job that stops on purpose with its
    ``exit_code`` (130 for SIGINT, 143 for SIGTERM). In a sweep the error is raised instead, so
    that Hydra marks this one job failed and the other jobs of the sweep still run; a bad value
    is raised as ``BadConfig``, whose message Hydra prints without a traceback when the sweep
    ends (with its own status, 1).
    """
    hydra_cfg = HydraConfig.get()
    output_dir = Path(hydra_cfg.runtime.output_dir)
    sweep = hydra_cfg.mode == RunMode.MULTIRUN
    try:
        return train(cfg, output_dir=output_dir)
    except ConfigError as err:
        for line in str(err).splitlines():
            log.error("%s", line)
        _remove_if_empty(output_dir, Path(hydra_cfg.sweep.dir) if sweep else output_dir.parent)
        if sweep:
            raise BadConfig(f"job {hydra_cfg.job.num} ({hydra_cfg.job.override_dirname}): "
                            f"{err}") from None
        sys.exit(2)
    except JobStopped as err:
        log.error("%s", err)
        if sweep:
            raise
        sys.exit(err.exit_code)


def _remove_if_empty(output_dir: Path, top: Path) -> None:
    """Remove a job directory that holds only ``.hydra/`` and the job's log, and the folders
    above it, up to ``top``, that this leaves empty."""
    if not output_dir.is_dir():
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
