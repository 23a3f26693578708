"""One texture from several drawings of one face, weighted by how squarely each sees it.

Each view is baked on its own by :func:`~kabuki_jax.texture.bake_drawing_texture` (its pose,
occlusion test, face region and mirror fill), then the views are blended texel by texel
(issue 9 §5; the paper's projective texture mapping, §4, done once per drawing). A texel's
weight in view ``v`` is

.. math::  a_v = w_v \\, \\max(\\cos θ_v, 0) + δ\\, (m_v + ε)

where ``w_v`` is the share of the view's own drawing in its bake (0 where the view does not
show the point: off the image, back-facing, occluded, outside the face region; the
smoothstep of the view angle otherwise), ``θ_v`` the angle between the smooth surface normal
and the direction to the view's camera, and ``m_v`` the share of the view's fill that came
from the mirror image. The small ``δ`` term only decides between the views' fills where no
view shows the point itself, preferring a mirrored sample over the plain skin colour; where
some view shows the point the drawings dominate by ``1/δ``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import equinox as eqx
import numpy as np
from jaxtyping import Float, Float32, Int, UInt8

from ..camera import Pose
from ..render import camera_from_pose, vertex_normals
from ._drawing import DrawingTexture
from ._texels import check_faces, check_uvs, check_vertices, texel_layout, texel_surface

__all__ = ["BlendedTexture", "blend_view_textures", "view_cosines"]

#: Weight of the fills against the drawings (see the module docstring).
FILL_WEIGHT = 1e-3
_EPS = 1e-3


class BlendedTexture(eqx.Module):
    """Several views' bakes blended into one texture (:func:`blend_view_textures`).

    Attributes
    ----------
    texture : (size, size, 3) uint8 RGB, row 0 at ``v = 1``.
    weights : (V, size, size) float32: each view's share of every texel (sums to 1 on the
        UV layout, 0 outside it).
    coverage : (size, size) bool: texels some view samples directly (its ``coverage``).
    views : the per-view bakes.
    """

    texture: UInt8[np.ndarray, "size size 3"]
    weights: Float32[np.ndarray, "V size size"]
    coverage: np.ndarray
    views: tuple[DrawingTexture, ...]


def view_cosines(
    vertices: Float[np.ndarray, "N 3"],
    faces: Int[np.ndarray, "F 3"],
    uvs: Float[np.ndarray, "N 2"],
    pose: Pose,
    image_size: tuple[int, int],
    size: int,
) -> Float32[np.ndarray, "size size"]:
    """Cosine between the smooth surface normal at every texel and the direction to the
    camera of ``pose`` (0 outside the UV layout; negative where the surface faces away)."""
    verts = check_vertices(vertices)
    tris = check_faces(faces, len(verts))
    uv = check_uvs(uvs, len(verts))
    surface = texel_surface(tris, uv, size)
    camera = camera_from_pose(pose, image_size)
    normal = surface.interpolate(vertex_normals(verts, tris) @ camera.rotation.T, tris)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    if camera.kind == "ortho":
        cosine = -normal[:, 2]
    else:  # the direction to the camera is −p/|p| in its own frame
        p = camera.to_camera(surface.interpolate(verts, tris))
        cosine = -np.einsum("nd,nd->n", normal, p) / np.maximum(np.linalg.norm(p, axis=1), 1e-300)
    return surface.scatter(cosine.astype(np.float32), 0.0)


def blend_view_textures(
    bakes: Sequence[DrawingTexture],
    cosines: Sequence[Float[np.ndarray, "size size"]],
    faces: Int[np.ndarray, "F 3"],
    uvs: Float[np.ndarray, "N 2"],
    *,
    dilate: int = 4,
) -> BlendedTexture:
    """Blend per-view bakes of one mesh by view angle (module docstring).

    Parameters
    ----------
    bakes : one :class:`DrawingTexture` per view, all of one size, of the mesh ``faces``,
        ``uvs``.
    cosines : per view, the (size, size) cosines of :func:`view_cosines`.
    faces, uvs : the mesh's triangles and texture coordinates (its UV layout).
    dilate : texels the blend bleeds past each UV island's edge (as the bakes do).

    Raises
    ------
    ValueError
        For no bakes, a different number of cosines, or textures of different sizes.
    """
    bakes = tuple(bakes)
    if not bakes:
        raise ValueError("`bakes` should hold at least one DrawingTexture")
    if len(cosines) != len(bakes):
        raise ValueError(f"`cosines` has {len(cosines)} entries; expected {len(bakes)}")
    shape = bakes[0].texture.shape
    for i, (b, c) in enumerate(zip(bakes, cosines, strict=True)):
        if b.texture.shape != shape or np.shape(c) != shape[:2]:
            raise ValueError(
                f"view {i}: texture {b.texture.shape} and cosines {np.shape(c)} should match "
                f"view 0's {shape}"
            )
    tris = check_faces(faces, len(uvs))
    layout = texel_layout(tris, check_uvs(uvs, len(uvs)), shape[0])
    on = layout.mask
    w = np.stack([b.weight for b in bakes]).astype(np.float64)
    cos = np.clip(np.stack([np.asarray(c, np.float64) for c in cosines]), 0.0, 1.0)
    fill = np.stack([b.mirror_weight for b in bakes]).astype(np.float64) + _EPS
    a = w * cos + FILL_WEIGHT * fill
    a = a / a.sum(axis=0, keepdims=True) * on[None]
    colours = np.stack([b.texture for b in bakes]).astype(np.float64)
    tex = np.einsum("vhw,vhwc->hwc", a, colours)
    # Outside the layout every bake holds the same background: keep view 0's, then bleed the
    # blend past the islands' edges as a bake does.
    tex = np.where(on[..., None], tex, colours[0]).astype(np.float32)
    planes = np.ascontiguousarray(np.moveaxis(tex.reshape(-1, 3), 1, 0))
    layout.bleed(dilate).apply(planes)
    out = cv2.convertScaleAbs(np.ascontiguousarray(planes.T).reshape(shape))
    coverage = np.logical_or.reduce([b.coverage for b in bakes])
    return BlendedTexture(out, a.astype(np.float32), coverage, bakes)
