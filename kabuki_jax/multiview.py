"""Several drawings of one face → one textured head (issue 9 §5).

The paper reconstructs a face from one drawing, front or side (Xu, Akama & Tanaka §3, with
the side view's left/right symmetry); printmakers often show one actor in several prints. Here
every view gets its own pose and the face is one: one identity, one multilevel RBF deformation,
one texture.

1. Each view is registered rigidly (the batched core, :func:`~kabuki_jax.fit_drawings`: its
   view hints and failure statuses).
2. Poses and identity are fitted jointly, ``x = [θ_1 … θ_V, z]`` in one MAP least-squares solve,
   and each given point gets a 3D target: triangulated where several views see it, by
   symmetry stereo or at constant depth where one does (:func:`kabuki_jax.shape.
   fit_views_shape`, its docstring has the maths).
3. One multilevel RBF (§3.2) takes the head to the targets (and mirrors them onto partners no
   view gives), so every point is met in every view up to the views' own disagreement.
4. The texture is every view's projective bake (§4), blended by view angle
   (:func:`kabuki_jax.texture.blend_view_textures`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._blas import blas_limited
from .camera import Pose, project
from .deform import Deformation, DeformationSettings, fit_constraints
from .face import FaceModel, load_head
from .io import FeaturePoints, KabukiInputError
from .pipeline import (
    DEFAULT,
    FaceFit,
    FitError,
    FitResult,
    KumadoriInput,
    Progress,
    TextureSettings,
    apply_kumadori,
    bake_view,
    check_image,
    check_settings,
    resolve_points,
    result_message,
)
from .register import Registration, RegistrationSettings
from .shape import IdentitySettings, StereoSettings, ViewsShape, fit_views_shape, shape_head

__all__ = ["MultiViewFit", "ViewFit", "fit_views"]

_M = np.array([-1.0, 1.0, 1.0])
_PAD = 32


@dataclasses.dataclass(frozen=True, eq=False)
class ViewFit:
    """One view of a :class:`MultiViewFit`.

    Attributes
    ----------
    image : (H, W, 3) the drawing, or ``None`` (no image: it adds nothing to the texture).
    points : its feature points.
    names, vertex_index, image_points : the usable points (as :func:`~kabuki_jax.pipeline.
        resolve_points` gives them).
    registration : the view's rigid registration (the joint fit's start).
    pose : the view's pose in the joint fit.
    errors_px : (n,) distance from each given point's projection (final head, ``pose``) to the
        drawing's point.
    texture : the view's own :class:`~kabuki_jax.texture.DrawingTexture`, or ``None``.
    warnings : what its registration noticed (a pose that contradicts its ``view`` hint).
    """

    image: np.ndarray | None
    points: FeaturePoints
    names: tuple[str, ...]
    vertex_index: np.ndarray
    image_points: np.ndarray
    registration: Registration
    pose: Pose
    errors_px: np.ndarray
    texture: Any = None
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The view's entry in ``fit.json``'s ``"views"``."""
        from .export import pose_json

        return {
            "source": str(self.points.source),
            "view": self.points.view,
            "image_size": None
            if self.image is None
            else [int(self.image.shape[1]), int(self.image.shape[0])],
            "pose": pose_json(self.pose),
            "rigid_rms_px": float(self.registration.rms),
            "given_points": list(self.names),
            "fit_error_px": {n: float(e) for n, e in zip(self.names, self.errors_px, strict=True)},
            "warnings": list(self.warnings),
        }


@dataclasses.dataclass(frozen=True, eq=False)
class MultiViewFit(FaceFit):
    """The result of :func:`fit_views`: a :class:`~kabuki_jax.FaceFit` of view 0 (its image,
    points, pose and errors; the head, texture and settings are the joint fit's), so that
    :func:`~kabuki_jax.export_fit` writes it, plus every view.

    Attributes
    ----------
    views : one :class:`ViewFit` per view, in order (``fit.json`` records them all).
    shape : the joint fit's arrays (:class:`~kabuki_jax.shape.ViewsShape`: every pose, the
        identity, the 3D targets and how many views saw each point), or ``None`` when a view
        failed before it.
    failed_view : the index of the view whose failure is ``result``, or ``None``.
    """

    views: tuple[ViewFit, ...] = ()
    shape: ViewsShape | None = None
    failed_view: int | None = None

    def view_errors_px(self) -> list[dict[str, float]]:
        """Per view, the distance from each given point's projection to its drawing's point."""
        return [
            {n: float(e) for n, e in zip(v.names, v.errors_px, strict=True)} for v in self.views
        ]


class _View(eqx.Module):
    """The host-side checks of one view."""

    image: np.ndarray | None
    points: FeaturePoints
    names: tuple[str, ...]
    vertex_index: np.ndarray
    xy: np.ndarray


def _prepare(i: int, image, points, head: FaceModel) -> _View:
    if not isinstance(points, FeaturePoints):
        raise KabukiInputError(
            f"view {i}: `points` should hold FeaturePoints, not {type(points).__name__}"
        )
    size = None
    try:
        if image is not None:
            image = check_image(image, f"images[{i}]")
            size = (image.shape[1], image.shape[0])
        names, vidx, xy = resolve_points(head, points, size)
    except KabukiInputError as err:
        raise KabukiInputError(f"view {i}: {err}") from None
    return _View(image, points, names, vidx, xy)


def _union(head: FaceModel, views: Sequence[_View], dtype):
    """The points of all views, one per head position, and each view's (V, n) pixels, mask."""
    rows: dict[tuple[float, ...], int] = {}
    vidx: list[int] = []
    for view in views:
        for v in view.vertex_index:
            key = tuple(np.asarray(head.vertices[v], np.float64).tolist())
            if key not in rows:
                rows[key] = len(vidx)
                vidx.append(int(v))
    # Padded to a multiple of _PAD rows (masked): drawings with a few more or fewer points
    # share one compilation.
    n = len(vidx)
    n_pad = -(-n // _PAD) * _PAD
    y = np.zeros((len(views), n_pad, 2), dtype)
    mask = np.zeros((len(views), n_pad), bool)
    for k, view in enumerate(views):
        for v, p in zip(view.vertex_index, view.xy, strict=True):
            i = rows[tuple(np.asarray(head.vertices[v], np.float64).tolist())]
            y[k, i], mask[k, i] = p, True
    return np.asarray(vidx + [0] * (n_pad - n), np.int32), y, mask, n


@blas_limited
@eqx.filter_jit
def _deform(vertices, vertex_index, displacement, seen, mirror, settings: DeformationSettings):
    """The multilevel RBF through the targets (§3.2), mirrored onto partners no view gives."""
    dtype = vertices.dtype
    p = vertices[vertex_index]
    pm = vertices[mirror[vertex_index]]
    on_plane = jnp.all(pm == p, axis=1)  # positions, not indices: seams split vertices
    given = jnp.any(jnp.all(pm[:, None, :] == p[None, :, :], axis=-1) & seen[None, :], axis=1)
    hidden = settings.symmetric & seen & ~given & ~on_plane
    centres = jnp.concatenate([p, pm])
    targets = jnp.concatenate([displacement, displacement * jnp.asarray(_M, dtype)])
    cmask = jnp.concatenate([seen, hidden])
    rbf = fit_constraints(centres, targets, cmask, settings)
    moved = rbf(vertices)
    return vertices + moved, moved, rbf, centres, targets, cmask


def _outlines(views: Sequence[_View], identity, dtype):
    """Each view's drawn outline, padded to one bucket size: (V, m, 2) pixels and (V, m) masks,
    or ``(None, None)``. As for one drawing, only the identity prior fits the outline."""
    counts = [len(v.points.outline) for v in views]
    if identity is None or not any(counts):
        return None, None
    from .batch import _bucket

    m = _bucket(max(counts))
    outlines = np.zeros((len(views), m, 2), dtype)
    mask = np.zeros((len(views), m), bool)
    for k, (v, c) in enumerate(zip(views, counts, strict=True)):
        outlines[k, :c], mask[k, :c] = v.points.outline, True
    return jnp.asarray(outlines), jnp.asarray(mask)


def _resolve_identity(identity, head: FaceModel) -> IdentitySettings | None:
    from .batch import resolve_identity

    return resolve_identity(identity, head)


def _view_pose(poses: Pose, v: int) -> Pose:
    return jax.tree.map(lambda a: a[v], poses)


def _pose_ok(pose: Pose) -> bool:
    return bool(all(np.all(np.isfinite(np.asarray(a))) for a in (pose.rotvec, pose.t, pose.scale)))


def fit_views(
    images: Sequence[np.ndarray | None] | None,
    points: Sequence[FeaturePoints],
    *,
    head: FaceModel | None = None,
    registration: RegistrationSettings = DEFAULT,
    deformation: DeformationSettings | None = DEFAULT,
    texture: TextureSettings | None = DEFAULT,
    identity: IdentitySettings | None = DEFAULT,
    stereo: StereoSettings | None = None,
    kumadori: KumadoriInput | None = None,
    progress: Progress | None = None,
    throw: bool = True,
    dtype=None,
) -> MultiViewFit | None:
    """Fit one head to several drawings of one face, a pose per view (issue 9 §5).

    The paper's registration and multilevel RBF deformation (Xu, Akama & Tanaka §3) and its
    projective texture (§4), with one identity and one deformation shared by all views: see
    the module docstring and :func:`kabuki_jax.shape.fit_views_shape` for the maths.

    Parameters
    ----------
    images : one (H, W, 3) uint8 drawing (or ``None``) per view, or ``None``: geometry only.
        The drawings may have different sizes; each view's points are checked against its own.
    points : one :class:`~kabuki_jax.io.FeaturePoints` per view (its ``view`` hint is used by
        that view's registration). Points are matched across views by name (their head vertex).
    head, registration, deformation, texture : as for :func:`~kabuki_jax.fit_drawing`.
    identity : :class:`~kabuki_jax.shape.IdentitySettings` of the joint pose-and-identity
        fit (default ``IdentitySettings()``, as for ``fit_drawing``), or ``None``: no prior,
        the joint solve refines the poses only and the generic head's shape goes to the RBF
        (the measurements are in ``benchmarks/RESULTS_fidelity.md``).
    stereo : :class:`~kabuki_jax.shape.StereoSettings` of the targets (default
        ``StereoSettings()``; the noise is the joint fit's).
    kumadori : optionally a :class:`~kabuki_jax.KumadoriInput`: the make-up painted over the
        blended texture, mapped onto the joint head as for one drawing (paper §4.2).
    progress : called with a short message as each stage starts.
    throw : raise :class:`~kabuki_jax.FitError` when a view's registration or the joint fit
        fails; with ``throw=False`` the failure is in ``result``, ``message`` (naming the
        view) and ``failed_view``, and rejected input returns ``None``.
    dtype : the floating dtype (default JAX's default float).

    Returns
    -------
    MultiViewFit
        A :class:`~kabuki_jax.FaceFit` of view 0 (export it with
        :func:`~kabuki_jax.export_fit`) with every view in ``views``.

    Raises
    ------
    KabukiInputError
        For ``points`` that is not a sequence of FeaturePoints, an ``images`` list of another
        length, and (with ``throw=True``) a view whose points are unusable (too few, outside
        its image, collinear), named by its index.

    Example
    -------
    >>> from kabuki_jax import demo, fit_views
    >>> front, side = demo.draw_kabuki("front"), demo.draw_kabuki("profile")
    >>> fit = fit_views([front.image, side.image], [front.points, side.points])  # doctest: +SKIP
    """
    say = progress or (lambda _msg: None)
    if isinstance(points, FeaturePoints) or not isinstance(points, Sequence):
        raise KabukiInputError(
            "`points` should be a list with one FeaturePoints per view, "
            f"not {type(points).__name__}"
        )
    n_views = len(points)
    if n_views < 1:
        raise KabukiInputError("`points` is empty; give at least one view")
    if images is not None and (not isinstance(images, Sequence) or len(images) != n_views):
        got = len(images) if isinstance(images, Sequence) else type(images).__name__
        raise KabukiInputError(
            f"`images` has {got} entries but `points` has {n_views}; pass one image (or None) "
            "per view"
        )
    head = load_head() if head is None else head
    if not isinstance(head, FaceModel):
        raise KabukiInputError(f"`head` should be a FaceModel, not {type(head).__name__}")
    registration, deformation, texture = check_settings(registration, deformation, texture)
    identity = _resolve_identity(identity, head)
    if stereo is not None and not isinstance(stereo, StereoSettings):
        raise KabukiInputError(
            f"`stereo` should be a kabuki_jax.shape.StereoSettings or None, "
            f"not {type(stereo).__name__}"
        )
    if kumadori is not None and not isinstance(kumadori, KumadoriInput):
        raise KabukiInputError(
            f"`kumadori` should be a KumadoriInput or None, not {type(kumadori).__name__}"
        )
    dtype = jnp.dtype(jnp.result_type(float) if dtype is None else dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise KabukiInputError(f"`dtype` should be a floating dtype, not {dtype}")
    try:
        views = [
            _prepare(i, None if images is None else images[i], p, head)
            for i, p in enumerate(points)
        ]
    except KabukiInputError:
        if throw:
            raise
        return None

    from .batch import fit_drawings

    timings: dict[str, float] = {}
    say(f"registering the head to each of {n_views} views")
    t0 = time.perf_counter()
    items = fit_drawings(
        None,
        [v.points for v in views],
        head=head,
        registration=registration,
        deformation=None,
        texture=None,
        identity=None,
        chunk=1,  # one compilation for any number of views
        throw=False,
        dtype=dtype,
    )
    for i, it in enumerate(items):
        if it.fit is None:  # the checks above already passed, so this is not expected
            raise KabukiInputError(f"view {i}: {it.message}")
    regs = [it.fit.registration for it in items]
    view_warnings = [it.fit.warnings for it in items]
    timings["registration"] = time.perf_counter() - t0

    def finish(result, failed, poses, vertices, shape=None, defm=None, errors=None):
        vfits = tuple(
            ViewFit(
                image=v.image,
                points=v.points,
                names=v.names,
                vertex_index=v.vertex_index,
                image_points=v.xy,
                registration=regs[i],
                pose=poses[i],
                errors_px=np.full(len(v.names), np.nan) if errors is None else errors[i],
                warnings=view_warnings[i],
            )
            for i, v in enumerate(views)
        )
        message = result_message(result)
        if failed is not None:
            message = f"view {failed} ({views[failed].points.source}): {message}"
        return _face_fit(
            head,
            vfits,
            vertices,
            result,
            message,
            failed,
            shape,
            defm,
            registration,
            deformation,
            identity,
            timings,
        )

    for i, it in enumerate(items):
        if it.status != "successful":
            fit = finish(it.fit.result, i, [r.pose for r in regs], head.vertices.copy())
            if throw:
                raise FitError(fit.message, fit.result)
            return fit

    say(
        "fitting the poses"
        + ("" if identity is None else " and the identity")
        + " of all views together; triangulating the points"
    )
    t0 = time.perf_counter()
    vidx, y, mask, n_points = _union(head, views, dtype)
    # Without identity modes the joint solve only refines the poses: one round does it.
    settings = IdentitySettings(rule="fixed", rounds=1) if identity is None else identity
    sh = shape_head(head, 0 if identity is None else identity.num_modes, dtype)
    poses0 = jax.tree.map(
        lambda *a: jnp.stack([jnp.asarray(x, dtype) for x in a]), *(r.pose for r in regs)
    )
    symmetric = deformation is None or bool(deformation.symmetric)
    pairs = symmetric and (deformation is None or deformation.stereo is not False)
    stereo = StereoSettings() if stereo is None else stereo
    if not symmetric:
        stereo = eqx.tree_at(lambda s: s.plane_weight, stereo, jnp.zeros_like(stereo.plane_weight))
    outlines, outline_mask = _outlines(views, identity, dtype)
    shape = fit_views_shape(
        sh,
        jnp.asarray(vidx),
        jnp.asarray(y),
        jnp.asarray(mask),
        poses0,
        settings,
        stereo,
        outlines=outlines,
        outline_mask=outline_mask,
        pairs=pairs,
        throw=False,
    )
    shape = jax.device_get(shape)
    shape = eqx.tree_at(
        lambda s: (
            s.targets,
            s.displacement,
            s.views_seen,
            s.paired,
            s.errors_px,
            s.identity_errors_px,
        ),
        shape,
        (
            shape.targets[:n_points],
            shape.displacement[:n_points],
            shape.views_seen[:n_points],
            shape.paired[:n_points],
            shape.errors_px[:, :n_points],
            shape.identity_errors_px[:, :n_points],
        ),
    )
    poses = [_view_pose(shape.pose, v) for v in range(n_views)]
    ok = shape.result == optx.RESULTS.successful and all(_pose_ok(p) for p in poses)
    ok = ok and bool(np.all(np.isfinite(np.asarray(shape.targets))))
    timings["joint_fit"] = time.perf_counter() - t0
    if not ok:
        status = FitResult.registration_failed if identity is None else FitResult.identity_failed
        fit = finish(status, None, [r.pose for r in regs], head.vertices.copy(), shape)
        if throw:
            raise FitError(fit.message, fit.result)
        return fit

    vertices = jnp.asarray(shape.vertices, dtype)
    defm = None
    if deformation is not None:
        say(f"deforming the head with a multilevel RBF (up to {deformation.max_levels} levels)")
        t0 = time.perf_counter()
        seen = jnp.asarray(mask.any(axis=0))
        displacement = np.zeros((len(vidx), 3), dtype)
        displacement[:n_points] = shape.displacement
        defm = _deform(
            vertices,
            jnp.asarray(vidx),
            jnp.asarray(displacement),
            seen,
            jnp.asarray(head.mirror),
            deformation,
        )
        vertices = defm[0]
        timings["deformation"] = time.perf_counter() - t0
    out = np.asarray(vertices, np.float64)
    errors = [
        np.linalg.norm(np.asarray(project(poses[i], out[v.vertex_index])) - v.xy, axis=1)
        for i, v in enumerate(views)
    ]
    result = FitResult.successful
    if not np.all(np.isfinite(out)):
        result = FitResult.deformation_failed
    fit = finish(result, None, poses, out, shape, defm, errors)
    if not fit.ok:
        if throw:
            raise FitError(fit.message, fit.result)
        return fit
    if texture is not None and any(v.image is not None for v in views):
        fit = _bake(fit, texture, kumadori, say)
    return fit


def _face_fit(
    head,
    vfits,
    vertices,
    result,
    message,
    failed,
    shape,
    defm,
    registration,
    deformation,
    identity,
    timings,
) -> MultiViewFit:
    """The :class:`MultiViewFit`: view 0's FaceFit fields, the joint fit's head."""
    v0 = vfits[0]
    reg = v0.registration
    err = np.asarray(v0.errors_px)
    reg = eqx.tree_at(
        lambda r: (r.pose, r.errors, r.rms),
        reg,
        (
            v0.pose,
            jnp.asarray(err, reg.errors.dtype),
            jnp.asarray(np.sqrt(np.mean(err**2)), reg.rms.dtype),
        ),
    )
    deformation_result = None
    if defm is not None:
        new, disp, rbf, centres, targets, cmask = defm
        projected = np.asarray(project(v0.pose, np.asarray(new)[v0.vertex_index]))
        deformation_result = Deformation(
            vertices=new,
            displacement=disp,
            rbf=rbf,
            centres=centres,
            targets=targets,
            constraint_mask=cmask,
            projected=jnp.asarray(projected),
            error_px=jnp.asarray(err),
        )
    idfit = None
    if identity is not None and shape is not None:
        from .shape import IdentityFit

        m0 = len(v0.points.outline) if shape.outline_index.shape[1] else 0
        # The joint fit came back to the host (NumPy); the IdentityFit holds JAX arrays.
        idfit = IdentityFit(
            pose=v0.pose,
            z=jnp.asarray(shape.z),
            vertices=jnp.asarray(shape.vertices),
            errors_px=jnp.zeros(len(v0.names)),
            outline_errors_px=jnp.asarray(shape.outline_errors_px[0, :m0]),
            outline_index=jnp.asarray(shape.outline_index[0, :m0]),
            noise_px=jnp.asarray(shape.noise_px),
            result=shape.result,
            num_steps=jnp.asarray(shape.num_steps),
        )
    warnings = tuple(f"view {i}: {w}" for i, v in enumerate(vfits) for w in v.warnings)
    return MultiViewFit(
        head=head,
        image=v0.image,
        points=v0.points,
        names=v0.names,
        vertex_index=v0.vertex_index,
        image_points=v0.image_points,
        registration=reg,
        deformation=deformation_result,
        vertices=np.asarray(vertices, np.float64),
        result=result,
        message=message,
        warnings=warnings,
        registration_settings=registration,
        deformation_settings=deformation,
        timings=timings,
        identity=idfit,
        identity_settings=identity if idfit is not None else None,
        views=vfits,
        shape=shape,
        failed_view=failed,
    )


def _bake(
    fit: MultiViewFit, texture: TextureSettings, kumadori: KumadoriInput | None, say: Progress
) -> MultiViewFit:
    """Every drawing's bake (§4), blended by view angle (views without an image add none),
    then the Kumadori make-up over it."""
    from . import texture as tex

    head = fit.head
    drawn = [v for v in fit.views if v.image is not None]
    say(f"baking {len(drawn)} drawings into one {texture.size}² texture")
    t0 = time.perf_counter()
    bakes, cosines = [], []
    for view in drawn:
        bake = bake_view(fit.vertices, head, view.pose, view.image, view.points, texture)
        bakes.append(bake)
        size = (view.image.shape[1], view.image.shape[0])
        cosines.append(
            tex.view_cosines(fit.vertices, head.faces, head.uvs, view.pose, size, texture.size)
        )
    blended = tex.blend_view_textures(bakes, cosines, head.faces, head.uvs)
    by_view = {id(v): b for v, b in zip(drawn, bakes, strict=True)}
    views = tuple(dataclasses.replace(v, texture=by_view.get(id(v))) for v in fit.views)
    timings = dict(fit.timings)
    timings["texture"] = time.perf_counter() - t0
    image, kmap, seconds = apply_kumadori(fit, blended.texture, kumadori, say)
    if kmap is not None:
        timings["kumadori"] = seconds
    return dataclasses.replace(
        fit,
        texture=image,
        drawing_texture=blended,
        kumadori=kmap,
        kumadori_input=kumadori,
        texture_settings=texture,
        timings=timings,
        views=views,
    )
