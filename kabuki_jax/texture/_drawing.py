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

import cv2
import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float, Float32, Int, UInt8

from ..camera import Pose
from ..render import Camera, camera_from_pose, points_visible, vertex_normals
from ..render._raster import _scan, screen_triangles
from ..render._shade import fit_sphere
from ._texels import (
    area_factor,
    check_faces,
    check_image,
    check_size,
    check_uvs,
    check_vertices,
    downscale,
    on_image,
    remap,
    texel_layout,
)

__all__ = [
    "DrawingTexture",
    "FaceRegion",
    "bake_drawing_texture",
    "drawing_sources",
    "face_skin_tone",
]

#: The default colour of skin no drawing shows (a pale, warm tone).
SKIN_COLOR: tuple[int, int, int] = (238, 226, 214)

Fill = Literal["mirror", "skin"]
Eyes = Literal["drawing", "painted"]

#: Painted eyes: sclera, iris and pupil colours (RGB) and the iris and pupil half-angles
#: (radians, seen from the eyeball's centre: a 12 mm iris and a 4 mm pupil on a 24 mm ball).
SCLERA, IRIS, PUPIL = (236, 232, 222), (74, 52, 38), (16, 12, 10)
IRIS_ANGLE, PUPIL_ANGLE = 0.52, 0.17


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
    image_factor
        The drawing was averaged over ``image_factor × image_factor`` pixel blocks before it
        was sampled (1: sampled as given); see :func:`bake_drawing_texture`.
    """

    texture: UInt8[np.ndarray, "size size 3"]
    visible: Bool[np.ndarray, " V"]
    weight: Float32[np.ndarray, "size size"]
    mirror_weight: Float32[np.ndarray, "size size"]
    coverage: Bool[np.ndarray, "size size"]
    filled: Bool[np.ndarray, "size size"]
    mirrored: Bool[np.ndarray, "size size"]
    image_factor: int = 1


class FaceRegion(eqx.Module):
    """Where in the drawing the face is, so that nothing else is baked into its skin (issue 9 §3).

    Texels of the face triangles (``faces``) whose drawing pixel falls outside the face region
    count as not seen: they take their mirror image's colour when that falls inside, else a skin
    tone sampled inside the face (:func:`face_skin_tone`), never the paper around the head.

    The region is the drawn ``outline`` polygon (filled, then eroded by ``margin`` drawing
    pixels so that a bilinear sample on its edge does not reach the outline's ink or the
    paper) when one is given, with a feathered edge; outside it only dark pixels (see
    ``hair_ratio``) that are not the background colour count. Without one it is the fitted
    head's own silhouette in the drawing (its z-buffer coverage) less the pixels close to the
    background colour: the
    median of a ring of pixels just around the head's silhouette, when a quarter of that ring
    or more is one colour (a paper or a printed ground), and that colour is not close to the
    face's own tone. (Hair and the other triangles outside ``faces`` sample every pixel the
    z-buffer gives them: a print's grey hair strands are too close to a grey ground to tell
    apart.)

    Attributes
    ----------
    outline
        (k, 2) drawing pixels of the face contour (jaw, cheeks, forehead, in order), e.g.
        ``FeaturePoints.outline``; empty or None: the head's silhouette.
    margin
        Erosion of the outline polygon, in drawing pixels.
    background_tol
        RGB distance (0–255) within which a pixel is the background colour; None: no
        background test.
    hair_ratio
        Outside the outline, pixels darker than this share of the face tone's luminance (the
        hair where the head's face part reaches above the drawn hairline, and ink) still
        count as seen, so that the hairline follows the drawing rather than the mesh's
        triangles; None: nothing outside the outline counts. With a ``feather`` their edge
        (and the background's, where they meet it) is a smooth contour between the pixels,
        not the pixels' steps, so that a drawn hairline stays smooth where the surface
        stretches the drawing.
    feather
        Width, in drawing pixels, of the hand-over from the drawing to the fill at the
        region's edge: the drawing's weight on face triangles is multiplied by the smoothstep
        of the distance to the edge over ``feather``, so that the drawn side and its mirrored
        fill meet without a seam (the line down the far side of the nose of a three-quarter
        print, where the far cheek leaves the drawn profile); 0: a cut. Only with an
        ``outline`` (a background test's edge runs round every ink line too).
    faces
        (F,) bool: the triangles the outline applies to; default: those with a corner in the
        bundled head's ``face_part`` region (hairline to jaw), all triangles for another mesh.
    body
        (F,) bool: triangles the drawing never textures; they take the skin tone. Default:
        those with every corner in the bundled head's ``neck`` region (the neck and, on the
        ICT head, the shoulders), none for another mesh. Below the face a print shows the
        costume and its ground: on the ICT head's shoulders the Sharaku print baked its grey
        ground and inscription (looked at).
    """

    outline: Float[np.ndarray, "k 2"] | None = None
    margin: float = 4.0
    background_tol: float | None = 28.0
    hair_ratio: float | None = 0.45
    feather: float = 6.0
    faces: Bool[np.ndarray, " F"] | None = None
    body: Bool[np.ndarray, " F"] | None = None


def _check_region(region: FaceRegion, tris: np.ndarray, n_vertices: int):
    """The region's outline as a (k, 2) float array (or None), its (F,) triangle mask and its
    (F,) body triangles."""
    if not isinstance(region, FaceRegion):
        raise ValueError(f"`face_region` should be a FaceRegion or None, got {type(region)}")
    outline = None
    if region.outline is not None:
        outline = np.asarray(region.outline, dtype=np.float64)
        if outline.size == 0:
            outline = None
        elif outline.ndim != 2 or outline.shape[1] != 2 or len(outline) < 3:
            raise ValueError(
                f"`face_region.outline` should be (k, 2) pixels with k >= 3, got shape "
                f"{outline.shape}"
            )
        elif not np.all(np.isfinite(outline)):
            raise ValueError("`face_region.outline` should be finite")
    if not (_is_number(region.feather) and region.feather >= 0):
        raise ValueError(f"`face_region.feather` should be a number >= 0, got {region.feather!r}")
    if not (_is_number(region.margin) and region.margin >= 0):
        raise ValueError(f"`face_region.margin` should be a number >= 0, got {region.margin!r}")
    tol = region.background_tol
    if tol is not None and not (_is_number(tol) and tol > 0):
        raise ValueError(f"`face_region.background_tol` should be a number > 0, got {tol!r}")
    ratio = region.hair_ratio
    if ratio is not None and not (_is_number(ratio) and 0 <= ratio <= 1):
        raise ValueError(f"`face_region.hair_ratio` should be a number in [0, 1], got {ratio!r}")
    masks = []
    for name, which, default, corners in (
        ("faces", 1, True, np.any),
        ("body", 3, False, np.all),
    ):
        value = getattr(region, name)
        if value is not None:
            on = np.asarray(value)
            if on.shape != (len(tris),) or on.dtype != bool:
                raise ValueError(
                    f"`face_region.{name}` should be ({len(tris)},) bool, got shape {on.shape} "
                    f"and dtype {on.dtype}"
                )
        else:
            part = _bundled(which, n_vertices)
            on = np.full(len(tris), default) if part is None else corners(part[tris], axis=1)
        masks.append(on)
    return outline, *masks


def _background_colour(img: np.ndarray, covered: np.ndarray, tol: float) -> np.ndarray | None:
    """The colour around the head: in a ring of pixels just outside its silhouette in the
    drawing (as wide as 1/16 of the silhouette's larger side), its most common colour
    (refined by a median), or None when under a quarter of the ring is within ``tol`` of it
    (no one background colour there)."""
    ys, xs = np.nonzero(covered)
    if ys.size == 0:
        return None
    r = max(2, round(max(np.ptp(ys), np.ptp(xs)) / 16))
    # The pixels within r of the silhouette: a distance transform costs less than dilating
    # by a large disc.
    near = cv2.distanceTransform((~covered).astype(np.uint8), cv2.DIST_L2, 3) <= r
    ring = np.flatnonzero(near & ~covered)
    ring = img.reshape(-1, 3)[ring[:: max(1, ring.size // 20000)]].astype(np.float32)
    if len(ring) < 50:
        return None
    # The most common colour (16-level bins), refined by the median of the pixels near it.
    bins = (ring // 16).astype(np.int64) @ np.array([256, 16, 1])
    top = np.bincount(bins).argmax()
    colour = np.median(ring[bins == top], axis=0)
    close = np.linalg.norm(ring - colour, axis=1) < tol
    if close.mean() < 0.25:
        return None
    return np.median(ring[close], axis=0).astype(np.float64)


def face_skin_tone(
    image: UInt8[np.ndarray, "H W 3"], mask: Bool[np.ndarray, "H W"], *, min_pixels: int = 50
) -> np.ndarray | None:
    """A robust skin tone of a drawing: the per-channel median of its pixels in ``mask``
    (lines, brows and lips are a minority of a face, so the median is the skin), or None when
    the mask has fewer than ``min_pixels`` pixels."""
    index = np.flatnonzero(mask)
    if index.size < min_pixels:
        return None
    # A median of 20,000 evenly spread pixels is as good, and a large face costs no more.
    index = index[:: max(1, index.size // 20000)]
    pixels = image.reshape(-1, 3)[index].astype(np.float32)
    return np.median(pixels, axis=0).astype(np.float64)


# σ (drawing pixels after averaging) of the blur whose ½ contour is the edge of the dark areas
# that count as hair outside a drawn outline (FaceRegion.hair_ratio).
_HAIR_EDGE = 0.7


def _region_masks(region, outline, img, face_ids, face_on, factor):
    """Per pixel (flat) of the drawing averaged by ``factor`` (:func:`_averaged`): where face
    triangles may sample; the skin tone (or None); and with a feather, (h, w, 2) the feathered
    weight inside the outline and the hair level (hair where at least ½), or None; from a
    :class:`FaceRegion`. Worked out
    in the head's bounding box (with room for the background ring): nothing outside it is on
    the mesh anyway."""
    h, w = img.shape[:2]
    keep = np.zeros((h, w), dtype=bool)
    ys, xs = np.nonzero(face_ids >= 0)
    if ys.size == 0:
        return keep.ravel(), None, None
    pad = max(2, round(max(np.ptp(ys), np.ptp(xs)) / 16)) + 4
    y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + pad + 1)
    img, face_ids = img[y0:y1, x0:x1], face_ids[y0:y1, x0:x1]
    covered = face_ids >= 0
    on_face = covered.copy()
    on_face[covered] = face_on[face_ids[covered]]
    inside = np.ones(covered.shape, dtype=bool)
    if outline is not None:
        poly = np.zeros(covered.shape, dtype=np.uint8)
        pts = np.rint(((outline + 0.5) / factor - 0.5 - [x0, y0]) * 16).astype(np.int32)
        cv2.fillPoly(poly, [pts], 1, lineType=cv2.LINE_8, shift=4)
        r = int(np.ceil(float(region.margin) / factor))
        if r > 0:
            poly = cv2.erode(poly, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        inside = poly.astype(bool)
    not_bg = np.ones(covered.shape, dtype=bool)
    # The tone from the face pixels inside the region, a little in from its edges.
    core = cv2.erode((on_face & inside).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    tone = face_skin_tone(img, core)
    tol = region.background_tol
    bg = _background_colour(img, covered, tol) if tol is not None else None
    if bg is not None and (tone is None or np.linalg.norm(tone - bg) > 2 * tol):
        diff = img.astype(np.float32) - bg.astype(np.float32)
        background = (np.einsum("ijc,ijc->ij", diff, diff) < tol * tol).astype(np.uint8)
        # One pixel more, for the bilinear samples on its edge.
        not_bg = ~cv2.dilate(background, np.ones((3, 3), np.uint8)).astype(bool)
        tone = face_skin_tone(img, core & not_bg) if tone is not None else None
    width = float(region.feather) / factor
    fade = level = None
    if width > 0 and outline is not None:
        dist = cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, 3)
        t = np.clip(dist / width, 0.0, 1.0)
        fade = t * t * (3.0 - 2.0 * t)
    if outline is not None and region.hair_ratio is not None and tone is not None:
        luma = np.array([0.299, 0.587, 0.114])
        dark = img.astype(np.float32) @ luma.astype(np.float32)
        dark = (dark < region.hair_ratio * float(tone @ luma)).astype(np.uint8)
        # Only the core of a dark area, and not the background's edge: not the paper or the
        # ground its bilinear samples blend in at the edge.
        core, ground_free = (cv2.erode(m, np.ones((3, 3), np.uint8)) for m in (dark, not_bg))
        if fade is None:
            hair = core.astype(bool) & not_bg
        else:
            # A hair level, as a smooth image: the bake takes a point for hair where its
            # bilinear sample is at least ½, so that the hairline is that level's contour
            # between the pixels. A 0-or-1 weight per pixel, stretched over the far side of a
            # three-quarter print's head, drew a saw-toothed sideburn there (looked at). The
            # weight itself stays 0 or 1: a soft one blends the black hair with the fill into
            # the print's grey. (Doubled, the blurred core's ½ contour is the core's edge; the
            # ground's, not doubled, keeps the hair half a pixel inside its eroded edge.)
            blur = functools.partial(cv2.GaussianBlur, ksize=(0, 0), sigmaX=_HAIR_EDGE)
            level = np.clip(2.0 * blur(core.astype(np.float32)), 0.0, 1.0)
            level *= blur(ground_free.astype(np.float32))
            hair = level >= 0.5
        inside |= hair
    # Inside a drawn outline everything is face (its ink lines' grey edges too); without one,
    # the silhouette less the background.
    keep[y0:y1, x0:x1] = inside if outline is not None else inside & not_bg
    weight = None
    if fade is not None:
        # Per pixel: the feathered weight inside the outline, and the hair level.
        weight = np.zeros((h, w, 2), dtype=np.float32)
        weight[y0:y1, x0:x1, 0] = fade
        if level is not None:
            weight[y0:y1, x0:x1, 1] = level
    return keep.ravel(), tone, weight


def drawing_sources(
    vertices: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    pose: Pose,
    image: UInt8[np.ndarray, "H W 3"],
    seen: Bool[np.ndarray, " V"],
    *,
    mirror: Int[np.ndarray, " V"] | None = None,
    face_region: FaceRegion | None = None,
    side: int = 256,
) -> Float[np.ndarray, "V 2"]:
    """Where in the drawing each vertex takes its colour: the bake's rules at the vertices.

    For a texture by projection per vertex (the drawing itself as the image, a vertex's UV its
    drawing pixel: ``kabuki-jax edit``'s live 3D view, paper fig. 6), which costs no bake. A
    vertex takes its own pixel (``pose``, :func:`kabuki_jax.camera.project`) when the drawing
    shows it (``seen``) and, if it is on a face triangle of ``face_region``, that pixel is in
    the face region; else its mirror image's pixel when that one qualifies; else, on a face
    triangle, and always on a body triangle (the neck), a pixel of the drawing's skin tone
    (the one of the face region whose colour is closest to :func:`face_skin_tone`'s), never
    the paper or the costume. Other vertices (hair, ears) keep their own pixel, as the bake
    samples every pixel for them. The region is worked out as :func:`bake_drawing_texture`
    does, in the drawing averaged down to about ``side`` pixels on its longer side.
    ``mirror`` defaults to the bundled head's; ``face_region=None`` (no region) leaves the
    hidden vertices' mirror fill only.
    """
    verts = check_vertices(vertices)
    tris = check_faces(faces, len(verts))
    img = check_image(image, "image")
    n = len(verts)
    seen = np.asarray(seen)
    if seen.shape != (n,) or seen.dtype != bool:
        raise ValueError(f"`seen` should be ({n},) bool, got shape {seen.shape}, {seen.dtype}")
    if not (isinstance(side, int) and not isinstance(side, bool) and side >= 16):
        raise ValueError(f"`side` should be an int >= 16 (pixels), got {side!r}")
    mirror_map = _check_mirror(mirror, n)
    camera = camera_from_pose(pose, (img.shape[1], img.shape[0]))
    own = camera.project(verts)[0]
    ok = seen.copy()
    skin_at = None
    face_v, body_v = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    if face_region is not None:
        outline, face_on, body = _check_region(face_region, tris, n)
        factor = max(1, -(-max(img.shape[:2]) // side))
        small, cam = _averaged(img, camera, factor)
        face_ids = _depth_buffer(screen_triangles(verts, tris, cam), cam)[1]
        keep, tone, _ = _region_masks(face_region, outline, small, face_ids, face_on, factor)
        face_v[tris[face_on].ravel()] = True
        body_v[tris[body].ravel()] = True
        face_v &= ~body_v
        h, w = small.shape[:2]
        q = np.rint(cam.project(verts)[0]).astype(np.int64)
        inside = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
        flat = np.clip(q[:, 1], 0, h - 1) * w + np.clip(q[:, 0], 0, w - 1)
        ok &= ~body_v & (~face_v | (inside & keep[flat]))
        covered = (face_ids >= 0).ravel()
        skin_px = np.flatnonzero(keep & covered)
        if tone is not None and skin_px.size:
            # The face pixel whose colour is the skin tone (in the averaged drawing, so its
            # neighbourhood is that colour too), back in the drawing's own pixels.
            colours = small.reshape(-1, 3)[skin_px].astype(np.float64)
            best = skin_px[np.argmin(np.linalg.norm(colours - tone, axis=1))]
            skin_at = (np.array([best % w, best // w], dtype=np.float64) + 0.5) * factor - 0.5
    src = own.copy()
    lost = ~ok
    take = lost & ok[mirror_map] & ~body_v
    src[take] = own[mirror_map[take]]
    lost &= ~take
    if skin_at is not None:
        src[lost & (face_v | body_v)] = skin_at
    return src


@functools.cache
def _bundled_arrays(n_vertices: int) -> tuple[np.ndarray, ...] | None:
    """The mirror map, face part, eye vertices and neck region of the bundled head with
    ``n_vertices`` vertices (heads are loaded in order until one matches), or None."""
    from ..face import HEADS, load_head

    for name in HEADS:
        head = load_head(name)
        if len(head.vertices) == n_vertices:
            eyes = np.asarray(head.parts["eyes"])
            return head.mirror, head.regions["face_part"], eyes, head.regions["neck"]
    return None


def _bundled(which: int, n_vertices: int) -> np.ndarray | None:
    """Array ``which`` of :func:`_bundled_arrays`, or None when no bundled head has
    ``n_vertices`` vertices."""
    arrays = _bundled_arrays(n_vertices)
    return None if arrays is None else arrays[which]


def head_default(value, name: str, which: int, n_vertices: int, what: str) -> np.ndarray:
    """``value`` or, when None, the array of the bundled head with ``n_vertices`` vertices."""
    if value is not None:
        return np.asarray(value)
    array = _bundled(which, n_vertices)
    if array is None:
        from ..face import HEADS, load_head

        counts = " or ".join(str(n) for n in sorted(len(load_head(h).vertices) for h in HEADS))
        raise ValueError(
            f"`{name}` is needed: the mesh has {n_vertices} vertices, not a bundled head's "
            f"({counts}), so no head's {what} applies"
        )
    return array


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


def _front_faces(pix: np.ndarray, depth: np.ndarray, faces: np.ndarray, kind: str) -> np.ndarray:
    """(F,) bool: triangles whose projected corners (vertex pixels and depths from
    ``camera.project``) run counter-clockwise (seen from outside).

    Image y points down, so a front face has a negative signed pixel area — the renderer's own
    test; perspective triangles reaching behind the camera count as not front-facing.
    """
    tri = pix[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    front = np.nan_to_num(area2, nan=0.0) < 0
    if kind == "perspective":
        front &= np.all(depth[faces] > 0, axis=1)
    return front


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
    skin_color=None,
    occlusion_tol: float | None = None,
    min_cos: float = 0.3,
    cos_ramp: float = 0.2,
    dilate: int = 4,
    face_region: FaceRegion | None = None,
    eyes: Eyes = "drawing",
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

    A drawing far larger than the texture can use (a high-resolution scan baked into a small
    texture) is first averaged over whole ``k × k`` pixel blocks (OpenCV's INTER_AREA), with
    ``k`` chosen from the head's projected footprint so that about 4 drawing pixels per texel
    remain over half of the texture (see ``DrawingTexture.image_factor``); point-sampling the
    full scan would alias, and cost time and memory in the scan's size.

    The texture layout of ``faces``, ``uvs`` at ``size`` is computed once and kept for the
    next bake of the same head (a few layouts, keyed by the arrays' contents).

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
        None: with a ``face_region``, the face's own tone sampled inside it
        (:func:`face_skin_tone`, falling back to :data:`SKIN_COLOR`); else :data:`SKIN_COLOR`.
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
    eyes
        ``"drawing"``: the eyeballs are baked like the rest; ``"painted"``: they get a white
        sclera with a dark iris and pupil disc around each eyeball's forward axis (the head's
        +z through the ball's centre), as a drawing
        seen through the lids shows an eyeball only as streaks of lid ink. The eyeballs are
        the bundled head's ``eyes`` part (for a mesh with its vertices; nothing is painted on
        another mesh).
    face_region
        A :class:`FaceRegion`: the face's drawn outline and background test, which keep the
        paper around the head out of its skin (issue 9 §3). None: every pixel the z-buffer
        covers counts.

    Returns
    -------
    DrawingTexture
        The texture and its masks; row 0 of the texture is ``v = 1``.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or dtype, non-finite values, a ``pose`` that is not a
        single concrete Pose, an unknown ``fill``, a bad ``mirror``, ``skin_color``, ``size``,
        ``occlusion_tol``, ``min_cos``, ``cos_ramp``, ``dilate`` or ``face_region``.
    """
    verts = check_vertices(vertices)
    n = len(verts)
    tris = check_faces(faces, n)
    uv = check_uvs(uvs, n)
    img = check_image(image, "image")
    size = check_size(size)
    if eyes not in ("drawing", "painted"):
        raise ValueError(f"`eyes` should be 'drawing' or 'painted', got {eyes!r}")
    if fill not in ("mirror", "skin"):
        raise ValueError(f"`fill` should be 'mirror' or 'skin', got {fill!r}")
    skin = None if skin_color is None else _as_rgb(skin_color, "skin_color")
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
    region = None
    if face_region is not None:
        outline, face_on, body = _check_region(face_region, tris, n)

    layout = texel_layout(tris, uv, size)
    camera = camera_from_pose(pose, (img.shape[1], img.shape[0]))
    pixels, corner_depth = camera.project(verts)
    factor = area_factor(pixels[tris], uv[tris], size)
    if factor > 1:
        img, camera = _averaged(img, camera, factor)
        pixels, corner_depth = camera.project(verts)
    screen = screen_triangles(verts, tris, camera)
    depth, face_ids = _depth_buffer(screen, camera)
    if face_region is not None:
        keep_face, tone, fade = _region_masks(face_region, outline, img, face_ids, face_on, factor)
        if fade is not None:  # near the hair's edge its bilinear level decides, not a pixel
            keep_face = keep_face | (fade[..., 1].ravel() > 0)
        region = (face_on, keep_face, fade, body)
        if skin is None and tone is not None:
            skin = tone
    if skin is None:
        skin = np.asarray(SKIN_COLOR, dtype=np.float64)
    view = _DrawingView(verts, tris, camera, img, depth, occlusion_tol, min_cos, cos_ramp, region)
    front = _front_faces(pixels, corner_depth, tris, camera.kind)
    # The mirror image of a triangle is wound the other way round; swapping two corners makes
    # its front-facing test read as the original's.
    mirror_front = None
    if mirror_map is not None:
        mirror_tris = mirror_map[tris][:, [0, 2, 1]]
        mirror_front = _front_faces(pixels, corner_depth, mirror_tris, camera.kind)

    surface_data = view.surface_data(verts, tris)
    direct = _Pass(layout.coefficients(surface_data, tris), front)
    mirrored = None
    if mirror_map is not None:
        mirrored = _Pass(layout.coefficients(surface_data, mirror_map[tris]), mirror_front)
    # Texture planes (one contiguous row per channel), written a chunk of texels at a time.
    texels = size * size
    tex = np.empty((3, texels), dtype=np.float32)
    for plane, background in zip(tex, skin, strict=True):
        plane[...] = background
    weight = np.zeros(texels, dtype=np.float32)
    mirror_weight = np.zeros(texels, dtype=np.float32)
    seen = np.zeros(texels, dtype=bool)
    mostly_mirror = np.zeros(texels, dtype=bool)
    skin_col = skin[:, None]
    for f0, f1 in layout.chunks:
        lo, hi = layout.start[f0], layout.start[f1]
        face, flat = layout.face[lo:hi], layout.flat[lo:hi]
        w, shown, drawn = view.sample(layout, direct, lo, direct.facing[face])
        # colour = w·drawing + (1 − w)·fill, fill = m·mirror + (1 − m)·skin (only where w < 1)
        fill = np.repeat(skin_col, hi - lo, axis=1)
        if mirrored is not None:
            m_w, m_shown, m_drawn = view.sample(
                layout, mirrored, lo, mirrored.facing[face] & (w < 1.0)
            )
            m = m_w[m_shown]
            fill[:, m_shown] = m * m_drawn + (1.0 - m) * skin_col
            mirror_weight[flat] = m_w
            mostly_mirror[flat] = m_w >= 0.5
        d = w[shown]
        fill[:, shown] = d * drawn + (1.0 - d) * fill[:, shown]
        for plane, value in zip(tex, fill, strict=True):
            plane[flat] = value
        weight[flat] = w
        seen[flat] = w >= 0.5
    if eyes == "painted":
        _paint_eyes(tex, weight, seen, layout.surface, verts, tris)
    layout.bleed(dilate).apply(tex)
    # Rounded to the nearest level (ties to even, as np.rint) and saturated, in one pass; the
    # colours are never negative, so the absolute value changes nothing.
    out = cv2.convertScaleAbs(cv2.merge([plane.reshape(size, size) for plane in tex]))
    seen = seen.reshape(size, size)
    filled = layout.mask & ~seen
    return DrawingTexture(
        texture=out,
        visible=_visible_vertices(verts, tris, screen, depth, camera, float(occlusion_tol)),
        weight=weight.reshape(size, size),
        mirror_weight=mirror_weight.reshape(size, size),
        coverage=seen,
        filled=filled,
        mirrored=filled & mostly_mirror.reshape(size, size),
        image_factor=factor,
    )


def _paint_eyes(tex, weight, seen, surface, verts, tris) -> None:
    """Sclera, iris and pupil on the eyeball texels (see ``eyes`` of bake_drawing_texture), in
    place; the painted texels count as not sampled from the drawing."""
    part = _bundled(2, len(verts))
    if part is None or not part.any():
        return
    on = part[tris].all(axis=1)[surface.face]
    if not on.any():
        return
    flat, corners = surface.flat[on], tris[surface.face[on]]
    point = np.einsum("nk,nkc->nc", surface.bary[on], verts[corners])
    colour = np.empty((len(flat), 3))
    # One eyeball per side of the mirror plane.
    ids = np.flatnonzero(part)
    for side in (verts[ids, 0] >= 0, verts[ids, 0] < 0):
        ball = verts[ids[side]]
        if len(ball) < 4:
            continue
        centre = fit_sphere(ball)[0]
        # Looking ahead: the head's forward axis (+z of its model frame) through the ball's
        # centre. (The ball's mesh is too coarse for its cornea's apex to give a better one.)
        axis = np.array([0.0, 0.0, 1.0])
        mine = (point[:, 0] >= 0) == (centre[0] >= 0)
        d = point[mine] - centre
        cosine = d @ axis / np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        angle = np.arccos(np.clip(cosine, -1.0, 1.0))
        iris = _angle_weight(-angle, -IRIS_ANGLE - 0.04, 0.08)[:, None]
        pupil = _angle_weight(-angle, -PUPIL_ANGLE - 0.03, 0.06)[:, None]
        eye = (1 - iris) * np.array(SCLERA) + iris * (
            (1 - pupil) * np.array(IRIS) + pupil * np.array(PUPIL)
        )
        colour[mine] = eye
    for plane, value in zip(tex, colour.T, strict=True):
        plane[flat] = value
    weight[flat] = 0.0
    seen[flat] = False


class _Pass(eqx.Module):
    """One way of looking up texels in the drawing: the surface (points and normals) as
    per-triangle texel-affine coefficients, and which triangles face the camera."""

    coefficients: Float[np.ndarray, "3 6 F"]
    facing: Bool[np.ndarray, " F"]


def _depth_buffer(
    screen, camera: Camera
) -> tuple[Float[np.ndarray, "h w"], Int[np.ndarray, "h w"]]:
    """The z-buffer of the front faces (``inf`` where the mesh is not drawn), and the triangle
    drawn at each pixel (-1: none).

    The renderer's scanline pass alone (:func:`kabuki_jax.render.rasterize` without the
    per-pixel barycentrics, which the baker does not need, and which cost as much again): its
    depth key is the depth itself for an orthographic camera and −1/depth for a pinhole.
    """
    width, height = camera.size
    key = np.full(width * height, np.inf)
    face = np.full(width * height, -1, dtype=np.int64)
    ids = np.flatnonzero(screen.drawable & screen.front)
    if ids.size:
        _scan(screen, ids, camera, key, face)
    if camera.kind == "perspective":
        with np.errstate(divide="ignore"):
            key = np.where(face >= 0, -1.0 / key, np.inf)
    return key.reshape(height, width), face.reshape(height, width)


def _visible_vertices(verts, tris, screen, depth, camera, tol) -> Bool[np.ndarray, " V"]:
    """:func:`kabuki_jax.render.visible_vertices` on the z-buffer at hand: vertices of a
    drawable front face that the z-buffer does not hide."""
    has_front = np.zeros(len(verts), dtype=bool)
    has_front[tris[screen.drawable & screen.front].ravel()] = True
    return has_front & points_visible(verts, depth, camera, tol=tol)


def _averaged(image: np.ndarray, camera: Camera, factor: int) -> tuple[np.ndarray, Camera]:
    """``image`` averaged over ``factor``² blocks (:func:`downscale`) and ``camera`` for it
    (:func:`_shrunk`); both unchanged for ``factor`` 1."""
    if factor == 1:
        return image, camera
    small = downscale(image, factor)
    return small, _shrunk(camera, factor, small.shape)


def _shrunk(camera: Camera, factor: int, shape: tuple[int, ...]) -> Camera:
    """``camera`` for its image averaged over ``factor``² blocks (:func:`downscale`): a
    position ``p`` moves to ``(p + ½)/factor − ½``; depths stay."""
    cx, cy = camera.principal
    return Camera(
        camera.rotation,
        camera.translation,
        kind=camera.kind,  # type: ignore[arg-type]
        scale=camera.scale / factor,
        size=(shape[1], shape[0]),
        principal=((cx + 0.5) / factor - 0.5, (cy + 0.5) / factor - 0.5),
    )


class _DrawingView:
    """The drawing as the baker sees it, with the mesh in the drawing's camera frame.

    Per vertex it keeps the pixel position and depth (orthographic: both are affine in the
    model point, so they interpolate exactly) or the camera-frame point (pinhole), and the
    smooth normal in camera axes; per pixel the colours and the mesh mask, as one float32
    image, so that one bilinear lookup gives both, and the z-buffer.
    """

    def __init__(self, verts, tris, camera, img, depth, tol, min_cos, cos_ramp, region=None):
        self.camera = camera
        # (face triangles, the pixels they may sample, their weight there or None) or None
        self.region = region
        h, w = img.shape[:2]
        self.source = np.empty((h, w, 4), dtype=np.float32)
        self.source[..., :3] = img
        self.source[..., 3] = np.isfinite(depth)
        self.depth = np.ascontiguousarray(depth, dtype=np.float64).ravel()
        self.tol, self.min_cos, self.cos_ramp = float(tol), float(min_cos), float(cos_ramp)

    def surface_data(self, verts, tris) -> Float[np.ndarray, "V 6"]:
        """Per vertex: pixel position and depth (orthographic: both affine in the model point,
        so they interpolate exactly) or the camera-frame point (pinhole); then the smooth
        normal in camera axes."""
        camera = self.camera
        cam = camera.to_camera(verts)
        if camera.kind == "ortho":
            cam[:, :2] = camera.scale * cam[:, :2] + np.asarray(camera.principal)
        normals = vertex_normals(verts, tris) @ camera.rotation.T
        return np.concatenate([cam, normals], axis=1)

    def sample(
        self, layout, look: _Pass, lo: int | np.integer, select: Bool[np.ndarray, " n"]
    ) -> tuple[Float[np.ndarray, " n"], Int[np.ndarray, " k"], Float[np.ndarray, "3 k"]]:
        """For the texels ``lo + i`` (triangle order) with ``select[i]``: the drawing's weight
        (0 where it does not see the point, and for the others), which texels (``i``) have a
        weight above 0, and the drawing's colour at those."""
        weight = np.zeros(select.size)
        pos = np.flatnonzero(select)
        camera = self.camera
        width, height = camera.size
        point = layout.evaluate(look.coefficients[:, :3], lo, pos)
        z = point[2]
        if camera.kind == "ortho":
            x, y = point[0], point[1]
            cx, cy = x, y
        else:
            ahead = z > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                x = np.where(ahead, camera.scale * point[0] / z + camera.principal[0], np.nan)
                y = np.where(ahead, camera.scale * point[1] / z + camera.principal[1], np.nan)
            cx, cy = np.nan_to_num(x, nan=-1.0), np.nan_to_num(y, nan=-1.0)
        # The occlusion test of render.points_visible: the z-buffer at the nearest pixel is no
        # more than `tol` nearer than the point. On the image, rint(x) >= 0 already, but
        # rint(w − ½) may round up to w.
        col = np.rint(cx).astype(np.intp)
        row = np.rint(cy).astype(np.intp)
        seen = on_image(x, y, (height, width)) & (col < width) & (row < height) & (z > 0)
        np.clip(col, 0, width - 1, out=col)
        np.clip(row, 0, height - 1, out=row)
        row *= width
        row += col
        seen &= self.depth[row] >= z - self.tol
        if self.region is not None:
            face_on, keep_face, fade, body = self.region
            tri = layout.face[lo:][pos]
            on = face_on[tri]
            seen &= (keep_face[row] | ~on) & ~body[tri]
        seen = np.flatnonzero(seen)
        # The view angle, only where the drawing shows the point at all.
        normal = layout.evaluate(look.coefficients[:, 3:], lo, pos[seen])
        length = np.sqrt(normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2])
        if camera.kind == "ortho":
            dot = -normal[2]
        else:
            # The direction to the camera is −p/|p| in its own frame.
            p = point[:, seen]
            distance = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
            dot = -(normal[0] * p[0] + normal[1] * p[1] + normal[2] * p[2])
            dot /= np.maximum(distance, 1e-300)
        cosine = np.divide(dot, length, out=np.zeros_like(dot), where=length > 0)
        angle = _angle_weight(cosine, self.min_cos, self.cos_ramp)
        if self.region is not None and fade is not None:
            # (h, w, 2): the feathered weight and the hair level, on face triangles; bilinear,
            # as the colour: a nearest-pixel weight steps where the surface stretches the
            # drawing's pixels.
            face = np.flatnonzero(on[seen])
            f = remap(fade, x[seen[face]], y[seen[face]])
            angle[face] *= np.maximum(f[:, 0], f[:, 1] >= 0.5)
        weighted = np.flatnonzero(angle > 0)
        shown = seen[weighted]
        sampled = remap(self.source, x[shown], y[shown])
        # Near the silhouette a bilinear lookup mixes in the paper around the head; a point
        # only counts as seen when all four pixels it blends show the mesh.
        on_mesh = np.flatnonzero(sampled[:, 3] > 1.0 - 1e-6)
        keep = pos[shown[on_mesh]]
        weight[keep] = angle[weighted[on_mesh]]
        return weight, keep, sampled[on_mesh, :3].T.astype(np.float64)
