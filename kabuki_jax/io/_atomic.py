"""Atomic file output: a file is either fully written or not there at all.

Every writer puts its bytes into a temporary file in the target's own directory (so that the
final ``os.replace`` is a rename within one file system, which POSIX makes atomic) and renames
it over the target only once the data are flushed to disk. A run that writes several files
stages them all in a hidden directory inside the output directory and moves them into place
only after the last one is written, so a failed run leaves the output directory as it was.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from ._errors import KabukiInputError, OutputExistsError

__all__ = [
    "StagedOutputs",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "prepare_output_dir",
    "staged_outputs",
]

_STAGING_PREFIX = ".kabuki-staging-"


def _temporary_sibling(path: Path) -> Path:
    # Hidden, unique, and keeping the suffix: writers such as trimesh pick the format from it.
    return path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")


def _check_target(path: Path) -> None:
    if path.is_dir():
        raise KabukiInputError(f"{path}: is a directory; cannot write a file there")
    if not path.parent.is_dir():
        raise KabukiInputError(f"{path}: the directory {path.parent} does not exist")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    # Makes the rename itself durable. Not every platform or file system lets a directory be
    # opened or synced; the data are safe either way, only the rename may be lost on power cut.
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _replace(tmp: Path, path: Path) -> None:
    """Rename ``tmp`` over ``path``, keeping the permissions of a file that is replaced."""
    with contextlib.suppress(FileNotFoundError):
        # A private file replaced by a new one should stay private.
        os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
    os.replace(tmp, path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    The bytes go to a hidden temporary file next to ``path``, are flushed with ``fsync``, and
    the file is renamed over ``path``. On any error the temporary file is removed and an
    existing ``path`` is left untouched. New files get the usual permissions (0o666 less the
    umask); a replaced file keeps its own.

    Raises
    ------
    KabukiInputError
        If ``path`` is a directory or its directory does not exist.
    """
    path = Path(path)
    view = memoryview(data)  # TypeError for non-bytes before anything touches the disk
    _check_target(path)
    tmp = _temporary_sibling(path)
    # os.open with 0o666 lets the kernel apply the umask, unlike tempfile's private 0o600.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(view)
            f.flush()
            os.fsync(f.fileno())
        _replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see `atomic_write_bytes`); no newline translation."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, not {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` for a writer that wants a file name.

    On leaving the block without an exception the temporary file is synced and renamed over
    ``path``; on an exception it is removed and ``path`` is left untouched. The temporary name
    keeps the suffix of ``path`` so that format-by-extension writers work::

        with atomic_path(out / "face.glb") as tmp:
            mesh.export(tmp)

    Raises
    ------
    KabukiInputError
        If ``path`` is a directory or its directory does not exist.
    FileNotFoundError
        If the block finished without creating the temporary file.
    """
    path = Path(path)
    _check_target(path)
    tmp = _temporary_sibling(path)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(
                f"{path}: nothing was written to the temporary file {tmp.name} given for it"
            )
        _fsync_file(tmp)
        _replace(tmp, path)
    finally:
        # After a successful rename the temporary name no longer exists.
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)


def _output_names(files: Sequence[str]) -> tuple[str, ...]:
    if isinstance(files, str):
        raise TypeError("files must be a sequence of file names, not a single string")
    names = tuple(files)
    seps = {os.sep, os.altsep} - {None}
    for name in names:
        if (
            not isinstance(name, str)
            or name in ("", ".", "..")
            or any(s in name for s in seps)
            or name.startswith(_STAGING_PREFIX)
        ):
            raise ValueError(f"output file name {name!r} must be a plain file name (no directory)")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"output file name {name!r} is listed twice")
        seen.add(name)
    return names


def _clashes(out: Path, names: tuple[str, ...], overwrite: bool) -> None:
    present = [n for n in names if os.path.lexists(out / n)]
    for name in present:
        if (out / name).is_dir():
            raise KabukiInputError(f"{out / name}: is a directory; cannot write the output {name}")
    if present and not overwrite:
        raise OutputExistsError(
            f"{out}: output file{'s' if len(present) > 1 else ''} {', '.join(present)} "
            f"{'exist' if len(present) > 1 else 'exists'} already; pass --overwrite "
            "(overwrite=True) to replace them"
        )


def prepare_output_dir(
    out: str | os.PathLike[str], files: Sequence[str], *, overwrite: bool = False
) -> Path:
    """Check that the output files ``files`` may be written into ``out`` and create ``out``.

    Nothing is created or changed when a check fails.

    Parameters
    ----------
    out
        The output directory; created with its parents if missing.
    files
        Plain file names (no directories) of every file the run will write.
    overwrite
        Whether existing files of those names may be replaced.

    Raises
    ------
    OutputExistsError
        If one of ``files`` exists in ``out`` and ``overwrite`` is false (all are named).
    KabukiInputError
        If ``out`` (or a parent) is a file, an output name is taken by a directory, or the
        directory cannot be created.
    ValueError
        If ``files`` holds a name that is not a plain file name, or a name twice.
    """
    out = Path(out)
    names = _output_names(files)
    if out.is_dir():
        _clashes(out, names, overwrite)
        return out
    if os.path.lexists(out):
        raise KabukiInputError(f"{out}: output path exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise KabukiInputError(
            f"{out}: cannot create the output directory: {err.strerror or err}"
        ) from err
    return out


class StagedOutputs:
    """Where each declared output file is written while a staged run is in progress.

    Created by `staged_outputs`; ``path(name)`` is the staging location of the output ``name``.
    """

    def __init__(self, out: Path, staging: Path, names: tuple[str, ...]):
        self.out = out
        self.staging = staging
        self.names = names

    def path(self, name: str) -> Path:
        """The staging path to write the output ``name`` to (one of the declared names)."""
        if name not in self.names:
            raise ValueError(f"{name!r} is not a declared output; declared are {self.names}")
        return self.staging / name

    def __repr__(self) -> str:
        return f"StagedOutputs(out={str(self.out)!r}, names={self.names!r})"


def _commit(out: Path, staging: Path, names: tuple[str, ...], overwrite: bool) -> None:
    produced = {p.name for p in staging.iterdir()}
    missing = [n for n in names if not (staging / n).is_file()]
    unexpected = sorted(produced - set(names))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"declared but not written: {', '.join(missing)}")
        if unexpected:
            parts.append(f"written but not declared: {', '.join(unexpected)}")
        raise RuntimeError(f"{out}: staged outputs do not match ({'; '.join(parts)})")
    # Checked again because another process may have created files while this run worked.
    _clashes(out, names, overwrite)
    for name in names:
        _fsync_file(staging / name)
    for name in names:
        _replace(staging / name, out / name)
    _fsync_dir(out)


@contextlib.contextmanager
def staged_outputs(
    out: str | os.PathLike[str], files: Sequence[str], *, overwrite: bool = False
) -> Iterator[StagedOutputs]:
    """Write a run's outputs so that a failure leaves ``out`` as it was.

    Checks and creates ``out`` with `prepare_output_dir`, then yields a `StagedOutputs` whose
    ``path(name)`` points into a hidden staging directory inside ``out``. When the block ends
    without an exception, every declared file must have been written (and nothing else); each
    is then renamed into ``out``. On an exception nothing in ``out`` changes, and directories
    created for it are removed again if they are still empty. The staging
    directory is removed either way (a process killed outright can leave a
    ``.kabuki-staging-*`` directory behind, which is safe to delete)::

        with staged_outputs(out, ["face.glb", "fit.json"], overwrite=args.overwrite) as st:
            with atomic_path(st.path("face.glb")) as tmp:
                mesh.export(tmp)
            write_json(st.path("fit.json"), summary)

    Each rename is atomic; the set of renames is not, but it runs only after all the work has
    succeeded and every target was checked, so it fails only on an operating-system fault.

    Raises
    ------
    OutputExistsError, KabukiInputError, ValueError
        As `prepare_output_dir`, before the block runs.
    RuntimeError
        If, at the end of the block, a declared file is missing or an undeclared one is present.
    """
    created = _absent_dirs(Path(out))
    out = prepare_output_dir(out, files, overwrite=overwrite)
    names = _output_names(files)
    try:
        staging = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=out))
    except OSError as err:
        _remove_empty(created)
        raise KabukiInputError(
            f"{out}: cannot write into the output directory: {err.strerror or err}"
        ) from err
    done = False
    try:
        yield StagedOutputs(out, staging, names)
        _commit(out, staging, names, overwrite)
        done = True
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if not done:
            _remove_empty(created)


def _absent_dirs(out: Path) -> list[Path]:
    """``out`` and those of its parents that do not exist yet, deepest first."""
    absent = []
    while not os.path.lexists(out) and out.parent != out:
        absent.append(out)
        out = out.parent
    return absent


def _remove_empty(dirs: list[Path]) -> None:
    # A failed run takes back the directories it created, as long as nobody else wrote there.
    for d in dirs:
        try:
            os.rmdir(d)
        except OSError:
            return
