"""Image input and output through OpenCV, always as 8-bit RGB (or RGBA) arrays."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
from jaxtyping import UInt8

from ._atomic import atomic_write_bytes
from ._errors import KabukiInputError, read_input_bytes

__all__ = ["read_image", "write_image"]

_JPEG_MAGIC = b"\xff\xd8\xff"


def read_image(path: str | os.PathLike[str]) -> UInt8[np.ndarray, "h w 3"]:
    """Read a drawing as an ``(h, w, 3)`` uint8 RGB array.

    Any format OpenCV decodes is accepted (PNG, JPEG, TIFF, BMP, WebP, ...). Grey images are
    repeated into three channels. An alpha channel is composited over white — a drawing is
    ink on paper, and the colour under fully transparent pixels is often arbitrary (black),
    which would otherwise show up as dark blotches in the texture. 16-bit images become 8-bit
    by ``round(v · 255 / 65535)``. A JPEG's EXIF orientation is applied, as cameras write it;
    other formats are taken as stored. A multi-page TIFF gives its first page.

    Raises
    ------
    MissingInputError
        If ``path`` does not exist.
    KabukiInputError
        If the file cannot be read, is empty, is not an image OpenCV can decode, or has a
        pixel type other than 8- or 16-bit integers.
    """
    path, data = read_input_bytes(path, "image")
    # Only IMREAD_UNCHANGED keeps an alpha channel, and only the other flags apply the EXIF
    # orientation; JPEG has no alpha, so it can take the orienting read.
    if data.startswith(_JPEG_MAGIC):
        flags = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR
    else:
        flags = cv2.IMREAD_UNCHANGED
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except cv2.error:
        img = None
    if img is None:
        raise KabukiInputError(f"{path}: not an image OpenCV can read (PNG, JPEG, TIFF, ...)")
    if img.size == 0:
        raise KabukiInputError(f"{path}: the image is empty (shape {img.shape})")
    return _to_rgb8(img, path)


def _to_rgb8(img: np.ndarray, path: Path) -> np.ndarray:
    if img.dtype == np.uint8:
        top = 255
    elif img.dtype == np.uint16:
        top = 65535
    else:
        raise KabukiInputError(
            f"{path}: unsupported pixel type {img.dtype}; expected 8- or 16-bit integers"
        )
    if img.ndim == 2:
        img = img[:, :, None]
    channels = img.shape[2]
    alpha = None
    if channels in (1, 2):
        colour = np.repeat(img[:, :, :1], 3, axis=2)
        alpha = img[:, :, 1] if channels == 2 else None
    elif channels in (3, 4):
        colour = img[:, :, 2::-1]  # OpenCV's BGR(A) → RGB
        alpha = img[:, :, 3] if channels == 4 else None
    else:
        raise KabukiInputError(f"{path}: unsupported image with {channels} channels")
    if alpha is None and top == 255:
        return np.ascontiguousarray(colour)
    # float32 is ample: a 16-bit value's distance from a rounding boundary of the 8-bit scale
    # is at least 0.5/257 ≈ 2e-3, far above float32 round-off on values ≤ 255.
    value = colour.astype(np.float32) / top
    if alpha is not None:
        a = alpha[:, :, None].astype(np.float32) / top
        value = value * a + (1.0 - a)
    return np.rint(value * 255.0).astype(np.uint8)


def write_image(path: str | os.PathLike[str], image: UInt8[np.ndarray, "h w c"]) -> Path:
    """Write an ``(h, w, 3)`` RGB or ``(h, w, 4)`` RGBA uint8 image as PNG, atomically.

    Raises
    ------
    ValueError
        If ``image`` is not uint8 or not ``(h, w, 3)`` / ``(h, w, 4)`` with ``h, w > 0``.
    KabukiInputError
        If ``path`` does not end in ``.png``, is a directory, or its directory is missing.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"image must be uint8, not {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"image must have shape (h, w, 3) or (h, w, 4), not {arr.shape}")
    if Path(path).suffix.lower() != ".png":
        raise KabukiInputError(f"{path}: images are written as PNG; the name must end in .png")
    code = cv2.COLOR_RGB2BGR if arr.shape[2] == 3 else cv2.COLOR_RGBA2BGRA
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(arr), code))
    if not ok:
        raise RuntimeError(f"{path}: OpenCV could not encode the image as PNG")
    return atomic_write_bytes(path, buf.tobytes())
