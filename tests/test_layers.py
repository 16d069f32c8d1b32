"""The package's layers, read from every import of its files (``tools/import_graph.py``): the
jobs, the apps and everything below them never import the analysis, the drawing module imports
neither the analysis nor the jobs, what a config is never imports the tasks, and no module of the
package is in a circle. Against a hand-made tree first, so that the reading itself is checked."""

from __future__ import annotations

import sys

import helpers
import pytest

sys.path.insert(0, str(helpers.ROOT / "tools"))
import import_graph  # noqa: E402


def edges_of(tree: dict[str, str], tmp_path) -> dict[str, dict[str, int]]:
    for name, text in tree.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return import_graph.graph(tmp_path)


@pytest.mark.quick
def test_every_kind_of_import_is_read(tmp_path):
    edges = edges_of({
        "mixfs_torch/__init__.py": "",
        "mixfs_torch/a.py": (
            "from typing import TYPE_CHECKING\n"
            "import numpy\n"
            "from mixfs_torch import b\n"                 # a module of a package
            "if TYPE_CHECKING:\n"
            "    from mixfs_torch.sub.c import Thing\n"   # a name of a module
            "def f():\n"
            "    import mixfs_torch.sub\n"                # a package, inside a function
            "    from .sub import c\n"),                  # relative
        "mixfs_torch/b.py": "from mixfs_torch.a import f\n",
        "mixfs_torch/sub/__init__.py": "",
        "mixfs_torch/sub/c.py": "from ..b import x\nfrom . import d\n",
        "mixfs_torch/sub/d.py": "",
    }, tmp_path)
    assert edges["mixfs_torch.a"] == {"mixfs_torch.b": 3, "mixfs_torch.sub.c": 5,
                                      "mixfs_torch.sub": 7}
    assert edges["mixfs_torch.sub.c"] == {"mixfs_torch.b": 1, "mixfs_torch.sub.d": 2}
    # a -> b -> a is the one circle; c -> b -> a -> c closes another through it
    assert import_graph.circles(edges) == [["mixfs_torch.a", "mixfs_torch.b",
                                            "mixfs_torch.sub.c"]]
    assert sorted(map(tuple, import_graph.elementary(edges))) == [
        ("mixfs_torch.a", "mixfs_torch.b"), ("mixfs_torch.a", "mixfs_torch.sub.c",
                                             "mixfs_torch.b")]


def imports_of(prefixes: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """The package's imports of the modules named by ``prefixes`` (a module or a package)."""
    def named(module: str) -> bool:
        return any(module == p or module.startswith(p + ".") for p in prefixes)

    return {m: out for m, out in import_graph.graph().items() if named(m)}


def to(edges: dict[str, dict[str, int]], prefix: str) -> list[str]:
    return sorted(f"{m} (line {line}) imports {t}" for m, out in edges.items()
                  for t, line in out.items() if t == prefix or t.startswith(prefix + "."))


@pytest.mark.quick
def test_nothing_below_the_analysis_imports_it():
    below = {m: out for m, out in import_graph.graph().items()
             if not (m + ".").startswith("mixfs_torch.analysis.")}
    assert {"mixfs_torch.experiments.control", "mixfs_torch.navigate", "mixfs_torch.drawing",
            "mixfs_torch.models.mixfs", "mixfs_torch.schema"} <= set(below)
    assert to(below, "mixfs_torch.analysis") == []


@pytest.mark.quick
def test_the_drawing_module_imports_neither_the_analysis_nor_the_jobs():
    drawing = imports_of(("mixfs_torch.drawing",))
    assert set(drawing) == {"mixfs_torch.drawing"}
    assert set(drawing["mixfs_torch.drawing"]) >= {"mixfs_torch.features",
                                                   "mixfs_torch.envs.maze2d"}
    for higher in ("mixfs_torch.analysis", "mixfs_torch.experiments", "mixfs_torch.app"):
        assert to(drawing, higher) == []


@pytest.mark.quick
def test_what_a_config_is_never_imports_the_tasks():
    config = imports_of(("mixfs_torch.schema", "mixfs_torch.rules", "mixfs_torch.config",
                         "mixfs_torch.choices"))
    assert to(config, "mixfs_torch.envs") == []
    # the maps' one table lies below both: the maze reads it, the schema's rules too
    assert "mixfs_torch.choices" in import_graph.graph()["mixfs_torch.envs.maze2d"]
    assert "mixfs_torch.choices" in config["mixfs_torch.schema"]


@pytest.mark.quick
def test_the_hooks_never_import_the_loop_that_runs_them():
    hooks = imports_of(("mixfs_torch.experiments.hooks", "mixfs_torch.experiments.images",
                        "mixfs_torch.experiments.model_error"))
    assert to(hooks, "mixfs_torch.experiments.control") == []
    assert not [c for c in import_graph.circles(import_graph.graph())
                if any(m.startswith("mixfs_torch.experiments") for m in c)]


@pytest.mark.quick
def test_no_circle_and_no_import_up_a_layer_anywhere_in_the_package():
    graph = import_graph.graph()
    assert import_graph.circles(graph) == []
    assert import_graph.upward(graph) == []
