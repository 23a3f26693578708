"""A head as the arrays the shape fits need (a pytree, so batches can share or stack it)."""

from __future__ import annotations

import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..face import FaceModel
from ._landmarks import LANDMARK_SPREAD, LANDMARK_SPREAD_MIN, LANDMARK_STD

__all__ = ["ShapeHead", "shape_head", "vertex_normals"]

# Regions whose vertices never make the drawn face outline: eye sockets, the mouth interior and
# the lips (the eyes and teeth are other parts anyway).
_NOT_CONTOUR = ("eyes", "mouth")

#: The MPEG-4 hairline points: the middle, right and left border of hair and forehead.
HAIRLINE = ("11.1", "11.2", "11.3")


class ShapeHead(eqx.Module):
    """The arrays of a :class:`~kabuki_jax.face.FaceModel` that the shape fits use.

    Attributes
    ----------
    vertices : (V, 3) neutral vertices, model units.
    modes : (K, V, 3) identity modes (unit RMS over the skin), or K = 0 for a head without.
    std : (K,) prior standard deviations of the mode coefficients (model units).
    faces : (F, 3) triangles (for the vertex normals of the occluding contour).
    mirror : (V,) the left/right mirror map.
    contour : (C,) the vertices that may lie on the face's occluding contour (skin, outside the
        eye sockets and the mouth).
    hair : (C,) which of them lie on the scalp above the hairline points 11.1–11.3, under
        the hair (none for a head without those points or a ``"scalp"`` region): a drawn
        outline point whose closest contour vertex is one of these is the drawing's hair, not
        its face, and is not matched (:func:`~kabuki_jax.shape.match_outline`).
    spread : (V,) each vertex's landmark spread relative to the common one: at the 19
        crosswalk FDPs ``max(LANDMARK_SPREAD[name], LANDMARK_SPREAD_MIN) / LANDMARK_STD``
        (0.71–1.81), 1 elsewhere (read by
        :class:`~kabuki_jax.shape.IdentitySettings`' ``per_landmark``).
    """

    vertices: Float[Array, "V 3"]
    modes: Float[Array, "K V 3"]
    std: Float[Array, " K"]
    faces: Int[Array, "F 3"]
    mirror: Int[Array, " V"]
    contour: Int[Array, " C"]
    hair: Bool[Array, " C"]
    spread: Float[Array, " V"]

    def shape(self, z: Float[Array, " K"]) -> Float[Array, "V 3"]:
        """Vertices of the identity with whitened coefficients ``z`` (prior ``z ~ N(0, I)``)."""
        return self.vertices + jnp.einsum("k,kvd->vd", z * self.std, self.modes)


def shape_head(
    head: FaceModel,
    num_modes: int | None = None,
    dtype=None,
    *,
    symmetric: bool = False,
    contour: Bool[np.ndarray, " V"] | None = None,
) -> ShapeHead:
    """:class:`ShapeHead` of ``head`` with its first ``num_modes`` identity modes (default all).

    ``symmetric=True`` keeps only each mode's left/right symmetric part,
    ``(B + M B[mirror]) / 2`` with ``M = diag(−1, 1, 1)``, rescaled to unit RMS with its
    standard deviation scaled alike: a prior over symmetric faces (the paper's assumption),
    under which a point seen on one side also shapes the other. ``contour`` overrides the (V,)
    mask of occluding-contour candidates. A head without an identity basis gives K = 0 modes
    (the fits then only refine the pose).
    """
    if not isinstance(head, FaceModel):
        raise ValueError(f"`head` should be a FaceModel, not {type(head).__name__}.")
    dtype = jnp.result_type(float) if dtype is None else dtype
    # A FaceModel is frozen, so its arrays are built once per head and settings: every
    # fit_drawing with the prior (the default) needs them, and building the ICT head's 100
    # modes takes 40-140 ms, as long as the compiled fit itself.
    key = (num_modes, jnp.dtype(dtype).name, bool(symmetric))
    cached = _CACHE.setdefault(head, {}) if contour is None else {}
    if key not in cached:
        cached[key] = _build(head, num_modes, dtype, symmetric, contour)
    return cached[key]


_CACHE: weakref.WeakKeyDictionary[FaceModel, dict] = weakref.WeakKeyDictionary()


def _build(head: FaceModel, num_modes, dtype, symmetric: bool, contour) -> ShapeHead:
    n = len(head.vertices)
    basis = head.identity
    k_all = 0 if basis is None else basis.num_modes
    k = k_all if num_modes is None else num_modes
    if not (isinstance(k, int) and 0 <= k <= k_all):
        raise ValueError(f"`num_modes` should be an int in [0, {k_all}], not {num_modes!r}.")
    if k:
        modes, std = basis.modes[:k].astype(np.float64), basis.std[:k].astype(np.float64)
        if symmetric:

            def rms(m):
                return np.sqrt((m[:, head.parts["skin"]] ** 2).sum(-1).mean(-1))

            before = rms(modes)  # 1 up to the asset's float16 rounding
            modes = 0.5 * (modes + modes[:, head.mirror] * np.array([-1.0, 1.0, 1.0]))
            after = rms(modes)
            modes, std = modes / after[:, None, None], std * after / before
    else:
        modes, std = np.zeros((0, n, 3), np.float32), np.zeros(0, np.float32)
    if contour is None:
        contour = head.parts["skin"].copy()
        for name in _NOT_CONTOUR:
            if name in head.regions:
                contour &= ~head.regions[name]
    contour = np.asarray(contour, bool)
    if contour.shape != (n,) or not contour.any():
        raise ValueError(f"`contour` should be a (V,) = ({n},) mask with at least one vertex.")
    # Under the hair: the scalp above the lowest of the hairline points (the scalp region
    # also runs down the temples and behind the ears, where a drawn outline is the face's).
    hairline = [head.fdp[p] for p in HAIRLINE if p in head.fdp]
    scalp = np.zeros(n, bool)
    if hairline and "scalp" in head.regions:
        above = head.vertices[:, 1] > head.vertices[hairline, 1].min()
        scalp = np.asarray(head.regions["scalp"], bool) & above
    return ShapeHead(
        vertices=jnp.asarray(head.vertices, dtype),
        modes=jnp.asarray(modes, dtype),
        std=jnp.asarray(std, dtype),
        faces=jnp.asarray(head.faces, jnp.int32),
        mirror=jnp.asarray(head.mirror, jnp.int32),
        contour=jnp.asarray(np.flatnonzero(contour), jnp.int32),
        hair=jnp.asarray(scalp[contour]),
        spread=jnp.asarray(_relative_spread(head), dtype),
    )


def _relative_spread(head: FaceModel) -> np.ndarray:
    """(V,) ``max(LANDMARK_SPREAD, LANDMARK_SPREAD_MIN) / LANDMARK_STD`` at the head's crosswalk
    FDP vertices, 1 elsewhere."""
    spread = np.ones(len(head.vertices))
    for name, metres in LANDMARK_SPREAD.items():
        if name in head.fdp:
            spread[head.fdp[name]] = max(metres, LANDMARK_SPREAD_MIN) / LANDMARK_STD
    return spread


def vertex_normals(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "V 3"]:
    """Area-weighted unit vertex normals (outward for counter-clockwise faces)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    fn = jnp.cross(b - a, c - a)
    n = jax.ops.segment_sum(jnp.repeat(fn, 3, axis=0), faces.reshape(-1), len(vertices))
    norm = jnp.linalg.norm(n, axis=1, keepdims=True)
    return n / jnp.where(norm > 0, norm, 1.0)
