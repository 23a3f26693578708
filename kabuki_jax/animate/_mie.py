"""The embedded Kabuki *mie*: the actor's frozen climactic pose, as an MPEG-4 FAP sequence.

About 3 s at 25 fps. The head swings to the subject's left, whips back across with a roll and
snaps down in a nod; on the snap the brows rise and knit, the eyes open wide and cross (the
*nirami* glare: each eyeball turns towards the nose), the mouth opens square and turns down
at the corners, nostrils flare and cheeks lift; then the pose freezes, with the slight
tremor of held tension. Values are in FAPU of whatever face plays it, so the same sequence
fits every fitted print.
"""

from __future__ import annotations

import numpy as np

from ._faps import N_FAPS
from ._sequence import FapSequence

__all__ = ["MIE_KEYS", "mie_sequence"]

_SNAP = 1.15  # seconds: the moment the pose locks

# FAP number → keyframes (seconds, value). Values in FAPU (AU = 1e-5 rad for rotations).
MIE_KEYS: dict[int, tuple[tuple[float, float], ...]] = {
    # head: swing left, whip back to the right with a roll, nod down on the snap
    49: ((0.0, 0.0), (0.55, 30000.0), (0.95, -9000.0), (_SNAP, -7000.0)),
    50: ((0.0, 0.0), (0.55, -4000.0), (0.95, 9000.0), (_SNAP, 6000.0)),
    48: ((0.0, 0.0), (0.55, -3000.0), (0.95, -6000.0), (_SNAP, 10000.0), (1.35, 8000.0)),
    # mouth opens square, lower lip down, corners turned down and pulled wide
    3: ((0.0, 0.0), (0.8, 150.0), (_SNAP, 1000.0), (1.35, 950.0)),
    5: ((0.0, 0.0), (0.8, 0.0), (_SNAP, -220.0)),
    52: ((0.0, 0.0), (0.8, 0.0), (_SNAP, -220.0)),
    12: ((0.0, 0.0), (0.8, -40.0), (_SNAP, -260.0)),
    13: ((0.0, 0.0), (0.8, -40.0), (_SNAP, -260.0)),
    59: ((0.0, 0.0), (0.8, -40.0), (_SNAP, -260.0)),
    60: ((0.0, 0.0), (0.8, -40.0), (_SNAP, -260.0)),
    6: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 90.0)),
    7: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 90.0)),
    53: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 90.0)),
    54: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 90.0)),
    # brows rise and knit
    31: ((0.0, 0.0), (0.6, 25.0), (_SNAP, 75.0)),
    32: ((0.0, 0.0), (0.6, 25.0), (_SNAP, 75.0)),
    33: ((0.0, 0.0), (0.6, 25.0), (_SNAP, 75.0)),
    34: ((0.0, 0.0), (0.6, 25.0), (_SNAP, 75.0)),
    35: ((0.0, 0.0), (0.6, 40.0), (_SNAP, 130.0)),
    36: ((0.0, 0.0), (0.6, 40.0), (_SNAP, 130.0)),
    37: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 40.0)),
    38: ((0.0, 0.0), (0.8, 0.0), (_SNAP, 40.0)),
    # eyes wide open, lower lids tense, eyeballs cross towards the nose
    19: ((0.0, 0.0), (0.8, -80.0), (_SNAP, -320.0)),
    20: ((0.0, 0.0), (0.8, -80.0), (_SNAP, -320.0)),
    21: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 90.0)),
    22: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 90.0)),
    23: ((0.0, 0.0), (0.95, 0.0), (_SNAP, -30000.0)),
    24: ((0.0, 0.0), (0.95, 0.0), (_SNAP, 30000.0)),
    # nostrils flare, cheeks lift
    61: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 70.0)),
    62: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 70.0)),
    41: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 80.0)),
    42: ((0.0, 0.0), (0.9, 0.0), (_SNAP, 80.0)),
}

# The held tension after the snap: a small, slow tremor of the head (AU) on top of the freeze.
_TREMOR = {49: 400.0, 48: 300.0}


def _ease(times: np.ndarray, keys) -> np.ndarray:
    """Piecewise smoothstep between keyframes, held after the last one."""
    kt = np.array([k[0] for k in keys])
    kv = np.array([k[1] for k in keys])
    out = np.full(times.shape, kv[-1])
    for a in range(len(kt) - 1):
        sel = (times >= kt[a]) & (times < kt[a + 1])
        u = (times[sel] - kt[a]) / (kt[a + 1] - kt[a])
        s = u * u * (3 - 2 * u)
        out[sel] = kv[a] + (kv[a + 1] - kv[a]) * s
    out[times < kt[0]] = kv[0]
    return out


def mie_sequence(fps: float = 25.0, seconds: float = 3.0) -> FapSequence:
    """The embedded *mie* (module docstring) as FAP values, ``seconds`` long at ``fps``.

    Frame 0 is the neutral face.
    """
    n = max(2, round(seconds * fps))
    t = np.arange(n) / float(fps)
    values = np.zeros((n, N_FAPS))
    for number, keys in MIE_KEYS.items():
        values[:, number - 1] = _ease(t, keys)
    held = np.clip((t - _SNAP - 0.25) / 0.5, 0.0, 1.0)
    for number, amp in _TREMOR.items():
        values[:, number - 1] += held * amp * np.sin(2 * np.pi * 1.7 * (t - _SNAP) + number)
    return FapSequence(values, fps=fps, name="mie")
