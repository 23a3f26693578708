"""Timing of the headless renderer at preview size (1024² pixels, ~30k triangles).

Run: ``python benchmarks/bench_render.py`` — writes ``benchmarks/RESULTS_render.md``.
"""

from __future__ import annotations

import os
import pathlib
import platform
import time

import numpy as np
import trimesh

from kabuki_jax import render as kr

OUT = pathlib.Path(__file__).with_name("RESULTS_render.md")
REPEATS = 5


def timed(fn) -> tuple[float, float]:
    """(best, median) wall time in seconds over REPEATS runs, after one warm-up."""
    fn()
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times), float(np.median(times))


def meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    sphere = trimesh.creation.uv_sphere(radius=1.0, count=[62, 124])
    out = {"uv sphere": (np.asarray(sphere.vertices), np.asarray(sphere.faces))}
    try:
        from kabuki_jax.face import load_head

        head = load_head("makehuman")  # the mesh of RESULTS_render.md's rows (9,432 triangles)
        verts, faces = trimesh.remesh.subdivide(np.asarray(head.vertices), np.asarray(head.faces))
        out["head, subdivided once"] = (verts, faces)
    except (ImportError, FileNotFoundError):
        pass
    return out


def main() -> None:
    rows = []
    for name, (verts, faces) in meshes().items():
        lo, hi = verts.min(0), verts.max(0)
        for view in ("front", "side"):
            cam = kr.view_camera(view, (lo + hi) / 2, hi - lo, (1024, 1024))
            cases = {
                "rasterize": (kr.rasterize, {}),
                "render": (kr.render, {}),
                "render, supersample=2": (kr.render, {"supersample": 2}),
                "visible_vertices": (kr.visible_vertices, {}),
            }
            for what, (fn, kw) in cases.items():
                best, median = timed(lambda: fn(verts, faces, cam, **kw))  # noqa: B023
                rows.append(
                    f"| {name} ({len(faces)} tris) | {view} | {what} | {best:.3f} | {median:.3f} |"
                )
    text = "\n".join(
        [
            "# Renderer timings",
            "",
            f"1024 × 1024 image, orthographic camera framing the mesh; {REPEATS} runs after a "
            "warm-up, seconds.",
            f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
            "(shared with other work, so medians are noisy).",
            "",
            "| mesh | view | call | best (s) | median (s) |",
            "| --- | --- | --- | --- | --- |",
            *rows,
            "",
        ]
    )
    OUT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
