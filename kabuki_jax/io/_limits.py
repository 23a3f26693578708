"""The documented limits on what a user's file may hold (README, "Limits").

Each limit keeps the memory and time that reading one file costs bounded, whatever the file
says; none of them is reached by a real drawing or its points. The reader refuses input past a
limit with a `KabukiInputError` before doing the work the input asks for.
"""

from __future__ import annotations

__all__ = [
    "COLLINEAR_RTOL",
    "MAX_COORDINATE",
    "MAX_IMAGE_PIXELS",
    "MAX_JSON_CONTAINERS",
    "MAX_JSON_DEPTH",
    "MAX_NAME_LENGTH",
    "MAX_NUMBER_LENGTH",
    "MAX_OUTLINE_POINTS",
    "MAX_PIXELS_CEILING",
    "MAX_POINTS",
    "MAX_POINTS_FILE_BYTES",
    "MAX_VERTEX_INDEX",
    "image_file_byte_limit",
]

MAX_POINTS_FILE_BYTES = 2 * 2**20
"""A points file larger than this (2 MiB) is refused before it is read whole."""

MAX_POINTS = 1000
"""The most feature points in one file, MPEG-4 and extra together."""

MAX_OUTLINE_POINTS = 10_000
"""The most vertices of a drawn outline."""

MAX_JSON_DEPTH = 32
"""The deepest nesting of JSON arrays and objects read (a points file needs 4)."""

MAX_JSON_CONTAINERS = 3 * MAX_POINTS + MAX_OUTLINE_POINTS + 16
"""The most JSON arrays and objects in one file (13,016): as many as a file at the point and
outline limits needs. Counted before parsing, it bounds the parse's memory."""

MAX_NUMBER_LENGTH = 100
"""The longest JSON number, in characters (a float64 needs at most 24)."""

MAX_NAME_LENGTH = 100
"""The longest name of an extra point, in characters."""

MAX_COORDINATE = 1e9
"""The largest pixel coordinate magnitude accepted (no image is a billion pixels wide)."""

MAX_VERTEX_INDEX = 2**31 - 1
"""The largest vertex index an extra point may name (it must fit an int32)."""

MAX_IMAGE_PIXELS = 8192 * 8192
"""The default pixel limit of `read_image` (67,108,864: 8192 × 8192); ``max_pixels`` raises it."""

MAX_PIXELS_CEILING = 2**30
"""The highest ``max_pixels`` accepted: OpenCV's own decoder limit."""

COLLINEAR_RTOL = 1e-2
"""Points whose spread across their principal line is at most this fraction of the spread
along it count as collinear (`check_degenerate`; registration uses the same threshold)."""


def image_file_byte_limit(max_pixels: int) -> int:
    """The largest image file read for a pixel limit: 8 bytes a pixel plus 16 MiB.

    Eight bytes a pixel is an uncompressed 16-bit RGBA image, the largest pixel a drawing can
    have; the 16 MiB leave room for metadata (ICC profiles, EXIF, thumbnails).
    """
    return 8 * max_pixels + 16 * 2**20
