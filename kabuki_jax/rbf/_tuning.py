"""Tuning a kernel's shape by minimising the GCV or LOOCV score with optimistix.

The paper fixes the kernel and lets the multilevel radii do the work; researchers who try
other kernels want to tune their shapes. Every level's score is a differentiable function
of the kernel's parameters (see ``ridge_solve``), so a quasi-Newton minimiser can tune them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float

from ._kernels import AbstractKernel, resolve_kernel
from ._multilevel import _centred, _check_inputs, _masked_design, initial_radii
from ._ridge import ridge_solve

__all__ = ["TunedKernel", "tune_kernel"]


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
    result : the optimistix result code (``optx.RESULTS``).
    """

    kernel: AbstractKernel
    radius_scale: Float[Array, ""]
    radii: Float[Array, " n"]
    score: Float[Array, ""]
    initial_score: Float[Array, ""]
    lam: Float[Array, ""]
    steps: Array
    result: optx.RESULTS

    @property
    def succeeded(self) -> bool:
        return bool(self.result == optx.RESULTS.successful)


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
) -> TunedKernel:
    """Tune a kernel's shape for a single-level ridge fit by minimising GCV or LOOCV.

    The parameters tuned are the kernel's inexact-array fields (its shape parameters, e.g. a
    user kernel's exponent) and, with ``tune_radius``, a common log-scale factor on the
    paper's initial radii (§3.2 step 2) — the usual "shape parameter" ε of built-in kernels.
    At every trial the λ of the ridge term is chosen by the same criterion (Orr 1996, §6).
    By the envelope theorem the gradient of the optimal score with λ held at its optimum is
    the true gradient, which is what ``ridge_solve`` returns.

    Parameters
    ----------
    x, y, mask : the data, as for :func:`fit_multilevel`.
    kernel : the kernel to tune; a name, an instance or ``fn(r, radius)``.
    criterion : "gcv" or "loocv".
    tune_radius : also tune the radius scale.
    solver : an optimistix minimiser (default BFGS with rtol 1e-6, atol 1e-8).
    max_steps : the optimiser's step budget.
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
    solver = optx.BFGS(rtol=1e-6, atol=1e-8) if solver is None else solver
    return _tune(params, static, x, y, mask, criterion, tune_radius, solver, max_steps)


@eqx.filter_jit
def _tune(params, static, x, y, mask, criterion, tune_radius, solver, max_steps):
    dtype = x.dtype
    x = jnp.where(mask[:, None], x, 0.0)
    y = jnp.where(mask[:, None], y, 0.0)
    xc, yc, _, _ = _centred(x, y, mask)
    r0 = initial_radii(xc, mask)

    def solve(theta):
        log_scale, p = theta
        kern = eqx.combine(p, static)
        radii = r0 * jnp.exp(log_scale if tune_radius else 0.0)
        H = _masked_design(kern, xc, radii, mask)
        return ridge_solve(H, yc, ridge=criterion, valid=mask), radii

    def objective(theta, _):
        # Scores span many decades; their logarithm is far better scaled for BFGS.
        return jnp.log(solve(theta)[0].score)

    theta0 = (jnp.zeros((), dtype), params)
    initial = solve(theta0)[0].score
    sol = optx.minimise(objective, solver, theta0, max_steps=max_steps, throw=False)
    best, radii = solve(sol.value)
    log_scale, p = sol.value
    return TunedKernel(
        kernel=eqx.combine(p, static),
        radius_scale=jnp.exp(log_scale),
        radii=radii,
        score=best.score,
        initial_score=initial,
        lam=best.lam,
        steps=sol.stats["num_steps"],
        result=sol.result,
    )
