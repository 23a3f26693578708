"""Atomic PNG output."""

from __future__ import annotations

import os
import pathlib
import tempfile

import cv2
import numpy as np
from jaxtyping import UInt8

__all__ = ["save_png"]


def save_png(path: str | os.PathLike, image: UInt8[np.ndarray, "h w 3"]) -> pathlib.Path:
    """Write an RGB (h, w, 3) or grey (h, w) uint8 image as PNG, atomically.

    The image is encoded in memory and written to a temporary file in the target directory,
    which then replaces ``path`` in one ``os.replace``: readers never see a half-written file
    and a failure leaves any previous file untouched.

    Returns
    -------
    pathlib.Path
        The path written.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"`image` should have dtype uint8, got {arr.dtype}")
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or 0 in arr.shape:
        raise ValueError(f"`image` should have shape (h, w, 3) or (h, w), got {arr.shape}")
    target = pathlib.Path(path)
    if target.suffix.lower() != ".png":
        raise ValueError(f"`path` should end in .png, got {str(path)!r}")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"`path` directory does not exist: {target.parent}")
    # OpenCV stores channels as BGR.
    data = arr if arr.ndim == 2 else np.ascontiguousarray(arr[..., ::-1])
    ok, buf = cv2.imencode(".png", data)
    if not ok:
        raise ValueError(f"OpenCV could not encode `image` of shape {arr.shape} as PNG")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            # mkstemp makes the file private; a PNG is shared like any other output.
            os.fchmod(fh.fileno(), 0o644)
            fh.write(buf.tobytes())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    return target
