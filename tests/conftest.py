"""Shared fixtures. Slow tests run in a reduced form unless ``pytest --full`` is given.

Under pytest-xdist (``make test``: ``pytest -n auto --dist loadgroup``) the compiled kernels
are built once, here, before any worker starts, so that every worker finds them in the cache.
"""

from __future__ import annotations

import os

import helpers
import pytest
from hydra.core.global_hydra import GlobalHydra


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--full", action="store_true",
                     help="run the slow tests at the paper's full size")


def pytest_configure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput"):  # the controller (or a run without xdist)
        from mixfs_torch import kernels

        kernels.build()  # None where no compiler builds them: the compiled tests then skip
        return
    # a worker: the cores shared among the workers, torch's threads and those of the processes
    # a test starts (two workers of two threads each on two cores spend most of their time
    # waiting for each other's threads)
    import torch

    threads = max(1, len(os.sched_getaffinity(0)) // int(config.workerinput["workercount"]))
    torch.set_num_threads(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)


@pytest.fixture
def full(request: pytest.FixtureRequest) -> bool:
    """True under ``pytest --full``: slow tests use the paper's sizes, not a reduced form."""
    return bool(request.config.getoption("--full"))


@pytest.fixture(autouse=True)
def _clear_hydra():
    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()


@pytest.fixture(params=["torch", "compiled"])
def kernel_path(request: pytest.FixtureRequest) -> str:
    """The path a hand-worked example runs on: ``torch`` (the definition, ``kernels=torch``) or
    ``compiled`` (the C twins, a job's default on a CPU); ``helpers.on_path`` puts parts on it.
    ``compiled`` is skipped where no C compiler builds the kernels."""
    if request.param == "compiled" and helpers.compiled_kernels() is None:
        pytest.skip("no C compiler builds the kernels here: the compiled path cannot run")
    return request.param


@pytest.fixture(scope="session")
def compiled_kernels():
    """The float64 compiled kernels, for the tests of the compiled path alone (loaded when the
    first such test runs, not when its file is imported); skipped where no C compiler builds
    them."""
    found = helpers.compiled_kernels()
    if found is None:
        pytest.skip("no C compiler builds the kernels")
    return found


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory: pytest.TempPathFactory):
    """``tiny_sweep(app, *overrides)``: ``helpers.tiny_sweep``'s folder, each sweep run once per
    session, whichever xdist worker asks first (the workers share the folder above their own)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    return lambda app, *overrides: helpers.tiny_sweep(root, app, *overrides)
