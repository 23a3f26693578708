"""Animation sequences and their files: MPEG-4 ``.fap``, a small JSON form, ARKit CSV.

* ``.fap`` (ISO/IEC 14496-2 FAP ASCII layout, as the reference decoders read it): a header
  line ``<version> <name> <fps> <frames>``, then per frame a *mask line* of 68 zeros and
  ones (which FAPs the frame sets) and a *value line* ``<frame number> <value> …`` with one
  value per set FAP, in FAP order. A FAP a frame does not set keeps its last value (zero
  before it is first set). Lines starting with ``#`` are comments. The high-level FAPs 1–2
  (viseme, expression) carry several values each and are not supported: their mask bits
  must be 0.
* JSON (``.json``)::

      {"format": "kabuki-jax-faps", "fps": 25,
       "frames": [{"3": 0}, {"3": 240, "31": 60, "open_jaw": 260}, ...]}

  one object per frame, FAP number (or standard name) → value in FAPU; absent FAPs are 0.
* ARKit CSV (``.csv``): one row per frame, a header of column names as face-capture apps
  write them (Live Link Face: ``Timecode, BlendShapeCount, EyeBlinkLeft, …, HeadYaw,
  HeadPitch, HeadRoll, LeftEyeYaw, …``). Blend-shape columns are matched to the face's blend
  shapes in any spelling (``EyeBlinkLeft`` = ``eyeBlink_L``); ``HeadYaw/HeadPitch/HeadRoll``
  turn the head, read as radians in the MPEG-4 directions (yaw towards the subject's left,
  pitch down, roll towards the right; negate a column for a capture app that differs); time,
  count and eye-angle columns are read past (the eye-look blend shapes already turn the
  eyes).

Every reader raises :class:`~kabuki_jax.io.KabukiInputError` with one line naming the file
and the line for an empty file, a wrong column count, a number that is not finite, or an
unknown FAP or blend-shape name.
"""

from __future__ import annotations

import csv
import dataclasses
import io as _io
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from jaxtyping import Float

from ..io import KabukiInputError
from ..io._errors import read_input_bytes
from ._faps import FAP_TABLE, N_FAPS, fap_number
from ._names import canonical_name

__all__ = [
    "FapSequence",
    "WeightSequence",
    "read_arkit_csv",
    "read_fap",
    "read_fap_json",
    "read_sequence",
    "write_fap",
]

# Columns of face-capture CSVs that are not blend shapes.
_TIME_COLUMNS = {"timecode", "time", "timestamp", "frame", "blendshapecount"}
_EYE_COLUMNS = {
    canonical_name(f"{s}Eye{a}") for s in ("Left", "Right") for a in ("Yaw", "Pitch", "Roll")
}
_HEAD_COLUMNS = {"headyaw": 0, "headpitch": 1, "headroll": 2}
MAX_FPS = 1000.0


def _check_fps(fps, source: str) -> float:
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise KabukiInputError(f"{source}: fps should be a number, got {fps!r}") from None
    if not (math.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise KabukiInputError(f"{source}: fps should lie in (0, {MAX_FPS:g}], got {fps}")
    return fps


def _finite(values: np.ndarray, source: str, what: str) -> None:
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        raise KabukiInputError(
            f"{source}: {what} {int(bad[0][0]) + 1} has a value that is not finite"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class FapSequence:
    """MPEG-4 FAP values per frame: ``values[t, n - 1]`` is FAP ``n`` in FAPU (AU for angles)."""

    values: Float[np.ndarray, "T 68"]
    fps: float = 25.0
    name: str = "faps"

    def __post_init__(self) -> None:
        v = np.asarray(self.values, np.float64)
        if v.ndim != 2 or v.shape[1] != N_FAPS or v.shape[0] < 1:
            raise KabukiInputError(f"FAP values should have shape (T ≥ 1, {N_FAPS}), got {v.shape}")
        _finite(v, "FAP values", "frame")
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "fps", _check_fps(self.fps, "FAP sequence"))

    @property
    def n_frames(self) -> int:
        return self.values.shape[0]


@dataclasses.dataclass(frozen=True, eq=False)
class WeightSequence:
    """Blend-shape weights per frame (``weights[t, j]`` of ``names[j]``), e.g. an ARKit capture,
    with an optional head rotation per frame (yaw, pitch, roll in radians, the directions of
    :func:`rotation_matrices`)."""

    names: tuple[str, ...]
    weights: Float[np.ndarray, "T B"]
    fps: float = 60.0
    head_rotation: Float[np.ndarray, "T 3"] | None = None

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, np.float64)
        names = tuple(str(n) for n in self.names)
        if w.ndim != 2 or w.shape[1] != len(names) or w.shape[0] < 1:
            raise KabukiInputError(
                f"weights should have shape (T ≥ 1, {len(names)}) for {len(names)} names, "
                f"got {w.shape}"
            )
        _finite(w, "blend-shape weights", "frame")
        hr = np.zeros((w.shape[0], 3)) if self.head_rotation is None else self.head_rotation
        hr = np.asarray(hr, np.float64)
        if hr.shape != (w.shape[0], 3):
            raise KabukiInputError(
                f"head_rotation should have shape {(w.shape[0], 3)}, got {hr.shape}"
            )
        _finite(hr, "head rotation", "frame")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "head_rotation", hr)
        object.__setattr__(self, "fps", _check_fps(self.fps, "weight sequence"))

    @property
    def n_frames(self) -> int:
        return self.weights.shape[0]

    def check_names(self, known: Iterable[str], source: str = "weights") -> None:
        """Raise for a name that is none of ``known`` (in any spelling)."""
        table = {canonical_name(k) for k in known}
        for name in self.names:
            if canonical_name(name) not in table:
                raise KabukiInputError(
                    f"{source}: unknown blend-shape name {name!r}; the face has "
                    f"{', '.join(sorted(known))}"
                )


def _text(path) -> tuple[Path, str]:
    path, data = read_input_bytes(path, "animation file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise KabukiInputError(f"{path}: not a UTF-8 text file") from None
    if not text.strip():
        raise KabukiInputError(f"{path}: animation file has no content")
    return path, text


def _number(token: str, where: str) -> float:
    try:
        x = float(token)
    except ValueError:
        raise KabukiInputError(f"{where}: {token!r} is not a number") from None
    if not math.isfinite(x):
        raise KabukiInputError(f"{where}: value {token!r} is not finite")
    return x


def read_fap(path: str | Path) -> FapSequence:
    """Read an MPEG-4 ASCII ``.fap`` file (layout in the module docstring)."""
    path, text = _text(path)
    lines = [
        (k + 1, ln.split())
        for k, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    (hline, header), body = lines[0], lines[1:]
    if len(header) != 4:
        raise KabukiInputError(
            f"{path}:{hline}: header should be '<version> <name> <fps> <frames>', "
            f"got {len(header)} fields"
        )
    fps = _check_fps(_number(header[2], f"{path}:{hline}"), f"{path}:{hline}")
    n_frames = _number(header[3], f"{path}:{hline}")
    if n_frames != int(n_frames) or n_frames < 1:
        raise KabukiInputError(
            f"{path}:{hline}: the frame count should be an integer ≥ 1, got {header[3]}"
        )
    n_frames = int(n_frames)
    if len(body) != 2 * n_frames:
        raise KabukiInputError(
            f"{path}: the header announces {n_frames} frames (a mask and a value line each, "
            f"{2 * n_frames} lines) but {len(body)} lines follow"
        )
    values = np.zeros((n_frames, N_FAPS))
    current = np.zeros(N_FAPS)
    for t in range(n_frames):
        (mline, mask), (vline, vals) = body[2 * t], body[2 * t + 1]
        if len(mask) != N_FAPS:
            raise KabukiInputError(
                f"{path}:{mline}: a mask line has {N_FAPS} columns (one per FAP), "
                f"this one has {len(mask)}"
            )
        if any(m not in ("0", "1") for m in mask):
            raise KabukiInputError(f"{path}:{mline}: mask entries should be 0 or 1")
        on = [i for i, m in enumerate(mask) if m == "1"]
        if on and on[0] < 2:
            raise KabukiInputError(
                f"{path}:{mline}: the high-level FAPs 1–2 (viseme, expression) are not supported; "
                "set their mask bits to 0"
            )
        if len(vals) != len(on) + 1:
            raise KabukiInputError(
                f"{path}:{vline}: expected the frame number and {len(on)} values (the mask sets "
                f"{len(on)} FAPs), got {len(vals)} columns"
            )
        where = f"{path}:{vline}"
        _number(vals[0], where)
        for i, tok in zip(on, vals[1:], strict=True):
            current[i] = _number(tok, where)
        values[t] = current
    return FapSequence(values, fps=fps, name=header[1])


def write_fap(path: str | Path, seq: FapSequence) -> Path:
    """Write a FAP sequence as an ASCII ``.fap`` file (every frame sets the FAPs in use)."""
    from ..io import atomic_write_text

    used = np.flatnonzero(np.any(seq.values != 0, axis=0))
    used = used[used >= 2]
    mask = ["1" if i in set(used.tolist()) else "0" for i in range(N_FAPS)]
    out = [f"2.1 {seq.name} {seq.fps:g} {seq.n_frames}"]
    for t, row in enumerate(seq.values):
        out.append(" ".join(mask))
        out.append(" ".join([str(t), *(f"{row[i]:.6g}" for i in used)]))
    return atomic_write_text(path, "\n".join(out) + "\n")


def read_fap_json(path: str | Path) -> FapSequence:
    """Read the JSON FAP form (see the module docstring)."""
    path, text = _text(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise KabukiInputError(f"{path}: invalid JSON at line {e.lineno}: {e.msg}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise KabukiInputError(f'{path}: expected an object with a "frames" list')
    frames = doc["frames"]
    if not frames:
        raise KabukiInputError(f'{path}: "frames" is empty')
    fps = _check_fps(doc.get("fps", 25), f"{path}: fps")
    values = np.zeros((len(frames), N_FAPS))
    for t, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise KabukiInputError(f"{path}: frame {t} should be an object FAP → value")
        for key, v in frame.items():
            try:
                n = fap_number(key)
            except ValueError as e:
                raise KabukiInputError(f"{path}: frame {t}: {e}") from None
            if FAP_TABLE[n].number <= 2:
                raise KabukiInputError(
                    f"{path}: frame {t}: FAP {n} ({FAP_TABLE[n].name}) is not supported"
                )
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise KabukiInputError(
                    f"{path}: frame {t}: FAP {key} should be a finite number, got {v!r}"
                )
            values[t, n - 1] = float(v)
    return FapSequence(values, fps=fps, name=Path(path).stem)


def read_arkit_csv(
    path: str | Path, known: Sequence[str] | None = None, fps: float = 60.0
) -> WeightSequence:
    """Read an ARKit-style blend-shape CSV (see the module docstring).

    ``known``: the face's blend-shape names; a column that is none of them (nor a time, count,
    head or eye-angle column) raises. ``fps``: the capture rate (Live Link Face records 60).
    """
    path, text = _text(path)
    rows = [r for r in csv.reader(_io.StringIO(text)) if any(c.strip() for c in r)]
    header = [c.strip() for c in rows[0]]
    body = rows[1:]
    if not body:
        raise KabukiInputError(f"{path}: the CSV has a header but no frames")
    known_c = None if known is None else {canonical_name(k) for k in known}
    blend_cols, names, head_cols = [], [], {}
    for j, name in enumerate(header):
        c = canonical_name(name)
        if c in _TIME_COLUMNS or c in _EYE_COLUMNS:
            continue
        if c in _HEAD_COLUMNS:
            head_cols[_HEAD_COLUMNS[c]] = j
            continue
        if not name:
            raise KabukiInputError(f"{path}:1: column {j + 1} has no name")
        if known_c is not None and c not in known_c:
            raise KabukiInputError(
                f"{path}:1: unknown blend-shape name {name!r} (column {j + 1}); the face has "
                f"{', '.join(sorted(known))}"
            )
        blend_cols.append(j)
        names.append(name)
    if not names:
        raise KabukiInputError(f"{path}:1: no blend-shape columns in the header")
    weights = np.zeros((len(body), len(names)))
    head = np.zeros((len(body), 3))
    for t, row in enumerate(body):
        line = t + 2
        if len(row) != len(header):
            raise KabukiInputError(
                f"{path}:{line}: {len(row)} columns, but the header has {len(header)}"
            )
        for k, j in enumerate(blend_cols):
            weights[t, k] = _number(row[j].strip(), f"{path}:{line}")
        for axis, j in head_cols.items():
            head[t, axis] = _number(row[j].strip(), f"{path}:{line}")
    return WeightSequence(tuple(names), weights, fps=fps, head_rotation=head)


def read_sequence(
    path: str | Path, known: Sequence[str] | None = None, fps: float | None = None
) -> FapSequence | WeightSequence:
    """Read any sequence file by its suffix: ``.fap``, ``.json`` (FAPs) or ``.csv`` (weights).

    ``fps`` overrides the file's own rate (a CSV has none; 60 is assumed without it).
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".fap":
        seq = read_fap(path)
    elif suffix == ".json":
        seq = read_fap_json(path)
    elif suffix == ".csv":
        seq = read_arkit_csv(path, known, fps=60.0 if fps is None else fps)
    else:
        raise KabukiInputError(f"{path}: unknown sequence type {suffix!r}; use .fap, .json or .csv")
    if fps is not None:
        seq = dataclasses.replace(seq, fps=_check_fps(fps, f"{path}: --fps"))
    return seq
