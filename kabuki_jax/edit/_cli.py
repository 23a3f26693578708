"""``kabuki-jax edit``: place and drag the feature points of a drawing in the browser."""

from __future__ import annotations

import argparse
import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

__all__ = ["add_parser", "run", "session_from_args"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``edit`` subcommand to the ``kabuki-jax`` parser (cheap: imports nothing)."""
    p = subparsers.add_parser(
        "edit",
        help="place and drag feature points in the browser, with a live 3D fit",
        description=(
            "Start a local web app to click the feature points of a drawing (a few anchors "
            "first, then every MPEG-4 point at the registered head's projection), drag them "
            "with a live 3D view of the fit, hold pose parameters, save the points file that "
            "'kabuki-jax fit' reads, and export the full fit. Serves 127.0.0.1 only, on a "
            "random port, behind a random token in the URL. Stop it with Ctrl-C."
        ),
    )
    p.add_argument("image", type=Path, help="the drawing (PNG, JPEG, TIFF, ...)")
    p.add_argument(
        "--points",
        type=Path,
        help="points file to load (if it exists) and save (default: IMAGE's name + .points.json)",
    )
    p.add_argument("--kumadori", type=Path, help="a Kumadori make-up image (the Kumadori tab)")
    p.add_argument(
        "--kumadori-points",
        type=Path,
        help="the make-up image's points file (default: its name + .points.json)",
    )
    p.add_argument(
        "--out", type=Path, help="where Export writes the full fit (default: IMAGE's name + _fit)"
    )
    p.add_argument(
        "--prior",
        action="store_true",
        help="start with the identity prior on (as 'fit --prior'): the drawn outline then "
        "shapes the fit; the page can switch it",
    )
    p.add_argument("--no-browser", action="store_true", help="only print the URL")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    return p


def _default_points(image: Path) -> Path:
    return image.with_name(image.stem + ".points.json")


def _load_points(path: Path, size: tuple[int, int]):
    from ..io import KabukiInputError, read_points

    if path.suffix.lower() != ".json":
        raise KabukiInputError(f"{path}: the editor saves JSON points files; use a .json name")
    if not path.exists():
        return None
    return read_points(path, image_size=size)


def session_from_args(args: argparse.Namespace):
    """The :class:`EditSession` that ``kabuki-jax edit ARGS`` serves (files read, checked).

    Raises ``KabukiInputError`` for unreadable images or points files and bad combinations.
    """
    from ..io import KabukiInputError, read_image
    from ._session import EditSession

    if args.kumadori_points is not None and args.kumadori is None:
        raise KabukiInputError("--kumadori-points needs --kumadori (the make-up image)")
    image = read_image(args.image)
    size = (int(image.shape[1]), int(image.shape[0]))
    points_path = args.points or _default_points(args.image)
    points = _load_points(points_path, size)
    kimg = kpts = kpath = None
    if args.kumadori is not None:
        kimg = read_image(args.kumadori)
        kpath = args.kumadori_points or _default_points(args.kumadori)
        kpts = _load_points(kpath, (int(kimg.shape[1]), int(kimg.shape[0])))
    out = args.out or args.image.with_name(args.image.stem + "_fit")
    if out.exists() and not out.is_dir():
        raise KabukiInputError(f"{out}: output path exists and is not a directory")
    return EditSession(
        image,
        points_path=points_path,
        out_dir=out,
        points=points,
        kumadori=kimg,
        kumadori_points=kpts,
        kumadori_points_path=kpath,
        image_name=args.image.name,
        prior=args.prior,
    )


def run(args: argparse.Namespace, say: Callable[[str], None]) -> None:
    """Serve the editor until Ctrl-C. User errors raise ``KabukiInputError`` before serving."""
    from ..io import KabukiInputError

    try:
        from ._server import EditServer
    except ImportError as e:  # the optional server dependencies
        raise KabukiInputError(
            f"the editor needs Starlette and uvicorn ({e}); pip install 'kabuki-jax[edit]'"
        ) from None
    say("loading the drawing and the head")
    session = session_from_args(args)
    server = EditServer(session)
    # Compile the fit while the user finds the first anchor: the first drag is then fast.
    warm = threading.Thread(target=session.warm_up, daemon=True)
    warm.start()
    print(f"kabuki-jax edit: {server.url}", flush=True)
    new = "" if session.points else " (new)"
    print(f"  points file: {session.points_path}{new}; export: {session.out_dir}/", flush=True)
    print("  press Ctrl-C to stop", flush=True)
    if not args.no_browser:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl-C after its graceful shutdown
        pass
    print("kabuki-jax edit: stopped", flush=True)
    if warm.is_alive():
        # XLA aborts the process if the interpreter exits while it compiles in a thread;
        # nothing is left to clean up (the server has shut down, every write was atomic).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
