"""The suite runs with jaxtyping's runtime checks on (tests/conftest.py's import hook)."""

import jaxtyping
import numpy as np
import pytest

from kabuki_jax import camera


def test_the_suite_checks_kabuki_jax_signatures():
    # rotvec_to_matrix reads r[0], r[1], r[2] and does no shape check of its own: only the
    # `Real[ArrayLike, "3"]` annotation rejects a 4-vector, and only when checks are on.
    with pytest.raises(jaxtyping.TypeCheckError, match="rotvec"):
        camera.rotvec_to_matrix(np.zeros(4))
    # A dtype mismatch too: the pose's rotation has to be real, not boolean.
    with pytest.raises(jaxtyping.TypeCheckError, match="rotvec"):
        camera.rotvec_to_matrix(np.zeros(3, bool))
    np.testing.assert_allclose(camera.rotvec_to_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.usefixtures("unchecked")
def test_without_the_checks_the_wrong_shape_goes_through():
    # The same call, checks off: a silently wrong answer (the 4th entry is ignored), which is
    # exactly what the checks are there to catch.
    np.testing.assert_allclose(camera.rotvec_to_matrix(np.zeros(4)), np.eye(3))
