"""Head poses and the two cameras that map the model onto a drawing.

Conventions (stated here once; every part of kabuki_jax uses them)
------------------------------------------------------------------
Image
    Pixels. Origin at the top-left corner, x to the right, y down.
Model space
    Model units (metres for the bundled head). y up, the face looks along +z, the subject's
    left is +x. A frontal drawing therefore shows the subject's left on the viewer's right.
Camera frame
    The model after rotation by the pose: x to the viewer's right, y up, z towards the viewer.
    Image x grows with camera x, image y grows with *minus* camera y.
Angles
    ``R = R_y(-yaw) @ R_x(-pitch) @ R_z(roll)`` (intrinsic Y-X'-Z'' order, right-handed
    elementary rotations), so that

    * ``yaw > 0``: the head is turned towards its own right, so we see more of its *left*
      side; the nose moves to the viewer's left. ``yaw = ±90°`` is a profile.
    * ``pitch > 0``: chin up; the nose moves up in the image and we see under the chin.
    * ``roll > 0``: the head tilts counter-clockwise as seen in the image (its left ear goes
      up, the head leans towards its right shoulder).

    Yaw is the outermost rotation, so a nod (pitch) stays a nod in a profile view. The only
    singular attitude of the angles is ``pitch = ±90°`` (looking straight up or down).

Cameras
-------
One :class:`Pose` serves both cameras. ``t`` is where the model origin lands in the image and
``scale`` is the magnification there (pixels per model unit). With a focal length ``f``
(pixels) and principal point ``c`` the projection of a model point ``p`` is

.. math::

    q = c + \\frac{s\\,\\Pi(R p) + (t - c)}{1 - s\\,z_c / f},
    \\qquad \\Pi(x, y, z) = (x, -y),\\quad z_c = (R p)_z,

which is an exact pinhole camera whose model origin sits at depth ``D = f / s`` in front of it.
``f = inf`` gives the scaled orthographic camera ``q = t + s Π(R p)`` of the paper's
registration step (Xu, Akama & Tanaka: rotation, translation and scale of the generic head),
so the camera kind is data, not a Python switch, and batches may mix both.

Rotations are stored as a rotation vector (axis × angle in radians), which has no gimbal lock
and needs no normalisation constraint.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Real

__all__ = [
    "RENDER_AXES",
    "AbstractCamera",
    "Orthographic",
    "Perspective",
    "Pose",
    "euler_to_matrix",
    "euler_to_rotvec",
    "matrix_to_euler",
    "project",
    "rotvec_to_matrix",
    "view_depth",
]


def _float_dtype(*xs) -> jnp.dtype:
    """The common floating dtype of ``xs``; Python scalars are weak and integers become float."""
    # Sequences are unpacked so that a (0.0, 0.0) default stays weakly typed like a bare 0.0.
    flat = [y for x in xs for y in (x if isinstance(x, (tuple, list)) else (x,))]
    dtype = jnp.result_type(*flat)
    if not jnp.issubdtype(dtype, jnp.inexact):
        dtype = jnp.asarray(0.0).dtype
    return dtype


def _check_shape(x: Array, shape: tuple[int, ...], name: str) -> None:
    if x.shape != shape:
        raise ValueError(f"`{name}` should have shape {shape}, not {x.shape}.")


def _check_positive(x: Array, name: str, *, allow_inf: bool) -> Array:
    """``x > 0`` (finite unless ``allow_inf``): ValueError if concrete, error_if if traced."""
    bad = ~(x > 0) | (jnp.isposinf(x) & (not allow_inf))
    what = "> 0" if allow_inf else "finite and > 0"
    message = f"`{name}` must be {what}."
    if isinstance(x, jax.core.Tracer):
        return eqx.error_if(x, bad, message)
    if bool(jnp.any(bad)):
        raise ValueError(f"{message} Got {x}.")
    return x


# --- rotations -------------------------------------------------------------------------------


def rotvec_to_matrix(rotvec: Real[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """Rodrigues' formula ``R = I + A K + B K²``, smooth (and differentiable) at angle 0.

    Parameters
    ----------
    rotvec : (3,) rotation axis times angle in radians.
    """
    r = jnp.asarray(rotvec)
    eps = jnp.finfo(_float_dtype(r)).eps
    theta2 = jnp.sum(r * r)
    # Below sqrt(eps) the Taylor series is exact to rounding; the where keeps sin(θ)/θ from
    # ever seeing θ = 0, so the gradient at the identity is finite too.
    small = theta2 < jnp.sqrt(eps)
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    a = jnp.where(small, 1 - theta2 / 6, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24, (1 - jnp.cos(theta)) / jnp.where(small, 1.0, theta2))
    zero = jnp.zeros_like(r[0])
    k = jnp.array(
        [[zero, -r[2], r[1]], [r[2], zero, -r[0]], [-r[1], r[0], zero]],
        dtype=r.dtype,
    )
    return jnp.eye(3, dtype=r.dtype) + a * k + b * (k @ k)


def _quat_mul(p: Array, q: Array) -> Array:
    """Hamilton product of quaternions stored as (w, x, y, z)."""
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    w = pw * qw - jnp.dot(pv, qv)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w[None], v])


def _quat_axis(angle: Array, axis: int) -> Array:
    half = 0.5 * angle
    v = jnp.zeros(3, dtype=half.dtype).at[axis].set(jnp.sin(half))
    return jnp.concatenate([jnp.cos(half)[None], v])


def _quat_to_rotvec(q: Array) -> Array:
    # q and -q are the same rotation; w >= 0 picks the angle in [0, π].
    q = jnp.where(q[0] < 0, -q, q)
    w, v = q[0], q[1:]
    n2 = jnp.sum(v * v)
    small = n2 < jnp.finfo(q.dtype).eps
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    # angle/|v| = 2 atan2(|v|, w)/|v| → 2/w as |v| → 0 (w → 1 there).
    factor = jnp.where(small, 2.0 / w, 2.0 * jnp.arctan2(n, w) / n)
    return factor * v


def _euler_angles_rad(
    yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike
) -> tuple[ArrayLike, ArrayLike, ArrayLike]:
    """The right-handed elementary angles about y, x, z that the module's convention names."""
    return -yaw, -pitch, roll


def euler_to_rotvec(
    yaw_deg: Real[ArrayLike, ""], pitch_deg: Real[ArrayLike, ""], roll_deg: Real[ArrayLike, ""]
) -> Float[Array, "3"]:
    """Yaw, pitch, roll in degrees (module convention) → rotation vector."""
    dtype = _float_dtype(yaw_deg, pitch_deg, roll_deg)
    angles = [jnp.deg2rad(jnp.asarray(a, dtype)) for a in (yaw_deg, pitch_deg, roll_deg)]
    ay, ax, az = _euler_angles_rad(*angles)
    q = _quat_mul(_quat_mul(_quat_axis(ay, 1), _quat_axis(ax, 0)), _quat_axis(az, 2))
    return _quat_to_rotvec(q)


def _angles_to_matrix(angles_rad, xp=jnp):
    """``[yaw, pitch, roll]`` in radians (module convention) → 3×3 rotation.

    The one Euler-to-matrix function of the project: ``xp`` is ``jax.numpy`` (traced, the
    default) or ``numpy`` (the renderer's float64 cameras).
    """
    ay, ax, az = _euler_angles_rad(angles_rad[0], angles_rad[1], angles_rad[2])
    cy, sy, cx, sx = xp.cos(ay), xp.sin(ay), xp.cos(ax), xp.sin(ax)
    cz, sz = xp.cos(az), xp.sin(az)
    one, zero = xp.ones_like(cy), xp.zeros_like(cy)
    ry = xp.array([[cy, zero, sy], [zero, one, zero], [-sy, zero, cy]])
    rx = xp.array([[one, zero, zero], [zero, cx, -sx], [zero, sx, cx]])
    rz = xp.array([[cz, -sz, zero], [sz, cz, zero], [zero, zero, one]])
    return ry @ rx @ rz


#: The renderer's camera axes (OpenCV's: x right, y down, z forward) in this module's camera
#: frame (x right, y up, z towards the viewer): ``R_render = RENDER_AXES @ R``. The one
#: conversion between the two, used by :mod:`kabuki_jax.render`.
RENDER_AXES = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


def euler_to_matrix(
    yaw_deg: Real[ArrayLike, ""], pitch_deg: Real[ArrayLike, ""], roll_deg: Real[ArrayLike, ""]
) -> Float[Array, "3 3"]:
    """Yaw, pitch, roll in degrees (module convention) → 3×3 model-to-camera rotation."""
    dtype = _float_dtype(yaw_deg, pitch_deg, roll_deg)
    angles = jnp.stack([jnp.asarray(a, dtype) for a in (yaw_deg, pitch_deg, roll_deg)])
    return _angles_to_matrix(jnp.deg2rad(angles))


def matrix_to_euler(matrix: Real[ArrayLike, "3 3"]) -> Float[Array, "3"]:
    """3×3 rotation → ``[yaw, pitch, roll]`` in degrees (module convention).

    From ``R = R_y(a) R_x(b) R_z(c)``: ``R[1, 2] = -sin b``, ``R[0, 2] / R[2, 2] = tan a`` and
    ``R[1, 0] / R[1, 1] = tan c``. Pitch is clipped to [-90°, 90°] against rounding.
    """
    r = jnp.asarray(matrix)
    a = jnp.arctan2(r[0, 2], r[2, 2])
    b = jnp.arcsin(jnp.clip(-r[1, 2], -1.0, 1.0))
    c = jnp.arctan2(r[1, 0], r[1, 1])
    return jnp.rad2deg(jnp.stack([-a, -b, c]))


# --- the pose ------------------------------------------------------------------------------


class Pose(eqx.Module):
    """Rotation, image translation, scale and camera of the head in one drawing.

    Attributes
    ----------
    rotvec : (3,) model-to-camera rotation vector (axis × angle, radians).
    t : (2,) image position of the model origin, pixels.
    scale : () magnification at the model origin, pixels per model unit (> 0).
    focal : () focal length in pixels (> 0); ``inf`` for the scaled orthographic camera.
    principal_point : (2,) principal point in pixels (unused by the orthographic camera).

    All fields share one floating dtype (that of the inputs; integers become the default
    float). See the module docstring for the conventions and the projection formula.
    """

    rotvec: Float[Array, "3"]
    t: Float[Array, "2"]
    scale: Float[Array, ""]
    focal: Float[Array, ""]
    principal_point: Float[Array, "2"]

    def __init__(
        self,
        rotvec: Real[ArrayLike, "3"],
        t: Real[ArrayLike, "2"] | Sequence[float],
        scale: Real[ArrayLike, ""],
        focal: Real[ArrayLike, ""] = math.inf,
        principal_point: Real[ArrayLike, "2"] | Sequence[float] = (0.0, 0.0),
    ):
        dtype = _float_dtype(rotvec, t, scale, focal, principal_point)
        self.rotvec = jnp.asarray(rotvec, dtype)
        self.t = jnp.asarray(t, dtype)
        self.principal_point = jnp.asarray(principal_point, dtype)
        _check_shape(self.rotvec, (3,), "rotvec")
        _check_shape(self.t, (2,), "t")
        _check_shape(self.principal_point, (2,), "principal_point")
        scale = jnp.asarray(scale, dtype)
        focal = jnp.asarray(focal, dtype)
        _check_shape(scale, (), "scale")
        _check_shape(focal, (), "focal")
        self.scale = _check_positive(scale, "scale", allow_inf=False)
        self.focal = _check_positive(focal, "focal", allow_inf=True)

    @classmethod
    def from_yaw_pitch_roll(
        cls,
        yaw_deg: Real[ArrayLike, ""],
        pitch_deg: Real[ArrayLike, ""] = 0.0,
        roll_deg: Real[ArrayLike, ""] = 0.0,
        *,
        t: Real[ArrayLike, "2"] | Sequence[float] = (0.0, 0.0),
        scale: Real[ArrayLike, ""] = 1.0,
        focal: Real[ArrayLike, ""] = math.inf,
        principal_point: Real[ArrayLike, "2"] | Sequence[float] = (0.0, 0.0),
    ) -> Pose:
        """A pose from yaw, pitch and roll in degrees (see the module's angle convention)."""
        dtype = _float_dtype(yaw_deg, pitch_deg, roll_deg, t, scale, focal, principal_point)
        rotvec = euler_to_rotvec(*(jnp.asarray(a, dtype) for a in (yaw_deg, pitch_deg, roll_deg)))
        return cls(rotvec, t, scale, focal, principal_point)

    def matrix(self) -> Float[Array, "3 3"]:
        """The 3×3 model-to-camera rotation."""
        return rotvec_to_matrix(self.rotvec)

    def yaw_pitch_roll_deg(self) -> Float[Array, "3"]:
        """``[yaw, pitch, roll]`` in degrees, each in (-180, 180], pitch in [-90, 90]."""
        return matrix_to_euler(self.matrix())

    @property
    def is_perspective(self) -> Bool[Array, ""]:
        """True where the focal length is finite."""
        return jnp.isfinite(self.focal)

    def translation_3d(self) -> Float[Array, "3"]:
        """The model origin in the camera frame of a pinhole camera, in model units.

        With the camera at the origin of the camera frame looking along -z, a model point is
        at ``R p + T`` with ``T = ((t_x - c_x) / s, -(t_y - c_y) / s, -f / s)``; its depth is
        ``f / s - z_c``. Meaningful for a finite focal only (the orthographic depth is -inf).
        """
        offset = (self.t - self.principal_point) / self.scale
        return jnp.stack([offset[0], -offset[1], -self.focal / self.scale])


def _check_points(points: ArrayLike) -> Array:
    points = jnp.asarray(points)
    if points.ndim < 1 or points.shape[-1] != 3:
        raise ValueError(f"`points` should have shape (..., 3), not {points.shape}.")
    return points


def _project_rt(
    matrix: ArrayLike,
    t: ArrayLike,
    scale: ArrayLike,
    inv_focal: ArrayLike,
    principal_point: ArrayLike,
    points: ArrayLike,
) -> ArrayLike:
    """The projection formula of the module docstring, on raw parameters.

    Takes ``1 / f``: it is exactly 0 for the orthographic camera, and unlike ``f = inf`` it
    never turns a zero cotangent into NaN when the focal length is rescaled.
    """
    pc = points @ matrix.T
    w = 1 - scale * pc[..., 2] * inv_focal
    xy = jnp.stack([pc[..., 0], -pc[..., 1]], axis=-1)
    return principal_point + (scale * xy + (t - principal_point)) / w[..., None]


def project(pose: Pose, points: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 2"]:
    """Image positions (pixels) of model points under ``pose``.

    Implements the projection of the module docstring: scaled orthographic for
    ``pose.focal = inf``, pinhole otherwise. Points behind a perspective camera
    (``1 - s z_c / f <= 0``) give meaningless positions. jit, vmap and grad safe.
    """
    points = _check_points(points)
    m, c = pose.matrix(), pose.principal_point
    return _project_rt(m, pose.t, pose.scale, 1 / pose.focal, c, points)


def view_depth(pose: Pose, points: Float[ArrayLike, "*batch 3"]) -> Float[Array, " *batch"]:
    """How far behind the model origin's fronto-parallel plane each point lies (model units).

    ``-z_c``: smaller is nearer to the viewer, for both cameras (a perspective camera adds the
    constant ``f / s``). Use it for visibility and z-ordering.
    """
    return -(_check_points(points) @ pose.matrix().T)[..., 2]


# --- camera models for fitting -----------------------------------------------------------


class AbstractCamera(eqx.Module):
    """The camera a drawing is registered with (settings, not a pose).

    Both kinds end up as the one projection of the module docstring: the orthographic camera
    is ``focal = inf``. So the camera kind is data inside the compiled fit, and a change of
    camera or focal length never recompiles it.
    """

    @abc.abstractmethod
    def focal_length(self, dtype) -> Float[Array, ""]:
        """The focal length in pixels (``inf`` for the orthographic camera)."""

    @abc.abstractmethod
    def principal_point_or_nan(self, dtype) -> Float[Array, "2"]:
        """The principal point in pixels, NaN where the fit should choose it."""


class Orthographic(AbstractCamera):
    """The scaled orthographic camera ``q = t + s Π(R p)`` of the paper's registration."""

    def focal_length(self, dtype) -> Float[Array, ""]:
        return jnp.asarray(math.inf, dtype)

    def principal_point_or_nan(self, dtype) -> Float[Array, "2"]:
        return jnp.full(2, jnp.nan, dtype)


class Perspective(AbstractCamera):
    """A pinhole camera with focal length ``focal`` (pixels, finite and > 0).

    ``principal_point`` (pixels) defaults to the centroid of the drawing's valid points; pass
    the image centre when the framing of the drawing is known.
    """

    focal: Float[Array, ""]
    principal_point: Float[Array, "2"] | None

    def __init__(self, focal: float | Float[ArrayLike, ""], principal_point=None):
        from .io import KabukiInputError

        try:
            value = _real_scalar(focal, "focal")
        except ValueError as err:
            raise KabukiInputError(str(err)) from None
        if not (math.isfinite(value) and value > 0):
            raise KabukiInputError(
                f"`focal` should be a finite number of pixels > 0, not {value!r}"
            )
        self.focal = jnp.asarray(value, _float_dtype(value))
        if principal_point is None:
            self.principal_point = None
        else:
            pp = np.asarray(principal_point, dtype=float)
            if pp.shape != (2,) or not np.all(np.isfinite(pp)):
                raise KabukiInputError(
                    f"`principal_point` should be 2 finite pixels, not {principal_point!r}"
                )
            self.principal_point = jnp.asarray(pp, _float_dtype(0.0))

    def focal_length(self, dtype) -> Float[Array, ""]:
        return self.focal.astype(dtype)

    def principal_point_or_nan(self, dtype) -> Float[Array, "2"]:
        if self.principal_point is None:
            return jnp.full(2, jnp.nan, dtype)
        return self.principal_point.astype(dtype)


def _real_scalar(value, name: str) -> float:
    """A Python float from a real number; ``bool`` and non-numbers raise ``ValueError``."""
    if isinstance(value, bool) or isinstance(value, np.bool_):
        raise ValueError(f"`{name}` should be a number, not {value!r}.")
    try:
        arr = np.asarray(value)
    except Exception:
        raise ValueError(f"`{name}` should be a number, not {value!r}.") from None
    if arr.shape != () or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise ValueError(f"`{name}` should be a real number, not {value!r}.")
    return float(arr)
