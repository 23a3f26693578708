"""Errors for bad user input, and the one place that reads a user's file."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["KabukiInputError", "MissingInputError", "OutputExistsError", "read_input_bytes"]


class KabukiInputError(ValueError):
    """A file or value passed by the user is wrong; the message says which and why.

    The message is one line that starts with the offending file (or argument), so that a
    command-line front end can print it as it is and exit non-zero.
    """


class MissingInputError(KabukiInputError, FileNotFoundError):
    """An input file does not exist (also a ``FileNotFoundError``)."""


class OutputExistsError(KabukiInputError, FileExistsError):
    """An output file exists already and overwriting was not asked for."""


def read_input_bytes(path: str | os.PathLike[str], what: str) -> tuple[Path, bytes]:
    """Read a user's input file whole, turning OS errors into one-line input errors.

    ``what`` names the kind of file ("points file", "image") for the message.
    """
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"{path}: {what} not found")
    if path.is_dir():
        raise KabukiInputError(f"{path}: {what} is a directory, not a file")
    try:
        data = path.read_bytes()
    except OSError as err:
        # PermissionError and friends: the strerror is the part a user can act on.
        raise KabukiInputError(
            f"{path}: cannot read {what}: {err.strerror or type(err).__name__}"
        ) from err
    if not data:
        raise KabukiInputError(f"{path}: {what} is empty (0 bytes)")
    return path, data
