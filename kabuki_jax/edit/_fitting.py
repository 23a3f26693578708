"""The one place where the editor calls the fitting pipeline.

Everything the editor fits goes through these two functions, so that a change of the
pipeline's signature is a change here and nowhere else in :mod:`kabuki_jax.edit`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..face import FaceModel
from ..io import FeaturePoints
from ..pipeline import DEFAULT, FaceFit, KumadoriInput, TextureSettings, fit_drawing
from ..register import FIXABLE_PARAMETERS, RegistrationSettings

__all__ = ["FIXABLE_PARAMETERS", "fit_full", "fit_live"]


def _identity(prior: bool):
    """The identity prior as ``kabuki-jax fit`` sets it by default (on for a head with an
    identity basis), or ``None``: off. The page starts with it off (``edit --prior``: on):
    a live refit per drag with it recompiles whenever the drawn outline changes its bucket
    (``benchmarks/RESULTS_edit.md``: p90 6 s against 130 ms)."""
    return DEFAULT if prior else None


def fit_live(
    image: np.ndarray,
    points: FeaturePoints,
    *,
    head: FaceModel,
    fix: Mapping[str, float] | None,
    prior: bool = False,
) -> FaceFit:
    """Registration and deformation only (no texture): what a drag needs (paper fig. 6).

    ``prior``: fit the head's identity prior with the pose first (issue 9 §1); the points'
    drawn outline, if any, is matched to the head's occluding contour there.
    """
    registration = RegistrationSettings(fix=dict(fix or {}) or None)
    return fit_drawing(
        image,
        points,
        head=head,
        registration=registration,
        texture=None,
        identity=_identity(prior),
    )


def fit_full(
    image: np.ndarray,
    points: FeaturePoints,
    *,
    head: FaceModel,
    fix: Mapping[str, float] | None,
    prior: bool = False,
    kumadori: KumadoriInput | None = None,
    texture_size: int = 1024,
) -> FaceFit:
    """The whole fit, texture (and Kumadori make-up) included, as ``kabuki-jax fit`` runs it."""
    return fit_drawing(
        image,
        points,
        head=head,
        registration=RegistrationSettings(fix=dict(fix or {}) or None),
        texture=TextureSettings(size=texture_size),
        identity=_identity(prior),
        kumadori=kumadori,
    )
