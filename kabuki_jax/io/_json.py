"""JSON in and out: a bounded reader for users' files, and output with NumPy values converted."""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_write_text
from ._errors import KabukiInputError, quoted
from ._limits import MAX_JSON_CONTAINERS, MAX_JSON_DEPTH, MAX_NUMBER_LENGTH

#: What `json.loads` can return: any JSON value, an object being only one of them.
JsonValue = Mapping[str, Any] | Sequence[Any] | str | float | bool | None

__all__ = ["decode_text", "parse_json", "to_jsonable", "write_json"]


def decode_text(source: object, data: bytes) -> str:
    """``data`` as UTF-8 text (a leading byte-order mark is dropped)."""
    try:
        # utf-8-sig: some editors start a UTF-8 file with a byte-order mark.
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise KabukiInputError(
            f"{source}: not UTF-8 text (undecodable byte at offset {err.start})"
        ) from None


class _Refused(Exception):
    def __init__(self, message: str):
        self.message = message


def _int(token: str) -> int:
    # Python refuses int() of more than 4300 digits with a plain ValueError, and a float()
    # of an int past 1.8e308 overflows; a bounded token length rules out both.
    if len(token) > MAX_NUMBER_LENGTH:
        raise _Refused(_long_number(token))
    return int(token)


def _float(token: str) -> float:
    if len(token) > MAX_NUMBER_LENGTH:
        raise _Refused(_long_number(token))
    return float(token)


def _long_number(token: str) -> str:
    return (
        f"a number of {len(token)} characters ({quoted(token, 20)}); at most "
        f"{MAX_NUMBER_LENGTH} are read"
    )


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json.loads silently keeps the last of two equal keys; a points file with "3.12" twice
    # is a mistake the user must hear about.
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Refused(f"the key {quoted(key)} appears twice in one JSON object")
        out[key] = value
    return out


# What is left of a string once its escapes are gone: a quote, anything but a quote, and the
# closing quote (absent when the file ends inside the string). Linear: nothing backtracks.
_STRING = re.compile(rb'"[^"]*"?')
_DEPTH_CHUNK = 2**18


def _structure(data: bytes) -> tuple[int, int]:
    r"""The deepest nesting of ``[`` and ``{`` outside strings, and their number, in O(n).

    Python's JSON decoder recurses once per level and fails with ``RecursionError`` near a
    thousand levels, and a file of ``[]`` pairs holds a list for every two bytes. Counting
    first refuses such files before the decoder sees them. Every ``\`` pair goes first and
    then every ``"``, left to right, as a JSON string reads them; what remains of a quote then
    delimits a string. Up to the first syntax error this agrees with the decoder, and the
    decoder goes no further, so it never nests deeper, or builds more, than counted.
    """
    if data.count(b"[") + data.count(b"{") <= MAX_JSON_DEPTH:
        return 0, 0  # too few brackets to matter: the common small file costs nothing
    bare = _STRING.sub(b"", data.replace(b"\\\\", b"").replace(b'\\"', b""))
    arr = np.frombuffer(bare, np.uint8)
    depth = deepest = 0
    for start in range(0, arr.size, _DEPTH_CHUNK):
        a = arr[start : start + _DEPTH_CHUNK]
        opens = (a == ord("[")).astype(np.int32) + (a == ord("{"))
        step = opens - (a == ord("]")) - (a == ord("}"))
        run = np.cumsum(step, dtype=np.int64) + depth
        deepest, depth = max(deepest, int(run.max())), int(run[-1])
    return deepest, bare.count(b"[") + bare.count(b"{")


def parse_json(source: object, data: bytes) -> JsonValue:
    """Parse a user's JSON file with bounded time, memory and recursion.

    Beyond `json.loads`: the text must be UTF-8, nesting is at most ``MAX_JSON_DEPTH``, there
    are at most ``MAX_JSON_CONTAINERS`` arrays and objects, numbers are at most
    ``MAX_NUMBER_LENGTH`` characters, and no object repeats a key. (The
    file's size is bounded by its reader.) Every failure is a one-line `KabukiInputError`
    naming ``source``.
    """
    text = decode_text(source, data)
    depth, containers = _structure(data)
    if depth > MAX_JSON_DEPTH:
        raise KabukiInputError(
            f"{source}: JSON nested {depth} levels deep; at most {MAX_JSON_DEPTH} are read"
        )
    if containers > MAX_JSON_CONTAINERS:
        raise KabukiInputError(
            f"{source}: JSON with {containers:,} arrays and objects; a points file needs at "
            f"most {MAX_JSON_CONTAINERS:,}"
        )
    try:
        return json.loads(text, object_pairs_hook=_unique_keys, parse_int=_int, parse_float=_float)
    except json.JSONDecodeError as err:
        raise KabukiInputError(
            f"{source}: invalid JSON at line {err.lineno}, column {err.colno}: {err.msg}"
        ) from None
    except _Refused as err:
        raise KabukiInputError(f"{source}: {err.message}") from None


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
