"""Tests for kabuki_jax.camera: angle conventions, both projections, transforms, errors."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kabuki_jax.camera import (
    Pose,
    euler_to_matrix,
    euler_to_rotvec,
    matrix_to_euler,
    project,
    rotvec_to_matrix,
    view_depth,
)

ANGLES = [
    (0.0, 0.0, 0.0),
    (35.0, 10.0, -5.0),
    (-60.0, -8.0, 12.0),
    (90.0, 5.0, 3.0),
    (-170.0, 80.0, 179.0),
]

# A few model points (metres): nose tip, the subject's left and right eye corners, chin, forehead.
NOSE = np.array([0.0, 0.0, 0.1])
LEFT_EYE = np.array([0.045, 0.035, 0.05])  # subject's left: +x
RIGHT_EYE = np.array([-0.045, 0.035, 0.05])
CHIN = np.array([0.0, -0.09, 0.06])
POINTS = np.stack([NOSE, LEFT_EYE, RIGHT_EYE, CHIN, [0.0, 0.1, 0.07]])


def reference_matrix(yaw, pitch, roll):
    """The documented convention, R = R_y(-yaw) R_x(-pitch) R_z(roll), built by scipy."""
    return Rotation.from_euler("YXZ", [-yaw, -pitch, roll], degrees=True).as_matrix()


def reference_ortho(R, t, s, points):
    pc = points @ R.T
    return np.asarray(t) + s * np.stack([pc[:, 0], -pc[:, 1]], axis=1)


def reference_pinhole(R, T, f, c, points):
    """Camera at the origin looking along -z, image y down."""
    x = points @ R.T + T
    depth = -x[:, 2]
    return np.stack([c[0] + f * x[:, 0] / depth, c[1] - f * x[:, 1] / depth], axis=1)


@pytest.mark.parametrize("angles", ANGLES)
def test_euler_matrix_matches_documented_convention(angles):
    R_ref = reference_matrix(*angles)
    np.testing.assert_allclose(euler_to_matrix(*angles), R_ref, atol=1e-14)
    pose = Pose.from_yaw_pitch_roll(*angles)
    np.testing.assert_allclose(pose.matrix(), R_ref, atol=1e-14)
    # Same rotation vector as scipy's (both pick the angle in [0, π]).
    np.testing.assert_allclose(pose.rotvec, Rotation.from_matrix(R_ref).as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(matrix_to_euler(R_ref), angles, atol=1e-10)
    np.testing.assert_allclose(pose.yaw_pitch_roll_deg(), angles, atol=1e-10)


@pytest.mark.parametrize(
    "rotvec", [[0.0, 0.0, 0.0], [1e-9, -2e-9, 3e-9], [0.3, -0.2, 0.1], [0.0, np.pi - 1e-6, 0.0]]
)
def test_rotvec_to_matrix_matches_scipy(rotvec):
    np.testing.assert_allclose(
        rotvec_to_matrix(jnp.array(rotvec)), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-13
    )


def test_rotvec_gradient_is_finite_at_identity():
    g = jax.jacfwd(rotvec_to_matrix)(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    # d R / d r_z at the identity is the generator [[0,-1,0],[1,0,0],[0,0,0]].
    np.testing.assert_allclose(g[..., 2], [[0, -1, 0], [1, 0, 0], [0, 0, 0]], atol=1e-12)
    g_rv = jax.grad(lambda a: euler_to_rotvec(a, 0.0, 0.0)[1])(0.0)
    np.testing.assert_allclose(g_rv, -np.pi / 180, rtol=1e-10)


def test_image_conventions():
    frontal = Pose.from_yaw_pitch_roll(0.0, t=(100.0, 100.0), scale=1000.0)
    q = np.asarray(project(frontal, POINTS))
    # The subject's left eye is on the viewer's right; up in the model is up in the image.
    assert q[1, 0] > q[0, 0] > q[2, 0]
    assert q[1, 1] < q[0, 1] < q[3, 1]
    np.testing.assert_allclose(q[0], [100.0, 100.0], atol=1e-12)

    yawed = np.asarray(
        project(Pose.from_yaw_pitch_roll(30.0, t=(100.0, 100.0), scale=1000.0), POINTS)
    )
    assert yawed[0, 0] < q[0, 0]  # yaw > 0: the nose moves to the viewer's left ...
    depth = np.asarray(view_depth(Pose.from_yaw_pitch_roll(30.0), POINTS))
    assert depth[1] < depth[2]  # ... and the subject's left side comes nearer

    pitched = np.asarray(
        project(Pose.from_yaw_pitch_roll(0.0, 20.0, t=(100.0, 100.0), scale=1e3), POINTS)
    )
    assert pitched[0, 1] < q[0, 1]  # pitch > 0: chin up, the nose rises in the image

    rolled = np.asarray(
        project(Pose.from_yaw_pitch_roll(0.0, 0.0, 20.0, t=(100.0, 100.0), scale=1e3), POINTS)
    )
    assert rolled[1, 1] < q[1, 1] and rolled[2, 1] > q[2, 1]  # roll > 0: the left eye goes up

    profile = Pose.from_yaw_pitch_roll(90.0)
    # yaw = 90°: we look at the subject's left cheek; the nose points to the viewer's left.
    np.testing.assert_allclose(view_depth(profile, np.eye(3)), [-1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("angles", ANGLES[:4])
def test_orthographic_projection_matches_reference(angles):
    pose = Pose.from_yaw_pitch_roll(*angles, t=(256.0, 300.0), scale=2000.0)
    expected = reference_ortho(reference_matrix(*angles), (256.0, 300.0), 2000.0, POINTS)
    np.testing.assert_allclose(project(pose, POINTS), expected, atol=1e-9)
    np.testing.assert_allclose(
        view_depth(pose, POINTS), -(POINTS @ reference_matrix(*angles).T)[:, 2], atol=1e-14
    )


@pytest.mark.parametrize("angles", ANGLES[:4])
def test_perspective_projection_is_a_pinhole(angles):
    f, c = 1500.0, np.array([250.0, 260.0])
    pose = Pose.from_yaw_pitch_roll(
        *angles, t=(300.0, 200.0), scale=2000.0, focal=f, principal_point=c
    )
    T = np.asarray(pose.translation_3d())
    np.testing.assert_allclose(T[2], -f / 2000.0, rtol=1e-14)  # origin at depth f / s
    expected = reference_pinhole(reference_matrix(*angles), T, f, c, POINTS)
    np.testing.assert_allclose(project(pose, POINTS), expected, atol=1e-9)
    # t is where the model origin lands.
    np.testing.assert_allclose(project(pose, np.zeros((1, 3)))[0], [300.0, 200.0], atol=1e-12)
    # A large focal tends to the orthographic camera.
    far = Pose.from_yaw_pitch_roll(
        *angles, t=(300.0, 200.0), scale=2000.0, focal=1e12, principal_point=c
    )
    ortho = Pose.from_yaw_pitch_roll(*angles, t=(300.0, 200.0), scale=2000.0)
    assert not ortho.is_perspective and far.is_perspective
    np.testing.assert_allclose(project(far, POINTS), project(ortho, POINTS), atol=1e-6)


def test_jit_vmap_grad():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-60, 60, size=(5, 3))
    focal = np.array([np.inf, 1500.0, np.inf, 900.0, 3000.0])
    t, c, s = np.array([10.0, 20.0]), np.zeros(2), 500.0

    def make(a, f):
        return Pose.from_yaw_pitch_roll(a[0], a[1], a[2], t=t, scale=s, focal=f)

    batched = jax.vmap(lambda a, f: project(make(a, f), POINTS))(angles, focal)
    for i in range(5):
        R = reference_matrix(*angles[i])
        if np.isinf(focal[i]):
            expected = reference_ortho(R, t, s, POINTS)
        else:
            T = np.array([(t[0] - c[0]) / s, -(t[1] - c[1]) / s, -focal[i] / s])
            expected = reference_pinhole(R, T, focal[i], c, POINTS)
        np.testing.assert_allclose(batched[i], expected, atol=1e-9)
    pose = make(angles[1], focal[1])
    np.testing.assert_allclose(
        eqx.filter_jit(project)(pose, POINTS), project(pose, POINTS), atol=1e-12
    )

    def loss(rotvec, scale, focal):
        return jnp.sum(project(Pose(rotvec, jnp.zeros(2), scale, focal), POINTS) ** 2)

    for f in (jnp.inf, 1500.0):
        grads = jax.grad(loss, argnums=(0, 1, 2))(jnp.zeros(3), 500.0, f)
        assert all(np.all(np.isfinite(g)) for g in grads)
    # Check one derivative against a central difference.
    h, r = 1e-6, np.array([0.2, 0.1, -0.3])
    step = np.array([0.0, h, 0.0])
    numeric = (loss(r + step, 500.0, 1500.0) - loss(r - step, 500.0, 1500.0)) / (2 * h)
    analytic = jax.grad(loss)(r, 500.0, 1500.0)[1]
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6)


def test_float32_is_kept():
    pose = Pose.from_yaw_pitch_roll(
        np.float32(30.0), t=np.zeros(2, np.float32), scale=np.float32(2.0)
    )
    assert pose.rotvec.dtype == pose.scale.dtype == pose.focal.dtype == jnp.float32
    q = project(pose, POINTS.astype(np.float32))
    assert q.dtype == jnp.float32
    np.testing.assert_allclose(
        q, reference_ortho(reference_matrix(30, 0, 0), (0, 0), 2.0, POINTS), atol=1e-6
    )
    # Integers become the default float.
    assert Pose(np.zeros(3, int), np.zeros(2, int), 1).scale.dtype == jnp.float64


@pytest.mark.usefixtures("unchecked")  # the library's own messages, as users see them
def test_pose_errors():
    with pytest.raises(ValueError, match="`rotvec` should have shape"):
        Pose(np.zeros(4), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="`t` should have shape"):
        Pose(np.zeros(3), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="`principal_point` should have shape"):
        Pose(np.zeros(3), np.zeros(2), 1.0, 100.0, np.zeros(3))
    with pytest.raises(ValueError, match="`scale` should have shape"):
        Pose(np.zeros(3), np.zeros(2), np.ones(2))
    for bad in (0.0, -2.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="`scale` must be finite and > 0"):
            Pose(np.zeros(3), np.zeros(2), bad)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="`focal` must be > 0"):
            Pose(np.zeros(3), np.zeros(2), 1.0, bad)
    with pytest.raises(Exception, match="`scale` must be finite and > 0"):
        jax.jit(lambda s: Pose(jnp.zeros(3), jnp.zeros(2), s).scale)(-1.0).block_until_ready()
    with pytest.raises(ValueError, match="`points` should have shape"):
        project(Pose(np.zeros(3), np.zeros(2), 1.0), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="`points` should have shape"):
        view_depth(Pose(np.zeros(3), np.zeros(2), 1.0), np.zeros(3)[None, :2])
