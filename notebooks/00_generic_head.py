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
# # The generic MPEG-4 head
#
# Every drawing is fitted by deforming one generic head whose MPEG-4 feature points (FDPs)
# are moved onto the points marked in the drawing. This notebook shows that head: its mesh
# and parts, its feature points, its influence regions, its facial animation parameter units
# (FAPU) and a few of its blend shapes.

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from kabuki_jax.face import load_head
from kabuki_jax.render import render, view_camera

head = load_head()
print(f"vertices = {len(head.vertices)}")
print(f"faces = {len(head.faces)}")
print("parts:", {name: int(mask.sum()) for name, mask in head.parts.items()})
print(f"feature points = {len(head.fdp)}")
print(f"blend shapes = {len(head.blend_shapes)}, shape targets = {len(head.shape_targets)}")

# %% [markdown]
# Units are metres, y up, the face looking along +z and the subject's left at +x. The origin
# lies between the ears at eye height. The FAPU are measured on the neutral face; the FAP unit
# proper is each distance / 1024.

# %%
for name, value in head.fapu.items():
    print(f"{name} = {value:g} rad" if name == "AU" else f"{name} = {value:.4f} m")
lo, hi = head.vertices.min(0), head.vertices.max(0)
print("bounding box (m):", np.round(lo, 3), np.round(hi, 3))

# %% [markdown]
# ## Feature points
# Each FDP is one vertex. Left/right pairs are exact mirror images; plane points lie on x = 0.

# %%
centre = 0.5 * (lo + hi)
extent = float((hi - lo).max())
size = (420, 420)
labels = {name: head.vertices[i] for name, i in head.fdp.items() if name[0] in "2389"}
fig, axes = plt.subplots(1, 2, figsize=(10, 5))
for ax, view in zip(axes, ("front", "three_quarter"), strict=True):
    cam = view_camera(view, centre, extent, size=size, margin=0.02)
    ax.imshow(render(head.vertices, head.faces, cam, labels=labels))
    ax.set_title(f"{view}: groups 2, 3, 8, 9")
    ax.axis("off")
fig.tight_layout()

left, right = head.mirror_pairs[0]
print(f"{left} at {np.round(head.fdp_positions([left])[0], 4)}")
print(f"{right} at {np.round(head.fdp_positions([right])[0], 4)}")

# %% [markdown]
# ## Influence regions
# The regions partition the head; `face_part` is where make-up goes.

# %%
palette = plt.get_cmap("tab10")
colours = np.full((len(head.vertices), 3), 0.9)
names = [n for n in head.regions if n != "face_part"]
for k, name in enumerate(names):
    colours[head.regions[name]] = palette(k)[:3]
fig, ax = plt.subplots(figsize=(5, 5))
cam = view_camera("three_quarter", centre, extent, size=size, margin=0.02)
ax.imshow(render(head.vertices, head.faces, cam, vertex_colors=colours))
ax.legend(
    handles=[plt.Rectangle((0, 0), 1, 1, color=palette(k)) for k in range(len(names))],
    labels=names,
    loc="lower left",
    fontsize=7,
)
ax.axis("off")
print({name: int(mask.sum()) for name, mask in head.regions.items()})

# %% [markdown]
# ## Blend shapes
# The 52 ARKit-named blend shapes are vertex deltas; `morph` adds weighted deltas to the
# neutral head.

# %%
shapes = ("jawOpen", "mouthSmileLeft", "eyeBlinkLeft", "browInnerUp")
fig, axes = plt.subplots(1, len(shapes), figsize=(14, 4))
cam = view_camera("front", centre, extent, size=(320, 320), margin=0.02)
for ax, name in zip(axes, shapes, strict=True):
    moved = head.morph(blend_weights={name: 1.0})
    ax.imshow(render(moved, head.faces, cam))
    ax.set_title(name)
    ax.axis("off")
fig.tight_layout()
drop = head.blend_shapes["jawOpen"][head.fdp["2.1"], 1]
print(f"jawOpen moves the chin (2.1) by {drop * 1000:.1f} mm")
