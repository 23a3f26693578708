"""A smoother version of the head for drawing: Phong-tessellated midpoint subdivision.

The generic head has a few thousand vertices, so its silhouette is visibly polygonal at
drawing sizes. Each level splits every triangle in four at its edge midpoints and lifts each
new midpoint towards the surface that the vertex normals describe (Phong tessellation,
Boubekeur & Alexa 2008), which rounds silhouettes while keeping every original vertex, so
the feature-point vertices stay exactly where they were.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int

__all__ = ["subdivide"]

# Phong tessellation's shape factor: 3/4 is the authors' recommendation.
_ALPHA = 0.75


def _welded_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, shared by vertices at the same position (UV seams)."""
    _, weld = np.unique(vertices, axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros((weld.max() + 1, 3))
    for k in range(3):
        np.add.at(acc, weld[faces[:, k]], face_n)
    n = acc[weld]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def subdivide(
    vertices: Float[np.ndarray, "v 3"],
    faces: Int[np.ndarray, "f 3"],
    attributes: Float[np.ndarray, "v k"],
    levels: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Subdivide ``levels`` times; returns new vertices, faces and (linearly split) attributes.

    The first ``len(vertices)`` output vertices are the input vertices, unchanged.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a = np.asarray(attributes, np.float64)
    for _ in range(levels):
        normals = _welded_normals(v, f)
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges.sort(axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        i, j = unique[:, 0], unique[:, 1]
        mid = 0.5 * (v[i] + v[j])
        # Project the midpoint onto each end's tangent plane and blend (Phong tessellation).
        on_i = mid - np.sum((mid - v[i]) * normals[i], axis=1, keepdims=True) * normals[i]
        on_j = mid - np.sum((mid - v[j]) * normals[j], axis=1, keepdims=True) * normals[j]
        mid = (1 - _ALPHA) * mid + _ALPHA * 0.5 * (on_i + on_j)
        m = len(v) + inverse.reshape(3, -1)  # midpoint of edges 01, 12, 20 of each face
        f = np.concatenate(
            [
                np.stack([f[:, 0], m[0], m[2]], axis=1),
                np.stack([m[0], f[:, 1], m[1]], axis=1),
                np.stack([m[2], m[1], f[:, 2]], axis=1),
                np.stack([m[0], m[1], m[2]], axis=1),
            ]
        )
        a = np.concatenate([a, 0.5 * (a[i] + a[j])])
        v = np.concatenate([v, mid])
    return v, f, a
