"""The editor's HTTP API (kabuki_jax.edit): every endpoint, and every way a request is refused."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

pytest.importorskip("starlette")
from starlette.testclient import TestClient
from test_edit_helpers import (
    ANCHOR_NAMES,
    SIZE,
    TRUE_YAW,
    drawing,
    payload,
    silhouette_outline,
)

from kabuki_jax.edit import EditSession, create_app, parse_points_payload
from kabuki_jax.edit._session import MAX_BODY_BYTES
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints, read_points, write_points

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default).
pytestmark = pytest.mark.usefixtures("makehuman_default")

TOKEN = "test-token-0123456789"


@pytest.fixture(scope="module")
def scene():
    return drawing()


@pytest.fixture(scope="module")
def head():
    return load_head()


@pytest.fixture()
def session(scene, head, tmp_path):
    image, _ = scene
    kumadori = np.full((300, 260, 3), 255, np.uint8)
    kumadori[100:140, 60:200] = (200, 30, 30)
    return EditSession(
        image,
        points_path=tmp_path / "drawing.points.json",
        out_dir=tmp_path / "fit",
        kumadori=kumadori,
        kumadori_points_path=tmp_path / "makeup.points.json",
        head=head,
    )


@pytest.fixture()
def client(session):
    return TestClient(create_app(session, TOKEN))


def url(path: str) -> str:
    return f"/{TOKEN}/{path}"


def post(client, path, body):
    return client.post(url(path), json=body)


# ------------------------------------------------------------------------- token, host


@pytest.mark.parametrize(
    "path",
    ["", "api/state", "api/image.png", "static/kabuki_edit.js", "api/fit/0.glb"],
)
def test_every_get_needs_the_token(client, path):
    assert client.get(url(path)).status_code == 200
    for bad in (f"/{path}", f"/wrong-token/{path}", f"/{TOKEN[:-1]}/{path}", f"/{TOKEN}x/{path}"):
        r = client.get(bad)
        assert r.status_code == 403, bad
        assert r.json() == {"error": "missing or wrong token"}


@pytest.mark.parametrize("path", ["api/refit", "api/save", "api/export", "api/kumadori/save"])
def test_every_post_needs_the_token(client, scene, path):
    r = client.post(f"/nope/{path}", json=payload(scene[1]))
    assert r.status_code == 403


def test_token_in_the_query_is_not_enough(client):
    assert client.get(f"/api/state?token={TOKEN}").status_code == 403


def test_only_loopback_hosts_when_serving(session):
    c = TestClient(create_app(session, TOKEN, port=8765), base_url="http://127.0.0.1:8765")
    assert c.get(url("api/state")).status_code == 200
    assert c.get(url("api/state"), headers={"host": "localhost:8765"}).status_code == 200
    for host in ("evil.example:8765", "127.0.0.1:9999", "127.0.0.1"):
        r = c.get(url("api/state"), headers={"host": host})
        assert r.status_code == 403 and r.json()["error"] == "forbidden host"


def test_methods_other_than_get_and_post_are_refused(client):
    assert client.put(url("api/refit"), json={}).status_code == 405
    assert client.delete(url("api/state")).status_code == 405
    assert client.get(url("api/refit")).status_code in (404, 405)


def test_security_headers(client):
    r = client.get(url(""))
    assert "default-src 'self'" in r.headers["content-security-policy"]
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["cache-control"] == "no-store"


# ------------------------------------------------------------------ static, traversal


def test_page_and_static_files(client):
    page = client.get(url(""))
    assert page.headers["content-type"].startswith("text/html")
    assert 'src="static/kabuki_edit.js"' in page.text
    js = client.get(url("static/kabuki_edit.js"))
    assert js.headers["content-type"].startswith("text/javascript")
    assert js.text.startswith("// kabuki_jax edit front end")
    assert "MIT" in client.get(url("static/three-LICENSE.txt")).text
    assert client.get(url("static/edit.css")).status_code == 200


@pytest.mark.parametrize(
    "path",
    [
        "static/../../pyproject.toml",
        "static/..%2F..%2F_app.py",
        "static/%2e%2e/%2e%2e/_session.py",
        "static/vendor/three/LICENSE",
        "static/frontend/editor.js",
        "static/_app.py",
        "static//etc/passwd",
        "static/%2Fetc%2Fpasswd",
        "api/../../../../etc/passwd",
        "api/fit/..%2F1.glb",
        "api/fit/-1.glb",
    ],
)
def test_no_path_reaches_the_filesystem(client, path):
    r = client.get(url(path))
    assert r.status_code in (403, 404)
    assert "root:" not in r.text and "import" not in r.text


def test_traversal_outside_the_token_prefix(client):
    r = client.get(f"/{TOKEN}/../api/state")
    # httpx normalises the dots away: the request then lacks the token.
    assert r.status_code == 403


# ---------------------------------------------------------------- sizes and payloads


def test_oversize_body_is_refused(client):
    big = b'{"points": {"2.1": [1, 2]}, "pad": "' + b"x" * MAX_BODY_BYTES + b'"}'
    r = client.post(url("api/refit"), content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_oversize_chunked_body_is_refused(client):
    def chunks():
        for _ in range(40):
            yield b" " * 8192

    r = client.post(
        url("api/refit"), content=chunks(), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413


def test_content_type_must_be_json(client, scene):
    body = json.dumps(payload(scene[1]))
    r = client.post(url("api/refit"), content=body, headers={"content-type": "text/plain"})
    assert r.status_code == 415


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        (b"{not json", 400, "invalid JSON"),
        (b'{"points": {"3.12": [NaN, 3]}}', 400, "finite"),
        (b'{"points": {"3.12": [Infinity, 3]}}', 400, "finite"),
        (b'{"points": {}, "points": {}}', 400, "twice"),
        (b"\xff\xfe", 400, "UTF-8"),
        (b"[1, 2]", 400, "JSON object"),
        (b'{"points": {"3.12": [1, 2]}, "evil": 1}', 400, "unknown key"),
        (b'{"points": {"99.1": [1, 2]}}', 422, "99.1"),
        (b'{"points": {"3.12": ["1", 2]}}', 422, "pair of numbers"),
        (b'{"points": {"3.12": [1, 2, 3]}}', 422, "pair of numbers"),
        (b'{"points": {"3.12": true}}', 422, "pair of numbers"),
        (b'{"points": [1, 2]}', 422, "must be an object"),
        (b'{"points": {"3.12": [1, 2]}, "view": "up"}', 422, "'view'"),
        (b'{"points": {"3.12": [1, 2]}, "fix": {"zoom": 2}}', 400, "unknown parameter"),
        (b'{"points": {"3.12": [1, 2]}, "fix": {"yaw_deg": "9"}}', 400, "number"),
        (b'{"points": {"3.12": [1, 2]}, "fix": {"yaw_deg": 400}}', 400, "outside"),
        (b'{"points": {"3.12": [1, 2]}, "fix": {"scale": -3}}', 400, "> 0"),
        (b'{"points": {"3.12": [1, 2]}, "fix": [1]}', 400, "'fix'"),
        (b'{"points": {"3.12": [1, 2]}, "prior": "yes"}', 400, "'prior' must be true or false"),
        (b'{"points": {"3.12": [1, 2]}, "prior": 1}', 400, "'prior' must be true or false"),
        (b'{"points": {"3.12": [1, 2]}, "outline": {"a": 1}}', 422, "'outline' must be a list"),
        (b'{"points": {"3.12": [1, 2]}, "outline": [[1, 2], [3, 4]]}', 422, "at least 3"),
        (b'{"points": {"3.12": [1, 2]}, "outline": [[1, 2], "x", [3, 9]]}', 422, "outline[1]"),
    ],
)
def test_bad_payloads_get_a_clear_message(client, body, status, words):
    r = client.post(url("api/refit"), content=body, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    assert words in r.json()["error"]


def test_points_outside_the_image_too_few_or_collinear(client, scene):
    truth = scene[1]
    outside = payload(truth)
    outside["points"]["2.1"] = [SIZE[0] + 5.0, 10.0]
    r = post(client, "api/refit", outside)
    assert r.status_code == 422 and "outside the 400×480 image" in r.json()["error"]
    few = payload(truth, names=ANCHOR_NAMES[:3])
    r = post(client, "api/refit", few)
    assert r.status_code == 422 and "at least 4" in r.json()["error"]
    line = {"points": {n: [10.0 + 20 * i, 50.0 + 10 * i] for i, n in enumerate(ANCHOR_NAMES)}}
    r = post(client, "api/refit", line)
    assert r.status_code == 422 and "one line" in r.json()["error"]


def test_bad_outlines_are_refused_with_the_vertex_named(client, scene):
    truth = scene[1]
    cases = [
        ([[10.0, 10.0], [50.0, 10.0], [50.0, 10.0], [10.0, 60.0]], "outline[2] repeats outline[1]"),
        ([[10.0, 10.0], [50.0, 10.0], [SIZE[0] + 1.0, 60.0]], "outline[2]"),
        ([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0], [40.0, 40.0]], "one line"),
    ]
    for outline, words in cases:
        r = post(client, "api/refit", payload(truth, outline=outline))
        assert r.status_code == 422, r.text
        assert words in r.json()["error"], r.json()["error"]
        assert post(client, "api/save", payload(truth, outline=outline)).status_code == 422


def test_extra_points_are_checked_against_the_head(client, scene, head):
    bad = payload(scene[1], extra=[{"name": "mole", "vertex": len(head.vertices), "xy": [5, 5]}])
    r = post(client, "api/refit", bad)
    assert r.status_code == 400 and "vertex" in r.json()["error"]
    too_many = payload(
        scene[1], extra=[{"name": f"e{i}", "vertex": i, "xy": [5, 5]} for i in range(101)]
    )
    assert post(client, "api/refit", too_many).status_code == 400


def test_parse_points_payload_matches_the_file_reader(scene, head, tmp_path):
    body = payload(scene[1], extra=[{"name": "mole", "vertex": 7, "xy": [50.0, 60.5]}])
    points, fix = parse_points_payload(body, image_size=SIZE, n_vertices=len(head.vertices))
    assert fix == {}
    path = write_points(tmp_path / "p.json", points)
    back = read_points(path, image_size=SIZE)
    assert back.as_dict() == points.as_dict()
    assert back.as_dict()["points"] == body["points"]


# --------------------------------------------------------------------------- state


def test_state_describes_the_session(client, head):
    st = client.get(url("api/state")).json()
    assert st["image"]["size"] == list(SIZE)
    assert [a["name"] for a in st["anchors"]] == list(ANCHOR_NAMES)
    assert len(st["fdps"]) == len(head.fdp_names)
    assert st["points"] is None and st["points_file"] == "drawing.points.json"
    # The anchor guide: the reference face's eye corners left/right of the nose, chin below.
    ref = {a["name"]: a["reference_xy"] for a in st["anchors"]}
    assert ref["3.12"][0] < ref["9.3"][0] < ref["3.7"][0]
    assert ref["9.3"][1] < ref["2.1"][1] < 240
    assert st["kumadori"]["size"] == [260, 300]


def test_images_are_served_from_memory(client, scene):
    import cv2

    for name, shape in (("image", scene[0].shape), ("reference", (240, 240, 3))):
        r = client.get(url(f"api/{name}.png"))
        assert r.headers["content-type"] == "image/png"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == shape
    drawn = cv2.imdecode(np.frombuffer(client.get(url("api/image.png")).content, np.uint8), 1)
    np.testing.assert_array_equal(drawn[:, :, ::-1], scene[0])


# --------------------------------------------------------------------------- refit


def test_refit_places_every_fdp_near_the_truth(client, scene, head):
    truth = scene[1]
    r = post(client, "api/refit", payload(truth))
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body["fdps"]) == set(head.fdp_names)
    # The given anchors are met exactly by the deformation.
    for n in ANCHOR_NAMES:
        np.testing.assert_allclose(body["fdps"][n]["xy"], truth[n], atol=0.05)
        assert body["fit_error_px"][n] < 0.05
    # The others land at the truth's projection, to a few pixels (the head is the truth).
    errs = [np.hypot(*np.subtract(body["fdps"][n]["xy"], truth[n])) for n in head.fdp_names]
    assert np.median(errs) < 2.0
    assert abs(body["pose"]["yaw_deg"] - TRUE_YAW) < 2.0
    # A near-frontal view sees both eye corners and hides the back of the head.
    assert body["fdps"]["3.12"]["visible"] and body["fdps"]["3.7"]["visible"]
    hidden = [n for n, f in body["fdps"].items() if not f["visible"]]
    assert 0 < len(hidden) < len(head.fdp_names) / 2
    assert np.asarray(body["projection"]).shape == (2, 4)
    assert body["timing_ms"]["fit"] > 0


def test_refit_glb_is_the_fitted_mesh_with_projective_uvs(client, session, scene, head):
    import trimesh

    body = post(client, "api/refit", payload(scene[1])).json()
    r = client.get(url(f"api/fit/{body['fit']}.glb"))
    assert r.headers["content-type"] == "model/gltf-binary"
    mesh = trimesh.load(io.BytesIO(r.content), file_type="glb", force="mesh", process=False)
    assert mesh.vertices.shape == head.vertices.shape
    p = np.asarray(body["projection"])
    i = head.fdp["9.3"]
    xy = p[:, :3] @ mesh.vertices[i] + p[:, 3]
    np.testing.assert_allclose(xy, body["fdps"]["9.3"]["xy"], atol=1e-3)
    # UVs project the drawing (v up): the nose tip's UV is its pixel over the image size.
    uv = np.asarray(mesh.visual.uv)[i]
    np.testing.assert_allclose(uv, [xy[0] / SIZE[0], 1 - xy[1] / SIZE[1]], atol=1e-4)
    assert client.get(url("api/fit/999.glb")).status_code == 404


def test_neutral_glb_before_any_fit(client, head):
    import trimesh

    r = client.get(url("api/fit/0.glb"))
    mesh = trimesh.load(io.BytesIO(r.content), file_type="glb", force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, head.vertices, atol=1e-6)


def test_held_pose_parameters_are_held(client, scene):
    body = post(client, "api/refit", payload(scene[1], fix={"yaw_deg": 25.0, "roll_deg": 0.0}))
    assert body.status_code == 200, body.text
    pose = body.json()["pose"]
    assert abs(pose["yaw_deg"] - 25.0) < 1e-3 and abs(pose["roll_deg"]) < 1e-3


def test_the_outline_shapes_the_prior_fit(client, session, scene):
    image, truth = scene
    outline = silhouette_outline(image, truth)
    session.warm_up(prior=True)  # compiles the prior path the refits below then take
    body = post(client, "api/refit", payload(truth, outline=outline.tolist(), prior=True))
    assert body.status_code == 200, body.text
    on = body.json()
    assert on["prior"] and len(on["outline_error_px"]) == len(outline)
    # The drawn silhouette is the head's own occluding contour: it is met to a pixel or two.
    assert np.median(on["outline_error_px"]) < 2.0
    assert session._last_fit.points.outline.tolist() == outline.tolist()
    v_on = np.asarray(session._last_fit.vertices)
    # The same outline drawn 12 px wider moves the fitted head (same compiled fit).
    wide = outline + 12.0 * np.sign(outline - truth["9.3"]) * [1.0, 0.0]
    body = post(client, "api/refit", payload(truth, outline=wide.tolist(), prior=True))
    assert body.status_code == 200, body.text
    assert np.abs(np.asarray(session._last_fit.vertices) - v_on).max() > 1e-3
    assert np.median(body.json()["outline_error_px"]) > np.median(on["outline_error_px"])
    # Without the prior the outline is carried but not used.
    off = post(client, "api/refit", payload(truth, outline=outline.tolist())).json()
    assert not off["prior"] and off["outline_error_px"] == []


def test_a_failed_refit_leaves_the_server_working(client, scene):
    few = payload(scene[1], names=ANCHOR_NAMES[:2])
    assert post(client, "api/refit", few).status_code == 422
    assert post(client, "api/refit", payload(scene[1])).status_code == 200


# ---------------------------------------------------------------------------- save


def test_save_writes_what_fit_reads(client, session, scene):
    body = payload(scene[1], extra=[{"name": "mole", "vertex": 42, "xy": [100.5, 200.25]}])
    body["view"] = "front"
    body["fix"] = {"yaw_deg": 10.0}
    r = post(client, "api/save", body)
    assert r.status_code == 200, r.text
    # the page's prior is off (its default), which `fit` spells --no-prior
    assert r.json()["fit_args"] == ["--fix yaw_deg=10", "--no-prior"]
    saved = read_points(session.points_path, image_size=SIZE)
    assert saved.view == "front"
    assert dict(zip(saved.names, saved.xy.tolist(), strict=True)) == body["points"]
    assert [(e.name, e.vertex, list(e.xy)) for e in saved.extra] == [("mole", 42, [100.5, 200.25])]
    assert set(json.loads(session.points_path.read_text())) == {"points", "extra", "view"}


def test_save_writes_the_outline_as_fit_reads_it(client, session, scene):
    outline = [[60.0, 200.5], [80.0, 330.0], [200.0, 420.0], [320.0, 330.25], [340.0, 200.0]]
    r = post(client, "api/save", payload(scene[1], outline=outline, prior=True))
    assert r.status_code == 200, r.text
    assert r.json()["fit_args"] == []  # the prior on, as `fit` runs it by default
    on_disk = json.loads(session.points_path.read_text())
    assert on_disk["outline"] == outline  # in the order drawn
    np.testing.assert_array_equal(read_points(session.points_path).outline, outline)
    # Saving again without one removes it (a file without an outline has no such key).
    assert post(client, "api/save", payload(scene[1])).status_code == 200
    assert "outline" not in json.loads(session.points_path.read_text())


def test_save_never_replaces_a_file_without_asking(client, session, scene):
    old = FeaturePoints(("2.1",), np.array([[1.0, 2.0]]))
    session.points_path.write_text(old.to_json())
    before = session.points_path.read_text()
    r = post(client, "api/save", payload(scene[1]))
    assert r.status_code == 409 and r.json()["exists"] is True
    assert "exists" in r.json()["error"]
    assert session.points_path.read_text() == before
    r = post(client, "api/save", {**payload(scene[1]), "overwrite": True})
    assert r.status_code == 200
    assert read_points(session.points_path).names == ANCHOR_NAMES
    # Once confirmed, the session's own file is saved again without asking.
    moved = payload(scene[1])
    moved["points"]["2.1"][1] += 3.0
    assert post(client, "api/save", moved).status_code == 200
    assert post(client, "api/save", {**moved, "overwrite": "yes"}).status_code == 400
    # No temporary files are left beside it.
    assert sorted(p.name for p in session.points_path.parent.iterdir()) == ["drawing.points.json"]


def test_save_refuses_bad_points(client, session, scene):
    few = payload(scene[1], names=ANCHOR_NAMES[:3])
    assert post(client, "api/save", few).status_code == 422
    assert not session.points_path.exists()


def test_save_without_a_points_file(scene, head):
    c = TestClient(create_app(EditSession(scene[0], head=head), TOKEN))
    r = post(c, "api/save", payload(scene[1]))
    assert r.status_code == 409 and "--points" in r.json()["error"]
    r = post(c, "api/export", payload(scene[1]))
    assert r.status_code == 409 and "--out" in r.json()["error"]


# -------------------------------------------------------------------------- export


@pytest.mark.slow
def test_export_runs_the_full_fit(client, session, scene):
    from kabuki_jax.export import OUTPUT_FILES

    session.out_dir.mkdir()
    (session.out_dir / "face.glb").write_bytes(b"old")
    r = post(client, "api/export", payload(scene[1]))
    assert r.status_code == 409 and "face.glb" in r.json()["error"]
    assert (session.out_dir / "face.glb").read_bytes() == b"old"
    r = post(client, "api/export", {**payload(scene[1]), "overwrite": True})
    assert r.status_code == 200, r.text
    assert sorted(p.name for p in session.out_dir.iterdir()) == sorted(OUTPUT_FILES)
    summary = json.loads((session.out_dir / "fit.json").read_text())
    assert summary["given_points"] == list(ANCHOR_NAMES)
    assert max(summary["fit_error_px"].values()) < 0.05


# ------------------------------------------------------------------------ Kumadori


def test_kumadori_endpoints(client, session, scene):
    assert client.get(url("api/kumadori.png")).status_code == 200
    r = post(client, "api/kumadori/suggest", {"points": {}})
    assert r.status_code == 200
    sug = r.json()["fdps"]
    assert {"3.12", "9.3", "2.1"} <= set(sug) and "11.4" not in sug  # face part only
    xy = np.asarray(list(sug.values()))
    assert (xy >= 0).all() and (xy[:, 0] <= 260).all() and (xy[:, 1] <= 300).all()
    # Frontal parameterisation: the subject's right eye is on the sheet's left, chin lowest.
    assert sug["3.12"][0] < sug["9.3"][0] < sug["3.7"][0] and sug["2.1"][1] > sug["9.3"][1]
    # Two placed points fix the similarity: the suggestions pass through them.
    placed = {"3.12": [70.0, 110.0], "3.7": [190.0, 112.0]}
    sug2 = post(client, "api/kumadori/suggest", {"points": placed}).json()["fdps"]
    for n, p in placed.items():
        np.testing.assert_allclose(sug2[n], p, atol=1e-6)
    pts = {n: sug2[n] for n in ("3.12", "3.7", "9.3", "8.4", "8.3", "2.1")}
    r = post(client, "api/kumadori/save", {"points": pts, "view": "front"})
    assert r.status_code == 200, r.text
    back = read_points(session.kumadori_points_path, image_size=(260, 300))
    assert dict(zip(back.names, back.xy.tolist(), strict=True)) == pts
    assert post(client, "api/kumadori/save", {"points": pts}).status_code == 200  # confirmed
    r = post(client, "api/kumadori/save", {"points": {"3.12": [999.0, 1.0]}})
    assert r.status_code == 422
    r = post(client, "api/kumadori/save", {"points": pts, "prior": True})
    assert r.status_code == 400 and "take no 'prior'" in r.json()["error"]
    r = post(client, "api/kumadori/save", {"points": pts, "fix": {"yaw_deg": 1}})
    assert r.status_code == 400 and "take no 'fix'" in r.json()["error"]


def test_kumadori_needs_a_makeup_image(scene, head):
    c = TestClient(create_app(EditSession(scene[0], head=head), TOKEN))
    assert c.get(url("api/kumadori.png")).status_code == 404
    assert post(c, "api/kumadori/suggest", {"points": {}}).status_code == 404
    assert post(c, "api/kumadori/preview", {"points": {}}).status_code == 404


@pytest.mark.slow
def test_kumadori_preview_maps_the_makeup_onto_the_fit(client, session, scene):
    import trimesh

    pts = {"points": {}}
    r = post(client, "api/kumadori/preview", {"points": {"3.12": [70.0, 110.0]}})
    assert r.status_code == 422  # too few points
    sug = post(client, "api/kumadori/suggest", pts).json()["fdps"]
    six = {"points": {n: sug[n] for n in ANCHOR_NAMES}, "view": "front"}
    r = post(client, "api/kumadori/preview", six)
    assert r.status_code == 409 and "fit the drawing first" in r.json()["error"]
    assert post(client, "api/refit", payload(scene[1])).status_code == 200
    r = post(client, "api/kumadori/preview", six)
    assert r.status_code == 200, r.text
    glb = client.get(url(f"api/fit/{r.json()['fit']}.glb")).content
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    tex = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
    # The red band of the sheet shows up in the face's texture, over the white base.
    red = (tex[:, :, 0] > 150) & (tex[:, :, 1] < 90) & (tex[:, :, 2] < 90)
    assert red.mean() > 0.002
