"""Shared fixtures. Slow tests run in a reduced form unless ``pytest --full`` is given."""

from __future__ import annotations

import helpers
import pytest
from hydra.core.global_hydra import GlobalHydra


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--full", action="store_true",
                     help="run the slow tests at the paper's full size")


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
