"""End to end: a known face, projected with a known pose, is recovered from its feature points.

The "drawing" is the head morphed by its own shape targets (a different face) and projected
with a known pose; the pipeline sees only the projected feature points.
"""

import numpy as np
import pytest

from kabuki_jax import fit_drawing, render
from kabuki_jax.camera import Pose, project
from kabuki_jax.face import load_head
from kabuki_jax.io import ExtraPoint, FeaturePoints, KabukiInputError
from kabuki_jax.render import camera_from_pose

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
    fit = fit_drawing(BLANK, points, texture_size=0)
    rigid = fit_drawing(BLANK, points, texture_size=0, rigid=True)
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
    fit = fit_drawing(BLANK, points, texture_size=0)
    flipped = fit.vertices[head.mirror] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(flipped - fit.vertices).max() < 1e-6
    asym = fit_drawing(BLANK, points, texture_size=0, symmetric=False)
    flipped = asym.vertices[head.mirror] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(flipped - asym.vertices).max() > 1e-4


def test_single_level_misses_the_points_that_multilevel_meets(head, truth):
    _, _, points = drawing(head, truth, 35.0)
    single = fit_drawing(BLANK, points, texture_size=0, max_levels=1)
    assert max(single.point_errors_px().values()) > 1e-2


def test_fixed_pose_parameters_are_held(head, truth):
    _, _, points = drawing(head, truth, 35.0)
    fit = fit_drawing(BLANK, points, texture_size=0, fix={"yaw_deg": 20.0, "roll_deg": 0.0})
    yaw, _, roll = np.asarray(fit.pose.yaw_pitch_roll_deg())
    np.testing.assert_allclose([yaw, roll], [20.0, 0.0], atol=1e-6)
    assert max(fit.point_errors_px().values()) < 1e-3  # the deformation still meets the points
    assert fit.summary()["options"]["fix"] == {"yaw_deg": 20.0, "roll_deg": 0.0}


def test_extra_points_are_constraints(head, truth):
    pose, _, points = drawing(head, truth, 0.0)
    v = int(np.argmax(np.where(head.regions["cheeks"], head.vertices[:, 0], -np.inf)))
    target = np.asarray(project(pose, truth[v][None]))[0] + [3.0, -2.0]
    with_extra = FeaturePoints(
        points.names, points.xy, extra=(ExtraPoint("cheek", v, tuple(target)),)
    )
    fit = fit_drawing(BLANK, with_extra, texture_size=0)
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
        fit_drawing(BLANK, points, texture_size=0)


def test_bad_image_and_arguments():
    points = _pts(list(GOOD), list(GOOD.values()))
    with pytest.raises(KabukiInputError, match="uint8"):
        fit_drawing(BLANK.astype(np.float32), points)
    with pytest.raises(KabukiInputError, match="texture_size"):
        fit_drawing(BLANK, points, texture_size=-1)
    with pytest.raises(KabukiInputError, match="FeaturePoints"):
        fit_drawing(BLANK, {"3.12": (1, 2)})
