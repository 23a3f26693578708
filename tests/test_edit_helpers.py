"""Shared inputs of the editor tests: a drawing whose feature points are known exactly.

The "drawing" is the generic head itself, posed by a known rotation and scale and rendered
flat-shaded, so that its FDPs' pixels (the projection under that pose) are the truth a fit of
the clicked anchors must come back to.
"""

from __future__ import annotations

import numpy as np

from kabuki_jax.camera import Pose, project
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints

ANCHOR_NAMES = ("3.12", "3.7", "9.3", "8.4", "8.3", "2.1")
SIZE = (400, 480)  # width, height
TRUE_YAW = 12.0


def true_pose() -> Pose:
    return Pose.from_yaw_pitch_roll(TRUE_YAW, 3.0, -2.0, t=(200.0, 230.0), scale=1500.0)


def drawing() -> tuple[np.ndarray, dict[str, list[float]]]:
    """(H, W, 3) uint8 image of the posed head, and every FDP's pixel."""
    from kabuki_jax.render import camera_from_pose, render

    head = load_head()
    pose = true_pose()
    cam = camera_from_pose(pose, SIZE)
    colours = np.full((len(head.vertices), 3), 0.93)
    image = render(
        np.asarray(head.vertices, np.float64),
        head.faces,
        cam,
        vertex_colors=colours,
        background=(0.86, 0.82, 0.74),
    )
    xy = np.asarray(project(pose, head.fdp_positions(head.fdp_names)), np.float64)
    return image, {n: [float(a), float(b)] for n, (a, b) in zip(head.fdp_names, xy, strict=True)}


def anchor_points(truth: dict[str, list[float]]) -> FeaturePoints:
    names = ANCHOR_NAMES
    return FeaturePoints(names, np.asarray([truth[n] for n in names]), view="front")


def payload(truth, names=ANCHOR_NAMES, **extra) -> dict:
    return {"points": {n: list(truth[n]) for n in names}, "view": "auto", **extra}


def silhouette_outline(image: np.ndarray, truth, k: int = 12) -> np.ndarray:
    """(k, 2) pixels on the drawn head's silhouette, from the nose level down the jaw, in order.

    Found in the image itself (the background is one flat colour), not from the head model.
    """
    import cv2

    background = np.array([0.86, 0.82, 0.74]) * 255
    ink = (np.abs(image.astype(float) - background).sum(-1) > 12).astype(np.uint8)
    contours, _ = cv2.findContours(ink, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=len)[:, 0, :].astype(float)
    nose, chin = truth["9.3"], truth["2.1"]
    c = c[(c[:, 1] > nose[1]) & (c[:, 1] < chin[1] - 5)]
    c = c[np.argsort(np.arctan2(c[:, 1] - nose[1], c[:, 0] - nose[0]))]
    return c[np.linspace(0, len(c) - 1, k).astype(int)]
