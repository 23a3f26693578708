"""Feature-point files: MPEG-4 names → pixel positions in a drawing.

Two formats are read. The project's own JSON::

    {"points": {"3.12": [x, y], ...},
     "extra": [{"name": "mole", "vertex": 1234, "xy": [x, y]}],
     "view": "auto"}

where ``extra`` (optional) pins head-model vertices that have no MPEG-4 name, and ``view``
(optional, default ``"auto"``) is one of ``"auto"``, ``"front"``, ``"left"``, ``"right"``.
And iBUG-68 ``.pts`` files (the 300-W landmark format), mapped to MPEG-4 names through
`kabuki_jax.face.IBUG68_TO_MPEG4`.

Coordinates are image pixels with the origin at the top-left corner, x to the right and y
down, the convention of the whole project. Every check happens here, at the boundary, so the
numeric core can assume clean input; each failure is a `KabukiInputError` whose one-line
message starts with the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Float

from ..face import IBUG68_TO_MPEG4, validate_fdp_name
from ._atomic import atomic_write_text
from ._errors import KabukiInputError, read_input_bytes

__all__ = [
    "VIEWS",
    "ExtraPoint",
    "FeaturePoints",
    "check_degenerate",
    "read_points",
    "write_points",
]

VIEWS: tuple[str, ...] = ("auto", "front", "left", "right")
"""The view hints a points file may give."""

_TOP_KEYS = ("points", "extra", "view")
_EXTRA_KEYS = ("name", "vertex", "xy")

# Pairs that genuinely share a position when the mouth or the eyes are closed (and inner and
# outer lip corners often do), so clicking them on the same pixel is not a mistake.
_MAY_COINCIDE = frozenset(
    frozenset(pair)
    for pair in (
        ("2.2", "2.3"),
        ("2.6", "2.8"),
        ("2.7", "2.9"),
        ("2.4", "8.3"),
        ("2.5", "8.4"),
        ("3.1", "3.3"),
        ("3.2", "3.4"),
        ("3.13", "3.9"),
        ("3.14", "3.10"),
    )
)

# Positions closer than this, relative to the coordinates' magnitude, count as the same:
# far above float64 round-off, far below any click.
_SAME_POSITION_RTOL = 1e-6


def _fail(source: object, message: str) -> KabukiInputError:
    return KabukiInputError(f"{source}: {message}")


def _describe(value: object) -> str:
    """A short phrase for a JSON value in a message: its JSON type and its text."""
    kinds = {dict: "an object", list: "a list", tuple: "a list", str: "a string"}
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return f"the boolean {str(bool(value)).lower()}"
    kind = next((k for t, k in kinds.items() if isinstance(value, t)), type(value).__name__)
    text = repr(value)
    return f"{kind} {text if len(text) <= 40 else text[:37] + '...'}"


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _pair(value: object, where: str, source: object) -> tuple[float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise _fail(source, f"{where} must be a pair of numbers [x, y], not {_describe(value)}")
    for v in value:
        if not _is_number(v):
            raise _fail(
                source, f"{where} must be a pair of numbers [x, y], but holds {_describe(v)}"
            )
    x, y = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise _fail(source, f"{where} has a non-finite coordinate [{x}, {y}]")
    return x, y


@dataclasses.dataclass(frozen=True)
class ExtraPoint:
    """A clicked point pinned to a head-model vertex that has no MPEG-4 name.

    ``vertex`` indexes the head model's vertices; it is checked against the model where the
    model is known, not here.
    """

    name: str
    vertex: int
    xy: tuple[float, float]


@dataclasses.dataclass(frozen=True, eq=False)
class FeaturePoints:
    """Feature points clicked on one drawing.

    Attributes
    ----------
    names
        MPEG-4 FDP names ("3.12"), in the order of the file.
    xy
        ``(n, 2)`` float64 pixel positions of ``names`` (origin top-left, x right, y down);
        read-only.
    extra
        Points pinned to head-model vertices by index (see `ExtraPoint`).
    view
        The view hint: ``"auto"``, ``"front"``, ``"left"`` or ``"right"``.
    source
        The file the points came from (``<dict>`` for points built in code).

    Equality is identity (the array field has no single truth value); compare fields instead.
    The constructor checks structure and names; `from_dict` and `read_points` also check the
    geometry.
    """

    names: tuple[str, ...]
    xy: Float[np.ndarray, "n 2"]
    extra: tuple[ExtraPoint, ...] = ()
    view: str = "auto"
    source: Path = Path("<dict>")

    def __post_init__(self) -> None:
        names = tuple(self.names)
        # A private copy, frozen, so that nobody can change the points behind our back.
        xy = np.array(self.xy, dtype=np.float64)
        if len(names) == 0 and xy.size == 0:
            xy = xy.reshape(0, 2)
        if xy.shape != (len(names), 2):
            raise ValueError(f"xy must have shape ({len(names)}, 2) to match names, not {xy.shape}")
        if not np.isfinite(xy).all():
            raise ValueError("xy must be finite")
        xy.flags.writeable = False
        for name in names:
            validate_fdp_name(name)
        extra = tuple(self.extra)
        if not all(isinstance(e, ExtraPoint) for e in extra):
            raise ValueError("extra must hold ExtraPoint instances")
        every = names + tuple(e.name for e in extra)
        if len(set(every)) != len(every):
            raise ValueError(f"point names must be unique, got {every}")
        if self.view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, not {self.view!r}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "extra", extra)
        object.__setattr__(self, "source", Path(self.source))

    @classmethod
    def from_dict(
        cls,
        d: Mapping[str, Any],
        *,
        source: str | os.PathLike[str] = "<dict>",
        image_size: tuple[int, int] | None = None,
        min_points: int = 4,
    ) -> FeaturePoints:
        """Feature points from the JSON layout (see the module docstring), fully checked.

        Parameters
        ----------
        d
            ``{"points": {name: [x, y]}, "extra": [...], "view": ...}``.
        source
            Where ``d`` came from, for messages.
        image_size
            ``(width, height)`` of the drawing; if given, every point must lie in
            ``[0, width] × [0, height]``.
        min_points
            The fewest points (FDP and extra together) accepted.

        Raises
        ------
        KabukiInputError
            For any problem with ``d``; the message names ``source`` and the offending key.
        """
        source = Path(source)
        if not isinstance(d, Mapping):
            raise _fail(
                source, f'the top level must be an object {{"points": ...}}, not {_describe(d)}'
            )
        unknown = [k for k in d if k not in _TOP_KEYS]
        if unknown:
            raise _fail(
                source,
                f"unknown top-level key {unknown[0]!r}; allowed are "
                + ", ".join(repr(k) for k in _TOP_KEYS),
            )
        if "points" not in d:
            raise _fail(source, "no 'points' object (MPEG-4 name → [x, y])")
        points = d["points"]
        if not isinstance(points, Mapping):
            raise _fail(
                source,
                f"'points' must be an object mapping MPEG-4 names to [x, y], not "
                f"{_describe(points)}",
            )
        names, xy = [], []
        for key, value in points.items():
            try:
                validate_fdp_name(key)
            except ValueError as err:
                raise _fail(source, f"points: {err}") from None
            names.append(key)
            xy.append(_pair(value, f"points[{key!r}]", source))
        extra = _parse_extra(d.get("extra", []), source)
        view = d.get("view", "auto")
        if not isinstance(view, str) or view not in VIEWS:
            raise _fail(
                source,
                "'view' must be one of " + ", ".join(repr(v) for v in VIEWS) + f", not {view!r}",
            )
        return _checked(names, xy, extra, view, source, image_size, min_points)

    def as_dict(self) -> dict[str, Any]:
        """The JSON layout, as plain Python data; `from_dict` reads it back exactly."""
        pairs = zip(self.names, self.xy.tolist(), strict=True)
        return {
            "points": {n: [x, y] for n, (x, y) in pairs},
            "extra": [
                {"name": e.name, "vertex": e.vertex, "xy": [e.xy[0], e.xy[1]]} for e in self.extra
            ],
            "view": self.view,
        }

    def to_json(self, *, indent: int | None = 2) -> str:
        """The points as JSON text (Python's shortest float repr, so reading back is exact)."""
        return json.dumps(self.as_dict(), indent=indent, allow_nan=False) + "\n"

    def subset(self, names: Iterable[str]) -> FeaturePoints:
        """Only the named points (FDP or extra names), in the order given.

        Extras not named are dropped too. The geometry is not checked again.

        Raises
        ------
        ValueError
            If a name is not among the points, or is given twice.
        """
        if isinstance(names, str):
            raise TypeError("names must be an iterable of point names, not a single string")
        wanted = tuple(names)
        index = {n: i for i, n in enumerate(self.names)}
        extras = {e.name: e for e in self.extra}
        missing = [n for n in wanted if n not in index and n not in extras]
        if missing:
            raise ValueError(f"{self.source}: no point named {', '.join(map(repr, missing))}")
        if len(set(wanted)) != len(wanted):
            raise ValueError(f"names must not repeat, got {wanted}")
        kept = [n for n in wanted if n in index]
        return FeaturePoints(
            names=tuple(kept),
            xy=self.xy[[index[n] for n in kept]].reshape(-1, 2),
            extra=tuple(extras[n] for n in wanted if n in extras),
            view=self.view,
            source=self.source,
        )


def _parse_extra(raw: object, source: Path) -> tuple[ExtraPoint, ...]:
    if not isinstance(raw, (list, tuple)):
        raise _fail(source, f"'extra' must be a list of points, not {_describe(raw)}")
    extra = []
    for i, entry in enumerate(raw):
        where = f"extra[{i}]"
        if not isinstance(entry, Mapping):
            raise _fail(
                source,
                f"{where} must be an object with 'name', 'vertex', 'xy', not {_describe(entry)}",
            )
        unknown = [k for k in entry if k not in _EXTRA_KEYS]
        if unknown:
            raise _fail(
                source,
                f"{where} has unknown key {unknown[0]!r}; allowed are 'name', 'vertex', 'xy'",
            )
        absent = [k for k in _EXTRA_KEYS if k not in entry]
        if absent:
            raise _fail(source, f"{where} is missing {', '.join(repr(k) for k in absent)}")
        name, vertex = entry["name"], entry["vertex"]
        if not isinstance(name, str) or not name.strip():
            raise _fail(
                source, f"{where}['name'] must be a non-empty string, not {_describe(name)}"
            )
        try:
            validate_fdp_name(name)
        except ValueError:
            pass
        else:
            raise _fail(
                source, f"{where}['name'] {name!r} is an MPEG-4 point name; put it under 'points'"
            )
        if isinstance(vertex, (bool, np.bool_)) or not isinstance(vertex, (int, np.integer)):
            raise _fail(
                source,
                f"{where}['vertex'] must be a vertex index (an integer), not {_describe(vertex)}",
            )
        if vertex < 0:
            raise _fail(source, f"{where}['vertex'] must be ≥ 0, not {vertex}")
        xy = _pair(entry["xy"], f"{where}['xy']", source)
        extra.append(ExtraPoint(name=name, vertex=int(vertex), xy=xy))
    return tuple(extra)


def _checked(
    names: list[str],
    xy: list[tuple[float, float]],
    extra: tuple[ExtraPoint, ...],
    view: str,
    source: Path,
    image_size: tuple[int, int] | None,
    min_points: int,
) -> FeaturePoints:
    """The checks shared by every format, then the FeaturePoints."""
    every = names + [e.name for e in extra]
    seen: set[str] = set()
    for name in every:
        if name in seen:
            raise _fail(source, f"the point name {name!r} appears twice")
        seen.add(name)
    every_xy = np.array(xy + [e.xy for e in extra], dtype=np.float64).reshape(-1, 2)
    if image_size is not None:
        _check_inside(every_xy, every, image_size, source)
    if isinstance(min_points, bool) or not isinstance(min_points, (int, np.integer)):
        raise TypeError(f"min_points must be an integer, not {type(min_points).__name__}")
    if len(every) < min_points:
        raise _fail(
            source,
            f"has {len(every)} point{'s' if len(every) != 1 else ''}; at least {min_points} "
            "are needed to place the head",
        )
    check_degenerate(every_xy, every, source=source)
    return FeaturePoints(
        names=tuple(names),
        xy=np.array(xy, dtype=np.float64).reshape(-1, 2),
        extra=extra,
        view=view,
        source=source,
    )


def _check_inside(
    xy: np.ndarray, names: list[str], image_size: tuple[int, int], source: Path
) -> None:
    if (
        not isinstance(image_size, (tuple, list))
        or len(image_size) != 2
        or not all(_is_number(s) and float(s).is_integer() and s > 0 for s in image_size)
    ):
        raise ValueError(f"image_size must be (width, height) in pixels, not {image_size!r}")
    w, h = int(image_size[0]), int(image_size[1])
    # The image covers [0, w] × [0, h] whether pixel centres sit at integers or half-integers.
    outside = np.flatnonzero((xy[:, 0] < 0) | (xy[:, 0] > w) | (xy[:, 1] < 0) | (xy[:, 1] > h))
    if outside.size:
        i = outside[0]
        more = f" (and {outside.size - 1} more)" if outside.size > 1 else ""
        raise _fail(
            source,
            f"point {names[i]!r} at ({xy[i, 0]:g}, {xy[i, 1]:g}) lies outside the "
            f"{w}×{h} image{more}",
        )


def check_degenerate(
    xy: Float[np.ndarray, "n 2"],
    names: Iterable[str],
    *,
    rtol: float = 1e-2,
    source: str | os.PathLike[str] | None = None,
) -> None:
    """Refuse point sets that cannot fix a head pose: coincident, collinear or doubled.

    With ``σ₁ ≥ σ₂`` the singular values of the centred coordinates (the spread of the points
    along and across their principal line), the set is

    - coincident if ``σ₁ ≤ 1e-6 · √n · max(1, max|xy|)`` (round-off level),
    - collinear if ``σ₂ ≤ rtol · σ₁`` — the points lie in a band whose width is less than
      ``rtol`` times its length. The ratio does not change when the points are scaled,
      moved or rotated, so the test is the same for a thumbnail and a full-size scan.

    Two different names at the same position (to within the round-off level) are refused too,
    except for pairs that meet when the mouth or the eyes close (inner lip midpoints 2.2/2.3,
    2.6/2.8, 2.7/2.9; inner and outer lip corners 2.4/8.3, 2.5/8.4; eyelid centres 3.1/3.3,
    3.2/3.4, 3.13/3.9, 3.14/3.10).

    Raises
    ------
    KabukiInputError
        Naming ``source`` (if given), what is degenerate, and the points involved.
    ValueError
        If ``xy`` is not ``(n, 2)`` or ``names`` does not have ``n`` entries.
    """
    xy = np.asarray(xy, dtype=np.float64)
    names = tuple(names)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape (n, 2), not {xy.shape}")
    if len(names) != len(xy):
        raise ValueError(f"names has {len(names)} entries but xy has {len(xy)} rows")
    prefix = f"{source}: " if source is not None else ""
    n = len(xy)
    if n == 0:
        raise KabukiInputError(prefix + "no feature points")
    tol = _SAME_POSITION_RTOL * max(1.0, float(np.abs(xy).max()))
    sv = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    s1, s2 = float(sv[0]), float(sv[1]) if len(sv) > 1 else 0.0
    if s1 <= tol * math.sqrt(n):
        raise KabukiInputError(prefix + f"all {n} points coincide at ({xy[0, 0]:g}, {xy[0, 1]:g})")
    dist = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    for i, j in zip(*np.nonzero(np.triu(dist <= tol, k=1)), strict=True):
        if frozenset((names[i], names[j])) not in _MAY_COINCIDE:
            raise KabukiInputError(
                prefix + f"points {names[i]!r} and {names[j]!r} are at the same position "
                f"({xy[i, 0]:g}, {xy[i, 1]:g})"
            )
    if s2 <= rtol * s1:
        raise KabukiInputError(
            prefix + f"all {n} points lie (nearly) on one line: their spread across it is "
            f"{s2 / s1:.2g} of the spread along it (at least {rtol:g} is needed)"
        )


def _read_pts(path: Path, text: str) -> tuple[list[str], list[tuple[float, float]]]:
    """The MPEG-4 points of an iBUG-68 ``.pts`` file."""
    header: dict[str, str] = {}
    rows: list[tuple[float, float]] = []
    state = "header"
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        where = f"line {lineno}"
        if state == "header":
            if line == "{":
                state = "body"
                continue
            key, sep, value = line.partition(":")
            key = key.strip()
            if sep and key in header:
                raise _fail(path, f"{where}: {key!r} is given twice")
            if not sep or key not in ("version", "n_points"):
                raise _fail(
                    path,
                    f"{where}: expected 'version: 1', 'n_points: 68' or the '{{' before the "
                    f"points, got {line[:40]!r}",
                )
            header[key] = value.strip()
        elif state == "body":
            if line == "}":
                state = "done"
                continue
            parts = line.split()
            try:
                if len(parts) != 2:
                    raise ValueError
                x, y = float(parts[0]), float(parts[1])
            except ValueError:
                raise _fail(
                    path, f"{where}: expected two numbers 'x y', got {line[:40]!r}"
                ) from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise _fail(path, f"{where}: non-finite coordinate {line[:40]!r}")
            rows.append((x, y))
        else:
            raise _fail(path, f"{where}: text after the closing '}}': {line[:40]!r}")
    if state != "done":
        missing = "the opening '{'" if state == "header" else "the closing '}'"
        raise _fail(path, f"not an iBUG .pts file: {missing} is missing")
    if header.get("version", "1") != "1":
        raise _fail(path, f"unsupported .pts version {header['version']!r}; expected 1")
    if "n_points" not in header:
        raise _fail(path, "the header has no 'n_points:' line")
    try:
        count = int(header["n_points"])
    except ValueError:
        raise _fail(path, f"n_points must be an integer, not {header['n_points']!r}") from None
    if count != 68:
        raise _fail(
            path,
            f"n_points is {count}; only the 68-point iBUG layout can be mapped to MPEG-4 names",
        )
    if len(rows) != count:
        raise _fail(path, f"n_points says {count} but {len(rows)} points are listed")
    order = sorted(IBUG68_TO_MPEG4)
    return [IBUG68_TO_MPEG4[k] for k in order], [rows[k - 1] for k in order]


def _decode_text(path: Path, data: bytes) -> str:
    try:
        # utf-8-sig: some editors start a UTF-8 file with a byte-order mark.
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise _fail(path, f"not UTF-8 text (undecodable byte at offset {err.start})") from None


class _DuplicateKey(Exception):
    def __init__(self, key: str):
        self.key = key


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json.loads silently keeps the last of two equal keys; a points file with "3.12" twice
    # is a mistake the user must hear about.
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def read_points(
    path: str | os.PathLike[str],
    *,
    image_size: tuple[int, int] | None = None,
    min_points: int = 4,
) -> FeaturePoints:
    """Read and check a feature-points file (``.json`` or iBUG-68 ``.pts``).

    The format follows the suffix. JSON files hold MPEG-4 names directly (see the module
    docstring). ``.pts`` files must use the 68-point iBUG layout; the landmarks listed in
    `kabuki_jax.face.IBUG68_TO_MPEG4` become their MPEG-4 points, in iBUG order, and the
    other landmarks (jaw line, nose bridge, eyelid and lip contour points without an MPEG-4
    counterpart) are dropped. A ``.pts`` file has no view hint, so ``view`` is ``"auto"``.

    Coordinates are taken as written, as 0-based pixel positions, for both formats. iBUG
    annotations were made with 1-based (Matlab) pixel indices, so their points sit up to one
    pixel right of and below where a 0-based reading puts them — less than the accuracy of
    the annotations, and far less than what the drawing's own distortions ask the fit to
    absorb.

    Parameters
    ----------
    path
        The points file.
    image_size
        ``(width, height)`` of the drawing; if given, every point must lie in
        ``[0, width] × [0, height]``.
    min_points
        The fewest points (FDP and extra together) accepted; the default 4 is the least that
        fixes a scaled-orthographic pose.

    Returns
    -------
    FeaturePoints

    Raises
    ------
    MissingInputError
        If ``path`` does not exist (a `KabukiInputError` and a ``FileNotFoundError``).
    KabukiInputError
        For an unreadable file, an unknown suffix, malformed content, unknown names, invalid
        or non-finite coordinates, duplicate names, points outside the image, too few points,
        or points that are coincident, collinear, or doubled (see `check_degenerate`).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in (".json", ".pts"):
        raise _fail(
            path,
            f"unknown points-file type {Path(path).suffix or '(no suffix)'!r}; "
            "expected .json or .pts",
        )
    path, data = read_input_bytes(path, "points file")
    text = _decode_text(path, data)
    if suffix == ".pts":
        names, xy = _read_pts(path, text)
        return _checked(names, xy, (), "auto", path, image_size, min_points)
    try:
        d = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as err:
        raise _fail(
            path, f"invalid JSON at line {err.lineno}, column {err.colno}: {err.msg}"
        ) from None
    except _DuplicateKey as err:
        raise _fail(path, f"the key {err.key!r} appears twice in one JSON object") from None
    return FeaturePoints.from_dict(d, source=path, image_size=image_size, min_points=min_points)


def write_points(path: str | os.PathLike[str], points: FeaturePoints) -> Path:
    """Write ``points`` as a JSON points file, atomically; `read_points` reads it back exactly.

    Raises
    ------
    KabukiInputError
        If ``path`` does not end in ``.json`` (MPEG-4 names have no place in ``.pts``).
    """
    if not isinstance(points, FeaturePoints):
        raise TypeError(f"points must be FeaturePoints, not {type(points).__name__}")
    if Path(path).suffix.lower() != ".json":
        raise _fail(path, "points are written as JSON; the file name must end in .json")
    return atomic_write_text(path, points.to_json())
