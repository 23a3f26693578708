"""The paper's system end to end: a drawing and its feature points → a textured 3D face.

Xu, Akama & Tanaka, "3D Face Modeling from Ancient Kabuki Drawings": register the generic
MPEG-4 head to the clicked feature points (rotation, translation, scale), deform it with the
multilevel RBF network so that the points are met exactly (§3), map the drawing — and a
Kumadori make-up image, through the same network — onto it as texture (§4).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from .camera import Pose, project
from .deform import Deformation, deform_arrays
from .face import FDP_TABLE, FaceModel, load_head
from .io import FeaturePoints, KabukiInputError, check_degenerate
from .register import MIN_POINTS, Registration, register

__all__ = ["FaceFit", "KumadoriInput", "fit_drawing", "resolve_points"]

Progress = Callable[[str], None]

_BUCKET = 96  # padded number of feature points (all FDPs of the head plus room for extras)


@dataclasses.dataclass(frozen=True)
class KumadoriInput:
    """A make-up image (H, W, 3 uint8 RGB) with its own feature points (paper §4)."""

    image: np.ndarray
    points: FeaturePoints
    parameterisation: str = "frontal"
    white_transparent: bool = True


@dataclasses.dataclass(frozen=True, eq=False)
class FaceFit:
    """The result of :func:`fit_drawing`.

    Attributes
    ----------
    head : the generic head that was fitted.
    image : (H, W, 3) the drawing.
    points : the feature points used.
    names : names of the points used, in order (FDP names and extra names).
    vertex_index : (n,) their head vertices.
    image_points : (n, 2) their pixels in the drawing.
    registration : the rigid registration (pose and per-point reprojection error).
    deformation : the RBF deformation, or ``None`` for a rigid fit.
    vertices : (V, 3) the reconstructed head, model space (y up, face towards +z, metres).
    texture : (S, S, 3) uint8 texture in the head's UV layout, or ``None``.
    drawing_texture, kumadori : the texture stages' own results (or ``None``).
    timings : seconds per stage.
    options : the settings used.
    """

    head: FaceModel
    image: np.ndarray
    points: FeaturePoints
    names: tuple[str, ...]
    vertex_index: np.ndarray
    image_points: np.ndarray
    registration: Registration
    deformation: Deformation | None
    vertices: np.ndarray
    texture: np.ndarray | None
    drawing_texture: Any
    kumadori: Any
    timings: Mapping[str, float]
    options: Mapping[str, Any]

    @property
    def pose(self) -> Pose:
        return self.registration.pose

    def projected(self, names: tuple[str, ...] | None = None) -> dict[str, list[float]]:
        """Projection of FDPs of the reconstructed head into the drawing (all by default)."""
        names = self.head.fdp_names if names is None else names
        xy = np.asarray(project(self.pose, self.head.fdp_positions(names, self.vertices)))
        return {n: [float(a), float(b)] for n, (a, b) in zip(names, xy, strict=True)}

    def fdps_3d(self) -> dict[str, list[float]]:
        """Every FDP of the reconstructed head, model frame and units."""
        pts = self.head.fdp_positions(self.head.fdp_names, self.vertices)
        return {n: [float(c) for c in p] for n, p in zip(self.head.fdp_names, pts, strict=True)}

    def point_errors_px(self) -> dict[str, float]:
        """Distance from each given point's projection to the drawing's point, pixels."""
        q = np.asarray(project(self.pose, self.vertices[self.vertex_index]))
        err = np.linalg.norm(q - self.image_points, axis=1)
        return {n: float(e) for n, e in zip(self.names, err, strict=True)}

    def levels(self) -> list[dict[str, float]]:
        """λ, score and residual of every fitted RBF level (empty for a rigid fit)."""
        if self.deformation is None:
            return []
        rbf = self.deformation.rbf
        n = int(rbf.n_levels)
        return [
            {
                "level": i,
                "lambda": float(rbf.lam[i]),
                "gcv": float(rbf.score[i]),
                "residual_sum": float(rbf.residual_sum[i]),
                "residual_max": float(rbf.residual_max[i]),
            }
            for i in range(n)
        ]

    def summary(self) -> dict[str, Any]:
        """The content of ``fit.json``."""
        pose = self.pose
        yaw, pitch, roll = (float(a) for a in np.asarray(pose.yaw_pitch_roll_deg()))
        reg_err = np.asarray(self.registration.errors)[: len(self.names)]
        return {
            "pose": {
                "yaw_deg": yaw,
                "pitch_deg": pitch,
                "roll_deg": roll,
                "rotvec": [float(a) for a in np.asarray(pose.rotvec)],
                "translation_px": [float(a) for a in np.asarray(pose.t)],
                "scale_px_per_unit": float(pose.scale),
                "camera": "ortho" if not math.isfinite(float(pose.focal)) else "perspective",
                "focal_px": float(pose.focal) if math.isfinite(float(pose.focal)) else None,
                "registration_rms_px": float(self.registration.rms),
            },
            "levels": self.levels(),
            "units": "metres",
            "frame": "y up, face towards +z, subject's left at +x",
            "image_size": [int(self.image.shape[1]), int(self.image.shape[0])],
            "view": self.points.view,
            "given_points": list(self.names),
            "registration_error_px": {
                n: float(e) for n, e in zip(self.names, reg_err, strict=True)
            },
            "fit_error_px": self.point_errors_px(),
            "fdps_3d": self.fdps_3d(),
            "projected_fdps": self.projected(),
            "options": dict(self.options),
            "timings_s": dict(self.timings),
        }


def resolve_points(
    head: FaceModel, points: FeaturePoints, image_size: tuple[int, int] | None = None
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Names, head vertices and pixels of the usable points, checked against the head.

    Raises ``KabukiInputError`` for a point the head has no vertex for, an extra point whose
    vertex is out of range, two points on one vertex with different pixels, points outside
    the image, fewer than ``MIN_POINTS`` points, or degenerate (collinear) points.
    """
    src = points.source
    names: list[str] = []
    verts: list[int] = []
    xy: list[np.ndarray] = []
    n_vertices = head.vertices.shape[0]
    for name, p in zip(points.names, np.asarray(points.xy), strict=True):
        if name not in head.fdp:
            raise KabukiInputError(
                f"{src}: feature point {name} ({FDP_TABLE[name].description}) has no vertex "
                "on the head model; remove it"
            )
        names.append(name)
        verts.append(int(head.fdp[name]))
        xy.append(p)
    for e in points.extra:
        if not 0 <= e.vertex < n_vertices:
            raise KabukiInputError(
                f"{src}: extra point {e.name!r} names vertex {e.vertex}, but the head has "
                f"{n_vertices} vertices (0..{n_vertices - 1})"
            )
        names.append(e.name)
        verts.append(int(e.vertex))
        xy.append(np.asarray(e.xy, np.float64))
    # Points that share a position on the head (e.g. 11.4 and 11.5 on a bald head, or seam
    # copies) are one constraint: keep the first, and insist that they agree.
    keep: list[int] = []
    seen: dict[tuple[float, ...], int] = {}
    for i, v in enumerate(verts):
        key = tuple(np.asarray(head.vertices[v], np.float64).tolist())
        if key in seen:
            j = seen[key]
            if np.linalg.norm(xy[i] - xy[j]) > 1e-6 * max(1.0, float(np.abs(xy[j]).max())):
                raise KabukiInputError(
                    f"{src}: points {names[j]} and {names[i]} are the same head vertex but "
                    f"were given at different pixels {xy[j].tolist()} and {xy[i].tolist()}"
                )
            continue
        seen[key] = i
        keep.append(i)
    names_k = tuple(names[i] for i in keep)
    verts_k = np.asarray([verts[i] for i in keep], dtype=np.int32)
    xy_k = np.asarray([xy[i] for i in keep], dtype=np.float64).reshape(-1, 2)
    if len(names_k) < MIN_POINTS:
        raise KabukiInputError(
            f"{src}: {len(names_k)} usable feature point(s); at least {MIN_POINTS} are needed "
            "(e.g. both outer eye corners 3.7/3.12 or one eye's corners, the nose tip 9.3, "
            "a mouth corner 8.3/8.4 and the chin 2.1)"
        )
    if image_size is not None:
        w, h = image_size
        out = [
            n for n, (x, y) in zip(names_k, xy_k, strict=True) if not (0 <= x <= w and 0 <= y <= h)
        ]
        if out:
            raise KabukiInputError(
                f"{src}: point(s) {', '.join(out)} lie outside the {w}×{h} image"
            )
    check_degenerate(xy_k, names_k, source=src)
    return names_k, verts_k, xy_k


def _check_image(image: Any) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype != np.uint8:
        raise KabukiInputError(
            f"`image` should be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}"
        )
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise KabukiInputError(f"`image` is too small: {image.shape[1]}×{image.shape[0]}")
    return np.ascontiguousarray(image[:, :, :3])


def _yaw_matches_view(yaw: float, view: str) -> bool:
    # "left": the drawing shows the subject's left side, which is yaw > 0 (kabuki_jax.camera).
    return not ((view == "left" and yaw < -5) or (view == "right" and yaw > 5))


def fit_drawing(
    image: np.ndarray,
    points: FeaturePoints,
    *,
    head: FaceModel | None = None,
    camera: str = "ortho",
    focal: float | None = None,
    method: str = "lm",
    loss: str = "huber",
    fix: Mapping[str, float] | None = None,
    rigid: bool = False,
    symmetric: bool = True,
    kernel: Any = "gaussian",
    shrink: float = 0.6,
    tol: float | None = None,
    max_levels: int = 16,
    texture_size: int = 1024,
    fill: str = "mirror",
    kumadori: KumadoriInput | None = None,
    progress: Progress | None = None,
) -> FaceFit:
    """Fit the generic head to a drawing: register, deform, texture (paper §3–4).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB drawing (grey (H, W) is accepted).
    points : its feature points (MPEG-4 names and/or extra vertex points, pixels).
    head : the generic head (default :func:`kabuki_jax.face.load_head`).
    camera, focal, method, loss, fix : registration settings (:func:`kabuki_jax.register`).
        The default loss is Huber: the drawn face is never the generic head, and its most
        individual features (a wide mouth, a long nose) would otherwise tilt the pose.
    rigid : skip the deformation (registration only).
    symmetric : mirror hidden partners and keep plane points on x = 0 (paper fig. 8).
    kernel, shrink, tol, max_levels : the multilevel RBF (``max_levels=1``: single level).
    texture_size : texture side in texels (0: no texture).
    fill : how texels the drawing does not see are filled: "mirror" or "skin".
    kumadori : a make-up image with its points, mapped onto the face part and composited.
    progress : called with a short message as each stage starts.

    Minimum input: four usable feature points that are not collinear (``MIN_POINTS``).
    """
    say = progress or (lambda _msg: None)
    head = load_head() if head is None else head
    image = _check_image(image)
    if not isinstance(points, FeaturePoints):
        raise KabukiInputError(f"`points` should be FeaturePoints, not {type(points).__name__}")
    if not (isinstance(texture_size, int) and texture_size >= 0):
        raise KabukiInputError(f"`texture_size` should be an int ≥ 0, got {texture_size!r}")
    names, vidx, xy = resolve_points(head, points, (image.shape[1], image.shape[0]))
    timings: dict[str, float] = {}

    say(f"registering the head to {len(names)} points")
    t0 = time.perf_counter()
    dtype = jnp.result_type(float)
    # Pad to a fixed bucket with a mask: every drawing of up to _BUCKET points then shares one
    # compilation of the registration and the deformation (and batches stack directly).
    n = len(names)
    n_pad = max(_BUCKET, -(-n // 32) * 32)
    mask = np.zeros(n_pad, bool)
    mask[:n] = True
    vidx_p = np.zeros(n_pad, np.int32)
    vidx_p[:n] = vidx
    xy_p = np.zeros((n_pad, 2))
    xy_p[:n] = xy
    model_points = np.asarray(head.vertices, np.float64)[vidx_p].astype(dtype)
    kwargs = dict(camera=camera, focal=focal, method=method, loss=loss, fix=fix, mask=mask)
    reg = register(model_points, xy_p.astype(dtype), **kwargs)
    yaw = float(np.asarray(reg.pose.yaw_pitch_roll_deg())[0])
    if not _yaw_matches_view(yaw, points.view):
        init = Pose.from_yaw_pitch_roll(
            60.0 if points.view == "left" else -60.0,
            t=np.asarray(reg.pose.t),
            scale=float(reg.pose.scale),
        )
        reg = register(model_points, xy_p.astype(dtype), init=init, **kwargs)
    timings["register"] = time.perf_counter() - t0

    vertices = np.asarray(head.vertices, dtype=np.float64).astype(dtype)
    deformation = None
    if not rigid:
        say(f"deforming with a multilevel RBF (up to {max_levels} levels)")
        t0 = time.perf_counter()
        deformation = deform_arrays(
            jnp.asarray(vertices),
            jnp.asarray(vidx_p),
            jnp.asarray(xy_p, dtype),
            jnp.asarray(mask),
            jnp.asarray(head.mirror),
            reg.pose,
            symmetric=symmetric,
            kernel=kernel,
            shrink=shrink,
            tol=tol,
            max_levels=max_levels,
        )
        vertices = np.asarray(deformation.vertices)
        timings["deform"] = time.perf_counter() - t0
    vertices = np.asarray(vertices, dtype=np.float64)

    texture = drawing_tex = kmap = None
    if texture_size:
        from . import texture as tex

        say(f"baking the drawing into a {texture_size}² texture")
        t0 = time.perf_counter()
        drawing_tex = tex.bake_drawing_texture(
            vertices,
            head.faces,
            head.uvs,
            reg.pose,
            image,
            size=texture_size,
            mirror=head.mirror if fill == "mirror" else None,
            fill=fill,
        )
        texture = drawing_tex.texture
        timings["texture"] = time.perf_counter() - t0
        if kumadori is not None:
            say("mapping the Kumadori make-up")
            t0 = time.perf_counter()
            kmap = tex.map_kumadori(
                vertices.astype(dtype),  # the engine runs in the default float dtype
                head.fdp,
                kumadori.points,
                region=head.regions["face_part"],
                parameterisation=kumadori.parameterisation,
                kernel=kernel,
                shrink=shrink,
                max_levels=max_levels,
            )
            texture = tex.bake_kumadori(
                vertices,
                head.faces,
                head.uvs,
                kmap,
                _check_image(kumadori.image),
                base=texture,
                white_transparent=kumadori.white_transparent,
                size=texture_size,
            )
            timings["kumadori"] = time.perf_counter() - t0
    options = {
        "camera": camera,
        "focal": focal,
        "method": method,
        "loss": loss,
        "fix": dict(fix or {}),
        "rigid": rigid,
        "symmetric": symmetric,
        "kernel": kernel if isinstance(kernel, str) else type(kernel).__name__,
        "shrink": shrink,
        "tol": tol,
        "max_levels": max_levels,
        "texture_size": texture_size,
        "fill": fill,
        "kumadori": None if kumadori is None else kumadori.parameterisation,
    }
    return FaceFit(
        head=head,
        image=image,
        points=points,
        names=names,
        vertex_index=vidx,
        image_points=xy,
        registration=reg,
        deformation=deformation,
        vertices=vertices,
        texture=texture,
        drawing_texture=drawing_tex,
        kumadori=kmap,
        timings=timings,
        options=options,
    )
