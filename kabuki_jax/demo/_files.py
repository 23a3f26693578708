"""Writing the demo input set to a directory, as the command-line demo reads it."""

from __future__ import annotations

import os
from pathlib import Path

from ..io import write_image, write_points
from ._drawing import draw_kabuki
from ._kumadori import draw_kumadori

__all__ = ["write_demo_inputs"]


def write_demo_inputs(out_dir: str | os.PathLike[str], *, seed: int = 0) -> dict[str, Path]:
    """Draw the demo inputs and write them to ``out_dir`` (created if missing).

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
        If ``out_dir`` exists and is not a directory, or ``seed`` is negative.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir must be a directory, but {out} is a file")
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for view in ("front", "profile"):
        drawing = draw_kabuki(view, seed=seed)
        paths[f"{view}_image"] = write_image(out / f"{view}.png", drawing.image)
        paths[f"{view}_points"] = write_points(out / f"{view}.points.json", drawing.points)
    makeup = draw_kumadori()
    paths["kumadori_image"] = write_image(out / "kumadori.png", makeup.image)
    paths["kumadori_points"] = write_points(out / "kumadori.points.json", makeup.points)
    return paths
