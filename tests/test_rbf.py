"""Tests of the multilevel RBF engine against small independent NumPy references and the
properties the paper's maths promises (§3)."""

import equinox as eqx
import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kabuki_jax import rbf

# ----------------------------------------------------------------------------- references


def franke(x, y):
    return (
        0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4)
        + 0.75 * np.exp(-((9 * x + 1) ** 2) / 49 - (9 * y + 1) / 10)
        + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
        - 0.2 * np.exp(-((9 * x - 4) ** 2) - (9 * y - 7) ** 2)
    )


def grid(n):
    t = np.linspace(0.0, 1.0, n)
    X, Y = np.meshgrid(t, t)
    return np.c_[X.ravel(), Y.ravel()]


NP_KERNELS = {
    "gaussian": lambda q: np.exp(-(q**2)),
    "cauchy": lambda q: 1 / (1 + q**2),
    "multiquadric": lambda q: np.sqrt(1 + q**2),
    "inverse_multiquadric": lambda q: 1 / np.sqrt(1 + q**2),
    "wendland_c0": lambda q: np.clip(1 - q, 0, None) ** 2,
    "wendland_c2": lambda q: np.clip(1 - q, 0, None) ** 4 * (4 * q + 1),
    "wendland_c4": lambda q: np.clip(1 - q, 0, None) ** 6 * (35 * q**2 + 18 * q + 3) / 3,
}


def np_design(name, x, c, radii):
    r = np.sqrt(((x[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    return NP_KERNELS[name](r / radii[None, :])


def np_ridge(H, Y, lam):
    m = H.shape[1]
    return np.linalg.solve(H.T @ H + lam * np.eye(m), H.T @ Y)


def np_projection(H, lam):
    m = H.shape[1]
    return np.eye(H.shape[0]) - H @ np.linalg.solve(H.T @ H + lam * np.eye(m), H.T)


def np_gcv(H, Y, lam):
    P = np_projection(H, lam)
    return H.shape[0] * np.sum((P @ Y) ** 2) / np.trace(P) ** 2


def np_loocv_brute(H, Y, lam):
    """Leave each row out, refit, predict it: the definition, not the shortcut formula."""
    errs = []
    for i in range(H.shape[0]):
        keep = np.arange(H.shape[0]) != i
        W = np_ridge(H[keep], Y[keep], lam)
        errs.append(np.sum((Y[i] - H[i] @ W) ** 2))
    return np.mean(errs)


@pytest.fixture(scope="module")
def noisy():
    rng = np.random.default_rng(3)
    x = rng.uniform(size=(30, 2))
    y = np.c_[np.sin(3 * x[:, 0]) + x[:, 1], np.cos(2 * x[:, 1])] + 0.05 * rng.normal(size=(30, 2))
    return x, y


@pytest.fixture(scope="module")
def franke289():
    x = grid(17)
    return x, franke(x[:, 0], x[:, 1])[:, None]


# ----------------------------------------------------------------------------- references


@pytest.mark.parametrize("name", sorted(NP_KERNELS))
def test_design_matrix_matches_numpy(name, noisy):
    x = noisy[0]
    radii = np.linspace(0.2, 0.9, len(x))
    H = rbf.design_matrix(rbf.resolve_kernel(name), jnp.asarray(x), jnp.asarray(x), radii)
    np.testing.assert_allclose(np.asarray(H), np_design(name, x, x, radii), rtol=1e-12, atol=1e-14)


def test_ridge_weights_gcv_and_loocv_match_numpy(noisy):
    x, y = noisy
    radii = np.full(len(x), 0.3)
    H = np_design("gaussian", x, x, radii)
    lam = 1e-3
    sol = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=lam)
    np.testing.assert_allclose(np.asarray(sol.weights), np_ridge(H, y, lam), rtol=1e-8)
    np.testing.assert_allclose(float(sol.lam), lam)
    np.testing.assert_allclose(float(rbf.gcv_score(H, y, lam)), np_gcv(H, y, lam), rtol=1e-9)
    np.testing.assert_allclose(
        float(rbf.loocv_score(H, y, lam)), np_loocv_brute(H, y, lam), rtol=1e-8
    )
    P = np_projection(H, lam)
    np.testing.assert_allclose(float(sol.gamma), H.shape[0] - np.trace(P), rtol=1e-10)


def test_gcv_minimiser_is_global_ridge_fixed_point_and_grid_minimum(noisy):
    x, y = noisy
    H = jnp.asarray(np_design("gaussian", x, x, np.full(len(x), 0.3)))
    Y = jnp.asarray(y)
    by_gcv = rbf.ridge_solve(H, Y, ridge="gcv")
    by_orr = rbf.ridge_solve(H, Y, ridge="global_ridge")
    np.testing.assert_allclose(float(by_orr.lam), float(by_gcv.lam), rtol=1e-5)
    # It is an interior minimum of the independent NumPy GCV on a fine grid.
    lams = np.exp(np.linspace(np.log(float(by_gcv.lam)) - 3, np.log(float(by_gcv.lam)) + 3, 61))
    scores = [np_gcv(np.asarray(H), y, lam) for lam in lams]
    assert 0 < int(np.argmin(scores)) < len(lams) - 1
    assert float(by_gcv.score) <= min(scores) * (1 + 1e-9)
    assert 1e-8 < float(by_gcv.lam) < 10.0


def test_loocv_selection_minimises_brute_force_loocv(noisy):
    x, y = noisy
    H = np_design("gaussian", x, x, np.full(len(x), 0.3))
    sol = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge="loocv")
    lam = float(sol.lam)
    best = np_loocv_brute(H, y, lam)
    np.testing.assert_allclose(float(sol.score), best, rtol=1e-8)
    for f in (0.5, 2.0):
        assert np_loocv_brute(H, y, lam * f) >= best


def test_lambda_floor_on_noise_free_data(franke289):
    x, y = franke289
    H = jnp.asarray(np_design("gaussian", x, x, np.full(len(x), 0.3)))
    sol = rbf.ridge_solve(H, jnp.asarray(y), ridge="gcv")
    s_max = np.linalg.svd(np.asarray(H), compute_uv=False)[0]
    assert float(sol.lam) >= 0.99 * np.finfo(np.float64).eps ** 0.75 * s_max**2
    assert np.all(np.isfinite(np.asarray(sol.weights)))


# ----------------------------------------------------------------------------- properties


def test_at_upper_marks_the_levels_gcv_rejects(franke289):
    # Refit each level of the every-level reference on the residual it saw: the working
    # levels have λ inside the range, the rejected ones at its top, one of them with γ ≥ 1
    # (so γ < 1 alone would not catch it).
    x, y = franke289
    ref = rbf.fit_multilevel(x, y, skip_rejected=False)
    xc = x - np.asarray(ref.x_shift)
    residual = y - np.asarray(ref.y_shift)
    upper, gamma = [], []
    for lv in range(7):
        H = rbf.design_matrix(rbf.resolve_kernel("gaussian"), xc, xc, ref.radii[lv])
        sol = rbf.ridge_solve(H, residual)
        upper.append(bool(sol.at_upper))
        gamma.append(float(sol.gamma))
        residual = residual - np.asarray(H) @ np.asarray(ref.weights[lv])
    np.testing.assert_allclose(gamma, np.asarray(ref.gamma)[:7], rtol=1e-6)
    assert upper == [False] * 4 + [True] * 3
    assert max(g for g, u in zip(gamma, upper, strict=True) if u) >= 1.0
    assert not bool(rbf.ridge_solve(H, residual, ridge=1e-3).at_upper)


def test_skipping_is_per_problem_under_vmap():
    # One batch: a smooth warp (rejected levels once the residual is small: it jumps) and a
    # one-hot field (level 0 rejected with everything left: it runs every level).
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 8), np.linspace(0, 1, 5)), -1).reshape(-1, 2)
    x = grid + rng.normal(0.0, 0.01, size=(2, 40, 2))
    smooth = 0.04 * np.sin(3 * x[0]) + 0.01 * x[0]
    onehot = np.zeros((40, 2))
    onehot[[5, 17], [0, 1]] = 1.0
    y = np.stack([smooth, onehot])
    batched = jax.vmap(lambda a, b: rbf.fit_multilevel(a, b, max_levels=16))(x, y)
    xq = rng.uniform(size=(50, 2))
    for b in range(2):
        single = rbf.fit_multilevel(x[b], y[b])
        reference = rbf.fit_multilevel(x[b], y[b], skip_rejected=False)
        assert bool(single.converged) and bool(reference.converged)
        assert int(batched.n_levels[b]) == single.num_levels
        one = jax.tree.map(lambda a, b=b: a[b] if eqx.is_array(a) else a, batched)
        np.testing.assert_allclose(np.asarray(one(xq)), np.asarray(single(xq)), atol=1e-10)
        if b == 0:
            assert single.num_levels < reference.num_levels
        else:
            np.testing.assert_array_equal(np.asarray(single(xq)), np.asarray(reference(xq)))


def test_multilevel_is_exact_on_franke_and_single_level_is_not(franke289):
    x, y = franke289
    scale = np.max(np.abs(y - y.mean()))
    model = rbf.fit_multilevel(x, y)
    assert bool(model.converged)
    err = np.abs(np.asarray(model(x)) - y).max()
    assert err <= 1e-8 * scale
    single = rbf.fit_ridge(x, y)
    err1 = np.abs(np.asarray(single(x)) - y).max()
    assert err1 > 1e3 * err and err1 > 1e-6 * scale
    # and between the points it is a good interpolant (scipy's TPS: 3.9e-4 RMS at N = 289)
    xq = grid(40)
    rms = np.linalg.norm(np.asarray(model(xq))[:, 0] - franke(xq[:, 0], xq[:, 1])) / 40
    assert rms < 3e-4


def test_convergence_by_level(franke289):
    x, y = franke289
    model = rbf.fit_multilevel(x, y, skip_rejected=False)
    n = model.num_levels
    assert 2 < n < model.radii.shape[0]
    esum = np.asarray(model.residual_sum)[:n]
    assert np.all(np.diff(esum) < 0)
    assert esum[-1] < float(model.tol) <= esum[-2]
    np.testing.assert_allclose(
        np.asarray(model.radii)[1:n], np.asarray(model.radii)[: n - 1] * 0.6, rtol=1e-12
    )
    assert not np.asarray(model.active)[n:].any()
    assert np.all(np.asarray(model.weights)[n:] == 0)
    # level 0 radii follow step 2: half the largest distance to the other points
    D = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.testing.assert_allclose(np.asarray(model.radii)[0], 0.5 * D.max(1), rtol=1e-12)


def _row_dominance(x, radii):
    """max_i Σ_{j≠i} h_ij / h_ii of the Gaussian design, in NumPy."""
    H = np.exp(-((x[:, None] - x[None]) ** 2).sum(-1) / radii[None, :] ** 2)
    return np.max((H.sum(1) - np.diag(H)) / np.diag(H))


def test_rejected_levels_are_skipped_for_one_stable_interpolation(franke289):
    x, y = franke289
    ref = rbf.fit_multilevel(x, y, skip_rejected=False)
    gamma_ref = np.asarray(ref.gamma)[: ref.num_levels]
    first_rejected = int(np.argmax(gamma_ref < 1.0))
    assert first_rejected > 0 and gamma_ref[first_rejected] < 1.0  # the reference has some

    model = rbf.fit_multilevel(x, y)
    n = model.num_levels
    assert bool(model.converged) and n == first_rejected + 1 < ref.num_levels
    # The accepted levels are the reference's, bit for bit in what they fitted.
    for name in ("radii", "weights", "lam", "gamma", "residual_sum"):
        np.testing.assert_array_equal(
            np.asarray(getattr(model, name))[:first_rejected],
            np.asarray(getattr(ref, name))[:first_rejected],
        )
    # The last level sits at the first scale 0.6^s past the rejected one whose design is
    # diagonally dominant (≤ ½), found here independently in NumPy.
    r0 = np.asarray(ref.radii)[0]
    s = first_rejected + 1
    while _row_dominance(x, r0 * 0.6**s) > 0.5:
        s += 1
    np.testing.assert_allclose(np.asarray(model.radii)[n - 1], r0 * 0.6**s, rtol=1e-12)
    assert float(model.lam[n - 1]) == 0.0 and float(model.gamma[n - 1]) == len(x)
    # Exact at the data, and as good as the reference between the points.
    scale = np.max(np.abs(y - y.mean()))
    assert np.abs(np.asarray(model(x)) - y).max() <= 1e-8 * scale
    xq = grid(40)
    truth = franke(xq[:, 0], xq[:, 1])
    rms = np.linalg.norm(np.asarray(model(xq))[:, 0] - truth) / 40
    rms_ref = np.linalg.norm(np.asarray(ref(xq))[:, 0] - truth) / 40
    assert rms <= 1.05 * rms_ref


def test_translation_and_scale_invariance(noisy):
    x, y = noisy
    xq = np.random.default_rng(0).uniform(size=(50, 2))
    base = np.asarray(rbf.fit_multilevel(x, y, max_levels=6)(xq))
    a, b = 37.0, np.array([1e3, -250.0])
    moved = np.asarray(rbf.fit_multilevel(a * x + b, y, max_levels=6)(a * xq + b))
    np.testing.assert_allclose(moved, base, rtol=1e-7, atol=1e-8)
    # outputs: affine in y as well
    scaled = np.asarray(rbf.fit_multilevel(x, 5.0 * y - 3.0, max_levels=6)(xq))
    np.testing.assert_allclose(scaled, 5.0 * base - 3.0, rtol=1e-7, atol=1e-7)


def test_jit_equals_eager(noisy):
    x, y = noisy
    xq = x[:7] + 0.01
    eager = rbf.fit_multilevel(x, y, max_levels=6)(xq)
    jitted = jax.jit(lambda a, b, q: rbf.fit_multilevel(a, b, max_levels=6)(q))(x, y, xq)
    # Same maths, different XLA fusion: agreement to rounding amplified by cond(H).
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize(("ridge", "atol"), [(1e-6, 1e-12), ("gcv", 1e-6)])
def test_vmap_with_masks_equals_loop(ridge, atol):
    rng = np.random.default_rng(7)
    B, n = 4, 14
    x = rng.uniform(size=(B, n, 2))
    y = np.stack([np.sin(3 * x[..., 0]) * x[..., 1], np.cos(2 * x[..., 1])], axis=-1)
    counts = [14, 11, 8, 5]
    mask = np.arange(n)[None, :] < np.array(counts)[:, None]
    x_nan = np.where(mask[..., None], x, np.nan)  # hidden points may hold anything
    xq = rng.uniform(size=(9, 2))

    def one(xb, yb, mb):
        return rbf.fit_multilevel(xb, yb, mask=mb, max_levels=5, ridge=ridge)(xq)

    batched = np.asarray(jax.jit(jax.vmap(one))(x_nan, y, mask))
    for b, c in enumerate(counts):
        single = rbf.fit_multilevel(x[b, :c], y[b, :c], max_levels=5, ridge=ridge)(xq)
        # With a fixed λ the two agree to rounding. With GCV, a flat criterion (5 points) can
        # put λ elsewhere under different rounding, which moves the output by ~1e-7 only.
        np.testing.assert_allclose(batched[b], np.asarray(single), rtol=0, atol=atol)


def np_multilevel_rows(x, y, radii0, shrink, lam, levels, row_levels, xq):
    """The multilevel RBF with per-row levels, written out: at scale s only the rows with
    row_levels > s are centres and data (centred on the means of all rows, as the engine does);
    each level's ridge weights fit what the levels before left at those rows."""
    xm, ym = x.mean(0), y.mean(0)
    xc, res = x - xm, y - ym
    out = np.zeros((len(xq), y.shape[1])) + ym
    for s in range(levels):
        rows = row_levels > s
        radii = radii0[rows] * shrink**s
        H = np_design("wendland_c2", xc[rows], xc[rows], radii)
        W = np_ridge(H, res[rows], lam)
        res[rows] -= H @ W
        out += np_design("wendland_c2", xq - xm, xc[rows], radii) @ W
    return out


def test_row_levels_match_numpy_and_leave_soft_rows_unmet(noisy):
    x, y = noisy
    rng = np.random.default_rng(11)
    row_levels = rng.choice([1, 2, 5], size=len(x))
    radii0 = np.full(len(x), 0.9)
    xq = np.r_[x, rng.uniform(size=(8, 2))]
    kw = dict(kernel="wendland_c2", radii=radii0, shrink=0.6, max_levels=5, tol=0.0)
    model = rbf.fit_multilevel(x, y, ridge=1e-6, lambda_floor=0.0, row_levels=row_levels, **kw)
    want = np_multilevel_rows(x, y, radii0, 0.6, 1e-6, 5, row_levels, xq)
    np.testing.assert_allclose(np.asarray(model(xq)), want, rtol=0, atol=1e-9)
    # By GCV: the rows in every level are met, the soft ones only approached.
    exact = rbf.fit_multilevel(x, y, max_levels=12, row_levels=np.where(row_levels == 5, 12, 2))
    err = np.linalg.norm(np.asarray(exact(x)) - y, axis=1)
    assert err[row_levels == 5].max() < 1e-8
    assert err[row_levels != 5].min() > 1e-4
    # Every row in every level is the fit without row levels, to the bit.
    plain = rbf.fit_multilevel(x, y, max_levels=6)
    full = rbf.fit_multilevel(x, y, max_levels=6, row_levels=np.full(len(x), 6))
    np.testing.assert_array_equal(np.asarray(full(xq)), np.asarray(plain(xq)))


def test_row_levels_under_vmap_equal_single_fits(noisy):
    x, y = noisy
    levels = np.stack([np.full(len(x), 8), np.where(np.arange(len(x)) < 10, 1, 8)])
    xq = x[:9] + 0.01

    def one(r):
        return rbf.fit_multilevel(x, y, max_levels=8, ridge=1e-6, row_levels=r)(xq)

    batched = np.asarray(jax.jit(jax.vmap(one))(levels))
    for b in range(2):
        single = rbf.fit_multilevel(x, y, max_levels=8, ridge=1e-6, row_levels=levels[b])(xq)
        np.testing.assert_allclose(batched[b], np.asarray(single), rtol=0, atol=1e-9)


def test_chunked_evaluation_equals_whole(noisy):
    x, y = noisy
    model = rbf.fit_multilevel(x, y, max_levels=6)
    xq = np.random.default_rng(1).uniform(size=(1000, 2))
    whole = np.asarray(model(xq))
    chunked = np.asarray(model(xq, chunk_size=96))  # 1000 is not a multiple: padding path
    np.testing.assert_allclose(chunked, whole, rtol=1e-13, atol=1e-14)


class _SquaredCauchy(rbf.AbstractKernel):
    """A user kernel of r² (overrides ``of_squared``): evaluated without a square root."""

    def __call__(self, r, radius):
        return self.of_squared(r * r, radius)

    def of_squared(self, r2, radius):
        return 1.0 / (1.0 + r2 / (radius * radius))


@pytest.mark.parametrize(
    "kernel, name", [("wendland_c2", "wendland_c2"), (_SquaredCauchy(), "cauchy")]
)
def test_one_pass_and_chunked_evaluation_equal_numpy(noisy, kernel, name):
    # Up to 2²⁰ kernel values are one pass (the distances, or their square roots, shared by
    # every level); beyond that, chunks. Both against an independent NumPy sum of the levels.
    x, y = noisy
    model = rbf.fit_multilevel(x, y, kernel=kernel, max_levels=8)
    xq = np.random.default_rng(2).uniform(-0.1, 1.1, size=(40_000, 2))  # 1.2 M kernel values
    xq[:5] = x[:5]  # exactly at centres: r = 0
    reference = _np_model_eval(name, model, xq)
    for out in (model(xq), model(xq[:30_000])):
        np.testing.assert_allclose(np.asarray(out), reference[: len(out)], rtol=0, atol=1e-12)
    # The shared square root keeps a zero (not NaN) derivative at the centres.
    grad = jax.grad(lambda q: jnp.sum(model(q)))(jnp.asarray(xq[:8]))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_float32_keeps_dtype_and_fits():
    x = grid(9).astype(np.float32)
    y = franke(x[:, 0], x[:, 1]).astype(np.float32)
    model = rbf.fit_multilevel(x, y)
    out = model(x)
    assert out.dtype == jnp.float32 and model.weights.dtype == jnp.float32
    assert np.abs(np.asarray(out)[:, 0] - y).max() < 1e-5
    assert int(model.n_levels) > 1


# ----------------------------------------------------------------------------- gradients


class PowerCauchy(rbf.AbstractKernel):
    """A user kernel with a differentiable shape parameter."""

    beta: jax.Array

    def __call__(self, r, radius):
        return (1.0 + (r / radius) ** 2) ** (-self.beta)


def _fd(f, v, h):
    return (f(v + h) - f(v - h)) / (2 * h)


def test_grad_matches_finite_differences(noisy):
    x, y = noisy
    xq = jnp.asarray(x[:4] + 0.013)
    fit = lambda xx, yy, q, s, beta: rbf.fit_multilevel(
        xx, yy, kernel=PowerCauchy(beta), shrink=s, ridge=1e-3, max_levels=3
    )(q)
    loss = lambda *a: jnp.sum(fit(*a) ** 2)
    args = (jnp.asarray(x), jnp.asarray(y), xq, jnp.asarray(0.6), jnp.asarray(1.3))
    grads = jax.grad(loss, argnums=(0, 1, 2, 3, 4))(*args)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    # directional derivatives for the array arguments, scalars directly
    rng = np.random.default_rng(2)
    for i in range(3):
        direction = jnp.asarray(rng.normal(size=args[i].shape))

        def along(t, i=i, direction=direction):
            a = list(args)
            a[i] = a[i] + t * direction
            return loss(*a)

        np.testing.assert_allclose(
            float(jnp.sum(grads[i] * direction)), float(_fd(along, 0.0, 1e-6)), rtol=1e-5
        )
    for i in (3, 4):

        def along(t, i=i):
            a = list(args)
            a[i] = t
            return loss(*a)

        np.testing.assert_allclose(float(grads[i]), float(_fd(along, args[i], 1e-6)), rtol=1e-5)


def test_grad_of_optimal_gcv_is_the_envelope_derivative(noisy):
    """With λ chosen by GCV inside, d(min_λ GCV)/dβ equals the finite difference of the whole
    selection, because ∂GCV/∂λ = 0 at the chosen λ."""
    x, y = noisy
    score = lambda beta: rbf.fit_ridge(x, y, kernel=PowerCauchy(beta), ridge="gcv").score[0]
    g = float(jax.grad(score)(jnp.asarray(1.3)))
    np.testing.assert_allclose(g, float(_fd(score, 1.3, 1e-4)), rtol=1e-3)


def test_grad_is_finite_on_symmetric_grid_with_repeated_singular_values():
    x = grid(5)  # a square grid: many equal singular values
    y = np.sin(x[:, :1] * 3)
    g = jax.grad(lambda yy: jnp.sum(rbf.fit_multilevel(x, yy, max_levels=4)(x + 0.1)))(y)
    assert np.all(np.isfinite(np.asarray(g)))


def test_tune_kernel_lowers_gcv_and_loocv(noisy):
    x, y = noisy
    for criterion in ("gcv", "loocv"):
        tuned = rbf.tune_kernel(x, y, kernel=PowerCauchy(jnp.asarray(1.0)), criterion=criterion)
        assert tuned.succeeded
        assert float(tuned.score) < float(tuned.initial_score)
        # the tuned parameters are a stationary point of the criterion
        again = rbf.fit_ridge(x, y, kernel=tuned.kernel, radii=tuned.radii, ridge=criterion)
        np.testing.assert_allclose(float(again.score[0]), float(tuned.score), rtol=1e-6)


# ----------------------------------------------------------------------------- hypothesis


@settings(max_examples=15, deadline=None)
@given(
    pts=hnp.arrays(np.float64, (8, 2), elements=st.floats(-10, 10)),
    vals=hnp.arrays(np.float64, (8, 1), elements=st.floats(-100, 100)),
)
def test_property_exact_at_data_points(pts, vals):
    D = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1)) + np.eye(8) * 1e9
    if D.min() < 1e-2 * max(np.ptp(pts), 1e-12) or np.ptp(pts) < 1e-3:
        return  # (near-)duplicate centres are rejected by design; tested separately
    model = rbf.fit_multilevel(pts, vals, max_levels=16)
    out = np.asarray(model(pts))
    assert np.all(np.isfinite(out))
    scale = max(np.abs(vals - vals.mean()).max(), 1e-300)
    if bool(model.converged):
        assert np.abs(out - vals).max() <= 1e-8 * scale + 1e-12
    else:  # rare, tightly clustered sets: still far better than the first level
        assert float(model.residual_max[-1]) < 1e-3 * scale


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(y=np.zeros((5, 1))), "same number of points"),
        (dict(x=np.zeros((6, 0))), "d = 0"),
        (dict(y=np.zeros((6, 0))), "k = 0"),
        (dict(x=np.zeros((6, 2, 2))), r"shape \(n, d\)"),
        (dict(x=np.zeros((1, 2)), y=np.zeros((1, 1))), "at least 2 points"),
        (dict(shrink=1.0), "shrink"),
        (dict(shrink=0.0), "shrink"),
        (dict(tol=-1.0), "tol"),
        (dict(max_levels=0), "max_levels"),
        (dict(max_levels=2.5), "max_levels"),
        (dict(ridge="gvc"), "unknown ridge method"),
        (dict(ridge=-1.0), "ridge"),
        (dict(kernel="gauss"), "unknown `kernel"),
        (dict(mask=np.ones(4, bool)), "mask"),
        (dict(mask=np.eye(6, dtype=bool)[0]), "valid point"),
        (dict(radii=np.ones(3)), "radii"),
        (dict(radii=-np.ones(6)), "radii"),
        (dict(skip_rejected="yes"), "skip_rejected"),
        (dict(row_levels=np.ones(5, int)), "row_levels"),
        (dict(row_levels=np.ones(6)), "row_levels"),
        (dict(row_levels=np.zeros(6, int)), "row_levels"),
    ],
)
def test_fit_errors(kwargs, match):
    args = dict(x=np.random.default_rng(0).uniform(size=(6, 2)), y=np.ones((6, 1)))
    args.update(kwargs)
    x, y = args.pop("x"), args.pop("y")
    with pytest.raises(ValueError, match=match):
        rbf.fit_multilevel(x, y, **args)


def test_nan_and_inf_are_named():
    x = np.random.default_rng(0).uniform(size=(6, 2))
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"`x` contains NaN or inf .*\[3\]"):
        rbf.fit_multilevel(bad, np.ones(6))
    with pytest.raises(ValueError, match="`y` contains NaN or inf"):
        rbf.fit_multilevel(x, np.r_[np.ones(5), np.inf])


def test_duplicate_centres_name_the_indices():
    x = np.random.default_rng(0).uniform(size=(6, 2))
    x[4] = x[1]
    with pytest.raises(ValueError, match="duplicate centres at indices 1 and 4"):
        rbf.fit_multilevel(x, np.arange(6.0))


def test_errors_under_jit_use_error_if():
    x = np.random.default_rng(0).uniform(size=(6, 2))
    f = eqx.filter_jit(lambda a, b: rbf.fit_multilevel(a, b, max_levels=2).weights)
    bad = x.copy()
    bad[2] = np.nan
    with pytest.raises(eqx.EquinoxRuntimeError, match="NaN or inf"):
        jax.block_until_ready(f(bad, np.ones(6)))
    dup = x.copy()
    dup[5] = dup[0]
    with pytest.raises(eqx.EquinoxRuntimeError, match="duplicate centres"):
        jax.block_until_ready(f(dup, np.ones(6)))
    g = jax.jit(lambda s: rbf.fit_multilevel(x, np.ones(6), shrink=s, max_levels=2).weights)
    with pytest.raises(jax.errors.JaxRuntimeError, match="shrink"):  # plain jax.jit works too
        jax.block_until_ready(g(1.5))


def test_query_errors(noisy):
    x, y = noisy
    model = rbf.fit_multilevel(x, y, max_levels=2)
    with pytest.raises(ValueError, match=r"`xq` should have shape \(m, 2\)"):
        model(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="chunk_size"):
        model(np.zeros((3, 2)), chunk_size=0)
    with pytest.raises(eqx.EquinoxRuntimeError, match="`xq` contains NaN"):
        jax.block_until_ready(model(np.full((3, 2), np.nan)))


def test_tune_kernel_errors(noisy):
    x, y = noisy
    with pytest.raises(ValueError, match="criterion"):
        rbf.tune_kernel(x, y, criterion="aic")
    with pytest.raises(ValueError, match="nothing to tune"):
        rbf.tune_kernel(x, y, kernel="gaussian", tune_radius=False)


def test_kernel_resolution():
    assert isinstance(rbf.resolve_kernel("Wendland_C2"), rbf.WendlandC2)
    k = rbf.resolve_kernel(lambda r, rho: jnp.exp(-r / rho))
    np.testing.assert_allclose(float(k(jnp.asarray(1.0), jnp.asarray(2.0))), np.exp(-0.5))
    with pytest.raises(ValueError, match="kernel"):
        rbf.resolve_kernel(3)


# ----------------------------------------------------------------------------- eigh path


def _symmetric_problem(dtype):
    rng = np.random.default_rng(11)
    x = rng.uniform(size=(200, 2))  # above 160 points, where the eigh path is taken
    y = np.c_[np.sin(3 * x[:, 0]) + x[:, 1], np.cos(2 * x[:, 1])] + 0.01 * rng.normal(size=(200, 2))
    H = np_design("gaussian", x, x, np.full(len(x), 0.4))
    return H.astype(dtype), y.astype(dtype)


@pytest.mark.parametrize("ridge", ["gcv", "global_ridge", "loocv", 1e-4])
def test_eigh_path_matches_svd_path_float64(ridge):
    H, y = _symmetric_problem(np.float64)
    solve = lambda h, yy: rbf.ridge_solve(h, yy, ridge=ridge, symmetric=True).weights
    assert " eigh" in str(jax.make_jaxpr(solve)(H, y))
    by_svd = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=ridge)
    by_eigh = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=ridge, symmetric=True)
    np.testing.assert_allclose(float(by_eigh.lam), float(by_svd.lam), rtol=1e-6)
    for field in ("score", "gcv", "loocv", "gamma"):
        np.testing.assert_allclose(
            float(getattr(by_eigh, field)), float(getattr(by_svd, field)), rtol=1e-6
        )
    np.testing.assert_allclose(np.asarray(by_eigh.residual), np.asarray(by_svd.residual), atol=1e-7)
    # and both against the normal equations in NumPy at the λ they chose
    np.testing.assert_allclose(
        np.asarray(by_eigh.residual), y - H @ np_ridge(H, y, float(by_eigh.lam)), atol=1e-9
    )


@pytest.mark.parametrize("ridge", ["gcv", 1e-3])
def test_eigh_path_float32_is_as_accurate_as_svd_path(ridge):
    H64, y64 = _symmetric_problem(np.float64)
    H32, y32 = jnp.asarray(H64, jnp.float32), jnp.asarray(y64, jnp.float32)
    by_svd = rbf.ridge_solve(H32, y32, ridge=ridge)
    by_eigh = rbf.ridge_solve(H32, y32, ridge=ridge, symmetric=True)
    assert by_eigh.weights.dtype == jnp.float32

    # each float32 fit against the float64 normal equations at its own λ
    def err(sol):
        ref = y64 - H64 @ np_ridge(H64, y64, float(sol.lam))
        return np.abs(np.asarray(sol.residual, np.float64) - ref).max()

    assert err(by_eigh) <= 3.0 * err(by_svd) + 1e-6
    np.testing.assert_allclose(float(by_eigh.gcv), float(by_svd.gcv), rtol=2e-2)


def test_symmetric_requires_square_design(noisy):
    x, y = noisy
    H = np_design("gaussian", x, x[:10], np.full(10, 0.3))
    with pytest.raises(ValueError, match="square"):
        rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), symmetric=True)


def test_common_radii_fit_uses_one_radius_and_matches_explicit_radius(franke289):
    x, y = franke289
    model = rbf.fit_multilevel(x, y, radii="common")
    r0 = np.asarray(model.radii)[0]
    D = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.testing.assert_allclose(r0, 0.5 * D.max(1).min(), rtol=1e-12)
    assert bool(model.converged)
    assert np.abs(np.asarray(model(x)) - y).max() <= 1e-8 * np.abs(y - y.mean()).max()
    explicit = rbf.fit_multilevel(x, y, radii=float(r0[0]))
    xq = grid(23)
    np.testing.assert_allclose(np.asarray(explicit(xq)), np.asarray(model(xq)), atol=1e-12)
    # the per-point SVD fit is a different, equally good interpolant
    rms = np.linalg.norm(np.asarray(model(grid(40)))[:, 0] - franke(*grid(40).T)) / 40
    assert rms < 3e-4


def test_grad_with_common_radius_on_grid_is_finite_and_matches_fd():
    """A square grid with one radius has many repeated eigenvalues; the JVP from the normal
    equations never divides by their differences. 169 points: the eigh path."""
    x = grid(13)
    y = np.sin(x[:, :1] * 3)
    loss = lambda yy, beta: jnp.sum(
        rbf.fit_multilevel(x, yy, kernel=PowerCauchy(beta), radii="common", ridge=1e-3,
                           max_levels=3)(x + 0.1) ** 2
    )  # fmt: skip
    gy, gb = jax.grad(loss, argnums=(0, 1))(jnp.asarray(y), jnp.asarray(1.2))
    assert np.all(np.isfinite(np.asarray(gy)))
    np.testing.assert_allclose(
        float(gb), float(_fd(lambda b: loss(jnp.asarray(y), b), 1.2, 1e-6)), rtol=1e-5
    )
    direction = jnp.asarray(np.random.default_rng(5).normal(size=y.shape))
    np.testing.assert_allclose(
        float(jnp.sum(gy * direction)),
        float(_fd(lambda t: loss(jnp.asarray(y) + t * direction, 1.2), 0.0, 1e-6)),
        rtol=1e-5,
    )


def test_grad_of_optimal_gcv_through_eigh_is_the_envelope_derivative():
    x = grid(13)
    y = franke(x[:, 0], x[:, 1])[:, None] + 0.01 * np.sin(40 * x[:, :1])
    score = lambda beta: rbf.fit_ridge(
        x, y, kernel=PowerCauchy(beta), radii="common", ridge="gcv"
    ).score[0]
    g = float(jax.grad(score)(jnp.asarray(1.3)))
    np.testing.assert_allclose(g, float(_fd(score, 1.3, 1e-4)), rtol=1e-3)


def test_common_radius_errors():
    x = np.random.default_rng(0).uniform(size=(6, 2))
    with pytest.raises(ValueError, match="unknown `radii='same'`"):
        rbf.fit_multilevel(x, np.ones(6), radii="same")
    with pytest.raises(ValueError, match="radii"):
        rbf.fit_multilevel(x, np.ones(6), radii=-1.0)


# ----------------------------------------------------------------------------- tuning


@pytest.fixture(scope="module")
def readme_problem():
    """The README's RBF example, in float32 as users get it."""
    with jax.enable_x64(False):
        x = np.random.default_rng(0).uniform(size=(68, 2)).astype(np.float32)
        y = np.c_[np.sin(3 * x[:, 0]), np.cos(2 * x[:, 1])].astype(np.float32)
    return x, y


@pytest.mark.parametrize("kernel", ["power_cauchy", "gaussian"])
def test_tune_kernel_converges_on_the_readme_example_float32(kernel, readme_problem):
    x, y = readme_problem
    with jax.enable_x64(False):
        k = PowerCauchy(jnp.asarray(1.0)) if kernel == "power_cauchy" else kernel
        tuned = rbf.tune_kernel(x, y, kernel=k)
        assert tuned.succeeded, tuned.message
        assert tuned.score.dtype == jnp.float32
        assert float(tuned.score) <= float(tuned.initial_score) * (1 + 1e-5)
        assert 1 / 8 <= float(tuned.radius_scale) <= 8 * (1 + 1e-6)
        assert "converged in" in repr(tuned)
        # the reported score is the GCV of a plain fit with the tuned kernel and radii
        again = rbf.fit_ridge(x, y, kernel=tuned.kernel, radii=tuned.radii, ridge="gcv")
        np.testing.assert_allclose(float(again.score[0]), float(tuned.score), rtol=1e-4)


def test_tune_kernel_not_converged_is_visible(readme_problem):
    x, y = readme_problem
    with jax.enable_x64(False):
        tuned = rbf.tune_kernel(x, y, kernel=PowerCauchy(jnp.asarray(1.0)), max_steps=2)
        assert not tuned.succeeded
        assert int(tuned.steps) == 2
        assert tuned.message.startswith("NOT converged after 2 steps")
        assert "NOT converged" in repr(tuned) and "maximum number of steps" in repr(tuned)
        with pytest.raises(RuntimeError, match="NOT converged after 2 steps"):
            rbf.tune_kernel(x, y, kernel=PowerCauchy(jnp.asarray(1.0)), max_steps=2, throw=True)


# ----------------------------------------------------------------------------- batches


def test_evaluate_batch_equals_vmap_and_loop_in_original_order():
    rng = np.random.default_rng(21)
    B, n = 7, 12
    x = rng.uniform(size=(B, n, 2))
    # problems of different difficulty, so that their level counts differ (every level of
    # step 7: with rejected levels skipped, all of these take two)
    y = np.stack([np.sin((1 + b) * x[b, :, :1]) for b in range(B)])
    xq = rng.uniform(size=(B, 30, 2))
    fit = lambda a, c: rbf.fit_multilevel(a, c, max_levels=8, skip_rejected=False)
    models = jax.vmap(fit)(x, y)
    assert len(set(np.asarray(models.n_levels).tolist())) > 1
    by_vmap = jax.vmap(lambda m, q: m(q))(models, xq)
    by_group = rbf.evaluate_batch(models, xq, group_size=3)  # 7 = 3 + 3 + 1 padded
    np.testing.assert_allclose(np.asarray(by_group), np.asarray(by_vmap), rtol=0, atol=1e-12)
    for b in (0, 4, 6):
        single = fit(x[b], y[b])(xq[b])
        np.testing.assert_allclose(np.asarray(by_group[b]), np.asarray(single), atol=1e-7)
    shared = rbf.evaluate_batch(models, xq[0], chunk_size=7)
    np.testing.assert_allclose(
        np.asarray(shared), np.asarray(jax.vmap(lambda m: m(xq[0]))(models)), atol=1e-12
    )


def test_evaluate_batch_errors(noisy):
    x, y = noisy
    model = rbf.fit_multilevel(x, y, max_levels=2)
    with pytest.raises(ValueError, match="batch of MultilevelRBF"):
        rbf.evaluate_batch(model, x)
    models = jax.vmap(lambda a, b: rbf.fit_multilevel(a, b, max_levels=2))(
        np.stack([x, x]), np.stack([y, y])
    )
    with pytest.raises(ValueError, match="group_size"):
        rbf.evaluate_batch(models, x, group_size=0)
    with pytest.raises(ValueError, match="chunk_size"):
        rbf.evaluate_batch(models, x, chunk_size=-1)
    with pytest.raises(ValueError, match=r"`xq` should have shape \(2, m, 2\)"):
        rbf.evaluate_batch(models, np.zeros((3, 5, 2)))


# ----------------------------------------------------------------------------- sparse compact


def _np_model_eval(name, model, xq):
    """Independent dense NumPy evaluation of a fitted model: Σ_l H_l(xq) W_l + ȳ."""
    c = np.asarray(model.centres, float) - np.asarray(model.x_shift, float)
    z = np.asarray(xq, float) - np.asarray(model.x_shift, float)
    w = np.where(np.asarray(model.mask)[None, :, None], np.asarray(model.weights, float), 0.0)
    out = sum(
        np_design(name, z, c, np.asarray(model.radii[lv], float)) @ w[lv]
        for lv in range(w.shape[0])
    )
    return out + np.asarray(model.y_shift, float)


def _compact_problem(dtype, n=150, m=700, seed=31):
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(n, 2)).astype(dtype)
    y = np.stack([franke(x[:, 0], x[:, 1]), np.sin(3 * x[:, 1])], axis=1).astype(dtype)
    xq = rng.uniform(-0.1, 1.1, size=(m, 2)).astype(dtype)
    return x, y, xq


@pytest.mark.parametrize("name", ["wendland_c0", "wendland_c2", "wendland_c4"])
@pytest.mark.parametrize("dtype, atol", [(np.float32, 2e-5), (np.float64, 1e-12)])
def test_sparse_compact_evaluation_equals_dense_and_numpy(name, dtype, atol):
    x, y, xq = _compact_problem(dtype)
    # every level of step 7, so that narrow levels exist, where the lists are used
    model = rbf.fit_multilevel(x, y, kernel=name, skip_rejected=False)
    assert model.num_levels >= 4
    sparse = model(xq, sparse=True)
    dense = model(xq, sparse=False)
    assert sparse.dtype == dense.dtype == dtype
    scale = np.abs(np.asarray(dense)).max()
    np.testing.assert_allclose(np.asarray(sparse), np.asarray(dense), rtol=0, atol=atol * scale)
    ref = _np_model_eval(name, model, xq)
    np.testing.assert_allclose(np.asarray(sparse), ref, rtol=0, atol=atol * scale)
    odd = model(
        xq[:101], chunk_size=16, neighbours=5, sparse=True
    )  # padded last chunk, short lists
    np.testing.assert_allclose(np.asarray(odd), ref[:101], rtol=0, atol=atol * scale)


class _LeakyCompact(rbf.AbstractKernel):
    """Claims compact support but does not vanish outside it: the sparse path then gives a
    different answer from the dense one, which shows which path ran."""

    compact = True

    def __call__(self, r, radius):
        q = r / radius
        return np.float32(0.01) + jnp.maximum(1.0 - q, 0.0) ** 4 * (4.0 * q + 1.0)


def test_sparse_lists_are_used_and_overflow_falls_back_to_dense():
    x, y, xq = _compact_problem(np.float64)
    model = rbf.fit_multilevel(x, y, kernel=rbf.WendlandC2(), max_levels=8)
    # Unit weights at every level, so that each dropped (leaking) pair shows by 0.01.
    leaky = eqx.tree_at(
        lambda m: (m.kernel, m.weights, m.active),
        model,
        (_LeakyCompact(), jnp.ones_like(model.weights), jnp.ones_like(model.active)),
    )
    dense = np.asarray(leaky(xq, sparse=False))
    # Narrow levels use the lists: the leak outside the support is dropped there.
    assert np.abs(np.asarray(leaky(xq, sparse=True)) - dense).max() > 1e-3
    # Automatic choice: one model with fewer than 256 centres is evaluated densely.
    np.testing.assert_allclose(np.asarray(leaky(xq)), dense, rtol=0, atol=1e-12)
    # One chunk holding every query: its box contains the centres, every list overflows and
    # every level falls back to dense evaluation, which keeps every neighbour.
    np.testing.assert_allclose(
        np.asarray(leaky(xq, chunk_size=len(xq), sparse=True)), dense, rtol=0, atol=1e-12
    )
    # Lists as wide as the network: sparse is pointless and the dense path runs.
    np.testing.assert_allclose(
        np.asarray(leaky(xq, neighbours=len(x), sparse=True)), dense, rtol=0, atol=1e-12
    )
    # A global kernel has no support radius: `sparse=True` evaluates it densely.
    gauss = rbf.fit_multilevel(x, y, max_levels=4)
    np.testing.assert_array_equal(
        np.asarray(gauss(xq, sparse=True)), np.asarray(gauss(xq, sparse=False))
    )


@pytest.mark.parametrize("dtype, atol", [(np.float32, 2e-5), (np.float64, 1e-12)])
def test_sparse_under_vmap_with_masks_equals_dense(dtype, atol):
    rng = np.random.default_rng(32)
    B, n = 5, 90
    x = rng.uniform(size=(B, n, 2)).astype(dtype)
    y = np.sin((2 + np.arange(B))[:, None, None] * x[..., :1]).astype(dtype)
    mask = np.ones((B, n), bool)
    for b in range(B):
        mask[b, n - 9 * b :] = False
    x[~mask] = np.nan  # hidden rows may hold anything
    xq = rng.uniform(size=(B, 300, 2)).astype(dtype)
    fit = lambda a, c, mk: rbf.fit_multilevel(a, c, kernel="wendland_c4", mask=mk)
    models = jax.vmap(fit)(x, y, mask)
    dense = np.asarray(jax.vmap(lambda m, q: m(q, sparse=False))(models, xq))
    sparse = np.asarray(jax.vmap(lambda m, q: m(q, sparse=True))(models, xq))
    grouped = np.asarray(rbf.evaluate_batch(models, xq, group_size=2))
    grouped_dense = np.asarray(rbf.evaluate_batch(models, xq, group_size=2, sparse=False))
    scale = np.abs(dense).max()
    for got in (sparse, grouped, grouped_dense):
        np.testing.assert_allclose(got, dense, rtol=0, atol=atol * scale)
    for b in (0, 4):  # and against an independent NumPy evaluation of each masked model
        one = jax.tree.map(lambda a, b=b: a[b] if eqx.is_array(a) else a, models)
        ref = _np_model_eval("wendland_c4", one, xq[b])
        np.testing.assert_allclose(sparse[b], ref, rtol=0, atol=atol * scale)


def test_sparse_option_errors(noisy):
    x, y = noisy
    model = rbf.fit_multilevel(x, y, kernel="wendland_c2", max_levels=2)
    with pytest.raises(ValueError, match="`sparse` should be None, True or False"):
        model(x, sparse="yes")
    with pytest.raises(ValueError, match="`neighbours` should be ≥ 1"):
        model(x, neighbours=0)
    with pytest.raises(ValueError, match="`neighbours` should be a positive int"):
        model(x, neighbours=2.5)
    models = jax.vmap(lambda a, b: rbf.fit_multilevel(a, b, max_levels=2))(
        np.stack([x, x]), np.stack([y, y])
    )
    with pytest.raises(ValueError, match="`neighbours` should be ≥ 1"):
        rbf.evaluate_batch(models, x, neighbours=-3)


@pytest.mark.parametrize("d", [1, 3])
def test_sparse_equals_dense_in_other_dimensions(d):
    rng = np.random.default_rng(33 + d)
    x = rng.uniform(size=(120, d))
    y = np.sin(3 * x[:, :1]) + x[:, -1:] ** 2
    model = rbf.fit_multilevel(x, y, kernel="wendland_c2")
    xq = rng.uniform(size=(257, d))
    dense = np.asarray(model(xq, sparse=False))
    np.testing.assert_allclose(
        np.asarray(model(xq, chunk_size=16, sparse=True)), dense, rtol=0, atol=1e-12
    )
    assert model(np.zeros((0, d))).shape == (0, 1)


# ----------------------------------------------------------------------------- Cholesky, diagonal


@pytest.mark.parametrize("kernel", ["gaussian", "wendland_c4"])
@pytest.mark.parametrize("lam", [1e-3, 1e-7])
def test_cholesky_fixed_lambda_matches_svd_and_numpy(noisy, kernel, lam):
    x, y = noisy
    radii = np.linspace(0.3, 0.6, len(x))  # per-centre radii: H is not symmetric
    H = np_design(kernel, x, x, radii)
    by_chol = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=lam, solver="cholesky")
    by_svd = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=lam, solver="svd")
    solve = lambda h, yy: rbf.ridge_solve(h, yy, ridge=lam, solver="cholesky").weights
    jaxpr = str(jax.make_jaxpr(solve)(H, y))
    assert "cholesky" in jaxpr and "svd" not in jaxpr
    np.testing.assert_allclose(float(by_chol.lam), float(by_svd.lam), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(by_chol.residual), np.asarray(by_svd.residual), atol=1e-9)
    np.testing.assert_allclose(np.asarray(by_chol.weights), np_ridge(H, y, lam), rtol=1e-5)
    for field in ("gcv", "loocv", "gamma"):
        np.testing.assert_allclose(
            float(getattr(by_chol, field)), float(getattr(by_svd, field)), rtol=1e-7
        )
    np.testing.assert_allclose(float(by_chol.loocv), np_loocv_brute(H, y, lam), rtol=1e-6)


@pytest.mark.parametrize("dtype, atol", [(np.float32, 2e-4), (np.float64, 1e-6)])
def test_cholesky_at_the_lambda_floor_agrees_with_svd(noisy, dtype, atol):
    x, y = noisy
    # A wide Gaussian: cond(H) far beyond 1/eps, so λ = 0 is floored at eps^¾·s_max².
    H = jnp.asarray(np_design("gaussian", x, x, np.full(len(x), 0.8)), dtype)
    Y = jnp.asarray(y, dtype)
    by_chol = rbf.ridge_solve(H, Y, ridge=0.0, solver="cholesky")
    by_svd = rbf.ridge_solve(H, Y, ridge=0.0, solver="svd")
    # The power iteration's s_max² agrees with the SVD's, so both floor λ at the same value.
    np.testing.assert_allclose(float(by_chol.lam), float(by_svd.lam), rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(by_chol.weights)))
    # cond(HᵀH + λI) ≈ 1/floor costs accuracy only in the directions λ barely fits: the
    # residuals (≈ 0.1 here, noisy data) agree to ≈ eps^¼ · ‖Y‖.
    np.testing.assert_allclose(
        np.asarray(by_chol.residual), np.asarray(by_svd.residual), rtol=0, atol=atol
    )
    np.testing.assert_allclose(float(by_chol.gamma), float(by_svd.gamma), rtol=1e-3)


@pytest.mark.parametrize(
    "dtype, atol, kernel", [(np.float32, 5e-4, "wendland_c4"), (np.float64, 1e-9, "gaussian")]
)
def test_multilevel_cholesky_matches_svd_under_vmap_with_masks(dtype, atol, kernel):
    rng = np.random.default_rng(5)
    B, n = 3, 20
    x = rng.uniform(size=(B, n, 2)).astype(dtype)
    y = np.stack([np.sin(3 * x[..., 0]) * x[..., 1], np.cos(2 * x[..., 1])], axis=-1).astype(dtype)
    mask = np.arange(n)[None, :] < np.array([20, 15, 9])[:, None]
    xq = rng.uniform(size=(50, 2)).astype(dtype)

    def one(solver):
        def f(xb, yb, mb):
            model = rbf.fit_multilevel(
                xb, yb, mask=mb, kernel=kernel, ridge=1e-4, solver=solver, max_levels=6
            )
            return model(xq), model.n_levels, model.gamma

        return jax.jit(jax.vmap(f))(x, y, mask)

    out_c, lev_c, gam_c = one("cholesky")
    out_s, lev_s, gam_s = one("svd")
    assert out_c.dtype == dtype
    np.testing.assert_array_equal(np.asarray(lev_c), np.asarray(lev_s))
    np.testing.assert_allclose(np.asarray(out_c), np.asarray(out_s), rtol=0, atol=atol)
    np.testing.assert_allclose(np.asarray(gam_c), np.asarray(gam_s), rtol=1e-3, atol=1e-3)
    # and exact at the data points, like the SVD fit
    model = rbf.fit_multilevel(x[0], y[0], kernel=kernel, ridge=1e-4, solver="cholesky")
    assert bool(model.converged)


def test_cholesky_gradient_matches_svd_gradient(noisy):
    x, y = noisy
    xj, yj = jnp.asarray(x), jnp.asarray(y)
    radii = jnp.linspace(0.3, 0.6, len(x))

    def loss(scale, solver):
        H = rbf.design_matrix(rbf.Gaussian(), xj, xj, radii * scale)
        sol = rbf.ridge_solve(H, yj, ridge=1e-3, solver=solver)
        return jnp.sum(sol.weights**2) + sol.gcv + sol.gamma

    s0 = jnp.asarray(0.7)
    grad = eqx.filter_jit(jax.grad(loss))
    g_chol = grad(s0, "cholesky")
    g_svd = grad(s0, "svd")  # the custom JVP of the SVD path
    f = eqx.filter_jit(loss)
    fd = (f(s0 + 1e-6, "svd") - f(s0 - 1e-6, "svd")) / 2e-6
    assert np.isfinite(float(g_chol))
    np.testing.assert_allclose(float(g_chol), float(g_svd), rtol=1e-6)
    np.testing.assert_allclose(float(g_chol), float(fd), rtol=1e-4)


@pytest.mark.parametrize("ridge", ["gcv", 1e-3])
def test_diagonal_level_skips_lapack_and_matches_svd(ridge):
    x = grid(8)
    y = franke(x[:, 0], x[:, 1])[:, None]
    H = np_design("gaussian", x, x, np.full(len(x), 0.01))  # spacing 1/7: exp(-204) off-diagonal
    solve = eqx.filter_jit(rbf.ridge_solve)
    auto = solve(jnp.asarray(H), jnp.asarray(y), ridge=ridge)
    ref = solve(jnp.asarray(H), jnp.asarray(y), ridge=ridge, solver="svd")
    # (GCV is flat here, and its value at λ ≈ 1e-12 carries rounding of eps/λ: rtol 1e-3.)
    np.testing.assert_allclose(float(auto.gcv), float(ref.gcv), rtol=1e-3)
    lam = float(auto.lam)
    np.testing.assert_allclose(np.asarray(auto.weights), y / (1.0 + lam), rtol=1e-14)
    if ridge == "gcv":
        # GCV is flat for H = I; the exact diagonal breaks the tie at the floor (interpolation).
        # (golden-section refinement may leave it anywhere in the first grid step, < 2× the floor)
        floor = rbf._ridge.lambda_floor_rel(np.float64)
        assert floor * (1 - 1e-9) <= lam <= 2.0 * floor
    else:
        np.testing.assert_allclose(np.asarray(auto.weights), np.asarray(ref.weights), rtol=1e-14)


def test_nearly_diagonal_design_keeps_the_dense_factorisation():
    x = grid(8)
    y = franke(x[:, 0], x[:, 1])[:, None]
    H = np.eye(len(x))
    H[0, 1] = 1e-10  # above rounding: the shortcut must not be taken
    assert not bool(rbf._ridge._is_numerically_diagonal(jnp.asarray(H)))
    assert bool(rbf._ridge._is_numerically_diagonal(jnp.asarray(np.diag(np.linspace(1, 2, 64)))))
    auto = rbf.ridge_solve(jnp.asarray(H), jnp.asarray(y), ridge=1e-3)
    np.testing.assert_allclose(
        np.asarray(auto.weights), np_ridge(H, y, 1e-3), rtol=1e-12, atol=1e-14
    )


@pytest.mark.usefixtures("unchecked")  # the library's own messages
def test_solver_errors(noisy):
    x, y = noisy
    with pytest.raises(ValueError, match="unknown `solver='qr'`"):
        rbf.fit_multilevel(x, y, solver="qr")
    with pytest.raises(ValueError, match="needs a fixed λ"):
        rbf.fit_multilevel(x, y, solver="cholesky")
    H = jnp.asarray(np_design("gaussian", x, x, np.full(len(x), 0.3)))
    with pytest.raises(ValueError, match="unknown `solver="):
        rbf.ridge_solve(H, jnp.asarray(y), solver="lu")
    with pytest.raises(ValueError, match="needs a fixed λ"):
        rbf.ridge_solve(H, jnp.asarray(y), ridge="loocv", solver="cholesky")
