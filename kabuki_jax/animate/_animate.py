"""Driving a rig: FAP values or blend-shape weights → morph weights, rotations, vertices.

A frame is ``neutral + Σ_k w_k · target_k`` (blend shapes and MRBF correctives), then each
eyeball turned about its centre, then the whole head turned about the pivot (FDP 7.1). The
same numbers become the glTF morph weights and node rotations, so the GLB plays exactly what
:func:`animate` computes.

FAP → weights, per frame (MPEG-4 ISO/IEC 14496-2; the table is in ``docs/animation.md``):

1. every non-zero FAP asks, for each blend shape of its direction, the weight that alone
   would move its feature point by ``value × FAPU`` along its axis;
2. a blend shape asked by several FAPs (inner and outer lip contour, say) gets the mean of
   what they ask;
3. the difference between what each non-zero FAP asked and what its own shapes now deliver
   at its point is carried by that point's MRBF corrective. A FAP at zero leaves its point
   to the other FAPs' shapes, so the lower lip rides on the opening jaw (FAP 3) and the outer
   lip corner on the inner one.

So a FAP alone moves its point by exactly its value, and each point's motion is local to its
influence region.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from jaxtyping import Float

from ..io import KabukiInputError
from ._faps import FAP_TABLE, N_FAPS
from ._rig import CORRECTIVE_SCALE, Rig, rig_from_fit
from ._sequence import FapSequence, WeightSequence

__all__ = ["Animation", "animate", "fap_weights", "rotation_matrices"]


@dataclasses.dataclass(frozen=True, eq=False)
class Animation:
    """Frames of a driven rig.

    Attributes
    ----------
    rig : the rig that was driven.
    fps : frames per second.
    weights : (T, K) morph weights of ``rig.target_names``.
    eye_rotation : (T, 2, 3) rotation vectors (axis × angle, radians) of the left and right
        eyeball about their centres; eye_offset : (T, 2, 3) their translation (metres).
    head_rotation : (T, 3) rotation vector of the head about ``rig.pivot``.
    vertices : (T, V, 3) float32 positions of every frame.
    """

    rig: Rig
    fps: float
    weights: Float[np.ndarray, "T K"]
    eye_rotation: Float[np.ndarray, "T 2 3"]
    eye_offset: Float[np.ndarray, "T 2 3"]
    head_rotation: Float[np.ndarray, "T 3"]
    vertices: Float[np.ndarray, "T V 3"]

    @property
    def n_frames(self) -> int:
        return int(self.weights.shape[0])

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.fps


def _rotvec_matrix(r: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors → (..., 3, 3) matrices (Rodrigues)."""
    r = np.asarray(r, np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    k = np.divide(r, theta, out=np.zeros_like(r), where=theta > 0)
    K = np.zeros((*r.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    t = theta[..., None]
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * (K @ K)


def _matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → rotation vectors (angles below π)."""
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    s = np.sin(theta)[..., None]
    small = s < 1e-9
    return np.where(small, 0.5 * w, w * (theta[..., None] / np.where(small, 1.0, 2 * s)))


def rotation_matrices(yaw, pitch, roll=0.0) -> np.ndarray:
    """R = R_y(yaw) · R_x(pitch) · R_z(roll) in the head frame (radians).

    Positive yaw turns the face towards the subject's left (+x), positive pitch nods it down,
    positive roll tilts the top of the head towards the subject's right (−x): the MPEG-4
    directions of FAPs 48–50 and 23–26.
    """
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (yaw, pitch, roll)))
    cy, sy, cp, sp, cr, sr = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    z, o = np.zeros_like(yaw + pitch + roll), np.ones_like(yaw + pitch + roll)
    Ry = np.stack(
        [np.stack([cy, z, sy], -1), np.stack([z, o, z], -1), np.stack([-sy, z, cy], -1)], -2
    )
    Rx = np.stack(
        [np.stack([o, z, z], -1), np.stack([z, cp, -sp], -1), np.stack([z, sp, cp], -1)], -2
    )
    Rz = np.stack(
        [np.stack([cr, -sr, z], -1), np.stack([sr, cr, z], -1), np.stack([z, z, o], -1)], -2
    )
    return Ry @ Rx @ Rz


def fap_weights(rig: Rig, values: Float[np.ndarray, "T 68"]) -> Float[np.ndarray, "T K"]:
    """Morph weights of every frame from FAP values (steps 1–3 of the module docstring)."""
    values = np.asarray(values, np.float64)
    T = values.shape[0]
    K = len(rig.target_names)
    out = np.zeros((T, K))
    for t in range(T):
        asks: dict[int, list[float]] = {}
        active = []
        for number, gain in rig.gains.items():
            v = values[t, number - 1]
            if v == 0.0:
                continue
            d = 1 if v > 0 else -1
            active.append((number, gain, v, d))
            shapes = gain.shapes.get(d, ())
            total = abs(sum(gain.effect.get(d, ())))
            for k in shapes:
                asks.setdefault(k, []).append(abs(v) / total)
        for k, ws in asks.items():
            out[t, k] = float(np.mean(ws))
        for _, gain, v, d in active:
            _add_residual(rig, out[t], gain, v, d)
        # A one-sided FAP holds its partner's point, unless the partner FAP moves it too: its
        # shapes may reach the other side (browInnerUp for FAP 31 on a head without
        # browInnerUp_L; the ICT head's browInnerUpLeft lifts the right inner brow 1.4 mm).
        for number, _, _, _ in active:
            partner = _PARTNER.get(number)
            if partner is not None and values[t, partner - 1] == 0.0 and partner in rig.gains:
                _hold(rig, out[t], rig.gains[partner])
    return out


def _hold(rig: Rig, w: np.ndarray, gain) -> None:
    """Cancel, on the FAP's corrective, the motion that weights ``w`` give its feature point
    along its axis (the corrective's field is 1 there)."""
    info = FAP_TABLE[gain.number]
    j, axis = rig.fdp[info.fdp], info.axis_index
    along = rig.targets[:, j, axis].astype(np.float64)
    w[gain.corrective] -= float(w @ along) / float(along[gain.corrective])


def _add_residual(rig: Rig, w: np.ndarray, gain, value: float, d: int) -> None:
    """Put on the FAP's corrective what its shapes at weights ``w`` miss of ``value``."""
    own = sum(w[k] * e for k, e in zip(gain.shapes.get(d, ()), gain.effect.get(d, ()), strict=True))
    residual = value - own  # FAP units along the FAP's signed axis
    info = FAP_TABLE[gain.number]
    w[gain.corrective] += residual * rig.fap_unit(gain.number) * info.sign / CORRECTIVE_SCALE


def _partners() -> dict[int, int]:
    """Left FAP ↔ right FAP (``raise_l_i_eyebrow`` ↔ ``raise_r_i_eyebrow``, …)."""
    by_name = {f.name: f.number for f in FAP_TABLE.values()}
    out = {}
    for f in FAP_TABLE.values():
        for a, b in (("_l_", "_r_"), ("_r_", "_l_"), ("_lm", "_rm"), ("_rm", "_lm")):
            if a in f.name and f.name.replace(a, b) in by_name:
                out[f.number] = by_name[f.name.replace(a, b)]
                break
    return out


_PARTNER = _partners()


def _fap_rotations(rig: Rig, values: np.ndarray):
    au = 1e-5
    v = np.asarray(values, np.float64)
    eyes = np.stack(
        [
            _matrix_rotvec(rotation_matrices(v[:, 22] * au, v[:, 24] * au)),
            _matrix_rotvec(rotation_matrices(v[:, 23] * au, v[:, 25] * au)),
        ],
        axis=1,
    )
    offset = np.zeros((len(v), 2, 3))
    offset[:, 0, 2] = v[:, 26] * rig.fap_unit(27)
    offset[:, 1, 2] = v[:, 27] * rig.fap_unit(28)
    head = _matrix_rotvec(rotation_matrices(v[:, 48] * au, v[:, 47] * au, v[:, 49] * au))
    return eyes, offset, head


_LID_MARGIN = 0.01  # of the eyeball's size: how close a lid may come to the ball


def _ray_lengths(
    origins: np.ndarray, directions: np.ndarray, tri: np.ndarray, fallback: float
) -> np.ndarray:
    """Distance from each origin along its unit direction to the farthest triangle it hits
    (Möller–Trumbore); ``fallback`` where it hits none."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    h = np.cross(directions[:, None, :], e2[None])
    a = np.einsum("fk,nfk->nf", e1, h)
    ok = np.abs(a) > 1e-18
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = origins[:, None, :] - tri[None, :, 0]
    u = f * np.einsum("nfk,nfk->nf", s, h)
    q = np.cross(s, e1[None])
    v = f * np.einsum("nk,nfk->nf", directions, q)
    t = f * np.einsum("fk,nfk->nf", e2, q)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    best = np.where(hit, t, -np.inf).max(axis=1)
    return np.where(np.isfinite(best), best, fallback)


def _horizontal_clearance(p: np.ndarray, c: np.ndarray, tri: np.ndarray, r: float):
    """For points p: their horizontal distance from the eyeball's vertical axis through c,
    and the eyeball surface's along the same horizontal ray (NaN above or below the ball)."""
    origin = p.copy()
    origin[:, [0, 2]] = c[[0, 2]]
    rel = p - origin
    d = np.linalg.norm(rel, axis=1)
    inside_band = (np.abs(p[:, 1] - c[1]) < 0.95 * r) & (d > 1e-9)
    direction = rel / np.maximum(d, 1e-12)[:, None]
    rho = np.full(len(p), np.nan)
    if inside_band.any():
        rho[inside_band] = _ray_lengths(origin[inside_band], direction[inside_band], tri, np.nan)
    return d, rho, direction, origin


def _keep_lids_off_eyeballs(rig: Rig, v: np.ndarray, offset: np.ndarray) -> None:
    """Push skin that a frame moved into an eyeball back out, horizontally (in place).

    The lids slide over the eyeball: a skin vertex that rests outside the ball may come no
    closer to its surface than a small margin; one that rests inside it (the hidden lining
    of the socket) no deeper, relative to the surface, than it rests. The surface is the
    eyeball's own mesh (its front is not a sphere), as turned in the frame. The push is
    horizontal, away from the ball's vertical axis, so a lid keeps the height its FAPs gave
    it (FAPs 19–22 are vertical displacements) and moves forward over the ball instead.
    """
    skin = rig.eye_label < 0
    faces = np.asarray(rig.faces)
    rest = rig.vertices.astype(np.float64)
    for side in (0, 1):
        r = float(rig.eye_radii[side])
        sel = rig.eye_label == side
        if r <= 0 or not sel.any():
            continue
        c0 = rig.eye_centres[side]
        tris = faces[sel[faces].all(axis=1)]
        # Only skin within the ball's bounding sphere (and the margin) can be inside it.
        bound = (1.0 + 2 * _LID_MARGIN) * np.linalg.norm(rest[sel] - c0, axis=1).max()
        near = np.flatnonzero(skin & (np.linalg.norm(rest - c0, axis=1) < 1.5 * r))
        d0, rho0, _, _ = _horizontal_clearance(rest[near], c0, rest[tris], r)
        ratio = np.where(
            np.isfinite(rho0), np.minimum(d0 / rho0, 1.0 + _LID_MARGIN), 1.0 + _LID_MARGIN
        )
        for t in range(v.shape[0]):
            c = c0 + offset[t, side]
            cand = np.linalg.norm(v[t, near] - c, axis=1) < bound
            if not cand.any():
                continue
            idx = near[cand]
            d, rho, direction, origin = _horizontal_clearance(v[t, idx], c, v[t][tris], r)
            floor = ratio[cand] * rho
            inside = np.isfinite(floor) & (d < floor)
            if inside.any():
                v[t, idx[inside]] = origin[inside] + direction[inside] * floor[inside, None]


def pose_vertices(
    rig: Rig,
    weights: np.ndarray,
    eye_rotation: np.ndarray,
    eye_offset: np.ndarray,
    head_rotation: np.ndarray,
    *,
    collide: bool = True,
) -> np.ndarray:
    """(T, V, 3) vertices: morphs, then eyeballs turned about their centres, lids kept off
    the eyeballs, then the head turned about the pivot.

    ``collide=False`` skips the eyelid step, which is the one non-linear part of a frame (the
    GLB plays the frames without it)."""
    base = rig.vertices.astype(np.float64)
    flat = rig.targets.reshape(len(rig.target_names), -1).astype(np.float64)
    v = base[None] + (np.asarray(weights, np.float64) @ flat).reshape(len(weights), *base.shape)
    for side in (0, 1):
        sel = rig.eye_label == side
        if not sel.any():
            continue
        c = rig.eye_centres[side]
        # Frames without a turn are left untouched, so that a neutral frame is exact.
        for t in np.flatnonzero(np.any(eye_rotation[:, side] != 0, axis=1)):
            R = _rotvec_matrix(eye_rotation[t, side])
            v[t, sel] = (v[t, sel] - c) @ R.T + c
        v[:, sel] += eye_offset[:, side, None]
    if collide:
        _keep_lids_off_eyeballs(rig, v, np.asarray(eye_offset, np.float64))
    for t in np.flatnonzero(np.any(head_rotation != 0, axis=1)):
        R = _rotvec_matrix(head_rotation[t])
        v[t] = (v[t] - rig.pivot) @ R.T + rig.pivot
    return v.astype(np.float32)


def animate(fit: Any, sequence: FapSequence | WeightSequence | Any) -> Animation:
    """Animate a fitted face: ``kj.animate(fit, faps)`` → frames of vertices.

    Parameters
    ----------
    fit : a :class:`~kabuki_jax.FaceFit` or a :class:`Rig` (:func:`build_rig`; build it once
        to animate one face many times).
    sequence : a :class:`FapSequence` (MPEG-4 FAP values in FAPU of this face), a
        :class:`WeightSequence` (blend-shape weights by name, e.g. from an ARKit capture), or
        a (T, 68) array of FAP values at 25 fps.

    Returns
    -------
    Animation
        Morph weights, eye and head rotations and the (T, V, 3) vertices of every frame.
        Zero FAPs (or zero weights) give exactly the neutral fitted face.
    """
    rig = fit if isinstance(fit, Rig) else rig_from_fit(fit)
    if not isinstance(sequence, FapSequence | WeightSequence):
        arr = np.asarray(sequence, np.float64)
        if arr.ndim != 2 or arr.shape[1] != N_FAPS:
            raise KabukiInputError(
                f"`sequence` should be a FapSequence, a WeightSequence or a (T, {N_FAPS}) "
                f"array of FAP values, got shape {arr.shape}"
            )
        sequence = FapSequence(arr, fps=25.0)
    if isinstance(sequence, FapSequence):
        weights = fap_weights(rig, sequence.values)
        eyes, offset, head = _fap_rotations(rig, sequence.values)
    else:
        T = sequence.weights.shape[0]
        weights = np.zeros((T, len(rig.target_names)))
        for name, column in zip(sequence.names, sequence.weights.T, strict=True):
            weights[:, rig.blend_index(name)] += column
        eyes = np.zeros((T, 2, 3))
        offset = np.zeros((T, 2, 3))
        hr = sequence.head_rotation
        head = _matrix_rotvec(rotation_matrices(hr[:, 0], hr[:, 1], hr[:, 2]))
    vertices = pose_vertices(rig, weights, eyes, offset, head)
    return Animation(
        rig=rig,
        fps=float(sequence.fps),
        weights=weights.astype(np.float32),
        eye_rotation=eyes,
        eye_offset=offset,
        head_rotation=head,
        vertices=vertices,
    )
