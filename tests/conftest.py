"""Test configuration.

The library never switches on 64-bit floats; the tests do, so that float64 paths are covered.
Tests that check float32 behaviour pass float32 arrays explicitly.

The signatures of the core modules (``CHECKED``) are checked at run time by jaxtyping with
beartype: the import hook below instruments them before any test imports kabuki_jax. (Not
pytest's ``--jaxtyping-packages``: it cannot take several packages together with a configured
checker.) beartype runs with PEP 484's numeric tower, so an ``int`` is a ``float`` as the
annotations mean it. Tests of the library's own error messages use the ``unchecked`` fixture,
so that they see what a user without the hook sees. Set ``KABUKI_JAXTYPING=0`` to run without.
"""

import os
import pathlib

import jaxtyping

CHECKED = ["kabuki_jax.camera", "kabuki_jax.rbf", "kabuki_jax.deform", "kabuki_jax.register"]
if os.environ.get("KABUKI_JAXTYPING", "1") != "0":
    jaxtyping.install_import_hook(
        CHECKED, "beartype.beartype(conf=beartype.BeartypeConf(is_pep484_tower=True))"
    )

import jax  # noqa: E402
import pytest  # noqa: E402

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
    "test_pipeline.py::test_settings_are_checked_when_made",
    "test_fidelity_fit.py::test_stereo_targets_recover_depth",  # ends with stereo="yes"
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
