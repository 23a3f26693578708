"""Build the ICT head asset ``kabuki_jax/face/data/ict_head.npz`` and the MakeHuman extras.

Reads the ICT Face Model Light (MIT, ICT-FaceKit commit da5f95a, repacked in
``../shared/data/ict_facekit``; see its SOURCE.md) and the MakeHuman head already in the package,
and writes:

``ict_head.npz``
    A second generic head in the same shape as ``head.npz`` (:class:`kabuki_jax.face.FaceModel`):
    vertices (metres, origin between the ears at eye height, exactly symmetric), triangles, UVs
    (seams split, ``weld`` = the upstream OBJ's ``v`` index), parts, all MPEG-4 FDPs that have a
    surface on the kept geometry, mirror map, regions, FAPU, the ICT expressions as blend shapes
    (ARKit names), the 68 iBUG landmark vertices, and the 100 identity PCA modes with their
    standard deviations.
``makehuman_extras.npz``
    For the MakeHuman head: its 68 iBUG landmark vertices and the ICT identity modes carried
    onto it by a dense correspondence (route (b) of issue 9).

Run: ``python tools/build_ict_head.py [--ict ../shared/data/ict_facekit] [--report]``.

What the build does:

1. Reads the OBJ's ``v``/``vt``/``f`` records itself (trimesh would split and reorder the
   vertices, and the modes are indexed by the ``v`` lines). Keeps the face, head and neck,
   mouth socket, eye sockets, the front half of each eyeball (iris and the visible sclera) and
   the front teeth (canine to canine, upper and lower). Gums, tongue, molars, lacrimal fluid,
   eye blend/occlusion meshes and eyelashes are dropped. Quads are split along the shorter
   diagonal.
2. The upstream mesh is symmetric to 5e-5 m; the mirror map of the positions is the nearest
   reflected position (an involution, checked), and the neutral is symmetrised exactly:
   ``p ← (p + M p[mirror]) / 2`` and plane vertices get x = 0. Output vertices are the distinct
   (position, UV) pairs of the kept corners; mirrors follow mirror polygons' corners.
3. Units: centimetres → metres. Origin: x = 0, y at the eyeball centres, z at the mean depth of
   the ear–face attachment points (FDPs 10.7 / 10.9), as for the MakeHuman head.
4. Feature points: the 68 iBUG landmarks are upstream data; FDPs on the iBUG crosswalk (and
   lid, lip and nostril points interpolated along the iBUG contours) come from them; the pupils
   are the frontmost iris vertices; the rest (cheeks, jaw corners, ears, hairline, skull, nose
   bone, teeth) are carried over from the MakeHuman head by a landmark warp (similarity + 3D
   thin-plate spline on the shared points) and snapped to the nearest vertex of the same part
   and side, except where the warp is too coarse: the ear's top, back and lobe (extremes of
   the ear found from its shape), its upper attachment 10.9 (where the helix leaves the
   head; the warp put it in the concha) and the nose tip. Left points are placed; right
   points are their mirrors; plane points lie on x = 0.
5. Regions and ``face_part``: carried over from the MakeHuman head through the same warp
   (nearest warped MakeHuman vertex), then made symmetric.
6. Dense correspondence for route (b): every MakeHuman vertex, warped into the ICT frame, is
   projected onto the ICT surface of its part (closest point on a dense sampling of the
   triangles, barycentric weights); the ICT modes interpolated there are its identity modes.
   The MakeHuman iBUG map goes the other way: each ICT landmark warped into the MakeHuman
   frame and snapped (mirror-consistently, plane points on x = 0).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from build_head import fapu, save_npz, sparse

from kabuki_jax.shape import IBUG68_MIRROR as IBUG_MIRROR

ROOT = pathlib.Path(__file__).resolve().parent.parent
DATA = ROOT / "kabuki_jax" / "face" / "data"
ICT_DEFAULT = ROOT.parent / "shared" / "data" / "ict_facekit"
CM = 0.01

# Upstream polygon ranges (UPSTREAM_README.md), half-open.
POLY_RANGES = {
    "face": (0, 9230),
    "head_neck": (9230, 11144),
    "mouth_socket": (11144, 13226),
    "eye_sockets": (13226, 14034),
    "teeth_upper_front": (17886, 18370),  # canine, lateral and central incisors, both sides
    "teeth_lower_front": (20104, 20642),
    "eyeball_left": (21496, 23094),
    "eyeball_right": (23094, 24692),
}
IRIS = {"left": (22221, 23021), "right": (23791, 24591)}  # vertex ranges, half-open
EYEBALL = {"left": (21451, 23021), "right": (23021, 24591)}


def read_obj(path: pathlib.Path):
    """``v`` positions, ``vt`` UVs and polygons as lists of (v, vt) 0-based corner arrays."""
    pos, uv, polys = [], [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                pos.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("vt "):
                uv.append([float(t) for t in line.split()[1:3]])
            elif line.startswith("f "):
                polys.append(
                    np.array([[int(i) - 1 for i in t.split("/")[:2]] for t in line.split()[1:]])
                )
    return np.array(pos), np.array(uv), polys


# ------------------------------------------------------------------------------ warps


def similarity(src: np.ndarray, dst: np.ndarray):
    """Umeyama: scale s, rotation R, translation t with dst ≈ s R src + t."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sv, vt = np.linalg.svd(b.T @ a)
    d = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    s = np.trace(np.diag(sv) @ d) / np.sum(a * a)
    return s, r, md - s * r @ ms


class Warp:
    """Similarity followed by a 3D thin-plate spline (kernel r, affine part) through anchors."""

    def __init__(self, src: np.ndarray, dst: np.ndarray, smooth: float = 1e-6):
        self.s, self.r, self.t = similarity(src, dst)
        a = self.similar(src)
        n = len(a)
        k = np.linalg.norm(a[:, None] - a[None], axis=-1) + smooth * np.eye(n)
        p = np.c_[np.ones(n), a]
        lhs = np.block([[k, p], [p.T, np.zeros((4, 4))]])
        rhs = np.r_[dst - a, np.zeros((4, 3))]
        sol = np.linalg.solve(lhs, rhs)
        self.anchors, self.w, self.affine = a, sol[:n], sol[n:]

    def similar(self, x: np.ndarray) -> np.ndarray:
        return self.s * x @ self.r.T + self.t

    def __call__(self, x: np.ndarray) -> np.ndarray:
        a = self.similar(x)
        k = np.linalg.norm(a[:, None] - self.anchors[None], axis=-1)
        return a + k @ self.w + np.c_[np.ones(len(a)), a] @ self.affine


def surface_samples(v: np.ndarray, f: np.ndarray, per_edge: int = 6):
    """Points on every triangle on a barycentric grid: (points, triangle id, barycentrics)."""
    bary = [(i, j, per_edge - i - j) for i in range(per_edge + 1) for j in range(per_edge + 1 - i)]
    bary = np.array(bary, float) / per_edge
    pts = np.einsum("kb,fbd->fkd", bary, v[f]).reshape(-1, 3)
    tri = np.repeat(np.arange(len(f)), len(bary))
    return pts, tri, np.tile(bary, (len(f), 1))


# ------------------------------------------------------------------------------ mesh


# Where each upstream UV tile (UDIM: u in [k, k + 1)) goes in the package's one [0, 1]² atlas,
# as (u offset, v offset, scale): the face tile gets three quarters of each side, the rest of
# the head (mouth and eye sockets, back of the scalp, neck), each eyeball and the teeth a
# quarter. Upstream both eyeballs share one full tile, which also overlaps the face's tile 0:
# baked as it was, eyeball texels took the place of face texels (a speckled face). Upstream
# the sclera (with its cornea) and the iris behind it are two materials, each spanning that
# tile: in one island 30% of the eye texels lay under two or three triangles, and the painted
# eyes came out flecked (the last triangle written won), so each iris has its own quarter.
ATLAS = {
    "face": (0.0, 0.25, 0.75),  # skin in tile 0
    "head": (0.75, 0.75, 0.25),  # skin in tile 1
    "eye_left": (0.75, 0.5, 0.25),  # eyes (tile 0), subject's left (x > 0)
    "eye_right": (0.75, 0.25, 0.25),  # eyes (tile 0), subject's right (x < 0)
    "teeth": (0.0, 0.0, 0.25),  # teeth in tile 3
    "iris_left": (0.25, 0.0, 0.25),  # irises (tile 0), behind the sclera's cornea
    "iris_right": (0.5, 0.0, 0.25),
}


def atlas_uvs(uvs, parts, positions, faces, iris):
    """The upstream UDIM UVs packed into one [0, 1]² atlas (``ATLAS``), islands disjoint;
    ``iris`` marks the irises' vertices."""
    tile = np.floor(uvs[:, 0]).astype(int)
    local = np.c_[uvs[:, 0] - tile, uvs[:, 1]]
    key = np.full(len(uvs), "", object)
    key[parts["skin"] & (tile == 0)] = "face"
    key[parts["skin"] & (tile == 1)] = "head"
    key[parts["eyes"] & (tile == 0) & (positions[:, 0] > 0)] = "eye_left"
    key[parts["eyes"] & (tile == 0) & (positions[:, 0] < 0)] = "eye_right"
    key[iris & (tile == 0) & (positions[:, 0] > 0)] = "iris_left"
    key[iris & (tile == 0) & (positions[:, 0] < 0)] = "iris_right"
    key[parts["teeth"] & (tile == 3)] = "teeth"
    assert np.all(key != ""), "a vertex outside the expected UV tiles"
    assert np.all(key[faces] == key[faces][:, :1]), "a triangle spans two atlas islands"
    out = np.empty_like(uvs)
    for name, (u0, v0, scale) in ATLAS.items():
        sel = key == name
        out[sel] = np.array([u0, v0]) + scale * local[sel]
    return out


def build_mesh(v_src, uv_src, polys):
    keep_polys = []
    part_of_poly = []
    for name, (lo, hi) in POLY_RANGES.items():
        for k in range(lo, hi):
            corners = polys[k]
            if name.startswith("eyeball"):
                side = name.split("_")[1]
                e_lo, e_hi = EYEBALL[side]
                centre_z = v_src[e_lo:e_hi, 2].mean()
                if not np.all(v_src[corners[:, 0], 2] > centre_z):
                    continue
            keep_polys.append(k)
            part_of_poly.append(
                "eyes"
                if name.startswith("eyeball")
                else "teeth"
                if name.startswith("teeth")
                else "skin"
            )
    # Mirror of the source positions (kept ones only).
    used = np.unique(np.concatenate([polys[k][:, 0] for k in keep_polys]))
    tree = cKDTree(v_src[used])
    d, j = tree.query(v_src[used] * [-1, 1, 1])
    mirror_src = np.full(len(v_src), -1)
    mirror_src[used] = used[j]
    assert d.max() < 0.01, d.max()  # cm
    assert np.all(mirror_src[mirror_src[used]] == used), "source mirror is not an involution"
    sym = v_src.copy()
    sym[used] = 0.5 * (v_src[used] + v_src[mirror_src[used]] * [-1, 1, 1])
    sym[used[mirror_src[used] == used], 0] = 0.0

    # Output vertices: distinct (v, vt) corners.
    key_to_out: dict[tuple[int, int], int] = {}
    weld, uvs, part_v = [], [], []
    tris, tri_part = [], []
    corner_out = {}
    for k, part in zip(keep_polys, part_of_poly, strict=True):
        out = []
        for vi, ti in polys[k]:
            key = (int(vi), int(ti))
            if key not in key_to_out:
                key_to_out[key] = len(weld)
                weld.append(vi)
                uvs.append(uv_src[ti])
                part_v.append(part)
            out.append(key_to_out[key])
        corner_out[k] = out
        p = sym[polys[k][:, 0]]
        if len(out) == 4:
            if np.linalg.norm(p[0] - p[2]) <= np.linalg.norm(p[1] - p[3]):
                tris += [[out[0], out[1], out[2]], [out[0], out[2], out[3]]]
            else:
                tris += [[out[0], out[1], out[3]], [out[1], out[2], out[3]]]
            tri_part += [part, part]
        else:
            tris.append(out)
            tri_part.append(part)
    weld = np.array(weld)
    # Output mirror: corners of mirror polygons.
    poly_by_set = {frozenset(polys[k][:, 0].tolist()): k for k in keep_polys}
    mirror = np.full(len(weld), -1)
    for k in keep_polys:
        mk = poly_by_set.get(frozenset(mirror_src[polys[k][:, 0]].tolist()))
        if mk is None:
            continue
        m_corner = {int(v): o for (v, _), o in zip(polys[mk], corner_out[mk], strict=True)}
        for (vi, _), o in zip(polys[k], corner_out[k], strict=True):
            if mirror[o] < 0:
                mirror[o] = m_corner[int(mirror_src[vi])]
    # Fill gaps (a polygon without mirror polygon) by position, then force an involution.
    missing = np.flatnonzero(mirror < 0)
    for o in missing:
        cands = np.flatnonzero(weld == mirror_src[weld[o]])
        mirror[o] = cands[0]
    for o in range(len(mirror)):
        if mirror[mirror[o]] != o:
            mirror[mirror[o]] = o
    bad = np.flatnonzero(mirror[mirror] != np.arange(len(mirror)))
    assert len(bad) == 0, f"{len(bad)} output vertices without an involutive mirror"
    return dict(
        weld=weld,
        sym=sym,
        uvs=np.array(uvs),
        faces=np.array(tris, np.int64),
        part=np.array(part_v),
        mirror=mirror,
        mirror_src=mirror_src,
    )


# ------------------------------------------------------------------------------ FDPs


def snap(p, target, cand):
    idx = np.flatnonzero(cand)
    return int(idx[np.argmin(np.linalg.norm(p[idx] - target, axis=1))])


def place_fdps(p, parts, mirror, lm, mh, warp_mh_to_ict):
    """Left and plane FDPs on the ICT output vertices (positions ``p``, metres)."""
    from kabuki_jax.face import FDP_TABLE, IBUG68_TO_MPEG4

    x = p[:, 0]
    left, plane = x > 1e-7, np.abs(x) <= 1e-7
    skin = parts["skin"]

    def L(i):  # 1-based iBUG landmark position
        return p[lm[i - 1]]

    def along(chain, frac):
        """The point at ``frac`` of the arc length of the polyline through iBUG ``chain``."""
        pts = np.array([L(i) for i in chain])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.r_[0, np.cumsum(seg)] / seg.sum()
        k = min(np.searchsorted(s, frac, side="right") - 1, len(seg) - 1)
        a = (frac - s[k]) / (s[k + 1] - s[k])
        return pts[k] + a * (pts[k + 1] - pts[k])

    targets: dict[str, np.ndarray] = {}
    for num, name in IBUG68_TO_MPEG4.items():
        targets[name] = L(num)
    # Lids: centre of each lid arc; outer lid ("outer eyelid" contour) 4 mm beyond the margin.
    targets["3.1"] = along([43, 44, 45, 46], 0.5)
    targets["3.3"] = along([43, 48, 47, 46], 0.5)
    # Lips: midpoints between the middle and the corner, on the iBUG contours.
    targets["8.5"] = along([52, 53, 54, 55], 0.5)
    targets["8.7"] = along([58, 57, 56, 55], 0.5)
    targets["8.10"] = L(53)
    targets["2.4"] = L(65)
    targets["2.6"] = along([63, 64, 65], 0.5)
    targets["2.8"] = along([67, 66, 65], 0.5)
    # Nose: 9.1 left nostril border (iBUG 36 is the subject's left nostril wing bottom).
    targets["9.5"] = L(36)

    mh_fdp = {n: mh.vertices[i].astype(float) for n, i in mh.fdp.items()}
    fdp: dict[str, int] = {}
    for name, info in FDP_TABLE.items():
        if info.side == "right" or name in fdp:
            continue
        if name == "3.5":
            continue  # the pupil is placed by the caller
        part = "skin"
        if name in ("9.8", "9.9", "9.10", "9.11"):
            part = "teeth"
        if FDP_TABLE[name].group == 6 or name == "7.1":
            continue  # no tongue on the kept geometry; 7.1 has no surface vertex
        cand = parts[part] & (plane if info.plane else left)
        if not cand.any():  # the incisors are separate meshes: no teeth vertex on x = 0
            cand = parts[part]
        if name in targets:
            t = targets[name]
        elif name in mh_fdp:
            t = warp_mh_to_ict(mh_fdp[name][None])[0]
        else:
            continue
        if info.plane:
            t = t * [0, 1, 1]
        elif t[0] < 0:
            t = t * [-1, 1, 1]
        fdp[name] = snap(p, t, cand & skin if part == "skin" else cand)
    return fdp


def pinna(p, faces, weld, skin_left, seed):
    """The left ear's flap (helix, antihelix, lobe) on the ICT mesh, found from its shape.

    The warped MakeHuman ear region (``seed``) lands on the lower back half of the ICT ear
    (the two heads' ears differ most), so its extremes are not the ear's top and back. The
    flap is the skin that stands out of the head: within 40 mm of the seed's centre in
    profile, at least as lateral as the skull's half-width 10-40 mm above the seed less
    2 mm, and connected (through welded positions) to the most lateral such vertex.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    y, z = p[:, 1], p[:, 2]
    centre = p[seed][:, 1:].mean(0)
    near = skin_left & (np.linalg.norm(p[:, 1:] - centre, axis=1) < 0.04)
    top = y[seed].max()
    above = skin_left & (y > top + 0.01) & (y < top + 0.04) & (np.abs(z - centre[1]) < 0.03)
    candidate = near & (p[:, 0] >= p[above, 0].max() - 0.002)
    # Components over welded positions (UV seams split a position into several vertices).
    f = weld[faces]
    keep = candidate[faces].all(1)
    n = int(weld.max()) + 1
    edges = np.concatenate([f[keep][:, [0, 1]], f[keep][:, [1, 2]], f[keep][:, [2, 0]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    outer = np.flatnonzero(candidate)[np.argmax(p[candidate, 0])]
    return candidate & (label[weld] == label[weld[outer]])


def upper_attachment(p, skin_left, fdp_left):
    """FDP 10.9, the upper contact point between the left ear and the face.

    The warp puts it in the concha (the two heads' ears differ most). Here it is where the
    front of the helix leaves the head: the frontmost vertex of the ear's upper third (between
    its top 10.1 and lobe 10.5) that stands at least 6 mm out of the skull, the skull being a
    thin-plate spline x(y, z) through the skin 40-55 mm from the ear's centre in profile.
    Like the MakeHuman head's 10.9, it lies about 2 mm below 10.1 and 12 mm in front of it.
    """
    from scipy.interpolate import RBFInterpolator

    top, back, low = (p[fdp_left[k]] for k in ("10.1", "10.3", "10.5"))
    centre = np.array([(top[1] + low[1]) / 2, (top[2] + back[2]) / 2])
    d = np.linalg.norm(p[:, 1:] - centre, axis=1)
    ring = np.flatnonzero(skin_left & (d > 0.04) & (d < 0.055))
    skull = RBFInterpolator(p[ring, 1:], p[ring, 0], kernel="thin_plate_spline", smoothing=1e-4)
    near = np.flatnonzero(skin_left & (d < 0.05))
    out = p[near, 0] - skull(p[near, 1:]) >= 0.006
    upper = p[near, 1] > top[1] - (top[1] - low[1]) / 3
    cand = near[out & upper]
    return int(cand[np.argmax(p[cand, 2])])


def regions_from_mh(p, parts, mirror, mh, warp):
    """Regions by nearest warped MakeHuman vertex of the same part; symmetric from the left."""
    mh_w = warp(mh.vertices.astype(float))
    regions = {k: np.zeros(len(p), bool) for k in mh.regions}
    for part in ("skin", "eyes", "teeth"):
        src_mask = mh.parts[part]
        _, j = cKDTree(mh_w[src_mask]).query(p[parts[part]])
        src_idx = np.flatnonzero(src_mask)[j]
        for k, mask in mh.regions.items():
            regions[k][parts[part]] = mask[src_idx]
    return {k: np.where(p[:, 0] >= 0, r, r[mirror]) for k, r in regions.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ict", type=pathlib.Path, default=ICT_DEFAULT)
    ap.add_argument("--modes", type=int, default=100)
    args = ap.parse_args(argv)

    from kabuki_jax.face import FDP_TABLE, IBUG68_TO_MPEG4
    from kabuki_jax.face._model import _ASSET, _load

    mh = _load(_ASSET)  # the MakeHuman head without the extras this script makes
    v_src, uv_src, polys = read_obj(args.ict / "generic_neutral_mesh.obj")
    modes = np.load(args.ict / "ict_modes.npz")
    meta = json.loads((args.ict / "vertex_indices.json").read_text())
    lm_src = np.array(meta["idx_to_landmark_verts"], int)
    assert lm_src.shape == (68,)

    m = build_mesh(v_src, uv_src, polys)
    weld, faces, mirror = m["weld"], m["faces"], m["mirror"]
    p = m["sym"][weld] * CM
    parts = {k: m["part"] == k for k in ("skin", "eyes", "teeth")}
    parts["tongue"] = np.zeros(len(weld), bool)

    # iBUG landmarks on output vertices (the first copy of each upstream vertex), made
    # mirror-consistent: subject-left points keep their vertex, right points are its mirror.
    first = {}
    for o, w in enumerate(weld):
        first.setdefault(int(w), o)
    lm = np.array([first[int(i)] for i in lm_src])
    for i in range(1, 69):
        j = IBUG_MIRROR[i]
        if j == i:
            if p[lm[i - 1], 0] != 0:
                lm[i - 1] = snap(p, p[lm[i - 1]] * [0, 1, 1], parts["skin"] & (p[:, 0] == 0))
        elif p[lm[i - 1], 0] > 0:
            lm[j - 1] = mirror[lm[i - 1]]

    # Pupils: the frontmost iris vertex of each eye; eyeball centres for the origin height.
    iris_l = np.zeros(len(weld), bool)
    iris_l[[first[w] for w in range(*IRIS["left"]) if w in first]] = True
    pupil = snap(p, p[iris_l].mean(0) + np.array([0, 0, 1.0]), iris_l)
    eye_centre_y = v_src[EYEBALL["left"][0] : EYEBALL["left"][1], 1].mean() * CM
    irises = np.zeros(len(weld), bool)
    for lo, hi in IRIS.values():
        irises |= (weld >= lo) & (weld < hi)

    # Warp MakeHuman → ICT on the shared points: the iBUG crosswalk, the pupils, top of skull.
    pairs_mh, pairs_ict = [], []
    for num, name in IBUG68_TO_MPEG4.items():
        pairs_mh.append(mh.vertices[mh.fdp[name]])
        pairs_ict.append(p[lm[num - 1]])
    for name, idx in (("3.5", pupil), ("3.6", mirror[pupil])):
        pairs_mh.append(mh.vertices[mh.fdp[name]])
        pairs_ict.append(p[idx])
    skin_plane = parts["skin"] & (p[:, 0] == 0)
    top = np.flatnonzero(skin_plane)[np.argmax(p[skin_plane, 1])]
    pairs_mh.append(mh.vertices[mh.fdp["11.4"]])
    pairs_ict.append(p[top])
    pairs_mh, pairs_ict = np.array(pairs_mh, float), np.array(pairs_ict, float)
    warp = Warp(pairs_mh, pairs_ict, smooth=1e-3)

    fdp_left = place_fdps(p, parts, mirror, lm, mh, warp)
    fdp_left["3.5"] = pupil
    fdp_left["11.4"] = int(top)

    # Rules where the warp is too coarse (the two heads' ears differ most): the ear's top and
    # lobe bottom are the extremes of the ear region (the warped one joined with the flap
    # found from the ear's shape); the nose tip is the frontmost skin vertex on the plane.
    skin_left = parts["skin"] & (p[:, 0] > 0)
    warped_ears = skin_left & regions_from_mh(p, parts, mirror, mh, warp)["ears"]
    flap = pinna(p, faces, weld, skin_left, warped_ears)
    ears = flap | warped_ears
    for name, key in (("10.1", p[:, 1]), ("10.5", -p[:, 1])):
        fdp_left[name] = int(np.flatnonzero(ears)[np.argmax(key[ears])])
    # 10.3 (back of the ear): the hindmost ear vertex between the top and the lobe, as for
    # the MakeHuman head.
    y_top, y_low = p[fdp_left["10.1"], 1], p[fdp_left["10.5"], 1]
    back = ears & (p[:, 1] < y_top) & (p[:, 1] > y_low)
    fdp_left["10.3"] = int(np.flatnonzero(back)[np.argmin(p[back, 2])])
    fdp_left["10.9"] = upper_attachment(p, skin_left, fdp_left)
    fdp_left["9.3"] = int(np.flatnonzero(skin_plane)[np.argmax(p[skin_plane, 2])])
    fdp = {}
    for name, info in FDP_TABLE.items():
        if info.side == "right" and info.mirror in fdp_left:
            fdp[name] = int(mirror[fdp_left[info.mirror]])
        elif name in fdp_left:
            fdp[name] = fdp_left[name]

    # Origin: eye height, ear-attachment depth.
    z_t = 0.5 * (p[fdp["10.7"], 2] + p[fdp["10.9"], 2])
    origin = np.array([0.0, eye_centre_y, z_t])
    p = p - origin
    pairs_ict = pairs_ict - origin

    # Warp refitted on every FDP shared by both heads (ears, hairline, jaw included).
    names = [n for n in fdp if n in mh.fdp]
    src = np.array([mh.vertices[mh.fdp[n]] for n in names], float)
    dst = np.array([p[fdp[n]] for n in names], float)
    warp = Warp(src, dst, smooth=1e-3)
    back = Warp(dst, src, smooth=1e-3)

    regions = regions_from_mh(p, parts, mirror, mh, warp)
    regions["ears"] = regions["ears"] | flap | flap[mirror]
    mh_w = warp(mh.vertices.astype(float))

    # Dense correspondence MakeHuman → ICT surface; the modes interpolated there.
    n_modes = args.modes
    ident_src = modes["identity"][:n_modes].astype(np.float64) * CM  # (K, Vsrc, 3)
    ident = ident_src[:, weld]  # (K, V, 3) on output vertices
    mh_modes = np.zeros((n_modes, len(mh.vertices), 3))
    face_part = {"skin": "skin", "eyes": "eyes", "teeth": "teeth", "tongue": "teeth"}
    residual = {}
    for mh_part, ict_part in face_part.items():
        sel = mh.parts[mh_part]
        fsel = faces[parts[ict_part][faces].all(1)]
        pts, tri, bary = surface_samples(p, fsel)
        d, j = cKDTree(pts).query(mh_w[sel])
        residual[mh_part] = float(np.median(d))
        corners = fsel[tri[j]]  # (n, 3)
        mh_modes[:, sel] = np.einsum("nc,kncd->knd", bary[j], ident[:, corners])
    # MakeHuman iBUG map: ICT landmarks warped back, mirror-consistent, plane points on x = 0.
    lm_mh_pos = back(p[lm].astype(float))
    mh_x = mh.vertices[:, 0]
    lm_mh = np.zeros(68, int)
    for i in range(1, 69):
        j = IBUG_MIRROR[i]
        t = lm_mh_pos[i - 1]
        if j == i:
            lm_mh[i - 1] = snap(mh.vertices, t * [0, 1, 1], mh.parts["skin"] & (mh_x == 0))
        elif t[0] > 0 or (t[0] == 0 and i > j):
            avg = 0.5 * (t + lm_mh_pos[j - 1] * [-1, 1, 1])
            lm_mh[i - 1] = snap(mh.vertices, avg, mh.parts["skin"] & (mh_x > 0))
            lm_mh[j - 1] = mh.mirror[lm_mh[i - 1]]
    for num, name in IBUG68_TO_MPEG4.items():  # the crosswalk points are the FDP vertices
        lm_mh[num - 1] = mh.fdp[name]

    # Mode scaling: unit RMS over the skin per mode, std = the RMS in metres.
    def pack_modes(mo, skin):
        rms = np.sqrt((mo[:, skin] ** 2).sum(-1).mean(-1))
        unit = mo / rms[:, None, None]
        amax = np.abs(unit).max(axis=(1, 2))
        q = (unit / amax[:, None, None]).astype(np.float16)
        return rms.astype(np.float32), amax.astype(np.float32), q

    # Blend shapes: the ICT expressions with ARKit names (Left/Right), plus the ARKit
    # browInnerUp and cheekPuff as the sums of ICT's split halves.
    expr = modes["expression"].astype(np.float64)[:, weld] * CM
    blend = {}
    for k, name in enumerate(map(str, modes["expression_names"])):
        arkit = name.replace("_L", "Left").replace("_R", "Right")
        blend[arkit] = expr[k].astype(np.float32)
    for base in ("browInnerUp", "cheekPuff"):
        blend[base] = blend[base + "Left"] + blend[base + "Right"]

    fapu_values = fapu(p, fdp)
    std, amax, q = pack_modes(ident, parts["skin"])
    mh_std, mh_amax, mh_q = pack_modes(mh_modes, mh.parts["skin"])
    arrays = dict(
        vertices=p.astype(np.float32),
        faces=faces.astype(np.int32),
        uvs=atlas_uvs(m["uvs"], parts, p, faces, irises).astype(np.float32),
        weld=weld.astype(np.int32),
        mirror=mirror.astype(np.int32),
        part_names=np.array(list(parts)),
        parts=np.stack(list(parts.values())),
        fdp_names=np.array(list(fdp)),
        fdp_index=np.array(list(fdp.values()), np.int32),
        region_names=np.array(list(regions)),
        regions=np.stack(list(regions.values())),
        fapu_names=np.array(list(fapu_values)),
        fapu_values=np.array(list(fapu_values.values())),
        ibug68=lm.astype(np.int32),
        identity_std=std,
        identity_amax=amax,
        identity_modes=q,
        **sparse({k: v for k, v in blend.items()}, "blend"),
    )
    save_npz(DATA / "ict_head.npz", arrays)
    save_npz(
        DATA / "makehuman_extras.npz",
        dict(ibug68=lm_mh.astype(np.int32), identity_std=mh_std, identity_amax=mh_amax,
             identity_modes=mh_q),
    )  # fmt: skip
    print(f"ICT head: {len(p)} vertices, {len(faces)} triangles, {len(fdp)} FDPs")
    print(f"  parts: { {k: int(v.sum()) for k, v in parts.items()} }")
    print(f"  warp residual on anchors (mm): {1e3 * np.abs(warp(src) - dst).max():.3f}")
    print(f"  dense correspondence median distance to ICT surface (mm): "
          f"{ {k: round(1e3 * v, 2) for k, v in residual.items()} }")  # fmt: skip
    print(f"  FAPU: {fapu_values}")
    for k in (0, 1, 9, 49, 99):
        if k < n_modes:
            print(
                f"  mode {k}: std {1e3 * std[k]:.2f} mm "
                f"(MakeHuman transfer {1e3 * mh_std[k]:.2f} mm)"
            )
    print(f"  MakeHuman iBUG68: {lm_mh.tolist()}")


if __name__ == "__main__":
    main()
