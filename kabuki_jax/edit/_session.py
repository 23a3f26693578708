"""One editing session: a drawing, its points, the live fit — shared by the web app and widget.

The session owns no fitting logic: fits go through :mod:`._fitting`. It validates every payload
the front end sends (:func:`parse_points_payload`), keeps the latest fits for the 3D view, and
writes the points file and the full fit. Payloads are the points-file layout of
:mod:`kabuki_jax.io` (the drawn face ``"outline"`` included) plus an optional ``"fix"`` object
of held pose parameters and a ``"prior"`` switch (the identity prior, as ``fit --prior``)::

    {"points": {"3.12": [x, y], ...}, "extra": [...], "outline": [[x, y], ...],
     "view": "auto", "fix": {"yaw_deg": 20}, "prior": false}
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..face import FDP_TABLE, FaceModel, load_head
from ..io import (
    FeaturePoints,
    KabukiInputError,
    OutputExistsError,
    write_points,
)
from ..register import MIN_POINTS
from . import _fitting

__all__ = [
    "ANCHORS",
    "EditRequestError",
    "EditSession",
    "parse_json_body",
    "parse_points_payload",
    "parse_prior",
]

#: The guided first step (issue 11): outer eye corners, nose tip, mouth corners, chin.
ANCHORS: tuple[tuple[str, str], ...] = (
    ("3.12", "outer corner of the right eye (the subject's right: viewer's left if frontal)"),
    ("3.7", "outer corner of the left eye (the subject's left: viewer's right if frontal)"),
    ("9.3", "tip of the nose"),
    ("8.4", "right corner of the mouth (subject's right)"),
    ("8.3", "left corner of the mouth (subject's left)"),
    ("2.1", "bottom of the chin"),
)

MAX_BODY_BYTES = 256 * 1024  # every FDP, a hundred extras and a long outline: ~20 kB
_PAYLOAD_KEYS = ("points", "extra", "outline", "view", "fix", "prior", "overwrite")
MAX_EXTRA = 100
_FIX_LIMITS = {
    "yaw_deg": (-180.0, 180.0),
    "pitch_deg": (-90.0, 90.0),
    "roll_deg": (-180.0, 180.0),
}
_KEEP_FITS = 4  # GLBs kept for the 3D view: the latest few, in case requests overlap
_VISIBILITY_SIDE = 256  # z-buffer side for "is this FDP hidden in the drawing's view"
_HIDDEN_SLACK = 0.02  # depth slack, relative to the head's bounding-box diagonal


class EditRequestError(Exception):
    """A request the session refuses; ``status`` is the HTTP status, ``message`` one line."""

    def __init__(self, message: str, status: int = 400, **extra: Any):
        super().__init__(message)
        self.message = message
        self.status = status
        self.extra = extra


def _reject_constant(name: str) -> float:
    raise EditRequestError(f"the request holds {name}; coordinates must be finite numbers")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise EditRequestError(f"the key {key!r} appears twice in one JSON object")
        out[key] = value
    return out


def parse_json_body(body: bytes) -> Any:
    """The JSON of a request body: UTF-8, no NaN/Infinity, no repeated keys, size-limited."""
    if len(body) > MAX_BODY_BYTES:
        raise EditRequestError(f"request body over {MAX_BODY_BYTES} bytes", status=413)
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        raise EditRequestError("the request body is not UTF-8 text") from None
    try:
        return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as e:
        raise EditRequestError(f"invalid JSON at line {e.lineno}, column {e.colno}") from None
    except RecursionError:
        raise EditRequestError("the request JSON is nested too deeply") from None


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EditRequestError(f"{where} must be a number, not {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise EditRequestError(f"{where} must be finite")
    return x


def _parse_fix(raw: Any, image_size: tuple[int, int]) -> dict[str, float]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise EditRequestError("'fix' must be an object of held pose parameters")
    w, h = image_size
    fix: dict[str, float] = {}
    for key, value in raw.items():
        if key not in _fitting.FIXABLE_PARAMETERS:
            raise EditRequestError(
                f"'fix' has unknown parameter {key!r}; allowed are "
                + ", ".join(_fitting.FIXABLE_PARAMETERS)
            )
        x = _number(value, f"fix[{key!r}]")
        lo, hi = _FIX_LIMITS.get(key, (-math.inf, math.inf))
        if key in ("tx", "ty"):
            side = w if key == "tx" else h
            lo, hi = -side, 2.0 * side
        if key == "scale" and not 0 < x < 1e9:
            raise EditRequestError(f"fix['scale'] must be > 0 (pixels per metre), not {x:g}")
        if not lo <= x <= hi:
            raise EditRequestError(f"fix[{key!r}] = {x:g} lies outside [{lo:g}, {hi:g}]")
        fix[key] = x
    return fix


def parse_points_payload(
    payload: Any,
    *,
    image_size: tuple[int, int],
    n_vertices: int,
    min_points: int = MIN_POINTS,
    source: str = "request",
) -> tuple[FeaturePoints, dict[str, float]]:
    """Feature points and held pose parameters from a front-end payload, fully checked.

    The points part is checked by :meth:`kabuki_jax.io.FeaturePoints.from_dict` exactly as a
    points file is (names, finite pairs inside the image, at least ``min_points``, not
    collinear; an outline of at least 3 vertices inside the image, spanning a plane, with no
    repeated vertex); extra points must name one of the head's ``n_vertices`` vertices. The
    ``"prior"`` switch is read by :func:`parse_prior`.

    Raises
    ------
    EditRequestError
        Status 400 for a payload that is not a points request at all (unknown keys, a bad
        ``fix``, too many extras, a vertex the head lacks) and 422 for points that fail the
        points file's checks.
    """
    if not isinstance(payload, Mapping):
        raise EditRequestError("the request must be a JSON object")
    unknown = [k for k in payload if k not in _PAYLOAD_KEYS]
    if unknown:
        raise EditRequestError(f"unknown key {unknown[0]!r} in the request")
    extra = payload.get("extra", [])
    if isinstance(extra, list) and len(extra) > MAX_EXTRA:
        raise EditRequestError(f"at most {MAX_EXTRA} extra points, got {len(extra)}")
    fix = _parse_fix(payload.get("fix"), image_size)
    parse_prior(payload, False)  # a bad switch is refused before the points are checked
    d = {k: payload[k] for k in ("points", "extra", "outline", "view") if k in payload}
    try:
        points = FeaturePoints.from_dict(
            d, source=source, image_size=image_size, min_points=min_points
        )
    except KabukiInputError as e:
        # The points file's own checks (names, pairs, view, inside the image, count, spread).
        raise EditRequestError(str(e), status=422) from None
    for e in points.extra:
        if e.vertex >= n_vertices:
            raise EditRequestError(
                f"extra point {e.name!r} names vertex {e.vertex}; the head has {n_vertices}"
            )
    return points, fix


def parse_prior(payload: Mapping[str, Any], default: bool) -> bool:
    """The payload's ``"prior"`` switch (the identity prior), ``default`` when absent."""
    prior = payload.get("prior", default)
    if not isinstance(prior, bool):
        raise EditRequestError(f"'prior' must be true or false, not {type(prior).__name__}")
    return prior


def _encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
    if not ok:  # pragma: no cover - OpenCV refuses only impossible arrays
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


@dataclasses.dataclass
class _Live:
    vertices: np.ndarray
    uvs: np.ndarray
    texture: np.ndarray | None  # None: the page textures the mesh with the drawing itself
    glb: bytes | None = None


class EditSession:
    """A drawing being annotated: validation, live fits, saving and export.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB drawing.
    points_path : where Save writes the points (``.json``); ``None``: saving is refused.
    out_dir : where Export writes the full fit; ``None``: export is refused.
    points : points to start from (e.g. read from ``points_path``).
    kumadori, kumadori_points, kumadori_points_path : the make-up sheet, its points and file.
    head : the generic head (default :func:`kabuki_jax.face.load_head`).
    prior : whether the page starts with the identity prior on (``kabuki-jax edit --prior``);
        each request may switch it (``"prior"``). The drawn outline only shapes a fit with it.
    """

    def __init__(
        self,
        image: np.ndarray,
        *,
        points_path: Path | None = None,
        out_dir: Path | None = None,
        points: FeaturePoints | None = None,
        kumadori: np.ndarray | None = None,
        kumadori_points: FeaturePoints | None = None,
        kumadori_points_path: Path | None = None,
        head: FaceModel | None = None,
        image_name: str = "drawing",
        prior: bool = False,
    ):
        self.image = np.ascontiguousarray(image[:, :, :3])
        self.image_size = (int(image.shape[1]), int(image.shape[0]))
        self.head = load_head() if head is None else head
        self.points_path = None if points_path is None else Path(points_path)
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.points = points
        self.kumadori = None if kumadori is None else np.ascontiguousarray(kumadori[:, :, :3])
        self.kumadori_points = kumadori_points
        self.kumadori_points_path = (
            None if kumadori_points_path is None else Path(kumadori_points_path)
        )
        self.image_name = image_name
        self.prior = bool(prior)
        self._lock = threading.Lock()
        self._fits: OrderedDict[int, _Live] = OrderedDict()
        self._next_id = 1
        self._confirmed: set[Path] = set()  # files this session may replace without asking
        self._last_fit = None
        self._image_png: bytes | None = None
        self._kumadori_png: bytes | None = None
        self._reference: tuple[bytes, dict[str, list[float]]] | None = None

    # ------------------------------------------------------------------ static content

    def image_png(self) -> bytes:
        if self._image_png is None:
            self._image_png = _encode_png(self.image)
        return self._image_png

    def kumadori_png(self) -> bytes:
        if self.kumadori is None:
            raise EditRequestError("this session has no Kumadori image (--kumadori)", status=404)
        if self._kumadori_png is None:
            self._kumadori_png = _encode_png(self.kumadori)
        return self._kumadori_png

    def reference(self) -> tuple[bytes, dict[str, list[float]]]:
        """A small frontal render of the generic head and its FDP pixels (the anchor guide)."""
        if self._reference is None:
            from ..render import render, view_camera

            v = np.asarray(self.head.vertices, np.float64)
            lo, hi = v.min(0), v.max(0)
            # Frame the face, not the whole head with its neck: the anchors are all on it.
            face = self.head.fdp_positions([a for a, _ in ANCHORS] + ["11.1", "10.9", "10.10"])
            centre = (face.min(0) + face.max(0)) / 2
            extent = (face.max(0) - face.min(0)) * 1.25
            extent[2] = hi[2] - lo[2]
            cam = view_camera("front", centre, extent, (240, 240), margin=0.02)
            img = render(v, self.head.faces, cam, vertex_colors=np.full((len(v), 3), 0.86))
            xy, _ = cam.project(self.head.fdp_positions(self.head.fdp_names))
            where = {
                n: [float(a), float(b)] for n, (a, b) in zip(self.head.fdp_names, xy, strict=True)
            }
            self._reference = (_encode_png(img), where)
        return self._reference

    def state(self) -> dict[str, Any]:
        """What the page needs to start: sizes, names, anchors, the starting points."""
        ref = self.reference()[1]
        fdps = [
            {
                "name": n,
                "description": FDP_TABLE[n].description if n in FDP_TABLE else n,
                "side": FDP_TABLE[n].side if n in FDP_TABLE else "centre",
            }
            for n in self.head.fdp_names
        ]
        kumadori = None
        if self.kumadori is not None:
            kumadori = {
                "size": [int(self.kumadori.shape[1]), int(self.kumadori.shape[0])],
                "points": None if self.kumadori_points is None else self.kumadori_points.as_dict(),
                "points_file": None
                if self.kumadori_points_path is None
                else self.kumadori_points_path.name,
            }
        return {
            "image": {"name": self.image_name, "size": list(self.image_size)},
            "anchors": [{"name": n, "hint": hint, "reference_xy": ref[n]} for n, hint in ANCHORS],
            "reference_size": [240, 240],
            "fdps": fdps,
            "n_vertices": int(self.head.vertices.shape[0]),
            "points": None if self.points is None else self.points.as_dict(),
            "points_file": None if self.points_path is None else self.points_path.name,
            "out_dir": None if self.out_dir is None else self.out_dir.name,
            "fixable": list(_fitting.FIXABLE_PARAMETERS),
            "min_points": MIN_POINTS,
            "prior": self.prior,
            "kumadori": kumadori,
        }

    # ------------------------------------------------------------------------ fitting

    def _parse(self, payload: Any) -> tuple[FeaturePoints, dict[str, float]]:
        return parse_points_payload(
            payload, image_size=self.image_size, n_vertices=int(self.head.vertices.shape[0])
        )

    def refit(self, payload: Any) -> dict[str, Any]:
        """Registration + deformation for the posted points; the markers' new places.

        Returns the projection of every FDP (and extra point) of the fitted head, which of
        them the drawing's view hides, the pose, per-point errors, timings and the id of the
        fit's GLB (:meth:`glb`). ``"outline_error_px"`` holds each drawn outline point's
        distance to the head's occluding contour after the prior fit (empty without the prior
        or an outline: the RBF alone does not use the outline).
        """
        points, fix = self._parse(payload)
        prior = parse_prior(payload, self.prior)
        with self._lock:
            t0 = time.perf_counter()
            try:
                fit = _fitting.fit_live(self.image, points, head=self.head, fix=fix, prior=prior)
            except (KabukiInputError, ValueError) as e:
                raise EditRequestError(str(e).splitlines()[0], status=422) from None
            t_fit = time.perf_counter() - t0
            result, uvs = self._describe(fit)
            fit_id = self._remember(fit, uvs)
            self._last_fit = fit
        result["fit"] = fit_id
        result["timing_ms"] = {
            "fit": 1e3 * t_fit,
            "total": 1e3 * (time.perf_counter() - t0),
            **{k: 1e3 * v for k, v in fit.timings.items()},
        }
        return result

    def warm_up(self, prior: bool | None = None) -> None:
        """Compile the live fit once (tens of seconds on a CPU) on the head's own frontal
        projection, so that the user's first refit takes the warm path.

        ``prior`` (default: the session's): also compile the identity-prior fit, with an
        outline (the anchors' box), the path a drag takes once the outline is drawn.
        """
        names = [a for a, _ in ANCHORS]
        p = np.asarray(self.head.fdp_positions(names), np.float64)
        w, h = self.image_size
        span = max(float(np.ptp(p[:, 0])), float(np.ptp(p[:, 1])))
        s = 0.4 * min(w, h) / span
        xy = np.stack([w / 2 + s * p[:, 0], h / 2 - s * (p[:, 1] - p[:, 1].mean())], axis=1)
        lo, hi = xy.min(0) - 10, xy.max(0) + 10
        box = np.clip([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], 0, [w, h])
        runs = [(FeaturePoints(tuple(names), xy), False)]
        if self.prior if prior is None else prior:
            runs.append((FeaturePoints(tuple(names), xy, outline=box), True))
        for points, with_prior in runs:
            with self._lock:
                fit = _fitting.fit_live(
                    self.image, points, head=self.head, fix={}, prior=with_prior
                )
                self._describe(fit)

    def _describe(self, fit) -> tuple[dict[str, Any], np.ndarray]:
        from ..camera import Pose
        from ..render import camera_from_pose, points_visible, rasterize

        pose = fit.pose
        verts = np.asarray(fit.vertices, np.float64)
        m = np.asarray(pose.matrix(), np.float64)
        sc = float(pose.scale)
        t = np.asarray(pose.t, np.float64)
        # The editor's camera is orthographic (the pipeline's default): pixel = P @ [p, 1].
        proj = np.stack([np.append(sc * m[0], t[0]), np.append(-sc * m[1], t[1])])
        xy = verts @ proj[:, :3].T + proj[:, 3]
        # Visibility in a z-buffer of bounded size: the same pose, scaled down.
        k = min(1.0, _VISIBILITY_SIDE / max(self.image_size))
        small = Pose(np.asarray(pose.rotvec), t * k, sc * k)
        size = (max(1, round(self.image_size[0] * k)), max(1, round(self.image_size[1] * k)))
        cam = camera_from_pose(small, size)
        raster = rasterize(verts, self.head.faces, cam, backface_culling=True)
        # Depth only, with 2% of the head's size as slack: FDPs sit in creases (eye corners,
        # lip corners) whose own faces are edge-on, which a front-face test would call hidden.
        slack = _HIDDEN_SLACK * float(np.linalg.norm(np.ptp(verts, axis=0)))
        seen = points_visible(verts, raster.depth, cam, tol=slack)
        names = self.head.fdp_names
        idx = np.asarray([self.head.fdp[n] for n in names])
        fdps = {
            n: {"xy": [float(xy[i, 0]), float(xy[i, 1])], "visible": bool(seen[i])}
            for n, i in zip(names, idx, strict=True)
        }
        extra = {e.name: [float(xy[e.vertex, 0]), float(xy[e.vertex, 1])] for e in fit.points.extra}
        yaw, pitch, roll = (float(a) for a in np.asarray(pose.yaw_pitch_roll_deg()))
        # FaceFit.point_errors_px, in NumPy: eager JAX on (n,) arrays would compile afresh for
        # every new number of points, i.e. on each point the user places.
        err = np.linalg.norm(xy[np.asarray(fit.vertex_index)] - fit.image_points, axis=1)
        errors = {n: float(e) for n, e in zip(fit.names, err, strict=True)}
        reg_err = np.asarray(fit.registration.errors)[: len(fit.names)]
        summary = {
            "fdps": fdps,
            "projection": proj.tolist(),
            "extra": extra,
            "pose": {
                "yaw_deg": yaw,
                "pitch_deg": pitch,
                "roll_deg": roll,
                "tx": float(t[0]),
                "ty": float(t[1]),
                "scale": float(pose.scale),
            },
            "registration_rms_px": float(fit.registration.rms),
            "registration_error_px": {n: float(e) for n, e in zip(fit.names, reg_err, strict=True)},
            "fit_error_px": errors,
            "levels": 0 if fit.deformation is None else int(fit.deformation.rbf.n_levels),
            "prior": fit.identity is not None,
            "outline_error_px": []
            if fit.identity is None
            else np.asarray(fit.identity.outline_errors_px, np.float64).tolist(),
        }
        return summary, self._projective_uvs(fit, seen)

    def _projective_uvs(self, fit, seen: np.ndarray) -> np.ndarray:
        """The drawing as texture by projection (v up), by the bake's rules at the vertices
        (:func:`kabuki_jax.texture.drawing_sources`): hidden vertices and those outside the
        face region take their mirror's pixel, or one of the skin tone, as do the neck's."""
        from .. import texture as tex

        w, h = self.image_size
        p = tex.drawing_sources(
            np.asarray(fit.vertices, np.float64),
            self.head.faces,
            fit.pose,
            self.image,
            seen,
            mirror=self.head.mirror,
            face_region=tex.FaceRegion(outline=fit.points.outline),
        )
        return np.stack([p[:, 0] / w, 1.0 - p[:, 1] / h], axis=1).astype(np.float32)

    def _remember(self, fit, uvs: np.ndarray) -> int:
        fit_id = self._next_id
        self._next_id += 1
        self._fits[fit_id] = _Live(np.asarray(fit.vertices, np.float32), uvs, None)
        while len(self._fits) > _KEEP_FITS:
            self._fits.popitem(last=False)
        return fit_id

    def neutral_glb(self) -> bytes:
        """The generic head, untextured: the 3D view before the first fit."""
        if 0 not in self._fits:
            v = np.asarray(self.head.vertices, np.float32)
            grey = np.full((4, 4, 3), 215, np.uint8)
            self._fits[0] = _Live(v, np.asarray(self.head.uvs, np.float32), grey)
            self._fits.move_to_end(0, last=False)
        return self.glb(0)

    def glb(self, fit_id: int) -> bytes:
        """The GLB of a recent fit: its vertices, the head's faces, the drawing projected."""
        with self._lock:
            live = self._fits.get(fit_id)
            if live is None:
                raise EditRequestError(f"no recent fit {fit_id}", status=404)
            if live.glb is None:
                live.glb = _glb(live.vertices, self.head.faces, live.uvs, live.texture)
            return live.glb

    # ---------------------------------------------------------------------- writing

    def _may_write(self, path: Path, overwrite: Any, what: str) -> None:
        if not isinstance(overwrite, bool):
            raise EditRequestError("'overwrite' must be true or false")
        if os.path.lexists(path) and path not in self._confirmed and not overwrite:
            raise EditRequestError(
                f"{path.name} exists; replace it?", status=409, exists=True, what=what
            )

    def save(self, payload: Any) -> dict[str, Any]:
        """Write the points as ``kabuki-jax fit`` reads them (atomically; asks before replacing).

        The held pose parameters and the prior switch are not part of the points format; the
        reply lists them as the ``fit`` options that reproduce them (``--fix``, ``--prior``).
        """
        if self.points_path is None:
            raise EditRequestError("no points file for this session (--points)", status=409)
        points, fix = self._parse(payload)
        prior = parse_prior(payload, self.prior)
        overwrite = payload.get("overwrite", False)
        self._may_write(self.points_path, overwrite, "points")
        with self._lock:
            try:
                write_points(self.points_path, points)
            except (KabukiInputError, OSError) as e:
                raise EditRequestError(f"could not write the points: {e}", status=500) from None
            self._confirmed.add(self.points_path)
            self.points = points
        return {
            "saved": str(self.points_path),
            "n_points": len(points.names) + len(points.extra),
            "fit_args": [f"--fix {k}={v:.6g}" for k, v in fix.items()]
            + ([] if prior else ["--no-prior"]),  # `fit` fits the prior by default
        }

    def export(self, payload: Any) -> dict[str, Any]:
        """The full fit (texture and make-up) written into the output directory."""
        from ..export import OUTPUT_FILES, export_fit
        from ..pipeline import KumadoriInput

        if self.out_dir is None:
            raise EditRequestError("no output directory for this session (--out)", status=409)
        if not isinstance(payload, Mapping):
            raise EditRequestError("the request must be a JSON object")
        points, fix = self._parse({k: v for k, v in payload.items() if k != "kumadori"})
        prior = parse_prior(payload, self.prior)
        overwrite = payload.get("overwrite", False)
        kumadori = None
        if payload.get("kumadori") is not None:
            kpts = self._parse_kumadori(payload["kumadori"])
            kumadori = KumadoriInput(self.kumadori, kpts)
        if not isinstance(overwrite, bool):
            raise EditRequestError("'overwrite' must be true or false")
        clash = [n for n in OUTPUT_FILES if os.path.lexists(self.out_dir / n)]
        if clash and not overwrite and self.out_dir not in self._confirmed:
            raise EditRequestError(
                f"{self.out_dir.name}/ already holds {', '.join(clash[:3])}"
                + (" ..." if len(clash) > 3 else "")
                + "; replace?",
                status=409,
                exists=True,
                what="export",
            )
        with self._lock:
            t0 = time.perf_counter()
            try:
                fit = _fitting.fit_full(
                    self.image, points, head=self.head, fix=fix, prior=prior, kumadori=kumadori
                )
                export_fit(fit, self.out_dir, overwrite=True)
            except OutputExistsError as e:  # pragma: no cover - checked above
                raise EditRequestError(str(e), status=409) from None
            except (KabukiInputError, ValueError, OSError) as e:
                raise EditRequestError(str(e).splitlines()[0], status=422) from None
            self._confirmed.add(self.out_dir)
        return {
            "exported": str(self.out_dir),
            "files": list(OUTPUT_FILES),
            "seconds": time.perf_counter() - t0,
        }

    # ----------------------------------------------------------------------- Kumadori

    def _parse_kumadori(self, payload: Any) -> FeaturePoints:
        if self.kumadori is None:
            raise EditRequestError("this session has no Kumadori image (--kumadori)", status=404)
        size = (int(self.kumadori.shape[1]), int(self.kumadori.shape[0]))
        points, fix = parse_points_payload(
            payload,
            image_size=size,
            n_vertices=int(self.head.vertices.shape[0]),
            source="kumadori request",
        )
        if fix:
            raise EditRequestError("the Kumadori points take no 'fix'")
        if "prior" in payload:
            raise EditRequestError("the Kumadori points take no 'prior' (the drawing's fit has it)")
        return points

    def kumadori_suggest(self, payload: Any) -> dict[str, Any]:
        """Where every FDP of the fitted face lands on the make-up sheet (paper §4).

        The fitted face's FDPs in the frontal parameterisation (x, y) are carried onto the
        sheet by the least-squares similarity through the points placed so far (two or more),
        or, before that, by fitting their box into the sheet.
        """
        if self.kumadori is None:
            raise EditRequestError("this session has no Kumadori image (--kumadori)", status=404)
        if not isinstance(payload, Mapping) or not isinstance(payload.get("points", {}), Mapping):
            raise EditRequestError("the request must be an object with 'points'")
        placed = payload.get("points", {})
        w, h = int(self.kumadori.shape[1]), int(self.kumadori.shape[0])
        verts = self.head.vertices if self._last_fit is None else self._last_fit.vertices
        face = np.asarray(self.head.regions["face_part"])
        names = [n for n in self.head.fdp_names if face[self.head.fdp[n]]]
        uv = np.asarray(self.head.fdp_positions(names, np.asarray(verts)), np.float64)[:, :2]
        uv[:, 1] *= -1  # model y up → sheet y down
        known = []
        for n, xy in placed.items():
            if n in names:
                x, y = _number(xy[0], f"points[{n!r}][0]"), _number(xy[1], f"points[{n!r}][1]")
                known.append((names.index(n), x, y))
        if len(known) >= 2:
            src = uv[[i for i, _, _ in known]]
            dst = np.asarray([[x, y] for _, x, y in known])
            a = _similarity(src, dst)
        else:
            lo, hi = uv.min(0), uv.max(0)
            s = 0.9 * min(w / (hi[0] - lo[0]), h / (hi[1] - lo[1]))
            c = (lo + hi) / 2
            a = np.array([[s, 0, w / 2 - s * c[0]], [0, s, h / 2 - s * c[1]]])
        xy = uv @ a[:, :2].T + a[:, 2]
        xy = np.clip(xy, 0, [w, h])
        return {"fdps": {n: [float(p[0]), float(p[1])] for n, p in zip(names, xy, strict=True)}}

    def kumadori_save(self, payload: Any) -> dict[str, Any]:
        """Write the make-up sheet's points (atomically; asks before replacing)."""
        if self.kumadori_points_path is None:
            raise EditRequestError("no Kumadori points file (--kumadori-points)", status=409)
        overwrite = payload.get("overwrite", False) if isinstance(payload, Mapping) else False
        points = self._parse_kumadori(
            {k: v for k, v in payload.items() if k != "overwrite"}
            if isinstance(payload, Mapping)
            else payload
        )
        self._may_write(self.kumadori_points_path, overwrite, "kumadori")
        with self._lock:
            write_points(self.kumadori_points_path, points)
            self._confirmed.add(self.kumadori_points_path)
            self.kumadori_points = points
        return {"saved": str(self.kumadori_points_path), "n_points": len(points.names)}

    def kumadori_preview(self, payload: Any) -> dict[str, Any]:
        """The make-up mapped onto the current fit through the MRBF (paper §4), as a GLB id."""
        from .. import texture as tex

        points = self._parse_kumadori(payload)
        with self._lock:
            if self._last_fit is None:
                raise EditRequestError("fit the drawing first (place the anchors)", status=409)
            fit = self._last_fit
            t0 = time.perf_counter()
            try:
                kmap = tex.map_kumadori(
                    np.asarray(fit.vertices, np.float32),
                    self.head.fdp,
                    points,
                    region=self.head.regions["face_part"],
                )
                texture = tex.bake_kumadori(
                    np.asarray(fit.vertices, np.float64),
                    self.head.faces,
                    self.head.uvs,
                    kmap,
                    self.kumadori,
                    base="white",
                    size=512,
                )
            except (KabukiInputError, ValueError) as e:
                raise EditRequestError(str(e).splitlines()[0], status=422) from None
            fit_id = self._next_id
            self._next_id += 1
            self._fits[fit_id] = _Live(
                np.asarray(fit.vertices, np.float32),
                np.asarray(self.head.uvs, np.float32),
                np.ascontiguousarray(texture[:, :, :3]),
            )
            while len(self._fits) > _KEEP_FITS:
                self._fits.popitem(last=False)
        return {"fit": fit_id, "seconds": time.perf_counter() - t0}


def _similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 2×3 least-squares similarity (rotation, uniform scale, shift) taking src to dst."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    zs = a[:, 0] + 1j * a[:, 1]
    zd = b[:, 0] + 1j * b[:, 1]
    k = np.vdot(zs, zd) / max(np.vdot(zs, zs).real, 1e-12)
    r = np.array([[k.real, -k.imag], [k.imag, k.real]])
    return np.concatenate([r, (md - r @ ms)[:, None]], axis=1)


def _glb(
    vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, texture: np.ndarray | None
) -> bytes:
    import trimesh
    from PIL import Image

    image = None if texture is None else Image.fromarray(texture)
    visual = trimesh.visual.TextureVisuals(uv=uvs, image=image)
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.asarray(faces), visual=visual, process=False)
    buf = io.BytesIO()
    mesh.export(buf, file_type="glb")
    return buf.getvalue()
