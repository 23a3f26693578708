"""The actor's costume for the demo drawings: kimono collars and a topknot, as meshes.

The generic head ends in an open cut round the neck, just under the jaw at the front, and has
no hair volume. A bust portrait (ōkubi-e) hides the cut under the kimono and shows the
topknot (chonmage) lying forward on the shaved pate, so both are built here as small meshes
that are rasterised with the head, which gives them correct occlusion and outlines for free.
They are part of the picture only: feature points and poses never see them.
"""

from __future__ import annotations

import numpy as np

from ..face import load_head

__all__ = ["ATTRIBUTES", "costume"]

ATTRIBUTES = ("outer", "inner", "topknot", "collar_depth")
"""Per-vertex attribute columns of the costume meshes: which piece (0/1 each) and, on the
kimono layers, the distance down from the layer's top edge (metres)."""

_AROUND = 96
_ROWS = 18


def _neck_cut(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The open boundary round the neck: height and horizontal radius at ``_AROUND`` angles."""
    faces = load_head("makehuman").faces
    # Weld by position: the mesh's UV seams duplicate vertices, and a seam is not a boundary.
    _, weld = np.unique(vertices, axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    edges = np.sort(weld[np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])])
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    first = np.zeros(weld.max() + 1, np.int64)
    first[weld[::-1]] = np.arange(len(weld))[::-1]
    ends = first[np.unique(unique[counts == 1])]
    # Only the neck's cut: the eyes and the mouth interior have boundaries of their own.
    ends = ends[vertices[ends, 1] < -0.11]
    p = vertices[ends].astype(np.float64)
    # The neck leans back: measure angles about its own axis, not the head's.
    centre_z = 0.5 * (p[:, 2].min() + p[:, 2].max())
    phi = np.arctan2(p[:, 0], p[:, 2] - centre_z)
    radius = np.hypot(p[:, 0], p[:, 2] - centre_z)
    # The cut is ragged, so the collar follows its upper and outer envelope per sector,
    # smoothed by a short cosine series (the head is symmetric, so no sines).
    sectors = 16
    k = np.floor((phi + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    centres = -np.pi + (np.arange(sectors) + 0.5) * 2 * np.pi / sectors
    filled = np.array([np.any(k == i) for i in range(sectors)])
    top = np.array([p[k == i, 1].max() if f else 0.0 for i, f in enumerate(filled)])
    out = np.array([radius[k == i].max() if f else 0.0 for i, f in enumerate(filled)])
    grid = np.linspace(-np.pi, np.pi, _AROUND, endpoint=False)

    def smooth(values: np.ndarray) -> np.ndarray:
        basis = np.cos(np.arange(4)[None, :] * np.abs(centres[filled])[:, None])
        coef = np.linalg.lstsq(basis, values[filled], rcond=None)[0]
        return np.cos(np.arange(4)[None, :] * np.abs(grid)[:, None]) @ coef

    return grid, smooth(top), smooth(out), centre_z


def _layer(grid, top_y, top_r, centre_z: float, code: int, spread: float = 0.0):
    """A kimono layer hanging from its top edge and spreading over the shoulders."""
    s = np.linspace(0.0, 1.0, _ROWS)[:, None]
    drop = 0.02 * s + 0.2 * s**2
    y = top_y[None, :] - drop
    # Shoulders: the layer spreads much more to the sides than to the front and back.
    rx = top_r[None, :] + (0.16 + spread) * s**1.5
    rz = top_r[None, :] + (0.03 + spread) * s
    verts = np.stack([rx * np.sin(grid), y, centre_z + rz * np.cos(grid)], axis=-1)
    verts = verts.reshape(-1, 3)
    n = _AROUND
    i, j = np.meshgrid(np.arange(_ROWS - 1), np.arange(n), indexing="ij")
    a, b = i * n + j, i * n + (j + 1) % n
    c, d = a + n, b + n
    # Going round with φ = atan2(x, z) and down the rows, (a, c, b) winds counter-clockwise
    # seen from outside.
    faces = np.concatenate([np.stack([a, c, b], -1), np.stack([b, c, d], -1)]).reshape(-1, 3)
    depth = np.broadcast_to(drop, (_ROWS, n)).reshape(-1)
    attrs = np.zeros((len(verts), len(ATTRIBUTES)))
    attrs[:, code] = 1.0
    attrs[:, 3] = depth
    return verts, faces, attrs


def _topknot(vertices: np.ndarray):
    """A tapered tube lying forward along the top of the skull."""
    # The skull's midline profile near the top, as a parabola through the vertices there.
    near = (np.abs(vertices[:, 0]) < 0.02) & (vertices[:, 1] > 0.09)
    fit = np.polyfit(vertices[near, 2].astype(np.float64), vertices[near, 1], 2)
    z_knots = np.linspace(-0.055, 0.03, 20)
    top = np.polyval(fit, z_knots)
    t = np.linspace(0.0, 1.0, len(z_knots))
    radius = 0.0075 * (1 - 0.55 * t) + 0.002 * np.sin(np.pi * t)
    lift = radius * 0.8 + 0.004 * np.sin(np.pi * t)
    centre = np.stack([np.zeros_like(t), top + lift, z_knots], axis=1)
    k = 14
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    # Rings in the (x, y) plane: the tube runs along z.
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    verts = (
        centre[:, None, :]
        + radius[:, None, None] * np.stack([ring[:, 0], ring[:, 1], np.zeros(k)], axis=1)[None]
    )
    verts = verts.reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(t) - 1), np.arange(k), indexing="ij")
    a, b = i * k + j, i * k + (j + 1) % k
    c, d = a + k, b + k
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)]).reshape(-1, 3)
    # Caps, so that the tube's ends are closed when seen end-on.
    cap_ids = [len(verts), len(verts) + 1]
    verts = np.concatenate([verts, centre[[0, -1]]])
    back = [(cap_ids[0], (j + 1) % k, j) for j in range(k)]
    front_ring = (len(t) - 1) * k
    front = [(cap_ids[1], front_ring + j, front_ring + (j + 1) % k) for j in range(k)]
    faces = np.concatenate([faces, np.array(back), np.array(front)])
    attrs = np.zeros((len(verts), len(ATTRIBUTES)))
    attrs[:, 2] = 1.0
    return verts, faces, attrs


def costume(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and attributes (:data:`ATTRIBUTES`) of the kimono layers and topknot.

    The inner layer (juban) closes round the neck just above the cut; the outer kimono sits a
    little wider, and its collar opens in a V at the front so that the inner collar shows.
    """
    grid, y, r, centre_z = _neck_cut(vertices)
    inner_top = y + 0.01
    # The crossed collars: a V, straight-sided, its point on the chest below the chin.
    v_cut = 0.05 * np.clip(1.0 - np.abs(grid) / 0.85, 0.0, 1.0) ** 1.2
    pieces = [
        _layer(grid, inner_top, r + 0.005, centre_z, 1),
        # The outer layer spreads a little more, so the two never meet lower down.
        _layer(grid, inner_top + 0.004 - v_cut, r + 0.011, centre_z, 0, spread=0.012),
        _topknot(vertices),
    ]
    verts, faces, attrs, offset = [], [], [], 0
    for v, f, a in pieces:
        verts.append(v)
        faces.append(f + offset)
        attrs.append(a)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(attrs)
