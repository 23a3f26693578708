"""Tuning a kernel's shape by minimising the GCV or LOOCV score with optimistix.

The paper fixes the kernel and lets the multilevel radii do the work; researchers who try
other kernels want to tune their shapes. Every level's score is a differentiable function
of the kernel's parameters (see ``ridge_solve``), so a quasi-Newton minimiser can tune them.

Why the radius scale is bounded: for smooth data GCV keeps improving as the radii grow, towards
the flat limit where the design matrix is ill-conditioned beyond the working precision. A user
kernel like (1 + q²)^−β even has a valley to infinity (β → ∞ with β/scale² fixed is the
Gaussian). The scale is therefore parametrised as log(scale) = L·sin(u): it stays inside
[e^−L, e^L], and a bound is a stationary point at finite u, where BFGS can converge, rather
than a limit at infinity, where it would step forever.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float

from ._kernels import AbstractKernel, resolve_kernel
from ._multilevel import _centred, _check_inputs, _masked_design, initial_radii
from ._ridge import ridge_solve

__all__ = ["TunedKernel", "tune_kernel"]

_MAX_LOG_SCALE = float(np.log(8.0))  # the radius scale stays in [1/8, 8]


class TunedKernel(eqx.Module):
    """The result of :func:`tune_kernel`.

    Attributes
    ----------
    kernel : the kernel with its tuned parameters.
    radius_scale : the tuned multiplier of the paper's initial radii (1 if not tuned).
    radii : (n,) the tuned radii, ``radius_scale * initial_radii(x)``.
    score : the criterion at the optimum (with λ chosen by the same criterion).
    initial_score : the criterion before tuning.
    lam : the λ at the optimum.
    steps : the number of optimiser steps.
    result : the optimistix result code (``optx.RESULTS``); ``succeeded`` says whether it is
        ``successful``, and the repr says so first.
    at_bound : whether the radius scale ended at a bound of [1/8, 8] (a sign that the
        criterion wants ever wider, or narrower, kernels).
    """

    kernel: AbstractKernel
    radius_scale: Float[Array, ""]
    radii: Float[Array, " n"]
    score: Float[Array, ""]
    initial_score: Float[Array, ""]
    lam: Float[Array, ""]
    steps: Array
    result: optx.RESULTS
    at_bound: Array

    @property
    def succeeded(self) -> bool:
        return bool(self.result == optx.RESULTS.successful)

    @property
    def message(self) -> str:
        """One line: converged or not (with optimistix's reason), in how many steps."""
        steps = int(self.steps)
        if self.succeeded:
            text = f"converged in {steps} steps"
        else:
            text = f"NOT converged after {steps} steps: {optx.RESULTS[self.result]}"
        if bool(self.at_bound):
            text += "; the radius scale is at its bound"
        return text

    def __repr__(self) -> str:
        return (
            f"TunedKernel({self.message}; score {float(self.score):.4g} from "
            f"{float(self.initial_score):.4g}, radius_scale={float(self.radius_scale):.4g}, "
            f"kernel={self.kernel!r})"
        )


def tune_kernel(
    x: Float[ArrayLike, "n d"],
    y: Float[ArrayLike, "n k"],
    *,
    kernel: AbstractKernel | str | Callable = "gaussian",
    criterion: Literal["gcv", "loocv"] = "gcv",
    tune_radius: bool = True,
    mask: Bool[ArrayLike, " n"] | None = None,
    solver: optx.AbstractMinimiser | None = None,
    max_steps: int = 100,
    throw: bool = False,
) -> TunedKernel:
    """Tune a kernel's shape for a single-level ridge fit by minimising GCV or LOOCV.

    The parameters tuned are the kernel's inexact-array fields (its shape parameters, e.g. a
    user kernel's exponent) and, with ``tune_radius``, a common log-scale factor on the
    paper's initial radii (§3.2 step 2) — the usual "shape parameter" ε of built-in kernels.
    At every trial the λ of the ridge term is chosen by the same criterion (Orr 1996, §6).
    By the envelope theorem the gradient of the optimal score with λ held at its optimum is
    the true gradient, which is what ``ridge_solve`` returns. The radius scale is kept in
    [1/8, 8] through log(scale) = log(8)·sin(u) (see the module notes).

    Parameters
    ----------
    x, y, mask : the data, as for :func:`fit_multilevel`.
    kernel : the kernel to tune; a name, an instance or ``fn(r, radius)``.
    criterion : "gcv" or "loocv".
    tune_radius : also tune the radius scale.
    solver : an optimistix minimiser (default BFGS with rtol = atol = max(√eps, 1e-6) of
        the dtype: 3.5e-4 in float32, whose GCV is noisy below that, 1e-6 in float64).
    max_steps : the optimiser's step budget.
    throw : raise ``RuntimeError`` when the optimiser did not converge (default: return the
        result, whose ``succeeded``, ``message`` and repr say so).
    """
    if criterion not in ("gcv", "loocv"):
        raise ValueError(f"unknown `criterion={criterion!r}`; expected 'gcv' or 'loocv'")
    x, y, mask, _, _ = _check_inputs(x, y, mask, 0.5, None, 1, criterion, None)
    kernel = resolve_kernel(kernel)
    params, static = eqx.partition(kernel, eqx.is_inexact_array)
    if not tune_radius and not jax.tree_util.tree_leaves(params):
        raise ValueError(
            "nothing to tune: the kernel has no array parameters and `tune_radius` is False"
        )
    if solver is None:
        tol = max(float(np.sqrt(np.finfo(x.dtype).eps)), 1e-6)
        solver = optx.BFGS(rtol=tol, atol=tol)
    tuned = _tune(params, static, x, y, mask, criterion, tune_radius, solver, max_steps)
    if throw and not tuned.succeeded:
        raise RuntimeError(f"tune_kernel: {tuned.message}")
    return tuned


@eqx.filter_jit
def _tune(params, static, x, y, mask, criterion, tune_radius, solver, max_steps):
    dtype = x.dtype
    x = jnp.where(mask[:, None], x, 0.0)
    y = jnp.where(mask[:, None], y, 0.0)
    xc, yc, _, _ = _centred(x, y, mask)
    r0 = initial_radii(xc, mask)

    def log_scale_of(u):
        return _MAX_LOG_SCALE * jnp.sin(u) if tune_radius else jnp.zeros((), dtype)

    def solve(theta):
        u, p = theta
        kern = eqx.combine(p, static)
        radii = r0 * jnp.exp(log_scale_of(u))
        H = _masked_design(kern, xc, radii, mask)
        return ridge_solve(H, yc, ridge=criterion, valid=mask), radii

    def objective(theta, _):
        # Scores span many decades; their logarithm is far better scaled for BFGS.
        return jnp.log(solve(theta)[0].score)

    theta0 = (jnp.zeros((), dtype), params)
    initial = solve(theta0)[0].score
    sol = optx.minimise(objective, solver, theta0, max_steps=max_steps, throw=False)
    best, radii = solve(sol.value)
    u, p = sol.value
    log_scale = log_scale_of(u)
    return TunedKernel(
        kernel=eqx.combine(p, static),
        radius_scale=jnp.exp(log_scale),
        radii=radii,
        score=best.score,
        initial_score=initial,
        lam=best.lam,
        steps=sol.stats["num_steps"],
        result=sol.result,
        at_bound=jnp.abs(log_scale) >= _MAX_LOG_SCALE * (1 - 1e-3),
    )
