"""Screenshots of `kabuki-jax edit` for docs/, and the page's refit latency, in chromium.

    python tools/screenshot_edit.py [--print ../shared/data/prints/sharaku_oniji_met37358.jpg]

Clicks the six anchors of the Sharaku print (from tests/data), drags the nose tip in steps,
records the page's round-trip time of each refit (request → GLB shown), and writes
docs/edit_anchors.png and docs/edit_page.png. Float32, as users run it.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
from pathlib import Path

from playwright.sync_api import sync_playwright

from kabuki_jax.edit import EditServer, EditSession
from kabuki_jax.io import read_image, read_points

ROOT = Path(__file__).resolve().parent.parent
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--print", type=Path, default=ROOT.parent / "shared/data/prints/sharaku_oniji_met37358.jpg"
    )
    args = ap.parse_args()
    image = read_image(args.print)
    truth = read_points(ROOT / "tests/data/sharaku_oniji_met37358.points.json")
    xy = dict(zip(truth.names, truth.xy.tolist(), strict=True))
    session = EditSession(image, image_name=args.print.name)
    session.warm_up()
    server = EditServer(session).start()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 860})
        page.goto(server.url)
        page.wait_for_selector('[data-testid="anchor-name"]')
        svg = page.locator('[data-testid="drawing"]')

        def screen(p):
            box = svg.bounding_box()
            s, tx, ty = (float(svg.get_attribute(f"data-{k}")) for k in ("scale", "tx", "ty"))
            return box["x"] + tx + s * p[0], box["y"] + ty + s * p[1]

        for name in ("3.12", "3.7"):
            page.mouse.click(*screen(xy[name]))
        page.screenshot(path=str(ROOT / "docs/edit_anchors.png"))
        for name in ("9.3", "8.4", "8.3", "2.1"):
            page.mouse.click(*screen(xy[name]))
        page.wait_for_selector('.kj-editor[data-fits="1"]', timeout=240_000)
        root = page.locator(".kj-editor")
        first = len(root.get_attribute("data-latencies").split())
        for name in ("3.8", "3.11", "4.4", "4.2", "10.4", "11.1", "9.2"):
            m = page.locator(f'.kj-marker[data-name="{name}"]')
            x, y = screen([float(m.get_attribute("cx")), float(m.get_attribute("cy"))])
            tx, ty = screen(xy[name])
            page.mouse.move(x, y)
            page.mouse.down()
            for k in range(1, 9):  # a slow drag: refits run while the marker moves
                page.mouse.move(x + (tx - x) * k / 8, y + (ty - y) * k / 8)
                page.wait_for_timeout(40)
            page.mouse.up()
            page.wait_for_timeout(200)
            page.wait_for_selector('.kj-editor[data-busy="0"]', timeout=60_000)
        latencies = [float(t) for t in root.get_attribute("data-latencies").split()][first:]
        # Zoom on the face (the wheel zooms about the cursor), as one works on it.
        fx, fy = screen(xy["9.2"])
        page.mouse.move(fx, fy)
        for _ in range(4):
            page.mouse.wheel(0, -120)
        page.locator(".kj-marker[data-name='3.8']").hover()
        page.screenshot(path=str(ROOT / "docs/edit_page.png"))
        browser.close()
    server.stop()
    print(
        "page refit round trips (ms):",
        [round(t) for t in latencies],
        "median",
        round(statistics.median(latencies)),
    )


if __name__ == "__main__":
    main()
