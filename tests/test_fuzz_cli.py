"""The command line under hostile input: one line on stderr, no traceback, nothing left behind.

A run whose inputs are refused exits with 2 and one ``kabuki-jax: error: ...`` line, before
any fitting, and leaves the directory as it was (nothing on the process's stderr either: the
image libraries print there directly). A run whose inputs are good reaches the fit, which these
tests stop at once (the real fits are in test_cli.py). Anything that is not the user's fault
(a bug) keeps its traceback.

Regression tests for each failure of issue 12 come first, then the hypothesis fuzz run.
"""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st
from test_fuzz import (
    FUZZ_WITH_FIXTURE,
    image_bytes,
    plausible_documents,
    png_bytes,
    points_json_bytes,
    pts_bytes,
)
from test_io import FACE

import kabuki_jax.pipeline
from kabuki_jax.cli import main
from kabuki_jax.io import (
    MAX_IMAGE_PIXELS,
    KabukiInputError,
    read_image,
    read_points,
    write_image,
)

WIDTH, HEIGHT = 640, 480


class _ReachedFit(Exception):
    """Raised in place of the fit: the run accepted its inputs."""


@contextlib.contextmanager
def _stopped_at_the_fit():
    # The one place that knows how the command calls the fit.
    with mock.patch.object(kabuki_jax.pipeline, "fit_drawing", side_effect=_ReachedFit):
        yield


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() if p.is_file() else b"<dir>"
        for p in sorted(root.rglob("*"))
    }


def _blank_png(root: Path) -> Path:
    path = root / "drawing.png"
    write_image(path, np.full((HEIGHT, WIDTH, 3), 230, np.uint8))
    return path


def _run(capfd, argv: list[str], root: Path) -> tuple[bool, str]:
    """Run the command; return whether it reached the fit, and its stderr line if not."""
    before = _tree(root)
    capfd.readouterr()
    try:
        with _stopped_at_the_fit():
            rc = main(argv)
    except _ReachedFit:
        out, err = capfd.readouterr()
        assert out == "" and err == "", (out, err)
        return True, ""
    out, err = capfd.readouterr()
    assert rc == 2, (rc, err)
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert lines[0].startswith("kabuki-jax: error: "), lines[0]
    assert _tree(root) == before  # nothing created, nothing changed
    return False, lines[0]


def _fit_argv(image: Path, points: Path, root: Path, *extra: str) -> list[str]:
    return ["fit", str(image), "--points", str(points), "--out", str(root / "out"), *extra]


# --------------------------------------------------------------------------- regressions


def _points_text(root: Path, name: str, text: str | bytes) -> Path:
    path = root / name
    if isinstance(text, str):
        text = text.encode("utf-8", "surrogatepass")
    path.write_bytes(text)
    return path


def _face_json(**replace: str) -> str:
    text = json.dumps({"points": FACE})
    for old, new in replace.items():
        text = text.replace(old, new)
    return text


REGRESSIONS = {
    # Issue 12, failure 1: an integer past float64's range; failure 2: past Python's digits.
    "huge-integer": (
        lambda: _face_json(**{"250.0": "1" + "0" * 309}),
        r"big\.json: a number of 310 characters",
    ),
    "thousands-of-digits": (
        lambda: _face_json()[:-1] + ', "x": ' + "7" * 5000 + "}",
        r"big\.json: a number of 5000 characters",
    ),
    # failure 3: nesting
    "deep-nesting": (lambda: "[" * 995, r"big\.json: JSON nested 995 levels deep"),
    # failure 4: many extras
    "many-extras": (
        lambda: json.dumps(
            {
                "points": FACE,
                "extra": [{"name": f"e{i}", "vertex": i, "xy": [1, 2]} for i in range(6000)],
            }
        ),
        r"has 8 \+ 6000 points and extra points; at most 1000",
    ),
    # problem 7: a 1 MB unknown key
    "megabyte-key": (
        lambda: json.dumps({"points": FACE, "k" * 2**20: 1}),
        r"unknown top-level key 'kkkk+…'",
    ),
    # problem 8: a lone surrogate as a name, refused when read, before any fitting
    "lone-surrogate": (
        lambda: _face_json()[:-1] + ', "extra": [{"name": "\\ud800", "vertex": 1, "xy": [1, 2]}]}',
        r"'\\ud800' is not valid Unicode",
    ),
}


@pytest.mark.parametrize("case", list(REGRESSIONS))
def test_issue_12_failures_are_one_line_errors(case, tmp_path, capfd):
    text, pattern = REGRESSIONS[case]
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "big.json", text())
    reached, line = _run(capfd, _fit_argv(image, points, tmp_path), tmp_path)
    assert not reached
    assert len(line) < len(str(points)) + 250, len(line)
    assert re.search(pattern, line), line


def test_decompression_bomb_and_max_pixels(tmp_path, capfd):
    # Issue 12, failure 5: refused from the header, with the cause and the flag to raise it.
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png_bytes(20_000, 20_000))
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    _, line = _run(capfd, _fit_argv(bomb, points, tmp_path), tmp_path)
    assert line.endswith(
        "bomb.png: the image is 20000×20000 = 400,000,000 pixels, more than the limit of "
        f"{MAX_IMAGE_PIXELS:,}; pass --max-pixels (read_image(max_pixels=...)) to raise it"
    )
    # Raised past it, the header passes and the decoder says what is wrong (no pixel data).
    argv = _fit_argv(bomb, points, tmp_path, "--max-pixels", "400000000")
    _, line = _run(capfd, argv, tmp_path)
    assert "the 20000×20000 image cannot be decoded" in line
    # Lowered below a real drawing, the drawing is refused.
    image = _blank_png(tmp_path)
    _, line = _run(capfd, _fit_argv(image, points, tmp_path, "--max-pixels", "1000"), tmp_path)
    assert "640×480 = 307,200 pixels, more than the limit of 1,000" in line
    reached, _ = _run(capfd, _fit_argv(image, points, tmp_path, "--max-pixels", "307200"), tmp_path)
    assert reached


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("0", r"--max-pixels: max_pixels must lie in \[1, 1,073,741,824\]"),
        ("-3", r"--max-pixels: max_pixels must lie in"),
        (str(2**40), r"--max-pixels: max_pixels must lie in .*not 1,099,511,627,776"),
        ("many", r"argument --max-pixels: invalid int value: 'many'"),
    ],
)
def test_max_pixels_is_checked(value, match, tmp_path, capfd):
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    _, line = _run(capfd, _fit_argv(image, points, tmp_path, "--max-pixels", value), tmp_path)
    assert re.search(match, line), line


def test_texture_size_1_is_refused_before_the_fit(tmp_path, capfd):
    # It passed the command's check and failed in the texture code after the whole fit; the
    # smallest size the settings accept reaches the fit.
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    _, line = _run(capfd, _fit_argv(image, points, tmp_path, "--texture-size", "1"), tmp_path)
    assert "should lie in [16, 8192] texels (or be 0: no texture), got 1" in line
    reached, _ = _run(capfd, _fit_argv(image, points, tmp_path, "--texture-size", "16"), tmp_path)
    assert reached


def test_long_arguments_are_cut(tmp_path, capfd):
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    for extra in (
        ["--camera", "c" * 100_000],
        ["--kernel", "k" * 100_000],
        ["--fix", "f" * 100_000],
        ["--shrink", "s" * 100_000],
        ["--" + "u" * 100_000],
    ):
        _, line = _run(capfd, _fit_argv(image, points, tmp_path, *extra), tmp_path)
        assert len(line) < len(str(tmp_path)) + 400, (extra[0][:10], len(line))


def test_a_line_break_in_a_file_name_stays_on_one_line(tmp_path, capfd):
    image = tmp_path / "two\nlines.png"
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    _, line = _run(capfd, _fit_argv(image, points, tmp_path), tmp_path)
    assert line.endswith("two\\nlines.png: image not found")


@pytest.mark.parametrize("error", [ValueError("an engine check"), RuntimeError("a bug")])
def test_a_bug_is_not_disguised_as_a_user_error(error, tmp_path):
    # Issue 7 §6: only KabukiInputError is the user's fault; a ValueError from deep inside is
    # a bug, and keeps its traceback.
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    with mock.patch.object(kabuki_jax.pipeline, "fit_drawing", side_effect=error):
        with pytest.raises(type(error), match=str(error)):
            main(_fit_argv(image, points, tmp_path))
    assert not (tmp_path / "out").exists()


def test_a_bug_exits_with_a_traceback_from_the_script(tmp_path):
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    code = (
        "import sys, kabuki_jax.pipeline as p\n"
        "def boom(*a, **k): raise ValueError('deep inside')\n"
        "p.fit_drawing = boom\n"
        "from kabuki_jax.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    argv = [sys.executable, "-c", code, *_fit_argv(image, points, tmp_path)]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 1
    assert "Traceback" in run.stderr and "ValueError: deep inside" in run.stderr
    assert "kabuki-jax: error" not in run.stderr


@pytest.mark.parametrize(
    ("error", "rc", "line"),
    [
        (MemoryError(), 2, "kabuki-jax: error: out of memory"),
        (KeyboardInterrupt(), 130, "kabuki-jax: interrupted"),
        (OSError(28, "No space left on device"), 2, "kabuki-jax: error: [Errno 28] No space"),
        (KabukiInputError("x.json: bad"), 2, "kabuki-jax: error: x.json: bad"),
    ],
)
def test_environment_failures_are_one_line(error, rc, line, tmp_path, capsys):
    image = _blank_png(tmp_path)
    points = _points_text(tmp_path, "p.json", json.dumps({"points": FACE}))
    with mock.patch.object(kabuki_jax.pipeline, "fit_drawing", side_effect=error):
        assert main(_fit_argv(image, points, tmp_path)) == rc
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(line), err


# --------------------------------------------------------------------------- fuzz


_PIXEL_LIMITS = st.one_of(
    st.none(), st.none(), st.none(), st.integers(-2, 400_000), st.sampled_from(["", "x", "1e3"])
)


@st.composite
def _cli_case(draw):
    points, suffix = draw(
        st.one_of(
            plausible_documents().map(lambda d: (json.dumps(d).encode(), ".json")),
            points_json_bytes().map(lambda b: (b, ".json")),
            pts_bytes().map(lambda b: (b, ".pts")),
        )
    )
    if draw(st.integers(0, 9)) == 0:
        suffix = draw(st.sampled_from([".json", ".pts", ".txt", ""]))
    image = draw(st.one_of(st.none(), image_bytes()))  # None: a blank 640 × 480 drawing
    return points, suffix, image, draw(_PIXEL_LIMITS)


@FUZZ_WITH_FIXTURE
@given(case=_cli_case())
def test_fuzz_cli(case, capfd):
    points_data, suffix, image_data, max_pixels = case
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if image_data is None:
            image = _blank_png(root)
        else:
            image = root / "drawing.img"
            image.write_bytes(image_data)
        points = root / f"points{suffix}"
        points.write_bytes(points_data)
        extra = [] if max_pixels is None else ["--max-pixels", str(max_pixels)]
        reached, _ = _run(capfd, [*_fit_argv(image, points, root), "--quiet", *extra], root)
        event("reached the fit" if reached else "refused")
        if reached:  # then the readers agree that the inputs are good
            limit = MAX_IMAGE_PIXELS if max_pixels is None else int(max_pixels)
            img = read_image(image, max_pixels=limit)
            read_points(points, image_size=(img.shape[1], img.shape[0]))
        capfd.readouterr()
