"""A vectorised z-buffer rasteriser for triangle meshes (NumPy, no GL).

Every triangle's pixel bounding box is expanded into a flat list of candidate pixels, a chunk of
candidates at a time; the barycentric edge functions decide coverage at pixel centres and a
``np.minimum.at`` z-buffer keeps the nearest surface. The winning triangle per pixel is then
re-evaluated once to get exact depth and perspective-correct barycentric coordinates, which is
what texture baking and visibility tests need.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Float, Int

from ._camera import Camera
from ._checks import as_faces, as_vertices

__all__ = ["Raster", "rasterize", "screen_triangles"]

# Candidate pixels handled at once: large enough to amortise NumPy call overheads, small enough
# that the dozen temporary arrays per chunk stay in the tens of megabytes.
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
    """Fill the key and face-id buffers (flat, row-major) with the faces ``ids``."""
    width, height = camera.size
    tri_pix = st.pixels[ids]
    lo = np.ceil(tri_pix.min(axis=1)).astype(np.int64)
    hi = np.floor(tri_pix.max(axis=1)).astype(np.int64)
    x0 = np.maximum(lo[:, 0], 0)
    y0 = np.maximum(lo[:, 1], 0)
    bw = np.minimum(hi[:, 0], width - 1) - x0 + 1
    bh = np.minimum(hi[:, 1], height - 1) - y0 + 1
    inside = (bw > 0) & (bh > 0)
    ids, tri_pix, x0, y0, bw, bh = (a[inside] for a in (ids, tri_pix, x0, y0, bw, bh))
    if ids.size == 0:
        return
    # A face whose box alone exceeds a chunk is cut into strips of rows, so every work item
    # (face, first row, rows) fits in one chunk.
    rows = np.maximum(1, _CHUNK // bw)
    n_strips = -(-bh // rows)
    item = np.repeat(np.arange(ids.size), n_strips)
    strip = np.arange(item.size) - np.repeat(np.cumsum(n_strips) - n_strips, n_strips)
    item_y0 = y0[item] + strip * rows[item]
    item_h = np.minimum(rows[item], y0[item] + bh[item] - item_y0)
    item_x0, item_w = x0[item], bw[item]

    planes = _planes(st, ids, camera.kind)
    # Each plane (three barycentrics, then the depth key) evaluated at the item's top-left
    # pixel, so that per candidate only small integer offsets enter: p = p0 + a dx + b dy.
    fx, fy = item_x0.astype(np.float64), item_y0.astype(np.float64)
    pa, pb = planes[0][:, item], planes[1][:, item]
    p0 = planes[2][:, item] + pa * fx + pb * fy
    face_of_item = ids[item]

    count = item_w * item_h
    ends = np.cumsum(count)
    start = 0
    while start < item.size:
        stop = int(np.searchsorted(ends, ends[start] - count[start] + _CHUNK, side="right"))
        sl = slice(start, max(stop, start + 1))
        _scan_chunk(
            count[sl],
            item_x0[sl],
            item_y0[sl],
            item_w[sl],
            p0[:, sl],
            pa[:, sl],
            pb[:, sl],
            face_of_item[sl],
            width,
            key_buf,
            tri_buf,
        )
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


def _scan_chunk(cnt, x0, y0, w, p0, pa, pb, face, width, key_buf, tri_buf) -> None:
    """Test the candidate pixels of one chunk of work items and update the buffers."""
    offsets = np.cumsum(cnt) - cnt
    local = np.arange(int(cnt.sum())) - np.repeat(offsets, cnt)
    w_rep = np.repeat(w, cnt)
    dy = local // w_rep
    dx = local - dy * w_rep
    fdx, fdy = dx.astype(np.float64), dy.astype(np.float64)
    covered = None
    for i in range(3):
        lam = np.repeat(p0[i], cnt)
        lam += np.repeat(pa[i], cnt) * fdx
        lam += np.repeat(pb[i], cnt) * fdy
        inside = lam >= -_EDGE_EPS
        covered = inside if covered is None else covered & inside
    sel = np.flatnonzero(covered)
    if sel.size == 0:
        return
    item = np.repeat(np.arange(cnt.size), cnt)[sel]
    fdx, fdy = fdx[sel], fdy[sel]
    key = p0[3][item] + pa[3][item] * fdx + pb[3][item] * fdy
    pix = (y0[item] + dy[sel]) * width + x0[item] + dx[sel]
    np.minimum.at(key_buf, pix, key)
    # Candidates equal to the buffer after this chunk are the nearest so far; a later chunk can
    # only overwrite them with a strictly nearer (or equally near) face.
    win = key == key_buf[pix]
    tri_buf[pix[win]] = face[item[win]]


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
    lam = np.empty((face.size, 3))
    for i in range(3):
        lam[:, i] = planes[0, i][face] * col + planes[1, i][face] * row + planes[2, i][face]
    # Pixels accepted by the inclusive edge test may sit a rounding error outside the face.
    np.clip(lam, 0.0, None, out=lam)
    total = lam.sum(axis=1, keepdims=True)
    z = st.depth[face]
    if camera.kind == "perspective":
        # λ interpolates 1/z in screen space; the model-space weights are λ_i / z_i renormalised.
        lam /= z
        total = lam.sum(axis=1, keepdims=True)
        return Fragments(flat, face, lam / total, 1.0 / total[:, 0])
    lam /= total
    return Fragments(flat, face, lam, np.einsum("ni,ni->n", lam, z))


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
