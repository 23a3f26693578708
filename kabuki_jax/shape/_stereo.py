"""Symmetry stereo: the depth a visible left/right pair carries in a non-frontal view (§2).

The paper moves each feature point within the image plane at constant depth (and mirrors it
to a hidden partner, its figure 8), so depth is never informed. But a face is symmetric: when
both points of a pair ``(i, j)`` are seen, their 3D displacements mirror each other,
``D_j = M D_i`` with ``M = diag(−1, 1, 1)``, and the two image constraints give four
equations for the three unknowns of ``D_i``. At yaw θ the sum of the pair's horizontal image
motions is ``2 s sin θ D_z``: depth is observed, with a noise gain of ``1 / sin θ``.

All given points are solved jointly by linear least squares (the scaled orthographic camera,
or the pinhole camera linearised at each point), one 3 × 3 system per point:

.. math::  (A_iᵀ A_i + M A_jᵀ A_j M + μ I + κ e_x e_xᵀ [i \\text{ on the plane}]) D_i
           = A_iᵀ r_i + M A_jᵀ r_j

with ``A_i`` the 2 × 3 projection Jacobian, ``r_i`` the image residual, ``A_j, r_j`` present
only when the partner is given too. ``μ = (s / τ)²`` is the MAP weight of a Gaussian prior
``D ~ N(0, τ² I)`` against point noise ``s`` (pixels): a point without a given partner gets the
minimum-norm displacement, which is today's in-plane one, and a pair gets its mirror solution
where the view carries depth (``2 s_img² sin² θ ≫ μ``). Near a frontal view the depth is not
observed and the prior keeps it at 0 (without it, noise / sin θ would set the depth). Plane
points (nose, chin, philtrum) keep x = 0 (``κ`` large) and use the view's freedom for depth.
Finally each point gets the in-plane correction of its remaining residual, so the targets
project onto the drawing *exactly*; ``mirror_residual_px`` reports how far the drawing was
from symmetric.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ..camera import Pose, project
from ..deform import unproject_at_depth

__all__ = ["StereoSettings", "SymmetricTargets", "mirror_partners", "symmetric_targets"]

_M = jnp.array([-1.0, 1.0, 1.0])


class StereoSettings(eqx.Module):
    """Settings of :func:`symmetric_targets`.

    Attributes
    ----------
    noise_px : () point noise ``s`` in pixels (e.g. the identity fit's ``noise_px``).
    prior_std : () ``τ``, the prior standard deviation of a displacement, model units (5 mm:
        what is left after the identity prior).
    plane_weight : () ``κ`` relative to the mean ``‖A_i‖²`` (how hard plane points keep x = 0).
    """

    noise_px: Float[Array, ""] = eqx.field(default=2.0, converter=jnp.asarray)
    prior_std: Float[Array, ""] = eqx.field(default=0.005, converter=jnp.asarray)
    plane_weight: Float[Array, ""] = eqx.field(default=1e6, converter=jnp.asarray)


class SymmetricTargets(eqx.Module):
    """The result of :func:`symmetric_targets`.

    Attributes
    ----------
    targets : (n, 3) model-space positions of the given points (project exactly onto the
        drawing; rows where ``mask`` is False equal the input points).
    displacement : (n, 3) ``targets − points``.
    paired : (n,) which given points had their mirror partner given too (depth observed).
    mirror_residual_px : (n,) image residual of the symmetric least-squares solution before
        the exactness correction (0 where masked).
    """

    targets: Float[Array, "n 3"]
    displacement: Float[Array, "n 3"]
    paired: Bool[Array, " n"]
    mirror_residual_px: Float[Array, " n"]


def mirror_partners(
    vertices: Float[ArrayLike, "V 3"],
    vertex_index: Int[ArrayLike, " n"],
    mask: Bool[ArrayLike, " n"],
    mirror: Int[ArrayLike, " V"],
) -> tuple[Int[Array, " n"], Bool[Array, " n"]]:
    """The ``partner`` rows and ``on_plane`` flags of :func:`symmetric_targets`.

    Positions are compared, not indices, because UV seams split one position into several
    vertices. ``partner`` is −1 for a plane point and where the mirror point is not given.
    """
    p = vertices[vertex_index]
    pm = vertices[mirror[vertex_index]]
    on_plane = jnp.all(pm == p, axis=1)
    same = jnp.all(pm[:, None, :] == p[None, :, :], axis=-1) & mask[None, :]
    partner = jnp.where(jnp.any(same, axis=1) & ~on_plane, jnp.argmax(same, axis=1), -1)
    return partner, on_plane


def _jacobians(pose: Pose, points: Array) -> Array:
    """(n, 2, 3) Jacobian of the projection at each point."""
    return jax.vmap(jax.jacfwd(lambda p: project(pose, p[None])[0]))(points)


@eqx.filter_jit
def symmetric_targets(
    points: Float[Array, "n 3"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    partner: Int[ArrayLike, " n"],
    on_plane: Bool[ArrayLike, " n"],
    pose: Pose,
    settings: StereoSettings | None = None,
) -> SymmetricTargets:
    """3D targets of the given points under the mirror constraint (module docstring).

    Parameters
    ----------
    points : (n, 3) the head's feature points (model space, in the registered shape).
    image_points : (n, 2) their drawing pixels; rows where ``mask`` is False are ignored.
    mask : (n,) which points are given.
    partner : (n,) the row of each point's mirror partner among ``points``, or −1 (no partner
        row, or a plane point).
    on_plane : (n,) points on the symmetry plane x = 0.
    pose : the pose of the drawing.

    jit and vmap safe. For a frontal view the pair equations are dependent in depth and the
    prior keeps the depth displacement at 0, so the result equals the in-plane one.
    """
    settings = StereoSettings() if settings is None else settings
    dtype = points.dtype
    M = _M.astype(dtype)
    partner = jnp.asarray(partner)
    on_plane = jnp.asarray(on_plane, bool)
    q = jnp.where(mask[:, None], image_points, 0.0).astype(dtype)
    A = _jacobians(pose, points).astype(dtype)  # (n, 2, 3)
    r = jnp.where(mask[:, None], q - project(pose, points), 0.0)
    N = jnp.einsum("nki,nkj->nij", A, A) * mask[:, None, None]
    b = jnp.einsum("nki,nk->ni", A, r) * mask[:, None]
    has = (partner >= 0) & mask & ~on_plane
    j = jnp.where(has, partner, 0)
    has = has & mask[j]
    Nm = M[:, None] * N[j] * M[None, :]
    bm = M * b[j]
    scale = jnp.sum(N * jnp.eye(3, dtype=dtype)) / jnp.maximum(3 * jnp.sum(mask), 1)
    eye = jnp.eye(3, dtype=dtype)
    ex = jnp.zeros((3, 3), dtype).at[0, 0].set(1.0)
    lhs = (
        N
        + jnp.where(has[:, None, None], Nm, 0.0)
        + (settings.noise_px / settings.prior_std) ** 2 * eye
        + jnp.where(on_plane[:, None, None], settings.plane_weight * scale * ex, 0.0)
    )
    rhs = b + jnp.where(has[:, None], bm, 0.0)
    D = jnp.linalg.solve(lhs, rhs[..., None])[..., 0]
    D = jnp.where(mask[:, None], D, 0.0)
    # Exactness: the in-plane (minimum-norm) correction of what is left, one Gauss–Newton step
    # and then the exact inversion at constant depth for the pinhole camera.
    left = jnp.where(mask[:, None], q - project(pose, points + D), 0.0)
    pinv = jnp.einsum("nji,njk->nik", A, jnp.linalg.inv(jnp.einsum("nij,nkj->nik", A, A)))
    D2 = D + jnp.einsum("nij,nj->ni", pinv, left)
    exact = unproject_at_depth(pose, points + D2, q)
    targets = jnp.where(mask[:, None], exact, points)
    return SymmetricTargets(
        targets=targets,
        displacement=targets - points,
        paired=has,
        mirror_residual_px=jnp.linalg.norm(left, axis=1),
    )
