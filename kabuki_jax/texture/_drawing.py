"""The drawing as a texture: projective texture mapping of the fitted head (paper §4).

Every texel of the head's UV layout is a point on the surface; projected with the drawing's
pose it lands on a pixel of the drawing, whose colour it takes if the drawing actually shows
that point. Points the drawing does not show (the far side of a profile, under the chin) take
the colour of their mirror image when that is shown — Kabuki make-up and faces are close to
symmetric — or else a plain skin colour.

A point the drawing sees only at a grazing angle is not trusted either: there the drawing
holds the outline ink of the silhouette (the nose ridge of a profile, the sides of the head in
a front view), smeared over a whole strip of surface. The drawing's weight at a texel ramps
smoothly from 0 to 1 as the cosine between the surface normal and the direction to the camera
rises from ``min_cos`` to ``min_cos + cos_ramp``; the rest of the colour is the fill.
"""

from __future__ import annotations

import functools
from typing import Literal

import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float, Float32, Int, UInt8

from ..camera import Pose
from ..render import (
    camera_from_pose,
    points_visible,
    rasterize,
    vertex_normals,
    visible_vertices,
)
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
    weight
        (size, size) float32 in [0, 1]: the share of each texel's colour sampled directly from
        the drawing (0 where the drawing does not show the point, or sees it at a grazing
        angle; 0 outside the UV layout).
    mirror_weight
        (size, size) float32 in [0, 1]: the share of the fill taken from the mirror image (the
        rest of the fill is skin colour).
    coverage
        (size, size) bool: texels of the mesh mostly sampled directly (``weight >= 1/2``).
    filled
        (size, size) bool: the other texels of the mesh, mostly coloured by the fill (their
        mirror image's colour, or skin).
    mirrored
        (size, size) bool: the part of ``filled`` mostly taken from the mirror image
        (``mirror_weight >= 1/2``).
    """

    texture: UInt8[np.ndarray, "size size 3"]
    visible: Bool[np.ndarray, " V"]
    weight: Float32[np.ndarray, "size size"]
    mirror_weight: Float32[np.ndarray, "size size"]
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


def _is_number(value) -> bool:
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and bool(np.isfinite(value))
    )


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


def _view_cosine(points: np.ndarray, normals: np.ndarray, camera) -> np.ndarray:
    """(n,) cosine between each point's surface normal and the direction to the camera.

    ``normals`` need not be unit length (barycentric blends of unit vertex normals are
    shorter); a zero normal gives a cosine of 0, i.e. a grazing view.
    """
    if camera.kind == "perspective":
        to_camera = camera.eye - points
        to_camera /= np.maximum(np.linalg.norm(to_camera, axis=1, keepdims=True), 1e-300)
    else:
        to_camera = np.broadcast_to(-camera.forward, points.shape)
    length = np.linalg.norm(normals, axis=1)
    dot = np.sum(normals * to_camera, axis=1)
    return np.divide(dot, length, out=np.zeros_like(dot), where=length > 0)


def _angle_weight(cosine: np.ndarray, min_cos: float, cos_ramp: float) -> np.ndarray:
    """Smoothstep from 0 at ``min_cos`` to 1 at ``min_cos + cos_ramp`` (a step if the ramp is 0).

    A smooth ramp, rather than a cut, leaves no visible seam where the drawing hands over to
    the fill; smoothstep has zero slope at both ends, so neither side shows a crease either.
    """
    if cos_ramp == 0:
        return (cosine >= min_cos).astype(np.float64)
    t = np.clip((cosine - min_cos) / cos_ramp, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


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
    min_cos: float = 0.3,
    cos_ramp: float = 0.2,
    dilate: int = 4,
) -> DrawingTexture:
    """Bake a drawing onto the mesh's UV layout by projective texture mapping (paper §4).

    Each texel is mapped to its 3-D surface point (UV rasterisation: triangle and barycentric
    coordinates), the point is projected with ``pose`` and the drawing is sampled there
    bilinearly. A texel is *seen* when its point falls on the image, its triangle faces the
    camera, and the drawing's z-buffer (the mesh rasterised in the drawing's own camera, see
    :func:`kabuki_jax.render.camera_from_pose`) is no more than ``occlusion_tol`` nearer.

    A seen texel's drawing sample is weighted by how squarely the drawing sees the surface:
    with ``c`` the cosine between the smooth surface normal (vertex normals interpolated
    barycentrically) and the direction to the camera, the weight is the smoothstep from 0 at
    ``c = min_cos`` to 1 at ``c = min_cos + cos_ramp``. Surface seen edge-on shows only the
    outline ink of the silhouette, which would otherwise streak over it. The remaining weight
    goes to the fill: the mirror image's sample, weighted the same way by its own view angle,
    over skin colour.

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
    min_cos
        Cosine of the view angle at and below which the drawing does not count as showing a
        point (0.3: about 73° from head-on), in [0, 1).
    cos_ramp
        Width, in cosine, of the blend from the fill to the drawing above ``min_cos``; 0 makes
        the cut hard. ``min_cos + cos_ramp`` must not exceed 1.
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
        ``occlusion_tol``, ``min_cos``, ``cos_ramp`` or ``dilate``.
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
    if not (_is_number(min_cos) and 0 <= min_cos < 1):
        raise ValueError(f"`min_cos` should be a number in [0, 1), got {min_cos!r}")
    if not (_is_number(cos_ramp) and cos_ramp >= 0 and min_cos + cos_ramp <= 1):
        raise ValueError(
            f"`cos_ramp` should be a number >= 0 with min_cos + cos_ramp <= 1, got {cos_ramp!r} "
            f"(min_cos {min_cos!r})"
        )
    min_cos, cos_ramp = float(min_cos), float(cos_ramp)
    mirror_map = _check_mirror(mirror, n) if fill == "mirror" else None

    camera = camera_from_pose(pose, (img.shape[1], img.shape[0]))
    raster = rasterize(verts, tris, camera, backface_culling=True)
    front = _front_faces(verts, tris, camera)

    normals = vertex_normals(verts, tris)
    mesh_mask = raster.mask.astype(np.float32)

    def drawing_sample(points: np.ndarray, point_normals: np.ndarray, facing: np.ndarray):
        """The drawing's colour at surface points and its weight there (0 where not seen)."""
        seen = facing & points_visible(points, raster.depth, camera, tol=float(occlusion_tol))
        pixels = camera.project(points)[0]
        colour, on_image = sample_image(img, pixels)
        # Near the silhouette a bilinear lookup mixes in the paper around the head; a texel
        # only counts as seen when all four pixels it blends show the mesh.
        on_mesh = sample_image(mesh_mask, pixels)[0] > 1.0 - 1e-6
        seen &= on_image & on_mesh
        cosine = _view_cosine(points, point_normals, camera)
        return colour, np.where(seen, _angle_weight(cosine, min_cos, cos_ramp), 0.0)

    texels = texel_surface(tris, uv, size)
    colour, weight = drawing_sample(
        texels.interpolate(verts, tris), texels.interpolate(normals, tris), front[texels.face]
    )
    fill_colour = np.broadcast_to(skin, colour.shape).copy()
    mirror_weight = np.zeros_like(weight)
    if mirror_map is not None:
        partial = np.flatnonzero(weight < 1.0)
        # The mirror image of a triangle is wound the other way round; swapping two corners
        # makes its front-facing test read as the original's.
        mirror_tris = mirror_map[tris][:, [0, 2, 1]]
        mirror_front = _front_faces(verts, mirror_tris, camera)
        sub = texels.subset(partial)
        corners = mirror_map[tris]
        m_colour, m_weight = drawing_sample(
            sub.interpolate(verts, corners), sub.interpolate(normals, corners),
            mirror_front[sub.face],
        )  # fmt: skip
        fill_colour[partial] = m_weight[:, None] * m_colour + (1.0 - m_weight[:, None]) * skin
        mirror_weight[partial] = m_weight
    colour = weight[:, None] * colour + (1.0 - weight[:, None]) * fill_colour

    tex = texels.scatter(colour.astype(np.float32), skin.astype(np.float32))
    covered = texels.mask
    tex, _ = dilate_texture(tex, covered, dilate)
    out = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    direct = weight >= 0.5
    return DrawingTexture(
        texture=out,
        visible=visible_vertices(verts, tris, camera, tol=float(occlusion_tol), raster=raster),
        weight=texels.scatter(weight.astype(np.float32), np.float32(0.0)),
        mirror_weight=texels.scatter(mirror_weight.astype(np.float32), np.float32(0.0)),
        coverage=texels.scatter(direct, False),
        filled=texels.scatter(~direct, False),
        mirrored=texels.scatter(~direct & (mirror_weight >= 0.5), False),
    )
