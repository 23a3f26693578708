"""End to end: a known face, projected with a known pose, is recovered from its feature points.

The "drawing" is the head morphed by its own shape targets (a different face) and projected
with a known pose; the pipeline sees only the projected feature points.
"""

import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax import DeformationSettings, RegistrationSettings, fit_drawing, render
from kabuki_jax.camera import Pose, project
from kabuki_jax.face import load_head
from kabuki_jax.io import ExtraPoint, FeaturePoints, KabukiInputError
from kabuki_jax.render import camera_from_pose

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

SHAPE = {
    "nose-scale-horiz-incr": 1.0,
    "mouth-scale-horiz-incr": 1.0,
    "nose-scale-vert-incr": 0.8,
    "l-eye-scale-incr": 0.8,
    "r-eye-scale-incr": 0.8,
    "nose-point-up": 0.6,
}
SIZE = (600, 800)
BLANK = np.full((SIZE[1], SIZE[0], 3), 255, np.uint8)
GROUPS = ("2", "3", "4", "5", "8", "9", "10", "11")


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def truth(head):
    return head.morph(SHAPE).astype(np.float64)


def drawing(head, truth, yaw, pitch=5.0, roll=-3.0):
    pose = Pose.from_yaw_pitch_roll(yaw, pitch, roll, t=(300.0, 400.0), scale=2500.0)
    seen = render.visible_vertices(truth, head.faces, camera_from_pose(pose, SIZE))
    names = tuple(n for n in head.fdp_names if n.split(".")[0] in GROUPS and seen[head.fdp[n]])
    xy = np.asarray(project(pose, truth[[head.fdp[n] for n in names]]))
    return pose, seen, FeaturePoints(names, xy)


def image_error(pose_a, va, pose_b, vb):
    return np.linalg.norm(np.asarray(project(pose_a, va)) - np.asarray(project(pose_b, vb)), axis=1)


# (yaw, bound on the image error of the face relative to the rigid fit)
VIEWS = [(0.0, 0.75), (35.0, 0.75), (-60.0, 0.8), (90.0, 0.75)]


@pytest.mark.parametrize(("yaw", "ratio"), VIEWS)
def test_known_face_and_pose_are_recovered(head, truth, yaw, ratio):
    pose, seen, points = drawing(head, truth, yaw)
    fit = fit_drawing(BLANK, points, texture=None)
    rigid = fit_drawing(BLANK, points, texture=None, deformation=None)
    # pose within 1°
    got = np.asarray(fit.pose.yaw_pitch_roll_deg())
    np.testing.assert_allclose(got, [yaw, 5.0, -3.0], atol=1.0)
    # the feature points are met: the paper's precise alignment
    assert max(fit.point_errors_px().values()) < 1e-3
    assert max(rigid.point_errors_px().values()) > 1.0
    # the whole visible face part now projects where the true face does, much better than
    # the registered generic head; in a frontal view the 3D error also drops clearly
    sel = head.regions["face_part"] & seen
    e_fit = image_error(fit.pose, fit.vertices[sel], pose, truth[sel]).mean()
    e_rigid = image_error(rigid.pose, rigid.vertices[sel], pose, truth[sel]).mean()
    assert e_fit < ratio * e_rigid
    if yaw == 0.0:
        d_fit = np.linalg.norm(fit.vertices[sel] - truth[sel], axis=1).mean()
        d_generic = np.linalg.norm(head.vertices[sel] - truth[sel], axis=1).mean()
        assert d_fit < 0.7 * d_generic
    # fit.json content is consistent with the model
    summary = fit.summary()
    assert set(summary["fdps_3d"]) == set(head.fdp_names)
    for name, xy in zip(points.names, points.xy, strict=True):
        np.testing.assert_allclose(summary["projected_fdps"][name], xy, atol=1e-3)
    assert len(summary["levels"]) == int(fit.deformation.rbf.n_levels) >= 2


def test_profile_stays_mirror_symmetric(head, truth):
    _, _, points = drawing(head, truth, 90.0)
    fit = fit_drawing(BLANK, points, texture=None)
    flipped = fit.vertices[head.mirror] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(flipped - fit.vertices).max() < 1e-6
    asym = fit_drawing(
        BLANK, points, texture=None, deformation=DeformationSettings(symmetric=False)
    )
    flipped = asym.vertices[head.mirror] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(flipped - asym.vertices).max() > 1e-4


def test_single_level_misses_the_points_that_multilevel_meets(head, truth):
    _, _, points = drawing(head, truth, 35.0)
    single = fit_drawing(BLANK, points, texture=None, deformation=DeformationSettings(max_levels=1))
    assert max(single.point_errors_px().values()) > 1e-2


def test_fixed_pose_parameters_are_held(head, truth):
    _, _, points = drawing(head, truth, 35.0)
    held = RegistrationSettings(fix={"yaw_deg": 20.0, "roll_deg": 0.0})
    fit = fit_drawing(BLANK, points, texture=None, registration=held)
    yaw, _, roll = np.asarray(fit.pose.yaw_pitch_roll_deg())
    np.testing.assert_allclose([yaw, roll], [20.0, 0.0], atol=1e-6)
    assert max(fit.point_errors_px().values()) < 1e-3  # the deformation still meets the points
    assert fit.summary()["settings"]["registration"]["fix"] == {"yaw_deg": 20.0, "roll_deg": 0.0}


def test_extra_points_are_constraints(head, truth):
    pose, _, points = drawing(head, truth, 0.0)
    v = int(np.argmax(np.where(head.regions["cheeks"], head.vertices[:, 0], -np.inf)))
    target = np.asarray(project(pose, truth[v][None]))[0] + [3.0, -2.0]
    with_extra = FeaturePoints(
        points.names, points.xy, extra=(ExtraPoint("cheek", v, tuple(target)),)
    )
    fit = fit_drawing(BLANK, with_extra, texture=None)
    assert fit.point_errors_px()["cheek"] < 1e-3


def _pts(names, xy, **kw):
    return FeaturePoints(tuple(names), np.asarray(xy, float), **kw)


GOOD = {
    "3.12": (250, 350),
    "3.7": (350, 350),
    "9.3": (300, 420),
    "8.4": (270, 480),
    "8.3": (330, 480),
    "2.1": (300, 560),
}


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (_pts(["3.12", "3.7", "9.3"], [(250, 350), (350, 350), (300, 420)]), "at least 4"),
        (_pts([*list(GOOD), "7.1"], [*GOOD.values(), (300, 700)]), "no vertex"),
        (_pts(list(GOOD), [*list(GOOD.values())[:-1], (300, 900)]), "outside"),
        (_pts(["3.12", "3.7", "9.3", "2.1"], [(0, 0), (10, 10), (20, 20), (30, 30)]), "one line"),
        (
            _pts([*list(GOOD), "11.4", "11.5"], [*GOOD.values(), (300, 100), (300, 90)]),
            "same head vertex",
        ),
        (
            _pts(list(GOOD), list(GOOD.values()), extra=(ExtraPoint("x", 10**7, (1.0, 1.0)),)),
            "vertex 10000000",
        ),
    ],
)
def test_input_errors(points, match):
    with pytest.raises(KabukiInputError, match=match):
        fit_drawing(BLANK, points, texture=None)


def test_bad_image_and_arguments():
    points = _pts(list(GOOD), list(GOOD.values()))
    with pytest.raises(KabukiInputError, match="uint8"):
        fit_drawing(BLANK.astype(np.float32), points)
    with pytest.raises(
        KabukiInputError, match=r"`texture` should be a kabuki_jax\.TextureSettings"
    ):
        fit_drawing(BLANK, points, texture=256)
    with pytest.raises(KabukiInputError, match="FeaturePoints"):
        fit_drawing(BLANK, {"3.12": (1, 2)})
    with pytest.raises(KabukiInputError, match="`registration` should be"):
        fit_drawing(BLANK, points, registration={"loss": "l2"})
    with pytest.raises(KabukiInputError, match="`deformation` should be"):
        fit_drawing(BLANK, points, deformation="rigid")


# Every setting is checked when it is made, with the bounds of the command-line flags; a bool
# is not a number (issue 12, item 6).
SETTINGS_ERRORS = [
    (lambda: kj.TextureSettings(size=1), r"`size` should be an int in \[16, 8192\]"),
    (lambda: kj.TextureSettings(size=True), r"`size` should be an int"),
    (lambda: kj.TextureSettings(size=8193), r"`size` should be an int"),
    (lambda: kj.TextureSettings(size=64.0), r"`size` should be an int"),
    (lambda: kj.TextureSettings(fill="blur"), r"`fill` should be 'mirror' or 'skin'"),
    (lambda: kj.TextureSettings(face_region=1), r"`face_region` should be True or False"),
    (lambda: kj.TextureSettings(eyes="glass"), r"`eyes` should be .painted. or .drawing."),
    (lambda: DeformationSettings(shrink=1.0), r"`shrink` should lie in \(0, 1\)"),
    (lambda: DeformationSettings(shrink=True), r"`shrink` should be a number"),
    (lambda: DeformationSettings(shrink=float("nan")), r"`shrink` should lie in"),
    (lambda: DeformationSettings(tol=-1.0), r"`tol` should be finite and ≥ 0"),
    (lambda: DeformationSettings(max_levels=0), r"`max_levels` should be an int in \[1, 64\]"),
    (lambda: DeformationSettings(max_levels=True), r"`max_levels` should be an int"),
    (lambda: DeformationSettings(max_levels=2.0), r"`max_levels` should be an int"),
    (lambda: DeformationSettings(kernel="sinc"), r"unknown `kernel` 'sinc'"),
    (lambda: DeformationSettings(ridge="aic"), r"`ridge` should be one of"),
    (lambda: DeformationSettings(ridge=-1.0), r"`ridge` as a fixed λ"),
    (lambda: DeformationSettings(lambda_floor=2.0), r"`lambda_floor` should lie in"),
    (lambda: DeformationSettings(symmetric=1), r"`symmetric` should be True or False"),
    (lambda: DeformationSettings(skip_rejected=1), r"`skip_rejected` should be True or False"),
    (lambda: DeformationSettings(outline=1), r"`outline` should be True or False"),
    (
        lambda: DeformationSettings(outline_spacing=0.0),
        r"`outline_spacing` should be finite and > 0",
    ),
    (lambda: DeformationSettings(outline_spacing=float("inf")), r"`outline_spacing` should be"),
    (
        lambda: DeformationSettings(outline_spacing="1cm"),
        r"`outline_spacing` should be a real number",
    ),
    (lambda: DeformationSettings(outline_levels=0), r"`outline_levels` should be None or an"),
    (lambda: DeformationSettings(outline_levels=2.0), r"`outline_levels` should be None or"),
    (lambda: DeformationSettings(outline_levels=True), r"`outline_levels` should be None or"),
    (lambda: DeformationSettings(slide="11.1"), r"`slide` should be a sequence of FDP names"),
    (lambda: DeformationSettings(slide=("11.9",)), r"`slide`: unknown MPEG-4 feature point"),
    (lambda: DeformationSettings(slide=(11.1,)), r"`slide`: FDP name must be a string"),
    (lambda: DeformationSettings(slide=("11.1", "11.1")), r"`slide` names a point twice"),
    (lambda: RegistrationSettings(loss="huber"), r"`loss` should be L2\(\), Huber"),
    (lambda: RegistrationSettings(camera="ortho"), r"`camera` should be"),
    (lambda: RegistrationSettings(solver="lm"), r"`solver` should be an optimistix"),
    (lambda: RegistrationSettings(max_steps=0), r"`max_steps` should be an int"),
    (lambda: RegistrationSettings(max_steps=True), r"`max_steps` should be an int"),
    (lambda: RegistrationSettings(fix={"yaw": 3.0}), r"`fix` has unknown key 'yaw'"),
    (lambda: RegistrationSettings(fix=[("yaw_deg", 3.0)]), r"`fix` should be a mapping"),
    (lambda: RegistrationSettings(fix={"scale": -1.0}), r"`fix\['scale'\]` must be finite"),
    (lambda: RegistrationSettings(fix={"tx": float("nan")}), r"`fix\['tx'\]` must be finite"),
    (lambda: RegistrationSettings(fix={"tx": "left"}), r"`fix\['tx'\]` should be a"),
    (lambda: RegistrationSettings(fix={"tx": True}), r"`fix\['tx'\]` should be a number"),
    (lambda: RegistrationSettings(ambiguity=1.5), r"`ambiguity` should lie in"),
    (lambda: kj.Huber(delta=0.0), r"`delta` should be finite and > 0"),
    (lambda: kj.Cauchy(scale=float("inf")), r"`scale` should be finite and > 0"),
    (lambda: kj.Huber(delta="wide"), r"`delta` should be a real number"),
    (lambda: kj.Perspective(0.0), r"`focal` should be a finite number of pixels > 0"),
    (lambda: kj.Perspective(True), r"`focal` should be a number"),
    (lambda: kj.Perspective(800.0, (1.0,)), r"`principal_point` should be 2 finite"),
]


@pytest.mark.parametrize(("make", "match"), SETTINGS_ERRORS)
def test_settings_are_checked_when_made(make, match):
    with pytest.raises(KabukiInputError, match=match):
        make()


def test_a_float32_fit_with_the_prior_runs_in_a_float64_session():
    """The suite runs with x64 on, as a notebook may. A float32 fit with the identity prior
    failed there ("Vector and operator structures do not match": optimistix's
    Levenberg–Marquardt damping was a float64 beside float32 unknowns); now it runs in
    float32 and meets its points."""
    from kabuki_jax import demo

    drawing = demo.draw_kabuki("front")
    fit = fit_drawing(
        None,
        drawing.points,
        head=load_head("ict"),
        identity=kj.IdentitySettings(),
        texture=None,
        dtype=np.float32,
    )
    assert fit.ok and fit.identity is not None
    assert np.asarray(fit.identity.z).dtype == np.float32
    assert max(fit.point_errors_px().values()) < 1e-3
