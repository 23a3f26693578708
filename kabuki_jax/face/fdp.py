"""The MPEG-4 facial definition point (FDP) table.

Facts from ISO/IEC 14496-2 Annex C, as tabulated in J. Ahlberg, *CANDIDE-3 — an updated
parameterised face* (LiTH-ISY-R-2326, 2001), Appendix B. Left and right are the subject's own:
in a head model that looks along +z with y up, the subject's left is +x, which is the viewer's
right in a frontal drawing.

This module is pure data (no arrays, no JAX) so that every layer (file parsing, the head
model, registration) can share one table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "FDP_TABLE",
    "IBUG68_TO_MPEG4",
    "FDPInfo",
    "fdp_group",
    "fdp_names",
    "mirror_name",
    "validate_fdp_name",
]


@dataclasses.dataclass(frozen=True)
class FDPInfo:
    """One MPEG-4 feature point: its name ("3.12"), description, and mirror partner.

    ``mirror`` is the name of the left/right partner, or ``None`` for a point on the symmetry
    plane x = 0 (and for the unpaired tongue/teeth points, see ``plane``).
    """

    name: str
    description: str
    mirror: str | None
    plane: bool

    @property
    def group(self) -> int:
        return int(self.name.split(".")[0])

    @property
    def side(self) -> str:
        """ "left", "right" or "centre" (the subject's own side)."""
        if self.plane or self.mirror is None:
            return "centre"
        return "left" if _LEFT_BY_NAME[self.name] else "right"


# (name, description, mirror or None, is_left) ; plane points have mirror None and is_left None.
_ROWS: tuple[tuple[str, str, str | None, bool | None], ...] = (
    ("2.1", "bottom of the chin", None, None),
    ("2.2", "middle point of inner upper lip contour", None, None),
    ("2.3", "middle point of inner lower lip contour", None, None),
    ("2.4", "left corner of inner lip contour", "2.5", True),
    ("2.5", "right corner of inner lip contour", "2.4", False),
    ("2.6", "midpoint between 2.2 and 2.4 on the inner upper lip contour (left)", "2.7", True),
    ("2.7", "midpoint between 2.2 and 2.5 on the inner upper lip contour (right)", "2.6", False),
    ("2.8", "midpoint between 2.3 and 2.4 on the inner lower lip contour (left)", "2.9", True),
    ("2.9", "midpoint between 2.3 and 2.5 on the inner lower lip contour (right)", "2.8", False),
    ("2.10", "chin boss", None, None),
    ("2.11", "chin left corner", "2.12", True),
    ("2.12", "chin right corner", "2.11", False),
    ("2.13", "left corner of jaw bone", "2.14", True),
    ("2.14", "right corner of jaw bone", "2.13", False),
    ("3.1", "centre of upper inner left eyelid", "3.2", True),
    ("3.2", "centre of upper inner right eyelid", "3.1", False),
    ("3.3", "centre of lower inner left eyelid", "3.4", True),
    ("3.4", "centre of lower inner right eyelid", "3.3", False),
    ("3.5", "centre of the pupil of the left eye", "3.6", True),
    ("3.6", "centre of the pupil of the right eye", "3.5", False),
    ("3.7", "outer corner of left eye", "3.12", True),
    ("3.8", "inner corner of right eye", "3.11", False),
    ("3.9", "centre of lower outer left eyelid", "3.10", True),
    ("3.10", "centre of lower outer right eyelid", "3.9", False),
    ("3.11", "inner corner of left eye", "3.8", True),
    ("3.12", "outer corner of right eye", "3.7", False),
    ("3.13", "centre of upper outer left eyelid", "3.14", True),
    ("3.14", "centre of upper outer right eyelid", "3.13", False),
    ("4.1", "inner corner of left eyebrow", "4.2", True),
    ("4.2", "inner corner of right eyebrow", "4.1", False),
    ("4.3", "uppermost point of the left eyebrow", "4.4", True),
    ("4.4", "uppermost point of the right eyebrow", "4.3", False),
    ("4.5", "outer corner of left eyebrow", "4.6", True),
    ("4.6", "outer corner of right eyebrow", "4.5", False),
    ("5.1", "centre of the left cheek", "5.2", True),
    ("5.2", "centre of the right cheek", "5.1", False),
    ("5.3", "left cheek bone", "5.4", True),
    ("5.4", "right cheek bone", "5.3", False),
    ("6.1", "tip of the tongue", None, None),
    ("6.2", "centre of the tongue body", None, None),
    ("6.3", "left border of the tongue", "6.4", True),
    ("6.4", "right border of the tongue", "6.3", False),
    ("7.1", "top of spine (centre of head rotation)", None, None),
    ("8.1", "middle point of outer upper lip contour", None, None),
    ("8.2", "middle point of outer lower lip contour", None, None),
    ("8.3", "left corner of outer lip contour", "8.4", True),
    ("8.4", "right corner of outer lip contour", "8.3", False),
    ("8.5", "midpoint between 8.1 and 8.3 on the outer upper lip contour (left)", "8.6", True),
    ("8.6", "midpoint between 8.1 and 8.4 on the outer upper lip contour (right)", "8.5", False),
    ("8.7", "midpoint between 8.2 and 8.3 on the outer lower lip contour (left)", "8.8", True),
    ("8.8", "midpoint between 8.2 and 8.4 on the outer lower lip contour (right)", "8.7", False),
    ("8.9", "uppermost point of right outer lip contour (Cupid's bow)", "8.10", False),
    ("8.10", "uppermost point of left outer lip contour (Cupid's bow)", "8.9", True),
    ("9.1", "left nostril border", "9.2", True),
    ("9.2", "right nostril border", "9.1", False),
    ("9.3", "nose tip", None, None),
    ("9.4", "bottom right edge of nose", "9.5", False),
    ("9.5", "bottom left edge of nose", "9.4", True),
    ("9.6", "right upper edge of nose bone", "9.7", False),
    ("9.7", "left upper edge of nose bone", "9.6", True),
    ("9.8", "bottom of the upper central incisors", None, None),
    ("9.9", "top of the lower central incisors", None, None),
    ("9.10", "bottom of the upper teeth (left side)", "9.11", True),
    ("9.11", "bottom of the upper teeth (right side)", "9.10", False),
    ("9.12", "middle lower edge of nose bone (nose bump)", None, None),
    ("9.13", "left lower edge of nose bone", "9.14", True),
    ("9.14", "right lower edge of nose bone", "9.13", False),
    ("9.15", "bottom middle edge of nose", None, None),
    ("10.1", "top of left ear", "10.2", True),
    ("10.2", "top of right ear", "10.1", False),
    ("10.3", "back of left ear", "10.4", True),
    ("10.4", "back of right ear", "10.3", False),
    ("10.5", "bottom of left ear lobe", "10.6", True),
    ("10.6", "bottom of right ear lobe", "10.5", False),
    ("10.7", "lower contact point between left ear and face", "10.8", True),
    ("10.8", "lower contact point between right ear and face", "10.7", False),
    ("10.9", "upper contact point between left ear and face", "10.10", True),
    ("10.10", "upper contact point between right ear and face", "10.9", False),
    ("11.1", "middle border between hair and forehead", None, None),
    ("11.2", "right border between hair and forehead", "11.3", False),
    ("11.3", "left border between hair and forehead", "11.2", True),
    ("11.4", "top of skull", None, None),
    ("11.5", "hair thickness over 11.4", None, None),
    ("11.6", "back of skull", None, None),
)

_LEFT_BY_NAME = {name: bool(left) for name, _, _, left in _ROWS}

FDP_TABLE: Mapping[str, FDPInfo] = MappingProxyType(
    {
        name: FDPInfo(name=name, description=desc, mirror=mirror, plane=left is None)
        for name, desc, mirror, left in _ROWS
    }
)
"""Every MPEG-4 FDP of groups 2–11, by name, in standard order."""

IBUG68_TO_MPEG4: Mapping[int, str] = MappingProxyType(
    {
        9: "2.1",
        18: "4.6",
        20: "4.4",
        22: "4.2",
        23: "4.1",
        25: "4.3",
        27: "4.5",
        31: "9.3",
        34: "9.15",
        37: "3.12",
        40: "3.8",
        43: "3.11",
        46: "3.7",
        49: "8.4",
        52: "8.1",
        55: "8.3",
        58: "8.2",
        63: "2.2",
        67: "2.3",
    }
)
"""iBUG-68 landmark number (1-based, as in ``.pts`` files) → MPEG-4 FDP name."""


def fdp_names(groups: tuple[int, ...] | None = None) -> tuple[str, ...]:
    """All FDP names in standard order, optionally restricted to some groups."""
    return tuple(n for n in FDP_TABLE if groups is None or FDP_TABLE[n].group in groups)


def fdp_group(name: str) -> int:
    """The group number of an FDP name ("3.12" → 3)."""
    return validate_fdp_name(name).group


def mirror_name(name: str) -> str:
    """The left/right partner of ``name``; plane points are their own mirror."""
    info = validate_fdp_name(name)
    return info.mirror if info.mirror is not None else info.name


def validate_fdp_name(name: str) -> FDPInfo:
    """Look up ``name`` or raise a ``ValueError`` that says what is wrong."""
    if not isinstance(name, str):
        raise ValueError(f"FDP name must be a string like '3.12', not {type(name).__name__}")
    try:
        return FDP_TABLE[name]
    except KeyError:
        raise ValueError(
            f"unknown MPEG-4 feature point {name!r}; expected a name like '2.1' or '3.12' "
            f"(groups 2–11, see kabuki_jax.face.FDP_TABLE)"
        ) from None
