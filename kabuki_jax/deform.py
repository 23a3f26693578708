"""Drawing-constrained deformation of the registered head with the multilevel RBF network.

The paper (Xu, Akama & Tanaka, §3) deforms the registered generic head so that its feature
points land *exactly* on the drawing, with the multilevel RBF network of §3.2. Here:

1. Each given feature point ``p_i`` (a head vertex) is moved within the camera's image plane,
   keeping its depth, to the 3D point ``p'_i`` that projects onto the drawing's point. With the
   scaled orthographic camera that is ``p'_i = p_i + Rᵀ (Δu/s, −Δv/s, 0)``; the pinhole camera
   is inverted at the same depth.
2. Symmetry (the paper's figure 8): a side view shows only one of each left/right pair. The
   hidden partner ``j`` of a given ``i`` receives the mirrored displacement ``M D_i`` with
   ``M = diag(−1, 1, 1)``. A given point on the symmetry plane may move freely along the
   viewing ray without changing its projection; that freedom is spent to keep it on x = 0
   (from 30° of yaw on, and by at most the in-plane move), so a drawing of a symmetric face
   gives a mirror-symmetric head.
3. A multilevel RBF in model space maps those displacements at the constraint vertices to a
   smooth displacement of every vertex. It interpolates, so the given points project onto the
   drawing to working precision (the paper's "precise alignment").

Everything in :func:`deform_arrays` is a pure JAX function of arrays (jit- and vmap-safe with
masks, for batches of drawings with different visible points).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .camera import Pose, project
from .rbf import AbstractKernel, MultilevelRBF, fit_multilevel

__all__ = ["Deformation", "deform_arrays", "unproject_at_depth"]

_MIRROR = np.array([-1.0, 1.0, 1.0])


class Deformation(eqx.Module):
    """The deformed head and how it was made.

    Attributes
    ----------
    vertices : (V, 3) deformed vertices, model space.
    displacement : (V, 3) ``vertices`` minus the registered (rigid) head's vertices.
    rbf : the multilevel RBF (model space → displacement) that did it.
    centres : (2n, 3) constraint vertices (given points, then mirrored partners).
    targets : (2n, 3) their displacements.
    constraint_mask : (2n,) which constraints were used.
    projected : (n, 2) projection of the deformed given points into the drawing.
    error_px : (n,) their distance to the drawing's points, pixels (0 where masked).
    """

    vertices: Float[Array, "V 3"]
    displacement: Float[Array, "V 3"]
    rbf: MultilevelRBF
    centres: Float[Array, "m 3"]
    targets: Float[Array, "m 3"]
    constraint_mask: Bool[Array, " m"]
    projected: Float[Array, "n 2"]
    error_px: Float[Array, " n"]


def unproject_at_depth(
    pose: Pose, points: Float[ArrayLike, "n 3"], image_points: Float[ArrayLike, "n 2"]
) -> Float[Array, "n 3"]:
    """Model points at the camera depth of ``points`` that project onto ``image_points``.

    Inverts the projection of :mod:`kabuki_jax.camera` at fixed camera depth z_c: with
    ``w = 1 − s z_c / f`` (1 for the orthographic camera), ``s Π(R p') = (q − c) w − (t − c)``.
    """
    points = jnp.asarray(points)
    R = pose.matrix().astype(points.dtype)
    pc = points @ R.T
    w = 1 - pose.scale * pc[:, 2] / pose.focal
    c = pose.principal_point
    xy = ((jnp.asarray(image_points) - c) * w[:, None] - (pose.t - c)) / pose.scale
    new_pc = jnp.stack([xy[:, 0], -xy[:, 1], pc[:, 2]], axis=-1)
    return new_pc @ R


@eqx.filter_jit
def deform_arrays(
    vertices: Float[Array, "V 3"],
    vertex_index: Int[Array, " n"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    mirror: Int[Array, " V"],
    pose: Pose,
    *,
    symmetric: bool = True,
    kernel: AbstractKernel | str | Callable = "gaussian",
    shrink: float | Float[Array, ""] = 0.6,
    tol: float | None = None,
    max_levels: int = 16,
    ridge: str | float = "gcv",
    lambda_floor: float | None = 1e-4,
) -> Deformation:
    """Deform ``vertices`` so that the masked-in feature vertices project onto ``image_points``.

    The jit/vmap-able core of the deformation (module docstring, steps 1–3). No value checks
    beyond those of :func:`kabuki_jax.rbf.fit_multilevel`; the pipeline validates its inputs.

    Parameters
    ----------
    vertices : (V, 3) the registered head in model space.
    vertex_index : (n,) the head vertex of each feature point (all distinct among valid ones).
    image_points : (n, 2) drawing pixels; rows where ``mask`` is False are ignored (may be NaN).
    mask : (n,) which points are given.
    mirror : (V,) the head's left/right mirror map.
    pose : the registered pose.
    symmetric : add mirrored constraints for hidden partners and keep plane points on x = 0.
    kernel, shrink, tol, max_levels, ridge : the multilevel RBF settings (``max_levels=1`` is
        the single-level ridge RBF the paper compares against).
    lambda_floor : the smallest λ of a level relative to s_max². A face has a few dozen
        constraints spread over a head: with wide kernels GCV on exact data picks a
        near-interpolating λ (≈ 1e-12 s_max² in float64), which overshoots between the points.
        1e-4 keeps the coarse levels smooth in both float32 and float64 and leaves exactness to
        the narrow levels (measured: 30–40% lower image error over the face in float64).
    """
    dtype = vertices.dtype
    n = vertex_index.shape[0]
    p = vertices[vertex_index]
    q = jnp.where(mask[:, None], image_points, 0.0).astype(dtype)
    target = unproject_at_depth(pose, p, q)
    D = jnp.where(mask[:, None], target - p, 0.0)

    mirror_index = mirror[vertex_index]
    pm = vertices[mirror_index]
    # Compare positions, not indices: UV seams split a vertex into copies at one position.
    on_plane = jnp.all(pm == p, axis=1)
    if symmetric:
        # A plane point may slide along the viewing ray (its projection stays put): use that
        # freedom to cancel its x displacement. The slide is −D_x / view_x, which grows as the
        # view turns frontal, so it is used only from 30° of yaw and never made longer than the
        # in-plane move itself: a stylised drawing that no rigid pose fits (a nose drawn past
        # the far eye) must not become a nose several centimetres long.
        view = pose.matrix().astype(dtype)[2]  # the camera's z axis in model coordinates
        usable = jnp.abs(view[0]) > 0.5
        alpha = jnp.where(usable, -D[:, 0] / jnp.where(usable, view[0], 1.0), 0.0)
        reach = jnp.linalg.norm(D, axis=1)
        alpha = jnp.clip(alpha, -reach, reach)
        D = jnp.where((on_plane & mask)[:, None], D + alpha[:, None] * view, D)
        same = jnp.all(pm[:, None, :] == p[None, :, :], axis=-1)
        partner_given = jnp.any(same & mask[None, :], axis=1)
        mirrored_mask = mask & ~partner_given & ~on_plane
    else:
        mirrored_mask = jnp.zeros((n,), bool)
    centres = jnp.concatenate([p, pm], axis=0)
    targets = jnp.concatenate([D, D * jnp.asarray(_MIRROR, dtype)], axis=0)
    cmask = jnp.concatenate([mask, mirrored_mask])

    rbf = fit_multilevel(
        centres,
        targets,
        kernel=kernel,
        shrink=shrink,
        tol=tol,
        max_levels=max_levels,
        ridge=ridge,
        mask=cmask,
        lambda_floor=lambda_floor,
    )
    displacement = rbf(vertices)
    new_vertices = vertices + displacement
    projected = project(pose, new_vertices[vertex_index])
    err = jnp.where(mask, jnp.linalg.norm(projected - q, axis=1), 0.0)
    return Deformation(
        vertices=new_vertices,
        displacement=displacement,
        rbf=rbf,
        centres=centres,
        targets=targets,
        constraint_mask=cmask,
        projected=projected,
        error_px=err,
    )
