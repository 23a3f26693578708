"""Rigid registration of the generic head to the feature points clicked on a drawing.

The paper (Xu, Akama & Tanaka, registration of the generic MPEG-4 head) estimates rotation,
translation and scale by conjugate-gradient optimisation before the multilevel RBF
deformation makes the feature points exact. Here:

1. Both point sets are normalised (image: centred on the valid points and divided by their RMS
   radius; model: divided by its RMS radius, origin kept) so that every parameter is O(1) and
   the problem is well conditioned for either solver.
2. A closed-form scaled-orthographic pose starts the solve (:func:`initial_poses`): the affine
   camera by linear least squares, whose part in the model's principal plane is then
   completed in closed form to a scaled rotation. The completion has exactly two solutions,
   mirror images of each other through that plane (the depth-flip / Necker ambiguity of a
   nearly flat face); both are refined and the one with the lower final loss is kept.
3. ``optimistix`` refines ``[yaw, pitch, roll, t_x, t_y, log s]``: Levenberg–Marquardt by
   default, the paper's nonlinear conjugate gradient with ``method="cg"``. Robust losses
   (Huber, Cauchy) reweight whole points, so one mis-clicked point loses its pull; fixed
   parameters are held through a mask, so batches with different overrides can be vmapped.
   The angles follow :mod:`kabuki_jax.camera` (yaw outermost), so they are singular only at
   pitch = ±90°, far outside the poses of a drawn head, and any single one can be held.

Camera conventions are those of :mod:`kabuki_jax.camera`.

Minimum input: four valid points (``MIN_POINTS``), not collinear in the image and not collinear
in the model. Four or more *coplanar* model points are accepted, but the two mirror poses then
fit equally well in the orthographic camera, and noise decides between them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .camera import Pose, _angles_to_matrix, _float_dtype, _project_rt, matrix_to_euler, project
from .io import COLLINEAR_RTOL

__all__ = [
    "FIXABLE_PARAMETERS",
    "MIN_POINTS",
    "Registration",
    "initial_poses",
    "register",
    "register_arrays",
]

#: Names accepted by ``fix``, in the order of the arrays ``fix_mask`` / ``fix_values``:
#: angles in degrees, image position of the model origin in pixels, scale in pixels per unit.
FIXABLE_PARAMETERS: tuple[str, ...] = ("yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "scale")

#: Fewest valid points :func:`register` accepts (an orthographic camera has 6 degrees of freedom;
#: three points fit both mirror poses exactly, a fourth out of their plane separates them).
MIN_POINTS = 4

_CAMERAS = ("ortho", "perspective")
_METHODS = ("lm", "cg")
_LOSSES = ("l2", "huber", "cauchy")
# Default robust scale: 2% of the RMS radius of the image points (about 2 px on a face whose
# points spread over 300 px), so that clicking noise stays in the quadratic zone.
_AUTO_LOSS_SCALE = 0.02


class Registration(eqx.Module):
    """The result of :func:`register`.

    Attributes
    ----------
    pose : the fitted :class:`~kabuki_jax.camera.Pose`.
    errors : (n,) reprojection error of each point in pixels; NaN where ``mask`` is False.
    mask : (n,) the points that took part.
    rms : () root-mean-square of ``errors`` over the valid points, pixels.
    num_steps : () solver steps taken by the kept candidate.
    result : the ``optimistix.RESULTS`` of the kept candidate's solve.
    success : () the solve converged and there were at least ``MIN_POINTS`` valid points.
    """

    pose: Pose
    errors: Float[Array, " n"]
    mask: Bool[Array, " n"]
    rms: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: optx.RESULTS
    success: Bool[Array, ""]


class _Frame(eqx.Module):
    """The normalisation of one problem: image centre/radius, model radius."""

    centre: Array  # (2,) pixels
    image_radius: Array  # () pixels
    model_radius: Array  # () model units

    def params_to_pose(self, x: Array, focal: Array, principal_point: Array) -> Pose:
        """Normalised ``[yaw, pitch, roll (rad), t_x, t_y, log s]`` → pose in pixels."""
        return Pose.from_yaw_pitch_roll(
            *jnp.rad2deg(x[:3]),
            t=self.centre + self.image_radius * x[3:5],
            scale=jnp.exp(x[5]) * self.image_radius / self.model_radius,
            focal=focal,
            principal_point=principal_point,
        )

    def values_to_params(self, values: Array) -> Array:
        """``FIXABLE_PARAMETERS`` values (degrees, pixels, pixels per unit) → normalised."""
        scale = jnp.where(values[5] > 0, values[5], 1.0)
        return jnp.concatenate(
            [
                jnp.deg2rad(values[:3]),
                (values[3:5] - self.centre) / self.image_radius,
                jnp.log(scale * self.model_radius / self.image_radius)[None],
            ]
        )


def _frame(model_points: Array, image_points: Array, weights: Array) -> _Frame:
    centre = weights @ image_points
    image_radius = jnp.sqrt(weights @ jnp.sum((image_points - centre) ** 2, axis=-1))
    model_centre = weights @ model_points
    model_radius = jnp.sqrt(weights @ jnp.sum((model_points - model_centre) ** 2, axis=-1))
    # Degenerate inputs are rejected by the front end; the floor only keeps a vmapped batch
    # with an empty row from producing inf.
    return _Frame(
        centre,
        jnp.where(image_radius > 0, image_radius, 1.0),
        jnp.where(model_radius > 0, model_radius, 1.0),
    )


def _closed_form(p: Array, q: Array, weights: Array) -> Array:
    """The two mirror candidate parameter vectors (2, 6) from normalised points.

    ``p`` (n, 3) model points, ``q`` (n, 2) image points, ``weights`` (n,) summing to 1.
    """
    dtype = p.dtype
    sw = jnp.sqrt(weights)[:, None]
    design = jnp.concatenate([p, jnp.ones_like(p[:, :1])], axis=1) * sw
    affine, *_ = jnp.linalg.lstsq(design, q * sw)  # (4, 2): q ≈ [p, 1] @ affine
    # Rows s·R[0] and s·R[1] (image y points down, camera y up).
    m = affine[:3].T * jnp.array([[1.0], [-1.0]], dtype)

    # The principal plane of the model points: the affine fit is well determined inside it
    # even for a flat point set, while its normal component is not.
    mean = weights @ p
    cov = (p - mean).T @ ((p - mean) * weights[:, None])
    _, axes = jnp.linalg.eigh(cov)  # ascending eigenvalues
    normal, plane = axes[:, 0], axes[:, 1:]
    b = m @ plane  # (2, 2) in-plane components of s·R[0], s·R[1]

    # Complete to rows (b_i, k_i) of equal norm that are orthogonal: k1² - k2² = δ and
    # k1·k2 = -β, whose solutions are (k1, k2) and (-k1, -k2).
    delta = b[1] @ b[1] - b[0] @ b[0]
    beta = b[0] @ b[1]
    root = jnp.sqrt(delta**2 + 4 * beta**2)
    k1 = jnp.sqrt(jnp.maximum(0.5 * (root + delta), 0.0))
    k2 = jnp.where(beta >= 0, -1.0, 1.0) * jnp.sqrt(jnp.maximum(0.5 * (root - delta), 0.0))
    k = jnp.stack([k1, k2])
    scale = jnp.sqrt(0.5 * (b[0] @ b[0] + b[1] @ b[1] + k1**2 + k2**2))
    scale = jnp.where(scale > 0, scale, 1.0)

    def candidate(sign):
        rows = (b @ plane.T + sign * k[:, None] * normal) / scale
        rotation = jnp.stack([rows[0], rows[1], jnp.cross(rows[0], rows[1])])
        angles = jnp.deg2rad(matrix_to_euler(rotation))
        rotated = rotation @ mean
        t = weights @ q - scale * jnp.stack([rotated[0], -rotated[1]])
        return jnp.concatenate([angles, t, jnp.log(scale)[None]])

    return jax.vmap(candidate)(jnp.array([1.0, -1.0], dtype))


def _robust_weights(d: Array, loss_code: Array, loss_scale: Array) -> Array:
    """Per-point factor ``w`` with ``|w·d|² = ρ(|d|)``: the square root of the robust loss.

    Huber ``ρ(e) = e²`` for ``e ≤ c`` and ``2ce - c²`` beyond; Cauchy ``ρ(e) = c² log(1 + e²/c²)``.
    Both equal ``e²`` near 0, so ``w → 1`` there; the wheres keep every branch finite (and its
    gradient finite) for ``e = 0``.
    """
    eps = jnp.finfo(d.dtype).eps
    c2 = loss_scale**2
    e2 = jnp.sum(d * d, axis=-1)
    far = e2 > c2
    e = jnp.sqrt(jnp.where(far, e2, c2))
    huber = jnp.where(far, jnp.sqrt(2 * loss_scale * e - c2) / e, 1.0)
    x = e2 / c2
    big = x > jnp.sqrt(eps)
    x_safe = jnp.where(big, x, 1.0)
    cauchy = jnp.sqrt(jnp.where(big, jnp.log1p(x_safe) / x_safe, 1 - x / 2 + x**2 / 3))
    return jnp.select([loss_code == 1, loss_code == 2], [huber, cauchy], jnp.ones_like(e2))


class _Problem(eqx.Module):
    """Everything the residual needs, in normalised units (passed as ``args``)."""

    p: Array
    q: Array
    mask: Array
    fix_mask: Array
    fix_params: Array
    inv_focal: Array
    principal_point: Array
    loss_code: Array
    loss_scale: Array

    def effective(self, x: Array) -> Array:
        return jnp.where(self.fix_mask, self.fix_params, x)

    def differences(self, x: Array) -> Array:
        x = self.effective(x)
        proj = _project_rt(
            _angles_to_matrix(x[:3]),
            x[3:5],
            jnp.exp(x[5]),
            self.inv_focal,
            self.principal_point,
            self.p,
        )
        return jnp.where(self.mask[:, None], self.q - proj, 0.0)

    def residuals(self, x: Array) -> Array:
        d = self.differences(x)
        w = _robust_weights(d, self.loss_code, self.loss_scale)
        # The held parameters get a residual of their own: it is zero at the start and keeps
        # the Jacobian (and the implicit-function adjoint) full rank.
        held = jnp.where(self.fix_mask, x - self.fix_params, 0.0)
        return jnp.concatenate([(w[:, None] * d).ravel(), held])

    def objective(self, x: Array) -> Array:
        r = self.residuals(x)
        return 0.5 * (r @ r)


def _tolerances(dtype, rtol, atol) -> tuple[float, float]:
    # Tighter than sqrt(eps) would stall float32 on rounding noise; looser loses accuracy.
    default = float(np.sqrt(np.finfo(dtype).eps))
    return (default if rtol is None else rtol), (default if atol is None else atol)


class _SameDtypeTrustRegion(optx.AbstractSearch):
    """``optx.ClassicalTrustRegion`` whose state takes the dtype of ``y``.

    Its own state starts as a default-precision scalar, which breaks float32 solves when x64
    is switched on (optimistix issues #155/#207); everything else is delegated unchanged.
    """

    inner: optx.ClassicalTrustRegion

    def init(self, y, f_info_struct):
        state = self.inner.init(y, f_info_struct)
        return jax.tree.map(lambda a: a.astype(y.dtype), state)

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        return self.inner.step(first_step, y, y_eval, f_info, f_eval_info, state)


def _levenberg_marquardt(rtol: float, atol: float) -> optx.LevenbergMarquardt:
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    return eqx.tree_at(lambda s: s.search, solver, _SameDtypeTrustRegion(solver.search))


def _solve(problem: _Problem, x0: Array, method: str, max_steps: int, rtol, atol):
    rtol, atol = _tolerances(x0.dtype, rtol, atol)
    if method == "lm":
        sol = optx.least_squares(
            lambda x, pr: pr.residuals(x),
            _levenberg_marquardt(rtol, atol),
            x0,
            problem,
            max_steps=max_steps,
            throw=False,
        )
    else:
        sol = optx.minimise(
            lambda x, pr: pr.objective(x),
            optx.NonlinearCG(rtol=rtol, atol=atol),
            x0,
            problem,
            max_steps=max_steps,
            throw=False,
        )
    x = problem.effective(sol.value)
    return x, problem.objective(sol.value), sol.result, sol.stats["num_steps"]


def _prepare(model_points, image_points, mask) -> tuple[Array, Array, Array, Array, _Frame]:
    """Common dtype, hidden points zeroed, weights ``mask / n_valid`` and the normalisation."""
    dtype = _float_dtype(model_points, image_points)
    mask = jnp.asarray(mask, bool)
    # Hidden points may hold NaN: replace them before anything (including gradients) sees them.
    p_px = jnp.where(mask[:, None], jnp.asarray(model_points, dtype), 0.0)
    q_px = jnp.where(mask[:, None], jnp.asarray(image_points, dtype), 0.0)
    weights = mask / jnp.maximum(jnp.sum(mask), 1).astype(dtype)
    return p_px, q_px, mask, weights, _frame(p_px, q_px, weights)


@eqx.filter_jit
def _register_jit(
    model_points,
    image_points,
    mask,
    fix_mask,
    fix_values,
    focal,
    principal_point,
    loss_code,
    loss_scale,
    use_init,
    init_values,
    method,
    max_steps,
    rtol,
    atol,
) -> Registration:
    p_px, q_px, mask, weights, frame = _prepare(model_points, image_points, mask)
    dtype = p_px.dtype
    focal = jnp.asarray(focal, dtype)
    principal_point = jnp.asarray(principal_point, dtype)
    loss_scale = jnp.asarray(loss_scale, dtype)

    p = p_px / frame.model_radius
    q = (q_px - frame.centre) / frame.image_radius
    fix_mask = jnp.asarray(fix_mask, bool)
    fix_params = frame.values_to_params(jnp.asarray(fix_values, dtype))
    problem = _Problem(
        p,
        q,
        mask,
        fix_mask,
        fix_params,
        frame.image_radius / focal,
        (principal_point - frame.centre) / frame.image_radius,
        jnp.asarray(loss_code),
        loss_scale / frame.image_radius,
    )

    # A given start fills both candidate slots, so that every call shares one compilation.
    starts = jnp.where(
        use_init,
        frame.values_to_params(jnp.asarray(init_values, dtype)),
        _closed_form(p, q, weights),
    )
    # The solution does not depend on where the solve starts (only on which basin), so no
    # gradient flows through the closed form.
    starts = jax.lax.stop_gradient(jnp.where(fix_mask, fix_params, starts))

    xs, losses, results, steps = jax.vmap(
        lambda x0: _solve(problem, x0, method, max_steps, rtol, atol)
    )(starts)
    best = jnp.argmin(jnp.where(jnp.isnan(losses), jnp.inf, losses))
    x, result, num_steps = jax.tree.map(lambda a: a[best], (xs, results, steps))

    pose = frame.params_to_pose(x, focal, principal_point)
    d = jnp.where(mask[:, None], q_px - project(pose, p_px), 0.0)
    sq = jnp.sum(d * d, axis=-1)
    errors = jnp.where(mask, jnp.sqrt(jnp.where(mask, sq, 1.0)), jnp.nan)
    n_valid = jnp.sum(mask)
    rms = jnp.sqrt(jnp.sum(sq) / jnp.maximum(n_valid, 1))
    success = (result == optx.RESULTS.successful) & (n_valid >= MIN_POINTS)
    return Registration(pose, errors, mask, rms, num_steps, result, success)


def _choice(value: str, options: tuple[str, ...], name: str) -> str:
    if value not in options:
        raise ValueError(f"`{name}` should be one of {options}, not {value!r}.")
    return value


def register_arrays(
    model_points: Float[ArrayLike, "n 3"],
    image_points: Float[ArrayLike, "n 2"],
    mask: Bool[ArrayLike, " n"],
    *,
    focal: Float[ArrayLike, ""] = math.inf,
    principal_point: Float[ArrayLike, "2"] | None = None,
    loss: str = "l2",
    loss_scale: Float[ArrayLike, ""] | None = None,
    fix_mask: Bool[ArrayLike, "6"] | None = None,
    fix_values: Float[ArrayLike, "6"] | None = None,
    init: Pose | None = None,
    method: str = "lm",
    max_steps: int | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> Registration:
    """The jit- and vmap-able core of :func:`register`, on arrays only.

    Performs no value checks (the front end :func:`register` does); a batch item with fewer
    than ``MIN_POINTS`` valid points comes back with ``success = False``. Every array argument
    may be batched by ``jax.vmap``; the strings, ``max_steps``, ``rtol`` and ``atol`` are
    static. The loss kind is passed to the compiled solve as an integer, so all three losses
    share one compilation.

    Parameters
    ----------
    model_points, image_points, mask
        (n, 3) model points, (n, 2) pixels, (n,) which points take part. Entries where
        ``mask`` is False are ignored and may be NaN.
    focal
        Focal length in pixels; ``inf`` (the default) is the scaled orthographic camera.
    principal_point
        (2,) pixels; ``None`` uses the centroid of the valid image points.
    loss, loss_scale
        ``"l2"``, ``"huber"`` or ``"cauchy"``; the scale ``c`` in pixels where the robust
        losses start to discount (``None``: 2% of the RMS radius of the valid image points).
    fix_mask, fix_values
        (6,) which of ``FIXABLE_PARAMETERS`` are held, and at which values (degrees, pixels,
        pixels per model unit). Held parameters never move.
    init
        A starting pose, used instead of the two closed-form candidates.
    method, max_steps, rtol, atol
        ``"lm"`` (Levenberg–Marquardt, default 256 steps) or ``"cg"`` (nonlinear conjugate
        gradient, default 2048 steps); tolerances on the normalised parameters and residuals,
        ``sqrt(eps)`` of the dtype by default.
    """
    _choice(method, _METHODS, "method")
    loss_code = jnp.asarray(_LOSSES.index(_choice(loss, _LOSSES, "loss")))
    if max_steps is None:
        max_steps = 256 if method == "lm" else 2048
    # Defaults become arrays here, outside the compiled solve, so that one compilation serves
    # every combination of given and default arguments.
    dtype = _float_dtype(model_points, image_points)
    if principal_point is None or loss_scale is None:
        frame = _prepare(model_points, image_points, mask)[-1]
        principal_point = frame.centre if principal_point is None else principal_point
        loss_scale = _AUTO_LOSS_SCALE * frame.image_radius if loss_scale is None else loss_scale
    n_fix = len(FIXABLE_PARAMETERS)
    fix_mask = jnp.zeros(n_fix, bool) if fix_mask is None else jnp.asarray(fix_mask, bool)
    fix_values = jnp.zeros(n_fix, dtype) if fix_values is None else jnp.asarray(fix_values, dtype)
    if init is None:
        use_init, init_values = jnp.asarray(False), jnp.zeros(n_fix, dtype)
    else:
        use_init = jnp.asarray(True)
        init_values = jnp.concatenate([init.yaw_pitch_roll_deg(), init.t, init.scale[None]])
    return _register_jit(
        model_points,
        image_points,
        mask,
        fix_mask,
        fix_values,
        jnp.asarray(focal, dtype),
        jnp.asarray(principal_point, dtype),
        loss_code,
        jnp.asarray(loss_scale, dtype),
        use_init,
        init_values.astype(dtype),
        method,
        max_steps,
        rtol,
        atol,
    )


@eqx.filter_jit
def initial_poses(
    model_points: Float[ArrayLike, "n 3"],
    image_points: Float[ArrayLike, "n 2"],
    mask: Bool[ArrayLike, " n"] | None = None,
) -> Pose:
    """The two closed-form scaled-orthographic candidates that start :func:`register`.

    The affine camera ``q ≈ A [p; 1]`` is fitted by linear least squares over the valid points;
    its part inside the model's principal plane (well determined even for a flat point set)
    is completed to a scaled rotation, with ``s`` the common row norm. The two completions
    are mirror images through that plane. For noise-free non-coplanar points one of them is
    exact. Returns a :class:`Pose` whose fields have a leading axis of length 2.
    """
    if mask is None:
        mask = jnp.ones(jnp.shape(model_points)[0], bool)
    p_px, q_px, mask, weights, frame = _prepare(model_points, image_points, mask)
    dtype = p_px.dtype
    starts = _closed_form(
        p_px / frame.model_radius, (q_px - frame.centre) / frame.image_radius, weights
    )
    inf = jnp.asarray(math.inf, dtype)
    return jax.vmap(lambda x: frame.params_to_pose(x, inf, jnp.zeros(2, dtype)))(starts)


def _finite_points(x: np.ndarray, mask: np.ndarray, name: str) -> None:
    bad = np.flatnonzero(mask & ~np.all(np.isfinite(x), axis=1))
    if bad.size:
        raise ValueError(f"`{name}` holds NaN or inf at valid points {bad.tolist()}.")


def _check_spread(x: np.ndarray, name: str) -> None:
    """Reject valid points that are all coincident or on one line."""
    centred = x - x.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if not sv[0] > 0 or sv[1] <= COLLINEAR_RTOL * sv[0]:
        raise ValueError(
            f"`{name}` are collinear or coincident (singular values {sv.tolist()}); the pose "
            "needs points that span a plane."
        )


def _positive_scalar(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"`{name}` should be a number, not {value!r}.") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"`{name}` must be finite and > 0, not {value}.")
    return value


def _fix_arrays(fix: Mapping[str, float] | None, dtype) -> tuple[np.ndarray, np.ndarray]:
    fix_mask = np.zeros(len(FIXABLE_PARAMETERS), bool)
    fix_values = np.zeros(len(FIXABLE_PARAMETERS), dtype)
    if fix is None:
        return fix_mask, fix_values
    if not isinstance(fix, Mapping):
        raise ValueError(f"`fix` should be a mapping of parameter names to values, not {fix!r}.")
    for key, value in fix.items():
        if key not in FIXABLE_PARAMETERS:
            raise ValueError(f"`fix` has unknown key {key!r}; known keys: {FIXABLE_PARAMETERS}.")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"`fix[{key!r}]` should be a number, not {value!r}.") from None
        if key == "scale":
            _positive_scalar(value, "fix['scale']")
        elif not math.isfinite(value):
            raise ValueError(f"`fix[{key!r}]` must be finite, not {value}.")
        index = FIXABLE_PARAMETERS.index(key)
        fix_mask[index] = True
        fix_values[index] = value
    return fix_mask, fix_values


def register(
    model_points: Float[ArrayLike, "n 3"],
    image_points: Float[ArrayLike, "n 2"],
    *,
    mask: Bool[ArrayLike, " n"] | None = None,
    camera: str = "ortho",
    focal: float | None = None,
    principal_point: Float[ArrayLike, "2"] | None = None,
    method: str = "lm",
    loss: str = "l2",
    loss_scale: float | None = None,
    fix: Mapping[str, float] | None = None,
    init: Pose | None = None,
    max_steps: int | None = None,
    rtol: float | None = None,
    atol: float | None = None,
) -> Registration:
    """Pose of the generic head in a drawing from corresponding feature points.

    The rigid registration of the paper (rotation, translation and scale, there by conjugate
    gradient) before the RBF deformation; see the module docstring for the method.

    Parameters
    ----------
    model_points
        (n, 3) feature points on the head model (model units, conventions of
        :mod:`kabuki_jax.camera`), e.g. ``head.fdp_positions(names)``.
    image_points
        (n, 2) the same points clicked on the drawing, pixels (origin top-left, y down).
    mask
        (n,) bool, which points take part (default: all). Hidden points may be NaN.
        At least ``MIN_POINTS`` = 4 must be valid, not collinear in the image or the model.
    camera
        ``"ortho"`` (scaled orthographic, the paper's camera) or ``"perspective"``.
    focal
        Focal length in pixels; required for, and only accepted with, ``"perspective"``.
    principal_point
        (2,) pixels, perspective only; default the centroid of the valid image points (pass
        the image centre when the drawing's framing is known).
    method
        ``"lm"`` (Levenberg–Marquardt, the default) or ``"cg"`` (nonlinear conjugate gradient,
        as in the paper; needs a few hundred steps).
    loss, loss_scale
        ``"l2"``, ``"huber"`` or ``"cauchy"``, and the error in pixels beyond which a point's
        pull is reduced (default 2% of the RMS radius of the valid image points).
    fix
        Manual overrides held constant, keys from ``FIXABLE_PARAMETERS``: ``"yaw_deg"``,
        ``"pitch_deg"``, ``"roll_deg"`` (degrees), ``"tx"``, ``"ty"`` (pixels: where the
        model origin lands) and ``"scale"`` (pixels per model unit; ``focal / depth`` of the
        model origin for the perspective camera), e.g. ``{"yaw_deg": 30}``.
    init
        A starting pose instead of the closed-form candidates (only its rotation, ``t`` and
        ``scale`` are used).
    max_steps, rtol, atol
        Solver limits; see :func:`register_arrays`.

    Returns
    -------
    Registration
        Pose, per-point errors (pixels, NaN for masked points), RMS error, steps, solver
        result and a success flag. A solve that does not converge is reported there
        (``success = False``), not raised.

    Raises
    ------
    ValueError
        Naming the argument: wrong shapes or lengths, NaN/inf at valid points, too few or
        collinear points, an unknown ``camera``/``method``/``loss`` or ``fix`` key, a
        non-positive ``focal``/``loss_scale``/``fix["scale"]``, or ``focal`` without
        ``camera="perspective"``.

    Examples
    --------
    >>> import numpy as np
    >>> from kabuki_jax.camera import Pose, project
    >>> rng = np.random.default_rng(0)
    >>> points = rng.normal(size=(10, 3))
    >>> truth = Pose.from_yaw_pitch_roll(30.0, 5.0, 0.0, t=(200.0, 240.0), scale=80.0)
    >>> fit = register(points, project(truth, points))
    >>> bool(np.allclose(fit.pose.yaw_pitch_roll_deg(), [30.0, 5.0, 0.0], atol=1e-3))
    True
    """
    model = np.asarray(model_points)
    image = np.asarray(image_points)
    if model.ndim != 2 or model.shape[1] != 3:
        raise ValueError(f"`model_points` should have shape (n, 3), not {model.shape}.")
    n = model.shape[0]
    if image.shape != (n, 2):
        raise ValueError(
            f"`image_points` should have shape ({n}, 2) to match `model_points`, not {image.shape}."
        )
    for name, x in (("model_points", model), ("image_points", image)):
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise ValueError(f"`{name}` should hold real numbers, not {x.dtype}.")
    if mask is None:
        valid = np.ones(n, bool)
    else:
        valid = np.asarray(mask)
        if valid.shape != (n,) or valid.dtype != np.bool_:
            raise ValueError(
                f"`mask` should be a boolean array of shape ({n},), "
                f"not {valid.dtype} of shape {valid.shape}."
            )
    _finite_points(model, valid, "model_points")
    _finite_points(image, valid, "image_points")
    n_valid = int(valid.sum())
    if n_valid < MIN_POINTS:
        raise ValueError(
            f"`image_points` has {n_valid} valid points; the pose needs at least {MIN_POINTS}."
        )
    _check_spread(image[valid].astype(np.float64), "image_points")
    _check_spread(model[valid].astype(np.float64), "model_points")

    _choice(camera, _CAMERAS, "camera")
    _choice(method, _METHODS, "method")
    _choice(loss, _LOSSES, "loss")
    dtype = np.dtype(_float_dtype(model, image))
    if camera == "ortho":
        for name, value in (("focal", focal), ("principal_point", principal_point)):
            if value is not None:
                raise ValueError(f"`{name}` is only used with camera='perspective'.")
        focal_value = math.inf
    else:
        if focal is None:
            raise ValueError("`focal` (pixels) is required with camera='perspective'.")
        focal_value = _positive_scalar(focal, "focal")
        if principal_point is not None:
            principal_point = np.asarray(principal_point, dtype)
            if principal_point.shape != (2,) or not np.all(np.isfinite(principal_point)):
                raise ValueError(
                    f"`principal_point` should be 2 finite pixels, not {principal_point}."
                )
    if loss_scale is not None:
        loss_scale = np.asarray(_positive_scalar(loss_scale, "loss_scale"), dtype)
    fix_mask, fix_values = _fix_arrays(fix, dtype)
    if init is not None and not isinstance(init, Pose):
        raise ValueError(f"`init` should be a Pose, not {type(init).__name__}.")
    if max_steps is not None and not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"`max_steps` should be a positive integer, not {max_steps!r}.")
    for name, value in (("rtol", rtol), ("atol", atol)):
        if value is not None:
            _positive_scalar(value, name)

    return register_arrays(
        model.astype(dtype),
        image.astype(dtype),
        valid,
        focal=np.asarray(focal_value, dtype),
        principal_point=principal_point,
        loss=loss,
        loss_scale=loss_scale,
        fix_mask=fix_mask,
        fix_values=fix_values,
        init=init,
        method=method,
        max_steps=max_steps,
        rtol=None if rtol is None else float(rtol),
        atol=None if atol is None else float(atol),
    )
