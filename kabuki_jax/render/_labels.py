"""Labelled point overlays (a dot and its name) drawn with OpenCV."""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
from jaxtyping import UInt8

from ._camera import Camera
from ._checks import as_float_array, as_rgb01
from ._raster import Raster
from ._visibility import points_visible

__all__ = ["draw_labels"]


def check_image(image, name: str) -> np.ndarray:
    """An (h, w, 3) uint8 image."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"`{name}` should be an (h, w, 3) RGB image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(f"`{name}` should have dtype uint8, got {arr.dtype}")
    return arr


def draw_labels(
    image: UInt8[np.ndarray, "h w 3"],
    labels: Mapping[str, object],
    camera: Camera | None = None,
    *,
    color=(0.85, 0.05, 0.05),
    raster: Raster | None = None,
    tol: float = 0.0,
    depth: np.ndarray | None = None,
    depth_camera: Camera | None = None,
) -> UInt8[np.ndarray, "h w 3"]:
    """Draw a dot and its name for each labelled point; returns a new image.

    Parameters
    ----------
    image
        (h, w, 3) uint8 RGB image (not modified).
    labels
        Name → point: a model-space (3,) point when ``camera`` is given, else an (x, y) pixel.
    camera
        Projects 3D points into ``image``; its size must match the image.
    color
        RGB of dot and text, floats in [0, 1] or uint8. The text gets a thin outline in black
        or white, whichever contrasts more, so that it stays readable on any background.
    raster
        When given (3D points only), points hidden behind its z-buffer by more than ``tol``
        are not drawn.
    tol
        Depth tolerance for the occlusion test, in model units.
    depth, depth_camera
        A bare (h', w') depth buffer and the camera that drew it, instead of ``raster`` (e.g. a
        supersampled one).
    """
    img = np.ascontiguousarray(check_image(image, "image").copy())
    height, width = img.shape[:2]
    if not isinstance(labels, Mapping):
        raise ValueError(f"`labels` should be a mapping name → point, got {type(labels).__name__}")
    rgb = as_rgb01("color", color)
    names = [str(n) for n in labels]
    if not names:
        return img
    if camera is None:
        if raster is not None or depth is not None:
            raise ValueError("`raster` needs a `camera`: occlusion is tested on 3D points")
        pix = as_float_array("labels", [labels[n] for n in labels], (None, 2))
        shown = np.ones(len(names), dtype=bool)
    else:
        if camera.size != (width, height):
            raise ValueError(f"`camera` has size {camera.size}, the image is {(width, height)}")
        pts = as_float_array("labels", [labels[n] for n in labels], (None, 3))
        pix, z = camera.project(pts)
        shown = z > 0
        if raster is not None:
            shown &= points_visible(pts, raster.depth, raster.camera, tol=tol)
        elif depth is not None:
            shown &= points_visible(pts, depth, depth_camera or camera, tol=tol)
    shown &= np.all(np.isfinite(pix), axis=1)
    shown &= (pix[:, 0] > -0.5) & (pix[:, 0] < width - 0.5)
    shown &= (pix[:, 1] > -0.5) & (pix[:, 1] < height - 0.5)

    short = min(width, height)
    radius = max(2, round(short / 256))
    font = cv2.FONT_HERSHEY_SIMPLEX
    font_scale = max(0.35, short / 1400)
    thick = max(1, round(short / 1200))
    ink = tuple(round(255 * float(c)) for c in rgb)
    luminance = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    halo = (0, 0, 0) if luminance > 0.5 else (255, 255, 255)
    for name, (x, y), on in zip(names, pix, shown, strict=True):
        if not on:
            continue
        centre = (round(x), round(y))
        cv2.circle(img, centre, radius + 1, halo, -1, cv2.LINE_AA)
        cv2.circle(img, centre, radius, ink, -1, cv2.LINE_AA)
        (tw, th), _ = cv2.getTextSize(name, font, font_scale, thick)
        # Text to the upper right of the dot, pushed back inside the image near the borders.
        tx = min(centre[0] + radius + 2, width - tw - 1)
        ty = max(centre[1] - radius - 2, th + 1)
        cv2.putText(img, name, (tx, ty), font, font_scale, halo, thick + 2, cv2.LINE_AA)
        cv2.putText(img, name, (tx, ty), font, font_scale, ink, thick, cv2.LINE_AA)
    return img
