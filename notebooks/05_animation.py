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
# # Animating the fitted face: MPEG-4 FAPs and a Kabuki *mie*
#
# The paper fits an MPEG-4 head so that the result is animatable "automatically after
# deformation" (Xu, Akama & Tanaka, §1). Here a fitted face is given a rig
# (`kabuki_jax.animate.build_rig`: the head's blend shapes carried onto it, and a multilevel
# RBF corrective for every feature point a FAP moves), driven by the embedded *mie* — the
# actor's frozen climactic pose — and written as a GLB with named morph targets.
#
# It runs on the project's own demo drawing, then on Sharaku's print of Ōtani Oniji III
# (skipped when the print is not available). Figures go to `$KABUKI_FIG_DIR`.

# %%
import os
import pathlib
import tempfile
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import kabuki_jax as kj
from kabuki_jax import animate as ka
from kabuki_jax import demo
from kabuki_jax.io import read_image, read_points

FIG_DIR = pathlib.Path(os.environ.get("KABUKI_FIG_DIR") or tempfile.mkdtemp(prefix="anim_figs_"))
FIG_DIR.mkdir(parents=True, exist_ok=True)
TEXTURE_SIZE = 256
FRAME_SIZE = 256
SHOW = [0, 14, 24, 29, 45, 74]  # frames shown side by side
T_START = time.perf_counter()


def save(fig, name):
    path = FIG_DIR / f"anim_{name}.png"
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.show()
    plt.close(fig)
    print(f"saved {path}")


def key(name, value):
    """One result line in a fixed ``key = value`` format."""
    text = str(value) if isinstance(value, int | str) else f"{value:.4g}"
    print(f"{name} = {text}")


def strip(anim, title, name):
    frames = ka.render_frames(anim, size=FRAME_SIZE, frames=SHOW)
    fig, axes = plt.subplots(1, len(SHOW), figsize=(2.2 * len(SHOW), 2.6))
    for ax, t, im in zip(axes, SHOW, frames, strict=True):
        ax.imshow(im)
        ax.set_title(f"{t / anim.fps:.2f} s", fontsize=9)
        ax.set_axis_off()
    fig.suptitle(title)
    save(fig, name)


# %% [markdown]
# ## 1. A fitted face and its rig
#
# The demo drawing is fitted as in notebook 02. `build_rig` works from the head's blend-shape
# names, feature points, regions and FAPU only, so it serves any head.

# %%
drawing = demo.draw_kabuki("front", size=(360, 480))
fit = kj.fit_drawing(drawing.image, drawing.points, texture=kj.TextureSettings(size=TEXTURE_SIZE))
t0 = time.perf_counter()
rig = ka.build_rig(fit.head, fit.vertices, fit.texture)
print(f"rig built in {time.perf_counter() - t0:.1f} s")
key("rig_targets", len(rig.target_names))
key("rig_blend_shapes", rig.n_blend)
print("FAPU of the fitted face (mm):", {k: round(1000 * v, 2) for k, v in rig.fapu.items()})

# %% [markdown]
# ## 2. Each FAP moves its point by its value
#
# Every translational FAP, alone at ±200, should move its feature point along its axis by
# exactly `200 × FAPU`: the blend shapes deliver what they can and the MRBF corrective the
# rest. (The ICT head has no tongue: FAPs 43–46, on FDPs 6.1 and 6.2, have no point to move
# on it.)

# %%
moves = [f for f in ka.FAP_TABLE.values() if f.kind == "move" and f.fdp in rig.fdp]
print(f"{len(moves)} translational FAPs have their feature point on the {fit.head.name} head")
values = np.zeros((2 * len(moves), ka.N_FAPS))
for k, f in enumerate(moves):
    values[2 * k, f.number - 1] = 200.0
    values[2 * k + 1, f.number - 1] = -200.0
probe = kj.animate(rig, ka.FapSequence(values))
errors = []
for k, f in enumerate(moves):
    i = rig.fdp[f.fdp]
    for j, v in ((2 * k, 200.0), (2 * k + 1, -200.0)):
        got = f.sign * (probe.vertices[j, i, f.axis_index] - rig.vertices[i, f.axis_index])
        want = v * rig.fap_unit(f.number)
        errors.append(abs(got - want) / abs(want))
key("fap_max_rel_error", max(errors))
key("faps_checked", len(errors))

# %% [markdown]
# ## 3. The *mie*
#
# About 3 s at 25 fps: the head swings, whips back and nods; on the snap the brows rise and
# knit, the eyes open wide and cross, the mouth opens and turns down. The curves are FAP
# values in FAPU of whichever face plays them.

# %%
mie = ka.mie_sequence()
t = np.arange(mie.n_frames) / mie.fps
fig, (a, b) = plt.subplots(1, 2, figsize=(12, 3.6))
for n in (3, 12, 19, 31, 37):
    a.plot(t, mie.values[:, n - 1], label=f"{n} {ka.FAP_TABLE[n].name}")
a.set_xlabel("time (s)")
a.set_ylabel("FAP value (FAPU)")
a.legend(fontsize=7)
for n in (23, 24, 48, 49, 50):
    b.plot(t, mie.values[:, n - 1] * 1e-5 * 180 / np.pi, label=f"{n} {ka.FAP_TABLE[n].name}")
b.set_xlabel("time (s)")
b.set_ylabel("angle (degrees)")
b.legend(fontsize=7)
fig.suptitle("the embedded mie: translational FAPs (left), rotations (right)")
save(fig, "mie_curves")

anim = kj.animate(rig, mie)
key("mie_frames", anim.n_frames)
key("mie_neutral_max_dev_m", float(np.abs(anim.vertices[0] - rig.vertices).max()))
f = rig.fdp
gap = anim.vertices[:, f["2.2"], 1] - anim.vertices[:, f["2.3"], 1]
key("mie_mouth_open_mm", 1000 * float(gap.max() - gap[0]))
strip(anim, "the mie on the demo fit", "mie_demo")

# %% [markdown]
# ## 4. GLB with named morph targets
#
# The GLB holds the rig's morph targets (blend shapes by name, then the FDP correctives),
# the head and eyeball rotations as node tracks, and the texture. Reloading it with
# `pygltflib` shows what a viewer sees.

# %%
glb = ka.write_glb(FIG_DIR / "mie_demo.glb", anim)
try:
    import pygltflib
except ImportError:
    key("glb", "skipped")
else:
    g = pygltflib.GLTF2().load(str(glb))
    names = g.meshes[0].extras["targetNames"]
    print("first morph targets:", names[:6], "…", names[-3:])
    key("glb_targets", len(names))
    key("glb_keyframes", g.accessors[g.animations[0].samplers[0].input].count)
    key("glb_megabytes", glb.stat().st_size / 1e6)

# %% [markdown]
# ## 5. The same *mie* on a real print
#
# Sharaku's *Ōtani Oniji III as Yakko Edobei* (1794), fitted from its hand-placed points.
# The FAP values are the same; their FAPU are this face's, so a face whose mouth sits close
# to its nose (small MNS) opens its jaw less.

# %%
ROOT = pathlib.Path.cwd()
if not (ROOT / "notebooks").is_dir():
    ROOT = ROOT.parent
PRINT = ROOT.parent / "shared" / "data" / "prints" / "sharaku_oniji_met37358.jpg"
POINTS = ROOT / "tests" / "data" / "sharaku_oniji_met37358.points.json"
if PRINT.is_file():
    sh = kj.fit_drawing(
        read_image(PRINT), read_points(POINTS), texture=kj.TextureSettings(size=TEXTURE_SIZE)
    )
    sh_anim = kj.animate(ka.build_rig(sh.head, sh.vertices, sh.texture), mie)
    strip(sh_anim, "the mie on Sharaku's Ōtani Oniji III", "mie_sharaku")
    fs = sh_anim.rig.fdp
    sh_gap = sh_anim.vertices[:, fs["2.2"], 1] - sh_anim.vertices[:, fs["2.3"], 1]
    key("sharaku_mouth_open_mm", 1000 * float(sh_gap.max() - sh_gap[0]))
    sh_dev = np.abs(sh_anim.vertices[0] - sh_anim.rig.vertices).max()
    key("sharaku_neutral_max_dev_m", float(sh_dev))
else:
    key("sharaku", "skipped")

# %%
key("notebook_seconds", time.perf_counter() - T_START)
