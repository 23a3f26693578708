"""Pose and identity from feature points under a Gaussian identity prior (issue 9 §1).

Between the paper's rigid registration and its exact multilevel RBF deformation (Xu, Akama &
Tanaka §3) the head takes the most probable identity of its statistical model. The model is
``X(z) = X̄ + Σ_k z_k σ_k B_k`` with whitened coefficients ``z ~ N(0, I)`` (``B_k`` unit-RMS
modes, ``σ_k`` their standard deviations), and the image points ``y_i = P_θ(X_i(z)) + ε_i``,
``ε_i ~ N(0, s_i² I)`` with ``s_i`` the point's noise in pixels. The MAP estimate minimises

.. math::  \\sum_i \\lVert P_θ(X_i(z)) - y_i \\rVert^2 / s_i^2 + \\lVert z \\rVert^2

jointly over the pose θ (rotation vector, image translation, log scale) and ``z``, by
``optimistix`` least squares (Levenberg–Marquardt by default). Each ``s_i = max(s, δ_i ·
scale)`` is the point noise ``s`` raised to the point's landmark-definition spread ``δ_i``
(metres: :attr:`IdentitySettings.landmark_std`, scaled per point when ``per_landmark``) in
pixels at the pose's scale. The ridge weight is ``λ = s²`` (pixels²): it is the point noise,
and it is *chosen from the data*, not set by hand (the rules see every row with the same
noise; the spreads enter as floors):

``rule="evidence"`` (default)
    type-II maximum likelihood of ``s²`` (MacKay 1992; Bishop, *PRML* §3.5): with the
    projection linearised in ``z`` at the estimate, ``J`` (2n × K) and ``r₀ = y − P + J z``,
    the marginal likelihood is ``r₀ ~ N(0, s² I + J Jᵀ)``. With ``J = U S Vᵀ``,

    .. math::  -2 \\log p = \\sum_j \\log(s^2 + S_j^2) + (N - r)\\log s^2
               + \\sum_j \\frac{(u_j·r_0)^2}{s^2 + S_j^2} + \\frac{\\lVert r_0\\rVert^2
               - \\sum_j (u_j·r_0)^2}{s^2}

    (``N`` = the data rows: 2 per valid point, 1 per outline point; ``r`` = rank), minimised
    over a log grid of ``s``. (Until this was mended ``N`` counted points, not rows, which
    weighed ``log s²`` half and picked ``s`` about 1.5× too large: 0.63–0.84 px for a true
    0.5 px on in-model ICT faces, 0.41–0.53 px now.)
``rule="gcv"``
    generalised cross-validation of the ridge problem (Golub, Heath & Wahba 1979; Orr's
    formulas in ``reference/rbf.md``): ``GCV(λ) = N ‖r₀ − J ẑ_λ‖² / (N − Σ S²/(S²+λ))²``.
``rule="fixed"``
    ``s`` = ``noise_px`` as given.

The rule first chooses ``s`` at the starting pose (``z = 0``); then the fit alternates (a fixed
number of rounds, so it is jit and vmap safe): match the outline points to the occluding
contour (:func:`match_outline`), solve the MAP problem at the current ``s``, re-choose ``s``.
An outline point enters as its distance across the silhouette, ``n̂ · (P_θ(X_c(z)) − o)`` with
``X_c`` its matched contour vertex and ``n̂`` the silhouette's image normal there
(:mod:`._outline`): one data row.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._blas import blas_limited
from .._solvers import levenberg_marquardt
from ..camera import Pose, _project_rt, rotvec_to_matrix
from ._head import ShapeHead
from ._landmarks import LANDMARK_STD
from ._outline import line_projector, match_outline

__all__ = ["IdentityFit", "IdentitySettings", "choose_noise", "fit_identity"]

_RULES = ("evidence", "gcv", "fixed")


class IdentitySettings(eqx.Module):
    """Settings of :func:`fit_identity`.

    Attributes
    ----------
    rule : how the point noise ``s`` (and so ``λ = s²``) is chosen: ``"evidence"``,
        ``"gcv"`` or ``"fixed"`` (see the module docstring).
    noise_px : () the noise in pixels for ``"fixed"`` (the other rules choose it from the
        start, at the starting pose).
    fit_pose : () False holds the pose at its starting value (identity only).
    outline_weight : () weight of an outline residual relative to a feature point's.
    robust_dof : () ν of a Student-t point likelihood (``inf``: Gaussian, the default). A
        finite ν reweights each point between rounds by ``(ν + 2) / (ν + ‖r_i‖² / s²)``
        (the EM / IRLS step of the t distribution), so a point whose landmark definition
        disagrees with the head's stops pulling the identity.
    landmark_std : () the spread (model units: metres) between where a drawing puts a landmark
        and the head's definition of it, which no identity explains; the chosen noise is
        at least ``landmark_std × pose scale`` pixels (the evidence or GCV maximised over
        ``s`` at or above it). Default :data:`LANDMARK_STD` = 4.2e-3 m: our two heads' 19
        iBUG-crosswalk points disagree by that much RMS per coordinate after a similarity
        (10–13 mm at the brows), and a drawing follows neither head's definitions. With it
        (one spread for every point, ``per_landmark=False``) the ICT prior's 3D error on 20
        cross-model (Surrey) faces is 0.71/0.69/0.70× the rigid MakeHuman head at 0/45/90°
        (0.76/0.74/0.76× on 60) against 0.76/0.76/0.76× with 0 (the data's noise alone), and
        the joint pose fit tilts a MakeHuman-shaped front view by 0.15° against 3.1°
        (``benchmarks/RESULTS_fidelity.md``). For points known to follow the head's own
        definitions (synthetic faces of its own model) set 0.
    per_landmark : () True (default): each point's spread is ``landmark_std`` scaled by the
        head's :attr:`ShapeHead.spread` (:data:`LANDMARK_SPREAD`, at least
        :data:`LANDMARK_SPREAD_MIN`: the two heads disagree by 1–1.5 mm on the nose tip,
        nostrils and mouth, taken as 3 mm, and by 6–8 mm on the brows), so a point with a
        well-agreed definition weighs more in the identity and the pose, a brow point less;
        False: every point takes ``landmark_std``. (The spreads floor a chosen noise: with
        ``rule="fixed"`` every point takes ``noise_px``.) Measured on 60 cross-model (Surrey)
        faces, ICT head: 0.740/0.706/0.732× the rigid MakeHuman head at 0/45/90° against
        0.764/0.735/0.756× with False (``benchmarks/RESULTS_fidelity.md``).
    rounds : outer rounds (outline re-matching and noise re-estimation).
    solver : the least-squares solver of each round.
    max_steps : its step limit.
    num_modes : how many of the head's identity modes the fit uses (``None``: all); read by
        the pipeline when it builds the :func:`shape_head` once per batch.
    """

    rule: str = eqx.field(static=True, default="evidence")
    noise_px: Float[Array, ""] = eqx.field(default=2.0, converter=jnp.asarray)
    fit_pose: Bool[Array, ""] = eqx.field(default=True, converter=jnp.asarray)
    outline_weight: Float[Array, ""] = eqx.field(default=1.0, converter=jnp.asarray)
    robust_dof: Float[Array, ""] = eqx.field(default=math.inf, converter=jnp.asarray)
    landmark_std: Float[Array, ""] = eqx.field(default=LANDMARK_STD, converter=jnp.asarray)
    per_landmark: Bool[Array, ""] = eqx.field(default=True, converter=jnp.asarray)
    rounds: int = eqx.field(static=True, default=4)
    # The damped steps solve the normal equations by Cholesky: the prior rows make them
    # positive definite, and on CPU they are 50–80× faster than lineax's default QR at
    # K = 100 modes (measured: 14 ms against 0.84 s for a 19-point fit). Undamped
    # `optx.GaussNewton(..., linear_solver=lx.Normal(lx.Cholesky()))` is faster (11.7 ms
    # against 18.3 ms, MakeHuman head, 19 points, float64) and reached the same fit (to 9e-8
    # in z from the rigid registration) in 38 of 40 trials, 22 of them started up to 1.5 rad
    # off it, but diverged from one start 86° off where Levenberg–Marquardt converged;
    # Gauss–Newton with a backtracking Armijo search converged there too and saved 11 % only.
    # Hence the damped default. Its tolerance 1e-4 (of z in prior standard deviations, of the
    # rotation in radians, and of the cost) left every fitted vertex within 0.5 µm of the
    # fully converged fit (1e-10, 12 rounds) on 9 cross-model views × 2 heads, in 20–45 %
    # fewer steps than 1e-6 (measured 2026-12-21).
    solver: optx.AbstractLeastSquaresSolver = levenberg_marquardt(
        1e-4, 1e-4, linear_solver=lx.Normal(lx.Cholesky())
    )
    max_steps: int = eqx.field(static=True, default=256)
    num_modes: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.num_modes is not None and not (
            isinstance(self.num_modes, int)
            and not isinstance(self.num_modes, bool)
            and self.num_modes >= 0
        ):
            raise ValueError(f"`num_modes` should be None or an int >= 0, not {self.num_modes!r}.")
        if self.rule not in _RULES:
            raise ValueError(f"`rule` should be one of {_RULES}, not {self.rule!r}.")
        if not isinstance(self.robust_dof, jax.core.Tracer) and not bool(
            jnp.all(self.robust_dof > 0)
        ):
            raise ValueError(f"`robust_dof` should be > 0 (inf: Gaussian), not {self.robust_dof}.")
        if not isinstance(self.landmark_std, jax.core.Tracer) and not bool(
            jnp.all(self.landmark_std >= 0)
        ):
            raise ValueError(f"`landmark_std` should be >= 0 (metres), not {self.landmark_std}.")
        if not (isinstance(self.rounds, int) and self.rounds >= 1):
            raise ValueError(f"`rounds` should be an int >= 1, not {self.rounds!r}.")


def landmark_spread(
    head: ShapeHead, vertex_index: Int[Array, " n"], settings: IdentitySettings, m: int = 0
) -> Float[Array, " rows"]:
    """The landmark-definition spread (metres) of each feature point, then of ``m`` outline
    points: ``landmark_std``, scaled per point by the head's :attr:`ShapeHead.spread` when
    ``per_landmark`` (the outline's rows always take ``landmark_std``)."""
    dtype = head.vertices.dtype
    rel = jnp.where(settings.per_landmark, head.spread[vertex_index].astype(dtype), 1.0)
    rel = jnp.concatenate([rel, jnp.ones(m, dtype)])
    return settings.landmark_std.astype(dtype) * rel


def floor_noise(
    noise: Array, spread: Array, scale: Array, settings: IdentitySettings, k: int
) -> Array:
    """The rule's point noise ``s`` (pixels) raised to each landmark spread (metres, rows or a
    scalar) at ``scale`` pixels per metre; a given noise (``rule="fixed"``, or a pose-only fit
    with ``k = 0`` modes) is not floored."""
    if settings.rule == "fixed" or not k:
        return jnp.broadcast_to(noise, jnp.shape(spread))
    return jnp.maximum(noise, spread * scale)


class IdentityFit(eqx.Module):
    """The result of :func:`fit_identity`.

    Attributes
    ----------
    pose : the fitted pose.
    z : (K,) whitened identity coefficients (prior N(0, I)).
    vertices : (V, 3) the fitted identity, model space (neutral + Σ z σ B).
    errors_px : (n,) reprojection error of each feature point (0 where masked).
    outline_errors_px : (m,) distance of each outline point to the silhouette's tangent line
        at its matched contour vertex (the fitted residual, :mod:`._outline`).
    outline_index : (m,) the matched contour vertices.
    noise_px : () the chosen point noise ``s`` (``λ = s²``).
    result : ``optimistix.RESULTS`` of the last round's solve.
    num_steps : () solver steps, all rounds.
    """

    pose: Pose
    z: Float[Array, " K"]
    vertices: Float[Array, "V 3"]
    errors_px: Float[Array, " n"]
    outline_errors_px: Float[Array, " m"]
    outline_index: Int[Array, " m"]
    noise_px: Float[Array, ""]
    result: optx.RESULTS
    num_steps: Int[Array, ""]


def _noise_grid(radius: Array) -> Array:
    # From 1e-4 to 0.3 of the points' RMS radius: below is float32 rounding, above no fit.
    return radius * jnp.logspace(-4.0, math.log10(0.3), 97, dtype=radius.dtype)


def choose_noise(
    J: Float[Array, "N K"],
    r0: Float[Array, " N"],
    n_valid: Int[Array, ""],
    grid: Float[Array, " G"],
    rule: str = "evidence",
) -> Float[Array, ""]:
    """The point noise ``s`` on ``grid`` that maximises the evidence or minimises GCV.

    ``J`` is the whitened design (rows of masked points zero), ``r₀`` the linearised data,
    ``n_valid`` the number of valid rows. Formulas in the module docstring.
    """
    u, sv, _ = jnp.linalg.svd(J, full_matrices=False)
    eps = jnp.finfo(J.dtype).eps
    keep = sv > eps * jnp.max(sv, initial=0.0) * max(J.shape)
    s2 = jnp.where(keep, sv**2, 0.0)
    a2 = jnp.where(keep, (u.T @ r0) ** 2, 0.0)
    rank = jnp.sum(keep)
    total = jnp.sum(r0**2)
    rest = jnp.maximum(total - jnp.sum(a2), 0.0)
    n = n_valid.astype(J.dtype)
    lam = grid[:, None] ** 2  # (G, 1)
    if rule == "evidence":
        score = (
            jnp.sum(jnp.where(keep, jnp.log(lam + s2), 0.0), axis=1)
            + (n - rank) * jnp.log(lam[:, 0])
            + jnp.sum(a2 / (lam + s2), axis=1)
            + rest / lam[:, 0]
        )
    else:  # gcv
        shrink = lam / (lam + s2)  # (G, K): residual factor of each singular direction
        resid = rest + jnp.sum(jnp.where(keep, a2 * shrink**2, 0.0), axis=1)
        dof = n - jnp.sum(jnp.where(keep, s2 / (lam + s2), 0.0), axis=1)
        score = n * resid / jnp.maximum(dof, eps) ** 2
    return grid[jnp.argmin(score)]


class _Args(eqx.Module):
    base: Array  # (n + m, 3) neutral positions of the feature and matched outline vertices
    modes: Array  # (K, n + m, 3) their σ-scaled modes
    y: Array  # (n + m, 2)
    w: Array  # (n + m,) weights (mask × outline weight)
    proj: Array  # (n + m, 2, 2) residual projectors: I for a point, n̂n̂ᵀ for an outline point
    pose0: Pose
    radius: Array
    fit_pose: Array
    noise: Array


def _pose_params(x: Array, pose0: Pose, radius: Array, fit_pose: Array):
    """Rotation vector, image translation and scale from the update ``x[:6]`` of ``pose0``."""
    xp = jnp.where(fit_pose, x[:6], 0.0)
    return pose0.rotvec + xp[:3], pose0.t + radius * xp[3:5], pose0.scale * jnp.exp(xp[5])


def _to_pose(x: Array, pose0: Pose, radius: Array, fit_pose: Array) -> Pose:
    rotvec, t, s = _pose_params(x, pose0, radius, fit_pose)
    return Pose(rotvec, t, s, pose0.focal, pose0.principal_point)


def _points(x: Array, a: _Args) -> Array:
    rotvec, t, s = _pose_params(x, a.pose0, a.radius, a.fit_pose)
    p = a.base + jnp.einsum("k,knd->nd", x[6:], a.modes)
    c = a.pose0.principal_point
    return _project_rt(rotvec_to_matrix(rotvec), t, s, 1 / a.pose0.focal, c, p)


def _residuals(x: Array, a: _Args):
    r = jnp.einsum("nij,nj->ni", a.proj, _points(x, a) - a.y) * (a.w / a.noise)[:, None]
    return r, x[6:]


@blas_limited
@eqx.filter_jit
def fit_identity(
    head: ShapeHead,
    vertex_index: Int[Array, " n"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    pose: Pose,
    settings: IdentitySettings | None = None,
    outline: Float[ArrayLike, "m 2"] | None = None,
    outline_mask: Bool[ArrayLike, " m"] | None = None,
    *,
    throw: bool = True,
) -> IdentityFit:
    """Pose and identity coefficients from feature (and outline) points; see the module doc.

    Parameters
    ----------
    head : the head's arrays (:func:`shape_head`); its K modes are fitted (K = 0: pose only).
    vertex_index, image_points, mask : (n,) head vertices of the feature points, (n, 2) their
        pixels, (n,) which are given (masked rows may be NaN).
    pose : the starting pose (the rigid registration).
    settings : :class:`IdentitySettings` (default ``IdentitySettings()``).
    outline, outline_mask : (m, 2) drawn outline pixels and (m,) which are given, or None.
    throw : raise if the solve fails; otherwise report it in ``result``.

    Minimum input: the rigid registration's (four points); the prior keeps the identity
    determined however few points there are.
    """
    settings = IdentitySettings() if settings is None else settings
    dtype = head.vertices.dtype
    y = jnp.where(mask[:, None], image_points, 0.0).astype(dtype)
    n = vertex_index.shape[0]
    if outline is None:
        outline = jnp.zeros((0, 2), dtype)
        outline_mask = jnp.zeros((0,), bool)
    outline = jnp.asarray(outline, dtype)
    outline_mask = (
        jnp.ones(outline.shape[0], bool) if outline_mask is None else jnp.asarray(outline_mask)
    )
    m = outline.shape[0]
    k = head.std.shape[0]
    pose = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), pose)

    w_pts = mask.astype(dtype)
    # Data rows: two per point, one per outline point (its distance across the silhouette).
    n_valid = 2 * jnp.sum(mask) + jnp.sum(outline_mask)
    centre = (w_pts @ y) / jnp.maximum(jnp.sum(w_pts), 1.0)
    radius = jnp.sqrt((w_pts @ jnp.sum((y - centre) ** 2, axis=1)) / jnp.maximum(w_pts.sum(), 1))
    radius = jnp.where(radius > 0, radius, 1.0)
    grid = _noise_grid(radius)
    scaled = head.modes * head.std[:, None, None]

    spread = landmark_spread(head, vertex_index, settings, m)

    def floored(x: Array, noise: Array, spread: Array) -> Array:
        scale = _pose_params(x, pose, radius, settings.fit_pose)[2]
        return floor_noise(noise, spread, scale, settings, k)

    def make_args(x: Array, noise: Array, rw: Array) -> tuple[_Args, Array, Array]:
        o_index, o_mask = jnp.zeros((m,), jnp.int32), outline_mask
        o_proj = jnp.zeros((m, 2, 2), dtype)
        if m:  # re-match the outline to the contour of the current shape and pose
            cur = _to_pose(x, pose, radius, settings.fit_pose)
            match = match_outline(head.shape(x[6:]), head, cur, outline, outline_mask)
            o_index, o_mask = match.vertex_index, match.mask
            o_proj = line_projector(match.normal.astype(dtype))
        idx = jnp.concatenate([vertex_index, o_index])
        eye = jnp.broadcast_to(jnp.eye(2, dtype=dtype), (n, 2, 2))
        args = _Args(
            base=head.vertices[idx],
            modes=scaled[:, idx],
            y=jnp.concatenate([y, jnp.where(o_mask[:, None], outline, 0.0)]),
            w=jnp.concatenate([w_pts, o_mask.astype(dtype) * settings.outline_weight]) * rw,
            proj=jnp.concatenate([eye, o_proj]),
            pose0=pose,
            radius=radius,
            fit_pose=settings.fit_pose,
            noise=floored(x, noise, spread),
        )
        return args, o_index, o_mask

    def rechoose(x: Array, args: _Args, noise: Array) -> Array:
        """The noise by the rule, linearised in z at ``x`` (``noise`` kept for "fixed")."""
        if settings.rule == "fixed" or not k:
            return noise
        # Linearise the projection in z (pixels per unit of z) at the estimate.
        J = jax.jacfwd(lambda z: _points(jnp.concatenate([x[:6], z]), args))(x[6:])
        J = jnp.einsum("nij,njk->nik", args.proj, J * args.w[:, None, None]).reshape(-1, k)
        r0 = jnp.einsum("nij,nj->ni", args.proj, (args.y - _points(x, args)) * args.w[:, None])
        r0 = r0.reshape(-1) + J @ x[6:]
        return choose_noise(J, r0, n_valid, grid, settings.rule)

    def round_(carry, _):
        x, noise, rw, steps, _result = carry
        args, _, _ = make_args(x, noise, rw)
        sol = optx.least_squares(
            _residuals, settings.solver, x, args, max_steps=settings.max_steps, throw=False
        )
        x = sol.value
        noise = rechoose(x, args, noise)
        # Student-t reweighting (IRLS): unit weights when ν is infinite.
        nu = jnp.asarray(settings.robust_dof, dtype)
        e = jnp.einsum("nij,nj->ni", args.proj, _points(x, args) - args.y)
        r2 = jnp.sum(e**2, axis=1) / floored(x, noise, spread) ** 2
        finite = jnp.isfinite(nu)
        nu_f = jnp.where(finite, nu, 1.0)
        rw = jnp.where(finite, (nu_f + 2.0) / (nu_f + r2), 1.0)
        return (x, noise, rw, steps + sol.stats["num_steps"], sol.result), None

    x0 = jnp.zeros(6 + k, dtype)
    rw0 = jnp.ones(n + m, dtype)
    # The first round already solves at the noise the rule picks at the rigid pose (z = 0):
    # started from `noise_px` instead, it spent most of its steps on a ridge weight the next
    # round throws away.
    noise0 = rechoose(
        x0,
        make_args(x0, jnp.asarray(settings.noise_px, dtype), rw0)[0],
        jnp.asarray(settings.noise_px, dtype),
    )
    init = (x0, noise0, rw0, jnp.asarray(0), optx.RESULTS.successful)
    (x, noise, rw, steps, result), _ = jax.lax.scan(round_, init, None, length=settings.rounds)
    args, o_index, o_mask = make_args(x, noise, rw)
    fitted = _to_pose(x, pose, radius, settings.fit_pose)
    q = _points(x, args)
    err = jnp.linalg.norm(jnp.einsum("nij,nj->ni", args.proj, q - args.y), axis=1)
    if throw:
        x = result.error_if(x, result != optx.RESULTS.successful)
    return IdentityFit(
        pose=fitted,
        z=x[6:],
        vertices=head.shape(x[6:]),
        errors_px=jnp.where(mask, err[:n], 0.0),
        outline_errors_px=jnp.where(o_mask, err[n:], 0.0),
        outline_index=o_index,
        noise_px=floored(x, noise, settings.landmark_std.astype(dtype)),
        result=result,
        num_steps=steps,
    )
