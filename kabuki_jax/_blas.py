"""One BLAS/LAPACK thread while a compiled fit runs.

XLA runs its CPU linear algebra (each level's SVD, the registration's QR) through the
OpenBLAS that SciPy ships, and calls it from its own worker threads. OpenBLAS then starts
threads of its own that spin while they wait. On a machine whose cores are busy (a notebook
beside a test suite, a batch beside another batch) those spinning threads take turns with
XLA's, and one fit of a drawing took 1.4 s instead of 60 ms (measured on the 2-core
development machine at load 4; benchmarks/RESULTS_batch.md). The matrices are small (the
constraints of one drawing), so one BLAS thread loses nothing, and XLA keeps every core busy
with its own threads.

Every compiled fit of the pipeline (the batch core, ``register``, ``deform_arrays``,
``fit_identity``, the multi-view ``fit_views_shape`` and deformation) runs under
:func:`blas_limited`, which also waits for the result: JAX dispatches asynchronously, so a
limit lifted when the call returns would be lifted before the SVDs run. The RBF engine's
eager entry points (``fit_multilevel``, ``fit_ridge``) run with one thread too: even one 1089²
SVD was 4-10× faster with one thread than with OpenBLAS's two under load; on an idle machine
two threads were 1.5× faster at N = 1089 (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import ParamSpec, TypeVar

import jax

__all__ = ["blas_limited", "one_blas_thread"]

_P = ParamSpec("_P")
_R = TypeVar("_R")


@functools.cache
def _controller():
    # XLA loads SciPy's LAPACK at its first linear-algebra lowering; load it now so that the
    # controller sees it even when the block is the process's first fit.
    import scipy.linalg.cython_lapack  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit every loaded BLAS library to one thread inside the block, then restore it."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


def blas_limited(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` (a compiled fit) with one BLAS thread, and wait for its result inside."""

    @functools.wraps(fn)
    def run(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with one_blas_thread():
            return jax.block_until_ready(fn(*args, **kwargs))

    return run
