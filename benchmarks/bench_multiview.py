"""Several views of one face (issue 9 §5): front only, profile only, front + profile as one head.

The protocol of ``bench_fidelity.py`` (its ground truths, 19 iBUG-crosswalk points with 0.5 px
clicking noise at 2000 px/m, the score: mean ground-truth face → fitted surface distance after a
similarity alignment on the 19 points), on the MakeHuman head:

``mh-targets``
    MakeHuman artist shape targets on the MakeHuman neutral (cross-model for the prior, whose
    modes are ICT's).
``ict-ids``
    ICT identities (all 100 modes) on the ICT neutral.
``demo actor``
    The demo's own drawings (``demo.draw_kabuki``: front and profile, the points the drawing
    shows) scored against the demo's true face ``demo.demo_face()``.

Each single view is the ordinary fit (:func:`kabuki_jax.fit_drawing`); the views together are
:func:`kabuki_jax.fit_views`. Without the identity prior, with it, and with it plus the
profile's drawn outline (the true face's silhouette in the profile, from brow to chin: what a
printmaker draws as the profile line; the prior fits an outline, issue 9 §3). Also what the
19 points could give at best (:func:`oracle`: the head fitted to their true 3D positions), and
the time of a two-view fit against two single fits (compiled, interleaved medians).

Run: ``python benchmarks/bench_multiview.py [--faces 4]``; the section
``## Several views of one face`` of ``benchmarks/RESULTS_fidelity.md`` is replaced (it is kept
last in the file, after the fidelity benchmark's notes, which that benchmark preserves).
"""

from __future__ import annotations

import argparse
import datetime as dt
import pathlib
import platform
import sys
import time

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_fidelity import (
    NAMES19,
    SCALE,
    ict_identity_faces,
    mh_target_faces,
    observe,
    score,
    similarity,
)
from scipy.interpolate import RBFInterpolator

import kabuki_jax as kj
from kabuki_jax import demo
from kabuki_jax.camera import Pose, project
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints
from kabuki_jax.shape import LANDMARK_STD

ROOT = pathlib.Path(__file__).resolve().parent.parent
HEADER = "## Several views of one face (issue 9 §5)"
NOTES = "Notes (multi-view):"
VIEWS = {"front": 0.0, "profile": 90.0}


PRIORS = ("no", "yes", "yes + profile outline")


def points_at(gt, gt_head, yaw, rng):
    y, mask = observe(gt, gt_head, yaw, rng)
    names = tuple(n for n, m in zip(NAMES19, mask, strict=True) if m)
    return FeaturePoints(names, y[mask], view="front" if yaw < 20 else "left")


def profile_line(gt, gt_head, pose, step=8.0):
    """The true face's silhouette under ``pose`` as a drawn line: per band of image rows from
    the brow (4.1) to the chin (2.1), the skin vertex that stands out furthest toward the face."""
    q = np.asarray(project(pose, gt))
    ends = q[[gt_head.fdp[n] for n in ("4.1", "2.1", "9.3", "10.1")]]
    facing = np.sign(ends[2, 0] - ends[3, 0])
    skin = gt_head.parts["skin"]
    line = []
    for row in np.arange(ends[0, 1], ends[1, 1], step):
        band = skin & (q[:, 1] >= row) & (q[:, 1] < row + step)
        if band.any():
            line.append(q[band][np.argmax(facing * q[band, 0])])
    return np.asarray(line)


def observed_pose(yaw):
    """The camera of ``bench_fidelity.observe`` at ``yaw``."""
    return Pose.from_yaw_pitch_roll(yaw, 0.0, 0.0, t=(400.0, 400.0), scale=SCALE)


def with_outline(points, outline):
    return FeaturePoints(points.names, points.xy, view=points.view, outline=outline)


# The benchmark's head, named: it is scored through the MakeHuman head's vertices (and the demo
# actor is made of its shape targets), whichever head is the library's default.
HEAD = load_head("makehuman")


def fits(points, prior):
    """3D fits of the single views and of all views together (MakeHuman head)."""
    identity = None if prior == "no" else kj.IdentitySettings()
    out = {}
    for name, p in points.items():
        out[name] = kj.fit_drawing(None, p, head=HEAD, texture=None, identity=identity).vertices
    both = kj.fit_views(None, list(points.values()), head=HEAD, texture=None, identity=identity)
    out["front + profile"] = both.vertices
    worst = max(max(e.values()) for e in both.view_errors_px())
    return out, worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--faces", type=int, default=4)
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "benchmarks" / "RESULTS_fidelity.md")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    mh, ict = load_head("makehuman"), load_head("ict")
    sets = {
        "mh-targets": (mh, mh_target_faces(mh, args.faces, rng)),
        "ict-ids": (ict, ict_identity_faces(ict, args.faces, rng)),
    }
    table: dict[tuple[str, str, str], list[float]] = {}
    worst_px = []
    shared = {}  # ground truth → how many points each face's two views both see
    t0 = time.perf_counter()
    for set_name, (gt_head, faces) in sets.items():
        for gt in faces:
            points = {v: points_at(gt, gt_head, yaw, rng) for v, yaw in VIEWS.items()}
            shared.setdefault(set_name, []).append(seen_twice(points))
            shown = set(points["front"].names) | set(points["profile"].names)
            for method, verts in oracle(gt, gt_head, shown).items():
                table.setdefault((set_name, "oracle", method), []).append(
                    score(verts, HEAD, gt, gt_head)
                )
            line = profile_line(gt, gt_head, observed_pose(VIEWS["profile"]))
            for prior in PRIORS:
                if prior == PRIORS[2]:
                    points = {**points, "profile": with_outline(points["profile"], line)}
                out, worst = fits(points, prior)
                worst_px.append(worst)
                for method, verts in out.items():
                    key = (set_name, prior, method)
                    table.setdefault(key, []).append(score(verts, mh, gt, gt_head))
        print(f"{set_name} done ({time.perf_counter() - t0:.0f} s)", flush=True)

    truth = demo.demo_face().astype(np.float64)
    drawings = {v: demo.draw_kabuki(v) for v in VIEWS}
    demo_points = {v: d.points for v, d in drawings.items()}
    shared["demo actor"] = [seen_twice(demo_points)]
    line = profile_line(truth, mh, drawings["profile"].pose)  # the drawing's own camera
    for prior in PRIORS:
        if prior == PRIORS[2]:
            demo_points = {**demo_points, "profile": with_outline(demo_points["profile"], line)}
        out, worst = fits(demo_points, prior)
        worst_px.append(worst)
        for method, verts in out.items():
            table[("demo actor", prior, method)] = [score(verts, mh, truth, mh)]
    table[("demo actor", "no", "rigid")] = [score(mh.vertices.astype(np.float64), mh, truth, mh)]

    # Time: one two-view fit against the two single fits it replaces (compiled; interleaved
    # repeats and medians, the machine being shared).
    pts = [d.points for d in drawings.values()]
    runs = {
        "two fit_drawing": lambda: [kj.fit_drawing(None, p, head=HEAD, texture=None) for p in pts],
        "fit_views (2 views)": lambda: kj.fit_views(None, pts, head=HEAD, texture=None),
    }
    samples = {k: [] for k in runs}
    for fn in runs.values():
        fn()
    for _ in range(5):
        for label, fn in runs.items():
            t = time.perf_counter()
            fn()
            samples[label].append(time.perf_counter() - t)
    times = {k: float(np.median(v)) for k, v in samples.items()}

    report = render(table, max(worst_px), times, args.faces, shared)
    print(report)
    old = args.out.read_text() if args.out.is_file() else ""
    keep = old[: old.index(HEADER)].rstrip() if HEADER in old else old.rstrip()
    # Hand-written notes at the end of this section survive a re-run.
    notes = old[old.index(NOTES) :] if NOTES in old else ""
    args.out.write_text(keep + "\n\n" + report + ("\n" + notes if notes else ""))


ORACLES = ("RBF", "prior + RBF", "RBF, shown points", "prior + RBF, shown points")


def oracle(gt, gt_head, shown):
    """The MakeHuman head fitted to the 19 points' *true 3D positions* (after a similarity
    into the head's frame), all of them or those either view shows: a thin-plate RBF of the
    displacements, or first the identity modes by ridge at the default landmark spread. What
    any fit of these points could reach at best with this head: ``{method: (V, 3)}``."""
    v0 = HEAD.vertices.astype(np.float64)
    idx = np.array([HEAD.fdp[n] for n in NAMES19])
    true = gt[[gt_head.fdp[n] for n in NAMES19]]
    target = similarity(true, v0[idx])(true)
    basis = HEAD.identity
    modes = basis.modes.astype(np.float64) * basis.std[:, None, None]
    out = {}
    for label, sel in (("", np.ones(19, bool)), (", shown points", np.isin(NAMES19, list(shown)))):
        i, t = idx[sel], target[sel]
        a = modes[:, i].reshape(len(basis.std), -1).T
        z = np.linalg.solve(
            a.T @ a + LANDMARK_STD**2 * np.eye(a.shape[1]), a.T @ (t - v0[i]).ravel()
        )
        for name, start in (("RBF", v0), ("prior + RBF", v0 + np.einsum("k,kvd->vd", z, modes))):
            d = RBFInterpolator(start[i], t - start[i], kernel="thin_plate_spline")(start)
            out[name + label] = start + d
    return out


def seen_twice(points):
    """How many named points both views give."""
    return len(set(points["front"].names) & set(points["profile"].names))


def render(table, worst_px, times, n_faces, shared):
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        HEADER,
        "",
        f"Run {when} on {platform.machine()}, JAX {jax.__version__}, float64, on a shared "
        "2-core machine (timings are ratios of runs side by side). Produced by "
        "`benchmarks/bench_multiview.py`; the method is in its docstring.",
        "",
        f"MakeHuman head; {n_faces} faces per synthetic set, 19 points, 0.5 px noise, front "
        "(yaw 0°) and profile (yaw 90°); the demo actor from its own drawings (61 and 30 "
        "points, no noise). Error: mean distance (mm) from the true face to the fitted "
        "surface after similarity alignment on the 19 points; the last column is front + "
        "profile against the better single view (target ≤ 0.9×).",
        "",
        "| ground truth | prior | front only | profile only | front + profile | vs better view |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for set_name in ("mh-targets", "ict-ids", "demo actor"):
        for prior in PRIORS:
            row = {m: np.mean(table[(set_name, prior, m)]) for m in ("front", "profile")}
            row["both"] = np.mean(table[(set_name, prior, "front + profile")])
            ratio = row["both"] / min(row["front"], row["profile"])
            lines.append(
                f"| {set_name} | {prior} | {row['front']:.2f} mm | "
                f"{row['profile']:.2f} mm | {row['both']:.2f} mm | {ratio:.2f}× |"
            )
    lines += [
        "",
        "At best, with these points (`oracle`): the MakeHuman head fitted to the 19 points' "
        "true 3D positions, or to those of the points either view shows.",
        "",
        "| ground truth | " + " | ".join(ORACLES) + " | 0.9 × the better view (with the prior) |",
        "| --- | " + " | ".join("---" for _ in ORACLES) + " | --- |",
    ]
    for set_name in ("mh-targets", "ict-ids"):
        best = min(np.mean(table[(set_name, "yes", m)]) for m in ("front", "profile"))
        cells = [f"{np.mean(table[(set_name, 'oracle', m)]):.2f} mm" for m in ORACLES]
        lines.append(f"| {set_name} | " + " | ".join(cells) + f" | {0.9 * best:.2f} mm |")
    rigid = table[("demo actor", "no", "rigid")][0]
    counts = ", ".join(
        f"{k} {min(v)}–{max(v)}" if min(v) < max(v) else f"{k} {v[0]}" for k, v in shared.items()
    )
    t2, tv = times["two fit_drawing"], times["fit_views (2 views)"]
    lines += [
        "",
        f"Demo actor, rigid generic head: {rigid:.2f} mm. Worst reprojection error of a given "
        f"point in any view after the multi-view fit: {worst_px:.2e} px. Points seen in both "
        f"views: {counts}. With fewer than 12 the bundle adjustment does not run, and a point "
        "seen twice keeps the two registrations' disagreement; with enough of them "
        "noise-free views are met to 1e-9 px in float64 (`tests/test_multiview.py`).",
        "",
        f"Time, geometry only (demo drawings, compiled): two single fits {t2:.2f} s, one "
        f"two-view fit {tv:.2f} s ({tv / t2:.2f}×).",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
