"""The MPEG-4 facial animation parameter (FAP) table and its mapping onto blend shapes.

Facts from ISO/IEC 14496-2 Annex C (FAP numbers, names, the feature point each one moves, its
unit and its positive direction). Directions are written in the head frame of
:mod:`kabuki_jax.face`: metres, y up, the face looking along +z, the subject's left at +x. So
"left" is +x, "right" −x, "up" +y, "down" −y and "forward" +z; the stretch, squeeze, puff
and pull FAPs of a side point outwards (or inwards) for that side.

Each translational FAP moves one feature point (FDP) along one axis by ``value × unit``, with
the unit the FAPU of the *animated* face (ES, IRISD, ENS, MNS, MW = the neutral distance /
1024). The rotational FAPs (eyeballs 23–26, head 48–50) turn by ``value × 1e-5`` rad.

The blend-shape columns say which expression shapes carry each FAP (ARKit names, in the
spelling-insensitive form of :func:`canonical_name`); each FAP keeps its own list for its
positive and its negative direction. What the shapes do not deliver exactly at the feature
point, the MRBF corrective propagates inside the FAP's influence region (see
:mod:`kabuki_jax.animate._rig`). The table is rendered in ``docs/animation.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType

__all__ = ["FAP_TABLE", "N_FAPS", "FAPInfo", "fap_number"]

N_FAPS = 68

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclasses.dataclass(frozen=True)
class FAPInfo:
    """One FAP: number, name, the FDP it moves, its unit and its positive direction.

    ``kind`` is ``"move"`` (translate ``fdp`` along ``axis`` by ``sign × value × unit``),
    ``"eye"`` / ``"head"`` (rotate about ``axis`` by ``sign × value × 1e-5`` rad),
    ``"eye_thrust"`` (translate the eyeball), or ``"none"`` (no geometric effect here: the
    high-level viseme/expression FAPs 1–2, pupil dilation and tongue roll).
    ``positive`` / ``negative``: blend-shape alternatives for each direction; each entry is a
    tuple of names that act together (e.g. both sides of a shape).
    ``region``: the influence-region group that the MRBF corrective uses for this FAP.
    """

    number: int
    name: str
    fdp: str | None
    unit: str
    axis: str
    sign: float
    kind: str
    direction: str
    region: str | None = None
    positive: tuple[tuple[str, ...], ...] = ()
    negative: tuple[tuple[str, ...], ...] = ()

    @property
    def axis_index(self) -> int:
        return _AXES[self.axis]


def _move(number, name, fdp, unit, axis, sign, direction, region, positive=(), negative=()):
    return FAPInfo(
        number, name, fdp, unit, axis, float(sign), "move", direction, region,
        tuple(tuple(p) for p in positive), tuple(tuple(n) for n in negative),
    )  # fmt: skip


def _lr(number, stem, fdp_l, fdp_r, unit, axis, sign_l, sign_r, direction, region, pos=(), neg=()):
    """A left/right pair of FAPs; ``{s}`` in blend-shape names becomes Left / Right."""

    def side(word):
        return [tuple(n.format(s=word) for n in alt) for alt in pos], [
            tuple(n.format(s=word) for n in alt) for alt in neg
        ]

    pl, nl = side("Left")
    pr, nr = side("Right")
    return (
        _move(number, stem.format(s="l"), fdp_l, unit, axis, sign_l, direction, region, pl, nl),
        _move(number + 1, stem.format(s="r"), fdp_r, unit, axis, sign_r, direction, region, pr, nr),
    )


# Alternatives are tried in order; the first whose shape moves the FDP the right way wins.
_UPPER_UP = [("mouthUpperUpLeft", "mouthUpperUpRight")]
_LOWER_DOWN = [("mouthLowerDownLeft", "mouthLowerDownRight")]
_ROWS: tuple[FAPInfo, ...] = (
    FAPInfo(1, "viseme", None, "", "x", 1.0, "none", "(high-level: viseme select and blend)"),
    FAPInfo(2, "expression", None, "", "x", 1.0, "none", "(high-level: expression select)"),
    _move(3, "open_jaw", "2.1", "MNS", "y", -1, "down", "mouth", [("jawOpen",)], [("mouthClose",)]),
    _move(4, "lower_t_midlip", "2.2", "MNS", "y", -1, "down", "mouth",
          [("mouthRollUpper",)], _UPPER_UP),
    _move(5, "raise_b_midlip", "2.3", "MNS", "y", 1, "up", "mouth",
          [("mouthShrugLower",), ("mouthRollLower",)], _LOWER_DOWN),
    *_lr(6, "stretch_{s}_cornerlip", "2.4", "2.5", "MW", "x", 1, -1, "outwards", "mouth",
         [("mouthStretch{s}",)], [("mouthPucker",)]),
    *_lr(8, "lower_t_lip_{s}m", "2.6", "2.7", "MNS", "y", -1, -1, "down", "mouth",
         [("mouthRollUpper",)], [("mouthUpperUp{s}",)]),
    *_lr(10, "raise_b_lip_{s}m", "2.8", "2.9", "MNS", "y", 1, 1, "up", "mouth",
         [("mouthShrugLower",), ("mouthRollLower",)], [("mouthLowerDown{s}",)]),
    *_lr(12, "raise_{s}_cornerlip", "2.4", "2.5", "MNS", "y", 1, 1, "up", "mouth",
         [("mouthSmile{s}",)], [("mouthFrown{s}",)]),
    _move(14, "thrust_jaw", "2.1", "MNS", "z", 1, "forward", "mouth", [("jawForward",)]),
    _move(15, "shift_jaw", "2.1", "MW", "x", -1, "right (−x)", "mouth",
          [("jawRight",), ("jawLeft",)], [("jawLeft",), ("jawRight",)]),
    _move(16, "push_b_lip", "2.3", "MNS", "z", 1, "forward", "mouth",
          [("mouthPucker",), ("mouthFunnel",)], [("mouthRollLower",)]),
    _move(17, "push_t_lip", "2.2", "MNS", "z", 1, "forward", "mouth",
          [("mouthPucker",), ("mouthFunnel",)], [("mouthRollUpper",)]),
    _move(18, "depress_chin", "2.10", "MNS", "y", 1, "up", "mouth", [("mouthShrugLower",)]),
    *_lr(19, "close_t_{s}_eyelid", "3.1", "3.2", "IRISD", "y", -1, -1, "down", "eyes",
         [("eyeBlink{s}",)], [("eyeWide{s}",)]),
    *_lr(21, "close_b_{s}_eyelid", "3.3", "3.4", "IRISD", "y", 1, 1, "up", "eyes",
         [("eyeSquint{s}",), ("cheekSquint{s}",)]),
    FAPInfo(23, "yaw_l_eyeball", "3.5", "AU", "y", 1.0, "eye", "left (+x)"),
    FAPInfo(24, "yaw_r_eyeball", "3.6", "AU", "y", 1.0, "eye", "left (+x)"),
    FAPInfo(25, "pitch_l_eyeball", "3.5", "AU", "x", 1.0, "eye", "down"),
    FAPInfo(26, "pitch_r_eyeball", "3.6", "AU", "x", 1.0, "eye", "down"),
    FAPInfo(27, "thrust_l_eyeball", "3.5", "ES", "z", 1.0, "eye_thrust", "forward"),
    FAPInfo(28, "thrust_r_eyeball", "3.6", "ES", "z", 1.0, "eye_thrust", "forward"),
    FAPInfo(29, "dilate_l_pupil", "3.5", "IRISD", "x", 1.0, "none", "(pupil is texture here)"),
    FAPInfo(30, "dilate_r_pupil", "3.6", "IRISD", "x", 1.0, "none", "(pupil is texture here)"),
    *_lr(31, "raise_{s}_i_eyebrow", "4.1", "4.2", "ENS", "y", 1, 1, "up", "brows",
         [("browInnerUp{s}",), ("browInnerUp",)], [("browDown{s}",)]),
    *_lr(33, "raise_{s}_m_eyebrow", "4.3", "4.4", "ENS", "y", 1, 1, "up", "brows",
         [("browOuterUp{s}",), ("browInnerUp{s}",), ("browInnerUp",)], [("browDown{s}",)]),
    *_lr(35, "raise_{s}_o_eyebrow", "4.5", "4.6", "ENS", "y", 1, 1, "up", "brows",
         [("browOuterUp{s}",)], [("browDown{s}",)]),
    *_lr(37, "squeeze_{s}_eyebrow", "4.1", "4.2", "ES", "x", -1, 1, "towards the centre",
         "brows", [("browDown{s}",)]),
    *_lr(39, "puff_{s}_cheek", "5.1", "5.2", "ES", "x", 1, -1, "outwards", "cheeks",
         [("cheekPuff{s}",), ("cheekPuff",)]),
    *_lr(41, "lift_{s}_cheek", "5.3", "5.4", "ENS", "y", 1, 1, "up", "cheeks",
         [("cheekSquint{s}",)]),
    _move(43, "shift_tongue_tip", "6.1", "MW", "x", -1, "right (−x)", "tongue"),
    _move(44, "raise_tongue_tip", "6.1", "MNS", "y", 1, "up", "tongue"),
    _move(45, "thrust_tongue_tip", "6.1", "MW", "z", 1, "forward", "tongue", [("tongueOut",)]),
    _move(46, "raise_tongue", "6.2", "MNS", "y", 1, "up", "tongue"),
    FAPInfo(47, "tongue_roll", "6.3", "AU", "z", 1.0, "none", "(not modelled)"),
    FAPInfo(48, "head_pitch", None, "AU", "x", 1.0, "head", "down (nod)"),
    FAPInfo(49, "head_yaw", None, "AU", "y", 1.0, "head", "left (turn to +x)"),
    FAPInfo(50, "head_roll", None, "AU", "z", 1.0, "head", "right (tilt to −x)"),
    _move(51, "lower_t_midlip_o", "8.1", "MNS", "y", -1, "down", "mouth",
          [("mouthRollUpper",)], _UPPER_UP),
    _move(52, "raise_b_midlip_o", "8.2", "MNS", "y", 1, "up", "mouth",
          [("mouthShrugLower",), ("mouthRollLower",)], _LOWER_DOWN),
    *_lr(53, "stretch_{s}_cornerlip_o", "8.3", "8.4", "MW", "x", 1, -1, "outwards", "mouth",
         [("mouthStretch{s}",)], [("mouthPucker",)]),
    *_lr(55, "lower_t_lip_{s}m_o", "8.5", "8.6", "MNS", "y", -1, -1, "down", "mouth",
         [("mouthRollUpper",)], [("mouthUpperUp{s}",)]),
    *_lr(57, "raise_b_lip_{s}m_o", "8.7", "8.8", "MNS", "y", 1, 1, "up", "mouth",
         [("mouthShrugLower",), ("mouthRollLower",)], [("mouthLowerDown{s}",)]),
    *_lr(59, "raise_{s}_cornerlip_o", "8.3", "8.4", "MNS", "y", 1, 1, "up", "mouth",
         [("mouthSmile{s}",)], [("mouthFrown{s}",)]),
    *_lr(61, "stretch_{s}_nose", "9.1", "9.2", "ENS", "x", 1, -1, "outwards", "nose",
         [("noseSneer{s}",)]),
    _move(63, "raise_nose", "9.3", "ENS", "y", 1, "up", "nose",
          [("noseSneerLeft", "noseSneerRight")]),
    _move(64, "bend_nose", "9.3", "ENS", "x", -1, "right (−x)", "nose"),
    *_lr(65, "raise_{s}_ear", "10.1", "10.2", "ENS", "y", 1, 1, "up", "ears"),
    *_lr(67, "pull_{s}_ear", "10.3", "10.4", "ENS", "x", 1, -1, "outwards", "ears"),
)  # fmt: skip

FAP_TABLE: Mapping[int, FAPInfo] = MappingProxyType({f.number: f for f in _ROWS})
assert tuple(FAP_TABLE) == tuple(range(1, N_FAPS + 1)), "the FAP table must list 1..68"

_BY_NAME = {f.name: f.number for f in _ROWS}


def fap_number(key: int | str) -> int:
    """A FAP's number from its number (int or digit string) or its standard name.

    Raises ``ValueError`` naming the key for anything that is not one of the 68 FAPs.
    """
    if isinstance(key, bool):
        raise ValueError(f"unknown FAP {key!r}: expected a number 1..{N_FAPS} or a FAP name")
    if isinstance(key, int):
        number = key
    elif isinstance(key, str) and key.strip().isdigit():
        number = int(key)
    elif isinstance(key, str) and key.strip() in _BY_NAME:
        return _BY_NAME[key.strip()]
    else:
        raise ValueError(f"unknown FAP {key!r}: expected a number 1..{N_FAPS} or a FAP name")
    if number not in FAP_TABLE:
        raise ValueError(f"unknown FAP number {number}: MPEG-4 defines FAPs 1..{N_FAPS}")
    return number
