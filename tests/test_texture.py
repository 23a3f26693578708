"""Tests of kabuki_jax.texture (drawing texture, Kumadori mapping) and render.camera_from_pose."""

from __future__ import annotations

import functools
import io
import os
import pathlib

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import texture_reference as reference
import trimesh
from PIL import Image

from kabuki_jax import demo
from kabuki_jax.camera import Pose, project, view_depth
from kabuki_jax.face import load_head
from kabuki_jax.io import ExtraPoint, FeaturePoints
from kabuki_jax.render import (
    camera_from_pose,
    rasterize,
    render,
    view_camera,
    visible_vertices,
)
from kabuki_jax.texture import (
    OSHIROI,
    SKIN_COLOR,
    DrawingTexture,
    FaceRegion,
    KumadoriMap,
    bake_drawing_texture,
    bake_kumadori,
    cylindrical_parameterisation,
    drawing_sources,
    map_kumadori,
    texel_surface,
)
from kabuki_jax.texture._texels import area_factor, dilate_texture

SIZE = 256
DRAWING = (400, 400)
SEEN_DIR = pathlib.Path(os.environ.get("KABUKI_TEST_IMAGES", "/tmp/kabuki_texture_tests"))


def _save(name: str, image: np.ndarray) -> None:
    """Keep what the tests bake, to look at."""
    SEEN_DIR.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(SEEN_DIR / f"{name}.png"), np.ascontiguousarray(image[..., ::-1]))


@pytest.fixture(scope="module")
def head():
    # The MakeHuman head: the module's references are bakes of the demo, whose actor is made
    # of MakeHuman morph targets. Tests that concern both heads take ``any_head``.
    return load_head("makehuman")


@pytest.fixture(scope="module", params=["makehuman", "ict"])
def any_head(request):
    return load_head(request.param)


@pytest.fixture(scope="module")
def verts(head):
    return head.vertices.astype(np.float64)


# --- bridge --------------------------------------------------------------------------------


@pytest.mark.parametrize("focal", [np.inf, 900.0])
@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (35.0, -12.0, 8.0), (-90.0, 20.0, -30.0)])
def test_camera_from_pose_projects_like_pose(focal, angles):
    rng = np.random.default_rng(1)
    points = rng.normal(size=(64, 3)) * 0.08
    pose = Pose.from_yaw_pitch_roll(
        *angles, t=(210.0, 170.0), scale=1800.0, focal=focal, principal_point=(190.0, 205.0)
    )
    camera = camera_from_pose(pose, (400, 360))
    pixels, depth = camera.project(points)
    assert camera.kind == ("ortho" if np.isinf(focal) else "perspective")
    np.testing.assert_allclose(pixels, np.asarray(project(pose, points)), rtol=0, atol=1e-9)
    # Depth is view_depth plus one constant: f/s for the pinhole, the stand-off otherwise.
    offset = depth - np.asarray(view_depth(pose, points))
    np.testing.assert_allclose(offset, offset[0], atol=1e-12)
    if np.isfinite(focal):
        np.testing.assert_allclose(offset[0], focal / 1800.0, rtol=1e-12)
    assert np.all(depth > 0)


def test_camera_from_pose_errors():
    pose = Pose.from_yaw_pitch_roll(0.0, scale=100.0)
    with pytest.raises(ValueError, match=r"`pose` should be a kabuki_jax\.camera\.Pose"):
        camera_from_pose("front", (10, 10))
    with pytest.raises(ValueError, match=r"`depth_offset` should be a number > 0"):
        camera_from_pose(pose, (10, 10), depth_offset=-1.0)
    with pytest.raises(ValueError, match="`size` should be"):
        camera_from_pose(pose, (10, 10, 3))
    batched = jax.vmap(lambda r: Pose(r, (0.0, 0.0), 100.0))(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="single pose"):
        camera_from_pose(batched, (10, 10))


# --- texture space ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def texels(head):
    return texel_surface(head.faces, head.uvs, SIZE)


def test_texel_layout_row_zero_is_v_one(head, texels):
    """Every covered texel's interpolated UV is its centre ((j + ½)/S, 1 − (i + ½)/S)."""
    uv = texels.interpolate(head.uvs.astype(np.float64), head.faces)
    row, col = np.divmod(texels.flat, SIZE)
    np.testing.assert_allclose(uv[:, 0], (col + 0.5) / SIZE, atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], 1.0 - (row + 0.5) / SIZE, atol=1e-9)
    np.testing.assert_allclose(texels.bary.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(texels.bary >= -1e-12)


def _colour_of(points: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """A smooth colour field, symmetric in x (which the mirror fill must reproduce) or not."""
    x = np.abs(points[:, 0]) if symmetric else points[:, 0] + 0.03
    q = np.stack([x, points[:, 1], points[:, 2]], axis=1)
    return 127.5 + 110.0 * np.sin(q * np.array([60.0, 45.0, 50.0]))


@pytest.fixture(scope="module")
def known_texture(verts, head, texels):
    colour = _colour_of(texels.interpolate(verts, head.faces))
    return texels.scatter(np.rint(colour).astype(np.uint8), 0)


def _drawing(verts, head, texture, yaw):
    """A synthetic drawing: the head rendered unlit with a known texture in a known pose."""
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(200.0, 220.0), scale=1500.0)
    image = render(
        verts, head.faces, camera_from_pose(pose, DRAWING), uvs=head.uvs, texture=texture,
        ambient=1.0,
    )  # fmt: skip
    return pose, image


@pytest.fixture(scope="module")
def front_bake(verts, head, known_texture):
    pose, image = _drawing(verts, head, known_texture, 0.0)
    baked = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE)
    _save("drawing_front", image)
    _save("baked_front", baked.texture)
    return pose, image, baked


@pytest.fixture(scope="module")
def profile_drawing(verts, head, known_texture):
    return _drawing(verts, head, known_texture, 90.0)


def _area_normals(verts, faces):
    """Smooth vertex normals: the sum of the adjacent faces' edge cross products (each is twice
    the face's area times its normal), normalised."""
    corner = verts[faces]
    cross = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
    out = np.zeros_like(verts)
    for k in range(3):
        np.add.at(out, faces[:, k], cross)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def test_drawing_round_trip_front(verts, head, front_bake, known_texture, texels):
    pose, image, baked = front_bake
    assert isinstance(baked, DrawingTexture)
    assert baked.texture.shape == (SIZE, SIZE, 3) and baked.texture.dtype == np.uint8
    seen = baked.coverage
    assert seen.sum() > 0.12 * texels.flat.size
    # Of the texels a front view shows at all (the hard cut at 90°), those seen within ~64° of
    # head-on are sampled, those beyond ~70° are not (smoothstep ½ at cos 0.4).
    hard = bake_drawing_texture(
        verts, head.faces, head.uvs, pose, image, size=SIZE, min_cos=0.0, cos_ramp=0.0
    )
    assert hard.coverage.sum() > 0.25 * texels.flat.size
    assert not np.any(seen & ~hard.coverage)
    n = texels.interpolate(_area_normals(verts, head.faces), head.faces)
    cosine = texels.scatter(n[:, 2] / np.linalg.norm(n, axis=1), 0.0)
    assert np.all(seen[hard.coverage & (cosine > 0.45)])
    assert not np.any(seen[cosine < 0.35])
    err = np.abs(baked.texture.astype(float) - known_texture)[seen]
    assert err.mean() < 4.0
    # The masks partition the UV layout; the front view shows no mirror images of anything
    # hidden (what it hides — the back — is hidden on both sides).
    mask = texels.mask
    assert not np.any(baked.coverage & baked.filled)
    np.testing.assert_array_equal(baked.coverage | baked.filled, mask)
    assert not np.any(baked.mirrored & ~baked.filled)


def test_drawing_round_trip_perspective(verts, head, known_texture):
    """A pinhole drawing (a close camera, strong foreshortening) bakes back as well."""
    pose = Pose.from_yaw_pitch_roll(
        30.0, 10.0, 0.0, t=(200.0, 220.0), scale=1500.0, focal=600.0, principal_point=(200, 200)
    )
    image = render(
        verts, head.faces, camera_from_pose(pose, DRAWING), uvs=head.uvs, texture=known_texture,
        ambient=1.0,
    )  # fmt: skip
    baked = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE)
    _save("baked_perspective", baked.texture)
    seen = baked.coverage
    assert seen.sum() > 1000
    assert np.abs(baked.texture.astype(float) - known_texture)[seen].mean() < 4.0


def test_mirror_fill_matches_hidden_side_of_profile(verts, head, known_texture, profile_drawing):
    pose, image = profile_drawing
    mirrored = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE)
    skin = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE, fill="skin")
    _save("drawing_profile", image)
    _save("baked_profile_mirror", mirrored.texture)
    _save("baked_profile_skin", skin.texture)
    m = mirrored.mirrored
    assert m.sum() > 0.5 * mirrored.coverage.sum()
    err = np.abs(mirrored.texture.astype(float) - known_texture)[m]
    assert err.mean() < 5.0
    # Without the mirror the same texels (away from the bled island edges) are plain skin.
    np.testing.assert_array_equal(skin.coverage, mirrored.coverage)
    interior = m & (cv2.erode(m.astype(np.uint8), np.ones((11, 11))) > 0)
    assert interior.sum() > 100
    assert np.all(skin.texture[interior] == np.array(SKIN_COLOR, np.uint8))
    # Seen from the subject's left (+x), the mirrored texels all lie on the right (x < 0).
    pts = texels_points(verts, head, m)
    assert np.all(pts[:, 0] < 1e-9)


def texels_points(verts, head, mask):
    surface = texel_surface(head.faces, head.uvs, SIZE)
    pts = surface.interpolate(verts, head.faces)
    return pts[mask.ravel()[surface.flat]]


def test_background_and_seam_bleeding(front_bake, texels):
    _, _, baked = front_bake
    mask = texels.mask
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_C, 3)
    far = dist > 5
    assert np.all(baked.texture[far] == np.array(SKIN_COLOR, np.uint8))
    # The first ring outside the islands carries the mean of its neighbours inside, not the
    # background: near the coloured face island it differs from skin colour.
    ring = (dist == 1) & ~mask
    near_seen = cv2.dilate(baked.coverage.astype(np.uint8), np.ones((3, 3))) > 0
    band = ring & near_seen
    assert band.sum() > 20
    differs = np.any(baked.texture[band] != np.array(SKIN_COLOR, np.uint8), axis=1)
    assert differs.mean() > 0.9
    none = bake_drawing_texture(*front_bake_inputs(front_bake), size=SIZE, dilate=0)
    assert np.all(none.texture[ring] == np.array(SKIN_COLOR, np.uint8))


def front_bake_inputs(front_bake):
    pose, image, _ = front_bake
    head = load_head("makehuman")
    return head.vertices.astype(np.float64), head.faces, head.uvs, pose, image


def test_visible_vertices_of_front_view_face_the_camera(verts, head, front_bake):
    _, _, baked = front_bake
    corner = verts[head.faces]
    normal_z = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])[:, 2]
    has_front = np.zeros(len(verts), bool)
    has_front[head.faces[normal_z > 0].ravel()] = True
    assert baked.visible.sum() > 500
    assert np.all(has_front[baked.visible])
    # The nose tip is seen; the back of the head, behind the face, is not.
    assert baked.visible[head.fdp["9.3"]]
    behind = (np.abs(verts[:, 0]) < 0.04) & (verts[:, 2] < -0.03)
    assert behind.sum() > 100 and not np.any(baked.visible[behind])


def test_glb_round_trip_keeps_the_texture_convention(verts, head, texels, front_bake):
    """trimesh reads row 0 as v = 1 (glTF): the GLB's colour at a vertex is the drawing's."""
    pose, _, _ = front_bake
    # The head's face island is symmetric about v = ½, so the check needs an asymmetric face.
    colour = _colour_of(texels.interpolate(verts, head.faces), symmetric=False)
    texture = texels.scatter(np.rint(colour).astype(np.uint8), 0)
    drawing = render(
        verts, head.faces, camera_from_pose(pose, DRAWING), uvs=head.uvs, texture=texture,
        ambient=1.0,
    )  # fmt: skip
    baked = bake_drawing_texture(verts, head.faces, head.uvs, pose, drawing, size=SIZE)
    mesh = trimesh.Trimesh(verts, head.faces, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=head.uvs, image=Image.fromarray(baked.texture))
    data = mesh.export(file_type="glb")
    loaded = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    tex_image = loaded.visual.material.baseColorTexture
    image = np.asarray(tex_image.convert("RGB"))
    np.testing.assert_array_equal(image, baked.texture)
    np.testing.assert_allclose(loaded.visual.uv, head.uvs, atol=1e-6)
    # Vertices whose own texel (and its neighbours) the drawing shows directly.
    uv = head.uvs.astype(np.float64)
    row = np.clip(((1.0 - uv[:, 1]) * SIZE).astype(int), 0, SIZE - 1)
    col = np.clip((uv[:, 0] * SIZE).astype(int), 0, SIZE - 1)
    inner = cv2.erode(baked.coverage.astype(np.uint8), np.ones((3, 3))) > 0
    vis = baked.visible & inner[row, col]
    assert vis.sum() > 500
    colour = trimesh.visual.color.uv_to_color(loaded.visual.uv[vis], tex_image)
    expected = _colour_of(verts[vis], symmetric=False)
    error = np.abs(colour[:, :3] - expected).mean()
    assert error < 8.0
    # Flipping v would put the colours elsewhere.
    flipped = trimesh.visual.color.uv_to_color(loaded.visual.uv[vis] * [1, -1] + [0, 1], tex_image)
    assert np.abs(flipped[:, :3] - expected).mean() > 3.0 * error


def test_drawing_texture_errors(verts, head, front_bake):
    pose, image, _ = front_bake
    f, uv = head.faces, head.uvs
    with pytest.raises(ValueError, match="`image` should be an"):
        bake_drawing_texture(verts, f, uv, pose, image[..., 0], size=SIZE)
    with pytest.raises(ValueError, match="`image` should have dtype uint8"):
        bake_drawing_texture(verts, f, uv, pose, image.astype(np.float32), size=SIZE)
    with pytest.raises(ValueError, match="`uvs` should have shape"):
        bake_drawing_texture(verts, f, uv[:-1], pose, image, size=SIZE)
    with pytest.raises(
        ValueError, match=r"`uvs` should lie in \[0, 1\] \(one texture atlas\), got 2 to 3"
    ):
        bake_drawing_texture(verts, f, uv + np.float32(2.0), pose, image, size=SIZE)
    with pytest.raises(ValueError, match="`faces` should index"):
        bake_drawing_texture(verts[:10], f, uv[:10], pose, image, size=SIZE)
    with pytest.raises(ValueError, match="`vertices` contains NaN"):
        bake_drawing_texture(np.full_like(verts, np.nan), f, uv, pose, image, size=SIZE)
    with pytest.raises(ValueError, match="`fill` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, fill="paper")
    with pytest.raises(ValueError, match="`eyes` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, eyes="glass")
    with pytest.raises(ValueError, match="`mirror` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, mirror=np.zeros(3, int))
    with pytest.raises(ValueError, match="`mirror` should index"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, mirror=head.mirror + 10**6)
    with pytest.raises(ValueError, match="`size` should be an integer"):
        bake_drawing_texture(verts, f, uv, pose, image, size=1.5)
    with pytest.raises(ValueError, match="`skin_color` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, skin_color=(300, 0, 0))
    with pytest.raises(ValueError, match="`occlusion_tol` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, occlusion_tol=-1.0)
    with pytest.raises(ValueError, match="`dilate` should be"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, dilate=-2)
    for bad in (1.0, -0.1, float("nan"), True, "0.3"):
        with pytest.raises(ValueError, match=r"`min_cos` should be a number in \[0, 1\)"):
            bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, min_cos=bad)
    with pytest.raises(ValueError, match="`cos_ramp` should be a number >= 0"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, cos_ramp=-0.1)
    with pytest.raises(ValueError, match=r"min_cos \+ cos_ramp <= 1"):
        bake_drawing_texture(verts, f, uv, pose, image, size=SIZE, min_cos=0.9, cos_ramp=0.2)
    with pytest.raises(ValueError, match="`pose` should be"):
        bake_drawing_texture(verts, f, uv, None, image, size=SIZE)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tet_faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match="`mirror` is needed"):
        bake_drawing_texture(tet, tet_faces, tet[:, :2], pose, image, size=SIZE)


# --- Kumadori -------------------------------------------------------------------------------

NAMES = (
    "11.1", "11.2", "11.3", "2.1", "2.11", "2.12", "2.13", "2.14", "5.1", "5.2", "5.3", "5.4",
    "9.3", "4.1", "4.2", "4.5", "4.6", "3.12", "3.7", "3.8", "3.11", "8.3", "8.4", "9.15",
    "9.1", "9.2", "8.1", "8.2", "10.7", "10.8", "10.9", "10.10",
)  # fmt: skip


def _warp(points: np.ndarray) -> np.ndarray:
    """The make-up artist's known, non-linear map from the face to the make-up image."""
    x, y = points[:, 0], points[:, 1]
    return np.stack(
        [250.0 + 2600.0 * x + 40.0 * np.sin(30.0 * y), 230.0 - 2600.0 * y + 9000.0 * x * x], axis=1
    )


def _points(head, warp, param=None) -> FeaturePoints:
    ids = [head.fdp[n] for n in NAMES]
    src = head.vertices.astype(np.float64)[ids] if param is None else param[ids]
    return FeaturePoints(NAMES, warp(src))


@pytest.fixture(scope="module")
def kumadori_points(head):
    return _points(head, _warp)


@pytest.fixture(scope="module")
def multilevel(verts, head, kumadori_points):
    return map_kumadori(verts, head.fdp, kumadori_points)


def test_multilevel_map_hits_the_feature_points(verts, head, kumadori_points, multilevel):
    km = multilevel
    assert isinstance(km, KumadoriMap)
    region = head.regions["face_part"]
    ids = np.array([head.fdp[n] for n in NAMES])
    # The ear points (10.x) steer the map from outside the face part, where it is not kept.
    inner = region[ids]
    assert 0 < (~inner).sum() < 8
    err = np.linalg.norm(np.asarray(km.uv_makeup)[ids[inner]] - kumadori_points.xy[inner], axis=1)
    assert err.max() < 1e-3
    np.testing.assert_allclose(np.asarray(km.fdp_error)[inner], err, atol=1e-9)
    assert float(np.max(np.asarray(km.fdp_error))) < 1e-3
    uv = np.asarray(km.uv_makeup)
    assert np.all(np.isfinite(uv[region])) and np.all(np.isnan(uv[~region]))
    np.testing.assert_allclose(np.asarray(km.param), verts[:, :2])
    # Between the points the map follows the artist's warp (a few pixels of a ~250 px face).
    assert np.abs(uv[region] - _warp(verts[region])).mean() < 3.0


def test_single_level_misses_the_points(verts, head, kumadori_points, multilevel):
    single = map_kumadori(verts, head.fdp, kumadori_points, max_levels=1)
    assert int(single.rbf.n_levels) == 1
    e1 = float(np.max(np.asarray(single.fdp_error)))
    e16 = float(np.max(np.asarray(multilevel.fdp_error)))
    assert e1 > 0.02 and e1 > 1000 * e16


def test_map_is_jit_and_vmap_safe(verts, multilevel):
    pts = jnp.asarray(verts[:64])
    direct = np.asarray(multilevel(pts))
    jitted = eqx.filter_jit(lambda m, p: m(p))(multilevel, pts)
    np.testing.assert_allclose(np.asarray(jitted), direct, rtol=1e-12, atol=1e-9)
    cyl = cylindrical_parameterisation(verts[:500])
    batched = jax.vmap(cyl)(pts.reshape(8, 8, 3))
    np.testing.assert_allclose(np.asarray(batched).reshape(64, 2), np.asarray(cyl(pts)))


def test_float32_is_kept(head, kumadori_points):
    km = map_kumadori(head.vertices, head.fdp, kumadori_points)
    assert km.uv_makeup.dtype == jnp.float32 and km.param.dtype == jnp.float32
    assert float(np.max(np.asarray(km.fdp_error))) < 0.05


def _cylinder_points(rng, n, centre, axis, radius):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
    ref /= np.linalg.norm(ref)
    side = np.cross(axis, ref)
    theta = rng.uniform(-2.0, 2.0, n)
    h = rng.uniform(-0.1, 0.1, n)
    pts = centre + radius * (np.cos(theta)[:, None] * ref + np.sin(theta)[:, None] * side)
    return pts + h[:, None] * axis, theta, h


@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (0.3, 1.0, -0.2)])
def test_cylindrical_coordinates_are_arc_length(axis):
    rng = np.random.default_rng(3)
    centre, radius = np.array([0.01, -0.02, 0.03]), 0.07
    pts, theta, h = _cylinder_points(rng, 200, centre, axis, radius)
    cyl = cylindrical_parameterisation(pts, axis=axis)
    # Kåsa's fit is exact on a circle: it finds the axis and the radius.
    offset = np.asarray(cyl.centre) - centre
    a = np.asarray(axis) / np.linalg.norm(axis)
    np.testing.assert_allclose(offset - (offset @ a) * a, 0.0, atol=1e-12)
    np.testing.assert_allclose(float(cyl.radius), radius, rtol=1e-12)
    # A helix on the cylinder: its 3-D length equals the straight distance of its ends in the
    # parameter plane (the unrolling is an isometry).
    t = np.linspace(0.0, 1.0, 20001)
    th = theta[0] + t * (theta[1] - theta[0])
    hh = h[0] + t * (h[1] - h[0])
    ref = np.asarray(cyl.reference)
    side = np.cross(a, ref)
    helix = centre + radius * (np.cos(th)[:, None] * ref + np.sin(th)[:, None] * side)
    helix = helix + hh[:, None] * a
    np.testing.assert_allclose(helix[[0, -1]], pts[:2], atol=1e-12)
    length = np.sum(np.linalg.norm(np.diff(helix, axis=0), axis=1))
    uv = np.asarray(cyl(pts[:2]))
    np.testing.assert_allclose(np.linalg.norm(uv[1] - uv[0]), length, rtol=1e-6)
    np.testing.assert_allclose(uv[:, 0], radius * theta[:2], rtol=1e-12)


def test_cylindrical_map_fits_an_unrolled_print_better(verts, head, multilevel):
    """An oshiguma print is the face unrolled from a cylinder: the cylindrical parameterisation
    reproduces it between the feature points far better than the frontal one."""
    region = head.regions["face_part"]
    cyl = cylindrical_parameterisation(verts[region])
    param = np.asarray(cyl(verts))

    def printed(uv):
        return np.stack([260.0 + 2500.0 * uv[:, 0], 240.0 - 2500.0 * uv[:, 1]], axis=1)

    points = _points(head, printed, param)
    truth = printed(param[region])
    errors = {}
    for kind in ("cylindrical", "frontal"):
        km = map_kumadori(verts, head.fdp, points, parameterisation=kind)
        assert float(np.max(np.asarray(km.fdp_error))) < 1e-3
        errors[kind] = np.abs(np.asarray(km.uv_makeup)[region] - truth).mean()
    assert errors["cylindrical"] < 1.0
    assert errors["cylindrical"] < 0.5 * errors["frontal"]


def _smooth_makeup(h=480, w=500) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack(
        [
            180 + 60 * np.sin(xx / 23.0),
            120 + 80 * np.cos(yy / 31.0),
            128 + 90 * np.sin((xx + yy) / 41.0),
        ],
        axis=-1,
    )
    return np.rint(img).astype(np.uint8)


def test_bake_kumadori_samples_the_mapped_pixel(verts, head, multilevel):
    image = _smooth_makeup()
    tex = bake_kumadori(
        verts, head.faces, head.uvs, multilevel, image, white_transparent=False, size=SIZE
    )
    _save("kumadori_smooth", tex)
    surface = texel_surface(head.faces, head.uvs, SIZE)
    inside = surface.interpolate(head.regions["face_part"].astype(float), head.faces)
    full = inside > 1 - 1e-9
    pts = surface.interpolate(verts, head.faces)[full]
    px = _warp(pts)
    ok = (px[:, 0] > 1) & (px[:, 0] < 498) & (px[:, 1] > 1) & (px[:, 1] < 478)
    assert ok.sum() > 1000
    expected = np.stack(
        [cv2.remap(image[..., c].astype(np.float32), px[ok, :1].astype(np.float32),
                   px[ok, 1:].astype(np.float32), cv2.INTER_LINEAR)[:, 0] for c in range(3)],
        axis=1,
    )  # fmt: skip
    got = tex.reshape(-1, 3)[surface.flat[full][ok]].astype(float)
    assert np.abs(got - expected).mean() < 4.0
    # Outside the face part the oshiroi base stays.
    outside = surface.interpolate(head.regions["face_part"].astype(float), head.faces) == 0
    assert np.all(tex.reshape(-1, 3)[surface.flat[outside]] == np.array(OSHIROI, np.uint8))


def test_white_paper_is_transparent(verts, head, multilevel):
    image = np.full((480, 500, 3), 255, np.uint8)
    cheek = _warp(verts[[head.fdp["5.1"]]])[0]
    cv2.circle(image, (int(cheek[0]), int(cheek[1])), 60, (200, 20, 30), -1)
    base = np.zeros((SIZE, SIZE, 3), np.uint8)
    base[...] = (40, 90, 160)
    tex = bake_kumadori(verts, head.faces, head.uvs, multilevel, image, base=base, size=SIZE)
    opaque = bake_kumadori(
        verts, head.faces, head.uvs, multilevel, image, base=base, white_transparent=False,
        size=SIZE,
    )  # fmt: skip
    _save("kumadori_disk", tex)
    surface = texel_surface(head.faces, head.uvs, SIZE)
    inside = surface.interpolate(head.regions["face_part"].astype(float), head.faces)
    pts = surface.interpolate(verts, head.faces)
    px = _warp(pts)
    d = np.linalg.norm(px - cheek, axis=1)
    on_image = np.all((px > 2) & (px < np.array([500, 480]) - 3), axis=1)
    flat = tex.reshape(-1, 3)[surface.flat]
    flat_opaque = opaque.reshape(-1, 3)[surface.flat]
    paper = (inside > 1 - 1e-9) & (d > 75) & on_image
    disk = (inside > 1 - 1e-9) & (d < 45)
    assert paper.sum() > 500 and disk.sum() > 20
    assert np.all(flat[paper] == base[0, 0])
    assert np.abs(flat[disk].astype(int) - (200, 20, 30)).max() <= 3
    assert np.all(flat_opaque[paper] == 255)
    # Faint ink is partly transparent: a pink wash of strength a ≈ 0.3 (threshold 0.1, opaque
    # 0.5) lets about half of the base through, under ink of twice the wash's strength.
    wash = np.full_like(image, 255)
    wash[..., 1:] = 178
    washed = bake_kumadori(verts, head.faces, head.uvs, multilevel, wash, base=base, size=SIZE)
    a = (255 - 178) / 255
    ink = 255 - (255 - np.array([255, 178, 178])) / (a / 0.5)
    alpha = (a - 0.1) / (0.5 - 0.1)
    expected = (1 - alpha) * base[0, 0] + alpha * ink
    got = washed.reshape(-1, 3)[surface.flat][(inside > 1 - 1e-9) & on_image].astype(float)
    assert np.abs(got - expected).max() <= 0.5 + 1e-9
    # Untouched outside the face part, either way.
    assert np.all(flat[inside == 0] == base[0, 0])


def test_kumadori_errors(verts, head, kumadori_points, multilevel):
    fdp = head.fdp
    few = FeaturePoints(NAMES[:3], kumadori_points.xy[:3])
    with pytest.raises(ValueError, match="at least 4 points"):
        map_kumadori(verts, fdp, few)
    with pytest.raises(ValueError, match="`parameterisation` should be"):
        map_kumadori(verts, fdp, kumadori_points, parameterisation="spherical")
    with pytest.raises(
        ValueError, match=r"`makeup_points` should be a kabuki_jax\.io\.FeaturePoints"
    ):
        map_kumadori(verts, fdp, {"9.3": (1, 2)})
    with pytest.raises(ValueError, match="that `fdp` does not map"):
        map_kumadori(verts, {"9.3": 1}, kumadori_points)
    extra = FeaturePoints(
        NAMES[:4], kumadori_points.xy[:4], extra=(ExtraPoint("mole", 10**7, (3.0, 4.0)),)
    )
    with pytest.raises(ValueError, match="pins vertices outside"):
        map_kumadori(verts, fdp, extra)
    with pytest.raises(ValueError, match="`region` should be a"):
        map_kumadori(verts, fdp, kumadori_points, region=np.ones(5, bool))
    with pytest.raises(ValueError, match="`region` selects no vertex"):
        map_kumadori(verts, fdp, kumadori_points, region=np.zeros(len(verts), bool))
    with pytest.raises(ValueError, match="only apply to the cylindrical"):
        map_kumadori(verts, fdp, kumadori_points, axis=(0, 1, 0))
    with pytest.raises(ValueError, match="`axis` should be a finite non-zero"):
        map_kumadori(verts, fdp, kumadori_points, parameterisation="cylindrical", axis=(0, 0, 0))
    with pytest.raises(ValueError, match="`radius` should be"):
        map_kumadori(verts, fdp, kumadori_points, parameterisation="cylindrical", radius=-1.0)
    # 2.2 and 2.3 (inner lips) differ in depth only after moving one onto the other in x, y.
    moved = verts.copy()
    moved[fdp["2.3"], :2] = moved[fdp["2.2"], :2]
    lips = FeaturePoints(("2.2", "2.3", "9.3", "2.1"), np.array([[0, 0], [1, 1], [2, 0], [0, 3]]))
    with pytest.raises(ValueError, match=r"'2\.2' and '2\.3' have the same parameter"):
        map_kumadori(moved, fdp, lips)
    with pytest.raises(ValueError, match="`vertices` should have shape"):
        map_kumadori(verts[:, :2], fdp, kumadori_points)
    with pytest.raises(ValueError, match="`points` should have shape"):
        cylindrical_parameterisation(verts[:2])
    with pytest.raises(ValueError, match="do not define a circle"):
        cylindrical_parameterisation(np.stack([np.zeros(5), np.arange(5.0), np.zeros(5)], 1))

    image = np.full((40, 50, 3), 255, np.uint8)
    f, uv = head.faces, head.uvs
    with pytest.raises(ValueError, match="`makeup_image` should have dtype uint8"):
        bake_kumadori(verts, f, uv, multilevel, image.astype(float), size=SIZE)
    with pytest.raises(ValueError, match="`makeup_image` should be an"):
        bake_kumadori(verts, f, uv, multilevel, image[:, :, :2], size=SIZE)
    with pytest.raises(ValueError, match="`kumadori` should be a KumadoriMap"):
        bake_kumadori(verts, f, uv, "map", image, size=SIZE)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tet_faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match="was fitted on"):
        bake_kumadori(tet, tet_faces, tet[:, :2], multilevel, image, size=SIZE)
    with pytest.raises(ValueError, match="`base` should be a"):
        bake_kumadori(
            verts, f, uv, multilevel, image, base=np.zeros((8, 8, 3), np.uint8), size=SIZE
        )
    with pytest.raises(ValueError, match="`base` should be 'white'"):
        bake_kumadori(verts, f, uv, multilevel, image, base="black", size=SIZE)
    with pytest.raises(ValueError, match="`threshold` should be"):
        bake_kumadori(verts, f, uv, multilevel, image, threshold=1.0, size=SIZE)
    with pytest.raises(ValueError, match="`opaque` should be"):
        bake_kumadori(verts, f, uv, multilevel, image, threshold=0.3, opaque=0.2, size=SIZE)
    with pytest.raises(ValueError, match="`paper_color` should be"):
        bake_kumadori(verts, f, uv, multilevel, image, paper_color=(1, 2), size=SIZE)


# --- grazing views ------------------------------------------------------------------------


def _smoothstep(cosine, lo=0.3, width=0.2):
    t = np.clip((np.asarray(cosine) - lo) / width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _quad(centre, normal_angle, half=0.03, towards="x"):
    """A square of side 2·half in the plane whose normal is +z turned by ``normal_angle``
    (degrees) towards +x (about +y) or towards +y (about −x); corners counter-clockwise seen
    from the normal's side."""
    a = np.radians(normal_angle)
    if towards == "x":
        along, up = np.array([np.cos(a), 0.0, -np.sin(a)]), np.array([0.0, 1.0, 0.0])
    else:
        along, up = np.array([1.0, 0.0, 0.0]), np.array([0.0, np.cos(a), -np.sin(a)])
    normal = np.cross(along, up)
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    pts = np.array([centre + half * (s * along + t * up) for s, t in corners])
    return pts, normal


def _quad_mesh(quads):
    """Vertices, faces, per-quad normals, a UV layout with one column per quad, and local
    coordinates (s, t in [-1, 1]) of every vertex."""
    verts, faces, uvs, normals = [], [], [], []
    n = len(quads)
    for k, (pts, normal) in enumerate(quads):
        base = 4 * k
        verts.append(pts)
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
        u0, u1 = (k + 0.1) / n, (k + 0.9) / n
        uvs.append([[u0, 0.1], [u1, 0.1], [u1, 0.9], [u0, 0.9]])
        normals.append(normal)
    return np.concatenate(verts), np.array(faces), np.array(uvs, float).reshape(-1, 2), normals


def _quad_texels(faces, uvs, n_quads):
    """Per covered texel: its quad and whether it lies well inside it (away from the edges,
    where the silhouette and bilinear tests rightly reject the drawing)."""
    surface = texel_surface(faces, uvs, SIZE)
    quad = surface.face // 2
    uv = surface.interpolate(uvs, faces)
    s = (uv[:, 0] * n_quads - quad - 0.5) / 0.4
    t = (uv[:, 1] - 0.5) / 0.4
    inner = (np.abs(s) < 0.6) & (np.abs(t) < 0.6)
    return surface, quad, inner


INK = np.array([200, 30, 40], np.uint8)


@pytest.mark.parametrize("focal", [np.inf, 1200.0])
def test_grazing_texels_are_filled_head_on_ones_sampled(focal):
    """Quads seen at 30°, at arccos 0.35 (inside the blend) and at 80°, in a uniformly inked
    drawing: the 80° one is skin, the 30° one is ink, and the weights follow the smoothstep of
    the cosine between normal and direction to the camera."""
    angles = (-30.0, float(np.degrees(np.arccos(0.35))), 80.0)
    # Turned towards ±y, so that a pinhole on the axis sees all three near their nominal angle.
    quads = [
        _quad(np.array([x, 0.0, 0.0]), a, towards="y")
        for x, a in zip((-0.1, 0.0, 0.1), angles, strict=True)
    ]
    verts, faces, uvs, normals = _quad_mesh(quads)
    pose = Pose.from_yaw_pitch_roll(
        0.0, t=(200.0, 200.0), scale=1500.0, focal=focal, principal_point=(200.0, 200.0)
    )
    image = np.broadcast_to(INK, (400, 400, 3)).copy()
    baked = bake_drawing_texture(verts, faces, uvs, pose, image, size=SIZE, fill="skin")
    surface, quad, inner = _quad_texels(faces, uvs, len(quads))
    pts = surface.interpolate(verts, faces)
    if np.isinf(focal):
        to_camera = np.broadcast_to([0.0, 0.0, 1.0], pts.shape)
    else:
        # The pinhole sits on the optical axis through the principal point, f/s in front.
        eye = np.array([0.0, 0.0, focal / 1500.0])
        to_camera = (eye - pts) / np.linalg.norm(eye - pts, axis=1, keepdims=True)
    cosine = np.sum(np.array(normals)[quad] * to_camera, axis=1)
    weight = baked.weight.ravel()[surface.flat]
    colour = baked.texture.reshape(-1, 3)[surface.flat].astype(float)
    for k in range(3):
        assert (inner & (quad == k)).sum() > 50
    np.testing.assert_allclose(weight[inner], _smoothstep(cosine[inner]), atol=1e-5)
    head_on, mid, grazing = (inner & (quad == k) for k in range(3))
    assert np.all(weight[head_on] == 1.0) and np.all(weight[grazing] == 0.0)
    assert np.all(np.abs(colour[head_on] - INK) <= 1.0)
    assert np.all(colour[grazing] == SKIN_COLOR)
    # Inside the ramp the colour is the blend of ink and skin.
    expect = weight[mid, None] * INK + (1.0 - weight[mid, None]) * np.array(SKIN_COLOR)
    assert 0.05 < weight[mid].min() and weight[mid].max() < 0.3
    assert np.abs(colour[mid] - expect).max() <= 0.5 + 1e-6
    assert np.all(baked.coverage.ravel()[surface.flat][head_on])
    assert np.all(baked.filled.ravel()[surface.flat][grazing | mid])
    # A hard cut at the old limit (any front-facing surface) samples the grazing quad too.
    hard = bake_drawing_texture(
        verts, faces, uvs, pose, image, size=SIZE, fill="skin", min_cos=0.0, cos_ramp=0.0
    )
    assert np.all(hard.weight.ravel()[surface.flat][inner] == 1.0)


def test_mirror_sample_obeys_the_view_angle_too():
    """Mirror pairs seen from a yawed camera: a grazing texel whose mirror faces the camera
    takes the mirror's colour; a grazing or hidden texel whose mirror is grazing or hidden
    stays skin."""
    pose = Pose.from_yaw_pitch_roll(40.0, t=(200.0, 200.0), scale=1500.0)
    forward = camera_from_pose(pose, (400, 400)).forward
    view = float(np.degrees(np.arctan2(-forward[0], -forward[2])))  # the camera's azimuth
    # Normal azimuths of the +x quads; their mirrors' are the negatives. The first is 80° off
    # the view and its mirror 160° (hidden); the second 80° off and its mirror head-on.
    azimuths = [view + np.copysign(80.0, view), -view]
    quads = []
    for row, a in enumerate(azimuths):
        y = 0.08 * (row - 0.5)
        pts, normal = _quad(np.array([0.08, y, 0.0]), a)
        quads.append((pts, normal))
        # The reflection x → −x of the quad; reversing the corners keeps it counter-clockwise.
        flip = np.array([-1.0, 1.0, 1.0])
        quads.append((pts[::-1] * flip, normal * flip))
    verts, faces, uvs, normals = _quad_mesh(quads)
    mirror = np.arange(len(verts))
    for q in range(0, len(quads), 2):
        a, b = 4 * q + np.arange(4), 4 * (q + 1) + np.arange(4)[::-1]
        mirror[a], mirror[b] = b, a
    d = -forward
    cosine = np.array([n @ d for n in normals])
    # Reflections of each other, and the intended cases.
    np.testing.assert_allclose(verts[mirror] * [-1, 1, 1], verts, atol=1e-15)
    assert 0.0 < cosine[0] < 0.3 and cosine[1] < 0.0  # grazing, its mirror hidden
    assert 0.0 < cosine[2] < 0.3 and cosine[3] > 0.9  # grazing, its mirror head-on
    image = np.broadcast_to(INK, (400, 400, 3)).copy()
    baked = bake_drawing_texture(verts, faces, uvs, pose, image, size=SIZE, mirror=mirror)
    surface, quad, inner = _quad_texels(faces, uvs, len(quads))
    colour = baked.texture.reshape(-1, 3)[surface.flat].astype(float)
    mirrored = baked.mirrored.ravel()[surface.flat]
    mirror_weight = baked.mirror_weight.ravel()[surface.flat]
    for q in range(4):
        assert (inner & (quad == q)).sum() > 50
    skin_quads = inner & (quad <= 1)
    assert np.all(colour[skin_quads] == SKIN_COLOR) and not np.any(mirrored[skin_quads])
    assert np.all(mirror_weight[skin_quads] == 0.0)
    from_mirror = inner & (quad == 2)
    assert np.all(np.abs(colour[from_mirror] - INK) <= 1.0) and np.all(mirrored[from_mirror])
    assert np.all(mirror_weight[from_mirror] == 1.0)
    assert np.all(np.abs(colour[inner & (quad == 3)] - INK) <= 1.0)
    # With no angle limit the hidden quad would take its grazing mirror's ink.
    hard = bake_drawing_texture(
        verts, faces, uvs, pose, image, size=SIZE, mirror=mirror, min_cos=0.0, cos_ramp=0.0
    )
    hard_colour = hard.texture.reshape(-1, 3)[surface.flat].astype(float)
    assert np.all(np.abs(hard_colour[skin_quads] - INK) <= 1.0)


def _silhouette_drawing(verts, head, yaw, width=4):
    """The head drawn in outline only: white paper and face, black ink ``width`` pixels wide
    just inside the head's silhouette (where a print draws its contour line)."""
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(200.0, 220.0), scale=1500.0)
    white = np.full((8, 8, 3), 245, np.uint8)
    cam = camera_from_pose(pose, DRAWING)
    image = render(verts, head.faces, cam, uvs=head.uvs, texture=white, ambient=1.0)
    mask = rasterize(verts, head.faces, cam).tri_id >= 0
    inside = cv2.erode(mask.astype(np.uint8), np.ones((2 * width + 1,) * 2, np.uint8)) > 0
    image[mask & ~inside] = 20
    image[~mask] = 245
    return pose, image


@pytest.mark.parametrize("yaw", [90.0, 0.0])
def test_silhouette_ink_stays_off_surfaces_seen_edge_on(verts, head, yaw):
    """Profile: the face's centre line (forehead, nose bridge, chin) is the silhouette, seen
    edge-on; front: the sides of the head are. Their texels must not take the contour ink."""
    pose, image = _silhouette_drawing(verts, head, yaw)
    _save(f"drawing_outline_{int(yaw)}", image)
    baked = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE)
    old = bake_drawing_texture(
        verts, head.faces, head.uvs, pose, image, size=SIZE, min_cos=0.0, cos_ramp=0.0
    )
    _save(f"baked_outline_{int(yaw)}", baked.texture)
    surface = texel_surface(head.faces, head.uvs, SIZE)
    pts = surface.interpolate(verts, head.faces)
    n = surface.interpolate(_area_normals(verts, head.faces), head.faces)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    face = surface.interpolate(head.regions["face_part"].astype(float), head.faces) > 0.999
    if yaw == 90.0:
        # The centre line, and the gently curved forehead either side of it, whose strip
        # within the line's width of the silhouette reaches ~2 cm from the centre.
        centre = face & (n[:, 2] > 0.6) & (np.abs(pts[:, 0]) < 0.002)
        forehead = face & (n[:, 2] > 0.6) & (pts[:, 1] > 0.02) & (np.abs(pts[:, 0]) < 0.015)
        edge_on = centre | forehead
        assert centre.sum() > 30
    else:
        edge_on = ~face & (np.abs(n[:, 0]) > 0.97) & (np.abs(pts[:, 0]) > 0.04)
    assert edge_on.sum() > 100
    dark = baked.texture.reshape(-1, 3)[surface.flat].mean(axis=1) < 128
    dark_old = old.texture.reshape(-1, 3)[surface.flat].mean(axis=1) < 128
    # Without the angle limit the contour ink lands there (the fault: 58% of the profile's
    # texels, 21% of the sides of the head) …
    assert dark_old[edge_on].mean() > 0.15
    # … with it, none of it does.
    assert not np.any(dark[edge_on])
    assert np.all(baked.weight.ravel()[surface.flat][edge_on] < 0.05)


# --- the fast bakers against the original ones ----------------------------------------------


def _edge_texels(texels) -> np.ndarray:
    """(S, S) bool: texels whose 3 × 3 neighbourhood holds another triangle or the background
    (where rounding may move a texel centre from one triangle, or from outside, to another)."""
    tri = texels.scatter(texels.face, -1)
    padded = np.pad(tri, 1, constant_values=-2)
    s = tri.shape[0]
    edge = np.zeros(tri.shape, bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            edge |= padded[dy : dy + s, dx : dx + s] != tri
    return edge


def _assert_matches_reference(new, old, size, head):
    """Within one intensity level away from triangle edges; masks and weights alike."""
    texels = reference.Texels(head.faces, head.uvs.astype(np.float64), size)
    interior = ~_edge_texels(texels)
    # Enough surface texels to compare: at 256² most of the MakeHuman head's texels lie by a
    # triangle edge (6 % of the atlas are on a triangle and away from one; 18 % at 512²).
    assert (interior & (texels.scatter(texels.face, -1) >= 0)).sum() > 0.04 * size * size
    diff = np.abs(new.texture.astype(int) - old["texture"].astype(int)).max(axis=2)
    assert diff[interior].max() <= 1
    assert np.mean(diff > 0) < 1e-3
    for name in ("weight", "mirror_weight"):
        np.testing.assert_allclose(getattr(new, name)[interior], old[name][interior], atol=1e-5)
    for name in ("coverage", "filled", "mirrored"):
        np.testing.assert_array_equal(getattr(new, name)[interior], old[name][interior])
    np.testing.assert_array_equal(new.visible, old["visible"])


@pytest.mark.parametrize(
    "view, size, options",
    [
        ("three_quarter", 512, {}),
        ("profile", 256, {"fill": "skin"}),
        ("front", 256, {"min_cos": 0.0, "cos_ramp": 0.0, "dilate": 7}),
    ],
)
def test_bake_matches_the_original_bake_on_the_demo(head, view, size, options):
    drawing = demo.draw_kabuki(view, size=(300, 400))
    verts = np.asarray(drawing.vertices, np.float64)
    args = (verts, head.faces, head.uvs, drawing.pose, drawing.image)
    new = bake_drawing_texture(*args, size=size, **options)
    old = reference.bake_drawing_texture(*args, size=size, mirror=head.mirror, **options)
    _save(f"demo_{view}_{size}", new.texture)
    assert new.image_factor == 1
    assert new.coverage.sum() > 0.05 * new.coverage.size
    _assert_matches_reference(new, old, size, head)


def test_bake_matches_the_original_bake_in_perspective(verts, head, known_texture):
    pose = Pose.from_yaw_pitch_roll(
        -50.0, 15.0, 5.0, t=(200.0, 220.0), scale=1500.0, focal=500.0, principal_point=(210, 190)
    )
    image = render(
        verts, head.faces, camera_from_pose(pose, DRAWING), uvs=head.uvs, texture=known_texture,
        ambient=1.0,
    )  # fmt: skip
    args = (verts, head.faces, head.uvs, pose, image)
    new = bake_drawing_texture(*args, size=SIZE)
    old = reference.bake_drawing_texture(*args, size=SIZE, mirror=head.mirror)
    assert new.mirrored.sum() > 1000
    _assert_matches_reference(new, old, SIZE, head)


def test_kumadori_matches_the_original_compositing(verts, head, multilevel, front_bake):
    makeup = _smooth_makeup()
    cv2.circle(makeup, (250, 240), 50, (255, 255, 255), -1)
    cv2.line(makeup, (150, 150), (350, 330), (20, 30, 200), 7)
    for transparent in (True, False):
        base = front_bake[2].texture
        args = (verts, head.faces, head.uvs, multilevel, makeup)
        new = bake_kumadori(*args, base=base, white_transparent=transparent, size=SIZE)
        old = reference.bake_kumadori(*args, base=base, white_transparent=transparent, size=SIZE)
        interior = ~_edge_texels(reference.Texels(head.faces, head.uvs.astype(float), SIZE))
        diff = np.abs(new.astype(int) - old.astype(int)).max(axis=2)
        assert np.any(new != base)
        assert diff[interior].max() <= 1 and np.mean(diff > 0) < 1e-3


def test_seam_bleeding_matches_the_filter_formulation():
    rng = np.random.default_rng(5)
    known = cv2.dilate((rng.random((96, 96)) > 0.995).astype(np.uint8), np.ones((5, 5))) > 0
    texture = rng.uniform(0, 255, (96, 96, 3)).astype(np.float32)
    texture[~known] = -1000.0  # unknown values must never leak in
    for steps in (0, 1, 3, 40):
        got, grown = dilate_texture(texture, known, steps)
        want, want_grown = reference.dilate_texture(texture, known, steps)
        np.testing.assert_array_equal(grown, want_grown)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-3)
    assert want_grown.all() and not known.all()


# --- large prints ---------------------------------------------------------------------------


def test_area_factor_reads_the_footprint():
    """Two triangles covering the whole UV square, drawn over 1000 × 600 pixels: √(600000 px /
    64² texels) ≈ 12.1 pixels per texel, so a 64² texture needs the print only 3× smaller
    (4 pixels per texel kept), a 256² one not at all."""
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    pixels = uvs * [1000.0, 600.0]
    assert area_factor(pixels[tris], uvs[tris], 64) == 3
    assert area_factor(pixels[tris], uvs[tris], 16) == 12
    assert area_factor(pixels[tris], uvs[tris], 256) == 1
    # Triangles the image does not show (NaN corners) do not count; none at all: no factor.
    hidden = pixels[tris].copy()
    hidden[1] = np.nan
    assert area_factor(hidden, uvs[tris], 64) == 3
    assert area_factor(np.full((2, 3, 2), np.nan), uvs[tris], 64) == 1


def test_large_print_is_averaged_down_before_baking(verts, head, known_texture):
    """A drawing scanned 16× larger (6400² pixels) for a 64² texture: it is averaged down to
    what the texture can use, the result is the bake of that smaller print, and the bake never
    holds a full-resolution float copy of it."""
    import tracemalloc

    pose, small = _drawing(verts, head, known_texture, 30.0)
    k = 16
    big = cv2.resize(small, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
    big_pose = Pose.from_yaw_pitch_roll(
        30.0, 0.0, 0.0, t=(k * 200.0 + (k - 1) / 2, k * 220.0 + (k - 1) / 2), scale=1500.0 * k
    )
    tracemalloc.start()
    try:
        baked = bake_drawing_texture(verts, head.faces, head.uvs, big_pose, big, size=64)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert big.nbytes > 100e6 and peak < 0.25 * big.nbytes
    factor = baked.image_factor
    assert 16 <= factor <= 64
    # The same bake from the print averaged by hand, with the pose moved to match.
    h, w = big.shape[0] // factor, big.shape[1] // factor
    by_hand = cv2.resize(big[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
    scale = lambda p: (p + 0.5) / factor - 0.5
    hand_pose = Pose.from_yaw_pitch_roll(
        30.0, 0.0, 0.0, t=scale(np.array([k * 200.0 + (k - 1) / 2, k * 220.0 + (k - 1) / 2])),
        scale=1500.0 * k / factor,
    )  # fmt: skip
    expected = bake_drawing_texture(verts, head.faces, head.uvs, hand_pose, by_hand, size=64)
    assert expected.image_factor == 1
    diff = np.abs(baked.texture.astype(int) - expected.texture.astype(int))
    assert diff.max() <= 1
    # And it is still the drawing: the small original baked at 64² agrees where both see it.
    original = bake_drawing_texture(verts, head.faces, head.uvs, pose, small, size=64)
    seen = original.coverage & baked.coverage
    assert seen.sum() > 300
    err = np.abs(baked.texture.astype(float) - original.texture.astype(float))[seen]
    assert err.mean() < 6.0
    _save("baked_large_print_64", baked.texture)


def test_texel_layouts_are_kept_and_read_only(head):
    first = texel_surface(head.faces, head.uvs, 96)
    again = texel_surface(head.faces.copy(), head.uvs.copy(), 96)
    assert again is first
    assert texel_surface(head.faces, head.uvs, 97) is not first
    with pytest.raises(ValueError, match="read-only"):
        first.flat[0] = 1
    # A different layout is a different entry, not a stale one.
    shifted = texel_surface(head.faces, np.clip(head.uvs * 0.5, 0, 1), 96)
    assert shifted.flat.size < first.flat.size


# --- face region (issue 9 §3) ---------------------------------------------------------------

MAGENTA = np.array([230.0, 20.0, 200.0])
TONE = np.array([205.0, 172.0, 140.0])
PRINT = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "prints"
SHARAKU_POINTS = (
    pathlib.Path(__file__).resolve().parent / "data" / "sharaku_oniji_met37358.points.json"
)


def _near(colours: np.ndarray, colour: np.ndarray, tol: float = 40.0) -> float:
    """The fraction of ``colours`` (n, 3) within ``tol`` of ``colour``."""
    return float(np.mean(np.linalg.norm(colours.astype(np.float64) - colour, axis=1) < tol))


@pytest.fixture(scope="module")
def framed_face(verts, head):
    """A three-quarter drawing whose face is a skin-toned polygon smaller than the head's
    silhouette, on a magenta ground: everything the polygon leaves out is background."""
    pose = Pose.from_yaw_pitch_roll(30.0, 0.0, 0.0, t=(200.0, 220.0), scale=1500.0)
    image = np.empty((*DRAWING, 3), np.uint8)
    image[...] = MAGENTA.astype(np.uint8)
    fdp = head.fdp
    names = ("2.1", "2.13", "2.14", "10.8", "10.7", "11.2", "11.1", "11.3", "10.1", "10.2")
    xy = np.asarray(project(pose, verts[[fdp[n] for n in names if n in fdp]]))
    centre = xy.mean(axis=0)
    angle = np.arctan2(*(xy - centre).T[::-1])
    polygon = xy[np.argsort(angle)]
    polygon = centre + 0.85 * (polygon - centre)
    cv2.fillPoly(image, [np.rint(polygon).astype(np.int32)], TONE.tolist())
    # Ink lines inside, so that the skin tone has to be a robust estimate.
    for k in range(5):
        cv2.line(image, (150, 180 + 12 * k), (250, 180 + 12 * k), (20, 20, 20), 2)
    return pose, image, polygon


def _face_texels(head, size: int = SIZE) -> np.ndarray:
    texels = texel_surface(head.faces, head.uvs, size)
    on = head.regions["face_part"][head.faces[texels.face]].any(axis=1)
    return texels.flat[on]


@pytest.mark.parametrize("with_outline", [True, False])
def test_face_region_keeps_the_background_off_the_face(verts, head, framed_face, with_outline):
    pose, image, polygon = framed_face
    flat = _face_texels(head)
    plain = bake_drawing_texture(verts, head.faces, head.uvs, pose, image, size=SIZE)
    region = FaceRegion(outline=polygon if with_outline else None)
    masked = bake_drawing_texture(
        verts, head.faces, head.uvs, pose, image, size=SIZE, face_region=region
    )
    _save(f"face_region_{with_outline}", np.concatenate([plain.texture, masked.texture], 1))
    before = _near(plain.texture.reshape(-1, 3)[flat], MAGENTA)
    after = _near(masked.texture.reshape(-1, 3)[flat], MAGENTA)
    assert before > 0.05  # the plain bake does show the ground on the face
    assert after < 0.002
    # What is not the drawing is the face's own tone (robust to the ink), not SKIN_COLOR.
    filled = masked.filled.ravel()[flat] & (masked.weight.ravel()[flat] == 0)
    filled &= masked.mirror_weight.ravel()[flat] == 0
    assert filled.sum() > 100
    colours = masked.texture.reshape(-1, 3)[flat][filled].astype(np.float64)
    assert np.abs(np.median(colours, axis=0) - TONE).max() <= 2.0
    # Directly seen face texels inside the polygon keep the drawing.
    assert masked.coverage.sum() > 0.5 * plain.coverage.sum()


@pytest.fixture(scope="module")
def bodiless_bake(verts, head, front_bake):
    """The front drawing baked with a face region that leaves no triangle to the body."""
    pose, image, _ = front_bake
    return bake_drawing_texture(
        verts,
        head.faces,
        head.uvs,
        pose,
        image,
        size=SIZE,
        face_region=FaceRegion(body=np.zeros(len(head.faces), bool)),
        skin_color=SKIN_COLOR,
    )


def test_face_region_without_a_background_changes_nothing(front_bake, bodiless_bake):
    """A drawing whose surroundings are no one colour (here the textured head, rendered on
    black, lit everywhere) keeps every covered texel when no outline is given."""
    _, _, baked = front_bake
    again = bodiless_bake
    seen = baked.coverage
    assert np.array_equal(again.coverage, seen) or (again.coverage ^ seen).mean() < 1e-3


def test_the_neck_is_never_baked(verts, head, texels, front_bake, bodiless_bake):
    """By default the neck's triangles (the bundled head's ``neck`` region) take the skin
    colour: below the face a drawing shows the costume and the ground."""
    pose, image, baked = front_bake
    region = bake_drawing_texture(
        verts, head.faces, head.uvs, pose, image, size=SIZE, face_region=FaceRegion()
    )
    neck = head.regions["neck"][head.faces].all(axis=1)[texels.face]
    on_neck = np.zeros(SIZE * SIZE, bool)
    on_neck[texels.flat[neck]] = True
    only = on_neck & ~np.isin(np.arange(SIZE * SIZE), texels.flat[~neck])  # no shared texel
    only = only.reshape(SIZE, SIZE)
    assert baked.coverage[only].sum() > 100  # the front drawing shows the neck's front
    assert not region.coverage[only].any()
    skin = region.texture[only].astype(float)
    assert np.abs(skin - skin.mean(axis=0)).max() <= 1.0  # one skin colour (rounded)
    # Elsewhere the default body changes nothing but the neck.
    rest = texels.mask & ~on_neck.reshape(SIZE, SIZE)
    plain = bodiless_bake.coverage
    assert (region.coverage[rest] ^ plain[rest]).mean() < 1e-3


def test_face_region_errors(verts, head, front_bake):
    pose, image, _ = front_bake
    bake = functools.partial(
        bake_drawing_texture, verts, head.faces, head.uvs, pose, image, size=32
    )
    with pytest.raises(ValueError, match="`face_region` should be"):
        bake(face_region="outline")
    with pytest.raises(ValueError, match="outline` should be"):
        bake(face_region=FaceRegion(outline=np.zeros((2, 2))))
    with pytest.raises(ValueError, match="outline` should be finite"):
        bake(face_region=FaceRegion(outline=np.full((4, 2), np.nan)))
    with pytest.raises(ValueError, match="margin` should be"):
        bake(face_region=FaceRegion(margin=-1.0))
    with pytest.raises(ValueError, match="background_tol` should be"):
        bake(face_region=FaceRegion(background_tol=0.0))
    with pytest.raises(ValueError, match="feather` should be"):
        bake(face_region=FaceRegion(feather=-2.0))
    with pytest.raises(ValueError, match="hair_ratio` should be"):
        bake(face_region=FaceRegion(hair_ratio=1.5))
    with pytest.raises(ValueError, match="faces` should be"):
        bake(face_region=FaceRegion(faces=np.ones(3, bool)))
    with pytest.raises(ValueError, match="body` should be"):
        bake(face_region=FaceRegion(body=np.ones(len(head.faces), np.int8)))


def _fit_sharaku(image, points, head):
    """The one call of the fitting API in these tests."""
    import kabuki_jax

    return kabuki_jax.fit_drawing(image, points, head=head, texture=None)


@pytest.mark.skipif(not (PRINT / "sharaku_oniji_met37358.jpg").exists(), reason="../shared absent")
def test_no_background_grey_on_the_sharaku_face(any_head):
    from kabuki_jax.io import read_image, read_points

    image = read_image(PRINT / "sharaku_oniji_met37358.jpg")
    points = read_points(SHARAKU_POINTS)
    assert len(points.outline) >= 20
    head = any_head
    fit = _fit_sharaku(image, points, head)
    bake = functools.partial(
        bake_drawing_texture, np.asarray(fit.vertices, np.float64), head.faces, head.uvs,
        fit.pose, image, size=SIZE, mirror=head.mirror,
    )  # fmt: skip
    # The print's ground, measured independently: the right-hand strip beside the face.
    ground = np.median(image[150:300, 372:400].reshape(-1, 3), axis=0).astype(np.float64)
    flat = _face_texels(head)
    results = {}
    for name, region in [
        ("plain", None),
        ("silhouette", FaceRegion()),
        ("outline", FaceRegion(outline=points.outline)),
    ]:
        tex = bake(face_region=region).texture
        results[name] = _near(tex.reshape(-1, 3)[flat], ground, 30.0)
        _save(f"sharaku_{name}", tex)
    # The print's own face has some ground-like pixels too (the grey edges of its ink lines):
    # their share inside the drawn outline is what a bake without background would show.
    inside = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(inside, [np.rint(points.outline).astype(np.int32)], 1)
    inside = cv2.erode(inside, np.ones((5, 5), np.uint8)).astype(bool)
    ink = _near(image[inside], ground, 30.0)
    assert 0.001 < ink < 0.03
    assert results["plain"] > 4 * ink, (ink, results)  # the plain bake shows the ground
    assert results["silhouette"] < 1.5 * ink, (ink, results)
    assert results["outline"] < 1.25 * ink, (ink, results)


def test_painted_eyes_have_a_pupil_and_no_streaks(any_head):
    """The painted texels: pupil, iris ring and sclera where the angle from each ball's
    forward axis puts them, in one colour each; and what renders: seen head-on and at 45°, an
    eye pixel shows the colour of the point seen there. (Each ICT eyeball is two shells, the
    sclera with its cornea in front of the iris; while they shared their texels the last one
    painted won, and 53 % of the sclera pixels and 19 % of the iris pixels seen head-on came
    out flecked.)"""
    from kabuki_jax.texture._drawing import IRIS, IRIS_ANGLE, PUPIL, PUPIL_ANGLE, SCLERA

    head = any_head
    verts = head.vertices.astype(np.float64)
    texels = texel_surface(head.faces, head.uvs, SIZE)
    colour = _colour_of(texels.interpolate(verts, head.faces))
    pose, image = _drawing(verts, head, texels.scatter(np.rint(colour).astype(np.uint8), 0), 0.0)
    baked = bake_drawing_texture(
        verts, head.faces, head.uvs, pose, image, size=1024, eyes="painted", dilate=0
    )
    texels = texel_surface(head.faces, head.uvs, 1024)
    eye = np.asarray(head.parts["eyes"])
    on = eye[head.faces[texels.face]].all(axis=1)
    point = texels.interpolate(verts, head.faces)[on]
    colour = baked.texture.reshape(-1, 3)[texels.flat[on]].astype(np.float64)
    # The pupil's direction, independently: towards +z from the centre of the sphere through
    # each ball's vertices (by a least-squares fit of |x - c|² = r²; a whole ball's centroid, but
    # the ICT head's eyeballs are front halves).
    centres = []
    for sign in (1.0, -1.0):
        ball = verts[eye & (np.sign(verts[:, 0]) == sign)]

        def radius_error(c, ball=ball):
            d = np.linalg.norm(ball - c, axis=1)
            return d - d.mean()

        centre = scipy.optimize.least_squares(radius_error, ball.mean(axis=0)).x
        mine = np.sign(point[:, 0]) == sign
        d = point[mine] - centre
        angle = np.arccos(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1, 1))
        c = colour[mine]
        pupil, sclera = angle < PUPIL_ANGLE - 0.04, angle > IRIS_ANGLE + 0.15
        ring = (angle > PUPIL_ANGLE + 0.08) & (angle < IRIS_ANGLE - 0.08)
        assert pupil.sum() >= 1 and ring.sum() >= 5 and sclera.sum() >= 20
        assert np.abs(c[pupil] - PUPIL).max() < 12
        assert np.abs(c[sclera] - SCLERA).max() < 12
        # Along the iris ring the colour is one colour, not streaks of lid ink.
        assert np.abs(c[ring] - IRIS).max() < 12
        assert c[ring].std(axis=0).max() < 4
        centres.append(centre)
    assert not baked.coverage.ravel()[texels.flat[on]].any()

    # Rendered unshaded (ambient 1: the colour is the texture's, sampled bilinearly), away
    # from the painted edges by more than the eye texels' blur. (While the MakeHuman head's
    # eye islands were at the skin's texel density, ~1,200 texels at 1024², the pupil and
    # iris were blurred: 12 % of the pupil pixels wrong at this distance.)
    ball = verts[eye]
    lo, hi = ball.min(axis=0), ball.max(axis=0)
    for view in ("front", "three_quarter"):
        camera = view_camera(view, (lo + hi) / 2, float((hi - lo).max()), size=(400, 400))
        raster = rasterize(verts, head.faces, camera)
        drawn = render(verts, head.faces, camera, uvs=head.uvs, texture=baked.texture, ambient=1.0)
        tri = np.asarray(raster.tri_id)
        hit = np.flatnonzero(tri.ravel() >= 0)
        hit = hit[eye[head.faces[tri.ravel()[hit]]].all(axis=1)]
        corners = head.faces[tri.ravel()[hit]]
        seen = np.einsum("nk,nkc->nc", np.asarray(raster.bary).reshape(-1, 3)[hit], verts[corners])
        centre = np.where((seen[:, :1] >= 0) == (centres[0][0] >= 0), centres[0], centres[1])
        d = seen - centre
        angle = np.arccos(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1, 1))
        got = drawn.reshape(-1, 3)[hit].astype(np.float64)
        band = 0.06
        for want, where in (
            (PUPIL, angle < PUPIL_ANGLE - band),
            (IRIS, (angle > PUPIL_ANGLE + band) & (angle < IRIS_ANGLE - band)),
            (SCLERA, angle > IRIS_ANGLE + band),
        ):
            wrong = np.abs(got[where] - want).max(axis=1) > 30
            assert where.sum() >= 20 and wrong.mean() < 0.01, (
                view,
                want,
                where.sum(),
                wrong.mean(),
            )


def test_face_region_edge_is_feathered(verts, head, framed_face):
    """At the outline's edge the drawing hands over to the fill smoothly: no seam (jumps of
    the drawing's weight between neighbouring face texels) where the face leaves the polygon."""
    pose, image, polygon = framed_face
    size = 512
    on = np.zeros(size * size, bool)
    on[_face_texels(head, size)] = True
    on = on.reshape(size, size)
    pair = on[:, 1:] & on[:, :-1]

    def jumps(feather):
        region = FaceRegion(outline=polygon, feather=feather)
        w = bake_drawing_texture(
            verts, head.faces, head.uvs, pose, image, size=size, face_region=region
        ).weight
        return int((np.abs(np.diff(w, axis=1))[pair] > 0.5).sum())

    cut, feathered = jumps(0.0), jumps(8.0)
    assert cut > 50
    assert feathered < 0.3 * cut, (cut, feathered)


def test_a_hairline_outside_the_outline_is_smooth_where_the_pixels_stretch():
    """Dark hair outside the drawn outline, bounded by a straight oblique line, baked onto a
    face quad the drawing's pixels stretch over (~7 texels a pixel): the texels taken for hair
    are those on one side of a straight line parallel to the drawn one, to 0.4 px (0.29
    measured: a texel is 0.15 px), with no pixel staircase (the former 0-or-1 weight per
    pixel made a saw-tooth edge 0.94 px across, as on the far side of the Sharaku print's
    head)."""
    verts, faces, uvs, _ = _quad_mesh([_quad(np.zeros(3), 0.0)])
    pose = Pose.from_yaw_pitch_roll(0.0, t=(50.0, 50.0), scale=500.0)
    skin, ink = np.array([235, 215, 190], np.uint8), np.array([25, 25, 30], np.uint8)
    rows, cols = np.mgrid[0:100, 0:100] + 0.5
    slope, at = 0.3, 42.0  # hair above y = at + slope (x - 50), in pixel centres

    def signed(x, y):  # distance below the line, in pixels
        return (y - at - slope * (x - 50.0)) / np.hypot(1.0, slope)

    image = np.where((signed(cols, rows) < 0)[..., None], ink, skin).astype(np.uint8)
    # Away from the line (the outline's feather does not reach it), a face to take the tone.
    outline = np.array([[36.0, 48.0], [64.0, 48.0], [64.0, 64.0], [36.0, 64.0]])
    region = FaceRegion(outline=outline, background_tol=None)
    baked = bake_drawing_texture(
        verts, faces, uvs, pose, image, size=SIZE, fill="skin", face_region=region
    )
    surface, _, inner = _quad_texels(faces, uvs, 1)
    xy = np.asarray(project(pose, surface.interpolate(verts, faces)))
    d = signed(xy[:, 0], xy[:, 1])
    hair = baked.weight.ravel()[surface.flat] > 0.5
    band = inner & (np.abs(d) < 4.0)
    assert hair[band & (d < -2.5)].all() and not hair[band & (d > 2.5)].any()
    # One side of a line parallel to the drawn one: the hair's deepest texel below the line
    # and the skin's highest overlap by no more than a texel and the blur's residual ripple.
    overlap = d[band & hair].max() - d[band & ~hair].min()
    assert overlap < 0.4, overlap


# --- the bake's rules at the vertices (the editor's live view) --------------------------------


def _pixel_colours(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The drawing's colour at each (nearest) pixel of ``xy`` (n, 2)."""
    h, w = image.shape[:2]
    q = np.rint(xy).astype(int)
    return image[np.clip(q[:, 1], 0, h - 1), np.clip(q[:, 0], 0, w - 1)].astype(np.float64)


@pytest.fixture(scope="module")
def framed_sources(verts, head, framed_face):
    pose, image, polygon = framed_face
    camera = camera_from_pose(pose, (image.shape[1], image.shape[0]))
    seen = visible_vertices(verts, head.faces, camera)
    own = camera.project(verts)[0]
    region = FaceRegion(outline=polygon)
    src = drawing_sources(verts, head.faces, pose, image, seen, face_region=region)
    return seen, own, src


def test_drawing_sources_keep_the_ground_and_the_neck_off_the_skin(
    verts, head, framed_face, framed_sources
):
    """Per vertex, as the bake does per texel: no face-part vertex takes the ground, the neck
    takes the face's tone, and seen vertices well inside the drawn outline keep their pixel."""
    _, image, polygon = framed_face
    seen, own, src = framed_sources
    face = head.regions["face_part"]
    neck = head.regions["neck"] & ~face
    assert _near(_pixel_colours(image, own[face]), MAGENTA) > 0.05  # projection alone does
    assert _near(_pixel_colours(image, src[face]), MAGENTA) < 0.002
    skin = _pixel_colours(image, src[neck])
    assert neck.sum() > 100 and np.abs(skin - TONE).max() <= 2.0
    # Inside the polygon by more than its erosion (4 px) and the averaging (2 px): unchanged.
    contour = np.rint(polygon).astype(np.float32)
    depth = np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), True) for x, y in own])
    deep = face & seen & (depth > 8.0)
    assert deep.sum() > 200
    np.testing.assert_array_equal(src[deep], own[deep])


def test_drawing_sources_fill_hidden_vertices_from_the_mirror(
    verts, head, framed_face, framed_sources
):
    """Without a face region only what the drawing does not show changes: a hidden vertex
    whose mirror image is seen takes that one's pixel; the rest keep their own."""
    pose, image, _ = framed_face
    seen, own, _ = framed_sources
    src = drawing_sources(verts, head.faces, pose, image, seen)
    fill = ~seen & seen[head.mirror]
    assert fill.sum() > 500
    np.testing.assert_array_equal(src[fill], own[head.mirror[fill]])
    np.testing.assert_array_equal(src[~fill], own[~fill])


def test_drawing_sources_errors(verts, head, framed_face):
    pose, image, _ = framed_face
    seen = np.ones(len(verts), bool)
    call = functools.partial(drawing_sources, verts, head.faces, pose, image)
    with pytest.raises(ValueError, match="`seen` should be"):
        call(seen[:-1])
    with pytest.raises(ValueError, match="`seen` should be"):
        call(seen.astype(np.uint8))
    with pytest.raises(ValueError, match="`side` should be"):
        call(seen, side=4)
    with pytest.raises(ValueError, match="`face_region` should be"):
        call(seen, face_region="outline")
    with pytest.raises(ValueError, match="`mirror` should be"):
        call(seen, mirror=np.zeros(3, int))
    with pytest.raises(ValueError, match="`image` should be"):
        drawing_sources(verts, head.faces, pose, image[..., 0], seen)
