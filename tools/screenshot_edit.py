"""Screenshots of `kabuki-jax edit` for docs/, and the page's refit latency, in chromium.

    python tools/screenshot_edit.py [--print ../shared/data/prints/sharaku_oniji_met37358.jpg]

On the Sharaku print (its hand points from tests/data): clicks the six anchors, drags seven
markers to their hand-placed spots in steps (recording the page's round trip of each refit,
request → GLB shown), draws the print's face outline in outline mode with the identity prior on,
orbits the 3D view, and places the demo's Kumadori sheet (kabuki_jax.demo.draw_kumadori) points
in the Kumadori tab with the make-up previewed on the face. Writes docs/edit_anchors.png,
edit_page.png, edit_outline.png, edit_3d.png and edit_kumadori.png. Float32, as users run it.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

from kabuki_jax.demo import draw_kumadori
from kabuki_jax.edit import EditServer, EditSession
from kabuki_jax.io import read_image, read_points

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
LONG = 240_000  # ms: a first compile on two shared cores


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--print", type=Path, default=ROOT.parent / "shared/data/prints/sharaku_oniji_met37358.jpg"
    )
    args = ap.parse_args()
    image = read_image(args.print)
    truth = read_points(ROOT / "tests/data/sharaku_oniji_met37358.points.json")
    xy = dict(zip(truth.names, truth.xy.tolist(), strict=True))
    makeup = draw_kumadori(size=(420, 420))
    kxy = dict(zip(makeup.points.names, makeup.points.xy.tolist(), strict=True))
    scratch = Path(tempfile.mkdtemp())
    session = EditSession(
        image,
        image_name=args.print.name,
        kumadori=makeup.image,
        kumadori_points_path=scratch / "kumadori.points.json",
    )
    session.warm_up(prior=True)
    server = EditServer(session).start()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 860})
        page.goto(server.url)
        page.wait_for_selector('[data-testid="anchor-name"]')
        svg = page.locator('[data-testid="drawing"]')
        root = page.locator(".kj-editor")

        def screen(p):
            box = svg.bounding_box()
            s, tx, ty = (float(svg.get_attribute(f"data-{k}")) for k in ("scale", "tx", "ty"))
            return box["x"] + tx + s * p[0], box["y"] + ty + s * p[1]

        def drag_marker(name, target):
            m = page.locator(f'.kj-marker[data-name="{name}"]')
            x, y = screen([float(m.get_attribute("cx")), float(m.get_attribute("cy"))])
            tx, ty = screen(target)
            page.mouse.move(x, y)
            page.mouse.down()
            for k in range(1, 9):  # a slow drag: refits run while the marker moves
                page.mouse.move(x + (tx - x) * k / 8, y + (ty - y) * k / 8)
                page.wait_for_timeout(40)
            page.mouse.up()
            page.wait_for_timeout(200)

        def idle():
            page.wait_for_timeout(300)
            page.wait_for_selector('.kj-editor[data-busy="0"]', timeout=LONG)

        for name in ("3.12", "3.7"):
            page.mouse.click(*screen(xy[name]))
        page.mouse.move(5, 5)
        page.screenshot(path=str(DOCS / "edit_anchors.png"))
        for name in ("9.3", "8.4", "8.3", "2.1"):
            page.mouse.click(*screen(xy[name]))
        page.wait_for_selector('.kj-editor[data-fits="1"]', timeout=LONG)
        first = len(root.get_attribute("data-latencies").split())
        for name in ("3.8", "3.11", "4.4", "4.2", "10.4", "11.1", "9.2"):
            drag_marker(name, xy[name])
            idle()
        latencies = [float(t) for t in root.get_attribute("data-latencies").split()][first:]
        # Zoom on the face (the wheel zooms about the cursor), as one works on it: the whole
        # outline stays in view (a click above the drawing's panel would land on the toolbar).
        fx, fy = screen(truth.outline.mean(0).tolist())
        page.mouse.move(fx, fy)
        for _ in range(3):
            page.mouse.wheel(0, -120)
        m = page.locator(".kj-marker[data-name='3.8']")
        page.mouse.move(*screen([float(m.get_attribute("cx")), float(m.get_attribute("cy"))]))
        page.wait_for_timeout(100)
        page.screenshot(path=str(DOCS / "edit_page.png"))
        # The outline: the print's face contour clicked in order, with the identity prior on.
        page.locator('[data-testid="prior"]').check()
        idle()
        page.locator('[data-testid="outline-mode"]').click()
        for i, p in enumerate(truth.outline.tolist()):
            page.mouse.click(*screen(p))
            page.wait_for_timeout(30)
            n = page.locator('.kj-marker[data-kind="outline"]').count()
            assert n == i + 1, f"outline click {i} at {p} was not taken"
        idle()
        page.mouse.move(5, 5)
        page.screenshot(path=str(DOCS / "edit_outline.png"))
        page.locator('[data-testid="outline-mode"]').click()
        # The 3D view, orbited to three-quarters.
        canvas = page.locator(".kj-3d-canvas")
        box = canvas.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx - 45, cy + 8, steps=8)
        page.mouse.up()
        page.wait_for_timeout(200)
        top = page.locator(".kj-3d").bounding_box()
        low = page.locator('[data-testid="numbers"]').bounding_box()
        side = page.locator(".kj-right").bounding_box()
        clip = {
            "x": side["x"],
            "y": top["y"] - 6,
            "width": side["width"],
            "height": low["y"] + low["height"] - top["y"] + 12,
        }
        page.screenshot(path=str(DOCS / "edit_3d.png"), clip=clip)
        # Kumadori: drag the suggested points to where the sheet has them, then preview.
        page.locator('[data-testid="tab-kumadori"]').click()
        page.wait_for_selector('.kj-marker[data-kind="suggested"]')
        for name in ("3.12", "3.7", "9.3", "8.4", "8.3", "2.1", "4.4", "4.3"):
            if name in kxy:
                drag_marker(name, kxy[name])
                page.wait_for_timeout(150)
        page.locator('[data-testid="k-save"]').click()
        page.wait_for_selector('.kj-editor[data-ksaved="1"]')
        page.locator('[data-testid="k-preview"]').click()
        page.wait_for_selector('.kj-editor[data-kpreview="1"]', timeout=LONG)
        page.mouse.move(5, 5)
        page.screenshot(path=str(DOCS / "edit_kumadori.png"))
        browser.close()
    server.stop()
    shutil.rmtree(scratch)
    print(
        "page refit round trips (ms):",
        [round(t) for t in latencies],
        "median",
        round(statistics.median(latencies)),
    )


if __name__ == "__main__":
    main()
