"""kabuki_jax.animate: the rig, FAP semantics, geometry, sequences, GLB/GIF and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.optimize

from kabuki_jax.animate import (
    FAP_TABLE,
    N_FAPS,
    FapSequence,
    WeightSequence,
    animate,
    build_rig,
    mie_sequence,
)
from kabuki_jax.animate._animate import pose_vertices
from kabuki_jax.face import load_head

FLIP = np.array([-1.0, 1.0, 1.0])
MOVE_FAPS = [f.number for f in FAP_TABLE.values() if f.kind == "move"]


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def rig(head):
    """The rig of the generic head itself: a symmetric face."""
    return build_rig(head, head.vertices)


@pytest.fixture(scope="module", params=["makehuman", "ict"])
def head_rig(request):
    """Either bundled head and the rig of the head itself, for the FAP semantics both keep."""
    head = load_head(request.param)
    return head, build_rig(head, head.vertices)


def faps(**values) -> np.ndarray:
    """One frame of FAP values, by number: faps(f3=300, f19=100)."""
    v = np.zeros((1, N_FAPS))
    for key, value in values.items():
        v[0, int(key[1:]) - 1] = value
    return v


def frame(rig, values) -> np.ndarray:
    return animate(rig, FapSequence(values)).vertices[0].astype(np.float64)


# ------------------------------------------------------------------------------- neutral


def test_zero_faps_give_exactly_the_neutral_face(rig):
    anim = animate(rig, FapSequence(np.zeros((3, N_FAPS))))
    assert anim.vertices.shape == (3, *rig.vertices.shape)
    assert np.array_equal(anim.vertices, np.broadcast_to(rig.vertices, anim.vertices.shape))


def test_zero_weights_give_exactly_the_neutral_face(rig):
    seq = WeightSequence(("jawOpen", "EyeBlinkLeft"), np.zeros((2, 2)))
    assert np.array_equal(animate(rig, seq).vertices[1], rig.vertices)


def test_the_mie_starts_neutral_and_moves(rig):
    anim = animate(rig, mie_sequence())
    assert anim.n_frames == 75 and anim.fps == 25.0
    assert np.array_equal(anim.vertices[0], rig.vertices)
    assert np.abs(anim.vertices[40] - rig.vertices).max() > 0.01


# ------------------------------------------------------------------------- FAP semantics

# A FAP alone moves its feature point along its axis by value × FAPU, to 0.5 % of the motion
# (the correctives interpolate the point exactly; the rest is float32 storage of the targets).
REL_TOL = 5e-3


@pytest.mark.parametrize("number", MOVE_FAPS)
@pytest.mark.parametrize("value", [150.0, -150.0])
def test_each_fap_moves_its_point_by_its_value_in_fapu(head_rig, number, value):
    head, rig = head_rig
    info = FAP_TABLE[number]
    if info.fdp not in head.fdp:  # the ICT head has no tongue (FDPs 6.1, 6.2)
        assert number not in rig.gains
        assert np.array_equal(frame(rig, faps(**{f"f{number}": value})), rig.vertices)
        return
    moved = frame(rig, faps(**{f"f{number}": value}))
    i = head.fdp[info.fdp]
    delta = moved[i] - rig.vertices[i]
    along = info.sign * delta[info.axis_index]
    expected = value * rig.fap_unit(number)
    assert np.sign(along) == np.sign(value)
    assert along == pytest.approx(expected, rel=REL_TOL)


@pytest.fixture(scope="module")
def big(head):
    """The rig of the generic head scaled 1.3× (every FAPU 1.3×)."""
    return build_rig(head, head.vertices * 1.3)


def test_fapu_of_the_fitted_face_sets_the_amount(rig, big, head):
    """On a face 1.3× the size, the same FAP value moves the point 1.3× as far."""
    i = head.fdp["2.1"]
    d_big = frame(big, faps(f3=400))[i] - big.vertices[i]
    d_small = frame(rig, faps(f3=400))[i] - rig.vertices[i]
    assert d_big[1] == pytest.approx(1.3 * d_small[1], rel=1e-3)


def test_head_and_eye_rotation_faps_turn_the_right_way(rig, head):
    nose, top = head.fdp["9.3"], head.fdp["11.4"]
    yaw = frame(rig, faps(f49=20000))  # 0.2 rad towards the subject's left
    assert yaw[nose, 0] > rig.vertices[nose, 0] + 0.01
    pitch = frame(rig, faps(f48=20000))  # nod down
    assert pitch[nose, 1] < rig.vertices[nose, 1] - 0.005
    roll = frame(rig, faps(f50=20000))  # tilt to the subject's right
    assert roll[top, 0] < rig.vertices[top, 0] - 0.01
    # the angle itself: the nose tip turns about the pivot by exactly 0.2 rad
    a = rig.vertices[nose] - rig.pivot
    b = yaw[nose] - rig.pivot
    angle = np.arctan2(b[0], b[2]) - np.arctan2(a[0], a[2])
    assert angle == pytest.approx(0.2, rel=1e-5)
    # the left eyeball turns left about its centre by 0.3 rad; the right one stays
    eyes = frame(rig, faps(f23=30000))
    c = rig.eye_centres[0]
    p0, p1 = rig.vertices[head.fdp["3.5"]] - c, eyes[head.fdp["3.5"]] - c
    turn = np.arctan2(p1[0], p1[2]) - np.arctan2(p0[0], p0[2])
    assert turn == pytest.approx(0.3, rel=1e-5)
    assert np.allclose(eyes[head.fdp["3.6"]], rig.vertices[head.fdp["3.6"]])


@pytest.mark.parametrize("number", [31, 33, 6, 19])
def test_a_one_sided_fap_leaves_the_other_side_in_place(head_rig, number):
    """FAP 31 (left inner brow) on a head whose brow-raise shape is two-sided (MakeHuman), or
    whose left shape lifts the right brow too (ICT): the right inner brow (FAP 32's point)
    stays where it is."""
    head, rig = head_rig
    info = FAP_TABLE[number]
    partner = next(
        f
        for f in FAP_TABLE.values()
        if f.fdp != info.fdp and f.name == info.name.replace("_l", "_r")
    )
    moved = frame(rig, faps(**{f"f{number}": 120}))
    j = head.fdp[partner.fdp]
    assert abs(moved[j, partner.axis_index] - rig.vertices[j, partner.axis_index]) < 1e-6


def test_zero_fap_points_ride_on_the_jaw(rig, head):
    """FAP 3 alone carries the lower lip down with the jaw (its FAPs 5, 52 are zero)."""
    moved = frame(rig, faps(f3=600))
    for name in ("2.3", "8.2"):
        assert moved[head.fdp[name], 1] < rig.vertices[head.fdp[name], 1] - 0.003


# ------------------------------------------------------------------------------ symmetry


def mirrored(head, v):
    return v[np.asarray(head.mirror)] * FLIP


SYMMETRIC = [
    dict(f3=500, f12=200, f13=200, f59=200, f60=200),
    dict(f19=400, f20=400, f21=150, f22=150),
    dict(f31=90, f32=90, f35=120, f36=120, f37=50, f38=50),
    dict(f61=80, f62=80, f41=100, f42=100, f39=60, f40=60),
    dict(f23=-25000, f24=25000, f25=8000, f26=8000, f48=9000),  # crossed eyes, nod
]


def test_symmetric_faps_on_a_symmetric_face_give_a_symmetric_result(rig, head):
    base = np.abs(mirrored(head, rig.vertices) - rig.vertices).max()
    assert base < 1e-6  # the generic head is symmetric
    seq = FapSequence(np.concatenate([faps(**s) for s in SYMMETRIC]))
    for v in animate(rig, seq).vertices.astype(np.float64):
        assert np.abs(mirrored(head, v) - v).max() < 2e-6


def test_the_mie_is_symmetric_without_its_head_turn(rig, head):
    values = mie_sequence().values.copy()
    values[:, [48, 49]] = 0.0  # head yaw and roll are the only asymmetric FAPs
    v = animate(rig, FapSequence(values)).vertices[40].astype(np.float64)
    assert np.abs(mirrored(head, v) - v).max() < 2e-6


# ------------------------------------------------------------------------------ geometry


def _segments_cross_triangles(p, q, tri) -> bool:
    """Does any segment p_i–q_i cross any triangle?"""
    return bool((_crossings(p, q, tri) > 0).any())


def _lips(head):
    """Faces of the upper and of the lower lip: the mouth skin that jawOpen leaves in place,
    and the part it carries down."""
    drop = -np.asarray(head.blend_shapes["jawOpen"])[:, 1]
    mouth = np.asarray(head.regions["mouth"]) & np.asarray(head.parts["skin"])
    f = np.asarray(head.faces)
    in_mouth = mouth[f].all(1)
    upper = in_mouth & (drop[f] < 0.1 * drop.max()).all(1)
    lower = in_mouth & (drop[f] > 0.3 * drop.max()).all(1)
    return f[upper], f[lower]


@pytest.mark.parametrize(
    "values",
    [dict(f3=900), dict(f3=900, f5=-150, f4=-80), dict(f3=300, f5=200, f4=150), "mie"],
    ids=["jaw", "jaw_lips_apart", "lips_towards_each_other", "mie"],
)
def test_the_mouth_opens_without_the_lips_passing_through_each_other(rig, head, values):
    if values == "mie":
        v = animate(rig, mie_sequence()).vertices[40].astype(np.float64)
    else:
        v = frame(rig, faps(**values))
    up, lo = _lips(head)
    y = {n: v[head.fdp[n], 1] for n in ("8.1", "2.2", "2.3", "8.2")}
    assert y["8.1"] > y["2.2"] > y["2.3"] > y["8.2"]
    # No edge of one lip crosses a triangle of the other.
    for a, b in ((up, lo), (lo, up)):
        edges = np.concatenate([a[:, [0, 1]], a[:, [1, 2]], a[:, [2, 0]]])
        assert not _segments_cross_triangles(v[edges[:, 0]], v[edges[:, 1]], v[b])


def _ray_hits(p, q, tri) -> tuple[np.ndarray, np.ndarray]:
    """(n, m) whether the line p_i + t (q_i − p_i), t > 0, meets triangle j, and its t there
    (Möller–Trumbore, as in the test of the lips; independent of the library's own ray code)."""
    d = (q - p)[:, None, :]
    e1 = (tri[:, 1] - tri[:, 0])[None]
    e2 = (tri[:, 2] - tri[:, 0])[None]
    h = np.cross(d, e2)
    a = np.einsum("ijk,ijk->ij", e1, h)
    ok = np.abs(a) > 1e-18
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = p[:, None, :] - tri[None, :, 0]
    u = f * np.einsum("ijk,ijk->ij", s, h)
    qv = np.cross(s, e1)
    v = f * np.einsum("ijk,ijk->ij", d, qv)
    t = f * np.einsum("ijk,ijk->ij", e2, qv)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0), t


def _crossings(p, q, tri) -> np.ndarray:
    """How many triangles each segment p_i–q_i crosses."""
    hit, t = _ray_hits(p, q, tri)
    return (hit & (t < 1)).sum(1)


def _reach(c, q, tri) -> np.ndarray:
    """For rays from ``c`` through each q_i: the largest t > 0 at which c + t (q_i − c) meets a
    triangle, 0 where none."""
    hit, t = _ray_hits(np.broadcast_to(c, q.shape), q, tri)
    return np.where(hit, t, 0.0).max(axis=1)


def _ball_centre(points: np.ndarray) -> np.ndarray:
    """The centre of the sphere that best fits an eyeball's vertices (a whole ball's
    centroid; the ICT head's balls are front halves)."""

    def radius_error(c):
        d = np.linalg.norm(points - c, axis=1)
        return d - d.mean()

    return scipy.optimize.least_squares(radius_error, points.mean(axis=0)).x


def _inside_eyeballs(rig, head, v) -> tuple[np.ndarray, np.ndarray]:
    """(V,) bool twice: the skin vertices near an eyeball that lie inside it by more than
    0.1 mm (the ball's surface, along the ray from its centre through the vertex, lies farther
    out than the vertex), and those over it at all (the ray meets the ball; a front half, as
    the ICT head's balls are, covers nothing behind it)."""
    f = np.asarray(head.faces)
    out = np.zeros(len(v), bool)
    over = np.zeros(len(v), bool)
    skin = np.asarray(head.parts["skin"])
    for side in (0, 1):
        eye = rig.eye_label == side
        tri = v[f[eye[f].all(1)]]
        c = _ball_centre(v[eye])
        r = np.linalg.norm(v - c, axis=1)
        near = np.flatnonzero(skin & (r < 1.5 * rig.eye_radii[side]))
        reach = _reach(c, v[near], tri) * r[near]
        out[near] = reach > r[near] + 1e-4
        over[near] = reach > 0
    return out, over


@pytest.mark.parametrize("top,bottom", [(512, 512), (800, 224), (1100, 0)])
def test_the_eyelids_close_without_going_through_the_eyeball(head_rig, top, bottom):
    head, rig = head_rig
    rest, over = _inside_eyeballs(rig, head, rig.vertices.astype(np.float64))
    assert (over & ~rest).sum() > 50  # the lids in front of the balls
    v = frame(rig, faps(f19=top, f20=top, f21=bottom, f22=bottom))
    for upper, lower in (("3.1", "3.3"), ("3.2", "3.4")):
        gap = v[head.fdp[upper], 1] - v[head.fdp[lower], 1]
        assert gap < 0.05 * rig.fapu["IRISD0"]  # closed: the lid points meet
    # No skin over a ball went into it. (Behind the rim of a front half, as on the ICT head,
    # "inside" is not defined: a lining vertex there at rest is not counted.)
    assert not (_inside_eyeballs(rig, head, v)[0] & over & ~rest).any()


def test_blink_weights_keep_the_lids_off_the_eyeballs(head_rig):
    head, rig = head_rig
    rest = _inside_eyeballs(rig, head, rig.vertices.astype(np.float64))[0]
    seq = WeightSequence(("eyeBlinkLeft", "eyeBlinkRight"), np.array([[1.0, 1.0]]))
    anim = animate(rig, seq)
    raw = pose_vertices(
        rig, anim.weights, anim.eye_rotation, anim.eye_offset, anim.head_rotation, collide=False
    )
    assert (_inside_eyeballs(rig, head, raw[0].astype(np.float64))[0] & ~rest).any()
    assert not (_inside_eyeballs(rig, head, anim.vertices[0].astype(np.float64))[0] & ~rest).any()


# ------------------------------------------------------------------------------ transfer


def test_transfer_onto_the_generic_head_keeps_the_symmetrised_shapes(rig, head):
    k = rig.blend_index("jawOpen")
    own = np.asarray(head.blend_shapes["jawOpen"], np.float64)
    sym = 0.5 * (own + mirrored(head, own))
    assert np.abs(rig.targets[k] - sym).max() < 1e-6


def test_transfer_scales_with_the_face(rig, big):
    """On a face scaled 1.3×, every FAPU is 1.3× and so is every transferred delta."""
    for name in ("mouthSmileLeft", "eyeBlinkRight", "jawOpen"):
        k = rig.blend_index(name)
        assert np.abs(big.targets[k] - 1.3 * rig.targets[k]).max() < 1e-5


def test_transfer_turns_deltas_with_the_local_surface(rig, head):
    """A face turned 30° about y (FAPU unchanged): skin deltas turn with it."""
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    turned = build_rig(head, np.asarray(head.vertices, np.float64) @ R.T)
    skin = np.asarray(head.parts["skin"])
    for name in ("mouthSmileLeft", "browInnerUp"):
        k = rig.blend_index(name)
        assert np.abs(turned.targets[k][skin] - rig.targets[k][skin] @ R.T).max() < 1e-5


def test_blend_names_match_in_any_spelling(rig):
    assert rig.blend_index("EyeBlinkLeft") == rig.blend_index("eyeBlink_L")
    with pytest.raises(ValueError, match="unknown blend-shape name 'eyeBlinkCentre'"):
        rig.blend_index("eyeBlinkCentre")


def test_arkit_weights_drive_the_transferred_shapes(rig):
    seq = WeightSequence(("jawOpen",), np.array([[0.5]]))
    v = animate(rig, seq).vertices[0].astype(np.float64)
    expected = rig.vertices + 0.5 * rig.targets[rig.blend_index("jawOpen")]
    assert np.abs(v - expected).max() < 1e-6


def test_json_form_counts_in_the_rig(rig, tmp_path):
    path = tmp_path / "open.json"
    path.write_text(json.dumps({"fps": 10, "frames": [{}, {"open_jaw": 300}]}))
    from kabuki_jax.animate import read_sequence

    anim = animate(rig, read_sequence(path))
    assert anim.fps == 10 and anim.n_frames == 2
    assert np.array_equal(anim.vertices[0], rig.vertices)


def test_kj_animate_is_the_notebook_entry_point(rig):
    import kabuki_jax as kj

    anim = kj.animate(rig, FapSequence(np.zeros((1, N_FAPS))))
    assert np.array_equal(anim.vertices[0], rig.vertices)
    assert kj.animate.build_rig is build_rig  # and still the package
    with pytest.raises(TypeError, match="FaceFit"):
        kj.animate("not a fit", FapSequence(np.zeros((1, N_FAPS))))


def _ict_spelled(head):
    """The head with its blend shapes spelled as the ICT FaceKit spells them (eyeBlink_L, …)
    and browInnerUp split into a left and a right half: a second head for the generic code."""
    import dataclasses
    import re

    shapes = {}
    x = np.asarray(head.vertices)[:, 0]
    for name, d in head.blend_shapes.items():
        if name == "browInnerUp":
            shapes["browInnerUp_L"] = np.where((x > 0)[:, None], d, 0.0)
            shapes["browInnerUp_R"] = np.where((x <= 0)[:, None], d, 0.0)
        else:
            shapes[re.sub(r"(Left|Right)$", lambda m: "_" + m.group(1)[0], name)] = d
    return dataclasses.replace(head, blend_shapes=shapes)


def test_the_same_code_serves_a_head_with_other_shape_names(head):
    ict = _ict_spelled(head)
    rig = build_rig(ict, ict.vertices)
    names = {n: [rig.target_names[k] for k in g.shapes.get(1, ())] for n, g in rig.gains.items()}
    assert names[19] == ["eyeBlink_L"] and names[31] == ["browInnerUp_L"]
    for number, value in ((19, 300.0), (31, 80.0), (12, 200.0)):
        info = FAP_TABLE[number]
        i = head.fdp[info.fdp]
        moved = frame(rig, faps(**{f"f{number}": value}))
        along = info.sign * (moved[i, info.axis_index] - rig.vertices[i, info.axis_index])
        assert along == pytest.approx(value * rig.fap_unit(number), rel=REL_TOL)
    seq = WeightSequence(("EyeBlinkLeft",), np.array([[0.5]]))  # an ARKit column name
    assert np.abs(animate(rig, seq).vertices[0] - rig.vertices).max() > 1e-3
