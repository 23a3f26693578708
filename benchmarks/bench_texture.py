"""Texture baking: the vectorised bakers against the original ones (main at be2cdbf), in one run.

Run: ``python benchmarks/bench_texture.py`` — writes ``benchmarks/RESULTS_texture.md``.

The original bakers are kept, frozen, in ``tests/texture_reference.py`` (the tests compare
the textures against them); both run here on the same inputs, alternately, so that the ratios
stay meaningful on a machine shared with other work. Inputs: the demo drawing
(:func:`kabuki_jax.demo.draw_kabuki`, three-quarter view, 600 × 800) with its true pose and
face, and the Sharaku print of ``../shared/data/prints`` with the face fitted to its points
(skipped when the print is absent). Large prints: a synthetic 20,000² drawing (the new baker
only; the old one needs ~20 GB for it) and a 6,400² one (both).
"""

from __future__ import annotations

import datetime as dt
import gc
import os
import pathlib
import platform
import sys
import time

import cv2
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import texture_reference as reference

from kabuki_jax import demo
from kabuki_jax.camera import Pose
from kabuki_jax.face import load_head
from kabuki_jax.texture import (
    _texels,
    bake_drawing_texture,
    bake_kumadori,
    map_kumadori,
    texel_surface,
)

OUT = pathlib.Path(__file__).with_name("RESULTS_texture.md")
PRINTS = ROOT.parent / "shared" / "data" / "prints"
SIZES = (256, 512, 1024)
REPEATS = int(os.environ.get("BENCH_REPEATS", "5"))
NOTES = """## Notes

- **Equivalence.** The textures equal the original ones to within one level everywhere (the
  'differ by 1' texels are rounding of the seam bleeding's mean); the masks, weights and
  visible vertices agree too (`tests/test_texture.py::test_*_matches_the_original_*`).
- **Target (≤ 100 ms per 1024² bake on this CPU).** Read the CPU columns: with the other
  engineers' jobs on both cores, even a single-threaded process's CPU time is inflated
  (shared caches, memory bandwidth): the old baker took 0.76 s wall for the demo at 1024² on
  this machine before the load rose (load average ≈ 3), and 1.1–1.2 s CPU in these runs
  (load average ≈ 10). At the measured old/new ratio of about 8× that projects to roughly
  95–100 ms on a quiet machine: at the target, not clearly under it, and a projection, not a
  measurement. What remains is per-texel NumPy work (about 380k texel lookups per 1024² bake
  of the ¾ view, kept in float64 so that bilinear positions round exactly as before; in
  float32, 0.14% of the demo's texels move across one of OpenCV's 1/32-pixel interpolation
  steps, up to several levels at an ink edge) plus the
  fixed per-drawing costs in the table above.
- **Where the speed comes from.** The UV layout of a head at a texture size (texel →
  triangle, barycentrics, seam-bleeding rings) is computed once and kept; per drawing, every
  per-vertex quantity becomes three coefficients per triangle, affine in the texel's column
  and row, evaluated a few thousand texels at a time in long contiguous rows; only texels of
  triangles facing the camera are looked up, the view angle only where the z-buffer shows
  the point, the mirror only where the drawing's own weight is below 1; colour and mesh mask
  come from one four-channel remap; the drawing's z-buffer skips the per-pixel barycentrics.
- **Kumadori.** The compositing itself is now a small part: the make-up map (the engine's
  MRBF, `kabuki_jax.rbf`) evaluated at every painted texel takes most of the time, as the
  notes column shows. A faster MRBF evaluation belongs to the engine.
- **Large prints.** The drawing is averaged down (INTER_AREA, whole pixel blocks) to about 4
  pixels per texel over half of the texture before it is sampled; a 64² texture from a
  20,000-pixel print then costs about as much as reading the print once. The old baker
  converted the whole print to float32 and rasterised the head at full resolution (≈ 40
  bytes a pixel), hence ≈ 20 GB for 20,000²; it was not run there.
"""


def fitted_print(head):
    """The Sharaku print with the head fitted to its points (geometry only): the one call of
    :func:`kabuki_jax.fit_drawing` here (its signature is being redesigned)."""
    from kabuki_jax import fit_drawing
    from kabuki_jax.io import read_image, read_points

    path = PRINTS / "sharaku_oniji_met37358.jpg"
    if not path.is_file():
        return None
    image = read_image(path)
    points = read_points(
        ROOT / "tests" / "data" / "sharaku_oniji_met37358.points.json",
        image_size=(image.shape[1], image.shape[0]),
    )
    fit = fit_drawing(image, points, head=head, texture=None)
    return image, np.asarray(fit.vertices, np.float64), fit.registration.pose


def side_by_side(old, new) -> dict[str, float]:
    """Best wall and CPU seconds of each over REPEATS alternating runs, after a warm-up."""
    old(), new()
    times = {"old": [], "new": [], "old_cpu": [], "new_cpu": []}
    for _ in range(REPEATS):
        for name, fn in (("old", old), ("new", new)):
            gc.collect()
            wall, cpu = time.perf_counter(), time.process_time()
            fn()
            times[name].append(time.perf_counter() - wall)
            times[f"{name}_cpu"].append(time.process_time() - cpu)
    return {k: min(v) for k, v in times.items()}


def cold(fn) -> float:
    """Wall seconds of a call with the texel layouts forgotten (a new head or size)."""
    _texels._LAYOUTS.clear()
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def row(label: str, size, t: dict[str, float], extra: str = "") -> str:
    return (
        f"| {label} | {size} | {1e3 * t['old']:.0f} | {1e3 * t['new']:.0f} | "
        f"**{t['old'] / t['new']:.1f}×** | {1e3 * t['old_cpu']:.0f} | {1e3 * t['new_cpu']:.0f} | "
        f"{t['old_cpu'] / t['new_cpu']:.1f}× | {extra} |"
    )


def drawing_rows(label, verts, head, pose, image) -> list[str]:
    rows = []
    for size in SIZES:
        args = (verts, head.faces, head.uvs, pose, image)
        new = lambda: bake_drawing_texture(*args, size=size)  # noqa: B023
        old = lambda: reference.bake_drawing_texture(*args, size=size, mirror=head.mirror)  # noqa: B023
        first = cold(new)
        t = side_by_side(old, new)
        a, b = new().texture, old()["texture"]
        diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        rows.append(
            row(label, f"{size}²", t, f"{1e3 * first:.0f} ms cold; {int((diff > 1).sum())} "
                f"texels differ by > 1, {int((diff > 0).sum())} by 1")
        )  # fmt: skip
        print(rows[-1], flush=True)
    return rows


def kumadori_rows(head, drawing) -> list[str]:
    verts = np.asarray(drawing.vertices, np.float64)
    makeup = demo.draw_kumadori()
    km = map_kumadori(
        verts.astype(np.float32), head.fdp, makeup.points, region=head.regions["face_part"]
    )
    rows = []
    for size in (512, 1024):
        base = np.full((size, size, 3), 230, np.uint8)
        args = (verts, head.faces, head.uvs, km, makeup.image)
        new = lambda: bake_kumadori(*args, base=base, size=size)  # noqa: B023
        old = lambda: reference.bake_kumadori(*args, base=base, size=size)  # noqa: B023
        t = side_by_side(old, new)
        # The MRBF evaluation of the map at every painted texel (the engine's share of both).
        surface = texel_surface(head.faces, head.uvs, size)
        inside = surface.interpolate(np.asarray(km.region, np.float64), head.faces) > 0
        points = jnp.asarray(surface.interpolate(verts, head.faces)[inside], km.targets.dtype)
        np.asarray(km(points))
        start = time.perf_counter()
        np.asarray(km(points))
        rbf = time.perf_counter() - start
        note = f"of which the MRBF at {len(points)} texels: {1e3 * rbf:.0f} ms"
        rows.append(row("Kumadori compositing (demo sujiguma)", f"{size}²", t, note))
        print(rows[-1], flush=True)
    return rows


def large_rows(head, drawing) -> list[str]:
    verts = np.asarray(drawing.vertices, np.float64)
    rows = []
    small = drawing.image
    base_pose = drawing.pose
    for side, compare in ((6400, True), (20000, False)):
        k = side / max(small.shape[:2])
        big = np.zeros((int(small.shape[0] * k), int(small.shape[1] * k), 3), np.uint8)
        cv2.resize(small, (big.shape[1], big.shape[0]), dst=big, interpolation=cv2.INTER_LINEAR)
        pose = Pose(
            base_pose.rotvec,
            (np.asarray(base_pose.t) + 0.5) * k - 0.5,
            np.asarray(base_pose.scale) * k,
        )
        args = (verts, head.faces, head.uvs, pose, big)
        new = lambda: bake_drawing_texture(*args, size=64)  # noqa: B023
        start = time.perf_counter()
        result = new()
        first = time.perf_counter() - start
        shape = f"{big.shape[1]} × {big.shape[0]}"
        if compare:
            old = lambda: reference.bake_drawing_texture(*args, size=64, mirror=head.mirror)  # noqa: B023
            start = time.perf_counter()
            old()
            t_old = time.perf_counter() - start
            ratio = f"**{t_old / first:.0f}×**"
            old_ms = f"{1e3 * t_old:.0f}"
        else:
            ratio, old_ms = "–", "not run (≈ 20 GB)"
        note = f"averaged {result.image_factor}× before sampling"
        rows.append(f"| {shape} | 64² | {old_ms} | {1e3 * first:.0f} | {ratio} | {note} |")
        print(rows[-1], flush=True)
        del big
        gc.collect()
    return rows


def fixed_costs(head, drawing) -> list[str]:
    """Per-drawing work that does not grow with the texture (demo drawing, 600 × 800)."""
    from kabuki_jax.render import camera_from_pose
    from kabuki_jax.render._raster import screen_triangles
    from kabuki_jax.texture._drawing import _depth_buffer

    verts = np.asarray(drawing.vertices, np.float64)
    tris = head.faces.astype(np.int64)
    size = (drawing.image.shape[1], drawing.image.shape[0])
    camera = camera_from_pose(drawing.pose, size)
    screen = screen_triangles(verts, tris, camera)
    parts = {
        "camera_from_pose (JAX, eager)": lambda: camera_from_pose(drawing.pose, size),
        "z-buffer of the drawing (the renderer's scanline pass)": lambda: _depth_buffer(
            screen, camera
        ),
    }
    rows = []
    for name, fn in parts.items():
        fn()
        best = min(_cpu(fn) for _ in range(REPEATS))
        rows.append(f"| {name} | {1e3 * best:.1f} |")
    return rows


def _cpu(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def main() -> None:
    load = os.getloadavg()
    # The MakeHuman head, named: the demo drawing's vertices are its actor's (MakeHuman shape
    # targets), whichever head is the library's default.
    head = load_head("makehuman")
    drawing = demo.draw_kabuki("three_quarter")
    header = [
        "| input | texture | old (ms) | new (ms) | ratio | old CPU (ms) | new CPU (ms) "
        "| CPU ratio | notes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    rows = drawing_rows(
        "demo drawing, ¾ view, 600 × 800", np.asarray(drawing.vertices, np.float64), head,
        drawing.pose, drawing.image,
    )  # fmt: skip
    sharaku = fitted_print(head)
    if sharaku is not None:
        image, verts, pose = sharaku
        rows += drawing_rows(
            f"Sharaku print, {image.shape[1]} × {image.shape[0]}", verts, head, pose, image
        )
    else:
        rows.append("| Sharaku print | – | – | – | – | – | – | – | not in ../shared/data/prints |")
    rows += kumadori_rows(head, drawing)
    large = large_rows(head, drawing)
    fixed = fixed_costs(head, drawing)
    text = "\n".join(
        [
            "# Texture baking: vectorised bakers against the originals",
            "",
            f"`python benchmarks/bench_texture.py`; best of {REPEATS} alternating runs after a "
            "warm-up, in one process. 'old' is the baker as it was on main at be2cdbf (frozen in "
            "`tests/texture_reference.py`), 'new' the vectorised one; the ratio is old / new.",
            f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} shared CPU "
            f"cores, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) "
            f"when this run started, {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; absolute "
            "times move with the load, the ratios, measured side by side, are what to read. CPU "
            "columns are this process's CPU time (less sensitive to waiting for a core than "
            "wall time). The MakeHuman head (the demo drawing's actor is made of it).",
            "",
            "Warm calls: the texel layout of the head at each size is computed once and kept "
            "(the 'cold' note is the first call at a size, which rasterises it).",
            "",
            *header,
            *rows,
            "",
            "## Large prints (64² texture)",
            "",
            "| drawing | texture | old (ms) | new (ms) | ratio | note |",
            "| --- | --- | --- | --- | --- | --- |",
            *large,
            "",
            "## Per-drawing work that does not grow with the texture (CPU ms, best)",
            "",
            "| part | CPU (ms) |",
            "| --- | --- |",
            *fixed,
            "",
            NOTES,
        ]
    )
    OUT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
