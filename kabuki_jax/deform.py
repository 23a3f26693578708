"""Drawing-constrained deformation of the registered head with the multilevel RBF network.

The paper (Xu, Akama & Tanaka, §3) deforms the registered generic head so that its feature
points land *exactly* on the drawing, with the multilevel RBF network of §3.2. Here:

1. Each given feature point ``p_i`` (a head vertex) is moved within the camera's image plane,
   keeping its depth, to the 3D point ``p'_i`` that projects onto the drawing's point. With the
   scaled orthographic camera that is ``p'_i = p_i + Rᵀ (Δu/s, −Δv/s, 0)``; the pinhole camera
   is inverted at the same depth.
2. Symmetry (the paper's figure 8): a side view shows only one of each left/right pair. The
   hidden partner ``j`` of a given ``i`` receives the mirrored displacement ``M D_i`` with
   ``M = diag(−1, 1, 1)``. A given point on the symmetry plane may move freely along the
   viewing ray without changing its projection; that freedom is spent to keep it on x = 0
   (from 30° of yaw on, and by at most the in-plane move), so a drawing of a symmetric face
   gives a mirror-symmetric head.
3. A multilevel RBF in model space maps those displacements at the constraint vertices to a
   smooth displacement of every vertex. It interpolates, so the given points project onto the
   drawing to working precision (the paper's "precise alignment").

Everything in :func:`deform_arrays` is a pure JAX function of arrays (jit- and vmap-safe with
masks, for batches of drawings with different visible points).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._blas import blas_limited
from .camera import Pose, _float_dtype, _real_scalar, project
from .io import KabukiInputError
from .rbf import RIDGE_METHODS, AbstractKernel, MultilevelRBF, fit_multilevel, resolve_kernel

__all__ = [
    "MAX_LEVELS",
    "Deformation",
    "DeformationSettings",
    "constraint_count",
    "deform_arrays",
    "fit_constraints",
    "unproject_at_depth",
]

#: The most RBF levels a deformation may ask for (each level is one SVD of the constraints).
MAX_LEVELS = 64

_MIRROR = np.array([-1.0, 1.0, 1.0])


def _number(value, name: str) -> float:
    try:
        return _real_scalar(value, name)
    except ValueError as err:
        raise KabukiInputError(str(err)) from None


class DeformationSettings(eqx.Module):
    """The multilevel RBF deformation of §3.2 (paper: wide ridge kernels first, then narrower).

    Parameters
    ----------
    kernel
        A kernel name from ``kabuki_jax.rbf.KERNELS``, a kernel Module (its parameters are
        arrays, so they can be tuned by autodiff) or a function ``fn(r, radius)``. Default
        ``"wendland_c2"``: compactly supported, so each level's correction decays to zero
        within its radius instead of a Gaussian's tail carrying it across the head. What the
        RBF interpolates is mostly model mismatch at the points (where a landmark sits on the
        generic head against where the drawing's convention puts it), and spreading it
        locally keeps the shape between the points (measured in
        ``benchmarks/RESULTS_fidelity.md``: after the ICT identity prior on Surrey faces the
        Gaussian raised the 3D error by 5–12 %, the Wendland kernel with the floor below
        leaves it within 1 % of the prior's, and on held-out Surrey faces with the ICT head
        0.76/0.74/0.75× the rigid error against 0.82/0.75/0.77×). On the Sharaku print's
        held-out points the Gaussian does better since the hairline slides (0.55× against
        0.59× on the MakeHuman head; before, the Wendland kernel 0.52×, the Gaussian 0.59×): the
        hairline's own moves had carried the face along, and now the Gaussian's reach does.
    shrink
        The factor ``a`` in (0, 1) by which every radius shrinks from one level to the next.
    tol
        Stop when the summed error at the constraints falls below it (model units); ``None``:
        exact to working precision.
    max_levels
        The most levels, 1 to ``MAX_LEVELS`` (``1`` is the single-level ridge RBF the paper
        compares against).
    ridge
        λ of every level: ``"gcv"`` (default), ``"global_ridge"``, ``"loocv"`` or a fixed λ ≥ 0.
    lambda_floor
        The smallest λ of a level relative to s_max², in [0, 1). A face has a few dozen
        constraints spread over a head: with wide kernels GCV on exact data picks a
        near-interpolating λ (≈ 1e-12 s_max² in float64), which overshoots between the points.
        The floor keeps the coarse levels smooth and leaves exactness to the narrow levels,
        whose near-diagonal designs still shrink the residual by ~λ per level. Default 1e-2
        (was 1e-4: with the Wendland kernel 1e-2 gave 1–3 % lower 3D error on cross-model
        faces, and the given points are still met to ~1e-9 px in float64; see the benchmark).
    symmetric
        Mirror the displacement of given points onto hidden partners and keep plane points
        on x = 0 (the paper's figure 8).
    stereo
        How the given points' 3D targets are found. ``False``: in the image plane at constant
        depth (the paper's way). ``True``: symmetry stereo (:func:`kabuki_jax.shape.
        symmetric_targets`: the displacements of all given points solved jointly, a visible
        left/right pair mirroring each other and so carrying depth, plane points on x = 0),
        with the point noise of the identity prior when it ran (else 2 px). ``None``
        (default): stereo when the identity prior ran, constant depth otherwise.
    skip_rejected
        Once at most 1 % of the displacement is left at the points, drop a level GCV rejects
        (λ at the top of its range, or γ < 1) and interpolate the rest at the first narrower
        scale whose design is diagonally dominant, instead of fitting every level in between
        (:func:`kabuki_jax.rbf.fit_multilevel`). Default ``True``; ``False`` runs every level
        as the paper's step 7 does. On faces this has not fired yet: the residual at a
        rejected level was above 1 % in every fit measured (benchmarks/RESULTS.md), so the
        deformation equals the every-level one.
    outline
        Whether a drawing's outline points (the points file's ``"outline"``, a ``.pts`` file's
        jaw 1–17) constrain the deformation (issue 9 §3; the paper matches the outline, its
        figure 6). ``True``: each is matched to the closest occluding-contour vertex of the
        registered head, which the RBF moves across the silhouette toward the drawn line
        (:func:`kabuki_jax.shape.outline_constraints`; how firmly: ``outline_levels``).
        Default ``False``, where the outline shapes only the identity prior (when it runs) and
        the texture: measured (``benchmarks/RESULTS_fidelity.md``), outline rows help where
        the drawn line is the head's silhouette (synthetic faces), but the Sharaku print's
        outline follows the hairline, and the head's contour vertices nearest to it lie on the
        skull and the ear side: pulled onto it, even softly, the skull comes out squared.
        Not used by :func:`~kabuki_jax.fit_views`.
    outline_spacing
        The least distance (model units; the heads are in metres) between two outline
        constraints, and between one and a given feature point or the mirror image of
        either; default 0.01 (1 cm). Outline points closer than that are dropped in order.
    outline_levels
        In how many of the widest levels the outline rows take part (``row_levels`` of
        :func:`kabuki_jax.rbf.fit_multilevel`): there the ridge fits them with the feature
        points, λ by GCV; the narrower levels, which make the feature points exact, leave them
        out, so the outline shapes the head smoothly and is approached, not met. Default 2.
        ``None``: every level, so the outline is met exactly like a feature point. Measured
        (``benchmarks/RESULTS_fidelity.md``): on synthetic faces whose drawn outline is the
        true silhouette the two give about the same 3D error; on the Sharaku print the exact
        rows fold the cheek beside the nose and tear the jaw, the soft ones do not. A traced
        array: a new value reuses the compiled fit.
    slide
        The FDPs that mark a boundary painted on the skin rather than a shape, and so slide
        over the head instead of deforming it (:mod:`kabuki_jax.shape`'s ``slide_points``):
        after the registration each given one is re-attached to the head vertex under its
        drawn pixel, which the RBF then takes the rest of the way, so it is still met
        exactly. Default the hairline 11.1–11.3 (``kabuki_jax.shape.SLIDING_POINTS``): a
        Kabuki hairline is a shaved pate's or a wig's edge, and moved as a vertex it dented
        the forehead of the Sharaku print's fit (looked at; ``benchmarks/RESULTS_fidelity.md``).
        ``()``: every point is its head vertex (the paper's way). Not used by
        :func:`~kabuki_jax.fit_views`.

    The numbers are arrays: a new ``shrink``, ``tol``, λ or floor reuses the compiled fit.
    ``DeformationSettings(kernel="gaussian", lambda_floor=1e-4)`` is the previous default.
    """

    kernel: AbstractKernel
    shrink: Float[Array, ""]
    tol: Float[Array, ""] | None
    ridge: str | Float[Array, ""]
    lambda_floor: Float[Array, ""]
    symmetric: Bool[Array, ""]
    outline_spacing: Float[Array, ""]
    outline_levels: Int[Array, ""]
    max_levels: int = eqx.field(static=True)
    stereo: bool | None = eqx.field(static=True)
    skip_rejected: bool = eqx.field(static=True)
    outline: bool = eqx.field(static=True)
    slide: tuple[str, ...] = eqx.field(static=True)

    def __init__(
        self,
        kernel: AbstractKernel | str | Callable = "wendland_c2",
        shrink: float = 0.6,
        tol: float | None = None,
        max_levels: int = 16,
        ridge: str | float = "gcv",
        lambda_floor: float = 1e-2,
        symmetric: bool = True,
        stereo: bool | None = None,
        skip_rejected: bool = True,
        outline: bool = False,
        outline_spacing: float = 0.01,
        outline_levels: int | None = 2,
        slide: Sequence[str] | None = None,
    ):
        from .face import validate_fdp_name
        from .rbf import KERNELS
        from .shape import SLIDING_POINTS

        if isinstance(kernel, str) and kernel.lower() not in KERNELS:
            raise KabukiInputError(
                f"unknown `kernel` {kernel[:80]!r}; choose from {', '.join(sorted(KERNELS))}"
            )
        try:
            self.kernel = resolve_kernel(kernel)
        except (TypeError, ValueError) as err:
            raise KabukiInputError(str(err).splitlines()[0]) from None
        dtype = _float_dtype(0.0)
        a = _number(shrink, "shrink")
        if not 0 < a < 1:
            raise KabukiInputError(f"`shrink` should lie in (0, 1), not {a!r}")
        self.shrink = jnp.asarray(a, dtype)
        if tol is None:
            self.tol = None
        else:
            t = _number(tol, "tol")
            if not (math.isfinite(t) and t >= 0):
                raise KabukiInputError(f"`tol` should be finite and ≥ 0, not {t!r}")
            self.tol = jnp.asarray(t, dtype)
        if (
            isinstance(max_levels, bool)
            or not isinstance(max_levels, int | np.integer)
            or not 1 <= max_levels <= MAX_LEVELS
        ):
            raise KabukiInputError(
                f"`max_levels` should be an int in [1, {MAX_LEVELS}], not {max_levels!r}"
            )
        self.max_levels = int(max_levels)
        if isinstance(ridge, str):
            if ridge not in RIDGE_METHODS:
                raise KabukiInputError(
                    f"`ridge` should be one of {', '.join(RIDGE_METHODS)} or a fixed λ ≥ 0, "
                    f"not {ridge[:80]!r}"
                )
            self.ridge = ridge
        else:
            lam = _number(ridge, "ridge")
            if not (math.isfinite(lam) and lam >= 0):
                raise KabukiInputError(f"`ridge` as a fixed λ should be finite and ≥ 0, not {lam}")
            self.ridge = jnp.asarray(lam, dtype)
        floor = _number(lambda_floor, "lambda_floor")
        if not 0 <= floor < 1:
            raise KabukiInputError(f"`lambda_floor` should lie in [0, 1), not {floor!r}")
        self.lambda_floor = jnp.asarray(floor, dtype)
        if not isinstance(symmetric, bool | np.bool_):
            raise KabukiInputError(f"`symmetric` should be True or False, not {symmetric!r}")
        self.symmetric = jnp.asarray(bool(symmetric))
        if stereo is not None and not isinstance(stereo, bool | np.bool_):
            raise KabukiInputError(f"`stereo` should be True, False or None, not {stereo!r}")
        self.stereo = None if stereo is None else bool(stereo)
        if not isinstance(skip_rejected, bool | np.bool_):
            raise KabukiInputError(
                f"`skip_rejected` should be True or False, not {skip_rejected!r}"
            )
        self.skip_rejected = bool(skip_rejected)
        if not isinstance(outline, bool | np.bool_):
            raise KabukiInputError(f"`outline` should be True or False, not {outline!r}")
        self.outline = bool(outline)
        gap = _number(outline_spacing, "outline_spacing")
        if not (math.isfinite(gap) and gap > 0):
            raise KabukiInputError(
                f"`outline_spacing` should be finite and > 0 (model units), not {gap!r}"
            )
        self.outline_spacing = jnp.asarray(gap, dtype)
        if outline_levels is None:
            self.outline_levels = jnp.asarray(MAX_LEVELS, jnp.int32)
        elif (
            isinstance(outline_levels, bool)
            or not isinstance(outline_levels, int | np.integer)
            or outline_levels < 1
        ):
            raise KabukiInputError(
                f"`outline_levels` should be None or an int ≥ 1, not {outline_levels!r}"
            )
        else:
            self.outline_levels = jnp.asarray(min(int(outline_levels), MAX_LEVELS), jnp.int32)
        if slide is None:
            slide = SLIDING_POINTS
        if isinstance(slide, str) or not isinstance(slide, Sequence):
            raise KabukiInputError(
                f"`slide` should be a sequence of FDP names like ('11.1',), not {slide!r:.80}"
            )
        for name in slide:
            try:
                validate_fdp_name(name)
            except ValueError as err:
                raise KabukiInputError(f"`slide`: {err}") from None
        if len(set(slide)) != len(slide):
            raise KabukiInputError(f"`slide` names a point twice: {tuple(slide)!r:.80}")
        self.slide = tuple(slide)

    @property
    def score_label(self) -> str:
        """The criterion each level's ``score`` holds: LOOCV for ``ridge="loocv"``, else GCV."""
        return "loocv" if isinstance(self.ridge, str) and self.ridge == "loocv" else "gcv"

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description (what ``fit.json`` records)."""
        params = {
            f.name: np.asarray(getattr(self.kernel, f.name)).tolist()
            for f in dataclasses.fields(self.kernel)
            if eqx.is_array(getattr(self.kernel, f.name))
        }
        return {
            "kernel": {"type": type(self.kernel).__name__, **params},
            "shrink": float(self.shrink),
            "tol": None if self.tol is None else float(self.tol),
            "max_levels": self.max_levels,
            "ridge": self.ridge if isinstance(self.ridge, str) else float(self.ridge),
            "lambda_floor": float(self.lambda_floor),
            "symmetric": bool(self.symmetric),
            "stereo": self.stereo,
            "skip_rejected": self.skip_rejected,
            "outline": self.outline,
            "outline_spacing": float(self.outline_spacing),
            "outline_levels": (
                None if int(self.outline_levels) >= MAX_LEVELS else int(self.outline_levels)
            ),
            "slide": list(self.slide),
        }


class Deformation(eqx.Module):
    """The deformed head and how it was made.

    Attributes
    ----------
    vertices : (V, 3) deformed vertices, model space.
    displacement : (V, 3) ``vertices`` minus the registered (rigid) head's vertices.
    rbf : the multilevel RBF (model space → displacement) that did it.
    centres : (2n, 3) constraint vertices (given points, then mirrored partners).
    targets : (2n, 3) their displacements.
    constraint_mask : (2n,) which constraints were used.
    projected : (n, 2) projection of the deformed given points into the drawing.
    error_px : (n,) their distance to the drawing's points, pixels (0 where masked).
    """

    vertices: Float[Array, "V 3"]
    displacement: Float[Array, "V 3"]
    rbf: MultilevelRBF
    centres: Float[Array, "m 3"]
    targets: Float[Array, "m 3"]
    constraint_mask: Bool[Array, " m"]
    projected: Float[Array, "n 2"]
    error_px: Float[Array, " n"]


def unproject_at_depth(
    pose: Pose, points: Float[ArrayLike, "n 3"], image_points: Float[ArrayLike, "n 2"]
) -> Float[Array, "n 3"]:
    """Model points at the camera depth of ``points`` that project onto ``image_points``.

    Inverts the projection of :mod:`kabuki_jax.camera` at fixed camera depth z_c: with
    ``w = 1 − s z_c / f`` (1 for the orthographic camera), ``s Π(R p') = (q − c) w − (t − c)``.
    """
    points = jnp.asarray(points)
    R = pose.matrix().astype(points.dtype)
    pc = points @ R.T
    w = 1 - pose.scale * pc[:, 2] / pose.focal
    c = pose.principal_point
    xy = ((jnp.asarray(image_points) - c) * w[:, None] - (pose.t - c)) / pose.scale
    new_pc = jnp.stack([xy[:, 0], -xy[:, 1], pc[:, 2]], axis=-1)
    return new_pc @ R


@blas_limited
def deform_arrays(
    vertices: Float[Array, "V 3"],
    vertex_index: Int[Array, " n"],
    image_points: Float[Array, "n 2"],
    mask: Bool[Array, " n"],
    mirror: Int[Array, " V"],
    pose: Pose,
    settings: DeformationSettings | None = None,
    *,
    noise_px: Float[ArrayLike, ""] | None = None,
    constraints: int | None = None,
    outline: Any = None,
    unmirrored: Bool[Array, " n"] | None = None,
) -> Deformation:
    """Deform ``vertices`` so that the masked-in feature vertices project onto ``image_points``.

    The jit/vmap-able core of the deformation (module docstring, steps 1–3). No value checks
    beyond those of :func:`kabuki_jax.rbf.fit_multilevel`; the pipeline validates its inputs.

    Parameters
    ----------
    vertices : (V, 3) the registered head in model space.
    vertex_index : (n,) the head vertex of each feature point (all distinct among valid ones).
    image_points : (n, 2) drawing pixels; rows where ``mask`` is False are ignored (may be NaN).
    mask : (n,) which points are given.
    mirror : (V,) the head's left/right mirror map.
    pose : the registered pose.
    settings : the :class:`DeformationSettings` (default ``DeformationSettings()``).
    noise_px : the identity prior's point noise (pixels), when it ran: with
        ``settings.stereo`` ``None`` it switches the symmetry-stereo targets on.
    constraints : how many constraint rows the RBF fit holds (a static size, default
        ``2n``: every given point and a mirrored partner for each). The used constraints are
        moved to the front and the rest dropped, so a fit of 40 constraints padded for 96
        points factorises 48 × 48 designs instead of 192 × 192 (each level's SVD costs the
        cube). :func:`constraint_count` gives the number a drawing needs; if more are used
        than fit, the deformation is NaN (and a batch reports it as failed).
    outline : :class:`~kabuki_jax.shape.OutlineConstraints` (outline points matched to the
        head's contour), or ``None``: its rows are constrained like given points (in the image
        plane at constant depth, mirrored onto the hidden side) in the ``settings.
        outline_levels`` widest levels, but ``projected`` and ``error_px`` report the feature
        points only. Count them in ``constraints`` (:func:`constraint_count`'s ``outline``).
    unmirrored : (n,) given points that lend no mirrored displacement to their partner's side
        even when it is not given (``None``: none); for slid points whose partner is given
        (:func:`kabuki_jax.shape.slide_points`).
    """
    # The noise is traced (an array), so a new value reuses the compiled fit: a Python float
    # would be a static argument of the jit and recompile it (4 s) for every drawing.
    noise = None if noise_px is None else jnp.asarray(noise_px)
    return _deform_arrays(
        vertices,
        vertex_index,
        image_points,
        mask,
        mirror,
        pose,
        settings,
        noise_px=noise,
        constraints=constraints,
        outline=outline,
        unmirrored=unmirrored,
    )


@eqx.filter_jit
def _deform_arrays(
    vertices,
    vertex_index,
    image_points,
    mask,
    mirror,
    pose,
    settings,
    *,
    noise_px,
    constraints,
    outline=None,
    unmirrored=None,
):
    settings = DeformationSettings() if settings is None else settings
    dtype = vertices.dtype
    p = vertices[vertex_index]
    q = jnp.where(mask[:, None], image_points, 0.0).astype(dtype)
    mirror_index = mirror[vertex_index]
    pm = vertices[mirror_index]
    # Compare positions, not indices: UV seams split a vertex into copies at one position.
    on_plane = jnp.all(pm == p, axis=1)
    symmetric = settings.symmetric
    stereo = settings.stereo if settings.stereo is not None else noise_px is not None
    if stereo:
        D = _stereo_displacements(
            p, q, mask, vertices, vertex_index, mirror, pose, symmetric, noise_px
        )
    else:
        D = _in_plane_displacements(p, q, mask, on_plane, pose, symmetric)
    if outline is not None:  # outline rows: in the image plane at constant depth
        o_index, o_mask = outline.vertex_index, outline.mask
        po, pmo = vertices[o_index], vertices[mirror[o_index]]
        qo = jnp.where(o_mask[:, None], outline.image_points, 0.0).astype(dtype)
        Do = _in_plane_displacements(po, qo, o_mask, jnp.all(pmo == po, axis=1), pose, symmetric)
        p, pm, D = (jnp.concatenate(a) for a in ((p, po), (pm, pmo), (D, Do)))
        on_plane = jnp.all(pm == p, axis=1)
        given = jnp.concatenate([mask, o_mask])
        levels = jnp.concatenate(
            [
                jnp.full(mask.shape, MAX_LEVELS, jnp.int32),
                jnp.broadcast_to(settings.outline_levels, o_mask.shape),
            ]
        )
    else:
        given = mask
        levels = None  # every row in every level
    same = jnp.all(pm[:, None, :] == p[None, :, :], axis=-1)
    partner_given = jnp.any(same & given[None, :], axis=1)
    mirrored_mask = symmetric & given & ~partner_given & ~on_plane
    if unmirrored is not None:
        pad = jnp.zeros(given.shape[0] - unmirrored.shape[0], bool)
        mirrored_mask &= ~jnp.concatenate([unmirrored, pad])
    centres = jnp.concatenate([p, pm], axis=0)
    targets = jnp.concatenate([D, D * jnp.asarray(_MIRROR, dtype)], axis=0)
    cmask = jnp.concatenate([given, mirrored_mask])
    if levels is not None:
        levels = jnp.concatenate([levels, levels])
    if constraints is not None and constraints < cmask.shape[0]:
        # Used rows first (stable, so given points keep their order), then a fixed size.
        order = jnp.argsort(~cmask, stable=True)[:constraints]
        overflow = jnp.sum(cmask) > constraints
        centres, targets, cmask = centres[order], targets[order], cmask[order]
        out = _fit_and_apply(
            vertices,
            vertex_index,
            q,
            mask,
            pose,
            settings,
            centres,
            targets,
            cmask,
            None if levels is None else levels[order],
        )
        # Dropped constraints would be a silent wrong answer: say it with NaN vertices.
        return eqx.tree_at(
            lambda d: (d.vertices, d.displacement),
            out,
            (
                jnp.where(overflow, jnp.nan, out.vertices),
                jnp.where(overflow, jnp.nan, out.displacement),
            ),
        )
    return _fit_and_apply(
        vertices, vertex_index, q, mask, pose, settings, centres, targets, cmask, levels
    )


def constraint_count(
    vertices: np.ndarray,
    mirror: np.ndarray,
    vertex_index: np.ndarray,
    symmetric: bool = True,
    outline: int = 0,
) -> int:
    """The number of RBF constraints :func:`deform_arrays` uses for these given points (host
    side, NumPy): each given point, plus the mirrored partner of each given point whose
    partner is not given and which is not on the symmetry plane (with ``symmetric``); and
    for ``outline`` outline points at most two rows each (which of them are kept is only known
    in the fit)."""
    vertices = np.asarray(vertices)
    vertex_index = np.asarray(vertex_index)
    n = len(vertex_index)
    extra = (2 if symmetric else 1) * int(outline)
    if not symmetric or n == 0:
        return n + extra
    p = vertices[vertex_index]
    pm = vertices[np.asarray(mirror)[vertex_index]]
    on_plane = np.all(pm == p, axis=1)
    # Positions, not indices, as in deform_arrays (UV seams split a vertex into copies).
    same = np.all(pm[:, None, :] == p[None, :, :], axis=-1)
    partner_given = np.any(same, axis=1)
    return n + int(np.sum(~partner_given & ~on_plane)) + extra


def _stereo_displacements(p, q, mask, vertices, vertex_index, mirror, pose, symmetric, noise_px):
    """Symmetry-stereo displacements of the given points (:func:`kabuki_jax.shape.
    symmetric_targets`); without ``symmetric`` no pair and no plane constraint is used."""
    from .shape import StereoSettings, mirror_partners, symmetric_targets

    partner, on_plane = mirror_partners(vertices, vertex_index, mask, mirror)
    partner = jnp.where(symmetric, partner, -1)
    on_plane = on_plane & symmetric
    st_settings = StereoSettings() if noise_px is None else StereoSettings(noise_px=noise_px)
    st = symmetric_targets(p, q, mask, partner, on_plane, pose, st_settings)
    return jnp.where(mask[:, None], st.displacement, 0.0).astype(p.dtype)


def _in_plane_displacements(p, q, mask, on_plane, pose, symmetric):
    """Constant-depth displacements (module docstring, steps 1–2)."""
    dtype = p.dtype
    target = unproject_at_depth(pose, p, q)
    D = jnp.where(mask[:, None], target - p, 0.0)
    # A plane point may slide along the viewing ray (its projection stays put): use that
    # freedom to cancel its x displacement. The slide is −D_x / view_x, which grows as the
    # view turns frontal, so it is used only from 30° of yaw and never made longer than the
    # in-plane move itself: a stylised drawing that no rigid pose fits (a nose drawn past
    # the far eye) must not become a nose several centimetres long.
    view = pose.matrix().astype(dtype)[2]  # the camera's z axis in model coordinates
    usable = jnp.abs(view[0]) > 0.5
    alpha = jnp.where(usable, -D[:, 0] / jnp.where(usable, view[0], 1.0), 0.0)
    reach = jnp.linalg.norm(D, axis=1)
    alpha = jnp.clip(alpha, -reach, reach)
    return jnp.where((symmetric & on_plane & mask)[:, None], D + alpha[:, None] * view, D)


def fit_constraints(
    centres: Float[Array, "m 3"],
    targets: Float[Array, "m 3"],
    cmask: Bool[Array, " m"],
    settings: DeformationSettings,
    row_levels: Int[Array, " m"] | None = None,
) -> MultilevelRBF:
    """The multilevel RBF of ``settings`` (§3.2) through constraint displacements ``targets``
    at ``centres`` (rows where ``cmask`` is False are ignored), in the dtype of ``centres``."""
    dtype = centres.dtype
    return fit_multilevel(
        centres,
        targets,
        kernel=settings.kernel,
        shrink=settings.shrink.astype(dtype),
        tol=None if settings.tol is None else settings.tol.astype(dtype),
        max_levels=settings.max_levels,
        ridge=settings.ridge if isinstance(settings.ridge, str) else settings.ridge.astype(dtype),
        mask=cmask,
        lambda_floor=settings.lambda_floor.astype(dtype),
        skip_rejected=settings.skip_rejected,
        row_levels=row_levels,
    )


def _fit_and_apply(
    vertices, vertex_index, q, mask, pose, settings, centres, targets, cmask, row_levels
):
    """Step 3: the multilevel RBF through the constraints, applied to every vertex."""
    rbf = fit_constraints(centres, targets, cmask, settings, row_levels)
    displacement = rbf(vertices)
    new_vertices = vertices + displacement
    projected = project(pose, new_vertices[vertex_index])
    err = jnp.where(mask, jnp.linalg.norm(projected - q, axis=1), 0.0)
    return Deformation(
        vertices=new_vertices,
        displacement=displacement,
        rbf=rbf,
        centres=centres,
        targets=targets,
        constraint_mask=cmask,
        projected=projected,
        error_px=err,
    )
