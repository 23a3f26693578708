"""Notebook widgets (anywidget): the point editor of ``kabuki-jax edit``, and a 3D face viewer.

Both run the editor's own front end (``kabuki_jax/edit/static/kabuki_edit.js``). The editor
talks to an :class:`kabuki_jax.edit.EditSession` in the kernel through widget messages instead
of HTTP, so it validates, fits and saves exactly as the web app does::

    import kabuki_jax as kj
    editor = kj.widgets.PointEditor(image, points)   # display it, click, drag
    editor.feature_points()                          # FeaturePoints, synced from the page
    kj.widgets.FaceViewer(fit)                       # orbit a FaceFit
"""

from __future__ import annotations

import io
from importlib import resources
from pathlib import Path
from typing import Any

import anywidget
import numpy as np
import traitlets

from .edit._session import EditRequestError, EditSession
from .io import FeaturePoints

__all__ = ["FaceViewer", "PointEditor"]

_EDIT = resources.files("kabuki_jax.edit")
_ESM = Path(str(_EDIT / "static" / "kabuki_edit.js"))
_CSS = Path(str(_EDIT / "frontend" / "edit.css"))


class PointEditor(anywidget.AnyWidget):
    """Place and drag the feature points of ``image`` in a notebook (paper fig. 6).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB drawing.
    points : points to start from (otherwise the guided anchors come first).
    points_path, out_dir : where Save and Export write (``None``: refused, with a message).
    head : the generic head (default :func:`kabuki_jax.face.load_head`).
    prior : start with the identity prior on (the drawn outline then shapes the fit).

    Attributes
    ----------
    points : dict, the points-file layout (``{"points": ..., "extra": ..., "outline": ...,
        "view": ..., "fix": ..., "prior": ...}``), updated from the page on every change.
    """

    _esm = _ESM
    _css = _CSS
    kind = traitlets.Unicode("editor").tag(sync=True)
    points = traitlets.Dict().tag(sync=True)

    def __init__(
        self,
        image: np.ndarray,
        points: FeaturePoints | None = None,
        *,
        points_path: str | Path | None = None,
        out_dir: str | Path | None = None,
        head=None,
        prior: bool = False,
        **kwargs: Any,
    ):
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] < 3 or image.dtype != np.uint8:
            raise ValueError(f"`image` should be an (H, W, 3) uint8 RGB array, got {image.shape}")
        if points is not None and not isinstance(points, FeaturePoints):
            raise ValueError(f"`points` should be FeaturePoints, not {type(points).__name__}")
        self.session = EditSession(
            image,
            points=points,
            points_path=None if points_path is None else Path(points_path),
            out_dir=None if out_dir is None else Path(out_dir),
            head=head,
            prior=prior,
        )
        initial = {} if points is None else points.as_dict()
        super().__init__(points=initial, **kwargs)
        self.on_msg(self._handle)

    def feature_points(self) -> FeaturePoints:
        """The current points, checked as a points file is (raises for too few points)."""
        from .edit._session import parse_points_payload

        body = {k: v for k, v in self.points.items() if k != "fix"}
        pts, _ = parse_points_payload(
            body,
            image_size=self.session.image_size,
            n_vertices=int(self.session.head.vertices.shape[0]),
        )
        return pts

    def request(self, name: str, payload: Any) -> tuple[int, Any, bytes | None]:
        """Answer one front-end request: (status, JSON body, optional binary buffer)."""
        s = self.session
        posts = {
            "refit": s.refit,
            "save": s.save,
            "export": s.export,
            "kumadori/suggest": s.kumadori_suggest,
            "kumadori/save": s.kumadori_save,
            "kumadori/preview": s.kumadori_preview,
        }
        try:
            if name == "state":
                return 200, s.state(), None
            if name == "png/image":
                return 200, {}, s.image_png()
            if name == "png/reference":
                return 200, {}, s.reference()[0]
            if name == "png/kumadori":
                return 200, {}, s.kumadori_png()
            if name == "glb":
                fit = payload.get("fit") if isinstance(payload, dict) else None
                if isinstance(fit, bool) or not isinstance(fit, int):
                    raise EditRequestError("'fit' must be an integer id")
                return 200, {}, s.neutral_glb() if fit == 0 else s.glb(fit)
            if name in posts:
                return 200, posts[name](payload), None
            raise EditRequestError(f"unknown request {name!r}", status=404)
        except EditRequestError as e:
            return e.status, {"error": e.message, **e.extra}, None

    def _handle(self, _widget, content, _buffers) -> None:
        if not isinstance(content, dict) or "id" not in content:
            return
        status, body, buf = self.request(str(content.get("name")), content.get("payload"))
        self.send(
            {"id": content["id"], "status": status, "body": body},
            buffers=None if buf is None else [buf],
        )


class FaceViewer(anywidget.AnyWidget):
    """Orbit a fitted face (a :class:`kabuki_jax.FaceFit`) in the notebook, with its texture."""

    _esm = _ESM
    _css = _CSS
    kind = traitlets.Unicode("viewer").tag(sync=True)
    glb = traitlets.Bytes().tag(sync=True)

    def __init__(self, fit, **kwargs: Any):
        super().__init__(glb=_fit_glb(fit), **kwargs)

    def show(self, fit) -> None:
        """Replace the face shown."""
        self.glb = _fit_glb(fit)


def _fit_glb(fit) -> bytes:
    from .export import to_trimesh
    from .pipeline import FaceFit

    if not isinstance(fit, FaceFit):
        raise ValueError(f"`fit` should be a FaceFit (from fit_drawing), not {type(fit).__name__}")
    buf = io.BytesIO()
    to_trimesh(fit).export(buf, file_type="glb")
    return buf.getvalue()
