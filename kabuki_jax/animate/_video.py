"""Rendered frames of an animation, as an animated GIF (Pillow) or an MP4 (imageio-ffmpeg).

Frames come from the project's own headless rasteriser (:mod:`kabuki_jax.render`), textured
with the rig's texture, from one fixed camera framed on the neutral face with room for the
head to turn.
"""

from __future__ import annotations

import io as _io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..io import atomic_path
from ..render import rasterize, render, view_camera
from ._animate import Animation

__all__ = ["eye_colors", "mp4_available", "render_frames", "write_gif", "write_mp4"]


def render_frames(
    animation: Animation,
    *,
    size: int = 320,
    view: str = "front",
    frames: Sequence[int] | None = None,
    texture: np.ndarray | None = None,
) -> list[np.ndarray]:
    """(size, size, 3) uint8 renders of the frames (all by default), textured and shaded."""
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 16:
        raise ValueError(f"`size` should be an int ≥ 16 (pixels), got {size!r}")
    rig = animation.rig
    tex = rig.texture if texture is None else texture
    if tex is None:
        tex = np.full((8, 8, 3), 200, np.uint8)
    v0 = rig.vertices.astype(np.float64)
    lo, hi = v0.min(0), v0.max(0)
    cam = view_camera(view, (lo + hi) / 2, 1.08 * (hi - lo), (int(size), int(size)))
    index = range(animation.n_frames) if frames is None else frames
    colors = eye_colors(rig)
    eye_face = (rig.eye_label[rig.faces] >= 0).all(axis=1)
    out = []
    for t in index:
        v = animation.vertices[t].astype(np.float64)
        image = render(v, rig.faces, cam, uvs=rig.uvs, texture=tex, ambient=0.45)
        if eye_face.any():
            # The eyeballs are drawn in their own colours (see `eye_colors`).
            tri = rasterize(v, rig.faces, cam).tri_id
            shown = (tri >= 0) & eye_face[np.maximum(tri, 0)]
            if shown.any():
                eyes = render(v, rig.faces, cam, vertex_colors=colors, ambient=0.45)
                image[shown] = eyes[shown]
        out.append(image)
    return out


SCLERA = (0.94, 0.92, 0.88)
IRIS = (0.12, 0.10, 0.10)
_IRIS_ANGLE = np.radians(16.0)


def eye_colors(rig) -> np.ndarray:
    """(V, 3) colours in [0, 1]: each eyeball white, with an ink-dark iris round its pupil
    (FDP 3.5 / 3.6), as an actor print draws the eye; grey elsewhere.

    A drawing's texture cannot give the eyeballs their look: in its view they sit behind the
    lids, and the head's UV layout gives each a few texels only. So the animated outputs draw
    them (the GIF here, the GLB with vertex colours), and the eyes that glare and cross read
    as they do on stage.
    """
    colors = np.full((len(rig.vertices), 3), 0.7)
    for side, pupil in ((0, "3.5"), (1, "3.6")):
        sel = rig.eye_label == side
        if not sel.any():
            continue
        c = rig.eye_centres[side]
        axis = rig.vertices[rig.fdp[pupil]] - c if pupil in rig.fdp else np.array([0.0, 0.0, 1.0])
        axis = axis / np.linalg.norm(axis)
        rel = rig.vertices[sel] - c
        cos = (rel @ axis) / np.maximum(np.linalg.norm(rel, axis=1), 1e-12)
        iris = np.arccos(np.clip(cos, -1.0, 1.0)) < _IRIS_ANGLE
        colors[sel] = np.where(iris[:, None], IRIS, SCLERA)
    return colors


def write_gif(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """An endlessly looping animated GIF of RGB frames at ``fps`` (atomically)."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    images = [
        Image.fromarray(np.ascontiguousarray(f)).quantize(
            colors=255, method=Image.Quantize.MEDIANCUT
        )
        for f in frames
    ]
    buf = _io.BytesIO()
    images[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(round(1000.0 / fps), 20),
        loop=0,
        disposal=1,
    )
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    return path


def mp4_available() -> bool:
    """Whether ``imageio-ffmpeg`` (and its ffmpeg binary) is installed."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


def write_mp4(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """An H.264 MP4 of RGB frames (needs ``imageio-ffmpeg``; raises ImportError without it)."""
    import imageio_ffmpeg

    if not frames:
        raise ValueError("no frames to write")
    h, w = frames[0].shape[:2]
    path = Path(path)
    with atomic_path(path) as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (w, h),
            fps=float(fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            output_params=["-f", "mp4"],
            macro_block_size=16,
            ffmpeg_log_level="error",
        )
        writer.send(None)
        for f in frames:
            writer.send(np.ascontiguousarray(f))
        writer.close()
    return path
