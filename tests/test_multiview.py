"""Several views of one face (issue 9 §5): one head, a pose per view, triangulated points.

Ground truth is the MakeHuman head morphed by its own artist shape targets (nose depth and
hump, chin prominence: shape a single view cannot see all of), drawn by projection at known
poses; the fit sees only the projected feature points. The identity prior (the ICT modes) is
off, as by default, so no fit here can reproduce the truth by construction.
"""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax.camera import Pose, project
from kabuki_jax.face import FDP_TABLE, IBUG68_TO_MPEG4, load_head
from kabuki_jax.io import FeaturePoints, KabukiInputError
from kabuki_jax.render import camera_from_pose, visible_vertices
from kabuki_jax.texture import blend_view_textures

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default).
pytestmark = pytest.mark.usefixtures("makehuman_default")

GROUPS = ("2", "3", "4", "5", "8", "9", "10", "11")
SHAPE = {
    "nose-scale-depth-incr": 0.8,
    "chin-prominent-incr": 0.7,
    "nose-scale-horiz-incr": 0.6,
    "mouth-scale-horiz-incr": 0.6,
    "nose-hump-incr": 0.5,
}
# Different sizes on purpose: each view's points are checked against its own image.
SIZES = {"front": (600, 800), "profile": (640, 820)}
FRONT, PROFILE = (200, 40, 40), (40, 40, 200)  # plain drawings' colours
TEXTURE = kj.TextureSettings(size=64, face_region=False, eyes="drawing")
NAMES19 = tuple(IBUG68_TO_MPEG4.values())


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def truth(head):
    return head.morph(SHAPE).astype(np.float64)


def drawing(head, truth, yaw, size, pitch=4.0, view="auto"):
    """The truth's visible feature points at a known pose (one name per head position)."""
    pose = Pose.from_yaw_pitch_roll(yaw, pitch, 0.0, t=(300.0, 400.0), scale=2500.0)
    seen = visible_vertices(truth, head.faces, camera_from_pose(pose, size))
    names, at = [], set()
    for n in head.fdp_names:
        key = tuple(head.vertices[head.fdp[n]].tolist())
        if n.split(".")[0] in GROUPS and seen[head.fdp[n]] and key not in at:
            names.append(n)
            at.add(key)
    xy = np.asarray(project(pose, truth[[head.fdp[n] for n in names]]))
    return FeaturePoints(tuple(names), xy, view=view)


def plain(size, colour):
    return np.broadcast_to(np.asarray(colour, np.uint8), (size[1], size[0], 3)).copy()


@pytest.fixture(scope="module")
def views(head, truth):
    return [
        drawing(head, truth, 0.0, SIZES["front"], view="front"),
        drawing(head, truth, -90.0, SIZES["profile"], view="right"),
    ]


@pytest.fixture(scope="module")
def images():
    return [plain(SIZES["front"], FRONT), plain(SIZES["profile"], PROFILE)]


@pytest.fixture(scope="module")
def both(views, images):
    return kj.fit_views(images, views, texture=TEXTURE)


def similarity(src, dst):
    """Least-squares similarity transform taking ``src`` (n, 3) onto ``dst`` (Umeyama)."""
    ms, md = src.mean(0), dst.mean(0)
    u, s, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    k = np.trace(np.diag(s) @ d) / np.sum((src - ms) ** 2)
    return lambda x: k * (x - ms) @ (u @ d @ vt).T + md


def error_3d_mm(head, truth, vertices):
    """Mean face-vertex distance to the truth after similarity alignment on the 19 iBUG FDPs
    (the issue's protocol, vertex to vertex: both meshes are the MakeHuman head's)."""
    idx = [head.fdp[n] for n in NAMES19]
    aligned = similarity(vertices[idx], truth[idx])(vertices)
    face = head.regions["face_part"]
    return 1e3 * float(np.linalg.norm(aligned[face] - truth[face], axis=1).mean())


def test_front_and_profile_beat_either_view(head, truth, views, both):
    single = [kj.fit_drawing(None, p, texture=None) for p in views]
    errs = [error_3d_mm(head, truth, f.vertices) for f in single]
    err_both = error_3d_mm(head, truth, both.vertices)
    rigid = error_3d_mm(head, truth, head.vertices.astype(np.float64))
    # measured: front 1.71 mm, profile 1.26 mm, both 1.08 mm (0.86×), rigid 1.95 mm
    assert err_both <= 0.9 * min(errs), (errs, err_both)
    assert err_both < rigid


def test_every_point_is_met_in_every_view_and_triangulated(head, truth, views, both):
    assert both.ok and len(both.views) == 2 and both.failed_view is None
    for view, points in zip(both.views, views, strict=True):
        assert view.names == points.names
        assert float(np.max(view.errors_px)) < 1e-3  # float64, views that agree
    yaws = [float(v.pose.yaw_pitch_roll_deg()[0]) for v in both.views]
    rigid = [float(v.registration.pose.yaw_pitch_roll_deg()[0]) for v in both.views]
    print("YAWS", yaws, rigid)
    # points seen twice are triangulated: up to the similarity the views cannot fix, their
    # targets are the truth's points
    shape = both.shape
    twice = np.asarray(shape.views_seen) == 2
    assert twice.sum() >= 12 and bool(shape.adjusted)  # enough for the bundle adjustment
    idx = np.asarray(both.views[0].vertex_index)
    rows = np.flatnonzero(twice[: len(idx)])  # view 0's points come first, in order
    got, want = np.asarray(shape.targets)[rows], truth[idx[rows]]
    print("SIM", np.abs(similarity(got, want)(got) - want).max())
    # FaceFit of view 0: the export's reprojection errors are view 0's
    assert max(both.point_errors_px().values()) < 1e-3


def test_float32_views_that_agree_are_met_to_1e_3_px(views, images):
    """As users get it, in float32: the bundle adjustment's last τ (float32 stops two rounds
    short of float64) left the views' poses disagreeing on the points seen twice, by 2e-3 px on
    the demo's drawings; the consistency solve after it takes them to the working precision."""
    fit = kj.fit_views(images, views, texture=None, dtype=np.float32)
    assert fit.ok and bool(fit.shape.adjusted)
    assert np.asarray(fit.shape.targets).dtype == np.float32
    worst = max(float(np.max(v.errors_px)) for v in fit.views)
    print("WORST32", worst)
    assert worst < 1e-3, worst


def test_fit_json_records_every_view(both, tmp_path):
    paths = kj.export_fit(both, tmp_path / "out", preview_size=32)
    summary = json.loads(paths["fit.json"].read_text())
    assert [v["view"] for v in summary["views"]] == ["front", "right"]
    assert summary["views"][1]["image_size"] == list(SIZES["profile"])
    yaw = float(both.views[1].pose.yaw_pitch_roll_deg()[0])
    assert summary["views"][1]["pose"]["yaw_deg"] == pytest.approx(yaw, abs=1e-9)
    assert summary["pose"]["yaw_deg"] == summary["views"][0]["pose"]["yaw_deg"]
    assert max(summary["views"][1]["fit_error_px"].values()) < 1e-3
    assert paths["texture.png"].is_file() and paths["face.glb"].is_file()


def test_texture_blends_the_views_by_view_angle(head, both):
    blend = both.drawing_texture
    assert both.texture.shape == (64, 64, 3)
    on = np.asarray(blend.weights).sum(0) > 0
    np.testing.assert_allclose(np.asarray(blend.weights).sum(0)[on], 1.0, atol=1e-5)
    front_view, profile_view = (v.texture for v in both.views)
    tex = both.texture.astype(float)
    # seen squarely by the front only (its weight 1, the profile's 0): the front's colour
    only_front = (front_view.weight > 0.99) & (profile_view.weight == 0) & on
    only_profile = (profile_view.weight > 0.99) & (front_view.weight == 0) & on
    assert only_front.sum() > 20 and only_profile.sum() > 20
    assert np.abs(tex[only_front] - FRONT).max() <= 2
    assert np.abs(tex[only_profile] - PROFILE).max() <= 2
    # seen by both: a mix, leaning to the view that faces the surface more squarely
    shared = (front_view.weight > 0.99) & (profile_view.weight > 0.99)
    assert shared.sum() > 10
    red = tex[shared][:, 0]
    assert red.min() < FRONT[0] - 5 and red.max() > PROFILE[0] + 5
    with pytest.raises(ValueError, match="cosines"):
        blend_view_textures(blend.views, [], head.faces, head.uvs)


def test_input_errors_name_the_view(head, truth, views, images):
    with pytest.raises(KabukiInputError, match="`images` has 1 entries but `points` has 2"):
        kj.fit_views(images[:1], views)
    with pytest.raises(KabukiInputError, match="one FeaturePoints per view"):
        kj.fit_views(None, views[0])
    with pytest.raises(KabukiInputError, match="view 1: `points` should hold FeaturePoints"):
        kj.fit_views(None, [views[0], {"3.12": (1, 2)}])
    with pytest.raises(KabukiInputError, match="`points` is empty"):
        kj.fit_views(None, [])
    few = FeaturePoints(views[1].names[:3], views[1].xy[:3])
    with pytest.raises(KabukiInputError, match=r"view 1: .*at least 4 are needed"):
        kj.fit_views(None, [views[0], few])
    assert kj.fit_views(None, [views[0], few], throw=False) is None
    # a point inside the front's 600-px width but outside a smaller second image
    small = plain((300, 800), PROFILE)
    with pytest.raises(KabukiInputError, match=r"view 1: .*outside the 300×800 image"):
        kj.fit_views([images[0], small], [views[0], views[0]])
    with pytest.raises(KabukiInputError, match="`stereo` should be"):
        kj.fit_views(None, views, stereo="on")
    with pytest.raises(KabukiInputError, match="`kumadori` should be a KumadoriInput"):
        kj.fit_views(None, views, kumadori=(images[0], views[0]))


def test_a_failing_view_gives_a_status_not_an_exception(views):
    # the front drawing with every left/right label swapped: only a head facing away fits it
    names = tuple(FDP_TABLE[n].mirror or n for n in views[0].names)
    swapped = FeaturePoints(names, views[0].xy, view="front")
    fit = kj.fit_views(None, [views[1], swapped], throw=False, texture=None)
    assert fit.status == "faces_away" and fit.failed_view == 1
    assert fit.message.startswith("view 1 (") and "facing away" in fit.message
    assert fit.shape is None and len(fit.views) == 2
    with pytest.raises(kj.FitError, match=r"view 1 .*facing away"):
        kj.fit_views(None, [views[1], swapped], texture=None)


def _cli(argv):
    import contextlib
    import io

    from kabuki_jax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_cli_fits_the_views_as_one_head(views, images, both, tmp_path):
    from kabuki_jax.io import write_image, write_points

    files = []
    for name, image, points in zip(("front", "profile"), images, views, strict=True):
        files += [
            str(write_image(tmp_path / f"{name}.png", image)),
            str(write_points(tmp_path / f"{name}.json", points)),
        ]
    out = tmp_path / "out"
    argv = ["fit", files[0], "--points", files[1], "--view", files[2], files[3]]
    rc, stdout, stderr = _cli([*argv, "--out", str(out), "--no-texture", "--quiet"])
    assert rc == 0, stderr
    assert "one head, 2 views" in stdout and "view 1 (" in stdout
    summary = json.loads((out / "fit.json").read_text())
    assert len(summary["views"]) == 2
    np.testing.assert_allclose(
        summary["views"][1]["pose"]["rotvec"],
        np.asarray(both.views[1].pose.rotvec),
        atol=1e-6,
    )
    # --kumadori goes with --view too; half of the pair is refused before anything is written
    rc, _, stderr = _cli([*argv, "--kumadori", files[0], "--out", str(tmp_path / "k")])
    assert rc == 2 and "--kumadori and --kumadori-points go together" in stderr
    assert not (tmp_path / "k").exists()


def test_kumadori_is_painted_over_the_blended_views(views):
    """The make-up (paper §4.2) maps onto the joint head and covers the blend where it is
    drawn; elsewhere the texture is the views' blend unchanged."""
    from kabuki_jax import demo
    from kabuki_jax.pipeline import KumadoriInput, TextureSettings

    grey = (128, 128, 128)
    images = [plain(SIZES["front"], grey), plain(SIZES["profile"], grey)]
    sheet = demo.draw_kumadori()
    kumadori = KumadoriInput(np.asarray(sheet.image), sheet.points)
    fit = kj.fit_views(images, views, texture=TextureSettings(size=256), kumadori=kumadori)
    assert fit.kumadori is not None and fit.kumadori_input is kumadori
    assert "kumadori" in fit.timings
    blend = fit.drawing_texture.texture  # the views' blend, before the make-up
    changed = np.any(fit.texture != blend, axis=-1)
    assert 0.005 < changed.mean() < 0.5  # the make-up's strokes, not the whole texture
    # the strokes are the sheet's red, over the grey of both drawings
    rgb = fit.texture[changed].astype(int)
    assert np.median(rgb[:, 0] - rgb[:, 2]) > 40


def profile_outline(head, truth, pose, step=8.0):
    """The truth's drawn profile line: per band of image rows from brow to chin, its most
    forward vertex (the silhouette), as pixels without vertex names."""
    q = np.asarray(project(pose, truth))
    ends = np.asarray(project(pose, truth[[head.fdp[n] for n in ("4.1", "2.1", "9.3", "10.1")]]))
    facing = np.sign(ends[2, 0] - ends[3, 0])
    skin = head.parts["skin"]
    line = []
    for row in np.arange(ends[0, 1], ends[1, 1], step):
        band = skin & (q[:, 1] >= row) & (q[:, 1] < row + step)
        line.append(q[band][np.argmax(facing * q[band, 0])])
    return np.asarray(line)


def test_each_views_outline_reaches_the_joint_identity(head, truth, views):
    """With the identity prior, a view's drawn outline joins the joint fit (as for one
    drawing); without it the outline is not used."""
    pose = Pose.from_yaw_pitch_roll(-90.0, 4.0, 0.0, t=(300.0, 400.0), scale=2500.0)
    line = profile_outline(head, truth, pose)
    side = FeaturePoints(views[1].names, views[1].xy, view="right", outline=line)
    # The points are the head's own vertices: no landmark-definition spread (with the
    # default 4.2 mm the floored noise weighs the outline less: 0.83× here, not < 0.8×).
    prior = kj.shape.IdentitySettings(num_modes=10, landmark_std=0.0)
    fit = kj.fit_views(None, [views[0], side], identity=prior, texture=None)
    assert fit.ok
    errs = np.asarray(fit.shape.outline_errors_px)
    assert errs.shape[0] == 2 and errs.shape[1] >= len(line)  # padded to a bucket
    assert not errs[0].any()  # the front drew none
    assert not errs[1, len(line) :].any()
    assert fit.identity.outline_errors_px.shape == (0,)  # view 0's, as for its FaceFit
    # The profile's silhouette is closer to the drawn line than the same prior fit without it
    # (distance across the silhouette, at the joint fit's identity and final profile pose).
    points_only = kj.fit_views(None, [views[0], views[1]], identity=prior, texture=None)
    sh = kj.shape.shape_head(head, 10)

    def across(f):
        v, pose = jnp.asarray(f.shape.vertices), f.views[1].pose
        m = kj.shape.match_outline(v, sh, pose, jnp.asarray(line), jnp.ones(len(line), bool))
        gap = np.asarray(project(pose, v[m.vertex_index])) - line
        return np.median(np.abs(np.sum(np.asarray(m.normal) * gap, axis=1)))

    assert across(fit) < 0.8 * across(points_only)
    # Without the prior the outline is ignored, as for one drawing.
    plain_fit = kj.fit_views(None, [views[0], side], texture=None, identity=None)
    assert plain_fit.shape.outline_index.shape == (2, 0)
