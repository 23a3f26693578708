"""The paper's system end to end: a drawing and its feature points → a textured 3D face.

Xu, Akama & Tanaka, "3D Face Modeling from Ancient Kabuki Drawings": register the generic
MPEG-4 head to the clicked feature points (rotation, translation, scale), deform it with the
multilevel RBF network so that the points are met exactly (§3), map the drawing — and a
Kumadori make-up image, through the same network — onto it as texture (§4).

Each stage takes one settings Module (:class:`~kabuki_jax.register.RegistrationSettings`,
:class:`~kabuki_jax.deform.DeformationSettings`, :class:`TextureSettings`). The geometry of
one drawing is the batch of one of :func:`kabuki_jax.batch.fit_drawings`: there is one code
path, compiled once for all settings values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import equinox as eqx
import numpy as np

from .camera import Pose, project
from .deform import Deformation, DeformationSettings
from .face import FDP_TABLE, FaceModel
from .io import FeaturePoints, KabukiInputError, check_degenerate
from .register import MIN_POINTS, Registration, RegistrationSettings

__all__ = [
    "DEFAULT",
    "MAX_TEXTURE_SIZE",
    "MIN_TEXTURE_SIZE",
    "FaceFit",
    "FitError",
    "FitResult",
    "KumadoriInput",
    "TextureSettings",
    "fit_drawing",
    "resolve_points",
    "result_message",
    "result_name",
]

Progress = Callable[[str], None]

#: Texture sides accepted by :class:`TextureSettings` (and ``--texture-size``): below 16 the
#: dilation of the bake eats the whole chart; beyond 8192 a typo only runs out of memory.
MIN_TEXTURE_SIZE = 16
MAX_TEXTURE_SIZE = 8192
_FILLS = ("mirror", "skin")


class _Default:
    """The marker for "the default settings of this stage" (``None`` means "no stage")."""

    def __repr__(self) -> str:
        return "DEFAULT"


#: Pass as ``deformation=`` or ``texture=`` for the stage's default settings.
DEFAULT: Any = _Default()


class FitResult(eqx.Enumeration):
    """The outcome of one drawing's fit (like ``optimistix.RESULTS``)."""

    successful = ""
    invalid_input = "the input was rejected"
    registration_failed = "the pose solve did not converge"
    faces_away = "the points fit only a head facing away: are left and right swapped?"
    deformation_failed = "the RBF deformation produced non-finite vertices"
    identity_failed = "the identity-prior fit did not converge"


def result_name(result) -> str:
    """The member name of a (concrete, scalar) :class:`FitResult` item."""
    index = int(np.asarray(result._value))
    for name, item in FitResult._name_to_item.items():
        if int(np.asarray(item._value)) == index:
            return name
    raise ValueError(f"not a FitResult index: {index}")


def result_message(result) -> str:
    """The one-line message of a (concrete, scalar) :class:`FitResult` item."""
    return FitResult._index_to_message[int(np.asarray(result._value))]


class FitError(KabukiInputError):
    """A drawing could not be fitted (``fit_drawing(..., throw=True)``); ``.result`` says why."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class TextureSettings(eqx.Module):
    """How the drawing becomes the head's texture (paper §4).

    Parameters
    ----------
    size
        Texture side in texels, an int in [``MIN_TEXTURE_SIZE``, ``MAX_TEXTURE_SIZE``].
    fill
        Texels the drawing does not see: ``"mirror"`` (from the other side of the face) or
        ``"skin"`` (a flat skin colour).
    face_region
        Keep the print's paper off the skin (issue 9 §3): face texels whose drawing sample lies
        outside the drawn ``outline`` of the points (or, without one, outside the head's
        silhouette or on the background colour) count as unseen and come from the mirror or a
        skin tone sampled inside the face (:class:`kabuki_jax.texture.FaceRegion`).
    eyes
        ``"painted"`` (sclera, iris and pupil around each eyeball's forward axis: a drawing's
        eyes cover a few texels of the eyeball at most) or ``"drawing"`` (sampled like the skin).
    """

    size: int = eqx.field(static=True)
    fill: str = eqx.field(static=True)
    face_region: bool = eqx.field(static=True)
    eyes: str = eqx.field(static=True)

    def __init__(
        self,
        size: int = 1024,
        fill: str = "mirror",
        face_region: bool = True,
        eyes: str = "painted",
    ):
        if (
            isinstance(size, bool)
            or not isinstance(size, int | np.integer)
            or not MIN_TEXTURE_SIZE <= size <= MAX_TEXTURE_SIZE
        ):
            raise KabukiInputError(
                f"`size` should be an int in [{MIN_TEXTURE_SIZE}, {MAX_TEXTURE_SIZE}] texels, "
                f"not {str(size)[:80]!r}"
            )
        if fill not in _FILLS:
            raise KabukiInputError(f"`fill` should be 'mirror' or 'skin', not {str(fill)[:80]!r}")
        if not isinstance(face_region, bool):
            raise KabukiInputError(
                f"`face_region` should be True or False, not {str(face_region)[:80]!r}"
            )
        if eyes not in ("painted", "drawing"):
            raise KabukiInputError(
                f"`eyes` should be 'painted' or 'drawing', not {str(eyes)[:80]!r}"
            )
        self.size = int(size)
        self.fill = fill
        self.face_region = face_region
        self.eyes = eyes

    def to_json(self) -> dict[str, Any]:
        return {
            "size": self.size,
            "fill": self.fill,
            "face_region": self.face_region,
            "eyes": self.eyes,
        }


@dataclasses.dataclass(frozen=True)
class KumadoriInput:
    """A make-up image (H, W, 3 uint8 RGB) with its own feature points (paper §4)."""

    image: np.ndarray
    points: FeaturePoints
    parameterisation: str = "frontal"
    white_transparent: bool = True

    def to_json(self) -> dict[str, Any]:
        return {
            "parameterisation": self.parameterisation,
            "white_transparent": self.white_transparent,
            "points": str(self.points.source),
        }


@dataclasses.dataclass(frozen=True, eq=False)
class FaceFit:
    """The result of :func:`fit_drawing` (one drawing of :func:`~kabuki_jax.batch.fit_drawings`).

    Attributes
    ----------
    head : the generic head that was fitted.
    image : (H, W, 3) the drawing, or ``None`` for a geometry-only fit without one.
    points : the feature points used.
    names : names of the points used, in order (FDP names and extra names).
    vertex_index : (n,) their head vertices: a sliding point's (``DeformationSettings.slide``)
        is the vertex it was re-attached to (:attr:`fdp` maps every FDP name to its vertex).
    image_points : (n, 2) their pixels in the drawing.
    registration : the rigid registration (pose and per-point reprojection error).
    deformation : the RBF deformation, or ``None`` for a rigid fit.
    vertices : (V, 3) the reconstructed head, model space (y up, face towards +z, metres).
    texture : (S, S, 3) uint8 texture in the head's UV layout, or ``None``.
    drawing_texture, kumadori : the texture stages' own results (or ``None``).
    result : the :class:`FitResult` of this drawing; ``message`` says it in one line.
    warnings : things the fit noticed but did not fail on (a pose that contradicts ``view``).
    registration_settings, deformation_settings, texture_settings : what was used (``None``
        for a stage that did not run).
    timings : seconds per stage (a batch's geometry time is shared out over its drawings).
    identity : the identity-prior fit (:class:`~kabuki_jax.shape.IdentityFit`: coefficients,
        chosen point noise) that shaped the head before the deformation, or ``None``. With it,
        ``registration``'s pose, errors and rms are the prior fit's (the rigid pose was its
        start); ``identity_settings`` is the :class:`~kabuki_jax.shape.IdentitySettings` used.
    """

    head: FaceModel
    image: np.ndarray | None
    points: FeaturePoints
    names: tuple[str, ...]
    vertex_index: np.ndarray
    image_points: np.ndarray
    registration: Registration
    deformation: Deformation | None
    vertices: np.ndarray
    result: Any
    message: str
    warnings: tuple[str, ...]
    registration_settings: RegistrationSettings
    deformation_settings: DeformationSettings | None
    timings: Mapping[str, float]
    identity: Any = None
    identity_settings: Any = None
    # The texture stage's (``bake_texture`` fills them in; a geometry-only fit has none).
    texture: np.ndarray | None = None
    drawing_texture: Any = None
    kumadori: Any = None
    texture_settings: TextureSettings | None = None
    kumadori_input: KumadoriInput | None = None

    @property
    def pose(self) -> Pose:
        return self.registration.pose

    @property
    def status(self) -> str:
        """The :class:`FitResult` member name (``"successful"``, ``"faces_away"``, ...)."""
        return result_name(self.result)

    @property
    def ok(self) -> bool:
        return self.status == "successful"

    @property
    def fdp(self) -> Mapping[str, int]:
        """Feature point name → vertex of this fit: the head's ``fdp``, with each given point
        at the vertex it was fitted by (a sliding point's re-attached one,
        ``DeformationSettings.slide``)."""
        given = {n: int(v) for n, v in zip(self.names, self.vertex_index, strict=True)}
        return MappingProxyType({n: given.get(n, int(v)) for n, v in self.head.fdp.items()})

    def projected(self, names: tuple[str, ...] | None = None) -> dict[str, list[float]]:
        """Projection of FDPs of the reconstructed head into the drawing (all by default)."""
        names = self.head.fdp_names if names is None else names
        xy = np.asarray(project(self.pose, self._fdp_positions(names)))
        return {n: [float(a), float(b)] for n, (a, b) in zip(names, xy, strict=True)}

    def fdps_3d(self) -> dict[str, list[float]]:
        """Every FDP of the reconstructed head (at :attr:`fdp`), model frame and units."""
        pts = self._fdp_positions(self.head.fdp_names)
        return {n: [float(c) for c in p] for n, p in zip(self.head.fdp_names, pts, strict=True)}

    def _fdp_positions(self, names) -> np.ndarray:
        if isinstance(names, str):
            raise ValueError(
                f"names must be a sequence of feature point names, not the string {names!r}"
            )
        fdp = self.fdp
        for n in names:
            if n not in fdp:
                self.head.fdp_positions([n])  # its error names the point
        return np.asarray(self.vertices)[[fdp[n] for n in names]]

    def point_errors_px(self) -> dict[str, float]:
        """Distance from each given point's projection to the drawing's point, pixels."""
        q = np.asarray(project(self.pose, self.vertices[self.vertex_index]))
        err = np.linalg.norm(q - self.image_points, axis=1)
        return {n: float(e) for n, e in zip(self.names, err, strict=True)}

    def levels(self) -> list[dict[str, float]]:
        """λ, score and residual of every fitted RBF level (empty for a rigid fit).

        The score is labelled by its criterion: ``"loocv"`` when λ was chosen by LOOCV,
        ``"gcv"`` otherwise (GCV is what a fixed λ or the global ridge reports).
        """
        if self.deformation is None:
            return []
        rbf = self.deformation.rbf
        label = self.deformation_settings.score_label
        return [
            {
                "level": i,
                "lambda": float(rbf.lam[i]),
                label: float(rbf.score[i]),
                "residual_sum": float(rbf.residual_sum[i]),
                "residual_max": float(rbf.residual_max[i]),
            }
            for i in range(int(rbf.n_levels))
        ]

    def summary(self) -> dict[str, Any]:
        """The content of ``fit.json`` (:func:`kabuki_jax.export.fit_summary`)."""
        from .export import fit_summary

        return fit_summary(self)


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
    n_named = len(names)
    for name, v, p in _ibug_vertex_points(head, points):
        names.append(name)
        verts.append(v)
        xy.append(p)
    # Points that share a position on the head (e.g. 11.4 and 11.5 on a bald head, or seam
    # copies) are one constraint: keep the first, and insist that they agree.
    keep: list[int] = []
    seen: dict[tuple[float, ...], int] = {}
    for i, v in enumerate(verts):
        key = tuple(np.asarray(head.vertices[v], np.float64).tolist())
        if key in seen and i >= n_named:
            continue  # an iBUG point on a vertex already given by name: the name wins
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


def _ibug_vertex_points(head: FaceModel, points: FeaturePoints):
    """``("ibug.k", vertex, xy)`` for the inner iBUG-68 points (18–68) of a ``.pts`` file that
    have no MPEG-4 name, through the head's 68-landmark vertex map (issue 9 §4; crosswalk in
    ``kabuki_jax.shape._landmarks``). The jaw (1–17) is the outline instead."""
    if points.ibug68 is None or head.ibug68 is None:
        return []
    from .face import IBUG68_TO_MPEG4
    from .shape import IBUG68_INNER

    return [
        (f"ibug.{k}", int(head.ibug68[k - 1]), np.asarray(points.ibug68[k - 1], np.float64))
        for k in IBUG68_INNER
        if k not in IBUG68_TO_MPEG4
    ]


def check_image(image: Any, name: str = "image") -> np.ndarray:
    """An (H, W, 3) uint8 RGB copy of ``image`` (grey (H, W) and RGBA are accepted).

    The argument order (value, then its name) is that of the texture module's check.
    """
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype != np.uint8:
        raise KabukiInputError(
            f"`{name}` should be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}"
        )
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise KabukiInputError(f"`{name}` is too small: {image.shape[1]}×{image.shape[0]}")
    return np.ascontiguousarray(image[:, :, :3])


def check_settings(registration, deformation, texture):
    """The three stages' settings with defaults filled in; wrong types raise, naming the stage."""
    registration = RegistrationSettings() if registration is DEFAULT else registration
    deformation = DeformationSettings() if deformation is DEFAULT else deformation
    texture = TextureSettings() if texture is DEFAULT else texture
    if not isinstance(registration, RegistrationSettings):
        raise KabukiInputError(
            "`registration` should be a kabuki_jax.RegistrationSettings, "
            f"not {type(registration).__name__}"
        )
    if deformation is not None and not isinstance(deformation, DeformationSettings):
        raise KabukiInputError(
            "`deformation` should be a kabuki_jax.DeformationSettings or None (rigid), "
            f"not {type(deformation).__name__}"
        )
    if texture is not None and not isinstance(texture, TextureSettings):
        raise KabukiInputError(
            "`texture` should be a kabuki_jax.TextureSettings or None (no texture), "
            f"not {type(texture).__name__}"
        )
    return registration, deformation, texture


def bake_view(vertices, head: FaceModel, pose: Pose, image, points: FeaturePoints, texture):
    """One drawing baked into the head's UV layout with the :class:`TextureSettings` (§4)."""
    from . import texture as tex

    return tex.bake_drawing_texture(
        vertices,
        head.faces,
        head.uvs,
        pose,
        image,
        size=texture.size,
        mirror=head.mirror if texture.fill == "mirror" else None,
        fill=texture.fill,
        face_region=tex.FaceRegion(outline=points.outline) if texture.face_region else None,
        eyes=texture.eyes,
    )


def bake_texture(
    fit: FaceFit, texture: TextureSettings | None, kumadori: KumadoriInput | None, say: Progress
) -> FaceFit:
    """The texture stage (paper §4): the drawing, then the Kumadori make-up, into the UVs."""
    if texture is None or fit.image is None:
        return fit
    import time

    head, timings = fit.head, dict(fit.timings)
    say(f"baking the drawing into a {texture.size}² texture")
    t0 = time.perf_counter()
    drawing_tex = bake_view(fit.vertices, head, fit.pose, fit.image, fit.points, texture)
    image = drawing_tex.texture
    timings["texture"] = time.perf_counter() - t0
    image, kmap, seconds = apply_kumadori(fit, image, kumadori, say)
    if kmap is not None:
        timings["kumadori"] = seconds
    return dataclasses.replace(
        fit,
        texture=image,
        drawing_texture=drawing_tex,
        kumadori=kmap,
        texture_settings=texture,
        kumadori_input=kumadori,
        timings=timings,
    )


def apply_kumadori(
    fit: FaceFit, base: np.ndarray, kumadori: KumadoriInput | None, say: Progress
) -> tuple[np.ndarray, Any, float]:
    """The Kumadori make-up (paper §4.2) mapped onto the fitted head by the same MRBF
    settings as its deformation and painted over the ``base`` texture; ``(texture, map,
    seconds)``, or ``(base, None, 0)`` without make-up. One drawing's fit or several views'."""
    if kumadori is None:
        return base, None, 0.0
    import time

    from . import texture as tex

    say("mapping the Kumadori make-up")
    t0 = time.perf_counter()
    head = fit.head
    deformation = fit.deformation_settings or DeformationSettings()
    dtype = np.asarray(fit.registration.rms).dtype
    # The make-up keeps the Gaussian kernel of the paper's map (map_kumadori's default)
    # whatever the deformation's: the compact Wendland default of the 3D fit folds the sheet
    # between its few points (doubled strokes, seen in the demo), which a smooth map must not.
    kmap = tex.map_kumadori(
        fit.vertices.astype(dtype),  # the engine runs in the dtype of the fit
        fit.fdp,
        kumadori.points,
        region=head.regions["face_part"],
        parameterisation=kumadori.parameterisation,
        shrink=deformation.shrink,
        max_levels=deformation.max_levels,
        tol=deformation.tol,
        ridge=deformation.ridge,
    )
    image = tex.bake_kumadori(
        fit.vertices,
        head.faces,
        head.uvs,
        kmap,
        check_image(kumadori.image, "kumadori.image"),
        base=base,
        white_transparent=kumadori.white_transparent,
        size=base.shape[0],
    )
    return image, kmap, time.perf_counter() - t0


def fit_drawing(
    image: np.ndarray | None,
    points: FeaturePoints,
    *,
    head: FaceModel | None = None,
    registration: RegistrationSettings | _Default = DEFAULT,
    deformation: DeformationSettings | _Default | None = DEFAULT,
    texture: TextureSettings | _Default | None = DEFAULT,
    identity: Any = DEFAULT,
    kumadori: KumadoriInput | None = None,
    progress: Progress | None = None,
    throw: bool = True,
    dtype=None,
) -> FaceFit | None:
    """Fit the generic head to a drawing: register, deform, texture (paper §3–4).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB drawing (grey (H, W) is accepted); ``None`` fits the geometry
        only (no texture, points not checked against an image size).
    points : its feature points (MPEG-4 names and/or extra vertex points, pixels).
    head : the generic head (default :func:`kabuki_jax.face.load_head`).
    registration : :class:`~kabuki_jax.register.RegistrationSettings` (camera, loss, solver,
        held pose parameters).
    deformation : :class:`~kabuki_jax.deform.DeformationSettings` (kernel, shrink, tol, levels,
        λ), or ``None`` for a rigid fit (registration only).
    texture : :class:`TextureSettings` (size, fill), or ``None`` for no texture.
    identity : :class:`~kabuki_jax.shape.IdentitySettings` of the identity prior fitted
        with the pose after the rigid registration (issue 9 §1; the points' outline, if any,
        is matched to the head's occluding contour); the RBF then takes the residual to
        exactness as before. The default: ``IdentitySettings()`` (for a head without an
        identity basis, none); ``None``: no prior, the paper's registration and RBF alone
        (see :func:`kabuki_jax.batch.resolve_identity` for the measurements).
    kumadori : a make-up image with its points, mapped onto the face part and composited.
    progress : called with a short message as each stage starts.
    throw : raise :class:`FitError` when the fit fails (a pose facing away, a solve that did
        not converge); with ``throw=False`` the failure is in ``result`` and ``message``, and
        rejected input (``KabukiInputError`` otherwise) returns ``None``.
    dtype : the floating dtype of the fit (default: JAX's default float, float32 unless x64
        is switched on).

    Minimum input: four usable feature points that are not collinear (``MIN_POINTS``). A fit
    whose pose contradicts ``points.view`` warns (``KabukiViewWarning``) and records it in
    ``warnings`` (and ``fit.json``).
    """
    from .batch import fit_drawings

    (item,) = fit_drawings(
        [image],
        [points],
        head=head,
        registration=registration,
        deformation=deformation,
        texture=texture,
        identity=identity,
        kumadori=None if kumadori is None else [kumadori],
        progress=progress,
        throw=throw,
        chunk=1,
        dtype=dtype,
        warn=True,
    )
    return item.fit
