"""Texture space: which triangle covers each texel, the texel's 3-D point, sampling, bleeding.

Texture layout (the head's, and that of glTF/OBJ viewers after their usual flip): a texture of
``size × size`` texels has row 0 at the top, ``v = 1``, and texel ``(row i, column j)`` covers
``u ∈ [j, j + 1) / size`` and ``v ∈ [size − 1 − i, size − i) / size``; its centre is
``(u, v) = ((j + ½) / size, 1 − (i + ½) / size)``. The renderer samples textures the same way.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import threading
from collections import OrderedDict

import cv2
import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float, Int, Real, UInt8

from ..render import Camera, rasterize

__all__ = [
    "BleedPlan",
    "TexelLayout",
    "TexelSurface",
    "area_factor",
    "check_faces",
    "check_image",
    "check_size",
    "check_uvs",
    "check_vertices",
    "dilate_texture",
    "downscale",
    "remap",
    "sample_image",
    "texel_layout",
    "texel_surface",
]

# OpenCV's remap indexes with 16-bit signed integers.
_MAX_REMAP = 32767
# Texels a baker handles at once: small enough that a chunk's float64 temporaries stay in the
# CPU's L2 cache, large enough that NumPy's per-call overhead is negligible.
CHUNK = 1 << 14
# Layouts kept by texel_layout (a 1024² layout of the bundled head holds about 30 MB).
_CACHE_ENTRIES = 4
_CACHE_BYTES = 320 << 20


class TexelSurface(eqx.Module):
    """The mesh surface behind every covered texel of a UV layout.

    Attributes
    ----------
    size
        Texture side in texels.
    flat
        (n,) row-major indices of the texels inside some triangle's UV image.
    face
        (n,) the triangle covering each of them.
    bary
        (n, 3) barycentric coordinates of the texel centre in that triangle (they also
        interpolate the triangle's 3-D corners: the UV map is affine on each triangle).
    """

    size: int = eqx.field(static=True)
    flat: Int[np.ndarray, " n"]
    face: Int[np.ndarray, " n"]
    bary: Float[np.ndarray, "n 3"]

    @property
    def mask(self) -> Bool[np.ndarray, "size size"]:
        """(size, size) bool: texels covered by the UV layout."""
        out = np.zeros(self.size * self.size, dtype=bool)
        out[self.flat] = True
        return out.reshape(self.size, self.size)

    def interpolate(self, per_vertex: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """A per-vertex quantity (V, ...) at every covered texel: (n, ...)."""
        ids = np.asarray(faces)[self.face]
        return interpolate(np.asarray(per_vertex), ids.T, self.bary.T)

    def subset(self, index: Int[np.ndarray, " m"]) -> TexelSurface:
        """The texels ``index`` (positions in :attr:`flat`) only."""
        return TexelSurface(
            size=self.size, flat=self.flat[index], face=self.face[index], bary=self.bary[index]
        )

    def scatter(self, values: np.ndarray, fill) -> np.ndarray:
        """Texel values (n, ...) as a (size, size, ...) image, ``fill`` elsewhere."""
        out = np.empty((self.size * self.size, *values.shape[1:]), dtype=values.dtype)
        out[...] = fill
        out[self.flat] = values
        return out.reshape((self.size, self.size, *values.shape[1:]))


def _rasterise_layout(faces: np.ndarray, uvs: np.ndarray, size: int) -> TexelSurface:
    flat_uv = np.concatenate([uvs, np.zeros((len(uvs), 1))], axis=1)
    # Pixel = size·(u, −v) + principal; principal (−½, size − ½) puts texel centres at
    # u = (j + ½)/size and v = 1 − (i + ½)/size.
    camera = Camera(
        np.diag([1.0, -1.0, -1.0]),
        (0.0, 0.0, 1.0),
        kind="ortho",
        scale=float(size),
        size=(size, size),
        principal=(-0.5, size - 0.5),
    )
    raster = rasterize(flat_uv, faces, camera, backface_culling=False)
    flat = np.flatnonzero(raster.tri_id.ravel() >= 0)
    return TexelSurface(
        size=size,
        flat=_frozen(flat),
        face=_frozen(raster.tri_id.ravel()[flat]),
        bary=_frozen(raster.bary.reshape(-1, 3)[flat].astype(np.float64)),
    )


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def interpolate(per_vertex: np.ndarray, ids: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """``Σₖ bary[k] · per_vertex[ids[k]]``: (V, ...) values at (3, n) corners → (n, ...).

    Summed corner by corner, in that order (one pass per corner is several times faster than a
    reduction over an (n, 3, ...) stack, and gives the same numbers).
    """
    shape = (-1,) + (1,) * (per_vertex.ndim - 1)
    out = np.take(per_vertex, ids[0], axis=0) * bary[0].reshape(shape)
    out += np.take(per_vertex, ids[1], axis=0) * bary[1].reshape(shape)
    out += np.take(per_vertex, ids[2], axis=0) * bary[2].reshape(shape)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class BleedPlan:
    """Seam bleeding of one mask, precomputed: the rings of texels each step adds.

    Ring ``k`` lists the texels (flat indices) that step ``k`` of :func:`dilate_texture` gives
    a value, with their (up to 8) neighbours known before that step; texels a ring lacks
    neighbours for point at themselves with weight 0.
    """

    target: tuple[np.ndarray, ...]
    neighbour: tuple[np.ndarray, ...]
    weight: tuple[np.ndarray, ...]

    def apply(self, planes: Float[np.ndarray, "c n"]) -> None:
        """Bleed a texture held as (c, size²) float planes, in place."""
        for target, neighbour, weight in zip(self.target, self.neighbour, self.weight, strict=True):
            for plane in planes:
                plane[target] = np.einsum("mk,mk->m", weight, plane[neighbour])

    @property
    def grown(self) -> np.ndarray:
        """The flat indices of every texel the plan adds."""
        return np.concatenate((np.zeros(0, np.intp), *self.target))


def bleed_plan(known: Bool[np.ndarray, "s s"], steps: int) -> BleedPlan:
    """The rings :func:`dilate_texture` fills around ``known``, ``steps`` of them at most."""
    h, w = known.shape
    have = np.ascontiguousarray(known, dtype=np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    offsets = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    targets, neighbours, weights = [], [], []
    for _ in range(int(steps)):
        new = (cv2.dilate(have, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0) & (
            have == 0
        )
        rows, cols = np.nonzero(new)
        if rows.size == 0:
            break
        nb = np.empty((rows.size, 8), np.intp)
        ok = np.empty((rows.size, 8), bool)
        for k, (dy, dx) in enumerate(offsets):
            r, c = rows + dy, cols + dx
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            r, c = np.where(inside, r, rows), np.where(inside, c, cols)
            ok[:, k] = inside & (have[r, c] > 0)
            nb[:, k] = np.where(ok[:, k], r * w + c, rows * w + cols)
        targets.append(rows * w + cols)
        neighbours.append(nb)
        weights.append((ok / ok.sum(axis=1, keepdims=True)).astype(np.float32))
        have[rows, cols] = 1
    return BleedPlan(tuple(targets), tuple(neighbours), tuple(weights))


@dataclasses.dataclass(frozen=True, eq=False)
class TexelLayout:
    """Everything a baker needs of a UV layout at one texture size, computed once (a plain
    frozen dataclass: the bakers call its methods per chunk, and an ``eqx.Module`` method
    lookup costs about 0.1 ms).

    The covered texels are kept in triangle order: the texels of triangle ``f`` are the run
    ``start[f]:start[f + 1]``. On a triangle every barycentric blend is an affine function of
    the texel's column and row, so a per-vertex quantity becomes three coefficients per
    triangle (:meth:`coefficients`) and is evaluated on a run without gathering corners.

    Attributes
    ----------
    surface
        The :class:`TexelSurface` (texels in row-major order).
    mask
        (size, size) bool, the covered texels.
    flat
        (n,) row-major index of each texel, in triangle order.
    face
        (n,) the triangle of each texel, in triangle order (ascending).
    grid
        (2, n) float64 column and row of each texel, in triangle order.
    start
        (F + 1,) where each triangle's run of texels starts.
    bary_map
        (F, 3, 3) per triangle, the matrix taking ``(column, row, 1)`` to barycentrics.
    chunks
        Triangle ranges ``(f0, f1)`` covering about :data:`CHUNK` texels each.
    """

    surface: TexelSurface
    mask: Bool[np.ndarray, "size size"]
    flat: Int[np.ndarray, " n"]
    face: Int[np.ndarray, " n"]
    grid: Float[np.ndarray, "2 n"]
    start: Int[np.ndarray, " F1"]
    bary_map: Float[np.ndarray, "F 3 3"]
    chunks: tuple[tuple[int, int], ...]
    plans: dict

    def coefficients(
        self, per_vertex: Float[np.ndarray, "V c"], corners: Int[np.ndarray, "F 3"]
    ) -> Float[np.ndarray, "3 c F"]:
        """Per triangle and channel, ``(a, b, d)`` with ``a·column + b·row + d`` the
        barycentric blend of ``per_vertex`` at its ``corners`` (the triangle's own, or e.g.
        their mirror images)."""
        return np.ascontiguousarray(np.einsum("fij,fic->jcf", self.bary_map, per_vertex[corners]))

    def evaluate(
        self,
        coefficients: Float[np.ndarray, "3 c F"],
        lo: int | np.integer,
        pos: Int[np.ndarray, " m"],
    ) -> Float[np.ndarray, "c m"]:
        """The blend at the texels ``lo + pos`` (positions in triangle order), one contiguous
        row per channel (NumPy is fast on long rows, slow on short ones)."""
        face = self.face[lo:][pos]
        x, y = self.grid[0, lo:][pos], self.grid[1, lo:][pos]
        a, b, d = coefficients
        out = np.empty((a.shape[0], pos.size))
        for c, row in enumerate(out):
            np.multiply(a[c].take(face), x, out=row)
            row += b[c].take(face) * y
            row += d[c].take(face)
        return out

    def scatter(self, values: np.ndarray, fill=0) -> np.ndarray:
        """Values (n,) in triangle order as a (size, size) image, ``fill`` elsewhere."""
        size = self.surface.size
        out = np.full(size * size, fill, dtype=values.dtype)
        out[self.flat] = values
        return out.reshape(size, size)

    def bleed(self, steps: int) -> BleedPlan:
        """The seam bleeding plan of ``steps`` texels around the covered texels (kept)."""
        plan = self.plans.get(steps)
        if plan is None:
            plan = self.plans[steps] = bleed_plan(self.mask, steps)
        return plan


def _bary_maps(faces: np.ndarray, uvs: np.ndarray, size: int) -> np.ndarray:
    """(F, 3, 3) inverses of ``[[x₀ x₁ x₂], [y₀ y₁ y₂], [1 1 1]]`` for the corners' texel
    positions ``x = size·u − ½``, ``y = size·(1 − v) − ½`` (zero for degenerate triangles)."""
    corner = uvs[faces]
    m = np.ones((len(faces), 3, 3))
    m[:, 0] = size * corner[..., 0] - 0.5
    m[:, 1] = size * (1.0 - corner[..., 1]) - 0.5
    det = np.linalg.det(m)
    ok = np.abs(det) > 1e-12
    out = np.zeros_like(m)
    out[ok] = np.linalg.inv(m[ok])
    return out


_LAYOUTS: OrderedDict[tuple, TexelLayout] = OrderedDict()
_LAYOUTS_LOCK = threading.Lock()


def _digest(arr: np.ndarray) -> bytes:
    arr = np.ascontiguousarray(arr)
    head = f"{arr.dtype.str}{arr.shape}".encode()
    return hashlib.blake2b(head + arr.tobytes(), digest_size=16).digest()


def _nbytes(layout: TexelLayout) -> int:
    s = layout.surface
    own = layout.flat.nbytes + layout.face.nbytes + layout.grid.nbytes + layout.bary_map.nbytes
    return s.flat.nbytes + s.face.nbytes + s.bary.nbytes + own


def texel_layout(
    faces: Int[np.ndarray, "f 3"], uvs: Float[np.ndarray, "v 2"], size: int
) -> TexelLayout:
    """The :class:`TexelLayout` of checked ``faces``, ``uvs`` at ``size``, memoised.

    Every drawing of one head shares its UV layout, and rasterising it is a large part of a
    bake; the few most recent layouts are kept (keyed by the arrays' contents), their arrays
    read-only.
    """
    key = (size, _digest(faces), _digest(uvs))
    with _LAYOUTS_LOCK:
        layout = _LAYOUTS.get(key)
        if layout is not None:
            _LAYOUTS.move_to_end(key)
            return layout
    surface = _rasterise_layout(faces, uvs, size)
    order = np.argsort(surface.face, kind="stable")
    flat = surface.flat[order]
    start = np.searchsorted(surface.face[order], np.arange(len(faces) + 1))
    # Chunk boundaries fall between triangles, every CHUNK texels or so.
    cuts = np.unique(np.searchsorted(start, np.arange(0, flat.size, CHUNK), side="right") - 1)
    bounds = [*cuts.tolist(), len(faces)]
    mask = np.zeros(size * size, dtype=bool)
    mask[surface.flat] = True
    layout = TexelLayout(
        surface=surface,
        mask=_frozen(mask.reshape(size, size)),
        flat=_frozen(flat),
        face=_frozen(surface.face[order]),
        grid=_frozen(np.stack([flat % size, flat // size]).astype(np.float64)),
        start=_frozen(start),
        bary_map=_frozen(_bary_maps(faces, uvs, size)),
        chunks=tuple(itertools.pairwise(bounds)),
        plans={},
    )
    with _LAYOUTS_LOCK:
        _LAYOUTS[key] = layout
        total = sum(_nbytes(v) for v in _LAYOUTS.values())
        while len(_LAYOUTS) > 1 and (len(_LAYOUTS) > _CACHE_ENTRIES or total > _CACHE_BYTES):
            total -= _nbytes(_LAYOUTS.popitem(last=False)[1])
        if total > _CACHE_BYTES:
            _LAYOUTS.clear()
    return layout


def texel_surface(
    faces: Int[np.ndarray, "f 3"], uvs: Float[np.ndarray, "v 2"], size: int
) -> TexelSurface:
    """Rasterise the UV layout: texel → triangle and barycentrics (see the module layout).

    The layout is drawn by the renderer with an orthographic "UV camera" that looks at the
    ``(u, v, 0)`` plane from ``+z`` with image y along ``−v``; both windings are kept, since a
    UV island may be mirrored. The result is memoised (see :func:`texel_layout`); its arrays
    are read-only.
    """
    size = check_size(size)
    tris = np.asarray(faces)
    return texel_layout(tris, np.asarray(uvs, dtype=np.float64), size).surface


def sample_image(
    image: Real[np.ndarray, "h w ..."], pixels: Float[np.ndarray, "n 2"]
) -> tuple[Float[np.ndarray, "n ..."], Bool[np.ndarray, " n"]]:
    """Bilinear values (float) of ``image`` (h, w) or (h, w, c) at pixel positions, and which
    positions lie on it. ``image`` is colours (uint8) or any real values, such as a mask;
    it is sampled in float32.

    Positions are pixels (x right, y down, integers at pixel centres); a position is on the
    image when it lies in ``[−½, w − ½] × [−½, h − ½]`` (colours there replicate the border).
    """
    # Sampling float colours keeps the sub-level precision that a uint8 remap would round off.
    source = np.asarray(image, dtype=np.float32)
    pixels = np.asarray(pixels, dtype=np.float64)
    inside = on_image(pixels[:, 0], pixels[:, 1], source.shape[:2])
    outside = np.where(inside, 0.0, np.nan)
    out = remap(source, pixels[:, 0] + outside, pixels[:, 1] + outside)
    return out.astype(np.float64).reshape(len(pixels), *source.shape[2:]), inside


def on_image(x: np.ndarray, y: np.ndarray, shape: tuple[int, int]) -> Bool[np.ndarray, " n"]:
    """Pixels ``(x, y)`` in ``[−½, w − ½] × [−½, h − ½]`` of an image of ``shape`` (h, w); NaN
    is not on it."""
    h, w = shape
    return (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)


def remap(
    source: Float[np.ndarray, "h w ..."], x: Float[np.ndarray, " n"], y: Float[np.ndarray, " n"]
) -> Float[np.ndarray, "n c"]:
    """Bilinear float32 samples (n, c) of a float32 image at pixels ``(x, y)``, with replicated
    borders. OpenCV's remap takes maps whose sides stay below 32767, so the positions are
    laid out in rows of 4096 (NaN positions read pixel (0, 0))."""
    n = len(x)
    cols = 4096
    chunk = cols * (_MAX_REMAP - 1)
    channels = 1 if source.ndim == 2 else source.shape[2]
    out = np.empty((n, channels), dtype=np.float32)
    for lo in range(0, n, chunk):
        part = slice(lo, min(lo + chunk, n))
        m = part.stop - lo
        rows = -(-m // cols)
        maps = np.zeros((2, rows * cols), dtype=np.float32)
        np.copyto(maps[0, :m], x[part], casting="same_kind")
        np.copyto(maps[1, :m], y[part], casting="same_kind")
        maps[~np.isfinite(maps)] = 0.0
        sampled = cv2.remap(
            source,
            maps[0].reshape(rows, cols),
            maps[1].reshape(rows, cols),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[part] = sampled.reshape(-1, channels)[:m]
    return out


def dilate_texture(
    texture: Float[np.ndarray, "s s 3"], known: Bool[np.ndarray, "s s"], steps: int
) -> tuple[Float[np.ndarray, "s s 3"], Bool[np.ndarray, "s s"]]:
    """Bleed ``texture`` ``steps`` texels past the edge of ``known`` (seam bleeding).

    Each step gives every unknown texel next to a known one the mean of its known 8-neighbours,
    so bilinear lookups and mipmaps near a UV island's edge never mix in the background.
    Returns the new texture (float32) and the grown mask.
    """
    img = np.asarray(texture, dtype=np.float32)
    planes = np.ascontiguousarray(np.moveaxis(img.reshape(img.shape[0] * img.shape[1], -1), 1, 0))
    plan = bleed_plan(known, steps)
    plan.apply(planes)
    grown = np.array(known, dtype=bool)
    grown.ravel()[plan.grown] = True
    return np.ascontiguousarray(planes.T).reshape(img.shape), grown


def area_factor(
    tri_pixels: Float[np.ndarray, "f 3 2"],
    tri_uvs: Float[np.ndarray, "f 3 2"],
    size: int,
    *,
    oversample: float = 4.0,
) -> int:
    """The integer factor by which an image can shrink before a ``size``² texture samples it.

    ``tri_pixels`` are the image positions of the triangles' corners (NaN for triangles the
    image does not show), ``tri_uvs`` their texture coordinates. The image resolves
    ``m = √(pixel area / texel area)`` pixels per texel (linearly) over a triangle; the
    factor is ``⌊m̃ / oversample⌋`` (at least 1) for ``m̃`` the median of ``m`` over the
    texture's area, so the texture still gets ``oversample`` pixels per texel over half of it
    and more than one over nearly all of it. A print scanned at 20,000 pixels for a 64² texture
    is averaged down to a few hundred before it is sampled.
    """

    def area2(tri):
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        return np.abs(e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1])

    with np.errstate(invalid="ignore"):
        pixel_area = area2(np.asarray(tri_pixels, np.float64))
        texel_area = area2(np.asarray(tri_uvs, np.float64)) * float(size) ** 2
        ok = np.isfinite(pixel_area) & (pixel_area > 0) & (texel_area > 0)
    if not ok.any():
        return 1
    m = np.sqrt(pixel_area[ok] / texel_area[ok])
    order = np.argsort(m)
    share = np.cumsum(texel_area[ok][order])
    median = m[order][np.searchsorted(share, 0.5 * share[-1])]
    return max(1, int(median // oversample))


def downscale(image: UInt8[np.ndarray, "h w c"], factor: int) -> UInt8[np.ndarray, "hf wf c"]:
    """``image`` averaged over ``factor × factor`` blocks (OpenCV's INTER_AREA).

    Pixel ``(x, y)`` of the result covers the source's ``[factor·x, factor·(x + 1))`` columns
    (likewise rows), so source position ``p`` lands at ``(p + ½)/factor − ½``; the last
    partial block of columns and rows (under ``factor`` source pixels) is cut off.
    """
    h, w = image.shape[0] // factor, image.shape[1] // factor
    block = image[: h * factor, : w * factor]
    return cv2.resize(block, (w, h), interpolation=cv2.INTER_AREA)


# --- boundary checks shared by the bakers --------------------------------------------------


def check_vertices(vertices) -> np.ndarray:
    try:
        verts = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`vertices` should be a numeric (V, 3) array, got {vertices!r}") from err
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise ValueError(f"`vertices` should have shape (V, 3) with V > 0, got {verts.shape}")
    if not np.all(np.isfinite(verts)):
        raise ValueError("`vertices` contains NaN or infinite values")
    return verts


def check_faces(faces, n_vertices: int) -> np.ndarray:
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise ValueError(f"`faces` should have shape (F, 3) with F > 0, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"`faces` should hold integer vertex indices, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() >= n_vertices:
        raise ValueError(
            f"`faces` should index the {n_vertices} vertices, got [{arr.min()}, {arr.max()}]"
        )
    return arr.astype(np.int64)


def check_uvs(uvs, n_vertices: int) -> np.ndarray:
    arr = np.asarray(uvs, dtype=np.float64)
    if arr.shape != (n_vertices, 2):
        raise ValueError(f"`uvs` should have shape ({n_vertices}, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("`uvs` contains NaN or infinite values")
    if arr.size and (arr.min() < 0 or arr.max() > 1):
        # One [0, 1]² atlas: texels outside it (UDIM tiles, u ≥ 1) would be cut off silently.
        raise ValueError(
            "`uvs` should lie in [0, 1] (one texture atlas), got "
            f"{arr.min():.3g} to {arr.max():.3g}"
        )
    return arr


def check_image(image, name: str) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or 0 in arr.shape:
        raise ValueError(f"`{name}` should be an (H, W, 3) RGB image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(f"`{name}` should have dtype uint8, got {arr.dtype}")
    if max(arr.shape[:2]) >= _MAX_REMAP:
        raise ValueError(f"`{name}` is too large for bilinear lookup: {arr.shape[:2]}")
    return np.ascontiguousarray(arr)


def check_size(size) -> int:
    if not (
        isinstance(size, int | np.integer) and not isinstance(size, bool) and 2 <= size < _MAX_REMAP
    ):
        raise ValueError(f"`size` should be an integer in [2, {_MAX_REMAP}), got {size!r}")
    return int(size)
