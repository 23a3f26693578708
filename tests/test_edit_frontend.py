"""The committed front end: built from the current sources, offline, with three.js's licence."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from kabuki_jax.edit._cli import add_parser

ROOT = Path(__file__).resolve().parent.parent
EDIT = ROOT / "kabuki_jax" / "edit"
SCRIPT = ROOT / "tools" / "vendor_frontend.sh"


def test_bundle_was_built_from_the_current_sources():
    src = EDIT / "frontend"
    files = sorted(p.name for p in src.iterdir() if p.suffix in (".js", ".css"))
    digest = hashlib.sha256(b"".join((src / f).read_bytes() for f in files)).hexdigest()
    banner = (EDIT / "static" / "kabuki_edit.js").read_text().splitlines()[0]
    assert f"sources sha256 {digest}" in banner, "run tools/vendor_frontend.sh"


def test_three_is_pinned_and_licensed():
    version = re.search(r"^THREE_VERSION=(\S+)$", SCRIPT.read_text(), re.M).group(1)
    banner = (EDIT / "static" / "kabuki_edit.js").read_text().splitlines()[0]
    assert f"three@{version};" in banner
    licence = (EDIT / "static" / "vendor" / "three" / "LICENSE").read_text()
    assert "MIT" in licence and "three.js authors" in licence.lower()


def test_no_cdn_at_run_time():
    page = (EDIT / "static" / "index.html").read_text()
    assert not re.search(r"(src|href)=\"(https?:)?//", page)
    bundle = (EDIT / "static" / "kabuki_edit.js").read_text()
    assert not re.search(r"import\s*\(?\s*[\"']https?://", bundle)


def test_edit_subcommand_is_registered():
    import argparse

    from kabuki_jax.cli import build_parser

    args = build_parser().parse_args(["edit", "a.png", "--no-browser", "--points", "p.json"])
    assert args.command == "edit" and args.no_browser and args.points == Path("p.json")
    sub = argparse.ArgumentParser().add_subparsers()
    assert add_parser(sub).prog.endswith("edit")


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--kumadori-points", "k.json"], "--kumadori-points needs --kumadori"),
        (["--points", "p.pts"], "use a .json name"),
    ],
)
def test_edit_command_errors(tmp_path, capsys, extra, words):
    import numpy as np

    from kabuki_jax.cli import main
    from kabuki_jax.io import write_image

    image = write_image(tmp_path / "d.png", np.zeros((20, 30, 3), np.uint8))
    assert main(["edit", str(image), "--no-browser", *extra]) == 2
    assert words in capsys.readouterr().err


def test_edit_arguments_make_the_session(tmp_path):
    import argparse

    import numpy as np

    from kabuki_jax.edit._cli import session_from_args
    from kabuki_jax.io import write_image

    image = write_image(tmp_path / "d.png", np.zeros((20, 30, 3), np.uint8))
    sheet = write_image(tmp_path / "k.png", np.zeros((25, 35, 3), np.uint8))
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["edit", str(image), "--kumadori", str(sheet), "--prior"])
    session = session_from_args(args)
    assert session.prior and session.state()["prior"] is True
    assert session.points_path == tmp_path / "d.points.json" and session.points is None
    assert session.kumadori_points_path == tmp_path / "k.points.json"
    assert session.out_dir == tmp_path / "d_fit"
    assert not session_from_args(parser.parse_args(["edit", str(image)])).prior


def test_edit_command_missing_image(tmp_path, capsys):
    from kabuki_jax.cli import main

    assert main(["edit", str(tmp_path / "none.png"), "--no-browser"]) == 2
    assert "none.png" in capsys.readouterr().err


def test_the_command_serves_loopback_behind_a_token(tmp_path):
    """`kabuki-jax edit --no-browser` prints its URL, serves it, refuses others, stops on ^C."""
    import json
    import signal
    import subprocess
    import sys
    import urllib.error
    import urllib.request

    import numpy as np

    from kabuki_jax.io import write_image

    image = write_image(tmp_path / "d.png", np.full((40, 30, 3), 200, np.uint8))
    proc = subprocess.Popen(
        [sys.executable, "-m", "kabuki_jax.cli", "edit", str(image), "--no-browser", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("kabuki-jax edit: http://127.0.0.1:"), line + proc.stderr.read()
        url = line.split()[-1]
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/[A-Za-z0-9_-]{22}/", url)
        with urllib.request.urlopen(url + "api/state", timeout=60) as r:
            assert json.loads(r.read())["image"]["size"] == [30, 40]
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url.rsplit("/", 2)[0] + "/wrong/api/state", timeout=60)
        assert e.value.code == 403
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
