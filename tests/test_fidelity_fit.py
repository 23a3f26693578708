"""The fidelity stage inside the real fit (issue 9): the identity prior in the batched core,
symmetry-stereo targets in the deformation, outline points, the inner iBUG-68 points.

Ground truth comes from a different model than the prior (no circularity): the MakeHuman head
morphed by its own artist shape targets, while the prior's modes are the ICT identity modes
carried onto that head. Drawings are projections with a known pose.
"""

import dataclasses

import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax import DeformationSettings
from kabuki_jax.camera import Pose, project
from kabuki_jax.deform import deform_arrays
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints, KabukiInputError
from kabuki_jax.pipeline import resolve_points
from kabuki_jax.render import camera_from_pose, visible_vertices
from kabuki_jax.shape import IdentitySettings

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default).
pytestmark = pytest.mark.usefixtures("makehuman_default")

SIZE = (600, 800)
GROUPS = ("2", "3", "4", "5", "8", "9", "10", "11")
PRIOR = IdentitySettings()
SHAPE = {"nose-scale-horiz-incr": 0.8, "mouth-scale-horiz-incr": 0.6, "nose-point-up": 0.6}


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def truth(head):
    return head.morph(SHAPE).astype(np.float64)


def drawing(head, truth, yaw, pitch=4.0):
    pose = Pose.from_yaw_pitch_roll(yaw, pitch, 0.0, t=(300.0, 400.0), scale=2500.0)
    seen = visible_vertices(truth, head.faces, camera_from_pose(pose, SIZE))
    names = tuple(n for n in head.fdp_names if n.split(".")[0] in GROUPS and seen[head.fdp[n]])
    xy = np.asarray(project(pose, truth[[head.fdp[n] for n in names]]))
    return pose, FeaturePoints(names, xy)


@pytest.fixture(scope="module")
def fits(head, truth):
    """One batch with the prior: a three-quarter drawing and a broken one."""
    _, points = drawing(head, truth, 35.0)
    bad = FeaturePoints(points.names[:3], points.xy[:3])
    return points, kj.fit_drawings(None, [points, bad], texture=None, identity=PRIOR)


def test_prior_runs_in_the_batch_and_points_stay_exact(head, fits):
    _, (item, bad) = fits
    assert item.ok and bad.status == "invalid_input"
    fit = item.fit
    assert fit.identity is not None and fit.identity_settings == IdentitySettings()
    k = head.identity.num_modes
    assert fit.identity.z.shape == (k,) and np.all(np.isfinite(fit.identity.z))
    assert float(fit.identity.noise_px) > 0
    # the identity moved the head before the RBF; the RBF still meets every given point
    assert np.abs(np.asarray(fit.identity.vertices) - head.vertices).max() > 1e-4
    assert max(fit.point_errors_px().values()) < 1e-3
    # the registration reports the prior's pose, consistent with its errors
    q = np.asarray(project(fit.pose, np.asarray(fit.identity.vertices)[fit.vertex_index]))
    err = np.linalg.norm(q - fit.image_points, axis=1)
    np.testing.assert_allclose(np.asarray(fit.registration.errors), err, atol=1e-2)
    summary = fit.summary()["settings"]
    assert summary["identity"]["modes"] == k and summary["identity"]["rule"] == "evidence"
    assert summary["identity"]["landmark_std_m"] == pytest.approx(4.2e-3)
    assert summary["identity"]["per_landmark"] is True
    assert summary["deformation"]["stereo"] is None


def test_the_prior_is_the_default_and_none_is_the_paper_fit(head, truth, fits):
    points, (item, _) = fits
    on = kj.fit_drawing(None, points, texture=None)
    assert on.identity_settings == IdentitySettings() and on.identity is not None
    # the same fit as the batch's explicit IdentitySettings() (float32, another chunk size)
    np.testing.assert_allclose(on.vertices, item.fit.vertices, atol=1e-4)
    off = kj.fit_drawing(None, points, texture=None, identity=None)
    assert off.identity is None and off.summary()["settings"]["identity"] is None
    assert max(off.point_errors_px().values()) < 1e-3
    assert np.abs(off.vertices - item.fit.vertices).max() > 1e-5
    # a head without an identity basis fits without a prior by default (and refuses one)
    bare = dataclasses.replace(head, identity=None)
    plain = kj.fit_drawing(None, points, texture=None, head=bare)
    assert plain.identity is None
    np.testing.assert_allclose(plain.vertices, off.vertices, atol=1e-6)
    with pytest.raises(KabukiInputError, match="no identity basis"):
        kj.fit_drawing(None, points, texture=None, head=bare, identity=IdentitySettings())


def test_identity_settings_are_checked(head, fits):
    points, _ = fits
    with pytest.raises(KabukiInputError, match="`identity` should be"):
        kj.fit_drawing(None, points, identity="on")
    with pytest.raises(KabukiInputError, match="identity modes"):
        kj.fit_drawing(None, points, identity=IdentitySettings(num_modes=10_000))
    with pytest.raises(ValueError, match="num_modes"):
        IdentitySettings(num_modes=-1)


def test_stereo_targets_recover_depth(head):
    """A symmetric face at 45°: stereo targets give the given points their depth, the
    constant-depth ones do not; both meet the points exactly; plane points stay on x = 0."""
    sym = {"nose-scale-horiz-incr": 0.8, "nose-point-up": 0.8, "mouth-scale-horiz-incr": 0.6}
    truth = head.morph(sym).astype(np.float64)
    pose, points = drawing(head, truth, 45.0, pitch=0.0)
    _, vidx, xy = resolve_points(head, points)  # one constraint per head position
    args = (head.vertices.astype(np.float64), vidx, xy, np.ones(len(vidx), bool))
    view = np.asarray(pose.matrix())[2]
    errs = {}
    for stereo in (False, True):
        d = deform_arrays(*args, head.mirror, pose, DeformationSettings(stereo=stereo))
        got = np.asarray(d.vertices)[vidx]
        errs[stereo] = np.abs((got - truth[vidx]) @ view).mean()
        assert float(np.max(d.error_px)) < 1e-3
        plane = np.all(head.vertices[head.mirror[vidx]] == head.vertices[vidx], axis=1)
        if stereo:
            assert np.abs(got[plane, 0]).max() < 1e-3
    assert errs[True] < 0.6 * errs[False]
    with pytest.raises(KabukiInputError, match="`stereo`"):
        DeformationSettings(stereo="yes")


def test_a_detector_pts_file_fits_with_all_its_points(head, truth, tmp_path):
    """A 68-point .pts as a landmark detector writes it: the 19 crosswalk points are FDPs, the
    other inner points become vertex points through head.ibug68, the jaw becomes the outline
    that the identity prior matches to the occluding contour."""
    from kabuki_jax.face import IBUG68_TO_MPEG4
    from kabuki_jax.io import read_points

    pose = Pose.from_yaw_pitch_roll(10.0, 3.0, 0.0, t=(300.0, 400.0), scale=2500.0)
    xy = np.asarray(project(pose, truth[head.ibug68]))
    path = tmp_path / "face.pts"
    body = "\n".join(f"{x:.3f} {y:.3f}" for x, y in xy)
    path.write_text(f"version: 1\nn_points: 68\n{{\n{body}\n}}\n")
    points = read_points(path)
    assert points.ibug68.shape == (68, 2) and len(points.outline) == 17
    fit = kj.fit_drawing(None, points, texture=None, identity=PRIOR)
    inner = [n for n in fit.names if n.startswith("ibug.")]
    assert len(inner) == 51 - sum(k >= 18 for k in IBUG68_TO_MPEG4)
    assert len(fit.names) == len(inner) + len(IBUG68_TO_MPEG4)
    assert max(fit.point_errors_px().values()) < 1e-3
    assert fit.identity.outline_index.shape == (17,)
    assert fit.summary()["settings"]["identity"]["outline_points"] == 17
    # the jaw points were matched to contour vertices near them
    assert float(np.median(np.asarray(fit.identity.outline_errors_px))) < 15.0
    # a subset keeps only the named points (no iBUG extras come back)
    assert points.subset(points.names).ibug68 is None


def test_a_failed_prior_keeps_the_rigid_head_and_says_so(head, fits):
    points, _ = fits
    failing = dict(texture=None, deformation=None, identity=IdentitySettings(max_steps=1))
    # chunk=1: the batch runs the program that fit_drawing below reuses (one compilation)
    (item,) = kj.fit_drawings(None, [points], chunk=1, **failing)
    assert item.status == "identity_failed" and "identity-prior" in item.message
    np.testing.assert_array_equal(item.fit.vertices, head.vertices.astype(np.float64))
    with pytest.raises(kj.FitError, match="identity-prior"):
        kj.fit_drawing(None, points, **failing)


def test_cli_flags_choose_the_head_and_the_prior():
    from kabuki_jax.cli import _fit_kwargs, build_parser

    base = ["fit", "d.png", "--points", "p.json", "--out", "o"]
    on = _fit_kwargs(build_parser().parse_args([*base, "--head", "ict"]))
    assert on["identity"] == IdentitySettings() and on["head"].name == "ict"
    assert _fit_kwargs(build_parser().parse_args([*base, "--prior"]))["identity"] == on["identity"]
    off = _fit_kwargs(build_parser().parse_args([*base, "--no-prior"]))
    assert off["identity"] is None and off["head"].name == "makehuman"
    spread = _fit_kwargs(build_parser().parse_args([*base, "--landmark-std", "0"]))
    assert spread["identity"] == IdentitySettings(landmark_std=0.0)
    with pytest.raises(KabukiInputError, match="cannot go with --no-prior"):
        _fit_kwargs(build_parser().parse_args([*base, "--no-prior", "--landmark-std", "0.001"]))
    one = _fit_kwargs(build_parser().parse_args([*base, "--one-spread"]))
    assert one["identity"] == IdentitySettings(per_landmark=False)
    assert not bool(one["identity"].per_landmark) and bool(on["identity"].per_landmark)
    with pytest.raises(KabukiInputError, match="--one-spread is the prior's"):
        _fit_kwargs(build_parser().parse_args([*base, "--no-prior", "--one-spread"]))
    with pytest.raises(SystemExit):
        build_parser().parse_args([*base, "--head", "bust"])
