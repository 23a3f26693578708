"""kabuki_jax.deform on its own: the inverse projection, exactness at the points, masks,
vmap against a loop, symmetry, and the settings."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kabuki_jax.camera import Pose, project, view_depth
from kabuki_jax.deform import (
    DeformationSettings,
    constraint_count,
    deform_arrays,
    unproject_at_depth,
)
from kabuki_jax.face import IBUG68_TO_MPEG4, load_head
from kabuki_jax.rbf import fit_multilevel

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

NAMES = ("2.1", "3.12", "3.7", "3.11", "3.8", "8.4", "8.3", "9.3", "4.1", "4.2", "10.9", "10.10")


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def problem(head):
    """The head's FDPs in a 20° view, each moved by a few pixels in the drawing."""
    pose = Pose.from_yaw_pitch_roll(20.0, 5.0, -3.0, t=(300.0, 400.0), scale=2500.0)
    vidx = np.asarray([head.fdp[n] for n in NAMES], np.int32)
    vertices = np.asarray(head.vertices, np.float64)
    xy = np.asarray(project(pose, vertices[vidx]))
    xy = xy + np.random.default_rng(0).normal(0.0, 3.0, xy.shape)
    return dict(pose=pose, vidx=vidx, vertices=vertices, xy=xy, mirror=np.asarray(head.mirror))


def _run(problem, vidx, xy, mask, settings=None, pose=None):
    return deform_arrays(
        jnp.asarray(problem["vertices"]),
        jnp.asarray(vidx),
        jnp.asarray(xy),
        jnp.asarray(mask),
        jnp.asarray(problem["mirror"]),
        problem["pose"] if pose is None else pose,
        settings,
    )


@pytest.mark.parametrize("focal", [np.inf, 3000.0])
def test_unproject_at_depth_inverts_the_projection(problem, focal):
    pose = Pose.from_yaw_pitch_roll(
        25.0, -4.0, 6.0, t=(300.0, 400.0), scale=2500.0, focal=focal, principal_point=(310.0, 390.0)
    )
    p = problem["vertices"][problem["vidx"]]
    target = problem["xy"]
    moved = np.asarray(unproject_at_depth(pose, p, target))
    np.testing.assert_allclose(np.asarray(project(pose, moved)), target, atol=1e-8)
    np.testing.assert_allclose(view_depth(pose, moved), view_depth(pose, p), atol=1e-12)


def test_the_points_are_met_exactly(problem):
    n = len(NAMES)
    out = _run(problem, problem["vidx"], problem["xy"], np.ones(n, bool))
    assert float(jnp.max(out.error_px)) < 1e-6
    np.testing.assert_allclose(out.projected, problem["xy"], atol=1e-6)
    np.testing.assert_allclose(out.vertices - problem["vertices"], out.displacement, atol=1e-15)
    # The displacement is smooth and local to the face: the back of the head barely moves.
    back = problem["vertices"][:, 2] < problem["vertices"][:, 2].min() + 0.02
    assert np.abs(np.asarray(out.displacement)[back]).max() < 0.2 * np.abs(out.displacement).max()


def test_masked_rows_change_nothing(problem):
    n = len(NAMES)
    compact = _run(problem, problem["vidx"], problem["xy"], np.ones(n, bool))
    # The same problem padded to 32 rows holding garbage (NaN pixels, repeated vertices).
    pad = 32 - n
    vidx = np.concatenate([problem["vidx"], np.full(pad, problem["vidx"][0])])
    xy = np.concatenate([problem["xy"], np.full((pad, 2), np.nan)])
    mask = np.arange(32) < n
    padded = _run(problem, vidx, xy, mask)
    np.testing.assert_allclose(padded.vertices, compact.vertices, atol=1e-12)
    np.testing.assert_allclose(padded.error_px[:n], compact.error_px, atol=1e-12)
    assert np.all(np.asarray(padded.error_px[n:]) == 0)


def test_vmap_equals_a_loop(problem):
    n = len(NAMES)
    rng = np.random.default_rng(1)
    xys = problem["xy"] + rng.normal(0.0, 1.0, (3, n, 2))
    masks = np.ones((3, n), bool)
    masks[1, [2, 5]] = False
    masks[2, [0, 7, 9]] = False
    settings = DeformationSettings(shrink=0.55)
    batched = jax.vmap(lambda xy, m: _run(problem, problem["vidx"], xy, m, settings))(
        jnp.asarray(xys), jnp.asarray(masks)
    )
    for i in range(3):
        single = _run(problem, problem["vidx"], xys[i], masks[i], settings)
        np.testing.assert_allclose(batched.vertices[i], single.vertices, atol=1e-9)
        assert float(jnp.max(single.error_px)) < 1e-6


def test_symmetry_mirrors_hidden_partners(head, problem):
    # A profile shows one eye: with symmetry its hidden partner gets the mirrored move.
    right = [i for i, n in enumerate(NAMES) if n in ("3.12", "3.11", "8.4", "4.1", "10.9")]
    mask = np.zeros(len(NAMES), bool)
    mask[right] = True
    mask[[NAMES.index("2.1"), NAMES.index("9.3")]] = True
    on = _run(problem, problem["vidx"], problem["xy"], mask, DeformationSettings())
    off = _run(problem, problem["vidx"], problem["xy"], mask, DeformationSettings(symmetric=False))
    n = len(NAMES)
    assert int(np.asarray(on.constraint_mask[n:]).sum()) == len(right)
    assert not np.asarray(off.constraint_mask[n:]).any()
    flip = np.array([-1.0, 1.0, 1.0])
    d = np.asarray(on.displacement)
    for i in right:
        v = problem["vidx"][i]
        np.testing.assert_allclose(d[head.mirror[v]], d[v] * flip, atol=1e-9)


def test_settings_record_and_label(problem):
    s = DeformationSettings(kernel="cauchy", shrink=0.5, tol=1e-7, max_levels=8, ridge="loocv")
    assert s.score_label == "loocv" and DeformationSettings().score_label == "gcv"
    assert DeformationSettings().to_json()["kernel"] == {"type": "WendlandC2"}
    assert s.to_json() == {
        "kernel": {"type": "Cauchy"},
        "shrink": 0.5,
        "tol": pytest.approx(1e-7),
        "max_levels": 8,
        "ridge": "loocv",
        "lambda_floor": pytest.approx(1e-2),
        "symmetric": True,
        "stereo": None,
        "skip_rejected": True,
        "outline": False,
        "outline_spacing": pytest.approx(0.01),
        "outline_levels": 2,
        "slide": ["11.1", "11.2", "11.3"],
    }
    assert DeformationSettings(slide=()).to_json()["slide"] == []
    assert DeformationSettings(outline_levels=None).to_json()["outline_levels"] is None
    assert DeformationSettings(outline_levels=3).to_json()["outline_levels"] == 3
    fixed = DeformationSettings(ridge=1e-6, max_levels=1)
    out = _run(problem, problem["vidx"], problem["xy"], np.ones(len(NAMES), bool), fixed)
    assert int(out.rbf.n_levels) == 1
    assert float(jnp.max(out.error_px)) > 1e-3  # one smooth level does not interpolate


@pytest.mark.parametrize("subset", ["all", "right side", "mixed"])
def test_constraint_count_and_compaction(head, problem, subset):
    # The host-side count equals the constraints deform_arrays uses, and fitting only those
    # rows (moved to the front, the rest dropped) gives the same deformation.
    n = len(NAMES)
    mask = np.ones(n, bool)
    if subset == "right side":
        mask[[i for i, m in enumerate(NAMES) if m in ("3.7", "3.8", "8.3", "4.2", "10.10")]] = False
    elif subset == "mixed":
        mask[[1, 4, 6]] = False
    vidx = problem["vidx"][mask]
    xy = problem["xy"][mask]
    full = _run(problem, vidx, xy, np.ones(len(vidx), bool))
    count = constraint_count(head.vertices, head.mirror, vidx)
    assert count == int(np.asarray(full.constraint_mask).sum())
    assert constraint_count(head.vertices, head.mirror, vidx, symmetric=False) == len(vidx)

    def compacted(rows):
        return deform_arrays(
            jnp.asarray(problem["vertices"]),
            jnp.asarray(vidx),
            jnp.asarray(xy),
            jnp.ones(len(vidx), bool),
            jnp.asarray(problem["mirror"]),
            problem["pose"],
            constraints=rows,
        )

    # The reference: the multilevel RBF through exactly the used constraints, unpadded.
    used = np.asarray(full.constraint_mask)
    ref = fit_multilevel(
        np.asarray(full.centres)[used],
        np.asarray(full.targets)[used],
        kernel="wendland_c2",
        lambda_floor=1e-2,
    )
    expected = problem["vertices"] + np.asarray(ref(jnp.asarray(problem["vertices"])))
    exact = compacted(count)
    assert exact.centres.shape == (count, 3)
    np.testing.assert_allclose(exact.vertices, expected, atol=1e-9)
    # More rows than constraints (up to the 2n of no compaction): padding rows only, the
    # same constraints first, still exact at the points.
    rows = min(count + 5, 2 * len(vidx))
    padded = compacted(rows)
    assert padded.centres.shape == (rows, 3)
    kept = np.asarray(padded.constraint_mask)
    assert int(kept.sum()) == count
    np.testing.assert_array_equal(np.asarray(padded.centres)[kept], np.asarray(ref.centres))
    assert float(jnp.max(padded.error_px)) < 1e-6
    if count > len(vidx):  # too few rows for the constraints: NaN, never a silent drop
        assert not np.isfinite(np.asarray(compacted(count - 1).vertices)).any()


# ----------------------------------------------------------------- definition-offset regression

IBUG19 = tuple(IBUG68_TO_MPEG4.values())  # the 19 FDPs of the iBUG crosswalk


def test_default_spreads_a_landmark_offset_less_than_the_old_one(head):
    # Issue 9: what the exact RBF interpolates after a good fit is mostly model mismatch:
    # the drawing's landmark convention puts a point a few mm from the head's FDP vertex.
    # Truths: the MakeHuman head under 6 random artist targets, its 19 landmarks taken at
    # *other* skin vertices 3–6 mm from the head's (the definition offset), seen at yaw 0°
    # and 40°. The default (Wendland C², λ floor 1e-2) keeps the mean 3D error over the face
    # below the old default's (Gaussian, floor 1e-4); per case it won 5, tied 4 and lost 1
    # of these 10 (measured in float32: mean 3.21 against 3.33 mm), so the test is on the mean.
    v = np.asarray(head.vertices, np.float64)
    idx = np.array([head.fdp[n] for n in IBUG19])
    names = sorted(head.shape_targets)
    face = head.regions["face_part"]
    truths, ys, poses = [], [], []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        weights = {n: float(rng.uniform(0.3, 1)) for n in rng.choice(names, 6, replace=False)}
        truth = head.morph(weights).astype(np.float64)
        offset = []
        for i in idx:
            d = np.linalg.norm(v - v[i], axis=1)
            offset.append(rng.choice(np.flatnonzero((d > 3e-3) & (d < 6e-3) & head.parts["skin"])))
        for yaw in (0.0, 40.0):
            pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(400.0, 400.0), scale=2000.0)
            truths.append(truth)
            ys.append(np.asarray(project(pose, truth[np.array(offset)])))
            poses.append(pose)
    pose = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *poses)
    mask = jnp.ones((len(ys), len(idx)), bool)

    def error(settings):
        run = jax.vmap(
            lambda y, m, p: deform_arrays(
                jnp.asarray(v), jnp.asarray(idx), y, m, jnp.asarray(head.mirror), p, settings
            )
        )
        d = run(jnp.asarray(np.stack(ys)), mask, pose)
        assert float(jnp.max(d.error_px)) < 1e-2  # met exactly (float32 rounding at most)
        moved = np.asarray(d.vertices)
        dist = [np.linalg.norm(moved[k] - t, axis=1)[face].mean() for k, t in enumerate(truths)]
        return np.mean(dist)

    old = error(DeformationSettings(kernel="gaussian", lambda_floor=1e-4))
    new = error(DeformationSettings())
    assert new < 0.98 * old, (new, old)


def test_a_new_noise_value_reuses_the_compiled_deformation(problem, caplog):
    """The prior's point noise (symmetry-stereo targets) is traced: fitting drawing after
    drawing, each with its own noise, compiles the deformation once (a Python float used to
    be a static argument: 4 s of compilation and ~4,000 memory maps per drawing)."""
    import logging

    n = len(NAMES)
    args = (
        jnp.asarray(problem["vertices"]),
        jnp.asarray(problem["vidx"]),
        jnp.asarray(problem["xy"]),
        jnp.ones(n, bool),
        jnp.asarray(problem["mirror"]),
        problem["pose"],
    )
    first = deform_arrays(*args, noise_px=0.7)
    with jax.log_compiles(), caplog.at_level(logging.DEBUG):
        second = deform_arrays(*args, noise_px=2.3)
        as_array = deform_arrays(*args, noise_px=jnp.asarray(2.3))
    compiled = [r.getMessage() for r in caplog.records if "deform_arrays" in r.getMessage()]
    assert compiled == []
    # The value is used, not frozen at the first one: a larger noise trusts the pairs' depth
    # less, so the targets differ (and a float and an array of it agree).
    assert float(jnp.max(jnp.abs(first.targets - second.targets))) > 1e-9
    np.testing.assert_array_equal(second.targets, as_array.targets)
