"""What several test files share (pytest puts this folder on the import path)."""

from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import importlib
import io
import logging
import os
import shutil
import subprocess
import sys
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = str(ROOT / "conf")
CPU, F64 = torch.device("cpu"), torch.float64


#: every config ``compose`` made, by what it was made of: Hydra composes the same files and
#: overrides into the same config, and a test gets a copy of its own
_COMPOSED: dict[tuple, DictConfig] = {}


def compose(app: str, *overrides: str, hydra: bool = False, **values: Any) -> DictConfig:
    """The real config of ``app`` (``conf/<app>.yaml``) with ``overrides``, as the command line
    gives them. ``values`` shrink it (``runs=2, tensorboard=False``): each is set inside
    ``open_dict`` unless an override sets that key itself. ``hydra=True`` gives Hydra's own
    config (``hydra.*``, whose ``runtime.cwd`` is the working directory) beside the app's.
    Each distinct config is composed once per process (about a fifth of a second each)."""
    key = (app, overrides, hydra, os.getcwd() if hydra else None)
    GlobalHydra.instance().clear()  # as after a composition, whether made or found
    if key not in _COMPOSED:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            _COMPOSED[key] = hydra_compose(app, overrides=list(overrides),
                                           return_hydra_config=hydra)
    cfg = copy.deepcopy(_COMPOSED[key])
    given = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
    with open_dict(cfg):
        for key, value in values.items():
            if key not in given:
                cfg[key] = value
    return cfg


def compiled_kernels():
    """The float64 compiled kernels, or None where no C compiler builds them."""
    from mixfs_torch import kernels

    return kernels.load(F64)


def on_path(path: str, *parts):
    """``parts`` (modules, with their submodules) put on ``path``: ``"torch"`` or
    ``"compiled"``; every part that has a twin is checked to have taken it, so that a part
    whose twin refused it cannot run torch in a test that means the compiled path. Returns the
    parts (the one part where one is given)."""
    from mixfs_torch import kernels

    chosen = {"torch": None, "compiled": compiled_kernels()}[path]
    assert path == "torch" or chosen is not None, "no compiled kernels here"
    kernels.attach(*parts, kernels=chosen)
    for part in parts:
        for sub in part.modules() if isinstance(part, torch.nn.Module) else [part]:
            if hasattr(sub, "kernels"):
                assert sub.kernels is chosen, (
                    f"{type(sub).__name__} is not on the {path} path: "
                    f"{kernels.twins.refusal(sub)}")
    return parts[0] if len(parts) == 1 else parts


def rollout(cfg: DictConfig):
    """The ``Rollout`` of a navigation config, on the CPU in float64, without a job around it."""
    from mixfs_torch.experiments.control import rollout_from_config

    return rollout_from_config(cfg, CPU, F64)


@contextlib.contextmanager
def _logging_kept():
    """Every logger as it was before, whatever ran inside: Hydra configures logging for each job
    it runs (its handlers on the root logger, a log file in the job's folder), which must not
    outlive an app run in the tests' own process."""
    def loggers() -> list[logging.Logger]:
        return [logging.getLogger(), *(lg for lg in logging.Logger.manager.loggerDict.values()
                                       if isinstance(lg, logging.Logger))]

    saved = {lg: (lg.handlers[:], lg.level, lg.propagate, lg.disabled) for lg in loggers()}
    try:
        yield
    finally:
        for lg in loggers():
            handlers, level, propagate, disabled = saved.get(lg, ([], logging.NOTSET, True, False))
            for handler in lg.handlers:
                if handler not in handlers:
                    handler.close()
            lg.handlers[:] = handlers
            lg.setLevel(level)
            lg.propagate, lg.disabled = propagate, disabled


def run_main(app: str, *overrides: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``python -m mixfs_torch.<app> <overrides>`` run by the app's own ``main`` in this process,
    its command line in ``sys.argv`` as ``python -m`` gives it and the working directory
    ``cwd``: its exit status, stdout and stderr, as ``run_app`` gives a process's. What a
    separate process would add is its start and torch's import; ``run_app`` keeps that for the
    tests of a real process's exit."""
    module = importlib.import_module(f"mixfs_torch.{app}")
    argv, here, code = sys.argv, os.getcwd(), 0
    out, err = io.StringIO(), io.StringIO()
    sys.argv = [module.__file__, *overrides]
    try:
        if cwd is not None:
            os.chdir(cwd)
        with _logging_kept(), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                module.main()
            except SystemExit as stop:  # as the interpreter turns it into an exit status
                if isinstance(stop.code, str):
                    err.write(stop.code + "\n")
                code = 1 if isinstance(stop.code, str) else stop.code or 0
            except Exception:  # what an uncaught exception does to a process
                err.write(traceback.format_exc())
                code = 1
    finally:
        sys.argv = argv
        os.chdir(here)
        GlobalHydra.instance().clear()
    return subprocess.CompletedProcess(["python", "-m", f"mixfs_torch.{app}", *overrides], code,
                                       out.getvalue(), err.getvalue())


class AppCases(Mapping):
    """Each case (``{"app", "overrides", "dir"}``) of ``cases``, by its key, run by
    ``run_main`` when a test first asks for it: its exit status, stderr, stdout and whether its
    job folder is left. A module's fixture of these is one per xdist worker, and each worker
    runs only the cases of its own tests, one after another in its own process."""

    def __init__(self, cases: dict[Any, dict[str, Any]], cwd: Path) -> None:
        self.cases, self.cwd, self.done = cases, Path(cwd), {}

    def __getitem__(self, key: Any) -> dict[str, Any]:
        if key not in self.done:
            case = self.cases[key]
            run = run_main(case["app"], *case["overrides"], cwd=self.cwd)
            self.done[key] = {"code": run.returncode, "stderr": run.stderr,
                              "stdout": run.stdout, "job_dir_left": os.path.exists(case["dir"])}
        return self.done[key]

    def __iter__(self):
        return iter(self.cases)

    def __len__(self) -> int:
        return len(self.cases)


def run_app(app: str, tmp_path: Path, *overrides: str,
            timeout: float = 180) -> subprocess.CompletedProcess:
    """``python -m mixfs_torch.<app> <overrides>`` as a user runs it, the job in tmp_path/job."""
    return subprocess.run([sys.executable, "-m", f"mixfs_torch.{app}", *overrides,
                           f"hydra.run.dir={tmp_path / 'job'}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


def doc_block(page: Path, name: str) -> str:
    """The code block of a page between ``<!-- name -->`` and ``<!-- /name -->``, without its
    fences."""
    text = page.read_text()
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    assert begin in text and end in text, f"{page.name} has no {name} block"
    block = text.split(begin, 1)[1].split(end, 1)[0].strip()
    assert block.startswith("```python\n") and block.endswith("```"), block[:40]
    return block.removeprefix("```python\n").removesuffix("```").strip()


#: the sizes a sweep runs at in the tests (``tiny_sweep``), by app; no TensorBoard events (the
#: tests of the logs write and read their own)
TINY = {"accuracy": ["runs=2", "n_samples=[10,20]", "tensorboard=false"],
        "navigate": ["runs=2", "episodes=2", "tensorboard=false"],
        "control": ["runs=2", "episodes=2", "tensorboard=false"]}
#: a preset's own shrinking beside TINY: the suite's 6-D Acrobot at 3^6 units would take minutes
SMALLER = {"experiment=classic_control": ["env.features.n_per_axis=2"]}


def tiny_sweep(root: Path, app: str, *overrides: str) -> Path:
    """The folder of the sweep ``python -m mixfs_torch.<app> -m <overrides>``, run at the tests'
    sizes (``TINY``, ``SMALLER``) one job after another, under ``root``: made by the first caller,
    then found by every other (processes included: the first holds a lock on it until it is
    done). The sizes replace any the overrides give, and ``hydra.sweep.dir`` and the launcher
    are the test's."""
    own = [o for o in overrides if o.split("=", 1)[0] not in
           {t.split("=", 1)[0] for t in TINY[app]} | {"hydra/launcher", "hydra.sweep.dir"}]
    key = hashlib.sha256(repr((app, *own)).encode()).hexdigest()[:12]
    sweep, done = root / f"sweep-{app}-{key}", root / f"sweep-{app}-{key}.done"
    with open(root / f"sweep-{app}-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            shutil.rmtree(sweep, ignore_errors=True)
            ran = run_main(app, "-m", *own, "hydra/launcher=basic", *TINY[app],
                           *(s for o in own for s in SMALLER.get(o, ())),
                           f"hydra.sweep.dir={sweep}", cwd=root)
            assert ran.returncode == 0, f"{app} -m {' '.join(own)}: {ran.stderr[-3000:]}"
            done.write_text(" ".join([app, *own]))
    return sweep
