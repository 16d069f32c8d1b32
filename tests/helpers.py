"""What several test files share (pytest puts this folder on the import path)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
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


def compose(app: str, *overrides: str, hydra: bool = False, **values: Any) -> DictConfig:
    """The real config of ``app`` (``conf/<app>.yaml``) with ``overrides``, as the command line
    gives them. ``values`` shrink it (``runs=2, tensorboard=False``): each is set inside
    ``open_dict`` unless an override sets that key itself. ``hydra=True`` gives Hydra's own
    config (``hydra.*``) beside the app's."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = hydra_compose(app, overrides=list(overrides), return_hydra_config=hydra)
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


_RUNNER = textwrap.dedent("""
    import contextlib, importlib, io, json, os, sys
    from hydra.core.global_hydra import GlobalHydra
    results = []
    for case in json.load(sys.stdin):
        main = importlib.import_module("mixfs_torch." + case["app"]).main
        sys.argv = [case["app"], *case["overrides"]]
        err, out, code = io.StringIO(), io.StringIO(), 0
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                main()
            except SystemExit as stop:
                code = stop.code
        GlobalHydra.instance().clear()
        results.append({"code": code, "stderr": err.getvalue(), "stdout": out.getvalue(),
                        "job_dir_left": os.path.exists(case["dir"])})
    print(json.dumps(results))
""")


def run_app_cases(cases: list[dict[str, Any]], cwd: Path, env: dict[str, str] | None = None,
                  timeout: float = 600) -> list[dict[str, Any]]:
    """Each case (``{"app", "overrides", "dir"}``) run by the app's own ``main`` with its command
    line, in one process per core (a process per case would cost a torch import each; most of
    a case is Hydra composing its config, twice): its exit status, stderr, stdout and whether
    its job folder is left, in the order of ``cases``."""
    workers = max(1, min(len(os.sched_getaffinity(0)), 4, len(cases) // 20))
    procs = []
    for n in range(workers):  # each reads its cases from a file, so that all start at once
        given = Path(cwd) / f".cases-{n}.json"
        given.write_text(json.dumps(cases[n::workers]))
        with given.open() as stdin:
            procs.append(subprocess.Popen([sys.executable, "-c", _RUNNER], stdin=stdin,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          cwd=cwd, env=env, text=True))
    outputs = [proc.communicate(timeout=timeout) for proc in procs]
    for proc, (_, err) in zip(procs, outputs, strict=True):
        assert proc.returncode == 0, err[-3000:]
    results: list[dict[str, Any]] = [{}] * len(cases)
    for n, (out, _) in enumerate(outputs):
        results[n::workers] = json.loads(out.splitlines()[-1])
    return results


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
