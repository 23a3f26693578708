# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Many drawings at once
#
# A researcher's collection — every print of one actor, or thousands of annotated faces — is
# fitted as one compiled program: `kabuki_jax.fit_drawings` stacks the drawings' padded,
# masked feature points into chunks and runs the registration and the multilevel RBF
# deformation (paper §3) as one `vmap` per chunk, split over all local devices.
#
# Here the collection is synthetic, so every answer is known: the generic head morphed by
# random identity shape targets, posed at random (yaw ±60°, pitch ±10°, roll ±8°), with the
# feature points that face the camera plus 30 extra face vertices, 10% of the points missing at
# random and 0.5 px of pixel noise. We look at the distributions of the pose error, the
# feature-point error and the 3D error, and at the throughput. Figures go to
# `$KABUKI_FIG_DIR` (default: a temporary directory); `$KABUKI_BATCH_N` sets the collection
# size (default 240).

# %%
import os
import pathlib
import tempfile
import time

import matplotlib

matplotlib.use(os.environ.get("MPLBACKEND", "Agg"))
import matplotlib.pyplot as plt
import numpy as np

import kabuki_jax as kj
from kabuki_jax.collection import synthetic_collection

FIG_DIR = pathlib.Path(os.environ.get("KABUKI_FIG_DIR") or tempfile.mkdtemp(prefix="batch_figs_"))
FIG_DIR.mkdir(parents=True, exist_ok=True)
N = int(os.environ.get("KABUKI_BATCH_N", "240"))
CHUNK = 48
# The faces are the MakeHuman head morphed by its shape targets, and their extra points are
# its vertices, so they are fitted with that head (`head=`, whichever head is the package's
# default), and by the paper's registration and RBF alone (`identity=None`): the RBF
# recovers the head's own morphs almost exactly, where the default identity prior, made for
# faces that are no morph of the head, would only blur them (`kj.fit_drawings`' default).
head = kj.load_head("makehuman")
PAPER = dict(texture=None, chunk=CHUNK, head=head, identity=None)

# %% [markdown]
# ## The collection

# %%
collection = synthetic_collection(N, seed=0, max_yaw=60.0, noise_px=0.5, drop=0.1, extra=30)
n_points = np.array([len(d.points.names) + len(d.points.extra) for d in collection])
print(f"batch_n = {N}")
print(f"points per drawing: {n_points.min()}–{n_points.max()} (median {np.median(n_points):.0f})")

# %% [markdown]
# ## Fitting
#
# The first chunk compiles the program; every later chunk, and every later call with other
# settings *values* (a new `shrink`, `tol` or Huber `delta`), reuses it. The throughput is
# measured on a second, warm pass.

# %%
points = [d.points for d in collection]
t0 = time.perf_counter()
kj.fit_drawings(None, points[:CHUNK], **PAPER)
print(f"first chunk (with compilation): {time.perf_counter() - t0:.1f} s")
t0 = time.perf_counter()
items = kj.fit_drawings(None, points, **PAPER)
elapsed = time.perf_counter() - t0
print(f"throughput_drawings_per_s = {N / elapsed:.1f}")
statuses = {s: sum(it.status == s for it in items) for s in {it.status for it in items}}
print("statuses:", statuses)
print(f"batch_success_fraction = {statuses.get('successful', 0) / N:.3f}")

# %% [markdown]
# ## Errors against the truth
#
# - **pose**: the angle of the rotation between the fitted and the true head, degrees;
# - **feature points**: the largest distance between a given point and the projection of its
#   vertex on the fitted face, pixels (the paper's precise alignment: ≈ 0 up to float32);
# - **3D**: the mean distance between the fitted and the true face (face region), millimetres,
#   after moving the fitted face by the difference of the two poses' depths at the origin (an
#   orthographic drawing says nothing about absolute depth). The generic head, posed by the
#   same registration, is the baseline.

# %%
face = np.asarray(head.regions["face_part"])
pose_err, fdp_err, err3d, err3d_generic = [], [], [], []
for d, it in zip(collection, items, strict=True):
    if not it.ok:
        continue
    fit = it.fit
    r_fit = np.asarray(fit.pose.matrix(), np.float64)
    r_true = np.asarray(d.pose().matrix(), np.float64)
    cos = np.clip((np.trace(r_fit.T @ r_true) - 1) / 2, -1.0, 1.0)
    pose_err.append(np.degrees(np.arccos(cos)))
    fdp_err.append(max(fit.point_errors_px().values()))
    for vertices, out in (
        (fit.vertices, err3d),
        (np.asarray(head.vertices, np.float64), err3d_generic),
    ):
        diff = vertices[face] - d.vertices[face]
        diff -= diff.mean(axis=0) * np.array([0.0, 0.0, 1.0])  # depth is not observed
        out.append(1e3 * np.linalg.norm(diff, axis=1).mean())
pose_err, fdp_err = np.array(pose_err), np.array(fdp_err)
err3d, err3d_generic = np.array(err3d), np.array(err3d_generic)
print(f"pose_error_median_deg = {np.median(pose_err):.3f}")
print(f"pose_error_p95_deg = {np.percentile(pose_err, 95):.3f}")
print(f"fdp_error_max_px = {fdp_err.max():.2e}")
print(f"face_3d_error_median_mm = {np.median(err3d):.3f}")
print(f"generic_3d_error_median_mm = {np.median(err3d_generic):.3f}")
print(f"better_than_generic_fraction = {np.mean(err3d < err3d_generic):.3f}")

# %%
fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
axes[0].hist(pose_err, bins=30, color="tab:blue")
axes[0].set(title="pose error", xlabel="degrees", ylabel="drawings")
axes[1].hist(np.log10(np.maximum(fdp_err, 1e-9)), bins=30, color="tab:green")
axes[1].set(title="feature-point error (max per drawing)", xlabel="log10 pixels")
bins = np.linspace(0, max(err3d.max(), err3d_generic.max()), 30)
axes[2].hist(err3d_generic, bins=bins, alpha=0.6, label="generic head", color="tab:gray")
axes[2].hist(err3d, bins=bins, alpha=0.8, label="fitted face", color="tab:red")
axes[2].set(title="3D error over the face", xlabel="mm")
axes[2].legend()
axes[3].bar(["throughput"], [N / elapsed], color="tab:purple")
axes[3].set(title=f"{N} drawings, chunks of {CHUNK}", ylabel="drawings / s")
fig.tight_layout()
fig.savefig(FIG_DIR / "batch_errors.png", dpi=100)
print("figure:", FIG_DIR / "batch_errors.png")
