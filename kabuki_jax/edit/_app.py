"""The editor's ASGI app (Starlette): the page, its static files, and a small JSON API.

Security model (issue 11): the server binds 127.0.0.1 only; every URL starts with a random
token (``/<token>/...``), checked in constant time before any routing, so that no other page
or local user without the URL can talk to it; the ``Host`` header must name the loopback
address (no DNS rebinding). Static files are read once, from a fixed list, into memory: no part
of a request path is ever joined to a filesystem path. Bodies are size-limited before parsing
and every payload is validated by :mod:`._session`.
"""

from __future__ import annotations

import hmac
import secrets
from collections.abc import Awaitable, Callable
from importlib import resources
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route
from starlette.types import ASGIApp

from ._session import MAX_BODY_BYTES, EditRequestError, EditSession, parse_json_body

__all__ = ["STATIC_FILES", "create_app", "new_token"]

#: Every file the app serves besides the API, by URL name → (package file, content type).
STATIC_FILES: dict[str, tuple[str, str]] = {
    "index.html": ("index.html", "text/html; charset=utf-8"),
    "edit.css": ("../frontend/edit.css", "text/css; charset=utf-8"),
    "kabuki_edit.js": ("kabuki_edit.js", "text/javascript; charset=utf-8"),
    "three-LICENSE.txt": ("vendor/three/LICENSE", "text/plain; charset=utf-8"),
}

_SECURITY_HEADERS = {
    "cache-control": "no-store",
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "x-frame-options": "DENY",
    # Same-origin only: no CDN, no inline script; blob: for the GLB and drawing textures.
    "content-security-policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; "
        "img-src 'self' blob: data:; connect-src 'self' blob: data:; "
        "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'none'"
    ),
}


def new_token() -> str:
    """A fresh URL token: 128 random bits, URL-safe."""
    return secrets.token_urlsafe(16)


def _load_static() -> dict[str, tuple[bytes, str]]:
    root = resources.files("kabuki_jax.edit") / "static"
    return {name: ((root / rel).read_bytes(), ctype) for name, (rel, ctype) in STATIC_FILES.items()}


def _error(status: int, message: str, **extra: Any) -> JSONResponse:
    return JSONResponse({"error": message, **extra}, status_code=status, headers=_SECURITY_HEADERS)


class _Guard:
    """ASGI middleware: loopback Host, the token prefix, GET/POST only, bounded bodies."""

    def __init__(self, app: ASGIApp, token: str, allowed_hosts: frozenset[str] | None):
        self.app = app
        self.prefix = f"/{token}".encode()
        self.allowed_hosts = allowed_hosts

    async def __call__(self, scope, receive, send):
        if scope["type"] == "lifespan":
            return await self.app(scope, receive, send)
        if scope["type"] != "http":  # websockets are not used (uvicorn runs with ws="none")
            return await send({"type": "websocket.close", "code": 1008})
        headers = dict(scope.get("headers") or [])
        host = headers.get(b"host", b"").decode("latin-1").lower()
        if self.allowed_hosts is not None and host not in self.allowed_hosts:
            return await _error(403, "forbidden host")(scope, receive, send)
        raw = scope.get("raw_path") or scope["path"].encode()
        raw = raw.split(b"?", 1)[0]
        head, sep, rest = raw[1:].partition(b"/")
        if not (sep and hmac.compare_digest(b"/" + head, self.prefix)):
            return await _error(403, "missing or wrong token")(scope, receive, send)
        if scope["method"] not in ("GET", "POST", "HEAD"):
            return await _error(405, "method not allowed")(scope, receive, send)
        length = headers.get(b"content-length")
        if length is not None:
            try:
                too_big = int(length) > MAX_BODY_BYTES
            except ValueError:
                return await _error(400, "bad Content-Length")(scope, receive, send)
            if too_big:
                return await _error(413, f"request body over {MAX_BODY_BYTES} bytes")(
                    scope, receive, send
                )
        scope = dict(scope)
        scope["path"] = "/" + rest.decode("latin-1")
        scope["raw_path"] = b"/" + rest
        return await self.app(scope, receive, send)


async def _read_body(request: Request) -> bytes:
    """The body, refusing it as soon as it passes the limit (chunked uploads included)."""
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_BODY_BYTES:
            raise EditRequestError(f"request body over {MAX_BODY_BYTES} bytes", status=413)
        chunks.append(chunk)
    return b"".join(chunks)


Handler = Callable[[Any], Any]


def _json_endpoint(method: Handler) -> Callable[[Request], Awaitable[Response]]:
    """POST endpoint: body → validated JSON → session method (in a thread) → JSON reply."""

    async def endpoint(request: Request) -> Response:
        ctype = request.headers.get("content-type", "").split(";")[0].strip()
        if ctype != "application/json":
            return _error(415, "the request must be application/json")
        try:
            payload = parse_json_body(await _read_body(request))
            reply = await run_in_threadpool(method, payload)
        except EditRequestError as e:
            return _error(e.status, e.message, **e.extra)
        return JSONResponse(reply, headers=_SECURITY_HEADERS)

    return endpoint


def create_app(session: EditSession, token: str, *, port: int | None = None) -> ASGIApp:
    """The editor app for ``session`` (an ASGI app); every URL must start with ``/<token>/``.

    ``port``: when given, only ``Host: 127.0.0.1:<port>`` and ``localhost:<port>`` are served
    (the running server); without it any Host is accepted (in-process tests).
    """
    static = _load_static()
    hosts = None
    if port is not None:
        hosts = frozenset({f"127.0.0.1:{port}", f"localhost:{port}"})

    async def index(request: Request) -> Response:
        body, ctype = static["index.html"]
        return Response(body, media_type=ctype, headers=_SECURITY_HEADERS)

    async def static_file(request: Request) -> Response:
        entry = static.get(request.path_params["name"])
        if entry is None:
            return _error(404, "no such file")
        return Response(entry[0], media_type=entry[1], headers=_SECURITY_HEADERS)

    def _png(getter: Callable[[], bytes]):
        async def endpoint(request: Request) -> Response:
            try:
                data = await run_in_threadpool(getter)
            except EditRequestError as e:
                return _error(e.status, e.message)
            return Response(data, media_type="image/png", headers=_SECURITY_HEADERS)

        return endpoint

    async def state(request: Request) -> Response:
        return JSONResponse(await run_in_threadpool(session.state), headers=_SECURITY_HEADERS)

    async def glb(request: Request) -> Response:
        fit_id = request.path_params["fit_id"]
        try:
            data = await run_in_threadpool(
                session.neutral_glb if fit_id == 0 else (lambda: session.glb(fit_id))
            )
        except EditRequestError as e:
            return _error(e.status, e.message)
        return Response(data, media_type="model/gltf-binary", headers=_SECURITY_HEADERS)

    routes = [
        Route("/", index, methods=["GET"]),
        Route("/static/{name}", static_file, methods=["GET"]),
        Route("/api/state", state, methods=["GET"]),
        Route("/api/image.png", _png(session.image_png), methods=["GET"]),
        Route("/api/kumadori.png", _png(session.kumadori_png), methods=["GET"]),
        Route("/api/reference.png", _png(lambda: session.reference()[0]), methods=["GET"]),
        Route("/api/fit/{fit_id:int}.glb", glb, methods=["GET"]),
        Route("/api/refit", _json_endpoint(session.refit), methods=["POST"]),
        Route("/api/save", _json_endpoint(session.save), methods=["POST"]),
        Route("/api/export", _json_endpoint(session.export), methods=["POST"]),
        Route("/api/kumadori/suggest", _json_endpoint(session.kumadori_suggest), methods=["POST"]),
        Route("/api/kumadori/save", _json_endpoint(session.kumadori_save), methods=["POST"]),
        Route("/api/kumadori/preview", _json_endpoint(session.kumadori_preview), methods=["POST"]),
    ]

    async def not_found(request: Request, exc: Exception) -> Response:
        return _error(getattr(exc, "status_code", 404), "not found")

    app = Starlette(routes=routes, exception_handlers={404: not_found, 405: not_found})
    return _Guard(app, token, hosts)
