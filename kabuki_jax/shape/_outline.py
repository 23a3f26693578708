"""Drawn outline points matched to the head's occluding contour (issue 9 §3; paper fig. 6).

An outline point (the drawn jaw, cheek or forehead line, or a ``.pts`` jaw point 1–17) names
no vertex: it lies on the silhouette of the face. In a given pose, the occluding contour is
where the surface turns away from the viewer, ``n · v ≈ 0`` with ``v`` the viewing direction
in model space. Each outline point is matched to the closest (in the image) contour vertex; the
fit re-chooses the matches as the pose and shape change, as eos does for the jaw line
(Huber et al., "A multiresolution 3D morphable face model and fitting framework", 2016).

A drawn outline is a curve, and its points need not sit at the head's vertices: the residual of
an outline point is its distance to the silhouette's tangent line at the matched vertex,
``n̂ · (P(X_c) − o)`` with ``n̂`` the silhouette's normal in the image (the surface normal at
an occluding-contour vertex is perpendicular to the view, so its image is the contour's normal).
A point-to-vertex residual would also pull along the curve, by up to half the vertex spacing,
and drag the face sideways: measured on an ICT face seen in profile through its 51 inner iBUG
points, a 43-point profile line fitted point to vertex raised the 3D error from 1.2 to 3.7 mm
(fixed noise) where point to line lowers it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ..camera import Pose, project
from ..rbf import squared_distances
from ._head import ShapeHead, vertex_normals

__all__ = [
    "MAX_OUTLINE_ROWS",
    "OutlineConstraints",
    "OutlineMatch",
    "contour_vertices",
    "match_outline",
    "outline_constraints",
]

#: |n · v| below which a vertex counts as on the occluding contour (about 78° from the view).
CONTOUR_COS = 0.2

#: The most outline points :func:`outline_constraints` considers: a longer outline is sampled
#: evenly along its order. At the default 1 cm spacing a face's outline keeps about 20–50 rows,
#: so this loses nothing drawn, and it bounds the RBF design (up to 10,000 outline points may be
#: read, which as constraints would be a 20,000-row SVD).
MAX_OUTLINE_ROWS = 128


class OutlineMatch(eqx.Module):
    """Outline points matched to contour vertices.

    Attributes
    ----------
    vertex_index : (m,) the matched head vertex of each outline point (0 where masked).
    distance_px : (m,) image distance from each point to its vertex (0 where masked).
    mask : (m,) which outline points were matched (given, and some contour vertex exists).
    normal : (m, 2) the unit normal of the silhouette in the image at the matched vertex
        (pixel axes; zero where not matched).
    """

    vertex_index: Int[Array, " m"]
    distance_px: Float[Array, " m"]
    mask: Bool[Array, " m"]
    normal: Float[Array, "m 2"]


def contour_vertices(
    vertices: Float[Array, "V 3"], head: ShapeHead, pose: Pose, cos_max: float = CONTOUR_COS
) -> Bool[Array, " C"]:
    """Which of ``head.contour`` lie on the occluding contour of ``vertices`` in ``pose``.

    The view direction in model space is the camera's z axis (the third row of ``R``) for the
    orthographic camera; for a pinhole camera it is the ray to each vertex.
    """
    return _contour(vertices, head, pose, cos_max)[0]


def _contour(vertices, head: ShapeHead, pose: Pose, cos_max: float):
    """(C,) on-contour flags of the candidates and (C, 3) their normals in the camera frame."""
    normals = vertex_normals(vertices, head.faces)[head.contour]
    R = pose.matrix().astype(vertices.dtype)
    cam = vertices[head.contour] @ R.T
    # The ray from the camera centre to the vertex: cam + T in the camera frame of a pinhole
    # (camera.Pose.translation_3d), the constant -z for the orthographic camera.
    T = jnp.where(pose.is_perspective, pose.translation_3d(), 0.0).astype(vertices.dtype)
    ray = jnp.where(pose.is_perspective, cam + T, jnp.array([0.0, 0.0, -1.0], vertices.dtype))
    ray = ray / jnp.linalg.norm(ray, axis=-1, keepdims=True)
    cam_normals = normals @ R.T
    cos = jnp.abs(jnp.sum(cam_normals * ray, axis=-1))
    return cos < cos_max, cam_normals


def match_outline(
    vertices: Float[Array, "V 3"],
    head: ShapeHead,
    pose: Pose,
    outline: Float[Array, "m 2"],
    mask: Bool[Array, " m"],
    cos_max: float = CONTOUR_COS,
) -> OutlineMatch:
    """Match each drawn outline point to the closest occluding-contour vertex in the image.

    A point whose closest contour vertex lies on the scalp (``head.hair``) is left unmatched:
    the top of a drawn face's outline runs along the hairline, which is no silhouette of the
    head, and the skull's silhouette above it is hidden by the hair. (Matched, the Sharaku
    print's hairline pulled the identity prior's crown down into a box; looked at.)

    Parameters
    ----------
    vertices : (V, 3) the current head shape (model space).
    head : its :class:`ShapeHead` (contour candidates, faces).
    pose : the current pose.
    outline : (m, 2) outline pixels, in any order; rows where ``mask`` is False are ignored.
    mask : (m,) which outline points are given.

    jit and vmap safe; the choice is an ``argmin`` over a fixed candidate set.
    """
    on, cam_normals = _contour(vertices, head, pose, cos_max)
    q = project(pose, vertices[head.contour])  # (C, 2)
    o = jnp.where(mask[:, None], outline, 0.0)
    d2 = squared_distances(o, q)  # (m, C)
    d2 = jnp.where(on[None, :], d2, jnp.inf)
    best = jnp.argmin(d2, axis=1)
    found = mask & jnp.any(on) & ~head.hair[best]
    dist = jnp.sqrt(jnp.take_along_axis(d2, best[:, None], axis=1)[:, 0])
    return OutlineMatch(
        vertex_index=jnp.where(found, head.contour[best], 0),
        distance_px=jnp.where(found, dist, 0.0),
        mask=found,
        normal=jnp.where(found[:, None], _image_normals(cam_normals[best]), 0.0),
    )


def _image_normals(cam_normals):
    """(m, 2) unit image-space normals from camera-frame surface normals: y flipped to the
    pixel rows' direction (:func:`kabuki_jax.camera.project`), normalised (a normal along the
    view, only ever off the contour, gives (1, 0))."""
    n2 = jnp.stack([cam_normals[:, 0], -cam_normals[:, 1]], axis=-1)
    length = jnp.linalg.norm(n2, axis=-1, keepdims=True)
    fallback = jnp.array([1.0, 0.0], n2.dtype)
    return jnp.where(length > 1e-12, n2 / jnp.where(length > 1e-12, length, 1.0), fallback)


def line_projector(normal: Float[Array, "m 2"]) -> Float[Array, "m 2 2"]:
    """``n̂ n̂ᵀ`` per outline point: applied to a 2D residual it keeps the part across the
    silhouette (the point-to-line distance, module docstring)."""
    return normal[:, :, None] * normal[:, None, :]


class OutlineConstraints(eqx.Module):
    """Drawn outline points as deformation constraints (issue 9 §3): matched contour vertices
    and the pixels they should project to.

    Attributes
    ----------
    vertex_index : (m,) the matched contour vertex of each outline point (0 where unused).
    image_points : (m, 2) where each should project: its current projection moved across the
        silhouette onto the drawn point's tangent line, ``P + n̂ n̂ᵀ (o − P)``. Along the
        silhouette it stays put (a drawn line says nothing there).
    mask : (m,) which rows constrain the deformation: matched, and at least ``spacing`` (model
        units) from every given feature vertex, from an earlier kept row and from the mirror
        images of both (rows are kept greedily in the order given).
    across_px : (m,) the signed distance across the silhouette before the deformation,
        ``n̂ · (o − P)`` (0 where unused).
    """

    vertex_index: Int[Array, " m"]
    image_points: Float[Array, "m 2"]
    mask: Bool[Array, " m"]
    across_px: Float[Array, " m"]


def outline_constraints(
    vertices: Float[Array, "V 3"],
    head: ShapeHead,
    pose: Pose,
    outline: Float[Array, "m 2"],
    outline_mask: Bool[Array, " m"],
    vertex_index: Int[Array, " n"],
    mask: Bool[Array, " n"],
    spacing: Float[ArrayLike, ""],
) -> OutlineConstraints:
    """The outline points of a drawing as constraints of the deformation (exact, or in the wide
    levels only: ``DeformationSettings(outline_levels=)``).

    Each outline point is matched to the closest occluding-contour vertex (:func:`match_outline`)
    of ``vertices`` in ``pose``; that vertex is to move across the silhouette by the point's
    distance to it, so the deformed head's outline passes through the drawn one (the paper's
    outline matching, its figure 6). Rows are thinned to one per ``spacing``: two rows at one
    vertex would make the RBF design singular, two close ones with different targets a ripple;
    a row next to a feature point would fight the point's exact constraint. The given feature
    points (``vertex_index``, ``mask``) and every kept row also reserve their mirror images,
    where the symmetric deformation puts a mirrored constraint. An outline of more than
    ``MAX_OUTLINE_ROWS`` points (given ones first, as the batch pads them) is sampled evenly to
    that many, and the result has ``min(m, MAX_OUTLINE_ROWS)`` rows.

    jit and vmap safe (a fixed-length scan over the rows).
    """
    dtype = vertices.dtype
    if outline.shape[0] > MAX_OUTLINE_ROWS:
        given = jnp.sum(outline_mask)
        pick = (jnp.arange(MAX_OUTLINE_ROWS) * given) // MAX_OUTLINE_ROWS
        outline, outline_mask = outline[pick], jnp.arange(MAX_OUTLINE_ROWS) < given
    match = match_outline(vertices, head, pose, outline, outline_mask)
    c = vertices[match.vertex_index]
    cm = vertices[head.mirror[match.vertex_index]]
    fdp = vertices[vertex_index]
    fdp_m = vertices[head.mirror[vertex_index]]
    spacing = jnp.asarray(spacing, dtype)

    def gap(a, b, valid):  # (m,) nearest distance of each a to the valid rows of b
        d = jnp.sqrt(squared_distances(a, b))
        return jnp.min(jnp.where(valid[None, :], d, jnp.inf), axis=1, initial=jnp.inf)

    free = (gap(c, fdp, mask) >= spacing) & (gap(c, fdp_m, mask) >= spacing)
    d_rows = jnp.minimum(
        jnp.sqrt(squared_distances(c, c)), jnp.sqrt(squared_distances(c, cm))
    )  # (m, m)

    def keep_row(kept, i):
        near = jnp.any(kept & (d_rows[i] < spacing))
        ok = match.mask[i] & free[i] & ~near
        return kept.at[i].set(ok), None

    m = outline.shape[0]
    kept, _ = jax.lax.scan(keep_row, jnp.zeros(m, bool), jnp.arange(m))
    p = project(pose, c)
    o = jnp.where(match.mask[:, None], outline, p)
    across = jnp.sum(match.normal * (o - p), axis=1)
    return OutlineConstraints(
        vertex_index=jnp.where(kept, match.vertex_index, 0),
        image_points=jnp.where(kept[:, None], p + across[:, None] * match.normal, 0.0),
        mask=kept,
        across_px=jnp.where(kept, across, 0.0),
    )
