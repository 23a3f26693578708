"""Writing the demo input set to a directory, as the command-line demo reads it."""

from __future__ import annotations

import os
from pathlib import Path

from ..io import write_image, write_points
from ._drawing import draw_kabuki
from ._kumadori import draw_kumadori

__all__ = ["write_demo_inputs"]


def write_demo_inputs(
    out_dir: str | os.PathLike[str], *, size: tuple[int, int] = (600, 800), seed: int = 0
) -> dict[str, Path]:
    """Draw the demo inputs and write them to ``out_dir`` (created if missing).

    ``size`` and ``seed`` are passed to :func:`draw_kabuki`; the Kumadori sheet is 512×512.

    Files: ``front.png`` / ``front.points.json`` and ``profile.png`` / ``profile.points.json``
    (:func:`draw_kabuki`), ``kumadori.png`` / ``kumadori.points.json`` (:func:`draw_kumadori`,
    sujiguma). Each is written atomically, so a failure never leaves a half-written file.

    Returns
    -------
    dict
        ``{"front_image", "front_points", "profile_image", "profile_points",
        "kumadori_image", "kumadori_points"}`` → the paths written.

    Raises
    ------
    ValueError
        If ``out_dir`` exists and is not a directory, or ``size`` or ``seed`` is invalid
        (checked before anything is written).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir must be a directory, but {out} is a file")
    drawings = {view: draw_kabuki(view, size=size, seed=seed) for view in ("front", "profile")}
    makeup = draw_kumadori()
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for view, drawing in drawings.items():
        paths[f"{view}_image"] = write_image(out / f"{view}.png", drawing.image)
        paths[f"{view}_points"] = write_points(out / f"{view}.points.json", drawing.points)
    paths["kumadori_image"] = write_image(out / "kumadori.png", makeup.image)
    paths["kumadori_points"] = write_points(out / "kumadori.points.json", makeup.points)
    return paths
