"""Which points a camera sees: a depth test against the rasterised z-buffer."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from jaxtyping import ArrayLike, Bool, Float, Int, Real

from ._camera import Camera
from ._checks import as_faces, as_float_array, as_vertices
from ._raster import Raster, rasterize, screen_triangles

__all__ = ["points_visible", "visible_vertices"]


def default_tolerance(vertices: np.ndarray) -> float:
    """1% of the bounding-box diagonal: far below the depth gaps between a nose and a cheek,
    far above the depth change across the pixel a vertex falls in (for non-grazing surfaces)."""
    return 0.01 * float(np.linalg.norm(np.ptp(vertices, axis=0)))


def points_visible(
    points: Real[ArrayLike, "n 3"] | Sequence[Sequence[float]],
    depth: Float[np.ndarray, "h w"],
    camera: Camera,
    *,
    tol: float,
) -> Bool[np.ndarray, " n"]:
    """Points that fall in ``camera``'s image, in front of it, and not behind its z-buffer.

    A point is occluded when the surface drawn at its nearest pixel is more than ``tol`` (model
    units of depth) nearer than the point itself. Empty pixels occlude nothing.
    """
    if not (isinstance(tol, int | float | np.floating) and tol >= 0):
        raise ValueError(f"`tol` should be a non-negative number, got {tol!r}")
    pts = as_float_array("points", points, (None, 3))
    pix, z = camera.project(pts)
    width, height = camera.size
    col = np.rint(np.nan_to_num(pix[:, 0], nan=-1.0)).astype(np.int64)
    row = np.rint(np.nan_to_num(pix[:, 1], nan=-1.0)).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (z > 0)
    seen = np.zeros(pts.shape[0], dtype=bool)
    ci, ri = col[inside], row[inside]
    seen[inside] = depth[ri, ci] >= z[inside] - tol
    return seen


def visible_vertices(
    vertices: Float[np.ndarray, "v 3"],
    faces: Int[np.ndarray, "f 3"],
    camera: Camera,
    *,
    tol: float | None = None,
    raster: Raster | None = None,
) -> Bool[np.ndarray, " v"]:
    """Vertices the camera sees: in the image, on a front-facing face, and not occluded.

    Parameters
    ----------
    vertices, faces
        The mesh, as for :func:`rasterize`.
    camera
        The viewing camera; its image size sets the z-buffer resolution.
    tol
        Depth tolerance in model units (default: 1% of the bounding-box diagonal).
    raster
        A back-face-culled raster of the same mesh and camera, to reuse; computed when omitted.

    Returns
    -------
    (V,) bool
        True where the vertex is visible. A vertex used by no drawable front face is not.
    """
    verts = as_vertices(vertices)
    tris = as_faces(faces, verts.shape[0])
    if not isinstance(camera, Camera):
        raise ValueError(f"`camera` should be a Camera, got {type(camera).__name__}")
    if raster is None:
        raster = rasterize(verts, tris, camera, backface_culling=True)
    elif raster.camera.size != camera.size:
        raise ValueError(
            f"`raster` was drawn at size {raster.camera.size}, but `camera` has size {camera.size}"
        )
    if tol is None:
        tol = default_tolerance(verts)
    st = screen_triangles(verts, tris, camera)
    front_faces = tris[st.drawable & st.front]
    has_front = np.zeros(verts.shape[0], dtype=bool)
    has_front[front_faces.ravel()] = True
    return has_front & points_visible(verts, raster.depth, camera, tol=tol)
