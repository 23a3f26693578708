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
eager entry points (``fit_multilevel``, ``fit_ridge``) run with one thread too
(:func:`eager_fit_threads`): even one 1089² SVD was 4-10× faster with one thread than with
OpenBLAS's two under load. A large problem on a machine with an idle core is the exception:
there every factorisation runs long enough for OpenBLAS's threads to pay. Measured on the idle
2-core machine (medians of 4, alternated): at 1089² the SVD took 0.51 s with one thread and
0.59 s with two, eigh 0.23 s and 0.38 s (no gain); at 1600² the SVD 1.80 s and 1.32 s, eigh
0.67 s and 0.54 s; at 4225² one eigh 15.8 s and 10.5 s.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Callable, Iterator
from typing import ParamSpec, TypeVar

import jax

__all__ = ["blas_limited", "eager_fit_threads", "one_blas_thread"]

# From this many rows an eager fit keeps OpenBLAS's threads when a core is idle (see above).
THREADS_FROM = 1500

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


def _cpu_times() -> tuple[int, int] | None:
    """(idle, total) jiffies of all CPUs from /proc/stat, or None where there is none."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return fields[3] + (fields[4] if len(fields) > 4 else 0), sum(fields[:8])


def _idle_core(sample_s: float = 0.1) -> bool:
    """Whether the other processes leave a core idle beside the caller's own: measured over
    ``sample_s`` from /proc/stat (all but half a core idle while the caller waits), else from
    the 1-minute load average, which counts the caller itself. (The load average alone was
    too coarse: a benchmark running by itself on the 2-core machine read 1.3–1.7.)"""
    cores = os.cpu_count() or 1
    first = _cpu_times()
    if first is not None:
        time.sleep(sample_s)
        second = _cpu_times()
        if second is not None and second[1] > first[1]:
            idle = (second[0] - first[0]) / (second[1] - first[1])
            return idle * cores >= cores - 0.5
    try:
        load = os.getloadavg()[0]
    except OSError:  # no load average on this platform: assume the machine is busy
        return False
    return load < cores - 0.5


@contextlib.contextmanager
def eager_fit_threads(n: int) -> Iterator[bool]:
    """BLAS threads for an eager fit of ``n`` points: one, unless ``n`` ≥ ``THREADS_FROM`` and
    a core is idle, where OpenBLAS keeps its own. Yields whether it kept them. (Its threads
    can change the last bits of a factorisation, so a large fit is reproducible to rounding,
    not bit for bit, across loads.)"""
    if n >= THREADS_FROM and _idle_core():
        yield True
    else:
        with one_blas_thread():
            yield False


def blas_limited(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` (a compiled fit) with one BLAS thread, and wait for its result inside."""

    @functools.wraps(fn)
    def run(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with one_blas_thread():
            return jax.block_until_ready(fn(*args, **kwargs))

    return run
