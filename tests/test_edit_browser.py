"""The editor in a real browser: Debian's chromium (headless, WebGL) driven by Playwright.

One page, started from ``kabuki-jax edit``'s own arguments (``--kumadori`` included), goes
through the issue's steps in order: load, click the six anchors, drag a marker (the saved JSON
moves by the dragged amount, the 3D canvas re-renders), undo, a failing refit shown in the page,
the confirmation before an existing points file is replaced, a point added in 3D, the drawn
outline (click, drag, insert, delete, undo, save) and the Kumadori tab (drag the suggested
points onto the make-up sheet, save them). Skips only when chromium (or Playwright) is absent;
CI installs both.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium")
if CHROMIUM is None:
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )
playwright = pytest.importorskip("playwright.sync_api")

from test_edit_helpers import ANCHOR_NAMES, drawing, silhouette_outline  # noqa: E402

from kabuki_jax.edit import EditServer  # noqa: E402
from kabuki_jax.edit._cli import add_parser, session_from_args  # noqa: E402
from kabuki_jax.io import FeaturePoints, read_points, write_image  # noqa: E402

ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# The tests share one page and build on each other (numbered in order): under pytest-xdist they
# must all run on one worker (`--dist loadfile`, in pyproject.toml's addopts).
FIT_TIMEOUT_MS = 240_000  # the first fit compiles (tens of seconds on 2 shared cores)


def _makeup_sheet() -> np.ndarray:
    """A white sheet with red bands, as a Kumadori make-up drawing is."""
    sheet = np.full((300, 260, 3), 255, np.uint8)
    sheet[90:120, 30:230] = (200, 30, 30)
    sheet[180:200, 70:190] = (200, 30, 30)
    return sheet


def _session(tmp):
    """The session `kabuki-jax edit d.png --kumadori makeup.png ...` serves."""
    import argparse

    image, truth = drawing()
    write_image(tmp / "d.png", image)
    write_image(tmp / "makeup.png", _makeup_sheet())
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    argv = ["edit", tmp / "d.png", "--out", tmp / "fit", "--kumadori", tmp / "makeup.png"]
    args = parser.parse_args([str(a) for a in argv])
    return session_from_args(args), truth


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    session, truth = _session(tmp_path_factory.mktemp("edit"))
    assert session.points_path.name == "d.points.json"
    assert session.kumadori_points_path.name == "makeup.points.json"
    session.warm_up()
    server = EditServer(session).start()
    pw = playwright.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url)
    yield {"page": page, "truth": truth, "session": session, "errors": errors, "server": server}
    assert not errors, errors
    browser.close()
    pw.stop()
    server.stop()


def _to_screen(page, xy):
    svg = page.locator('[data-testid="drawing"]')
    box = svg.bounding_box()
    s, tx, ty = (float(svg.get_attribute(f"data-{k}")) for k in ("scale", "tx", "ty"))
    return box["x"] + tx + s * xy[0], box["y"] + ty + s * xy[1], s


def _wait_fits(page, n):
    page.wait_for_selector(f'.kj-editor[data-fits="{n}"]', timeout=FIT_TIMEOUT_MS)


def _marker(page, name):
    return page.locator(f'.kj-marker[data-name="{name}"]')


def _canvas_pixels(page) -> np.ndarray:
    import cv2

    png = page.locator(".kj-3d-canvas").screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)


def test_1_anchors_then_every_fdp(env):
    page, truth = env["page"], env["truth"]
    page.wait_for_selector('[data-testid="anchor-name"]', timeout=30_000)
    neutral = _canvas_pixels(page)
    for i, name in enumerate(ANCHOR_NAMES):
        assert page.locator('[data-testid="anchor-name"]').text_content().startswith(name)
        x, y, _ = _to_screen(page, truth[name])
        page.mouse.click(x, y)
        if i < len(ANCHOR_NAMES) - 1:
            assert _marker(page, name).get_attribute("data-kind") == "placed"
    _wait_fits(page, 1)
    assert page.locator('[data-testid="guide"]').is_hidden()
    assert page.locator(".kj-editor").get_attribute("data-refit") == "ok"
    # Every FDP of the head is now a marker; the placed ones are where they were clicked.
    n_markers = page.locator(".kj-marker").count()
    assert n_markers >= 70
    assert page.locator('.kj-marker[data-kind="hidden"]').count() > 0
    cx = float(_marker(page, "9.3").get_attribute("cx"))
    assert abs(cx - truth["9.3"][0]) < 0.5 / float(
        page.locator('[data-testid="drawing"]').get_attribute("data-scale")
    )
    # A suggested marker sits at the head's projection, near the drawing's own point.
    sx, sy = (float(_marker(page, "3.8").get_attribute(k)) for k in ("cx", "cy"))
    assert np.hypot(sx - truth["3.8"][0], sy - truth["3.8"][1]) < 3.0
    # Hovering names the point; hidden points can be switched off.
    _marker(page, "3.8").hover()
    assert page.locator('[data-testid="hover"]').text_content().startswith("3.8: inner corner")
    page.locator('[data-testid="show-hidden"]').uncheck()
    assert page.locator('.kj-marker[data-kind="hidden"]').count() == 0
    assert page.locator(".kj-marker").count() < n_markers
    page.locator('[data-testid="show-hidden"]').check()
    # The 3D view shows the fitted, textured face instead of the neutral head.
    assert np.abs(_canvas_pixels(page) - neutral).mean() > 1.0
    assert not env["errors"]


def test_2_drag_moves_the_saved_point_and_rerenders(env):
    page, truth, session = env["page"], env["truth"], env["session"]
    before = _canvas_pixels(page)
    x, y, s = _to_screen(page, truth["9.3"])
    dx, dy = 36.0, -22.0
    fits = int(page.locator(".kj-editor").get_attribute("data-fits"))
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 7):
        page.mouse.move(x + dx * k / 6, y + dy * k / 6)
    page.mouse.up()
    _wait_until_fits_above(page, fits)
    latency = float(page.locator(".kj-editor").get_attribute("data-latency"))
    after = _canvas_pixels(page)
    assert np.abs(after - before).mean() > 0.05, "the 3D view did not re-render"
    # Save: the JSON holds the dragged point moved by the dragged amount, the rest unchanged.
    page.locator('[data-testid="save"]').click()
    page.wait_for_selector('.kj-editor[data-saved="1"]', timeout=30_000)
    saved = read_points(session.points_path)
    got = dict(zip(saved.names, saved.xy.tolist(), strict=True))
    assert set(got) == set(ANCHOR_NAMES)
    np.testing.assert_allclose(
        got["9.3"], [truth["9.3"][0] + dx / s, truth["9.3"][1] + dy / s], atol=0.6 / s + 1e-3
    )
    for n in ANCHOR_NAMES[:-1]:
        if n != "9.3":
            np.testing.assert_allclose(got[n], truth[n], atol=0.6 / s + 1e-3)
    print(f"browser refit latency after the drag: {latency:.0f} ms")


def _wait_until_fits_above(page, n, timeout_ms=FIT_TIMEOUT_MS):
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_ms / 1e3:
        root = page.locator(".kj-editor")
        if int(root.get_attribute("data-fits") or 0) > n and root.get_attribute("data-refit"):
            if page.locator(".kj-editor").get_attribute("data-refit") in ("ok", "error"):
                return
        page.wait_for_timeout(50)
    raise AssertionError("no refit finished in time")


def test_3_undo_restores_the_point_and_redo_moves_it_again(env):
    page, truth = env["page"], env["truth"]
    moved = float(_marker(page, "9.3").get_attribute("cx"))
    fits = int(page.locator(".kj-editor").get_attribute("data-fits"))
    page.locator('[data-testid="undo"]').click()
    assert float(_marker(page, "9.3").get_attribute("cx")) == pytest.approx(
        truth["9.3"][0], abs=1e-4
    )
    _wait_until_fits_above(page, fits)
    page.locator('[data-testid="redo"]').click()
    assert float(_marker(page, "9.3").get_attribute("cx")) == pytest.approx(moved, abs=1e-6)
    page.locator('[data-testid="undo"]').click()


def test_4_a_failed_refit_is_shown_and_the_page_recovers(env):
    page = env["page"]
    for name in ANCHOR_NAMES[:3]:
        fits = int(page.locator(".kj-editor").get_attribute("data-fits"))
        _marker(page, name).dispatch_event("pointerdown")  # select it without a drag
        _marker(page, name).dispatch_event("pointerup")
        page.locator('[data-testid="delete"]').click()
        _wait_until_fits_above(page, fits)
    msg = page.locator('[data-testid="message"]')
    assert msg.get_attribute("data-kind") == "error"
    assert "Refit failed" in msg.text_content() and "at least 4" in msg.text_content()
    for _ in range(3):
        page.locator('[data-testid="undo"]').click()
    _wait_until_fits_above(page, int(page.locator(".kj-editor").get_attribute("data-fits")) - 1)
    page.wait_for_selector('.kj-editor[data-refit="ok"]', timeout=FIT_TIMEOUT_MS)
    assert msg.get_attribute("data-kind") != "error"


def test_5_an_existing_file_is_replaced_only_after_confirming(env):
    page, session = env["page"], env["session"]
    other = session.points_path.with_name("other.points.json")
    other.write_text(FeaturePoints(("2.1",), np.array([[1.0, 2.0]])).to_json())
    session.points_path = other  # a file this session has not written
    asked: list[str] = []

    def dismiss(d):
        asked.append(d.message)
        d.dismiss()

    page.once("dialog", dismiss)
    page.locator('[data-testid="save"]').click()
    page.wait_for_timeout(500)
    assert asked and "exists" in asked[0]
    assert json.loads(other.read_text())["points"] == {"2.1": [1.0, 2.0]}
    page.once("dialog", lambda d: d.accept())
    page.locator('[data-testid="save"]').click()
    page.wait_for_selector('.kj-editor[data-saved="2"]', timeout=30_000)
    assert read_points(other).names == ANCHOR_NAMES
    assert not env["errors"]


def test_6_add_a_point_picked_on_the_3d_head(env):
    page = env["page"]
    fits = int(page.locator(".kj-editor").get_attribute("data-fits"))
    page.locator('[data-testid="add-point"]').click()
    box = page.locator(".kj-3d-canvas").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] * 0.45)
    extra = page.locator('.kj-marker[data-kind="extra"]')
    assert extra.count() == 1
    assert extra.get_attribute("data-name") == "extra1"
    _wait_until_fits_above(page, fits)
    assert page.locator(".kj-editor").get_attribute("data-refit") == "ok"
    page.locator('[data-testid="save"]').click()
    page.wait_for_selector('.kj-editor[data-saved="3"]', timeout=30_000)
    saved = read_points(env["session"].points_path)
    assert [e.name for e in saved.extra] == ["extra1"]
    assert 0 <= saved.extra[0].vertex < len(env["session"].head.vertices)
    assert not env["errors"]


def _drag(page, x, y, dx, dy, steps=6):
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(x + dx * k / steps, y + dy * k / steps)
    page.mouse.up()


def _xy(marker):
    return [float(marker.get_attribute("cx")), float(marker.get_attribute("cy"))]


def _outline_markers(page):
    return page.locator('.kj-marker[data-kind="outline"]')


def _wait_idle(page, fits):
    _wait_until_fits_above(page, fits)
    page.wait_for_selector('.kj-editor[data-busy="0"]', timeout=FIT_TIMEOUT_MS)


def test_7_draw_drag_and_delete_the_outline(env):
    page, truth, session = env["page"], env["truth"], env["session"]
    root = page.locator(".kj-editor")
    placed = {n: _xy(_marker(page, n)) for n in ANCHOR_NAMES}
    page.locator('[data-testid="outline-mode"]').click()
    assert page.locator('[data-testid="outline-bar"]').is_visible()
    # Click five points down the drawn jaw line, in order (point markers there take no clicks).
    drawn = silhouette_outline(session.image, truth, k=5)
    for xy in drawn:
        fits = int(root.get_attribute("data-fits"))
        x, y, s = _to_screen(page, xy)
        page.mouse.click(x, y)
    tol = 0.6 / s + 1e-3
    _wait_idle(page, fits)
    assert _outline_markers(page).count() == 5
    line = page.locator('[data-testid="outline-line"]').get_attribute("points").split()
    np.testing.assert_allclose([[float(v) for v in p.split(",")] for p in line], drawn, atol=tol)
    # The clicks drew the outline and moved no point.
    for n in ANCHOR_NAMES:
        assert _xy(_marker(page, n)) == placed[n]
    # The refit got the outline, in order.
    np.testing.assert_allclose(session._last_fit.points.outline, drawn, atol=tol)
    # A click on a segment inserts a vertex there.
    fits = int(root.get_attribute("data-fits"))
    mid = (drawn[1] + drawn[2]) / 2
    page.mouse.click(*_to_screen(page, mid)[:2])
    assert _outline_markers(page).count() == 6
    np.testing.assert_allclose(_xy(_marker(page, "outline:2")), mid, atol=tol)
    # Drag a vertex.
    x, y, s = _to_screen(page, drawn[0])
    _drag(page, x, y, 15.0, -10.0)
    moved = drawn[0] + np.array([15.0, -10.0]) / s
    np.testing.assert_allclose(_xy(_marker(page, "outline:0")), moved, atol=tol)
    _wait_idle(page, fits)
    expected = np.vstack([moved, drawn[1], mid, drawn[2:]])
    np.testing.assert_allclose(session._last_fit.points.outline, expected, atol=tol)
    # Delete one, undo brings it back, redo deletes it again.
    _marker(page, "outline:4").dispatch_event("pointerdown")
    _marker(page, "outline:4").dispatch_event("pointerup")
    page.locator('[data-testid="delete"]').click()
    assert _outline_markers(page).count() == 5
    page.locator('[data-testid="undo"]').click()
    assert _outline_markers(page).count() == 6
    np.testing.assert_allclose(_xy(_marker(page, "outline:4")), expected[4], atol=tol)
    page.locator('[data-testid="redo"]').click()
    assert _outline_markers(page).count() == 5
    page.locator('[data-testid="undo"]').click()
    # The identity-prior switch sends the outline to a prior fit (intercepted here: the
    # prior's own fit is the API tests' business, and compiling it would take a minute).
    sent: list[dict] = []

    def stop(route):
        sent.append(route.request.post_data_json)
        route.fulfill(status=422, json={"error": "stopped by the test"})

    page.route("**/api/refit", stop)
    page.locator('[data-testid="prior"]').check()
    page.wait_for_selector('.kj-editor[data-refit="error"]', timeout=30_000)
    page.unroute("**/api/refit")
    assert sent[-1]["prior"] is True
    np.testing.assert_allclose(sent[-1]["outline"], expected, atol=tol)
    assert "stopped by the test" in page.locator('[data-testid="message"]').text_content()
    fits = int(root.get_attribute("data-fits"))
    page.locator('[data-testid="prior"]').uncheck()
    _wait_idle(page, fits)
    assert root.get_attribute("data-refit") == "ok"
    # Save: the "outline" key holds the vertices in order, as `fit` reads them.
    page.locator('[data-testid="outline-mode"]').click()  # done drawing
    assert page.locator('[data-testid="outline-bar"]').is_hidden()
    saved_n = int(root.get_attribute("data-saved"))
    page.locator('[data-testid="save"]').click()
    page.wait_for_selector(f'.kj-editor[data-saved="{saved_n + 1}"]', timeout=30_000)
    saved = read_points(session.points_path)
    np.testing.assert_allclose(saved.outline, expected, atol=tol)
    assert saved.names == ANCHOR_NAMES


def test_8_the_kumadori_tab_places_and_saves_the_makeup_points(env):
    page, session = env["page"], env["session"]
    page.locator('[data-testid="tab-kumadori"]').click()
    page.wait_for_selector('.kj-marker[data-kind="suggested"]', timeout=30_000)
    assert page.locator('[data-testid="drawing"] image').first.get_attribute("width") == "260"
    assert page.locator('.kj-marker[data-kind="outline"]').count() == 0  # the drawing's
    moves = {"3.12": (12.0, 8.0), "3.7": (-10.0, 6.0), "9.3": (4.0, -9.0), "2.1": (0.0, 14.0)}
    want = {}
    for name, (dx, dy) in moves.items():
        m = page.locator(f'.kj-marker[data-name="{name}"]')
        xy = _xy(m)
        x, y, s = _to_screen(page, xy)
        _drag(page, x, y, dx, dy)
        want[name] = [xy[0] + dx / s, xy[1] + dy / s]
        assert m.get_attribute("data-kind") == "placed"
        page.wait_for_timeout(100)  # the suggestions follow the placed points
    page.locator('[data-testid="k-save"]').click()
    msg = page.locator('[data-testid="message"]')
    page.wait_for_selector('.kj-editor[data-ksaved="1"]', timeout=30_000)
    assert msg.text_content().startswith("Saved 4 make-up points")
    assert "makeup.points.json" in msg.text_content()
    saved = read_points(session.kumadori_points_path, image_size=(260, 300))
    got = dict(zip(saved.names, saved.xy.tolist(), strict=True))
    assert set(got) == set(moves)
    for name in moves:
        np.testing.assert_allclose(got[name], want[name], atol=0.6 / s + 1e-3)
    # Preview: the make-up, mapped through the MRBF, textures the fitted face in the 3D view.
    before = _canvas_pixels(page)
    page.locator('[data-testid="k-preview"]').click()
    page.wait_for_selector('.kj-editor[data-kpreview="1"]', timeout=FIT_TIMEOUT_MS)
    after = _canvas_pixels(page)
    assert np.abs(after - before).mean() > 1.0
    b, g, r = (after[:, :, c] for c in range(3))  # OpenCV's BGR
    assert ((r > 150) & (g < 90) & (b < 90)).sum() > 50, "no red make-up on the face"
    # Undo works on the sheet too; back on the drawing, its own points are untouched.
    page.locator('[data-testid="undo"]').click()
    assert page.locator('.kj-marker[data-name="2.1"]').get_attribute("data-kind") == "suggested"
    page.locator('[data-testid="tab-drawing"]').click()
    assert _outline_markers(page).count() == 6
    assert not env["errors"]
