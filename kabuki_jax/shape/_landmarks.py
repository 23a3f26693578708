"""The iBUG-68 (Multi-PIE) landmark scheme and its crosswalk to MPEG-4 and to head vertices.

A ``.pts`` file from a common landmark detector (dlib, face-alignment, 300-W annotations) holds
68 points in the iBUG order, numbered 1–68 from the *subject's right* (the viewer's left):

======  ==========================  ========================================================
iBUG    what                        how kabuki_jax uses it
======  ==========================  ========================================================
1–17    jaw line, right ear → chin  **outline points**: silhouette, not surface points; they
        → left ear                  are matched to the head's occluding contour in the pose
                                    (:func:`kabuki_jax.shape.match_outline`); 9 is the chin
                                    (FDP 2.1) and also fits as a vertex point when frontal
18–22   right brow, outer → inner   vertex points (18 = 4.6, 20 = 4.4, 22 = 4.2)
23–27   left brow, inner → outer    vertex points (23 = 4.1, 25 = 4.3, 27 = 4.5)
28–31   nose bridge → tip           vertex points on x = 0 (31 = 9.3)
32–36   nostrils, right → left      vertex points (34 = 9.15, on x = 0)
37–42   right eye, from the outer   vertex points (37 = 3.12, 40 = 3.8)
        corner, upper lid first
43–48   left eye, from the inner    vertex points (43 = 3.11, 46 = 3.7)
        corner
49–60   outer lip contour, from     vertex points (49 = 8.4, 52 = 8.1, 55 = 8.3, 58 = 8.2)
        the right corner
61–68   inner lip contour           vertex points (63 = 2.2, 67 = 2.3)
======  ==========================  ========================================================

The inner 51 (18–68) are *vertex points*: each names one head vertex, given per head as
:attr:`kabuki_jax.face.FaceModel.ibug68` (ICT: the upstream landmark vertices; MakeHuman: the
ICT landmarks carried over by a landmark warp and snapped mirror-consistently, the 19 crosswalk
points being exactly the MakeHuman FDP vertices; built by ``tools/build_ict_head.py``). The
19 points with an MPEG-4 name are :data:`kabuki_jax.face.IBUG68_TO_MPEG4`.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "IBUG68_INNER",
    "IBUG68_MIRROR",
    "IBUG68_OUTLINE",
    "IBUG68_PLANE",
    "LANDMARK_SPREAD",
    "LANDMARK_SPREAD_MIN",
    "LANDMARK_STD",
]


def _mirror_table() -> dict[int, int]:
    table = {i: 18 - i for i in range(1, 18)}
    for a, b in (
        (18, 27), (19, 26), (20, 25), (21, 24), (22, 23), (32, 36), (33, 35), (37, 46),
        (38, 45), (39, 44), (40, 43), (41, 48), (42, 47), (49, 55), (50, 54), (51, 53),
        (56, 60), (57, 59), (61, 65), (62, 64), (66, 68),
    ):  # fmt: skip
        table[a], table[b] = b, a
    for i in (28, 29, 30, 31, 34, 52, 58, 63, 67):
        table[i] = i
    return dict(sorted(table.items()))


IBUG68_MIRROR: Mapping[int, int] = MappingProxyType(_mirror_table())
"""iBUG number (1-based) → its left/right partner's number (itself on the symmetry plane)."""

IBUG68_PLANE: tuple[int, ...] = tuple(i for i, j in IBUG68_MIRROR.items() if i == j)
"""iBUG numbers on the symmetry plane."""

IBUG68_OUTLINE: tuple[int, ...] = tuple(range(1, 18))
"""The jaw-line points, used as outline (silhouette) points."""

IBUG68_INNER: tuple[int, ...] = tuple(range(18, 69))
"""The 51 inner points, used as vertex points."""

#: The default :attr:`IdentitySettings.landmark_std` (metres): the RMS disagreement per
#: coordinate of the MakeHuman and ICT heads' 19 iBUG-crosswalk points after a similarity
#: (``tests/test_heads.py`` measures it), i.e. how far two careful definitions of the same
#: landmarks differ, which a drawing's clicks inherit.
LANDMARK_STD = 4.2e-3

#: Each crosswalk landmark's own spread (metres): the two heads' disagreement at that point,
#: per coordinate (``‖a − b‖ / √3`` after the same similarity; ``tests/test_heads.py``
#: measures it). Its RMS over the 19 points is :data:`LANDMARK_STD`. The two heads agree on
#: the nose and the mouth to 1–1.5 mm and disagree on the brows by 6–8 mm: a drawing's brow
#: point says little about where the head's brow vertex belongs. Only these 19 points are two
#: independent definitions (the MakeHuman head's FDPs and the ICT scans' landmarks); every
#: other point takes :data:`LANDMARK_STD`.
LANDMARK_SPREAD: Mapping[str, float] = MappingProxyType(
    {
        "2.1": 4.40e-3,
        "4.6": 5.69e-3, "4.5": 5.69e-3,
        "4.4": 5.69e-3, "4.3": 5.69e-3,
        "4.2": 7.60e-3, "4.1": 7.60e-3,
        "9.3": 1.03e-3,
        "9.15": 1.17e-3,
        "3.12": 2.80e-3, "3.7": 2.80e-3,
        "3.8": 4.00e-3, "3.11": 4.00e-3,
        "8.4": 1.45e-3, "8.3": 1.45e-3,
        "8.1": 2.29e-3,
        "8.2": 3.62e-3,
        "2.2": 0.94e-3,
        "2.3": 1.31e-3,
    }
)  # fmt: skip

#: The least spread (metres) a point is given (:attr:`~kabuki_jax.shape.ShapeHead.spread`):
#: each entry of :data:`LANDMARK_SPREAD` is one 3D sample of a definition's spread, and where
#: it measured 0.9–1.5 mm (nose tip, nostrils, mouth corners, inner lips) its 95 % upper
#: confidence bound (χ² with 3 degrees of freedom) is about 3 mm. Measured on held-out faces
#: (``benchmarks/RESULTS_fidelity.md``): the raw spreads and this floor fit cross-model faces
#: alike (60 Surrey faces, ICT head: 0.748/0.710/0.733× against 0.740/0.706/0.732× the rigid
#: MakeHuman head at 0/45/90°), but the raw ones weigh the nose and the mouth up to 17× a
#: common point and cost more where a drawing follows the head's own definitions (MakeHuman
#: morph targets, MakeHuman head: 0.885× against 0.855× at 0°; 0.849× with one spread).
LANDMARK_SPREAD_MIN = 3e-3
