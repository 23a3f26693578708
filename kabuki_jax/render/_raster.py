"""A vectorised z-buffer rasteriser for triangle meshes (NumPy, no GL).

On every pixel row of a triangle's bounding box the barycentric edge functions give, in closed
form, the span of pixel centres inside the triangle; the spans are expanded into flat pixel
lists a chunk at a time and a ``np.minimum.at`` z-buffer keeps the nearest surface. The winning
triangle per pixel is then re-evaluated once for exact depth and perspective-correct barycentric
coordinates, which is what texture baking and visibility tests need.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Float, Int

from ._camera import Camera
from ._checks import as_faces, as_vertices

__all__ = ["Raster", "rasterize", "screen_triangles"]

# Covered pixels handled at once: large enough to amortise NumPy call overheads, small enough
# that the temporary arrays per chunk stay in the tens of megabytes.
_CHUNK = 1 << 20
# Pixel centres exactly on a shared edge must be covered by at least one of the two triangles,
# so the inside test is inclusive with a small slack against rounding.
_EDGE_EPS = 1e-9


class Raster(eqx.Module):
    """Per-pixel result of rasterising a mesh with a camera.

    Attributes
    ----------
    depth
        (h, w) camera-space depth of the nearest surface; ``inf`` where nothing was drawn.
    tri_id
        (h, w) index of the face seen at each pixel; ``-1`` where nothing was drawn.
    bary
        (h, w, 3) barycentric coordinates of the pixel centre in that face, perspective-correct
        (weights of the face's three model-space vertices); zeros where nothing was drawn.
    camera
        The camera used (its ``size`` is the raster's ``(w, h)``).
    """

    depth: Float[np.ndarray, "h w"]
    tri_id: Int[np.ndarray, "h w"]
    bary: Float[np.ndarray, "h w 3"]
    camera: Camera

    @property
    def mask(self) -> np.ndarray:
        """(h, w) bool: pixels covered by the mesh."""
        return self.tri_id >= 0


class ScreenTriangles(eqx.Module):
    """Faces in screen space: pixel corners, corner depths and orientation."""

    pixels: Float[np.ndarray, "f 3 2"]
    depth: Float[np.ndarray, "f 3"]
    area2: Float[np.ndarray, " f"]
    drawable: np.ndarray  # (f,) bool: in front of a perspective camera and not degenerate

    @property
    def front(self) -> np.ndarray:
        """(f,) bool: faces whose vertices run counter-clockwise as seen by the camera.

        With image y pointing down, a counter-clockwise (outward-facing) triangle has a negative
        signed area in pixel coordinates; the test is exact for perspective views as well.
        """
        return self.area2 < 0


def screen_triangles(vertices: np.ndarray, faces: np.ndarray, camera: Camera) -> ScreenTriangles:
    """Project checked ``vertices`` (V, 3) and index ``faces`` (F, 3) into ``camera``'s image."""
    cam = camera.to_camera(vertices)
    pix = camera._pixels(cam)
    tri_pix = pix[faces]
    tri_z = cam[:, 2][faces]
    e1 = tri_pix[:, 1] - tri_pix[:, 0]
    e2 = tri_pix[:, 2] - tri_pix[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    drawable = np.isfinite(area2) & (np.abs(area2) > 1e-12)
    if camera.kind == "perspective":
        # No near-plane clipping: a face reaching behind the camera is dropped whole.
        drawable &= np.all(tri_z > 0, axis=1)
    area2 = np.where(drawable, area2, 0.0)
    return ScreenTriangles(tri_pix, tri_z, area2, drawable)


def _edge_coefficients(tri_pix: np.ndarray, area2: np.ndarray):
    """Barycentric λ_i(x, y) = a_i x + b_i y + c_i for each face (each (f, 3))."""
    x, y = tri_pix[..., 0], tri_pix[..., 1]
    # λ_0 is the signed area of (p, p1, p2) over that of (p0, p1, p2), and cyclically.
    nxt, nnx = [1, 2, 0], [2, 0, 1]
    a = (y[:, nxt] - y[:, nnx]) / area2[:, None]
    b = (x[:, nnx] - x[:, nxt]) / area2[:, None]
    c = (x[:, nxt] * y[:, nnx] - x[:, nnx] * y[:, nxt]) / area2[:, None]
    return a, b, c


def _depth_key(tri_z: np.ndarray, kind: str) -> np.ndarray:
    """Per-corner values whose screen-space linear interpolation orders surfaces by depth.

    Depth itself is affine in screen space under orthographic projection; under perspective it
    is 1/z that is affine, and -1/z increases with z, so "smaller key = nearer" in both cases.
    """
    return tri_z if kind == "ortho" else -1.0 / tri_z


def rasterize(
    vertices: Float[np.ndarray, "v 3"],
    faces: Int[np.ndarray, "f 3"],
    camera: Camera,
    *,
    backface_culling: bool = True,
) -> Raster:
    """Rasterise a triangle mesh into depth, face-id and barycentric buffers.

    A pixel is covered by a face when its centre lies inside the projected triangle
    (boundaries included); among the faces covering it, the nearest wins.

    Parameters
    ----------
    vertices
        (V, 3) model-space vertex positions.
    faces
        (F, 3) vertex indices; counter-clockwise seen from outside.
    camera
        The :class:`Camera`; its ``size`` fixes the buffer size.
    backface_culling
        Drop faces seen from behind.

    Returns
    -------
    Raster
        Depth, face-id and perspective-correct barycentric buffers (dtype of ``vertices`` if
        floating, else float64).
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"`camera` should be a Camera, got {type(camera).__name__}")
    dtype = _result_dtype(vertices)
    verts = as_vertices(vertices)
    tris = as_faces(faces, verts.shape[0])
    return raster_from_fragments(fragments(verts, tris, camera, backface_culling), camera, dtype)


def _result_dtype(vertices) -> np.dtype:
    dt = np.asarray(vertices).dtype
    return dt if np.issubdtype(dt, np.floating) else np.dtype(np.float64)


def _scan(st: ScreenTriangles, ids: np.ndarray, camera: Camera, key_buf, tri_buf) -> None:
    """Fill the key and face-id buffers (flat, row-major) with the faces ``ids``.

    Scanline form: on each pixel row of a face's bounding box the three inside conditions
    λ_i(x) = α_i + a_i x >= 0 cut out one span of columns, found in closed form, so only
    covered pixels are ever generated.
    """
    width, height = camera.size
    tri_pix = st.pixels[ids]
    lo = np.ceil(tri_pix.min(axis=1)).astype(np.int64)
    hi = np.floor(tri_pix.max(axis=1)).astype(np.int64)
    x0, x1 = np.maximum(lo[:, 0], 0), np.minimum(hi[:, 0], width - 1)
    y0, y1 = np.maximum(lo[:, 1], 0), np.minimum(hi[:, 1], height - 1)
    inside = (x1 >= x0) & (y1 >= y0)
    ids, x0, x1, y0, y1 = (arr[inside] for arr in (ids, x0, x1, y0, y1))
    if ids.size == 0:
        return
    n_rows = y1 - y0 + 1
    tri = np.repeat(np.arange(ids.size), n_rows)
    y = np.repeat(y0 - (np.cumsum(n_rows) - n_rows), n_rows) + np.arange(tri.size)
    fy = y.astype(np.float64)

    planes = _planes(st, ids, camera.kind)
    lower = np.full(tri.size, -np.inf)
    upper = np.full(tri.size, np.inf)
    for i in range(3):
        a = planes[0, i][tri]
        alpha = planes[1, i][tri] * fy + planes[2, i][tri] + _EDGE_EPS
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -alpha / a
        # a > 0: the condition holds right of the bound; a < 0: left of it; a = 0: everywhere
        # on the row or nowhere.
        lower = np.where(a > 0, np.maximum(lower, bound), lower)
        upper = np.where(a < 0, np.minimum(upper, bound), upper)
        upper = np.where((a == 0) & (alpha < 0), -np.inf, upper)
    xs = np.maximum(np.ceil(np.clip(lower, -1, width)).astype(np.int64), x0[tri])
    xe = np.minimum(np.floor(np.clip(upper, -1, width)).astype(np.int64), x1[tri])
    count = np.maximum(xe - xs + 1, 0)
    spans = np.flatnonzero(count)
    tri, y, xs, count = tri[spans], y[spans], xs[spans], count[spans]
    # The depth key along each span: key = k0 + ka x.
    ka = planes[0, 3][tri]
    k0 = planes[1, 3][tri] * y + planes[2, 3][tri]
    face = ids[tri]
    ends = np.cumsum(count)
    start = 0
    while start < tri.size:
        stop = int(np.searchsorted(ends, ends[start] - count[start] + _CHUNK, side="right"))
        sl = slice(start, max(stop, start + 1))
        _scan_spans(count[sl], xs[sl], y[sl], k0[sl], ka[sl], face[sl], width, key_buf, tri_buf)
        start = sl.stop


def _planes(st: ScreenTriangles, ids: np.ndarray, kind: str) -> np.ndarray:
    """(3, 4, n) coefficients (a, b, c) of the planes λ_0, λ_1, λ_2 and depth key of faces ``ids``.

    Each plane is ``a x + b y + c`` over pixel coordinates; the key is ``Σ λ_i k_i``.
    """
    # Faces that are not drawn get a unit area so that the table stays finite.
    area2 = np.where(st.drawable[ids], st.area2[ids], 1.0)
    a, b, c = _edge_coefficients(np.nan_to_num(st.pixels[ids]), area2)
    k = _depth_key(np.where(st.drawable[ids, None], st.depth[ids], 1.0), kind)
    out = np.empty((3, 4, ids.size))
    for i, m in enumerate((a, b, c)):
        out[i, :3] = m.T
        out[i, 3] = np.einsum("fi,fi->f", m, k)
    return out


def _scan_spans(count, xs, y, k0, ka, face, width, key_buf, tri_buf) -> None:
    """Write one chunk of row spans into the z-buffer (smaller key = nearer)."""
    offsets = np.cumsum(count) - count
    span = np.repeat(np.arange(count.size), count)
    x = np.arange(span.size) - np.repeat(offsets - xs, count)
    key = k0[span] + ka[span] * x
    pix = y[span] * width + x
    np.minimum.at(key_buf, pix, key)
    # Candidates equal to the buffer after this chunk are the nearest so far; a later chunk can
    # only overwrite them with a strictly nearer (or equally near) face.
    win = key == key_buf[pix]
    tri_buf[pix[win]] = face[span[win]]


class Fragments(eqx.Module):
    """The covered pixels of a raster as flat lists (what shading iterates over)."""

    flat: Int[np.ndarray, " n"]  # row-major pixel index
    face: Int[np.ndarray, " n"]
    bary: Float[np.ndarray, "n 3"]  # perspective-correct
    depth: Float[np.ndarray, " n"]


def _resolve(st: ScreenTriangles, tri_buf: np.ndarray, camera: Camera) -> Fragments:
    """Exact depth and perspective-correct barycentrics for each covered pixel."""
    width = camera.width
    flat = np.flatnonzero(tri_buf >= 0)
    face = tri_buf[flat]
    planes = _planes(st, np.arange(st.area2.size), camera.kind)
    col = (flat % width).astype(np.float64)
    row = (flat // width).astype(np.float64)
    # Column by column: 1-D passes are several times faster than axis reductions over (n, 3).
    lam = [planes[0, i][face] * col + planes[1, i][face] * row + planes[2, i][face] for i in (0, 1)]
    lam.append(1.0 - lam[0] - lam[1])
    # Pixels accepted by the inclusive edge test may sit a rounding error outside the face.
    for li in lam:
        np.maximum(li, 0.0, out=li)
    z = [st.depth[:, i][face] for i in range(3)]
    if camera.kind == "perspective":
        # λ interpolates 1/z in screen space; the model-space weights are λ_i / z_i renormalised.
        for li, zi in zip(lam, z, strict=True):
            li /= zi
    total = lam[0] + lam[1] + lam[2]
    bary = np.empty((face.size, 3))
    for i in range(3):
        np.divide(lam[i], total, out=bary[:, i])
    if camera.kind == "perspective":
        depth = 1.0 / total
    else:
        depth = bary[:, 0] * z[0] + bary[:, 1] * z[1] + bary[:, 2] * z[2]
    return Fragments(flat, face, bary, depth)


def fragments(
    verts: np.ndarray, tris: np.ndarray, camera: Camera, backface_culling: bool
) -> Fragments:
    """Rasterise checked ``verts`` and ``tris`` into the list of covered pixels."""
    width, height = camera.size
    st = screen_triangles(verts, tris, camera)
    keep = st.drawable & (st.front if backface_culling else True)
    key_buf = np.full(width * height, np.inf)
    tri_buf = np.full(width * height, -1, dtype=np.int64)
    ids = np.flatnonzero(keep)
    if ids.size:
        _scan(st, ids, camera, key_buf, tri_buf)
    return _resolve(st, tri_buf, camera)


def raster_from_fragments(frags: Fragments, camera: Camera, dtype) -> Raster:
    """Scatter fragments into full-image buffers."""
    width, height = camera.size
    depth = np.full(width * height, np.inf, dtype=dtype)
    tri_id = np.full(width * height, -1, dtype=np.int64)
    bary = np.zeros((width * height, 3), dtype=dtype)
    depth[frags.flat] = frags.depth
    tri_id[frags.flat] = frags.face
    bary[frags.flat] = frags.bary
    return Raster(
        depth.reshape(height, width),
        tri_id.reshape(height, width),
        bary.reshape(height, width, 3),
        camera,
    )
