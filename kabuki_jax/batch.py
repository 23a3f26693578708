"""Many drawings at once: registration and deformation as one jitted, vmapped program.

Every drawing's points are padded to a common bucket with a mask, the drawings are stacked
into chunks of a fixed size, and each chunk runs as one compiled program: ``vmap`` over the
drawings of the registration (three starting candidates each, among them the view's retry)
and of the multilevel RBF deformation (paper §3). The chunk is split over all local JAX devices
with ``jax.sharding`` (the drawings' axis is sharded over a device mesh). Files,
images and textures stay outside, in NumPy.

One bad drawing never stops the others: input errors are caught per drawing, and inside the
compiled program each drawing gets a :class:`~kabuki_jax.pipeline.FitResult` instead of an
error. :func:`~kabuki_jax.pipeline.fit_drawing` is the batch of one, with ``throw=True``.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._blas import blas_limited
from .deform import Deformation, DeformationSettings, constraint_count, deform_arrays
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
    _Default,
    bake_texture,
    check_image,
    check_settings,
    resolve_points,
    result_message,
    result_name,
)
from .register import (
    VIEW_CODES,
    Registration,
    RegistrationSettings,
    _reg_arrays,
    _solver_for,
    register_core,
)
from .shape import (
    MAX_OUTLINE_ROWS,
    IdentityFit,
    IdentitySettings,
    fit_identity,
    outline_constraints,
    shape_head,
    slide_points,
    slide_table,
)

__all__ = ["DEFAULT_CHUNK", "BatchItem", "KabukiViewWarning", "fit_drawings", "iter_fit_drawings"]

#: Drawings per compiled chunk by default: large enough to amortise the per-call overhead,
#: small enough that a chunk's vertices (V × 3 per drawing) stay a few tens of MB.
DEFAULT_CHUNK = 64
# Padded sizes: the feature points and the RBF constraints of a chunk are padded up to a
# multiple of _BUCKET, so drawings of similar size share one compilation while each level's
# SVD (whose cost is the cube of the constraint count) is not paid for empty rows.
_BUCKET = 32


def _bucket(n: int) -> int:
    return max(_BUCKET, -(-n // _BUCKET) * _BUCKET)


# How often the batched program has been traced (a test proves that new settings values
# reuse the compilation).
TRACE_COUNT = 0
GROUP = 64


class KabukiViewWarning(UserWarning):
    """The fitted pose contradicts the drawing's ``view`` hint."""


class BatchItem(NamedTuple):
    """One drawing of a batch: its index, outcome, one-line message and fit (``None`` when the
    input was rejected before fitting)."""

    index: int
    status: str
    message: str
    fit: FaceFit | None

    @property
    def ok(self) -> bool:
        return self.status == "successful"


class _Geometry(eqx.Module):
    registration: Registration
    deformation: Deformation | None
    result: FitResult
    vertex_index: jax.Array  # the given points' vertices, after the sliding points moved
    identity: IdentityFit | None = None
    yaw_deg: jax.Array | None = None  # the kept pose's yaw (for the view warning)


def _finite_tree(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(tree) if eqx.is_inexact_array(a)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def _one_drawing(
    vertices,
    mirror,
    slides,
    vidx,
    xy,
    mask,
    view,
    reg_arrays,
    deformation,
    solver,
    steps,
    constraints,
    shape=None,
    identity=None,
    outline=None,
):
    """Registration, identity prior and deformation of one drawing, traced (the chunk vmaps
    it). ``shape`` is the head's :class:`~kabuki_jax.shape.ShapeHead` (with its modes when
    ``identity``, the :class:`IdentitySettings`, is given) or ``None``; ``outline`` is ``None``
    or the drawing's ``(outline, outline_mask)``, fitted by the prior and, with
    ``deformation.outline``, made constraints of the deformation. ``slides`` is the head's
    :class:`~kabuki_jax.shape.SlideTable` for ``deformation.slide`` (or ``None``): those given
    points are re-attached under their pixels in the final pose before the deformation."""
    dtype = vertices.dtype
    n_fix = reg_arrays.fix_values.shape[0]
    reg = register_core(
        vertices[vidx],
        xy,
        mask,
        reg_arrays,
        view,
        jnp.zeros(n_fix, dtype),
        jnp.asarray(False),
        solver,
        steps,
    )
    result = FitResult.where(reg.success, FitResult.successful, FitResult.registration_failed)
    result = FitResult.where(
        reg.faces_away & (result == FitResult.successful), FitResult.faces_away, result
    )
    defm = idfit = noise = None
    # A failed pose must not reach the prior or the RBF fit: their error checks would stop the
    # whole batch. They get a harmless frontal pose instead, and the result says it failed.
    # (The focal length is not checked: an orthographic one is inf.)
    pose_ok = _finite_tree((reg.pose.rotvec, reg.pose.t, reg.pose.scale))
    safe = jax.tree.map(
        lambda a, b: jnp.where(pose_ok, a, b),
        reg.pose,
        _frontal_pose(reg.pose, xy, mask),
    )
    if identity is not None:
        reg, safe, vertices, idfit, result = _identity_stage(
            reg, safe, vertices, vidx, xy, mask, result, shape, identity, outline
        )
        noise = idfit.noise_px
    if deformation is not None:
        unmirrored = None
        if slides is not None:
            slid = slide_points(slides, vertices, vidx, xy, mask, safe)
            vidx, unmirrored = slid.vertex_index, slid.paired
        rows = None
        if outline is not None and deformation.outline:
            rows = outline_constraints(
                vertices, shape, safe, *outline, vidx, mask, deformation.outline_spacing
            )
        defm = deform_arrays(
            vertices,
            vidx,
            xy,
            mask,
            mirror,
            safe,
            deformation,
            noise_px=noise,
            constraints=constraints,
            outline=rows,
            unmirrored=unmirrored,
        )
        result = FitResult.where(
            (result == FitResult.successful) & ~_finite_tree(defm.vertices),
            FitResult.deformation_failed,
            result,
        )
    return _Geometry(reg, defm, result, vidx, idfit, reg.pose.yaw_pitch_roll_deg()[0])


def _identity_stage(reg, safe, vertices, vidx, xy, mask, result, sh, settings, outline):
    """The identity prior (issue 9 §1) after the rigid registration, inside the vmap.

    Pose and identity are fitted together from the rigid pose (:func:`~kabuki_jax.shape.
    fit_identity`, λ from the point noise by the evidence or GCV). Where the solve fails or
    gives non-finite numbers the rigid head and pose are kept, so the rest of the batch is
    unharmed, and the drawing's result says ``identity_failed``. ``outline`` is ``None`` or
    the drawing's ``(outline, outline_mask)``.
    """
    outline, outline_mask = (None, None) if outline is None else outline
    fit = fit_identity(
        sh,
        vidx,
        xy,
        mask,
        safe,
        settings,
        outline=outline,
        outline_mask=outline_mask,
        throw=False,
    )
    pose = fit.pose
    ok = (fit.result == optx.RESULTS.successful) & _finite_tree(
        (pose.rotvec, pose.t, pose.scale, fit.vertices)
    )
    shaped = jnp.where(ok, fit.vertices.astype(vertices.dtype), vertices)
    pose = jax.tree.map(lambda a, b: jnp.where(ok, a.astype(b.dtype), b), pose, safe)
    err = jnp.where(mask, fit.errors_px.astype(reg.errors.dtype), jnp.nan)
    n_ok = jnp.maximum(jnp.sum(mask), 1)
    rms = jnp.sqrt(jnp.sum(jnp.where(mask, err, 0.0) ** 2) / n_ok).astype(reg.rms.dtype)
    reg = eqx.tree_at(
        lambda r: (r.pose, r.errors, r.rms),
        reg,
        (
            jax.tree.map(lambda a, b: jnp.where(ok, a, b), pose, reg.pose),
            jnp.where(ok, err, reg.errors),
            jnp.where(ok, rms, reg.rms),
        ),
    )
    result = FitResult.where(
        (result == FitResult.successful) & ~ok, FitResult.identity_failed, result
    )
    # The fitted vertices travel as the deformation's input (or the result, for a rigid fit).
    fit = eqx.tree_at(lambda f: f.vertices, fit, shaped)
    return reg, pose, shaped, fit, result


def _frontal_pose(pose, xy, mask):
    """A frontal pose centred on the valid points (a stand-in for a failed one)."""
    w = (mask / jnp.maximum(jnp.sum(mask), 1)).astype(xy.dtype)
    centre = w @ jnp.where(mask[:, None], xy, 0.0)
    return eqx.tree_at(
        lambda p: (p.rotvec, p.t, p.scale),
        pose,
        (jnp.zeros_like(pose.rotvec), centre.astype(pose.t.dtype), jnp.ones_like(pose.scale)),
    )


@blas_limited
@eqx.filter_jit
def _geometry_chunk(
    head_arrays,
    batched,
    reg_arrays,
    deformation,
    solver,
    steps,
    n_devices,
    shape_args=None,
    constraints=None,
    group=None,
    live=None,
):
    """One chunk of drawings, split over ``n_devices`` devices, ``group`` at a time on each.

    The drawings' axis is sharded over a one-axis device mesh (``jax.sharding``): the rows
    are reshaped to (devices, rows per device) and the device axis is vmapped, so XLA's
    partitioner runs each device's rows there; the head and settings are replicated. On each
    device the rows run ``group`` at a time (``jax.lax.map`` with ``batch_size``): a group is
    vmapped, and the groups run one after another, so a group's solver loops and RBF levels
    stop when that group is done rather than when the slowest drawing of the chunk is. On a
    CPU ``group=1`` is fastest (batched small SVDs and QRs gain nothing there, and every
    drawing stops at its own step and level); on a GPU the whole chunk is one group.
    ``live`` (rows,) marks the rows that hold drawings: the padding rows of a part-filled
    chunk are skipped where the rows run one at a time (under ``vmap`` they are computed).
    """
    global TRACE_COUNT
    TRACE_COUNT += 1
    vertices, mirror, slides = head_arrays
    if live is None:
        live = jnp.ones(batched[0].shape[0], bool)
    # ``shape_args``: (shape head, identity settings or None, outlines or None, masks or None),
    # for the identity prior and the outline; the head and settings are shared, the outline and
    # its mask per drawing.
    sh, identity, outlines, outline_masks = (None,) * 4 if shape_args is None else shape_args
    per_row = (*batched, live) if outlines is None else (*batched, live, outlines, outline_masks)

    def one(row):
        *inputs, is_live = row[:5]
        args = (*inputs, *row[5:])
        # Trace the drawing's fit once (as a jaxpr): its output shapes for the skipped rows'
        # zeros come from that, not from a second trace of the whole fit.
        traced, consts = jax.closure_convert(fit, *args)
        out = jax.eval_shape(traced, *args, *consts)
        skipped = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), out)
        return jax.lax.cond(is_live, traced, lambda *_: skipped, *args, *consts)

    def fit(vidx, xy, mask, view, *outline):
        return _one_drawing(
            vertices,
            mirror,
            slides,
            vidx,
            xy,
            mask,
            view,
            reg_arrays,
            deformation,
            solver,
            steps,
            constraints,
            sh,
            identity,
            outline or None,
        )

    rows = per_row[0].shape[0]
    per_device = rows // n_devices
    group = per_device if group is None else max(1, min(group, per_device))

    def local(block):
        if group == 1:  # one drawing at a time, unbatched: its conds and loops are its own
            return jax.lax.map(one, block)
        if group >= per_device:
            return jax.vmap(one)(block)
        return jax.lax.map(one, block, batch_size=group)

    if n_devices == 1:
        return local(per_row)
    mesh = Mesh(np.asarray(jax.local_devices()[:n_devices]), ("batch",))
    spec = NamedSharding(mesh, PartitionSpec("batch"))
    split = jax.tree.map(lambda a: a.reshape(n_devices, per_device, *a.shape[1:]), per_row)
    split = jax.lax.with_sharding_constraint(split, spec)
    out = jax.lax.with_sharding_constraint(jax.vmap(local)(split), spec)
    return jax.tree.map(lambda a: a.reshape(rows, *a.shape[2:]), out)


def default_group() -> int | None:
    """Drawings vmapped together on each device: 1 on a CPU, the whole chunk elsewhere
    (``None``). See :func:`_geometry_chunk`."""
    return 1 if jax.default_backend() == "cpu" else None


class _Prepared(NamedTuple):
    index: int
    image: np.ndarray | None
    points: FeaturePoints
    names: tuple[str, ...]
    vertex_index: np.ndarray
    xy: np.ndarray
    kumadori: KumadoriInput | None
    constraints: int
    outline: int  # the outline points the fit uses: 0 when neither the prior nor the RBF does

    @property
    def key(self) -> tuple[int, int, int]:
        """The shape bucket: padded point, constraint and used outline-point counts."""
        outline = self.outline and _bucket(self.outline)
        return _bucket(len(self.names)), _bucket(self.constraints), outline


def _prepare(index, image, points, head, kumadori, prior: bool, deform_outline: bool) -> _Prepared:
    """Host-side checks of one drawing (raise ``KabukiInputError``). The drawn outline counts
    in the shape bucket only when the identity prior (``prior``) or the deformation
    (``deform_outline``) uses it, and in the constraints only for the deformation. Sliding
    points (``DeformationSettings.slide``) need no more rows than counted here: 11.1 slides
    along the plane, and a slid pair lends no mirrored rows (``slide_points``' ``paired``)."""
    if not isinstance(points, FeaturePoints):
        raise KabukiInputError(f"`points` should be FeaturePoints, not {type(points).__name__}")
    size = None
    if image is not None:
        image = check_image(image)
        size = (image.shape[1], image.shape[0])
    if kumadori is not None and not isinstance(kumadori, KumadoriInput):
        raise KabukiInputError(
            f"`kumadori` should be a KumadoriInput, not {type(kumadori).__name__}"
        )
    names, vidx, xy = resolve_points(head, points, size)
    m = len(points.outline)
    rows = min(m, MAX_OUTLINE_ROWS) if deform_outline else 0
    constraints = constraint_count(head.vertices, head.mirror, vidx, outline=rows)
    outline = m if prior or deform_outline else 0
    return _Prepared(index, image, points, names, vidx, xy, kumadori, constraints, outline)


def _n_devices(chunk: int, devices: int | None) -> int:
    available = jax.local_device_count()
    if devices is None:
        devices = available
    if isinstance(devices, bool) or not isinstance(devices, int) or not 1 <= devices <= available:
        raise KabukiInputError(f"`devices` should be an int in [1, {available}], not {devices!r}")
    return max(1, min(devices, chunk))


def _stack(items: Sequence[_Prepared], rows: int, dtype) -> tuple[np.ndarray, ...]:
    """Padded, masked arrays for a chunk of ``rows`` drawings (the last ones repeat item 0)."""
    n_pad = items[0].key[0]
    vidx = np.zeros((rows, n_pad), np.int32)
    xy = np.zeros((rows, n_pad, 2), dtype)
    mask = np.zeros((rows, n_pad), bool)
    view = np.zeros(rows, np.int32)
    for r in range(rows):
        it = items[r] if r < len(items) else items[0]
        n = len(it.names)
        vidx[r, :n] = it.vertex_index
        xy[r, :n] = it.xy
        mask[r, :n] = True
        view[r] = VIEW_CODES.index(it.points.view)
    return vidx, xy, mask, view


def _stack_outlines(items: Sequence[_Prepared], rows: int, dtype) -> tuple[np.ndarray, ...]:
    """Padded (rows, m, 2) outline pixels and (rows, m) masks; m is the outline bucket the
    ``items`` share (0 when they have no outline)."""
    m = items[0].key[2]
    outline = np.zeros((rows, m, 2), dtype)
    mask = np.zeros((rows, m), bool)
    for r in range(rows):
        it = items[r] if r < len(items) else items[0]
        k = it.outline
        outline[r, :k] = it.points.outline
        mask[r, :k] = True
    return outline, mask


def _default_identity(head: FaceModel) -> IdentitySettings | None:
    """What ``identity=DEFAULT`` means for ``head`` (see :func:`resolve_identity`)."""
    return IdentitySettings() if head.identity is not None else None


def resolve_identity(identity, head: FaceModel) -> IdentitySettings | None:
    """The identity-prior settings to use: ``DEFAULT`` is ``IdentitySettings()`` for a head
    with an identity basis (both bundled heads), ``None`` (no prior) for one without.

    On by default (issue 9 §1) because on cross-model faces, the stand-in for real ones, the
    prior with its default spreads wins at every yaw: 20 held-out Surrey faces from 19
    points, ICT head, 0.69/0.66/0.68× the rigid MakeHuman head's 3D error at 0/45/90°
    (0.74/0.71/0.73× on 60 faces) against 0.76/0.73/0.74× for the MRBF alone
    (``benchmarks/RESULTS_fidelity.md``). Its cost, measured: on drawings made of the fitted
    head's own morph targets (in-model for the RBF, ``tests/test_pipeline.py``'s, MakeHuman
    head, about 60 points) the prior's modes cannot follow the morphs and the front view's 3D
    error rises from 0.69 to 1.27 mm (pose within 0.2°; at 35° yaw 1.3° off against 0.5°);
    pass ``identity=None`` for the paper's rigid registration and RBF alone.
    """
    if identity is DEFAULT:
        return _default_identity(head)
    if identity is None:
        return None
    if not isinstance(identity, IdentitySettings):
        raise KabukiInputError(
            "`identity` should be a kabuki_jax.shape.IdentitySettings or None (no prior), "
            f"not {type(identity).__name__}"
        )
    if head.identity is None:
        raise KabukiInputError(
            f"the head {head.name or 'given'!r} has no identity basis; pass identity=None"
        )
    k = head.identity.num_modes
    if identity.num_modes is not None and identity.num_modes > k:
        raise KabukiInputError(
            f"`identity.num_modes` is {identity.num_modes}, but the head has {k} identity modes"
        )
    return identity


def _warnings(fit_pose_yaw: float, view: str, agrees: bool) -> tuple[str, ...]:
    if agrees:
        return ()
    return (
        f"the fitted pose (yaw {fit_pose_yaw:.0f}°) contradicts the view {view!r} of the "
        "points file; check the view and the left/right labels",
    )


def _item_fit(
    it: _Prepared,
    geometry: _Geometry,
    row: int,
    head: FaceModel,
    registration: RegistrationSettings,
    deformation: DeformationSettings | None,
    seconds: float,
    identity: IdentitySettings | None = None,
) -> FaceFit:
    one = jax.tree.map(lambda a: a[row], geometry)
    reg = one.registration
    idfit = one.identity
    if idfit is not None:
        k = it.outline
        idfit = eqx.tree_at(
            lambda f: (f.errors_px, f.outline_errors_px, f.outline_index),
            idfit,
            (
                idfit.errors_px[: len(it.names)],
                idfit.outline_errors_px[:k],
                idfit.outline_index[:k],
            ),
        )
    if one.deformation is not None:
        vertices = np.asarray(one.deformation.vertices, np.float64)
    elif idfit is not None:
        vertices = np.asarray(idfit.vertices, np.float64)
    else:
        vertices = np.asarray(head.vertices, np.float64)
    yaw = float(one.yaw_deg)
    status = result_name(one.result)
    message = result_message(one.result)
    if status == "registration_failed":
        message = f"{message} ({int(reg.num_steps)} steps)"
    n = len(it.names)
    reg = eqx.tree_at(lambda r: (r.errors, r.mask), reg, (reg.errors[:n], reg.mask[:n]))
    defm = one.deformation
    if defm is not None:
        defm = eqx.tree_at(
            lambda d: (d.projected, d.error_px), defm, (defm.projected[:n], defm.error_px[:n])
        )
    return FaceFit(
        head=head,
        image=it.image,
        points=it.points,
        names=it.names,
        vertex_index=np.asarray(one.vertex_index[:n]).astype(it.vertex_index.dtype),
        image_points=it.xy,
        registration=reg,
        deformation=defm,
        vertices=vertices,
        result=one.result,
        message=message,
        warnings=_warnings(yaw, it.points.view, bool(reg.view_agrees)),
        registration_settings=registration,
        deformation_settings=deformation,
        timings={"geometry": seconds},
        identity=idfit,
        identity_settings=None if idfit is None else identity,
    )


def iter_fit_drawings(
    images: Sequence[np.ndarray | None] | None,
    points: Sequence[FeaturePoints],
    *,
    head: FaceModel | None = None,
    registration: RegistrationSettings | _Default = DEFAULT,
    deformation: DeformationSettings | _Default | None = DEFAULT,
    texture: TextureSettings | _Default | None = DEFAULT,
    identity: IdentitySettings | _Default | None = DEFAULT,
    kumadori: Sequence[KumadoriInput | None] | None = None,
    chunk: int = DEFAULT_CHUNK,
    devices: int | None = None,
    progress: Progress | None = None,
    throw: bool = False,
    dtype=None,
    warn: bool = False,
) -> Iterator[BatchItem]:
    """:func:`fit_drawings` as a stream: yields each drawing's :class:`BatchItem` in order,
    one chunk at a time, so memory stays that of one chunk however many drawings there are.

    ``images`` and ``points`` may be any sequences (or ``images=None``: geometry only); the
    points are checked one chunk ahead of the fit.
    """
    say = progress or (lambda _msg: None)
    head = load_head() if head is None else head
    registration, deformation, texture = check_settings(registration, deformation, texture)
    identity = resolve_identity(identity, head)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise KabukiInputError(f"`chunk` should be an int ≥ 1, not {chunk!r}")
    total = len(points)
    if images is not None and len(images) != total:
        raise KabukiInputError(
            f"`images` has {len(images)} entries but `points` has {total}; pass one image (or "
            "None) per points set"
        )
    if kumadori is not None and len(kumadori) != total:
        raise KabukiInputError(f"`kumadori` has {len(kumadori)} entries; expected {total}")
    dtype = jnp.dtype(jnp.result_type(float) if dtype is None else dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise KabukiInputError(f"`dtype` should be a floating dtype, not {dtype}")
    n_dev = _n_devices(chunk, devices)
    rows = -(-chunk // n_dev) * n_dev
    reg_arrays = _reg_arrays(registration, dtype)
    solver, steps = _solver_for(registration, dtype)
    head_arrays = (
        jnp.asarray(np.asarray(head.vertices, np.float64), dtype),
        jnp.asarray(head.mirror),
        None if deformation is None else slide_table(head, deformation.slide),
    )
    # The head's identity modes (or, for the outline alone, none) as arrays, built once per
    # call outside the compiled program.
    deform_outline = deformation is not None and deformation.outline
    shape = None
    if identity is not None:
        shape = shape_head(head, identity.num_modes, dtype)
    elif deform_outline and any(isinstance(p, FeaturePoints) and len(p.outline) for p in points):
        shape = shape_head(head, 0, dtype)

    def fit_chunk(ready: list[_Prepared]) -> dict[int, FaceFit]:
        """Fit one chunk of drawings of one shape bucket; their items by index."""
        if len(ready) == 1:
            n_pts = len(ready[0].names)
            say(
                f"registering the head to {n_pts} points"
                + (
                    ""
                    if deformation is None
                    else " and deforming it with a multilevel RBF "
                    f"(up to {deformation.max_levels} levels)"
                )
            )
        else:
            what = "registering and deforming" if deformation is not None else "registering"
            say(f"{what} {len(ready)} drawings")
        t0 = time.perf_counter()
        vidx, xy, mask, view = _stack(ready, rows, dtype)
        shape_args = None
        if ready[0].outline:  # the chunk's drawings share its outline bucket (its key)
            ol, om = _stack_outlines(ready, rows, dtype)
            shape_args = (shape, identity, jnp.asarray(ol), jnp.asarray(om))
        elif identity is not None:
            shape_args = (shape, identity, None, None)
        geometry = _geometry_chunk(
            head_arrays,
            (jnp.asarray(vidx), jnp.asarray(xy), jnp.asarray(mask), jnp.asarray(view)),
            reg_arrays,
            deformation,
            solver,
            steps,
            n_dev,
            shape_args,
            ready[0].key[1],
            default_group(),
        )
        geometry = jax.device_get(geometry)
        seconds = (time.perf_counter() - t0) / len(ready)
        out = {}
        for row, it in enumerate(ready):
            fit = _item_fit(it, geometry, row, head, registration, deformation, seconds, identity)
            if fit.status != "successful" and throw:
                raise FitError(f"{it.points.source}: {fit.message}", fit.result)
            out[it.index] = fit
        return out

    # Drawings are fitted in chunks of one shape bucket (padded point and constraint counts,
    # `_Prepared.key`), so a drawing's numbers do not depend on the others in its chunk. A
    # bucket's chunk runs when it is full, or early when the drawing it holds is the next to
    # be yielded and `window` drawings wait: memory stays that of a few chunks.
    window = 4 * chunk
    pending: dict[tuple[int, int, int], list[_Prepared]] = {}
    done: dict[int, FaceFit | str] = {}
    waiting = 0
    next_out = 0

    def emit() -> Iterator[BatchItem]:
        nonlocal next_out
        while next_out in done:
            i = next_out
            fit = done.pop(i)
            next_out += 1
            if isinstance(fit, str):
                yield BatchItem(i, "invalid_input", fit, None)
                continue
            if warn:
                for text in fit.warnings:
                    warnings.warn(f"{fit.points.source}: {text}", KabukiViewWarning, stacklevel=4)
            if fit.status == "successful":
                fit = bake_texture(fit, texture, kumadori_of.pop(i, None), say)
            yield BatchItem(i, fit.status, fit.message, fit)

    kumadori_of: dict[int, KumadoriInput] = {}
    for i in range(total + 1):
        if i < total:
            try:
                it = _prepare(
                    i,
                    None if images is None else images[i],
                    points[i],
                    head,
                    None if kumadori is None else kumadori[i],
                    identity is not None,
                    deform_outline,
                )
            except KabukiInputError as err:
                if throw:
                    raise
                done[i] = str(err).splitlines()[0] if str(err) else type(err).__name__
            else:
                if it.kumadori is not None:
                    kumadori_of[i] = it.kumadori
                pending.setdefault(it.key, []).append(it)
                waiting += 1
                if len(pending[it.key]) == chunk:
                    ready = pending.pop(it.key)
                    waiting -= len(ready)
                    done.update(fit_chunk(ready))
        # Run early what blocks the output: at the end, or when too many drawings wait.
        while pending and (i == total or waiting >= window):
            key = min(pending, key=lambda k: pending[k][0].index)
            ready = pending.pop(key)
            waiting -= len(ready)
            done.update(fit_chunk(ready))
        yield from emit()


def fit_drawings(
    images: Sequence[np.ndarray | None] | None,
    points: Sequence[FeaturePoints],
    *,
    head: FaceModel | None = None,
    registration: RegistrationSettings | _Default = DEFAULT,
    deformation: DeformationSettings | _Default | None = DEFAULT,
    texture: TextureSettings | _Default | None = DEFAULT,
    identity: IdentitySettings | _Default | None = DEFAULT,
    kumadori: Sequence[KumadoriInput | None] | None = None,
    chunk: int = DEFAULT_CHUNK,
    devices: int | None = None,
    progress: Progress | None = None,
    throw: bool = False,
    dtype=None,
    warn: bool = False,
) -> list[BatchItem]:
    """Fit the generic head to many drawings: one compiled program per chunk (paper §3–4).

    Registration and deformation of ``chunk`` drawings run as one jitted ``vmap`` over padded,
    masked point sets, split over ``devices`` local JAX devices (default all); the texture
    stage then runs per drawing. Numeric settings are arrays, so a new value never recompiles.

    Parameters
    ----------
    images : one (H, W, 3) uint8 drawing or ``None`` per points set, or ``None`` for all:
        geometry only (no textures, points not checked against an image size).
    points : one :class:`~kabuki_jax.io.FeaturePoints` per drawing.
    head, registration, deformation, texture, identity : as for :func:`~kabuki_jax.fit_drawing`.
    kumadori : optionally one :class:`~kabuki_jax.KumadoriInput` (or ``None``) per drawing.
    chunk : drawings per compiled call (the last chunk is padded, so one compilation serves
        every chunk).
    devices : how many local devices share a chunk (default: all of them).
    throw : raise on the first failure (``fit_drawing`` does) instead of recording it.
    dtype : the floating dtype (default JAX's default float).
    warn : also emit a ``KabukiViewWarning`` for each pose that contradicts its ``view``.

    Returns
    -------
    list of BatchItem
        One per drawing, in order: ``status`` (a :class:`~kabuki_jax.pipeline.FitResult`
        name: ``"successful"``, ``"invalid_input"``, ``"registration_failed"``,
        ``"faces_away"``, ``"identity_failed"``, ``"deformation_failed"``), a one-line
        ``message``, and the :class:`~kabuki_jax.FaceFit` (``None`` for rejected input).
        One bad drawing never stops the others.
    """
    return list(
        iter_fit_drawings(
            images,
            points,
            head=head,
            registration=registration,
            deformation=deformation,
            texture=texture,
            identity=identity,
            kumadori=kumadori,
            chunk=chunk,
            devices=devices,
            progress=progress,
            throw=throw,
            dtype=dtype,
            warn=warn,
        )
    )
