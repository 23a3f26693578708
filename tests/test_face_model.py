"""The generic head asset and FaceModel: geometry, MPEG-4 annotation, blend shapes, API."""

import dataclasses
import io

import cv2
import numpy as np
import pytest
import trimesh

from kabuki_jax.face import FDP_TABLE, FaceModel, fdp_names, load_head

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default).
pytestmark = pytest.mark.usefixtures("makehuman_default")


@pytest.fixture(scope="module")
def head() -> FaceModel:
    return load_head()


def pos(head: FaceModel, name: str) -> np.ndarray:
    return head.vertices[head.fdp[name]].astype(np.float64)


# ----------------------------------------------------------------------------------- asset


def test_load_is_cached(head):
    assert load_head() is head


def test_shapes_and_dtypes(head):
    v = len(head.vertices)
    assert head.vertices.shape == (v, 3) and head.vertices.dtype == np.float32
    assert head.faces.shape[1] == 3 and head.faces.dtype == np.int32
    assert head.uvs.shape == (v, 2) and head.uvs.dtype == np.float32
    assert head.weld.shape == (v,) and head.weld.dtype == np.int32
    assert head.mirror.shape == (v,) and head.mirror.dtype == np.int32
    assert 3000 < v < 20000
    for table in (head.parts, head.regions):
        for mask in table.values():
            assert mask.shape == (v,) and mask.dtype == bool
    for table in (head.blend_shapes, head.shape_targets):
        for delta in table.values():
            assert delta.shape == (v, 3) and delta.dtype == np.float32
    assert np.isfinite(head.vertices).all()


def test_arrays_are_read_only(head):
    with pytest.raises(ValueError, match="read-only"):
        head.vertices[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        head.regions["eyes"][0] = True
    with pytest.raises(TypeError):
        head.fdp["3.5"] = 0  # MappingProxyType
    with pytest.raises(dataclasses.FrozenInstanceError):
        head.vertices = head.vertices


def test_faces_valid_and_used(head):
    f = head.faces
    assert f.min() >= 0 and f.max() < len(head.vertices)
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()
    assert np.unique(f).size == len(head.vertices)  # no unreferenced vertex
    v = head.vertices.astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert area.min() > 1e-10


ATLAS = 1024  # texels per side of the reference texture for the UV layout checks


def _uv_islands(head: FaceModel) -> tuple[int, np.ndarray]:
    """Island of each face: components of the face graph joined through shared vertices."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = head.faces
    incidence = coo_matrix(
        (np.ones(f.size), (np.repeat(np.arange(len(f)), 3), f.ravel())),
        shape=(len(f), len(head.vertices)),
    ).tocsr()
    return connected_components(incidence @ incidence.T, directed=False)


def _island_masks(head: FaceModel, islands: np.ndarray, n: int) -> np.ndarray:
    """(n, ATLAS, ATLAS) coverage of each island, one cv2.fillPoly per UV triangle (v up)."""
    uv = head.uvs.astype(np.float64)
    px = np.stack([uv[:, 0] * ATLAS, (1.0 - uv[:, 1]) * ATLAS], axis=1) - 0.5
    tris = np.round(px[head.faces] * 16).astype(np.int32)  # 4 fractional bits
    masks = np.zeros((n, ATLAS, ATLAS), np.uint8)
    for tri, i in zip(tris, islands, strict=True):
        cv2.fillPoly(masks[i], [tri], 1, lineType=cv2.LINE_8, shift=4)
    return masks


def _uv_area(head: FaceModel) -> np.ndarray:
    """Signed UV area of each face (positive: counter-clockwise with v up)."""
    t = head.uvs.astype(np.float64)[head.faces]
    a, b = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def test_uv_islands_disjoint_and_padded(head):
    n, islands = _uv_islands(head)
    assert n >= 5  # face, ears, neck pieces, eyes, teeth, tongue
    masks = _island_masks(head, islands, n)
    assert (masks.reshape(n, -1).max(1) == 1).all()  # every island covers texels
    # No texel is covered by two islands, even after growing each island by one texel all
    # round: neighbouring islands are at least ~3 texels apart at 1024² (4 by construction,
    # less the rasteriser's rounding of edges on both sides).
    grown = np.stack([cv2.dilate(m, np.ones((3, 3), np.uint8)) for m in masks])
    assert grown.sum(0).max() == 1
    # Nothing within 3 texels of the border.
    border = np.ones((ATLAS, ATLAS), bool)
    border[3:-3, 3:-3] = False
    assert not masks.any(0)[border].any()


def test_uv_layout_fills_the_atlas(head):
    n, islands = _uv_islands(head)
    uv = head.uvs.astype(np.float64)
    area = _uv_area(head)
    # v up and no mirrored island: every UV triangle keeps the counter-clockwise winding.
    assert (area > 0).all()
    face_island = islands[np.flatnonzero((head.faces == head.fdp["9.3"]).any(1))[0]]
    in_face = np.unique(head.faces[islands == face_island])
    size = uv[in_face].max(0) - uv[in_face].min(0)
    assert size[0] * size[1] >= 0.25
    skin_face = head.parts["skin"][head.faces[:, 0]]
    per_island = np.bincount(islands[skin_face], area[skin_face], minlength=n)
    assert per_island.argmax() == face_island  # the face is the largest skin island
    # The skin covers well over twice the ~21 % it had in HM08's whole-body atlas.
    assert area[skin_face].sum() > 0.45


def test_uvs_in_unit_square_and_seams_split(head):
    assert head.uvs.min() >= 0.0 and head.uvs.max() <= 1.0
    # Seam copies share a position and a weld index but not a UV.
    order = np.argsort(head.weld, kind="stable")
    w = head.weld[order]
    same = np.flatnonzero(w[1:] == w[:-1])
    assert len(same) > 50  # the head has UV seams
    a, b = order[same], order[same + 1]
    np.testing.assert_array_equal(head.vertices[a], head.vertices[b])
    assert (np.abs(head.uvs[a] - head.uvs[b]).max(1) > 0).all()
    # Distinct welds are distinct positions.
    _, first = np.unique(head.weld, return_index=True)
    assert len(np.unique(head.vertices[first], axis=0)) == len(first)


def test_parts_partition(head):
    assert set(head.parts) == {"skin", "eyes", "teeth", "tongue"}
    stack = np.stack(list(head.parts.values()))
    np.testing.assert_array_equal(stack.sum(0), 1)
    # No triangle mixes parts.
    for mask in head.parts.values():
        inside = mask[head.faces]
        assert (inside.all(1) | ~inside.any(1)).all()


def test_outward_orientation(head):
    v = head.vertices.astype(np.float64)
    f = head.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centre = v[f].mean(1)
    # Triangles touching the nose tip face forwards; those at the top of the skull face up.
    tip = (f == head.fdp["9.3"]).any(1)
    assert (n[tip, 2] > 0).all()
    top = (f == head.fdp["11.4"]).any(1)
    assert (n[top, 1] > 0).all()
    # On the skin, normals point away from the head centre almost everywhere.
    skin = head.parts["skin"][f].all(1)
    outward = np.einsum("ij,ij->i", n[skin], centre[skin]) > 0
    assert outward.mean() > 0.8


def test_frame_and_size(head):
    v = head.vertices[head.parts["skin"]]
    height = pos(head, "11.4")[1] - pos(head, "2.1")[1]
    assert 0.20 < height < 0.26  # vertex to menton of an adult, metres
    width = v[:, 0].max() - v[:, 0].min()
    assert 0.14 < width < 0.20
    # Origin between the ears at eye height: the pupils are at y = 0, the ears at z ≈ 0.
    assert abs(pos(head, "3.5")[1]) < 0.002
    assert abs(0.5 * (pos(head, "10.7")[2] + pos(head, "10.9")[2])) < 1e-6
    assert pos(head, "9.3")[2] > 0.08 and pos(head, "11.6")[2] < -0.08


# ---------------------------------------------------------------------------------- mirror


def test_mirror_is_involution_and_geometric(head):
    m = head.mirror
    np.testing.assert_array_equal(m[m], np.arange(len(m)))
    v = head.vertices
    np.testing.assert_allclose(v[m, 0], -v[:, 0], atol=1e-7)
    np.testing.assert_allclose(v[m, 1:], v[:, 1:], atol=1e-7)
    # Mirrors respect parts and the UV split: copies of one position go to copies of one.
    for mask in head.parts.values():
        np.testing.assert_array_equal(mask[m], mask)
    pairs = np.unique(np.stack([head.weld, head.weld[m]], 1), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs)


def test_regions_are_symmetric(head):
    for name, mask in head.regions.items():
        np.testing.assert_array_equal(mask[head.mirror], mask, err_msg=name)


# -------------------------------------------------------------------------------- the FDPs


def test_every_fdp_with_a_surface_is_mapped(head):
    expected = tuple(n for n in fdp_names() if n != "7.1")
    assert head.fdp_names == expected
    for name, index in head.fdp.items():
        part = "skin"
        if name in ("3.5", "3.6"):
            part = "eyes"
        elif name in ("9.8", "9.9", "9.10", "9.11"):
            part = "teeth"
        elif FDP_TABLE[name].group == 6:
            part = "tongue"
        assert head.parts[part][index], name


def test_mirror_pairs_exact(head):
    pairs = head.mirror_pairs
    assert len(pairs) == sum(1 for i in FDP_TABLE.values() if i.side == "left")
    for left, right in pairs:
        assert FDP_TABLE[left].mirror == right
        assert head.fdp[right] == head.mirror[head.fdp[left]]
        assert pos(head, left)[0] > 0 > pos(head, right)[0]
        np.testing.assert_array_equal(pos(head, right), pos(head, left) * [-1, 1, 1])


def test_plane_points_on_symmetry_plane(head):
    for name, info in FDP_TABLE.items():
        if info.plane and name in head.fdp:
            assert pos(head, name)[0] == 0.0, name


def test_nose_tip_is_frontmost(head):
    v = head.vertices[head.parts["skin"]]
    assert pos(head, "9.3")[2] == pytest.approx(v[:, 2].max())
    assert pos(head, "9.3")[1] > pos(head, "9.15")[1] > pos(head, "8.1")[1]


def test_chin(head):
    v, skin = head.vertices, head.parts["skin"]
    chin = skin & (np.abs(v[:, 0]) < 0.005) & (v[:, 2] > pos(head, "2.10")[2] - 0.015)
    assert pos(head, "2.1")[1] == pytest.approx(v[chin, 1].min())
    assert pos(head, "2.1")[1] < pos(head, "2.10")[1] < pos(head, "8.2")[1]
    assert pos(head, "2.10")[2] > pos(head, "2.1")[2]
    assert 0 < pos(head, "2.11")[0] < pos(head, "2.13")[0]
    assert pos(head, "2.13")[2] < pos(head, "2.11")[2]
    assert pos(head, "2.1")[1] < pos(head, "2.13")[1] < pos(head, "8.3")[1]


def test_eyes(head):
    for side, (outer, inner, pupil, up, lo, up_out, lo_out) in {
        1: ("3.7", "3.11", "3.5", "3.1", "3.3", "3.13", "3.9"),
        -1: ("3.12", "3.8", "3.6", "3.2", "3.4", "3.14", "3.10"),
    }.items():
        x = {n: side * pos(head, n)[0] for n in (outer, inner, pupil, up, lo)}
        assert x[outer] > x[pupil] > x[inner] > 0
        assert pos(head, up_out)[1] > pos(head, up)[1] > pos(head, pupil)[1]
        assert pos(head, lo_out)[1] < pos(head, lo)[1] < pos(head, pupil)[1]
        assert abs(pos(head, up)[0] - pos(head, pupil)[0]) < 0.004
    assert (
        pos(head, "3.7")[0] > pos(head, "3.11")[0] > 0 > pos(head, "3.8")[0] > pos(head, "3.12")[0]
    )
    # The pupil is the front of the eyeball, in front of the lid corners.
    eye = head.parts["eyes"] & (head.vertices[:, 0] > 0)
    assert pos(head, "3.5")[2] == pytest.approx(head.vertices[eye, 2].max())


def test_brows_above_eyes(head):
    for brow in ("4.1", "4.3", "4.5"):
        assert pos(head, brow)[1] > pos(head, "3.1")[1] + 0.005
    assert pos(head, "4.5")[0] > pos(head, "4.3")[0] > pos(head, "4.1")[0] > 0
    assert pos(head, "4.3")[1] >= max(pos(head, "4.1")[1], pos(head, "4.5")[1])
    assert pos(head, "11.1")[1] > pos(head, "4.3")[1] + 0.03


def test_mouth(head):
    p = lambda n: pos(head, n)
    assert p("8.1")[1] > p("2.2")[1] > p("2.3")[1] > p("8.2")[1]
    assert p("8.1")[2] > p("2.2")[2]  # the outer contour is in front of the inner one
    # The corners are the lips' lateral ends: wider than every other lip point, roughly below
    # the eyes (between the inner eye corner and just beyond the pupil) ...
    for other in ("8.5", "8.7", "8.10", "2.6", "2.8"):
        assert p("8.3")[0] > p(other)[0]
    assert p("3.11")[0] < p("8.3")[0] < p("3.5")[0] + 0.005
    # ... and where the opening ends: opening the jaw drops the lower lip, not the corner.
    drop = lambda n: -head.blend_shapes["jawOpen"][head.fdp[n], 1]
    assert drop("2.4") < 0.5 * drop("2.3") and drop("8.3") < 0.5 * drop("8.2")
    assert abs(p("8.3")[0] - p("2.4")[0]) < 0.003 and abs(p("8.3")[1] - p("2.4")[1]) < 0.003
    assert 0 < p("8.5")[0] < p("8.3")[0] and 0 < p("8.7")[0] < p("8.3")[0]
    assert 0 < p("2.6")[0] < p("2.4")[0] and 0 < p("2.8")[0] < p("2.4")[0]
    # Cupid's bow: its peaks are higher than its midline dip.
    assert p("8.10")[1] > p("8.1")[1] and 0 < p("8.10")[0] < p("8.3")[0]


def test_nose(head):
    p = lambda n: pos(head, n)
    assert p("9.1")[0] > p("9.13")[0] > 0 and p("9.1")[0] > p("9.7")[0] > 0
    assert p("9.5")[1] < p("9.1")[1] < p("9.3")[1] + 0.005
    assert p("3.5")[1] > p("9.7")[1] > p("9.12")[1] > p("9.3")[1]
    assert abs(p("9.13")[1] - p("9.12")[1]) < 0.003
    # The nose wings are narrower than the eye corners' span and the mouth.
    assert p("9.1")[0] < p("3.11")[0] + 0.005 and p("9.1")[0] < p("8.3")[0]


def test_cheeks_ears_skull(head):
    p = lambda n: pos(head, n)
    assert p("5.1")[0] > p("9.1")[0] and p("5.3")[0] > p("9.1")[0]
    assert p("3.3")[1] > p("5.3")[1] > p("5.1")[1] > p("8.3")[1] - 0.01
    for ear in ("10.1", "10.3", "10.5", "10.7", "10.9"):
        assert p(ear)[0] > p("3.7")[0] + 0.02, ear
        assert head.regions["ears"][head.fdp[ear]], ear
    assert p("10.1")[1] > p("10.9")[1] > p("10.7")[1] >= p("10.5")[1]
    assert p("10.3")[2] < min(p("10.9")[2], p("10.7")[2])
    skin = head.vertices[head.parts["skin"]]
    assert p("11.4")[1] == pytest.approx(skin[:, 1].max())
    assert head.fdp["11.5"] == head.fdp["11.4"]
    skull = skin[skin[:, 1] > p("10.5")[1]]
    assert p("11.6")[2] == pytest.approx(skull[:, 2].min())
    assert p("11.3")[0] > p("4.3")[0] and p("11.3")[1] > p("4.3")[1]


def test_teeth_and_tongue(head):
    p = lambda n: pos(head, n)
    assert p("9.8")[1] > p("9.9")[1]
    assert p("9.10")[0] > 0.005
    tongue = head.vertices[head.parts["tongue"]]
    assert p("6.1")[2] > tongue[:, 2].max() - 0.0005
    assert p("6.3")[0] == pytest.approx(tongue[:, 0].max())
    assert p("6.1")[2] > p("6.2")[2]
    # Teeth and tongue sit behind the lips.
    assert p("9.8")[2] < p("8.1")[2] and p("6.1")[2] < p("9.9")[2] + 0.005


# ----------------------------------------------------------------------- regions and FAPU


def test_regions(head):
    names = ("ears", "eyes", "mouth", "nose", "brows", "forehead", "cheeks", "jaw", "scalp", "neck")
    assert set(head.regions) == {*names, "face_part"}
    stack = np.stack([head.regions[n] for n in names])
    np.testing.assert_array_equal(stack.sum(0), 1)  # a partition
    for name in names:
        assert head.regions[name].sum() > 20, name
    member = lambda region, fdp: head.regions[region][head.fdp[fdp]]
    for region, points in {
        "eyes": ("3.5", "3.6", "3.1", "3.12"),
        "mouth": ("8.3", "2.2", "8.1", "9.8", "6.1"),
        "nose": ("9.3", "9.1", "9.12"),
        "brows": ("4.1", "4.3", "4.6"),
        "forehead": ("11.1",),
        "cheeks": ("5.1", "5.4"),
        "jaw": ("2.1", "2.10", "2.13"),
        "ears": ("10.1", "10.6"),
        "scalp": ("11.4", "11.6"),
    }.items():
        for point in points:
            assert member(region, point), (region, point)
    face = head.regions["face_part"]
    for point in ("9.3", "8.1", "5.1", "3.1", "4.3", "11.1", "2.10", "2.13"):
        assert face[head.fdp[point]], point
    for point in ("3.5", "11.4", "11.6", "10.1", "9.8", "6.1"):
        assert not face[head.fdp[point]], point
    assert not (face & head.parts["eyes"]).any()
    assert not (face & (head.parts["teeth"] | head.parts["tongue"])).any()
    v = head.vertices[face]
    assert v[:, 2].min() > -0.01  # the front only


def test_fapu(head):
    p = lambda n: pos(head, n)
    f = head.fapu
    assert set(f) == {"ES0", "IRISD0", "ENS0", "MNS0", "MW0", "AU"}
    assert f["ES0"] == pytest.approx(p("3.5")[0] - p("3.6")[0], rel=1e-6)
    assert f["IRISD0"] == pytest.approx(np.linalg.norm(p("3.1") - p("3.3")), rel=1e-6)
    assert f["ENS0"] == pytest.approx(p("3.5")[1] - p("9.15")[1], rel=1e-6)
    assert f["MNS0"] == pytest.approx(p("9.15")[1] - p("2.2")[1], rel=1e-6)
    assert f["MW0"] == pytest.approx(p("8.3")[0] - p("8.4")[0], rel=1e-6)
    assert f["AU"] == 1e-5
    # Adult ranges, metres.
    assert 0.054 < f["ES0"] < 0.075
    assert 0.005 < f["IRISD0"] < 0.014
    assert 0.03 < f["ENS0"] < 0.065
    assert 0.012 < f["MNS0"] < 0.03
    assert 0.04 < f["MW0"] < 0.065
    assert head.fapu_units["ES0"] == pytest.approx(f["ES0"] / 1024)
    assert head.fapu_units["AU"] == 1e-5


# ------------------------------------------------------------------------- blend shapes


def test_blend_shapes_are_the_arkit_set(head):
    assert len(head.blend_shapes) == 52
    for name in ("jawOpen", "eyeBlinkLeft", "mouthSmileRight", "tongueOut", "browInnerUp"):
        assert name in head.blend_shapes
    assert 20 <= len(head.shape_targets) <= 60


def test_blend_shapes_move_the_right_places(head):
    d = lambda shape, point: head.blend_shapes[shape][head.fdp[point]].astype(np.float64)
    assert d("jawOpen", "2.1")[1] < -0.01
    assert abs(d("jawOpen", "11.4")).max() < 1e-4
    assert d("jawOpen", "9.9")[1] < -0.01  # the lower teeth ride with the jaw
    assert d("eyeBlinkLeft", "3.1")[1] < -0.003
    right_face = head.regions["face_part"] & (head.vertices[:, 0] < -0.01)
    assert np.abs(head.blend_shapes["eyeBlinkLeft"][right_face]).max() < 1e-4
    closed = head.morph(blend_weights={"eyeBlinkLeft": 1.0})
    gap = lambda v: v[head.fdp["3.1"], 1] - v[head.fdp["3.3"], 1]
    assert gap(closed) < 0.3 * gap(head.vertices)
    assert d("mouthSmileLeft", "8.3")[1] > 0.002 and d("mouthSmileLeft", "8.3")[0] > 0
    assert d("browInnerUp", "4.1")[1] > 0.002
    assert d("tongueOut", "6.1")[2] > 0.01
    assert d("eyeLookUpLeft", "3.5")[1] > 0.001


def test_left_right_blend_shapes_mirror(head):
    # The right shape is the left one seen in a mirror (the sources differ by at most 1.1 mm
    # at a couple of vertices; on average they agree to the float16 storage precision).
    m = head.mirror
    for left, right in (("eyeBlinkLeft", "eyeBlinkRight"), ("mouthSmileLeft", "mouthSmileRight")):
        a = head.blend_shapes[left]
        b = head.blend_shapes[right]
        np.testing.assert_allclose(b[m] * [-1, 1, 1], a, atol=1.5e-3)
        assert np.abs(b[m] * [-1, 1, 1] - a).mean() < 2e-5


def test_shape_targets_act(head):
    t = head.shape_targets
    wide = head.morph(shape_weights={"nose-scale-horiz-incr": 1.0})
    i = head.fdp["9.1"]
    assert wide[i, 0] > head.vertices[i, 0] + 0.001
    up = head.morph(shape_weights={"eyebrows-trans-up": 1.0})
    assert up[head.fdp["4.3"], 1] > head.vertices[head.fdp["4.3"], 1]
    assert "l-ear-scale-incr" in t and "r-ear-scale-incr" in t


# --------------------------------------------------------------------------------- API


def test_morph_is_linear(head):
    w = {"jawOpen": 0.5, "mouthSmileLeft": -0.25}
    s = {"head-oval": 0.7}
    expected = (
        head.vertices.astype(np.float64)
        + 0.5 * head.blend_shapes["jawOpen"]
        - 0.25 * head.blend_shapes["mouthSmileLeft"]
        + 0.7 * head.shape_targets["head-oval"]
    )
    got = head.morph(shape_weights=s, blend_weights=w)
    assert got.dtype == np.float32 and got.flags.writeable
    np.testing.assert_allclose(got, expected, atol=1e-6)
    np.testing.assert_array_equal(head.morph(), head.vertices)


def test_morph_errors(head):
    with pytest.raises(ValueError, match="blend_weights: unknown name 'smile'"):
        head.morph(blend_weights={"smile": 1.0})
    with pytest.raises(ValueError, match="shape_weights: unknown name 'jawOpen'"):
        head.morph(shape_weights={"jawOpen": 1.0})
    with pytest.raises(ValueError, match=r"blend_weights\['jawOpen'\] must be finite"):
        head.morph(blend_weights={"jawOpen": float("nan")})
    with pytest.raises(ValueError, match=r"blend_weights\['jawOpen'\] must be a number"):
        head.morph(blend_weights={"jawOpen": "lots"})
    with pytest.raises(ValueError, match="shape_weights must be a mapping"):
        head.morph(shape_weights=[("head-oval", 1.0)])


def test_fdp_positions(head):
    all_points = head.fdp_positions()
    assert all_points.shape == (len(head.fdp_names), 3)
    np.testing.assert_array_equal(
        all_points[head.fdp_names.index("9.3")], head.vertices[head.fdp["9.3"]]
    )
    opened = head.morph(blend_weights={"jawOpen": 1.0})
    got = head.fdp_positions(["2.1", "11.4"], vertices=opened)
    np.testing.assert_array_equal(got, opened[[head.fdp["2.1"], head.fdp["11.4"]]])
    v64 = head.vertices.astype(np.float64)
    assert head.fdp_positions(["9.3"], vertices=v64).dtype == np.float64


def test_fdp_positions_errors(head):
    with pytest.raises(ValueError, match="names: unknown feature point 'nose'"):
        head.fdp_positions(["nose"])
    with pytest.raises(ValueError, match=r"7\.1.*no vertex"):
        head.fdp_positions(["7.1"])
    with pytest.raises(ValueError, match="names must be a sequence"):
        head.fdp_positions("9.3")
    with pytest.raises(ValueError, match="names: feature point names must be strings"):
        head.fdp_positions([3])
    with pytest.raises(ValueError, match=r"vertices must have shape \(\d+, 3\)"):
        head.fdp_positions(vertices=head.vertices[:10])


def test_with_feature_points(head):
    extra = head.with_feature_points({"earring": head.fdp["10.5"], "mole": np.int64(7)})
    assert extra is not head and "earring" not in head.fdp
    assert extra.fdp_names[-2:] == ("earring", "mole")
    assert extra.fdp_names[:-2] == head.fdp_names
    assert extra.fdp["mole"] == 7
    np.testing.assert_array_equal(extra.fdp_positions(["earring"])[0], pos(head, "10.5"))
    np.testing.assert_array_equal(extra.vertices, head.vertices)
    moved = extra.with_feature_points({"9.3": 5, "mole": 8}, override=True)
    assert moved.fdp["9.3"] == 5 and moved.fdp["mole"] == 8
    assert moved.fdp_names == extra.fdp_names  # overrides keep their place
    assert head.fdp["9.3"] != 5


def test_with_feature_points_errors(head):
    n = len(head.vertices)
    with pytest.raises(ValueError, match=r"points: \['9.3'\] already name feature points"):
        head.with_feature_points({"9.3": 0})
    with pytest.raises(ValueError, match=rf"points\['p'\] = {n} is not a vertex index"):
        head.with_feature_points({"p": n})
    with pytest.raises(ValueError, match=r"points\['p'\] = -1 is not a vertex index"):
        head.with_feature_points({"p": -1})
    with pytest.raises(ValueError, match=r"points\['p'\] must be an integer"):
        head.with_feature_points({"p": 1.5})
    with pytest.raises(ValueError, match=r"points\['p'\] must be an integer"):
        head.with_feature_points({"p": True})
    with pytest.raises(ValueError, match="non-empty strings"):
        head.with_feature_points({"": 1})
    with pytest.raises(ValueError, match="points must be a mapping"):
        head.with_feature_points([("p", 1)])


def test_constructor_validates(head):
    with pytest.raises(ValueError, match=r"uvs must have shape"):
        dataclasses.replace(head, uvs=head.uvs[:10])
    with pytest.raises(ValueError, match=r"uvs must lie in \[0, 1\].* 0.00\d+ to 1\.49"):
        dataclasses.replace(head, uvs=head.uvs + np.array([0.5, 0.0], np.float32))
    with pytest.raises(ValueError, match=r"uvs must lie in \[0, 1\]"):
        dataclasses.replace(head, uvs=np.where(head.uvs > 0.5, np.nan, head.uvs))
    with pytest.raises(ValueError, match=r"vertices must have shape \(V, 3\)"):
        dataclasses.replace(head, vertices=head.vertices[:, :2])
    with pytest.raises(ValueError, match="faces must index"):
        dataclasses.replace(head, faces=head.faces + len(head.vertices))
    with pytest.raises(ValueError, match=r"regions\['eyes'\] must have shape"):
        dataclasses.replace(head, regions={"eyes": np.zeros(3, bool)})
    with pytest.raises(ValueError, match=r"fdp\['3.5'\] = -2"):
        dataclasses.replace(head, fdp={"3.5": -2})


def test_to_trimesh_round_trip(head):
    mesh = head.to_trimesh()
    np.testing.assert_array_equal(mesh.vertices, head.vertices)
    np.testing.assert_array_equal(mesh.faces, head.faces)
    np.testing.assert_allclose(mesh.visual.uv, head.uvs)
    opened = head.morph(blend_weights={"jawOpen": 1.0})
    np.testing.assert_allclose(head.to_trimesh(opened).vertices, opened)


def test_to_trimesh_textured_glb(head):
    tex = np.zeros((16, 32, 3), np.uint8)
    tex[:8] = 255  # top half (v > 0.5) white
    mesh = head.to_trimesh(texture=tex)
    assert mesh.visual.material.image.size == (32, 16)
    data = mesh.export(file_type="glb")
    back = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    assert len(back.vertices) == len(head.vertices) and len(back.faces) == len(head.faces)
    np.testing.assert_allclose(np.sort(back.visual.uv[:, 1]), np.sort(head.uvs[:, 1]), atol=1e-6)
    colours = back.visual.to_color().vertex_colors[:, 0].astype(int)
    upper = back.visual.uv[:, 1] > 0.55
    lower = back.visual.uv[:, 1] < 0.45
    assert colours[upper].mean() > 200 and colours[lower].mean() < 50


def test_to_trimesh_errors(head):
    with pytest.raises(ValueError, match="texture must be an HxWx3"):
        head.to_trimesh(texture=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="texture must be an HxWx3"):
        head.to_trimesh(texture=np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="vertices must have shape"):
        head.to_trimesh(np.zeros((3, 3)))
