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
# # Kumadori make-up mapping
#
# A Kumadori pattern is drawn on paper, or printed from a made-up face onto paper or silk
# (the *oshiguma*). Feature points marked on the sheet — the eyes, the mouth, the nose and
# points around the pattern (hairline 11.x, chin and jaw 2.x, cheeks 5.x, ears 10.x) — are
# matched with the head's own feature points, and a multilevel RBF network maps the face's
# parameter coordinates onto the sheet (Xu, Akama & Tanaka, §4). This notebook draws a
# sujiguma sheet, compares the multilevel network with a single ridge level (the paper's
# figure 11), bakes the make-up into the head's texture, and maps an oshiguma print through
# the cylindrical parameterisation (figure 15).

# %%
import os
import pathlib

import matplotlib

matplotlib.use("Agg")
import cv2
import matplotlib.pyplot as plt
import numpy as np

from kabuki_jax import texture
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints
from kabuki_jax.render import render, view_camera

FIG_DIR = os.environ.get("KABUKI_FIG_DIR")


def save(fig, name):
    if FIG_DIR:
        pathlib.Path(FIG_DIR).mkdir(parents=True, exist_ok=True)
        fig.savefig(pathlib.Path(FIG_DIR) / f"{name}.png", dpi=110, bbox_inches="tight")


# The demo's make-up is designed on the MakeHuman head (the demo actor's), so it is mapped
# onto that head here. (Mapped onto the ICT head, the oshiguma's cylindrical texel
# error below is 0.53× the frontal one, against under 0.5× here.)
head = load_head("makehuman")
verts = head.vertices  # float32, kept so by the whole pipeline
region = head.regions["face_part"]
TEX = 512
NAMES = (
    "11.1", "11.2", "11.3", "4.1", "4.2", "4.5", "4.6", "3.7", "3.8", "3.11", "3.12",
    "9.3", "9.15", "9.1", "9.2", "8.1", "8.2", "8.3", "8.4", "5.1", "5.2", "5.3", "5.4",
    "2.1", "2.11", "2.12", "2.13", "2.14", "10.7", "10.8", "10.9", "10.10",
)  # fmt: skip
ids = np.array([head.fdp[n] for n in NAMES])
print(f"feature points = {len(NAMES)}, face-part vertices = {int(region.sum())}")

# %% [markdown]
# ## A sujiguma sheet
# The sheet is laid out roughly as a front view of the face, but drawn by hand: a gentle
# non-linear distortion separates it from the exact projection, which is what makes the
# mapping a real interpolation problem. The strokes are placed relative to the feature points
# (brows sweeping up to the hairline, lines from the eye corners over the cheeks, the mouth
# corners pulled down towards the jaw).

# %%
W, H = 420, 480


def sheet_of(p):
    """Where the artist put a model point (x, y) on the sheet: a front view, hand-warped."""
    x, y = p[:, 0], p[:, 1]
    s = 2400.0
    return np.stack(
        [W / 2 + s * x + 9.0 * np.sin(40.0 * y), 200.0 - s * y + 4000.0 * x * x], axis=1
    )


xy = sheet_of(verts[ids].astype(np.float64))
pts = dict(zip(NAMES, xy, strict=True))
points = FeaturePoints(NAMES, xy, view="front")

RED, CRIMSON = (205, 30, 40), (170, 10, 30)


def stroke(img, ctrl, width, colour=RED, n=40):
    """A brush stroke: a quadratic Bézier through three control points, tapering at both ends."""
    a, b, c = (np.asarray(p, float) for p in ctrl)
    t = np.linspace(0.0, 1.0, n)[:, None]
    curve = (1 - t) ** 2 * a + 2 * (1 - t) * t * b + t**2 * c
    for i in range(n - 1):
        w = max(1, round(width * np.sin(np.pi * (i + 0.5) / (n - 1)) ** 0.6))
        p0, p1 = (tuple(np.rint(q).astype(int)) for q in curve[i : i + 2])
        cv2.line(img, p0, p1, colour, w, cv2.LINE_AA)


def lerp(p, q, t):
    return (1 - t) * np.asarray(p) + t * np.asarray(q)


sheet = np.full((H, W, 3), 255, np.uint8)
for side, (brow, eye, hair, cheek, bone, mouth, jaw) in {
    "left": ("4.5", "3.7", "11.3", "5.1", "5.3", "8.3", "2.13"),
    "right": ("4.6", "3.12", "11.2", "5.2", "5.4", "8.4", "2.14"),
}.items():
    up = np.array([0.0, -1.0])
    # Brows: from the inner end up and out past the hairline corner.
    inner = pts["4.1" if side == "left" else "4.2"]
    stroke(sheet, (inner + 8 * up, lerp(pts[brow], pts[hair], 0.4), pts[hair] + 18 * up), 13)
    # The eye line: from the outer corner out and up over the temple.
    stroke(sheet, (pts[eye], lerp(pts[eye], pts[hair], 0.3) + (pts[eye] - pts["9.3"]) * 0.35,
                   lerp(pts[brow], pts[hair], 0.8)), 9)  # fmt: skip
    # Cheek lines: from under the eye sweeping down and back over the cheek bone.
    stroke(sheet, (lerp(pts[eye], pts[bone], 0.5), pts[bone] + (pts[bone] - pts["9.3"]) * 0.3,
                   lerp(pts[cheek], pts[jaw], 0.5)), 11, CRIMSON)  # fmt: skip
    # The mouth corners drawn down towards the jaw.
    stroke(sheet, (pts[mouth], lerp(pts[mouth], pts[jaw], 0.5) + 8, pts[jaw]), 8)
# The centre line of the forehead.
stroke(sheet, (pts["11.1"] + (0, 6), lerp(pts["11.1"], pts["9.3"], 0.25),
               lerp(pts["4.1"], pts["4.2"], 0.5)), 6)  # fmt: skip

fig, ax = plt.subplots(figsize=(4.5, 5))
ax.imshow(sheet)
ax.scatter(xy[:, 0], xy[:, 1], s=10, c="k")
for name, (x, y) in pts.items():
    ax.annotate(name, (x, y), fontsize=6, xytext=(2, -3), textcoords="offset points")
ax.set_title("sujiguma sheet and its feature points")
ax.axis("off")
save(fig, "kumadori_sheet")

# %% [markdown]
# ## Multilevel versus single level (figure 11)
# Both networks use the frontal parameter coordinates (x, y) of the head. The single ridge
# level, with λ chosen by GCV, is smooth but misses the feature points; the multilevel network
# adds narrower levels until the points are met to working precision.

# %%
multi = texture.map_kumadori(verts, head.fdp, points)
single = texture.map_kumadori(verts, head.fdp, points, max_levels=1)
err_multi = np.asarray(multi.fdp_error)
err_single = np.asarray(single.fdp_error)
print(f"kumadori_levels_multilevel = {int(multi.rbf.n_levels)}")
print(f"kumadori_max_fdp_error_px_multilevel = {err_multi.max():.3g}")
print(f"kumadori_max_fdp_error_px_single = {err_single.max():.3g}")
between = np.asarray(multi.uv_makeup)[region] - np.asarray(single.uv_makeup)[region]
print(f"kumadori_multi_vs_single_mean_px = {np.linalg.norm(between, axis=1).mean():.3g}")

# %%
lo, hi = verts[region, :2].min(0), verts[region, :2].max(0)
gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 15), np.linspace(lo[1], hi[1], 17))
grid = np.stack([gx, gy], axis=-1).astype(np.float32)

fig, axes = plt.subplots(1, 3, figsize=(13, 4.6))
for ax, km, title in ((axes[0], single, "single level"), (axes[1], multi, "multilevel")):
    warped = np.asarray(km.rbf(grid.reshape(-1, 2))).reshape(grid.shape)
    ax.imshow(sheet, alpha=0.55)
    for k in range(grid.shape[0]):
        ax.plot(warped[k, :, 0], warped[k, :, 1], lw=0.6, c="tab:blue")
    for k in range(grid.shape[1]):
        ax.plot(warped[:, k, 0], warped[:, k, 1], lw=0.6, c="tab:blue")
    fitted = np.asarray(km.fitted)
    ax.scatter(xy[:, 0], xy[:, 1], s=14, facecolors="none", edgecolors="k", label="given")
    ax.scatter(fitted[:, 0], fitted[:, 1], s=6, c="tab:orange", label="mapped")
    ax.set_title(f"{title}: max error {np.asarray(km.fdp_error).max():.2g} px")
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.axis("off")
axes[0].legend(loc="lower right", fontsize=7)
order = np.arange(len(NAMES))
axes[2].bar(order - 0.2, err_single, 0.4, label="single level")
axes[2].bar(order + 0.2, np.maximum(err_multi, 1e-7), 0.4, label="multilevel")
axes[2].set_yscale("log")
axes[2].set_xticks(order, NAMES, rotation=90, fontsize=6)
axes[2].set_ylabel("error at the feature point (px)")
axes[2].legend(fontsize=7)
fig.suptitle("The face's frontal grid mapped onto the sheet")
save(fig, "kumadori_multilevel_vs_single")

# %% [markdown]
# ## Baked and rendered
# Every texel's surface point goes through the parameterisation and the network to a sheet
# pixel; white paper is transparent, so the make-up lies over an oshiroi-white base.

# %%
tex_multi = texture.bake_kumadori(verts, head.faces, head.uvs, multi, sheet, size=TEX)
tex_single = texture.bake_kumadori(verts, head.faces, head.uvs, single, sheet, size=TEX)
lo3, hi3 = verts.min(0), verts.max(0)
centre, extent = 0.5 * (lo3 + hi3), float((hi3 - lo3).max())


def show_head(tex, view, size=300):
    cam = view_camera(view, center=centre, extent=extent, size=(size, size))
    return render(verts, head.faces, cam, uvs=head.uvs, texture=tex, ambient=0.45)


fig, axes = plt.subplots(1, 5, figsize=(16, 3.6))
axes[0].imshow(tex_multi)
axes[0].set_title("texture (multilevel)")
for ax, (tex, view, title) in zip(
    axes[1:],
    [
        (tex_single, "front", "single level"),
        (tex_multi, "front", "multilevel"),
        (tex_multi, "three_quarter", "multilevel, 45°"),
        (tex_multi, "side", "multilevel, profile"),
    ],
    strict=True,
):
    ax.imshow(show_head(tex, view))
    ax.set_title(title)
for ax in axes:
    ax.axis("off")
save(fig, "kumadori_on_head")

# %% [markdown]
# ## An oshiguma print: the cylindrical parameterisation (figure 15)
# A print pressed from the face is the face unrolled from a cylinder. Here the made-up face
# above is unrolled round the cylinder that best fits the face part (axis vertical): each
# face-part triangle is drawn at its cylindrical coordinates (R θ, y). Mapping the print back
# with the cylindrical parameterisation reproduces the make-up; the frontal one, which assumes
# a front view, squeezes the sides of the face.

# %%
cyl = texture.cylindrical_parameterisation(verts[region])
print(f"cylinder_radius_m = {float(cyl.radius):.4f}")
flat = np.asarray(cyl(verts)).astype(np.float64)
flat3 = np.concatenate([flat, np.zeros((len(verts), 1))], axis=1)
face_tris = head.faces[np.all(region[head.faces], axis=1)]
PW, PH = 460, 440
print_cam = view_camera("front", center=(0.0, float(np.mean(flat[region, 1])), 0.0),
                        extent=(0.22, 0.2, 0.01), size=(PW, PH))  # fmt: skip
oshiguma = render(flat3, face_tris, print_cam, uvs=head.uvs, texture=tex_multi, ambient=1.0,
                  background=(1.0, 1.0, 1.0))  # fmt: skip
# The oshiroi base prints as near-white, below the transparency threshold of the baking.
print_points = FeaturePoints(NAMES, print_cam.project(flat3[ids])[0])

by_cyl = texture.map_kumadori(verts, head.fdp, print_points, parameterisation="cylindrical")
by_front = texture.map_kumadori(verts, head.fdp, print_points, parameterisation="frontal")
tex_cyl = texture.bake_kumadori(verts, head.faces, head.uvs, by_cyl, oshiguma, size=TEX)
tex_front = texture.bake_kumadori(verts, head.faces, head.uvs, by_front, oshiguma, size=TEX)

surface = texture.texel_surface(head.faces, head.uvs, TEX)
inside = surface.interpolate(region.astype(np.float64), head.faces) > 1 - 1e-9
sel = surface.flat[inside]


def texel_error(tex):
    a = tex.reshape(-1, 3)[sel].astype(float)
    b = tex_multi.reshape(-1, 3)[sel].astype(float)
    return np.abs(a - b).mean()


print(f"oshiguma_max_fdp_error_px_cylindrical = {np.asarray(by_cyl.fdp_error).max():.3g}")
print(f"oshiguma_texel_error_cylindrical = {texel_error(tex_cyl):.3g}")
print(f"oshiguma_texel_error_frontal = {texel_error(tex_front):.3g}")

# %%
fig, axes = plt.subplots(1, 4, figsize=(15, 3.9))
axes[0].imshow(oshiguma)
pp = np.asarray(print_points.xy)
axes[0].scatter(pp[:, 0], pp[:, 1], s=6, c="k")
axes[0].set_title("oshiguma print (unrolled face)")
for ax, (tex, title) in zip(
    axes[1:],
    [(tex_multi, "the made-up face"), (tex_cyl, "print mapped: cylindrical"),
     (tex_front, "print mapped: frontal")],
    strict=True,
):  # fmt: skip
    ax.imshow(show_head(tex, "three_quarter"))
    ax.set_title(title)
for ax in axes:
    ax.axis("off")
save(fig, "kumadori_oshiguma")
