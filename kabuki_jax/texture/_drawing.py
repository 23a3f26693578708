"""The drawing as a texture: projective texture mapping of the fitted head (paper §4).

Every texel of the head's UV layout is a point on the surface; projected with the drawing's
pose it lands on a pixel of the drawing, whose colour it takes if the drawing actually shows
that point. Points the drawing does not show (the far side of a profile, under the chin) take
the colour of their mirror image when that is shown — Kabuki make-up and faces are close to
symmetric — or else a plain skin colour.
"""

from __future__ import annotations

import functools
from typing import Literal

import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float, Int, UInt8

from ..camera import Pose
from ..render import camera_from_pose, points_visible, rasterize, visible_vertices
from ._texels import (
    check_faces,
    check_image,
    check_size,
    check_uvs,
    check_vertices,
    dilate_texture,
    sample_image,
    texel_surface,
)

__all__ = ["DrawingTexture", "bake_drawing_texture"]

#: The default colour of skin no drawing shows (a pale, warm tone).
SKIN_COLOR: tuple[int, int, int] = (238, 226, 214)

Fill = Literal["mirror", "skin"]


class DrawingTexture(eqx.Module):
    """A texture baked from one drawing (see :func:`bake_drawing_texture`).

    Attributes
    ----------
    texture
        (size, size, 3) uint8 RGB in the mesh's UV layout; row 0 is the top of the image,
        ``v = 1`` (the layout glTF and OBJ viewers expect).
    visible
        (V,) bool: vertices the drawing shows (in the image, on a front-facing triangle and not
        occluded).
    coverage
        (size, size) bool: texels whose surface point the drawing shows, sampled directly.
    filled
        (size, size) bool: texels of the mesh the drawing does not show, coloured by the fill
        (their mirror image's colour, or skin).
    mirrored
        (size, size) bool: the part of ``filled`` taken from the mirror image.
    """

    texture: UInt8[np.ndarray, "size size 3"]
    visible: Bool[np.ndarray, " V"]
    coverage: Bool[np.ndarray, "size size"]
    filled: Bool[np.ndarray, "size size"]
    mirrored: Bool[np.ndarray, "size size"]


@functools.cache
def _head_arrays() -> tuple[np.ndarray, np.ndarray]:
    from ..face import load_head

    head = load_head()
    return head.mirror, head.regions["face_part"]


def head_default(value, name: str, which: int, n_vertices: int, what: str) -> np.ndarray:
    """``value`` or, when None, the bundled head's array (only for a mesh with its vertices)."""
    if value is not None:
        return np.asarray(value)
    default = _head_arrays()[which]
    if len(default) != n_vertices:
        raise ValueError(
            f"`{name}` is needed: the mesh has {n_vertices} vertices, not the bundled head's "
            f"{len(default)}, so the head's {what} does not apply"
        )
    return default


def _check_mirror(mirror, n_vertices: int) -> np.ndarray:
    arr = head_default(mirror, "mirror", 0, n_vertices, "mirror map")
    if arr.shape != (n_vertices,) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"`mirror` should be ({n_vertices},) integer vertex indices, got shape {arr.shape} "
            f"and dtype {arr.dtype}"
        )
    if arr.min() < 0 or arr.max() >= n_vertices:
        raise ValueError(f"`mirror` should index the {n_vertices} vertices")
    return arr.astype(np.int64)


def _front_faces(vertices: np.ndarray, faces: np.ndarray, camera) -> np.ndarray:
    """(F,) bool: triangles whose projected corners run counter-clockwise (seen from outside).

    Image y points down, so a front face has a negative signed pixel area — the renderer's own
    test; perspective triangles reaching behind the camera count as not front-facing.
    """
    pix, depth = camera.project(vertices)
    tri = pix[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    front = np.nan_to_num(area2, nan=0.0) < 0
    if camera.kind == "perspective":
        front &= np.all(depth[faces] > 0, axis=1)
    return front


def _as_rgb(value, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (3,) or not np.all(np.isfinite(arr.astype(np.float64))):
        raise ValueError(f"`{name}` should be an RGB triple in [0, 255], got {value!r}")
    arr = arr.astype(np.float64)
    if arr.min() < 0 or arr.max() > 255:
        raise ValueError(f"`{name}` should be an RGB triple in [0, 255], got {value!r}")
    return arr


def bake_drawing_texture(
    vertices: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    uvs: Float[np.ndarray, "V 2"],
    pose: Pose,
    image: UInt8[np.ndarray, "H W 3"],
    *,
    size: int = 1024,
    mirror: Int[np.ndarray, " V"] | None = None,
    fill: Fill = "mirror",
    skin_color=SKIN_COLOR,
    occlusion_tol: float | None = None,
    dilate: int = 4,
) -> DrawingTexture:
    """Bake a drawing onto the mesh's UV layout by projective texture mapping (paper §4).

    Each texel is mapped to its 3-D surface point (UV rasterisation: triangle and barycentric
    coordinates), the point is projected with ``pose`` and the drawing is sampled there
    bilinearly. A texel is *seen* when its point falls on the image, its triangle faces the
    camera, and the drawing's z-buffer (the mesh rasterised in the drawing's own camera, see
    :func:`kabuki_jax.render.camera_from_pose`) is no more than ``occlusion_tol`` nearer.

    Parameters
    ----------
    vertices, faces, uvs
        The fitted mesh: (V, 3) positions in the pose's model frame, (F, 3) counter-clockwise
        triangles, (V, 2) texture coordinates (OpenGL convention, v up).
    pose
        The drawing's :class:`kabuki_jax.camera.Pose` (orthographic or pinhole).
    image
        (H, W, 3) uint8 RGB drawing.
    size
        Texture side in texels.
    mirror
        (V,) index of each vertex's mirror image; default: the bundled head's mirror map (valid
        for meshes with the head's vertices, e.g. deformed copies of it).
    fill
        What unseen texels get: ``"mirror"`` — the colour at the mirrored surface point (the
        barycentric combination of the mirrored corners) when the drawing shows that point,
        else ``skin_color``; ``"skin"`` — ``skin_color``.
    skin_color
        RGB (0–255) of skin the drawing does not show; also the background outside UV islands.
    occlusion_tol
        Depth tolerance of the occlusion test in model units; default 1% of the mesh's
        bounding-box diagonal (that of :func:`kabuki_jax.render.visible_vertices`).
    dilate
        Texels the result bleeds past each UV island's edge (seam bleeding).

    Returns
    -------
    DrawingTexture
        The texture and its masks; row 0 of the texture is ``v = 1``.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or dtype, non-finite values, a ``pose`` that is not a
        single concrete Pose, an unknown ``fill``, a bad ``mirror``, ``skin_color``, ``size``,
        ``occlusion_tol`` or ``dilate``.
    """
    verts = check_vertices(vertices)
    n = len(verts)
    tris = check_faces(faces, n)
    uv = check_uvs(uvs, n)
    img = check_image(image, "image")
    size = check_size(size)
    if fill not in ("mirror", "skin"):
        raise ValueError(f"`fill` should be 'mirror' or 'skin', got {fill!r}")
    skin = _as_rgb(skin_color, "skin_color")
    if not (isinstance(dilate, int | np.integer) and not isinstance(dilate, bool) and dilate >= 0):
        raise ValueError(f"`dilate` should be a non-negative integer, got {dilate!r}")
    if occlusion_tol is None:
        occlusion_tol = 0.01 * float(np.linalg.norm(np.ptp(verts, axis=0)))
    if not (isinstance(occlusion_tol, int | float | np.floating) and occlusion_tol >= 0):
        raise ValueError(f"`occlusion_tol` should be a number >= 0, got {occlusion_tol!r}")
    mirror_map = _check_mirror(mirror, n) if fill == "mirror" else None

    camera = camera_from_pose(pose, (img.shape[1], img.shape[0]))
    raster = rasterize(verts, tris, camera, backface_culling=True)
    front = _front_faces(verts, tris, camera)

    mesh_mask = raster.mask.astype(np.float32)

    def seen_colour(points: np.ndarray, facing: np.ndarray):
        seen = facing & points_visible(points, raster.depth, camera, tol=float(occlusion_tol))
        pixels = camera.project(points)[0]
        colour, on_image = sample_image(img, pixels)
        # Near the silhouette a bilinear lookup mixes in the paper around the head; a texel
        # only counts as seen when all four pixels it blends show the mesh.
        on_mesh = sample_image(mesh_mask, pixels)[0] > 1.0 - 1e-6
        return colour, seen & on_image & on_mesh

    texels = texel_surface(tris, uv, size)
    colour, seen = seen_colour(texels.interpolate(verts, tris), front[texels.face])
    from_mirror = np.zeros_like(seen)
    if mirror_map is not None:
        hidden = np.flatnonzero(~seen)
        # The mirror image of a triangle is wound the other way round; swapping two corners
        # makes its front-facing test read as the original's.
        mirror_tris = mirror_map[tris][:, [0, 2, 1]]
        mirror_front = _front_faces(verts, mirror_tris, camera)
        sub = texels.subset(hidden)
        m_colour, m_seen = seen_colour(
            sub.interpolate(verts, mirror_map[tris]), mirror_front[sub.face]
        )
        colour[hidden[m_seen]] = m_colour[m_seen]
        from_mirror[hidden[m_seen]] = True
    known = seen | from_mirror
    colour[~known] = skin

    tex = texels.scatter(colour.astype(np.float32), skin.astype(np.float32))
    covered = texels.mask
    tex, _ = dilate_texture(tex, covered, dilate)
    out = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    return DrawingTexture(
        texture=out,
        visible=visible_vertices(verts, tris, camera, tol=float(occlusion_tol), raster=raster),
        coverage=texels.scatter(seen, False),
        filled=texels.scatter(~seen, False),
        mirrored=texels.scatter(from_mirror, False),
    )
