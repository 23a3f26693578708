"""3D fidelity from a few points: rigid head, MRBF, identity prior (two routes), symmetry stereo.

Issue 9's measurement, made without circularity: ground-truth faces come from one model and are
fitted with the other.

``mh-targets``
    MakeHuman artist shape targets (head shape, chin, nose, mouth, eyes, brows, cheeks, ears;
    random weights, mostly symmetric) on the MakeHuman neutral. Fitted with the MakeHuman head
    (rigid, MRBF, route (b): the ICT PCA modes carried onto it) and with the ICT head (route
    (a)). The ICT modes never saw these shapes.
``ict-ids``
    ICT identities drawn from all 100 PCA modes on the ICT neutral, fitted with the MakeHuman
    head (rigid, MRBF, route (b)) and with the ICT head restricted to its first 40 modes
    (``ict-40``, route (a)): modes 40–99 of the truth lie outside the fitted ones, but modes
    0–39 are shared, so this row is partly in-model (an upper bound for route (a)).

Each face is seen at yaw 0°, 45° and 90° through the 19 iBUG-crosswalk FDPs (points that skin
occludes, or whose surface faces away beyond a grazing angle, are dropped: ``observe``), in a
scaled orthographic camera at 2000 px/m (a face about 400 px tall) with 0.5 px clicking noise.
Score: the mean distance from the ground-truth face (``face_part`` vertices) to the fitted
surface after a similarity alignment on the 19 points' 3D positions (the issue's protocol), in
mm; ratios are against the rigid generic (MakeHuman) head at the same yaw.

Methods: the rigid head; the MRBF alone (default and old default; ``identity=None``, the
paper's pipeline); the identity prior (noise by the evidence, floored per point by the
default landmark-definition spread: ``IdentitySettings().landmark_std`` = 4.2 mm, the RMS
disagreement of the two heads' 19 crosswalk points, scaled per point by their disagreement
there, ``shape.LANDMARK_SPREAD``) alone and then the MRBF with constant-depth or
symmetry-stereo targets (the latter is the pipeline's default, ``fit_drawing``'s); the
default before stop 20, one spread of 4.2 mm for every point ("one spread",
``per_landmark=False``); and the prior without any spread ("0 mm", ``landmark_std=0``: the
data's noise alone). The
"+outline" rows also get the true face's silhouette as a drawn outline (:func:`drawn_outline`:
more data than the 19 points), fitted by the prior and made deformation constraints
(``DeformationSettings(outline=True)``: in the two widest RBF levels, the default; "exact":
``outline_levels=None``, every level); on the Sharaku print, its annotated outline.

The default pipeline, the one-spread prior and eos also run on more Surrey faces
(``--more-faces``, default 60: the table's and more from the same generator) for a tighter
ratio, with bootstrap intervals over the faces.

Also the Sharaku print's own held-out points: fit on 17 annotated points and predict the held-out
eyelids, brow middles, nostril, nose base and lip middles (pixels), and the time per drawing.

Run: ``python benchmarks/bench_fidelity.py [--faces 6] [--out benchmarks/RESULTS_fidelity.md]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import pathlib
import platform
import time
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from kabuki_jax.camera import Pose, project
from kabuki_jax.deform import DeformationSettings, deform_arrays
from kabuki_jax.face import IBUG68_TO_MPEG4, load_head
from kabuki_jax.register import register
from kabuki_jax.shape import (
    IdentitySettings,
    fit_identity,
    outline_constraints,
    shape_head,
    slide_points,
    slide_table,
    vertex_normals,
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
NAMES19 = tuple(IBUG68_TO_MPEG4.values())
YAWS = (0.0, 45.0, 90.0)
SCALE = 2000.0
NOISE = 0.5
SHARAKU_HELD_OUT = ("3.1", "3.2", "3.3", "3.4", "4.3", "4.4", "9.2", "9.15", "2.2", "2.3")
NOTES = "## Notes"


# ------------------------------------------------------------------------- ground truth


def mh_target_faces(mh, n, rng):
    """MakeHuman neutral + random shape targets (sided ones mostly applied to both sides)."""
    names = sorted(mh.shape_targets)
    faces = []
    for _ in range(n):
        weights = {}
        for name in rng.choice(names, 10, replace=False):
            w = float(rng.uniform(0.3, 1.0))
            weights[name] = w
            for a, b in (("l-", "r-"), ("r-", "l-")):
                if name.startswith(a) and rng.uniform() < 0.8:
                    weights[b + name[2:]] = w
        faces.append(mh.morph(shape_weights=weights).astype(np.float64))
    return faces


def ict_identity_faces(ict, n, rng):
    basis = ict.identity
    out = []
    for _ in range(n):
        z = rng.standard_normal(basis.num_modes)
        out.append(ict.vertices + np.einsum("k,kvd->vd", z * basis.std, basis.modes))
    return [o.astype(np.float64) for o in out]


EOS_SHARE = ROOT.parent / "shared" / "data" / "eos_share"


class SurreyHead:
    """The Surrey Face Model (eos's ``sfm_shape_3448``, non-commercial, benchmark only) as a
    ground-truth head: its triangles, the 19 crosswalk FDPs through ``ibug_to_sfm.txt``, and
    the whole (face-only) mesh as the scored region."""

    def __init__(self):
        import eos

        self.eos = eos
        self.model = eos.morphablemodel.load_model(str(EOS_SHARE / "sfm_shape_3448.bin"))
        shape = self.model.get_shape_model()
        self.shape = shape
        self.faces = np.array(shape.get_triangle_list(), np.int64)
        ibug = {}
        for line in (EOS_SHARE / "ibug_to_sfm.txt").read_text().splitlines():
            parts = line.split("#")[0].split("=")
            if len(parts) == 2 and parts[0].strip().isdigit():
                ibug[int(parts[0])] = int(parts[1])
        self.ibug = ibug
        self.fdp = {name: ibug[num] for num, name in IBUG68_TO_MPEG4.items()}
        n = len(np.asarray(shape.get_mean())) // 3
        self.regions = {"face_part": np.ones(n, bool)}
        self.mapper = eos.core.LandmarkMapper(str(EOS_SHARE / "ibug_to_sfm.txt"))

    def sample(self, rng):
        coeffs = rng.standard_normal(self.shape.get_num_principal_components())
        v = np.asarray(self.shape.draw_sample(coeffs.tolist())).reshape(-1, 3)
        return v.astype(np.float64) * 1e-3  # millimetres → metres

    def fit_eos(self, y, mask, size=800):
        """eos 1.5's linear shape-and-pose fit on the same points (in-model for eos)."""
        eos = self.eos
        lms = [
            eos.core.Landmark(str(num), [float(y[k, 0]), float(y[k, 1])])
            for k, num in enumerate(IBUG68_TO_MPEG4)
            if mask[k]
        ]
        mm = eos.morphablemodel.MorphableModel(
            self.shape,
            eos.morphablemodel.load_blendshapes(str(EOS_SHARE / "expression_blendshapes_3448.bin")),
            color_model=eos.morphablemodel.PcaModel(),
            vertex_definitions=None,
            texture_coordinates=self.model.get_texture_coordinates(),
        )
        mesh, *_ = eos.fitting.fit_shape_and_pose(mm, lms, self.mapper, size, size, 5, None, 30.0)
        return np.asarray(mesh.vertices, np.float64) * 1e-3


# ----------------------------------------------------------------------------- scoring


def similarity(src, dst):
    ms, md = src.mean(0), dst.mean(0)
    u, s, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    k = np.trace(np.diag(s) @ d) / np.sum((src - ms) ** 2)
    return lambda x: k * (x - ms) @ r.T + md


def surface_tree(vertices, faces, per_edge=3):
    bary = np.array(
        [(i, j, per_edge - i - j) for i in range(per_edge + 1) for j in range(per_edge + 1 - i)],
        float,
    )
    pts = np.einsum("kb,fbd->fkd", bary / per_edge, vertices[faces]).reshape(-1, 3)
    return cKDTree(pts)


def score(fitted, head, gt, gt_head):
    """Mean GT face → fitted surface distance (mm) after similarity alignment on the 19 FDPs."""
    src = fitted[[head.fdp[n] for n in NAMES19]]
    dst = gt[[gt_head.fdp[n] for n in NAMES19]]
    aligned = similarity(src, dst)(fitted)
    d, _ = surface_tree(aligned, skin_faces(head)).query(gt[gt_head.regions["face_part"]])
    return 1e3 * float(d.mean())


# ------------------------------------------------------------------------------ fitting


def observe(gt, gt_head, yaw, rng):
    """Image points of the 19 FDPs at ``yaw`` and which of them the camera sees.

    A point is seen when no skin lies between it and the camera (:func:`occluded`, an exact
    ray test) and its surface does not face away by more than a grazing angle (``n·v >
    -0.1``): the profile line's chin, nose and lip points are seen at 90°, as a profile
    drawing shows them, and an eye corner behind the nose at 45° is not.
    """
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(400.0, 400.0), scale=SCALE)
    idx = np.array([gt_head.fdp[n] for n in NAMES19])
    normals = np.asarray(vertex_normals(jnp.asarray(gt), jnp.asarray(gt_head.faces)))
    view = np.asarray(pose.matrix())[2]
    mask = (normals[idx] @ view > -0.1) & ~occluded(gt, skin_faces(gt_head), gt[idx], view)
    y = np.asarray(project(pose, jnp.asarray(gt[idx]))) + NOISE * rng.standard_normal((19, 2))
    return y, mask


def skin_faces(head):
    """The head's skin triangles (all of them for a head without parts)."""
    parts = getattr(head, "parts", None)
    return head.faces if parts is None else head.faces[parts["skin"][head.faces].all(1)]


def occluded(vertices, faces, points, toward, slack=5e-3):
    """Whether a triangle lies more than ``slack`` (metres) in front of each point along the
    unit direction ``toward`` the camera (Möller–Trumbore ray–triangle intersection).

    The slack is a crease's depth: eye and lip corners sit in folds whose own walls are a few
    millimetres in front of them but which a drawing shows (the nose in front of a far eye
    corner, or the face in front of its far side, is centimetres away)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    p = np.cross(toward, e2)
    det = np.einsum("fd,fd->f", e1, p)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    hidden = np.zeros(len(points), bool)
    for i, origin in enumerate(points):
        s = origin - a
        u = np.einsum("fd,fd->f", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ toward) * inv
        t = np.einsum("fd,fd->f", e2, q) * inv
        hidden[i] = np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > slack))
    return hidden


def drawn_outline(gt, gt_head, yaw, step=8.0):
    """The true face's silhouette as a printmaker draws it: per band of image rows, the
    outermost ``face_part`` vertex, on both sides from the eye corners to the chin in the front
    view (jaw and cheeks), and toward the face from the brow to the chin otherwise (the far
    cheek, or the profile line at 90°)."""
    pose = Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(400.0, 400.0), scale=SCALE)
    q = np.asarray(project(pose, jnp.asarray(gt)))
    front = yaw < 20
    top = q[gt_head.fdp["3.12" if front else "4.1"], 1]
    bottom = q[gt_head.fdp["2.1"], 1]
    face = gt_head.regions["face_part"]
    toward = np.sign(q[gt_head.fdp["9.3"], 0] - q[face, 0].mean())
    line = []
    for row in np.arange(top, bottom, step):
        band = face & (q[:, 1] >= row) & (q[:, 1] < row + step)
        if band.any():
            qb = q[band]
            if front:
                line += [qb[np.argmin(qb[:, 0])], qb[np.argmax(qb[:, 0])]]
            else:
                line.append(qb[np.argmax(toward * qb[:, 0])])
    return np.asarray(line)


def rigid_pose(head, y, mask, yaw_hint):
    """The rigid registration (Huber loss, the default), with the pipeline's view hint."""
    model = head.fdp_positions(NAMES19).astype(np.float64)
    view = "left" if yaw_hint > 20 else "auto"
    return register(model, y, mask=mask, view=view).pose


OLD = DeformationSettings(kernel="gaussian", lambda_floor=1e-4)  # the default before this run
# The prior with no landmark-definition spread (IdentitySettings' default before stop 18: the
# chosen noise is the data's alone); the default is IdentitySettings() (4.2 mm).
NO_SPREAD = IdentitySettings(landmark_std=0.0)
# The default before stop 20: one spread (4.2 mm) for every point, not each crosswalk point's.
ONE_SPREAD = IdentitySettings(per_landmark=False)
METHODS = (
    "rigid",
    "MRBF (old default)",
    "MRBF (no prior)",
    "prior 0 mm",
    "prior 0 mm+stereo+MRBF",
    "prior",
    "prior+MRBF (constant depth)",
    "prior+stereo+MRBF (default)",
    "prior (one spread)+stereo+MRBF",
    "MRBF+outline",
    "MRBF+outline exact",
    "prior+outline+MRBF+outline",
    "prior+outline+MRBF+outline exact",
)
# The outline rows in every RBF level (met exactly), against the default two widest levels.
EXACT = DeformationSettings(outline=True, outline_levels=None)


def mrbf(vertices, head, pose, y, mask, idx, settings=None, noise=None, outline=None, sh=None):
    """The multilevel RBF deformation (``deform_arrays``; default settings unless given).

    With ``noise`` (the prior's point noise) its targets are the symmetry-stereo ones
    (:func:`kabuki_jax.shape.symmetric_targets`), as in the pipeline when the prior ran. With
    ``outline`` (drawn pixels) its points are constraints too (:func:`kabuki_jax.shape.
    outline_constraints`, default spacing), as in the pipeline. The hairline points among
    ``idx`` (the Sharaku print's; the 19 crosswalk points have none) slide first, as in the
    pipeline (``DeformationSettings.slide``).
    """
    table = slide_table(head, (settings or DeformationSettings()).slide)
    unmirrored = None
    if table is not None:
        v, m = jnp.asarray(vertices), jnp.asarray(mask)
        slid = slide_points(table, v, jnp.asarray(idx), jnp.asarray(y), m, pose)
        idx, unmirrored = slid.vertex_index, slid.paired
    rows = None
    if outline is not None:
        spacing = DeformationSettings().outline_spacing
        rows = _constraints(jnp.asarray(vertices), sh, pose, *padded(outline), idx, mask, spacing)
    d = deform_arrays(
        jnp.asarray(vertices),
        idx,
        jnp.asarray(y),
        jnp.asarray(mask),
        head.mirror,
        pose,
        settings,
        noise_px=noise,
        outline=rows,
        unmirrored=unmirrored,
    )
    return np.asarray(d.vertices), float(jnp.max(d.error_px))


OUTLINE_ROWS = 96  # every drawn outline padded to this, so one compilation serves them all


def padded(outline):
    """(OUTLINE_ROWS, 2) outline pixels and their mask (given rows first)."""
    m = len(outline)
    assert m <= OUTLINE_ROWS, m
    o = np.zeros((OUTLINE_ROWS, 2))
    o[:m] = outline
    return jnp.asarray(o), jnp.asarray(np.arange(OUTLINE_ROWS) < m)


_constraints = eqx.filter_jit(outline_constraints)


class Fitter:
    """One head's methods, compiled once (19 padded points, masks for visibility)."""

    def __init__(self, head, num_modes=None):
        self.head = head
        self.sh = shape_head(head, num_modes) if head.identity is not None else None
        self.contour = shape_head(head, 0)  # contour candidates for the outline rows
        self.idx = jnp.asarray([head.fdp[n] for n in NAMES19])

    def prior(self, pose, y, mask, settings=None, outline=None, idx=None):
        settings = IdentitySettings() if settings is None else settings
        o, om = (None, None) if outline is None else padded(outline)
        fit = fit_identity(
            self.sh,
            self.idx if idx is None else idx,
            jnp.asarray(y),
            jnp.asarray(mask),
            pose,
            settings,
            outline=o,
            outline_mask=om,
        )
        return np.asarray(fit.vertices, np.float64), fit.pose, float(fit.noise_px)

    def all(self, y, mask, pose, line, idx=None):
        """Every method's fitted vertices and pose from the rigid ``pose``: ``{method: (V,
        pose)}``, the worst given-point error after any MRBF step, and the default prior's
        chosen noise."""
        h, idx = self.head, self.idx if idx is None else idx
        v0 = h.vertices.astype(np.float64)
        c = self.contour
        px = []

        def rbf(vertices, at, settings=None, noise=None, outline=None):
            v, e = mrbf(vertices, h, at, y, mask, idx, settings, noise, outline, c)
            px.append(e)
            return v, at

        out = {
            "rigid": (v0, pose),
            "MRBF (old default)": rbf(v0, pose, OLD),
            "MRBF (no prior)": rbf(v0, pose),
            "MRBF+outline": rbf(v0, pose, outline=line),
            "MRBF+outline exact": rbf(v0, pose, EXACT, outline=line),
        }
        noise = float("nan")
        if self.sh is not None:
            zv, zpose, znoise = self.prior(pose, y, mask, NO_SPREAD, idx=idx)
            out["prior 0 mm"] = (zv, zpose)
            out["prior 0 mm+stereo+MRBF"] = rbf(zv, zpose, noise=znoise)
            pv, ppose, noise = self.prior(pose, y, mask, idx=idx)
            out["prior"] = (pv, ppose)
            out["prior+MRBF (constant depth)"] = rbf(pv, ppose)
            out["prior+stereo+MRBF (default)"] = rbf(pv, ppose, noise=noise)
            qv, qpose, qnoise = self.prior(pose, y, mask, ONE_SPREAD, idx=idx)
            out["prior (one spread)+stereo+MRBF"] = rbf(qv, qpose, noise=qnoise)
            ov, opose, _ = self.prior(pose, y, mask, outline=line, idx=idx)
            out["prior+outline+MRBF+outline"] = rbf(ov, opose, outline=line)
            out["prior+outline+MRBF+outline exact"] = rbf(ov, opose, EXACT, outline=line)
        return out, max(px), noise


# ------------------------------------------------------------------------------ Sharaku


def sharaku(fitters):
    data = json.loads((ROOT / "tests/data/sharaku_oniji_met37358.points.json").read_text())
    pts = data["points"]
    line = np.asarray(data["outline"], float)
    fit_names = [n for n in pts if n not in SHARAKU_HELD_OUT]
    rows = {}
    for label, f in fitters.items():
        h = f.head
        names = [n for n in fit_names if n in h.fdp]
        model = h.fdp_positions(names).astype(np.float64)
        y = np.array([pts[n] for n in names], float)
        mask = np.ones(len(names), bool)
        reg = register(model, y, mask=mask, view="right")
        idx = jnp.asarray([h.fdp[n] for n in names])
        held = [h.fdp[n] for n in SHARAKU_HELD_OUT]
        truth = np.array([pts[n] for n in SHARAKU_HELD_OUT])
        out, _, _ = f.all(y, mask, reg.pose, line, idx)
        for method, (vertices, pose) in out.items():
            q = np.asarray(project(pose, jnp.asarray(vertices[held])))
            rows[(label, method)] = float(np.linalg.norm(q - truth, axis=1).mean())
    return rows


# ------------------------------------------------------------------------------- report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--faces", type=int, default=6)
    ap.add_argument(
        "--more-faces",
        type=int,
        default=60,
        help="Surrey faces for the default pipeline's own table (0: none)",
    )
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "benchmarks" / "RESULTS_fidelity.md")
    ap.add_argument(
        "--sets",
        default="surrey,mh-targets,ict-ids",
        help="comma-separated ground-truth sets to run (default: all three)",
    )
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    mh, ict = load_head("makehuman"), load_head("ict")
    fitters = {"makehuman": Fitter(mh), "ict": Fitter(ict), "ict-40": Fitter(ict, 40)}
    surrey = SurreyHead()
    sets = {
        "surrey": (surrey, [surrey.sample(rng) for _ in range(args.faces)], ("makehuman", "ict")),
        "mh-targets": (mh, mh_target_faces(mh, args.faces, rng), ("makehuman", "ict")),
        "ict-ids": (ict, ict_identity_faces(ict, args.faces, rng), ("makehuman", "ict-40")),
    }
    wanted = args.sets.split(",")
    unknown = sorted(set(wanted) - set(sets))
    if unknown:
        ap.error(f"unknown set(s) {', '.join(unknown)}; choose from {', '.join(sets)}")
    sets = {k: v for k, v in sets.items() if k in wanted}
    table = {}
    worst_px = 0.0
    noises = []
    t0 = time.perf_counter()
    for set_name, (gt_head, faces, heads) in sets.items():
        for yaw in YAWS:
            for gt in faces:
                y, mask = observe(gt, gt_head, yaw, rng)
                line = drawn_outline(gt, gt_head, yaw)
                if set_name == "surrey":  # eos on its own model: an in-model reference
                    key = (set_name, "eos (in-model)", "linear shape fit", yaw)
                    table.setdefault(key, []).append(
                        score(surrey.fit_eos(y, mask), surrey, gt, surrey)
                    )
                for label in heads:
                    f = fitters[label]
                    pose = rigid_pose(f.head, y, mask, yaw)
                    out, px, noise = f.all(y, mask, pose, line)
                    worst_px = max(worst_px, px)
                    noises.append(noise)
                    for method, (verts, _) in out.items():
                        key = (set_name, label, method, yaw)
                        table.setdefault(key, []).append(score(verts, f.head, gt, gt_head))
        print(f"{set_name} done ({time.perf_counter() - t0:.0f} s)", flush=True)

    # Time per drawing (compiled): rigid + MRBF against rigid + prior + MRBF, each head, all
    # against the MakeHuman head's rigid + MRBF (the pipeline before issue 9). Interleaved
    # repeats and the median, because the machine is shared.
    y, mask = observe(mh_target_faces(mh, 1, np.random.default_rng(1))[0], mh, 45.0, rng)
    runs = {}
    for label in ("makehuman", "ict"):
        f = fitters[label]
        v0 = f.head.vertices.astype(np.float64)
        runs[(label, "rigid+MRBF")] = partial(_rigid_then_mrbf, f, v0, y, mask)
        for name, settings in (("rigid+prior 0 mm+MRBF", NO_SPREAD), ("rigid+prior+MRBF", None)):
            runs[(label, name)] = partial(_prior_then_mrbf, f, y, mask, settings)
    samples = {k: [] for k in runs}
    for fn in runs.values():
        fn()
    for _ in range(9):
        for label, fn in runs.items():
            t = time.perf_counter()
            fn()
            samples[label].append(time.perf_counter() - t)
    times = {k: float(np.median(v)) for k, v in samples.items()}

    sh_rows = sharaku({k: fitters[k] for k in ("makehuman", "ict")})
    more = more_faces(surrey, fitters, args.more_faces) if "surrey" in sets else None
    report = render(table, sets, worst_px, noises, times, sh_rows, args.faces, more)
    print(report)
    # Hand-written notes below the tables survive a re-run.
    old = args.out.read_text() if args.out.is_file() else ""
    notes = old[old.index(NOTES) :] if NOTES in old else ""
    args.out.write_text(report + ("\n" + notes if notes else ""))
    # Every face's score, for ratios to more digits than the tables print.
    rows = (f"{json.dumps(' | '.join(map(str, k)))}: {json.dumps(v)}" for k, v in table.items())
    args.out.with_suffix(".json").write_text("{\n" + ",\n".join(rows) + "\n}\n")


MORE = ("prior+stereo+MRBF (default)", "prior (one spread)+stereo+MRBF")
EOS_ROW = ("eos 1.5 (Surrey, in-model)", "linear shape fit")


def more_faces(surrey, fitters, n):
    """The default pipeline and the one-spread prior on ``n`` Surrey faces (the tables' first
    faces and more from the same generator; clicking noise from a generator of its own), and
    eos on its own model from the same points: per head, method and yaw the ratio of mean
    errors against the rigid MakeHuman head, with a 95 % bootstrap interval over the faces.
    ``None`` for ``n = 0``."""
    if not n:
        return None
    rng = np.random.default_rng(0)
    faces = [surrey.sample(rng) for _ in range(n)]
    rng = np.random.default_rng(7)
    mh = fitters["makehuman"].head
    errors = {}
    for yaw in YAWS:
        for gt in faces:
            y, mask = observe(gt, surrey, yaw, rng)
            base = score(mh.vertices.astype(np.float64), mh, gt, surrey)
            errors.setdefault((*EOS_ROW, yaw), []).append(
                (base, score(surrey.fit_eos(y, mask), surrey, gt, surrey))
            )
            for label in ("makehuman", "ict"):
                f = fitters[label]
                pose = rigid_pose(f.head, y, mask, yaw)
                for method, settings in zip(MORE, (None, ONE_SPREAD), strict=True):
                    v, p, noise = f.prior(pose, y, mask, settings)
                    v, _ = mrbf(v, f.head, p, y, mask, f.idx, noise=noise)
                    errors.setdefault((label, method, yaw), []).append(
                        (base, score(v, f.head, gt, surrey))
                    )
    boot = np.random.default_rng(1).integers(0, n, (4000, n))
    out = {}
    for key, rows in errors.items():
        e = np.asarray(rows)
        ratios = e[boot, 1].mean(1) / e[boot, 0].mean(1)
        out[key] = (e[:, 1].mean() / e[:, 0].mean(), *np.percentile(ratios, [2.5, 97.5]))
    return n, out


def _rigid_then_mrbf(f, v0, y, mask):
    """The timed pipeline before issue 9: rigid registration, then the MRBF (45° view hint)."""
    return mrbf(v0, f.head, rigid_pose(f.head, y, mask, 45), y, mask, f.idx)


def _prior_then_mrbf(f, y, mask, settings=None):
    """The timed pipeline with the prior: rigid registration, identity prior, then the MRBF
    with the symmetry-stereo targets (as the pipeline runs it)."""
    pose = rigid_pose(f.head, y, mask, 45)
    pv, ppose, noise = f.prior(pose, y, mask, settings)
    return mrbf(pv, f.head, ppose, y, mask, f.idx, noise=noise)


def render(table, sets, worst_px, noises, times, sh_rows, n_faces, more=None):
    lines = [
        "# Fidelity benchmark (issue 9)",
        "",
        f"Run {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC on {platform.machine()}, "
        f"JAX {jax.__version__}, float64, on a shared 2-core machine (timings are ratios of "
        "runs side by side). Produced by `benchmarks/bench_fidelity.py`; the method is in its "
        "docstring.",
        "",
        f"{n_faces} faces per set; 19 points; 0.5 px noise; error = mean distance (mm) from the "
        "ground-truth face to the fitted surface after similarity alignment on the 19 points. "
        "Ratio = against the rigid MakeHuman head at the same yaw (the issue's 1.00×).",
        "",
    ]
    for set_name, (_, _, heads) in sets.items():
        lines += [f"## Ground truth: {set_name}", ""]
        lines += ["| head | method | " + " | ".join(f"yaw {y:.0f}°" for y in YAWS) + " |"]
        lines += ["| --- | --- | " + " | ".join("---" for _ in YAWS) + " |"]
        base = {y: np.mean(table[(set_name, "makehuman", "rigid", y)]) for y in YAWS}
        for label in heads:
            for method in METHODS:
                cells = []
                for y in YAWS:
                    e = np.mean(table[(set_name, label, method, y)])
                    cells.append(f"{e:.2f} mm ({e / base[y]:.2f}×)")
                route = "(b)" if label == "makehuman" else "(a)"
                route = route if "prior" in method.replace("no prior", "") else ""
                lines.append(f"| {label} | {method} {route} | " + " | ".join(cells) + " |")
        if set_name == "surrey":
            cells = []
            for y in YAWS:
                e = np.mean(table[(set_name, "eos (in-model)", "linear shape fit", y)])
                cells.append(f"{e:.2f} mm ({e / base[y]:.2f}×)")
            lines.append(
                "| eos 1.5 (Surrey, in-model) | linear shape fit | " + " | ".join(cells) + " |"
            )
        lines.append("")
    lines += [
        f"Given points after every MRBF step: worst reprojection error {worst_px:.2e} px.",
        f"Point noise chosen by the default prior: median {np.median(noises):.2f} px "
        f"(true 0.5 px; the rest is model mismatch), range {min(noises):.2f}–{max(noises):.2f}.",
        "",
    ]
    if more is not None:
        n, rows = more
        lines += [
            f"## Ground truth: surrey, {n} faces (the default pipeline)",
            "",
            f"The first {n_faces} faces above and {n - n_faces} more from the same generator, "
            "new clicking noise; ratio of mean errors against the rigid MakeHuman head, "
            "[95 % bootstrap interval over the faces].",
            "",
            "| head | method | " + " | ".join(f"yaw {y:.0f}°" for y in YAWS) + " |",
            "| --- | --- | " + " | ".join("---" for _ in YAWS) + " |",
        ]
        for label, method in [(h, m) for h in ("makehuman", "ict") for m in MORE] + [EOS_ROW]:
            cells = ["{:.3f}× [{:.2f}–{:.2f}]".format(*rows[(label, method, y)]) for y in YAWS]
            lines.append(f"| {label} | {method} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Sharaku print: held-out points",
        "",
        "Fit on 17 annotated points, predict the 10 held-out ones "
        f"({', '.join(SHARAKU_HELD_OUT)}); mean image error in pixels, ratio against the rigid "
        "fit of the same head.",
        "",
        "| head | method | error px | ratio |",
        "| --- | --- | --- | --- |",
    ]
    for (label, method), e in sh_rows.items():
        lines.append(f"| {label} | {method} | {e:.2f} | {e / sh_rows[(label, 'rigid')]:.2f}× |")
    lines += [
        "",
        "## Time per drawing (compiled, 45°, median of 9 interleaved runs)",
        "",
        "Ratio against the MakeHuman head's rigid+MRBF (the pipeline before issue 9).",
        "",
        "| head | pipeline | s | ratio |",
        "| --- | --- | --- | --- |",
    ]
    base = times[("makehuman", "rigid+MRBF")]
    for (head, label), t in times.items():
        lines.append(f"| {head} | {label} | {t:.3f} | {t / base:.2f}× |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
