"""The embedded demo input: drawings, Kumadori sheets and their exact feature points."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kabuki_jax import demo
from kabuki_jax.camera import project
from kabuki_jax.face import FDP_TABLE, load_head, validate_fdp_name
from kabuki_jax.io import read_image, read_points

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default).
pytestmark = pytest.mark.usefixtures("makehuman_default")

SIZE = (300, 400)


@pytest.fixture(scope="module")
def drawings() -> dict[str, demo.DemoDrawing]:
    return {v: demo.draw_kabuki(v, size=SIZE) for v in ("front", "profile", "three_quarter")}


@pytest.fixture(scope="module")
def sheets() -> dict[str, demo.DemoMakeup]:
    return {s: demo.draw_kumadori(style=s) for s in demo.KUMADORI_STYLES}


def _window(image: np.ndarray, xy, r: int = 3) -> np.ndarray:
    x, y = (round(float(c)) for c in xy)
    return image[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].reshape(-1, 3).astype(int)


def _xy(d, name: str) -> np.ndarray:
    return d.points.xy[d.points.names.index(name)]


# --------------------------------------------------------------------------------- the actor


def test_demo_face_is_the_generic_head_morphed():
    head = load_head()
    face = demo.demo_face()
    assert face.shape == head.vertices.shape and face.dtype == np.float32
    np.testing.assert_array_equal(face, demo.demo_face())
    np.testing.assert_array_equal(face, head.morph(demo.DEMO_SHAPE_WEIGHTS))
    # A characterful face: the chin comes forward and the brows go up.
    assert face[head.fdp["2.10"], 2] > head.vertices[head.fdp["2.10"], 2] + 1e-3
    assert face[head.fdp["4.4"], 1] > head.vertices[head.fdp["4.4"], 1] + 1e-3
    other = demo.demo_face(3)
    assert not np.array_equal(other, face)
    np.testing.assert_array_equal(other, demo.demo_face(3))


@pytest.mark.parametrize("seed", [-1, 1.5, True, "0"])
def test_demo_face_rejects_bad_seed(seed):
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        demo.demo_face(seed)


# ------------------------------------------------------------------------------ the drawings


def test_drawing_is_deterministic(drawings):
    again = demo.draw_kabuki("front", size=SIZE)
    first = drawings["front"]
    assert again.image.tobytes() == first.image.tobytes()
    assert again.points.names == first.points.names
    np.testing.assert_array_equal(again.points.xy, first.points.xy)
    # The seed changes the paper (and the actor), so it is not a constant picture.
    assert demo.draw_kabuki("front", size=SIZE, seed=1).image.tobytes() != first.image.tobytes()


@pytest.mark.parametrize("view", ["front", "profile", "three_quarter"])
def test_points_are_exact_projections_inside_the_image(drawings, view):
    d = drawings[view]
    head = load_head()
    assert d.image.shape == (SIZE[1], SIZE[0], 3) and d.image.dtype == np.uint8
    assert not d.image.flags.writeable and not d.vertices.flags.writeable
    np.testing.assert_array_equal(d.vertices, demo.demo_face())
    index = [head.fdp[n] for n in d.points.names]
    np.testing.assert_array_equal(d.points.xy, np.asarray(project(d.pose, d.vertices[index])))
    assert np.all(d.points.xy >= 0)
    assert np.all(d.points.xy <= np.array(SIZE) - 1)
    for name in d.points.names:
        validate_fdp_name(name)
    yaw, pitch, roll = np.asarray(d.pose.yaw_pitch_roll_deg())
    np.testing.assert_allclose((yaw, pitch, roll), demo.DRAWING_VIEWS[view], atol=1e-4)
    assert d.view == view


def test_front_shows_the_main_points_symmetrically(drawings):
    d = drawings["front"]
    assert d.points.view == "front"
    wanted = ["3.7", "3.8", "3.11", "3.12", "4.1", "4.2", "4.5", "4.6", "8.3", "8.4", "9.3", "2.1"]
    assert set(wanted) <= set(d.points.names)
    # Left/right pairs sit mirror-symmetric about the image position of the midline.
    mid = float(d.pose.t[0])
    for left, right in (("3.7", "3.12"), ("4.5", "4.6"), ("8.3", "8.4"), ("5.1", "5.2")):
        (xl, yl), (xr, yr) = _xy(d, left), _xy(d, right)
        # The subject's left is the viewer's right.
        assert xl > mid > xr
        assert xl - mid == pytest.approx(mid - xr, abs=1e-3)
        assert yl == pytest.approx(yr, abs=1e-3)


def test_side_views_show_no_far_side_point(drawings):
    head = load_head()
    for view in ("profile", "three_quarter"):
        d = drawings[view]
        assert d.points.view == "right"
    prof = drawings["profile"]
    sides = {FDP_TABLE[n].side for n in prof.points.names}
    assert sides <= {"right", "centre"} and "right" in sides
    # Facing the viewer's right: the nose tip is right of the near ear, and the points agree
    # with a plain orthographic side view x_img ∝ z (yaw -90°).
    assert _xy(prof, "9.3")[0] > _xy(prof, "10.8")[0]
    for n in prof.points.names:
        p = prof.vertices[head.fdp[n]].astype(np.float64)
        expected = np.asarray(prof.pose.t) + float(prof.pose.scale) * np.array([p[2], -p[1]])
        np.testing.assert_allclose(_xy(prof, n), expected, atol=1e-3)
    # Three-quarter: the near eye is wider in the image than the far one.
    tq = drawings["three_quarter"]
    if {"3.7", "3.11"} <= set(tq.points.names):
        near = abs(_xy(tq, "3.12")[0] - _xy(tq, "3.8")[0])
        far = abs(_xy(tq, "3.7")[0] - _xy(tq, "3.11")[0])
        assert near > far


def test_drawn_features_are_where_the_points_are(drawings):
    for view in ("front", "profile"):
        d = drawings[view]
        names = d.points.names
        for n in (n for n in names if n.startswith("4.")):
            lum = _window(d.image, _xy(d, n)).mean(axis=1)
            assert lum.min() < 80, (view, n)  # a brow stroke passes through
        # In profile the midline lips lie on the silhouette, under its outline.
        reach = 2 if view == "front" else 5
        for n in (n for n in names if n in ("8.1", "8.2", "8.3", "8.4", "8.7", "8.8")):
            px = _window(d.image, _xy(d, n), r=reach)
            assert np.any((px[:, 0] > 140) & (px[:, 1] < 90) & (px[:, 2] < 100)), (view, n)
        # (Seen from the side, the cheek's make-up lines crowd close to its centre.)
        for n in (n for n in names if n in ("5.1", "5.2")):
            px = _window(d.image, _xy(d, n), r=3 if view == "front" else 1)
            # Oshiroi white, not the cream paper (whose blue channel is far lower).
            assert np.all(px.min(axis=1) > 215), (view, n)
    # Nothing but paper in the top corners.
    corner = drawings["front"].image[:20, :20].reshape(-1, 3).astype(int)
    assert np.all(np.abs(corner - np.array([236, 225, 199])) < 25)


def test_points_round_trip_through_io(drawings, tmp_path):
    from kabuki_jax.io import write_points

    d = drawings["profile"]
    path = write_points(tmp_path / "p.json", d.points)
    back = read_points(path, image_size=SIZE)
    assert back.names == d.points.names and back.view == "right"
    np.testing.assert_array_equal(back.xy, d.points.xy)


def test_drawing_is_immutable(drawings):
    with pytest.raises(dataclasses.FrozenInstanceError):
        drawings["front"].view = "profile"  # type: ignore[misc]


@pytest.mark.parametrize("view", ["side", "left", "", None])
def test_draw_kabuki_rejects_bad_view(view):
    with pytest.raises(ValueError, match="view must be one of"):
        demo.draw_kabuki(view)


@pytest.mark.parametrize("size", [(0, 100), (100,), (63, 400), (300.0, 400), (True, 400), 300])
def test_draw_kabuki_rejects_bad_size(size):
    with pytest.raises(ValueError, match="size must be"):
        demo.draw_kabuki("front", size=size)


def test_draw_kabuki_rejects_bad_seed():
    with pytest.raises(ValueError, match="seed must be"):
        demo.draw_kabuki("front", size=SIZE, seed=-2)


# ------------------------------------------------------------------------- Kumadori sheets


def test_kumadori_sheets(sheets):
    head = load_head()
    face = demo.demo_face().astype(np.float64)
    for style, m in sheets.items():
        assert m.image.shape == (512, 512, 3) and m.image.dtype == np.uint8
        assert m.points.names == demo.KUMADORI_POINTS and m.style == style
        white = (m.image.astype(int).min(axis=2) > 240).mean()
        assert white > 0.85, style
        red = (m.image[..., 0] > 150) & (m.image[..., 1] < 120) & (m.image[..., 2] < 120)
        assert red.mean() > 0.005, style
        # The layout, reimplemented: frontal orthographic or unrolled cylinder (θR, y).
        p = face[[head.fdp[n] for n in m.points.names]]
        if style == "sujiguma":
            assert m.radius is None
            u = p[:, 0]
        else:
            u = m.radius * np.arctan2(p[:, 0], p[:, 2])
        expected = np.asarray(m.center) + m.scale * np.stack([u, -p[:, 1]], axis=1)
        np.testing.assert_allclose(m.points.xy, expected, atol=1e-6)
        assert np.all((m.points.xy >= 0) & (m.points.xy <= 511))

    # The imprint is unrolled: wider, for its height, than the frontal sheet.
    def aspect(m):
        xy = dict(zip(m.points.names, m.points.xy, strict=True))
        return (xy["10.7"][0] - xy["10.8"][0]) / (xy["2.1"][1] - xy["11.1"][1])

    assert aspect(sheets["oshiguma"]) > 1.3 * aspect(sheets["sujiguma"])
    # The stripes sit around the eyes: red within an eye width of each outer eye corner.
    m = sheets["sujiguma"]
    xy = dict(zip(m.points.names, m.points.xy, strict=True))
    eye = np.linalg.norm(xy["3.12"] - xy["3.8"])
    for corner in ("3.12", "3.7"):
        px = _window(m.image, xy[corner], r=math.ceil(eye))
        assert np.any((px[:, 0] > 150) & (px[:, 1] < 120)), corner
    # Cheek centres stay clear of make-up.
    face_xy = project_front = m.center + m.scale * np.array(
        [face[head.fdp["5.2"], 0], -face[head.fdp["5.2"], 1]]
    )
    assert np.all(_window(m.image, face_xy, r=4) > 240), project_front


def test_kumadori_is_deterministic(sheets):
    again = demo.draw_kumadori(style="oshiguma")
    assert again.image.tobytes() == sheets["oshiguma"].image.tobytes()


def test_draw_kumadori_rejects_bad_input():
    with pytest.raises(ValueError, match="style must be one of"):
        demo.draw_kumadori(style="aiguma")
    with pytest.raises(ValueError, match="size must be"):
        demo.draw_kumadori(size=(10, 10))


# ------------------------------------------------------------------------------- the files


def test_write_demo_inputs(tmp_path):
    out = tmp_path / "inputs"
    paths = demo.write_demo_inputs(out, size=(150, 200))
    assert set(paths) == {
        f"{k}_{w}" for k in ("front", "profile", "kumadori") for w in ("image", "points")
    }
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths.values())
    front = read_image(paths["front_image"])
    assert front.shape == (200, 150, 3)
    np.testing.assert_array_equal(front, demo.draw_kabuki("front", size=(150, 200)).image)
    pts = read_points(paths["profile_points"], image_size=(150, 200))
    assert pts.view == "right"
    kuma = read_points(paths["kumadori_points"], image_size=(512, 512))
    assert kuma.names == demo.KUMADORI_POINTS


def test_write_demo_inputs_rejects_a_file(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("x")
    with pytest.raises(ValueError, match="out_dir must be a directory"):
        demo.write_demo_inputs(target)
    bad = tmp_path / "never"
    with pytest.raises(ValueError, match="size must be"):
        demo.write_demo_inputs(bad, size=(1, 1))
    assert not bad.exists()


def test_kumadori_lines_can_be_left_off(drawings):
    plain = demo.draw_kabuki("front", size=SIZE, kumadori=False)
    d = drawings["front"]

    def red(image):
        im = image.astype(int)
        return (im[..., 0] > 150) & (im[..., 1] < 110) & (im[..., 2] < 110)

    # Only the lips stay red: the make-up's stripes above the eyes are gone.
    brow_y = int(max(_xy(d, "4.4")[1], _xy(d, "4.3")[1]))
    assert red(d.image)[:brow_y].sum() > 50
    assert red(plain.image)[:brow_y].sum() == 0
    assert red(plain.image).sum() > 0
    np.testing.assert_array_equal(plain.points.xy, d.points.xy)
