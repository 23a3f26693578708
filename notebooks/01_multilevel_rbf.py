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
# # The multilevel RBF network
#
# Every deformation in kabuki_jax — moving the generic head's feature points onto those marked
# in a drawing, and carrying every other vertex along — is a multilevel radial basis function
# (MRBF) network (the paper's §3). This notebook reproduces the paper's three figures about it:
#
# * **figure 2** — a straight line with two moved points: a single level with a small radius
#   hits the points but leaves spikes, one with a large radius is smooth but misses them, and
#   the multilevel network is both smooth and exact;
# * **figure 3** — a 2-D warp of feature points: a point inside its surrounding feature
#   points must stay inside after the warp;
# * **figure 4** — convergence level by level on Franke's function, for global kernels
#   (Cauchy, Gaussian) and a compactly supported one (Wendland C4).
#
# It ends with automatic differentiation: tuning a user-defined kernel's shape parameter.
# Everything runs in float32 (JAX's default). Figures go to `$KABUKI_FIG_DIR` (default: a
# temporary directory); `KABUKI_FIG_DIR=docs` exports them as `docs/rbf_*.png`.

# %%
import os
import pathlib
import tempfile

import matplotlib

matplotlib.use("Agg")
import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.path import Path

from kabuki_jax import rbf

FIG_DIR = pathlib.Path(os.environ.get("KABUKI_FIG_DIR") or tempfile.mkdtemp(prefix="rbf_figs_"))
FIG_DIR.mkdir(parents=True, exist_ok=True)


def save(fig, name):
    path = FIG_DIR / f"rbf_{name}.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.show()
    print(f"saved {path}")


# %% [markdown]
# ## Figure 2 — a straight line with two moved points
#
# 21 points on y = x; two of them are moved off the line. A single ridge level (§3.1) with a
# small common radius (0.02, less than half the spacing 0.05) interpolates the points, but
# between them it falls back to the mean of the data: spikes. With the paper's initial radii
# (half each point's largest distance to the others, §3.2 step 2) GCV picks a λ that gives a
# smooth curve which misses the moved points. The multilevel network starts from those wide
# radii and shrinks them by 0.6 per level, each level fitting what the previous ones left.

# %%
x_line = np.linspace(0.0, 1.0, 21, dtype=np.float32)
y_line = x_line.copy()
y_line[6] += 0.15
y_line[14] -= 0.10
xq_line = np.linspace(0.0, 1.0, 2001, dtype=np.float32)

small = rbf.fit_ridge(x_line, y_line, radii=np.full(21, 0.02, np.float32))
large = rbf.fit_ridge(x_line, y_line, radii=rbf.initial_radii(x_line[:, None]))
multi = rbf.fit_multilevel(x_line, y_line)
line_models = {"small radius": small, "large radius": large, "multilevel": multi}

piecewise = np.interp(xq_line, x_line, y_line)
line_stats = {}
for name, model in line_models.items():
    at_data = np.abs(np.asarray(model(x_line))[:, 0] - y_line).max()
    # Between the points the curve should stay close to the polyline through them.
    gap = np.abs(np.asarray(model(xq_line))[:, 0] - piecewise).max()
    line_stats[name] = (at_data, gap)

for name, key in (
    ("small radius", "small"),
    ("large radius", "large"),
    ("multilevel", "multilevel"),
):
    at_data, gap = line_stats[name]
    print(f"line_max_error_{key} = {at_data:.2e}")
    print(f"line_max_gap_{key} = {gap:.2e}")
print(f"line_levels_multilevel = {multi.num_levels}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
for ax, (name, model) in zip(axes, line_models.items(), strict=True):
    ax.plot(xq_line, np.asarray(model(xq_line))[:, 0], lw=1.5, label="network")
    ax.plot(x_line, y_line, "o", ms=5, color="C3", label="data")
    at_data, gap = line_stats[name]
    ax.set_title(f"{name}\nmax error at data {at_data:.1e}")
    ax.set_xlabel("x")
axes[0].set_ylabel("y")
axes[0].legend(loc="upper left")
fig.suptitle("Figure 2: two points moved off a straight line (Gaussian kernel)", y=1.05)
save(fig, "fig2_line")

# %% [markdown]
# ## Figure 3 — a 2-D correspondence (warp)
#
# Eight feature points on a ring around a point P are moved: the ring shifts right, turns and
# squashes, while twelve frame points around the border stay put — like an eye moving inside
# a face outline. P is not a data point; it lies inside the polygon of its ring, and a good
# warp must keep it inside the moved ring. The network fits the displacement y − x with the
# Wendland C2 kernel (compactly supported, as in the paper's figure 3).
#
# The single level uses a radius just large enough for every data point to see its
# neighbours on the ring, but not P: it follows the moved points (to within about 1e-2 of a
# 0.25 move; GCV picks its λ), yet P is left behind. The multilevel network starts from the
# paper's wide radii and keeps P inside.

# %%
angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
centre = np.array([0.4, 0.5])
ring_src = centre + 0.12 * np.c_[np.cos(angles), np.sin(angles)]
turn = np.deg2rad(25.0)
rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
ring_dst = centre + np.array([0.22, 0.03]) + (ring_src - centre) @ rot.T * np.array([1.0, 0.7])
t = np.linspace(0.05, 0.95, 4)
frame = np.unique(
    np.r_[np.c_[t, np.full(4, 0.05)], np.c_[t, np.full(4, 0.95)], np.c_[np.full(4, 0.05), t],
          np.c_[np.full(4, 0.95), t]],
    axis=0,
)  # fmt: skip
src = np.r_[ring_src, frame].astype(np.float32)
dst = np.r_[ring_dst, frame].astype(np.float32)
disp = dst - src
p_src = centre.astype(np.float32)[None, :]

ring_gap = np.linalg.norm(ring_src[0] - ring_src[1])
single = rbf.fit_ridge(src, disp, kernel="wendland_c2",
                       radii=np.full(len(src), 1.1 * ring_gap, np.float32))  # fmt: skip
multi2d = rbf.fit_multilevel(src, disp, kernel="wendland_c2")
warp_models = {"single level": single, "multilevel": multi2d}

ring_polygon = Path(ring_dst)
inside = {}
for name, model in warp_models.items():
    p_dst = p_src + np.asarray(model(p_src))
    inside[name] = bool(ring_polygon.contains_point(p_dst[0]))
    err = np.abs(np.asarray(model(src)) - disp).max()
    print(f"{name}: P → {p_dst[0].round(3)}, max error at the data {err:.1e}")
print(f"inside_single = {inside['single level']}")
print(f"inside_multilevel = {inside['multilevel']}")
print(f"warp_levels_multilevel = {multi2d.num_levels}")

# %%
lines = np.linspace(0.0, 1.0, 21, dtype=np.float32)
dense = np.linspace(0.0, 1.0, 200, dtype=np.float32)
fig, axes = plt.subplots(1, 2, figsize=(12, 6))
for ax, (name, model) in zip(axes, warp_models.items(), strict=True):
    for c in lines:
        for pts in (np.c_[dense, np.full_like(dense, c)], np.c_[np.full_like(dense, c), dense]):
            w = pts + np.asarray(model(pts))
            ax.plot(w[:, 0], w[:, 1], color="0.7", lw=0.6)
    ax.fill(*ring_dst.T, color="C2", alpha=0.15, label="moved ring (polygon)")
    ax.plot(*src.T, "o", mfc="none", color="C0", label="feature points, before")
    ax.plot(*dst.T, "o", color="C3", ms=4, label="feature points, after")
    for a, b in zip(src, dst, strict=True):
        ax.annotate("", b, a, arrowprops={"arrowstyle": "->", "color": "C3", "lw": 0.8})
    p_dst = p_src + np.asarray(model(p_src))
    ax.plot(*p_src[0], "k+", ms=10, label="P, before")
    ax.plot(*p_dst[0], "*", color="k" if inside[name] else "m", ms=13, label="P, after")
    ax.set_title(f"{name}: P {'stays inside' if inside[name] else 'leaves'} its ring")
    ax.set_aspect("equal")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
axes[0].legend(loc="upper left", bbox_to_anchor=(0.0, -0.06), ncol=3, fontsize=8)
fig.suptitle("Figure 3: warped grid, Wendland C2 kernel")
save(fig, "fig3_warp")

# %% [markdown]
# ## Figure 4 — convergence level by level on Franke's function
#
# Franke's function on a 17 × 17 grid (N = 289), errors on a 40 × 40 grid (RMS = ‖e‖₂ / 40).
# The model keeps every level's summed and largest error at the data points
# (`residual_sum`, `residual_max`). For the error between the data points after level l we
# zero the weights of the later levels (`eqx.tree_at`) and evaluate the truncated model.


# %%
def franke(x, y):
    return (
        0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4)
        + 0.75 * np.exp(-((9 * x + 1) ** 2) / 49 - (9 * y + 1) / 10)
        + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
        - 0.2 * np.exp(-((9 * x - 4) ** 2) - (9 * y - 7) ** 2)
    )


def grid(side):
    u = np.linspace(0.0, 1.0, side, dtype=np.float32)
    gx, gy = np.meshgrid(u, u)
    return np.c_[gx.ravel(), gy.ravel()]


def truncated(model, levels):
    """The model with only its first ``levels`` levels."""
    keep = jnp.arange(model.weights.shape[0]) < levels
    return eqx.tree_at(
        lambda m: (m.weights, m.active),
        model,
        (jnp.where(keep[:, None, None], model.weights, 0.0), model.active & keep),
    )


x_f = grid(17)
f_data = franke(*x_f.T)[:, None]
x_test = grid(40)
f_test = franke(*x_test.T)

franke_kernels = {"Cauchy": "cauchy", "Gaussian": "gaussian", "Wendland C4": "wendland_c4"}
convergence = {}
for label, kernel in franke_kernels.items():
    model = rbf.fit_multilevel(x_f, f_data, kernel=kernel)
    n_lev = model.num_levels
    rms = [
        np.linalg.norm(np.asarray(truncated(model, lv)(x_test))[:, 0] - f_test) / 40
        for lv in range(1, n_lev + 1)
    ]
    convergence[label] = (model, np.array(rms))
    key = kernel
    print(f"franke_levels_{key} = {n_lev}")
    print(f"franke_rms_level0_{key} = {rms[0]:.2e}")
    print(f"franke_rms_final_{key} = {rms[-1]:.2e}")
    print(f"franke_residual_max_final_{key} = {float(model.residual_max[n_lev - 1]):.2e}")
print(f"franke_rms_level_final = {convergence['Gaussian'][1][-1]:.2e}")
gauss = convergence["Gaussian"][0]
print("Gaussian λ per level:", np.array2string(np.asarray(gauss.lam[: gauss.num_levels]),
                                               precision=1))  # fmt: skip

# %%
fig, axes = plt.subplots(1, 3, figsize=(14, 4), sharey=True)
for ax, (label, (model, rms)) in zip(axes, convergence.items(), strict=True):
    n_lev = model.num_levels
    levels = np.arange(n_lev)
    ax.semilogy(levels, np.asarray(model.residual_sum[:n_lev]), "o-", label="Σ error at data")
    ax.semilogy(levels, np.asarray(model.residual_max[:n_lev]), "s-", label="max error at data")
    ax.semilogy(levels, rms, "^-", label="RMS error, 40×40 test grid")
    ax.set_title(f"{label}: {n_lev} levels" + ("" if bool(model.converged) else " (not converged)"))
    ax.set_xlabel("level")
    ax.grid(True, which="both", alpha=0.3)
axes[0].set_ylabel("error")
axes[0].legend(fontsize=8)
fig.suptitle("Figure 4: Franke's function, N = 289, float32 — error after each level")
save(fig, "fig4_franke")

# %% [markdown]
# What the plot shows: the first levels, wide and with a small λ, bring both the error at
# the data and the RMS between the points down by two orders of magnitude. Then comes a flat
# stretch: at the narrower radii GCV judges what is left to be noise and picks a λ at the top
# of its range (see the λ printed above), so those levels change almost nothing. Once the
# radii are so small that the design matrix is nearly diagonal, GCV is almost flat in λ, the
# smallest λ wins, and that last level takes the data points to float32 working precision
# (Σ error below the default `tol`) while the RMS on the test grid hardly moves: the accuracy
# between the points is set by the first levels. (In float64 at N = 1089 the same Gaussian
# defaults reach an RMS of about 2e-6; see `benchmarks/RESULTS.md`.)
#
# ## Soft rows: data that only the wide levels see
#
# `row_levels` gives each data row the number of levels it takes part in: a row with value r
# is a centre and a datum in the r widest levels, and then leaves the fit. Such rows shape the
# smooth part and are approached, not met, while the other rows are still met exactly. The
# deformation uses this for a drawing's outline (`DeformationSettings(outline_levels=2)`).
# Here: six exact points of sin 2πx, and 40 noisy samples of the same curve (σ = 0.05) that
# should guide the curve between them without being interpolated.

# %%
rng = np.random.default_rng(4)
x_hard = np.linspace(0.05, 0.95, 6, dtype=np.float32)
x_soft = np.sort(rng.uniform(0.0, 1.0, 40)).astype(np.float32)
y_hard = np.sin(2 * np.pi * x_hard)
y_soft = (np.sin(2 * np.pi * x_soft) + 0.05 * rng.standard_normal(40)).astype(np.float32)
x_all, y_all = np.r_[x_hard, x_soft], np.r_[y_hard, y_soft]
levels = np.r_[np.full(6, 16), np.full(40, 2)]
x_line = np.linspace(0.0, 1.0, 400, dtype=np.float32)
fits = {
    "6 points only": rbf.fit_multilevel(x_hard, y_hard, kernel="wendland_c2"),
    "all 46 exact": rbf.fit_multilevel(x_all, y_all, kernel="wendland_c2"),
    "40 soft (2 widest levels)": rbf.fit_multilevel(
        x_all, y_all, kernel="wendland_c2", row_levels=levels
    ),
}
curves = {k: np.asarray(m(x_line))[:, 0] for k, m in fits.items()}
truth_line = np.sin(2 * np.pi * x_line)
soft_model = fits["40 soft (2 widest levels)"]
soft_hard_err = np.abs(np.asarray(soft_model(x_hard))[:, 0] - y_hard).max()
for key, name in (("only", "6 points only"), ("exact", "all 46 exact"),
                  ("soft", "40 soft (2 widest levels)")):  # fmt: skip
    rms = np.sqrt(np.mean((curves[name] - truth_line) ** 2))
    wiggle = np.abs(np.diff(curves[name], 2)).sum()  # total |second difference|
    print(f"soft_rows_rms_{key} = {rms:.4f}")
    print(f"soft_rows_wiggle_{key} = {wiggle:.4f}")
print(f"soft_rows_hard_max_error = {soft_hard_err:.2e}")

# %%
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(14, 4))
ax.plot(x_line, truth_line, "k:", lw=1, label="sin 2πx")
for name, c in curves.items():
    ax.plot(x_line, c, lw=1.3, label=name)
    ax2.plot(x_line, c - truth_line, lw=1.1, label=name)
ax.plot(x_soft, y_soft, ".", color="grey", ms=4, label="soft rows (noisy)")
ax.plot(x_hard, y_hard, "ko", ms=5, label="exact rows")
ax2.plot(x_soft, y_soft - np.sin(2 * np.pi * x_soft), ".", color="grey", ms=4)
ax2.plot(x_hard, 0 * x_hard, "ko", ms=5)
ax.legend(fontsize=8, ncol=2, loc="lower left")
ax.set_title("the curves")
ax2.set_title("fit − sin 2πx (noise made exact wiggles; soft rows do not)")
fig.suptitle("Soft rows: met by none of the narrow levels, they guide the wide ones")
save(fig, "soft_rows")

# %% [markdown]
# The noisy samples made exact put every wiggle of the noise into the curve; made soft, they
# pull the curve toward sin 2πx between the six points (a lower error on the line than the
# six points alone), and the six points are still met to float32 precision.
#
# ## Autodiff — tuning a user-defined kernel
#
# A kernel is an `equinox.Module`; its array fields are shape parameters that `jax.grad`
# can differentiate through the SVD ridge solve. `tune_kernel` minimises the GCV score of a
# single level over those parameters and a common scale of the initial radii, with λ picked
# by GCV at every trial. The scale is kept in [1/8, 8] (for smooth data GCV keeps improving
# towards the ill-conditioned flat limit), and the result says whether the optimiser
# converged: `tuned.succeeded`, `tuned.message`, and its repr.


# %%
class GeneralisedCauchy(rbf.AbstractKernel):
    """h = (1 + r²/ρ²)^(−β): β = 1 is the Cauchy kernel of the paper's figure 4."""

    beta: jax.Array

    def __call__(self, r, radius):
        return (1.0 + (r / radius) ** 2) ** (-self.beta)


x_t = grid(9)
f_t = franke(*x_t.T)[:, None]
kernel0 = GeneralisedCauchy(beta=jnp.asarray(1.0, jnp.float32))
tuned = rbf.tune_kernel(x_t, f_t, kernel=kernel0)
print(f"tune_initial_score = {float(tuned.initial_score):.3e}")
print(f"tune_final_score = {float(tuned.score):.3e}")
print(f"tune_beta = {float(tuned.kernel.beta):.3f}")
print(f"tune_radius_scale = {float(tuned.radius_scale):.3f}")
print(f"tune_steps = {int(tuned.steps)}, succeeded = {tuned.succeeded}")
print(tuned)
