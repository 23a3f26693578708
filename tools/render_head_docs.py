"""Render the generic head's documentation figures into ``docs/``.

``docs/head_fdp_{front,three_quarter,side}.png``: the head with every visible MPEG-4 feature
point labelled (points hidden behind the surface, e.g. the teeth and tongue, are left out);
``docs/head_regions.png``: the influence regions (front and three-quarter view) and, on the
right, the ``face_part`` mask.

``--head ict`` renders the ICT head instead, to ``docs/ict_head_*.png``, plus
``docs/ict_head_ibug68.png`` (its 68 iBUG landmarks); ``docs/head_ibug68.png`` is the MakeHuman
head's iBUG map.

Run by hand: ``python tools/render_head_docs.py [--size 1200] [--head makehuman|ict]``.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from kabuki_jax.face import load_head
from kabuki_jax.render import draw_labels, render, save_png, view_camera

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"

REGION_COLOURS = {
    "ears": (0.85, 0.35, 0.35),
    "eyes": (0.30, 0.75, 0.30),
    "mouth": (0.25, 0.35, 0.85),
    "nose": (0.90, 0.85, 0.30),
    "brows": (0.80, 0.30, 0.80),
    "forehead": (0.35, 0.80, 0.85),
    "cheeks": (0.95, 0.60, 0.25),
    "jaw": (0.55, 0.35, 0.85),
    "scalp": (0.25, 0.50, 0.30),
    "neck": (0.60, 0.60, 0.60),
}


def framing(head):
    v = head.vertices
    lo, hi = v.min(0), v.max(0)
    return 0.5 * (lo + hi), float((hi - lo).max())


def ibug_figure(head, size: int, prefix: str) -> None:
    centre, extent = framing(head)
    labels = {str(k + 1): head.vertices[i] for k, i in enumerate(head.ibug68)}
    cam = view_camera("front", centre, 0.6 * extent, size=(size, size), margin=0.02)
    image = render(head.vertices, head.faces, cam, labels=labels, supersample=2)
    save_png(DOCS / f"{prefix}head_ibug68.png", image)


def fdp_figures(head, size: int, prefix: str = "") -> None:
    centre, extent = framing(head)
    labels = {name: head.vertices[i] for name, i in head.fdp.items()}
    for view in ("front", "three_quarter", "side"):
        cam = view_camera(view, centre, extent, size=(size, size), margin=0.02)
        image = render(head.vertices, head.faces, cam, labels=labels, supersample=2)
        save_png(DOCS / f"{prefix}head_fdp_{view}.png", image)


def regions_figure(head, size: int, prefix: str = "") -> None:
    centre, extent = framing(head)
    colours = np.full((len(head.vertices), 3), 0.9)
    for name, rgb in REGION_COLOURS.items():
        colours[head.regions[name]] = rgb
    make_up = np.full((len(head.vertices), 3), 0.85)
    make_up[head.regions["face_part"]] = (0.95, 0.45, 0.45)
    panels = []
    for view, cols in (("front", colours), ("three_quarter", colours), ("three_quarter", make_up)):
        cam = view_camera(view, centre, extent, size=(size, size), margin=0.02)
        panels.append(render(head.vertices, head.faces, cam, vertex_colors=cols, supersample=2))
    # A legend in pixel coordinates on the first panel.
    legend = {
        name: (0.04 * size, (0.05 + 0.035 * k) * size) for k, name in enumerate(REGION_COLOURS)
    }
    for name, rgb in REGION_COLOURS.items():
        panels[0] = draw_labels(panels[0], {name: legend[name]}, color=rgb)
    panels[2] = draw_labels(
        panels[2], {"face_part": (0.04 * size, 0.05 * size)}, color=(0.8, 0.1, 0.1)
    )
    save_png(DOCS / f"{prefix}head_regions.png", np.concatenate(panels, axis=1))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=1200)
    parser.add_argument("--head", default="makehuman", choices=("makehuman", "ict"))
    parser.add_argument("--only-ibug", action="store_true", help="only the iBUG-68 figure")
    args = parser.parse_args(argv)
    DOCS.mkdir(exist_ok=True)
    head = load_head(args.head)
    prefix = "" if args.head == "makehuman" else f"{args.head}_"
    ibug_figure(head, args.size, prefix)
    if args.only_ibug:
        return
    fdp_figures(head, args.size, prefix)
    regions_figure(head, args.size // 2, prefix)


if __name__ == "__main__":
    main()
