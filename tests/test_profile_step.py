"""``tools/profile_step.py``: the per-part split of a navigation step that the README cites."""

from __future__ import annotations

import importlib.util

import helpers
import pytest


def load_tool(name: str):
    """A script of ``tools/`` as a module (tools/ is not a package, and no path is edited)."""
    spec = importlib.util.spec_from_file_location(name, helpers.ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("path", ["torch", "compiled"])
def test_profile_step_times_every_part_of_a_short_job(capsys, path):
    profile_step = load_tool("profile_step")
    profile_step.main(["--agent", "dyna_mixfs", "--episodes", "2", "--runs", "2",
                       "--kernels", path])
    out = capsys.readouterr().out
    head, *rows = [line for line in out.splitlines() if line.startswith("| ") and "---" not in line]
    assert head == "| part | s | us per step |"
    spent = {row.split(" | ")[0][2:]: float(row.split(" | ")[1]) for row in rows}
    # the parts a Dyna step calls, each seen; a part inside another costs no more than it
    for part in ("DynaMG.plan", "MixFS.update", "BatchedMaze2D.step", "NGnet.forward",
                 "LinearQ.act", "LinearQ.update", "RewardModel.update"):
        assert part in spent, out
    if path == "torch":  # the compiled plan sweeps inside its kernel
        assert spent["DynaMG._sweep_sequential"] <= spent["DynaMG.plan"]
    total = float(out.split(": ")[1].split(" s,")[0])
    assert spent["DynaMG.plan"] <= total
    # the wrappers are removed again
    from mixfs_torch.agent import DynaMG
    assert not hasattr(DynaMG.plan, "__wrapped__")
