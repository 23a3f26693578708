"""Test configuration.

The library never switches on 64-bit floats; the tests do, so that float64 paths are covered.
Tests that check float32 behaviour pass float32 arrays explicitly.
"""

import pathlib

import jax
import pytest

jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
PRINTS = SHARED / "data" / "prints"


@pytest.fixture(scope="session")
def sharaku_print() -> pathlib.Path:
    """The real Sharaku print from ../shared; tests that need it skip cleanly without it."""
    path = PRINTS / "sharaku_oniji_met37358.jpg"
    if not path.is_file():
        pytest.skip(f"shared development print not available at {path}")
    return path
