"""JSON output with NumPy values converted and NaN refused."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_write_text

__all__ = ["to_jsonable", "write_json"]


def _key_path(where: str, key: str) -> str:
    return f"{where}.{key}" if key.isidentifier() else f"{where}[{key!r}]"


def _finite(value: float, where: str) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{where} is {value}; JSON has no NaN or infinity")
    return value


def to_jsonable(obj: Any, where: str = "$") -> Any:
    """Plain Python data (dict, list, str, int, float, bool, None) for ``obj``.

    NumPy (and other ``__array__``) arrays become nested lists, NumPy scalars Python numbers,
    tuples lists and paths strings. ``where`` is the key path used in error messages
    (``$.pose["scale"]``, ``$.residuals[3]``).

    Raises
    ------
    ValueError
        For a NaN or infinite number, naming its key path: JSON cannot represent it, and a
        reader that accepts it silently would carry the failure further.
    TypeError
        For a non-string dictionary key or a value of a type JSON cannot hold.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _finite(float(obj), where)
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise TypeError(f"{where}: dictionary keys must be strings, not {key!r}")
            out[key] = to_jsonable(value, _key_path(where, key))
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"{where}: cannot write an array of dtype {arr.dtype} to JSON")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            index = np.argwhere(~np.isfinite(arr))[0]
            bad = "".join(f"[{i}]" for i in index)
            _finite(float(arr[tuple(index)]), where + bad)
        return arr.tolist()
    raise TypeError(f"{where}: cannot write a {type(obj).__name__} to JSON")


def write_json(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2) -> Path:
    """Write ``obj`` as UTF-8 JSON to ``path`` atomically (see `to_jsonable` for conversions).

    Nothing is written if the conversion fails.

    Raises
    ------
    ValueError
        If ``obj`` holds a NaN or infinity (the message names its key path).
    TypeError
        If ``obj`` holds something JSON cannot represent.
    """
    text = json.dumps(to_jsonable(obj), indent=indent, ensure_ascii=False, allow_nan=False)
    return atomic_write_text(path, text + "\n")
