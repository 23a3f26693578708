"""Texture space: which triangle covers each texel, the texel's 3-D point, sampling, bleeding.

Texture layout (the head's, and that of glTF/OBJ viewers after their usual flip): a texture of
``size × size`` texels has row 0 at the top, ``v = 1``, and texel ``(row i, column j)`` covers
``u ∈ [j, j + 1) / size`` and ``v ∈ [size − 1 − i, size − i) / size``; its centre is
``(u, v) = ((j + ½) / size, 1 − (i + ½) / size)``. The renderer samples textures the same way.
"""

from __future__ import annotations

import cv2
import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float, Int, UInt8

from ..render import Camera, rasterize

__all__ = [
    "TexelSurface",
    "check_faces",
    "check_image",
    "check_size",
    "check_uvs",
    "check_vertices",
    "dilate_texture",
    "sample_image",
    "texel_surface",
]

# OpenCV's remap indexes with 16-bit signed integers.
_MAX_REMAP = 32767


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
        corners = per_vertex[faces[self.face]]  # (n, 3, ...)
        weights = self.bary.reshape(self.bary.shape + (1,) * (corners.ndim - 2))
        return np.sum(weights * corners, axis=1)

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


def texel_surface(
    faces: Int[np.ndarray, "f 3"], uvs: Float[np.ndarray, "v 2"], size: int
) -> TexelSurface:
    """Rasterise the UV layout: texel → triangle and barycentrics (see the module layout).

    The layout is drawn by the renderer with an orthographic "UV camera" that looks at the
    ``(u, v, 0)`` plane from ``+z`` with image y along ``−v``; both windings are kept, since a
    UV island may be mirrored.
    """
    size = check_size(size)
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
        flat=flat,
        face=raster.tri_id.ravel()[flat],
        bary=raster.bary.reshape(-1, 3)[flat].astype(np.float64),
    )


def sample_image(
    image: UInt8[np.ndarray, "h w ..."], pixels: Float[np.ndarray, "n 2"]
) -> tuple[Float[np.ndarray, "n ..."], Bool[np.ndarray, " n"]]:
    """Bilinear values (float) of ``image`` (h, w) or (h, w, c) at pixel positions, and which
    positions lie on it.

    Positions are pixels (x right, y down, integers at pixel centres); a position is on the
    image when it lies in ``[−½, w − ½] × [−½, h − ½]`` (colours there replicate the border).
    """
    h, w = image.shape[:2]
    n = len(pixels)
    inside = np.all(np.isfinite(pixels), axis=1)
    inside &= (pixels[:, 0] >= -0.5) & (pixels[:, 0] <= w - 0.5)
    inside &= (pixels[:, 1] >= -0.5) & (pixels[:, 1] <= h - 0.5)
    px = np.where(inside[:, None], pixels, 0.0).astype(np.float32)
    channels = image.shape[2:]
    out = np.zeros((n, *channels), dtype=np.float64)
    # Sampling float colours keeps the sub-level precision that a uint8 remap would round off.
    source = np.asarray(image, dtype=np.float32)
    # remap takes 2-D maps whose sides stay below 32767: lay each chunk out in rows.
    cols = 4096
    chunk = cols * (_MAX_REMAP - 1)
    for lo in range(0, n, chunk):
        part = px[lo : lo + chunk]
        rows = -(-len(part) // cols)
        maps = np.zeros((rows * cols, 2), dtype=np.float32)
        maps[: len(part)] = part
        maps = maps.reshape(rows, cols, 2)
        sampled = cv2.remap(
            source,
            np.ascontiguousarray(maps[..., 0]),
            np.ascontiguousarray(maps[..., 1]),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[lo : lo + len(part)] = sampled.reshape(-1, *channels)[: len(part)]
    return out, inside


def dilate_texture(
    texture: Float[np.ndarray, "s s 3"], known: Bool[np.ndarray, "s s"], steps: int
) -> tuple[Float[np.ndarray, "s s 3"], Bool[np.ndarray, "s s"]]:
    """Bleed ``texture`` ``steps`` texels past the edge of ``known`` (seam bleeding).

    Each step gives every unknown texel next to a known one the mean of its known 8-neighbours,
    so bilinear lookups and mipmaps near a UV island's edge never mix in the background.
    Returns the new texture and the grown mask.
    """
    img = np.array(texture, dtype=np.float32)
    have = known.astype(np.float32)
    ones = np.ones((3, 3), dtype=np.float32)
    for _ in range(int(steps)):
        total = cv2.filter2D(img * have[..., None], -1, ones, borderType=cv2.BORDER_CONSTANT)
        count = cv2.filter2D(have, -1, ones, borderType=cv2.BORDER_CONSTANT)
        new = (have == 0) & (count > 0.5)
        if not new.any():
            break
        img[new] = total[new] / count[new, None]
        have[new] = 1.0
    return img, have > 0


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
