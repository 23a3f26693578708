"""The suite runs with jaxtyping's runtime checks on for the whole kabuki_jax package.

tests/conftest.py installs jaxtyping's import hook (beartype, PEP 484's numeric tower) for
``kabuki_jax`` and every subpackage before any test imports it. These tests prove that the hook
is really in force, in the core modules and outside them (``io``, ``texture``), and that the
``unchecked`` fixture really switches it off.
"""

import jaxtyping
import numpy as np
import pytest

from kabuki_jax import camera, io
from kabuki_jax.texture import _texels


def test_the_suite_checks_kabuki_jax_signatures():
    # rotvec_to_matrix reads r[0], r[1], r[2] and does no shape check of its own: only the
    # `Real[ArrayLike, "3"]` annotation rejects a 4-vector, and only when checks are on.
    with pytest.raises(jaxtyping.TypeCheckError, match="rotvec"):
        camera.rotvec_to_matrix(np.zeros(4))
    # A dtype mismatch too: the pose's rotation has to be real, not boolean.
    with pytest.raises(jaxtyping.TypeCheckError, match="rotvec"):
        camera.rotvec_to_matrix(np.zeros(3, bool))
    np.testing.assert_allclose(camera.rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_modules_outside_the_core_are_checked_too():
    # texture: sample_image reads pixels[:, 0] and pixels[:, 1] only, so (n, 3) positions
    # would go through; the `Float[np.ndarray, "n 2"]` annotation refuses them.
    image = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    with pytest.raises(jaxtyping.TypeCheckError, match="pixels"):
        _texels.sample_image(image, np.ones((5, 3)))
    colour, inside = _texels.sample_image(image, np.ones((5, 2)))
    np.testing.assert_array_equal(colour, np.broadcast_to(image[1, 1], (5, 3)))
    assert inside.all()
    # io: check_degenerate's own ValueError is preceded by the annotation's check.
    with pytest.raises(jaxtyping.TypeCheckError, match="xy"):
        io.check_degenerate(np.zeros((3, 3)), ["2.1", "9.3", "3.7"])


@pytest.mark.usefixtures("unchecked")
def test_without_the_checks_the_wrong_shape_goes_through():
    # The same calls, checks off: silently wrong answers (the extra entries are ignored),
    # which is exactly what the checks are there to catch, and the library's own error.
    np.testing.assert_allclose(camera.rotvec_to_matrix(np.zeros(4)), np.eye(3))
    image = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    colour, _ = _texels.sample_image(image, np.ones((5, 3)))
    np.testing.assert_array_equal(colour, np.broadcast_to(image[1, 1], (5, 3)))
    with pytest.raises(ValueError, match=r"xy must have shape \(n, 2\)"):
        io.check_degenerate(np.zeros((3, 3)), ["2.1", "9.3", "3.7"])
