"""Writing a fitted face: textured GLB, OBJ + MTL + PNG, fit.json and preview renders.

Every file is staged and moved into place only when all of them have been written
(:func:`kabuki_jax.io.staged_outputs`), so a failed or interrupted run never leaves half an
output, and existing outputs are kept unless ``overwrite`` is given.
"""

from __future__ import annotations

import io as _io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .io import atomic_path, staged_outputs, write_image, write_json
from .pipeline import FaceFit
from .render import render, view_camera

__all__ = [
    "GEOMETRY_FILES",
    "MIN_PREVIEW_SIZE",
    "OUTPUT_FILES",
    "PREVIEW_VIEWS",
    "export_fit",
    "fit_summary",
    "preview",
    "to_trimesh",
    "write_obj",
]

PREVIEW_VIEWS = ("front", "three_quarter", "side")
OUTPUT_FILES = (
    "face.glb",
    "face.obj",
    "face.mtl",
    "texture.png",
    "fit.json",
    *(f"preview_{v}.png" for v in PREVIEW_VIEWS),
)
#: What a geometry-only export writes (no drawing, or no texture asked for).
GEOMETRY_FILES = ("face.glb", "face.obj", "fit.json")
MIN_PREVIEW_SIZE = 16


#: Version of the ``fit.json`` layout; bumped when a field changes meaning.
FIT_JSON_VERSION = 2


def fit_summary(fit: FaceFit) -> dict[str, Any]:
    """The content of ``fit.json``: pose, levels, errors, FDPs, and the settings used.

    The settings are serialised from the settings Modules themselves (``to_json``), so the
    file always says what the fit ran with.
    """
    reg = fit.registration
    reg_err = np.asarray(reg.errors)[: len(fit.names)]
    summary = {
        "format": FIT_JSON_VERSION,
        "status": fit.status,
        "message": fit.message,
        "warnings": list(fit.warnings),
        "pose": {
            **pose_json(fit.pose),
            "registration_rms_px": float(reg.rms),
            "solver_steps": int(reg.num_steps),
        },
        "levels": fit.levels(),
        "head": fit.head.name or "makehuman",
        "units": "metres",
        "frame": "y up, face towards +z, subject's left at +x",
        "image_size": None
        if fit.image is None
        else [int(fit.image.shape[1]), int(fit.image.shape[0])],
        "view": fit.points.view,
        "given_points": list(fit.names),
        "registration_error_px": {n: float(e) for n, e in zip(fit.names, reg_err, strict=True)},
        "fit_error_px": fit.point_errors_px(),
        "fdps_3d": fit.fdps_3d(),
        "projected_fdps": fit.projected(),
        "settings": {
            "registration": fit.registration_settings.to_json(),
            "deformation": None
            if fit.deformation_settings is None
            else fit.deformation_settings.to_json(),
            "texture": None if fit.texture_settings is None else fit.texture_settings.to_json(),
            "kumadori": None if fit.kumadori_input is None else fit.kumadori_input.to_json(),
            "identity": _identity_json(fit),
        },
        "timings_s": dict(fit.timings),
    }
    views = getattr(fit, "views", ())  # a MultiViewFit: every view's pose and errors
    if views:
        summary["views"] = [v.to_json() for v in views]
    return summary


def pose_json(pose) -> dict[str, Any]:
    """A pose as ``fit.json`` records it (angles in degrees, pixels, camera kind)."""
    yaw, pitch, roll = (float(a) for a in np.asarray(pose.yaw_pitch_roll_deg()))
    focal = float(pose.focal)
    return {
        "yaw_deg": yaw,
        "pitch_deg": pitch,
        "roll_deg": roll,
        "rotvec": [float(a) for a in np.asarray(pose.rotvec)],
        "translation_px": [float(a) for a in np.asarray(pose.t)],
        "scale_px_per_unit": float(pose.scale),
        "camera": "perspective" if math.isfinite(focal) else "ortho",
        "focal_px": focal if math.isfinite(focal) else None,
    }


def _identity_json(fit: FaceFit) -> dict[str, Any] | None:
    """The identity prior's settings and outcome (``None``: the prior did not run)."""
    if fit.identity is None:
        return None
    s, idf = fit.identity_settings, fit.identity
    return {
        "rule": s.rule,
        "modes": int(np.asarray(idf.z).shape[0]),
        "point_noise_px": float(idf.noise_px),
        "landmark_std_m": float(s.landmark_std),
        "per_landmark": bool(s.per_landmark),
        "outline_points": len(fit.points.outline),
        "solver_steps": int(idf.num_steps),
    }


def _texture_or_grey(fit: FaceFit) -> np.ndarray:
    if fit.texture is not None:
        return np.ascontiguousarray(fit.texture)
    return np.full((8, 8, 3), 200, np.uint8)


def to_trimesh(fit: FaceFit) -> trimesh.Trimesh:
    """The reconstructed head as a textured trimesh (model frame: y up, face towards +z)."""
    return fit.head.to_trimesh(fit.vertices.astype(np.float32), texture=_texture_or_grey(fit))


def write_obj(
    path_obj: Path, path_mtl: Path | None, fit: FaceFit, texture_name: str | None
) -> None:
    """Wavefront OBJ with one material whose diffuse map is ``texture_name``.

    Written by hand rather than through trimesh so that the file names of the material and
    the texture are exactly the ones promised (trimesh invents its own). With ``path_mtl``
    ``None`` the OBJ has UVs but no material (a geometry-only export).
    """
    v = np.asarray(fit.vertices, np.float64)
    uv = np.asarray(fit.head.uvs, np.float64)
    f = np.asarray(fit.head.faces, np.int64) + 1
    buf = _io.StringIO()
    buf.write("# kabuki_jax reconstructed head: metres, y up, face towards +z\n")
    if path_mtl is not None:
        buf.write(f"mtllib {path_mtl.name}\nusemtl face\n")
    np.savetxt(buf, v, fmt="v %.7f %.7f %.7f")
    np.savetxt(buf, uv, fmt="vt %.7f %.7f")
    np.savetxt(buf, np.repeat(f, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    with atomic_path(path_obj) as tmp:
        Path(tmp).write_text(buf.getvalue(), encoding="utf-8")
    if path_mtl is None:
        return
    mtl = (
        "newmtl face\nKa 1.000 1.000 1.000\nKd 1.000 1.000 1.000\nKs 0.000 0.000 0.000\n"
        f"illum 1\nmap_Kd {texture_name}\n"
    )
    with atomic_path(path_mtl) as tmp:
        Path(tmp).write_text(mtl, encoding="utf-8")


def preview(fit: FaceFit, view: str, size: int = 768) -> np.ndarray:
    """A textured, shaded render of the reconstructed head from a named view."""
    v = np.asarray(fit.vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    cam = view_camera(view, (lo + hi) / 2, hi - lo, (size, size))
    return render(
        v, fit.head.faces, cam, uvs=fit.head.uvs, texture=_texture_or_grey(fit), ambient=0.45
    )


def export_fit(
    fit: FaceFit,
    out: str | Path,
    *,
    overwrite: bool = False,
    preview_size: int = 768,
    progress: Callable[[str], None] | None = None,
    geometry_only: bool = False,
) -> dict[str, Path]:
    """Write every output of a fit into ``out`` (see ``OUTPUT_FILES``); returns their paths.

    ``geometry_only`` writes ``GEOMETRY_FILES`` instead: the untextured mesh and ``fit.json``,
    no texture and no previews.

    Raises
    ------
    TypeError
        If ``fit`` is not a :class:`~kabuki_jax.pipeline.FaceFit`.
    ValueError
        If ``preview_size`` is not an integer of at least ``MIN_PREVIEW_SIZE`` pixels.
    OutputExistsError
        If an output exists in ``out`` and ``overwrite`` is false; nothing is written.
    """
    # Checked before staging: a bad argument found while rendering would waste the writes.
    if not isinstance(fit, FaceFit):
        raise TypeError(f"`fit` should be a FaceFit (from fit_drawing), not {type(fit).__name__}")
    if (
        isinstance(preview_size, bool)
        or not isinstance(preview_size, int | np.integer)
        or preview_size < MIN_PREVIEW_SIZE
    ):
        raise ValueError(
            f"`preview_size` should be an int ≥ {MIN_PREVIEW_SIZE} (pixels), got {preview_size!r}"
        )
    say = progress or (lambda _m: None)
    out = Path(out)
    if geometry_only:
        with staged_outputs(out, GEOMETRY_FILES, overwrite=overwrite) as st:
            say("writing face.glb, face.obj and fit.json")
            with atomic_path(st.path("face.glb")) as tmp:
                to_trimesh(fit).export(str(tmp), file_type="glb")
            write_obj(st.path("face.obj"), None, fit, None)
            write_json(st.path("fit.json"), fit_summary(fit))
        return {name: out / name for name in GEOMETRY_FILES}
    with staged_outputs(out, OUTPUT_FILES, overwrite=overwrite) as st:
        say("writing face.glb, face.obj and texture.png")
        tex = _texture_or_grey(fit)
        write_image(st.path("texture.png"), tex)
        with atomic_path(st.path("face.glb")) as tmp:
            to_trimesh(fit).export(str(tmp), file_type="glb")
        write_obj(st.path("face.obj"), st.path("face.mtl"), fit, "texture.png")
        write_json(st.path("fit.json"), fit_summary(fit))
        say("rendering previews")
        for view in PREVIEW_VIEWS:
            write_image(st.path(f"preview_{view}.png"), preview(fit, view, int(preview_size)))
    return {name: out / name for name in OUTPUT_FILES}
