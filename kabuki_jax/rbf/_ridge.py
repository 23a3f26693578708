"""Single-level ridge RBF fit through the SVD of the design matrix, with λ selection.

Implements the ridge regression of the paper's §3.1 — minimise ‖Y − HW‖² + λ‖W‖² with the
design matrix H_ij = h_j(x_i) — and the λ criteria of M. Orr, *Introduction to Radial Basis
Function Networks* (1996), §5–6: generalised cross-validation (Golub, Heath & Wahba 1979),
Orr's global-ridge re-estimation and leave-one-out cross-validation.

Why the SVD: the normal equations (HᵀH + λI)W = HᵀY have cond(HᵀH) = cond(H)², which for wide
kernels is far beyond float64. With H = U S Vᵀ the weights are W = V diag(s/(s² + λ)) UᵀY,
and every criterion is a cheap O(p) function of λ once the SVD is known, so λ can be searched
on a grid and refined without refactorising. A symmetric H (centres at the data points with one
common radius) is factorised by ``eigh`` instead, 2–3× cheaper: its eigendecomposition is an
SVD up to signs, so the same formulas apply.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from equinox.internal import unvmap_all, unvmap_any
from jaxtyping import Array, ArrayLike, Bool, Float, Real

from ._kernels import AbstractKernel, safe_sqrt

__all__ = [
    "RIDGE_METHODS",
    "RIDGE_SOLVERS",
    "RidgeSolution",
    "design_matrix",
    "gcv_score",
    "loocv_score",
    "pairwise_distances",
    "ridge_solve",
    "squared_distances",
]

RIDGE_METHODS = ("gcv", "global_ridge", "loocv")
RidgeMethod = Literal["gcv", "global_ridge", "loocv"] | float | Real[ArrayLike, ""]
RIDGE_SOLVERS = ("auto", "svd", "cholesky")
RidgeSolver = Literal["auto", "svd", "cholesky"]

_GRID_SIZE = 48
_GOLDEN_STEPS = 48
_FIXED_POINT_STEPS = 400
_LAMBDA_HI = 1e2  # upper end of the λ search, relative to s_max²
_SVD_SMALL = jax.lax.linalg.SvdAlgorithm.QR
_SVD_LARGE = jax.lax.linalg.SvdAlgorithm.DEFAULT
_SVD_SMALL_MAX = 160
_POWER_STEPS = 32  # power iterations for s_max² in the Cholesky solve
_UNROLL_DIMS = 8  # squared distances sum up to this many input dimensions one by one


def lambda_floor_rel(dtype) -> float:
    """The smallest λ allowed, relative to s_max².

    On noise-free data GCV drives λ towards 0 (λ ≈ 1e-29 was seen at N = 289), where the solve
    is as ill-conditioned as H itself. The floor bounds the gain s/(s² + λ) ≤ 1/(2√λ); eps^¾
    gives ≈ 2e-12 in float64 and ≈ 6e-6 in float32.
    """
    return float(jnp.finfo(dtype).eps) ** 0.75


def squared_distances(
    a: Float[ArrayLike, "m d"], b: Float[ArrayLike, "n d"]
) -> Float[Array, "m n"]:
    """Squared Euclidean distances between the rows of ``a`` and ``b``.

    Differences are formed explicitly rather than as |a|² + |b|² − 2a·b: d is at most a few,
    so this costs no more, and a point that coincides with a centre gets an exact 0 (the
    matmul form leaves ~eps·|a|² there, which spoils exactness at the data points).
    """
    a, b = jnp.asarray(a), jnp.asarray(b)
    d = a.shape[-1]
    if d == 0 or d > _UNROLL_DIMS:
        diff = a[:, None, :] - b[None, :, :]
        return jnp.sum(diff * diff, axis=-1)
    # A few input dimensions are summed one by one: XLA's CPU reduction over a trailing axis
    # of 2 or 3 elements is not vectorised, and it made 5,000 × 68 distances in 2-D take
    # 3.3 ms, against 0.17 ms for this form (a jitted exp of the same size: 0.3 ms), most of
    # the evaluation of a 68-point model. Same sums, in the same order.
    out = None
    for k in range(d):
        diff = a[:, None, k] - b[None, :, k]
        out = diff * diff if out is None else out + diff * diff
    return out


def pairwise_distances(
    a: Float[ArrayLike, "m d"], b: Float[ArrayLike, "n d"]
) -> Float[Array, "m n"]:
    """Euclidean distances between the rows of ``a`` and ``b`` (see ``squared_distances``).
    The square root has a zero derivative at 0 instead of a NaN, so gradients pass through
    centres."""
    return safe_sqrt(squared_distances(a, b))


def design_matrix(
    kernel: AbstractKernel,
    x: Float[ArrayLike, "p d"],
    centres: Float[ArrayLike, "m d"],
    radii: Float[ArrayLike, " m"],
) -> Float[Array, "p m"]:
    """H_ij = h(‖x_i − c_j‖; ρ_j): one column per centre, each with its own radius (§3.1)."""
    return kernel.of_squared(squared_distances(x, centres), radii[None, :])


class RidgeSolution(eqx.Module):
    """The result of one ridge solve.

    Attributes
    ----------
    weights : (m, k) output weights W.
    lam : the λ used (after the floor).
    score : the value of the selection criterion at ``lam`` (GCV, or LOOCV for "loocv"; GCV
        for "global_ridge" and a fixed λ).
    gcv, loocv : both criteria at ``lam``.
    gamma : the effective number of parameters γ = p − tr(P) (Orr eq. 4.10).
    residual : (p, k) Y − HW at the data points.
    at_upper : whether λ was chosen at the top of its search range (100·s_max²): the criterion
        would rather not fit at all (always False for a fixed λ).
    """

    weights: Float[Array, "m k"]
    lam: Float[Array, ""]
    score: Float[Array, ""]
    gcv: Float[Array, ""]
    loocv: Float[Array, ""]
    gamma: Float[Array, ""]
    residual: Float[Array, "p k"]
    at_upper: Bool[Array, ""]


class _Spectrum(NamedTuple):
    mu: Array  # (m,) squared singular values
    yhat: Array  # (m,) ‖u_iᵀY‖²
    yhat_out: Array  # ‖Y‖² outside range(U)
    n: Array  # number of valid data points
    n_identity: Array  # decoupled identity rows standing in for masked points (μ = 1)


def _sse(sp: _Spectrum, lam):
    return jnp.sum(lam * lam * sp.yhat / (lam + sp.mu) ** 2) + sp.yhat_out


def _gamma(sp: _Spectrum, lam):
    return jnp.sum(sp.mu / (lam + sp.mu)) - sp.n_identity / (1.0 + lam)


def _gcv_spectral(sp: _Spectrum, lam):
    """GCV(λ) = p · sse / (p − γ)² on the SVD (Orr eq. 5.2 with eq. 4.10)."""
    return sp.n * _sse(sp, lam) / (sp.n - _gamma(sp, lam)) ** 2


def _loocv_spectral(U, sp: _Spectrum, UtY, Y, valid, lam):
    """LOOCV(λ) = mean_i ‖(PY)_i / P_ii‖² with P = I − U diag(μ/(μ + λ)) Uᵀ."""
    f = sp.mu / (sp.mu + lam)
    py = Y - U @ (f[:, None] * UtY)
    pii = 1.0 - jnp.sum(U * U * f[None, :], axis=1)
    pii = jnp.where(valid, pii, 1.0)
    e = py / pii[:, None]
    return jnp.sum(jnp.where(valid[:, None], e * e, 0.0)) / sp.n


def _golden_min(f, lo, hi, steps):
    """Golden-section minimisation of a scalar function on [lo, hi] (a fixed step count keeps
    it vmap-safe)."""
    g = (jnp.sqrt(5.0) - 1.0) / 2.0

    def body(_, state):
        a, b = state
        c = b - g * (b - a)
        d = a + g * (b - a)
        left = f(c) < f(d)
        return jnp.where(left, a, c), jnp.where(left, d, b)

    a, b = jax.lax.fori_loop(0, steps, body, (lo, hi))
    return 0.5 * (a + b)


def _grid_then_golden(f, log_lo, log_hi, dtype):
    grid = jnp.linspace(log_lo, log_hi, _GRID_SIZE, dtype=dtype)
    values = jax.vmap(f)(grid)
    values = jnp.where(jnp.isfinite(values), values, jnp.inf)
    i = jnp.argmin(values)
    step = grid[1] - grid[0]
    best = _golden_min(f, grid[i] - step, grid[i] + step, _GOLDEN_STEPS)
    best = jnp.clip(best, log_lo, log_hi)
    # The bracket may straddle the range ends; keep the grid point if refinement got worse.
    return jnp.where(f(best) <= values[i], best, grid[i])


def _global_ridge(sp: _Spectrum, log_lo, log_hi, log_start, dtype):
    """Orr's global-ridge re-estimation: the fixed point of dGCV/dλ = 0,
    λ ← sse · Σ μ/(λ+μ)² / [(p − γ) · Σ μ ŷ/(λ+μ)³]   (Orr 1996, eq. 6.4),
    iterated in log λ. After a few plain steps each update is the geometric mean of the last
    two values, which damps the two-cycles seen on noise-free data."""
    tol = 10.0 * jnp.finfo(dtype).eps ** 0.5

    def update(log_lam):
        lam = jnp.exp(log_lam)
        num = _sse(sp, lam) * jnp.sum(sp.mu / (lam + sp.mu) ** 2)
        den = (sp.n - _gamma(sp, lam)) * jnp.sum(sp.mu * sp.yhat / (lam + sp.mu) ** 3)
        new = jnp.log(jnp.maximum(num, 0.0)) - jnp.log(jnp.maximum(den, 0.0))
        new = jnp.where(jnp.isfinite(new), new, log_lo)
        return jnp.clip(new, log_lo, log_hi)

    def cond(state):
        i, _, delta = state
        return (i < _FIXED_POINT_STEPS) & (delta > tol)

    def body(state):
        i, log_lam, _ = state
        new = update(log_lam)
        new = jnp.where(i < 8, new, 0.5 * (new + log_lam))
        return i + 1, new, jnp.abs(new - log_lam)

    init = (jnp.asarray(0), log_start, jnp.asarray(jnp.inf, dtype))
    _, log_lam, _ = jax.lax.while_loop(cond, body, init)
    return log_lam


@jax.custom_jvp
def _ridge_fit(H, Y, lam, U, s, Vt):
    """W = (HᵀH + λI)⁻¹ HᵀY = V diag(s/(s² + λ)) UᵀY and the hat diagonal diag(HB), with
    B = (HᵀH + λI)⁻¹ Hᵀ, from the SVD H = U S Vᵀ (or the eigendecomposition of a symmetric H,
    in SVD form). Both cost O(n²k): B itself is never formed here.

    The derivative is taken from the normal equations, dB = A⁻¹[dHᵀ(I − HB) − Hᵀ dH B − dλ B],
    with A⁻¹ = V diag(1/(s² + λ)) Vᵀ. Differentiating the SVD (or eigh) factors instead would
    divide by s_i² − s_j², which is infinite for the repeated singular values that symmetric
    point sets (grids, mirrored faces) produce. U, s, Vt are treated as constants.
    """
    g = s / (s * s + lam)
    W = Vt.T @ (g[:, None] * (U.T @ Y))
    # diag(H B) = Σ_k U_ik s_k g_k U_ik, because H B = U diag(s g) Uᵀ.
    hb_diag = (U * U) @ (s * g)
    return W, hb_diag


@_ridge_fit.defjvp
def _ridge_fit_jvp(primals, tangents):
    H, Y, lam, U, s, Vt = primals
    dH, dY, dlam, *_ = tangents
    W, hb_diag = _ridge_fit(H, Y, lam, U, s, Vt)
    g = s / (s * s + lam)
    B = (Vt.T * g[None, :]) @ U.T

    def a_inv(Z):
        return Vt.T @ ((Vt @ Z) / (s * s + lam)[:, None])

    p = H.shape[0]
    dB = a_inv(dH.T @ (jnp.eye(p, dtype=H.dtype) - H @ B) - H.T @ (dH @ B) - dlam * B)
    dW = dB @ Y + B @ dY
    d_hb = jnp.sum(dH * B.T, axis=1) + jnp.sum(H * dB.T, axis=1)
    return (W, hb_diag), (dW, d_hb)


def _svd_form_eigh(H):
    """The SVD of a symmetric H from its eigendecomposition H = Q Λ Qᵀ: s = |Λ|, V = Q and
    U = Q sign(Λ). ``eigh`` is 2–3× cheaper than an SVD at the same size; the singular values
    (and so every criterion) are the same numbers."""
    lam, Q = jnp.linalg.eigh(H, symmetrize_input=True)
    sign = jnp.where(lam < 0, -1.0, 1.0).astype(H.dtype)
    return Q * sign[None, :], jnp.abs(lam), Q.T


def _is_numerically_diagonal(H):
    """Whether the off-diagonal part of a square H is below rounding: ‖H − diag(H)‖_F ≤
    eps · max|H_ii|. LAPACK's own SVD has a backward error of order n·eps·‖H‖₂, so for such an
    H the exact SVD of its diagonal is as accurate an SVD of H as LAPACK would return."""
    n = H.shape[0]
    d = jnp.diagonal(H)
    off = jnp.where(jnp.eye(n, dtype=bool), 0.0, H)
    eps = jnp.finfo(H.dtype).eps
    return jnp.sum(off * off) <= (eps * jnp.max(jnp.abs(d))) ** 2


def _svd_form_diagonal(H):
    """The SVD of a diagonal H: s = |d|, U = sign(d) (as a diagonal matrix), V = I."""
    n = H.shape[0]
    d = jnp.diagonal(H)
    eye = jnp.eye(n, dtype=H.dtype)
    sign = jnp.where(d < 0, -1.0, 1.0).astype(H.dtype)
    return eye * sign[None, :], jnp.abs(d), eye


def _factorise(Hs, symmetric, solver):
    """U, s, Vᵀ of H (an SVD, or eigh in SVD form for a symmetric H).

    With ``solver="auto"`` a square H whose off-diagonal part is below rounding (the narrowest
    levels of a multilevel fit, whose kernels no longer reach the next point) skips LAPACK: its
    SVD is its diagonal. ``unvmap_all`` keeps the choice a real branch under ``vmap`` (taken
    only when every problem batched together is diagonal)."""
    p, m = Hs.shape

    def dense(H):
        if symmetric and p > _SVD_SMALL_MAX:
            # eigh (LAPACK syevd) is divide-and-conquer too: measured on the shared 2-core CPU
            # it beat the SVD 2–3× at N ≥ 289 but lost to gesvd at 68 × 68 (3.5–9 ms against
            # 2 ms).
            return _svd_form_eigh(H)
        # Small matrices (a face's few dozen points) use the QR-iteration SVD (LAPACK gesvd):
        # on a busy 2-core CPU divide-and-conquer (gesdd) swung between 0.5 and 300 ms at
        # 68 × 68, while gesvd stayed under 1 ms. Large ones keep gesdd, which is 3–30×
        # faster from N ≈ 300 on.
        if max(p, m) <= _SVD_SMALL_MAX:
            return jax.lax.linalg.svd(H, full_matrices=False, algorithm=_SVD_SMALL)
        U, s, Vt = jax.lax.linalg.svd(H, full_matrices=False, algorithm=_SVD_LARGE)
        # gesdd can fail to converge (JAX then returns NaN): seen once at N = 1089 on a level
        # whose singular values all lay within 1 ± 6e-9. Fall back to gesvd, which is slower
        # but robust; the branch costs nothing when gesdd succeeded.
        failed = unvmap_any(~jnp.all(jnp.isfinite(s)))
        return jax.lax.cond(
            failed,
            lambda h: jax.lax.linalg.svd(h, full_matrices=False, algorithm=_SVD_SMALL),
            lambda h: (U, s, Vt),
            H,
        )

    if solver == "auto" and p == m:
        return jax.lax.cond(unvmap_all(_is_numerically_diagonal(Hs)), _svd_form_diagonal, dense, Hs)
    return dense(Hs)


def _top_singular_value_sq(HtH):
    """s_max² of H by power iteration on HᵀH (it converges from below; the start vector of
    ones suits positive kernels, whose leading singular vector is positive). The derivative is
    vᵀ d(HᵀH) v at the converged vector v, as for the exact s_max²."""
    m = HtH.shape[0]
    A = jax.lax.stop_gradient(HtH)

    def body(_, v):
        w = A @ v
        return w / jnp.maximum(jnp.linalg.norm(w), jnp.finfo(A.dtype).tiny)

    v0 = jnp.full((m,), 1.0 / jnp.sqrt(m), dtype=A.dtype)
    v = jax.lax.stop_gradient(jax.lax.fori_loop(0, _POWER_STEPS, body, v0))
    return v @ HtH @ v


def _cholesky_fit(H, Y, ridge, rel_floor):
    """The ridge solve at a fixed λ by Cholesky: L Lᵀ = HᵀH + λI, W = L⁻ᵀL⁻¹HᵀY, and the hat
    diagonal diag(H A⁻¹ Hᵀ) as the squared column norms of L⁻¹Hᵀ (Orr 1996, eq. 4.5).

    About (1 + 1/3 + 1)·m³ flops against the SVD's ≈ 10 m³, and batched Cholesky vectorises
    well under vmap. It forms HᵀH, whose condition number is cond(H)²: the λ floor (relative
    to s_max²) bounds cond(HᵀH + λI) by 1/floor (eps^-¾: 5e11 in float64, 2e5 in float32), so
    the factorisation cannot break down, but directions with s_i² ≲ λ get weights accurate
    only to about eps/floor = eps^¼ relative. JAX differentiates this path directly (Cholesky
    has no trouble with repeated eigenvalues)."""
    HtH = H.T @ H
    s_top2 = _top_singular_value_sq(HtH)
    lam = jnp.maximum(jnp.asarray(ridge, dtype=H.dtype), rel_floor * s_top2)
    m = HtH.shape[0]
    L = jnp.linalg.cholesky(HtH + lam * jnp.eye(m, dtype=H.dtype))
    W = jax.scipy.linalg.cho_solve((L, True), H.T @ Y)
    B = jax.scipy.linalg.solve_triangular(L, H.T, lower=True)
    return W, jnp.sum(B * B, axis=0), lam


def ridge_solve(
    H: Float[ArrayLike, "p m"],
    Y: Float[ArrayLike, "p k"],
    *,
    ridge: RidgeMethod = "gcv",
    valid: Bool[ArrayLike, " p"] | None = None,
    lambda_floor: Float[ArrayLike, ""] | None = None,
    symmetric: bool = False,
    solver: RidgeSolver = "auto",
) -> RidgeSolution:
    """Solve (HᵀH + λI)W = HᵀY through the SVD of H (or, for a symmetric H, its
    eigendecomposition), choosing λ by ``ridge``.

    Parameters
    ----------
    H : (p, m) design matrix, p ≥ m.
    Y : (p, k) targets.
    ridge : "gcv" (grid over log λ, then golden-section refinement), "global_ridge" (Orr's
        fixed point), "loocv", or a fixed λ ≥ 0.
    valid : (p,) mask. Rows that are not valid must have been decoupled by the caller as
        identity rows and columns with zero targets (see ``fit_multilevel``); they are
        removed from p and γ exactly.
    lambda_floor : smallest λ relative to s_max² (default eps^¾ of the dtype).
    symmetric : H is square and symmetric (centres at the data points with one common radius),
        so above 160 rows ``eigh`` replaces the SVD: H = QΛQᵀ is an SVD with s = |Λ|, V = Q,
        U = Q sign(Λ), and every criterion and the weights follow from Λ and QᵀY unchanged.
    solver : "auto" (default): the SVD, or eigh as above, except that a square H whose
        off-diagonal part is below rounding is factorised exactly as its diagonal; "svd": always
        the dense SVD/eigh (the reference); "cholesky": a fixed λ only, solved by Cholesky of
        HᵀH + λI (≈ 4–8× fewer flops than the SVD; see ``_cholesky_fit`` for its accuracy).

    Notes
    -----
    The selected λ/s_max² is held constant under differentiation (``stop_gradient``). At an
    interior minimum of the criterion this is exact for the criterion's own value (envelope
    theorem), and at the floor it is exact because the floor is a fixed λ/s_max², so
    ``jax.grad`` of ``score`` is the true gradient of the optimal GCV/LOOCV; derivatives of
    the weights treat λ/s_max² as fixed. A fixed float λ is differentiated normally.
    """
    p = H.shape[0]
    dtype = H.dtype
    if valid is None:
        valid = jnp.ones((p,), dtype=bool)
    n = jnp.sum(valid).astype(dtype)
    n_identity = p - n
    rel_floor = lambda_floor_rel(dtype) if lambda_floor is None else lambda_floor

    if solver not in RIDGE_SOLVERS:
        raise ValueError(f"unknown `solver={solver!r}`; expected one of {RIDGE_SOLVERS}")
    if symmetric and H.shape[0] != H.shape[1]:
        raise ValueError(f"`symmetric=True` needs a square H, got shape {tuple(H.shape)}")
    if solver == "cholesky":
        if isinstance(ridge, str):
            raise ValueError(
                f"`solver='cholesky'` needs a fixed λ (`ridge` a float), got `ridge={ridge!r}`: "
                "GCV, global ridge and LOOCV search λ on the SVD's spectrum"
            )
        W, hb_diag, lam = _cholesky_fit(H, Y, ridge, rel_floor)
        return _solution(H, Y, W, hb_diag, lam, valid, n, n_identity, ridge, False)

    Hs, Ys = jax.lax.stop_gradient(H), jax.lax.stop_gradient(Y)
    U, s, Vt = _factorise(Hs, symmetric, solver)
    UtY = U.T @ Ys
    yhat = jnp.sum(UtY * UtY, axis=1)
    yhat_out = jnp.maximum(jnp.sum(Ys * Ys) - jnp.sum(yhat), 0.0)
    mu = s * s
    sp = _Spectrum(mu, yhat, yhat_out, n, n_identity)
    s_max2 = jnp.max(mu)  # eigh's |Λ| are not sorted
    floor = rel_floor * s_max2
    log_lo = jnp.log(floor)
    log_hi = jnp.log(_LAMBDA_HI * s_max2)

    gcv_log = lambda t: _gcv_spectral(sp, jnp.exp(t))
    if isinstance(ridge, str):
        if ridge == "gcv":
            lam = jnp.exp(_grid_then_golden(gcv_log, log_lo, log_hi, dtype))
        elif ridge == "global_ridge":
            coarse = jnp.linspace(log_lo, log_hi, 16, dtype=dtype)
            start = coarse[jnp.argmin(jax.vmap(gcv_log)(coarse))]
            lam = jnp.exp(_global_ridge(sp, log_lo, log_hi, start, dtype))
        elif ridge == "loocv":
            loo_log = lambda t: _loocv_spectral(U, sp, UtY, Ys, valid, jnp.exp(t))
            lam = jnp.exp(_grid_then_golden(loo_log, log_lo, log_hi, dtype))
        else:
            raise ValueError(
                f"unknown `ridge={ridge!r}`; expected one of {RIDGE_METHODS} or a float λ ≥ 0"
            )
        # λ is chosen relative to s_max², and s_max depends on H: keep the chosen *relative*
        # λ constant, not λ itself. At an interior minimum this changes nothing (∂GCV/∂λ = 0),
        # but at the floor, where noise-free data puts it, λ moves with s_max², and a
        # constant λ gave gradients of the wrong sign.
        # At the top of the range to rounding of the search (its grid ends there).
        at_upper = jnp.log(lam) >= log_hi - 1e-3
        top = jnp.argmax(mu)
        s_top = U[:, top] @ H @ Vt[top]  # = s_max, with derivative u₁ᵀ dH v₁
        lam = jax.lax.stop_gradient(lam / s_max2) * s_top * s_top
    else:
        top = jnp.argmax(mu)
        s_top = U[:, top] @ H @ Vt[top]
        lam = jnp.maximum(jnp.asarray(ridge, dtype=dtype), rel_floor * s_top * s_top)
        at_upper = False

    W, hb_diag = _ridge_fit(H, Y, lam, U, s, Vt)
    return _solution(H, Y, W, hb_diag, lam, valid, n, n_identity, ridge, at_upper)


def _solution(H, Y, W, hb_diag, lam, valid, n, n_identity, ridge, at_upper) -> RidgeSolution:
    """Residual, γ = tr(HB) (less the masked identity rows), GCV and LOOCV at the solved λ."""
    R = Y - H @ W
    gamma = jnp.sum(hb_diag) - n_identity / (1.0 + lam)
    sse = jnp.sum(jnp.where(valid[:, None], R * R, 0.0))
    gcv = n * sse / (n - gamma) ** 2
    pii = jnp.where(valid, 1.0 - hb_diag, 1.0)
    e = R / pii[:, None]
    loocv = jnp.sum(jnp.where(valid[:, None], e * e, 0.0)) / n
    score = loocv if (isinstance(ridge, str) and ridge == "loocv") else gcv
    return RidgeSolution(
        weights=W,
        lam=lam,
        score=score,
        gcv=gcv,
        loocv=loocv,
        gamma=gamma,
        residual=R,
        at_upper=jnp.asarray(at_upper),
    )


def gcv_score(
    H: Float[ArrayLike, "p m"], Y: Float[ArrayLike, "p k"], lam: Float[ArrayLike, ""]
) -> Float[Array, ""]:
    """GCV(λ) = p · ‖PY‖² / (tr P)² for the ridge fit of Y on H at a given λ (no floor)."""
    return ridge_solve(H, Y, ridge=lam, lambda_floor=0.0).gcv


def loocv_score(
    H: Float[ArrayLike, "p m"], Y: Float[ArrayLike, "p k"], lam: Float[ArrayLike, ""]
) -> Float[Array, ""]:
    """LOOCV(λ) = (1/p) Σ_i ‖(PY)_i / P_ii‖² at a given λ (Orr 1996, eq. 5.1)."""
    return ridge_solve(H, Y, ridge=lam, lambda_floor=0.0).loocv
