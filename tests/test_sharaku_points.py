"""The hand-placed feature points of Sharaku's print of Ōtani Oniji III (Met 37358).

A three-quarter view facing the viewer's right: the subject's right side (eye 3.12/3.8, ear
10.x, mouth corner 8.4) is the near one, on the viewer's left. The geometric checks need only
the points file; reading it against the image's real size needs the shared print.
"""

from __future__ import annotations

import json
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from kabuki_jax.camera import project
from kabuki_jax.deform import deform_arrays
from kabuki_jax.face import FDP_TABLE, load_head
from kabuki_jax.io import read_image, read_points
from kabuki_jax.register import register

POINTS = pathlib.Path(__file__).parent / "data" / "sharaku_oniji_met37358.points.json"
SIZE = (417, 624)


@pytest.fixture(scope="module")
def pts() -> dict[str, np.ndarray]:
    p = read_points(POINTS, image_size=SIZE)
    return dict(zip(p.names, p.xy, strict=True))


def test_file_holds_only_the_format_fields():
    raw = json.loads(POINTS.read_text())
    assert set(raw) == {"points", "outline", "view"}
    assert raw["view"] == "right"


def test_reads_against_the_real_print(sharaku_print):
    image = read_image(sharaku_print)
    h, w = image.shape[:2]
    assert (w, h) == SIZE
    p = read_points(POINTS, image_size=(w, h))
    assert p.view == "right" and len(p.names) >= 20
    # Every point lies on the face or its outline: inside the head's box in the print.
    assert np.all((p.xy[:, 0] > 190) & (p.xy[:, 0] < 370))
    assert np.all((p.xy[:, 1] > 120) & (p.xy[:, 1] < 380))
    # Brows and pupils are ink: the brow points sit on dark pixels.
    grey = image.astype(float).mean(axis=2)
    for name in ("4.1", "4.2", "4.3", "4.4", "4.6"):
        x, y = np.round(p.xy[p.names.index(name)]).astype(int)
        assert grey[y - 1 : y + 2, x - 1 : x + 2].min() < 90, name
    # The cheek between the eye and the mouth is bare paper-white skin.
    x, y = np.round(0.5 * (p.xy[p.names.index("3.12")] + p.xy[p.names.index("8.4")])).astype(int)
    assert grey[y, x] > 180


def test_near_side_is_on_the_viewers_left(pts):
    # Near (subject's right) eye left of the far eye, corner by corner.
    assert pts["3.12"][0] < pts["3.8"][0] < pts["3.11"][0] < pts["3.7"][0]
    assert pts["4.6"][0] < pts["4.4"][0] < pts["4.2"][0] < pts["4.1"][0] < pts["4.3"][0]
    assert pts["8.4"][0] < pts["8.3"][0]
    # Foreshortening: the near eye and near half of the mouth are wider than the far ones.
    near_eye = np.linalg.norm(pts["3.12"] - pts["3.8"])
    far_eye = np.linalg.norm(pts["3.7"] - pts["3.11"])
    assert near_eye > far_eye
    assert pts["2.2"][0] - pts["8.4"][0] > pts["8.3"][0] - pts["2.2"][0]
    # The ear is the near one, behind the near eye; the nose tip is the rightmost point.
    ears = [n for n in pts if n.startswith("10.")]
    assert ears and all(FDP_TABLE[n].side == "right" for n in ears)
    assert max(pts[n][0] for n in ears) < pts["3.12"][0]
    assert pts["9.3"][0] == max(v[0] for v in pts.values())


def test_vertical_order_of_the_face(pts):
    y = {n: v[1] for n, v in pts.items()}
    # Image y grows downwards: hairline, brows, eyes, nose, mouth, chin.
    assert max(y["11.1"], y["11.2"]) < min(y[n] for n in ("4.1", "4.2", "4.3", "4.4", "4.6"))
    for brow, eye in (("4.4", "3.2"), ("4.2", "3.8"), ("4.1", "3.11"), ("4.3", "3.7")):
        assert y[brow] < y[eye], (brow, eye)
    eyes = max(y[n] for n in ("3.7", "3.8", "3.11", "3.12"))
    mouth = min(y[n] for n in ("8.3", "8.4", "2.2"))
    for nose in ("9.2", "9.3", "9.15"):
        assert eyes < y[nose] < mouth, nose
    assert y["9.3"] < y["9.15"]
    assert y["2.1"] == max(y.values())
    # Lids: upper above lower, both between the corners.
    for up, low, a, b in (("3.2", "3.4", "3.12", "3.8"), ("3.1", "3.3", "3.11", "3.7")):
        assert y[up] < y[low]
        assert min(pts[a][0], pts[b][0]) < pts[up][0] < max(pts[a][0], pts[b][0])
    # Ear: top above the lobe, contact points between them.
    assert y["10.2"] < y["10.10"] < y["10.8"] < y["10.6"] + 1e-9


def test_closed_mouth_inner_lip_points_coincide(pts):
    np.testing.assert_array_equal(pts["2.2"], pts["2.3"])
    # On the mouth line: between the corners, and within a few pixels of their chord.
    a, b, m = pts["8.4"], pts["8.3"], pts["2.2"]
    t = np.dot(m - a, b - a) / np.dot(b - a, b - a)
    assert 0 < t < 1
    cross = (b - a)[0] * (m - a)[1] - (b - a)[1] * (m - a)[0]
    assert abs(cross) / np.linalg.norm(b - a) < 6.0


# The points the fit never sees: lids, brow middles, a nostril, the nose base, the lip middles.
HELD_OUT = ("3.1", "3.2", "3.3", "3.4", "4.3", "4.4", "9.2", "9.15", "2.2", "2.3")


@pytest.mark.parametrize("head_name", ["makehuman", "ict"])
def test_the_deformation_predicts_held_out_points_of_the_print(pts, head_name):
    """Issue 9's target on a real print: fitted on the other 18 annotated points, the
    default deformation puts the 10 held-out ones at most 0.8× as far from the annotation
    as the rigid registration does (measured, float64: 0.52× MakeHuman, 0.46× ICT; the ICT
    head was 0.90× while its FDP 10.10 sat in the concha, ``tools/build_ict_head.py``)."""
    head = load_head(head_name)
    names = [n for n in pts if n not in HELD_OUT and n in head.fdp]
    y = jnp.asarray(np.array([pts[n] for n in names], np.float32))
    mask = jnp.ones(len(names), bool)
    reg = register(head.fdp_positions(names), y, mask=mask, view="right")
    held = np.array([head.fdp[n] for n in HELD_OUT])
    truth = np.array([pts[n] for n in HELD_OUT])

    def error(vertices):
        q = np.asarray(project(reg.pose, jnp.asarray(vertices)[held]))
        return float(np.linalg.norm(q - truth, axis=1).mean())

    idx = jnp.asarray([head.fdp[n] for n in names])
    mirror = jnp.asarray(head.mirror)
    d = deform_arrays(jnp.asarray(head.vertices), idx, y, mask, mirror, reg.pose)
    assert float(jnp.max(d.error_px)) < 1e-3  # the fitted points are met
    rigid = error(head.vertices)
    assert 10 < rigid < 20  # px: the generic head's own mismatch with the print
    assert error(d.vertices) < 0.8 * rigid
