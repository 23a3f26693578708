"""Boundary checks shared by the renderer's entry points.

Every check raises a ``ValueError`` whose message names the offending argument, so that a
caller deep inside a pipeline sees which input was wrong rather than a NumPy broadcast error.
"""

from __future__ import annotations

import numpy as np


def as_float_array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (``None`` = any length)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`{name}` should be a numeric array, got {type(value).__name__}") from err
    if arr.ndim != len(shape) or any(
        s is not None and n != s for n, s in zip(arr.shape, shape, strict=True)
    ):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"`{name}` should have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` contains NaN or infinite values")
    return arr


def as_vertices(vertices) -> np.ndarray:
    """Vertices (V, 3) as float64; at least one vertex."""
    verts = as_float_array("vertices", vertices, (None, 3))
    if verts.shape[0] == 0:
        raise ValueError("`vertices` is empty; a mesh needs at least one vertex")
    return verts


def as_faces(faces, n_vertices: int) -> np.ndarray:
    """Faces (F, 3) as int64, every index in ``[0, n_vertices)``."""
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"`faces` should have shape (F, 3), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"`faces` should hold integer vertex indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    if arr.size and (arr.min() < 0 or arr.max() >= n_vertices):
        raise ValueError(
            f"`faces` indexes vertices in [{arr.min()}, {arr.max()}] but there are only "
            f"{n_vertices} vertices"
        )
    return arr


def as_rgb01(name: str, value) -> np.ndarray:
    """An RGB colour (3,) given as floats in [0, 1] or as uint8, returned as floats in [0, 1]."""
    arr = np.asarray(value)
    if arr.shape != (3,):
        raise ValueError(f"`{name}` should be an RGB triple, got shape {arr.shape}")
    return colors_to_unit(name, arr)


def colors_to_unit(name: str, arr: np.ndarray) -> np.ndarray:
    """Colours as float64 in [0, 1]: uint8 is divided by 255, floats must already be in range."""
    if arr.dtype == np.uint8:
        return arr.astype(np.float64) / 255.0
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"`{name}` should be float in [0, 1] or uint8, got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)) or out.min(initial=0.0) < 0.0 or out.max(initial=0.0) > 1.0:
        raise ValueError(f"`{name}` should lie in [0, 1] (or be uint8 in [0, 255])")
    return out
