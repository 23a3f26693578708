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
   default, the paper's nonlinear conjugate gradient with ``solver=optx.NonlinearCG(...)``
   (:class:`RegistrationSettings`). Robust losses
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
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._blas import blas_limited
from ._solvers import levenberg_marquardt
from .camera import (
    AbstractCamera,
    Orthographic,
    Pose,
    _angles_to_matrix,
    _float_dtype,
    _project_rt,
    _real_scalar,
    matrix_to_euler,
    project,
)
from .io import COLLINEAR_RTOL, KabukiInputError

__all__ = [
    "COLLINEAR_RTOL",
    "FIXABLE_PARAMETERS",
    "L2",
    "MIN_POINTS",
    "VIEW_CODES",
    "AbstractLoss",
    "Cauchy",
    "Huber",
    "Registration",
    "RegistrationSettings",
    "default_solver",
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

#: The view hints of a points file, as the integer codes the compiled fit uses.
VIEW_CODES: tuple[str, ...] = ("auto", "front", "left", "right")

# Default robust scale: 2% of the RMS radius of the image points (about 2 px on a face whose
# points spread over 300 px), so that clicking noise stays in the quadratic zone.
_AUTO_LOSS_SCALE = 0.02
# Where the extra starting candidate begins for each view (yaw in degrees): a side view starts
# turned to that side, the others frontal.
_VIEW_START_YAW = (0.0, 0.0, 60.0, -60.0)
# A pose "faces away" when the face's axis points more than 110° from the viewer: a profile
# (90°) with some noise is still a face, a head seen from behind (149° was reported) is not.
_FACING_MIN_COS = math.cos(math.radians(110.0))
# A frontal drawing whose fit turns further than this contradicts its "front" label.
_FRONT_MAX_YAW = 45.0
# A side view's sign: "left" may reach this far to the other side before it contradicts.
_SIDE_SLACK_YAW = 5.0


# --- settings --------------------------------------------------------------------------------


class AbstractLoss(eqx.Module):
    """A robust loss ``ρ(e)`` on each point's reprojection distance ``e`` (pixels).

    ``scale`` is the distance from which a point's pull is reduced; ``None`` takes 2% of the
    RMS radius of the drawing's valid points. Every loss is passed to the compiled solve as an
    integer code and a scale, so changing the loss never recompiles it.
    """

    scale: eqx.AbstractVar[Float[Array, ""] | None]
    code: ClassVar[int]

    def scale_or_nan(self, dtype) -> Float[Array, ""]:
        if self.scale is None:
            return jnp.asarray(jnp.nan, dtype)
        return jnp.asarray(self.scale, dtype)

    def to_json(self) -> dict[str, Any]:
        return {"type": type(self).__name__, "scale_px": _json_scalar(self.scale)}


def _loss_scale(value, name: str) -> Float[Array, ""] | None:
    if value is None:
        return None
    number = _settings_scalar(value, name)
    if not (math.isfinite(number) and number > 0):
        raise KabukiInputError(f"`{name}` should be finite and > 0 (pixels), not {number!r}")
    return jnp.asarray(number, _float_dtype(number))


class L2(AbstractLoss):
    """Least squares, ``ρ(e) = e²``."""

    scale: None = None
    code: ClassVar[int] = 0

    def to_json(self) -> dict[str, Any]:
        return {"type": "L2"}


class Huber(AbstractLoss):
    """Huber: ``ρ(e) = e²`` up to ``delta`` pixels and ``2·delta·e − delta²`` beyond."""

    scale: Float[Array, ""] | None
    code: ClassVar[int] = 1

    def __init__(self, delta: float | None = None):
        self.scale = _loss_scale(delta, "delta")

    @property
    def delta(self):
        return self.scale


class Cauchy(AbstractLoss):
    """Cauchy (Lorentzian): ``ρ(e) = c² log(1 + e²/c²)``, ``c = scale`` pixels."""

    scale: Float[Array, ""] | None
    code: ClassVar[int] = 2

    def __init__(self, scale: float | None = None):
        self.scale = _loss_scale(scale, "scale")


def _settings_scalar(value, name: str) -> float:
    try:
        return _real_scalar(value, name)
    except ValueError as err:
        raise KabukiInputError(str(err)) from None


def _json_scalar(value) -> float | None:
    return None if value is None else float(value)


Solver = optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser


def default_solver(kind: str = "lm", dtype=None) -> Solver:
    """The registration solver: ``"lm"`` (Levenberg–Marquardt) or ``"cg"`` (the paper's
    nonlinear conjugate gradient), with ``rtol = atol = sqrt(eps)`` of ``dtype`` (default: the
    default float dtype). Tighter would stall float32 on rounding noise; looser loses
    accuracy."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    tol = float(np.sqrt(np.finfo(dtype).eps))
    if kind == "lm":
        return levenberg_marquardt(tol, tol)
    if kind == "cg":
        return optx.NonlinearCG(rtol=tol, atol=tol)
    raise KabukiInputError(f"`kind` should be 'lm' or 'cg', not {kind!r}")


class RegistrationSettings(eqx.Module):
    """How the generic head is registered to a drawing (rotation, translation, scale).

    Parameters
    ----------
    camera
        :class:`~kabuki_jax.camera.Orthographic` (the paper's camera, default) or
        :class:`~kabuki_jax.camera.Perspective` ``(focal)``.
    loss
        :class:`Huber` (default; the drawn face is never the generic head, and its most
        individual features would otherwise tilt the pose), :class:`L2` or :class:`Cauchy`.
    solver
        An optimistix least-squares solver or minimiser, e.g.
        ``optx.LevenbergMarquardt(rtol, atol)`` or the paper's ``optx.NonlinearCG(rtol, atol)``;
        ``None`` is :func:`default_solver` for the dtype of the fit.
    fix
        Pose parameters held during the solve, keys from ``FIXABLE_PARAMETERS``:
        ``"yaw_deg"``, ``"pitch_deg"``, ``"roll_deg"`` (degrees), ``"tx"``, ``"ty"`` (pixels:
        where the model origin lands) and ``"scale"`` (pixels per model unit).
    max_steps
        Solver steps (default 1024 for least squares, 2048 for a minimiser). With the robust
        losses Levenberg–Marquardt converges only linearly when points sit near the loss's
        bend: of 360 cross-model views of 60 Surrey faces the median solve took 37–39 steps and
        the slowest 388 (float64), which the former default of 256 reported as a failure.
    ambiguity
        Candidate poses whose losses differ by less than this fraction are not told apart by
        the points; the most frontal of them is kept (issue: a symmetric face fitted at +31° or
        −31° depending on rounding).

    Numeric settings are arrays, so new values reuse the compiled fit.
    """

    camera: AbstractCamera
    loss: AbstractLoss
    solver: Solver | None
    fix_mask: Bool[Array, "6"]
    fix_values: Float[Array, "6"]
    ambiguity: Float[Array, ""]
    max_steps: int | None = eqx.field(static=True)

    def __init__(
        self,
        camera: AbstractCamera | None = None,
        loss: AbstractLoss | None = None,
        solver: Solver | None = None,
        fix: Mapping[str, float] | None = None,
        max_steps: int | None = None,
        ambiguity: float = 0.01,
    ):
        camera = Orthographic() if camera is None else camera
        loss = Huber() if loss is None else loss
        if not isinstance(camera, AbstractCamera):
            raise KabukiInputError(
                "`camera` should be kabuki_jax.camera.Orthographic() or Perspective(focal), "
                f"not {_short(camera)}"
            )
        if not isinstance(loss, AbstractLoss):
            raise KabukiInputError(
                f"`loss` should be L2(), Huber(delta) or Cauchy(scale), not {_short(loss)}"
            )
        if solver is not None and not isinstance(solver, Solver):
            raise KabukiInputError(
                "`solver` should be an optimistix least-squares solver or minimiser "
                f"(e.g. optx.LevenbergMarquardt(rtol, atol)), not {_short(solver)}"
            )
        if max_steps is not None and (
            isinstance(max_steps, bool)
            or not isinstance(max_steps, int | np.integer)
            or not 1 <= max_steps <= 100_000
        ):
            raise KabukiInputError(
                f"`max_steps` should be an int in [1, 100000], not {_short(max_steps)}"
            )
        amb = _settings_scalar(ambiguity, "ambiguity")
        if not 0 <= amb < 1:
            raise KabukiInputError(f"`ambiguity` should lie in [0, 1), not {amb!r}")
        fix_mask, fix_values = _fix_arrays(fix)
        self.camera = camera
        self.loss = loss
        self.solver = solver
        self.fix_mask = jnp.asarray(fix_mask)
        self.fix_values = jnp.asarray(fix_values, _float_dtype(0.0))
        self.ambiguity = jnp.asarray(amb, _float_dtype(0.0))
        self.max_steps = None if max_steps is None else int(max_steps)

    @property
    def fix(self) -> dict[str, float]:
        """The held parameters as a ``{name: value}`` mapping."""
        mask, values = np.asarray(self.fix_mask), np.asarray(self.fix_values)
        return {n: float(v) for n, m, v in zip(FIXABLE_PARAMETERS, mask, values, strict=True) if m}

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description (what ``fit.json`` records)."""
        camera = {"type": type(self.camera).__name__}
        if hasattr(self.camera, "focal"):
            camera["focal_px"] = float(self.camera.focal)
            pp = self.camera.principal_point
            camera["principal_point_px"] = None if pp is None else [float(a) for a in pp]
        solver = self.solver
        return {
            "camera": camera,
            "loss": self.loss.to_json(),
            "solver": None
            if solver is None
            else {
                "type": type(solver).__name__,
                "rtol": float(solver.rtol),
                "atol": float(solver.atol),
            },
            "max_steps": self.max_steps,
            "fix": self.fix,
            "ambiguity": float(self.ambiguity),
        }


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _fix_arrays(fix: Mapping[str, float] | None) -> tuple[np.ndarray, np.ndarray]:
    fix_mask = np.zeros(len(FIXABLE_PARAMETERS), bool)
    fix_values = np.zeros(len(FIXABLE_PARAMETERS), np.float64)
    if fix is None:
        return fix_mask, fix_values
    if not isinstance(fix, Mapping):
        raise KabukiInputError(
            f"`fix` should be a mapping of parameter names to values, not {_short(fix)}"
        )
    for key, value in fix.items():
        if key not in FIXABLE_PARAMETERS:
            raise KabukiInputError(
                f"`fix` has unknown key {_short(key)}; known keys: {', '.join(FIXABLE_PARAMETERS)}"
            )
        try:
            number = _real_scalar(value, f"fix[{key!r}]")
        except ValueError as err:
            raise KabukiInputError(str(err)) from None
        if not math.isfinite(number) or (key == "scale" and not number > 0):
            what = "finite and > 0" if key == "scale" else "finite"
            raise KabukiInputError(f"`fix[{key!r}]` must be {what}, not {number}")
        index = FIXABLE_PARAMETERS.index(key)
        fix_mask[index] = True
        fix_values[index] = number
    return fix_mask, fix_values


class _RegArrays(eqx.Module):
    """The numeric registration settings as arrays of one dtype (the compiled fit's input)."""

    focal: Array
    principal_point: Array  # NaN: the centroid of the valid image points
    loss_code: Array
    loss_scale: Array  # NaN: _AUTO_LOSS_SCALE of the RMS radius
    fix_mask: Array
    fix_values: Array
    ambiguity: Array


def _reg_arrays(settings: RegistrationSettings, dtype) -> _RegArrays:
    return _RegArrays(
        settings.camera.focal_length(dtype),
        settings.camera.principal_point_or_nan(dtype),
        jnp.asarray(settings.loss.code, jnp.int32),
        settings.loss.scale_or_nan(dtype),
        settings.fix_mask,
        settings.fix_values.astype(dtype),
        settings.ambiguity.astype(dtype),
    )


def _solver_for(settings: RegistrationSettings, dtype) -> tuple[Solver, int]:
    solver = default_solver("lm", dtype) if settings.solver is None else settings.solver
    if isinstance(getattr(solver, "search", None), optx.ClassicalTrustRegion):
        solver = eqx.tree_at(lambda s: s.search, solver, _SameDtypeTrustRegion(solver.search))
    least_squares = isinstance(solver, optx.AbstractLeastSquaresSolver)
    max_steps = settings.max_steps or (1024 if least_squares else 2048)
    return solver, max_steps


# --- the result --------------------------------------------------------------------------------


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
    faces_away : () the kept pose shows the back of the head (no drawing does: left and right
        are probably swapped).
    view_agrees : () the kept pose agrees with the view hint ("left": yaw ≥ −5°, "right":
        yaw ≤ 5°, "front": |yaw| ≤ 45°, "auto": always).
    candidate : () which start won: 0 and 1 the closed-form mirror pair, 2 the view's start.
    """

    pose: Pose
    errors: Float[Array, " n"]
    mask: Bool[Array, " n"]
    rms: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: optx.RESULTS
    success: Bool[Array, ""]
    faces_away: Bool[Array, ""]
    view_agrees: Bool[Array, ""]
    candidate: Int[Array, ""]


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


def _prepare(model_points, image_points, mask) -> tuple[Array, Array, Array, Array, _Frame]:
    """Common dtype, hidden points zeroed, weights ``mask / n_valid`` and the normalisation."""
    dtype = _float_dtype(model_points, image_points)
    mask = jnp.asarray(mask, bool)
    # Hidden points may hold NaN: replace them before anything (including gradients) sees them.
    p_px = jnp.where(mask[:, None], jnp.asarray(model_points, dtype), 0.0)
    q_px = jnp.where(mask[:, None], jnp.asarray(image_points, dtype), 0.0)
    weights = mask / jnp.maximum(jnp.sum(mask), 1).astype(dtype)
    return p_px, q_px, mask, weights, _frame(p_px, q_px, weights)


def _solve(problem: _Problem, x0: Array, solver: Solver, max_steps: int):
    if isinstance(solver, optx.AbstractLeastSquaresSolver):
        sol = optx.least_squares(
            lambda x, pr: pr.residuals(x), solver, x0, problem, max_steps=max_steps, throw=False
        )
    else:
        sol = optx.minimise(
            lambda x, pr: pr.objective(x), solver, x0, problem, max_steps=max_steps, throw=False
        )
    x = problem.effective(sol.value)
    return x, problem.objective(sol.value), sol.result, sol.stats["num_steps"]


def _view_agrees(yaw: Array, view_code: Array) -> Array:
    # "left": the drawing shows the subject's left side, which is yaw > 0 (kabuki_jax.camera).
    return jnp.select(
        [view_code == 1, view_code == 2, view_code == 3],
        [jnp.abs(yaw) <= _FRONT_MAX_YAW, yaw >= -_SIDE_SLACK_YAW, yaw <= _SIDE_SLACK_YAW],
        True,
    )


def _choose(losses: Array, yaws: Array, facing: Array, view_code: Array, ambiguity: Array):
    """Index of the kept candidate (see :func:`register_core`)."""
    finite = jnp.isfinite(losses)
    eps = 10 * jnp.finfo(losses.dtype).eps
    # The held frontal candidate (views "auto" and "front") only settles a mirror tie.
    usable = finite & ((jnp.arange(3) < 2) | (view_code >= 2))
    usable = jnp.where(jnp.any(usable), usable, finite)
    # A side view's label decides the side: the mirror pair fits both sides about equally.
    side = usable & (view_code >= 2) & _view_agrees(yaws, view_code)
    eligible = jnp.where(jnp.any(side), side, usable)
    best = jnp.min(jnp.where(eligible, losses, jnp.inf))
    # Among poses the points do not tell apart, one that faces the viewer.
    tied = eligible & (losses <= best + ambiguity * best + eps)
    preferred = jnp.where(jnp.any(tied & facing), tied & facing, eligible)
    choice = jnp.argmin(jnp.where(preferred, losses, jnp.inf))
    # The mirror pair at opposite yaws, equally good: the points cannot tell the sides apart,
    # which is what a frontal face shows. Keep the frontal candidate (yaw held at 0).
    pair = losses[:2]
    mirror_tie = (
        (view_code < 2)
        & jnp.all(finite)
        & (jnp.abs(pair[0] - pair[1]) <= ambiguity * jnp.min(pair) + eps)
        & (yaws[0] * yaws[1] < 0)
    )
    return jnp.where(mirror_tie, 2, choice)


def register_core(
    model_points: Float[Array, "n 3"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    arrays: _RegArrays,
    view_code: Int[Array, ""],
    init_values: Float[Array, "6"],
    use_init: Bool[Array, ""],
    solver: Solver,
    max_steps: int,
) -> Registration:
    """One registration, traced: no checks, no jit of its own (the batch vmaps it).

    Three candidates are refined: the closed-form mirror pair, and a third that depends on the
    view hint — for "left"/"right" a start turned 60° to that side (the retry for a pose on
    the wrong side), otherwise the frontal pose (yaw held at 0). All start at the closed
    form's translation and scale; a given ``init`` fills every slot instead. The kept
    candidate is, among those whose yaw agrees with a side view's label (when any does), the
    one with the lowest loss — except that a pose facing the viewer is preferred to one
    facing away when their losses are within ``ambiguity`` of each other, and that when the
    mirror pair fits equally well at opposite yaws, the frontal candidate wins.
    """
    p_px, q_px, mask, weights, frame = _prepare(model_points, image_points, mask)
    dtype = p_px.dtype
    focal = arrays.focal.astype(dtype)
    principal_point = jnp.where(
        jnp.isnan(arrays.principal_point), frame.centre, arrays.principal_point
    ).astype(dtype)
    loss_scale = jnp.where(
        jnp.isnan(arrays.loss_scale), _AUTO_LOSS_SCALE * frame.image_radius, arrays.loss_scale
    ).astype(dtype)

    p = p_px / frame.model_radius
    q = (q_px - frame.centre) / frame.image_radius
    fix_mask = jnp.asarray(arrays.fix_mask, bool)
    fix_params = frame.values_to_params(arrays.fix_values.astype(dtype))
    problem = _Problem(
        p,
        q,
        mask,
        fix_mask,
        fix_params,
        frame.image_radius / focal,
        (principal_point - frame.centre) / frame.image_radius,
        arrays.loss_code,
        loss_scale / frame.image_radius,
    )

    closed = _closed_form(p, q, weights)
    view_yaw = jnp.asarray(_VIEW_START_YAW, dtype)[view_code]
    toward_view = jnp.concatenate([jnp.deg2rad(view_yaw)[None], jnp.zeros(2, dtype), closed[0, 3:]])
    starts = jnp.concatenate([closed, toward_view[None]], axis=0)
    given = frame.values_to_params(init_values.astype(dtype))
    starts = jnp.where(use_init, given[None, :], starts)
    # The solution does not depend on where the solve starts (only on which basin), so no
    # gradient flows through the closed form.
    # The frontal candidate holds yaw at 0 (unless the user holds it, or gave the start).
    hold_yaw = (view_code < 2) & ~use_init & ~fix_mask[0]
    frontal = jnp.zeros(len(FIXABLE_PARAMETERS), bool).at[0].set(hold_yaw)
    masks = jnp.stack([fix_mask, fix_mask, fix_mask | frontal])
    params = jnp.stack([fix_params, fix_params, jnp.where(frontal, 0.0, fix_params)])
    starts = jax.lax.stop_gradient(jnp.where(masks, params, starts))

    def solve(x0, held, values):
        candidate = eqx.tree_at(lambda pr: (pr.fix_mask, pr.fix_params), problem, (held, values))
        x, _, result, steps = _solve(candidate, x0, solver, max_steps)
        return x, problem.objective(x), result, steps

    xs, losses, results, steps = jax.vmap(solve)(starts, masks, params)
    rotations = jax.vmap(_angles_to_matrix)(xs[:, :3])
    yaws = jax.vmap(matrix_to_euler)(rotations)[:, 0]
    facing = rotations[:, 2, 2] >= _FACING_MIN_COS
    best = _choose(losses, yaws, facing, view_code, arrays.ambiguity.astype(dtype))
    x, result, num_steps = jax.tree.map(lambda a: a[best], (xs, results, steps))

    pose = frame.params_to_pose(x, focal, principal_point)
    d = jnp.where(mask[:, None], q_px - project(pose, p_px), 0.0)
    sq = jnp.sum(d * d, axis=-1)
    errors = jnp.where(mask, jnp.sqrt(jnp.where(mask, sq, 1.0)), jnp.nan)
    n_valid = jnp.sum(mask)
    rms = jnp.sqrt(jnp.sum(sq) / jnp.maximum(n_valid, 1))
    success = (result == optx.RESULTS.successful) & (n_valid >= MIN_POINTS)
    return Registration(
        pose,
        errors,
        mask,
        rms,
        num_steps,
        result,
        success,
        ~facing[best],
        _view_agrees(yaws[best], view_code),
        best.astype(jnp.int32),
    )


def _init_arrays(init: Pose | None, dtype) -> tuple[Array, Array]:
    if init is None:
        return jnp.zeros(len(FIXABLE_PARAMETERS), dtype), jnp.asarray(False)
    values = jnp.concatenate([init.yaw_pitch_roll_deg(), init.t, init.scale[None]])
    return values.astype(dtype), jnp.asarray(True)


def _view_code(view: str) -> int:
    if view not in VIEW_CODES:
        raise KabukiInputError(f"`view` should be one of {VIEW_CODES}, not {_short(view)}")
    return VIEW_CODES.index(view)


@blas_limited
@eqx.filter_jit
def _register_jit(
    model_points, image_points, mask, arrays, view_code, init_values, use_init, solver, max_steps
):
    return register_core(
        model_points,
        image_points,
        mask,
        arrays,
        view_code,
        init_values,
        use_init,
        solver,
        max_steps,
    )


def register_arrays(
    model_points: Float[ArrayLike, "n 3"],
    image_points: Float[ArrayLike, "n 2"],
    mask: Bool[ArrayLike, " n"],
    settings: RegistrationSettings | None = None,
    *,
    init: Pose | None = None,
    view: str = "auto",
) -> Registration:
    """The jit- and vmap-able core of :func:`register`, on arrays only.

    Performs no value checks (the front end :func:`register` does); a batch item with fewer
    than ``MIN_POINTS`` valid points comes back with ``success = False``. The arrays and the
    numeric fields of ``settings`` may be batched by ``eqx.filter_vmap``. Every camera, loss,
    held parameter and view shares one compilation; only the solver and ``max_steps`` are
    compiled in.
    """
    settings = RegistrationSettings() if settings is None else settings
    dtype = _float_dtype(model_points, image_points)
    solver, max_steps = _solver_for(settings, dtype)
    init_values, use_init = _init_arrays(init, dtype)
    return _register_jit(
        jnp.asarray(model_points, dtype),
        jnp.asarray(image_points, dtype),
        jnp.asarray(mask, bool),
        _reg_arrays(settings, dtype),
        jnp.asarray(_view_code(view), jnp.int32),
        init_values,
        use_init,
        solver,
        max_steps,
    )


@blas_limited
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
    """Reject valid points that are all coincident or on one line (``COLLINEAR_RTOL``)."""
    centred = x - x.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if not sv[0] > 0 or sv[-1] <= COLLINEAR_RTOL * sv[0]:
        raise ValueError(
            f"`{name}` are collinear or coincident (singular values {sv.tolist()}); the pose "
            "needs points that span a plane."
        )


def register(
    model_points: Float[ArrayLike, "n 3"],
    image_points: Float[ArrayLike, "n 2"],
    settings: RegistrationSettings | None = None,
    *,
    mask: Bool[ArrayLike, " n"] | None = None,
    init: Pose | None = None,
    view: str = "auto",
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
    settings
        :class:`RegistrationSettings` (camera, loss, solver, held parameters); default
        ``RegistrationSettings()``: orthographic camera, Huber loss, Levenberg–Marquardt.
    mask
        (n,) bool, which points take part (default: all). Hidden points may be NaN.
        At least ``MIN_POINTS`` = 4 must be valid, not collinear in the image or the model.
    init
        A starting pose instead of the closed-form candidates (only its rotation, ``t`` and
        ``scale`` are used).
    view
        The drawing's view hint (``VIEW_CODES``): a side view keeps the pose on its side.

    Returns
    -------
    Registration
        Pose, per-point errors (pixels, NaN for masked points), RMS error, steps, solver
        result, a success flag and whether the pose faces away or contradicts ``view``. A
        solve that does not converge is reported there (``success = False``), not raised.

    Raises
    ------
    ValueError
        Naming the argument: wrong shapes or lengths, NaN/inf at valid points, too few or
        collinear points, settings that are not a ``RegistrationSettings``.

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
    if settings is not None and not isinstance(settings, RegistrationSettings):
        raise ValueError(
            f"`settings` should be a RegistrationSettings, not {type(settings).__name__}."
        )
    if init is not None and not isinstance(init, Pose):
        raise ValueError(f"`init` should be a Pose, not {type(init).__name__}.")
    dtype = np.dtype(_float_dtype(model, image))
    return register_arrays(
        model.astype(dtype), image.astype(dtype), valid, settings, init=init, view=view
    )
