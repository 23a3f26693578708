"""The animation rig of a fitted face: transferred blend shapes, MRBF correctives, FAP gains.

A :class:`Rig` holds everything a fitted face needs to move (Xu, Akama & Tanaka, §1: the
MPEG-4 head gives "the animatable structure automatically after deformation"):

* **Blend-shape transfer.** Each blend shape of the generic head is a field of vertex deltas.
  On the fitted face a delta is re-expressed in the vertex's local frame (the rotation that
  takes the generic surface normal to the fitted one) and scaled by the fitted face's FAPU
  (eye separation ES and eye–nose ENS above the nose, mouth width MW and mouth–nose MNS
  below it, lid opening IRISD vertically around the eyes), so that a smile is as wide as the
  new mouth. Rigid parts (eyeballs, teeth, tongue) carry their deltas by the similarity that
  maps the part of the generic head onto the fitted one. Left/right pairs are made exact
  mirror images of each other first, so that symmetric weights give a symmetric face.
* **MRBF correctives.** For every feature point a FAP moves, a scalar field that is 1 at that
  point, 0 at the other feature points of its influence region and 0 on the region's border,
  fitted by the paper's multilevel RBF network (§3.2, the same engine as the deformation).
  Whatever part of a FAP's motion the blend shapes do not deliver at its feature point is
  propagated through the region by this field; where no blend shape exists (nose, ears,
  tongue) it carries all of it.
* **FAP gains.** For every FAP and direction, the blend shapes that carry it and how far one
  unit of their weight moves its feature point along its axis, measured on the transferred
  shapes in FAP units of the fitted face.

Everything is linear in the morph weights except the eyeball and head rotations, so the rig
maps one-to-one onto glTF morph targets plus node rotations (:func:`write_glb`).
"""

from __future__ import annotations

import dataclasses
import io as _io
import json
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from jaxtyping import Float, Int

from ..face import FaceModel
from ..io import KabukiInputError, atomic_path
from ._faps import FAP_TABLE, FAPInfo
from ._names import canonical_name, mirror_name_of, resolve_names

__all__ = ["CORRECTIVE_SCALE", "RIG_FORMAT", "Rig", "build_rig", "read_rig", "write_rig"]

RIG_FORMAT = "kabuki-jax-rig/1"
CORRECTIVE_SCALE = 0.01
"""Metres of motion at its feature point for weight 1 of a corrective morph target."""

# A shape carries a FAP only if, at weight 1, it moves the FAP's point along the FAP's axis by
# at least this many FAP units, and largely along that axis (the cosine below: a jaw turns
# about its hinge, so FDP 2.1 moves back as it moves down).
_MIN_PROJECTION = 20.0
_MIN_ALIGNMENT = 0.3

# Influence-region groups of the MRBF correctives: named regions of the head, or a part.
_GROUPS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "mouth": ("mouth", "jaw"),
        "eyes": ("eyes",),
        "brows": ("brows", "forehead"),
        "cheeks": ("cheeks",),
        "nose": ("nose",),
        "ears": ("ears",),
    }
)
_PART_GROUPS = ("tongue",)
_SMOOTHING_STEPS = 12  # one-ring means of the local deformation gradient (transfer)
_BUCKET_POINTS = 96  # padded RBF problem size: one compilation serves every region
_BUCKET_VALUES = 24


@dataclasses.dataclass(frozen=True, eq=False)
class FAPGain:
    """How FAP ``number`` drives the shapes, per direction (``+1`` / ``-1``).

    ``shapes[d]``: target indices; ``effect[d]``: FAP units moved along the FAP's signed axis
    per unit weight of each of them (the sum is > 0 for ``d = +1`` and < 0 for ``d = -1``).
    ``corrective``: the index of the corrective target of the FAP's feature point and axis.
    """

    number: int
    shapes: Mapping[int, tuple[int, ...]]
    effect: Mapping[int, tuple[float, ...]]
    corrective: int | None


@dataclasses.dataclass(frozen=True, eq=False)
class Rig:
    """A fitted face ready to animate (see the module docstring). Immutable.

    Attributes
    ----------
    vertices : (V, 3) float32, the neutral fitted face (head frame, metres).
    faces : (F, 3) int32; uvs : (V, 2) float32 (v up); texture : (S, S, 3) uint8 or ``None``.
    target_names : names of the K morph targets: the blend shapes, then the correctives
        (``"fdp_2.1_y"``: its feature point and axis).
    targets : (K, V, 3) float32 deltas at weight 1.
    n_blend : how many of the targets are blend shapes.
    fdp : feature point name → vertex index.
    fapu : the FAPU distances of the fitted face (ES0, IRISD0, ENS0, MNS0, MW0; metres).
    eye_label : (V,) int8, 0 for the left eyeball, 1 for the right one, −1 elsewhere.
    eye_centres : (2, 3) and eye_radii : (2,), the eyeball spheres (left, right).
    pivot : (3,) the centre of head rotation (an estimate of FDP 7.1, top of the spine).
    gains : FAP number → :class:`FAPGain`, for the translational FAPs.
    """

    vertices: Float[np.ndarray, "V 3"]
    faces: Int[np.ndarray, "F 3"]
    uvs: Float[np.ndarray, "V 2"]
    texture: np.ndarray | None
    target_names: tuple[str, ...]
    targets: Float[np.ndarray, "K V 3"]
    n_blend: int
    fdp: Mapping[str, int]
    fapu: Mapping[str, float]
    eye_label: Int[np.ndarray, " V"]
    eye_centres: Float[np.ndarray, "2 3"]
    eye_radii: Float[np.ndarray, " 2"]
    pivot: Float[np.ndarray, " 3"]
    gains: Mapping[int, FAPGain]

    @property
    def blend_names(self) -> tuple[str, ...]:
        return self.target_names[: self.n_blend]

    def fap_unit(self, fap: int) -> float:
        """Metres (or radians, for ``AU``) per unit value of FAP ``fap`` on this face."""
        unit = FAP_TABLE[fap].unit
        if unit == "AU":
            return 1e-5
        return self.fapu[unit + "0"] / 1024.0

    def blend_index(self, name: str) -> int:
        """Index of a blend shape by any spelling of its name (see ``canonical_name``)."""
        table = {canonical_name(n): i for i, n in enumerate(self.blend_names)}
        c = canonical_name(name)
        if c not in table:
            raise KabukiInputError(
                f"unknown blend-shape name {name!r}; this face has {', '.join(self.blend_names)}"
            )
        return table[c]


# ------------------------------------------------------------------------------ geometry


def welded_normals(
    vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None
) -> np.ndarray:
    """Area-weighted unit vertex normals (:func:`kabuki_jax.render.vertex_normals`) with UV-seam
    copies welded, so that a seam gets one normal. ``weld``: each vertex's welded index
    (``FaceModel.weld``); by default vertices at the same position are welded."""
    from ..render import vertex_normals

    key = np.round(vertices, 9) if weld is None else np.asarray(weld)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    return vertex_normals(vertices[first], inverse[faces])[inverse]


def _local_rotations(
    generic: np.ndarray, fitted: np.ndarray, faces: np.ndarray, weld: np.ndarray
) -> np.ndarray:
    """(V, 3, 3): the rotation of each vertex's neighbourhood from the generic to the fitted
    face — the polar factor of the least-squares map of its one-ring edges and its normal
    (Sumner & Popović 2004 use the same local deformation gradient, per triangle). Welded
    (UV-seam) copies share one neighbourhood, hence one rotation."""
    _, inverse = np.unique(weld, return_inverse=True)
    n_w = inverse.max() + 1
    ng = welded_normals(generic, faces, weld)
    nf = welded_normals(fitted, faces, weld)
    A = np.zeros((n_w, 3, 3))  # Σ e_g e_gᵀ
    B = np.zeros((n_w, 3, 3))  # Σ e_f e_gᵀ
    Lf = np.zeros(n_w)  # Σ |e_f|²
    for i, j in ((0, 1), (1, 2), (2, 0), (1, 0), (2, 1), (0, 2)):
        a, b = faces[:, i], faces[:, j]
        eg, ef = generic[b] - generic[a], fitted[b] - fitted[a]
        np.add.at(A, inverse[a], eg[:, :, None] * eg[:, None, :])
        np.add.at(B, inverse[a], ef[:, :, None] * eg[:, None, :])
        np.add.at(Lf, inverse[a], (ef**2).sum(1))
    first = np.zeros(n_w, int)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    # The normal term, weighted like an edge and stretched by the local scale, pins the map
    # off the surface (so that a uniformly scaled face gets exactly no rotation).
    Lg = np.trace(A, axis1=1, axis2=2)
    scale = (Lg / 3.0)[:, None, None]
    sigma = np.sqrt(np.divide(Lf, Lg, out=np.ones_like(Lg), where=Lg > 0))[:, None, None]
    gn, fn = ng[first], nf[first]
    A = A + scale * gn[:, :, None] * gn[:, None, :]
    B = B + scale * sigma * fn[:, :, None] * gn[:, None, :]
    ok = scale[:, 0, 0] > 0
    J = np.repeat(np.eye(3)[None], n_w, axis=0)
    J[ok] = B[ok] @ np.linalg.inv(A[ok])
    # A drawing's fit can tilt a few triangles hard (a chin pushed forward); the expression
    # moves whole features, so the gradient is averaged over a neighbourhood of some
    # centimetres (repeated one-ring means) before its rotation is taken.
    wf = inverse[faces]
    e = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    degree = np.bincount(e.ravel(), minlength=n_w).astype(float) + 1.0
    for _ in range(_SMOOTHING_STEPS):
        acc = J.copy()
        np.add.at(acc, e[:, 0], J[e[:, 1]])
        np.add.at(acc, e[:, 1], J[e[:, 0]])
        J = acc / degree[:, None, None]
    u, _, vt = np.linalg.svd(J)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return (u @ vt)[inverse]


def _similarity(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation and scale of the least-squares similarity src → dst (Umeyama 1991)."""
    a = src - src.mean(0)
    b = dst - dst.mean(0)
    u, s, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = u @ D @ vt
    var = float((a**2).sum())
    scale = float((s * np.diag(D)).sum() / var) if var > 0 else 1.0
    return R, scale


def face_fapu(head: FaceModel, vertices: np.ndarray) -> dict[str, float]:
    """The FAPU distances of a face in the head's topology (ISO/IEC 14496-2 §C), metres.

    Measured as :attr:`FaceModel.fapu` defines them; a distance whose feature points the head
    lacks is scaled from the head's own value by the eye separation.
    """
    p = {n: np.asarray(vertices[i], np.float64) for n, i in head.fdp.items()}
    out = {}
    have = lambda *names: all(n in p for n in names)
    if have("3.5", "3.6"):
        out["ES0"] = float(np.linalg.norm(p["3.5"] - p["3.6"]))
    if have("3.1", "3.3"):
        out["IRISD0"] = float(np.linalg.norm(p["3.1"] - p["3.3"]))
    if have("3.5", "3.6", "9.15"):
        out["ENS0"] = float((p["3.5"][1] + p["3.6"][1]) / 2 - p["9.15"][1])
    if have("9.15", "2.2"):
        out["MNS0"] = float(p["9.15"][1] - p["2.2"][1])
    if have("8.3", "8.4"):
        out["MW0"] = float(np.linalg.norm(p["8.3"] - p["8.4"]))
    ratio = out.get("ES0", head.fapu["ES0"]) / head.fapu["ES0"]
    for k in ("ES0", "IRISD0", "ENS0", "MNS0", "MW0"):
        if not out.get(k, 0.0) > 0:
            out[k] = head.fapu[k] * ratio
    return out


# ----------------------------------------------------------------------- blend shapes


def _symmetric_shapes(head: FaceModel) -> dict[str, np.ndarray]:
    """The head's blend shapes with each left/right pair made exact mirrors of each other."""
    flip = np.array([-1.0, 1.0, 1.0])
    mirror = np.asarray(head.mirror)

    def m(d):
        return d[mirror] * flip

    canon = {canonical_name(n): n for n in head.blend_shapes}
    out: dict[str, np.ndarray] = {}
    for c, name in canon.items():
        d = np.asarray(head.blend_shapes[name], np.float64)
        other = mirror_name_of(c, canon)
        if other is None:
            out[name] = 0.5 * (d + m(d))
        elif c.endswith("l"):
            left = 0.5 * (d + m(np.asarray(head.blend_shapes[canon[other]], np.float64)))
            out[name] = left
            out[canon[other]] = m(left)
    return {n: out[n] for n in head.blend_shapes}


def _transfer(
    head: FaceModel, vertices: np.ndarray, shapes: Mapping[str, np.ndarray], fapu: Mapping
) -> dict[str, np.ndarray]:
    """Blend-shape deltas carried onto ``vertices`` (see the module docstring)."""
    g = np.asarray(head.vertices, np.float64)
    faces = np.asarray(head.faces)
    R = _local_rotations(g, vertices, faces, np.asarray(head.weld))
    r = {k: fapu[k] / head.fapu[k] for k in ("ES0", "IRISD0", "ENS0", "MNS0", "MW0")}
    # Upper face: eye separation across, eye–nose down; lower face: mouth width and mouth–nose.
    y_nose = g[head.fdp["9.15"], 1] if "9.15" in head.fdp else 0.0
    t = np.clip((g[:, 1] - y_nose) / (0.5 * head.fapu["MNS0"]) + 0.5, 0.0, 1.0)
    sx = t * r["ES0"] + (1 - t) * r["MW0"]
    sy = t * r["ENS0"] + (1 - t) * r["MNS0"]
    if "eyes" in head.regions:
        eyes = np.asarray(head.regions["eyes"])
        sy = np.where(eyes, r["IRISD0"], sy)
    S = np.stack([sx, sy, np.sqrt(sx * sy)], axis=1)
    # Rigid parts: one similarity per part (eyeballs per side).
    rigid: list[tuple[np.ndarray, np.ndarray, float]] = []
    for part, mask in head.parts.items():
        if part == "skin":
            continue
        mask = np.asarray(mask)
        pieces = [mask & (g[:, 0] > 0), mask & (g[:, 0] <= 0)] if part == "eyes" else [mask]
        for piece in pieces:
            if piece.sum() >= 4:
                Rp, sp = _similarity(g[piece], vertices[piece])
                rigid.append((piece, Rp, sp))
    out = {}
    for name, d in shapes.items():
        new = np.einsum("nij,nj->ni", R, d * S)
        for piece, Rp, sp in rigid:
            new[piece] = sp * d[piece] @ Rp.T
        out[name] = new
    return out


# --------------------------------------------------------------------------- correctives


def _edges(faces: np.ndarray) -> np.ndarray:
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def _group_masks(head: FaceModel, driven: dict[str, list[str]]) -> dict[str, np.ndarray]:
    skin = np.asarray(head.parts.get("skin", np.ones(len(head.vertices), bool)))
    g = np.asarray(head.vertices)
    out = {}
    for group, points in driven.items():
        if group in _PART_GROUPS and group in head.parts:
            out[group] = np.asarray(head.parts[group]).copy()
            continue
        names = [r for r in _GROUPS.get(group, ()) if r in head.regions]
        if names:
            mask = np.zeros(len(g), bool)
            for r in names:
                mask |= np.asarray(head.regions[r])
            mask &= skin
        else:  # a head without this region: the skin near the group's points
            c = g[[head.fdp[p] for p in points]]
            d = np.linalg.norm(g[:, None, :] - c[None], axis=2).min(1)
            mask = skin & (d < 0.4 * head.fapu["ES0"])
        for p in points:
            mask[head.fdp[p]] = True
        out[group] = mask
    return out


def _farthest(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` points spread by farthest-point sampling (deterministic)."""
    if k >= len(points):
        return np.arange(len(points))
    if k <= 0:
        return np.zeros(0, int)
    chosen = [int(np.argmax(points[:, 1]))]
    d = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        chosen.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.asarray(chosen)


def _anchors(
    head: FaceModel, group: str, mask: np.ndarray, verts: np.ndarray, budget: int
) -> np.ndarray:
    """Vertex indices where a region's corrective is held at zero: its border (for a closed
    part such as the tongue, its back end), at most ``budget`` of them, spread evenly and
    chosen in mirror pairs so that a symmetric face keeps symmetric fields."""
    if group in _PART_GROUPS:
        idx = np.flatnonzero(mask)
        z = verts[idx, 2]
        border = idx[z <= z.min() + 0.25 * (z.max() - z.min())]
    else:
        e = _edges(np.asarray(head.faces))
        cross = mask[e[:, 0]] != mask[e[:, 1]]
        flag = np.zeros_like(mask)
        flag[e[cross].ravel()] = True
        border = np.flatnonzero(flag & mask)
    x = verts[border, 0]
    eps = 1e-6 * float(np.abs(verts).max())
    left, centre = border[x > eps], border[np.abs(x) <= eps]
    n_centre = min(len(centre), max(budget // 8, 2))
    n_left = max((budget - n_centre) // 2, 0)
    pick_l = left[_farthest(verts[left], n_left)]
    pick_c = centre[_farthest(verts[centre], n_centre)]
    mirror = np.asarray(head.mirror)
    return np.r_[pick_l, mirror[pick_l], pick_c].astype(int)


def _corrective_fields(
    head: FaceModel, verts: np.ndarray, driven: dict[str, list[str]]
) -> dict[str, np.ndarray]:
    """FDP name → (V,) field: 1 at the point, 0 at the region's other points and border."""
    import jax.numpy as jnp

    from ..rbf import fit_multilevel

    masks = _group_masks(head, driven)
    fields: dict[str, np.ndarray] = {}
    dtype = jnp.result_type(float)
    for group, points in driven.items():
        mask = masks[group]
        pidx = [head.fdp[p] for p in points]
        others = [i for n, i in head.fdp.items() if mask[i] and n not in points]
        budget = _BUCKET_POINTS - len(pidx) - len(others)
        anchors = _anchors(head, group, mask, verts, budget)
        cand = np.r_[np.asarray(pidx), np.asarray(others, int), anchors]
        # One centre per position: seam copies and shared points would repeat a centre.
        _, first = np.unique(np.round(verts[cand], 7), axis=0, return_index=True)
        first = np.sort(first)
        keep = cand[first]
        drive = [int(np.flatnonzero(keep == i)[0]) for i in pidx]
        if len(keep) > _BUCKET_POINTS or len(points) > _BUCKET_VALUES:
            raise ValueError(f"region {group!r} is too large for the corrective bucket")
        x = np.zeros((_BUCKET_POINTS, 3))
        x[: len(keep)] = verts[keep]
        x[len(keep) :] = verts[keep[0]]  # masked out
        y = np.zeros((_BUCKET_POINTS, _BUCKET_VALUES))
        for col, row in enumerate(drive):
            y[row, col] = 1.0
        valid = np.zeros(_BUCKET_POINTS, bool)
        valid[: len(keep)] = True
        model = fit_multilevel(
            jnp.asarray(x, dtype), jnp.asarray(y, dtype), mask=jnp.asarray(valid)
        )
        values = np.array(model(jnp.asarray(verts, dtype)), np.float64)
        values[~mask] = 0.0
        for col, name in enumerate(points):
            fields[name] = values[:, col]
    return fields


# ---------------------------------------------------------------------------- the rig


def _choose(
    fap: FAPInfo, alternatives, table, shapes: Mapping[str, np.ndarray], index: int, unit: float
) -> tuple[tuple[str, ...], tuple[float, ...]] | None:
    """The first alternative whose shapes move the FAP's point along its axis enough."""
    for alt in alternatives:
        names = resolve_names(alt, table)
        if names is None:
            continue
        per = [fap.sign * float(shapes[n][index, fap.axis_index]) / unit for n in names]
        total = np.sum([shapes[n][index] for n in names], axis=0)
        along = abs(sum(per))
        norm = float(np.linalg.norm(total)) / unit
        if along >= _MIN_PROJECTION and along >= _MIN_ALIGNMENT * norm:
            return names, tuple(per)
    return None


def build_rig(
    head: FaceModel,
    vertices: Float[np.ndarray, "V 3"],
    texture: np.ndarray | None = None,
) -> Rig:
    """Make the animation rig of a face in ``head``'s topology (see the module docstring).

    Parameters
    ----------
    head : the generic head the face was fitted from (any :class:`FaceModel`).
    vertices : (V, 3) the fitted face (``FaceFit.vertices``), or the head's own vertices.
    texture : its texture (``FaceFit.texture``), kept for the exports.
    """
    if not isinstance(head, FaceModel):
        raise TypeError(f"`head` should be a FaceModel, not {type(head).__name__}")
    verts = np.asarray(vertices, np.float64)
    if verts.shape != head.vertices.shape:
        raise ValueError(f"`vertices` should have shape {head.vertices.shape}, got {verts.shape}")
    if not np.isfinite(verts).all():
        raise ValueError("`vertices` contain NaN or infinite values")
    fapu = face_fapu(head, verts)
    shapes = _transfer(head, verts, _symmetric_shapes(head), fapu)
    blend_names = tuple(head.blend_shapes)
    table = {canonical_name(n): n for n in blend_names}
    unit_of = {k: fapu[k] / 1024.0 for k in fapu}

    chosen: dict[int, dict[int, tuple[tuple[str, ...], tuple[float, ...]]]] = {}
    driven: dict[str, list[str]] = {}
    corrective_key: dict[int, str] = {}
    for fap in FAP_TABLE.values():
        if fap.kind != "move" or fap.fdp not in head.fdp:
            continue
        i = head.fdp[fap.fdp]
        unit = unit_of[fap.unit + "0"]
        chosen[fap.number] = {}
        for d, alts in ((1, fap.positive), (-1, fap.negative)):
            pick = _choose(fap, alts, table, shapes, i, unit)
            if pick is not None and np.sign(sum(pick[1])) == d:
                chosen[fap.number][d] = pick
        group = fap.region if fap.region is not None else "mouth"
        if fap.fdp not in driven.setdefault(group, []):
            driven[group].append(fap.fdp)
        corrective_key[fap.number] = f"fdp_{fap.fdp}_{fap.axis}"
    fields = _corrective_fields(head, verts, driven)

    names = list(blend_names)
    targets = [shapes[n] for n in blend_names]
    corr_index: dict[str, int] = {}
    for fap in FAP_TABLE.values():
        key = corrective_key.get(fap.number)
        if key is None or key in corr_index:
            continue
        delta = np.zeros_like(verts)
        delta[:, fap.axis_index] = CORRECTIVE_SCALE * fields[fap.fdp]
        corr_index[key] = len(names)
        names.append(key)
        targets.append(delta)
    index = {n: k for k, n in enumerate(names)}
    gains = {
        number: FAPGain(
            number=number,
            shapes=MappingProxyType({d: tuple(index[n] for n in c[0]) for d, c in per.items()}),
            effect=MappingProxyType({d: c[1] for d, c in per.items()}),
            corrective=corr_index[corrective_key[number]],
        )
        for number, per in chosen.items()
    }
    eye_label, centres, radii = _eyes(head, verts)
    return Rig(
        vertices=verts.astype(np.float32),
        faces=np.asarray(head.faces, np.int32),
        uvs=np.asarray(head.uvs, np.float32),
        texture=None if texture is None else np.ascontiguousarray(texture, np.uint8),
        target_names=tuple(names),
        targets=np.stack(targets).astype(np.float32),
        n_blend=len(blend_names),
        fdp=MappingProxyType(dict(head.fdp)),
        fapu=MappingProxyType(fapu),
        eye_label=eye_label,
        eye_centres=centres,
        eye_radii=radii,
        pivot=_pivot(head, verts),
        gains=MappingProxyType(gains),
    )


def _eyes(head: FaceModel, verts: np.ndarray):
    from ..render._shade import fit_sphere

    label = np.full(len(verts), -1, np.int8)
    centres = np.zeros((2, 3))
    radii = np.zeros(2)
    eyes = np.asarray(head.parts.get("eyes", np.zeros(len(verts), bool)))
    for side, sel in enumerate((eyes & (verts[:, 0] > 0), eyes & (verts[:, 0] <= 0))):
        if sel.sum() >= 4:
            label[sel] = side
            centres[side], radii[side] = fit_sphere(verts[sel])
        else:  # no eyeball geometry: rotate about the pupil point, nothing moves
            pupil = "3.5" if side == 0 else "3.6"
            if pupil in head.fdp:
                centres[side] = verts[head.fdp[pupil]]
    return label, centres, radii


def _pivot(head: FaceModel, verts: np.ndarray) -> np.ndarray:
    """The head's centre of rotation: FDP 7.1 (top of the spine) has no surface vertex, so it
    is put on the mid-plane at the height and depth of the lower ear–face contacts."""
    names = [n for n in ("10.7", "10.8") if n in head.fdp]
    if names:
        p = verts[[head.fdp[n] for n in names]].mean(0)
    else:
        p = verts.mean(0)
    return np.array([0.0, p[1], p[2]])


def rig_from_fit(fit: Any) -> Rig:
    """The rig of a :class:`~kabuki_jax.FaceFit` (its head, fitted vertices and texture)."""
    try:
        head, vertices, texture = fit.head, fit.vertices, fit.texture
    except AttributeError:
        raise TypeError(
            f"expected a FaceFit (from fit_drawing) or a Rig, not {type(fit).__name__}"
        ) from None
    return build_rig(head, vertices, texture)


# -------------------------------------------------------------------------------- files


def write_rig(fit_or_rig: Any, path: str | Path) -> Path:
    """Write the rig of a fit to ``path`` (``rig.npz`` of a FIT_DIR), atomically.

    ``kabuki-jax animate FIT_DIR`` reads it back with :func:`read_rig`; it holds the fitted
    neutral face, the morph targets and the FAP gains (the texture stays in texture.png).
    """
    rig = fit_or_rig if isinstance(fit_or_rig, Rig) else rig_from_fit(fit_or_rig)
    meta = {
        "format": RIG_FORMAT,
        "target_names": list(rig.target_names),
        "n_blend": rig.n_blend,
        "fdp": dict(rig.fdp),
        "fapu": dict(rig.fapu),
        "gains": {
            str(g.number): {
                "shapes": {str(d): list(s) for d, s in g.shapes.items()},
                "effect": {str(d): list(e) for d, e in g.effect.items()},
                "corrective": g.corrective,
            }
            for g in rig.gains.values()
        },
    }
    buf = _io.BytesIO()
    np.savez_compressed(
        buf,
        meta=np.array(json.dumps(meta)),
        vertices=rig.vertices,
        faces=rig.faces,
        uvs=rig.uvs,
        targets=rig.targets,
        eye_label=rig.eye_label,
        eye_centres=rig.eye_centres,
        eye_radii=rig.eye_radii,
        pivot=rig.pivot,
    )
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    return path


def read_rig(path: str | Path, texture: np.ndarray | None = None) -> Rig:
    """Read a rig written by :func:`write_rig` (one-line ``KabukiInputError`` if it is not)."""
    from ..io._errors import read_input_bytes

    path, data = read_input_bytes(path, "animation rig")
    try:
        with np.load(_io.BytesIO(data), allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        meta = json.loads(str(d["meta"]))
        if meta.get("format") != RIG_FORMAT:
            raise ValueError(f"format {meta.get('format')!r}")
        targets = d["targets"].astype(np.float32)
        gains = {
            int(k): FAPGain(
                number=int(k),
                shapes=MappingProxyType({int(a): tuple(b) for a, b in g["shapes"].items()}),
                effect=MappingProxyType({int(a): tuple(b) for a, b in g["effect"].items()}),
                corrective=g["corrective"],
            )
            for k, g in meta["gains"].items()
        }
        return Rig(
            vertices=d["vertices"].astype(np.float32),
            faces=d["faces"].astype(np.int32),
            uvs=d["uvs"].astype(np.float32),
            texture=texture,
            target_names=tuple(meta["target_names"]),
            targets=targets,
            n_blend=int(meta["n_blend"]),
            fdp=MappingProxyType(dict(meta["fdp"])),
            fapu=MappingProxyType(dict(meta["fapu"])),
            eye_label=d["eye_label"].astype(np.int8),
            eye_centres=d["eye_centres"].astype(np.float64),
            eye_radii=d["eye_radii"].astype(np.float64),
            pivot=d["pivot"].astype(np.float64),
            gains=MappingProxyType(gains),
        )
    except (KeyError, ValueError, TypeError, OSError) as err:
        raise KabukiInputError(f"{path}: not a kabuki-jax animation rig ({err})") from None
