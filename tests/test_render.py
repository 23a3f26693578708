"""Tests of the headless renderer against geometric facts and tiny NumPy references."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import trimesh

from kabuki_jax import render as kr
from kabuki_jax.render import _raster

# ---------------------------------------------------------------------------------- helpers


def front_camera(size=(64, 48), scale=10.0, distance=10.0, kind="ortho"):
    """Looks along -z from (0, 0, distance): model +x → image right, +y → image up."""
    rot = np.diag([1.0, -1.0, -1.0])
    return kr.Camera(rot, [0.0, 0.0, distance], kind=kind, scale=scale, size=size)


def quad(half=1.0, z=0.0):
    """A square in the plane z, facing +z (counter-clockwise seen from +z)."""
    verts = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return verts, np.array([[0, 1, 2], [0, 2, 3]])


def pixel_of(camera, point):
    """(u, v) of one model point."""
    pix, _ = camera.project(np.reshape(point, (1, 3)))
    return pix[0, 0], pix[0, 1]


def reference_raster(verts, faces, camera, cull=True):
    """Brute force: every pixel centre against every face, nearest face wins."""
    cam = camera.to_camera(verts)
    width, height = camera.size
    depth = np.full((height, width), np.inf)
    tri_id = np.full((height, width), -1)
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    for f, (i, j, k) in enumerate(faces):
        # Ray through each pixel centre: solve camera-space point on the face's plane.
        if camera.kind == "ortho":
            pts = np.stack([cam[i], cam[j], cam[k]])
            pix = camera.scale * pts[:, :2] + np.asarray(camera.principal)
        else:
            pts = np.stack([cam[i], cam[j], cam[k]])
            pix = camera.scale * pts[:, :2] / pts[:, 2:] + np.asarray(camera.principal)
        m = np.array(
            [
                [pix[1, 0] - pix[0, 0], pix[2, 0] - pix[0, 0]],
                [pix[1, 1] - pix[0, 1], pix[2, 1] - pix[0, 1]],
            ]
        )
        signed = np.linalg.det(m)
        if cull and signed >= 0:
            continue
        rhs = np.stack([cols - pix[0, 0], rows - pix[0, 1]], axis=-1)[..., None]
        st = np.linalg.solve(m, rhs)[..., 0]
        lam = np.stack([1 - st[..., 0] - st[..., 1], st[..., 0], st[..., 1]], axis=-1)
        inside = np.all(lam >= 0, axis=-1)
        if camera.kind == "ortho":
            z = lam @ pts[:, 2]
        else:
            z = 1.0 / (lam @ (1.0 / pts[:, 2]))
        better = inside & (z < depth)
        depth[better] = z[better]
        tri_id[better] = f
    return depth, tri_id


# ---------------------------------------------------------------------------------- camera


def test_front_view_axes_follow_the_convention():
    cam = kr.view_camera("front", (0, 0, 0), 2.0, (101, 101))
    pix, depth = cam.project([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    cx, cy = pix[0]
    assert (cx, cy) == pytest.approx((50.0, 50.0))
    assert pix[1, 0] > cx and pix[1, 1] == pytest.approx(cy)  # subject's left → image right
    assert pix[2, 1] < cy and pix[2, 0] == pytest.approx(cx)  # up → image up (rows decrease)
    assert depth[3] < depth[0]  # the face side (+z) is nearer


def test_orbit_yaw_90_looks_from_subject_left_and_three_quarter_between():
    side = kr.view_camera("side", (0, 0, 0), 2.0)
    assert side.eye[0] > 0 and abs(side.eye[2]) < 1e-9
    np.testing.assert_allclose(side.forward, [-1, 0, 0], atol=1e-12)
    tq = kr.view_camera("three_quarter", (0, 0, 0), 2.0)
    np.testing.assert_allclose(tq.forward, [-(0.5**0.5), 0, -(0.5**0.5)], atol=1e-12)
    chin_up = kr.orbit_camera(0, 30, center=(0, 0, 0), extent=2.0)  # seen from below
    assert chin_up.eye[1] < 0 and chin_up.forward[1] > 0


def test_orbit_camera_shows_the_pose_convention_of_kabuki_camera():
    from kabuki_jax.camera import euler_to_matrix

    rng = np.random.default_rng(5)
    for yaw, pitch, roll in rng.uniform(-80, 80, size=(5, 3)):
        cam = kr.orbit_camera(yaw, pitch, roll_deg=roll, center=(0, 0, 0), extent=1.0)
        # kabuki_jax.camera's frame has y up and z towards the viewer; ours y down, z forward.
        pose = np.diag([1.0, -1.0, -1.0]) @ np.asarray(euler_to_matrix(yaw, pitch, roll))
        np.testing.assert_allclose(cam.rotation, pose, atol=1e-9)


@pytest.mark.parametrize("kind", ["ortho", "perspective"])
@pytest.mark.parametrize("yaw", [0.0, 37.0, 90.0])
def test_orbit_camera_frames_the_box(kind, yaw):
    center, ext = np.array([0.3, -1.0, 2.0]), np.array([2.0, 3.0, 1.0])
    cam = kr.orbit_camera(yaw, 10.0, center=center, extent=ext, size=(120, 80), kind=kind)
    corners = center + 0.5 * ext * np.array(
        [[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]
    )
    pix, depth = cam.project(corners)
    assert np.all(depth > 0)
    half = 0.5 * np.array([120, 80]) * 0.95
    off = np.abs(pix - np.asarray(cam.principal))
    assert np.all(off <= half + 1e-6)
    # The box touches the margin on at least one axis: it fills the image.
    assert np.isclose(off[:, 0].max(), half[0]) or np.isclose(off[:, 1].max(), half[1])


def test_perspective_projection_matches_pinhole_and_opencv():
    rng = np.random.default_rng(0)
    rot = cv2.Rodrigues(np.array([0.3, -0.5, 0.2]))[0]
    t = np.array([0.1, -0.2, 6.0])
    cam = kr.Camera(rot, t, kind="perspective", scale=300.0, size=(320, 240), principal=(150, 130))
    pts = rng.normal(size=(20, 3))
    pix, depth = cam.project(pts)
    c = pts @ rot.T + t
    np.testing.assert_allclose(depth, c[:, 2])
    np.testing.assert_allclose(pix[:, 0], 300 * c[:, 0] / c[:, 2] + 150)
    np.testing.assert_allclose(pix[:, 1], 300 * c[:, 1] / c[:, 2] + 130)
    k = np.array([[300.0, 0, 150], [0, 300.0, 130], [0, 0, 1]])
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(rot)[0], t, k, None)
    np.testing.assert_allclose(pix, ref[:, 0], atol=1e-6)


def test_points_behind_a_perspective_camera_project_to_nan():
    cam = front_camera(kind="perspective", scale=50.0)
    pix, depth = cam.project([[0, 0, 20.0], [0, 0, 0]])
    assert np.all(np.isnan(pix[0])) and depth[0] < 0
    assert np.all(np.isfinite(pix[1]))


def test_look_at_matches_hand_built_front_camera():
    a = kr.Camera.look_at((0, 0, 10), (0, 0, 0), scale=10.0, size=(64, 48))
    b = front_camera()
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)


# ---------------------------------------------------------------------------------- raster


def test_rasterize_matches_brute_force_reference():
    rng = np.random.default_rng(1)
    verts = rng.uniform(-2, 2, size=(30, 3))
    faces = rng.integers(0, 30, size=(25, 3))
    faces = faces[
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    ]
    for kind, scale in (("ortho", 10.0), ("perspective", 80.0)):
        cam = front_camera(kind=kind, scale=scale)
        for cull in (True, False):
            ras = kr.rasterize(verts, faces, cam, backface_culling=cull)
            depth, tri = reference_raster(verts, faces, cam, cull=cull)
            covered = tri >= 0
            # Pixel centres within rounding of an edge may go either way; allow a handful.
            assert np.sum(ras.mask != covered) <= 3
            both = ras.mask & covered
            assert both.sum() > 100
            np.testing.assert_allclose(ras.depth[both], depth[both], rtol=1e-9, atol=1e-9)
            assert np.mean(ras.tri_id[both] == tri[both]) > 0.99


def test_sphere_silhouette_area_and_centre_depth():
    r, centre = 1.5, np.array([0.2, -0.1, 0.3])
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    verts = sphere.vertices + centre
    cam = kr.view_camera("front", centre, 2 * r, (160, 160), margin=0.1)
    ras = kr.rasterize(verts, sphere.faces, cam)
    area = ras.mask.sum()
    assert area == pytest.approx(math.pi * (r * cam.scale) ** 2, rel=0.01)
    u, v = pixel_of(cam, centre[None])
    assert (u, v) == pytest.approx(((160 - 1) / 2, (160 - 1) / 2))
    col, row = round(u), round(v)
    # The nearest point of the sphere is r in front of the centre along the viewing axis.
    expect = float(np.dot(centre - cam.eye, cam.forward)) - r
    assert ras.depth[row, col] == pytest.approx(expect, abs=2e-3 * r)
    assert np.isinf(ras.depth[0, 0]) and ras.tri_id[0, 0] == -1


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_near_triangle_hides_far_one_regardless_of_order(order):
    far = np.array([[-2.0, -2, -1], [2, -2, -1], [0, 2, -1]])
    near = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0, 0.5, 1.0]])
    blocks = [far, near]
    verts = np.concatenate([blocks[i] for i in order])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    near_id = order.index(1)
    cam = front_camera()
    ras = kr.rasterize(verts, faces, cam)
    cu, cv = pixel_of(cam, near.mean(0, keepdims=True))
    assert ras.tri_id[round(cv), round(cu)] == near_id
    assert ras.depth[round(cv), round(cu)] == pytest.approx(10.0 - 1.0)
    fu, fv = pixel_of(cam, [[0.0, -1.5, -1.0]])
    assert ras.tri_id[round(fv), round(fu)] == 1 - near_id
    assert ras.depth[round(fv), round(fu)] == pytest.approx(11.0)


def test_backface_culling():
    verts, faces = quad()
    cam = front_camera()
    assert kr.rasterize(verts, faces, cam).mask.sum() > 0
    flipped = faces[:, ::-1]
    assert kr.rasterize(verts, flipped, cam).mask.sum() == 0
    both = kr.rasterize(verts, flipped, cam, backface_culling=False)
    np.testing.assert_array_equal(both.mask, kr.rasterize(verts, faces, cam).mask)


def test_perspective_depth_and_barycentrics_are_perspective_correct():
    # A plane tilted away from the camera: depth along each pixel ray from ray-plane intersection.
    verts = np.array([[-3.0, -4, -5], [3, -4, -5], [3, 4, 3], [-3, 4, 3]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    cam = front_camera(kind="perspective", scale=40.0, size=(64, 48))
    ras = kr.rasterize(verts, faces, cam)
    rows, cols = np.nonzero(ras.mask)
    assert rows.size > 500
    # Camera-space plane through the quad: z = 10 - model z, model z = y - 1 here.
    # Ray: c = z * ((u - cx) / f, (v - cy) / f, 1); model y = -c_y, so z = 11 + z (v - cy) / f.
    f, cy = cam.scale, cam.principal[1]
    a = (rows - cy) / f
    expect = 11.0 / (1.0 - a)
    np.testing.assert_allclose(ras.depth[rows, cols], expect, rtol=1e-9)
    # The barycentric weights reproduce the model point that projects to the pixel centre.
    pts = np.einsum("ni,nij->nj", ras.bary[rows, cols], verts[faces[ras.tri_id[rows, cols]]])
    pix, _ = cam.project(pts)
    np.testing.assert_allclose(pix, np.stack([cols, rows], axis=1), atol=1e-8)


def test_large_faces_split_into_strips_and_chunks_give_the_same_raster(monkeypatch):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    verts = np.concatenate([sphere.vertices, quad(half=3.0, z=-2.0)[0]])
    faces = np.concatenate([sphere.faces, quad()[1] + len(sphere.vertices)])
    cam = kr.view_camera("three_quarter", (0, 0, 0), 4.0, (64, 48), kind="perspective")
    full = kr.rasterize(verts, faces, cam)
    monkeypatch.setattr(_raster, "_CHUNK", 50)
    small = kr.rasterize(verts, faces, cam)
    np.testing.assert_array_equal(small.tri_id, full.tri_id)
    np.testing.assert_array_equal(small.depth, full.depth)


def test_float32_input_keeps_dtype():
    verts, faces = quad()
    ras = kr.rasterize(verts.astype(np.float32), faces, front_camera())
    assert ras.depth.dtype == np.float32 and ras.bary.dtype == np.float32
    ras64 = kr.rasterize(verts, faces, front_camera())
    assert ras64.depth.dtype == np.float64


# ---------------------------------------------------------------------------------- shading


@pytest.mark.parametrize("smooth", [True, False])
def test_lambert_brightness_follows_cosine(smooth):
    verts, faces = quad(half=2.0)
    cam = front_camera()
    for deg in (0.0, 30.0, 60.0, 80.0, 120.0):
        th = math.radians(deg)
        img = kr.render(
            verts,
            faces,
            cam,
            light_dir=(math.sin(th), 0, math.cos(th)),
            ambient=0.0,
            smooth=smooth,
        )
        expect = round(255 * 0.8 * max(0.0, math.cos(th)))
        assert np.all(np.abs(img[24, 32].astype(int) - expect) <= 1)


def test_ambient_and_background():
    verts, faces = quad()
    img = kr.render(
        verts, faces, front_camera(), light_dir=(1, 0, 0), ambient=0.5, background=(0.0, 0.0, 1.0)
    )
    np.testing.assert_array_equal(img[0, 0], [0, 0, 255])
    assert np.all(np.abs(img[24, 32].astype(int) - round(255 * 0.8 * 0.5)) <= 1)


def test_back_faces_without_culling_are_lit_from_their_visible_side():
    verts, faces = quad()
    cam = front_camera()
    img = kr.render(verts, faces[:, ::-1], cam, backface_culling=False, ambient=0.0)
    assert np.all(np.abs(img[24, 32].astype(int) - 204) <= 1)


def test_vertex_colour_interpolation():
    verts = np.array([[-2.0, -2, 0], [2, -2, 0], [0, 2, 0]])
    faces = np.array([[0, 1, 2]])
    colors = np.eye(3)
    cam = front_camera()
    img = kr.render(verts, faces, cam, vertex_colors=colors, ambient=1.0)
    pix, _ = cam.project(verts)
    rng = np.random.default_rng(3)
    for _ in range(20):
        w = rng.dirichlet([3, 3, 3])
        u, v = w @ pix
        col, row = round(u), round(v)
        # Barycentrics of the pixel centre by an independent 2x2 solve.
        m = np.array([pix[1] - pix[0], pix[2] - pix[0]]).T
        s, t = np.linalg.solve(m, np.array([col, row]) - pix[0])
        lam = np.array([1 - s - t, s, t])
        if lam.min() < 0:
            continue
        np.testing.assert_allclose(img[row, col], np.rint(255 * lam), atol=1)
    # uint8 colours are the same colours.
    img8 = kr.render(verts, faces, cam, vertex_colors=(colors * 255).astype(np.uint8), ambient=1.0)
    np.testing.assert_array_equal(img8, img)


def test_uv_texture_lands_where_expected():
    verts, faces = quad(half=2.0)
    uvs = (verts[:, :2] + 2.0) / 4.0  # u right with x, v up with y
    tex = np.zeros((64, 64, 3), dtype=np.uint8)
    tex[:32, :32] = (255, 0, 0)  # top-left of the image file: u < 0.5, v > 0.5
    tex[:32, 32:] = (0, 255, 0)
    tex[32:, :32] = (0, 0, 255)
    tex[32:, 32:] = (255, 255, 0)
    checker = (np.add.outer(np.arange(64) // 8, np.arange(64) // 8) % 2).astype(bool)
    tex[checker] //= 2  # a checkerboard inside each quadrant
    cam = front_camera(size=(80, 80), scale=20.0)
    img = kr.render(verts, faces, cam, uvs=uvs, texture=tex, ambient=1.0)

    def texel_at(x, y):
        # Texture pixel that the model point (x, y) maps to, by the OpenGL convention.
        u, v = (x + 2) / 4, (y + 2) / 4
        return tex[int((1 - v) * 64), int(u * 64)]

    for x, y in [(-1.3, 1.1), (1.3, 1.1), (-1.1, -1.3), (1.2, -1.2), (0.25, 0.6), (-0.6, -0.3)]:
        u, v = pixel_of(cam, [[x, y, 0.0]])
        np.testing.assert_allclose(img[round(v), round(u)], texel_at(x, y), atol=2)


def test_supersampling_keeps_area_and_smooths_edges():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    cam = kr.view_camera("front", (0, 0, 0), 2.0, (64, 64))
    kw = dict(ambient=1.0, background=(0, 0, 0))
    one = kr.render(sphere.vertices, sphere.faces, cam, **kw)[..., 0]
    four = kr.render(sphere.vertices, sphere.faces, cam, supersample=4, **kw)[..., 0]
    assert four.sum() / 204 == pytest.approx(one.sum() / 204, rel=0.02)
    assert np.sum((four > 10) & (four < 194)) > 50  # partial-coverage edge pixels
    assert np.sum((one > 10) & (one < 194)) == 0


# ---------------------------------------------------------------------------------- labels


def test_labels_change_pixels_near_the_point_only():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    cam = kr.view_camera("front", (0, 0, 0), 2.0, (256, 256))
    plain = kr.render(sphere.vertices, sphere.faces, cam)
    pt = np.array([0.3, 0.2, math.sqrt(1 - 0.13)])
    img = kr.render(sphere.vertices, sphere.faces, cam, labels={"3.12": pt})
    u, v = pixel_of(cam, pt[None])
    changed = np.any(img != plain, axis=2)
    rows, cols = np.nonzero(changed)
    assert changed[round(v), round(u)]
    assert np.all(np.abs(cols - u) < 60) and np.all(np.abs(rows - v) < 30)
    # The dot is drawn in the label colour.
    np.testing.assert_allclose(img[round(v), round(u)], [217, 13, 13], atol=3)


def test_occluded_labels_hidden_unless_asked():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    cam = kr.view_camera("front", (0, 0, 0), 2.0, (128, 128))
    back = {"back": (0.0, 0.0, -1.0)}
    plain = kr.render(sphere.vertices, sphere.faces, cam)
    hidden = kr.render(sphere.vertices, sphere.faces, cam, labels=back)
    shown = kr.render(sphere.vertices, sphere.faces, cam, labels=back, hide_occluded_labels=False)
    np.testing.assert_array_equal(hidden, plain)
    assert np.any(shown != plain)


def test_draw_labels_on_pixel_points():
    img = np.full((40, 60, 3), 255, dtype=np.uint8)
    out = kr.draw_labels(img, {"a": (10.0, 20.0), "off": (-50.0, 5.0)}, color=(0, 0, 0))
    assert np.all(img == 255)  # input untouched
    assert np.all(out[20, 10] < 30)
    assert np.all(out[:, 40:] == 255)


# ---------------------------------------------------------------------------------- visibility


@pytest.mark.parametrize("kind", ["ortho", "perspective"])
def test_visible_vertices_of_a_sphere_are_the_front_hemisphere(kind):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    verts = sphere.vertices
    cam = kr.view_camera("side", (0, 0, 0), 2.0, (128, 128), kind=kind)
    vis = kr.visible_vertices(verts, sphere.faces, cam)
    # Seen from +x: the half x > 0 (less a band at the rim, where perspective sees less).
    assert np.all(vis[verts[:, 0] > 0.4])
    assert not np.any(vis[verts[:, 0] < -0.05])


def test_visible_vertices_occlusion_by_another_object():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    shield_v, shield_f = quad(half=0.5, z=2.0)
    verts = np.concatenate([sphere.vertices, shield_v])
    faces = np.concatenate([sphere.faces, shield_f + len(sphere.vertices)])
    cam = kr.view_camera("front", (0, 0, 0), 2.0, (128, 128))
    vis = kr.visible_vertices(verts, faces, cam)[: len(sphere.vertices)]
    sv = sphere.vertices
    behind = (np.abs(sv[:, 0]) < 0.4) & (np.abs(sv[:, 1]) < 0.4) & (sv[:, 2] > 0)
    beside = (np.abs(sv[:, 0]) > 0.6) & (sv[:, 2] > 0.4)
    assert behind.sum() > 3 and not np.any(vis[behind])
    assert np.all(vis[beside])


# ---------------------------------------------------------------------------------- png


def test_save_png_round_trip_and_atomic(tmp_path):
    img = np.zeros((5, 7, 3), dtype=np.uint8)
    img[..., 0] = 200  # red
    path = kr.save_png(tmp_path / "a.png", img)
    back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back[..., ::-1], img)
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]
    kr.save_png(tmp_path / "a.png", img // 2)  # replaces in place
    np.testing.assert_array_equal(cv2.imread(str(path))[..., ::-1], img // 2)


def test_save_png_errors(tmp_path):
    img = np.zeros((5, 7, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="`image` should have dtype uint8"):
        kr.save_png(tmp_path / "a.png", img.astype(float))
    with pytest.raises(ValueError, match="`image` should have shape"):
        kr.save_png(tmp_path / "a.png", img[..., :2])
    with pytest.raises(ValueError, match=r"`path` should end in \.png"):
        kr.save_png(tmp_path / "a.jpg", img)
    with pytest.raises(FileNotFoundError, match="`path` directory"):
        kr.save_png(tmp_path / "missing" / "a.png", img)


# ---------------------------------------------------------------------------------- errors


def test_camera_errors():
    rot, t = np.eye(3), np.zeros(3)
    with pytest.raises(ValueError, match="`rotation` should have shape"):
        kr.Camera(np.eye(2), t, scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`rotation` should be a proper rotation"):
        kr.Camera(np.diag([1.0, 1.0, -1.0]), t, scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`translation` should have shape"):
        kr.Camera(rot, np.zeros(2), scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`kind` should be"):
        kr.Camera(rot, t, kind="fisheye", scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`scale` should be a positive"):
        kr.Camera(rot, t, scale=0.0, size=(4, 4))
    with pytest.raises(ValueError, match="`size` should be"):
        kr.Camera(rot, t, scale=1.0, size=(0, 4))
    with pytest.raises(ValueError, match="`size` should be"):
        kr.Camera(rot, t, scale=1.0, size=(4.0, 4))
    with pytest.raises(ValueError, match="`principal` should have shape"):
        kr.Camera(rot, t, scale=1.0, size=(4, 4), principal=(1.0,))
    with pytest.raises(ValueError, match="`eye` and `target` coincide"):
        kr.Camera.look_at((1, 1, 1), (1, 1, 1), scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`up` is parallel"):
        kr.Camera.look_at((0, 5, 0), (0, 0, 0), scale=1.0, size=(4, 4))
    with pytest.raises(ValueError, match="`points` should have shape"):
        front_camera().project(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="`view` should be one of"):
        kr.view_camera("top", (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="`extent` should be non-negative"):
        kr.orbit_camera(0, center=(0, 0, 0), extent=0.0)
    with pytest.raises(ValueError, match="`extent` should have shape"):
        kr.orbit_camera(0, center=(0, 0, 0), extent=(1.0, 2.0))
    with pytest.raises(ValueError, match="`center` should have shape"):
        kr.orbit_camera(0, center=(0, 0), extent=1.0)
    with pytest.raises(ValueError, match="`yaw_deg, pitch_deg, roll_deg` contains NaN"):
        kr.orbit_camera(0, float("nan"), center=(0, 0, 0), extent=1.0)
    with pytest.raises(ValueError, match="`fov_deg` should lie"):
        kr.orbit_camera(0, center=(0, 0, 0), extent=1.0, kind="perspective", fov_deg=0)
    with pytest.raises(ValueError, match="`margin` should lie"):
        kr.orbit_camera(0, center=(0, 0, 0), extent=1.0, margin=1.0)


def test_mesh_input_errors():
    verts, faces = quad()
    cam = front_camera()
    with pytest.raises(ValueError, match="`vertices` should have shape"):
        kr.rasterize(verts[:, :2], faces, cam)
    with pytest.raises(ValueError, match="`vertices` is empty"):
        kr.rasterize(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), cam)
    with pytest.raises(ValueError, match="`vertices` contains NaN"):
        kr.rasterize(np.where(verts == 1.0, np.nan, verts), faces, cam)
    with pytest.raises(ValueError, match="`vertices` should be a numeric array"):
        kr.rasterize("mesh", faces, cam)
    with pytest.raises(ValueError, match="`faces` should have shape"):
        kr.rasterize(verts, faces[:, :2], cam)
    with pytest.raises(ValueError, match="`faces` should hold integer"):
        kr.rasterize(verts, faces.astype(float), cam)
    with pytest.raises(ValueError, match="`faces` indexes vertices in"):
        kr.rasterize(verts, faces + 2, cam)
    with pytest.raises(ValueError, match="`faces` indexes vertices in"):
        kr.render(verts, faces - 1, cam)
    with pytest.raises(ValueError, match="`camera` should be a Camera"):
        kr.rasterize(verts, faces, "front")
    with pytest.raises(ValueError, match="`camera` should be a Camera"):
        kr.render(verts, faces, None)
    with pytest.raises(ValueError, match="`camera` should be a Camera"):
        kr.visible_vertices(verts, faces, None)


def test_render_option_errors():
    verts, faces = quad()
    cam = front_camera()
    uvs = np.zeros((4, 2))
    tex = np.zeros((4, 4, 3), dtype=np.uint8)
    cases = [
        (dict(vertex_colors=np.zeros((3, 3))), "`vertex_colors` should have shape"),
        (dict(vertex_colors=np.full((4, 3), 2.0)), "`vertex_colors` should lie in"),
        (dict(vertex_colors=np.zeros((4, 3), dtype=bool)), "`vertex_colors` should be float"),
        (dict(vertex_colors=np.zeros((4, 3)), uvs=uvs, texture=tex), "either `vertex_colors`"),
        (dict(uvs=uvs), "`texture` is missing"),
        (dict(texture=tex), "`uvs` is missing"),
        (dict(uvs=np.zeros((4, 3)), texture=tex), "`uvs` should have shape"),
        (dict(uvs=uvs, texture=tex.astype(np.float32)), "`texture` should have dtype uint8"),
        (dict(uvs=uvs, texture=tex[..., 0]), r"`texture` should have shape \(H, W, 3\)"),
        (dict(light_dir=(0, 0, 0)), "`light_dir` should be a non-zero"),
        (dict(light_dir=(0, 1)), "`light_dir` should have shape"),
        (dict(ambient=1.5), "`ambient` should be a number"),
        (dict(background=(1, 1)), "`background` should be an RGB triple"),
        (dict(background=(255, 255, 255)), "`background` should lie in"),
        (dict(supersample=0), "`supersample` should be an integer"),
        (dict(supersample=2.0), "`supersample` should be an integer"),
        (dict(labels={"a": (0.0, 0.0)}), "`labels` should have shape"),
        (dict(labels={"a": (0.0, 0.0, 0.0)}, label_color=(1, 0)), "`color` should be an RGB"),
    ]
    for kwargs, msg in cases:
        with pytest.raises(ValueError, match=msg):
            kr.render(verts, faces, cam, **kwargs)


def test_label_and_visibility_errors():
    verts, faces = quad()
    cam = front_camera()
    img = np.zeros((48, 64, 3), dtype=np.uint8)
    ras = kr.rasterize(verts, faces, cam)
    with pytest.raises(ValueError, match="`image` should be an"):
        kr.draw_labels(img[..., 0], {"a": (1.0, 1.0)})
    with pytest.raises(ValueError, match="`image` should have dtype uint8"):
        kr.draw_labels(img.astype(float), {"a": (1.0, 1.0)})
    with pytest.raises(ValueError, match="`labels` should be a mapping"):
        kr.draw_labels(img, [(1.0, 1.0)])
    with pytest.raises(ValueError, match="`raster` needs a `camera`"):
        kr.draw_labels(img, {"a": (1.0, 1.0)}, raster=ras)
    with pytest.raises(ValueError, match="`camera` has size"):
        kr.draw_labels(img[:10], {"a": (0.0, 0.0, 0.0)}, cam)
    with pytest.raises(ValueError, match="`tol` should be a non-negative"):
        kr.visible_vertices(verts, faces, cam, tol=-1.0)
    small = kr.rasterize(verts, faces, front_camera(size=(8, 8)))
    with pytest.raises(ValueError, match="`raster` was drawn at size"):
        kr.visible_vertices(verts, faces, cam, raster=small)


def test_vertex_normals_of_a_sphere_are_radial():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    n = kr.vertex_normals(sphere.vertices, sphere.faces)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(n * radial, axis=1)) > 0.999
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


def test_points_visible_against_a_depth_buffer():
    verts, faces = quad(half=2.0)
    cam = front_camera()
    ras = kr.rasterize(verts, faces, cam)
    pts = [[0.0, 0, 0.5], [0, 0, -0.5], [0, 0, -0.05], [50, 0, 0], [0.0, 0, 20.0]]
    vis = kr.points_visible(pts, ras.depth, cam, tol=0.1)
    # in front; behind the quad; behind within tolerance; outside the image; behind the camera
    np.testing.assert_array_equal(vis, [True, False, True, False, False])


def test_package_docstring_example_runs():
    import doctest

    result = doctest.testmod(kr, verbose=False)
    assert result.attempted >= 3 and result.failed == 0
