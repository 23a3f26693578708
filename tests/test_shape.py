"""kabuki_jax.shape: identity prior fit, noise choice, outline matching, symmetry stereo."""

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
import scipy.optimize
import trimesh

from kabuki_jax.camera import Pose, project
from kabuki_jax.deform import unproject_at_depth
from kabuki_jax.face import load_head
from kabuki_jax.shape import (
    LANDMARK_SPREAD,
    LANDMARK_SPREAD_MIN,
    LANDMARK_STD,
    IdentitySettings,
    StereoSettings,
    choose_noise,
    contour_vertices,
    fit_identity,
    fit_views_shape,
    match_outline,
    mirror_partners,
    shape_head,
    symmetric_targets,
    vertex_normals,
)


@pytest.fixture(scope="module")
def ict():
    return load_head("ict")


@pytest.fixture(scope="module")
def mh():
    return load_head("makehuman")


def aligned_error(a, b):
    """Mean distance after the best similarity transform of a onto b (Umeyama)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    k = np.trace(np.diag(s) @ d) / np.sum((a - ma) ** 2)
    return np.linalg.norm(k * (a - ma) @ r.T + mb - b, axis=1).mean()


# ----------------------------------------------------------------------------- the noise


def reference_scores(J, r0, grid):
    """Evidence (−2 log p) and GCV by dense linear algebra, no SVD tricks."""
    n = len(r0)
    ev, gcv = [], []
    for s in grid:
        C = s**2 * np.eye(n) + J @ J.T
        _, logdet = np.linalg.slogdet(C)
        ev.append(logdet + r0 @ np.linalg.solve(C, r0))
        H = J @ np.linalg.solve(J.T @ J + s**2 * np.eye(J.shape[1]), J.T)
        res = r0 - H @ r0
        gcv.append(n * res @ res / (n - np.trace(H)) ** 2)
    return grid[np.argmin(ev)], grid[np.argmin(gcv)]


@pytest.mark.parametrize("k", [5, 30])  # fewer and more unknowns than rows
def test_choose_noise_matches_dense_reference(k):
    rng = np.random.default_rng(k)
    J = rng.standard_normal((24, k)) * np.geomspace(3.0, 0.1, k)
    r0 = J @ rng.standard_normal(k) + 0.7 * rng.standard_normal(24)
    grid = np.geomspace(0.01, 10.0, 61)
    ref_ev, ref_gcv = reference_scores(J, r0, grid)
    args = (jnp.asarray(J), jnp.asarray(r0), jnp.asarray(24), jnp.asarray(grid))
    assert float(choose_noise(*args, rule="evidence")) == pytest.approx(ref_ev, rel=1e-5)
    assert float(choose_noise(*args, rule="gcv")) == pytest.approx(ref_gcv, rel=1e-5)


def test_evidence_finds_the_noise():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((400, 10)) * 5
    grid = np.geomspace(0.01, 10.0, 121)
    for noise in (0.1, 1.0, 3.0):
        r0 = J @ rng.standard_normal(10) + noise * rng.standard_normal(400)
        got = choose_noise(jnp.asarray(J), jnp.asarray(r0), jnp.asarray(400), jnp.asarray(grid))
        assert float(got) == pytest.approx(noise, rel=0.15)


# ------------------------------------------------------------------------ identity fit


# The synthetic faces below are drawn from the fitted head's own model, with its own landmark
# definitions: no landmark-definition spread (IdentitySettings' landmark_std is for drawings).
IN_MODEL = IdentitySettings(landmark_std=0.0)


@pytest.fixture(scope="module")
def ict_problem(ict):
    """An ICT identity (modes 0–19) seen at 30° yaw through its 51 inner iBUG points."""
    sh = shape_head(ict, 20)
    rng = np.random.default_rng(0)
    z = rng.standard_normal(20)
    X = sh.shape(jnp.asarray(z, sh.vertices.dtype))
    idx = jnp.asarray(ict.ibug68[17:])
    pose = Pose.from_yaw_pitch_roll(30.0, 5.0, 0.0, t=(300.0, 300.0), scale=2000.0)
    y = project(pose, X[idx]) + 0.5 * rng.standard_normal((len(idx), 2))
    start = Pose.from_yaw_pitch_roll(26.0, 2.0, 1.0, t=(304.0, 297.0), scale=1950.0)
    return sh, X, idx, jnp.asarray(y, sh.vertices.dtype), pose, start


def test_fit_identity_recovers_shape_and_pose(ict, ict_problem):
    sh, X, idx, y, _, start = ict_problem
    mask = jnp.ones(len(idx), bool)
    fit = fit_identity(sh, idx, y, mask, start, IN_MODEL)
    assert fit.result == optx.RESULTS.successful
    face = ict.regions["face_part"]
    before = aligned_error(sh.vertices[face], X[face])
    after = aligned_error(fit.vertices[face], X[face])
    assert after < 0.5 * before
    np.testing.assert_allclose(fit.pose.yaw_pitch_roll_deg(), [30.0, 5.0, 0.0], atol=1.5)
    # The evidence finds the 0.5 px clicking noise to within a factor of 2.
    assert 0.25 < float(fit.noise_px) < 1.0
    assert float(jnp.sqrt(jnp.mean(fit.errors_px**2))) < 1.0


def test_fit_identity_vmaps_and_holds_the_pose(ict_problem):
    sh, _, idx, y, pose, _ = ict_problem
    mask = jnp.ones(len(idx), bool)
    ys = jnp.stack([y, y + 1.0])
    masks = jnp.stack([mask, mask.at[:10].set(False)])
    settings = IdentitySettings(fit_pose=False, rounds=2)
    fits = jax.vmap(lambda yy, mm: fit_identity(sh, idx, yy, mm, pose, settings))(ys, masks)
    assert fits.vertices.shape == (2, *sh.vertices.shape)
    # The pose is held exactly; masked points get zero error.
    np.testing.assert_allclose(fits.pose.rotvec, np.stack([pose.rotvec] * 2), atol=1e-6)
    assert np.all(np.asarray(fits.errors_px[1, :10]) == 0)
    one = fit_identity(sh, idx, ys[1], masks[1], pose, settings)
    np.testing.assert_allclose(fits.z[1], one.z, atol=2e-3)


def test_fit_identity_reports_or_raises_failure(ict_problem):
    sh, _, idx, y, _, start = ict_problem
    mask = jnp.ones(len(idx), bool)
    settings = IdentitySettings(max_steps=1, rounds=1)
    fit = fit_identity(sh, idx, y, mask, start, settings, throw=False)
    assert fit.result != optx.RESULTS.successful
    with pytest.raises(Exception, match="maximum number of steps"):
        fit_identity(sh, idx, y, mask, start, settings, throw=True)


def test_student_t_weights_ignore_offset_points(ict, ict_problem):
    # Three points displaced by 25 px (a landmark defined elsewhere than on the head): the
    # Student-t reweighting (robust_dof) recovers the shape better than the Gaussian, and
    # ν = inf is exactly the Gaussian fit.
    sh, X, idx, y, _, start = ict_problem
    mask = jnp.ones(len(idx), bool)
    bad = y.at[jnp.array([3, 20, 40])].add(jnp.array([25.0, -18.0], y.dtype))
    face = ict.regions["face_part"]
    gauss = fit_identity(sh, idx, bad, mask, start, IdentitySettings(rounds=6))
    robust = fit_identity(sh, idx, bad, mask, start, IdentitySettings(rounds=6, robust_dof=3.0))
    inf = fit_identity(sh, idx, bad, mask, start, IdentitySettings(rounds=6, robust_dof=np.inf))
    np.testing.assert_array_equal(np.asarray(inf.z), np.asarray(gauss.z))
    e_gauss = aligned_error(gauss.vertices[face], X[face])
    e_robust = aligned_error(robust.vertices[face], X[face])
    assert e_robust < 0.8 * e_gauss, (e_robust, e_gauss)
    # The offset points keep their offset (they are not fitted); the others fit as before.
    assert float(jnp.min(robust.errors_px[jnp.array([3, 20, 40])])) > 15.0


def test_identity_settings_errors():
    with pytest.raises(ValueError, match="`robust_dof` should be > 0"):
        IdentitySettings(robust_dof=0.0)
    with pytest.raises(ValueError, match="`rule` should be one of"):
        IdentitySettings(rule="aic")
    with pytest.raises(ValueError, match="`rounds` should be an int"):
        IdentitySettings(rounds=0)
    with pytest.raises(ValueError, match="`landmark_std` should be >= 0"):
        IdentitySettings(landmark_std=-1e-3)


def test_landmark_std_floors_the_chosen_noise(ict_problem):
    """Below the landmark-definition spread the evidence may not go: the noise is at least
    landmark_std × the fitted pose's scale (px per metre), in one view and in several; a
    larger noise means a stronger prior, so the identity moves less."""
    sh, _, idx, y, _, start = ict_problem
    mask = jnp.ones(len(idx), bool)
    free = fit_identity(sh, idx, y, mask, start, IN_MODEL)
    floored = fit_identity(sh, idx, y, mask, start, IdentitySettings(landmark_std=2e-3))
    assert float(free.noise_px) < 1.0  # the clicks' 0.5 px, below the floor
    assert float(floored.noise_px) == pytest.approx(2e-3 * float(floored.pose.scale), rel=1e-6)
    assert float(jnp.linalg.norm(floored.z)) < float(jnp.linalg.norm(free.z))
    # A floor under the evidence's own choice changes nothing.
    low = fit_identity(sh, idx, y, mask, start, IdentitySettings(landmark_std=1e-5))
    np.testing.assert_allclose(low.z, free.z, atol=1e-9)
    stack = jax.tree.map(lambda a: jnp.asarray(a)[None], start)
    views = fit_views_shape(
        sh, idx, y[None], mask[None], stack, IdentitySettings(landmark_std=2e-3)
    )
    assert float(views.noise_px) == pytest.approx(float(floored.noise_px), rel=1e-6)


def test_per_landmark_spreads_weigh_each_point(ict, ict_problem):
    """With ``per_landmark`` each crosswalk point's noise is its own spread in pixels
    (``max(LANDMARK_SPREAD[name], LANDMARK_SPREAD_MIN) × pose scale``, every other point
    ``LANDMARK_STD``'s), floored by the rule's noise: the fit is the MAP estimate of that
    weighted problem, found here by an independent solver (scipy's trust-region least squares
    from the starting pose), and it differs from the equally weighted fit."""
    sh, _, idx, y, _, start = ict_problem
    mask = jnp.ones(len(idx), bool)
    fit = fit_identity(sh, idx, y, mask, start, IdentitySettings(rounds=6))
    flat = fit_identity(sh, idx, y, mask, start, IdentitySettings(rounds=6, per_landmark=False))
    rel = np.ones(len(idx))
    for name, metres in LANDMARK_SPREAD.items():
        rel[np.asarray(idx) == ict.fdp[name]] = max(metres, LANDMARK_SPREAD_MIN) / LANDMARK_STD
    assert np.sum(rel != 1) == 17  # the crosswalk among the inner 51 (ICT's 9.3 is its own)
    np.testing.assert_allclose(np.asarray(sh.spread)[np.asarray(idx)], rel, rtol=1e-12)
    others = np.setdiff1d(np.arange(len(ict.vertices)), [ict.fdp[n] for n in LANDMARK_SPREAD])
    assert np.all(np.asarray(sh.spread)[others] == 1)
    sigma = LANDMARK_STD * rel * float(fit.pose.scale)
    assert float(fit.noise_px) == pytest.approx(LANDMARK_STD * float(fit.pose.scale))
    base = np.asarray(sh.vertices)[np.asarray(idx)]
    modes = np.asarray(sh.modes * sh.std[:, None, None])[:, np.asarray(idx)]

    def residuals(p):
        at = Pose(p[:3], p[3:5], np.exp(p[5]))
        q = np.asarray(project(at, jnp.asarray(base + np.einsum("k,knd->nd", p[6:], modes))))
        return np.concatenate([((q - np.asarray(y)) / sigma[:, None]).ravel(), p[6:]])

    p0 = np.concatenate(
        [start.rotvec, start.t, [np.log(float(start.scale))], np.zeros(len(sh.std))]
    )
    ref = scipy.optimize.least_squares(residuals, p0, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    assert ref.success
    np.testing.assert_allclose(fit.z, ref.x[6:], atol=1e-4)
    np.testing.assert_allclose(fit.pose.rotvec, ref.x[:3], atol=1e-6)
    assert float(jnp.max(jnp.abs(flat.z - ref.x[6:]))) > 0.02  # 200× the agreement above


def test_shape_head_errors(mh):
    with pytest.raises(ValueError, match="`head` should be a FaceModel"):
        shape_head("ict")
    with pytest.raises(ValueError, match="`num_modes` should be an int in"):
        shape_head(mh, 101)
    with pytest.raises(ValueError, match="`contour` should be"):
        shape_head(mh, 1, contour=np.zeros(len(mh.vertices), bool))
    assert shape_head(mh, 0).modes.shape == (0, len(mh.vertices), 3)


# ------------------------------------------------------------------------------ outline


def test_vertex_normals_match_trimesh(mh):
    v = np.asarray(mh.vertices, np.float64)
    ours = np.asarray(vertex_normals(jnp.asarray(v), jnp.asarray(mh.faces)))
    ref = trimesh.Trimesh(v, mh.faces, process=False).vertex_normals
    used = np.bincount(mh.faces.ravel(), minlength=len(v)) > 0
    cos = np.sum(ours[used] * ref[used], axis=1)
    assert np.percentile(cos, 5) > 0.98


@pytest.mark.parametrize("yaw", [0.0, 40.0])
def test_match_outline_finds_the_contour(mh, yaw):
    sh = shape_head(mh, 0)
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(256.0, 256.0), scale=1500.0)
    on = np.asarray(contour_vertices(sh.vertices, sh, pose))
    cand = np.asarray(sh.contour)[on]
    # Ten points on the face's contour and two on the scalp above the hairline, which are the
    # drawing's hair and must not be matched.
    hairline = min(mh.vertices[mh.fdp[n], 1] for n in ("11.1", "11.2", "11.3"))
    on_hair = mh.regions["scalp"][cand] & (mh.vertices[cand, 1] > hairline)
    rng = np.random.default_rng(0)
    truth = np.concatenate(
        [rng.choice(cand[~on_hair], 10, replace=False), rng.choice(cand[on_hair], 2, replace=False)]
    )
    outline = project(pose, sh.vertices[truth]) + 0.3 * rng.standard_normal((12, 2))
    mask = jnp.ones(12, bool).at[3].set(False)
    m = match_outline(sh.vertices, sh, pose, outline, mask)
    # Independent reference: brute force over the contour vertices in NumPy.
    q = np.asarray(project(pose, sh.vertices[cand]))
    d = np.linalg.norm(np.asarray(outline)[:, None] - q[None], axis=-1)
    ref = cand[np.argmin(d, axis=1)]
    hair = mh.regions["scalp"][ref] & (mh.vertices[ref, 1] > hairline)
    assert hair[10:].all()
    valid = np.asarray(mask) & ~hair
    np.testing.assert_array_equal(np.asarray(m.mask), valid)
    np.testing.assert_array_equal(np.asarray(m.vertex_index)[valid], ref[valid])
    assert np.all(np.asarray(m.vertex_index)[~valid] == 0)
    assert np.all(np.asarray(m.distance_px)[valid] < 1.5) and not bool(m.mask[3])
    # Contour vertices face sideways: |n · view| < 0.2 by construction, and the frontal
    # contour includes the widest points of the head.
    if yaw == 0.0:
        x = np.asarray(sh.vertices)[cand, 0]
        skin = np.asarray(sh.vertices)[mh.parts["skin"], 0]
        assert x.max() > 0.95 * skin.max()


def test_identity_fit_with_outline(ict, ict_problem):
    sh, X, idx, y, pose, start = ict_problem
    # The jaw line of the true shape, as a drawing would show it (no vertex names).
    outline = jaw_outline(sh, X, pose)
    mask = jnp.ones(len(idx), bool)
    fit = fit_identity(sh, idx, y, mask, start, outline=outline)
    assert fit.outline_index.shape == (outline.shape[0],)
    assert float(jnp.median(fit.outline_errors_px)) < 3.0


def jaw_outline(sh, X, pose, step=3):
    """The true shape's jaw line on the occluding contour, as a drawing shows it (pixels)."""
    on = np.asarray(contour_vertices(X, sh, pose))
    cand = np.asarray(sh.contour)[on]
    jaw = cand[(np.asarray(X)[cand, 1] < -0.06) & (np.asarray(X)[cand, 2] > -0.02)]
    return project(pose, X[jaw[::step]])


def test_views_shape_fits_each_views_outline_as_one_view_does(ict_problem):
    """One view through fit_views_shape is fit_identity's problem, outline rows included:
    the single-view fit is the independent reference (same estimate, same matches)."""
    sh, X, idx, y, pose, start = ict_problem
    outline = jaw_outline(sh, X, pose)
    mask = jnp.ones(len(idx), bool)
    one = fit_identity(sh, idx, y, mask, start, outline=outline)
    stack = jax.tree.map(lambda a: jnp.asarray(a)[None], start)
    m = outline.shape[0]
    # Padded with three masked outline rows, as fit_views pads a view's shorter outline.
    pad = jnp.concatenate([outline, jnp.full((3, 2), 1e4)])[None]
    omask = (jnp.arange(m + 3) < m)[None]
    views = fit_views_shape(sh, idx, y[None], mask[None], stack, outlines=pad, outline_mask=omask)
    assert views.result == optx.RESULTS.successful
    np.testing.assert_allclose(views.z, one.z, atol=1e-6)
    np.testing.assert_allclose(views.pose.rotvec[0], one.pose.rotvec, atol=1e-8)
    np.testing.assert_allclose(views.pose.t[0], one.pose.t, atol=1e-5)
    assert float(views.noise_px) == pytest.approx(float(one.noise_px), rel=1e-6)
    np.testing.assert_array_equal(views.outline_index[0, :m], one.outline_index)
    np.testing.assert_allclose(views.outline_errors_px[0, :m], one.outline_errors_px, atol=1e-6)
    assert not np.any(np.asarray(views.outline_errors_px[0, m:]))
    # The outline moved the fit: without it the estimate differs.
    bare = fit_views_shape(sh, idx, y[None], mask[None], stack)
    assert bare.outline_index.shape == (1, 0)
    assert float(jnp.max(jnp.abs(bare.z - views.z))) > 1e-3


def profile_line(ict, sh, X, pose, step=6.0):
    """The drawn profile: in each band of image rows from the brow to the chin, the contour
    vertex of the true shape that stands out furthest toward the face (its silhouette)."""
    cand = np.asarray(sh.contour)[np.asarray(contour_vertices(X, sh, pose))]
    q = np.asarray(project(pose, X[cand]))
    ends = np.asarray(
        project(pose, X[jnp.asarray([ict.fdp[n] for n in ("4.1", "2.1", "9.3", "10.1")])])
    )
    facing = np.sign(ends[2, 0] - ends[3, 0])
    line = []
    for row in np.arange(ends[0, 1], ends[1, 1], step):
        band = (q[:, 1] >= row) & (q[:, 1] < row + step)
        if band.any():
            line.append(cand[band][np.argmax(facing * q[band, 0])])
    return np.asarray(line)


def line_distance(vertices, sh, pose, outline):
    """Each outline point's distance across the silhouette of ``vertices`` (to the tangent
    line at its closest contour vertex)."""
    m = match_outline(vertices, sh, pose, outline, jnp.ones(outline.shape[0], bool))
    q = project(pose, vertices[m.vertex_index])
    return np.abs(np.sum(np.asarray(m.normal) * np.asarray(q - outline), axis=1))


@pytest.fixture(scope="module")
def profile_problem(ict, ict_problem):
    """The ict_problem face also seen in profile: its visible inner points and profile line."""
    sh, X, idx, *_ = ict_problem
    side = Pose.from_yaw_pitch_roll(80.0, 0.0, 0.0, t=(300.0, 300.0), scale=2000.0)
    line = profile_line(ict, sh, X, side)
    seen = jnp.asarray(np.asarray(X)[idx, 0] < 0.01)  # the side toward this camera
    y_side = project(side, X[idx]) + 0.5 * np.random.default_rng(1).standard_normal((len(idx), 2))
    start_side = Pose.from_yaw_pitch_roll(75.0, 2.0, 0.0, t=(303.0, 298.0), scale=1960.0)
    return side, line, project(side, X[line]), seen, jnp.asarray(y_side), start_side


def test_outline_normals_cross_the_silhouette(ict, ict_problem, profile_problem):
    sh, X, *_ = ict_problem
    side, line, outline, *_ = profile_problem
    assert len(line) > 25
    m = match_outline(X, sh, side, outline, jnp.ones(len(line), bool))
    np.testing.assert_array_equal(m.vertex_index, line)  # the truth's own silhouette vertices
    # Independent reference: the silhouette's tangent from its neighbouring points (finite
    # differences along the drawn line); the normal is perpendicular to it.
    o = np.asarray(outline)
    tangent = o[2:] - o[:-2]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    cos = np.abs(np.sum(np.asarray(m.normal)[1:-1] * tangent, axis=1))
    assert np.median(cos) < 0.2
    np.testing.assert_allclose(np.linalg.norm(m.normal, axis=1), 1.0, atol=1e-9)


def test_a_profile_outline_improves_the_identity(ict, ict_problem, profile_problem):
    """The outline is fitted across the silhouette, not to its vertices: the fitted face's
    profile meets the drawn line, from one view and as one of two views, and the face stays
    as close to the truth (a point-to-vertex residual also pulls along the line: it left the
    line 1.4 px off and made this kind of face 1.5-3x worse). The face is the head's own
    model, its points the head's own definitions: no landmark spread (``IN_MODEL``)."""
    sh, X, idx, y, _, start = ict_problem
    _, line, outline, seen, y_side, start_side = profile_problem
    face = ict.regions["face_part"]
    m = len(line)

    def err(v):
        return aligned_error(np.asarray(v)[face], np.asarray(X)[face])

    one = fit_identity(sh, idx, y_side, seen, start_side, IN_MODEL, outline=outline)
    bare = fit_identity(sh, idx, y_side, seen, start_side, IN_MODEL)
    assert err(one.vertices) < 1.1 * err(bare.vertices)
    off = np.median(line_distance(bare.vertices, sh, bare.pose, outline))
    assert np.median(line_distance(one.vertices, sh, one.pose, outline)) < min(0.5, 0.5 * off)
    np.testing.assert_allclose(
        one.outline_errors_px, line_distance(one.vertices, sh, one.pose, outline), atol=1e-6
    )
    # Two views, the outline drawn in the profile only.
    poses = jax.tree.map(
        lambda a, b: jnp.stack([jnp.asarray(a), jnp.asarray(b)]), start, start_side
    )
    ys, masks = jnp.stack([y, y_side]), jnp.stack([jnp.ones(len(idx), bool), seen])
    outlines = jnp.stack([jnp.zeros((m, 2)), outline])
    omask = jnp.stack([jnp.zeros(m, bool), jnp.ones(m, bool)])
    both = fit_views_shape(
        sh, idx, ys, masks, poses, IN_MODEL, outlines=outlines, outline_mask=omask
    )
    points_only = fit_views_shape(sh, idx, ys, masks, poses, IN_MODEL)
    assert both.result == optx.RESULTS.successful
    assert not np.any(np.asarray(both.outline_errors_px[0]))  # the front drew none
    assert np.median(both.outline_errors_px[1]) < 0.5  # the fitted rows (joint poses)
    # Under the final poses (after the bundle adjustment), against the points-only fit.
    in_side = jax.tree.map(lambda a: a[1], both.pose)
    bare_side = jax.tree.map(lambda a: a[1], points_only.pose)
    assert np.median(line_distance(both.vertices, sh, in_side, outline)) < 0.7 * np.median(
        line_distance(points_only.vertices, sh, bare_side, outline)
    )
    assert err(both.vertices) < 1.1 * err(points_only.vertices)


# ------------------------------------------------------------------------------- stereo


def stereo_problem(head, yaw, seed=1):
    sh = shape_head(head)
    rng = np.random.default_rng(seed)
    X = np.asarray(sh.shape(jnp.asarray(2 * rng.standard_normal(100), sh.vertices.dtype)))
    X = 0.5 * (X + X[head.mirror] * [-1, 1, 1])  # a symmetric face
    idx = np.array([i for n, i in head.fdp.items() if head.parts["skin"][i]])
    row = {int(v): r for r, v in enumerate(idx)}
    partner = np.array(
        [-1 if head.mirror[i] == i else row.get(int(head.mirror[i]), -1) for i in idx]
    )
    on_plane = head.vertices[idx, 0] == 0
    # The library's helper agrees with this independent table.
    got = mirror_partners(
        jnp.asarray(head.vertices), jnp.asarray(idx), jnp.ones(len(idx), bool), head.mirror
    )
    np.testing.assert_array_equal(got[0], partner)
    np.testing.assert_array_equal(got[1], on_plane)
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(300.0, 300.0), scale=2000.0)
    return X, idx, partner, on_plane, pose


@pytest.mark.parametrize("yaw", [20.0, 45.0, 70.0])
def test_stereo_recovers_depth(mh, yaw):
    X, idx, partner, on_plane, pose = stereo_problem(mh, yaw)
    rng = np.random.default_rng(2)
    y = project(pose, jnp.asarray(X[idx])) + 0.3 * rng.standard_normal((len(idx), 2))
    mask = jnp.ones(len(idx), bool)
    p = jnp.asarray(mh.vertices[idx])
    st = symmetric_targets(p, y, mask, partner, on_plane, pose)
    inplane = unproject_at_depth(pose, p, y)
    view = np.asarray(pose.matrix())[2]  # the depth direction in model space
    depth_err = np.abs((np.asarray(st.targets) - X[idx]) @ view).mean()
    depth_err_inplane = np.abs((np.asarray(inplane) - X[idx]) @ view).mean()
    assert depth_err < 0.5 * depth_err_inplane
    # Exact at the given points, and the plane points keep x = 0 up to the exactness step.
    np.testing.assert_allclose(project(pose, st.targets), y, atol=2e-3)
    assert bool(jnp.all(st.paired[partner >= 0]))


def test_stereo_frontal_is_in_plane_and_vmaps(mh):
    X, idx, partner, on_plane, pose = stereo_problem(mh, 0.0)
    y = project(pose, jnp.asarray(X[idx]))
    mask = jnp.ones(len(idx), bool).at[5].set(False)
    p = jnp.asarray(mh.vertices[idx])
    st = symmetric_targets(p, y, mask, partner, on_plane, pose)
    inplane = unproject_at_depth(pose, p, y)
    np.testing.assert_allclose(st.targets[mask], inplane[mask], atol=1e-5)
    np.testing.assert_array_equal(st.targets[5], p[5])
    poses = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), pose)
    both = jax.vmap(lambda q, ps: symmetric_targets(p, q, mask, partner, on_plane, ps))(
        jnp.stack([y, y]), poses
    )
    np.testing.assert_allclose(both.targets[1], st.targets, atol=1e-6)
    settings = StereoSettings(noise_px=0.5, prior_std=0.01)
    custom = symmetric_targets(p, y, mask, partner, on_plane, pose, settings)
    assert custom.targets.shape == st.targets.shape


def test_symmetric_modes(mh):
    sh = shape_head(mh, 5, symmetric=True)
    modes = np.asarray(sh.modes)
    np.testing.assert_allclose(modes[:, mh.mirror], modes * [-1, 1, 1], atol=1e-6)
    rms = np.sqrt((modes[:, mh.parts["skin"]] ** 2).sum(-1).mean(-1))
    np.testing.assert_allclose(rms, 1.0, rtol=1e-6)
    # The symmetric part of a mode never has more variance than the mode.
    assert np.all(np.asarray(sh.std) <= np.asarray(shape_head(mh, 5).std) * (1 + 1e-6))
