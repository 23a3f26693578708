"""Sliding hairline points (kabuki_jax.shape.slide_points, DeformationSettings.slide)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax.camera import Pose
from kabuki_jax.deform import constraint_count
from kabuki_jax.io import FeaturePoints
from kabuki_jax.shape import SLIDING_POINTS, slide_points, slide_table

pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

# The drawing's points besides the hairline: eyes, brows, nose, mouth, chin, ears.
FACE = (
    "2.1", "3.7", "3.8", "3.11", "3.12", "4.1", "4.2", "4.3", "4.4", "4.5", "4.6",
    "8.1", "8.2", "8.3", "8.4", "9.3", "9.4", "9.5", "9.15", "10.9", "10.10",
)  # fmt: skip
POSE = dict(yaw=20.0, pitch=5.0, roll=0.0, t=(400.0, 420.0), scale=2000.0)
FIX = {"yaw_deg": 20.0, "pitch_deg": 5.0, "roll_deg": 0.0, "tx": 400.0, "ty": 420.0}
FIX["scale"] = POSE["scale"]
# The drawn hairline sits lower on the forehead than the head's: 15 mm in the middle and on
# the right, 10 mm on the left (not mirror images, so that 11.3 is not 11.2's mirror vertex).
DROP = {"11.1": 0.015, "11.2": 0.015, "11.3": 0.010}


@pytest.fixture(scope="module")
def head():
    return kj.load_head("makehuman")


def _pose():
    return Pose.from_yaw_pitch_roll(
        POSE["yaw"], POSE["pitch"], POSE["roll"], t=POSE["t"], scale=POSE["scale"]
    )


def _lower_hairline(head):
    """For each hairline FDP, a skin vertex DROP below it on the forehead (on the plane for
    11.1) that carries no feature point: where the drawing puts the hairline."""
    v = np.asarray(head.vertices, np.float64)
    plane = np.all(v[head.mirror] == v, axis=1)
    fdp_pos = {tuple(v[i]) for i in head.fdp.values()}
    free = head.parts["skin"] & np.array([tuple(p) not in fdp_pos for p in v])
    out = {}
    for n in SLIDING_POINTS:
        own = v[head.fdp[n]]
        ok = free & (plane if n == "11.1" else ~plane)
        # Below and a little forward, where the forehead turns down toward the brows.
        d = np.linalg.norm(v - (own + np.array([0.0, -DROP[n], 0.004])), axis=1)
        d[~ok] = np.inf
        out[n] = int(np.argmin(d))
    return out


@pytest.fixture(scope="module")
def drawing(head):
    """Exact projections of the head's own points, with the hairline drawn lower."""
    pose = _pose()
    lower = _lower_hairline(head)
    names = FACE + SLIDING_POINTS
    verts = [head.fdp[n] for n in FACE] + [lower[n] for n in SLIDING_POINTS]
    xy = np.asarray(kj.camera.project(pose, jnp.asarray(head.vertices[verts])), np.float64)
    named = {n: p.tolist() for n, p in zip(names, xy, strict=True)}
    points = FeaturePoints.from_dict({"points": named})
    return points, lower


def _fit(head, points, **deformation):
    return kj.fit_drawing(
        None,
        points,
        head=head,
        registration=kj.RegistrationSettings(fix=FIX),
        deformation=kj.DeformationSettings(**deformation),
        texture=None,
        dtype=jnp.float64,
    )


@pytest.fixture(scope="module")
def fits(head, drawing):
    return {k: _fit(head, drawing[0], slide=s) for k, s in (("slide", None), ("paper", ()))}


def test_hairline_reattached_under_its_pixel(head, drawing, fits):
    _, lower = drawing
    fit = fits["slide"]
    v = np.asarray(head.vertices)
    for n in SLIDING_POINTS:
        # The vertex the drawing was made from (or a seam copy of it at the same position).
        np.testing.assert_array_equal(v[fit.fdp[n]], v[lower[n]])
    for n in FACE:
        assert fit.fdp[n] == head.fdp[n]
    # Every given point is met, through FaceFit's own accessors too.
    assert max(fit.point_errors_px().values()) < 1e-3
    projected = fit.projected(fit.names)
    for n, q in zip(fit.names, fit.image_points, strict=True):
        np.testing.assert_allclose(projected[n], q, atol=1e-3)
    assert fit.fdps_3d()["11.1"] == pytest.approx(fit.vertices[fit.fdp["11.1"]].tolist())


def test_sliding_keeps_the_skull_where_the_paper_way_dents_it(head, fits):
    # All other points are the head's own in the true pose: with the hairline re-attached the
    # head hardly moves; moving the hairline vertices 15 mm drags the forehead and crown.
    skull = head.regions["scalp"] | head.regions["forehead"]
    rest = np.asarray(head.vertices, np.float64)
    moved = {k: np.linalg.norm(f.vertices - rest, axis=1)[skull] for k, f in fits.items()}
    assert moved["slide"].max() < 2e-4  # 0.2 mm
    assert moved["paper"].max() > 0.8 * DROP["11.1"]
    assert fits["paper"].fdp["11.1"] == head.fdp["11.1"]
    assert max(fits["paper"].point_errors_px().values()) < 1e-3
    assert fits["slide"].deformation_settings.to_json()["slide"] == list(SLIDING_POINTS)


@pytest.mark.parametrize("name", ["makehuman", "ict"])
def test_slide_table_candidates(name):
    head = kj.load_head(name)
    table = slide_table(head)
    v = np.asarray(head.vertices, np.float64)
    cand = np.asarray(table.candidates)
    own = np.asarray(table.vertex)
    assert own.tolist() == [head.fdp[n] for n in SLIDING_POINTS]
    # 11.2 and 11.3 are each other's partners; 11.1 is on the plane.
    assert np.asarray(table.partner).tolist() == [-1, 2, 1]
    used = [c[c >= 0] for c in cand]
    assert all(own[s] in used[s] for s in range(3))
    assert not set(used[0]) & set(used[1]) and not set(used[1]) & set(used[2])
    plane = np.all(v[head.mirror] == v, axis=1)
    assert plane[used[0]].all()
    others = {tuple(v[i]) for n, i in head.fdp.items() if n not in SLIDING_POINTS}
    for s in range(3):
        assert not any(tuple(p) in others for p in v[used[s]] if tuple(p) != tuple(v[own[s]]))
        assert np.linalg.norm(v[used[s]] - v[own[s]], axis=1).max() <= 0.045 + 1e-9
        assert head.parts["skin"][used[s]].all()
    assert slide_table(head, ()) is None


def test_slide_points_batches_and_pairs(head, drawing):
    table = slide_table(head)
    names = FACE + SLIDING_POINTS
    vidx = jnp.asarray([head.fdp[n] for n in names])
    xy = jnp.asarray(drawing[0].xy, jnp.float32)
    verts = jnp.asarray(head.vertices)
    poses = [_pose(), Pose.from_yaw_pitch_roll(-30.0, 0.0, 0.0, t=(380.0, 400.0), scale=1900.0)]
    masks = [np.ones(len(names), bool), np.arange(len(names)) != len(names) - 1]  # no 11.3
    loop = [
        slide_points(table, verts, vidx, xy, jnp.asarray(m), p)
        for p, m in zip(poses, masks, strict=True)
    ]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *poses)
    batch = jax.vmap(slide_points, in_axes=(None, None, None, None, 0, 0))(
        table, verts, vidx, xy, jnp.asarray(np.stack(masks)), stacked
    )
    for i, one in enumerate(loop):
        np.testing.assert_array_equal(batch.vertex_index[i], one.vertex_index)
        np.testing.assert_array_equal(batch.paired[i], one.paired)
        # Only the hairline rows may change.
        np.testing.assert_array_equal(one.vertex_index[: len(FACE)], vidx[: len(FACE)])
    # 11.2 and 11.3 both given: each lends no mirrored move; with 11.3 missing 11.2 does.
    assert loop[0].paired.tolist()[-3:] == [False, True, True]
    assert not np.asarray(loop[1].paired).any()
    # A masked-out hairline row keeps its vertex, and its pixel is not read (NaN).
    assert int(loop[1].vertex_index[-1]) == head.fdp["11.3"]
    nan = slide_points(table, verts, vidx, xy.at[-1].set(jnp.nan), jnp.asarray(masks[1]), poses[1])
    np.testing.assert_array_equal(nan.vertex_index, loop[1].vertex_index)


def test_paired_points_get_no_mirrored_rows(head, fits):
    # 11.2 and 11.3 are both given: the constraints are the given points and the mirrored
    # partners of given points whose partner is not given, never a slid pair's mirror images.
    fit = fits["slide"]
    d = fit.deformation
    centres = np.asarray(d.centres)[np.asarray(d.constraint_mask)]
    v = np.asarray(head.vertices, np.float64)
    for name in ("11.2", "11.3"):
        mirrored = v[head.mirror[fit.fdp[name]]]
        assert not np.any(np.all(np.isclose(centres, mirrored), axis=1))
    # Sliding never needs more rows than the host counts for the head's own vertices (the
    # batch sizes its padded constraints by that count; more would make the fit NaN).
    own = np.array([head.fdp[n] for n in fit.names])
    assert len(centres) <= constraint_count(head.vertices, head.mirror, own)
