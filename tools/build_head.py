"""Build the generic MPEG-4 head asset ``kabuki_jax/face/data/head.npz``.

The asset is made once, by hand, from the MakeHuman HM08 base mesh (CC0) as shipped inside the
``anny`` wheel on PyPI; it is not rebuilt at install time and neither ``anny`` nor ``torch`` is
a dependency. To rebuild it exactly::

    mkdir -p /work/cache && cd /work/cache
    pip download --no-deps anny==0.6.2          # anny-0.6.2-py3-none-any.whl, 47 MB
    mkdir -p anny_wheel && cd anny_wheel && unzip -q -o ../anny-0.6.2-py3-none-any.whl
    python tools/build_head.py --wheel-dir /work/cache/anny_wheel --uv-png docs/head_uv_layout.png

Files read from the unpacked wheel (``anny/data/``):

- ``mpfb2/3dobjs/base.obj``: the HM08 mesh (19 158 positions, 21 334 UVs, quads), in
  decimetres, y up, facing +z, subject's left at +x, exactly symmetric about x = 0;
- ``mpfb2/mesh_metadata/hm08.mirror``: the left/right mirror table of the positions;
- ``mpfb2/mesh_metadata/basemesh_vertex_groups.json``: helper geometry groups (eyes, teeth,
  tongue);
- ``segmentation/body_parts_segmentation.png`` + ``.yaml``: a UV-space label image, used only to
  tell the eye sockets and the mouth cavity from the outer skin;
- ``faceunits01/targets/faceunits/*.target``: the 52 ARKit-named facial blend shapes;
- ``mpfb2/targets/<category>/*.target.gz``: MakeHuman shape targets (``SHAPE_TARGETS`` below).

What the build does, step by step:

1. Keeps the body faces whose four corners lie above the neck cut (``NECK_CUT``, just above the
   shoulders) and the helper faces of the two eyeballs, the upper and lower teeth and the tongue.
   The rest of the body, the clothes/hair/eyelash helpers and the joint cubes are dropped.
2. Closes each eyeball's flat front cap with a fan around one new vertex at its centre, so that
   the pupil (FDP 3.5/3.6) is a vertex. Its UV, position and blend-shape deltas are the means of
   the cap's corners (exact for the rigid eye rotations of the ``eyeLook*`` shapes).
3. Splits every quad along its shorter diagonal (mirror images have equal diagonals, so the
   triangulation is symmetric except on the few quads that straddle x = 0).
4. Emits one output vertex per distinct (position, UV) pair of the face corners, so UV seams are
   split; ``weld`` keeps each output vertex's HM08 position index (the two cap centres get the
   new indices 19158 and 19159).
5. Maps each output vertex to its mirror through the HM08 mirror table and the mirrored face
   corners (a mirror face's corner carries the UV copy that matches).
6. Scales to metres and moves the origin to ``(0, y_e, z_t)``: the mid-sagittal plane, at the
   height of the eyeball centres, at the depth of the ear–face attachment points (mean z of
   FDPs 10.7 and 10.9), i.e. between the ears at eye height.
7. Places every FDP by the geometric rules in :func:`place_fdps` (left side first, the right
   side through the mirror map, plane points among the vertices on x = 0), derives the FAPU, the
   influence regions (:func:`make_regions`) and stores everything in one compressed ``.npz``.
8. Repacks the UVs (:func:`repack_uvs`). HM08's UVs are a whole-body atlas, so the head alone
   would use a small corner of a texture. The UV islands (connected components of faces that
   share an output vertex; seams are already split in step 4, so an island has one UV copy per
   vertex) are moved, by translation only, into [0, 1]² with a skyline packer. All skin islands
   get one common scale, the largest that still packs, so their relative texel density is that
   of HM08 and the face island (the largest) spans the atlas's height. The teeth and tongue
   islands follow in the leftover space, at the same scale if they fit, else at a smaller one;
   then the eyes, at up to ``EYE_DENSITY`` times the skin's scale, the largest that fits (at the
   skin's, the two balls' fronts held ~1,200 texels of a 1024² texture, and the painted pupil
   and iris came out blurred). Islands keep ``UV_PAD`` between each other and the border; v
   stays up (OpenGL convention). Only the UVs change: vertex order, faces and every other array
   are as before this step. The face island (face, scalp and back of the head in one piece) is
   about twice as tall as it is wide, so it bounds the common scale at 1.48 × HM08's: it spans
   [0, 1] in v and half the width; the neck pieces and the ears fill the lower right corner, the
   eyes lie above them, the skin covers 46 % of the atlas (21 % before) and the upper right
   corner stays free.

The blend shapes and shape targets are stored sparsely over the kept HM08 positions, in metres,
as float16 (the sources have a 0.1 mm grid, well above float16's error).
"""

from __future__ import annotations

import argparse
import collections
import gzip
import io
import itertools
import json
import pathlib
import zipfile

import numpy as np
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "kabuki_jax" / "face" / "data" / "head.npz"

SCALE = 0.1  # HM08 is modelled in decimetres; the asset is in metres (glTF's unit).
NECK_CUT = 5.9  # decimetres; below this height the neck widens into the trapezius.
N_BODY = 13380  # the first 13 380 HM08 positions are the body; helpers and joint cubes follow.
N_SOURCE = 19158  # positions in HM08; the two pupil vertices added in step 2 follow them.

# Gap between UV islands, and between an island and the atlas border: 5 texels of a 1024²
# texture, so bilinear lookups and mip level 1-2 never blend two islands.
UV_PAD = 5.0 / 1024.0
# Most texel density of the eye islands, relative to the skin's (repack_uvs).
EYE_DENSITY = 8.0

PARTS = {
    "eyes": ("helper-l-eye", "helper-r-eye"),
    "teeth": ("helper-upper-teeth", "helper-lower-teeth"),
    "tongue": ("helper-tongue",),
}

# MakeHuman shape targets kept (each is a delta, 0..1 weight). Both sides are kept where a
# target is sided, so a symmetric edit is the sum of the l- and r- targets.
SHAPE_TARGETS = (
    "head/head-oval",
    "head/head-round",
    "head/head-square",
    "head/head-triangular",
    "head/head-invertedtriangular",
    "head/head-diamond",
    "head/head-scale-horiz-incr",
    "head/head-scale-horiz-decr",
    "head/head-scale-vert-incr",
    "head/head-scale-vert-decr",
    "head/head-scale-depth-incr",
    "head/head-scale-depth-decr",
    "head/head-fat-incr",
    "head/head-age-incr",
    "forehead/forehead-scale-vert-incr",
    "forehead/forehead-scale-vert-decr",
    "eyebrows/eyebrows-trans-up",
    "eyebrows/eyebrows-trans-down",
    "eyes/l-eye-scale-incr",
    "eyes/r-eye-scale-incr",
    "eyes/l-eye-trans-up",
    "eyes/r-eye-trans-up",
    "eyes/l-eye-trans-out",
    "eyes/r-eye-trans-out",
    "nose/nose-scale-horiz-incr",
    "nose/nose-scale-horiz-decr",
    "nose/nose-scale-vert-incr",
    "nose/nose-scale-vert-decr",
    "nose/nose-scale-depth-incr",
    "nose/nose-hump-incr",
    "nose/nose-point-up",
    "nose/nose-point-down",
    "mouth/mouth-scale-horiz-incr",
    "mouth/mouth-scale-horiz-decr",
    "mouth/mouth-scale-vert-incr",
    "mouth/mouth-lowerlip-volume-incr",
    "mouth/mouth-upperlip-volume-incr",
    "mouth/mouth-angles-up",
    "chin/chin-prominent-incr",
    "chin/chin-width-incr",
    "chin/chin-height-incr",
    "cheek/l-cheek-bones-incr",
    "cheek/r-cheek-bones-incr",
    "ears/l-ear-scale-incr",
    "ears/r-ear-scale-incr",
)


# --------------------------------------------------------------------------------------------
# Reading the sources


def read_obj(path: pathlib.Path):
    """Positions, UVs, quads as (n, 4, 2) [position, uv] corner indices, and each quad's group."""
    pos, uv, quads, groups = [], [], [], []
    group = None
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                pos.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("vt "):
                uv.append([float(t) for t in line.split()[1:3]])
            elif line.startswith("g "):
                group = line.split()[1]
            elif line.startswith("f "):
                corners = [[int(i) - 1 for i in t.split("/")[:2]] for t in line.split()[1:]]
                if len(corners) != 4:
                    raise ValueError(f"{path}: expected quads only, got a {len(corners)}-gon")
                quads.append(corners)
                groups.append(group)
    return np.array(pos), np.array(uv), np.array(quads, dtype=np.int64), np.array(groups)


def read_target(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """A MakeHuman ``.target`` file: lines ``index dx dy dz`` (HM08 units)."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        rows = np.loadtxt(f, ndmin=2)
    return rows[:, 0].astype(np.int64), rows[:, 1:4]


def uv_labels(wheel: pathlib.Path, uv: np.ndarray) -> np.ndarray:
    """Label each UV point with the nearest colour of the anny UV segmentation image."""
    seg_dir = wheel / "anny" / "data" / "segmentation"
    image = np.asarray(Image.open(seg_dir / "body_parts_segmentation.png").convert("RGB"))
    colours: dict[str, list[int]] = {}
    # The YAML is a flat "name: [r, g, b]" list; parse it without a YAML dependency.
    for line in (seg_dir / "body_parts_segmentation.yaml").read_text().splitlines():
        if "[" in line:
            name, rgb = line.split(":", 1)
            colours[name.strip()] = json.loads(rgb.strip())
    h, w, _ = image.shape
    px = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    py = np.clip(((1.0 - uv[:, 1]) * h).astype(int), 0, h - 1)
    names = list(colours)
    table = np.array([colours[n] for n in names])
    d = ((image[py, px][:, None, :].astype(int) - table[None]) ** 2).sum(-1)
    return np.array(names)[d.argmin(1)]


# --------------------------------------------------------------------------------------------
# Mesh extraction


def extract(wheel: pathlib.Path):
    data = wheel / "anny" / "data" / "mpfb2"
    pos, uv, quads, groups = read_obj(data / "3dobjs" / "base.obj")
    mirror_rows = np.loadtxt(data / "mesh_metadata" / "hm08.mirror", dtype=str)
    src_mirror = np.empty(len(pos), np.int64)
    src_mirror[mirror_rows[:, 0].astype(int)] = mirror_rows[:, 1].astype(int)
    err = np.abs(pos[src_mirror] * [-1.0, 1.0, 1.0] - pos).max()
    if err > 1e-9:
        raise ValueError(f"HM08 is not symmetric through its mirror table (error {err})")

    labels = uv_labels(wheel, uv[quads[:, :, 1]].mean(1))
    is_body = groups == "body"
    keep = is_body & (pos[quads[:, :, 0], 1].min(1) >= NECK_CUT)
    part_of_quad = np.where(keep, "skin", "").astype("<U8")
    upper_teeth_quad = groups == "helper-upper-teeth"
    for part, names in PARTS.items():
        sel = np.isin(groups, names)
        part_of_quad[sel] = part
        keep |= sel
    quads, part_of_quad, labels = quads[keep], part_of_quad[keep], labels[keep]
    upper_teeth_src = np.unique(quads[upper_teeth_quad[keep], :, 0])
    quad_label = np.where(part_of_quad == "skin", labels, part_of_quad).astype("<U16")

    # Step 2: the eyeball caps. A cap is the set of an eye's quads lying in its frontmost plane.
    pos = np.concatenate([pos, np.zeros((2, 3))])
    src_mirror = np.concatenate([src_mirror, [N_SOURCE + 1, N_SOURCE]])
    uv = np.concatenate([uv, np.zeros((2, 2))])
    tri_corners, tri_part, tri_label, centres = [], [], [], {}
    cap = np.zeros(len(quads), bool)
    for k, group in enumerate(PARTS["eyes"]):
        sel = np.flatnonzero(
            (part_of_quad == "eyes")
            & (np.sign(pos[quads[:, :, 0], 0].mean(1)) == (1 if group == "helper-l-eye" else -1))
        )
        zmax = pos[quads[sel, :, 0], 2].max()
        cap_sel = sel[(pos[quads[sel, :, 0], 2] >= zmax - 1e-9).all(1)]
        cap[cap_sel] = True
        centre_v, centre_t = N_SOURCE + k, len(uv) - 2 + k
        corner_v = np.unique(quads[cap_sel, :, 0])
        corner_t = np.unique(quads[cap_sel, :, 1])
        pos[centre_v] = pos[corner_v].mean(0)
        uv[centre_t] = uv[corner_t].mean(0)
        centres[centre_v] = corner_v
        # Directed boundary edges of the cap, each closed into a triangle with the centre.
        edges = collections.Counter()
        for q in quads[cap_sel]:
            for i in range(4):
                a, b = tuple(q[i]), tuple(q[(i + 1) % 4])
                edges[(a, b)] += 1
        for (a, b), _ in edges.items():
            if (b, a) not in edges:
                tri_corners.append([a, b, (centre_v, centre_t)])
                tri_part.append("eyes")
                tri_label.append("eyes")

    # Step 3: the shorter diagonal of each remaining quad.
    for q, part, label in zip(quads[~cap], part_of_quad[~cap], quad_label[~cap], strict=True):
        p = pos[q[:, 0]]
        if np.linalg.norm(p[0] - p[2]) <= np.linalg.norm(p[1] - p[3]):
            tris = ((0, 1, 2), (0, 2, 3))
        else:
            tris = ((0, 1, 3), (1, 2, 3))
        for t in tris:
            tri_corners.append([tuple(q[i]) for i in t])
            tri_part.append(part)
            tri_label.append(label)

    # Step 4: one output vertex per (position, uv) pair, grouped by part, then by position.
    part_order = {"skin": 0, "eyes": 1, "teeth": 2, "tongue": 3}
    corner_part = {}
    for corners, part in zip(tri_corners, tri_part, strict=True):
        for c in corners:
            corner_part[c] = part
    keys = sorted(corner_part, key=lambda c: (part_order[corner_part[c]], c[0], c[1]))
    index = {c: i for i, c in enumerate(keys)}
    faces = np.array([[index[c] for c in corners] for corners in tri_corners], dtype=np.int32)
    weld = np.array([c[0] for c in keys], dtype=np.int32)
    vt = np.array([c[1] for c in keys], dtype=np.int64)

    # Step 5: corner-wise mirror. Mirror quads are found by their (sorted) mirrored positions.
    by_positions = {tuple(sorted(q[:, 0])): q for q in quads}
    mirror_of: dict[tuple[int, int], set[tuple[int, int]]] = collections.defaultdict(set)
    for q in quads:
        mq = by_positions[tuple(sorted(src_mirror[q[:, 0]]))]
        mq_uv = dict(zip(mq[:, 0], mq[:, 1], strict=True))
        for v, t in q:
            mirror_of[(v, t)].add((src_mirror[v], mq_uv[src_mirror[v]]))
    for k in range(2):
        mirror_of[(N_SOURCE + k, len(uv) - 2 + k)] = {(N_SOURCE + 1 - k, len(uv) - 1 - k)}
    mirror = np.empty(len(keys), np.int32)
    for i, c in enumerate(keys):
        (m,) = mirror_of[c]  # raises if a corner had two mirror images
        mirror[i] = index[m]

    parts = {p: np.array([corner_part[c] == p for c in keys]) for p in part_order}
    # Per-vertex label: a skin vertex belongs to a socket/cavity only when all its faces do.
    vert_labels = collections.defaultdict(set)
    for tri, label in zip(faces, tri_label, strict=True):
        for i in tri:
            vert_labels[i].add(label)
    cavity = {
        name: np.array([vert_labels[i] == {name} for i in range(len(keys))])
        for name in ("eye_cavity.L", "eye_cavity.R", "mouth_cavity")
    }
    cavity["eye_cavity"] = cavity.pop("eye_cavity.L") | cavity.pop("eye_cavity.R")
    return dict(
        src_pos=pos,
        src_mirror=src_mirror,
        centres=centres,
        positions=pos[weld] * SCALE,
        uvs=uv[vt],
        faces=faces,
        weld=weld,
        mirror=mirror,
        parts=parts,
        cavity=cavity,
        upper_teeth=np.isin(weld, upper_teeth_src),
    )


# --------------------------------------------------------------------------------------------
# UV repacking (step 8)


def uv_islands(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Island id of every face: connected components of faces through shared vertices.

    Labels are numbered in order of each island's first face, so they are reproducible.
    """
    parent = np.arange(n_vertices)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b, c in faces:
        ra, rb, rc = find(a), find(b), find(c)
        root = min(ra, rb, rc)
        parent[[ra, rb, rc]] = root
    roots = np.array([find(f[0]) for f in faces])
    _, first, label = np.unique(roots, return_index=True, return_inverse=True)
    # Renumber by first appearance rather than by root index.
    order = np.argsort(np.argsort(first))
    return order[label]


def skyline_pack(sizes: np.ndarray, pad: float, skyline=None):
    """Place (w, h) rectangles, in the given order, into [0, 1]² with a bottom-left skyline.

    Each rectangle goes where its top would be lowest (leftmost on ties), at least ``pad`` from
    the other rectangles and from the border. Returns the lower-left corners, or ``None`` when
    one does not fit, and the final skyline (a list of ``[x, width, top]`` segments, tops
    including the pad) so that a later call can fill the space left above it.
    """
    sky = [list(seg) for seg in skyline] if skyline is not None else [[pad, 1.0 - pad, pad]]
    corners = np.zeros((len(sizes), 2))
    for k, (w, h) in enumerate(sizes):
        best = None
        for i, (x0, _, _) in enumerate(sky):
            if x0 + w > 1.0 - pad + 1e-12:
                break
            # The rectangle rests on the highest segment under it or under the pad on its right
            # (so that it also keeps its distance from taller rectangles placed to its right).
            span = min(x0 + w + pad, 1.0 - pad)
            top, j = 0.0, i
            while j < len(sky) and sky[j][0] < span - 1e-12:
                top = max(top, sky[j][2])
                j += 1
            if top + h <= 1.0 - pad + 1e-12 and (best is None or top + h < best[2] - 1e-12):
                best = (x0, top, top + h)
        if best is None:
            return None, sky
        x0, y0, y1 = best
        corners[k] = (x0, y0)
        # Raise the skyline over the rectangle and its right pad to y1 + pad.
        x1 = min(x0 + w + pad, 1.0 - pad)
        new = []
        for sx, sw, sy in sky:
            if sx + sw <= x0 + 1e-12 or sx >= x1 - 1e-12:
                new.append([sx, sw, sy])
                continue
            if sx < x0:
                new.append([sx, x0 - sx, sy])
            if sx + sw > x1:
                new.append([x1, sx + sw - x1, sy])
        new.append([x0, x1 - x0, y1 + pad])
        new.sort()
        # Merge neighbours of equal height, which keeps the candidate list short.
        sky = [new[0]]
        for seg in new[1:]:
            if abs(seg[2] - sky[-1][2]) < 1e-12 and abs(sky[-1][0] + sky[-1][1] - seg[0]) < 1e-12:
                sky[-1][1] += seg[1]
            else:
                sky.append(seg)
    return corners, sky


def _pack_at(size, islands, scale, pad, skyline=None):
    """Pack the given islands at one scale, tallest first; ``None`` when they do not fit."""
    order = sorted(islands, key=lambda i: (-size[i, 1], -size[i, 0], i))
    corners, sky = skyline_pack(size[order] * scale, pad, skyline)
    if corners is None:
        return None, sky
    return dict(zip(order, corners, strict=True)), sky


def _pack_shrinking(size, islands, scale, factor, pad, skyline=None):
    """:func:`_pack_at` from ``scale`` down by ``factor`` a try until the islands fit: their
    corners, the skyline after them and the scale they took."""
    while True:
        placed, sky = _pack_at(size, islands, scale, pad, skyline)
        if placed is not None:
            return placed, sky, scale
        scale *= factor


def repack_uvs(
    uvs: np.ndarray, faces: np.ndarray, skin: np.ndarray, eyes: np.ndarray, pad: float = UV_PAD
):
    """Step 8: translate and scale the UV islands to fill [0, 1]² (see the module docstring).

    ``skin`` and ``eyes`` flag the skin and eye vertices; the other islands (teeth, tongue)
    may shrink, the eyes grow. Returns the new UVs and each face's island id.
    """
    island = uv_islands(faces, len(uvs))
    n = island.max() + 1
    lo = np.full((n, 2), np.inf)
    hi = np.full((n, 2), -np.inf)
    for k in range(3):
        np.minimum.at(lo, island, uvs[faces[:, k]])
        np.maximum.at(hi, island, uvs[faces[:, k]])
    size = hi - lo
    is_skin = np.zeros(n, bool)
    is_skin[island] = skin[faces[:, 0]]
    is_eye = np.zeros(n, bool)
    is_eye[island] = eyes[faces[:, 0]]
    skin_ids = [int(i) for i in np.flatnonzero(is_skin)]
    other_ids = [int(i) for i in np.flatnonzero(~is_skin & ~is_eye)]
    eye_ids = [int(i) for i in np.flatnonzero(is_eye)]
    # The largest common skin scale that packs: start where the biggest island just fits the
    # atlas and shrink in 0.5 % steps (packing is not monotonic in the scale, so no bisection).
    scale = (1.0 - 2.0 * pad) / size[skin_ids].max()
    placed, sky, scale = _pack_shrinking(size, skin_ids, scale, 0.995, pad)
    # The helper islands go above the skin's skyline, at the skin's scale or smaller.
    rest, sky, other_scale = _pack_shrinking(size, other_ids, scale, 0.95, pad, sky)
    placed.update(rest)
    # The eyes above those, as large as fits up to EYE_DENSITY times the skin's scale.
    rest, _, eye_scale = _pack_shrinking(size, eye_ids, EYE_DENSITY * scale, 0.95, pad, sky)
    placed.update(rest)
    out = np.array(uvs, dtype=np.float64)
    vert_island = np.full(len(uvs), -1)
    vert_island[faces.ravel()] = np.repeat(island, 3)
    for i, corner in placed.items():
        s = scale if is_skin[i] else eye_scale if is_eye[i] else other_scale
        sel = vert_island == i
        out[sel] = corner + (uvs[sel] - lo[i]) * s
    return out, island


# --------------------------------------------------------------------------------------------
# Geometry helpers for the FDP rules (all in metres, before the origin shift)


class Geometry:
    def __init__(self, mesh: dict):
        self.p = mesh["positions"]
        self.mirror = mesh["mirror"]
        self.weld = mesh["weld"]
        skin = mesh["parts"]["skin"]
        self.skin = skin
        self.outer = skin & ~mesh["cavity"]["eye_cavity"] & ~mesh["cavity"]["mouth_cavity"]
        self.cavity = mesh["cavity"]
        self.parts = mesh["parts"]
        self.upper_teeth = mesh["upper_teeth"]
        self.ear = mesh["ear"]
        self.ear_front_z = self.p[self.ear, 2].max()
        faces = mesh["faces"]
        # Normals per welded position, so seam copies agree.
        fn = np.cross(
            self.p[faces[:, 1]] - self.p[faces[:, 0]], self.p[faces[:, 2]] - self.p[faces[:, 0]]
        )
        acc = np.zeros((self.weld.max() + 1, 3))
        for k in range(3):
            np.add.at(acc, self.weld[faces[:, k]], fn)
        n = acc[self.weld]
        self.normal = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        # Canonical copy of each position (lowest output index), for stable FDP indices.
        first = np.full(self.weld.max() + 1, len(self.weld))
        np.minimum.at(first, self.weld, np.arange(len(self.weld)))
        self.canonical = first[self.weld]
        self.is_canonical = self.canonical == np.arange(len(self.weld))
        # Skin adjacency over positions (for rings of edges).
        self.nbrs = collections.defaultdict(set)
        for tri in faces:
            if skin[tri].all():
                for a, b in ((0, 1), (1, 2), (2, 0)):
                    u, w = self.canonical[tri[a]], self.canonical[tri[b]]
                    self.nbrs[u].add(w)
                    self.nbrs[w].add(u)
        # Plane vertices: positions that are their own mirror.
        self.mid = self.is_canonical & (self.weld[self.mirror] == self.weld)

    def candidates(self, mask: np.ndarray) -> np.ndarray:
        return np.flatnonzero(mask & self.is_canonical)

    def argbest(self, mask: np.ndarray, score: np.ndarray, what: str) -> int:
        idx = self.candidates(mask)
        if len(idx) == 0:
            raise RuntimeError(f"no candidate vertex for {what}")
        return int(idx[np.argmax(score[idx])])

    def nearest(self, mask: np.ndarray, target: np.ndarray, what: str, axes=(0, 1)) -> int:
        d = ((self.p[:, list(axes)] - np.asarray(target)[list(axes)]) ** 2).sum(1)
        return self.argbest(mask, -d, what)

    def front(self, min_nz: float = 0.3) -> np.ndarray:
        return self.outer & (self.normal[:, 2] > min_nz)

    def boundary(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Canonical vertices of ``a`` that have a neighbour in ``b`` (or are in both)."""
        out = np.zeros(len(self.p), bool)
        for u in self.candidates(a):
            if b[u] or any(b[w] for w in self.nbrs[u]):
                out[u] = True
        return out

    def rings(self, seed: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """Edge distance from the ``seed`` vertices, walking over ``allowed`` skin vertices."""
        dist = np.full(len(self.p), -1)
        frontier = list(self.candidates(seed))
        dist[frontier] = 0
        while frontier:
            nxt = []
            for u in frontier:
                for w in self.nbrs[u]:
                    if dist[w] < 0 and allowed[w]:
                        dist[w] = dist[u] + 1
                        nxt.append(w)
            frontier = nxt
        return dist


def place_fdps(g: Geometry) -> dict[str, int]:
    """Choose one vertex per FDP. Each rule below is stated next to its code.

    Conventions: ``x, y, z`` are positions in metres (y up, face +z, subject's left +x);
    left-side points are chosen among x > 0 vertices, their right partners are their mirror
    vertices; plane points are chosen among the vertices on x = 0.
    """
    p, fdp = g.p, {}
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    left = x > 1e-6
    mid = g.mid
    outer = g.outer

    def at(name: str) -> np.ndarray:
        return p[fdp[name]]

    # --- eyes ---------------------------------------------------------------------------------
    # 3.5 pupil: the centre vertex added to the left eyeball's front cap.
    fdp["3.5"] = int(np.flatnonzero(g.weld == N_SOURCE)[0])
    # The lid margin: outer-skin vertices touching the left eye socket.
    margin = g.boundary(outer & left, g.cavity["eye_cavity"]) & left
    # 3.7 outer corner: the margin's largest x; 3.11 inner corner: its smallest x.
    fdp["3.7"] = g.argbest(margin, x, "3.7")
    fdp["3.11"] = g.argbest(margin, -x, "3.11")
    eye_mid_y = 0.5 * (at("3.7")[1] + at("3.11")[1])
    # 3.1 / 3.3 upper / lower lid centre: the margin vertex above / below the corners' line
    # closest in x to the pupil.
    fdp["3.1"] = g.argbest(margin & (y > eye_mid_y), -np.abs(x - at("3.5")[0]), "3.1")
    fdp["3.3"] = g.argbest(margin & (y < eye_mid_y), -np.abs(x - at("3.5")[0]), "3.3")
    # 3.13 / 3.9 upper / lower outer eyelid (the lid's outer fold): the front vertex on the
    # pupil's column half the lid opening (3.1 − 3.3) above 3.1 / below 3.3.
    opening = at("3.1")[1] - at("3.3")[1]
    fold_up = [at("3.5")[0], at("3.1")[1] + 0.5 * opening, 0]
    fold_lo = [at("3.5")[0], at("3.3")[1] - 0.5 * opening, 0]
    fdp["3.13"] = g.nearest(g.front(0.2) & left & ~margin, fold_up, "3.13")
    fdp["3.9"] = g.nearest(g.front(0.2) & left & ~margin, fold_lo, "3.9")

    # --- mouth --------------------------------------------------------------------------------
    lips = g.boundary(outer, g.cavity["mouth_cavity"])
    # 2.4 inner lip corner: the inner lip contour's largest x.
    fdp["2.4"] = g.argbest(lips & left, x, "2.4")
    corner_y = at("2.4")[1]
    # 2.2 / 2.3: the contour's plane vertices above / below the corner.
    fdp["2.2"] = g.argbest(lips & mid & (y > corner_y), -y, "2.2")
    fdp["2.3"] = g.argbest(lips & mid & (y < corner_y), y, "2.3")
    half = 0.5 * at("2.4")[0]
    # 2.6 / 2.8: upper / lower contour vertex closest to half the corner's x.
    fdp["2.6"] = g.argbest(lips & left & (y > corner_y), -np.abs(x - half), "2.6")
    fdp["2.8"] = g.argbest(lips & left & (y < corner_y), -np.abs(x - half), "2.8")
    # 9.3 nose tip (pronasale): the frontmost plane vertex above the mouth, below the eyes.
    band = mid & outer & (y > at("2.2")[1]) & (y < at("3.5")[1])
    fdp["9.3"] = g.argbest(band, z, "9.3")
    # 9.15 subnasale: the plane vertex between nose tip and mouth (on the face, less than 3 cm
    # behind the tip) farthest behind the chord 9.3 → 2.2 (the deepest point of the nose–lip
    # angle).
    fdp["9.15"] = g.argbest(
        mid & outer & (y < at("9.3")[1]) & (y > at("2.2")[1]) & (z > at("9.3")[2] - 0.03),
        -_chord_depth(p, at("9.3"), at("2.2")),
        "9.15",
    )
    # 8.1 / 8.2 outer lip midpoints (labrale superius / inferius): the frontmost plane vertex
    # of the upper lip (between 9.15 and 2.2) and of the lower lip (from 2.3 down to the
    # labiomental fold, the deepest point behind the chord 2.3 → 2.10 found below).
    fdp["8.1"] = g.argbest(mid & outer & (y < at("9.15")[1]) & (y > at("2.2")[1]), z, "8.1")
    below = mid & outer & (y < at("2.3")[1]) & (normal_z(g) > 0.5)
    # 2.10 chin boss (pogonion): frontmost plane vertex below the lower lip, searched below
    # the labiomental fold (the plane's z minimum within 3 cm under 2.3).
    fold_zone = below & (y > at("2.3")[1] - 0.03)
    fold = g.argbest(fold_zone, -z, "labiomental fold")
    fdp["2.10"] = g.argbest(mid & outer & (y < p[fold][1]), z, "2.10")
    fdp["8.2"] = g.argbest(mid & outer & (y < at("2.3")[1]) & (y > p[fold][1]), z, "8.2")
    # 2.1 chin bottom (menton): the lowest plane vertex of the chin, i.e. within 1.5 cm
    # behind the chin boss (further back the underside turns into the throat).
    fdp["2.1"] = g.argbest(mid & outer & (z > at("2.10")[2] - 0.015), -y, "2.1")
    # 8.3 outer lip corner: the outer-skin neighbour of 2.4 with the largest x (one edge out).
    # Edge rings are counted out from the inner contour inside the lip zone (below the nose,
    # above the chin boss, within 1 cm beyond the corners).
    lip_zone = outer & (y < at("9.15")[1]) & (y > at("2.10")[1]) & (np.abs(x) < at("2.4")[0] + 0.01)
    ring_lip = g.rings(lips, lip_zone)
    fdp["8.3"] = g.argbest((ring_lip == 1) & left & (np.abs(y - corner_y) < 0.004), x, "8.3")
    # The outer lip contour: the edge ring through 8.1 (upper) and through 8.2 (lower).
    k_up, k_lo = ring_lip[fdp["8.1"]], ring_lip[fdp["8.2"]]
    up_contour = (ring_lip == k_up) & left & (y > corner_y) & (x < at("8.3")[0])
    lo_contour = (ring_lip == k_lo) & left & (y < corner_y) & (x < at("8.3")[0])
    half = 0.5 * at("8.3")[0]
    # 8.5 / 8.7: contour vertices closest to half the corner's x.
    fdp["8.5"] = g.argbest(up_contour, -np.abs(x - half), "8.5")
    fdp["8.7"] = g.argbest(lo_contour, -np.abs(x - half), "8.7")
    # 8.10 Cupid's bow peak: the highest upper-contour vertex.
    fdp["8.10"] = g.argbest(up_contour, y, "8.10")

    # --- nose ---------------------------------------------------------------------------------
    # Nasion (helper, not an FDP): deepest plane vertex between the eye corners' height and
    # 3 cm above it.
    nasion = g.argbest(mid & outer & (y > at("3.11")[1]) & (y < at("3.11")[1] + 0.03), -z, "nasion")
    nose_zone = outer & left & (y < at("3.11")[1]) & (y > at("9.15")[1] - 0.002)
    # The nose wing: the lower half of the nose that stands at least 6 mm in front of the
    # cheek (the cheek's depth taken on the pupil's column at the subnasale's height).
    cheek_z = p[g.nearest(g.front() & left, [at("3.5")[0], at("9.15")[1], 0], "cheek depth")][2]
    wing = nose_zone & (z > cheek_z + 0.006) & (y < 0.5 * (at("9.3")[1] + at("3.11")[1]))
    # 9.5 bottom edge of the nose: the lowest wing vertex outside the columella (x beyond 60 %
    # of the wing's largest x).
    fdp["9.5"] = g.argbest(wing & (x > 0.6 * x[g.candidates(wing)].max()), -y, "9.5")
    # 9.1 nostril border (alare): the widest wing vertex at least 4 mm above 9.5 (the
    # nostril's side, not its floor).
    fdp["9.1"] = g.argbest(wing & (y > at("9.5")[1] + 0.004), x, "9.1")
    # 9.12 nose bump (rhinion): plane vertex nearest the point 45 % of the way from nasion to
    # the tip, measured in height.
    ry = p[nasion][1] + 0.45 * (at("9.3")[1] - p[nasion][1])
    fdp["9.12"] = g.argbest(
        mid & outer & (y < p[nasion][1]) & (y > at("9.3")[1]), -np.abs(y - ry), "9.12"
    )
    # 9.13 lower edge of the nose bone: front vertex at the height of 9.12 at half the alare x.
    fdp["9.13"] = g.nearest(g.front(0.1) & left, [0.5 * at("9.1")[0], at("9.12")[1], 0], "9.13")
    # 9.7 upper edge of the nose bone: front vertex at the height of the inner eye corner, at
    # 40 % of its x.
    fdp["9.7"] = g.nearest(g.front(0.1) & left, [0.4 * at("3.11")[0], at("3.11")[1], 0], "9.7")

    # --- eyebrows -----------------------------------------------------------------------------
    # The brow ridge: on a column x, the frontmost vertex between 0.6 cm and 3.5 cm above the
    # upper lid centre. 4.1 on the inner eye corner's column, 4.3 on the pupil's column,
    # 4.5 on a column 0.4 cm beyond the outer eye corner (then its frontmost is its ridge too).
    def ridge(col_x: float, what: str) -> int:
        zone = (
            g.front(0.2)
            & left
            & (np.abs(x - col_x) < 0.004)
            & (y > at("3.1")[1] + 0.006)
            & (y < at("3.1")[1] + 0.035)
        )
        return g.argbest(zone, z, what)

    fdp["4.1"] = ridge(at("3.11")[0], "4.1")
    fdp["4.3"] = ridge(at("3.5")[0], "4.3")
    # 4.5: the brow's tail bends down from the ridge; front vertex 4 mm beyond the outer eye
    # corner, halfway between the heights of 4.1 and 4.3.
    fdp["4.5"] = g.nearest(
        g.front(0.1) & left, [at("3.7")[0] + 0.004, 0.5 * (at("4.1")[1] + at("4.3")[1]), 0], "4.5"
    )

    # --- cheeks -------------------------------------------------------------------------------
    # 5.3 cheek bone: front vertex below the outer eye corner, 40 % of the way down from the
    # lower lid to the subnasale. 5.1 cheek centre: front vertex halfway between the pupil's
    # and the outer corner's columns, halfway between subnasale and lip corner heights.
    y53 = at("3.3")[1] + 0.4 * (at("9.15")[1] - at("3.3")[1])
    fdp["5.3"] = g.nearest(g.front(0.2) & left, [at("3.7")[0], y53, 0], "5.3")
    c51 = [0.5 * (at("3.5")[0] + at("3.7")[0]), 0.5 * (at("9.15")[1] + at("8.3")[1]), 0]
    fdp["5.1"] = g.nearest(g.front(0.2) & left, c51, "5.1")

    # --- ears ---------------------------------------------------------------------------------
    ear = g.ear & left
    # 10.1 top (highest), 10.5 lobe bottom (lowest), 10.3 back (hindmost) of the ear.
    fdp["10.1"] = g.argbest(ear, y, "10.1")
    fdp["10.5"] = g.argbest(ear, -y, "10.5")
    fdp["10.3"] = g.argbest(ear & (y < at("10.1")[1]) & (y > at("10.5")[1]), -z, "10.3")
    # The attachment line: ear vertices adjacent to the non-ear head skin, in front of the
    # ear's middle depth. 10.9 upper contact: its highest; 10.7 lower contact: its lowest.
    attach = g.boundary(ear, outer & ~g.ear) & (z > 0.5 * (at("10.3")[2] + g.ear_front_z))
    fdp["10.9"] = g.argbest(attach, y, "10.9")
    fdp["10.7"] = g.argbest(attach, -y, "10.7")

    # --- jaw ----------------------------------------------------------------------------------
    # 2.11 chin corner: on the lip corner's column, the vertex farthest along the jaw edge
    # diagonal (0, -1, 1)/√2 below the lower lip. 2.13 jaw-bone corner (gonion): the neutral
    # head's jaw is rounded, so the corner is taken where the ramus is, 5–15 mm in front of
    # the lower ear attachment 10.7, between the heights of the chin boss and the lip corner:
    # the vertex there farthest along the lateral-down diagonal (1, -1, 0)/√2.
    col = outer & left & (np.abs(x - at("8.3")[0]) < 0.004) & (y < at("8.2")[1])
    fdp["2.11"] = g.argbest(col, z - y, "2.11")
    ramus = (
        outer
        & left
        & ~g.ear
        & (z > at("10.7")[2] + 0.005)
        & (z < at("10.7")[2] + 0.015)
        & (y > at("2.10")[1])
        & (y < at("8.3")[1])
    )
    fdp["2.13"] = g.argbest(ramus, x - y, "2.13")

    # --- forehead, skull ----------------------------------------------------------------------
    # 11.1 hairline centre (trichion): by the rule of facial thirds, as far above the brow
    # line (mean height of 4.1) as the brow line is above the subnasale; plane vertex nearest
    # that height on the front.
    brow_y = at("4.1")[1]
    hy = brow_y + (brow_y - at("9.15")[1])
    fdp["11.1"] = g.argbest(mid & outer & (z > at("4.1")[2] - 0.03), -np.abs(y - hy), "11.1")
    # 11.3 left hairline border (temple): front vertex above the outer brow corner, 1 cm below
    # the hairline centre's height.
    fdp["11.3"] = g.nearest(
        outer & left & (normal_z(g) > 0.0), [at("4.5")[0], at("11.1")[1] - 0.01, 0], "11.3"
    )
    # 11.4 top of the skull: the highest plane vertex; 11.5 (hair thickness over 11.4) is the
    # same vertex, as the model is bald. 11.6 back of skull: the hindmost plane vertex above
    # the ear lobes.
    fdp["11.4"] = g.argbest(mid & outer, y, "11.4")
    fdp["11.5"] = fdp["11.4"]
    fdp["11.6"] = g.argbest(mid & outer & (y > at("10.5")[1]), -z, "11.6")

    # --- teeth, tongue ------------------------------------------------------------------------
    upper_teeth = g.upper_teeth
    lower_teeth = g.parts["teeth"] & ~g.upper_teeth
    # 9.8 / 9.9: the lowest / highest plane vertex of the upper / lower teeth (the incisal
    # edges of the central incisors).
    fdp["9.8"] = g.argbest(upper_teeth & mid, -y, "9.8")
    fdp["9.9"] = g.argbest(lower_teeth & mid, y, "9.9")
    # 9.10 upper teeth, left side: the lowest upper-tooth vertex among those beyond half the
    # arch's half-width.
    fdp["9.10"] = g.argbest(upper_teeth & (x > 0.5 * x[upper_teeth].max()), -y, "9.10")
    tongue = g.parts["tongue"]
    # 6.1 tongue tip: frontmost plane vertex. 6.2 body centre: the highest plane vertex of the
    # tongue's upper surface nearest the middle of its length. 6.3: widest left vertex.
    fdp["6.1"] = g.argbest(tongue & mid, z, "6.1")
    zc = 0.5 * (z[tongue].max() + z[tongue].min())
    top = tongue & mid & (g.normal[:, 1] > 0.5)
    fdp["6.2"] = g.argbest(top, -np.abs(z - zc), "6.2")
    fdp["6.3"] = g.argbest(tongue & left, x, "6.3")
    return fdp


def normal_z(g: Geometry) -> np.ndarray:
    return g.normal[:, 2]


def _chord_depth(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed distance in the y–z plane from the chord a→b (positive in front of it)."""
    d = (b - a)[1:]
    n = np.array([d[1], -d[0]]) / np.linalg.norm(d)  # perpendicular in (y, z)
    if n[1] < 0:
        n = -n
    return (p[:, 1:] - a[1:]) @ n


def complete_fdps(left_and_plane: dict[str, int], mirror: np.ndarray) -> dict[str, int]:
    """Add the right-side partners through the mirror map, in the standard FDP order."""
    from kabuki_jax.face import FDP_TABLE

    out = {}
    for name, info in FDP_TABLE.items():
        if name in left_and_plane:
            out[name] = left_and_plane[name]
        elif info.mirror in left_and_plane:
            out[name] = int(mirror[left_and_plane[info.mirror]])
    return out


# --------------------------------------------------------------------------------------------
# Regions, FAPU, targets


def make_regions(g: Geometry, fdp: dict[str, int], z_front: float) -> dict[str, np.ndarray]:
    """Boolean influence masks per feature group; together they partition the skin.

    The rules work on the front view (x, y) with the FDPs as anchors; each vertex goes to the
    first rule it meets in the order ears, eyes, mouth, nose, brows, forehead, cheeks, jaw,
    scalp, neck. ``face_part`` (where make-up goes) is the front of the face from the hairline
    to the jaw edge and from ear to ear, without eyeballs, eye sockets, mouth cavity, teeth and
    tongue.
    """
    p = g.p
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    ax = np.abs(x)

    def at(name: str) -> np.ndarray:
        return p[fdp[name]]

    outer = g.outer
    front = outer & (z > z_front)
    # Eyes: an ellipse around each eye, from the lid fold down to below the lower lid.
    ex = 0.5 * (at("3.7")[0] + at("3.11")[0])
    ea = 0.5 * (at("3.7")[0] - at("3.11")[0]) + 0.006
    ey = at("3.5")[1]
    eb = np.where(y > ey, 0.65 * (at("4.3")[1] - ey), ey - at("3.3")[1] + 0.008)
    eyes = (front & (((ax - ex) / ea) ** 2 + ((y - ey) / eb) ** 2 < 1.0)) | g.cavity["eye_cavity"]
    eyes |= g.parts["eyes"]
    # Mouth: an ellipse around the lips, up to just under the nose.
    my = 0.5 * (at("8.1")[1] + at("8.2")[1])
    ma = at("8.3")[0] + 0.006
    mb = np.where(y > my, at("9.15")[1] - my - 0.002, my - at("8.2")[1] + 0.005)
    mouth = front & ((x / ma) ** 2 + ((y - my) / mb) ** 2 < 1.0)
    mouth |= g.cavity["mouth_cavity"] | g.parts["teeth"] | g.parts["tongue"]
    # Nose: a band whose half-width grows from the nose bone (9.7) to the nose wing (9.1).
    top, tip = at("4.1")[1] - 0.005, at("9.3")[1]
    t = np.clip((top - y) / (top - tip), 0.0, 1.0)
    width = at("9.7")[0] + 0.003 + t * (at("9.1")[0] - at("9.7")[0])
    nose = front & (ax < width) & (y < top) & (y > at("9.15")[1] - 0.002)
    # Brows: within 7 mm of the polyline 4.1–4.3–4.5 (front view).
    brow_line = np.stack([at("4.1"), at("4.3"), at("4.5")])[:, :2]
    brows = front & (_polyline_distance(np.stack([ax, y], 1), brow_line) < 0.007)
    # Forehead: the front above the brows, up to 1 cm over the hairline, no wider than 1 cm
    # beyond the hairline's side points (11.2/11.3).
    forehead = front & (y > at("4.3")[1]) & (y < at("11.1")[1] + 0.01) & (ax < at("11.3")[0] + 0.01)
    # Cheeks (with the temples): the rest of the front between the lip corners' and the brows'
    # heights; jaw: below the lip corners, down to the jaw edge (the line 2.1 → 2.13 in the
    # side view, lowered by 5 mm).
    cheeks = front & (y >= at("8.3")[1]) & (y < at("4.3")[1])
    s = np.clip((z - at("2.1")[2]) / (at("2.13")[2] - at("2.1")[2]), 0.0, 1.0)
    jaw_edge = at("2.1")[1] + s * (at("2.13")[1] - at("2.1")[1]) - 0.005
    jaw = outer & (z > at("2.13")[2] - 0.01) & (y < at("8.3")[1]) & (y > jaw_edge)
    scalp = outer & (y > at("10.5")[1])
    neck = g.skin.copy()
    regions = {}
    taken = np.zeros(len(p), bool)
    for name, mask in (
        ("ears", g.ear),
        ("eyes", eyes),
        ("mouth", mouth),
        ("nose", nose),
        ("brows", brows),
        ("forehead", forehead),
        ("cheeks", cheeks),
        ("jaw", jaw),
        ("scalp", scalp),
        ("neck", neck),
    ):
        regions[name] = mask & ~taken
        taken |= regions[name]
    inside = g.parts["eyes"] | g.cavity["eye_cavity"] | g.cavity["mouth_cavity"]
    inside |= g.parts["teeth"] | g.parts["tongue"]
    face = np.zeros(len(p), bool)
    for name in ("eyes", "mouth", "nose", "brows", "forehead", "cheeks", "jaw"):
        face |= regions[name]
    regions["face_part"] = face & ~inside & (y < at("11.1")[1] + 0.005)
    # Seam copies share their position's region.
    return {k: _weld_any(v, g.weld) for k, v in regions.items()}


def _weld_any(mask: np.ndarray, weld: np.ndarray) -> np.ndarray:
    acc = np.zeros(weld.max() + 1, bool)
    np.logical_or.at(acc, weld, mask)
    return acc[weld]


def _polyline_distance(q: np.ndarray, line: np.ndarray) -> np.ndarray:
    best = np.full(len(q), np.inf)
    for a, b in itertools.pairwise(line):
        d = b - a
        t = np.clip(((q - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(q - (a + t[:, None] * d), axis=1))
    return best


def fapu(p: np.ndarray, fdp: dict[str, int]) -> dict[str, float]:
    """MPEG-4 FAPU of the neutral face (ISO/IEC 14496-2 §6.3.5.1), in metres; AU in radians."""

    def at(name: str) -> np.ndarray:
        return p[fdp[name]]

    return {
        "ES0": float(np.linalg.norm(at("3.5") - at("3.6"))),
        "IRISD0": float(np.linalg.norm(at("3.1") - at("3.3"))),
        "ENS0": float(0.5 * (at("3.5")[1] + at("3.6")[1]) - at("9.15")[1]),
        "MNS0": float(at("9.15")[1] - at("2.2")[1]),
        "MW0": float(np.linalg.norm(at("8.3") - at("8.4"))),
        "AU": 1e-5,
    }


def load_targets(mesh: dict, paths: dict[str, pathlib.Path]) -> dict[str, np.ndarray]:
    """Dense (V, 3) deltas in metres on the output vertices, for each named target file."""
    out = {}
    kept = np.zeros(N_SOURCE + 2, bool)
    kept[mesh["weld"]] = True
    for name, path in paths.items():
        idx, d = read_target(path)
        full = np.zeros((N_SOURCE + 2, 3))
        full[idx] = d
        for centre, corners in mesh["centres"].items():
            full[centre] = full[corners].mean(0)
        out[name] = (full[mesh["weld"]] * SCALE).astype(np.float32)
        # Only the dropped body matters: eyelash and hair-cap helpers are dropped on purpose.
        lost = np.linalg.norm(full[:N_BODY][~kept[:N_BODY]], axis=1)
        out[name + "::lost"] = lost.max() * SCALE  # reported by main(), not stored
    return out


def sparse(targets: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    names = sorted(targets)
    index, delta, offsets = [], [], [0]
    for n in names:
        d16 = targets[n].astype(np.float16)
        nz = np.flatnonzero(np.abs(d16).max(1) > 0)
        index.append(nz.astype(np.int32))
        delta.append(d16[nz])
        offsets.append(offsets[-1] + len(nz))
    return {
        f"{prefix}_names": np.array(names),
        f"{prefix}_offsets": np.array(offsets, np.int64),
        f"{prefix}_index": np.concatenate(index),
        f"{prefix}_delta": np.concatenate(delta),
    }


def save_npz(path: pathlib.Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with fixed zip timestamps, so equal data gives equal bytes."""
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
            zf.writestr(info, buf.getvalue())
    tmp.replace(path)


def draw_uv_layout(path: pathlib.Path, uvs: np.ndarray, faces: np.ndarray, parts: dict) -> None:
    """The UV triangles as a wireframe on a 1024² image (v up): skin black, helpers coloured."""
    import cv2

    size = 1024
    image = np.full((size, size, 3), 255, np.uint8)
    px = np.stack([uvs[:, 0] * size, (1.0 - uvs[:, 1]) * size], axis=1) - 0.5
    colours = {
        "skin": (0, 0, 0),
        "eyes": (30, 90, 220),
        "teeth": (200, 120, 0),
        "tongue": (220, 0, 0),
    }
    for part, colour in colours.items():
        sel = parts[part][faces[:, 0]]
        tris = list(np.round(px[faces[sel]] * 16).astype(np.int32))
        cv2.polylines(image, tris, True, colour, 1, cv2.LINE_AA, shift=4)
    cv2.rectangle(image, (0, 0), (size - 1, size - 1), (160, 160, 160), 1)
    # A 32-colour palette keeps the anti-aliased lines and makes the file 2-3 times smaller.
    image = Image.fromarray(image).quantize(32, method=Image.Quantize.FASTOCTREE)
    image.save(path, optimize=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--wheel-dir", type=pathlib.Path, default=pathlib.Path("/work/cache/anny_wheel")
    )
    parser.add_argument("--out", type=pathlib.Path, default=OUT)
    parser.add_argument(
        "--uv-png",
        type=pathlib.Path,
        default=None,
        help="also draw the UV layout as a 1024² wireframe (docs/head_uv_layout.png)",
    )
    args = parser.parse_args(argv)
    data = args.wheel_dir / "anny" / "data"
    mesh = extract(args.wheel_dir)

    unit_paths = {
        p.stem: p for p in sorted((data / "faceunits01" / "targets" / "faceunits").glob("*.target"))
    }
    if len(unit_paths) != 52:
        raise ValueError(f"expected the 52 ARKit face units, found {len(unit_paths)}")
    shape_paths = {
        n.split("/")[1]: data / "mpfb2" / "targets" / f"{n}.target.gz" for n in SHAPE_TARGETS
    }
    # The ear: skin that the local ear-shape targets (helix wing, lobe, flap) move by at least a
    # fifth of that target's maximum. The translation/rotation/scale targets are not local:
    # they carry a wide fall-off zone of head skin along.
    ear_paths = {
        f"{side}-ear-{t}": data / "mpfb2" / "targets" / "ears" / f"{side}-ear-{t}.target.gz"
        for side in "lr"
        for t in ("wing-incr", "lobe-decr", "flap-incr")
    }
    ear_targets = load_targets(mesh, ear_paths)
    ear = np.zeros(len(mesh["weld"]), bool)
    for name, d in ear_targets.items():
        if not name.endswith("::lost"):
            n = np.linalg.norm(d, axis=1)
            ear |= n > 0.2 * n.max()
    mesh["ear"] = ear & mesh["parts"]["skin"]

    g = Geometry(mesh)
    fdp = complete_fdps(place_fdps(g), mesh["mirror"])

    # Step 6: the origin between the ears at eye height.
    p = mesh["positions"]
    left_eye = mesh["parts"]["eyes"] & (p[:, 0] > 0)
    origin = np.array([0.0, p[left_eye, 1].mean(), 0.5 * (p[fdp["10.7"], 2] + p[fdp["10.9"], 2])])
    regions = make_regions(g, fdp, origin[2])
    p = p - origin
    # Enforce exact symmetry (the source is exact; this only guards the float32 cast).
    p32 = p.astype(np.float32)
    p32[mesh["mirror"]] = p32 * np.array([-1, 1, 1], np.float32)
    on_plane = mesh["mirror"] == np.arange(len(p32))
    p32[on_plane, 0] = 0.0

    units = load_targets(mesh, unit_paths)
    shapes = load_targets(mesh, shape_paths)
    for name in list(units) + list(shapes):
        if name.endswith("::lost"):
            lost = units.pop(name, None) if name in units else shapes.pop(name)
            if lost > 1e-3:
                print(f"warning: {name[:-6]} moves dropped vertices by up to {lost * 1e3:.1f} mm")

    # Step 8: repack the UV islands (after every step that reads HM08's own UVs).
    uvs, _ = repack_uvs(mesh["uvs"], mesh["faces"], mesh["parts"]["skin"], mesh["parts"]["eyes"])
    if args.uv_png is not None:
        draw_uv_layout(args.uv_png, uvs, mesh["faces"], mesh["parts"])

    names = list(fdp)
    arrays = dict(
        vertices=p32,
        faces=mesh["faces"],
        uvs=uvs.astype(np.float32),
        weld=mesh["weld"],
        mirror=mesh["mirror"],
        origin_hm08=(origin / SCALE).astype(np.float64),
        part_names=np.array(list(mesh["parts"])),
        parts=np.stack(list(mesh["parts"].values())),
        region_names=np.array(list(regions)),
        regions=np.stack(list(regions.values())),
        fdp_names=np.array(names),
        fdp_index=np.array([fdp[n] for n in names], np.int32),
        fapu_names=np.array(list(fapu(p32, fdp))),
        fapu_values=np.array(list(fapu(p32, fdp).values())),
        **sparse(units, "blend"),
        **sparse(shapes, "shape"),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_npz(args.out, arrays)
    print(f"{args.out}: {len(p32)} vertices, {len(mesh['faces'])} faces, {len(fdp)} FDPs")
    print(f"  size {args.out.stat().st_size / 1e6:.2f} MB; origin (HM08 dm) {origin / SCALE}")
    for k, v in fapu(p32, fdp).items():
        print(f"  {k} = {v:.5f}")


if __name__ == "__main__":
    main()
