"""Brush work for the demo pictures: smooth curves through points and tapered strokes.

Everything is painted as coverage masks (float32 in [0, 1]) with OpenCV's anti-aliased
polygon filling at sub-pixel precision, and then composited colour by colour, so that a
picture is a list of (colour, coverage) layers laid down in order, like the blocks of a
woodblock print.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from jaxtyping import Float

__all__ = [
    "Layers",
    "Patch",
    "catmull_rom",
    "disc",
    "fill_polygon",
    "stroke",
]

# Sub-pixel bits of cv2.fillPoly: 1/16 px is finer than anti-aliasing can show.
_SHIFT = 4


def catmull_rom(
    points: Float[np.ndarray, "n 2"], *, closed: bool = False, samples: int = 16
) -> Float[np.ndarray, "m 2"]:
    """A centripetal Catmull–Rom spline through ``points``, densely sampled.

    The centripetal parameterisation (knot spacing ``|Δp|^½``) never forms cusps or loops
    between closely spaced points, which matters for eyelids whose corner points crowd.
    Open curves start and end exactly at the first and last point.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    if closed:
        ext = np.concatenate([p[-1:], p, p[:2]])
    else:
        ext = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    out = []
    for i in range(len(ext) - 3):
        p0, p1, p2, p3 = ext[i : i + 4]
        t0 = 0.0
        t1 = t0 + max(np.linalg.norm(p1 - p0) ** 0.5, 1e-9)
        t2 = t1 + max(np.linalg.norm(p2 - p1) ** 0.5, 1e-9)
        t3 = t2 + max(np.linalg.norm(p3 - p2) ** 0.5, 1e-9)
        t = np.linspace(t1, t2, samples, endpoint=False)[:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    if not closed:
        out.append(p[-1:])
    return np.concatenate(out)


class Patch:
    """Coverage (float32 in [0, 1]) on a window ``[y0, y0 + h) × [x0, x0 + w)`` of a canvas.

    Strokes are small next to their canvas, so each is painted and composited only inside
    its own bounding box.
    """

    def __init__(self, cover: np.ndarray, x0: int, y0: int):
        self.cover, self.x0, self.y0 = cover, x0, y0

    @property
    def box(self) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)``, end exclusive."""
        h, w = self.cover.shape
        return self.x0, self.y0, self.x0 + w, self.y0 + h

    def __mul__(self, other: Patch) -> Patch:
        """The intersection of two coverages (on ``self``'s window)."""
        out = np.zeros_like(self.cover)
        ox0, oy0, ox1, oy1 = other.box
        x0, y0, x1, y1 = self.box
        ix0, iy0, ix1, iy1 = max(x0, ox0), max(y0, oy0), min(x1, ox1), min(y1, oy1)
        if ix0 < ix1 and iy0 < iy1:
            out[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0] = (
                self.cover[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
                * other.cover[iy0 - oy0 : iy1 - oy0, ix0 - ox0 : ix1 - ox0]
            )
        return Patch(out, x0, y0)

    def full(self, shape: tuple[int, int]) -> np.ndarray:
        """The coverage on the whole ``shape`` canvas."""
        out = np.zeros(shape, np.float32)
        x0, y0, x1, y1 = self.box
        out[y0:y1, x0:x1] = self.cover
        return out


def _window(shape: tuple[int, int], points: np.ndarray, pad: float) -> tuple[int, int, int, int]:
    h, w = shape
    lo = np.floor(np.min(points, axis=0) - pad - 2).astype(int)
    hi = np.ceil(np.max(points, axis=0) + pad + 2).astype(int)
    x0, y0 = max(0, int(lo[0])), max(0, int(lo[1]))
    x1, y1 = min(w, int(hi[0])), min(h, int(hi[1]))
    return x0, y0, max(x0, x1), max(y0, y1)


def _fixed(points: np.ndarray, x0: int, y0: int) -> np.ndarray:
    return np.round((np.asarray(points) - (x0, y0)) * (1 << _SHIFT)).astype(np.int32)


def fill_polygon(shape: tuple[int, int], polygon: Float[np.ndarray, "n 2"]) -> Patch:
    """Coverage of a filled polygon given in pixel coordinates (x, y) on a ``shape`` canvas."""
    polygon = np.asarray(polygon, np.float64)
    x0, y0, x1, y1 = _window(shape, polygon, 0.0)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    if mask.size:
        cv2.fillPoly(mask, [_fixed(polygon, x0, y0)], 255, lineType=cv2.LINE_AA, shift=_SHIFT)
    return Patch(mask.astype(np.float32) / 255.0, x0, y0)


def _disc_into(mask: np.ndarray, centre, radius: float, x0: int, y0: int) -> None:
    c = _fixed(np.asarray(centre, np.float64), x0, y0)
    r = round(radius * (1 << _SHIFT))
    cv2.circle(mask, (int(c[0]), int(c[1])), r, 255, -1, lineType=cv2.LINE_AA, shift=_SHIFT)


def disc(shape: tuple[int, int], centre, radius: float) -> Patch:
    """Coverage of a filled disc on a ``shape`` canvas."""
    centre = np.asarray(centre, np.float64)
    x0, y0, x1, y1 = _window(shape, centre[None], radius)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    if mask.size:
        _disc_into(mask, centre, radius, x0, y0)
    return Patch(mask.astype(np.float32) / 255.0, x0, y0)


def stroke(
    shape: tuple[int, int],
    path: Float[np.ndarray, "n 2"],
    widths: float | Sequence[float] | np.ndarray,
    *,
    samples: int = 16,
) -> Patch:
    """Coverage of a brush stroke along a smooth curve through ``path``.

    ``widths`` is the full stroke width at each point of ``path`` (or one width for all);
    it is interpolated along the curve, so a stroke can swell and taper like a brush. Ends
    are rounded.
    """
    path = np.asarray(path, dtype=np.float64)
    w = np.broadcast_to(np.asarray(widths, dtype=np.float64), (len(path),))
    curve = catmull_rom(path, samples=samples)
    # Widths follow the curve's arc length between the given points.
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
    if knots[-1] > 0 and arc[-1] > 0:
        half = 0.5 * np.interp(arc / arc[-1], knots / knots[-1], w)
    else:
        half = np.full(len(curve), 0.5 * w[0])
    tangent = np.gradient(curve, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = tangent / np.where(norm > 0, norm, 1.0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    outline = np.concatenate(
        [curve + half[:, None] * normal, (curve - half[:, None] * normal)[::-1]]
    )
    x0, y0, x1, y1 = _window(shape, outline, 0.0)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    if mask.size:
        cv2.fillPoly(mask, [_fixed(outline, x0, y0)], 255, lineType=cv2.LINE_AA, shift=_SHIFT)
        # Round caps; the polygon's AA edge and the caps' overlap merge by maximum (same ink).
        for end in (0, -1):
            cap = np.zeros_like(mask)
            _disc_into(cap, curve[end], half[end], x0, y0)
            np.maximum(mask, cap, out=mask)
    return Patch(mask.astype(np.float32) / 255.0, x0, y0)


class Layers:
    """A stack of flat colours laid down in order, as premultiplied RGB plus coverage.

    ``add(colour, coverage)`` puts ``colour`` over what is there with the given coverage
    (Porter–Duff *over*); ``rgb`` and ``alpha`` read the result.
    """

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self.premultiplied = np.zeros((*shape, 3), np.float32)
        self.alpha = np.zeros(shape, np.float32)

    def add(self, colour: Sequence[float], coverage: Patch | np.ndarray) -> None:
        if isinstance(coverage, Patch):
            x0, y0, x1, y1 = coverage.box
            window = np.s_[y0:y1, x0:x1]
            cover = coverage.cover
        else:
            window = np.s_[:, :]
            cover = coverage
        a = np.clip(cover, 0.0, 1.0).astype(np.float32)
        c = np.asarray(colour, np.float32) / 255.0
        pre = self.premultiplied[window]
        pre *= 1 - a[..., None]
        pre += c * a[..., None]
        alpha = self.alpha[window]
        alpha *= 1 - a
        alpha += a

    def rgba(self) -> np.ndarray:
        """(h, w, 4) float32: premultiplied RGB and coverage."""
        return np.concatenate([self.premultiplied, self.alpha[..., None]], axis=-1)
