"""The interactive editor: place and drag feature points with a live 3D fit (paper fig. 6).

``kabuki-jax edit IMAGE`` serves :func:`create_app` over an :class:`EditSession` on the
loopback interface; :mod:`kabuki_jax.widgets` shows the same front end in a notebook. The app
owns no fitting logic: it calls the pipeline through one adapter (``_fitting``).

Names are imported on first use, so that ``kabuki-jax --help`` never loads the server.
"""

import importlib

_EXPORTS = {
    "STATIC_FILES": "._app",
    "create_app": "._app",
    "new_token": "._app",
    "EditServer": "._server",
    "ANCHORS": "._session",
    "EditRequestError": "._session",
    "EditSession": "._session",
    "parse_points_payload": "._session",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'kabuki_jax.edit' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
