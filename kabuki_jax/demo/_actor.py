"""The demo "actor": the generic head given a strong, stage-ready face.

The embedded demo needs a face that is clearly *not* the generic head, so that fitting the
generic head to drawings of it (Xu, Akama & Tanaka, §3) has visible work to do, and whose true
3D shape is known, so that the fitted result can be checked against it.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from jaxtyping import Float

from ..face import load_head

__all__ = ["DEMO_SHAPE_WEIGHTS", "demo_face"]

DEMO_SHAPE_WEIGHTS: Mapping[str, float] = MappingProxyType(
    {
        "chin-prominent-incr": 0.7,
        "chin-width-incr": 0.4,
        "head-square": 0.6,
        "eyebrows-trans-up": 0.6,
        "mouth-scale-horiz-incr": 0.5,
        "nose-hump-incr": 0.6,
        "nose-scale-vert-incr": 0.3,
        "l-cheek-bones-incr": 0.5,
        "r-cheek-bones-incr": 0.5,
    }
)
"""MakeHuman shape-target weights of the demo actor (seed 0): strong chin, square jaw, raised
brows, wide mouth, a hooked nose and high cheek bones — an aragoto hero's face."""

# Per-target spread of the seeded variations: small enough that every seed keeps the same
# character (and the same visible feature points), large enough to change the fit's target.
_SEED_SPREAD = 0.15


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def demo_shape_weights(seed: int = 0) -> dict[str, float]:
    """The shape-target weights of the actor for ``seed`` (``DEMO_SHAPE_WEIGHTS`` for 0)."""
    seed = _check_seed(seed)
    weights = dict(DEMO_SHAPE_WEIGHTS)
    if seed:
        rng = np.random.default_rng(seed)
        jitter = rng.uniform(-_SEED_SPREAD, _SEED_SPREAD, size=len(weights))
        weights = {k: float(w + d) for (k, w), d in zip(weights.items(), jitter, strict=True)}
    return weights


def demo_face(seed: int = 0) -> Float[np.ndarray, "V 3"]:
    """The demo actor's face: the generic head morphed by a fixed set of shape targets.

    Parameters
    ----------
    seed
        0 gives the canonical actor (:data:`DEMO_SHAPE_WEIGHTS`); other non-negative seeds
        vary each weight by up to ±0.15, deterministically.

    Returns
    -------
    (V, 3) float32
        Vertex positions in the MakeHuman head's frame and topology (metres, y up, face along +z,
        subject's left at +x); ``load_head("makehuman").fdp`` indexes its feature points.

    Raises
    ------
    ValueError
        If ``seed`` is not a non-negative integer.

    Examples
    --------
    >>> from kabuki_jax import demo
    >>> demo.demo_face().shape
    (5021, 3)
    """
    return load_head("makehuman").morph(demo_shape_weights(seed))
