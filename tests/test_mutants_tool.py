"""``tools/mutants.py``, the mutation tool (docs/testing.md): its list applies to the code as it
is, a mutant whose text moved is reported stale, a torch mutant's copy gets the fingerprints of
its code, and its plugin runs a mutant's tests first. (Running the mutants is the tool's job,
not the tests'.)"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import helpers
import pytest

sys.path.insert(0, str(helpers.ROOT / "tools"))
import mutants  # noqa: E402


@pytest.mark.quick
def test_every_mutant_applies_to_the_code_as_it_is():
    names = [m.name for m in mutants.MUTANTS]
    assert len(names) == len(set(names))
    stale = [m.name for m in mutants.MUTANTS
             if not (helpers.ROOT / m.path).is_file()
             or any((helpers.ROOT / m.path).read_text().count(old) != 1 for old, _ in m.edits)]
    assert not stale, (f"{stale}: their text is no longer in the code exactly once; a mutant "
                       "goes with its code (one line of tools/mutants.py' list), or follows it")
    assert all(old != new for m in mutants.MUTANTS for old, new in m.edits)
    # at least the reviewed seven, and both paths of the planner's thresholds
    assert {"c-plan-th2-ge", "c-put-th1-ge", "torch-plan-th2-ge", "torch-put-th1-ge"} <= set(names)
    assert len(mutants.REVIEWED) == 7


@pytest.mark.quick
def test_a_mutant_whose_text_moved_is_stale(tmp_path):
    (tmp_path / "f.py").write_text("a = 1\nb = 1\n")
    once = mutants.Mutant("m", "f.py", "a = 1", "a = 2", "")
    twice = mutants.Mutant("m", "f.py", "= 1", "= 2", "")
    gone = mutants.Mutant("m", "f.py", "c = 1", "c = 2", "")
    assert "2 times" in mutants.apply(tmp_path, twice)
    assert "0 times" in mutants.apply(tmp_path, gone)
    assert (tmp_path / "f.py").read_text() == "a = 1\nb = 1\n"  # neither touched the file
    assert mutants.apply(tmp_path, once) is None
    assert (tmp_path / "f.py").read_text() == "a = 2\nb = 1\n"


def test_a_torch_mutants_copy_gets_the_fingerprints_of_its_code(tmp_path):
    mutants.make_copy(helpers.ROOT, tmp_path)
    assert (tmp_path / "mixfs_torch" / "kernels" / "step.h").is_file()
    assert not (tmp_path / ".venv").exists() and not (tmp_path / "outputs" / "multirun").exists()
    mutant = next(m for m in mutants.MUTANTS if m.name == "torch-plan-th2-ge")
    assert mutants.apply(tmp_path, mutant) is None
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}

    def changed() -> str:
        done = subprocess.run([sys.executable, "-m", "mixfs_torch.kernels.twins"], cwd=tmp_path,
                              env=env, capture_output=True, text=True, check=True)
        return done.stdout.strip().splitlines()[-1]

    assert changed() == "# 1 member(s) changed"  # DynaMG.plan
    mutants.refingerprint(tmp_path, env)
    assert changed() == "# 0 member(s) changed"


@pytest.mark.quick
def test_the_plugin_runs_a_mutants_tests_first(monkeypatch):
    items = [SimpleNamespace(nodeid=n) for n in (
        "tests/test_a.py::test_1", "tests/test_b.py::test_1", "tests/test_c.py::test_1",
        "tests/test_b.py::test_2", "tests/test_c.py::test_2[x]")]
    monkeypatch.setenv(mutants.FIRST_ENV, "tests/test_c.py,tests/test_b.py::test_2")
    mutants.pytest_collection_modifyitems(None, None, items)
    assert [i.nodeid for i in items] == [
        "tests/test_c.py::test_1", "tests/test_c.py::test_2[x]", "tests/test_b.py::test_2",
        "tests/test_a.py::test_1", "tests/test_b.py::test_1"]


def test_the_tool_lists_its_mutants():
    done = subprocess.run([sys.executable, str(Path(mutants.__file__)), "--list"],
                          capture_output=True, text=True, check=True)
    lines = done.stdout.strip().splitlines()
    assert len(lines) == len(mutants.MUTANTS)
    assert all(" applies " in line for line in lines)
