"""Hairline points that slide over the skull instead of deforming it (issue 9 §3, renders).

The MPEG-4 hairline points 11.1–11.3 mark where hair meets forehead: a boundary painted on the
skin, not a shape. A Kabuki actor's hairline is the edge of a shaved pate or a wig, drawn
15–30 mm from where the generic head has its own (measured on the Sharaku print after the
registration: 11.1 15 / 20 mm off, 11.2 29 / 24 mm, on the MakeHuman / ICT head). Moving
the head's hairline vertex there pulls the skin with it: the multilevel RBF spreads the move
over the forehead and crown, which dents the top of the forehead (the dent of the print's
renders; with one wide level as with eleven) and, through the identity prior, flattens the
crown into a box.

So after the registration (and the prior), each given sliding point is re-attached to the
head vertex under its drawn pixel: among the skin vertices near the point's own vertex that
face the camera, the one whose projection is nearest the drawn point. The deformation then
takes that vertex the rest of the way to the drawing (about a vertex spacing; for 11.1, which
slides along the symmetry plane, also its drawn offset from the head's midline: 6–8 px on the
print), so the point is still met exactly (the paper's guarantee) and the skull keeps its
shape; the drawing's hairline lands where it is drawn, in the texture. The fit reports the
re-attached vertex as the point's vertex (``FaceFit.vertex_index``, ``FaceFit.fdp``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..camera import Pose, project
from ..face import FaceModel, mirror_name
from ._head import HAIRLINE, vertex_normals

__all__ = ["SLIDING_POINTS", "Slid", "SlideTable", "slide_points", "slide_table"]

#: The FDPs that slide by default: the hairline (middle, right, left border of hair and
#: forehead, ISO/IEC 14496-2 annex C group 11).
SLIDING_POINTS = HAIRLINE

#: How far (model units, metres) from its own vertex a sliding point may be re-attached. The
#: Sharaku print's hairline is 15–30 mm from the registered head's; past this the RBF takes the
#: rest, as for any point.
SLIDE_RADIUS = 0.045

#: A candidate must face the camera by at least this cosine (about 80°): the nearest vertex in
#: the image among vertices seen edge-on could lie behind the silhouette.
FACING_COS = 0.15


class SlideTable(eqx.Module):
    """Where each sliding point of a head may be re-attached (host-built, see
    :func:`slide_table`).

    Attributes
    ----------
    vertex : (s,) the head's own vertex of each sliding point.
    partner : (s,) the row of its left/right partner in the table (−1: none, or on the plane).
    candidates : (s, K) the skin vertices it may move to (padded with −1); the sets are
        disjoint (each vertex belongs to the nearest sliding point), so two points never share
        a vertex.
    normals : (s, K, 3) the neutral head's unit normals there (zero in the padding).
    """

    vertex: Int[Array, " s"]
    partner: Int[Array, " s"]
    candidates: Int[Array, "s K"]
    normals: Float[Array, "s K 3"]


class Slid(eqx.Module):
    """The given points after :func:`slide_points`.

    Attributes
    ----------
    vertex_index : (n,) each point's vertex (a sliding point's re-attached one).
    paired : (n,) sliding points whose left/right partner is given too.
    """

    vertex_index: Int[Array, " n"]
    paired: Bool[Array, " n"]


def slide_table(
    head: FaceModel, names: Sequence[str] = SLIDING_POINTS, radius: float = SLIDE_RADIUS
) -> SlideTable | None:
    """The :class:`SlideTable` of ``head`` for the named FDPs it has (``None`` if none).

    Candidates are skin vertices (``head.parts["skin"]`` when the head has it) within
    ``radius`` of the point's vertex that carry no other feature point (so a slid point never
    lands on another point's vertex). A point on the symmetry plane (11.1) slides along the
    plane, so that the head stays mirror-symmetric there.
    """
    return _slide_table(head, tuple(names), float(radius))


@functools.lru_cache(maxsize=8)
def _slide_table(head: FaceModel, names: tuple[str, ...], radius: float) -> SlideTable | None:
    names = [n for n in names if n in head.fdp]
    if not names:
        return None
    v = np.asarray(head.vertices, np.float64)
    own = np.array([head.fdp[n] for n in names])
    skin = np.asarray(head.parts.get("skin", np.ones(len(v), bool)), bool)
    # A vertex at the position of another feature point (or a seam copy of one) is not free.
    taken_pos = v[[i for n, i in head.fdp.items() if n not in names]]
    taken = np.zeros(len(v), bool)
    if len(taken_pos):
        key = {tuple(p) for p in taken_pos}
        taken = np.array([tuple(p) in key for p in v])
    mirror = np.asarray(head.mirror)
    plane = np.all(v[mirror] == v, axis=1)
    d = np.linalg.norm(v[:, None, :] - v[own][None, :, :], axis=-1)  # (V, s)
    nearest = np.argmin(d, axis=1)
    rows = []
    for s in range(len(names)):
        ok = skin & ~taken & (d[:, s] <= radius) & (nearest == s)
        if plane[own[s]]:
            ok &= plane
        ok[own[s]] = True
        rows.append(np.flatnonzero(ok))
    width = max(len(r) for r in rows)
    candidates = np.full((len(names), width), -1, np.int32)
    for s, r in enumerate(rows):
        candidates[s, : len(r)] = r
    normals = np.asarray(vertex_normals(jnp.asarray(v), jnp.asarray(head.faces)), np.float32)
    nrm = np.where((candidates >= 0)[..., None], normals[np.maximum(candidates, 0)], 0.0)
    # Partners by name (FDP_TABLE's mirror), a point on the plane has none.
    row = {n: s for s, n in enumerate(names)}
    partner = [
        -1 if plane[i] else row.get(_partner(n), -1) for n, i in zip(names, own, strict=True)
    ]
    return SlideTable(
        jnp.asarray(own, jnp.int32),
        jnp.asarray(partner, jnp.int32),
        jnp.asarray(candidates),
        jnp.asarray(nrm, jnp.float32),
    )


def _partner(name: str) -> str | None:
    try:
        return mirror_name(name)
    except ValueError:  # a user point: no partner
        return None


def slide_points(
    table: SlideTable,
    vertices: Float[Array, "V 3"],
    vertex_index: Int[Array, " n"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    pose: Pose,
) -> Slid:
    """``vertex_index`` with each given sliding point re-attached under its drawn pixel.

    A given row whose vertex is a sliding point's own vertex takes, among that point's
    candidates that face the camera (``n · v > FACING_COS``, neutral normals) and are not the
    vertex of another given point, the one whose projection by ``pose`` is nearest
    ``image_points``; other rows are unchanged (a row is known by its vertex, so an extra
    point pinned to a sliding FDP's vertex slides too). Pure JAX (jit and vmap safe); rows
    where ``mask`` is False are ignored and may hold NaN.

    Where both points of a left/right pair (11.2, 11.3) are given, neither should lend the
    other side a mirrored displacement: each was re-attached on its own, and the mirror image
    of one lands next to the other with a different move (``Slid.paired``, for
    :func:`kabuki_jax.deform.deform_arrays`' ``unmirrored``).
    """
    cand = table.candidates
    valid = cand >= 0
    safe = jnp.maximum(cand, 0)
    view = pose.matrix().astype(table.normals.dtype)[2]
    valid &= table.normals @ view > FACING_COS
    # Another given point's position (seam copies share one) is taken.
    pos = vertices[safe]  # (s, K, 3)
    given = vertices[vertex_index]  # (n, 3)
    own = (vertex_index[:, None] == table.vertex[None, :]) & mask[:, None]  # (n, s)
    other = mask[:, None] & ~own  # rows that are not this sliding point
    same = jnp.all(pos[:, :, None, :] == given[None, None, :, :], axis=-1)  # (s, K, n)
    valid &= ~jnp.any(same & other.T[:, None, :], axis=-1)
    # Masked rows may hold NaN, and 0 × NaN is NaN: zero them before the sum.
    xy_given = jnp.where(mask[:, None], image_points, 0.0)
    q = jnp.einsum("ns,nd->sd", own.astype(image_points.dtype), xy_given)
    xy = project(pose, pos.reshape(-1, 3).astype(pose.t.dtype)).reshape(*cand.shape, 2)
    d2 = jnp.sum((xy - q[:, None, :].astype(xy.dtype)) ** 2, axis=-1)
    best = jnp.argmin(jnp.where(valid, d2, jnp.inf), axis=1)
    chosen = jnp.where(jnp.any(valid, axis=1), cand[jnp.arange(cand.shape[0]), best], table.vertex)
    moved = jnp.any(own, axis=1)
    new = jnp.einsum("ns,s->n", own.astype(jnp.int32), chosen.astype(jnp.int32))
    present = jnp.any(own, axis=0)  # (s,) which sliding points are given
    partner_given = (table.partner >= 0) & present[jnp.maximum(table.partner, 0)]
    paired = jnp.any(own & partner_given[None, :], axis=1)
    return Slid(jnp.where(moved, new, vertex_index).astype(vertex_index.dtype), paired)
