"""Refit latency of `kabuki-jax edit` on a drag, beside re-running the full fit.

Run: ``python benchmarks/bench_edit.py [--drags 30]`` — float32, as users run the editor; writes
``benchmarks/RESULTS_edit.md``. Needs the Sharaku print in ../shared (its 28 hand points).

One "drag" moves one of the print's points by a few pixels and asks the session to refit, as
the page does on every pointer move: registration + deformation (no texture), FDP visibility
and projection, then the GLB the 3D view loads. The alternative is what the user would do
without the editor: the full fit with a 1024² texture (``kabuki-jax fit``'s path, without the
file writes). The target (issue 11) is ≤ ~300 ms per update after warm-up.

A second, shorter series drags with the identity prior on and the print's drawn outline (the
editor's outline mode; ``fit --prior``), the slower path a user opts into.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import pathlib
import statistics
import time

import numpy as np

from kabuki_jax.edit import EditSession
from kabuki_jax.edit._fitting import fit_full
from kabuki_jax.io import FeaturePoints, read_image, read_points

ROOT = pathlib.Path(__file__).resolve().parent.parent
PRINT = ROOT.parent / "shared/data/prints/sharaku_oniji_met37358.jpg"
POINTS = ROOT / "tests/data/sharaku_oniji_met37358.points.json"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--drags", type=int, default=30)
    ap.add_argument("--full", type=int, default=3, help="full fits for the comparison")
    ap.add_argument("--prior-drags", type=int, default=8, help="drags with the prior on")
    args = ap.parse_args()
    load_pre = os.getloadavg()  # before this run adds its own load (1–2 on two cores)
    image = read_image(PRINT)
    pts = read_points(POINTS)
    session = EditSession(image)
    t0 = time.perf_counter()
    session.warm_up()
    warm = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    base = pts.as_dict()

    def drag(**extra):
        d = {"points": {k: list(v) for k, v in base["points"].items()}, "view": base["view"]}
        name = list(d["points"])[rng.integers(len(d["points"]))]
        d["points"][name] = [c + float(rng.normal(0, 3)) for c in d["points"][name]]
        return {**d, **extra}

    refit, glb, fit_only = [], [], []
    load0 = os.getloadavg()[0]
    for _ in range(args.drags):
        d = drag()
        t = time.perf_counter()
        r = session.refit(d)
        refit.append(time.perf_counter() - t)
        fit_only.append(r["timing_ms"]["fit"] / 1e3)
        t = time.perf_counter()
        session.glb(r["fit"])
        glb.append(time.perf_counter() - t)
    prior, prior_err = [], []
    if args.prior_drags:
        t0 = time.perf_counter()
        session.warm_up(prior=True)
        warm_prior = time.perf_counter() - t0
        for _ in range(args.prior_drags):
            d = drag(outline=base["outline"], prior=True)
            t = time.perf_counter()
            r = session.refit(d)
            session.glb(r["fit"])
            prior.append(time.perf_counter() - t)
            prior_err.append(float(np.median(r["outline_error_px"])))
    full = []
    fp = FeaturePoints(pts.names, pts.xy, view=pts.view)
    fit_full(image, fp, head=session.head, fix=None)  # compile the texture path once
    for _ in range(args.full):
        t = time.perf_counter()
        fit_full(image, fp, head=session.head, fix=None)
        full.append(time.perf_counter() - t)
    load1 = os.getloadavg()[0]
    med = statistics.median
    p90 = lambda xs: float(np.percentile(xs, 90))
    upd = [a + b for a, b in zip(refit, glb, strict=True)]
    busy = (
        "other jobs were running, so absolute times are pessimistic"
        if load_pre[0] >= 1.0
        else "nothing else of note was running"
    )
    lines = [
        "# `kabuki-jax edit`: refit latency per drag",
        "",
        f"Run {dt.date.today()} with `python benchmarks/bench_edit.py --drags {args.drags}`, "
        f"float32, the Sharaku print (417×624) and its {len(pts.names)} points. The machine "
        "is a shared 2-core box: load average (1, 5, 15 min) "
        + ", ".join(f"{x:.2f}" for x in load_pre)
        + f" just before the run ({busy}), {load0:.1f} → {load1:.1f} during it (this run "
        "included); the ratio is measured side by side in this one run.",
        "",
        "| step | median | p90 |",
        "|---|---:|---:|",
        f"| registration + deformation | {1e3 * med(fit_only):.0f} ms | "
        f"{1e3 * p90(fit_only):.0f} ms |",
        f"| refit request (+ visibility, projection) | {1e3 * med(refit):.0f} ms | "
        f"{1e3 * p90(refit):.0f} ms |",
        f"| GLB for the 3D view | {1e3 * med(glb):.1f} ms | {1e3 * p90(glb):.1f} ms |",
        f"| **update (refit + GLB)** | **{1e3 * med(upd):.0f} ms** | **{1e3 * p90(upd):.0f} ms** |",
        f"| full fit with 1024² texture (the alternative) | {med(full):.2f} s | — |",
    ]
    if prior:
        lines.append(
            f"| update with the identity prior and the drawn outline ({len(base['outline'])} "
            f"vertices) | {1e3 * med(prior):.0f} ms | {1e3 * p90(prior):.0f} ms |"
        )
    lines += [
        "",
        f"Update vs full fit: **{med(full) / med(upd):.1f}×** faster. Target ≤ ~300 ms per "
        f"update: {'met' if med(upd) <= 0.3 else 'missed'} at the median"
        f"{' and p90' if p90(upd) <= 0.3 else ''}. Warm-up (first compile) took {warm:.0f} s; "
        "the editor runs it in the background at start.",
        "",
    ]
    if prior:
        lines += [
            f"With the prior on ({args.prior_drags} drags; its warm-up took {warm_prior:.0f} s): "
            f"the outline lies a median {med(prior_err):.1f} px from the fitted head's "
            "occluding contour. The prior is a separate, slower fit that the user switches "
            "on (the ≤ 300 ms target is for the default path).",
            "",
        ]
    text = "\n".join(lines)
    print(text)
    (ROOT / "benchmarks/RESULTS_edit.md").write_text(text)


if __name__ == "__main__":
    main()
