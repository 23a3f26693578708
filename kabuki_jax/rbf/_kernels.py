"""Radial kernels h(r; ρ) for the RBF networks.

Each kernel is a function of the distance ``r`` between a point and a centre and of that
centre's radius ``ρ`` (the paper's per-centre radius r_j, §3.1). Global kernels use ρ as their
width; compactly supported kernels vanish for r ≥ ρ.

A kernel is an :class:`equinox.Module`, so its fields (shape parameters) are ordinary JAX
arrays that ``jax.grad`` can differentiate. A user kernel is a few lines::

    class GeneralisedCauchy(kabuki_jax.rbf.AbstractKernel):
        beta: jax.Array

        def __call__(self, r, radius):
            return (1.0 + (r / radius) ** 2) ** (-self.beta)

A plain function ``fn(r, radius)`` is also accepted wherever a kernel is, and is wrapped in
:class:`FunctionKernel`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "KERNELS",
    "AbstractKernel",
    "Cauchy",
    "FunctionKernel",
    "Gaussian",
    "InverseMultiquadric",
    "Multiquadric",
    "WendlandC0",
    "WendlandC2",
    "WendlandC4",
    "resolve_kernel",
]


class AbstractKernel(eqx.Module):
    """A radial kernel h(r; ρ): distance ``r`` ≥ 0 and radius ``ρ`` > 0 → value.

    Subclasses implement ``__call__``; it must broadcast over arrays of ``r`` and ``radius``.
    ``compact`` says whether h vanishes for r ≥ ρ. It is a class constant, so evaluation
    branches on it statically (never on values): compact kernels are evaluated sparsely
    from neighbour lists (see ``MultilevelRBF.__call__``). A user kernel that sets it must
    really vanish for r ≥ ρ.
    """

    compact: ClassVar[bool] = False

    @abc.abstractmethod
    def __call__(
        self, r: Float[ArrayLike, "*#shape"], radius: Float[ArrayLike, "*#shape"]
    ) -> Float[Array, "*#shape"]:
        raise NotImplementedError

    def of_squared(
        self, r2: Float[ArrayLike, "*#shape"], radius: Float[ArrayLike, "*#shape"]
    ) -> Float[Array, "*#shape"]:
        """h from the squared distance r². The engine evaluates kernels through this method:
        kernels that are functions of r² (the Gaussian) override it and skip the square root
        and the division per pair; the default takes the square root, with a zero derivative
        at r = 0 so that gradients pass through the centres."""
        return self(safe_sqrt(r2), radius)


def shared_distances(kernel: AbstractKernel) -> tuple[Callable, Callable]:
    """``(prepare, at)`` with ``at(prepare(r2), radius) == kernel.of_squared(r2, radius)``.

    ``prepare`` is the part of a kernel value that does not depend on the radius, so that an
    evaluation of many levels at the same pairs (the multilevel network) does it once and
    shares it: the square root for a kernel of r (whose ``of_squared`` is the default), r²
    itself for a kernel that overrides ``of_squared`` (the Gaussian). Measured on the ICT
    head (17,761 vertices, 38 centres, 16 Wendland levels, float64): the shared square root
    halves the evaluation (31 → 15 ms).
    """
    if type(kernel).of_squared is AbstractKernel.of_squared:
        return safe_sqrt, kernel
    return (lambda r2: r2), kernel.of_squared


def safe_sqrt(r2: Array) -> Array:
    """√r² with an exact 0 and a zero (not NaN) derivative at r² = 0."""
    positive = r2 > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, r2, 1.0)), 0.0)


class Gaussian(AbstractKernel):
    """h = exp(−r²/ρ²)."""

    compact: ClassVar[bool] = False

    def __call__(self, r, radius):
        q = r / radius
        return jnp.exp(-q * q)

    def of_squared(self, r2, radius):
        # −1/ρ² is formed on the radii (one per centre), so each pair costs a multiply and
        # an exp: the hardware bound of the Gaussian.
        return jnp.exp(r2 * (-1.0 / (radius * radius)))


class Cauchy(AbstractKernel):
    """h = 1 / (1 + r²/ρ²), the kernel of the paper's figure 4."""

    compact: ClassVar[bool] = False

    def __call__(self, r, radius):
        q = r / radius
        return 1.0 / (1.0 + q * q)


class Multiquadric(AbstractKernel):
    """h = sqrt(1 + r²/ρ²) (Hardy). Not positive definite; the ridge term keeps it solvable."""

    compact: ClassVar[bool] = False

    def __call__(self, r, radius):
        q = r / radius
        return jnp.sqrt(1.0 + q * q)


class InverseMultiquadric(AbstractKernel):
    """h = 1 / sqrt(1 + r²/ρ²)."""

    compact: ClassVar[bool] = False

    def __call__(self, r, radius):
        q = r / radius
        return 1.0 / jnp.sqrt(1.0 + q * q)


def _plus(q: Array) -> Array:
    return jnp.maximum(1.0 - q, 0.0)


class WendlandC0(AbstractKernel):
    """Wendland ψ₃,₀: h = (1 − r/ρ)₊², positive definite in d ≤ 3 (Wendland 1995)."""

    compact: ClassVar[bool] = True

    def __call__(self, r, radius):
        t = _plus(r / radius)
        return t * t


class WendlandC2(AbstractKernel):
    """Wendland ψ₃,₁: h = (1 − q)₊⁴ (4q + 1), q = r/ρ; C² and positive definite in d ≤ 3."""

    compact: ClassVar[bool] = True

    def __call__(self, r, radius):
        q = r / radius
        t = _plus(q)
        t2 = t * t
        return t2 * t2 * (4.0 * q + 1.0)


class WendlandC4(AbstractKernel):
    """Wendland ψ₃,₂: h = (1 − q)₊⁶ (35q² + 18q + 3)/3, q = r/ρ; C⁴, positive definite in d ≤ 3."""

    compact: ClassVar[bool] = True

    def __call__(self, r, radius):
        q = r / radius
        t = _plus(q)
        t3 = t * t * t
        return t3 * t3 * ((35.0 * q + 18.0) * q + 3.0) / 3.0


class FunctionKernel(AbstractKernel):
    """Wraps a plain function ``fn(r, radius)`` as a kernel. ``params`` is passed on as a
    third argument when given, so that it can be differentiated: ``fn(r, radius, params)``."""

    fn: Callable = eqx.field(static=True)
    params: ArrayLike | None = None
    compact: ClassVar[bool] = False

    def __call__(self, r, radius):
        if self.params is None:
            return self.fn(r, radius)
        return self.fn(r, radius, self.params)


KERNELS: dict[str, type[AbstractKernel]] = {
    "gaussian": Gaussian,
    "cauchy": Cauchy,
    "multiquadric": Multiquadric,
    "inverse_multiquadric": InverseMultiquadric,
    "wendland_c0": WendlandC0,
    "wendland_c2": WendlandC2,
    "wendland_c4": WendlandC4,
}
"""Built-in kernels by name, as accepted by ``kernel="..."``."""


def resolve_kernel(kernel: AbstractKernel | str | Callable) -> AbstractKernel:
    """Turn a name, a kernel instance or a function ``fn(r, radius)`` into a kernel."""
    if isinstance(kernel, AbstractKernel):
        return kernel
    if isinstance(kernel, str):
        try:
            return KERNELS[kernel.lower()]()
        except KeyError:
            raise ValueError(
                f"unknown `kernel={kernel!r}`; expected one of {sorted(KERNELS)}, "
                "an AbstractKernel instance or a function fn(r, radius)"
            ) from None
    if callable(kernel):
        return FunctionKernel(kernel)
    raise ValueError(
        f"`kernel` should be a kernel name, an AbstractKernel or a function fn(r, radius), "
        f"not {type(kernel).__name__}"
    )
