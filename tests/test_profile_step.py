"""``tools/profile_step.py``: the per-part split of a navigation step (docs/performance.md)."""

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


@pytest.mark.quick
def test_the_account_counts_the_equations_arithmetic():
    profile_step = load_tool("profile_step")
    cfg = helpers.compose("navigate", "agent=dyna_mixfs")
    counts = {"K": 64, "A": 4, "D": 2, "walls": 1, "substeps": 10, "pairs": 1.0, "pops": 5.0,
              "backups": 20.0}
    # one state's features: 7 monomials x 64 units (a multiply and an add each), then the
    # largest, the shift, the sum and the scale (4 per unit); one exp per unit
    assert profile_step.arithmetic("features", cfg, counts)[:2] == (2 * 7 * 64 + 4 * 64, 64)
    # one MixFS matrix: 64 columns of features at 64 points, each point 2 + 2 adds away,
    # dF added (64 x 64) and section 3.3.2 (3 per entry); 64 x 64 exps
    flops, exps, _ = profile_step.arithmetic("transition-matrix refresh", cfg, counts)
    assert (flops, exps) == (64 * (1152 + 4) + 64 * 64 + 3 * 64 * 64, 64 * 64)
    # 5 pops (an argmax over 64, a max over 4 x 64) and 20 backups (4 dots of 64, the max, 4)
    flops = profile_step.arithmetic("pops and sweep", cfg, counts)[0]
    assert flops == 5 * (64 + 4 * 64) + 20 * (2 * 4 * 64 + 4 + 4)


def test_the_account_prints_a_table_per_agent_with_a_column_per_size(capsys):
    profile_step = load_tool("profile_step")
    profile_step.main(["--account", "--agents", "q0", "dyna_simple", "--sizes", "1", "2",
                       "--episodes", "2"])
    out = capsys.readouterr().out
    heads = [line for line in out.splitlines() if line.startswith("| part |")]
    assert heads == ["| part | flops | exps | bytes | floor | R = 1 | R = 2 | / floor |"] * 2
    assert "| model update |" in out.split("\ndyna_simple")[1]
    assert "| model update |" not in out.split("\ndyna_simple")[0]  # Q(0) learns no model
