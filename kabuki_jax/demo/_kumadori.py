"""The demo's Kumadori sheets: the make-up pattern alone, on white, with its feature points.

The paper maps a Kumadori pattern onto the fitted face through feature points marked on the
pattern (Xu, Akama & Tanaka, texture mapping of Kumadori). Two layouts are drawn:

``"sujiguma"``
    A frontal design sheet: the feature points are the orthographic front view of the actor's
    FDPs, ``(c_x + s x, c_y − s y)``, so a projective (planar) mapping is the right model.
``"oshiguma"``
    A print taken from the made-up face by pressing silk onto it (oshiguma): the face is
    unrolled round a vertical cylinder of radius ``R`` through the head's axis, so its points
    are ``(c_x + s R atan2(x, z), c_y − s y)`` and a cylindrical mapping is the right model.
    It is wider than the frontal sheet, and the pigment is mottled and smudged like a cloth
    print, with the black of the brows and eye lines taken up too.

White is bare paper: compositing treats it as transparent.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from jaxtyping import UInt8

from ..face import load_head
from ..io import FeaturePoints
from ._actor import demo_face
from ._brush import Layers
from ._design import paint_brows, paint_kumadori
from ._drawing import _check_size

__all__ = ["KUMADORI_POINTS", "KUMADORI_STYLES", "DemoMakeup", "draw_kumadori"]

KUMADORI_STYLES = ("sujiguma", "oshiguma")

KUMADORI_POINTS: tuple[str, ...] = (
    "2.1", "2.13", "2.14",
    "3.7", "3.8", "3.11", "3.12",
    "4.1", "4.2", "4.3", "4.4", "4.5", "4.6",
    "8.1", "8.2", "8.3", "8.4",
    "9.3", "9.15",
    "10.7", "10.8", "10.9", "10.10",
    "11.1", "11.2", "11.3",
)  # fmt: skip
"""The feature points given with a Kumadori sheet, around and inside the pattern."""

_RADIUS = 0.085  # metres: the oshiguma cylinder, about the cheeks' distance from the axis
_WHITE = np.float32(1.0)


@dataclasses.dataclass(frozen=True, eq=False)
class DemoMakeup:
    """A Kumadori sheet with its feature points and the layout that produced them.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB
        The pattern on white (white = no make-up), read-only.
    points : FeaturePoints
        :data:`KUMADORI_POINTS` on the sheet (view hint ``"front"``).
    style : str
        ``"sujiguma"`` (frontal layout) or ``"oshiguma"`` (cylindrical imprint).
    center : (float, float)
        Pixel position of the head's origin (the cylinder axis at eye height).
    scale : float
        Pixels per metre.
    radius : float or None
        The cylinder radius ``R`` in metres for ``"oshiguma"``; ``None`` for the frontal sheet.
    """

    image: UInt8[np.ndarray, "H W 3"]
    points: FeaturePoints
    style: str
    center: tuple[float | np.floating, float | np.floating]
    scale: float
    radius: float | None


def _layout(vertices: np.ndarray, style: str, size: tuple[int, int]):
    """Sheet coordinates (x right, y down, pixels) of model points, and the layout numbers."""
    width, height = size
    head = load_head("makehuman")
    radius = _RADIUS if style == "oshiguma" else None

    def unit(p: np.ndarray) -> np.ndarray:
        u = p[..., 0] if radius is None else radius * np.arctan2(p[..., 0], p[..., 2])
        return np.stack([u, -p[..., 1]], axis=-1)

    # Fit the face (hairline, chin, ear contacts) into the sheet with a margin.
    frame = unit(vertices[[head.fdp[n] for n in ("11.1", "2.1", "10.9", "10.10", "10.7")]])
    half_w = np.abs(frame[:, 0]).max() * 1.18
    top, bottom = frame[:, 1].min(), frame[:, 1].max()
    pad = 0.12 * (bottom - top)
    scale = min(0.5 * width / half_w, height / (bottom - top + 2 * pad))
    center = (0.5 * width, 0.5 * height - scale * 0.5 * (top + bottom))

    def to_sheet(p: np.ndarray) -> np.ndarray:
        return np.asarray(center) + scale * unit(np.asarray(p, np.float64))

    return to_sheet, center, float(scale), radius


def _cloth(image: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Pigment as silk takes it up from skin: soft edges, mottled density, a faint weave."""
    h, w = image.shape[:2]
    ink = 1.0 - image
    ink = cv2.GaussianBlur(ink, (0, 0), max(0.8, scale * 0.0006))
    coarse = rng.uniform(0.7, 1.0, (max(2, h // 10), max(2, w // 10))).astype(np.float32)
    mottle = cv2.GaussianBlur(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 2)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    weave = 0.96 + 0.04 * np.sin(xx * 1.9) * np.sin(yy * 1.9)
    ink = ink * np.clip(mottle * weave, 0.0, 1.0)[..., None]
    return 1.0 - ink


def draw_kumadori(*, size: tuple[int, int] = (512, 512), style: str = "sujiguma") -> DemoMakeup:
    """Draw the demo actor's Kumadori pattern as a sheet with its feature points.

    Parameters
    ----------
    size
        ``(width, height)`` in pixels, each in [64, 4096].
    style
        ``"sujiguma"`` (frontal design sheet) or ``"oshiguma"`` (cylindrically unrolled print
        of the made-up face); see the module notes for the two layouts.

    Returns
    -------
    DemoMakeup
        The sheet, its points (exact images of :func:`demo_face`'s FDPs under the layout) and
        the layout's centre, scale and cylinder radius.

    Raises
    ------
    ValueError
        For an unknown ``style`` or a bad ``size``.
    """
    if style not in KUMADORI_STYLES:
        raise ValueError(f"style must be one of {KUMADORI_STYLES}, got {style!r}")
    size = _check_size(size)
    width, height = size
    vertices = demo_face()
    head = load_head("makehuman")
    to_sheet, center, scale, radius = _layout(vertices, style, size)
    pts = {n: to_sheet(vertices[i]) for n, i in head.fdp.items()}
    layers = Layers((height, width))
    paint_kumadori(layers, pts)
    if style == "oshiguma":
        # The print takes up the black make-up of the brows too.
        paint_brows(layers, pts)
    rgba = layers.rgba()
    image = rgba[..., :3] + _WHITE * (1.0 - rgba[..., 3:4])
    if style == "oshiguma":
        image = _cloth(image, np.random.default_rng(1), scale)
    image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    image.setflags(write=False)
    xy = np.stack([pts[n] for n in KUMADORI_POINTS])
    points = FeaturePoints(names=KUMADORI_POINTS, xy=xy, view="front")
    return DemoMakeup(
        image=image, points=points, style=style, center=center, scale=scale, radius=radius
    )
