"""Kumadori make-up mapping (paper §4, figures 11 and 15).

A Kumadori make-up is drawn on paper (or printed from a real face onto paper or silk: the
*oshiguma*). Feature points marked on the make-up image — eyes, mouth, nose, and points around
the pattern such as the hairline (11.x), chin and jaw (2.x), cheeks (5.x) and ears (10.x) —
are matched with the same feature points of the fitted head. A multilevel RBF network maps 2-D
parameter coordinates of the head's surface onto make-up image pixels; it is exact at the
feature points and smooth between them, and it is then evaluated at every face-part vertex and
every texel.

Two parameterisations of the surface:

* ``"frontal"``: ``(x, y)``, the orthographic front projection of the model — for make-up
  drawn as seen from the front;
* ``"cylindrical"``: ``(R θ, h)`` around an axis (default: vertical, through the centre of the
  circle that best fits the face part) — the face unrolled from a cylinder, which is what a
  print taken from the face onto paper is (figure 15).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, UInt8

from ..io import FeaturePoints
from ..rbf import MultilevelRBF, fit_multilevel
from ._drawing import DrawingTexture, _as_rgb, head_default
from ._texels import (
    check_faces,
    check_image,
    check_size,
    check_uvs,
    check_vertices,
    on_image,
    remap,
    texel_layout,
)

__all__ = [
    "OSHIROI",
    "KumadoriMap",
    "SurfaceParameterisation",
    "bake_kumadori",
    "cylindrical_parameterisation",
    "frontal_parameterisation",
    "map_kumadori",
]

ParameterisationKind = Literal["frontal", "cylindrical"]

#: The white of the oshiroi base make-up, the default base of :func:`bake_kumadori`.
OSHIROI: tuple[int, int, int] = (250, 248, 244)

_MIN_POINTS = 4


class SurfaceParameterisation(eqx.Module):
    """A map from 3-D model points to 2-D parameter coordinates (model units).

    ``kind = "frontal"``: ``(x, y)``. ``kind = "cylindrical"``: ``(R θ, h)`` with
    ``h = (p − centre) · axis``, ``θ`` the angle about ``axis`` measured from ``reference``
    towards ``axis × reference`` (for the vertical axis: 0 straight ahead, growing towards the
    subject's left, +x), and ``R`` the cylinder's ``radius``; on that cylinder the coordinates
    are arc length and height, an isometry of the unrolled surface. Pure JAX: jit-, vmap- and
    grad-safe.

    Attributes
    ----------
    kind : "frontal" or "cylindrical" (static).
    centre : (3,) a point on the cylinder's axis.
    axis : (3,) unit axis direction.
    reference : (3,) unit direction of θ = 0, orthogonal to ``axis``.
    radius : () cylinder radius (model units).
    """

    kind: str = eqx.field(static=True)
    centre: Float[Array, "3"]
    axis: Float[Array, "3"]
    reference: Float[Array, "3"]
    radius: Float[Array, ""]

    def __call__(self, points: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 2"]:
        p = jnp.asarray(points)
        if self.kind == "frontal":
            return p[..., :2]
        d = p - self.centre
        side = jnp.cross(self.axis, self.reference)
        theta = jnp.arctan2(d @ side, d @ self.reference)
        return jnp.stack([self.radius * theta, d @ self.axis], axis=-1)


def frontal_parameterisation(dtype=jnp.float32) -> SurfaceParameterisation:
    """The orthographic front projection ``(x, y)``."""
    zero = jnp.zeros(3, dtype)
    return SurfaceParameterisation(
        "frontal", zero, zero.at[1].set(1), zero.at[2].set(1), jnp.ones((), dtype)
    )


def cylindrical_parameterisation(
    points: Float[ArrayLike, "n 3"],
    *,
    axis: Float[ArrayLike, "3"] | tuple[float, float, float] | None = None,
    centre: Float[ArrayLike, "3"] | tuple[float, float, float] | None = None,
    radius: float | None = None,
) -> SurfaceParameterisation:
    """The cylinder that unrolls the surface sampled by ``points`` (e.g. the face part).

    Parameters
    ----------
    points
        (n, 3) surface points the cylinder should hug; their dtype is kept.
    axis
        (3,) axis direction, default ``(0, 1, 0)`` (vertical). θ = 0 is the model's +z (the
        face's direction) made orthogonal to the axis (+y when the axis is close to z).
    centre
        (3,) a point of the axis. Default: the centre of the least-squares circle through the
        points projected along the axis (Kåsa's algebraic fit), at their mean height.
    radius
        Cylinder radius; default the mean distance of the points from the axis.

    Raises
    ------
    ValueError
        For bad shapes, non-finite values, a zero axis, fewer than 3 points, or points that
        do not define a circle (collinear in projection), or a radius that is not > 0.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"`points` should have shape (n, 3) with n >= 3, got {p.shape}")
    dtype = p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64
    p = p.astype(np.float64)
    if not np.all(np.isfinite(p)):
        raise ValueError("`points` contains NaN or infinite values")
    a = np.array((0.0, 1.0, 0.0) if axis is None else axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise ValueError(f"`axis` should be a finite non-zero (3,) vector, got {axis!r}")
    a /= np.linalg.norm(a)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    ref -= (ref @ a) * a
    ref /= np.linalg.norm(ref)
    side = np.cross(a, ref)
    if centre is None:
        mean = p.mean(axis=0)
        d = p - mean
        u, w = d @ ref, d @ side
        # Kåsa: u² + w² + D u + E w + F = 0 in least squares, linear in (D, E, F).
        design = np.stack([u, w, np.ones_like(u)], axis=1)
        sol, _, rank, _ = np.linalg.lstsq(design, -(u * u + w * w), rcond=None)
        if rank < 3:
            raise ValueError(
                "`points` do not define a circle about `axis` (collinear in projection)"
            )
        c = mean - 0.5 * sol[0] * ref - 0.5 * sol[1] * side
    else:
        c = np.asarray(centre, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"`centre` should be a finite (3,) point, got {centre!r}")
    d = p - c
    if radius is None:
        radius = float(np.mean(np.linalg.norm(d - np.outer(d @ a, a), axis=1)))
    if not (isinstance(radius, int | float | np.floating) and np.isfinite(radius) and radius > 0):
        raise ValueError(f"`radius` should be a finite number > 0, got {radius!r}")
    return SurfaceParameterisation(
        "cylindrical",
        jnp.asarray(c, dtype),
        jnp.asarray(a, dtype),
        jnp.asarray(ref, dtype),
        jnp.asarray(radius, dtype),
    )


class KumadoriMap(eqx.Module):
    """The fitted mapping from the head to a make-up image (see :func:`map_kumadori`).

    Attributes
    ----------
    uv_makeup : (V, 2) make-up image pixel (x right, y down) of every vertex; NaN outside
        ``region``.
    param : (V, 2) parameter coordinates of every vertex.
    region : (V,) bool, where the make-up applies.
    rbf : the fitted :class:`kabuki_jax.rbf.MultilevelRBF`, parameter coordinates → pixels.
    parameterisation : the :class:`SurfaceParameterisation` used.
    names : (static) the feature point names, in the order of the rows below.
    vertex_ids : (n,) the head vertex of each feature point.
    targets : (n, 2) the make-up image position of each feature point.
    """

    uv_makeup: Float[Array, "V 2"]
    param: Float[Array, "V 2"]
    region: Bool[Array, " V"]
    rbf: MultilevelRBF
    parameterisation: SurfaceParameterisation
    names: tuple[str, ...] = eqx.field(static=True)
    vertex_ids: Int[Array, " n"]
    targets: Float[Array, "n 2"]

    def __call__(self, points: Float[ArrayLike, "m 3"]) -> Float[Array, "m 2"]:
        """Make-up image pixels of model points (m, 3): parameterise, then the MRBF."""
        return self.rbf(self.parameterisation(jnp.asarray(points)))

    @property
    def fitted(self) -> Float[Array, "n 2"]:
        """(n, 2) where the mapping puts each feature point."""
        return self.rbf(self.param[self.vertex_ids])

    @property
    def fdp_error(self) -> Float[Array, " n"]:
        """(n,) distance in pixels between each feature point's mapped and given position."""
        return jnp.linalg.norm(self.fitted - self.targets, axis=-1)


def _constraints(
    fdp, makeup_points, n_vertices: int
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    if not isinstance(makeup_points, FeaturePoints):
        raise ValueError(
            f"`makeup_points` should be a kabuki_jax.io.FeaturePoints, got "
            f"{type(makeup_points).__name__}"
        )
    if not isinstance(fdp, Mapping):
        raise ValueError(
            f"`fdp` should map feature point names to vertices, got {type(fdp).__name__}"
        )
    missing = [name for name in makeup_points.names if name not in fdp]
    if missing:
        raise ValueError(f"`makeup_points` names {missing} that `fdp` does not map to a vertex")
    names = list(makeup_points.names)
    ids = [int(fdp[name]) for name in names]
    xy = [np.asarray(makeup_points.xy)]
    for extra in makeup_points.extra:
        names.append(extra.name)
        ids.append(int(extra.vertex))
        xy.append(np.asarray([extra.xy], dtype=np.float64))
    ids_arr = np.asarray(ids, dtype=np.int64)
    bad = [(n, i) for n, i in zip(names, ids, strict=True) if not 0 <= i < n_vertices]
    if bad:
        raise ValueError(f"`makeup_points` pins vertices outside [0, {n_vertices}): {bad}")
    if len(names) < _MIN_POINTS:
        raise ValueError(
            f"`makeup_points` should hold at least {_MIN_POINTS} points, got {len(names)}"
        )
    return tuple(names), ids_arr, np.concatenate(xy, axis=0)


def _check_distinct(names, x: np.ndarray) -> None:
    """Two feature points on one parameter position cannot go to two pixels."""
    span = float(np.max(np.ptp(x, axis=0))) or 1.0
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] <= 1e-9 * span:
        raise ValueError(
            f"`makeup_points` {names[i]!r} and {names[j]!r} have the same parameter coordinates; "
            "drop one of them"
        )


def map_kumadori(
    vertices: Float[ArrayLike, "V 3"],
    fdp: Mapping[str, int],
    makeup_points: FeaturePoints,
    *,
    region: Bool[ArrayLike, " V"] | None = None,
    parameterisation: ParameterisationKind = "frontal",
    kernel="gaussian",
    shrink: float | Float[ArrayLike, ""] = 0.6,
    max_levels: int = 16,
    tol: float | Float[ArrayLike, ""] | None = None,
    ridge: str | float | Float[ArrayLike, ""] = "gcv",
    axis: Float[ArrayLike, "3"] | None = None,
    centre: Float[ArrayLike, "3"] | None = None,
    radius: float | None = None,
) -> KumadoriMap:
    """Fit the Kumadori mapping: head surface → make-up image pixels (paper §4, fig. 11).

    The parameter coordinates of the feature point vertices are mapped onto their make-up
    image positions by the multilevel RBF network of §3.2 (:func:`kabuki_jax.rbf.fit_multilevel`),
    which interpolates them to ``tol``; ``max_levels=1`` is the single ridge level of the
    paper's figure 11, smooth but missing the points.

    Parameters
    ----------
    vertices
        (V, 3) the fitted head; its floating dtype is kept (integers become float64).
    fdp
        Feature point name → vertex index (``FaceModel.fdp``).
    makeup_points
        The feature points marked on the make-up image (MPEG-4 names, plus ``extra`` points
        pinned to vertices); at least 4.
    region
        (V,) bool, the vertices the make-up covers; default the bundled head's ``face_part``.
    parameterisation
        ``"frontal"`` (front projection) or ``"cylindrical"`` (an unrolled cylinder, for prints
        taken from a face: the oshiguma of figure 15).
    kernel, shrink, max_levels, tol, ridge
        The MRBF's settings (see :func:`kabuki_jax.rbf.fit_multilevel`).
    axis, centre, radius
        The cylinder (see :func:`cylindrical_parameterisation`; fitted to the region by
        default). Only for ``"cylindrical"``.

    Returns
    -------
    KumadoriMap
        ``uv_makeup`` for every region vertex, the parameter coordinates, and the network.

    Raises
    ------
    ValueError
        For bad shapes or values, an unknown ``parameterisation``, names ``fdp`` lacks,
        fewer than 4 points, two points with one parameter position, an empty region,
        cylinder settings with ``"frontal"``, and the MRBF's own errors.
    """
    if parameterisation not in ("frontal", "cylindrical"):
        raise ValueError(
            f"`parameterisation` should be 'frontal' or 'cylindrical', got {parameterisation!r}"
        )
    raw = np.asarray(vertices)
    dtype = raw.dtype if np.issubdtype(raw.dtype, np.floating) else np.dtype(np.float64)
    verts = check_vertices(raw)
    n = len(verts)
    mask = head_default(region, "region", 1, n, "face part")
    if mask.shape != (n,) or mask.dtype != np.bool_:
        raise ValueError(f"`region` should be a ({n},) bool mask, got {mask.shape} {mask.dtype}")
    if not mask.any():
        raise ValueError("`region` selects no vertex")
    names, ids, xy = _constraints(fdp, makeup_points, n)
    if parameterisation == "frontal":
        if axis is not None or centre is not None or radius is not None:
            raise ValueError(
                "`axis`, `centre` and `radius` only apply to the cylindrical parameterisation"
            )
        param_fn = frontal_parameterisation(dtype)
    else:
        param_fn = cylindrical_parameterisation(
            verts[mask].astype(dtype), axis=axis, centre=centre, radius=radius
        )
    param = param_fn(jnp.asarray(verts, dtype))
    x = param[ids]
    _check_distinct(names, np.asarray(x, dtype=np.float64))
    targets = jnp.asarray(xy, dtype)
    rbf = fit_multilevel(
        x, targets, kernel=kernel, shrink=shrink, tol=tol, max_levels=max_levels, ridge=ridge
    )
    region_ids = np.flatnonzero(mask)
    uv = jnp.full((n, 2), jnp.nan, dtype).at[region_ids].set(rbf(param[region_ids]))
    return KumadoriMap(
        uv_makeup=uv,
        param=param,
        region=jnp.asarray(mask),
        rbf=rbf,
        parameterisation=param_fn,
        names=names,
        vertex_ids=jnp.asarray(ids),
        targets=targets,
    )


def _base_texture(base, size: int) -> np.ndarray:
    if isinstance(base, DrawingTexture):
        base = base.texture
    if isinstance(base, str):
        if base != "white":
            raise ValueError(
                f"`base` should be 'white', a texture or a DrawingTexture, got {base!r}"
            )
        return np.broadcast_to(np.asarray(OSHIROI, np.float32), (size, size, 3)).copy()
    tex = check_image(base, "base")
    if tex.shape[:2] != (size, size):
        raise ValueError(f"`base` should be a ({size}, {size}, 3) texture, got {tex.shape}")
    return tex.astype(np.float32)


def bake_kumadori(
    vertices: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    uvs: Float[np.ndarray, "V 2"],
    kumadori: KumadoriMap,
    makeup_image: UInt8[np.ndarray, "H W 3"],
    *,
    base="white",
    white_transparent: bool = True,
    threshold: float = 0.1,
    opaque: float = 0.5,
    paper_color=(255, 255, 255),
    size: int = 1024,
    dilate: int = 4,
) -> UInt8[np.ndarray, "size size 3"]:
    """Composite a Kumadori make-up into the head's texture (paper §4).

    Every texel is mapped to its 3-D surface point, then through the parameterisation and the
    MRBF of ``kumadori`` to a make-up image pixel, which is sampled bilinearly. The make-up is
    ink on paper. A pixel's *strength* ``a`` is how far it is from the paper colour (the largest
    channel difference over the paper's value); ink at least ``opaque`` strong covers the base
    fully, fainter ink (anti-aliased stroke edges, washes) partly. With ``white_transparent``
    a texel becomes ``(1 − α) base + α ink`` with
    ``α = clip((a − threshold) / (opaque − threshold), 0, 1)`` and ``ink`` the colour that,
    laid at coverage ``min(a / opaque, 1)`` over paper, gives the pixel; so paper (and faint
    paper noise below ``threshold``) leaves the base untouched and a solid stroke keeps its
    colour exactly. Without it the make-up image replaces the base (α = 1, paper included).
    α is also scaled by the share of the texel inside ``kumadori.region`` and is zero where the
    mapping leaves the make-up image.

    Parameters
    ----------
    vertices, faces, uvs
        The mesh the map was fitted on, its triangles and its UV layout (v up).
    kumadori
        The mapping from :func:`map_kumadori`.
    makeup_image
        (H, W, 3) uint8 RGB make-up image.
    base
        ``"white"`` (an oshiroi-white base, :data:`OSHIROI`), a (size, size, 3) uint8 texture
        or a :class:`DrawingTexture` to paint over.
    white_transparent, threshold, opaque
        See above; ``0 <= threshold < opaque <= 1``.
    paper_color
        RGB (0–255) of the make-up image's paper.
    size
        Texture side in texels (row 0 is ``v = 1``).
    dilate
        Texels the painted texels bleed past UV island edges.

    Returns
    -------
    (size, size, 3) uint8 texture.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or dtype, a ``kumadori`` that is not a KumadoriMap for
        these vertices, a bad ``base``, ``threshold``, ``opaque``, ``paper_color``, ``size``
        or ``dilate``.
    """
    verts = check_vertices(vertices)
    n = len(verts)
    tris = check_faces(faces, n)
    uv = check_uvs(uvs, n)
    if not isinstance(kumadori, KumadoriMap):
        raise ValueError(f"`kumadori` should be a KumadoriMap, got {type(kumadori).__name__}")
    if kumadori.region.shape != (n,):
        raise ValueError(
            f"`kumadori` was fitted on {kumadori.region.shape[0]} vertices, the mesh has {n}"
        )
    img = check_image(makeup_image, "makeup_image")
    size = check_size(size)
    if not (isinstance(threshold, int | float | np.floating) and 0 <= threshold < 1):
        raise ValueError(f"`threshold` should be a number in [0, 1), got {threshold!r}")
    if not (isinstance(opaque, int | float | np.floating) and threshold < opaque <= 1):
        raise ValueError(f"`opaque` should be a number in (threshold, 1], got {opaque!r}")
    paper = _as_rgb(paper_color, "paper_color")
    if not (isinstance(dilate, int | np.integer) and not isinstance(dilate, bool) and dilate >= 0):
        raise ValueError(f"`dilate` should be a non-negative integer, got {dilate!r}")
    out = _base_texture(base, size)

    layout = texel_layout(tris, uv, size)
    region = np.asarray(kumadori.region, np.float64)
    # Only triangles with a corner in the region get any make-up.
    touched = np.flatnonzero(np.any(region[tris] > 0, axis=1)[layout.face])
    blend = layout.evaluate(layout.coefficients(np.column_stack([region, verts]), tris), 0, touched)
    painted = np.flatnonzero(blend[0] > 0)
    inside = blend[0, painted]
    dtype = kumadori.targets.dtype
    points = np.ascontiguousarray(blend[1:, painted].T)
    pixels = np.asarray(kumadori(jnp.asarray(points, dtype)), np.float64)
    x, y = pixels[:, 0], pixels[:, 1]
    shown = on_image(x, y, img.shape[:2])
    colour = remap(img.astype(np.float32), x, y).astype(np.float64)
    if white_transparent:
        scale = np.maximum(paper, 1.0)
        strength = np.clip(np.max((paper - colour) / scale, axis=1), 0.0, 1.0)
        cover = np.minimum(strength / opaque, 1.0)
        # Un-mix the ink from the paper: pixel = c·ink + (1 − c)·paper at coverage c.
        ink = paper - (paper - colour) / np.maximum(cover, 1e-6)[:, None]
        ink = np.clip(ink, 0.0, 255.0)
        alpha = np.clip((strength - threshold) / (opaque - threshold), 0.0, 1.0)
    else:
        ink, alpha = colour, np.ones(len(colour))
    alpha = alpha * np.clip(inside, 0.0, 1.0) * shown
    flat = out.reshape(-1, 3)
    index = layout.flat[touched[painted]]
    flat[index] = (1.0 - alpha[:, None]) * flat[index] + alpha[:, None] * ink
    # Re-bleed the islands' edges from the painted texture, so that seams carry the make-up.
    layout.bleed(dilate).apply(flat.T)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
