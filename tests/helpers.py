"""What several test files share (pytest puts this folder on the import path)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def run_app(app: str, tmp_path: Path, *overrides: str,
            timeout: float = 180) -> subprocess.CompletedProcess:
    """``python -m mixfs_torch.<app> <overrides>`` as a user runs it, the job in tmp_path/job."""
    return subprocess.run([sys.executable, "-m", f"mixfs_torch.{app}", *overrides,
                           f"hydra.run.dir={tmp_path / 'job'}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=timeout)
