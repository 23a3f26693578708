"""Errors for bad user input, the one place that reads a user's file, and quoting in messages."""

from __future__ import annotations

import os
import reprlib
import stat
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "QUOTE_LIMIT",
    "KabukiInputError",
    "MissingInputError",
    "OutputExistsError",
    "quoted",
    "read_input_bytes",
]

QUOTE_LIMIT = 80
"""The most characters of a user's text (a key, a name, a line) that a message quotes."""


class KabukiInputError(ValueError):
    """A file or value passed by the user is wrong; the message says which and why.

    The message is one line that starts with the offending file (or argument), so that a
    command-line front end can print it as it is and exit non-zero.
    """


class MissingInputError(KabukiInputError, FileNotFoundError):
    """An input file does not exist (also a ``FileNotFoundError``)."""


class OutputExistsError(KabukiInputError, FileExistsError):
    """An output file exists already and overwriting was not asked for."""


def quoted(value: object, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)`` for a message, cut to about ``limit`` characters with an ellipsis.

    A user's text can be any length (a 1 MB key, a whole line of a file); a message quotes
    enough of it to be recognised and stays one short line. Strings are cut before quoting,
    so the result is still a quoted string (``'abc…'``); other values are cut after ``repr``.
    """
    if isinstance(value, str):
        text = repr(value[: limit + 1])
        if len(value) <= limit and len(text) <= limit + 2:
            return text
        # Escapes make repr longer than the text (\U0001f3ad is ten characters for one).
        keep = limit - 1
        while keep and len(repr(value[:keep])) > limit + 1:
            keep = keep * 3 // 4
        return repr(value[:keep] + "…")
    # Never build the whole repr of a huge number or container only to cut it (and str() of
    # an int past 4300 digits raises).
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 4 * limit:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    if isinstance(value, (list, tuple, dict)) and len(value) > limit:
        return f"a {type(value).__name__} of {len(value)} items"
    text = _SHORT_REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


# Nested values print a few items per level, a few levels deep; reprlib cuts the rest ("...").
_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxlist, _SHORT_REPR.maxtuple = 3, 6, 6
_SHORT_REPR.maxdict, _SHORT_REPR.maxstring, _SHORT_REPR.maxlong = 4, 40, 40
_SHORT_REPR.maxother = 80


def read_input_bytes(
    path: str | os.PathLike[str], what: str, *, max_bytes: int | None = None
) -> tuple[Path, bytes]:
    """Read a user's input file whole, turning OS errors into one-line input errors.

    ``what`` names the kind of file ("points file", "image") for the message. With
    ``max_bytes``, a larger file is refused unread, and a pipe or device is read no further
    than one byte past the limit, so neither a huge file nor an endless one is read whole.
    """
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"{path}: {what} not found")
    if path.is_dir():
        raise KabukiInputError(f"{path}: {what} is a directory, not a file")
    try:
        with path.open("rb") as f:
            data = f.read() if max_bytes is None else _read_at_most(f, path, what, max_bytes)
    except OSError as err:
        # PermissionError and friends: the strerror is the part a user can act on.
        raise KabukiInputError(
            f"{path}: cannot read {what}: {err.strerror or type(err).__name__}"
        ) from err
    if not data:
        raise KabukiInputError(f"{path}: {what} is empty (0 bytes)")
    return path, data


def _read_at_most(f: BinaryIO, path: Path, what: str, max_bytes: int) -> bytes:
    info = os.fstat(f.fileno())
    if stat.S_ISREG(info.st_mode):
        # read(n) allocates n bytes up front, so n is the file's size, not the limit.
        if info.st_size > max_bytes:
            raise _too_large(path, what, max_bytes)
        data = f.read(info.st_size + 1)
        if len(data) > info.st_size:
            raise KabukiInputError(f"{path}: {what} grew while it was read")
        return data
    # A pipe or a device has no size: read it in pieces up to one byte past the limit.
    chunks, total = [], 0
    while total <= max_bytes:
        chunk = f.read(min(2**20, max_bytes + 1 - total))
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
    if total > max_bytes:
        raise _too_large(path, what, max_bytes)
    return b"".join(chunks)


def _too_large(path: Path, what: str, max_bytes: int) -> KabukiInputError:
    return KabukiInputError(
        f"{path}: {what} is larger than the limit of {_bytes(max_bytes)}; refused unread"
    )


def _bytes(n: int) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n} bytes"
