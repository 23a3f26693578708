"""An animated result on disk: reading a FIT_DIR's rig, writing animated.glb and the video."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..io import KabukiInputError, read_image, staged_outputs
from ._animate import Animation, animate
from ._gltf import write_glb
from ._mie import mie_sequence
from ._rig import Rig, build_rig, read_rig, rig_from_fit
from ._sequence import FapSequence, WeightSequence
from ._video import mp4_available, render_frames, write_gif, write_mp4

__all__ = ["ANIMATION_FILES", "RIG_FILE", "animation_files", "load_fit_dir", "write_animation"]

RIG_FILE = "rig.npz"
ANIMATION_FILES = ("animated.glb", "animation.gif")
_MP4 = "animation.mp4"


def animation_files() -> tuple[str, ...]:
    """The files :func:`write_animation` writes here: the GLB, the GIF, and the MP4 when
    ``imageio-ffmpeg`` is installed."""
    return (*ANIMATION_FILES, _MP4) if mp4_available() else ANIMATION_FILES


def load_fit_dir(fit_dir: str | Path) -> Rig:
    """The rig of a directory written by ``kabuki-jax fit`` (or ``fit-batch``).

    Reads ``rig.npz`` (written by :func:`~kabuki_jax.animate.write_rig` at export) and
    ``texture.png``. A directory exported without the rig (``kabuki-jax fit`` writes none: the
    rig costs seconds, and only animation needs it) is rebuilt from ``face.glb`` on the head
    that ``fit.json`` names (the default head for older fits), when its vertices are that
    head's.
    """
    fit_dir = Path(fit_dir)
    if not fit_dir.is_dir():
        raise KabukiInputError(
            f"{fit_dir}: FIT_DIR should be a directory written by kabuki-jax fit"
        )
    texture = read_image(fit_dir / "texture.png") if (fit_dir / "texture.png").is_file() else None
    if (fit_dir / RIG_FILE).is_file():
        return read_rig(fit_dir / RIG_FILE, texture=texture)
    glb = fit_dir / "face.glb"
    if not glb.is_file():
        raise KabukiInputError(
            f"{fit_dir}: neither {RIG_FILE} nor face.glb found; is it a fit directory?"
        )
    import trimesh

    from ..face import load_head

    try:
        scene = trimesh.load(str(glb), process=False, force="scene")
        (mesh,) = scene.geometry.values()
    except Exception as err:  # trimesh raises many kinds for a damaged file
        raise KabukiInputError(
            f"{glb}: cannot read the fitted face ({type(err).__name__})"
        ) from None
    head = load_head(_head_name(fit_dir))
    if len(mesh.vertices) != len(head.vertices):
        raise KabukiInputError(
            f"{fit_dir}: has no {RIG_FILE} and face.glb ({len(mesh.vertices)} vertices) is not "
            f"on the {head.name or 'default'} head; write the rig with kabuki_jax.animate.write_rig"
        )
    return build_rig(head, np.asarray(mesh.vertices, np.float64), texture)


def _head_name(fit_dir: Path) -> str:
    """The head ``fit.json`` names (``"makehuman"`` when it names none or cannot be read)."""
    import json

    from ..face import HEADS

    try:
        name = json.loads((fit_dir / "fit.json").read_text(encoding="utf-8")).get("head")
    except (OSError, ValueError, AttributeError):
        return "makehuman"
    return name if isinstance(name, str) and name in HEADS else "makehuman"


def write_animation(
    fit: Any,
    out: str | Path,
    sequence: FapSequence | WeightSequence | None = None,
    *,
    size: int = 320,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Animate a fit and write ``animated.glb`` and ``animation.gif`` (+ ``animation.mp4``).

    ``fit``: a FaceFit or a Rig; ``sequence`` defaults to the embedded *mie*. All files are
    staged and appear together, or not at all (``OutputExistsError`` if one exists and
    ``overwrite`` is false, before anything is written).
    """
    say = progress or (lambda _m: None)
    names = animation_files()
    rig = fit if isinstance(fit, Rig) else rig_from_fit(fit)
    seq = mie_sequence() if sequence is None else sequence
    with staged_outputs(out, names, overwrite=overwrite) as st:
        say(f"animating {seq.n_frames} frames at {seq.fps:g} fps")
        anim: Animation = animate(rig, seq)
        say("writing animated.glb")
        write_glb(st.path("animated.glb"), anim, name=getattr(seq, "name", "animation"))
        say(f"rendering {anim.n_frames} frames")
        frames = render_frames(anim, size=size)
        write_gif(st.path("animation.gif"), frames, anim.fps)
        if _MP4 in names:
            write_mp4(st.path(_MP4), frames, anim.fps)
    return {n: Path(out) / n for n in names}
