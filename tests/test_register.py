"""Tests for kabuki_jax.register: pose recovery from synthetic views, robustness, batching.

Image points are made by a NumPy/scipy reimplementation of the documented camera, so the
library's projection is not used to produce its own targets.
"""

import functools
import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from scipy.spatial.transform import Rotation

from kabuki_jax.camera import Perspective, Pose, project
from kabuki_jax.register import (
    FIXABLE_PARAMETERS,
    L2,
    MIN_POINTS,
    Cauchy,
    Huber,
    RegistrationSettings,
    default_solver,
    initial_poses,
    register,
    register_arrays,
)

LOSSES = {"l2": L2, "huber": Huber, "cauchy": Cauchy}


def settings(method="lm", loss="l2", **kwargs):
    solver = None if method == "lm" else default_solver("cg", jnp.float64)
    return RegistrationSettings(loss=LOSSES[loss](), solver=solver, **kwargs)


L2_SETTINGS = settings()

VIEWS = [(0.0, 0.0, 0.0), (35.0, 10.0, -5.0), (-60.0, -8.0, 12.0), (90.0, 5.0, 3.0)]
T_TRUE = np.array([256.0, 300.0])
SCALE_TRUE = 2000.0  # pixels per metre: a face about 300 px tall


def head_points() -> np.ndarray:
    """30 fixed points on an egg-shaped face (metres) with a nose bump: real depth variation."""
    u = np.linspace(-0.9, 0.9, 6)
    v = np.linspace(-0.9, 0.9, 5)
    uu, vv = (a.ravel() for a in np.meshgrid(u, v))
    uu = uu + 0.07 * np.sin(7 * vv)  # break the grid's mirror symmetry a little
    z = 0.09 * np.sqrt(np.clip(1 - 0.8 * uu**2 - 0.5 * vv**2, 0.05, None))
    z = z + 0.025 * np.exp(-(uu**2 + (vv + 0.1) ** 2) / 0.05)
    return np.stack([0.07 * uu, 0.1 * vv + 0.01, z], axis=1)


def reference_matrix(yaw, pitch, roll):
    return Rotation.from_euler("YXZ", [-yaw, -pitch, roll], degrees=True).as_matrix()


def reference_ortho(R, t, s, points):
    pc = points @ R.T
    return t + s * np.stack([pc[:, 0], -pc[:, 1]], axis=1)


def reference_pinhole(R, T, f, c, points):
    x = points @ R.T + T
    return np.stack([c[0] + f * x[:, 0] / -x[:, 2], c[1] - f * x[:, 1] / -x[:, 2]], axis=1)


def angle_error_deg(pose: Pose, R_true: np.ndarray) -> float:
    """Angle of the rotation between the two (first-order accurate, unlike acos of the trace)."""
    R = np.asarray(pose.matrix(), np.float64)
    return float(np.rad2deg(Rotation.from_matrix(R.T @ R_true).magnitude()))


def item(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


@pytest.fixture(scope="module")
def problems():
    """The four views of one head: noise-free, noisy and one-outlier image points, masks."""
    points = head_points()
    rng = np.random.default_rng(7)
    R = np.stack([reference_matrix(*v) for v in VIEWS])
    clean = np.stack([reference_ortho(r, T_TRUE, SCALE_TRUE, points) for r in R])
    masks = np.ones((len(VIEWS), len(points)), bool)
    masks[3] = points[:, 0] > -0.01  # the profile hides the subject's right side
    noisy = clean + rng.normal(0.0, 0.5, clean.shape)
    outlier = noisy.copy()
    for i in range(len(VIEWS)):
        outlier[i, np.flatnonzero(masks[i])[4]] += [80.0, -60.0]  # one point clicked 100 px off
    return dict(points=points, R=R, clean=clean, noisy=noisy, outlier=outlier, masks=masks)


@functools.cache
def batched(method: str, loss: str):
    """One vmapped solve per method; the held parameters are batched settings arrays."""
    base = settings(method, loss)

    def one(p, q, m, fix_mask, fix_values):
        held = eqx.tree_at(lambda s: (s.fix_mask, s.fix_values), base, (fix_mask, fix_values))
        return register_arrays(p, q, m, held)

    return jax.vmap(one, in_axes=(None, 0, 0, 0, 0))


def run_views(problems, key, method="lm", loss="l2", fix_mask=None, fix_values=None):
    shape = (len(VIEWS), len(FIXABLE_PARAMETERS))
    fix_mask = np.zeros(shape, bool) if fix_mask is None else fix_mask
    fix_values = np.zeros(shape) if fix_values is None else fix_values
    points = problems["points"]
    return batched(method, loss)(points, problems[key], problems["masks"], fix_mask, fix_values)


@pytest.mark.parametrize("method", ["lm", "cg"])
def test_noise_free_views_are_recovered(problems, method):
    fits = run_views(problems, "clean", method)
    assert np.all(fits.success)
    for i, view in enumerate(VIEWS):
        fit = item(fits, i)
        assert angle_error_deg(fit.pose, problems["R"][i]) < 0.05, view
        np.testing.assert_allclose(fit.pose.yaw_pitch_roll_deg(), view, atol=0.05)
        np.testing.assert_allclose(fit.pose.t, T_TRUE, atol=0.01)
        np.testing.assert_allclose(fit.pose.scale, SCALE_TRUE, rtol=1e-5)
        assert fit.rms < 1e-3
        assert fit.num_steps >= 1
        assert fit.result == optx.RESULTS.successful
    # Hidden points report NaN; the others report their (tiny) error.
    profile = item(fits, 3)
    assert np.all(np.isnan(profile.errors[~problems["masks"][3]]))
    assert np.all(profile.errors[problems["masks"][3]] < 1e-3)


@pytest.mark.parametrize("method", ["lm", "cg"])
def test_noisy_views_within_one_degree(problems, method):
    fits = run_views(problems, "noisy", method)
    assert np.all(fits.success)
    for i in range(len(VIEWS)):
        fit = item(fits, i)
        assert angle_error_deg(fit.pose, problems["R"][i]) < 1.0
        # The RMS error is the noise level (σ = 0.5 px per coordinate → ≈ 0.7 px per point).
        assert 0.4 < fit.rms < 1.0
        valid = problems["masks"][i]
        np.testing.assert_allclose(fit.rms, np.sqrt(np.mean(fit.errors[valid] ** 2)), rtol=1e-10)


@pytest.mark.parametrize("method", ["lm", "cg"])
def test_robust_losses_ignore_a_misclicked_point(problems, method):
    l2 = run_views(problems, "outlier", method, "l2")
    for loss in ("huber", "cauchy"):
        robust = run_views(problems, "outlier", method, loss)
        assert np.all(robust.success)
        for i in range(len(VIEWS)):
            err_robust = angle_error_deg(item(robust, i).pose, problems["R"][i])
            err_l2 = angle_error_deg(item(l2, i).pose, problems["R"][i])
            assert err_robust < 1.0, (loss, i)
            assert err_l2 > 2.0 and err_l2 > 5 * err_robust, (loss, i)
            # The mis-clicked point stands out in the robust fit's per-point errors.
            errors = np.asarray(item(robust, i).errors)
            assert np.nanargmax(errors) == np.flatnonzero(problems["masks"][i])[4]


def test_vmap_with_masks_and_overrides_equals_loop(problems):
    # Different hidden points and different held parameters in one batch.
    fixes = [{"yaw_deg": 5.0}, {"scale": 2100.0, "ty": 290.0}, {}, {"roll_deg": 0.0}]
    fix_mask = np.array([[k in f for k in FIXABLE_PARAMETERS] for f in fixes])
    fix_values = np.array([[f.get(k, 0.0) for k in FIXABLE_PARAMETERS] for f in fixes])
    for fix_args, loop_fixes in (((None, None), [None] * 4), ((fix_mask, fix_values), fixes)):
        fits = run_views(problems, "noisy", "lm", "l2", *fix_args)
        for i in range(len(VIEWS)):
            single = register(
                problems["points"],
                problems["noisy"][i],
                settings(fix=loop_fixes[i]),
                mask=problems["masks"][i],
            )
            batch_i = item(fits, i)
            # Batched and single solves round differently; both stop within the solver's
            # tolerance (sqrt(eps) ≈ 1.5e-8 on normalised parameters) of the same optimum.
            np.testing.assert_allclose(single.pose.rotvec, batch_i.pose.rotvec, atol=1e-7)
            np.testing.assert_allclose(single.pose.t, batch_i.pose.t, atol=1e-5)
            np.testing.assert_allclose(single.pose.scale, batch_i.pose.scale, rtol=1e-7)
            np.testing.assert_allclose(single.errors, batch_i.errors, atol=1e-5)
            assert bool(single.success) == bool(batch_i.success)
    # The overrides took effect in the batch.
    np.testing.assert_allclose(item(fits, 0).pose.yaw_pitch_roll_deg()[0], 5.0, atol=1e-9)
    np.testing.assert_allclose(item(fits, 1).pose.scale, 2100.0, rtol=1e-12)
    np.testing.assert_allclose(item(fits, 1).pose.t[1], 290.0, atol=1e-9)


def test_jit_equals_eager(problems):
    # A whole eager solve takes minutes of op-by-op dispatch; the closed form and the objective
    # are the parts with data-dependent wheres, so those are compared with jit switched off.
    p, q, m = problems["points"], problems["noisy"][3], problems["masks"][3]
    jitted = initial_poses(p, q, m)
    with jax.disable_jit():
        eager = initial_poses(p, q, m)
    np.testing.assert_allclose(eager.rotvec, jitted.rotvec, atol=1e-10)
    np.testing.assert_allclose(eager.scale, jitted.scale, rtol=1e-10)


def test_solve_matches_scipy_least_squares(problems):
    """The optimum equals an independent NumPy residual minimised by scipy's own LM."""
    from scipy.optimize import least_squares

    p, q = problems["points"], problems["noisy"][2]

    def residual(x):
        R = reference_matrix(*x[:3])
        return (reference_ortho(R, x[3:5], x[5], p) - q).ravel()

    ref = least_squares(residual, [-55.0, 0.0, 10.0, 250.0, 300.0, 1900.0], method="lm", xtol=1e-14)
    fit = register(p, q, L2_SETTINGS)
    np.testing.assert_allclose(fit.pose.yaw_pitch_roll_deg(), ref.x[:3], atol=1e-6)
    np.testing.assert_allclose(fit.pose.t, ref.x[3:5], atol=1e-6)
    np.testing.assert_allclose(fit.pose.scale, ref.x[5], rtol=1e-9)
    np.testing.assert_allclose(fit.rms, np.sqrt(2 * ref.cost / len(p)), rtol=1e-9)


def test_float32(problems):
    p32 = problems["points"].astype(np.float32)
    for i in (1, 3):
        fit = register(p32, problems["clean"][i].astype(np.float32), mask=problems["masks"][i])
        assert fit.pose.rotvec.dtype == fit.rms.dtype == fit.errors.dtype == jnp.float32
        assert fit.success
        assert angle_error_deg(fit.pose, problems["R"][i]) < 0.2
        np.testing.assert_allclose(fit.pose.scale, SCALE_TRUE, rtol=1e-3)


def test_gradient_of_rms_wrt_image_points(problems):
    p, q, m = problems["points"], problems["noisy"][2], problems["masks"][2]
    rms = lambda q: register_arrays(p, q, m, L2_SETTINGS).rms
    grad = np.asarray(jax.grad(rms)(jnp.asarray(q)))
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)
    # Against a central difference along a fixed direction.
    direction = np.random.default_rng(3).normal(size=q.shape)
    h = 1e-3
    numeric = (rms(q + h * direction) - rms(q - h * direction)) / (2 * h)
    np.testing.assert_allclose(np.sum(grad * direction), numeric, rtol=1e-5)


def test_perspective_recovers_pose_and_translation(problems):
    points = problems["points"]
    f, c = 1200.0, np.array([250.0, 260.0])
    T_true = np.array([0.01, -0.02, -0.6])  # 60 cm from the camera: clear perspective
    for i in (1, 3):
        q = reference_pinhole(problems["R"][i], T_true, f, c, points)
        fit = register(
            points, q, settings(camera=Perspective(f, principal_point=c)), mask=problems["masks"][i]
        )
        assert fit.success
        assert angle_error_deg(fit.pose, problems["R"][i]) < 0.05
        np.testing.assert_allclose(fit.pose.translation_3d(), T_true, atol=1e-6)
        np.testing.assert_allclose(fit.pose.focal, f)
        # The orthographic camera cannot explain the same points as well.
        ortho = register(points, q, L2_SETTINGS, mask=problems["masks"][i])
        assert ortho.rms > 100 * fit.rms


def test_fixed_parameters_are_held(problems):
    p, q = problems["points"], problems["noisy"][1]
    free = register(p, q, L2_SETTINGS)
    held = register(p, q, settings(fix={"yaw_deg": 30.0}))
    np.testing.assert_allclose(held.pose.yaw_pitch_roll_deg()[0], 30.0, atol=1e-9)
    assert held.rms > 2 * free.rms  # a wrong yaw costs residual
    scaled = register(p, q, settings(fix={"scale": 2100.0, "tx": 250.0, "roll_deg": -5.0}))
    np.testing.assert_allclose(scaled.pose.scale, 2100.0, rtol=1e-12)
    np.testing.assert_allclose(scaled.pose.t[0], 250.0, atol=1e-9)
    np.testing.assert_allclose(scaled.pose.yaw_pitch_roll_deg()[2], -5.0, atol=1e-9)
    # Holding every parameter at the free optimum changes nothing.
    names = dict(
        zip(
            FIXABLE_PARAMETERS,
            [*free.pose.yaw_pitch_roll_deg(), *free.pose.t, free.pose.scale],
            strict=True,
        )
    )
    at_optimum = register(p, q, settings(fix={k: float(v) for k, v in names.items()}))
    np.testing.assert_allclose(at_optimum.rms, free.rms, rtol=1e-8)


def test_init_pose(problems):
    p, q = problems["points"], problems["noisy"][2]
    start = Pose.from_yaw_pitch_roll(-50.0, 0.0, 0.0, t=(240.0, 310.0), scale=1800.0)
    fit = register(p, q, L2_SETTINGS, init=start)
    assert fit.success and angle_error_deg(fit.pose, problems["R"][2]) < 1.0
    np.testing.assert_allclose(fit.pose.rotvec, register(p, q, L2_SETTINGS).pose.rotvec, atol=1e-7)


def test_initial_poses_are_exact_and_mirrored(problems):
    points = problems["points"]
    cands = initial_poses(points, problems["clean"][1])
    errors = [angle_error_deg(item(cands, k), problems["R"][1]) for k in range(2)]
    assert min(errors) < 1e-6 and max(errors) > 5.0
    # A flat point set: both candidates reproduce the image exactly (the depth-flip ambiguity).
    flat = points * [1.0, 1.0, 0.0]
    q_flat = reference_ortho(problems["R"][1], T_TRUE, SCALE_TRUE, flat)
    cands = initial_poses(flat, q_flat)
    for k in range(2):
        np.testing.assert_allclose(project(item(cands, k), flat), q_flat, atol=1e-6)
    errors = [angle_error_deg(item(cands, k), problems["R"][1]) for k in range(2)]
    assert min(errors) < 1e-6 and max(errors) > 5.0


def test_nearly_flat_face_picks_the_right_mirror(problems):
    # A face ten times flatter than the model: the mirror pose fits almost as well, and only
    # trying both candidates finds the right one.
    shallow = problems["points"] * [1.0, 1.0, 0.1]
    for yaw in (35.0, -35.0):
        R = reference_matrix(yaw, 10.0, -5.0)
        fit = register(shallow, reference_ortho(R, T_TRUE, SCALE_TRUE, shallow))
        assert angle_error_deg(fit.pose, R) < 0.05


HEAD = pathlib.Path(__file__).resolve().parent.parent / "kabuki_jax" / "face" / "data" / "head.npz"
# 30 FDPs a drawing shows (same count as the synthetic set, so no new compilation).
HEAD_FDPS = (
    "2.1 2.2 2.3 2.4 2.5 2.10 2.11 2.12 2.13 2.14 3.5 3.6 3.7 3.8 3.11 3.12 "
    "4.1 4.2 4.3 4.4 4.5 4.6 8.1 8.2 8.3 8.4 9.1 9.2 9.3 9.15"
).split()


def test_real_head_fdps(problems):
    if not HEAD.is_file():
        pytest.skip(f"head asset not built yet at {HEAD}")
    from kabuki_jax.face import load_head

    points = np.asarray(load_head().fdp_positions(HEAD_FDPS))
    assert points.shape == (30, 3)
    for i in (1, 3):
        R = problems["R"][i]
        q = reference_ortho(R, T_TRUE, SCALE_TRUE, points.astype(np.float64))
        mask = points[:, 0] > -0.01 if VIEWS[i][0] == 90 else np.ones(30, bool)
        fit = register(points.astype(np.float64), q, mask=mask)
        assert fit.success and angle_error_deg(fit.pose, R) < 0.05
        fit32 = register(points, q.astype(np.float32), mask=mask)
        assert fit32.success and angle_error_deg(fit32.pose, R) < 0.2


# A front view of a face made of MakeHuman shape targets, through the 13 crosswalk points it
# shows (pixels, 0.5 px noise), fitted with the MakeHuman head's FDPs: its Huber solve
# converges linearly (points sit near the loss's bend) and needs 364 steps.
SLOW_NAMES = (
    *("2.1", "4.6", "4.4", "4.2", "4.1", "4.3", "4.5"),
    *("9.3", "3.8", "3.11", "8.1", "8.2", "2.3"),
)
SLOW_VIEW = np.array(
    [
        (400.0504228208027, 624.3545934603743),
        (294.28872816849963, 372.89387381191557),
        (339.5487515060488, 370.70499170739606),
        (355.5435113430018, 372.90385177297827),
        (444.84842027371076, 371.9360293786948),
        (461.85995786279864, 370.4896413348117),
        (504.83770741435313, 372.73572766509545),
        (400.77765902819766, 496.78279613032817),
        (355.24668861526135, 403.6964977963887),
        (444.55262893858395, 402.45665517736984),
        (400.7228413688636, 520.4701542021925),
        (399.8866205709241, 544.6744444947686),
        (399.05660928920935, 535.8037436003763),
    ]
)


def test_a_slowly_converging_huber_solve_succeeds_at_the_optimum():
    """The default registration converges where 256 steps did not, at the optimum of an
    independent NumPy implementation of the documented Huber cost minimised by scipy."""
    from scipy.optimize import least_squares

    from kabuki_jax.face import load_head
    from kabuki_jax.register import _AUTO_LOSS_SCALE

    p = load_head("makehuman").fdp_positions(SLOW_NAMES).astype(np.float64)
    q = SLOW_VIEW
    fit = register(p, q)
    assert fit.success and fit.num_steps > 256
    assert not register(p, q, RegistrationSettings(max_steps=256)).success

    # ρ(e) = e² up to δ, 2δe − δ² beyond, per point; δ = 0.02 × the points' RMS radius.
    delta = _AUTO_LOSS_SCALE * np.sqrt(np.mean(np.sum((q - q.mean(0)) ** 2, axis=1)))

    def residual(x):
        d = reference_ortho(reference_matrix(*x[:3]), x[3:5], x[5], p) - q
        e = np.linalg.norm(d, axis=1)
        w = np.where(e > delta, np.sqrt(2 * delta * np.maximum(e, delta) - delta**2), e)
        return (d * (w / np.maximum(e, 1e-300))[:, None]).ravel()

    # From a start 5° off: scipy stops (its xtol) in the flat valley's floor; ours is as low
    # or lower, and the pose the same to the valley's flatness (1e-3°).
    start = [5.0, 3.0, 0.0, *q.mean(0), 1.05 * float(fit.pose.scale)]
    ref = least_squares(residual, start, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    ours = np.concatenate([fit.pose.yaw_pitch_roll_deg(), fit.pose.t, fit.pose.scale[None]])
    cost = lambda x: 0.5 * float(residual(x) @ residual(x))
    assert cost(ours) <= cost(ref.x) * (1 + 1e-12)
    np.testing.assert_allclose(ours[:3], ref.x[:3], atol=1e-3)
    np.testing.assert_allclose(ours[3:5], ref.x[3:5], atol=1e-3)
    np.testing.assert_allclose(ours[5], ref.x[5], rtol=1e-6)


def test_minimum_points(problems):
    p, q = problems["points"], problems["clean"][1]
    mask = np.zeros(len(p), bool)
    mask[[0, 7, 14, 27]] = True  # four non-coplanar points are enough
    assert MIN_POINTS == 4
    fit = register(p, q, mask=mask)
    assert fit.success and angle_error_deg(fit.pose, problems["R"][1]) < 0.05
    mask[27] = False
    with pytest.raises(ValueError, match="`image_points` has 3 valid points"):
        register(p, q, mask=mask)
    # The core does not raise; it flags the item.
    assert not register_arrays(p, q, mask).success


def test_errors(problems):
    p, q = problems["points"], problems["clean"][1]
    cases = [
        (dict(model_points=p[:, :2]), "`model_points` should have shape"),
        (dict(image_points=q[:-1]), "`image_points` should have shape"),
        (dict(image_points=q[:, :1]), "`image_points` should have shape"),
        (dict(image_points=q.astype(str)), "`image_points` should hold real numbers"),
        (dict(mask=np.ones(len(p))), "`mask` should be a boolean array"),
        (dict(mask=np.ones(3, bool)), "`mask` should be a boolean array"),
        (
            dict(image_points=np.where(np.arange(len(p))[:, None] == 2, np.nan, q)),
            r"`image_points` holds NaN or inf at valid points \[2\]",
        ),
        (
            dict(model_points=np.where(np.arange(len(p))[:, None] == 5, np.inf, p)),
            r"`model_points` holds NaN or inf at valid points \[5\]",
        ),
        (
            dict(image_points=np.stack([q[:, 0], 2 * q[:, 0] + 1], 1)),
            "`image_points` are collinear",
        ),
        (dict(image_points=np.ones_like(q)), "`image_points` are collinear"),
        (
            dict(model_points=np.outer(np.arange(len(p)), [1.0, 2.0, 3.0])),
            "`model_points` are collinear",
        ),
        (dict(settings={"loss": "l2"}), "`settings` should be a RegistrationSettings"),
        (dict(view="back"), "`view` should be one of"),
        (dict(init=np.zeros(6)), "`init` should be a Pose"),
    ]
    for overrides, message in cases:
        kwargs = {"model_points": p, "image_points": q} | overrides
        with pytest.raises(ValueError, match=message):
            register(kwargs.pop("model_points"), kwargs.pop("image_points"), **kwargs)
