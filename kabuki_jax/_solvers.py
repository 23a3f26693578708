"""Levenberg–Marquardt in the problem's own precision.

optimistix's :class:`~optimistix.LevenbergMarquardt` starts its trust region's step size as a
default-dtype float: with 64-bit floats on, a float32 problem gets a float64 damping, the
damped system mixes the two precisions and lineax refuses it ("Vector and operator
structures do not match"). :func:`levenberg_marquardt` is that solver with the step size in
the dtype of the unknowns, so a float32 fit runs in a session that has switched x64 on.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx


class _TrustRegion(optx.ClassicalTrustRegion):
    """optimistix's classical trust region, its step size in the dtype of ``y``."""

    def init(self, y, f_info_struct):
        state = super().init(y, f_info_struct)
        dtype = jnp.result_type(*jax.tree.leaves(y))
        return eqx.tree_at(lambda s: s.step_size, state, state.step_size.astype(dtype))


def levenberg_marquardt(
    rtol: float, atol: float, linear_solver: lx.AbstractLinearSolver | None = None
) -> optx.LevenbergMarquardt:
    """``optx.LevenbergMarquardt(rtol, atol, linear_solver=...)`` (Moré 1978; lineax's QR by
    default, as optimistix's) whose damping takes the unknowns' dtype (module docstring)."""
    linear_solver = lx.QR() if linear_solver is None else linear_solver
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear_solver)
    return eqx.tree_at(lambda s: s.search, solver, _TrustRegion())
