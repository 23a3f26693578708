"""Test configuration.

The library never switches on 64-bit floats; the tests do, so that float64 paths are covered.
Tests that check float32 behaviour pass float32 arrays explicitly.

Every kabuki_jax signature is checked at run time by jaxtyping with beartype: pyproject's
pytest ``addopts`` pass ``--jaxtyping-packages``, whose import hook instruments the package
before this file (or any test) imports it. Tests of the library's own error messages use the
``unchecked`` fixture, so that they see what a user without the hook sees.
"""

import pathlib

import jax
import jaxtyping
import pytest

jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
PRINTS = SHARED / "data" / "prints"


@pytest.fixture
def unchecked():
    """Switches jaxtyping's runtime checks off for one test (they are read at call time)."""
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", False)


# Tests of the library's own error messages in files whose owners mark them later (the marker
# is `@pytest.mark.usefixtures("unchecked")`): "file::test" → run unchecked.
_UNCHECKED = {
    "test_rbf.py::test_fit_errors",
    "test_rbf.py::test_tune_kernel_errors",
    "test_rbf.py::test_kernel_resolution",
    "test_rbf.py::test_sparse_option_errors",
    "test_register.py::test_errors",
}


def pytest_collection_modifyitems(items):
    for item in items:
        if f"{item.path.name}::{item.originalname}" in _UNCHECKED:
            item.fixturenames.append("unchecked")


@pytest.fixture(scope="session")
def sharaku_print() -> pathlib.Path:
    """The real Sharaku print from ../shared; tests that need it skip cleanly without it."""
    path = PRINTS / "sharaku_oniji_met37358.jpg"
    if not path.is_file():
        pytest.skip(f"shared development print not available at {path}")
    return path
