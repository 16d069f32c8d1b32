"""Where a result came from: the code, the packages, the machine, the command and the time.

Every job writes this into ``metrics.json`` under ``provenance`` (and into TensorBoard's text
tab, as ``provenance``), so that a number cited months later can be traced to what made it:

- ``git``: ``commit`` and ``dirty`` (tracked files changed since it) of the git repository the
  package is imported from; null where the package is not a tracked part of one (an installed
  copy);
- ``versions``: python, torch, numpy, hydra-core, gymnasium, tensorboard and mixfs_torch;
- ``started``: when the job first started (ISO 8601, UTC); ``resumed``: each later segment of a
  job continued from its checkpoint (``resume=``), with its start, host, git state and command;
- ``wall_s``: seconds of wall time, summed over the job's segments;
- ``host``, ``device`` and ``command``, the command line that started it;
- ``code``: for each part of the job built from a ``_target_`` (``planner``, ``model``), the
  code it ran under, in order: a list of ``{"class", "source", "file"}``
  (``mixfs_torch.identity``: the class's import path, and for a class from outside the package
  the sha256 of its source files and its file). One entry for a job whose code never changed; a
  job resumed with changed code (``resume_code=continue``) adds one, so that both digests are
  kept. A checkpoint of an earlier version names no code: its job's list starts at its resume.

It describes how a result was made, not the result: comparisons of results leave it out
(``without_provenance``).
"""

from __future__ import annotations

import importlib.metadata
import platform
import socket
import subprocess
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mixfs_torch.identity import PACKAGES

KEY = "provenance"  # its key in metrics.json and in checkpoints
CODE = "code"  # the record's entry of the code of the job's parts
PACKAGE_DIR = Path(__file__).resolve().parent


def utc_now() -> str:
    """Now, as ISO 8601 in UTC to the second: ``2026-12-16T22:40:05Z``."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(PACKAGE_DIR), *args], capture_output=True,
                              text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state() -> dict[str, Any] | None:
    """``{"commit", "dirty"}`` of the repository the package is imported from, or None where
    the package's files are not tracked by one (an installed copy, no git)."""
    commit = _git("rev-parse", "HEAD")
    if not commit or _git("ls-files", "--error-unmatch", "__init__.py") is None:
        return None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def versions() -> dict[str, str | None]:
    """The versions of python and of the packages a result depends on (None: not installed)."""
    import mixfs_torch

    found: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = None
    found["mixfs_torch"] = mixfs_torch.__version__
    return found


def describe_device(device: Any) -> str:
    """``cpu``, or a GPU with its name: ``cuda:0 (NVIDIA H100 80GB HBM3)``."""
    text = str(device)
    if text.startswith("cuda"):
        import torch

        try:
            return f"{text} ({torch.cuda.get_device_name(device)})"
        except (RuntimeError, AssertionError):
            return text
    return text


class Provenance:
    """A job's provenance, kept up to date while it runs.

    ``record`` is the dict that goes into ``metrics.json`` and checkpoints; ``tick()`` sets its
    ``wall_s`` to the earlier segments' seconds plus this segment's so far. ``earlier`` is the
    provenance a resumed job's checkpoint holds: its first start is kept, and this segment is
    added to its ``resumed``.
    """

    def __init__(self, device: Any, command: str, earlier: dict[str, Any] | None = None) -> None:
        self._start = time.perf_counter()
        here = {"git": git_state(), "versions": versions(), "host": socket.gethostname(),
                "device": describe_device(device), "command": command}
        if earlier is None:
            self.record = {**here, "started": utc_now(), "resumed": [], "wall_s": 0.0}
            self._before = 0.0
        else:
            segment = {"started": utc_now(), "host": here["host"], "git": here["git"],
                       "command": command}
            self.record = {**earlier, "resumed": [*earlier.get("resumed", []), segment]}
            self._before = float(earlier.get("wall_s") or 0.0)
        self.tick()

    def tick(self) -> dict[str, Any]:
        self.record["wall_s"] = round(self._before + time.perf_counter() - self._start, 3)
        return self.record

    def changed_code(self, now: dict[str, dict[str, Any]]) -> list[tuple[str, dict, dict]]:
        """The parts whose code ``now`` (``{part: {"class", "source", "file"}}``,
        ``identity.code``) is not the code the record's last segment ran under: another class
        or another source digest, as ``(part, then, now)``; none for a new job, or a resumed
        one whose checkpoint names no code."""
        ran = self.record.get(CODE) or {}
        return [(part, ran[part][-1], facts) for part, facts in now.items()
                if ran.get(part) and not _same(ran[part][-1], facts)]

    def add_code(self, now: dict[str, dict[str, Any]]) -> None:
        """The record's ``code`` with ``now`` at the end of each part's list, where it is not
        the code the list ends with already."""
        ran = {part: list(entries) for part, entries in (self.record.get(CODE) or {}).items()}
        for part, facts in now.items():
            entries = ran.setdefault(part, [])
            if not entries or not _same(entries[-1], facts):
                entries.append(dict(facts))
        self.record[CODE] = ran


def _same(then: dict[str, Any], now: dict[str, Any]) -> bool:
    return (then.get("class"), then.get("source")) == (now.get("class"), now.get("source"))


def table(record: dict[str, Any]) -> str:
    """The provenance as a Markdown table (TensorBoard's text tab)."""
    rows = []
    for key, value in record.items():
        if isinstance(value, dict):
            rows += [(f"{key}.{k}", v) for k, v in value.items()]
        else:
            rows.append((key, value))
    return "|key|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in rows)


def without_provenance(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` without ``provenance``: what two runs of the same job must agree on."""
    return {k: v for k, v in metrics.items() if k != KEY}
