"""The drawn outline as constraints of the deformation (issue 9 §3): the matched contour
vertices are thinned and moved across the silhouette onto the drawn line, the feature points
stay exact, and a batch fits them as single drawings do."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax.camera import Pose, project
from kabuki_jax.face import IBUG68_TO_MPEG4, load_head
from kabuki_jax.io import FeaturePoints
from kabuki_jax.shape import contour_vertices, match_outline, outline_constraints, shape_head

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

NAMES = tuple(IBUG68_TO_MPEG4.values())


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture(scope="module")
def sh(head):
    return shape_head(head, 0, jnp.float32)


@pytest.fixture(scope="module")
def truth(head):
    """A squarer, fuller face with a wider chin than the generic head (MakeHuman targets)."""
    weights = {"head-square": 1.0, "head-fat-incr": 0.8, "chin-width-incr": 0.8}
    return head.morph(shape_weights=weights).astype(np.float32)


def silhouette(head, sh, X, pose, both_sides, step=8.0):
    """The drawn outline: per band of image rows from the eye corner to the chin, the truth's
    contour vertex furthest toward the face (and, with ``both_sides``, the opposite one)."""
    X = jnp.asarray(X)
    cand = np.asarray(sh.contour)[np.asarray(contour_vertices(X, sh, pose))]
    q = np.asarray(project(pose, X[cand]))
    ends = np.asarray(
        project(pose, X[jnp.asarray([head.fdp[n] for n in ("3.12", "2.1", "9.3", "10.1")])])
    )
    facing = np.sign(ends[2, 0] - ends[3, 0])
    line = []
    for row in np.arange(ends[0, 1], ends[1, 1], step):
        band = (q[:, 1] >= row) & (q[:, 1] < row + step)
        if band.any():
            line.append(q[band][np.argmax(facing * q[band, 0])])
            if both_sides:
                line.append(q[band][np.argmin(facing * q[band, 0])])
    return np.asarray(line)


def across(vertices, sh, pose, line):
    """Each drawn point's distance across the silhouette of ``vertices`` (px)."""
    v = jnp.asarray(vertices, jnp.float32)
    m = match_outline(v, sh, pose, jnp.asarray(line, jnp.float32), jnp.ones(len(line), bool))
    q = np.asarray(project(pose, v[m.vertex_index]))
    return np.abs(np.sum(np.asarray(m.normal) * (q - line), axis=1))


def drawing(head, sh, truth, yaw):
    """The truth's 19 points and drawn outline at ``yaw``; both views' outlines fall in one
    bucket (33–64 points), so every fit below shares a compiled program."""
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(400.0, 400.0), scale=2000.0)
    xy = np.asarray(project(pose, jnp.asarray(truth)[jnp.asarray([head.fdp[n] for n in NAMES])]))
    front = yaw < 20
    line = silhouette(head, sh, truth, pose, both_sides=front, step=8.0 if front else 5.0)
    return FeaturePoints(NAMES, xy, view="front" if front else "left", outline=line)


MODES = {
    "off": kj.DeformationSettings(),
    "exact": kj.DeformationSettings(outline=True, outline_levels=None),
    "soft": kj.DeformationSettings(outline=True),  # the two widest levels (the default)
}


@pytest.fixture(scope="module")
def fits(head, sh, truth):
    """Front (0°) and three-quarter (40°) drawings fitted with and without the outline, and
    both in one batch."""
    points = {yaw: drawing(head, sh, truth, yaw) for yaw in (0.0, 40.0)}
    out = {"points": points}
    for ol, settings in MODES.items():
        for yaw, p in points.items():
            out[yaw, ol] = kj.fit_drawing(None, p, texture=None, deformation=settings)
    out["batch"] = kj.fit_drawings(
        None, list(points.values()), texture=None, deformation=MODES["soft"], chunk=2
    )
    return out


def test_outline_constraints_are_thinned_and_on_the_drawn_line(head, sh, truth):
    pose = Pose.from_yaw_pitch_roll(0.0, 0.0, 0.0, t=(400.0, 400.0), scale=2000.0)
    line = silhouette(head, sh, truth, pose, both_sides=True)
    line = np.concatenate([line, line[:5]])  # drawn twice: must not give duplicate centres
    vidx = jnp.asarray([head.fdp[n] for n in NAMES])
    mask = jnp.ones(len(NAMES), bool)
    spacing = 0.01
    V = sh.vertices
    c = outline_constraints(
        V, sh, pose, jnp.asarray(line), jnp.ones(len(line), bool), vidx, mask, spacing
    )
    kept = np.asarray(c.mask)
    assert 8 <= kept.sum() < len(line)
    p = np.asarray(V)
    mirror = np.asarray(head.mirror)
    k = np.asarray(c.vertex_index)[kept]
    taken = np.concatenate([p[np.asarray(vidx)], p[mirror[np.asarray(vidx)]]])
    # Independent check of the spacing: every kept centre, and its mirror, is ≥ spacing from
    # the feature points, their mirrors and every other kept centre.
    d_fdp = np.linalg.norm(p[k][:, None] - taken[None], axis=-1)
    assert d_fdp.min() >= spacing - 1e-6
    d_rows = np.linalg.norm(p[k][:, None] - p[k][None], axis=-1) + np.eye(len(k))
    d_mirror = np.linalg.norm(p[k][:, None] - p[mirror[k]][None], axis=-1)
    off_plane = np.abs(p[k, 0]) > 0
    assert d_rows.min() >= spacing - 1e-6
    assert d_mirror[np.ix_(off_plane, off_plane)].min() >= spacing - 1e-6
    # Each target is the vertex's projection moved across the silhouette onto the drawn
    # point's tangent line: on that line, and reached along the normal only.
    match = match_outline(V, sh, pose, jnp.asarray(line), jnp.ones(len(line), bool))
    n = np.asarray(match.normal)[kept]
    P = np.asarray(project(pose, V[k]))
    t = np.asarray(c.image_points)[kept]
    np.testing.assert_allclose(np.sum(n * (t - line[kept]), axis=1), 0.0, atol=1e-3)
    move = t - P
    np.testing.assert_allclose(move[:, 0] * n[:, 1] - move[:, 1] * n[:, 0], 0.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(c.across_px)[kept], np.sum(n * move, axis=1), atol=1e-3)
    # jit and vmap: two poses at once equal two calls.
    poses = jax.tree.map(lambda a, b: jnp.stack([a, b]), pose, pose)
    both = jax.vmap(
        lambda ps: outline_constraints(
            V, sh, ps, jnp.asarray(line), jnp.ones(len(line), bool), vidx, mask, spacing
        )
    )(poses)
    np.testing.assert_array_equal(np.asarray(both.mask[1]), kept)


@pytest.mark.parametrize("yaw", [0.0, 40.0])
def test_the_outline_pulls_the_silhouette_onto_the_drawn_line(head, sh, truth, fits, yaw):
    """With the outline exact the fitted head's silhouette meets the drawn one, with it soft
    it comes close, and the 19 points stay exact; in the front view (the jaw and cheeks drawn
    on both sides) the face is closer to the truth than without the outline, either way."""
    line = fits["points"][yaw].outline
    gap = {
        ol: np.median(across(fits[yaw, ol].vertices, sh, fits[yaw, ol].pose, line)) for ol in MODES
    }
    assert gap["exact"] < min(0.5, 0.3 * gap["off"])
    # Soft (the outline in the two widest levels only): approached, not met. In front the
    # generic silhouette is within a pixel already (measured 0.72 px; soft 1.37, exact 0.08);
    # turned 40°, it is 9.4 px off (soft 1.04, exact 0.49).
    assert gap["soft"] > gap["exact"]
    if yaw == 40.0:
        assert gap["soft"] < 0.2 * gap["off"]
    for ol in ("exact", "soft"):
        assert float(np.max(fits[yaw, ol].deformation.error_px)) < 1e-3
        assert fits[yaw, ol].deformation_settings.to_json()["outline"] is True
    assert fits[yaw, "exact"].deformation_settings.to_json()["outline_levels"] is None
    assert fits[yaw, "soft"].deformation_settings.to_json()["outline_levels"] == 2
    if yaw == 0.0:
        face = head.regions["face_part"]

        def err(f):
            return np.linalg.norm(f.vertices[face] - truth[face], axis=1).mean()

        # Measured: 1.49 mm without the outline, 0.89 exact, 0.90 soft.
        assert err(fits[0.0, "exact"]) < 0.8 * err(fits[0.0, "off"])
        assert err(fits[0.0, "soft"]) < 0.8 * err(fits[0.0, "off"])


def test_the_outline_off_is_the_fit_without_one(fits):
    """Off (the default), a drawn outline leaves the deformation as it is without one (with
    the setting on but nothing drawn)."""
    points = fits["points"][40.0]
    bare = FeaturePoints(points.names, points.xy, view=points.view)
    np.testing.assert_array_equal(
        fits[40.0, "off"].vertices,
        kj.fit_drawing(
            None, bare, texture=None, deformation=kj.DeformationSettings(outline=True)
        ).vertices,
    )


def test_a_batch_fits_outlines_as_single_drawings_do(fits):
    """Two drawings with outlines in one chunk (vmapped rows) give the single fits' heads."""
    items = fits["batch"]
    assert [it.status for it in items] == ["successful", "successful"]
    for item, yaw in zip(items, (0.0, 40.0), strict=True):
        np.testing.assert_allclose(item.fit.vertices, fits[yaw, "soft"].vertices, atol=1e-6)


def test_a_long_outline_is_sampled_to_a_bounded_number_of_rows(head, sh, truth):
    """Up to 10,000 outline points may be read; the deformation considers at most
    ``MAX_OUTLINE_ROWS`` of them, evenly along the line, so its design stays small."""
    from kabuki_jax import batch
    from kabuki_jax.shape import MAX_OUTLINE_ROWS

    points = drawing(head, sh, truth, 0.0)
    t = np.linspace(0.0, 1.0, 5000)[:, None]
    line = np.asarray(points.outline)
    dense = line[0] + t * (line[-1] - line[0])  # 5,000 points on a straight chord
    long = FeaturePoints(points.names, points.xy, view=points.view, outline=dense)
    plain = batch._prepare(0, None, points, head, None, False, False)
    item = batch._prepare(0, None, long, head, None, False, True)
    assert item.constraints == plain.constraints + 2 * MAX_OUTLINE_ROWS
    pose = Pose.from_yaw_pitch_roll(0.0, 0.0, 0.0, t=(400.0, 400.0), scale=2000.0)
    vidx = jnp.asarray([head.fdp[n] for n in NAMES])
    mask = np.arange(5008) < 5000  # padded as a batch pads it: given points first
    padded = np.concatenate([dense, np.zeros((8, 2))])
    c = outline_constraints(
        sh.vertices,
        sh,
        pose,
        jnp.asarray(padded, jnp.float32),
        jnp.asarray(mask),
        vidx,
        jnp.ones(len(NAMES), bool),
        0.01,
    )
    assert c.mask.shape == (MAX_OUTLINE_ROWS,) and 0 < int(c.mask.sum()) < MAX_OUTLINE_ROWS
