"""The demo's Kabuki drawings: the 3D actor drawn in the manner of an ukiyo-e actor print.

The drawing is made from the true 3D face, so the feature points it comes with are exact:
each is the projection, under the drawing's known pose, of the actor's FDP vertex, kept only
where the drawing shows it. That makes the demo a complete test of the pipeline — fitting the
generic head to these points (Xu, Akama & Tanaka, §3) should recover the pose and a face
close to :func:`demo_face`.

How it is drawn: the face is rasterised with the drawing's camera (twice the output
resolution, for smooth edges); each covered pixel's surface point is unrolled onto a cylinder
about the head's vertical axis, ``(u, v) = (R·atan2(x, z), y)``, where a design sheet holds the
painted features and make-up (:mod:`._design`), so that what is painted on the face turns
with it and hides behind the nose like real make-up. Hair is a region of that cylinder
bounded by a hairline through the FDPs 11.1–11.3. Outlines come from the raster itself: the
silhouette, depth discontinuities (ears, nose, jaw over neck) and region boundaries.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from jaxtyping import Float, UInt8

from .. import render
from ..camera import Pose, project
from ..face import FDP_TABLE, load_head
from ..io import FeaturePoints
from ._actor import _check_seed, demo_face
from ._brush import Layers
from ._costume import costume
from ._design import EYE_WHITE, HAIR, INK, SKIN, paint_features, paint_kumadori
from ._mesh import subdivide
from ._paper import paper

__all__ = ["DRAWING_VIEWS", "DemoDrawing", "draw_kabuki"]

DRAWING_VIEWS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 0.0, 0.0),
    "profile": (-90.0, 0.0, 0.0),
    "three_quarter": (-35.0, -4.0, 0.0),
}
"""Yaw, pitch, roll (degrees, :mod:`kabuki_jax.camera` convention) of each demo view.

The profile and the three-quarter view both show the subject's *right* side, facing the
viewer's right, as in Sharaku's three-quarter actor portraits (``yaw < 0``)."""

_VIEW_HINTS = {"front": "front", "profile": "right", "three_quarter": "right"}

# Feature points a drawing does not show even where their vertex is not occluded: the tongue
# and teeth behind closed lips, and the top of the skull (11.4, and 11.5 on the same vertex
# of a head without hair volume), which lies under the topknot.
_NOT_DRAWN = frozenset(("6.1", "6.2", "6.3", "6.4", "9.8", "9.9", "9.10", "9.11", "11.4", "11.5"))

_SUPERSAMPLE = 2
_SUBDIVISIONS = 1
# Depth tolerance of the visibility test (metres): eye and mouth corners sit in folds, a few
# millimetres behind the lid or lip drawn at their pixel, and a drawing still shows them.
_VISIBILITY_TOL = 0.006
_CYLINDER_RADIUS = 0.09  # metres: about the face's distance from the head's vertical axis
_MIN_SIZE, _MAX_SIZE = 64, 4096


@dataclasses.dataclass(frozen=True, eq=False)
class DemoDrawing:
    """A demo drawing with its ground truth.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB
        The drawing (read-only).
    points : FeaturePoints
        The MPEG-4 feature points the drawing shows, projected exactly from ``vertices``
        with ``pose``; the view hint is ``"front"`` or the side of the subject that faces
        the viewer (``"right"`` for the profile and three-quarter views).
    pose : Pose
        The true pose of the actor in the drawing (scaled orthographic camera).
    vertices : (V, 3) float32
        The true 3D face (:func:`demo_face`), read-only.
    view : str
        ``"front"``, ``"profile"`` or ``"three_quarter"``.
    """

    image: UInt8[np.ndarray, "H W 3"]
    points: FeaturePoints
    pose: Pose
    vertices: Float[np.ndarray, "V 3"]
    view: str


def _check_size(size: object) -> tuple[int, int]:
    ok = (
        isinstance(size, (tuple, list))
        and len(size) == 2
        and all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in size)
    )
    if not ok or not all(_MIN_SIZE <= int(s) <= _MAX_SIZE for s in size):
        raise ValueError(
            f"size must be (width, height) integers in [{_MIN_SIZE}, {_MAX_SIZE}], got {size!r}"
        )
    return int(size[0]), int(size[1])


def _framing_pose(vertices: np.ndarray, angles, size: tuple[int, int]) -> Pose:
    """The pose that sets the head in the picture like a bust portrait (ōkubi-e)."""
    width, height = size
    unit = np.asarray(project(Pose.from_yaw_pitch_roll(*angles), vertices), np.float64)
    chin = unit[load_head("makehuman").fdp["2.1"], 1]
    top = unit[:, 1].min()
    x_lo, x_hi = unit[:, 0].min(), unit[:, 0].max()
    scale = min(0.68 * height / (chin - top), 0.84 * width / (x_hi - x_lo))
    t = (0.5 * width - scale * 0.5 * (x_lo + x_hi), 0.08 * height - scale * top)
    return Pose.from_yaw_pitch_roll(*angles, t=t, scale=scale)


def _hairline(theta: np.ndarray, fdp_y: dict[str, float], theta_side: float) -> np.ndarray:
    """Height of the hair border at each cylinder angle (radians, symmetric in ±θ)."""
    a = np.abs(theta)
    y1, y2 = fdp_y["11.1"], fdp_y["11.2"]
    ear_top = fdp_y["10.10"]
    knots = np.radians([0, np.degrees(theta_side), 55, 68, 74, 79, 84, 96, 112, 135, 180])
    heights = [
        y1,
        y2,
        y2 - 0.012,
        0.032,
        0.012,
        -0.014,
        ear_top + 0.01,
        ear_top + 0.018,
        0.0,
        -0.035,
        -0.05,
    ]
    base = np.interp(a, knots, heights)
    # Kewari: the engraver's comb of fine hairs running down into the forehead and temples.
    phase = (a * _CYLINDER_RADIUS / 0.0011) % 1.0
    teeth = 0.0022 * np.clip(1.0 - 2.0 * np.abs(phase - 0.5), 0, 1) ** 2
    return base - np.where(a < np.radians(80), teeth, 0.0)


def _design_sheet(vertices: np.ndarray, ppm: float, kumadori: bool):
    """The painted design on the unrolled cylinder: RGBA (premultiplied) and its placement."""
    head = load_head("makehuman")
    u_half, v_lo, v_hi = 0.15, -0.14, 0.12
    shape = (math.ceil((v_hi - v_lo) * ppm), math.ceil(2 * u_half * ppm))

    def to_sheet(p: np.ndarray) -> np.ndarray:
        u = _CYLINDER_RADIUS * np.arctan2(p[..., 0], p[..., 2])
        return np.stack([(u + u_half) * ppm, (v_hi - p[..., 1]) * ppm], axis=-1)

    pts = {n: to_sheet(vertices[i]) for n, i in head.fdp.items()}
    layers = Layers(shape)
    if kumadori:
        paint_kumadori(layers, pts)
    paint_features(layers, pts)
    return layers.rgba(), to_sheet


def _sample(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (n, c) of ``image`` at pixel positions ``xy`` (n, 2); zero outside."""
    n = len(xy)
    # cv2.remap takes 2D maps under 32767 on a side: lay the n positions out in rows.
    cols = 1024
    rows = max(1, -(-n // cols))
    grid = np.full((rows * cols, 2), -1.0, np.float32)
    grid[:n] = xy
    grid = grid.reshape(rows, cols, 2)
    out = cv2.remap(
        image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    return out.reshape(rows * cols, -1)[:n]


def _edges(labels: np.ndarray) -> np.ndarray:
    """Pixels whose right or lower neighbour differs (a one-pixel boundary line)."""
    e = np.zeros(labels.shape, bool)
    e[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    e[:-1, :] |= labels[:-1, :] != labels[1:, :]
    return e


def _line(edges: np.ndarray, width: float) -> np.ndarray:
    """Coverage of a line of ``width`` pixels centred on the edge pixels."""
    if not edges.any():
        return np.zeros(edges.shape, np.float32)
    dist = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 5)
    return np.clip(0.5 * width - dist + 0.5, 0.0, 1.0).astype(np.float32)


def _scene(vertices: np.ndarray):
    """The smoothed head and the costume as one mesh, with per-vertex attribute columns.

    Columns: ears, eyeballs, mouth interior (head only), then the costume's
    :data:`._costume.ATTRIBUTES`.
    """
    head = load_head("makehuman")
    head_attrs = np.stack(
        [head.regions["ears"], head.parts["eyes"], head.parts["teeth"] | head.parts["tongue"]],
        axis=1,
    ).astype(np.float64)
    cv, cf, ca = costume(vertices)
    k_head, k_cost = head_attrs.shape[1], ca.shape[1]
    attrs = np.concatenate([head_attrs, np.zeros((len(vertices), k_cost))], axis=1)
    hv, hf, ha = subdivide(vertices, head.faces, attrs, levels=_SUBDIVISIONS)
    ca = np.concatenate([np.zeros((len(cv), k_head)), ca], axis=1)
    return np.concatenate([hv, cv]), np.concatenate([hf, cf + len(hv)]), np.concatenate([ha, ca])


# Labels of the painted regions, and their flat colours.
_SKIN, _HAIR, _PATE, _EARS, _EYEBALL, _MOUTH, _KIMONO, _COLLAR, _JUBAN, _HANERI = range(1, 11)
_PALETTE = (
    np.array(
        [
            (0, 0, 0),
            SKIN,
            HAIR,
            (176, 187, 194),  # the shaved pate (sakayaki), blue-grey
            SKIN,
            EYE_WHITE,
            (110, 28, 34),  # inside the mouth
            (38, 40, 58),  # kimono: sumi-dyed indigo
            (124, 66, 44),  # kimono collar, brown (striped with ochre, below)
            (180, 50, 46),  # the red under-kimono (juban)
            (246, 243, 235),  # its white neckband (han-eri)
        ],
        np.float32,
    )
    / 255.0
)
_OCHRE = np.array((205, 160, 88), np.float32) / 255.0
_COLLAR_WIDTH = 0.022  # metres
_STRIPE = 0.0045


def _labels(surface: np.ndarray, share: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The region label of each surface point (see ``_PALETTE``)."""
    head = load_head("makehuman")
    ears, eyeball, inside, outer, inner, knot = (share[:, k] > 0.5 for k in range(6))
    depth = share[:, 6]
    garment = outer | inner
    x, y, z = surface[:, 0], surface[:, 1], surface[:, 2]
    theta = np.arctan2(x, z)
    fdp_y = {n: float(vertices[head.fdp[n], 1]) for n in ("11.1", "11.2", "10.10")}
    p11 = vertices[head.fdp["11.2"]]
    side = abs(math.atan2(p11[0], p11[2]))
    hair = ((y > _hairline(theta, fdp_y, side)) & ~ears & ~garment) | knot
    # The shaved pate: an oval seen from above, from the forehead back to the crown.
    pate = hair & ~knot & ((x / 0.043) ** 2 + ((z - 0.02) / 0.075) ** 2 < 1.0)
    pate &= y > fdp_y["11.1"] - 0.01
    lab = np.full(len(surface), _SKIN, np.int8)
    for code, where in (
        (_HAIR, hair),
        (_PATE, pate),
        (_EARS, ears),
        (_EYEBALL, eyeball),
        (_MOUTH, inside),
        (_KIMONO, outer),
        (_COLLAR, outer & (depth < _COLLAR_WIDTH)),
        (_JUBAN, inner),
        (_HANERI, inner & (depth < 0.6 * _COLLAR_WIDTH)),
    ):
        lab[where] = code
    return lab


def _paint_head(vertices: np.ndarray, camera: render.Camera, kumadori: bool):
    """The actor at the camera's resolution: (h, w, 4) premultiplied RGB and coverage."""
    mesh_v, mesh_f, mesh_a = _scene(vertices)
    raster = render.rasterize(mesh_v, mesh_f, camera)
    mask = raster.mask
    tri = mesh_f[raster.tri_id[mask]]
    bary = raster.bary[mask].astype(np.float64)
    surface = np.einsum("nk,nkc->nc", bary, mesh_v[tri])
    share = np.einsum("nk,nkc->nc", bary, mesh_a[tri])
    lab = _labels(surface, share, vertices)
    colour = _PALETTE[lab]
    # The collar's stripes run along it, at fixed distances below its edge.
    collar = lab == _COLLAR
    stripe = (share[collar, 6] / _STRIPE) % 1.0 < 0.35
    colour[np.flatnonzero(collar)[stripe]] = _OCHRE

    sheet, to_sheet = _design_sheet(vertices, camera.scale, kumadori)
    painted = (lab == _SKIN) | (lab == _EARS) | (lab == _EYEBALL)
    sample = _sample(sheet, to_sheet(surface[painted]))
    colour[painted] = colour[painted] * (1 - sample[:, 3:4]) + sample[:, :3]

    h, w = mask.shape
    labels = np.zeros((h, w), np.int8)
    labels[mask] = lab
    rgb = np.zeros((h, w, 3), np.float32)
    rgb[mask] = colour
    alpha = mask.astype(np.float32)

    # Outlines, in the output's pixel widths times the supersampling.
    px = _SUPERSAMPLE * max(1.0, camera.height / _SUPERSAMPLE / 800.0)
    silhouette = _edges(mask.astype(np.int8))
    depth = np.where(mask, raster.depth, 0.0)
    jump = np.zeros((h, w), bool)
    # A step of more than 6 mm between neighbouring pixels is a fold of the surface behind
    # another part (ear rim, nose seen from the side, jaw over neck), not a smooth slope.
    for sl_a, sl_b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1, :], np.s_[1:, :])):
        a, b = depth[sl_a], depth[sl_b]
        step = mask[sl_a] & mask[sl_b] & (np.abs(a - b) > 0.006)
        # Mark the nearer side, so that the line hugs the occluding contour.
        jump[sl_a] |= step & (a < b)
        jump[sl_b] |= step & (b < a)
    jump = _drop_specks(jump, int(12 * px))
    inner = np.zeros((h, w), bool)
    for code in (_PATE, _EARS, _COLLAR, _HANERI, _JUBAN):
        inner |= _edges((labels == code).astype(np.int8))
    inner &= mask & (labels != _HAIR)
    ink = np.maximum(_line(silhouette, 3.2 * px), _line(jump, 2.4 * px))
    ink = np.maximum(ink, _line(inner, 1.6 * px))
    layers = Layers((h, w))
    layers.premultiplied = rgb * alpha[..., None]
    layers.alpha = alpha
    layers.add(INK, ink)
    return layers.rgba()


def _drop_specks(edges: np.ndarray, min_pixels: int) -> np.ndarray:
    """Edge pixels without the short, broken pieces that z-buffer noise leaves."""
    _, comp, stats, _ = cv2.connectedComponentsWithStats(edges.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_pixels
    keep[0] = False
    return keep[comp]


def _visible_points(
    vertices: np.ndarray, pose: Pose, size: tuple[int, int], view: str
) -> FeaturePoints:
    head = load_head("makehuman")
    camera = render.camera_from_pose(pose, size)
    seen = render.visible_vertices(vertices, head.faces, camera, tol=_VISIBILITY_TOL)
    hint = _VIEW_HINTS[view]
    far = {"right": "left", "left": "right"}.get(hint)
    names = [
        n
        for n, i in head.fdp.items()
        if n in FDP_TABLE and n not in _NOT_DRAWN and seen[i] and FDP_TABLE[n].side != far
    ]
    index = np.array([head.fdp[n] for n in names])
    xy = np.asarray(project(pose, vertices[index]), np.float64)
    width, height = size
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= width - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= height - 1)
    names = [n for n, ok in zip(names, inside, strict=True) if ok]
    return FeaturePoints(names=tuple(names), xy=xy[inside], view=hint)


def draw_kabuki(
    view: str = "front",
    *,
    size: tuple[int, int] = (600, 800),
    seed: int = 0,
    kumadori: bool = True,
) -> DemoDrawing:
    """Draw the demo actor in the manner of an ukiyo-e Kabuki print, with exact feature points.

    Parameters
    ----------
    view
        ``"front"`` (yaw 0), ``"profile"`` (yaw −90°: the subject's right side, facing the
        viewer's right) or ``"three_quarter"`` (yaw −35°, slightly bowed); see
        :data:`DRAWING_VIEWS`.
    size
        ``(width, height)`` of the drawing in pixels, each in [64, 4096].
    seed
        Chooses the actor (:func:`demo_face`) and the paper's fibres; the same seed gives the
        same bytes.
    kumadori
        Paint the red sujiguma make-up lines on the face.

    Returns
    -------
    DemoDrawing
        The image, the feature points it shows, and the true pose and face. A point is listed
        where its FDP vertex is visible (:func:`kabuki_jax.render.visible_vertices`) and inside
        the image; a side view lists only the near side's points and the midline points.

    Raises
    ------
    ValueError
        For an unknown ``view``, a bad ``size`` or a negative ``seed``.
    """
    if view not in DRAWING_VIEWS:
        raise ValueError(f"view must be one of {sorted(DRAWING_VIEWS)}, got {view!r}")
    size = _check_size(size)
    seed = _check_seed(seed)
    vertices = demo_face(seed)
    pose = _framing_pose(vertices, DRAWING_VIEWS[view], size)
    camera = render.camera_from_pose(pose, size).resized(_SUPERSAMPLE)
    head_rgba = _paint_head(vertices, camera, bool(kumadori))
    width, height = size
    small = cv2.resize(head_rgba, (width, height), interpolation=cv2.INTER_AREA)
    ground = paper((height, width), np.random.default_rng(seed))
    image = small[..., :3] + ground * (1.0 - small[..., 3:4])
    # The sheet's fibres show through the pigment too, only fainter.
    image = image * (0.85 + 0.15 * ground / ground.mean(axis=(0, 1)))
    image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    image.setflags(write=False)
    points = _visible_points(vertices, pose, size, view)
    vertices.setflags(write=False)
    return DemoDrawing(image=image, points=points, pose=pose, vertices=vertices, view=view)
