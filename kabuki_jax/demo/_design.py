"""The painted face: features and Kumadori strokes laid out from feature-point positions.

Both demo pictures paint the same design. Every stroke is anchored on MPEG-4 feature points
(given as pixel positions on some canvas) and offset in units of the eye width, so one
description serves the frontal Kumadori sheet, the cylindrically unrolled oshiguma print and
the design sheet that is wrapped around the 3D actor for the drawings. Strokes are described
for the subject's right side and mirrored onto the left.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..face import mirror_name
from ._brush import Layers, catmull_rom, disc, fill_polygon, stroke

__all__ = [
    "EYE_WHITE",
    "HAIR",
    "INK",
    "KUMA_RED",
    "LIP_RED",
    "SKIN",
    "eye_unit",
    "paint_brows",
    "paint_features",
    "paint_kumadori",
]

INK = (28, 24, 27)
HAIR = (22, 20, 25)
SKIN = (249, 245, 236)  # oshiroi: the white lead-free make-up base
EYE_WHITE = (253, 252, 248)
LIP_RED = (186, 30, 42)
LIP_LINE = (92, 18, 26)
KUMA_RED = (212, 44, 38)

Points = Mapping[str, np.ndarray]


class _Side:
    """Anchors for one side of the face: ``at(name, out, down)`` in eye widths.

    ``name`` is given for the subject's right side and ``out`` points away from the midline,
    so the same call on the mirrored side gives the mirrored position.
    """

    def __init__(self, pts: Points, unit: float, left: bool):
        self.pts, self.unit, self.left = pts, unit, left

    def name(self, name: str) -> str:
        return mirror_name(name) if self.left else name

    def p(self, name: str) -> np.ndarray:
        return np.asarray(self.pts[self.name(name)], np.float64)

    def at(self, name: str, out: float = 0.0, down: float = 0.0) -> np.ndarray:
        # The subject's right side is the viewer's left: outward is -x there.
        sign = 1.0 if self.left else -1.0
        return self.p(name) + self.unit * np.array([sign * out, down])


def _sides(pts: Points, unit: float) -> tuple[_Side, _Side]:
    return _Side(pts, unit, left=False), _Side(pts, unit, left=True)


def eye_unit(pts: Points) -> float:
    """The layout unit: the mean width of the two eyes (outer to inner corner), in pixels."""
    right = np.linalg.norm(np.subtract(pts["3.12"], pts["3.8"]))
    left = np.linalg.norm(np.subtract(pts["3.7"], pts["3.11"]))
    return float(0.5 * (right + left))


def _eye(layers: Layers, s: _Side, pupil: bool) -> None:
    outer, upper, inner, lower = (s.p(n) for n in ("3.12", "3.2", "3.8", "3.4"))
    e = s.unit
    top = catmull_rom(np.stack([outer, upper, inner]))
    bottom = catmull_rom(np.stack([inner, lower, outer]))
    almond = fill_polygon(layers.shape, np.concatenate([top, bottom]))
    layers.add(EYE_WHITE, almond)
    if pupil:
        opening = float(np.linalg.norm(upper - lower))
        # The pupil sits on the eyeball's pupil point and is cut by the lids.
        layers.add(INK, almond * disc(layers.shape, s.p("3.6"), 0.55 * opening))
    # Upper lid: a confident line that swells over the eye and flicks past the outer corner.
    flick = s.at("3.12", 0.22, -0.07)
    widths = np.array([0.015, 0.07, 0.1, 0.045]) * e
    layers.add(INK, stroke(layers.shape, np.stack([flick, outer, upper, inner]), widths))
    layers.add(INK, stroke(layers.shape, np.stack([inner, lower, outer]), 0.035 * e))


def _brow(layers: Layers, s: _Side) -> None:
    e = s.unit
    path = np.stack([s.p("4.2"), s.p("4.4"), s.p("4.6")])
    layers.add(INK, stroke(layers.shape, path, np.array([0.3, 0.26, 0.08]) * e))


def _nose(layers: Layers, pts: Points, unit: float) -> None:
    right, left = _sides(pts, unit)
    e = unit
    # One line down the right side of the bridge, as the print designers drew a frontal nose.
    bridge = np.stack([right.p("9.6"), right.p("9.14"), right.at("9.14", 0.05, 0.9)])
    layers.add(INK, stroke(layers.shape, bridge, np.array([0.02, 0.05, 0.02]) * e))
    for s in (right, left):
        wing = np.stack([s.at("9.2", -0.02, -0.25), s.p("9.2"), s.p("9.4"), s.at("9.4", -0.3, 0)])
        layers.add(INK, stroke(layers.shape, wing, np.array([0.02, 0.055, 0.05, 0.015]) * e))


def _mouth(layers: Layers, pts: Points, unit: float) -> None:
    order = ("8.4", "8.6", "8.9", "8.1", "8.10", "8.5", "8.3", "8.7", "8.2", "8.8")
    contour = catmull_rom(np.stack([np.asarray(pts[n], np.float64) for n in order]), closed=True)
    layers.add(LIP_RED, fill_polygon(layers.shape, contour))
    p = {n: np.asarray(pts[n], np.float64) for n in ("8.4", "8.3", "2.2", "2.3")}
    p.update({n: np.asarray(pts[n], np.float64) for n in ("2.6", "2.7", "2.8", "2.9")})
    line = np.stack(
        [
            p["8.4"],
            0.5 * (p["2.7"] + p["2.9"]),
            0.5 * (p["2.2"] + p["2.3"]),
            0.5 * (p["2.6"] + p["2.8"]),
            p["8.3"],
        ]
    )
    layers.add(
        LIP_LINE, stroke(layers.shape, line, np.array([0.02, 0.06, 0.07, 0.06, 0.02]) * unit)
    )


def paint_features(layers: Layers, pts: Points, *, pupils: bool = True) -> None:
    """Eyes, brows, nose and lips, each drawn through its feature points.

    The eye almonds pass through the corners (3.12, 3.8 / 3.7, 3.11) and the lid centres
    (3.2, 3.4 / 3.1, 3.3), pupils sit on 3.5 / 3.6, brows run 4.2 → 4.4 → 4.6 (and mirror),
    the red lips fill the outer contour 8.x and the closed mouth line runs between the lip
    corners 8.4 and 8.3 through the middle of the inner contour 2.x.
    """
    unit = eye_unit(pts)
    _mouth(layers, pts, unit)
    _nose(layers, pts, unit)
    for s in _sides(pts, unit):
        _eye(layers, s, pupils)
        _brow(layers, s)


def paint_brows(layers: Layers, pts: Points) -> None:
    """The two brows alone, 4.2 → 4.4 → 4.6 and 4.1 → 4.3 → 4.5."""
    for s in _sides(pts, eye_unit(pts)):
        _brow(layers, s)


# Each Kumadori stroke: a path of (anchor, out, down) in eye widths, and the brush width there.
_SUJIGUMA: tuple[tuple[tuple[tuple[str, float, float], ...], tuple[float, ...]], ...] = (
    # mehari: red over the upper lid, sweeping up past the outer corner towards the temple
    (
        (
            ("3.8", -0.02, -0.2),
            ("3.2", 0.0, -0.36),
            ("3.12", 0.12, -0.32),
            ("3.12", 0.5, -0.85),
            ("3.12", 0.72, -1.5),
        ),
        (0.04, 0.16, 0.2, 0.12, 0.02),
    ),
    # a second flame from under the outer corner
    (
        (("3.12", 0.18, 0.1), ("3.12", 0.62, -0.12), ("3.12", 0.98, -0.72), ("3.12", 1.1, -1.3)),
        (0.08, 0.14, 0.08, 0.02),
    ),
    # three lines rising from the brow into the forehead, fanning out
    ((("4.2", 0.02, -0.3), ("4.2", -0.02, -0.95), ("4.2", -0.12, -1.6)), (0.16, 0.09, 0.02)),
    ((("4.4", 0.0, -0.3), ("4.4", 0.18, -1.0), ("4.4", 0.28, -1.7)), (0.17, 0.1, 0.02)),
    ((("4.6", -0.05, -0.22), ("4.6", 0.22, -0.8), ("4.6", 0.42, -1.3)), (0.15, 0.08, 0.02)),
    # from the nose wing round the mouth corner and down to the chin: the turned-down mouth
    (
        (("9.4", 0.3, -0.05), ("8.4", 0.2, -0.35), ("8.4", 0.16, 0.2), ("2.12", 0.12, 0.0)),
        (0.02, 0.12, 0.13, 0.02),
    ),
)


def paint_kumadori(layers: Layers, pts: Points, *, colour=KUMA_RED) -> None:
    """The sujiguma pattern: red stripes radiating from the eyes and brows, mouth turned down.

    Anchored on the eye corners and lids (3.x), brows (4.x), the nose wing 9.4 / 9.5, the
    mouth corners 8.3 / 8.4 and the chin corners 2.11 / 2.12; the cheek centres (5.1 / 5.2)
    stay clear.
    """
    unit = eye_unit(pts)
    for s in _sides(pts, unit):
        for path, widths in _SUJIGUMA:
            centre = np.stack([s.at(name, out, down) for name, out, down in path])
            layers.add(colour, stroke(layers.shape, centre, np.asarray(widths) * unit))
