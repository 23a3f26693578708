"""Running the editor app: uvicorn on 127.0.0.1, a random free port, a random token."""

from __future__ import annotations

import socket
import threading

from ._app import create_app, new_token
from ._session import EditSession

__all__ = ["EditServer"]


class EditServer:
    """The editor for ``session``, bound to a free loopback port (chosen by the system).

    The socket is bound and listening here, before uvicorn starts, so the port in :attr:`url`
    is the one served, no other process can take it in between, and a browser opened at once
    waits for the server instead of being refused.
    """

    def __init__(self, session: EditSession, *, token: str | None = None):
        import uvicorn

        self.session = session
        self.token = token or new_token()
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.listen(64)  # connections made before uvicorn runs wait in the backlog
        self.port = int(self.socket.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}/{self.token}/"
        self.app = create_app(session, self.token, port=self.port)
        config = uvicorn.Config(
            self.app,
            log_level="warning",
            ws="none",
            lifespan="off",
            access_log=False,
            limit_concurrency=64,
            timeout_keep_alive=30,
        )
        self.server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    def serve_forever(self) -> None:
        """Serve until Ctrl-C (uvicorn's own signal handling)."""
        self.server.run(sockets=[self.socket])

    def start(self) -> EditServer:
        """Serve in a background thread (tests, notebooks); stop with :meth:`stop`."""
        self.server.config.install_signal_handlers = False  # uvicorn < 0.29
        self._thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.socket]}, daemon=True
        )
        self._thread.start()
        while not self.server.started and self._thread.is_alive():
            self._thread.join(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(10)
        self.socket.close()
