"""The generic MPEG-4 head: mesh, UVs, feature points, regions, blend shapes and FAPU.

The head is the generic model that the drawing-driven deformation starts from (Xu, Akama &
Tanaka, §3: a generic MPEG-4 head whose feature points are moved onto those marked in the
drawing). It is built once from the MakeHuman HM08 base mesh by ``tools/build_head.py`` and
shipped as ``data/head.npz``; see ``data/LICENSE_ATTRIBUTION.md``.

Frame: metres, y up, the face looking along +z, the subject's left at +x, symmetric about
x = 0. The origin is on the mid-sagittal plane between the ears at eye height: at the height
of the eyeball centres and the depth of the ear–face attachment points (FDPs 10.7 / 10.9).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from jaxtyping import Bool, Float, Int

from .fdp import FDP_TABLE

__all__ = ["DEFAULT_HEAD", "HEADS", "FaceModel", "IdentityBasis", "load_head"]

_DATA = pathlib.Path(__file__).resolve().parent / "data"
_ASSET = _DATA / "head.npz"

#: Names accepted by :func:`load_head`, with their asset files (built by the tools named).
HEADS: Mapping[str, str] = MappingProxyType(
    {
        "makehuman": "head.npz (tools/build_head.py) + makehuman_extras.npz",
        "ict": "ict_head.npz (tools/build_ict_head.py)",
    }
)

#: The head :func:`load_head` (and so the pipeline, the command and the editor) uses when none
#: is named (read at each call). The ICT head, built from light-stage scans, is the better of
#: the two on the held-out tests of issue 9 (``benchmarks/RESULTS_fidelity.md``: held-out
#: Surrey faces 0.76/0.74/0.75× the rigid MakeHuman head's 3D error at 0°/45°/90° against
#: MakeHuman's 0.98/0.98/0.99×; the Sharaku print's held-out points about even, 0.59× of the
#: rigid fit's error for both). It was held back by its renders of the print, a dented crown
#: and the print's ground on its shoulders, until the hairline points slid
#: (``DeformationSettings.slide``) and the bake left the neck and shoulders to the skin tone.
#: The MakeHuman head stays selectable (``load_head("makehuman")``, ``--head makehuman``) and
#: is the head of the demo's actor and of ``synthetic_collection``, whose faces are made of
#: its shape targets.
DEFAULT_HEAD = "ict"

_FAPU_DISTANCES = ("ES0", "IRISD0", "ENS0", "MNS0", "MW0")


def _readonly(a: np.ndarray, dtype: Any) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def _frozen_masks(masks: Mapping[str, np.ndarray], dtype: Any) -> Mapping[str, np.ndarray]:
    return MappingProxyType({str(k): _readonly(v, dtype) for k, v in masks.items()})


@dataclasses.dataclass(frozen=True, eq=False)
class IdentityBasis:
    """A linear identity (shape) model on a head: ``x = vertices + Σ_k c_k modes[k]``.

    Attributes
    ----------
    modes : (K, V, 3) float32
        Mode shapes, each of unit RMS length over the head's skin vertices (dimensionless).
    std : (K,) float32
        Prior standard deviation of each coefficient, metres: ``c_k ~ N(0, std_k²)``. For a
        PCA model these are the square roots of the eigenvalues.
    source : str
        Where the modes come from.
    """

    modes: Float[np.ndarray, "K V 3"]
    std: Float[np.ndarray, " K"]
    source: str = ""

    def __post_init__(self) -> None:
        modes = np.asarray(self.modes)
        if modes.ndim != 3 or modes.shape[2] != 3:
            raise ValueError(f"modes must have shape (K, V, 3), got {modes.shape}")
        std = np.asarray(self.std)
        if std.shape != modes.shape[:1]:
            raise ValueError(f"std must have shape ({modes.shape[0]},), got {std.shape}")
        if not (np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("std must be finite and > 0")
        object.__setattr__(self, "modes", _readonly(modes, np.float32))
        object.__setattr__(self, "std", _readonly(std, np.float32))

    @property
    def num_modes(self) -> int:
        return int(self.modes.shape[0])

    def truncated(self, k: int) -> IdentityBasis:
        """The first ``k`` modes (the largest, for a PCA basis)."""
        if not (isinstance(k, int) and 1 <= k <= self.num_modes):
            raise ValueError(f"k must be an int in [1, {self.num_modes}], got {k!r}")
        return IdentityBasis(self.modes[:k], self.std[:k], self.source)


@dataclasses.dataclass(frozen=True, eq=False)
class FaceModel:
    """The generic head (immutable; every array is read-only).

    Attributes
    ----------
    vertices : (V, 3) float32
        Neutral vertex positions in metres (see the module docstring for the frame).
    faces : (F, 3) int32
        Triangles, counter-clockwise seen from outside.
    uvs : (V, 2) float32
        Texture coordinates, OpenGL convention (v up), in [0, 1]. UV seams are split, so a
        position on a seam appears as several vertices.
    weld : (V,) int32
        The source (HM08) position index of each vertex; seam copies share it, so
        ``np.unique(weld, return_inverse=True)`` welds the mesh. The two pupil-centre
        vertices added by the build have the indices 19158 (left) and 19159 (right).
    parts : Mapping[str, (V,) bool]
        ``"skin"``, ``"eyes"``, ``"teeth"``, ``"tongue"``; a partition of the vertices.
    fdp : Mapping[str, int]
        Feature point name → vertex index: every MPEG-4 FDP of groups 2–6 and 8–11 (7.1, the
        top of the spine, has no surface vertex) followed by user-added points.
    mirror : (V,) int32
        Index of each vertex's left/right mirror image (an involution; plane vertices map to
        themselves or to a seam copy of themselves).
    regions : Mapping[str, (V,) bool]
        Influence regions: ``ears, eyes, mouth, nose, brows, forehead, cheeks, jaw, scalp,
        neck`` (a partition of the head's vertices) and ``face_part``, the part of the face
        make-up covers (hairline to jaw, ear to ear, without eyeballs, eye sockets and mouth
        interior).
    blend_shapes : Mapping[str, (V, 3) float32]
        The 52 ARKit facial blend shapes as vertex deltas in metres (weight 1 = full).
    shape_targets : Mapping[str, (V, 3) float32]
        MakeHuman identity shape targets (head, forehead, brows, eyes, nose, mouth, chin,
        cheeks, ears) as vertex deltas in metres.
    fapu : Mapping[str, float]
        MPEG-4 facial animation parameter units of the neutral face (ISO/IEC 14496-2 §C):
        ``ES0`` (pupil distance 3.5–3.6), ``IRISD0`` (lid opening 3.1–3.3), ``ENS0`` (pupil
        height − 9.15 height), ``MNS0`` (9.15 height − 2.2 height), ``MW0`` (mouth width
        8.3–8.4), all in metres, and ``AU`` = 1e-5 rad. The FAP units proper are these
        distances / 1024, see :attr:`fapu_units`.
    identity : IdentityBasis or None
        The head's statistical identity model, if it has one.
    ibug68 : (68,) int32 or None
        The vertex of each iBUG-68 landmark (0-based rows of the 1-based iBUG numbering). The
        jaw points 1–17 are silhouette points in a drawing: fit them as outline points (see
        :mod:`kabuki_jax.shape`), the inner 51 as vertex points.
    name : str
        The :func:`load_head` name of the head ("" for a hand-made model).
    """

    vertices: Float[np.ndarray, "V 3"]
    faces: Int[np.ndarray, "F 3"]
    uvs: Float[np.ndarray, "V 2"]
    weld: Int[np.ndarray, " V"]
    parts: Mapping[str, Bool[np.ndarray, " V"]]
    fdp: Mapping[str, int]
    mirror: Int[np.ndarray, " V"]
    regions: Mapping[str, Bool[np.ndarray, " V"]]
    blend_shapes: Mapping[str, Float[np.ndarray, "V 3"]]
    shape_targets: Mapping[str, Float[np.ndarray, "V 3"]]
    fapu: Mapping[str, float]
    identity: IdentityBasis | None = None
    ibug68: Int[np.ndarray, " 68"] | None = None
    name: str = ""

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        vertices = np.asarray(self.vertices)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
        n = len(vertices)
        set_("vertices", _readonly(vertices, np.float32))
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must have shape (F, 3), got {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise ValueError(f"faces must index the {n} vertices")
        set_("faces", _readonly(faces, np.int32))
        for name, shape, dtype in (
            ("uvs", (n, 2), np.float32),
            ("weld", (n,), np.int32),
            ("mirror", (n,), np.int32),
        ):
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            set_(name, _readonly(a, dtype))
        if self.mirror.min() < 0 or self.mirror.max() >= n:
            raise ValueError(f"mirror must index the {n} vertices")
        if not (np.all(np.isfinite(self.uvs)) and self.uvs.min() >= 0 and self.uvs.max() <= 1):
            # The texture is one [0, 1]² atlas; UDIM tiles (u ≥ 1) would be cut off or wrap.
            raise ValueError(
                "uvs must lie in [0, 1] (one texture atlas), got the range "
                f"{float(np.nanmin(self.uvs)):.3g} to {float(np.nanmax(self.uvs)):.3g}"
            )
        for name, trailing, dtype in (
            ("parts", (), bool),
            ("regions", (), bool),
            ("blend_shapes", (3,), np.float32),
            ("shape_targets", (3,), np.float32),
        ):
            masks = getattr(self, name)
            for key, a in masks.items():
                if np.shape(a) != (n, *trailing):
                    raise ValueError(
                        f"{name}[{key!r}] must have shape {(n, *trailing)}, got {np.shape(a)}"
                    )
            set_(name, _frozen_masks(masks, dtype))
        set_("fdp", MappingProxyType(_check_points(dict(self.fdp), n, "fdp")))
        set_("fapu", MappingProxyType({str(k): float(v) for k, v in self.fapu.items()}))
        if self.identity is not None:
            if not isinstance(self.identity, IdentityBasis):
                raise ValueError(
                    f"identity must be an IdentityBasis, not {type(self.identity).__name__}"
                )
            if self.identity.modes.shape[1] != n:
                raise ValueError(
                    f"identity modes must have {n} vertices, got {self.identity.modes.shape[1]}"
                )
        if self.ibug68 is not None:
            lm = np.asarray(self.ibug68)
            if lm.shape != (68,) or lm.min() < 0 or lm.max() >= n:
                raise ValueError(f"ibug68 must be 68 vertex indices in [0, {n})")
            set_("ibug68", _readonly(lm, np.int32))

    # ------------------------------------------------------------------------------ names

    @property
    def fdp_names(self) -> tuple[str, ...]:
        """Feature point names: the MPEG-4 FDPs in standard order, then user points."""
        return tuple(self.fdp)

    @property
    def mirror_pairs(self) -> tuple[tuple[str, str], ...]:
        """(left, right) FDP name pairs present in the model, in standard order of the left."""
        return tuple(
            (name, info.mirror)
            for name, info in FDP_TABLE.items()
            if info.side == "left" and name in self.fdp and info.mirror in self.fdp
        )

    @property
    def fapu_units(self) -> Mapping[str, float]:
        """The FAP units: each FAPU distance / 1024 (metres), and ``AU`` in radians."""
        units = {k: self.fapu[k] / 1024.0 for k in _FAPU_DISTANCES if k in self.fapu}
        units["AU"] = self.fapu.get("AU", 1e-5)
        return MappingProxyType(units)

    # ---------------------------------------------------------------------------- queries

    def fdp_positions(
        self,
        names: Iterable[str] | None = None,
        vertices: Float[np.ndarray, "V 3"] | None = None,
    ) -> Float[np.ndarray, "n 3"]:
        """Positions of feature points, in the order of ``names`` (default :attr:`fdp_names`).

        ``vertices`` (e.g. a deformed or morphed copy of the head) defaults to the neutral
        :attr:`vertices`; its dtype is kept.
        """
        verts = self._vertices_arg(vertices)
        if names is None:
            names = self.fdp_names
        elif isinstance(names, str):
            raise ValueError(
                f"names must be a sequence of feature point names, not the string {names!r}"
            )
        index = [self._point_index(n) for n in names]
        return verts[np.asarray(index, dtype=np.int64)]

    def with_feature_points(
        self, points: Mapping[str, int | np.integer], *, override: bool = False
    ) -> FaceModel:
        """A new model with user feature points added (names → vertex indices).

        A name that is already a feature point (an MPEG-4 FDP or an earlier user point)
        raises ``ValueError`` unless ``override=True``, in which case the point is moved to
        the given vertex and keeps its place in :attr:`fdp_names`. New names are appended.
        """
        if not isinstance(points, Mapping):
            raise ValueError(
                f"points must be a mapping name -> vertex index, not {type(points).__name__}"
            )
        new = _check_points(dict(points), len(self.vertices), "points")
        clash = [n for n in new if n in self.fdp]
        if clash and not override:
            raise ValueError(
                f"points: {clash} already name feature points of the model; pass "
                f"override=True to move them"
            )
        merged = dict(self.fdp)
        merged.update(new)
        return dataclasses.replace(self, fdp=merged)

    def morph(
        self,
        shape_weights: Mapping[str, float] = MappingProxyType({}),
        blend_weights: Mapping[str, float] = MappingProxyType({}),
    ) -> Float[np.ndarray, "V 3"]:
        """Neutral vertices plus weighted shape-target and blend-shape deltas (float32)."""
        out = self.vertices.astype(np.float32)  # a writable copy
        for arg, weights, table in (
            ("shape_weights", shape_weights, self.shape_targets),
            ("blend_weights", blend_weights, self.blend_shapes),
        ):
            if not isinstance(weights, Mapping):
                raise ValueError(
                    f"{arg} must be a mapping name -> weight, not {type(weights).__name__}"
                )
            for name, w in weights.items():
                if name not in table:
                    raise ValueError(
                        f"{arg}: unknown name {name!r}; known names are {sorted(table)}"
                    )
                try:
                    w = float(w)
                except (TypeError, ValueError):
                    raise ValueError(f"{arg}[{name!r}] must be a number, got {w!r}") from None
                if not math.isfinite(w):
                    raise ValueError(f"{arg}[{name!r}] must be finite, got {w}")
                if w != 0.0:
                    out += np.float32(w) * table[name]
        return out

    def to_trimesh(
        self,
        vertices: Float[np.ndarray, "V 3"] | None = None,
        *,
        texture: np.ndarray | None = None,
    ):
        """The head as a ``trimesh.Trimesh`` with its UVs (and ``texture`` as its image).

        ``texture`` is an H×W×3 (or ×4) uint8 image whose top row is v = 1. Without it the
        mesh still carries the UVs, with a plain material. Vertices are not merged, so UV
        seams survive export.
        """
        import trimesh
        from PIL import Image

        verts = self._vertices_arg(vertices)
        image = None
        if texture is not None:
            tex = np.asarray(texture)
            if (
                tex.dtype != np.uint8
                or tex.ndim != 3
                or tex.shape[2] not in (3, 4)
                or 0 in tex.shape
            ):
                raise ValueError(
                    f"texture must be an HxWx3 (or HxWx4) uint8 image, got shape {tex.shape} "
                    f"and dtype {tex.dtype}"
                )
            image = Image.fromarray(np.ascontiguousarray(tex))
        visual = trimesh.visual.TextureVisuals(uv=np.array(self.uvs), image=image)
        return trimesh.Trimesh(
            vertices=np.array(verts), faces=np.array(self.faces), visual=visual, process=False
        )

    # --------------------------------------------------------------------------- helpers

    def _vertices_arg(self, vertices: Any) -> np.ndarray:
        if vertices is None:
            return self.vertices
        v = np.asarray(vertices)
        if v.shape != self.vertices.shape:
            raise ValueError(f"vertices must have shape {self.vertices.shape}, got {v.shape}")
        if not np.issubdtype(v.dtype, np.floating):
            v = v.astype(np.float32)
        return v

    def _point_index(self, name: Any) -> int:
        if not isinstance(name, str):
            raise ValueError(f"names: feature point names must be strings, got {name!r}")
        try:
            return self.fdp[name]
        except KeyError:
            hint = ""
            if name in FDP_TABLE:
                hint = " (an MPEG-4 FDP that has no vertex on this head)"
            raise ValueError(f"names: unknown feature point {name!r}{hint}") from None


def _check_points(points: dict, n: int, arg: str) -> dict[str, int]:
    out = {}
    for name, index in points.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{arg}: feature point names must be non-empty strings, got {name!r}")
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise ValueError(f"{arg}[{name!r}] must be an integer vertex index, got {index!r}")
        if not 0 <= int(index) < n:
            raise ValueError(f"{arg}[{name!r}] = {index} is not a vertex index in [0, {n})")
        out[name] = int(index)
    return out


def _unpack_sparse(data: Mapping[str, np.ndarray], prefix: str, n: int) -> dict[str, np.ndarray]:
    if f"{prefix}_names" not in data:  # a head without (e.g.) shape targets
        return {}
    names = data[f"{prefix}_names"]
    offsets = data[f"{prefix}_offsets"]
    index = data[f"{prefix}_index"]
    delta = data[f"{prefix}_delta"].astype(np.float32)
    out = {}
    for k, name in enumerate(names):
        dense = np.zeros((n, 3), np.float32)
        lo, hi = offsets[k], offsets[k + 1]
        dense[index[lo:hi]] = delta[lo:hi]
        out[str(name)] = dense
    return out


def _read(path: pathlib.Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FileNotFoundError(
            f"the head asset is missing: {path} (rebuild it with tools/build_head.py and "
            "tools/build_ict_head.py)"
        )
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _identity(d: Mapping[str, np.ndarray], source: str) -> IdentityBasis | None:
    if "identity_modes" not in d:
        return None
    modes = d["identity_modes"].astype(np.float32) * d["identity_amax"][:, None, None]
    return IdentityBasis(modes, d["identity_std"], source)


def _load(path: pathlib.Path, extras: pathlib.Path | None = None, name: str = "") -> FaceModel:
    d = _read(path)
    if extras is not None:
        d.update(_read(extras))
    n = len(d["vertices"])
    source = (
        "ICT Face Model Light identity PCA"
        if name == "ict"
        else "ICT Face Model Light identity PCA, carried over by dense correspondence"
    )
    return FaceModel(
        vertices=d["vertices"],
        faces=d["faces"],
        uvs=d["uvs"],
        weld=d["weld"],
        parts=dict(zip(map(str, d["part_names"]), d["parts"], strict=True)),
        fdp=dict(zip(map(str, d["fdp_names"]), map(int, d["fdp_index"]), strict=True)),
        mirror=d["mirror"],
        regions=dict(zip(map(str, d["region_names"]), d["regions"], strict=True)),
        blend_shapes=_unpack_sparse(d, "blend", n),
        shape_targets=_unpack_sparse(d, "shape", n),
        fapu=dict(zip(map(str, d["fapu_names"]), map(float, d["fapu_values"]), strict=True)),
        identity=_identity(d, source),
        ibug68=d.get("ibug68"),
        name=name,
    )


def load_head(name: str | None = None) -> FaceModel:
    """A generic MPEG-4 head shipped with the package (loaded once, then cached).

    Parameters
    ----------
    name
        ``"ict"`` (the default, :data:`DEFAULT_HEAD`, also for ``None``: the ICT Face Model
        Light neutral, MIT, with its own 100 identity PCA modes) or ``"makehuman"``
        (MakeHuman HM08, CC0, with the ICT identity modes carried over by dense
        correspondence; the demo's actor is made of its morph targets). See :data:`HEADS`.

    Returns
    -------
    FaceModel
        The immutable head; a second call returns the same object.
    """
    return _named_head(DEFAULT_HEAD if name is None else name)


@functools.cache
def _named_head(name: str) -> FaceModel:
    if name == "makehuman":
        return _load(_ASSET, _DATA / "makehuman_extras.npz", name)
    if name == "ict":
        return _load(_DATA / "ict_head.npz", None, name)
    raise ValueError(f"unknown head {name!r}; known heads are {sorted(HEADS)}")
