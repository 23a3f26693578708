"""The renderer's camera for a fitted :class:`kabuki_jax.camera.Pose`.

A pose maps the model into one drawing (``kabuki_jax.camera``: camera frame x right, y up,
z towards the viewer); the renderer's cameras use x right, y down, z forward. Flipping y and z,
``rotation = diag(1, -1, -1) @ R``, turns one frame into the other, so a mesh can be rasterised
in the drawing's own camera (for occlusion tests and projective texturing).
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ..camera import Pose
from ._camera import Camera

__all__ = ["camera_from_pose"]

_FLIP = np.diag([1.0, -1.0, -1.0])
# An orthographic camera has no centre; it is put this many image extents (in model units)
# in front of the model origin, so that the depth of anything the image frames is positive.
_ORTHO_STANDOFF = 4.0


def camera_from_pose(
    pose: Pose, size: tuple[int, int], *, depth_offset: float | None = None
) -> Camera:
    """The render :class:`Camera` that projects exactly like ``kabuki_jax.camera.project(pose, p)``.

    Parameters
    ----------
    pose
        A single (unbatched, concrete) :class:`kabuki_jax.camera.Pose`.
    size
        Image ``(width, height)`` in pixels, e.g. that of the drawing.
    depth_offset
        Orthographic poses only: how far (model units) in front of the model origin the camera
        sits. Default ``4 · max(width, height) / pose.scale``, four image extents. Ignored for
        a pinhole pose, whose camera sits at ``f / s``.

    Returns
    -------
    Camera
        ``"ortho"`` when ``pose.focal`` is infinite (``scale = s``, principal point ``t``),
        else ``"perspective"`` (``scale = f``, principal point ``c``, translation
        ``diag(1, -1, -1) @ pose.translation_3d()``). Its pixels equal ``project(pose, p)``
        and its depth is ``view_depth(pose, p) + D`` with ``D = f / s`` (pinhole) or
        ``depth_offset`` (orthographic).

    Raises
    ------
    ValueError
        If ``pose`` is not a Pose, is batched or traced, or ``depth_offset`` is not > 0.
    """
    if not isinstance(pose, Pose):
        raise ValueError(f"`pose` should be a kabuki_jax.camera.Pose, got {type(pose).__name__}")
    leaves = (pose.rotvec, pose.t, pose.scale, pose.focal, pose.principal_point)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        raise ValueError("`pose` should be concrete; camera_from_pose does not run under jit")
    if pose.rotvec.shape != (3,):
        raise ValueError(f"`pose` should be a single pose, got rotvec shape {pose.rotvec.shape}")
    size = tuple(size)
    if len(size) != 2:
        raise ValueError(f"`size` should be (width, height), got {size!r}")
    rotation = _FLIP @ np.asarray(pose.matrix(), dtype=np.float64)
    scale = float(pose.scale)
    focal = float(pose.focal)
    if math.isinf(focal):
        if depth_offset is None:
            depth_offset = _ORTHO_STANDOFF * max(int(size[0]), int(size[1]), 1) / scale
        if not (isinstance(depth_offset, int | float | np.floating) and depth_offset > 0):
            raise ValueError(f"`depth_offset` should be a number > 0, got {depth_offset!r}")
        t = np.asarray(pose.t, dtype=np.float64)
        return Camera(
            rotation,
            (0.0, 0.0, float(depth_offset)),
            kind="ortho",
            scale=scale,
            size=size,
            principal=(float(t[0]), float(t[1])),
        )
    c = np.asarray(pose.principal_point, dtype=np.float64)
    translation = _FLIP @ np.asarray(pose.translation_3d(), dtype=np.float64)
    return Camera(
        rotation,
        translation,
        kind="perspective",
        scale=focal,
        size=size,
        principal=(float(c[0]), float(c[1])),
    )
