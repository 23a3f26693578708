"""The texture bakers as they were before they were vectorised (main at be2cdbf), frozen.

An independent, slow reference for tests/test_texture.py and benchmarks/bench_texture.py: the
fast bakers must reproduce these textures to within one intensity level away from triangle
edges. Argument checks are left out (the inputs here are always valid); the maths, the order of
operations and the float64 arithmetic are the original's.
"""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np

from kabuki_jax.render import (
    Camera,
    camera_from_pose,
    points_visible,
    rasterize,
    vertex_normals,
    visible_vertices,
)

_MAX_REMAP = 32767


class Texels:
    """texel → triangle and barycentrics of a UV layout (the original ``TexelSurface``)."""

    def __init__(self, faces, uvs, size):
        flat_uv = np.concatenate([uvs, np.zeros((len(uvs), 1))], axis=1)
        camera = Camera(
            np.diag([1.0, -1.0, -1.0]),
            (0.0, 0.0, 1.0),
            kind="ortho",
            scale=float(size),
            size=(size, size),
            principal=(-0.5, size - 0.5),
        )
        raster = rasterize(flat_uv, faces, camera, backface_culling=False)
        self.size = size
        self.flat = np.flatnonzero(raster.tri_id.ravel() >= 0)
        self.face = raster.tri_id.ravel()[self.flat]
        self.bary = raster.bary.reshape(-1, 3)[self.flat].astype(np.float64)

    @property
    def mask(self):
        out = np.zeros(self.size * self.size, dtype=bool)
        out[self.flat] = True
        return out.reshape(self.size, self.size)

    def interpolate(self, per_vertex, faces, index=slice(None)):
        corners = per_vertex[faces[self.face[index]]]
        bary = self.bary[index]
        weights = bary.reshape(bary.shape + (1,) * (corners.ndim - 2))
        return np.sum(weights * corners, axis=1)

    def scatter(self, values, fill):
        out = np.empty((self.size * self.size, *values.shape[1:]), dtype=values.dtype)
        out[...] = fill
        out[self.flat] = values
        return out.reshape((self.size, self.size, *values.shape[1:]))


def sample_image(image, pixels):
    h, w = image.shape[:2]
    n = len(pixels)
    inside = np.all(np.isfinite(pixels), axis=1)
    inside &= (pixels[:, 0] >= -0.5) & (pixels[:, 0] <= w - 0.5)
    inside &= (pixels[:, 1] >= -0.5) & (pixels[:, 1] <= h - 0.5)
    px = np.where(inside[:, None], pixels, 0.0).astype(np.float32)
    channels = image.shape[2:]
    out = np.zeros((n, *channels), dtype=np.float64)
    source = np.asarray(image, dtype=np.float32)
    cols = 4096
    chunk = cols * (_MAX_REMAP - 1)
    for lo in range(0, n, chunk):
        part = px[lo : lo + chunk]
        rows = -(-len(part) // cols)
        maps = np.zeros((rows * cols, 2), dtype=np.float32)
        maps[: len(part)] = part
        maps = maps.reshape(rows, cols, 2)
        sampled = cv2.remap(
            source,
            np.ascontiguousarray(maps[..., 0]),
            np.ascontiguousarray(maps[..., 1]),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[lo : lo + len(part)] = sampled.reshape(-1, *channels)[: len(part)]
    return out, inside


def dilate_texture(texture, known, steps):
    img = np.array(texture, dtype=np.float32)
    have = known.astype(np.float32)
    ones = np.ones((3, 3), dtype=np.float32)
    for _ in range(int(steps)):
        total = cv2.filter2D(img * have[..., None], -1, ones, borderType=cv2.BORDER_CONSTANT)
        count = cv2.filter2D(have, -1, ones, borderType=cv2.BORDER_CONSTANT)
        new = (have == 0) & (count > 0.5)
        if not new.any():
            break
        img[new] = total[new] / count[new, None]
        have[new] = 1.0
    return img, have > 0


def _front_faces(vertices, faces, camera):
    pix, depth = camera.project(vertices)
    tri = pix[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    front = np.nan_to_num(area2, nan=0.0) < 0
    if camera.kind == "perspective":
        front &= np.all(depth[faces] > 0, axis=1)
    return front


def _view_cosine(points, normals, camera):
    if camera.kind == "perspective":
        to_camera = camera.eye - points
        to_camera /= np.maximum(np.linalg.norm(to_camera, axis=1, keepdims=True), 1e-300)
    else:
        to_camera = np.broadcast_to(-camera.forward, points.shape)
    length = np.linalg.norm(normals, axis=1)
    dot = np.sum(normals * to_camera, axis=1)
    return np.divide(dot, length, out=np.zeros_like(dot), where=length > 0)


def _angle_weight(cosine, min_cos, cos_ramp):
    if cos_ramp == 0:
        return (cosine >= min_cos).astype(np.float64)
    t = np.clip((cosine - min_cos) / cos_ramp, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bake_drawing_texture(
    vertices, faces, uvs, pose, image, *, size=1024, mirror=None, fill="mirror",
    skin_color=(238, 226, 214), occlusion_tol=None, min_cos=0.3, cos_ramp=0.2, dilate=4,
):  # fmt: skip
    """The original bake; returns a dict of the fields of ``DrawingTexture``."""
    verts = np.asarray(vertices, np.float64)
    tris = np.asarray(faces, np.int64)
    img = np.ascontiguousarray(image)
    skin = np.asarray(skin_color, np.float64)
    if occlusion_tol is None:
        occlusion_tol = 0.01 * float(np.linalg.norm(np.ptp(verts, axis=0)))
    camera = camera_from_pose(pose, (img.shape[1], img.shape[0]))
    raster = rasterize(verts, tris, camera, backface_culling=True)
    front = _front_faces(verts, tris, camera)
    normals = vertex_normals(verts, tris)
    mesh_mask = raster.mask.astype(np.uint8)  # 0/1: sample_image takes uint8 images

    def drawing_sample(points, point_normals, facing):
        seen = facing & points_visible(points, raster.depth, camera, tol=float(occlusion_tol))
        pixels = camera.project(points)[0]
        colour, on_image = sample_image(img, pixels)
        on_mesh = sample_image(mesh_mask, pixels)[0] > 1.0 - 1e-6
        seen &= on_image & on_mesh
        cosine = _view_cosine(points, point_normals, camera)
        return colour, np.where(seen, _angle_weight(cosine, min_cos, cos_ramp), 0.0)

    texels = Texels(tris, np.asarray(uvs, np.float64), size)
    colour, weight = drawing_sample(
        texels.interpolate(verts, tris), texels.interpolate(normals, tris), front[texels.face]
    )
    fill_colour = np.broadcast_to(skin, colour.shape).copy()
    mirror_weight = np.zeros_like(weight)
    if fill == "mirror":
        mirror_map = np.asarray(mirror, np.int64)
        partial = np.flatnonzero(weight < 1.0)
        mirror_tris = mirror_map[tris][:, [0, 2, 1]]
        mirror_front = _front_faces(verts, mirror_tris, camera)
        corners = mirror_map[tris]
        m_colour, m_weight = drawing_sample(
            texels.interpolate(verts, corners, partial),
            texels.interpolate(normals, corners, partial),
            mirror_front[texels.face[partial]],
        )
        fill_colour[partial] = m_weight[:, None] * m_colour + (1.0 - m_weight[:, None]) * skin
        mirror_weight[partial] = m_weight
    colour = weight[:, None] * colour + (1.0 - weight[:, None]) * fill_colour
    tex = texels.scatter(colour.astype(np.float32), skin.astype(np.float32))
    tex, _ = dilate_texture(tex, texels.mask, dilate)
    direct = weight >= 0.5
    return {
        "texture": np.clip(np.rint(tex), 0, 255).astype(np.uint8),
        "visible": visible_vertices(verts, tris, camera, tol=float(occlusion_tol), raster=raster),
        "weight": texels.scatter(weight.astype(np.float32), np.float32(0.0)),
        "mirror_weight": texels.scatter(mirror_weight.astype(np.float32), np.float32(0.0)),
        "coverage": texels.scatter(direct, False),
        "filled": texels.scatter(~direct, False),
        "mirrored": texels.scatter(~direct & (mirror_weight >= 0.5), False),
    }


def bake_kumadori(
    vertices, faces, uvs, kumadori, makeup_image, *, base, white_transparent=True,
    threshold=0.1, opaque=0.5, paper_color=(255, 255, 255), size=1024, dilate=4,
):  # fmt: skip
    """The original compositing of a Kumadori make-up over a (size, size, 3) uint8 ``base``."""
    verts = np.asarray(vertices, np.float64)
    tris = np.asarray(faces, np.int64)
    out = np.asarray(base).astype(np.float32)
    paper = np.asarray(paper_color, np.float64)
    texels = Texels(tris, np.asarray(uvs, np.float64), size)
    inside = texels.interpolate(np.asarray(kumadori.region, np.float64), tris)
    painted = np.flatnonzero(inside > 0)
    dtype = kumadori.targets.dtype
    points = texels.interpolate(verts, tris, painted)
    pixels = np.asarray(kumadori(jnp.asarray(points, dtype)), np.float64)
    colour, on_image = sample_image(np.ascontiguousarray(makeup_image), pixels)
    if white_transparent:
        scale = np.maximum(paper, 1.0)
        strength = np.clip(np.max((paper - colour) / scale, axis=1), 0.0, 1.0)
        cover = np.minimum(strength / opaque, 1.0)
        ink = paper - (paper - colour) / np.maximum(cover, 1e-6)[:, None]
        ink = np.clip(ink, 0.0, 255.0)
        alpha = np.clip((strength - threshold) / (opaque - threshold), 0.0, 1.0)
    else:
        ink, alpha = colour, np.ones(len(colour))
    alpha = alpha * np.clip(inside[painted], 0.0, 1.0) * on_image
    flat = out.reshape(-1, 3)
    index = texels.flat[painted]
    flat[index] = (1.0 - alpha[:, None]) * flat[index] + alpha[:, None] * ink
    covered = texels.mask
    bled, grown = dilate_texture(out, covered, dilate)
    band = grown & ~covered
    out[band] = bled[band]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
