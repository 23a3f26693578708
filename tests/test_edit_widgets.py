"""The notebook widgets: the editor answers the front end's requests as the web app does."""

from __future__ import annotations

import io

import numpy as np
import pytest

pytest.importorskip("anywidget")
from test_edit_helpers import ANCHOR_NAMES, SIZE, drawing, payload

import kabuki_jax as kj
from kabuki_jax.face import load_head
from kabuki_jax.io import read_points


@pytest.fixture(scope="module")
def scene():
    return drawing()


@pytest.fixture(scope="module")
def head():
    return load_head()


def test_the_widget_runs_the_same_bundle():
    from kabuki_jax.widgets import _ESM

    text = _ESM.read_text()
    assert text.startswith("// kabuki_jax edit front end")
    assert "as default" in text  # anywidget's render()
    assert str(kj.widgets.PointEditor._esm) == text  # anywidget holds the file's text


def test_editor_requests(scene, head, tmp_path):
    import trimesh

    image, truth = scene
    ed = kj.widgets.PointEditor(image, points_path=tmp_path / "p.json", head=head)
    status, st, _ = ed.request("state", {})
    assert status == 200 and st["image"]["size"] == list(SIZE)
    status, _, png = ed.request("png/image", {})
    assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
    status, body, _ = ed.request("refit", payload(truth))
    assert status == 200, body
    status, _, glb = ed.request("glb", {"fit": body["fit"]})
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    assert mesh.vertices.shape == head.vertices.shape
    # Errors come back as messages, as over HTTP.
    assert ed.request("refit", {"points": {"3.12": [1, 2]}})[0] == 422
    assert ed.request("glb", {"fit": "1"})[0] == 400
    assert ed.request("nope", {})[0] == 404
    status, body, _ = ed.request("save", payload(truth))
    assert status == 200 and read_points(tmp_path / "p.json").names == ANCHOR_NAMES


def test_messages_are_answered_with_the_request_id(scene, head):
    ed = kj.widgets.PointEditor(scene[0], head=head)
    sent = []
    ed.send = lambda content, buffers=None: sent.append((content, buffers))
    ed._handle(ed, {"id": 7, "name": "png/reference", "payload": {}}, [])
    assert sent[0][0] == {"id": 7, "status": 200, "body": {}}
    assert sent[0][1][0][:4] == b"\x89PNG"
    ed._handle(ed, "junk", [])
    assert len(sent) == 1


def test_points_sync_back_to_python(scene, head):
    image, truth = scene
    ed = kj.widgets.PointEditor(image, head=head, prior=True)
    assert ed.session.state()["prior"] is True  # the page starts with the prior on
    outline = [[60.0, 200.0], [90.0, 330.0], [200.0, 420.0], [320.0, 330.0]]
    # What the page sets on every change.
    ed.points = payload(truth, fix={"yaw_deg": 5.0}, outline=outline, prior=True)
    pts = ed.feature_points()
    assert pts.names == ANCHOR_NAMES
    np.testing.assert_allclose(pts.xy[0], truth["3.12"])
    np.testing.assert_array_equal(pts.outline, outline)
    ed.points = payload(truth, names=ANCHOR_NAMES[:2])
    with pytest.raises(Exception, match="at least 4"):
        ed.feature_points()


def test_constructor_errors(scene):
    with pytest.raises(ValueError, match="uint8"):
        kj.widgets.PointEditor(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="FeaturePoints"):
        kj.widgets.PointEditor(scene[0], {"points": {}})
    with pytest.raises(ValueError, match="FaceFit"):
        kj.widgets.FaceViewer("not a fit")


def test_face_viewer_carries_the_textured_fit(scene, head):
    import trimesh

    from kabuki_jax.edit._fitting import fit_live

    image, truth = scene
    from test_edit_helpers import anchor_points

    fit = fit_live(image, anchor_points(truth), head=head, fix=None)
    v = kj.widgets.FaceViewer(fit)
    mesh = trimesh.load(io.BytesIO(v.glb), file_type="glb", force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, fit.vertices, atol=1e-5)
    assert v.kind == "viewer"
