"""Accuracy and speed of the multilevel RBF engine, side by side with SciPy's RBFInterpolator.

Run: ``python benchmarks/bench_rbf.py`` — runs every section (about 20–30 minutes on two
quiet cores), prints the Markdown report and writes it into the RBF section of
``benchmarks/RESULTS.md`` (other sections of that file are kept).
``python benchmarks/bench_rbf.py --quick`` is a smoke run with small sizes that prints the
report and writes nothing unless ``--out`` is given.

Sections
--------
1. Franke's function on uniform grids (float64): errors on a 40×40 grid, at the data points,
   levels and fit times; SciPy's thin-plate spline and a Gaussian with ε tuned on held-out
   points against the multilevel network with its defaults (λ by GCV, shrink 0.6).
   N = 4225 runs by default with one common radius (eigh per level); ``--big`` adds the
   per-point (SVD) fits there.
2. One 68-point 2-D → 2-D warp fitted and evaluated at 5,000 and 200,000 query points.
3. 300 such problems at once (``jax.vmap``, ``jax.lax.map`` and ``evaluate_batch``)
   against a Python loop of SciPy, with kernel-evaluation rates beside ``np.exp``'s.
4. Gaussian evaluation: kernel values per second against a jitted ``jnp.exp`` of that size.
5. The first call (compile + run) of ``fit_multilevel`` at N = 68 in a fresh process.
6. Fixed λ: the batched Wendland problems of §3 fitted by GCV (SVD) against a fixed λ solved by
   the SVD and by Cholesky (``solver="cholesky"``), fit alone and with ``evaluate_batch``.
7. Large N: κ of each Franke level at its GCV λ and a measured CG run, i.e. whether GCV by
   Hutchinson trace estimation with CG could beat eigh.

§1 times kabuki_jax's compiled fits with the BLAS threads an eager ``fit_multilevel`` uses
(one thread; OpenBLAS's own from 1,500 points when a core is idle, see ``kabuki_jax._blas``)
and, at N = 1089, also with OpenBLAS's default threads, side by side.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import os
import pathlib
import platform
import re
import subprocess
import sys
import textwrap
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
import scipy
from scipy.interpolate import RBFInterpolator
from scipy.stats import qmc

from kabuki_jax import rbf
from kabuki_jax._blas import eager_fit_threads, one_blas_thread
from kabuki_jax.rbf._multilevel import _masked_design
from kabuki_jax.rbf._ridge import _is_numerically_diagonal

RESULTS = pathlib.Path(__file__).with_name("RESULTS.md")
BEGIN, END = "<!-- bench_rbf:begin -->", "<!-- bench_rbf:end -->"
N_POINTS = 68  # one face: the iBUG landmark count
N_BATCH = 300  # problems in the batched section (1,000 in the issue; see the notes in RESULTS)
BUDGET = 2.0  # seconds per measurement for extra repeats of short calls (0.3 with --quick)
SCIPY_GAUSSIAN_EPS = 3.0  # timing only: the cost of a Gaussian does not depend on ε


# ----------------------------------------------------------------------------- helpers


def franke(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return (
        0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4)
        + 0.75 * np.exp(-((9 * x + 1) ** 2) / 49 - (9 * y + 1) / 10)
        + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
        - 0.2 * np.exp(-((9 * x - 4) ** 2) - (9 * y - 7) ** 2)
    )


def grid(side: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, side)
    gx, gy = np.meshgrid(t, t)
    return np.c_[gx.ravel(), gy.ravel()]


class Timing(float):
    """A median wall time in seconds that also remembers the fastest run."""

    best: float

    def __new__(cls, times):
        self = super().__new__(cls, float(np.median(times)))
        self.best = float(np.min(times))
        return self


def timed(
    fn, repeats: int, warmup: bool = True, budget: float | None = None
) -> tuple[Timing, object]:
    """Median wall time (s) of ``fn()``, waiting for JAX results.

    At least ``repeats`` runs; short calls are repeated up to 5× as often while they fit in
    ``budget`` seconds, because on a shared machine single runs are often preempted.
    """
    if warmup:
        jax.block_until_ready(fn())
    budget = BUDGET if budget is None else budget
    times, out = [], None
    start = time.perf_counter()
    while len(times) < repeats or (
        len(times) < 5 * repeats and time.perf_counter() - start < budget
    ):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return Timing(times), out


def aot(fn, *args):
    """Compile an ``eqx.filter_jit`` function for ``args`` ahead of time: (compiled, seconds)."""
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - start


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load() -> str:
    try:
        return "/".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def fmt_t(seconds: float) -> str:
    """A duration; for a :class:`Timing` also the fastest run, as "median (best)"."""

    def one(v):
        if v < 1e-3:
            return f"{v * 1e6:.0f} µs"
        if v < 1.0:
            return f"{v * 1e3:.1f} ms"
        return f"{v:.2f} s"

    best = getattr(seconds, "best", None)
    if best is None or len(set((one(seconds), one(best)))) == 1:
        return one(seconds)
    return f"{one(seconds)} ({one(best)})"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def warp_problem(rng: np.random.Generator, n: int = N_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A face-warp-like problem: n points on a jittered grid in [0, 1]² (so no two coincide)
    moved by a smooth random displacement (a small affine part plus three Gaussian bumps)."""
    side = int(np.ceil(np.sqrt(n)))
    cells = rng.permutation(side * side)[:n]
    x = (np.c_[cells % side, cells // side] + rng.uniform(0.15, 0.85, (n, 2))) / side
    a = np.eye(2) + rng.normal(0.0, 0.03, (2, 2))
    disp = x @ (a - np.eye(2)).T + rng.normal(0.0, 0.01, 2)
    for _ in range(3):
        c, amp = rng.uniform(0.2, 0.8, 2), rng.normal(0.0, 0.04, 2)
        disp += amp * np.exp(-((x - c) ** 2).sum(1) / 0.08)[:, None]
    return x, x + disp


def scipy_fit_eval(x, y, xq, kernel: str):
    kw = {"epsilon": SCIPY_GAUSSIAN_EPS} if kernel == "gaussian" else {}
    return RBFInterpolator(x, y, kernel=kernel, **kw)(xq)


# ----------------------------------------------------------------------------- 1. Franke


def tune_scipy_gaussian(x, f, holdout, f_holdout, eps_grid):
    """ε of SciPy's Gaussian chosen by the RMS error on held-out Halton points (never on the
    40×40 test grid)."""
    best = (np.inf, None)
    for eps in eps_grid:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pred = RBFInterpolator(x, f, kernel="gaussian", epsilon=eps)(holdout)
        except np.linalg.LinAlgError:
            continue
        err = np.sqrt(np.mean((pred - f_holdout) ** 2))
        if np.isfinite(err) and err < best[0]:
            best = (err, eps)
    return best[1]


def section_franke(sizes, kernels, big: bool, results: dict) -> str:
    test = grid(40)
    f_test = franke(*test.T)
    holdout = qmc.Halton(d=2, seed=0).random(400)
    f_holdout = franke(*holdout.T)
    rows = []
    ridge_level_time = {}
    with jax.enable_x64(True):
        for n in sizes:
            side = round(np.sqrt(n))
            x = grid(side)
            f = franke(*x.T)
            repeats = 3 if n <= 300 else 1

            def errors(pred_test, pred_data, f=f):
                e = pred_test - f_test
                return (
                    f"{np.linalg.norm(e) / 40:.1e}",
                    f"{np.abs(e).max():.1e}",
                    f"{np.abs(pred_data - f).max():.1e}",
                )

            # SciPy thin-plate spline (its default kernel, with a linear polynomial).
            t, interp = timed(lambda x=x, f=f: RBFInterpolator(x, f), repeats, warmup=False)
            rms, emax, edata = errors(interp(test), interp(x))
            rows.append([n, "SciPy thin-plate spline (default)", rms, emax, edata, "–", fmt_t(t),
                         "–"])  # fmt: skip

            eps_grid = np.geomspace(1.0, 30.0, 8 if n > 2000 else 18)
            eps = tune_scipy_gaussian(x, f, holdout, f_holdout, eps_grid)
            t, interp = timed(
                lambda x=x, f=f, eps=eps: RBFInterpolator(x, f, kernel="gaussian", epsilon=eps),
                repeats,
                warmup=False,
            )
            rms, emax, edata = errors(interp(test), interp(x))
            rows.append([n, f"SciPy Gaussian, ε = {eps:.2f} (tuned)", rms, emax, edata, "–",
                         fmt_t(t), "–"])  # fmt: skip

            fx, ff = jnp.asarray(x), jnp.asarray(f[:, None])
            runs = repeats if n <= 300 else 1
            # One GCV ridge level at the paper's initial radii: smooth, but not exact.
            radii_single = "common" if n > 2000 else None
            fit1 = eqx.filter_jit(lambda a, b, r=radii_single: rbf.fit_ridge(a, b, radii=r))
            compiled, t_c = aot(fit1, fx, ff)
            with eager_fit_threads(n):  # as an eager `fit_ridge` call runs
                t, model = timed(lambda c=compiled, a=(fx, ff): c(*a), runs, warmup=False)
            ridge_level_time[n] = t
            rms, emax, edata = errors(np.asarray(model(test))[:, 0], np.asarray(model(fx))[:, 0])
            label = "one radius, eigh" if radii_single else "per-point radii, SVD"
            rows.append([n, f"kabuki_jax single ridge level (`fit_ridge`, GCV, {label})", rms,
                         emax, edata, "1", fmt_t(t), fmt_t(t_c)])  # fmt: skip

            every = ", every level (`skip_rejected=False`, the paper's step 7 as written)"
            configs = [
                ("gaussian", None, True, "kabuki_jax multilevel, defaults (Gaussian, per-point "
                 "radii, SVD, GCV, shrink 0.6)"),
                ("gaussian", None, False, "kabuki_jax multilevel, Gaussian, per-point radii"
                 + every),
                ("gaussian", "common", True, "kabuki_jax multilevel, Gaussian, "
                 "`radii=\"common\"` (eigh, GCV, shrink 0.6)"),
                ("gaussian", "common", False, "kabuki_jax multilevel, Gaussian, "
                 "`radii=\"common\"`" + every),
                ("wendland_c4", None, True, "kabuki_jax multilevel, Wendland C4 (per-point "
                 "radii, SVD, GCV, shrink 0.6)"),
            ]  # fmt: skip
            for kernel, radii, skip, name in configs:
                if kernel not in kernels or (not skip and n > 2000):
                    continue
                if n > 2000 and radii is None and not big:
                    rows.append([n, name, "not run", "", "", "",
                                 "an SVD per level at N = 4225 (the eigh row above is the "
                                 "large-N path); run with `--big`", ""])  # fmt: skip
                    continue
                fit = eqx.filter_jit(
                    lambda a, b, kernel=kernel, radii=radii, skip=skip: rbf.fit_multilevel(
                        a, b, kernel=kernel, radii=radii, skip_rejected=skip
                    )
                )
                compiled, t_c = aot(fit, fx, ff)
                with eager_fit_threads(n) as threaded:  # as an eager `fit_multilevel` runs
                    t, model = timed(lambda c=compiled, a=(fx, ff): c(*a), runs, warmup=False)
                rms, emax, edata = errors(
                    np.asarray(model(test))[:, 0], np.asarray(model(fx))[:, 0]
                )
                conv = "" if bool(model.converged) else " (not converged)"
                rows.append([n, name, rms, emax, edata, f"{int(model.n_levels)}{conv}",
                             fmt_t(t), fmt_t(t_c)])  # fmt: skip
                t_threads = None
                if kernel == "gaussian" and skip and 1000 < n < 2000:
                    # The same compiled fit with OpenBLAS's own thread count, side by side.
                    t_threads, _ = timed(lambda c=compiled, a=(fx, ff): c(*a), runs,
                                         warmup=False)  # fmt: skip
                    rows.append([n, name + ", OpenBLAS's default threads (a compiled call "
                                 "inside the user's jit)", "same", "", "", "", fmt_t(t_threads),
                                 ""])  # fmt: skip
                if kernel == "gaussian":
                    tag = ("" if radii is None else "_common") + ("" if skip else "_every")
                    results[f"franke_rms_{n}{tag}"] = float(rms)
                    results[f"franke_time_{n}{tag}"] = t
                    results[f"why_franke_time_{n}{tag}"] = why_levels(
                        model, kernel, fx, radii, n, t_threads, threaded
                    )
                    results[f"why_franke_rms_{n}{tag}"] = (
                        "the error between the points is set by the first, wide levels; once "
                        "GCV rejects a level (λ at the top of its range) the rest is "
                        "interpolated by narrow kernels, which add nothing between the points"
                    )
    header = ["N", "method", "RMS (40×40)", "max (40×40)", "max at data", "levels", "fit time",
              "compile time"]  # fmt: skip
    return "\n".join(
        [
            "## 1. Franke's function (float64)",
            "",
            "Uniform grids on [0, 1]²; errors on the 40×40 grid, RMS = ‖e‖₂ / 40. SciPy's "
            "Gaussian ε is picked from a log grid (1 … 30) by the RMS error on 400 held-out "
            "Halton points, not on the test grid. kabuki_jax runs with no tuned parameter. "
            "kabuki_jax functions are compiled ahead of time (`eqx.filter_jit(...).lower(...)"
            ".compile()`, the compile column); fit times are medians of 3 runs for N ≤ 289 and "
            "a single run for N ≥ 1089 (each level is a dense SVD, or eigh with one common radius, "
            "of N × N there). SciPy fit "
            "times (its LU solve) are medians of 3 runs for N ≤ 289, one run above. "
            'Times are "median (fastest)".',
            "",
            table(header, rows),
        ]
    )


def why_levels(model, kernel, fx, radii, n, t_threads, threaded) -> str:
    """Where a Franke fit's time went, measured: how many levels needed a factorisation (a
    level whose design is diagonal to rounding needs none, and the interpolating level that
    replaces rejected ones is a Jacobi iteration), its cost in this run (eager BLAS threads), and
    how many factorised levels changed almost nothing (γ < 2 % of N: λ at the top of the GCV
    range)."""
    levels = int(model.n_levels)
    kern = rbf.resolve_kernel(kernel)
    xc = fx - model.x_shift
    mask = jnp.ones((n,), bool)
    diag = np.array([
        bool(_is_numerically_diagonal(_masked_design(kern, xc, model.radii[lv], mask)))
        for lv in range(levels)
    ])  # fmt: skip
    gamma = np.asarray(model.gamma)[:levels]
    solved = (np.asarray(model.lam)[:levels] == 0) & (gamma == n) & ~diag
    factorised = ~diag & ~solved
    idle = int(np.sum((gamma < 0.02 * n) & factorised))
    H0 = _masked_design(kern, xc, model.radii[0], mask)
    if radii is None:
        factor, name = jax.jit(lambda h: jax.lax.linalg.svd(h, full_matrices=False)), "SVD"
    else:
        factor, name = jax.jit(lambda h: jnp.linalg.eigh(h)), "eigh"
    # With the threads the fit itself ran with (``threaded``: OpenBLAS's own).
    with contextlib.nullcontext() if threaded else one_blas_thread():
        t_f, _ = timed(lambda: factor(H0), 2)
    threads = "OpenBLAS's own threads" if threaded else "one BLAS thread"
    n_f = int(factorised.sum())
    text = (
        f"{levels} levels, {n_f} of them factorised (a dense {name} of {n} × {n}: "
        f"{fmt_t(t_f)} each in this run with {threads}, so ≥ {fmt_t(n_f * t_f)} in "
        "factorisations alone)"
    )
    if solved.any():
        text += (
            f", {int(solved.sum())} interpolating level (a Jacobi iteration, no "
            "factorisation) in place of the levels GCV rejects"
        )
    if idle:
        text += (
            f"; {idle} factorised level(s) had γ < 2 % of N (λ at the top of the GCV range: "
            "they change the fit by almost nothing but cost a factorisation each)"
        )
    if t_threads is not None:
        text += f"; with OpenBLAS's default threads the same compiled fit took {fmt_t(t_threads)}"
    return text


# ----------------------------------------------------------------------------- 2. one problem


def section_single(query_sizes, repeats, dtypes, results: dict) -> str:
    rng = np.random.default_rng(1)
    x, y = warp_problem(rng)
    rows = []
    for dtype in dtypes:
        with jax.enable_x64(dtype == np.float64):
            fx, fy = jnp.asarray(x, dtype), jnp.asarray(y, dtype)
            fit = eqx.filter_jit(lambda a, b: rbf.fit_multilevel(a, b))
            fit_eval = eqx.filter_jit(lambda a, b, q: rbf.fit_multilevel(a, b)(q))
            compiled, _ = aot(fit, fx, fy)
            t_fit, model = timed(lambda c=compiled, a=(fx, fy): c(*a), repeats, warmup=False)
            levels = int(model.n_levels)
            for m in query_sizes:
                xq = np.random.default_rng(2).uniform(0.0, 1.0, (m, 2))
                fq = jnp.asarray(xq, dtype)
                reps = repeats if m <= 10_000 else max(2, repeats // 2)
                compiled, _ = aot(fit_eval, fx, fy, fq)
                t_k, out = timed(lambda c=compiled, a=(fx, fy, fq): c(*a), reps, warmup=False)
                row = [dtype.__name__, f"{m:,}", fmt_t(t_fit), fmt_t(t_k), str(levels)]
                scipy_t = {}
                for kernel in ("thin_plate_spline", "gaussian"):
                    t_s, _ = timed(
                        lambda kernel=kernel, xq=xq, dtype=dtype: scipy_fit_eval(
                            x.astype(dtype), y.astype(dtype), xq.astype(dtype), kernel
                        ),
                        reps,
                        warmup=False,
                    )
                    scipy_t[kernel] = t_s
                    row.append(fmt_t(t_s))
                tps = scipy_fit_eval(x, y, xq, "thin_plate_spline")
                tps_diff = float(np.abs(np.asarray(out) - tps).max())
                ratio = min(scipy_t.values()) / t_k
                row += [f"{ratio:.2f}×", f"{tps_diff:.1e}"]
                rows.append(row)
                results[f"single_{dtype.__name__}_{m}"] = ratio
                results[f"why_single_{dtype.__name__}_{m}"] = (
                    f"{levels} levels × {N_POINTS} kernels per query (SciPy: {N_POINTS} + a "
                    f"linear polynomial); the fit alone ({fmt_t(t_fit)}) is "
                    f"{int(np.sum(np.asarray(model.lam)[:levels] > 0))} SVD + GCV levels and "
                    f"{int(np.sum(np.asarray(model.lam)[:levels] == 0))} interpolated (Jacobi)"
                )
    header = ["dtype", "query points", "kabuki fit", "kabuki fit + eval", "levels",
              "SciPy TPS fit + eval", f"SciPy Gaussian (ε={SCIPY_GAUSSIAN_EPS:g}) fit + eval",
              "speed-up vs faster SciPy", "max |kabuki − TPS|"]  # fmt: skip
    return "\n".join(
        [
            f"## 2. One {N_POINTS}-point warp (2-D → 2-D)",
            "",
            f"{N_POINTS} points on a jittered grid in [0, 1]², moved by a smooth random "
            "displacement (affine + three Gaussian bumps, ≈ 0.04); query points uniform in "
            "[0, 1]². kabuki_jax: one `eqx.filter_jit` function doing `fit_multilevel` (defaults) "
            "and evaluation, timed after compilation (median of "
            f"{repeats} runs; {max(2, repeats // 2)} above 10,000 points). SciPy always computes "
            "in "
            "float64 (float32 input is cast), so its two rows per size differ only by noise. "
            "The last column shows how far the two interpolants differ (they are different "
            "interpolants; only the data points are shared).",
            "",
            table(header, rows),
        ]
    )


def section_single_compact(query_sizes, repeats, results: dict) -> str:
    """One 68-point warp, Wendland C4 float32: sparse against dense evaluation and SciPy."""
    x, y = warp_problem(np.random.default_rng(1))
    fx, fy = jnp.asarray(x, np.float32), jnp.asarray(y, np.float32)
    rows = []
    for m in query_sizes:
        xq = np.random.default_rng(2).uniform(0.0, 1.0, (m, 2))
        fq = jnp.asarray(xq, np.float32)
        t_sp = {}
        for sparse in (None, False):  # None here means `sparse=True`
            fn = eqx.filter_jit(
                lambda a, b, q, s=(sparse is None) or False: rbf.fit_multilevel(
                    a, b, kernel="wendland_c4"
                )(q, sparse=s)
            )
            compiled, _ = aot(fn, fx, fy, fq)
            t_sp[sparse], _ = timed(lambda c=compiled, a=(fx, fy, fq): c(*a), repeats, False)
        t_tps, _ = timed(lambda q=xq: scipy_fit_eval(x, y, q, "thin_plate_spline"), repeats)
        t_g, _ = timed(lambda q=xq: scipy_fit_eval(x, y, q, "gaussian"), repeats)
        best = min(t_tps, t_g)
        results[f"compact_one_{m}"] = best / t_sp[None]
        rows.append([f"{m:,}", fmt_t(t_sp[None]), fmt_t(t_sp[False]), fmt_t(t_tps), fmt_t(t_g),
                     f"{best / t_sp[None]:.2f}×", f"{best / t_sp[False]:.2f}×"])  # fmt: skip
    return "\n".join([
        "## 2b. One 68-point warp, Wendland C4, float32: sparse against dense evaluation", "",
        "As §2 (same problem, `eqx.filter_jit` of fit + evaluation, compiled ahead of time), "
        "with `kernel=\"wendland_c4\"`; sparse is `sparse=True`, dense `sparse=False` (one model "
        "with fewer than 256 centres is evaluated densely by default, from this table). "
        "Times are \"median (fastest)\".", "",
        table(["query points", "kabuki sparse fit + eval", "kabuki dense fit + eval",
               "SciPy TPS fit + eval", "SciPy Gaussian fit + eval", "sparse vs faster SciPy",
               "dense vs faster SciPy"], rows),
    ])  # fmt: skip


# ----------------------------------------------------------------------------- 3. batched


def make_batched(kernel, max_levels, chunk_size, mode, batch_size=None):
    def one(x, y, xq):
        model = rbf.fit_multilevel(x, y, kernel=kernel, max_levels=max_levels)
        return model(xq, chunk_size=chunk_size), model.n_levels, model.converged

    if mode == "vmap":
        return eqx.filter_jit(lambda x, y, xq: jax.vmap(one)(x, y, xq))
    if mode in ("sorted", "sorted_dense"):
        # "sorted" evaluates compact kernels sparsely (the default); "sorted_dense" forces
        # the dense path, for the side-by-side comparison.
        sparse = None if mode == "sorted" else False

        def sorted_fn(x, y, xq):
            fit = lambda a, b: rbf.fit_multilevel(a, b, kernel=kernel, max_levels=max_levels)
            models = jax.vmap(fit)(x, y)
            out = rbf.evaluate_batch(models, xq, group_size=batch_size, sparse=sparse)
            return out, models.n_levels, models.converged

        return eqx.filter_jit(sorted_fn)
    return eqx.filter_jit(
        lambda x, y, xq: jax.lax.map(lambda a: one(*a), (x, y, xq), batch_size=batch_size)
    )


def exp_rates(size: int, dtype) -> tuple[float, float]:
    """Elements per second of ``np.exp`` and of a jitted ``jnp.exp`` on ``size`` elements."""
    a = -np.random.default_rng(0).uniform(0.0, 4.0, size).astype(dtype)
    out = np.empty_like(a)
    t_np, _ = timed(lambda: np.exp(a, out=out), 5)
    ja = jnp.asarray(a)
    jexp = jax.jit(lambda v: jnp.exp(v))
    t_j, _ = timed(lambda: jexp(ja), 5)
    return size / t_np, size / t_j


def section_batched(n_problems, n_query, chunk_size, batch_size, repeats, plan, results) -> str:
    """``plan`` maps a dtype name to the (kernel, max_levels, mode) runs and the kernels also
    run with max_levels cut to what the problems needed."""
    rng = np.random.default_rng(3)
    probs = [warp_problem(rng) for _ in range(n_problems)]
    xs = np.stack([p[0] for p in probs])
    ys = np.stack([p[1] for p in probs])
    xq = np.random.default_rng(4).uniform(0.0, 1.0, (n_problems, n_query, 2))
    n = N_POINTS
    rows, rate_rows, notes = [], [], []

    # SciPy: a Python loop over the problems (float64 always).
    scipy_t = {}
    for kernel in ("thin_plate_spline", "gaussian"):
        reps = 1 if n_problems >= 500 else repeats

        def loop(kernel=kernel):
            return [scipy_fit_eval(xs[i], ys[i], xq[i], kernel) for i in range(n_problems)]

        t, _ = timed(loop, reps, warmup=False)
        scipy_t[kernel] = t
        evals = n_problems * n_query * n
        rows.append(["SciPy loop", "float64", kernel, "–", "–", fmt_t(t),
                     f"{n_problems / t:,.0f}", "1.00×" if kernel == "thin_plate_spline"
                     else f"{scipy_t['thin_plate_spline'] / t:.2f}×",
                     f"{evals / t:.2e}", "–"])  # fmt: skip
    scipy_best = min(scipy_t.values())

    for dtype in (np.float32, np.float64):
        if dtype.__name__ not in plan:
            continue
        with jax.enable_x64(dtype == np.float64):
            bx, by, bq = (jnp.asarray(a, dtype) for a in (xs, ys, xq))
            np_rate, jax_rate = exp_rates(n_query * n * 16, dtype)
            rate_rows.append([dtype.__name__, f"{np_rate:.2e}", f"{jax_rate:.2e}"])
            needed = {}
            configs, cut_kernels = plan[dtype.__name__]
            for kernel, max_levels, mode in configs:
                bs = 16 if mode.startswith("sorted") else batch_size
                fn = make_batched(kernel, max_levels, chunk_size, mode, bs)
                compiled, _ = aot(fn, bx, by, bq)
                t, (_, lev, conv) = timed(
                    lambda c=compiled, a=(bx, by, bq): c(*a), repeats, warmup=False
                )
                lev = np.asarray(lev)
                needed[kernel] = int(lev.max())
                rows.append(batched_row(kernel, dtype, max_levels, mode, bs, t, lev,
                                        conv, n_problems, n_query, n, scipy_t))  # fmt: skip
                results[f"batch_{kernel}_{mode}_{dtype.__name__}"] = scipy_best / t
                if kernel.startswith("wendland"):
                    fit_only = aot(
                        eqx.filter_jit(jax.vmap(lambda a, b, k=kernel, ml=max_levels:
                                                rbf.fit_multilevel(a, b, kernel=k,
                                                                   max_levels=ml).n_levels)),
                        bx, by)[0]  # fmt: skip
                    t_fit, _ = timed(lambda c=fit_only, a=(bx, by): c(*a), repeats, warmup=False)
                    how = ("evaluated densely (`sparse=False`)" if mode == "sorted_dense" else
                           "narrow levels evaluated sparsely from 24-wide neighbour lists of "
                           "128-query blocks, the 2–3 wide levels (support ≈ the whole "
                           "domain) densely; the fit stays dense")  # fmt: skip
                    results[f"why_batch_{kernel}_{mode}_{dtype.__name__}"] = (
                        f"{how}; the vmapped fit alone (dense SVD + GCV per level) takes "
                        f"{fmt_t(t_fit)} of the {fmt_t(t)}, so the SciPy loop "
                        f"({fmt_t(scipy_best)}) allows at most {scipy_best / t_fit:.1f}× "
                        "even with free evaluation"
                    )
                if kernel == "gaussian" and mode == "vmap":
                    results[f"batched_{dtype.__name__}"] = scipy_best / t
                    evals = float(np.sum(computed_levels(lev, mode, None))) * n_query * n
                    results[f"why_batched_{dtype.__name__}"] = (
                        f"{lev.max()} levels × {n} centres × {n_query:,} queries per problem "
                        f"({evals:.1e} kernel values in all); at this machine's np.exp rate "
                        f"({np_rate:.1e}/s) the exponentials alone take {fmt_t(evals / np_rate)}, "
                        f"so ≤ {scipy_best / (evals / np_rate):.1f}× the SciPy loop is possible"
                    )
                if kernel == "gaussian" and mode == "lax.map":
                    results[f"batched_laxmap_{dtype.__name__}"] = scipy_best / t
            # The same problems with max_levels cut to the most any of them needed (so every
            # one still converges).
            for kernel in cut_kernels:
                ml = needed[kernel]
                fn = make_batched(kernel, ml, chunk_size, "vmap")
                compiled, _ = aot(fn, bx, by, bq)
                t, (_, lev, conv) = timed(
                    lambda c=compiled, a=(bx, by, bq): c(*a), repeats, warmup=False
                )
                rows.append(batched_row(kernel, dtype, ml, "vmap", None, t, np.asarray(lev),
                                        conv, n_problems, n_query, n, scipy_t))  # fmt: skip
                if kernel == "gaussian":
                    results[f"batched_tuned_{dtype.__name__}"] = scipy_best / t
    header = ["method", "dtype", "kernel", "max_levels", "levels needed (mean/max)",
              "time", "problems/s", "vs SciPy TPS loop", "kernel evals/s (computed)",
              "kernel evals/s (needed)"]  # fmt: skip
    notes.append(
        f"`chunk_size={chunk_size}` query rows per evaluation chunk for `vmap` and `lax.map`; "
        f"`jax.lax.map` with `batch_size={batch_size}` (vmaps {batch_size} problems at a "
        "time). Under `vmap` a level is skipped only when it is inactive in every problem "
        "vmapped together, so each problem costs the most levels any problem of its batch "
        "needs. `evaluate_batch` sorts the fitted problems by their level count and "
        "evaluates 16 at a time, so each group pays for the levels of similar problems (its "
        'fit is still one vmap over all). "computed" counts problems × queries × centres × '
        'the levels evaluated plus the fit\'s 2·n² kernel values per level; "needed" counts '
        "only each problem's own active levels (for the sparse rows it overstates the work: "
        "narrow levels touch only the 24 listed centres). The Wendland `evaluate_batch` row "
        "evaluates the narrow levels sparsely (its default for compact kernels); the `vmap` "
        "row is dense (one model with < 256 centres is) and the `sparse=False` row is the "
        "dense reference, side by side."
    )
    return "\n".join(
        [
            f"## 3. Batched: {n_problems:,} problems × {n} points → {n_query:,} queries each",
            "",
            " ".join(notes),
            f" kabuki_jax functions are compiled ahead of time; times are medians of {repeats} "
            'runs ("median (fastest)"); the SciPy loop is '
            f"{'run once' if n_problems >= 500 else f'median of {repeats}'}.",
            "",
            table(header, rows),
            "",
            "Exponential throughput on this machine, on an array the size of one problem's "
            f"computed kernel matrix ({n_query:,} × {n} × 16 elements), elements per second — "
            "the bound for exp-based kernels (Gaussian); the Wendland kernels are polynomials:",
            "",
            table(["dtype", "np.exp", "jitted jnp.exp"], rate_rows),
        ]
    )


def computed_levels(lev: np.ndarray, mode: str, batch_size: int | None) -> np.ndarray:
    """Levels evaluated per problem: a level is skipped only when it is inactive in every
    problem that is vmapped together (the whole batch, or each `lax.map` batch)."""
    group = lev.size if mode == "vmap" or batch_size is None else batch_size
    if mode.startswith("sorted"):  # evaluate_batch groups problems with similar level counts
        lev = np.sort(lev)
    out = np.empty_like(lev)
    for start in range(0, lev.size, group):
        out[start : start + group] = lev[start : start + group].max()
    return out


def batched_row(kernel, dtype, max_levels, mode, batch_size, t, lev, conv, b, m, n, scipy_t):
    computed = float(np.sum(computed_levels(lev, mode, batch_size))) * (m * n + 2 * n * n)
    needed = float(np.sum(lev)) * (m * n + 2 * n * n)
    label = {
        "vmap": "kabuki vmap",
        "lax.map": f"kabuki lax.map (batch {batch_size})",
        "sorted": f"kabuki vmap fit + `evaluate_batch` (groups of {batch_size}; "
        "sparse for compact kernels)",
        "sorted_dense": f"kabuki vmap fit + `evaluate_batch` (groups of {batch_size}), "
        "`sparse=False`",
    }[mode]
    conv_note = "" if bool(np.all(conv)) else f" ({int(np.sum(~np.asarray(conv)))} unconverged)"
    return [label, dtype.__name__, kernel, str(max_levels), f"{lev.mean():.1f} / {lev.max()}"
            + conv_note, fmt_t(t), f"{b / t:,.0f}", f"{scipy_t['thin_plate_spline'] / t:.1f}×",
            f"{computed / t:.2e}", f"{needed / t:.2e}"]  # fmt: skip


# ----------------------------------------------------------------------------- rate


def section_rate(n_query, dtypes, results) -> str:
    """Kernel values per second of one fitted model's Gaussian evaluation against a jitted
    ``jnp.exp`` over as many elements, in the same run."""
    rng = np.random.default_rng(1)
    x, y = warp_problem(rng)
    xq = np.random.default_rng(2).uniform(0.0, 1.0, (n_query, 2))
    rows = []
    for dtype in dtypes:
        with jax.enable_x64(dtype == np.float64):
            model = rbf.fit_multilevel(jnp.asarray(x, dtype), jnp.asarray(y, dtype))
            levels = int(model.n_levels)
            fq = jnp.asarray(xq, dtype)
            ev = eqx.filter_jit(lambda m, q: m(q))
            t_eval, _ = timed(lambda ev=ev, m=model, q=fq: ev(m, q), 5)
            size = n_query * N_POINTS * levels
            a = jnp.asarray(-rng.uniform(0.0, 4.0, size).astype(dtype))
            jexp = jax.jit(jnp.exp)
            t_exp, _ = timed(lambda f=jexp, a=a: f(a), 5)
            ratio = t_eval / t_exp
            rows.append([dtype.__name__, f"{n_query:,} × {N_POINTS} × {levels}",
                         fmt_t(t_eval), f"{size / t_eval:.2e}", fmt_t(t_exp),
                         f"{size / t_exp:.2e}", f"{ratio:.2f}×"])  # fmt: skip
            results[f"rate_{dtype.__name__}"] = ratio
            results[f"why_rate_{dtype.__name__}"] = (
                "besides the exp, each pair costs its squared distance (3 flops in 2-D), a "
                "multiply and the weight product"
            )
    header = ["dtype", "kernel values (queries × centres × levels)", "model(xq)",
              "kernel values/s", "jitted jnp.exp, same size", "exp/s",
              "evaluation / exp"]  # fmt: skip
    return "\n".join(
        [
            "## Gaussian evaluation against the `exp` bound",
            "",
            f"One {N_POINTS}-point model (defaults), evaluated at {n_query:,} uniform query "
            "points (`eqx.filter_jit` of `model(xq)`, default chunks), against a jitted "
            "`jnp.exp` over an array with as many elements as the kernel values computed; "
            "medians of at least 5 runs.",
            "",
            table(header, rows),
        ]
    )


# ----------------------------------------------------------------------------- 4. first call

FIRST_CALL = textwrap.dedent(
    """
    import sys, time
    t0 = time.perf_counter()
    import jax
    if sys.argv[1] == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    from kabuki_jax import rbf
    t1 = time.perf_counter()
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (68, 2)).astype(sys.argv[1])
    y = x + 0.05 * np.sin(3 * x)
    t2 = time.perf_counter()
    m = rbf.fit_multilevel(x, y)
    jax.block_until_ready(m.weights)
    t3 = time.perf_counter()
    m = rbf.fit_multilevel(x, y)
    jax.block_until_ready(m.weights)
    t4 = time.perf_counter()
    print(f"import={t1 - t0:.4f} first={t3 - t2:.4f} second={t4 - t3:.4f}")
    """
)


def section_first_call(dtypes, results) -> str:
    rows = []
    for name in dtypes:
        proc = subprocess.run(
            [sys.executable, "-c", FIRST_CALL, name],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "JAX_PLATFORMS": "cpu"},
        )
        vals = dict(re.findall(r"(\w+)=([0-9.]+)", proc.stdout))
        imp, first, second = (float(vals[k]) for k in ("import", "first", "second"))
        rows.append([name, fmt_t(imp), fmt_t(first), fmt_t(second)])
        results[f"first_call_{name}"] = first
    return "\n".join(
        [
            f"## 4. First call of `fit_multilevel` at N = {N_POINTS} in a fresh process",
            "",
            "Each dtype in its own `python -c` subprocess: import time of jax + kabuki_jax, "
            "then the first `fit_multilevel` (trace + compile + run) and a second call with "
            "the same shapes (run only).",
            "",
            table(["dtype", "import", "first call (compile + run)", "second call"], rows),
        ]
    )


# ----------------------------------------------------------------------------- 6. fit solvers


def section_fixed(n_problems, n_query, repeats, results) -> str:
    """The batched Wendland C4 problems of §3 (float32) fitted with λ by GCV (the SVD per
    level) against a fixed λ (``ridge=0.0``: the floor eps^¾·s_max², where GCV puts λ on
    noise-free data) solved by the SVD and by Cholesky, fit alone and with `evaluate_batch`,
    beside the SciPy loops, in one run."""
    rng = np.random.default_rng(3)
    probs = [warp_problem(rng) for _ in range(n_problems)]
    xs = np.stack([p[0] for p in probs])
    ys = np.stack([p[1] for p in probs])
    xq = np.random.default_rng(4).uniform(0.0, 1.0, (n_problems, n_query, 2))
    scipy_t = {}
    for kernel in ("thin_plate_spline", "gaussian"):

        def loop(k=kernel):
            return [scipy_fit_eval(xs[i], ys[i], xq[i], k) for i in range(n_problems)]

        t, _ = timed(loop, repeats, warmup=False)
        scipy_t[kernel] = t
    scipy_best = min(scipy_t.values())
    rows = [[f"SciPy loop ({k})", "–", "–", "–", fmt_t(t), "–", "–"] for k, t in scipy_t.items()]
    configs = [
        ("λ by GCV, SVD per level (default)", {}),
        ("fixed λ (`ridge=0.0`, the floor), `solver=\"svd\"`", {"ridge": 0.0, "solver": "svd"}),
        ("fixed λ (`ridge=0.0`, the floor), `solver=\"cholesky\"`",
         {"ridge": 0.0, "solver": "cholesky"}),
    ]  # fmt: skip
    ref_out, fit_times = None, {}
    with jax.enable_x64(False):
        bx, by, bq = (jnp.asarray(a, np.float32) for a in (xs, ys, xq))
        for label, kw in configs:
            fit = lambda a, b, kw=kw: rbf.fit_multilevel(a, b, kernel="wendland_c4", **kw)
            fit_only = aot(eqx.filter_jit(jax.vmap(lambda a, b, f=fit: f(a, b).n_levels)),
                           bx, by)[0]  # fmt: skip
            t_fit, lev = timed(lambda c=fit_only: c(bx, by), repeats, warmup=False)

            def both(a, b, q, f=fit):
                models = jax.vmap(f)(a, b)
                return rbf.evaluate_batch(models, q, group_size=16)

            compiled = aot(eqx.filter_jit(both), bx, by, bq)[0]
            t_all, out = timed(lambda c=compiled: c(bx, by, bq), repeats, warmup=False)
            out, lev = np.asarray(out), np.asarray(lev)
            if ref_out is None:
                ref_out = out
            diff = np.abs(out - ref_out).max()
            fit_times[kw.get("solver", "gcv")] = (t_fit, t_all)
            rows.append([label, f"{lev.mean():.1f} / {lev.max()}", fmt_t(t_fit),
                         f"{fit_times['gcv'][0] / t_fit:.2f}×", fmt_t(t_all),
                         f"{scipy_best / t_all:.2f}×", f"{diff:.1e}"])  # fmt: skip
    t_fit, t_all = fit_times["cholesky"]
    results["batch_wendland_c4_cholesky_float32"] = scipy_best / t_all
    results["why_batch_wendland_c4_cholesky_float32"] = (
        f"the Cholesky fit takes {fmt_t(t_fit)} (the GCV/SVD fit {fmt_t(fit_times['gcv'][0])}), "
        f"but evaluation (sparse, `evaluate_batch`) still takes ≈ {fmt_t(t_all - t_fit)}, so "
        f"against the {fmt_t(scipy_best)} SciPy loop at most "
        f"{scipy_best / max(t_all - t_fit, 1e-9):.1f}× is possible even with a free fit"
    )
    header = ["method (Wendland C4, float32)", "levels (mean/max)", "fit alone (vmap)",
              "fit speed-up", "fit + `evaluate_batch`", "vs faster SciPy loop",
              "max |Δ| vs GCV fit"]  # fmt: skip
    return "\n".join([
        f"## 6. Fixed λ: Cholesky against the SVD ({n_problems:,} problems × {N_POINTS} points "
        f"→ {n_query:,} queries, float32)",
        "",
        "The problems of §3. A fixed λ needs no spectrum, so each level is one Cholesky of "
        "HᵀH + λI (`solver=\"cholesky\"`) instead of an SVD and the GCV search. `ridge=0.0` "
        "is floored at eps^¾·s_max², the λ GCV chooses on noise-free data; the last column "
        "is how far the outputs move from the default (GCV) fit. Times are medians of "
        f"{repeats} runs; everything compiled ahead of time and run in one process.",
        "",
        table(header, rows),
    ])  # fmt: skip


def section_cg(n, results) -> str:
    """Would GCV by Hutchinson trace estimation and CG pay for large N? The condition number
    of HᵀH + λI at each level's GCV λ (Franke, one common radius, float64), the CG iterations
    it implies, and a real CG run at level 0 against one eigh, in one run."""
    rows = []
    with jax.enable_x64(True), one_blas_thread():
        x = grid(round(np.sqrt(n)))
        f = franke(*x.T)
        model = rbf.fit_multilevel(x, f, radii="common")
        xc = jnp.asarray(x) - model.x_shift
        mask = jnp.ones((n,), bool)
        kappas = []
        for lv in range(int(model.n_levels)):
            H = np.asarray(_masked_design(rbf.Gaussian(), xc, model.radii[lv], mask))
            mu = np.linalg.eigvalsh(H) ** 2
            lam = float(model.lam[lv])
            kappa = (mu.max() + lam) / (mu.min() + lam)
            kappas.append(kappa)
            its = 0.5 * np.sqrt(kappa) * np.log(2 / 1e-8)
            rows.append([lv, f"{lam / mu.max():.1e}", f"{float(model.gamma[lv]):.1f}",
                         f"{kappa:.1e}", f"{its:,.0f}"])  # fmt: skip
        H = _masked_design(rbf.Gaussian(), xc, model.radii[0], mask)
        lam = model.lam[0]
        probes = jnp.asarray(np.random.default_rng(0).choice([-1.0, 1.0], (n, 20)))

        @jax.jit
        def cg(B, iters):
            def body(_, st):
                X, R, P, rr = st
                AP = H @ (H @ P) + lam * P
                alpha = rr / jnp.sum(P * AP, 0)
                X, R = X + alpha * P, R - alpha * AP
                rr2 = jnp.sum(R * R, 0)
                return X, R, R + (rr2 / rr) * P, rr2

            st = (jnp.zeros_like(B), B, B, jnp.sum(B * B, 0))
            return jnp.sqrt(jax.lax.fori_loop(0, iters, body, st)[3] / jnp.sum(B * B, 0)).max()

        iters = 1000
        jax.block_until_ready(cg(probes, 2))
        t_cg, res = timed(lambda: cg(probes, iters), 1, warmup=False)
        eigh = jax.jit(lambda h: jnp.linalg.eigh(h))
        t_eigh, _ = timed(lambda: eigh(H), 2)
    worst = max(kappas)
    need = 0.5 * np.sqrt(worst) * np.log(2 / 1e-8)
    results["cg_note"] = (
        f"GCV by Hutchinson + CG would not pay: the levels that do the work have λ at the "
        f"floor, where cond(HᵀH + λI) ≈ {worst:.0e} needs ≈ {need:.0e} CG iterations; at "
        f"N = {n} 1,000 iterations with 20 probes took {fmt_t(t_cg)} (one eigh "
        f"{fmt_t(t_eigh)}) and left a relative residual of {float(res):.1e} (§7)"
    )
    return "\n".join([
        f"## 7. Large N: would Hutchinson trace estimation with CG pay? (Franke N = {n}, "
        "`radii=\"common\"`, float64)",
        "",
        "Per level: λ/s_max² chosen by GCV, γ, κ = cond(HᵀH + λI) and the CG iterations "
        "½·√κ·ln(2/10⁻⁸) it implies for a 1e-8 solve (each GCV evaluation needs such solves "
        "for every Hutchinson probe).",
        "",
        table(["level", "λ / s_max²", "γ", "κ", "CG iterations (estimate)"], rows),
        "",
        f"Measured at level 0: CG on (HᵀH + λI)Z = B for 20 Rademacher probes, {iters:,} "
        f"iterations: {fmt_t(t_cg)}, relative residual {float(res):.1e}; one dense eigh of "
        f"the same H: {fmt_t(t_eigh)} (one BLAS thread). The levels with λ at the top of the "
        "GCV range (κ ≈ 1) would converge in a few iterations, but they are the ones that "
        "change nothing. Not shipped: the stochastic path cannot beat eigh here.",
    ])  # fmt: skip


# ----------------------------------------------------------------------------- report


def verdicts(results: dict, quick: bool) -> str:
    rows = []
    for key in ("why_franke_time_4225_common", "why_franke_time_1089_common"):
        if "cg_note" in results and key in results:
            results[key] += "; " + results["cg_note"]

    def add(target, key, ok, shown):
        if key in results:
            met = ok(results[key])
            dtype = key.rsplit("_", 1)[-1]
            fallback = f"why_batched_{dtype}" if key.startswith("batch") else ""
            why = "" if met else results.get(f"why_{key}", results.get(fallback, ""))
            rows.append([target, shown(results[key]), "met" if met else "NOT met", why])

    rms = lambda v: f"{v:.1e}"
    add("Franke N = 1089 defaults: RMS ≤ 3e-6, no tuned parameter", "franke_rms_1089",
        lambda v: v <= 3e-6, rms)  # fmt: skip
    add("Franke N = 1089 defaults: RMS ≤ 3e-7 (aim)", "franke_rms_1089",
        lambda v: v <= 3e-7, rms)  # fmt: skip
    add("Franke N = 1089 defaults: fit ≤ 1.5 s", "franke_time_1089", lambda v: v <= 1.5, fmt_t)
    add('Franke N = 1089 `radii="common"` (eigh): RMS ≤ 3e-6', "franke_rms_1089_common",
        lambda v: v <= 3e-6, rms)  # fmt: skip
    add('Franke N = 1089 `radii="common"` (eigh): fit ≤ 1.5 s', "franke_time_1089_common",
        lambda v: v <= 1.5, fmt_t)  # fmt: skip
    add('Franke N = 4225 `radii="common"` (eigh): fit ≤ 90 s', "franke_time_4225_common",
        lambda v: v <= 90.0, fmt_t)  # fmt: skip
    add('Franke N = 4225 `radii="common"` (eigh): RMS ≤ 3e-7', "franke_rms_4225_common",
        lambda v: v <= 3e-7, rms)  # fmt: skip
    for key in sorted(k for k in results if k.startswith("single_")):
        _, dtype, m = key.split("_")
        add(f"one problem, {int(m):,} queries, {dtype}: ≥ 1× SciPy", key,
            lambda v: v >= 1.0, lambda v: f"{v:.2f}× the faster SciPy")  # fmt: skip
    shown = lambda v: f"{v:.2f}× the faster SciPy loop"
    for mode in ("vmap", "lax.map", "sorted"):
        add(f"batched float32 Gaussian ({mode}): ≥ 2× SciPy",
            f"batch_gaussian_{mode}_float32", lambda v: v >= 2.0, shown)  # fmt: skip
    for mode in ("vmap", "sorted", "sorted_dense"):
        add(f"batched float32 Wendland C4 ({mode}): ≥ 10× SciPy",
            f"batch_wendland_c4_{mode}_float32", lambda v: v >= 10.0, shown)  # fmt: skip
    add("batched float32 Wendland C4, fixed λ, Cholesky fit + sparse `evaluate_batch`: ≥ 10× "
        "SciPy", "batch_wendland_c4_cholesky_float32", lambda v: v >= 10.0, shown)  # fmt: skip
    for dtype in ("float32", "float64"):
        add(f"Gaussian evaluation {dtype}: within 1.5× of the jitted exp", f"rate_{dtype}",
            lambda v: v <= 1.5, lambda v: f"{v:.2f}× the exp time")  # fmt: skip
    for dtype in ("float32", "float64"):
        add(f"first call {dtype} ≤ 3 s", f"first_call_{dtype}", lambda v: v <= 3.0, fmt_t)
    out = ["## Targets", ""]
    if quick:
        out += ["(smoke run with small sizes: these verdicts are not the real ones)", ""]
    out.append(table(["target", "measured", "verdict", "why not (from this run)"], rows))
    return "\n".join(out)


def header_block(args) -> str:
    return "\n".join(
        [
            "# Multilevel RBF engine (`kabuki_jax.rbf`)",
            "",
            f"Generated by `python benchmarks/bench_rbf.py{' --quick' if args.quick else ''}"
            f"{' --big' if args.big else ''}` on "
            f"{dt.datetime.now().isoformat(timespec='minutes')}.",
            "",
            table(
                ["machine", "value"],
                [
                    ["CPU", cpu_model()],
                    ["cores (`os.cpu_count()`)", str(os.cpu_count())],
                    ["Python", platform.python_version()],
                    ["jax / jaxlib", f"{jax.__version__} / {jaxlib.__version__}"],
                    ["numpy / scipy", f"{np.__version__} / {scipy.__version__}"],
                    ["JAX backend", jax.default_backend()],
                    ["dtype", "float64 for §1; float32 and float64 for §2–4 (as marked)"],
                    ["load average at start (1/5/15 min)", load()],
                ],
            ),
            "",
            "The machine is shared: other jobs (test suites of other work) ran at the same "
            "time, so the timings are noisy and pessimistic; the load average is printed "
            "beside each section.",
        ]
    )


def write_section(path: pathlib.Path, body: str) -> None:
    """Replace (or add) this benchmark's section of ``path``, keeping every other section."""
    block = f"{BEGIN}\n{body.rstrip()}\n{END}\n"
    text = path.read_text() if path.exists() else "# Benchmarks\n\n"
    if BEGIN in text and END in text:
        start, stop = text.index(BEGIN), text.index(END) + len(END)
        text = text[:start] + block.rstrip("\n") + text[stop:]
    else:
        text = text.rstrip("\n") + "\n\n" + block
    path.write_text(text)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run, small sizes")
    parser.add_argument("--big", action="store_true",
                        help="also fit per-point (SVD) multilevel at N = 4225")  # fmt: skip
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="Markdown file to update (default: RESULTS.md for a full run, "
                        "none for --quick)")  # fmt: skip
    parser.add_argument("--sections",
                        default="franke,single,single_compact,batched,rate,first,fixed,cg",
                        help="comma-separated subset of "
                        "franke,single,single_compact,batched,rate,first,fixed,cg")  # fmt: skip
    parser.add_argument("--wendland-only", action="store_true",
                        help="batched section: only the SciPy loops and the float32 Wendland "
                        "C4 rows (dense vs sparse evaluation)")  # fmt: skip
    args = parser.parse_args(argv)
    global BUDGET
    BUDGET = 0.3 if args.quick else BUDGET
    sections = set(args.sections.split(","))
    out_path = args.out if args.out is not None else (None if args.quick else RESULTS)
    results: dict = {}
    parts = [header_block(args)]
    start = time.perf_counter()

    def run(name, fn, *a):
        if name in sections:
            t0 = time.perf_counter()
            text = fn(*a, results)
            parts.append(
                text + f"\n\n(section wall time {fmt_t(time.perf_counter() - t0)}, "
                f"load average after {load()})"
            )
            print(parts[-1] + "\n", flush=True)

    if args.quick:
        run("franke", section_franke, [81], ["gaussian"], False)
        run("single", section_single, [5_000], 3, [np.float32])
        plan = {"float32": ([("gaussian", 16, "vmap")], [])}
        run("batched", section_batched, 4, 200, 100, 2, 2, plan)
        run("rate", section_rate, 20_000, [np.float32])
        run("first", section_first_call, ["float32"])
        run("fixed", section_fixed, 8, 500, 1)
        run("cg", section_cg, 289)
    else:
        run("franke", section_franke, [81, 289, 1089, 4225], ["gaussian", "wendland_c4"], args.big)
        run("single", section_single, [5_000, 200_000], 5, [np.float32, np.float64])
        run("single_compact", section_single_compact, [5_000, 200_000], 5)
        g16 = [("gaussian", 16, "vmap"), ("gaussian", 16, "lax.map"), ("gaussian", 16, "sorted")]
        plan = {
            "float32": ([*g16, ("wendland_c4", 16, "vmap"), ("wendland_c4", 16, "sorted_dense"),
                         ("wendland_c4", 16, "sorted")], []),
            "float64": ([("gaussian", 16, "vmap"), ("gaussian", 16, "sorted")], []),
        }  # fmt: skip
        if args.wendland_only:
            w16 = [("wendland_c4", 16, "sorted_dense"), ("wendland_c4", 16, "sorted")]
            plan = {"float32": (w16, [])}
        run("batched", section_batched, N_BATCH, 5_000, 250, 50, 2, plan)
        run("rate", section_rate, 200_000, [np.float32, np.float64])
        run("first", section_first_call, ["float32", "float64"])
        run("fixed", section_fixed, N_BATCH, 5_000, 2)
        run("cg", section_cg, 1089)
    parts.insert(1, verdicts(results, args.quick))
    parts.append(f"Total benchmark wall time: {fmt_t(time.perf_counter() - start)}.")
    report = "\n\n".join(parts) + "\n"
    print(parts[1])
    if out_path is not None:
        write_section(out_path, report)
        print(f"\nwritten to {out_path}")


if __name__ == "__main__":
    main()
