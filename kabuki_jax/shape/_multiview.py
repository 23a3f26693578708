"""One face from several views: joint poses and identity, triangulated targets (issue 9 §5).

The paper reconstructs a face from one front or side drawing (Xu, Akama & Tanaka §3). Prints
often show one actor several times; with ``V`` views of one face this module finds the 3D
targets of the given points for one multilevel RBF deformation of one head:

1. **Poses and identity together.** With the identity model of :mod:`._identity`
   (``X(z) = X̄ + Σ_k z_k σ_k B_k``, ``z ~ N(0, I)``) the MAP estimate of
   ``x = [θ_1 … θ_V, z]`` minimises

   .. math::  \\sum_v \\sum_{i \\in v} \\lVert P_{θ_v}(X_i(z)) - y_{vi} \\rVert^2 / s^2
              + \\lVert z \\rVert^2

   by ``optimistix`` least squares; ``s`` (``λ = s²``) is chosen by the evidence or GCV over
   all views' rows, exactly as for one view (:func:`~kabuki_jax.shape.choose_noise`). Each
   view's drawn outline points (issue 9 §3) add rows ``w_o (n̂_vj · (P_{θ_v}(X_{c(j)}(z)) −
   o_vj))² / s²``, ``c(j)`` the view's occluding-contour vertex closest to ``o_vj`` and ``n̂_vj``
   the silhouette's image normal there, re-matched every round
   (:func:`~kabuki_jax.shape.match_outline`), as for one view.
2. **Targets from the summed normal equations.** Each point's displacement ``D_i`` solves
   the symmetry-stereo system of :func:`~kabuki_jax.shape.symmetric_targets` with the normal
   equations of every view that sees it summed,
   ``Σ_v A_viᵀ A_vi D_i = Σ_v A_viᵀ r_vi`` (plus the mirror partner's, the prior ``μ I`` and
   the plane row). A point seen in two views is triangulated; a point seen in one view gets
   its stereo (paired) or minimum-norm (constant-depth) displacement.
3. **Bundle adjustment.** Poses and displacements are refined together,
   ``Σ_v Σ_i ‖P_{θ_v}(X_i + D_i) − y_vi‖² / s² + Σ_i ‖D_i − D⁰_i‖² / τ²``, with ``τ`` widened
   round by round (×10), so that views that agree on the face are met exactly while the
   directions no view observes keep the stereo estimate ``D⁰``; ``+ Σ_v (10 L ‖δθ_v‖ / τ)²``
   (``δθ_v`` the pose update: rotation, log-scale, translation in units of the points' image
   radius; ``L`` the points' RMS radius in the model) holds the poses where the data leave
   them open: the similarity shared by all views and the structure, the one-parameter
   family of relative rotations that two affine views leave (Koenderink & van Doorn 1991;
   the relative yaw of a front and a profile stays near the registrations'), and the
   relative pose itself when few points are seen twice. The adjustment runs only where at
   least 12 points are seen twice (two equations per relative pose parameter); otherwise the
   joint fit's poses and ``D⁰`` go to step 4 as they are. Where it runs, one more solve from
   its result makes the views consistent: the points seen twice only, each held around its
   place by a prior at 10⁻⁴ of its own data's curvature, and the poses around theirs as
   loosely (the last round's τ would leave the views disagreeing by what it still pulls:
   2e-3 px on the demo's two float32 views, 1e-4 px after).
4. **Exactness.** A point seen in one view gets the in-plane correction that puts it on that
   view's drawing (as in the one-view deformation); a point seen in several gets Gauss–Newton
   triangulation steps. What is left there is the views' disagreement on the point (their
   epipolar residual), reported per view.

Pure JAX over stacked, masked views (jit safe; a fixed number of rounds).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .._blas import blas_limited
from .._solvers import levenberg_marquardt
from ..camera import Pose, _project_rt, project, rotvec_to_matrix
from ..deform import unproject_at_depth
from ._head import ShapeHead
from ._identity import (
    IdentitySettings,
    _noise_grid,
    _pose_params,
    _to_pose,
    choose_noise,
    floor_noise,
    landmark_spread,
)
from ._outline import line_projector, match_outline
from ._stereo import StereoSettings, mirror_partners

__all__ = ["ViewsShape", "fit_views_shape"]

_M = jnp.array([-1.0, 1.0, 1.0])
# Bundle-adjustment rounds: the displacement prior τ widens ×10 per round from the stereo
# prior's (float64); float32 stops earlier, where 1/τ² would fall below its rounding of the
# data rows (the normal equations' condition is (s_img τ / s)²).
_BA_ROUNDS = {4: 2, 8: 4}
_POSE_WEIGHT = 10.0
# The consistency solve's prior on a point seen twice, relative to its data's curvature.
_CONSISTENT = 1e-4
_MIN_SHARED = 12


class ViewsShape(eqx.Module):
    """The result of :func:`fit_views_shape`.

    Attributes
    ----------
    pose : the fitted pose of every view (a Pose whose leaves have a leading ``V`` axis).
    z : (K,) whitened identity coefficients.
    vertices : (N, 3) the fitted identity (the deformation's base), model space.
    targets : (n, 3) model-space targets of the given points (base + displacement).
    adjusted : () whether the bundle adjustment ran (enough points seen twice).
    displacement : (n, 3) ``targets − vertices[vertex_index]`` (0 where no view sees the point).
    views_seen : (n,) how many views see each point.
    paired : (n,) points whose mirror partner is given too (in some view).
    errors_px : (V, n) reprojection error of each target in each view (0 where not seen).
    identity_errors_px : (V, n) the same for the fitted identity before any displacement.
    outline_errors_px : (V, m) distance of each view's outline point to the silhouette's
        tangent line at its matched contour vertex, for the fitted identity under the joint
        fit's poses (step 1, like ``identity_errors_px``; 0 where not given or not matched).
    outline_index : (V, m) the matched contour vertices.
    noise_px : () the chosen point noise ``s``.
    result : ``optimistix.RESULTS`` of the joint pose-and-identity solve (its first failing
        round); the bundle adjustment's step limit is not a failure.
    num_steps : () solver steps, all solves.
    """

    pose: Pose
    z: Float[Array, " K"]
    vertices: Float[Array, "N 3"]
    targets: Float[Array, "n 3"]
    adjusted: Bool[Array, ""]
    displacement: Float[Array, "n 3"]
    views_seen: Int[Array, " n"]
    paired: Bool[Array, " n"]
    errors_px: Float[Array, "V n"]
    identity_errors_px: Float[Array, "V n"]
    outline_errors_px: Float[Array, "V m"]
    outline_index: Int[Array, "V m"]
    noise_px: Float[Array, ""]
    result: optx.RESULTS
    num_steps: Int[Array, ""]


def _view(poses: Pose, v) -> Pose:
    return jax.tree.map(lambda a: a[v], poses)


def _project_views(x6: Array, pose0: Pose, radius: Array, fit_pose: Array, p: Array) -> Array:
    """(V, n, 2) projections of the (n, 3) or (V, n, 3) points ``p`` under the updates
    ``x6`` (V, 6) of the poses ``pose0``."""

    def one(xv, pv, rv, pts):
        rotvec, t, s = _pose_params(xv, pv, rv, fit_pose)
        c = pv.principal_point
        return _project_rt(rotvec_to_matrix(rotvec), t, s, 1 / pv.focal, c, pts)

    pts = jnp.broadcast_to(p, (x6.shape[0], *p.shape[-2:]))
    return jax.vmap(one)(x6, pose0, radius, pts)


class _JointArgs(eqx.Module):
    base: Array  # (n, 3)
    modes: Array  # (K, n, 3) σ-scaled
    y: Array  # (V, n, 2)
    w: Array  # (V, n)
    pose0: Pose
    radius: Array  # (V,)
    fit_pose: Array
    noise: Array  # (n,) each point's noise (its landmark spread or more)
    o_noise: Array  # () the outline rows' noise
    o_base: Array  # (V, m, 3) each view's matched contour vertices
    o_modes: Array  # (K, V, m, 3) their σ-scaled modes
    o_y: Array  # (V, m, 2) the outline points
    o_w: Array  # (V, m) matched × outline weight
    o_proj: Array  # (V, m, 2, 2) n̂n̂ᵀ: the distance across the silhouette


def _joint_points(x: Array, a: _JointArgs) -> Array:
    nv = a.y.shape[0]
    p = a.base + jnp.einsum("k,knd->nd", x[6 * nv :], a.modes)
    return _project_views(x[: 6 * nv].reshape(nv, 6), a.pose0, a.radius, a.fit_pose, p)


def _outline_points(x: Array, a: _JointArgs) -> Array:
    """(V, m, 2) projections of each view's matched contour vertices."""
    nv = a.y.shape[0]
    p = a.o_base + jnp.einsum("k,kvmd->vmd", x[6 * nv :], a.o_modes)
    return _project_views(x[: 6 * nv].reshape(nv, 6), a.pose0, a.radius, a.fit_pose, p)


def _joint_residuals(x: Array, a: _JointArgs):
    nv = a.y.shape[0]
    r = (_joint_points(x, a) - a.y) * (a.w / a.noise)[..., None]
    r_o = jnp.einsum("vmij,vmj->vmi", a.o_proj, _outline_points(x, a) - a.o_y)
    r_o = r_o * (a.o_w / a.o_noise)[..., None]
    return r, r_o, x[6 * nv :]


class _BAArgs(eqx.Module):
    base: Array  # (n, 3) the identity's points
    d0: Array  # (n, 3) the stereo displacements
    y: Array
    w: Array
    pose0: Pose
    radius: Array
    fit_pose: Array
    noise: Array  # (n,)
    tau: Array  # () the poses' hold
    point_tau: Array  # (n,) each displacement's prior, or () one for all
    seen: Array  # (n,) seen by some view
    size: Array  # () RMS radius of the points, model units


def _ba_residuals(x: Array, a: _BAArgs):
    nv, n = a.y.shape[0], a.base.shape[0]
    x6 = x[: 6 * nv].reshape(nv, 6)
    d = x[6 * nv :].reshape(n, 3)
    q = _project_views(x6, a.pose0, a.radius, a.fit_pose, a.base + d)
    r = (q - a.y) * (a.w / a.noise)[..., None]
    # The data leave directions of the poses open: the similarity every view may share with
    # the structure, a one-parameter family of relative rotations of two affine views (each
    # with an exact structure), and more when few points are seen twice. The poses keep the
    # joint fit's unless the data ask otherwise: each update (radians, log-scale, translation
    # in units of the points' image radius) weighs ten times a displacement of the same reach.
    hold = x6 * (_POSE_WEIGHT * a.size / a.tau)
    return r, (d - a.d0) * (a.seen / a.point_tau)[:, None], hold


def _jacobians(poses: Pose, points: Array) -> Array:
    """(V, n, 2, 3) Jacobians of every view's projection at the (n, 3) points."""
    one = jax.jacfwd(lambda pose, p: project(pose, p[None])[0], argnums=1)
    return jax.vmap(lambda pose: jax.vmap(lambda p: one(pose, p))(points))(poses)


def _stereo_displacements(poses, points, y, mask, partner, on_plane, stereo):
    """Step 2 of the module docstring: summed normal equations, mirror pairs, plane rows."""
    dtype = points.dtype
    M = _M.astype(dtype)
    A = _jacobians(poses, points).astype(dtype)  # (V, n, 2, 3)
    r = jnp.where(mask[..., None], y - jax.vmap(lambda p: project(p, points))(poses), 0.0)
    N = jnp.einsum("vnki,vnkj,vn->nij", A, A, mask.astype(dtype))
    b = jnp.einsum("vnki,vnk,vn->ni", A, r, mask.astype(dtype))
    seen = jnp.any(mask, axis=0)
    has = (partner >= 0) & seen & ~on_plane
    j = jnp.where(has, partner, 0)
    has = has & seen[j]
    Nm = M[:, None] * N[j] * M[None, :]
    eye = jnp.eye(3, dtype=dtype)
    scale = jnp.sum(N * eye) / jnp.maximum(3 * jnp.sum(seen), 1)
    ex = jnp.zeros((3, 3), dtype).at[0, 0].set(1.0)
    lhs = (
        N
        + jnp.where(has[:, None, None], Nm, 0.0)
        + (stereo.noise_px / stereo.prior_std) ** 2 * eye
        + jnp.where(on_plane[:, None, None], stereo.plane_weight * scale * ex, 0.0)
    )
    rhs = b + jnp.where(has[:, None], M * b[j], 0.0)
    D = jnp.linalg.solve(lhs, rhs[..., None])[..., 0]
    return jnp.where(seen[:, None], D, 0.0), has


def _exact(poses, points, y, mask, steps: int = 3):
    """Step 4: in-plane exactness in the one view that sees a point; Gauss–Newton
    triangulation where several do."""
    dtype = points.dtype
    count = jnp.sum(mask, axis=0)
    first = jnp.argmax(mask, axis=0)
    own = jax.tree.map(lambda a: a[first], poses)  # each point's first view
    y_own = jnp.take_along_axis(y, first[None, :, None], axis=0)[0]
    single = jax.vmap(lambda pose, p, q: unproject_at_depth(pose, p[None], q[None])[0])(
        own, points, y_own
    )
    eye = jnp.eye(3, dtype=dtype)

    def gn(p, _):
        A = _jacobians(poses, p).astype(dtype)
        r = jnp.where(mask[..., None], y - jax.vmap(lambda q: project(q, p))(poses), 0.0)
        N = jnp.einsum("vnki,vnkj,vn->nij", A, A, mask.astype(dtype))
        b = jnp.einsum("vnki,vnk,vn->ni", A, r, mask.astype(dtype))
        tr = jnp.trace(N, axis1=1, axis2=2)[:, None, None]
        lhs = N + jnp.finfo(dtype).eps * tr * eye + (tr == 0) * eye
        step = jnp.linalg.solve(lhs, b[..., None])[..., 0]
        return p + step, None

    multi, _ = jax.lax.scan(gn, points, None, length=steps)
    out = jnp.where((count == 1)[:, None], single, points)
    return jnp.where((count > 1)[:, None], multi, out)


@blas_limited
@eqx.filter_jit
def fit_views_shape(
    head: ShapeHead,
    vertex_index: Int[Array, " n"],
    image_points: Float[Array, "V n 2"],
    mask: Bool[Array, "V n"],
    poses: Pose,
    identity: IdentitySettings | None = None,
    stereo: StereoSettings | None = None,
    *,
    outlines: Float[Array, "V m 2"] | None = None,
    outline_mask: Bool[Array, "V m"] | None = None,
    pairs: bool = True,
    throw: bool = True,
) -> ViewsShape:
    """Poses, identity and 3D point targets of one face seen in ``V`` views (module doc).

    Parameters
    ----------
    head : the head's arrays (:func:`shape_head`); K = 0 modes refines the poses only.
    vertex_index : (n,) head vertices of the points given in any view (all at distinct
        positions).
    image_points, mask : (V, n, 2) each view's pixels of them and (V, n) which it shows
        (rows not shown may be NaN).
    poses : the starting pose of every view (leaves with a leading ``V`` axis), e.g. each
        view's rigid registration.
    identity : :class:`IdentitySettings` (rule, rounds, solver, outline weight; ``fit_pose``
        holds the poses).
    stereo : :class:`StereoSettings` (its ``noise_px`` is replaced by the chosen noise;
        ``plane_weight = 0`` frees the plane points).
    outlines, outline_mask : (V, m, 2) each view's drawn outline points and (V, m) which are
        given (pad a view's shorter outline with masked rows), or None. They constrain the
        poses and identity (step 1), not the point targets.
    pairs : couple left/right pairs by the mirror constraint (False: a point seen in one view
        keeps its depth, the paper's constant-depth move).
    throw : raise if a solve fails; otherwise report it in ``result``.
    """
    identity = IdentitySettings() if identity is None else identity
    stereo = StereoSettings() if stereo is None else stereo
    dtype = head.vertices.dtype
    nv, n = mask.shape
    k = head.std.shape[0]
    y = jnp.where(mask[..., None], image_points, 0.0).astype(dtype)
    poses = jax.tree.map(lambda a: jnp.asarray(a, dtype), poses)
    w = mask.astype(dtype)
    n_valid = 2 * jnp.sum(mask)  # rows: two per point
    count = jnp.maximum(jnp.sum(w, axis=1), 1.0)
    centre = jnp.einsum("vn,vnd->vd", w, y) / count[:, None]
    radius = jnp.sqrt(jnp.einsum("vn,vn->v", w, jnp.sum((y - centre[:, None]) ** 2, -1)) / count)
    radius = jnp.where(radius > 0, radius, 1.0)
    grid = _noise_grid(jnp.sqrt(jnp.mean(radius**2)))
    base = head.vertices[vertex_index]
    scaled = head.modes * head.std[:, None, None]
    modes = scaled[:, vertex_index]
    fit_pose = identity.fit_pose
    if outlines is None:
        outlines = jnp.zeros((nv, 0, 2), dtype)
        outline_mask = jnp.zeros((nv, 0), bool)
    o_y = jnp.where(outline_mask[..., None], outlines, 0.0).astype(dtype)
    n_valid = n_valid + jnp.sum(outline_mask)  # one row per outline point
    spread = landmark_spread(head, vertex_index, identity)

    common = identity.landmark_std.astype(dtype)

    def floored(x, noise):
        """Each point's noise and the outline rows' (:func:`floor_noise`), at the views' mean
        scale."""
        scale = jax.vmap(lambda xv, pv, rv: _pose_params(xv, pv, rv, fit_pose)[2])(
            x[: 6 * nv].reshape(nv, 6), poses, radius
        )
        scale = jnp.mean(scale)
        return tuple(floor_noise(noise, sp, scale, identity, k) for sp in (spread, common))

    def joint_args(x, noise):
        """The joint problem at the estimate ``x``: each view's outline re-matched to the
        occluding contour of the current shape in the current pose."""
        m = o_y.shape[1]
        if m:  # (a static size: without outlines nothing is matched)
            x6 = x[: 6 * nv].reshape(nv, 6)
            cur = jax.vmap(lambda xv, pv, rv: _to_pose(xv, pv, rv, fit_pose))(x6, poses, radius)
            shaped = head.shape(x[6 * nv :])
            match = jax.vmap(lambda pose, o, om: match_outline(shaped, head, pose, o, om))(
                cur, o_y, outline_mask
            )
            o_index, o_mask, normal = match.vertex_index, match.mask, match.normal
        else:
            o_index, o_mask = jnp.zeros((nv, 0), jnp.int32), jnp.zeros((nv, 0), bool)
            normal = jnp.zeros((nv, 0, 2), dtype)
        o_w = o_mask.astype(dtype) * identity.outline_weight.astype(dtype)
        args = _JointArgs(
            base,
            modes,
            y,
            w,
            poses,
            radius,
            fit_pose,
            *floored(x, noise),
            head.vertices[o_index],
            scaled[:, o_index],
            o_y,
            o_w,
            jax.vmap(line_projector)(normal.astype(dtype)),
        )
        return args, (o_index, o_mask)

    def rechoose(x, args, noise):
        """The noise by the rule, every row (points, then outline) linearised in z at ``x``
        (``noise`` kept for "fixed"), as :func:`fit_identity` chooses it."""
        if identity.rule == "fixed" or not k:
            return noise

        def rows(z):
            xz = jnp.concatenate([x[: 6 * nv], z])
            o = jnp.einsum("vmij,vmj->vmi", args.o_proj, _outline_points(xz, args))
            return jnp.concatenate(
                [
                    (_joint_points(xz, args) * w[..., None]).reshape(-1),
                    (o * args.o_w[..., None]).reshape(-1),
                ]
            )

        J = jax.jacfwd(rows)(x[6 * nv :])
        o_t = jnp.einsum("vmij,vmj->vmi", args.o_proj, o_y) * args.o_w[..., None]
        target = jnp.concatenate([(y * w[..., None]).reshape(-1), o_t.reshape(-1)])
        r0 = target - rows(x[6 * nv :]) + J @ x[6 * nv :]
        return choose_noise(J, r0, n_valid, grid, identity.rule)

    def round_(carry, _):
        x, noise, steps, result = carry
        args, _ = joint_args(x, noise)
        sol = optx.least_squares(
            _joint_residuals, identity.solver, x, args, max_steps=identity.max_steps, throw=False
        )
        x = sol.value
        noise = rechoose(x, args, noise)
        result = optx.RESULTS.where(result == optx.RESULTS.successful, sol.result, result)
        return (x, noise, steps + sol.stats["num_steps"], result), None

    x0 = jnp.zeros(6 * nv + k, dtype)
    noise0 = jnp.asarray(identity.noise_px, dtype)
    # First chosen at the starting poses (z = 0), as in fit_identity.
    noise0 = rechoose(x0, joint_args(x0, noise0)[0], noise0)
    init = (x0, noise0, jnp.asarray(0), optx.RESULTS.successful)
    (x, noise, steps, result), _ = jax.lax.scan(round_, init, None, length=identity.rounds)
    x6 = x[: 6 * nv].reshape(nv, 6)
    fitted = jax.vmap(lambda xv, pv, rv: _to_pose(xv, pv, rv, fit_pose))(x6, poses, radius)
    z = x[6 * nv :]
    shaped = head.shape(z)
    points = shaped[vertex_index]
    args, (o_index, o_mask) = joint_args(x, noise)
    id_err = jnp.where(mask, jnp.linalg.norm(_joint_points(x, args) - y, axis=-1), 0)
    o_err = jnp.einsum("vmij,vmj->vmi", args.o_proj, _outline_points(x, args) - o_y)
    o_err = jnp.linalg.norm(o_err, axis=-1)

    # Step 2: the stereo / triangulation targets under the joint poses.
    seen = jnp.any(mask, axis=0)
    partner, on_plane = mirror_partners(head.vertices, vertex_index, seen, head.mirror)
    if not pairs:
        partner = jnp.full_like(partner, -1)
    point_noise, noise = floored(x, noise)
    st = eqx.tree_at(lambda s: s.noise_px, stereo, noise)
    d0, paired = _stereo_displacements(fitted, points, y, mask, partner, on_plane, st)

    # Step 3: bundle adjustment of the poses and displacements, τ widening.
    rounds = _BA_ROUNDS.get(jnp.dtype(dtype).itemsize, 2)

    # The adjustment refines what the exactness step then completes, so its stopping test is
    # that of the working precision (float32 rounding of the pixel rows stalls a 1e-6 test),
    # and running out of steps is no failure (non-finite numbers are, on the host).
    tol = max(1e-6, float(np.sqrt(np.finfo(dtype).eps)))
    ba_solver = levenberg_marquardt(tol, tol, linear_solver=lx.Normal(lx.Cholesky()))

    def ba_solve(xb, steps, args):
        sol = optx.least_squares(
            _ba_residuals, ba_solver, xb, args, max_steps=identity.max_steps, throw=False
        )
        return sol.value, steps + sol.stats["num_steps"]

    def ba_round(carry, tau):
        xb, steps = carry
        args = _BAArgs(
            points, d0, y, w, fitted, radius, fit_pose, point_noise, tau, tau, seen, size
        )
        return ba_solve(xb, steps, args), None

    wseen = seen.astype(dtype)
    middle = wseen @ points / jnp.maximum(jnp.sum(wseen), 1.0)
    size = jnp.sqrt(wseen @ jnp.sum((points - middle) ** 2, 1) / jnp.maximum(jnp.sum(wseen), 1.0))
    taus = stereo.prior_std.astype(dtype) * 10.0 ** jnp.arange(1, rounds + 1, dtype=dtype)
    xb0 = jnp.concatenate([jnp.zeros(6 * nv, dtype), d0.reshape(-1)])
    (xb, steps), _ = jax.lax.scan(ba_round, (xb0, steps), taus)
    # The views made consistent. The last round still holds the poses toward the joint fit's
    # and each point seen twice toward its stereo displacement, and the views disagree on a
    # point by what those pulls leave (2e-3 px on the demo's two float32 views; float32
    # cannot widen τ further, see _BA_ROUNDS). One more solve from where the rounds stand, on
    # the points seen twice only: each point held around its place at _CONSISTENT times its
    # own data's curvature (a bounded condition per point in any precision; a direction the
    # views leave open, and with the points the similarity the views share, stays put) and
    # the poses around theirs as loosely.
    shared = jnp.sum(mask, axis=0) >= 2
    x6_ba, d_ba = xb[: 6 * nv].reshape(nv, 6), xb[6 * nv :].reshape(n, 3)
    to_poses = jax.vmap(lambda xv, pv, rv: _to_pose(xv, pv, rv, fit_pose))
    ba_poses = to_poses(x6_ba, fitted, radius)
    jac = _jacobians(ba_poses, points + d_ba)
    curvature = jnp.einsum("vnki,vnki,vn->n", jac, jac, w) / point_noise**2
    tau_n = 1.0 / jnp.sqrt(_CONSISTENT * jnp.maximum(curvature, jnp.finfo(dtype).tiny))
    args = _BAArgs(
        points, d_ba, y, w * shared, ba_poses, radius, fit_pose, point_noise,
        taus[-1] / _CONSISTENT, tau_n, shared, size,
    )  # fmt: skip
    xc, steps = ba_solve(jnp.concatenate([jnp.zeros(6 * nv, dtype), d_ba.reshape(-1)]), steps, args)
    # Each point seen twice adds one equation on the relative poses (four observations, three
    # unknowns); with few of them the adjustment fits the noise with the poses (measured on
    # the 19-point benchmark: 3 points seen twice, 1.5–3× the 3D error), so it is used only
    # from _MIN_SHARED of them (two equations per relative pose parameter).
    adjust = jnp.sum(shared) >= _MIN_SHARED
    adjusted = to_poses(xc[: 6 * nv].reshape(nv, 6), ba_poses, radius)
    final = jax.tree.map(lambda a, b: jnp.where(adjust, a, b), adjusted, fitted)
    d = jnp.where(adjust, xc[6 * nv :].reshape(n, 3), d0)

    # Step 4: exactness.
    targets = _exact(final, points + d, y, mask)
    targets = jnp.where(seen[:, None], targets, points)
    err = jnp.linalg.norm(jax.vmap(lambda p: project(p, targets))(final) - y, axis=-1)
    if throw:
        z = result.error_if(z, result != optx.RESULTS.successful)
    return ViewsShape(
        pose=final,
        z=z,
        vertices=shaped,
        targets=targets,
        adjusted=adjust,
        displacement=targets - points,
        views_seen=jnp.sum(mask, axis=0),
        paired=paired,
        errors_px=jnp.where(mask, err, 0.0),
        identity_errors_px=id_err,
        outline_errors_px=jnp.where(o_mask, o_err, 0.0),
        outline_index=o_index,
        noise_px=noise,
        result=result,
        num_steps=steps,
    )
