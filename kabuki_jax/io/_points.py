"""Feature-point files: MPEG-4 names → pixel positions in a drawing.

Two formats are read. The project's own JSON::

    {"points": {"3.12": [x, y], ...},
     "extra": [{"name": "mole", "vertex": 1234, "xy": [x, y]}],
     "outline": [[x, y], ...],
     "view": "auto"}

where ``extra`` (optional) pins head-model vertices that have no MPEG-4 name, ``outline``
(optional) is the face contour as drawn, an ordered polyline of at least 3 vertices with no
vertex names, and ``view`` (optional, default ``"auto"``) is one of ``"auto"``, ``"front"``,
``"left"``, ``"right"``. And iBUG-68 ``.pts`` files (the 300-W landmark format), mapped to
MPEG-4 names through `kabuki_jax.face.IBUG68_TO_MPEG4`; their jaw line (landmarks 1–17)
becomes the outline.

Coordinates are image pixels with the origin at the top-left corner, x to the right and y
down, the convention of the whole project. Every check happens here, at the boundary, so the
numeric core can assume clean input; each failure is a `KabukiInputError` whose one-line
message starts with the file. What a file may hold is bounded (the ``kabuki_jax.io.MAX_*``
limits), so reading any file costs bounded time and memory.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import re
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import ArrayLike, Real

from ..face import FDP_TABLE, IBUG68_TO_MPEG4
from ._atomic import atomic_write_text
from ._errors import KabukiInputError, quoted, read_input_bytes
from ._json import JsonValue, decode_text, parse_json
from ._limits import (
    COLLINEAR_RTOL,
    MAX_COORDINATE,
    MAX_NAME_LENGTH,
    MAX_NUMBER_LENGTH,
    MAX_OUTLINE_POINTS,
    MAX_POINTS,
    MAX_POINTS_FILE_BYTES,
    MAX_VERTEX_INDEX,
)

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

_TOP_KEYS = ("points", "extra", "outline", "view")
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

# The iBUG-68 jaw line, ear to ear over the chin (1-based landmark numbers).
_IBUG_JAW = range(1, 18)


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
    if isinstance(value, (list, tuple, dict)) and len(value) > 40:
        return f"{kind} of {len(value)} items"
    return f"{kind} {quoted(value, 40)}"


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
    x, y = _float_or_inf(value[0]), _float_or_inf(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise _fail(source, f"{where} has a non-finite coordinate [{x}, {y}]")
    if max(abs(x), abs(y)) > MAX_COORDINATE:
        raise _fail(
            source,
            f"{where} = [{x:g}, {y:g}] is farther than {MAX_COORDINATE:g} pixels from the origin",
        )
    return x, y


def _unknown_fdp(name: object) -> str:
    what = quoted(name) if isinstance(name, str) else _describe(name)
    return (
        f"unknown MPEG-4 feature point {what}; expected a name like '2.1' or '3.12' "
        "(groups 2–11, see kabuki_jax.face.FDP_TABLE)"
    )


def _first_repeat(items: Iterable[str]) -> str | None:
    seen: set[str] = set()
    for item in items:
        if item in seen:
            return item
        seen.add(item)
    return None


def _float_or_inf(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except OverflowError:  # an integer past float64's range, 1.8e308
        return math.inf if v > 0 else -math.inf  # type: ignore[operator]


def _name_problem(name: object) -> str | None:
    """What is wrong with an extra point's name, if anything: it must be a short, printable
    string that UTF-8 can hold."""
    if not isinstance(name, str) or not name.strip():
        return f"must be a non-empty string, not {_describe(name)}"
    if len(name) > MAX_NAME_LENGTH:
        return f"{quoted(name)} has {len(name)} characters; at most {MAX_NAME_LENGTH}"
    try:
        name.encode("utf-8")
    except UnicodeEncodeError as err:
        # A JSON "\ud800" escape decodes to a lone surrogate, which no file can hold.
        return f"{quoted(name)} is not valid Unicode (a lone surrogate at {err.start})"
    control = next((c for c in name if unicodedata.category(c) == "Cc"), None)
    if control is not None:
        return f"{quoted(name)} holds a control character {control!r}"
    return None


def _check_name(name: object, where: str, source: object) -> str:
    problem = _name_problem(name)
    if problem is not None:
        raise _fail(source, f"{where} {problem}")
    return name  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class ExtraPoint:
    """A clicked point pinned to a head-model vertex that has no MPEG-4 name.

    ``vertex`` indexes the head model's vertices; it is checked against the model where the
    model is known, not here.
    """

    name: str
    vertex: int | np.integer
    xy: tuple[float | np.floating, float | np.floating]

    def __post_init__(self) -> None:
        # The same rules as a points file, for points built in code.
        problem = _name_problem(self.name)
        if problem is not None:
            raise ValueError(f"ExtraPoint name {problem}")
        v = self.vertex
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"ExtraPoint vertex must be an integer, not {quoted(v)}")
        if not 0 <= v <= MAX_VERTEX_INDEX:
            raise ValueError(
                f"ExtraPoint vertex must lie in [0, {MAX_VERTEX_INDEX}], not {quoted(v)}"
            )
        xy = tuple(self.xy)
        if len(xy) != 2 or not all(_is_number(c) and math.isfinite(_float_or_inf(c)) for c in xy):
            raise ValueError(f"ExtraPoint xy must be two finite numbers, not {quoted(self.xy)}")
        object.__setattr__(self, "vertex", int(v))
        object.__setattr__(self, "xy", (float(xy[0]), float(xy[1])))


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
    outline
        ``(k, 2)`` float64 pixel positions of the drawn face contour, in drawing order, with
        no vertex names; ``(0, 2)`` when the file has none. Read-only.
    ibug68
        ``(68, 2)`` all the landmarks of an iBUG-68 ``.pts`` file (iBUG order, read-only), or
        ``None``. The fit uses the inner 51 that have no MPEG-4 name as vertex points through
        the head's ``ibug68`` map (see `kabuki_jax.pipeline.resolve_points`).

    Equality is identity (the array field has no single truth value); compare fields instead.
    The constructor checks structure and names; `from_dict` and `read_points` also check the
    geometry.
    """

    # Annotated with what the constructor accepts; __post_init__ stores read-only float64
    # arrays, tuples and a Path (see Attributes).
    names: Sequence[str]
    xy: Real[ArrayLike, "n 2"] | Sequence[Sequence[float]]
    extra: tuple[ExtraPoint, ...] = ()
    view: str = "auto"
    source: Path | str = Path("<dict>")
    outline: Real[ArrayLike, "k 2"] | Sequence[Sequence[float]] = dataclasses.field(
        default_factory=lambda: np.zeros((0, 2))
    )
    ibug68: Real[ArrayLike, "68 2"] | Sequence[Sequence[float]] | None = None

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
            if not isinstance(name, str) or name not in FDP_TABLE:
                raise ValueError(_unknown_fdp(name))
        extra = tuple(self.extra)
        if not all(isinstance(e, ExtraPoint) for e in extra):
            raise ValueError("extra must hold ExtraPoint instances")
        every = names + tuple(e.name for e in extra)
        twice = _first_repeat(every)
        if twice is not None:
            raise ValueError(f"point names must be unique; {quoted(twice)} appears twice")
        if self.view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, not {quoted(self.view)}")
        outline = np.array(self.outline, dtype=np.float64)
        if outline.size == 0:
            outline = outline.reshape(0, 2)
        if outline.ndim != 2 or outline.shape[1] != 2:
            raise ValueError(f"outline must have shape (k, 2), not {outline.shape}")
        if not np.isfinite(outline).all():
            raise ValueError("outline must be finite")
        outline.flags.writeable = False
        if self.ibug68 is not None:
            ibug = np.array(self.ibug68, dtype=np.float64)
            if ibug.shape != (68, 2) or not np.isfinite(ibug).all():
                raise ValueError(f"ibug68 must be a finite (68, 2) array, not {ibug.shape}")
            ibug.flags.writeable = False
            object.__setattr__(self, "ibug68", ibug)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "extra", extra)
        object.__setattr__(self, "source", Path(self.source))
        object.__setattr__(self, "outline", outline)

    @classmethod
    def from_dict(
        cls,
        d: JsonValue,
        *,
        source: str | os.PathLike[str] = "<dict>",
        image_size: tuple[int, int] | None = None,
        min_points: int = 4,
    ) -> FeaturePoints:
        """Feature points from the JSON layout (see the module docstring), fully checked.

        Parameters
        ----------
        d
            ``{"points": {name: [x, y]}, "extra": [...], "outline": [...], "view": ...}``: a
            parsed JSON document; any other JSON value is refused with a `KabukiInputError`.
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
        unknown = next((k for k in d if k not in _TOP_KEYS), None)
        if unknown is not None:
            raise _fail(
                source,
                f"unknown top-level key {quoted(unknown)}; allowed are "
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
        raw_extra = d.get("extra", [])
        if not isinstance(raw_extra, (list, tuple)):
            raise _fail(source, f"'extra' must be a list of points, not {_describe(raw_extra)}")
        # Counted before anything is looked at, so that the work below stays bounded.
        if len(points) + len(raw_extra) > MAX_POINTS:
            raise _fail(
                source,
                f"has {len(points)} + {len(raw_extra)} points and extra points; at most "
                f"{MAX_POINTS} are read",
            )
        names, xy = [], []
        for key, value in points.items():
            if not isinstance(key, str) or key not in FDP_TABLE:
                raise _fail(source, f"points: {_unknown_fdp(key)}")
            names.append(key)
            xy.append(_pair(value, f"points[{key!r}]", source))
        extra = _parse_extra(raw_extra, source)
        outline = _parse_outline(d.get("outline", []), source)
        view = d.get("view", "auto")
        if not isinstance(view, str) or view not in VIEWS:
            raise _fail(
                source,
                "'view' must be one of "
                + ", ".join(repr(v) for v in VIEWS)
                + f", not {quoted(view)}",
            )
        return _checked(names, xy, extra, view, source, image_size, min_points, outline)

    def as_dict(self) -> dict[str, Any]:
        """The JSON layout, as plain Python data; `from_dict` reads it back exactly.

        ``"outline"`` is there only when the points have one, so that files without it are
        written as before.
        """
        pairs = zip(self.names, self.xy.tolist(), strict=True)
        d: dict[str, Any] = {
            "points": {n: [x, y] for n, (x, y) in pairs},
            "extra": [
                {"name": e.name, "vertex": e.vertex, "xy": [e.xy[0], e.xy[1]]} for e in self.extra
            ],
        }
        if len(self.outline):
            d["outline"] = self.outline.tolist()
        d["view"] = self.view
        return d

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
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise ValueError(f"{self.source}: no point named {quoted(missing[0])}{more}")
        twice = _first_repeat(wanted)
        if twice is not None:
            raise ValueError(f"names must not repeat; {quoted(twice)} is given twice")
        kept = [n for n in wanted if n in index]
        return FeaturePoints(
            names=tuple(kept),
            xy=self.xy[[index[n] for n in kept]].reshape(-1, 2),
            extra=tuple(extras[n] for n in wanted if n in extras),
            view=self.view,
            source=self.source,
            outline=self.outline,
        )


def _parse_extra(raw: list | tuple, source: Path) -> tuple[ExtraPoint, ...]:
    extra = []
    for i, entry in enumerate(raw):
        where = f"extra[{i}]"
        if not isinstance(entry, Mapping):
            raise _fail(
                source,
                f"{where} must be an object with 'name', 'vertex', 'xy', not {_describe(entry)}",
            )
        unknown = next((k for k in entry if k not in _EXTRA_KEYS), None)
        if unknown is not None:
            raise _fail(
                source,
                f"{where} has unknown key {quoted(unknown)}; allowed are 'name', 'vertex', 'xy'",
            )
        absent = [k for k in _EXTRA_KEYS if k not in entry]
        if absent:
            raise _fail(source, f"{where} is missing {', '.join(repr(k) for k in absent)}")
        name = _check_name(entry["name"], f"{where}['name']", source)
        vertex = entry["vertex"]
        if name in FDP_TABLE:
            raise _fail(
                source, f"{where}['name'] {name!r} is an MPEG-4 point name; put it under 'points'"
            )
        if isinstance(vertex, (bool, np.bool_)) or not isinstance(vertex, (int, np.integer)):
            raise _fail(
                source,
                f"{where}['vertex'] must be a vertex index (an integer), not {_describe(vertex)}",
            )
        if not 0 <= vertex <= MAX_VERTEX_INDEX:
            raise _fail(
                source,
                f"{where}['vertex'] must lie in [0, {MAX_VERTEX_INDEX}], not {quoted(int(vertex))}",
            )
        xy = _pair(entry["xy"], f"{where}['xy']", source)
        extra.append(ExtraPoint(name=name, vertex=int(vertex), xy=xy))
    return tuple(extra)


def _parse_outline(raw: object, source: Path) -> np.ndarray:
    if isinstance(raw, np.ndarray):
        raw = raw.tolist()
    if not isinstance(raw, (list, tuple)):
        raise _fail(source, f"'outline' must be a list of [x, y] vertices, not {_describe(raw)}")
    if len(raw) > MAX_OUTLINE_POINTS:
        raise _fail(
            source,
            f"'outline' has {len(raw)} vertices; at most {MAX_OUTLINE_POINTS} are read",
        )
    if 0 < len(raw) < 3:
        raise _fail(source, f"'outline' has {len(raw)} vertices; a contour needs at least 3")
    xy = [_pair(v, f"outline[{i}]", source) for i, v in enumerate(raw)]
    return np.array(xy, dtype=np.float64).reshape(-1, 2)


def _checked(
    names: list[str],
    xy: list[tuple[float, float]],
    extra: tuple[ExtraPoint, ...],
    view: str,
    source: Path,
    image_size: tuple[int, int] | None,
    min_points: int,
    outline: np.ndarray,
) -> FeaturePoints:
    """The checks shared by every format, then the FeaturePoints."""
    every = names + [e.name for e in extra]
    seen: set[str] = set()
    for name in every:
        if name in seen:
            raise _fail(source, f"the point name {quoted(name)} appears twice")
        seen.add(name)
    every_xy = np.array(xy + [e.xy for e in extra], dtype=np.float64).reshape(-1, 2)
    if image_size is not None:
        _check_inside(every_xy, every, image_size, source)
        _check_inside(outline, _OutlineLabels(), image_size, source)
    if isinstance(min_points, bool) or not isinstance(min_points, (int, np.integer)):
        raise TypeError(f"min_points must be an integer, not {type(min_points).__name__}")
    if len(every) < min_points:
        raise _fail(
            source,
            f"has {len(every)} point{'s' if len(every) != 1 else ''}; at least {min_points} "
            "are needed to place the head",
        )
    check_degenerate(every_xy, every, source=source)
    if len(outline):
        _check_outline(outline, source)
    return FeaturePoints(
        names=tuple(names),
        xy=np.array(xy, dtype=np.float64).reshape(-1, 2),
        extra=extra,
        view=view,
        source=source,
        outline=outline,
    )


class _OutlineLabels:
    """``labels[i]`` is ``"outline[i]"``, without building k strings for k vertices."""

    def __getitem__(self, i: int | np.integer) -> str:
        return f"outline[{i}]"


def _check_outline(outline: np.ndarray, source: Path) -> None:
    """A contour must span a plane and have no zero-length segment."""
    u, tol = _unit_scaled(outline)
    step = np.hypot(*np.diff(u, axis=0).T)
    same = np.flatnonzero(step <= tol)
    if same.size:
        i = int(same[0]) + 1
        raise _fail(
            source,
            f"outline[{i}] repeats outline[{i - 1}] at ({outline[i, 0]:g}, {outline[i, 1]:g}); "
            "a contour has no zero-length segment",
        )
    s1, s2 = _spread(u)
    if s2 <= COLLINEAR_RTOL * s1:
        raise _fail(
            source,
            f"the {len(outline)} outline vertices lie (nearly) on one line: their spread "
            f"across it is {s2 / s1:.2g} of the spread along it (at least {COLLINEAR_RTOL:g} "
            "is needed)",
        )


def _check_inside(xy: np.ndarray, names: Any, image_size: tuple[int, int], source: Path) -> None:
    if (
        not isinstance(image_size, (tuple, list))
        or len(image_size) != 2
        or not all(
            _is_number(s) and math.isfinite(_float_or_inf(s)) and float(s).is_integer() and s > 0
            for s in image_size
        )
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
            f"point {quoted(names[i])} at ({xy[i, 0]:g}, {xy[i, 1]:g}) lies outside the "
            f"{w}×{h} image{more}",
        )


def check_degenerate(
    xy: Real[ArrayLike, "n 2"] | Sequence[Sequence[float]],
    names: Iterable[str],
    *,
    rtol: float = COLLINEAR_RTOL,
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

    Time and memory are O(n log n) and O(n): doubled points are found by sorting the points
    into a grid of cells whose diagonal is the round-off level, and comparing each point with
    those of the nearby cells only.

    Raises
    ------
    KabukiInputError
        Naming ``source`` (if given), what is degenerate, and the points involved.
    ValueError
        If ``xy`` is not ``(n, 2)`` and finite, or ``names`` does not have ``n`` entries.
    """
    xy = np.asarray(xy, dtype=np.float64)
    names = tuple(names)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape (n, 2), not {xy.shape}")
    if len(names) != len(xy):
        raise ValueError(f"names has {len(names)} entries but xy has {len(xy)} rows")
    if not np.isfinite(xy).all():
        raise ValueError("xy must be finite")
    prefix = f"{source}: " if source is not None else ""
    n = len(xy)
    if n == 0:
        raise KabukiInputError(prefix + "no feature points")
    u, tol = _unit_scaled(xy)
    s1, s2 = _spread(u)
    if s1 <= tol * math.sqrt(n):
        raise KabukiInputError(prefix + f"all {n} points coincide at ({xy[0, 0]:g}, {xy[0, 1]:g})")
    pair = _doubled(u, names, tol)
    if pair is not None:
        i, j = pair
        raise KabukiInputError(
            prefix + f"points {quoted(names[i])} and {quoted(names[j])} are at the same "
            f"position ({xy[i, 0]:g}, {xy[i, 1]:g})"
        )
    if s2 <= rtol * s1:
        raise KabukiInputError(
            prefix + f"all {n} points lie (nearly) on one line: their spread across it is "
            f"{s2 / s1:.2g} of the spread along it (at least {rtol:g} is needed)"
        )


def _unit_scaled(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """``xy / max(1, max|xy|)`` (no overflow below), and the same-position tolerance in it."""
    scale = max(1.0, float(np.abs(xy).max(initial=0.0)))
    return xy / scale, _SAME_POSITION_RTOL


def _spread(u: np.ndarray) -> tuple[float, float]:
    """The singular values σ₁ ≥ σ₂ of the centred points."""
    sv = np.linalg.svd(u - u.mean(axis=0), compute_uv=False)
    return float(sv[0]), float(sv[1]) if len(sv) > 1 else 0.0


# Offsets to the cells that may hold a point within `tol` of one in cell (0, 0), when a cell's
# side is tol/√2: two cells either way. Only half of them, so that each pair is met once.
_NEAR_CELLS = tuple((dx, dy) for dx in range(3) for dy in range(-2, 3) if dx > 0 or dy > 0)
_ROW = np.int64(2**32)  # cell (cx, cy) has the key cx·2³² + cy; |cx|, |cy| < 2²¹ here


def _doubled(u: np.ndarray, names: tuple[str, ...], tol: float) -> tuple[int, int] | None:
    """The first pair (i < j) of points within ``tol`` that may not share a position."""
    # |u| ≤ 1 and tol = 1e-6, so a cell index is below 1.5e6 in magnitude.
    cells = np.floor(u / (tol / math.sqrt(2.0))).astype(np.int64)
    key = cells[:, 0] * _ROW + cells[:, 1]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    lo = np.searchsorted(sorted_key, sorted_key, side="left")
    count = np.searchsorted(sorted_key, sorted_key, side="right") - lo
    if count.max() >= 3:
        # Points in one cell are within tol of each other, and the pairs that may coincide
        # share no point, so three in a cell always hold a pair that may not.
        first = int(np.flatnonzero(count >= 3)[0])
        trio = sorted(int(k) for k in order[lo[first] : lo[first] + 3])
        return next(
            (i, j) for i, j in itertools.combinations(trio, 2) if not _may_coincide(names, i, j)
        )
    # Every cell holds at most two points: O(n) candidate pairs.
    rank = np.arange(len(u))
    firsts, seconds = [rank[(count == 2) & (lo == rank)]], [rank[(count == 2) & (lo == rank)] + 1]
    for dx, dy in _NEAR_CELLS:
        target = sorted_key + dx * _ROW + dy
        start = np.searchsorted(sorted_key, target, side="left")
        stop = np.searchsorted(sorted_key, target, side="right")
        for m in (0, 1):
            hit = start + m < stop
            firsts.append(rank[hit])
            seconds.append(start[hit] + m)
    a, b = order[np.concatenate(firsts)], order[np.concatenate(seconds)]
    close = np.hypot(*(u[a] - u[b]).T) <= tol
    i, j = np.minimum(a[close], b[close]), np.maximum(a[close], b[close])
    for k in np.lexsort((j, i)):
        if not _may_coincide(names, int(i[k]), int(j[k])):
            return int(i[k]), int(j[k])
    return None


def _may_coincide(names: tuple[str, ...], i: int, j: int) -> bool:
    return frozenset((names[i], names[j])) in _MAY_COINCIDE


_PTS_LINE = re.compile(r"\S[^\n]*")


def _pts_number(token: str) -> float:
    if len(token) > MAX_NUMBER_LENGTH:
        raise ValueError
    return float(token)


def _read_pts(path: Path, text: str) -> tuple[list[str], list, np.ndarray, list]:
    """The MPEG-4 points, the jaw-line outline and all 68 rows of an iBUG-68 ``.pts`` file."""
    header: dict[str, str] = {}
    rows: list[tuple[float, float]] = []
    state = "header"
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    # The regular expression skips blank space in C, so that a file of blank lines costs
    # neither time nor memory; the loop itself ends after at most 3 + 68 + 2 lines.
    lineno, counted = 1, 0
    for match in _PTS_LINE.finditer(text):
        lineno += text.count("\n", counted, match.start())
        counted = match.start()
        line = match.group().strip()
        where = f"line {lineno}"
        if state == "header":
            if line == "{":
                state = "body"
                continue
            key, sep, value = line.partition(":")
            key = key.strip()
            if sep and key in header:
                raise _fail(path, f"{where}: {quoted(key)} is given twice")
            if not sep or key not in ("version", "n_points"):
                raise _fail(
                    path,
                    f"{where}: expected 'version: 1', 'n_points: 68' or the '{{' before the "
                    f"points, got {quoted(line, 40)}",
                )
            header[key] = value.strip()
        elif state == "body":
            if line == "}":
                state = "done"
                continue
            parts = line.split(maxsplit=2)
            try:
                if len(parts) != 2:
                    raise ValueError
                x, y = _pts_number(parts[0]), _pts_number(parts[1])
            except ValueError:
                raise _fail(
                    path, f"{where}: expected two numbers 'x y', got {quoted(line, 40)}"
                ) from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise _fail(path, f"{where}: non-finite coordinate {quoted(line, 40)}")
            if max(abs(x), abs(y)) > MAX_COORDINATE:
                raise _fail(
                    path,
                    f"{where}: ({x:g}, {y:g}) is farther than {MAX_COORDINATE:g} pixels from "
                    "the origin",
                )
            rows.append((x, y))
            if len(rows) > 68:
                raise _fail(path, f"{where}: more than 68 points; the iBUG layout has 68")
        else:
            raise _fail(path, f"{where}: text after the closing '}}': {quoted(line, 40)}")
    if state != "done":
        missing = "the opening '{'" if state == "header" else "the closing '}'"
        raise _fail(path, f"not an iBUG .pts file: {missing} is missing")
    if header.get("version", "1") != "1":
        raise _fail(path, f"unsupported .pts version {quoted(header['version'])}; expected 1")
    if "n_points" not in header:
        raise _fail(path, "the header has no 'n_points:' line")
    count_text = header["n_points"]
    if not (count_text.isdigit() and len(count_text) <= 9):
        raise _fail(path, f"n_points must be an integer, not {quoted(count_text)}")
    count = int(count_text)
    if count != 68:
        raise _fail(
            path,
            f"n_points is {count}; only the 68-point iBUG layout can be mapped to MPEG-4 names",
        )
    if len(rows) != count:
        raise _fail(path, f"n_points says {count} but {len(rows)} points are listed")
    order = sorted(IBUG68_TO_MPEG4)
    outline = np.array([rows[k - 1] for k in _IBUG_JAW], dtype=np.float64)
    return [IBUG68_TO_MPEG4[k] for k in order], [rows[k - 1] for k in order], outline, rows


def read_points(
    path: str | os.PathLike[str],
    *,
    image_size: tuple[int, int] | None = None,
    min_points: int = 4,
) -> FeaturePoints:
    """Read and check a feature-points file (``.json`` or iBUG-68 ``.pts``).

    The format follows the suffix. JSON files hold MPEG-4 names directly (see the module
    docstring). ``.pts`` files must use the 68-point iBUG layout; the landmarks listed in
    `kabuki_jax.face.IBUG68_TO_MPEG4` become their MPEG-4 points, in iBUG order, and the jaw
    line (landmarks 1–17, ear to ear over the chin) becomes the outline; the other landmarks
    (nose bridge, eyelid and lip contour points without an MPEG-4 counterpart) are dropped. A
    ``.pts`` file has no view hint, so ``view`` is ``"auto"``.

    Coordinates are taken as written, as 0-based pixel positions, for both formats. iBUG
    annotations were made with 1-based (Matlab) pixel indices, so their points sit up to one
    pixel right of and below where a 0-based reading puts them — less than the accuracy of
    the annotations, and far less than what the drawing's own distortions ask the fit to
    absorb.

    Reading is bounded whatever the file holds: at most ``MAX_POINTS_FILE_BYTES`` (2 MiB) are
    read, JSON nests at most 32 levels with numbers of at most 100 characters, a file holds at
    most ``MAX_POINTS`` (1000) points and ``MAX_OUTLINE_POINTS`` (10,000) outline vertices,
    names are at most 100 characters, coordinates at most 1e9 pixels from the origin.

    Parameters
    ----------
    path
        The points file.
    image_size
        ``(width, height)`` of the drawing; if given, every point and outline vertex must lie
        in ``[0, width] × [0, height]``.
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
        For an unreadable or too large file, an unknown suffix, malformed content, unknown
        names, invalid or non-finite coordinates, duplicate names, points outside the image,
        too few or too many points, points that are coincident, collinear, or doubled (see
        `check_degenerate`), or an outline that is too short, collinear or repeats a vertex.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in (".json", ".pts"):
        raise _fail(
            path,
            f"unknown points-file type {quoted(Path(path).suffix or '(no suffix)')}; "
            "expected .json or .pts",
        )
    path, data = read_input_bytes(path, "points file", max_bytes=MAX_POINTS_FILE_BYTES)
    if suffix == ".pts":
        names, xy, outline, rows = _read_pts(path, decode_text(path, data))
        checked = _checked(names, xy, (), "auto", path, image_size, min_points, outline)
        return dataclasses.replace(checked, ibug68=np.asarray(rows, np.float64))
    d = parse_json(path, data)
    return FeaturePoints.from_dict(d, source=path, image_size=image_size, min_points=min_points)


def write_points(path: str | os.PathLike[str], points: FeaturePoints) -> Path:
    """Write ``points`` as a JSON points file, atomically; `read_points` reads it back exactly.

    The outline is written too, when the points have one.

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
