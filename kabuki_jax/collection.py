"""A directory of drawings in, one output directory per drawing out: ``kabuki-jax fit-batch``.

``DIR`` holds ``NAME.json`` (or ``NAME.pts``) points files, each with an optional image
``NAME.png|.jpg|.jpeg|.tif|.tiff`` beside it. Every drawing gets ``OUT/NAME/`` with the files
``kabuki-jax fit`` writes (only the geometry without an image or with ``--no-texture``), and
``OUT/summary.json`` lists every drawing with its status.

- Each drawing's directory is written under a hidden name and renamed into place when
  complete, so ``OUT/NAME/`` is either whole or absent; a rerun skips the drawings whose
  directory exists.
- ``summary.json`` is rewritten atomically after every chunk.
- On SIGINT the run finishes the drawing it is writing, writes the summary and stops (exit
  status 130).
- ``--shard I/N`` keeps the drawings whose name hashes to ``I`` modulo ``N`` (a stable split:
  adding files never moves a drawing to another shard); each shard writes
  ``summary-I-of-N.json`` and ``merge_summaries`` joins them into ``summary.json``.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import sys
import zlib
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

from .io import KabukiInputError, write_json

__all__ = [
    "EXIT_FAILURES",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "IMAGE_SUFFIXES",
    "POINTS_SUFFIXES",
    "Drawing",
    "default_workers",
    "discover",
    "fit_collection",
    "merge_summaries",
    "parse_shard",
    "shard_of",
    "synthetic_collection",
]

POINTS_SUFFIXES = (".json", ".pts")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
SUMMARY_FORMAT = 1
EXIT_OK = 0  # every drawing succeeded
EXIT_FAILURES = 1  # the run completed, but some drawings failed (see the summary)
EXIT_INTERRUPTED = 130  # stopped by SIGINT; rerun to continue
_PARTIAL = ".kabuki-partial-"
_SHARD_SUMMARY = re.compile(r"^summary-(\d+)-of-(\d+)\.json$")
_MESSAGE_LIMIT = 300


class Drawing(NamedTuple):
    """One drawing of a collection: its name, points file and image (or ``None``)."""

    name: str
    points: Path
    image: Path | None


def _short(text: object) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= _MESSAGE_LIMIT else text[: _MESSAGE_LIMIT - 1] + "…"


def discover(directory: str | os.PathLike[str]) -> tuple[list[Drawing], dict[str, str]]:
    """The drawings of ``directory`` sorted by name, and the names that are ambiguous.

    A name with two points files (``a.json`` and ``a.pts``) cannot be fitted: it is returned
    in the second mapping with the reason, and never guessed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise KabukiInputError(f"{directory}: not a directory of points files")
    files = sorted(p for p in directory.iterdir() if not p.name.startswith("."))
    by_lower = {p.name.lower(): p for p in files if p.is_file()}
    points: dict[str, list[Path]] = {}
    for p in files:
        if p.is_file() and p.suffix.lower() in POINTS_SUFFIXES:
            points.setdefault(p.stem, []).append(p)
    drawings, ambiguous = [], {}
    for name in sorted(points):
        found = points[name]
        if len(found) > 1:
            ambiguous[name] = (
                f"{directory / name}: {len(found)} points files "
                f"({', '.join(p.name for p in found)}); keep one"
            )
            continue
        image = next(
            (
                by_lower[(name + s).lower()]
                for s in IMAGE_SUFFIXES
                if (name + s).lower() in by_lower
            ),
            None,
        )
        drawings.append(Drawing(name, found[0], image))
    return drawings, ambiguous


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` → ``(I, N)`` with ``0 ≤ I < N``."""
    match = re.fullmatch(r"\s*(\d{1,6})\s*/\s*(\d{1,6})\s*", text or "")
    if not match:
        raise KabukiInputError(f"--shard {text[:40]!r}: expected I/N, e.g. 0/4")
    i, n = int(match[1]), int(match[2])
    if not (n >= 1 and 0 <= i < n):
        raise KabukiInputError(f"--shard {text}: I should lie in [0, N) and N be ≥ 1")
    return i, n


def shard_of(name: str, n: int) -> int:
    """The shard of a drawing: CRC-32 of its name modulo ``n`` (stable across machines)."""
    return zlib.crc32(name.encode("utf-8", "surrogateescape")) % n


def summary_name(shard: tuple[int, int]) -> str:
    i, n = shard
    return "summary.json" if n == 1 else f"summary-{i}-of-{n}.json"


def _entry_from_fit_json(out: Path, drawing: Drawing | None) -> dict[str, Any]:
    """A summary entry rebuilt from a finished drawing's ``fit.json``."""
    try:
        data = json.loads((out / "fit.json").read_text(encoding="utf-8"))
        return _entry(data, drawing, out.name)
    except (OSError, ValueError, KeyError, TypeError):
        return {"status": "successful", "message": "", "output": out.name}


def _entry(summary: dict[str, Any] | None, drawing: Drawing | None, output: str | None, **kw):
    entry: dict[str, Any] = {
        "status": "successful",
        "message": "",
        "points": None if drawing is None else str(drawing.points),
        "image": None if drawing is None or drawing.image is None else str(drawing.image),
        "output": output,
    }
    if summary is not None:
        pose = summary["pose"]
        entry.update(
            status=summary.get("status", "successful"),
            message=summary.get("message", ""),
            pose={k: pose[k] for k in ("yaw_deg", "pitch_deg", "roll_deg", "scale_px_per_unit")},
            registration_rms_px=pose["registration_rms_px"],
            registration_error_px=summary["registration_error_px"],
            max_fit_error_px=max(summary["fit_error_px"].values()),
            warnings=summary.get("warnings", []),
        )
    entry.update(kw)
    return entry


class _Interrupt:
    """Turns SIGINT into a flag that the run checks between drawings."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self):
        def handler(signum, frame):
            if self.requested:  # a second Ctrl-C: the user insists
                raise KeyboardInterrupt
            self.requested = True

        try:
            self._previous = signal.signal(signal.SIGINT, handler)
        except ValueError:  # not the main thread: no handler, Ctrl-C behaves as usual
            self._previous = None
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


def _write_summary(path: Path, source: Path, shard, drawings: dict, selected: int) -> None:
    counts: dict[str, int] = {}
    for entry in drawings.values():
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    write_json(
        path,
        {
            "format": SUMMARY_FORMAT,
            "source": str(source),
            "shard": list(shard),
            "selected": selected,
            "complete": len(drawings) >= selected,
            "counts": dict(sorted(counts.items())),
            "drawings": dict(sorted(drawings.items())),
        },
    )


def _load_summary(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        drawings = data["drawings"]
        return drawings if isinstance(drawings, dict) else {}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _export_atomically(fit, out: Path, name: str, geometry_only: bool, overwrite: bool) -> None:
    """Write ``out/name/`` under a hidden name and rename it into place when complete."""
    from .export import export_fit

    staging = out / f"{_PARTIAL}{name}-{secrets.token_hex(4)}"
    try:
        export_fit(fit, staging, geometry_only=geometry_only)
        target = out / name
        if target.exists() and overwrite:
            old = out / f"{_PARTIAL}old-{name}-{secrets.token_hex(4)}"
            os.replace(target, old)
            os.replace(staging, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(staging, target)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def default_workers() -> int:
    """Threads that read, bake and write (``fit-batch --workers``): the usable cores."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _load(d: Drawing, texture: bool):
    """One drawing's image (or ``None``) and points, or the one-line reason they are refused."""
    from .io import read_image, read_points

    try:
        image = read_image(d.image) if (texture and d.image is not None) else None
        size = None if image is None else (image.shape[1], image.shape[0])
        return image, read_points(d.points, image_size=size)
    except KabukiInputError as err:
        return _short(err)


def _finish(item, d: Drawing, out: Path, texture, overwrite: bool) -> dict[str, Any]:
    """Bake one fitted drawing's texture and write its directory; its summary entry."""
    from .pipeline import bake_texture

    if item.fit is None or not item.ok:
        summary = None if item.fit is None else item.fit.summary()
        return _entry(summary, d, None, status=item.status, message=_short(item.message))
    fit = bake_texture(item.fit, texture, None, lambda _msg: None)
    try:
        _export_atomically(fit, out, d.name, fit.texture is None, overwrite)
    except (OSError, ValueError) as err:
        message = _short(f"{out / d.name}: {err}")
        return _entry(fit.summary(), d, None, status="export_failed", message=message)
    return _entry(fit.summary(), d, d.name)


def fit_collection(
    directory: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    settings: dict[str, Any],
    chunk: int = 64,
    shard: tuple[int, int] = (0, 1),
    texture: bool = True,
    overwrite: bool = False,
    progress_bar: Callable[..., Any] | None = None,
    log: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> tuple[int, dict[str, int]]:
    """Fit every drawing of ``directory`` (of this shard) into ``out``; see the module notes.

    ``settings`` holds the ``registration``, ``deformation`` and ``texture`` settings of
    :func:`~kabuki_jax.fit_drawing`. ``workers`` threads (default :func:`default_workers`)
    read the drawings and bake and write each fitted one while the next chunk's geometry is
    computed. Returns the exit status (``EXIT_OK``, ``EXIT_FAILURES``
    or ``EXIT_INTERRUPTED``) and the counts of each status.
    """
    from .batch import iter_fit_drawings
    from .pipeline import DEFAULT, check_settings

    say = log or (lambda _m: None)
    source, out = Path(directory), Path(out)
    found, ambiguous = discover(source)
    i, n = shard
    found = [d for d in found if shard_of(d.name, n) == i]
    ambiguous = {k: v for k, v in ambiguous.items() if shard_of(k, n) == i}
    if out.exists() and not out.is_dir():
        raise KabukiInputError(f"{out}: output path exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f"{_PARTIAL}*"):  # left by a process killed outright
        shutil.rmtree(stale, ignore_errors=True)
    summary_path = out / summary_name(shard)
    previous = _load_summary(summary_path)
    selected = len(found) + len(ambiguous)
    entries: dict[str, Any] = {
        k: _entry(None, None, None, status="invalid_input", message=v) for k, v in ambiguous.items()
    }
    todo: list = []
    for d in found:
        if (out / d.name / "fit.json").is_file() and not overwrite:
            entries[d.name] = previous.get(d.name) or _entry_from_fit_json(out / d.name, d)
        else:
            todo.append(d)
    say(
        f"{len(found) + len(ambiguous)} drawing(s) in {source}"
        + (f" (shard {i}/{n})" if n > 1 else "")
        + f"; {len(found) - len(todo)} done already, {len(todo)} to fit"
    )
    _write_summary(summary_path, source, shard, entries, selected)
    bar = progress_bar(total=len(todo)) if progress_bar is not None else None
    registration, deformation, texture_settings = check_settings(
        settings.get("registration", DEFAULT),
        settings.get("deformation", DEFAULT),
        settings.get("texture", DEFAULT) if texture else None,
    )
    # The geometry runs here; the workers bake the texture.
    geometry = {
        **settings,
        "registration": registration,
        "deformation": deformation,
        "texture": None,
    }
    workers = default_workers() if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise KabukiInputError(f"`workers` should be an int ≥ 1, not {workers!r}")
    interrupted = False
    # Reading, baking and writing run in `workers` threads (OpenCV, NumPy and the PNG encoders
    # release the GIL), beside the compiled geometry of the next chunk in this thread.
    # Results are recorded in order; at most two chunks of drawings wait to be written.
    pending: deque = deque()

    def record(waiting: int) -> None:
        """Record the written drawings in order, until at most ``waiting`` are outstanding."""
        while pending and (len(pending) > waiting or pending[0][1].done()):
            d, future = pending.popleft()
            entries[d.name] = future.result()
            if bar is not None:
                bar.update(1)

    with _Interrupt() as stop, ThreadPoolExecutor(workers, "kabuki-fit-batch") as pool:
        for start in range(0, len(todo), chunk):
            if stop.requested:
                interrupted = True
                break
            part = todo[start : start + chunk]
            images, points, ready = [], [], []
            for d, loaded in zip(part, pool.map(lambda d: _load(d, texture), part), strict=True):
                if isinstance(loaded, str):
                    entries[d.name] = _entry(None, d, None, status="invalid_input", message=loaded)
                    if bar is not None:
                        bar.update(1)
                    continue
                images.append(loaded[0])
                points.append(loaded[1])
                ready.append(d)
            items = iter_fit_drawings(images, points, chunk=chunk, **geometry) if ready else ()
            for d, item in zip(ready, items, strict=True):
                if stop.requested:  # what is fitted but not yet written is refitted on a rerun
                    break
                pending.append((d, pool.submit(_finish, item, d, out, texture_settings, overwrite)))
                record(2 * chunk)
            record(chunk)  # the next chunk's geometry runs while these are written
            _write_summary(summary_path, source, shard, entries, selected)
        record(0)
        interrupted = interrupted or stop.requested
    if bar is not None:
        bar.close()
    _write_summary(summary_path, source, shard, entries, selected)
    counts: dict[str, int] = {}
    for entry in entries.values():
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    if interrupted:
        return EXIT_INTERRUPTED, counts
    failed = sum(v for k, v in counts.items() if k != "successful")
    return (EXIT_FAILURES if failed else EXIT_OK), counts


def merge_summaries(
    out: str | os.PathLike[str], files: Sequence[str | os.PathLike[str]] = ()
) -> tuple[int, dict[str, Any]]:
    """Join the shards' ``summary-I-of-N.json`` of ``out`` into ``out/summary.json``.

    ``files`` (default: every ``summary-*-of-*.json`` in ``out``) must all come from one split
    (the same ``N`` and source). Returns the exit status — ``EXIT_OK`` when every shard is
    present and complete and every drawing succeeded, else ``EXIT_FAILURES`` — and the merged
    summary.
    """
    out = Path(out)
    if not out.is_dir():
        raise KabukiInputError(f"{out}: not an output directory of kabuki-jax fit-batch")
    paths = [Path(f) for f in files] or sorted(
        p for p in out.iterdir() if _SHARD_SUMMARY.match(p.name)
    )
    if not paths:
        raise KabukiInputError(f"{out}: no summary-I-of-N.json files to merge")
    drawings: dict[str, Any] = {}
    shards: dict[int, bool] = {}
    split = source = None
    for path in paths:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            i, n = (int(a) for a in data["shard"])
            part, complete = data["drawings"], bool(data["complete"])
            if not isinstance(part, dict):
                raise TypeError
        except (OSError, ValueError, KeyError, TypeError):
            raise KabukiInputError(f"{path}: not a kabuki-jax fit-batch summary") from None
        if split is not None and (n != split or data.get("source") != source):
            raise KabukiInputError(
                f"{path}: shard {i}/{n} of {data.get('source')} does not belong with "
                f"the shards of {source} split {split} ways"
            )
        split, source = n, data.get("source")
        if i in shards:
            raise KabukiInputError(f"{path}: shard {i}/{n} is given twice")
        shards[i] = complete
        clash = sorted(set(part) & set(drawings))
        if clash:
            raise KabukiInputError(f"{path}: drawing {clash[0]!r} is in two shards")
        drawings.update(part)
    missing = [i for i in range(split) if i not in shards]
    merged: dict[str, Any] = {
        "format": SUMMARY_FORMAT,
        "source": source,
        "shards": split,
        "missing_shards": missing,
        "incomplete_shards": sorted(i for i, c in shards.items() if not c),
        "complete": not missing and all(shards.values()),
    }
    counts: dict[str, int] = {}
    for entry in drawings.values():
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    merged["counts"] = dict(sorted(counts.items()))
    merged["drawings"] = dict(sorted(drawings.items()))
    write_json(out / "summary.json", merged)
    ok = merged["complete"] and set(counts) <= {"successful"}
    return (EXIT_OK if ok else EXIT_FAILURES), merged


def progress_bar(quiet: bool) -> Callable[..., Any] | None:
    """A tqdm bar factory on stderr (drawings per second), or ``None`` when quiet."""
    if quiet:
        return None
    from tqdm import tqdm

    return lambda total: tqdm(
        total=total,
        unit="drawing",
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.1,
        mininterval=0.5,
    )


class SyntheticDrawing(NamedTuple):
    """One drawing of :func:`synthetic_collection`: its points and the truth behind them."""

    points: Any  # FeaturePoints
    yaw_pitch_roll: Any  # (3,) the true angles, degrees (kabuki_jax.camera convention)
    t: Any  # (2,) where the model origin lands, pixels
    scale: float  # pixels per metre (orthographic camera)
    vertices: Any  # (V, 3) the true face, model space

    def pose(self):
        """The true :class:`~kabuki_jax.camera.Pose`."""
        from .camera import Pose

        return Pose.from_yaw_pitch_roll(*self.yaw_pitch_roll, t=self.t, scale=self.scale)


def synthetic_collection(
    n: int,
    *,
    seed: int = 0,
    max_yaw: float = 60.0,
    noise_px: float = 0.5,
    drop: float = 0.1,
    extra: int = 30,
    shape_scale: float = 0.6,
    head=None,
) -> list[SyntheticDrawing]:
    """``n`` synthetic drawings with known answers, for tests, benchmarks and notebooks.

    Each is the head morphed by random identity shape targets (weights ``±shape_scale``),
    posed at a random yaw (``±max_yaw``), pitch (±10°) and roll (±8°) in the orthographic
    camera, with the feature points that face the camera plus ``extra`` random face vertices
    (``ExtraPoint``), a random fraction ``drop`` of all of them missing, and Gaussian pixel
    noise of ``noise_px``. NumPy only: thousands of drawings take seconds.

    ``head`` defaults to the MakeHuman head, whose identity shape targets make the faces (the
    ICT head has none); its ``ExtraPoint`` vertices are that head's, so fit the drawings
    with it (``fit_drawings(..., head=load_head("makehuman"))``).
    """
    import numpy as np

    from .camera import _angles_to_matrix
    from .face import load_head
    from .io import ExtraPoint, FeaturePoints
    from .render import vertex_normals

    head = load_head("makehuman") if head is None else head
    if not head.shape_targets:
        raise ValueError(f"`head` {head.name!r} has no identity shape targets to draw faces from")
    rng = np.random.default_rng(seed)
    names = np.asarray(head.fdp_names)
    fdp_vidx = np.asarray([head.fdp[k] for k in names])
    positions = np.asarray(head.vertices, np.float64)
    # One name per position (11.4 and 11.5 share a vertex on a bald head): a points file with
    # two names at one pixel is refused as doubled.
    _, one = np.unique(positions[fdp_vidx], axis=0, return_index=True)
    one = np.sort(one)
    names, fdp_vidx = names[one], fdp_vidx[one]
    # Extra points on face vertices of their own position (a UV seam splits one point into
    # copies, and two names on one position must agree), none at an FDP.
    _, first = np.unique(positions, axis=0, return_index=True)
    taken = {tuple(p) for p in positions[fdp_vidx]}
    face = np.asarray(
        [
            v
            for v in np.intersect1d(np.flatnonzero(np.asarray(head.regions["face_part"])), first)
            if tuple(positions[v]) not in taken
        ]
    )
    normals = np.asarray(vertex_normals(np.asarray(head.vertices, np.float64), head.faces))
    targets = sorted(head.shape_targets)
    out = []
    for _ in range(n):
        draw = rng.uniform(-1, 1, len(targets))
        weights = {k: shape_scale * w for k, w in zip(targets, draw, strict=True) if abs(w) > 0.5}
        vertices = np.asarray(head.morph(weights), np.float64)
        angles = np.array(
            [rng.uniform(-max_yaw, max_yaw), rng.uniform(-10, 10), rng.uniform(-8, 8)]
        )
        rotation = _angles_to_matrix(np.radians(angles), xp=np)
        t = np.array([rng.uniform(400, 624), rng.uniform(450, 574)])
        scale = 3000.0
        extra_v = rng.choice(face, size=min(extra, len(face)), replace=False)
        vidx = np.concatenate([fdp_vidx, extra_v])
        facing = (normals[vidx] @ rotation.T)[:, 2] > 0.15
        keep = facing & (rng.uniform(size=len(vidx)) >= drop)
        cam = vertices[vidx] @ rotation.T
        xy = t + scale * np.stack([cam[:, 0], -cam[:, 1]], axis=1)
        # Noise per vertex: names on one vertex (11.4 and 11.5 on a bald head) stay together.
        xy = xy + rng.normal(0.0, noise_px, (len(positions), 2))[vidx]
        n_fdp = len(names)
        fdp_keep = keep[:n_fdp]
        extras = tuple(
            ExtraPoint(f"v{v}", int(v), (float(x), float(y)))
            for v, (x, y), k in zip(extra_v, xy[n_fdp:], keep[n_fdp:], strict=True)
            if k
        )
        points = FeaturePoints(tuple(names[fdp_keep]), xy[:n_fdp][fdp_keep], extra=extras)
        out.append(SyntheticDrawing(points, angles, t, scale, vertices))
    return out
