"""Image input and output through OpenCV, always as 8-bit RGB (or RGBA) arrays.

Reading is bounded: the header is read first (with Pillow, which decodes nothing to find the
size), and an image of more pixels than the limit is refused before OpenCV allocates them.
"""

from __future__ import annotations

import contextlib
import io
import operator
import os
import re
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from jaxtyping import UInt8
from PIL import Image, TiffImagePlugin

from ._atomic import atomic_write_bytes
from ._errors import KabukiInputError, quoted, read_input_bytes
from ._limits import MAX_IMAGE_PIXELS, MAX_PIXELS_CEILING, image_file_byte_limit

__all__ = ["check_max_pixels", "read_image", "write_image"]

_JPEG_MAGIC = b"\xff\xd8\xff"
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")

# Values converted at a time from 16 bits or with alpha: the float32 temporaries of one block
# stay below 8 MiB however large the image.
_BLOCK_VALUES = 2**20

# Pillow keeps its own bomb limit in a module global; it is lifted, under this lock, only while
# the header of an image past it is read.
_PILLOW_LIMIT = threading.Lock()


def check_max_pixels(max_pixels: object) -> int:
    """``max_pixels`` as an int in ``[1, MAX_PIXELS_CEILING]``, or a ``ValueError``."""
    if isinstance(max_pixels, (bool, np.bool_)):
        raise ValueError(f"max_pixels must be an integer, not {max_pixels!r}")
    try:
        value = operator.index(max_pixels)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(
            f"max_pixels must be an integer, not {type(max_pixels).__name__}"
        ) from None
    if not 1 <= value <= MAX_PIXELS_CEILING:
        raise ValueError(
            f"max_pixels must lie in [1, {MAX_PIXELS_CEILING:,}] (OpenCV's own limit), "
            f"not {value:,}"
        )
    return value


def read_image(
    path: str | os.PathLike[str], *, max_pixels: int = MAX_IMAGE_PIXELS
) -> UInt8[np.ndarray, "h w 3"]:
    """Read a drawing as an ``(h, w, 3)`` uint8 RGB array.

    Any format OpenCV decodes is accepted (PNG, JPEG, TIFF, BMP, WebP, ...). Grey images are
    repeated into three channels. An alpha channel is composited over white — a drawing is
    ink on paper, and the colour under fully transparent pixels is often arbitrary (black),
    which would otherwise show up as dark blotches in the texture. 16-bit images become 8-bit
    by ``round(v · 255 / 65535)``. A JPEG's EXIF orientation is applied, as cameras write it;
    other formats are taken as stored. A multi-page TIFF gives its first page.

    Resources are bounded by ``max_pixels``: the size is read from the header first, and an
    image of more pixels is refused before it is decoded (a small file can declare a huge
    image). A file larger than ``8 · max_pixels`` bytes + 16 MiB (an uncompressed 16-bit RGBA
    image and its metadata) is refused before it is read whole. Reading then peaks at about
    6 bytes a pixel above the file's own size for 8-bit RGB, and at most 16 (16-bit RGBA).

    Parameters
    ----------
    path
        The image file.
    max_pixels
        The most pixels (width × height) accepted; default ``MAX_IMAGE_PIXELS`` (8192²), at
        most ``MAX_PIXELS_CEILING`` (2³⁰, OpenCV's own limit). The command line's
        ``--max-pixels`` sets it.

    Raises
    ------
    MissingInputError
        If ``path`` does not exist.
    KabukiInputError
        If the file cannot be read, is empty or too large, has more pixels than
        ``max_pixels``, is not an image that Pillow can identify and OpenCV decode, or has a
        pixel type other than 8- or 16-bit integers.
    ValueError
        If ``max_pixels`` is not an integer in ``[1, MAX_PIXELS_CEILING]``.
    """
    max_pixels = check_max_pixels(max_pixels)
    path, data = read_input_bytes(path, "image", max_bytes=image_file_byte_limit(max_pixels))
    width, height = _declared_size(data, path)
    if width * height > max_pixels:
        raise _too_many_pixels(path, f"is {width}×{height} = {width * height:,} pixels", max_pixels)
    # Only IMREAD_UNCHANGED keeps an alpha channel, and only the other flags apply the EXIF
    # orientation; JPEG has no alpha, so it can take the orienting read.
    if data.startswith(_JPEG_MAGIC):
        flags = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR
    else:
        flags = cv2.IMREAD_UNCHANGED
    with _native_stderr() as said:
        try:
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
        except cv2.error:
            img = None
    del data
    if img is None:
        cause = _last_complaint(said)
        raise KabukiInputError(
            f"{path}: the {width}×{height} image cannot be decoded (truncated or corrupt, or "
            f"a variant OpenCV does not read){f': {quoted(cause)}' if cause else ''}"
        )
    if img.size == 0:
        raise KabukiInputError(f"{path}: the image is empty (shape {img.shape})")
    if img.shape[0] * img.shape[1] > max_pixels:  # the decoder disagreed with the header
        raise _too_many_pixels(path, f"decodes to {img.shape[1]}×{img.shape[0]} pixels", max_pixels)
    return _to_rgb8(img, path)


class _NativeStderr:
    """Catch what C libraries write to file descriptor 2 while decoding.

    libpng, libtiff and OpenCV's logger print their complaints about a corrupt file straight
    to the process's stderr, past Python; a one-line error (and a notebook's output) would
    get their lines too. While any decode runs, descriptor 2 points to a temporary file
    instead, and each decode reads back what was written during it, so the caller may quote
    the cause. Decodes in several threads share one redirection (the first sets it up, the
    last takes it down), since descriptor 2 belongs to the whole process; a line written by
    another thread meanwhile lands there too.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._users = 0
        self._saved = -1
        self._sink: Any = None

    @contextlib.contextmanager
    def __call__(self) -> Iterator[list[str]]:
        said: list[str] = []
        start = self._enter()
        try:
            yield said
        finally:
            said.extend(self._leave(start))

    def _enter(self) -> int | None:
        with self._lock:
            if self._users == 0:
                if not hasattr(os, "pread"):  # reading back needs pread (not on Windows)
                    return None
                try:
                    sys.stderr.flush()
                    saved = os.dup(2)
                except (AttributeError, OSError, ValueError):  # no usable descriptor 2
                    return None
                self._sink = tempfile.TemporaryFile()
                os.dup2(self._sink.fileno(), 2)
                self._saved = saved
            self._users += 1
            return os.lseek(self._sink.fileno(), 0, os.SEEK_END)

    def _leave(self, start: int | None) -> list[str]:
        if start is None:
            return []
        with self._lock:
            end = os.lseek(self._sink.fileno(), 0, os.SEEK_END)
            text = os.pread(self._sink.fileno(), min(end - start, _MAX_COMPLAINT_BYTES), start)
            self._users -= 1
            if self._users == 0:
                os.dup2(self._saved, 2)
                os.close(self._saved)
                self._sink.close()
                self._sink = None
        return [line for line in text.decode("utf-8", "replace").splitlines() if line.strip()]


_native_stderr = _NativeStderr()
_MAX_COMPLAINT_BYTES = 2**16
# OpenCV's log prefix, "[ERROR:0@0.054] global grfmt_tiff.cpp:117 ", says nothing to a user.
_LOG_PREFIX = re.compile(r"^\[\s*\w+:\d+@[\d.]+\]\s+(global\s+)?\S+:\d+\s+")


def _last_complaint(said: list[str]) -> str:
    """The last line a decoding library wrote, unless it is about OpenCV's own internals."""
    lines = [_LOG_PREFIX.sub("", line).strip() for line in said]
    return next((line for line in reversed(lines) if "OpenCV(" not in line), "")


def _too_many_pixels(path: Path, what: str, max_pixels: int) -> KabukiInputError:
    return KabukiInputError(
        f"{path}: the image {what}, more than the limit of {max_pixels:,}; pass "
        "--max-pixels (read_image(max_pixels=...)) to raise it"
    )


def _open_header(data: bytes) -> tuple[int, int]:
    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size
    except Image.UnidentifiedImageError:
        if data[:4] not in _TIFF_MAGIC:
            raise
    # Pillow opens no TIFF of a pixel type it has no mode for (float RGB, say), though OpenCV
    # decodes some; the size is in the first directory all the same.
    fp = io.BytesIO(data)
    bigtiff = data[2:4] in (b"+\x00", b"\x00+")
    ifd = TiffImagePlugin.ImageFileDirectory_v2(fp.read(16 if bigtiff else 8))
    fp.seek(ifd.next)
    ifd.load(fp)
    return int(ifd[256]), int(ifd[257])  # ImageWidth, ImageLength


def _declared_size(data: bytes, path: Path) -> tuple[int, int]:
    """(width, height) from the image's header, without decoding its pixels."""
    try:
        with warnings.catch_warnings():
            # Pillow warns past its own limit (ours decides, and the message says so) and about
            # odd metadata; neither may add lines to a one-line error.
            warnings.simplefilter("ignore")
            try:
                width, height = _open_header(data)
            except Image.DecompressionBombError:
                # Past twice its limit Pillow will not even open the file. Nothing is decoded
                # here, so its limit is lifted for this one header read (under a lock, and
                # restored at once) to learn the size that the message reports.
                with _PILLOW_LIMIT:
                    saved, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
                    try:
                        width, height = _open_header(data)
                    finally:
                        Image.MAX_IMAGE_PIXELS = saved
    except MemoryError:
        raise
    except Exception:
        # Pillow raises what its parsers meet (UnidentifiedImageError, SyntaxError, struct
        # errors, ValueError, EOFError, ...) for a header it cannot make sense of; whatever the
        # cause, the file is not an image this reader can size before decoding.
        raise KabukiInputError(
            f"{path}: not an image that can be read (PNG, JPEG, TIFF, BMP, WebP, ...): its "
            "header is not recognised"
        ) from None
    if width <= 0 or height <= 0:
        raise KabukiInputError(f"{path}: the image is empty ({width}×{height} pixels)")
    return width, height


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
    out = np.empty(colour.shape, np.uint8)
    rows = max(1, _BLOCK_VALUES // (colour.shape[1] * 3))
    for r in range(0, colour.shape[0], rows):
        block = slice(r, r + rows)
        # float32 is ample: a 16-bit value's distance from a rounding boundary of the 8-bit
        # scale is at least 0.5/257 ≈ 2e-3, far above float32 round-off on values ≤ 255.
        # In place, so that a block's temporaries are its value array and two alpha planes.
        value = colour[block].astype(np.float32)
        value /= top
        if alpha is not None:
            a = alpha[block, :, None].astype(np.float32)
            a /= top
            value *= a
            value += 1.0 - a
        value *= 255.0
        out[block] = np.rint(value, out=value)
    return out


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
