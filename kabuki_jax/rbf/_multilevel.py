"""The multilevel RBF network of the paper (§3.2, steps 1–8) and its evaluation.

y(x) = Σ_l Σ_j w_lj h(‖x − c_j‖; ρ_j a^l): every level has a kernel at each data point; its
radii are the previous level's times the shrink factor a ∈ (0, 1). Level l is a ridge fit (λ by
GCV) to what the levels before it left at the data points. The first levels are wide and
smooth and the ridge term keeps them from interpolating; later, narrower levels make local
corrections until the summed error at the data points falls below ``tol``. Once GCV rejects a
level with little left at the points, the rest is interpolated in one step at the first
scale whose design is diagonally dominant (``skip_rejected``; see :func:`fit_multilevel`).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from equinox.internal import unvmap_all, unvmap_any
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._blas import eager_fit_threads
from ._kernels import AbstractKernel, resolve_kernel, shared_distances
from ._ridge import (
    RIDGE_METHODS,
    RIDGE_SOLVERS,
    RidgeMethod,
    RidgeSolver,
    design_matrix,
    pairwise_distances,
    ridge_solve,
    squared_distances,
)

__all__ = ["MultilevelRBF", "evaluate_batch", "fit_multilevel", "fit_ridge", "initial_radii"]

# Elements (query rows × centres) per evaluation chunk. 2¹⁵ (128 KiB in float32) keeps the
# squared distances and one level's kernel values in L2 cache while every level reuses them;
# measured at 68 centres, 500-row chunks ran the Gaussian at ≈ 1–1.4× the time of a jitted
# `jnp.exp` over as many elements, where 30,000-row chunks (2²¹ elements) took 3.3×.
_CHUNK_ELEMENTS = 2**15
# Up to this many elements the queries are evaluated as one chunk, with no loop over chunks:
# a head's vertices against a deformation's centres (ICT head: 17,761 × 38, 16 Wendland
# levels, float64) then take 12 ms against 19 ms in 2¹⁵-element chunks. It is not raised
# further: 200,000 queries at 68 centres in 2²¹-element chunks took 1.8× the 2¹⁵ time.
_ONE_CHUNK_ELEMENTS = 2**20
_MIN_CHUNK_ROWS = 64
# Width of the fixed neighbour lists of sparse (compact-kernel) evaluation.
_DEFAULT_NEIGHBOURS = 24
# Query rows per chunk of sparse evaluation: small, so that a chunk's bounding box (and so its
# neighbour list) stays small.
_SPARSE_CHUNK_ROWS = 128
# One model evaluates sparsely by default only from this many centres: at 68 centres (one
# face, 200,000 queries, float32) its per-chunk top_k made it 1.8× slower than dense
# (benchmarks/RESULTS.md §2b), while grouped batches (`evaluate_batch`) gain 1.36×. 256 is
# not a measured crossover: one ad-hoc float64 run at 1,089 centres and 20,000 queries gave
# sparse 0.59 s against dense 0.67 s.
_SPARSE_MIN_CENTRES = 256


class MultilevelRBF(eqx.Module):
    """A fitted (multilevel) RBF network; call it on query points: ``model(xq) -> (m, k)``.

    Immutable; every per-level quantity is kept for inspection and convergence plots.
    Levels after convergence are kept with zero weights (``active`` False) so that the
    shapes do not depend on the data, which keeps the fit jit- and vmap-safe.

    Attributes
    ----------
    kernel : the kernel, with its parameters.
    centres : (n, d) data points (the kernel centres).
    mask : (n,) which points were valid.
    radii : (L, n) radius of every centre at every level.
    weights : (L, n, k) weights of every level.
    lam : (L,) ridge λ of every level.
    score : (L,) GCV (or LOOCV) score of every level at its λ.
    gamma : (L,) effective number of parameters of every level.
    residual_sum : (L,) summed error Σ_i ‖y_i − ŷ_i‖ at the valid data points after each level.
    residual_max : (L,) the largest ‖y_i − ŷ_i‖ after each level.
    active : (L,) which levels were fitted (the rest are past convergence).
    n_levels : number of fitted levels.
    converged : whether the summed error fell below ``tol``.
    x_shift, y_shift : the centring of inputs (for conditioning) and outputs (the network fits
        y − mean(y)).
    """

    kernel: AbstractKernel
    centres: Float[Array, "n d"]
    mask: Bool[Array, " n"]
    radii: Float[Array, "L n"]
    weights: Float[Array, "L n k"]
    lam: Float[Array, " L"]
    score: Float[Array, " L"]
    gamma: Float[Array, " L"]
    residual_sum: Float[Array, " L"]
    residual_max: Float[Array, " L"]
    active: Bool[Array, " L"]
    n_levels: Int[Array, ""]
    converged: Bool[Array, ""]
    x_shift: Float[Array, " d"]
    y_shift: Float[Array, " k"]
    tol: Float[Array, ""]

    def __call__(
        self,
        xq: Float[ArrayLike, "m d"],
        *,
        chunk_size: int | None = None,
        sparse: bool | None = None,
        neighbours: int = _DEFAULT_NEIGHBOURS,
    ) -> Float[Array, "m k"]:
        """Evaluate the network at query points ``xq`` (m, d) → (m, k).

        Evaluation runs in chunks of ``chunk_size`` rows, so memory stays bounded for m up to
        every pixel of an image. By default up to 2²⁰ kernel values (m × n; 8 MB in float64,
        a head's vertices against a deformation's centres) are one chunk, with no loop over
        chunks; beyond that chunks hold about 2¹⁵ kernel values, sized for cache. The
        distances of a chunk (and, for a kernel of r, their square roots) are computed once
        and shared by every level. Under ``vmap`` the chunk memory is multiplied by the batch
        size; for many models at once :func:`evaluate_batch` is faster and its chunks are
        sized for the group.

        For a compactly supported kernel (``kernel.compact``: the Wendland kernels) with at
        least 256 centres the narrow levels are evaluated sparsely by default
        (``sparse=None``; with fewer, dense is faster, see benchmarks/RESULTS.md §2b; under
        :func:`evaluate_batch` compact kernels always go sparse by default): each query keeps
        its ``neighbours`` nearest centres in units of their level-0 radius (fixed-width
        lists from one ``top_k`` per chunk), and a level whose support holds at most that
        many centres around every query of the chunk sums over the list only. A level whose
        support could hold more (the wide first levels, or a list that would overflow) is
        evaluated densely, so no neighbour is ever dropped. ``sparse=False`` forces the
        dense path everywhere; ``sparse=True`` asks for it with a global kernel too (which
        then always falls back to dense, since a global kernel has no support radius).
        """
        return evaluate(self, xq, chunk_size=chunk_size, sparse=sparse, neighbours=neighbours)

    @property
    def num_levels(self) -> int:
        """The number of fitted levels as a Python int (not under jit)."""
        return int(self.n_levels)


def _check_sparse(sparse, neighbours):
    if sparse is not None and not isinstance(sparse, bool):
        raise ValueError(f"`sparse` should be None, True or False, got {sparse!r}")
    if not isinstance(neighbours, int | np.integer) or isinstance(neighbours, bool):
        raise ValueError(f"`neighbours` should be a positive int, got {neighbours!r}")
    if neighbours < 1:
        raise ValueError(f"`neighbours` should be ≥ 1, got {neighbours}")
    return int(neighbours)


def _use_sparse(kernel, n, sparse, neighbours, min_centres=0) -> bool:
    """Static choice of the sparse path: a compact kernel, lists shorter than n and, when
    automatic (``sparse=None``), at least ``min_centres`` centres."""
    if sparse is False or (sparse is None and n < min_centres):
        return False
    return bool(getattr(kernel, "compact", False)) and neighbours < n


def evaluate(
    model: MultilevelRBF,
    xq: Float[ArrayLike, "m d"],
    *,
    chunk_size: int | None = None,
    sparse: bool | None = None,
    neighbours: int = _DEFAULT_NEIGHBOURS,
) -> Float[Array, "m k"]:
    """Chunked evaluation of a :class:`MultilevelRBF`; see ``MultilevelRBF.__call__``."""
    neighbours = _check_sparse(sparse, neighbours)
    d = model.centres.shape[1]
    xq = jnp.asarray(xq)
    if xq.ndim == 1 and d == 1:
        xq = xq[:, None]
    if xq.ndim != 2 or xq.shape[1] != d:
        raise ValueError(f"`xq` should have shape (m, {d}), got {tuple(xq.shape)}")
    if not jnp.issubdtype(xq.dtype, jnp.floating):
        xq = xq.astype(model.centres.dtype)
    xq = xq.astype(jnp.result_type(xq.dtype, model.centres.dtype))
    if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValueError(f"`chunk_size` should be a positive int, got {chunk_size!r}")
    n = model.centres.shape[0]
    auto_min = _SPARSE_MIN_CENTRES
    width = neighbours if _use_sparse(model.kernel, n, sparse, neighbours, auto_min) else 0
    return _evaluate(model, xq, chunk_size, width)


@eqx.filter_jit
def _evaluate(model: MultilevelRBF, xq, chunk_size, width=0):
    xq = eqx.error_if(xq, ~jnp.all(jnp.isfinite(xq)), "`xq` contains NaN or inf")
    m = xq.shape[0]
    n = model.centres.shape[0]
    if width:
        rows = chunk_size or _SPARSE_CHUNK_ROWS
    else:
        one = m * n <= _ONE_CHUNK_ELEMENTS
        rows = chunk_size or (m if one else max(_MIN_CHUNK_ROWS, _CHUNK_ELEMENTS // max(n, 1)))
    rows = min(rows, m) if m > 0 else 1
    z = xq - model.x_shift
    centres = (model.centres - model.x_shift).astype(z.dtype)
    weights = jnp.where(model.mask[None, :, None], model.weights, 0.0).astype(z.dtype)
    all_radii = model.radii.astype(z.dtype)
    k = weights.shape[2]
    # The radius-free part of the kernel (the square root of a kernel of r) is computed once
    # per chunk and shared by every level.
    prepare, at = shared_distances(model.kernel)

    def dense_level(pairs, radii, w):
        return at(pairs, radii[None, :]).astype(z.dtype) @ w

    def skip_or(active, compute, rows_here):
        # `unvmap_any`: under vmap a level is skipped only when it is inactive in every
        # problem of the batch (a batched predicate would turn the cond into a select and
        # compute every level); inactive problems have zero weights there anyway.
        return jax.lax.cond(unvmap_any(active), compute, lambda: jnp.zeros((rows_here, k), z.dtype))

    def dense_chunk(zc):
        pairs = prepare(squared_distances(zc, centres))

        def level(acc, lv):
            radii, w, active = lv
            return acc + skip_or(active, lambda: dense_level(pairs, radii, w), zc.shape[0]), None

        acc0 = jnp.zeros((zc.shape[0], k), z.dtype)
        out, _ = jax.lax.scan(level, acc0, (all_radii, weights, model.active))
        return out

    if width and m > 0:
        # Blocked neighbour lists. Queries are sorted along a coarse cell grid so that a
        # chunk is spatially compact; each chunk keeps the `width` centres nearest to its
        # bounding box in units of their level-0 radius (q_j = dist(box, c_j)/ρ_0j, one
        # top_k over n per chunk). Centre j reaches a query of the box at level l only if
        # q_j < ρ_lj/ρ_0j ≤ S_l, so when the (width+1)-th smallest q² of the chunk is ≥ S_l²
        # the list holds every centre of that level's support and the rest contribute
        # exactly 0; otherwise (overflow) the level is evaluated densely.
        inv_r0sq = jnp.where(model.mask, 1.0 / (all_radii[0] * all_radii[0]), 0.0)
        ratio = jnp.where(model.mask[None, :], all_radii / all_radii[0][None, :], 0.0)
        reach_sq = jnp.max(ratio, axis=1) ** 2  # (L,) S_l²

        def sparse_chunk(zc):
            lo, hi = jnp.min(zc, axis=0), jnp.max(zc, axis=0)
            gap = jnp.maximum(jnp.maximum(lo - centres, centres - hi), 0.0)
            # Masked centres get q² = ∞ and never enter a list (their weights are 0 anyway).
            q2 = jnp.where(model.mask, jnp.sum(gap * gap, axis=1) * inv_r0sq, jnp.inf)
            neg, idx = jax.lax.top_k(-q2, width + 1)
            fits = reach_sq <= -neg[width]
            idx = idx[:width]
            pairs_list = prepare(squared_distances(zc, centres[idx]))

            def level(acc, lv):
                radii, w, active, fit = lv

                def compute():
                    def sparse_level():
                        h = at(pairs_list, radii[idx][None, :])
                        return h.astype(z.dtype) @ w[idx]

                    def dense():
                        return dense_level(prepare(squared_distances(zc, centres)), radii, w)

                    # `unvmap_all`: sparse only when the list fits in every problem that is
                    # vmapped together, so the cond never becomes a select.
                    return jax.lax.cond(unvmap_all(fit), sparse_level, dense)

                return acc + skip_or(active, compute, zc.shape[0]), None

            acc0 = jnp.zeros((zc.shape[0], k), z.dtype)
            out, _ = jax.lax.scan(level, acc0, (all_radii, weights, model.active, fits))
            return out

        lo, hi = jnp.min(z, axis=0), jnp.max(z, axis=0)
        d = z.shape[1]
        cells = max(1, int(np.ceil((max(m, 1) / rows) ** (1.0 / d))))
        # Order along as many axes as an int32 key holds (the order only affects speed).
        d_key = d
        while d_key > 1 and cells**d_key > 2**30:
            d_key -= 1
        cell = jnp.clip(
            jnp.floor((z - lo) / jnp.where(hi > lo, hi - lo, 1.0) * cells), 0, cells - 1
        ).astype(jnp.int32)
        key = jnp.zeros((m,), jnp.int32)
        for axis in range(d_key):
            # Boustrophedon order: consecutive cells are neighbours, so a chunk that spans
            # two cells stays compact.
            key = key * cells + jnp.where(key % 2 == 1, cells - 1 - cell[:, axis], cell[:, axis])
        order = jnp.argsort(key)
        zs = z[order]
        n_chunks = -(-m // rows)
        pad = n_chunks * rows - m
        zp = jnp.concatenate([zs, jnp.broadcast_to(zs[-1:], (pad, d))], axis=0) if pad else zs
        out = jax.lax.map(sparse_chunk, zp.reshape(n_chunks, rows, d))
        out = out.reshape(n_chunks * rows, -1)[:m]
        out = out[jnp.argsort(order)]
    elif m <= rows:
        out = dense_chunk(z)
    else:
        n_chunks = -(-m // rows)
        pad = n_chunks * rows - m
        zp = jnp.concatenate([z, jnp.zeros((pad, z.shape[1]), z.dtype)], axis=0)
        out = jax.lax.map(dense_chunk, zp.reshape(n_chunks, rows, z.shape[1]))
        out = out.reshape(n_chunks * rows, -1)[:m]
    return out + model.y_shift.astype(z.dtype)


def evaluate_batch(
    models: MultilevelRBF,
    xq: Float[ArrayLike, "b m d"] | Float[ArrayLike, "m d"],
    *,
    group_size: int = 16,
    chunk_size: int | None = None,
    sparse: bool | None = None,
    neighbours: int = _DEFAULT_NEIGHBOURS,
) -> Float[Array, "b m k"]:
    """Evaluate a batch of models (the result of ``jax.vmap(fit_multilevel)``) at their query
    points, each problem paying only for its own levels.

    Under a plain ``vmap`` every problem is evaluated at the most levels any problem of the
    batch needs (a level can be skipped only when it is inactive in all of them). Here the
    problems are sorted by their number of levels and evaluated ``group_size`` at a time
    (``lax.map`` over vmapped groups), so a group skips every level that none of its similar
    problems uses; the results come back in the original order.

    Parameters
    ----------
    models : a :class:`MultilevelRBF` whose arrays have a leading batch axis b.
    xq : (b, m, d) query points per problem, or (m, d) shared by all.
    group_size : problems vmapped together (a static shape).
    chunk_size : query rows per chunk (default: about 2¹⁵ kernel values per group and chunk).
    sparse, neighbours : sparse evaluation of compact kernels, as in ``MultilevelRBF.__call__``
        (a level goes sparse for a group when it fits every query of every problem in it).
        Here ``sparse=None`` means sparse for every compact kernel, whatever n.
    """
    if not isinstance(models, MultilevelRBF) or models.centres.ndim != 3:
        raise ValueError(
            "`models` should be a batch of MultilevelRBF (e.g. from jax.vmap(fit_multilevel)) "
            "with centres of shape (b, n, d)"
        )
    if not isinstance(group_size, int) or isinstance(group_size, bool) or group_size < 1:
        raise ValueError(f"`group_size` should be a positive int, got {group_size!r}")
    if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValueError(f"`chunk_size` should be a positive int, got {chunk_size!r}")
    neighbours = _check_sparse(sparse, neighbours)
    b, n, d = models.centres.shape
    xq = jnp.asarray(xq)
    if not jnp.issubdtype(xq.dtype, jnp.floating):
        xq = xq.astype(models.centres.dtype)
    if xq.ndim == 2:
        xq = jnp.broadcast_to(xq, (b, *xq.shape))
    if xq.ndim != 3 or xq.shape[0] != b or xq.shape[2] != d:
        raise ValueError(f"`xq` should have shape ({b}, m, {d}) or (m, {d}), got {xq.shape}")
    xq = xq.astype(jnp.result_type(xq.dtype, models.centres.dtype))
    group = min(group_size, b)
    width = neighbours if _use_sparse(models.kernel, n, sparse, neighbours) else 0
    if width:
        rows = chunk_size or _SPARSE_CHUNK_ROWS
    else:
        rows = chunk_size or max(16, _CHUNK_ELEMENTS // (group * max(n, 1)))
    return _evaluate_batch(models, xq, group, rows, width)


@eqx.filter_jit
def _evaluate_batch(models, xq, group, rows, width=0):
    b = xq.shape[0]
    order = jnp.argsort(models.n_levels, stable=True)
    n_groups = -(-b // group)
    padded = jnp.concatenate([order, jnp.full((n_groups * group - b,), order[-1])])
    arrays, static = eqx.partition(models, eqx.is_array)

    def grouped(a):
        return a[padded].reshape(n_groups, group, *a.shape[1:])

    def one_group(args):
        arr, q = args
        batch = eqx.combine(arr, static)
        return jax.vmap(lambda mdl, qq: _evaluate(mdl, qq, rows, width))(batch, q)

    out = jax.lax.map(one_group, (jax.tree.map(grouped, arrays), grouped(xq)))
    out = out.reshape(n_groups * group, *out.shape[2:])[:b]
    return out[jnp.argsort(order)]


def initial_radii(
    x: Float[ArrayLike, "n d"], mask: Bool[ArrayLike, " n"] | None = None, *, common: bool = False
) -> Float[Array, " n"]:
    """Step 2 of the paper's algorithm: each point's radius is half its largest distance to
    the other (valid) points. With ``common``, every point gets the smallest of these radii
    (half the largest distance from the most central point), which makes the design matrix
    symmetric."""
    x = jnp.asarray(x)
    if mask is None:
        mask = jnp.ones(x.shape[0], dtype=bool)
    D = pairwise_distances(x, x)
    D = jnp.where(mask[None, :] & mask[:, None], D, 0.0)
    r = 0.5 * jnp.max(D, axis=1)
    if common:
        r = jnp.full_like(r, jnp.min(jnp.where(mask, r, jnp.inf)))
    return jnp.where(mask & (r > 0), r, 1.0)


# ----------------------------------------------------------------------------- validation


def _is_traced(a) -> bool:
    return isinstance(a, jax.core.Tracer)


def _float_array(a, name):
    try:
        arr = jnp.asarray(a)
    except (TypeError, ValueError) as e:
        raise ValueError(f"`{name}` should be a numeric array: {e}") from None
    if arr.dtype == bool or not (
        jnp.issubdtype(arr.dtype, jnp.floating) or jnp.issubdtype(arr.dtype, jnp.integer)
    ):
        raise ValueError(f"`{name}` should be a real numeric array, got dtype {arr.dtype}")
    if jnp.issubdtype(arr.dtype, jnp.integer):
        arr = arr.astype(jnp.result_type(float))
    return arr


def _check_inputs(x, y, mask, shrink, tol, max_levels, ridge, radii, solver="auto"):
    """Trace-time and (when concrete) value checks; each error names the argument."""
    x = _float_array(x, "x")
    y = _float_array(y, "y")
    if x.ndim == 1:
        x = x[:, None]
    if y.ndim == 1:
        y = y[:, None]
    if x.ndim != 2:
        raise ValueError(f"`x` should have shape (n, d), got {tuple(x.shape)}")
    if y.ndim != 2:
        raise ValueError(f"`y` should have shape (n, k), got {tuple(y.shape)}")
    n, d = x.shape
    if d == 0:
        raise ValueError("`x` has d = 0 input dimensions; it should have shape (n, d), d ≥ 1")
    if y.shape[1] == 0:
        raise ValueError("`y` has k = 0 output columns; it should have shape (n, k), k ≥ 1")
    if y.shape[0] != n:
        raise ValueError(
            f"`x` and `y` should have the same number of points, got {n} and {y.shape[0]}"
        )
    if n < 2:
        raise ValueError(f"`x` should hold at least 2 points, got {n}")
    dtype = jnp.result_type(x.dtype, y.dtype)
    x, y = x.astype(dtype), y.astype(dtype)
    if mask is None:
        mask = jnp.ones((n,), dtype=bool)
    else:
        mask = jnp.asarray(mask)
        if mask.shape != (n,) or mask.dtype != bool:
            raise ValueError(
                f"`mask` should be a boolean array of shape ({n},), "
                f"got {mask.dtype} {tuple(mask.shape)}"
            )
    if not isinstance(max_levels, int | np.integer) or isinstance(max_levels, bool):
        raise ValueError(f"`max_levels` should be an int ≥ 1, got {max_levels!r}")
    if max_levels < 1:
        raise ValueError(f"`max_levels` should be ≥ 1, got {max_levels}")
    if isinstance(ridge, str):
        if ridge not in RIDGE_METHODS:
            raise ValueError(
                f"unknown ridge method `ridge={ridge!r}`; expected one of {RIDGE_METHODS} "
                "or a float λ ≥ 0"
            )
    elif isinstance(ridge, bool) or not isinstance(ridge, int | float | np.number | jax.Array):
        raise ValueError(f"`ridge` should be a method name or a float λ ≥ 0, got {ridge!r}")
    elif not _is_traced(ridge) and not (np.isfinite(float(ridge)) and float(ridge) >= 0):
        raise ValueError(f"`ridge` as a fixed λ should be finite and ≥ 0, got {float(ridge)}")
    if not isinstance(solver, str) or solver not in RIDGE_SOLVERS:
        raise ValueError(f"unknown `solver={solver!r}`; expected one of {RIDGE_SOLVERS}")
    if solver == "cholesky" and isinstance(ridge, str):
        raise ValueError(
            f"`solver='cholesky'` needs a fixed λ (`ridge` a float), got `ridge={ridge!r}`"
        )
    if not _is_traced(shrink) and not (0.0 < float(shrink) < 1.0):
        raise ValueError(f"`shrink` should lie in (0, 1), got {float(shrink)}")
    if tol is not None and not _is_traced(tol) and not float(tol) >= 0.0:
        raise ValueError(f"`tol` should be ≥ 0, got {float(tol)}")
    common = False
    if isinstance(radii, str):
        if radii != "common":
            raise ValueError(
                f"unknown `radii={radii!r}`; expected 'common', a radius, an array of shape "
                f"({n},) or None"
            )
        common, radii = True, None
    elif radii is not None:
        radii = _float_array(radii, "radii").astype(dtype)
        if radii.ndim == 0:
            common = True
        elif radii.shape != (n,):
            raise ValueError(
                f"`radii` should be one radius or have shape ({n},), got {tuple(radii.shape)}"
            )

    if not any(_is_traced(a) for a in (x, y, mask)):
        xn, yn, mn = np.asarray(x), np.asarray(y), np.asarray(mask)
        if mn.sum() < 2:
            raise ValueError(f"`mask` leaves {int(mn.sum())} valid point(s); at least 2 needed")
        for name, arr in (("x", xn), ("y", yn)):
            bad = ~np.all(np.isfinite(arr), axis=1) & mn
            if bad.any():
                raise ValueError(
                    f"`{name}` contains NaN or inf at (valid) index/indices "
                    f"{np.flatnonzero(bad)[:10].tolist()}"
                )
        xv = np.where(mn[:, None], xn, 0.0)
        D = np.sqrt(((xv[:, None, :] - xv[None, :, :]) ** 2).sum(-1))
        same = (D == 0) & mn[:, None] & mn[None, :] & ~np.eye(n, dtype=bool)
        if same.any():
            i, j = np.argwhere(np.triu(same))[0]
            raise ValueError(
                f"`x` has duplicate centres at indices {int(i)} and {int(j)} "
                f"({int(np.triu(same).sum())} duplicate pair(s)); the design matrix would be "
                "singular. Remove or merge repeated points."
            )
    if radii is not None and not _is_traced(radii):
        rn = np.asarray(radii)
        if not (np.all(np.isfinite(rn)) and np.all(rn > 0)):
            raise ValueError("`radii` should be finite and > 0")
    return x, y, mask, radii, common


# ----------------------------------------------------------------------------- fitting


def _check_row_levels(row_levels, n):
    """``row_levels`` as an (n,) int32 array (or None); the values checked when concrete."""
    if row_levels is None:
        return None
    arr = jnp.asarray(row_levels)
    if arr.shape != (n,) or not jnp.issubdtype(arr.dtype, jnp.integer):
        raise ValueError(
            f"`row_levels` should be an integer array of shape ({n},), "
            f"got {arr.dtype} {tuple(arr.shape)}"
        )
    if not _is_traced(arr) and np.any(np.asarray(arr) < 1):
        raise ValueError("`row_levels` should be ≥ 1 (a row takes part in at least one level)")
    return arr.astype(jnp.int32)


def _default_tol(y, mask):
    """Summed-error threshold: 100·eps per point, relative to the data's scale."""
    dtype = y.dtype
    scale = jnp.max(jnp.where(mask[:, None], jnp.abs(y - jnp.mean(y, axis=0)), 0.0))
    scale = jnp.where(scale > 0, scale, 1.0)
    return 100.0 * jnp.finfo(dtype).eps * jnp.sum(mask) * scale


def _centred(x, y, mask):
    """Valid points and values about their means (masked rows 0), and those means."""
    n_valid = jnp.sum(mask)
    x_shift = jnp.sum(x, axis=0) / n_valid
    y_shift = jnp.sum(y, axis=0) / n_valid
    xc = jnp.where(mask[:, None], x - x_shift, 0.0)
    yc = jnp.where(mask[:, None], y - y_shift, 0.0)
    return xc, yc, x_shift, y_shift


def _masked_design(kernel, xc, radii, mask):
    """The design matrix of the valid points, with masked points as decoupled identity rows.

    One fixed-shape problem then holds any number of valid points; with zero targets on the
    masked rows, ``ridge_solve(..., valid=mask)`` removes them from p and γ exactly.
    """
    n = xc.shape[0]
    H = design_matrix(kernel, xc, xc, radii).astype(xc.dtype)
    pair = mask[:, None] & mask[None, :]
    return jnp.where(pair, H, 0.0) + jnp.where(mask[:, None], 0.0, jnp.eye(n, dtype=xc.dtype))


# A level is rejected when the criterion puts λ at the top of its range (it would rather not
# fit at all at this scale) or gives the level less than one effective parameter (γ < 1).
# Measured on Franke's function, the rejected levels have γ from 0.3 (N = 289) to 11
# (N = 1089), all with λ at the top.
_REJECT_GAMMA = 1.0
# A level whose design is row diagonally dominant to this ratio (Σ_{j≠i} |H_ij| ≤ ½ |H_ii|)
# interpolates exactly without λ: ‖H⁻¹‖_∞ ≤ 1 / (1 − ½) = 2, so the weights stay within twice
# the residual, and the Jacobi iteration that finds them halves its error every step.
_DOMINANCE = 0.5
# ... and only when what is left at the data is at most this fraction of the data's range
# (max_i ‖y_i − ȳ‖). The interpolating level and the levels it replaces both end exact at
# the data, and between the points each adds kernels of about the residual's size, so the two
# differ by about that much. Where the residual is larger a narrower level can still find
# structure after a rejected one (a one-hot field: level 0 rejected, level 1 γ = 66 of 68;
# a face deformation: levels 1–3 rejected, level 4 γ = 35 of 36), so there every level runs.
# Measured at the first rejected level: Franke 2.5e-6–5.4e-6, a smooth 68-point warp 6.6e-6
# (float64) and 9.7e-3 (float32), the same warp with Wendland C2 1.4e-2, a one-hot field 1.
_JUMP_RESIDUAL = 1e-2
_JACOBI_STEPS = 64


def _dominance(kernel, xc, radii, mask):
    """max_i Σ_{j≠i} |H_ij| / |H_ii| over the valid rows of one level's design (∞ when a
    diagonal is 0, as for kernels that vanish at r = 0)."""
    H = _masked_design(kernel, xc, radii, mask)
    diag = jnp.abs(jnp.diagonal(H))
    off = jnp.sum(jnp.abs(H), axis=1) - diag
    ratio = jnp.where(diag > 0, off / jnp.where(diag > 0, diag, 1.0), jnp.inf)
    return jnp.max(jnp.where(mask, ratio, 0.0))


@eqx.filter_jit
def _fit_core(
    kernel,
    x,
    y,
    mask,
    radii0,
    common,
    shrink,
    tol,
    max_levels,
    ridge,
    lambda_floor,
    solver="auto",
    skip_rejected=True,
    row_levels=None,
):
    dtype = x.dtype
    n = x.shape[0]
    # Hidden points (mask False) may hold NaN in a batch; they must not reach any arithmetic.
    x = jnp.where(mask[:, None], x, 0.0)
    y = jnp.where(mask[:, None], y, 0.0)
    x = eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), "`x` contains NaN or inf")
    y = eqx.error_if(y, ~jnp.all(jnp.isfinite(y)), "`y` contains NaN or inf")
    D = pairwise_distances(x, x)
    pair = mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool)
    x = eqx.error_if(
        x, jnp.any(pair & (D == 0)), "`x` has duplicate centres; the design matrix is singular"
    )
    x = eqx.error_if(x, jnp.sum(mask) < 2, "`mask` leaves fewer than 2 valid points")
    shrink = jnp.asarray(shrink, dtype)
    shrink = eqx.error_if(shrink, (shrink <= 0) | (shrink >= 1), "`shrink` must lie in (0, 1)")

    xc, target, x_shift, y_shift = _centred(x, y, mask)
    if tol is None:
        tol = _default_tol(y, mask)
    tol = jnp.asarray(tol, dtype)
    tol = eqx.error_if(tol, tol < 0, "`tol` must be ≥ 0")
    if radii0 is None:
        radii0 = initial_radii(xc, mask, common=common)
    radii0 = jnp.where(mask, jnp.broadcast_to(radii0, (n,)), 1.0)
    k = y.shape[1]
    zero = jnp.zeros((), dtype)
    scales = jnp.arange(max_levels)
    data_range = jnp.max(jnp.linalg.norm(target, axis=1))  # masked rows of `target` are 0

    def rows_at(scale):
        # The rows that take part at this scale: a row with `row_levels` r joins scales < r.
        return mask if row_levels is None else mask & (scale < row_levels)

    def only(rows, a):
        # A row out of this level must enter it as a decoupled row with a zero target (as a
        # masked one does); without `row_levels` those are the masked rows, already 0.
        return a if row_levels is None else jnp.where(rows[:, None], a, 0.0)

    # Which scales interpolate stably (see `_DOMINANCE`); only a λ chosen from the data
    # (GCV, global ridge, LOOCV) can reject a level, and only when such a scale is left.
    jump = skip_rejected and isinstance(ridge, str) and max_levels > 1
    if jump:
        radii_s = jax.lax.stop_gradient(radii0)
        shrink_s = jax.lax.stop_gradient(shrink)
        # Over all valid rows: a scale's design without some of them (`row_levels`) has
        # smaller off-diagonal row sums, so it is dominant whenever this one is.
        dom = jax.lax.map(
            lambda s: _dominance(kernel, xc, radii_s * shrink_s**s, mask), scales.astype(dtype)
        )
        stable = dom <= _DOMINANCE

    def skip_level(radii, residual, rows):
        return jnp.zeros((n, k), dtype), zero, zero, zero, residual, jnp.zeros((), bool)

    def fit_level(radii, residual, rows):
        H = _masked_design(kernel, xc, radii, rows)
        sol = ridge_solve(
            H,
            only(rows, residual),
            ridge=ridge,
            valid=rows,
            lambda_floor=lambda_floor,
            symmetric=common,
            solver=solver,
        )
        return sol.weights, sol.lam, sol.score, sol.gamma, sol.residual, sol.at_upper

    def interpolate(radii, residual, rows):
        # An exact solve of the diagonally dominant design by Jacobi iteration,
        # w ← D⁻¹(r − (H − D)w): with ‖D⁻¹(H − D)‖_∞ ≤ ½ the error halves at least every
        # step, so `_JACOBI_STEPS` reach rounding in float64 (2⁻⁶⁴ < eps/100). n² per step
        # and a small graph: LU compiled 0.8 s slower into the first call. Masked rows are
        # identity rows with zero targets, so their weights stay 0.
        H = _masked_design(kernel, xc, radii, rows)
        d = jnp.diagonal(H)
        off = H - jnp.diag(d)
        d = d[:, None]
        r = only(rows, residual)
        w = jax.lax.fori_loop(0, _JACOBI_STEPS, lambda _, w: (r - off @ w) / d, r / d)
        return w, r - H @ w

    def no_interpolation(radii, residual, rows):
        return jnp.zeros((n, k), dtype), residual

    def step(carry, _):
        residual, done, scale = carry
        radii = radii0 * shrink ** scale.astype(dtype)
        rows = rows_at(scale)
        # Skip the level's SVD when every problem (of a vmapped batch) has converged; the
        # problems that converged earlier than others get zero weights.
        w, lam, score, gamma, fitted_residual, at_upper = jax.lax.cond(
            unvmap_all(done), skip_level, fit_level, radii, residual, rows
        )
        next_scale = scale + 1
        if jump:
            later = stable & (scales > scale)
            small = jnp.max(jnp.linalg.norm(residual, axis=1)) <= _JUMP_RESIDUAL * data_range
            no_fit = at_upper | (gamma < _REJECT_GAMMA)
            rejected = ~done & no_fit & small & jnp.any(later)
            # A rejected level is dropped, and this slot interpolates the same residual at
            # the first stable scale instead. With so little left, the scales in between were
            # rejected in turn (or changed the fit by < 1 %) in every fit measured, each at
            # the cost of a factorisation.
            target_scale = jnp.argmax(later)
            target_radii = radii0 * shrink ** target_scale.astype(dtype)
            target_rows = rows_at(target_scale)
            w_i, res_i = jax.lax.cond(
                unvmap_any(rejected),
                interpolate,
                no_interpolation,
                target_radii,
                residual,
                target_rows,
            )
            w = jnp.where(rejected, w_i, w)
            fitted_residual = jnp.where(rejected, res_i, fitted_residual)
            radii = jnp.where(rejected, target_radii, radii)
            rows = jnp.where(rejected, target_rows, rows)
            lam, score = (jnp.where(rejected, zero, v) for v in (lam, score))
            gamma = jnp.where(rejected, jnp.sum(rows).astype(dtype), gamma)
            next_scale = jnp.where(rejected, target_scale + 1, next_scale)
        w = jnp.where(rows[:, None] & ~done, w, 0.0)
        lam, score, gamma = (jnp.where(done, 0.0, v) for v in (lam, score, gamma))
        # ridge_solve's own Y − HW is the new residual (masked rows are 0 there); a row that
        # no longer takes part (its `row_levels` passed) is left out from here on.
        new_residual = jnp.where(rows[:, None] & ~done, fitted_residual, only(rows, residual))
        err = jnp.linalg.norm(new_residual, axis=1)
        esum, emax = jnp.sum(err), jnp.max(err)
        out = (radii, w, lam, score, gamma, esum, emax, ~done)
        return (new_residual, done | (esum < tol), next_scale), out

    init = (target, jnp.zeros((), bool), jnp.zeros((), scales.dtype))
    (_, done, _), outs = jax.lax.scan(step, init, None, length=max_levels)
    radii, w, lam, score, gamma, esum, emax, active = outs
    w = eqx.error_if(w, ~jnp.all(jnp.isfinite(w)), "the RBF fit produced non-finite weights")
    # After convergence the residual is carried unchanged; report it as it stands.
    return MultilevelRBF(
        kernel=kernel,
        centres=x,
        mask=mask,
        radii=radii,
        weights=w,
        lam=lam,
        score=score,
        gamma=gamma,
        residual_sum=esum,
        residual_max=emax,
        active=active,
        n_levels=jnp.sum(active).astype(jnp.int32),
        converged=done,
        x_shift=x_shift,
        y_shift=y_shift,
        tol=tol,
    )


def fit_multilevel(
    x: Float[ArrayLike, "n d"] | Float[ArrayLike, " n"],
    y: Float[ArrayLike, "n k"] | Float[ArrayLike, " n"],
    *,
    kernel: AbstractKernel | str | Callable = "gaussian",
    shrink: Float[ArrayLike, ""] = 0.6,
    tol: Float[ArrayLike, ""] | None = None,
    max_levels: int = 16,
    ridge: RidgeMethod = "gcv",
    mask: Bool[ArrayLike, " n"] | None = None,
    radii: Float[ArrayLike, " n"] | Float[ArrayLike, ""] | str | None = None,
    lambda_floor: Float[ArrayLike, ""] | None = None,
    solver: RidgeSolver = "auto",
    skip_rejected: bool = True,
    row_levels: Int[ArrayLike, " n"] | None = None,
) -> MultilevelRBF:
    """Fit the paper's multilevel RBF network (§3.2, steps 1–8) to data ``y`` at ``x``.

    Parameters
    ----------
    x : (n, d) data points, which are also the kernel centres (any d ≥ 1).
    y : (n, k) values at the data points (any k ≥ 1). 1-D ``x``/``y`` mean d = 1 / k = 1.
    kernel : a name from ``KERNELS``, an :class:`AbstractKernel`, or ``fn(r, radius)``.
    shrink : the factor a ∈ (0, 1) by which every radius shrinks from one level to the next
        (step 7). Differentiable.
    tol : stop when the summed error Σ_i ‖y_i − ŷ_i‖ at the valid data points is below ``tol``
        (step 6). Default: 100·eps·n·scale(y), i.e. exact to working precision.
    max_levels : the most levels fitted (a static shape: the model always holds this many,
        unused ones inactive with zero weights).
    ridge : λ of every level — "gcv" (default), "global_ridge", "loocv" or a fixed float.
    mask : (n,) bool, which points are valid. Lets one batch hold problems with different
        numbers of points under ``jax.vmap``; invalid rows may contain anything, even NaN.
    radii : the level-0 radii: None (default) for half each point's largest distance to the
        other valid points (step 2); an (n,) array; one radius for every centre; or "common"
        for one radius, the smallest of step 2's (see :func:`initial_radii`). With one radius
        for every centre the design matrix is symmetric and each level is factorised by
        ``eigh`` instead of an SVD (2–3× faster at large n).
    lambda_floor : smallest λ relative to s_max² (default eps^¾ of the dtype).
    solver : how each level is factorised (see :func:`ridge_solve`): "auto" (default; the SVD,
        eigh for one common radius, and no factorisation at all for a level whose design
        matrix is diagonal to rounding), "svd" (always the dense SVD/eigh: the reference) or
        "cholesky" (a fixed float ``ridge`` only: Cholesky of HᵀH + λI, several times cheaper
        per level, especially batched under ``vmap``).
    skip_rejected : with λ chosen from the data (``ridge`` a method name), drop a level the
        criterion rejects (λ at the top of its range, or γ < 1: the residual looks like
        noise at that scale and the level would change the fit by almost nothing) once what
        is left at the data is at most 1 % of the data's range, and interpolate that
        residual exactly in its slot, at the first narrower scale whose design matrix is row
        diagonally dominant (Σ_{j≠i} |H_ij| ≤ ½ |H_ii|: a Jacobi iteration, with no
        factorisation and no λ search). The levels in between, which GCV rejects in turn
        until its criterion goes flat at narrow kernels, would cost a factorisation each.
        Levels are stored in the order fitted, each with its own radii, so the interpolating
        level follows the last accepted one (``lam`` 0, ``score`` 0, ``gamma`` the number of
        valid points). ``False`` runs every level of step 7 as the paper does (the
        reference; benchmarks/RESULTS.md compares the two).
    row_levels : (n,) int, or None (default: every row in every level). A row with value r
        takes part in the scales 0 … r − 1 only, i.e. in the r widest levels: there it is
        fitted like any point (a centre with its value), from scale r on it is neither a
        centre nor data, and what the wide levels left of it stays. So a row with r ≥ 1 is a
        soft constraint that shapes the smooth part of the fit, and the rows with r ≥
        ``max_levels`` are met exactly. A traced array (a new value never recompiles);
        ``residual_sum``/``residual_max``, and the test against ``tol``, count the rows taking
        part at each level.

    Returns
    -------
    MultilevelRBF
        A callable, immutable model holding every level's radii, weights, λ, score and
        residual.

    Raises
    ------
    ValueError
        For mismatched shapes, d or k of zero, NaN/inf in valid data, fewer than two points,
        duplicate centres (naming the indices), ``shrink`` outside (0, 1), ``tol`` < 0,
        ``max_levels`` < 1 and unknown ridge methods. Under ``jax.jit`` the value checks
        raise through ``equinox.error_if`` instead.

    Notes
    -----
    The input dtype is kept (float32 or float64; integers become the default float dtype).
    Inputs are centred before fitting (and the model undoes it), which makes the fit
    translation invariant and keeps distances well conditioned; outputs are fitted about
    their mean. Derivatives treat each level's automatically chosen λ as fixed (see
    :func:`ridge_solve`).
    """
    x, y, mask, radii, common = _check_inputs(
        x, y, mask, shrink, tol, max_levels, ridge, radii, solver
    )
    if not isinstance(skip_rejected, bool):
        raise ValueError(f"`skip_rejected` should be True or False, got {skip_rejected!r}")
    row_levels = _check_row_levels(row_levels, x.shape[0])
    kernel = resolve_kernel(kernel)
    if not _is_traced(shrink):
        shrink = jnp.asarray(shrink, x.dtype)
    if tol is not None and not _is_traced(tol):
        tol = jnp.asarray(tol, x.dtype)
    if not isinstance(ridge, str) and not _is_traced(ridge):
        ridge = jnp.asarray(ridge, x.dtype)
    args = (kernel, x, y, mask, radii, common, shrink, tol, int(max_levels), ridge, lambda_floor)
    traced = (x, y, mask, radii, shrink, tol, ridge, row_levels)
    if any(_is_traced(a) for a in jax.tree.leaves(traced)):
        return _fit_core(*args, solver, skip_rejected, row_levels)
    # Called eagerly: run the compiled fit with one BLAS thread and wait for it. Each level's
    # SVD/eigh runs in SciPy's OpenBLAS, whose own threads spin while they wait; on a 2-core
    # machine with other work running, two of them made one 1089 × 1089 SVD 4–10× slower
    # (5.4–13 s against 1.35 s at load 7) and a Franke N = 1089 fit took 109 s instead of
    # 10 s (benchmarks/RESULTS.md). From 1,500 points on a machine with an idle core,
    # OpenBLAS keeps its threads (see `kabuki_jax._blas`). Under a caller's jit or vmap this
    # cannot apply here; wrap the call in ``threadpoolctl.threadpool_limits(1, "blas")`` there.
    with eager_fit_threads(x.shape[0]):
        return jax.block_until_ready(_fit_core(*args, solver, skip_rejected, row_levels))


def fit_ridge(
    x: Float[ArrayLike, "n d"] | Float[ArrayLike, " n"],
    y: Float[ArrayLike, "n k"] | Float[ArrayLike, " n"],
    *,
    kernel: AbstractKernel | str | Callable = "gaussian",
    radii: Float[ArrayLike, " n"] | Float[ArrayLike, ""] | str | None = None,
    ridge: RidgeMethod = "gcv",
    mask: Bool[ArrayLike, " n"] | None = None,
    lambda_floor: Float[ArrayLike, ""] | None = None,
    solver: RidgeSolver = "auto",
) -> MultilevelRBF:
    """A single-level ridge RBF network (§3.1): centres at the data points, one radius per
    centre (default: the paper's initial radii), λ chosen by ``ridge``.

    The result is a one-level :class:`MultilevelRBF`; its ``lam[0]`` and ``score[0]`` are the
    chosen λ and its criterion value. See :func:`fit_multilevel` for the parameters.
    """
    return fit_multilevel(
        x,
        y,
        kernel=kernel,
        max_levels=1,
        ridge=ridge,
        mask=mask,
        radii=radii,
        lambda_floor=lambda_floor,
        tol=0.0,
        solver=solver,
    )
