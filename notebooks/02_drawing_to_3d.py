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
# # From a drawing to a 3D face
#
# The paper's system end to end (Xu, Akama & Tanaka, §3–4), stage by stage:
#
# 1. **input** — a Kabuki drawing and its MPEG-4 feature points;
# 2. **registration** — the generic head is rotated, translated and scaled so that its feature
#    points project as close as a rigid head can to the drawing's;
# 3. **deformation** — the multilevel RBF network moves the registered head so that its
#    feature points land *exactly* on the drawing's (§3.2), level by level;
# 4. **texture** — the drawing is projected onto the deformed head and baked into its UV map;
# 5. **result** — the textured head from three views.
#
# It runs first on the project's own demo drawing, whose true pose is known, and then on a real
# print: Tōshūsai Sharaku's *Ōtani Oniji III as Yakko Edobei* (1794, Met 37358), with hand-placed
# points (skipped when the print is not available). Figures go to `$KABUKI_FIG_DIR` (default: a
# temporary directory).

# %%
import os
import pathlib
import tempfile
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import kabuki_jax
from kabuki_jax import demo
from kabuki_jax.camera import project
from kabuki_jax.export import preview
from kabuki_jax.io import read_image, read_points
from kabuki_jax.render import camera_from_pose, rasterize, render

FIG_DIR = pathlib.Path(os.environ.get("KABUKI_FIG_DIR") or tempfile.mkdtemp(prefix="fit_figs_"))
FIG_DIR.mkdir(parents=True, exist_ok=True)
TEXTURE_SIZE = 512
PREVIEW_SIZE = 384
T_START = time.perf_counter()


def save(fig, name):
    path = FIG_DIR / f"fit_{name}.png"
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.show()
    plt.close(fig)
    print(f"saved {path}")


def key(name, value):
    """One result line in a fixed ``key = value`` format."""
    text = str(value) if isinstance(value, int | str) else f"{value:.3g}"
    print(f"{name} = {text}")


def in_drawing_camera(fit, vertices, *, textured=False):
    """Render ``vertices`` in the drawing's own camera (the fitted pose); image and coverage."""
    h, w = fit.image.shape[:2]
    cam = camera_from_pose(fit.pose, (w, h))
    kw = dict(uvs=fit.head.uvs, texture=fit.texture) if textured else {}
    image = render(vertices, fit.head.faces, cam, ambient=0.45, **kw)
    return image, rasterize(vertices, fit.head.faces, cam).tri_id >= 0


def rigid_projection(fit):
    """The registered (undeformed) head's feature points in the drawing."""
    return np.asarray(project(fit.pose, fit.head.vertices[fit.vertex_index]))


def show_points(ax, image, fit, *, fitted=True):
    ax.imshow(image)
    xy = fit.image_points
    ax.scatter(xy[:, 0], xy[:, 1], s=14, c="limegreen", edgecolors="k", lw=0.4, label="given")
    if fitted:
        q = rigid_projection(fit)
        ax.scatter(q[:, 0], q[:, 1], s=24, c="red", marker="+", lw=1.0, label="registered")
    ax.set_axis_off()


def registration_figure(fit, name):
    rigid, covered = in_drawing_camera(fit, np.asarray(fit.head.vertices, np.float64))
    overlay = fit.image.copy()
    overlay[covered] = (0.45 * fit.image + 0.55 * rigid).astype(np.uint8)[covered]
    errors = np.asarray(fit.registration.errors)[: len(fit.names)]
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw=dict(width_ratios=[1, 1.6]))
    show_points(a, overlay, fit)
    a.legend(loc="lower left", fontsize=8)
    a.set_title("generic head, registered")
    b.bar(range(len(errors)), errors, color="tab:red")
    b.axhline(float(fit.registration.rms), color="k", lw=0.8, ls="--", label="RMS")
    b.set_xticks(range(len(errors)), fit.names, rotation=90, fontsize=7)
    b.set_ylabel("reprojection error (px)")
    b.set_title("registration error per feature point")
    b.legend()
    save(fig, f"{name}_registration")
    return errors


def three_views(fit, name, title):
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    for ax, view in zip(axes, ("front", "three_quarter", "side"), strict=True):
        ax.imshow(preview(fit, view, PREVIEW_SIZE))
        ax.set_title(view.replace("_", "-"))
        ax.set_axis_off()
    fig.suptitle(title)
    save(fig, f"{name}_views")


# %% [markdown]
# ## 1. Input: the demo drawing and its points
#
# `demo.draw_kabuki` draws the demo actor — the MakeHuman head with a strong, individual face
# made of its shape targets — as an actor print, with the exact feature points it shows and
# the true pose. The actor is fitted with the MakeHuman head (`head=`), whose vertices its
# true face shares, so that the 3D error below is a vertex-to-vertex distance whichever head
# is the package's default (`kabuki_jax.DEFAULT_HEAD`, which fits the Sharaku print at the
# end).

# %%
MAKEHUMAN = kabuki_jax.load_head("makehuman")
drawing = demo.draw_kabuki("front", size=(360, 480))
true_ypr = np.asarray(drawing.pose.yaw_pitch_roll_deg())
print(f"{len(drawing.points.names)} feature points, view hint {drawing.points.view!r}")
print("true yaw, pitch, roll (deg):", np.round(true_ypr, 2))

fig, ax = plt.subplots(figsize=(5, 6.5))
ax.imshow(drawing.image)
xy = np.asarray(drawing.points.xy)
ax.scatter(xy[:, 0], xy[:, 1], s=10, c="limegreen", edgecolors="k", lw=0.4)
for n, (x, y) in zip(drawing.points.names, xy, strict=True):
    ax.annotate(n, (x, y), xytext=(2, -2), textcoords="offset points", fontsize=5)
ax.set_axis_off()
ax.set_title("demo drawing with its feature points")
save(fig, "demo_input")

# %% [markdown]
# ## 2–4. Fit: registration, deformation, texture
#
# One call runs the whole system. The registration uses a Huber loss: the drawn face is not the
# generic head, and its most individual features (here a wide mouth, a long nose) would
# otherwise tilt the pose. `identity=None` runs the paper's pipeline alone; by default the
# identity prior runs between registration and deformation (section "Beyond the paper").

# %%
t0 = time.perf_counter()
fit = kabuki_jax.fit_drawing(
    drawing.image,
    drawing.points,
    texture=kabuki_jax.TextureSettings(size=TEXTURE_SIZE),
    head=MAKEHUMAN,
    identity=None,
)
print(
    f"fit in {time.perf_counter() - t0:.1f} s; stages:",
    {k: round(v, 2) for k, v in fit.timings.items()},
)
ypr = np.asarray(fit.pose.yaw_pitch_roll_deg())
print("fitted yaw, pitch, roll (deg):", np.round(ypr, 2))

# %% [markdown]
# ### Registration
#
# The rigid head over the drawing, and how far each of its feature points lands from the
# drawing's: what is left is the individual face, which the deformation has to supply.

# %%
demo_reg_errors = registration_figure(fit, "demo")

# %% [markdown]
# ### Deformation
#
# The multilevel network fits the displacements level by level, each level with a narrower
# kernel fitting what the previous ones left (§3.2). The residual sum falls level by level
# until the points are met; the single-level network (one kernel width, the paper's
# comparison) is smooth but leaves the points off.

# %%
rbf = fit.deformation.rbf
n_levels = int(rbf.n_levels)
residuals = np.asarray(rbf.residual_sum)[:n_levels]
fit_errors = np.array([fit.point_errors_px()[n] for n in fit.names])

single = kabuki_jax.fit_drawing(
    drawing.image,
    drawing.points,
    deformation=kabuki_jax.DeformationSettings(max_levels=1),
    texture=None,
    head=MAKEHUMAN,
    identity=None,
)
single_errors = np.array([single.point_errors_px()[n] for n in single.names])

fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
a.semilogy(range(n_levels), residuals, "o-")
a.set_xlabel("level")
a.set_ylabel("sum of residual displacements (m)")
a.set_title("multilevel RBF: residual after each level")
a.grid(True, which="both", alpha=0.3)
idx = np.arange(len(fit.names))
b.semilogy(idx, demo_reg_errors, "s", label="registered (rigid)")
b.semilogy(idx, np.maximum(single_errors, 1e-8), "^", label="single level")
multi_label = f"multilevel ({n_levels} levels; 0 drawn at 1e-8)"
b.semilogy(idx, np.maximum(fit_errors, 1e-8), "o", label=multi_label)
b.set_xticks(idx, fit.names, rotation=90, fontsize=6)
b.set_ylabel("error at the feature points (px)")
b.set_title("before and after the deformation")
b.legend(fontsize=8)
save(fig, "demo_deformation")

fig, axes = plt.subplots(1, 3, figsize=(12, 5))
panels = (
    (in_drawing_camera(fit, np.asarray(fit.head.vertices, np.float64))[0], "generic head"),
    (in_drawing_camera(single, single.vertices)[0], "single level"),
    (in_drawing_camera(fit, fit.vertices)[0], "multilevel"),
)
for ax, (image, title) in zip(axes, panels, strict=True):
    ax.imshow(image)
    ax.scatter(fit.image_points[:, 0], fit.image_points[:, 1], s=5, c="limegreen")
    ax.set_title(title)
    ax.set_axis_off()
save(fig, "demo_heads")

# %% [markdown]
# ### Texture
#
# The drawing, projected onto the deformed head in its own camera, baked into the head's UV
# layout; what the drawing does not see is filled from the mirrored side.

# %%
textured, _ = in_drawing_camera(fit, fit.vertices, textured=True)
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5.5))
a.imshow(fit.texture)
a.set_title(f"texture ({TEXTURE_SIZE}²)")
a.set_axis_off()
b.imshow(textured)
b.set_title("textured head in the drawing's camera")
b.set_axis_off()
save(fig, "demo_texture")

# %% [markdown]
# ### Result

# %%
three_views(fit, "demo", "demo drawing → 3D face")
key("demo_max_point_error_px", float(fit_errors.max()))
key("demo_single_level_max_point_error_px", float(single_errors.max()))
key("demo_registration_rms_px", float(fit.registration.rms))
key("demo_levels", n_levels)
key("demo_yaw_error_deg", float(abs(ypr[0] - true_ypr[0])))

# %% [markdown]
# ## Beyond the paper: a prior, symmetry stereo and several views (issue 9)
#
# The deformation meets every point exactly, but between the points and in depth the head is
# still the generic one. The demo actor's true 3D face is known (`demo.demo_face()`: the generic
# head morphed by its shape targets), so each addition can be scored in 3D: the mean distance
# of the face's vertices to the truth after a similarity alignment on the 19 iBUG feature
# points (the protocol), in mm.

# %%
from kabuki_jax.face import IBUG68_TO_MPEG4

TRUTH = demo.demo_face().astype(np.float64)
HEAD = fit.head
ALIGN = [HEAD.fdp[n] for n in IBUG68_TO_MPEG4.values()]
FACE = HEAD.regions["face_part"]


def error_3d_mm(vertices):
    """Mean face-vertex distance (mm) to the truth after similarity alignment on 19 FDPs."""
    src, dst = np.asarray(vertices, np.float64)[ALIGN], TRUTH[ALIGN]
    ms, md = src.mean(0), dst.mean(0)
    u, sv, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    k = np.trace(np.diag(sv) @ d) / np.sum((src - ms) ** 2)
    aligned = k * (np.asarray(vertices, np.float64) - ms) @ (u @ d @ vt).T + md
    return 1e3 * float(np.linalg.norm(aligned[FACE] - TRUTH[FACE], axis=1).mean())


errors_3d = {"rigid head": error_3d_mm(HEAD.vertices), "front, MRBF": error_3d_mm(fit.vertices)}

# %% [markdown]
# ### The identity prior
#
# Pose and identity coefficients of the head's statistical model (the ICT Face Model's modes,
# carried onto this head) fitted together by MAP least squares, the point noise chosen by the
# evidence and floored by each point's landmark-definition spread (`landmark_std`, 4.2 mm,
# scaled per point: 3 mm on the nose and mouth, up to 7.6 mm on the brows); the
# multilevel RBF then takes the residual to exactness as before. This is the pipeline's default
# (`identity=kabuki_jax.IdentitySettings()`). This actor is made of the head's own shape
# targets, which the RBF alone recovers almost exactly, so here the prior's modes (from other
# faces' scans) can only cost a little; on faces that are no morph of the head (held-out scans,
# `benchmarks/RESULTS_fidelity.md`) it is what brings the 3D error down.

# %%
prior = kabuki_jax.fit_drawing(drawing.image, drawing.points, texture=None, head=MAKEHUMAN)
errors_3d["front, prior + MRBF"] = error_3d_mm(prior.vertices)
key("prior_max_point_error_px", max(prior.point_errors_px().values()))
key("prior_point_noise_px", float(prior.identity.noise_px))

# %% [markdown]
# ### Symmetry stereo
#
# In a three-quarter view a visible left/right pair carries depth: their 3D displacements must
# mirror each other (four equations, three unknowns). `DeformationSettings(stereo=True)` solves
# all points' displacements under that constraint instead of moving them at constant depth.

# %%
three_q = demo.draw_kabuki("three_quarter", size=(360, 480))
flat = kabuki_jax.fit_drawing(
    three_q.image, three_q.points, texture=None, head=MAKEHUMAN, identity=None
)
stereo = kabuki_jax.fit_drawing(
    three_q.image,
    three_q.points,
    texture=None,
    deformation=kabuki_jax.DeformationSettings(stereo=True),
    head=MAKEHUMAN,
    identity=None,
)
errors_3d["three-quarter, constant depth"] = error_3d_mm(flat.vertices)
errors_3d["three-quarter, stereo"] = error_3d_mm(stereo.vertices)
key("stereo_max_point_error_px", max(stereo.point_errors_px().values()))

# %% [markdown]
# ### Several views of one face
#
# The demo draws its actor from the front and in profile. `kabuki_jax.fit_views` fits both as
# one head: a pose per view, the poses refined together, each point seen in both drawings
# triangulated (the two views' normal equations summed, then a bundle adjustment), one
# multilevel RBF through the 3D targets, and one texture blended from both drawings by view
# angle. (On the command line: `kabuki-jax fit front.png --points front.json --view
# profile.png profile.json --out OUT`.) Here without the prior (`identity=None`), against the
# single views without it, so that the comparison is of the views alone.

# %%
side = demo.draw_kabuki("profile", size=(360, 480))
side_fit = kabuki_jax.fit_drawing(
    side.image, side.points, texture=None, head=MAKEHUMAN, identity=None
)
t0 = time.perf_counter()
both = kabuki_jax.fit_views(
    [drawing.image, side.image],
    [drawing.points, side.points],
    texture=kabuki_jax.TextureSettings(size=TEXTURE_SIZE),
    head=MAKEHUMAN,
    identity=None,
)
print(f"two views fitted in {time.perf_counter() - t0:.1f} s")
for i, v in enumerate(both.views):
    print(f"view {i}: yaw {float(v.pose.yaw_pitch_roll_deg()[0]):.1f}°, {len(v.names)} points")
errors_3d["profile, MRBF"] = error_3d_mm(side_fit.vertices)
errors_3d["front + profile, one head"] = error_3d_mm(both.vertices)
seen_twice = int(np.sum(np.asarray(both.shape.views_seen) == 2))
key("multiview_points_seen_twice", seen_twice)
key("multiview_max_point_error_px", max(max(e.values()) for e in both.view_errors_px()))

fig, ax = plt.subplots(figsize=(8, 3.6))
names = list(errors_3d)
ax.barh(names, [errors_3d[n] for n in names], color="tab:blue")
ax.invert_yaxis()
ax.set_xlabel("3D error against the true face (mm)")
ax.set_title("demo actor: what each addition does in 3D")
save(fig, "demo_3d_errors")
three_views(both, "multiview", "front + profile → one 3D face")
for name, value in errors_3d.items():
    print(f"{name:32s} {value:.3f} mm")
key("err3d_rigid_mm", errors_3d["rigid head"])
key("err3d_front_mm", errors_3d["front, MRBF"])
key("err3d_front_prior_mm", errors_3d["front, prior + MRBF"])
key("err3d_three_quarter_flat_mm", errors_3d["three-quarter, constant depth"])
key("err3d_three_quarter_stereo_mm", errors_3d["three-quarter, stereo"])
key("err3d_profile_mm", errors_3d["profile, MRBF"])
key("err3d_multiview_mm", errors_3d["front + profile, one head"])

# %% [markdown]
# ## A real print: Sharaku, *Ōtani Oniji III as Yakko Edobei*
#
# A three-quarter view of the actor's right side (the view hint `"right"`: yaw < 0), with 28
# hand-placed points. Sharaku's faces are strongly stylised — the ear is drawn far back from
# the eyes, the nose is long — so no rigid pose matches all the points, and the registration
# error is large; the deformation then has to carry it.

# %%
ROOT = pathlib.Path.cwd() if (pathlib.Path.cwd() / "kabuki_jax").is_dir() else pathlib.Path("..")
PRINT = ROOT.parent / "shared" / "data" / "prints" / "sharaku_oniji_met37358.jpg"
POINTS = ROOT / "tests" / "data" / "sharaku_oniji_met37358.points.json"
if PRINT.is_file() and POINTS.is_file():
    sh = kabuki_jax.fit_drawing(
        read_image(PRINT),
        read_points(POINTS),
        texture=kabuki_jax.TextureSettings(size=TEXTURE_SIZE),
    )
    sh_ypr = np.asarray(sh.pose.yaw_pitch_roll_deg())
    fig, ax = plt.subplots(figsize=(5, 7))
    show_points(ax, sh.image, sh)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title("the print, its points and the registered head's")
    save(fig, "sharaku_input")
    registration_figure(sh, "sharaku")
    sh_levels = int(sh.deformation.rbf.n_levels)
    textured, _ = in_drawing_camera(sh, sh.vertices, textured=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 7))
    a.imshow(in_drawing_camera(sh, sh.vertices)[0])
    a.set_title(f"deformed head ({sh_levels} levels)")
    b.imshow(textured)
    b.set_title("textured, in the print's camera")
    for ax in (a, b):
        ax.set_axis_off()
    save(fig, "sharaku_stages")
    three_views(sh, "sharaku", "Sharaku print → 3D face")
    key("sharaku_max_point_error_px", max(sh.point_errors_px().values()))
    key("sharaku_registration_rms_px", float(sh.registration.rms))
    key("sharaku_levels", sh_levels)
    key("sharaku_yaw_deg", float(sh_ypr[0]))
    key("sharaku_pitch_deg", float(sh_ypr[1]))
    key("sharaku_roll_deg", float(sh_ypr[2]))
else:
    key("sharaku", "skipped")

# %%
print(f"total {time.perf_counter() - T_START:.1f} s")
