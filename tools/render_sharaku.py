"""Fit the Sharaku print and the demo drawings, and render the result figures into ``docs/``.

``docs/sharaku_preview_{front,three_quarter,side}.png``: the face reconstructed from Tōshūsai
Sharaku's *Ōtani Oniji III as Yakko Edobei* (Met 37358) with its hand-placed feature points;
``docs/sharaku_stages.png``: the stages side by side, in the print's own camera — the print
with the given points (green) and the fitted head's FDPs projected back (red), the registered
generic head over the print, the deformed head, and the textured head;
``docs/demo_fit_{front,profile}.png``: each demo drawing followed by a front / three-quarter /
side strip of the face fitted to it.

The pose, the registration error and the per-point errors are printed for every fit.

Run by hand: ``python tools/render_sharaku.py [--preview-size 512] [--texture-size 1024]
[--skip-demo] [--no-prior] [--out DIR]`` (the print with the pipeline's defaults, the
identity prior included, ``--no-prior``: the registration and RBF alone; the demo drawings as
``kabuki-jax demo`` fits them, without the prior; ``--out``: default docs/).
"""

from __future__ import annotations

import argparse
import pathlib

import cv2
import numpy as np

import kabuki_jax
from kabuki_jax import demo
from kabuki_jax.camera import project
from kabuki_jax.export import preview
from kabuki_jax.io import read_image, read_points
from kabuki_jax.pipeline import DEFAULT
from kabuki_jax.render import camera_from_pose, rasterize, render, save_png

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PRINT = ROOT.parent / "shared" / "data" / "prints" / "sharaku_oniji_met37358.jpg"
POINTS = ROOT / "tests" / "data" / "sharaku_oniji_met37358.points.json"

GIVEN = (20, 150, 60)
FITTED = (210, 30, 30)


def report(label: str, fit) -> None:
    s = fit.summary()
    pose = s["pose"]
    print(
        f"{label}: yaw {pose['yaw_deg']:.1f}°, pitch {pose['pitch_deg']:.1f}°, "
        f"roll {pose['roll_deg']:.1f}°, scale {pose['scale_px_per_unit']:.0f} px/m, "
        f"registration RMS {pose['registration_rms_px']:.2f} px, "
        f"max fit error {max(s['fit_error_px'].values()):.2e} px, {len(s['levels'])} levels"
    )
    reg = s["registration_error_px"]
    per_point = ", ".join(f"{k} {v:.1f}" for k, v in reg.items())
    print(f"  registration error per point (px): {per_point}")


def dots(image: np.ndarray, xy: np.ndarray, colour, *, cross: bool = False) -> np.ndarray:
    out = image.copy()
    r = max(2, round(max(image.shape[:2]) / 160))
    for x, y in np.asarray(xy, np.float64):
        p = (round(float(x)), round(float(y)))
        if cross:
            cv2.drawMarker(out, p, colour, cv2.MARKER_CROSS, 3 * r, max(1, r // 2), cv2.LINE_AA)
        else:
            cv2.circle(out, p, r, colour, -1, cv2.LINE_AA)
    return out


def in_drawing_camera(fit, vertices, *, textured: bool) -> tuple[np.ndarray, np.ndarray]:
    """Render ``vertices`` with the fitted pose at the drawing's size; returns image and mask."""
    h, w = fit.image.shape[:2]
    cam = camera_from_pose(fit.pose, (w, h))
    kw = dict(uvs=fit.head.uvs, texture=fit.texture) if textured else {}
    img = render(vertices, fit.head.faces, cam, ambient=0.45, **kw)
    mask = rasterize(vertices, fit.head.faces, cam).tri_id >= 0
    return img, mask


def stages_figure(fit) -> np.ndarray:
    drawing = fit.image
    projected = fit.projected(fit.names)
    fitted_xy = np.array([projected[n] for n in fit.names])
    panel1 = dots(dots(drawing, fit.image_points, GIVEN), fitted_xy, FITTED, cross=True)

    # The head before the RBF: the generic head, shaped by the identity prior when it ran.
    start = fit.head.vertices if fit.identity is None else fit.identity.vertices
    start = np.asarray(start, np.float64)
    rigid, mask = in_drawing_camera(fit, start, textured=False)
    panel2 = drawing.copy()
    blend = (0.45 * drawing + 0.55 * rigid).astype(np.uint8)
    panel2[mask] = blend[mask]
    rigid_xy = np.asarray(project(fit.pose, start[fit.vertex_index]))
    panel2 = dots(dots(panel2, fit.image_points, GIVEN), rigid_xy, FITTED, cross=True)

    panel3, _ = in_drawing_camera(fit, fit.vertices, textured=False)
    panel4, _ = in_drawing_camera(fit, fit.vertices, textured=True)
    second = "registered generic head" if fit.identity is None else "registered + identity prior"
    titles = ("points: given / fitted", second, "deformed head", "textured")
    panels = []
    for p, t in zip((panel1, panel2, panel3, panel4), titles, strict=True):
        p = p.copy()
        cv2.putText(p, t, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(p, t, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        panels.append(p)
    gap = np.full((drawing.shape[0], 6, 3), 255, np.uint8)
    row = [panels[0]]
    for p in panels[1:]:
        row += [gap, p]
    return np.concatenate(row, axis=1)


def strip(fit, size: int) -> np.ndarray:
    """The drawing (scaled to the strip's height) followed by three views of the fitted head."""
    h, w = fit.image.shape[:2]
    drawing = cv2.resize(fit.image, (round(w * size / h), size), interpolation=cv2.INTER_AREA)
    views = [preview(fit, v, size) for v in ("front", "three_quarter", "side")]
    return np.concatenate([drawing, *views], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preview-size", type=int, default=512)
    ap.add_argument("--texture-size", type=int, default=1024)
    ap.add_argument("--skip-demo", action="store_true", help="only the Sharaku figures")
    ap.add_argument(
        "--prior",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the identity prior for the print (default: on, as fit_drawing)",
    )
    ap.add_argument("--out", type=pathlib.Path, default=DOCS, help="where the PNGs go")
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    identity = DEFAULT if args.prior else None

    if PRINT.exists():
        fit = kabuki_jax.fit_drawing(
            read_image(PRINT),
            read_points(POINTS),
            texture=kabuki_jax.TextureSettings(size=args.texture_size),
            identity=identity,
        )
        report("sharaku", fit)
        for view in ("front", "three_quarter", "side"):
            save_png(out / f"sharaku_preview_{view}.png", preview(fit, view, args.preview_size))
        save_png(out / "sharaku_stages.png", stages_figure(fit))
    else:
        print(f"sharaku: skipped ({PRINT} is absent)")

    for view in () if args.skip_demo else ("front", "profile"):
        d = demo.draw_kabuki(view)
        fit = kabuki_jax.fit_drawing(
            d.image,
            d.points,
            head=kabuki_jax.load_head("makehuman"),  # as the demo: its actor's head,
            texture=kabuki_jax.TextureSettings(size=args.texture_size),
            identity=None,  # and no prior (`kabuki-jax demo` fits without it)
        )
        true = np.asarray(d.pose.yaw_pitch_roll_deg())
        print(f"demo {view}: true yaw {true[0]:.1f}°, pitch {true[1]:.1f}°, roll {true[2]:.1f}°")
        report(f"demo {view}", fit)
        save_png(out / f"demo_fit_{view}.png", strip(fit, args.preview_size * 3 // 4))


if __name__ == "__main__":
    main()
