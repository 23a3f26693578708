"""Hand-made paper for the demo pictures: a warm ground with mottling, grain and fibres."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["PAPER", "paper"]

PAPER = (236, 225, 199)
"""The paper's mean colour (RGB): the cream of aged kōzo paper."""


def paper(
    shape: tuple[int, int], rng: np.random.Generator, *, base=PAPER, strength: float = 1.0
) -> np.ndarray:
    """An (h, w, 3) float32 RGB image in [0, 1] of paper with slight fibre noise.

    Three scales of texture, each faint: broad mottling (uneven sizing of the sheet), fine
    grain, and scattered short fibres a little lighter or darker than the ground. ``strength``
    scales all three (0 gives the flat ``base`` colour).
    """
    h, w = shape
    ground = np.broadcast_to(np.asarray(base, np.float32) / 255.0, (h, w, 3)).copy()
    coarse = rng.standard_normal((max(2, h // 48), max(2, w // 48))).astype(np.float32)
    mottle = cv2.GaussianBlur(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 6)
    grain = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 0.7)
    fibres = np.zeros((h, w), np.float32)
    count = int(h * w / 900)
    starts = rng.uniform((0, 0), (w, h), size=(count, 2))
    angles = rng.uniform(0, np.pi, size=count)
    lengths = rng.uniform(4, 22, size=count)
    bends = rng.normal(0, 0.35, size=count)
    tones = rng.choice((-1.0, 1.0), size=count, p=(0.6, 0.4)) * rng.uniform(0.4, 1.0, count)
    t = np.linspace(0, 1, 6)[:, None]
    for s, a, n, b, tone in zip(starts, angles, lengths, bends, tones, strict=True):
        # A fibre is a short, slightly curved hair: its direction turns by `b` along it.
        phi = a + b * t
        pts = s + n * np.cumsum(np.concatenate([np.cos(phi), np.sin(phi)], axis=1) / 6, axis=0)
        cv2.polylines(
            fibres, [np.round(pts * 16).astype(np.int32)], False, float(tone), 1, cv2.LINE_AA, 4
        )
    texture = 0.012 * mottle / max(float(np.abs(mottle).max()), 1e-6)
    texture = texture + 0.006 * grain + 0.03 * fibres
    out = ground * (1.0 + strength * texture[..., None])
    # Fibres lighten or darken; a touch of warmth in the dark ones, like lignin.
    out[..., 2] -= strength * 0.01 * np.maximum(-fibres, 0)
    return np.clip(out, 0.0, 1.0)
