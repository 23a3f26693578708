"""The ``kabuki-jax`` command: one real fit, its report and outputs, and every user error.

User errors must end the run before any fitting with exit code 2 and one line on stderr. The
error tests make sure of the "before any fitting" part by replacing the pipeline's first
heavy stages with functions that fail the test; they also snapshot the whole temporary
directory to show that a failed run writes nothing (not even the output directory).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import kabuki_jax.batch
import kabuki_jax.demo
from kabuki_jax import export
from kabuki_jax.cli import MAX_TEXTURE_SIZE, main
from kabuki_jax.demo import draw_kabuki
from kabuki_jax.export import OUTPUT_FILES
from kabuki_jax.io import KabukiInputError, write_image, write_points
from kabuki_jax.shape import LANDMARK_STD

SCRIPT = Path(sys.executable).with_name("kabuki-jax")
PROGRESS_LINE = re.compile(r"^\[\s*\d+\.\ds\] \S")

# A small drawing and six hand-placed points of a frontal face in it (300 × 400 pixels).
WIDTH, HEIGHT = 300, 400
POINTS = {
    "3.12": [110.0, 170.0],
    "3.7": [190.0, 170.0],
    "9.3": [150.0, 215.0],
    "8.4": [125.0, 255.0],
    "8.3": [175.0, 255.0],
    "2.1": [150.0, 320.0],
}


def _tree(root: Path) -> dict[str, tuple[bytes, int]]:
    """Every file and directory under ``root`` with its bytes and mtime."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            data = p.read_bytes() if p.is_file() else b"<dir>"
            snap[str(p.relative_to(root))] = (data, p.stat().st_mtime_ns)
    return snap


def _error_line(capsys, argv: list[str]) -> str:
    """Run ``main(argv)``, check it failed as a user error should, return the stderr line."""
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 2
    assert captured.out == ""
    assert "Traceback" not in captured.err
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("kabuki-jax: error: ")
    return lines[0]


# --------------------------------------------------------------------------- error paths


@pytest.fixture
def no_fitting(monkeypatch):
    """Fail the test if a run gets as far as registering, deforming or drawing the demo."""

    def fitting_started(*args, **kwargs):
        raise AssertionError("the run started fitting before it rejected its input")

    # The compiled registration + deformation of a chunk is the first heavy stage of a fit.
    monkeypatch.setattr(kabuki_jax.batch, "_geometry_chunk", fitting_started)
    monkeypatch.setattr(kabuki_jax.demo, "draw_kabuki", fitting_started)


class Inputs:
    """A valid image and points file in ``root``, and writers for broken variants."""

    def __init__(self, root: Path):
        self.root = root
        self.image = root / "drawing.png"
        img = np.full((HEIGHT, WIDTH, 3), 235, np.uint8)
        img[150:340, 90:210] = 200  # a face-sized patch, so the image is not blank
        write_image(self.image, img)
        self.points = self.json("points.json", {"points": POINTS})
        self.out = root / "out"

    def json(self, name: str, obj) -> Path:
        return self.text(name, json.dumps(obj))

    def text(self, name: str, text: str) -> Path:
        path = self.root / name
        path.write_text(text)
        return path

    def with_points(self, name: str, **changes) -> Path:
        return self.json(name, {"points": {**POINTS, **changes}})

    def fit(self, *extra: str, image=None, points=None) -> list[str]:
        image = self.image if image is None else image
        points = self.points if points is None else points
        return ["fit", str(image), "--points", str(points), "--out", str(self.out), *extra]


@pytest.fixture
def inputs(tmp_path):
    return Inputs(tmp_path)


def _garbage_png(inp):
    return inp.fit(image=inp.text("broken.png", "\x89PNG\r\n\x1a\n not really"))


def _empty_image(inp):
    return inp.fit(image=inp.text("empty.png", ""))


def _points_directory(inp):
    (inp.root / "dir.json").mkdir()
    return inp.fit(points=inp.root / "dir.json")


def _nan(inp):
    text = json.dumps({"points": {**POINTS, "9.3": [float("nan"), 215.0]}})
    assert "NaN" in text
    return inp.fit(points=inp.text("nan.json", text))


def _inf(inp):
    text = json.dumps({"points": {**POINTS, "2.1": [150.0, float("inf")]}})
    assert "Infinity" in text
    return inp.fit(points=inp.text("inf.json", text))


def _overflow(inp):
    # 1e999 is a valid JSON number that no float holds: it reads as infinity.
    text = json.dumps({"points": POINTS}).replace("320.0", "1e999")
    return inp.fit(points=inp.text("big.json", text))


def _few(inp):
    three = {k: POINTS[k] for k in ("3.12", "3.7", "9.3")}
    return inp.fit(points=inp.json("few.json", {"points": three}))


def _collinear(inp):
    line = {k: [50.0 + 30 * i, 100.0 + 40 * i] for i, k in enumerate(POINTS)}
    return inp.fit(points=inp.json("line.json", {"points": line}))


def _extra_vertex(inp):
    extra = [{"name": "mole", "vertex": 10**7, "xy": [160.0, 230.0]}]
    return inp.fit(points=inp.json("extra.json", {"points": POINTS, "extra": extra}))


def _out_is_file(inp):
    inp.out.write_text("a file")
    return inp.fit()


def _out_under_file(inp):
    (inp.root / "blocker").write_text("a file")
    inp.out = inp.root / "blocker" / "out"
    return inp.fit()


ERROR_CASES = {
    # unreadable inputs
    "missing-image": (lambda i: i.fit(image=i.root / "nope.png"), r"nope\.png: image not found"),
    "image-not-an-image": (lambda i: i.fit(image=i.points), r"points\.json: not an image"),
    "image-garbage-png": (_garbage_png, r"broken\.png: not an image"),
    "image-empty": (_empty_image, r"empty\.png: image is empty"),
    "image-directory": (lambda i: i.fit(image=i.root), r"image is a directory"),
    "missing-points": (
        lambda i: i.fit(points=i.root / "nope.json"),
        r"nope\.json: points file not found",
    ),
    "points-directory": (_points_directory, r"dir\.json: points file is a directory"),
    # bad JSON and wrong types
    "bad-json": (
        lambda i: i.fit(points=i.text("bad.json", '{"points": {"2.1": [1, 2],}}')),
        r"bad\.json: invalid JSON at line 1",
    ),
    "coordinate-string": (
        lambda i: i.fit(points=i.with_points("s.json", **{"9.3": "150, 215"})),
        r"points\['9\.3'\] must be a pair of numbers",
    ),
    "coordinate-bool": (
        lambda i: i.fit(points=i.with_points("b.json", **{"9.3": [True, 215]})),
        r"points\['9\.3'\] must be a pair of numbers.*boolean true",
    ),
    "coordinate-triple": (
        lambda i: i.fit(points=i.with_points("t.json", **{"9.3": [1, 2, 3]})),
        r"points\['9\.3'\] must be a pair of numbers",
    ),
    "points-a-list": (
        lambda i: i.fit(points=i.json("l.json", {"points": [[1, 2]] * 6})),
        r"'points' must be an object",
    ),
    "view-a-number": (
        lambda i: i.fit(points=i.json("v.json", {"points": POINTS, "view": 3})),
        r"'view' must be one of",
    ),
    "unknown-key": (
        lambda i: i.fit(points=i.json("k.json", {"pts": POINTS})),
        r"unknown top-level key 'pts'",
    ),
    # names
    "unknown-fdp": (
        lambda i: i.fit(points=i.with_points("u.json", **{"99.1": [150.0, 200.0]})),
        r"unknown MPEG-4 feature point '99\.1'",
    ),
    "fdp-without-vertex": (
        lambda i: i.fit(points=i.with_points("n.json", **{"7.1": [150.0, 100.0]})),
        r"feature point 7\.1 .*no vertex",
    ),
    "extra-vertex-out-of-range": (_extra_vertex, r"extra point 'mole' names vertex 10000000"),
    # geometry
    "nan": (_nan, r"points\['9\.3'\] has a non-finite coordinate"),
    "inf": (_inf, r"points\['2\.1'\] has a non-finite coordinate"),
    "overflow": (_overflow, r"points\['2\.1'\] has a non-finite coordinate"),
    "too-few": (_few, r"has 3 points; at least 4"),
    "outside-right": (
        lambda i: i.fit(points=i.with_points("o.json", **{"9.3": [WIDTH + 1.0, 215.0]})),
        r"point '9\.3' .* outside the 300×400 image",
    ),
    "outside-negative": (
        lambda i: i.fit(points=i.with_points("o.json", **{"2.1": [150.0, -0.5]})),
        r"point '2\.1' .* outside",
    ),
    "collinear": (_collinear, r"lie \(nearly\) on one line"),
    "coincident": (
        lambda i: i.fit(points=i.with_points("c.json", **{"8.3": POINTS["9.3"]})),
        r"'9\.3' and '8\.3' are at the same position",
    ),
    # options
    "kumadori-alone": (
        lambda i: i.fit("--kumadori", str(i.image)),
        r"--kumadori and --kumadori-points go together",
    ),
    "kumadori-points-alone": (
        lambda i: i.fit("--kumadori-points", str(i.points)),
        r"--kumadori and --kumadori-points go together",
    ),
    "kumadori-image-missing": (
        lambda i: i.fit("--kumadori", str(i.root / "k.png"), "--kumadori-points", str(i.points)),
        r"k\.png: image not found",
    ),
    "fix-unknown-name": (lambda i: i.fit("--fix", "zoom=2"), r"--fix 'zoom=2': expected NAME"),
    "fix-no-value": (lambda i: i.fit("--fix", "yaw_deg"), r"--fix 'yaw_deg': expected NAME"),
    "fix-not-a-number": (lambda i: i.fit("--fix", "yaw_deg=left"), r"'left' is not a number"),
    "fix-bad-scale": (lambda i: i.fit("--fix", "scale=-3"), r"scale > 0"),
    "shrink-above-1": (lambda i: i.fit("--shrink", "1.5"), r"--shrink should lie in \(0, 1\)"),
    "shrink-0": (lambda i: i.fit("--shrink", "0"), r"--shrink should lie in \(0, 1\)"),
    "shrink-nan": (lambda i: i.fit("--shrink", "nan"), r"--shrink should lie in \(0, 1\)"),
    "shrink-text": (lambda i: i.fit("--shrink", "big"), r"argument --shrink: invalid float"),
    "max-levels-0": (lambda i: i.fit("--max-levels", "0"), r"--max-levels should be ≥ 1"),
    "max-levels-float": (
        lambda i: i.fit("--max-levels", "2.5"),
        r"argument --max-levels: invalid int",
    ),
    "kernel": (lambda i: i.fit("--kernel", "sinc"), r"unknown --kernel 'sinc'.*gaussian"),
    "landmark-std-without-prior": (
        lambda i: i.fit("--no-prior", "--landmark-std", "0.004"),
        r"--landmark-std is the prior's: it cannot go with --no-prior",
    ),
    "one-spread-without-prior": (
        lambda i: i.fit("--no-prior", "--one-spread"),
        r"--one-spread is the prior's: it cannot go with --no-prior",
    ),
    "landmark-std-negative": (
        lambda i: i.fit("--prior", "--landmark-std", "-1"),
        r"--landmark-std should be a finite number ≥ 0",
    ),
    "landmark-std-nan": (
        lambda i: i.fit("--prior", "--landmark-std", "nan"),
        r"--landmark-std should be a finite number ≥ 0",
    ),
    "camera": (lambda i: i.fit("--camera", "fisheye"), r"argument --camera: invalid choice"),
    "perspective-without-focal": (
        lambda i: i.fit("--camera", "perspective"),
        r"--camera perspective needs --focal",
    ),
    "perspective-negative-focal": (
        lambda i: i.fit("--camera", "perspective", "--focal", "-800"),
        r"--focal should be a finite number > 0",
    ),
    "perspective-infinite-focal": (
        lambda i: i.fit("--camera", "perspective", "--focal", "inf"),
        r"--focal should be a finite number > 0",
    ),
    "focal-with-ortho": (
        lambda i: i.fit("--focal", "800"),
        r"--focal is only used with --camera perspective",
    ),
    "texture-size-negative": (lambda i: i.fit("--texture-size", "-1"), r"--texture-size"),
    "texture-size-huge": (
        lambda i: i.fit("--texture-size", str(MAX_TEXTURE_SIZE + 1)),
        rf"--texture-size should lie in \[16, {MAX_TEXTURE_SIZE}\] texels \(or be 0",
    ),
    "texture-size-1": (lambda i: i.fit("--texture-size", "1"), r"--texture-size should lie in"),
    "missing-points-option": (
        lambda i: ["fit", str(i.image), "--out", str(i.out)],
        r"required: --points",
    ),
    "no-command": (lambda i: [], r"required: command"),
    "unknown-option": (lambda i: i.fit("--fast"), r"unrecognized arguments: --fast"),
    # outputs
    "out-is-a-file": (_out_is_file, r"out: output path exists and is not a directory"),
    "out-under-a-file": (_out_under_file, r"blocker is a file"),
    "demo-bad-shrink": (lambda i: ["demo", "--out", str(i.out), "--shrink", "2"], r"--shrink"),
}


@pytest.mark.parametrize("case", list(ERROR_CASES))
def test_user_error_is_one_line_and_writes_nothing(case, inputs, capsys, no_fitting):
    build, pattern = ERROR_CASES[case]
    argv = build(inputs)
    before = _tree(inputs.root)
    line = _error_line(capsys, argv)
    assert re.search(pattern, line), line
    # Nothing was created or changed: not the output directory, not the inputs.
    assert _tree(inputs.root) == before


@pytest.mark.parametrize("command", ["fit", "demo"])
def test_existing_output_is_not_overwritten(command, inputs, capsys, no_fitting):
    inputs.out.mkdir()
    old = inputs.out / "fit.json"
    old.write_text('{"earlier": "run"}\n')
    os.utime(old, ns=(1_500_000_000_000_000_000,) * 2)
    before = _tree(inputs.root)
    argv = inputs.fit() if command == "fit" else ["demo", "--out", str(inputs.out)]
    line = _error_line(capsys, argv)
    assert "fit.json" in line and "exists already" in line and "--overwrite" in line
    assert _tree(inputs.root) == before
    assert old.stat().st_mtime_ns == 1_500_000_000_000_000_000


def test_fit_help_explains_the_points_format(capsys):
    assert main(["fit", "--help"]) == 0
    text = capsys.readouterr().out
    for word in ("points", "3.12", "view", "--kumadori-points", "--overwrite"):
        assert word in text


# --------------------------------------------------------------------------- installed script


@pytest.fixture(scope="module")
def script():
    if not SCRIPT.is_file():
        pytest.skip(f"the console script is not installed next to {sys.executable}")
    return SCRIPT


def test_installed_script_help(script):
    r = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: kabuki-jax")
    for word in ("points", "3.12", "view", "fit", "demo"):
        assert word in r.stdout
    # The format is explained, not only named: pixel convention and the minimum.
    assert "top-left" in r.stdout and "at least 4 points" in r.stdout


def test_installed_script_error_exit(script, tmp_path):
    argv = [str(script), "fit", str(tmp_path / "nope.png"), "--points", "p.json", "--out", "o"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr.splitlines() == [f"kabuki-jax: error: {tmp_path / 'nope.png'}: image not found"]
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- a real fit


@pytest.fixture(scope="module")
def demo_inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    drawing = draw_kabuki("front")
    write_image(root / "front.png", drawing.image)
    write_points(root / "front.points.json", drawing.points)
    return root, drawing


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _fit_argv(root: Path, out: Path, *extra: str) -> list[str]:
    img, pts = root / "front.png", root / "front.points.json"
    return [
        "fit",
        str(img),
        "--points",
        str(pts),
        "--out",
        str(out),
        "--texture-size",
        "256",
        *extra,
    ]


@pytest.fixture(scope="module")
def cli_run(demo_inputs):
    root, drawing = demo_inputs
    out = root / "result"
    rc, stdout, stderr = _run(_fit_argv(root, out))
    return rc, stdout, stderr, out, drawing


def test_fit_succeeds_and_writes_every_output(cli_run):
    rc, _, stderr, out, _ = cli_run
    assert rc == 0, stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)


def test_fit_report(cli_run):
    rc, stdout, _, out, _ = cli_run
    assert rc == 0
    summary = json.loads((out / "fit.json").read_text())
    lines = stdout.splitlines()
    assert len(lines) <= 8  # a short report
    assert lines[0].startswith(f"wrote {out}")
    # The registration's reprojection error, as fit.json has it.
    rms = summary["pose"]["registration_rms_px"]
    (rigid,) = [ln for ln in lines if "reprojection error, rigid" in ln]
    assert f"RMS {rms:.2f} px over {len(summary['given_points'])} points" in rigid
    (final,) = [ln for ln in lines if "reprojection error, final" in ln]
    worst = float(re.search(r"max (\S+) px", final).group(1))
    assert worst == pytest.approx(max(summary["fit_error_px"].values()), rel=0.01, abs=1e-12)
    # The levels, as many as fit.json lists.
    (levels,) = [ln for ln in lines if "RBF levels" in ln]
    assert int(levels.split(":")[1]) == len(summary["levels"]) >= 1
    # The time, covering at least the stages fit.json timed.
    (time_line,) = [ln for ln in lines if ln.strip().startswith("time:")]
    seconds = float(re.search(r"time: (\S+) s", time_line).group(1))
    assert seconds >= math.floor(10 * sum(summary["timings_s"].values())) / 10
    assert summary["settings"]["texture"] == {
        "size": 256,
        "fill": "mirror",
        "face_region": True,
        "eyes": "painted",
    }


def test_fit_progress_on_stderr(cli_run):
    rc, stdout, stderr, _, _ = cli_run
    assert rc == 0
    lines = stderr.splitlines()
    assert lines and all(PROGRESS_LINE.match(ln) for ln in lines), stderr
    text = stderr.lower()
    for stage in ("registering", "deforming", "baking", "writing", "rendering"):
        assert stage in text
    # Elapsed times never go backwards.
    times = [float(re.match(r"^\[\s*(\S+)s\]", ln).group(1)) for ln in lines]
    assert times == sorted(times)
    assert "[" not in stdout  # progress stays off stdout


def test_rerun_without_overwrite_changes_nothing(cli_run, capsys, no_fitting):
    _, _, _, out, _ = cli_run
    root = out.parent
    before = _tree(out)
    line = _error_line(capsys, _fit_argv(root, out))
    assert "--overwrite" in line
    assert _tree(out) == before


def test_overwrite_quiet(cli_run, tmp_path):
    _, _, _, out, _ = cli_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for p in copy.iterdir():
        os.utime(p, ns=(10**18, 10**18))
    rc, stdout, stderr = _run(_fit_argv(out.parent, copy, "--overwrite", "--quiet"))
    assert rc == 0
    assert stderr == ""
    assert "RBF levels" in stdout
    assert sorted(p.name for p in copy.iterdir()) == sorted(OUTPUT_FILES)
    assert all(p.stat().st_mtime_ns != 10**18 for p in copy.iterdir())
    # Same input, same options: the same numbers.
    a = json.loads((out / "fit.json").read_text())
    b = json.loads((copy / "fit.json").read_text())
    names = sorted(a["fdps_3d"])
    assert sorted(b["fdps_3d"]) == names
    np.testing.assert_allclose(
        [a["fdps_3d"][n] for n in names], [b["fdps_3d"][n] for n in names], atol=1e-9
    )


def test_failure_while_exporting_leaves_outputs_untouched(cli_run, tmp_path, monkeypatch):
    _, _, _, out, _ = cli_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = _tree(copy)

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export, "preview", disk_full)
    rc, stdout, stderr = _run(_fit_argv(out.parent, copy, "--overwrite", "--quiet"))
    assert rc == 2
    assert stdout == ""
    assert stderr.splitlines() == ["kabuki-jax: error: [Errno 28] No space left on device"]
    after = _tree(copy)
    assert after == before
    assert not any(name.startswith(".kabuki-staging-") for name in after)


def test_fix_options_are_parsed():
    from kabuki_jax.cli import _parse_fix

    assert _parse_fix([]) is None
    assert _parse_fix(["yaw_deg=-30", "scale=2400.5"]) == {"yaw_deg": -30.0, "scale": 2400.5}


def test_the_demo_fits_its_actors_head_and_fit_the_default(tmp_path):
    # The demo's actor is made of MakeHuman shape targets; a user's drawing gets DEFAULT_HEAD.
    from kabuki_jax import DEFAULT_HEAD
    from kabuki_jax.cli import _fit_kwargs, build_parser

    def head(*argv):
        return _fit_kwargs(build_parser().parse_args(list(argv)))["head"].name

    assert head("demo", "--out", str(tmp_path)) == "makehuman"
    assert head("demo", "--out", str(tmp_path), "--head", "ict") == "ict"
    fit = ["fit", "d.png", "--points", "p.json", "--out", str(tmp_path)]
    assert head(*fit) == DEFAULT_HEAD == "ict"
    assert head(*fit, "--head", "makehuman") == "makehuman"


def test_outline_deform_flag_reaches_the_settings(tmp_path):
    from kabuki_jax.cli import _fit_kwargs, build_parser

    def settings(*flags):
        argv = ["fit", "d.png", "--points", "p.json", "--out", str(tmp_path), *flags]
        args = build_parser().parse_args(argv)
        return _fit_kwargs(args)["deformation"]

    assert settings().outline is False
    assert settings().slide == ("11.1", "11.2", "11.3")
    assert settings("--no-slide").slide == ()
    assert settings("--outline-deform").outline is True
    assert int(settings("--outline-deform").outline_levels) == 2
    assert int(settings("--outline-deform", "--outline-levels", "3").outline_levels) == 3
    exact = settings("--outline-deform", "--outline-levels", "exact")
    assert exact.to_json()["outline_levels"] is None
    for flags, match in [
        (("--outline-levels", "3"), "only used with --outline-deform"),
        (("--outline-deform", "--outline-levels", "0"), "integer ≥ 1 or 'exact'"),
        (("--outline-deform", "--outline-levels", "soft"), "integer ≥ 1 or 'exact'"),
        (("--outline-deform", "--outline-levels", "²"), "integer ≥ 1 or 'exact'"),
    ]:
        with pytest.raises(KabukiInputError, match=match):
            settings(*flags)


def test_prior_flags_reach_the_identity_settings(tmp_path):
    from kabuki_jax.cli import _fit_kwargs, build_parser

    def identity(*flags):
        argv = ["fit", "d.png", "--points", "p.json", "--out", str(tmp_path), *flags]
        return _fit_kwargs(build_parser().parse_args(argv))["identity"]

    assert identity("--no-prior") is None
    assert float(identity().landmark_std) == pytest.approx(LANDMARK_STD)
    assert float(identity("--prior").landmark_std) == pytest.approx(LANDMARK_STD)
    assert float(identity("--landmark-std", "0").landmark_std) == 0.0
    assert float(identity("--prior", "--landmark-std", "0.0042").landmark_std) == pytest.approx(
        0.0042
    )
