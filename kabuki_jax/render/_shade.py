"""Lambert shading of a rasterised mesh with per-vertex colours or a UV texture."""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
from jaxtyping import Float, Int, UInt8

from ._camera import Camera
from ._checks import as_faces, as_float_array, as_rgb01, as_vertices, colors_to_unit
from ._labels import draw_labels
from ._raster import Fragments, fragments, screen_triangles
from ._visibility import default_tolerance

__all__ = ["render", "vertex_normals"]

_DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
# Labelled points often sit in creases (eye corners, lip corners) overhung by skin a few
# millimetres nearer; labels only need to vanish behind the far side of the head, so their depth
# tolerance is 3x the default one of visible_vertices.
_LABEL_TOL_FACTOR = 3.0


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere through points (algebraic fit: |p|² = 2 c·p + k): its centre and
    radius. Used for eyeballs, whole (MakeHuman) or front halves (ICT, whose bounding-box
    centre lies 8 mm in front of the sphere's)."""
    a = np.c_[2.0 * points, np.ones(len(points))]
    sol, *_ = np.linalg.lstsq(a, np.sum(points * points, axis=1), rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def vertex_normals(
    vertices: Float[np.ndarray, "v 3"], faces: Int[np.ndarray, "f 3"]
) -> Float[np.ndarray, "v 3"]:
    """Unit vertex normals: the area-weighted sum of the adjacent face normals.

    The unnormalised cross product of two edges is twice the face area times its normal, so
    summing it weights faces by area. Vertices used by no face get a zero normal.
    """
    verts = as_vertices(vertices)
    tris = as_faces(faces, verts.shape[0])
    corner = verts[tris]
    face_n = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
    normals = np.zeros_like(verts)
    for k in range(3):
        np.add.at(normals, tris[:, k], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def render(
    vertices: Float[np.ndarray, "v 3"],
    faces: Int[np.ndarray, "f 3"],
    camera: Camera,
    *,
    vertex_colors=None,
    uvs: Float[np.ndarray, "v 2"] | None = None,
    texture: UInt8[np.ndarray, "th tw 3"] | None = None,
    light_dir=None,
    ambient: float = 0.3,
    background=(1.0, 1.0, 1.0),
    backface_culling: bool = True,
    smooth: bool = True,
    labels: Mapping[str, object] | None = None,
    label_color=(0.85, 0.05, 0.05),
    hide_occluded_labels: bool = True,
    supersample: int = 1,
) -> UInt8[np.ndarray, "h w 3"]:
    """Render a triangle mesh to an RGB image with Lambert shading.

    Colour is ``albedo * (ambient + (1 - ambient) * max(0, n · l))`` with ``n`` the unit
    surface normal and ``l`` the unit direction towards a directional light. With
    ``smooth=True`` the Lambert term is evaluated at the vertices (area-weighted vertex normals)
    and interpolated across each face (Gouraud); with ``smooth=False`` it is constant per face.
    Albedo is interpolated (vertex colours) or looked up (texture) per pixel.

    Parameters
    ----------
    vertices, faces
        The mesh: (V, 3) model-space positions, (F, 3) counter-clockwise vertex indices.
    camera
        The :class:`Camera`; sets the image size.
    vertex_colors
        (V, 3) RGB per vertex, floats in [0, 1] or uint8, interpolated across faces.
    uvs, texture
        (V, 2) texture coordinates in [0, 1] (OpenGL convention: v = 0 is the bottom row of
        the texture) and the (H, W, 3) uint8 RGB texture, sampled bilinearly. Give both or
        neither; not together with ``vertex_colors``. Without either the mesh is light grey.
    light_dir
        (3,) model-space direction towards a directional light; default: from the camera.
    ambient
        Share of the light that reaches every pixel regardless of orientation, in [0, 1].
    background
        RGB of empty pixels, floats in [0, 1] or uint8.
    backface_culling
        Skip faces seen from behind; when off they are lit as if facing the camera.
    smooth
        Interpolate vertex normals (smooth shading) rather than use face normals (flat).
    labels
        Name → model-space (3,) point, drawn as a dot with its name on top of the render.
    label_color
        RGB of the labels.
    hide_occluded_labels
        Leave out labels whose point is hidden behind the surface by more than 3% of the
        mesh's bounding-box diagonal.
    supersample
        Render ``supersample`` times larger in each direction and box-filter down
        (anti-aliasing).

    Returns
    -------
    (h, w, 3) uint8 RGB image.
    """
    verts = as_vertices(vertices)
    tris = as_faces(faces, verts.shape[0])
    if not isinstance(camera, Camera):
        raise ValueError(f"`camera` should be a Camera, got {type(camera).__name__}")
    if not (isinstance(supersample, int | np.integer) and supersample >= 1):
        raise ValueError(f"`supersample` should be an integer >= 1, got {supersample!r}")
    if not (isinstance(ambient, int | float | np.floating) and 0.0 <= ambient <= 1.0):
        raise ValueError(f"`ambient` should be a number in [0, 1], got {ambient!r}")
    bg = as_rgb01("background", background)
    if light_dir is None:
        light = -camera.forward
    else:
        light = as_float_array("light_dir", light_dir, (3,))
        if np.linalg.norm(light) == 0:
            raise ValueError("`light_dir` should be a non-zero vector")
        light = light / np.linalg.norm(light)
    source = _albedo_source(verts.shape[0], vertex_colors, uvs, texture)

    hi_cam = camera if supersample == 1 else camera.resized(int(supersample))
    frags = fragments(verts, tris, hi_cam, backface_culling)
    # A face seen from behind (drawn only without culling) is lit from its visible side.
    front = screen_triangles(verts, tris, hi_cam).front
    lit = lambda cos: ambient + (1.0 - ambient) * np.clip(cos, 0.0, None)
    if smooth:
        # Lambert at the vertices, interpolated across faces (Gouraud shading).
        cos_v = vertex_normals(verts, tris) @ light
        per_corner = np.where(front[:, None], lit(cos_v)[tris], lit(-cos_v)[tris])
        intensity = _interpolate(per_corner[:, :, None], frags)[:, 0]
    else:
        corner = verts[tris]
        face_n = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
        length = np.linalg.norm(face_n, axis=1)
        cos_f = np.divide(face_n @ light, length, out=np.zeros(len(tris)), where=length > 0)
        intensity = lit(np.where(front, cos_f, -cos_f))[frags.face]

    shape = (hi_cam.height, hi_cam.width)
    color = _albedo(source, tris, frags, shape) * intensity[:, None]
    image = np.empty((shape[0] * shape[1], 3), dtype=np.float32)
    image[...] = bg
    image[frags.flat] = color
    image = image.reshape(*shape, 3)
    if supersample > 1:
        s = int(supersample)
        image = image.reshape(camera.height, s, camera.width, s, 3).mean(axis=(1, 3))
    out = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    if labels:
        depth = None
        if hide_occluded_labels:
            depth = np.full(shape[0] * shape[1], np.inf)
            depth[frags.flat] = frags.depth
            depth = depth.reshape(shape)
        out = draw_labels(
            out,
            labels,
            camera,
            color=label_color,
            depth=depth,
            depth_camera=hi_cam,
            tol=_LABEL_TOL_FACTOR * default_tolerance(verts),
        )
    return out


def _interpolate(per_corner: np.ndarray, frags: Fragments) -> np.ndarray:
    """Interpolate per-face corner values (F, 3, k) at the fragments: (n, k)."""
    face, bary = frags.face, frags.bary
    out = bary[:, 0:1] * per_corner[face, 0]
    out += bary[:, 1:2] * per_corner[face, 1]
    out += bary[:, 2:3] * per_corner[face, 2]
    return out


def _albedo_source(n_vertices: int, vertex_colors, uvs, texture):
    """Checked colour inputs as ``("grey", rgb)``, ``("vertex", colors)`` or
    ``("texture", uvs, texture)``."""
    if vertex_colors is not None and (uvs is not None or texture is not None):
        raise ValueError("pass either `vertex_colors` or `uvs` with `texture`, not both")
    if (uvs is None) != (texture is None):
        missing = "texture" if texture is None else "uvs"
        raise ValueError(f"`uvs` and `texture` go together; `{missing}` is missing")
    if vertex_colors is not None:
        vc = np.asarray(vertex_colors)
        if vc.shape != (n_vertices, 3):
            raise ValueError(f"`vertex_colors` should have shape ({n_vertices}, 3), got {vc.shape}")
        return ("vertex", colors_to_unit("vertex_colors", vc))
    if texture is not None:
        uv = as_float_array("uvs", uvs, (n_vertices, 2))
        tex = np.asarray(texture)
        if tex.ndim != 3 or tex.shape[2] != 3 or 0 in tex.shape:
            raise ValueError(f"`texture` should have shape (H, W, 3), got {tex.shape}")
        if tex.dtype != np.uint8:
            raise ValueError(f"`texture` should have dtype uint8, got {tex.dtype}")
        if max(tex.shape[:2]) >= 32767:
            raise ValueError(f"`texture` is too large for bilinear lookup: {tex.shape[:2]}")
        return ("texture", uv, np.ascontiguousarray(tex))
    return ("grey", np.asarray(_DEFAULT_ALBEDO))


def _albedo(source, tris: np.ndarray, frags: Fragments, shape: tuple[int, int]) -> np.ndarray:
    """(n, 3) albedo in [0, 1] at the fragments of an image of ``shape`` (h, w)."""
    if source[0] == "grey":
        return np.broadcast_to(source[1], (frags.face.size, 3))
    if source[0] == "vertex":
        return _interpolate(source[1][tris], frags)
    _, uv, tex = source
    st = _interpolate(uv[tris], frags)
    th, tw = tex.shape[:2]
    # Texel (i, j) covers u in [j, j+1)/W and v in [H-1-i, H-i)/H (v up); OpenCV samples at
    # texel centres, hence the half-texel shift.
    map_x = np.full(shape[0] * shape[1], -1.0, dtype=np.float32)
    map_y = np.full(shape[0] * shape[1], -1.0, dtype=np.float32)
    map_x[frags.flat] = st[:, 0] * tw - 0.5
    map_y[frags.flat] = (1.0 - st[:, 1]) * th - 0.5
    # One remap over the whole image keeps every map dimension within OpenCV's limits.
    sampled = cv2.remap(
        tex,
        map_x.reshape(shape),
        map_y.reshape(shape),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return sampled.reshape(-1, 3)[frags.flat].astype(np.float32) / np.float32(255.0)
