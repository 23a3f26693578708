"""Cameras for the renderer: orthographic and pinhole projections of model points to pixels.

Model space, image pixels and pose angles are those of :mod:`kabuki_jax.camera`, where the
project states them once. The renderer differs in one respect, its camera axes, which are
OpenCV's for rasterisation:

* camera space: x right, y down, z forward (the viewing direction) — the pose camera frame of
  :mod:`kabuki_jax.camera` with y and z flipped (``kabuki_jax.camera.RENDER_AXES``, the one
  conversion between the two);
* pixel ``(col, row)`` has its centre at the continuous coordinate ``(col, row)``, so an image
  of width ``w`` spans ``[-0.5, w - 0.5]``.

A camera maps a model point ``p`` to camera space ``c = R p + t`` and then to pixels:

* ``"ortho"``: ``(u, v) = scale * (c_x, c_y) + principal`` with ``scale`` in pixels per model
  unit;
* ``"perspective"``: ``(u, v) = scale * (c_x, c_y) / c_z + principal`` with ``scale`` the focal
  length in pixels.

The depth of a point is ``c_z`` in both cases (model units along the viewing direction).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

import equinox as eqx
import numpy as np
from jaxtyping import Float

from ..camera import RENDER_AXES, _angles_to_matrix
from ._checks import as_float_array

__all__ = ["VIEWS", "Camera", "orbit_camera", "view_camera"]

CameraKind = Literal["ortho", "perspective"]

#: Named views and their (yaw, pitch) in degrees (see :func:`orbit_camera`): positive yaw
#: shows the subject's left (+x) side, so ``"three_quarter"`` shows the left cheek.
VIEWS: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"front": (0.0, 0.0), "three_quarter": (45.0, 0.0), "side": (90.0, 0.0)}
)


class Camera(eqx.Module):
    """A camera that maps model points to pixels (see the module notes for the conventions).

    Parameters
    ----------
    rotation
        (3, 3) proper rotation ``R`` from model to camera axes (rows: camera x right, y down,
        z forward, written in model coordinates).
    translation
        (3,) translation ``t`` of ``c = R p + t``.
    kind
        ``"ortho"`` or ``"perspective"``.
    scale
        Pixels per model unit (``"ortho"``) or focal length in pixels (``"perspective"``).
    size
        Image ``(width, height)`` in pixels.
    principal
        Principal point ``(cx, cy)`` in pixels; the image centre ``((w-1)/2, (h-1)/2)`` when
        omitted.
    """

    rotation: Float[np.ndarray, "3 3"]
    translation: Float[np.ndarray, "3"]
    kind: str = eqx.field(static=True)
    scale: float = eqx.field(static=True)
    size: tuple[int, int] = eqx.field(static=True)
    principal: tuple[float, float] = eqx.field(static=True)

    def __init__(
        self,
        rotation,
        translation,
        *,
        kind: CameraKind = "ortho",
        scale: float,
        size: tuple[int, int],
        principal: tuple[float, float] | None = None,
    ):
        rot = as_float_array("rotation", rotation, (3, 3))
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("`rotation` should be a proper rotation matrix (R Rᵀ = I, det R = 1)")
        if kind not in ("ortho", "perspective"):
            raise ValueError(f"`kind` should be 'ortho' or 'perspective', got {kind!r}")
        if not (isinstance(scale, int | float | np.floating | np.integer) and scale > 0):
            raise ValueError(f"`scale` should be a positive number, got {scale!r}")
        size = tuple(size)
        if len(size) != 2 or not all(
            isinstance(s, int | np.integer) and not isinstance(s, bool) and s > 0 for s in size
        ):
            raise ValueError(f"`size` should be (width, height) positive integers, got {size!r}")
        width, height = int(size[0]), int(size[1])
        if principal is None:
            principal = ((width - 1) / 2.0, (height - 1) / 2.0)
        pp = as_float_array("principal", principal, (2,))
        self.rotation = rot
        self.translation = as_float_array("translation", translation, (3,))
        self.kind = kind
        self.scale = float(scale)
        self.size = (width, height)
        self.principal = (float(pp[0]), float(pp[1]))

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    @property
    def eye(self) -> Float[np.ndarray, "3"]:
        """The camera centre in model space, ``-Rᵀ t``."""
        return -self.rotation.T @ self.translation

    @property
    def forward(self) -> Float[np.ndarray, "3"]:
        """The viewing direction in model space (unit vector)."""
        return self.rotation[2].copy()

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        *,
        up=(0.0, 1.0, 0.0),
        kind: CameraKind = "ortho",
        scale: float,
        size: tuple[int, int],
        principal: tuple[float, float] | None = None,
    ) -> Camera:
        """A camera at ``eye`` looking at ``target`` with ``up`` pointing up in the image."""
        eye_ = as_float_array("eye", eye, (3,))
        forward = as_float_array("target", target, (3,)) - eye_
        up_ = as_float_array("up", up, (3,))
        if np.linalg.norm(forward) == 0:
            raise ValueError("`eye` and `target` coincide; the viewing direction is undefined")
        forward = forward / np.linalg.norm(forward)
        right = np.cross(forward, up_)
        if np.linalg.norm(right) < 1e-9 * max(np.linalg.norm(up_), 1e-300):
            raise ValueError("`up` is parallel to the viewing direction (or zero)")
        right /= np.linalg.norm(right)
        # Camera y points down the image: down = forward × right keeps the frame right-handed.
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])
        return cls(rot, -rot @ eye_, kind=kind, scale=scale, size=size, principal=principal)

    def to_camera(self, points) -> Float[np.ndarray, "n 3"]:
        """Model points (n, 3) in camera coordinates ``R p + t``."""
        pts = as_float_array("points", points, (None, 3))
        return pts @ self.rotation.T + self.translation

    def project(self, points) -> tuple[Float[np.ndarray, "n 2"], Float[np.ndarray, " n"]]:
        """Project model points (n, 3) to pixels (n, 2) and their depths (n,).

        Perspective points at or behind the camera plane (depth <= 0) get NaN pixels.
        """
        cam = self.to_camera(points)
        return self._pixels(cam), cam[:, 2]

    def _pixels(self, cam: np.ndarray) -> np.ndarray:
        xy = cam[:, :2]
        if self.kind == "perspective":
            z = cam[:, 2:3]
            with np.errstate(divide="ignore", invalid="ignore"):
                xy = np.where(z > 0, xy / np.where(z > 0, z, 1.0), np.nan)
        return self.scale * xy + np.asarray(self.principal)

    def resized(self, factor: int) -> Camera:
        """The same view on an image ``factor`` times larger in each direction.

        Pixel centres stay at integer coordinates, so the continuous point ``u`` maps to
        ``factor * (u + 0.5) - 0.5``.
        """
        cx, cy = self.principal
        return Camera(
            self.rotation,
            self.translation,
            kind=self.kind,  # type: ignore[arg-type]
            scale=self.scale * factor,
            size=(self.width * factor, self.height * factor),
            principal=(factor * (cx + 0.5) - 0.5, factor * (cy + 0.5) - 0.5),
        )


def _pose_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Model-to-camera rotation (rows: right, down, forward) of a head posed by the angles.

    The pose rotation of :mod:`kabuki_jax.camera` (its one Euler-to-matrix function, in NumPy
    float64) in this module's camera axes.
    """
    angles = np.radians(np.array([yaw_deg, pitch_deg, roll_deg], dtype=np.float64))
    return np.asarray(RENDER_AXES) @ _angles_to_matrix(angles, xp=np)


def orbit_camera(
    yaw_deg: float,
    pitch_deg: float = 0.0,
    *,
    center,
    extent,
    size: tuple[int, int] = (512, 512),
    kind: CameraKind = "ortho",
    fov_deg: float = 30.0,
    margin: float = 0.05,
    roll_deg: float = 0.0,
) -> Camera:
    """A camera around ``center`` that frames a box so that it fills the image.

    The view is the one of a head posed with the same yaw, pitch and roll in
    :mod:`kabuki_jax.camera`: yaw 0, pitch 0 is the front view (camera on +z); yaw +90 looks at
    the subject's left side (camera on +x, the face towards the image's left); yaw +45 is a
    three-quarter view of the left cheek; pitch +30 shows the head chin-up, i.e. the camera
    looks from below. The camera direction is ``(sin yaw, -sin pitch cos yaw,
    cos pitch cos yaw)`` from the centre.

    Parameters
    ----------
    yaw_deg, pitch_deg, roll_deg
        Pose angles in degrees.
    center
        (3,) centre of the box to frame.
    extent
        Box side lengths (3,), or one number for a cube, in model units.
    size
        Image ``(width, height)``.
    kind
        ``"ortho"`` or ``"perspective"``.
    fov_deg
        Vertical field of view of the perspective camera; the distance is then chosen so that
        the box fits. Ignored for ``"ortho"``.
    margin
        Fraction of the half-image left free around the box, in ``[0, 1)``.
    """
    center_ = as_float_array("center", center, (3,))
    if np.ndim(extent) == 0:
        extent = np.full(3, extent, dtype=np.float64)
    ext = as_float_array("extent", extent, (3,))
    if np.any(ext < 0) or not np.any(ext > 0):
        raise ValueError(f"`extent` should be non-negative with one side > 0, got {ext}")
    angles = as_float_array("yaw_deg, pitch_deg, roll_deg", [yaw_deg, pitch_deg, roll_deg], (3,))
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"`fov_deg` should lie in (0, 180), got {fov_deg}")
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"`margin` should lie in [0, 1), got {margin}")
    rot = _pose_rotation(*(float(a) for a in angles))
    probe = Camera(rot, np.zeros(3), kind=kind, scale=1.0, size=size)
    corners = 0.5 * ext * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    local = corners @ rot.T  # box corners in camera axes, relative to the centre
    half_w = 0.5 * probe.width * (1.0 - margin)
    half_h = 0.5 * probe.height * (1.0 - margin)
    radius = 0.5 * float(np.linalg.norm(ext))
    if kind == "ortho":
        span_x, span_y = np.abs(local[:, 0]).max(), np.abs(local[:, 1]).max()
        # A box seen edge-on (zero span on one axis) is framed by the other axis alone.
        scale = min(
            half_w / span_x if span_x > 0 else np.inf, half_h / span_y if span_y > 0 else np.inf
        )
        # Any distance works for an orthographic view; one box diagonal keeps depths positive.
        dist = 2.0 * radius
    else:
        scale = probe.height / 2.0 / math.tan(math.radians(fov_deg) / 2.0)
        # Each corner needs scale * |x| / (d + z) <= half_w (and likewise in y): solve for d.
        dist = max(
            float(np.max(scale * np.abs(local[:, 0]) / half_w - local[:, 2])),
            float(np.max(scale * np.abs(local[:, 1]) / half_h - local[:, 2])),
            float(np.max(-local[:, 2])) + 1e-6 * radius,
        )
    eye = center_ - dist * rot[2]
    return Camera(rot, -rot @ eye, kind=kind, scale=scale, size=size)


def view_camera(
    view: str,
    center,
    extent,
    size: tuple[int, int] = (512, 512),
    *,
    kind: CameraKind = "ortho",
    fov_deg: float = 30.0,
    margin: float = 0.05,
) -> Camera:
    """A named view (``"front"``, ``"three_quarter"``, ``"side"``) framing a box.

    ``"three_quarter"`` is yaw 45° and ``"side"`` yaw 90°, both towards the subject's left
    (+x); see :func:`orbit_camera`.
    """
    if view not in VIEWS:
        raise ValueError(f"`view` should be one of {sorted(VIEWS)}, got {view!r}")
    yaw, pitch = VIEWS[view]
    return orbit_camera(
        yaw,
        pitch,
        center=center,
        extent=extent,
        size=size,
        kind=kind,
        fov_deg=fov_deg,
        margin=margin,
    )
