"""Tests for kabuki_jax.io: points files, images, JSON and atomic output."""

from __future__ import annotations

import json
import os
import re
import struct
import threading
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_fuzz import png_bytes

from kabuki_jax.face import IBUG68_TO_MPEG4
from kabuki_jax.io import (
    ExtraPoint,
    FeaturePoints,
    KabukiInputError,
    MissingInputError,
    OutputExistsError,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    check_degenerate,
    prepare_output_dir,
    read_image,
    read_points,
    staged_outputs,
    write_image,
    write_json,
    write_points,
)

# A plausible frontal face in a 640×480 drawing (subject's right eye on the image left).
FACE = {
    "3.12": [250.0, 200.0],
    "3.8": [295.0, 202.0],
    "3.11": [345.0, 202.0],
    "3.7": [390.0, 200.0],
    "9.3": [320.0, 280.0],
    "8.4": [280.0, 330.0],
    "8.3": [360.0, 330.0],
    "2.1": [320.0, 410.0],
}


def _write(tmp_path: Path, name: str, content: str | bytes) -> Path:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return path


def _points_json(tmp_path: Path, obj: object, name: str = "pts.json") -> Path:
    return _write(tmp_path, name, json.dumps(obj))


def _listing(directory: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(directory)): p.read_bytes() if p.is_file() else b"<dir>"
        for p in sorted(directory.rglob("*"))
    }


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --------------------------------------------------------------------------- points: JSON


def test_json_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    xy = rng.uniform(10, 600, size=(len(FACE), 2))  # full-precision floats, not round numbers
    fp = FeaturePoints(
        names=tuple(FACE),
        xy=xy,
        extra=(ExtraPoint("mole", 1234, (300.125, 250.5)),),
        view="left",
        source="x",
    )
    path = write_points(tmp_path / "out.json", fp)
    back = read_points(path)
    assert back.names == tuple(FACE)
    np.testing.assert_array_equal(back.xy, xy)
    assert back.xy.dtype == np.float64
    assert back.extra == (ExtraPoint("mole", 1234, (300.125, 250.5)),)
    assert back.view == "left"
    assert back.source == path


def test_json_keeps_file_order_and_defaults(tmp_path):
    names = list(reversed(FACE))
    path = _points_json(tmp_path, {"points": {n: FACE[n] for n in names}})
    fp = read_points(path, image_size=(640, 480))
    assert fp.names == tuple(names)
    np.testing.assert_array_equal(fp.xy, np.array([FACE[n] for n in names]))
    assert fp.view == "auto"
    assert fp.extra == ()
    assert not fp.xy.flags.writeable


def test_from_dict_as_dict_and_to_json_agree():
    d = {
        "points": {n: np.array(v) for n, v in FACE.items()},  # arrays are accepted in code
        "extra": [{"name": "ear tip", "vertex": np.int64(7), "xy": (10, 20)}],
        "view": "front",
    }
    fp = FeaturePoints.from_dict(d)
    plain = fp.as_dict()
    assert plain == {
        "points": FACE,
        "extra": [{"name": "ear tip", "vertex": 7, "xy": [10.0, 20.0]}],
        "view": "front",
    }
    assert json.loads(fp.to_json()) == plain
    again = FeaturePoints.from_dict(plain)
    np.testing.assert_array_equal(again.xy, fp.xy)
    assert again.extra == fp.extra
    assert str(fp.source) == "<dict>"


def test_subset_orders_and_filters():
    fp = FeaturePoints.from_dict(
        {"points": FACE, "extra": [{"name": "m", "vertex": 3, "xy": [1, 2]}]}
    )
    sub = fp.subset(["2.1", "m", "3.12"])
    assert sub.names == ("2.1", "3.12")
    np.testing.assert_array_equal(sub.xy, [FACE["2.1"], FACE["3.12"]])
    assert [e.name for e in sub.extra] == ["m"]
    assert fp.subset(["9.3"]).extra == ()
    with pytest.raises(ValueError, match=r"no point named '3\.5'"):
        fp.subset(["3.5"])
    with pytest.raises(ValueError, match="must not repeat"):
        fp.subset(["2.1", "2.1"])
    with pytest.raises(TypeError, match="single string"):
        fp.subset("2.1")


def test_feature_points_constructor_checks_and_copies():
    xy = np.array([FACE[n] for n in FACE])
    fp = FeaturePoints(names=tuple(FACE), xy=xy)
    xy[0, 0] = -1.0
    assert fp.xy[0, 0] == FACE["3.12"][0]  # a private copy
    with pytest.raises(ValueError):
        fp.xy[0, 0] = 0.0  # read-only
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        FeaturePoints(names=("2.1", "9.3"), xy=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        FeaturePoints(names=("2.1",), xy=[[np.nan, 0.0]])
    with pytest.raises(ValueError, match=r"unknown MPEG-4 feature point '1\.1'"):
        FeaturePoints(names=("1.1",), xy=[[0.0, 0.0]])
    with pytest.raises(ValueError, match="view"):
        FeaturePoints(names=(), xy=np.zeros((0, 2)), view="back")
    with pytest.raises(ValueError, match="unique"):
        FeaturePoints(names=("2.1", "2.1"), xy=np.zeros((2, 2)))
    assert FeaturePoints(names=(), xy=[]).xy.shape == (0, 2)


# --------------------------------------------------------------------------- points: .pts


def _pts_text(rows: np.ndarray, n_points: int | None = None) -> str:
    n = len(rows) if n_points is None else n_points
    body = "\n".join(f"{x:.3f} {y:.3f}" for x, y in rows)
    return f"version: 1\nn_points:  {n}\n{{\n{body}\n}}\n"


@pytest.fixture
def ibug_rows() -> np.ndarray:
    # Distinct, well spread points with 3-decimal values (exact as written and read back).
    rng = np.random.default_rng(1)
    return np.round(rng.uniform(20, 460, size=(68, 2)), 3)


def test_pts_maps_the_crosswalk_landmarks(tmp_path, ibug_rows):
    path = _write(tmp_path, "face.pts", _pts_text(ibug_rows).replace("\n", "\r\n"))
    fp = read_points(path, image_size=(480, 480))
    assert len(fp.names) == len(IBUG68_TO_MPEG4)
    # Facts of the iBUG-68 layout (1-based): 9 chin, 31 nose tip, 37 outer corner of the
    # subject's right eye, 58 middle of the outer lower lip.
    for ibug, fdp in ((9, "2.1"), (31, "9.3"), (37, "3.12"), (58, "8.2")):
        np.testing.assert_array_equal(fp.xy[fp.names.index(fdp)], ibug_rows[ibug - 1])
    # Coordinates are taken as written, and jaw-line landmarks 1–8 have no MPEG-4 point.
    dropped = ibug_rows[[k - 1 for k in range(1, 69) if k not in IBUG68_TO_MPEG4]]
    assert not (fp.xy[:, None, :] == dropped[None, :, :]).all(-1).any()
    assert fp.view == "auto" and fp.extra == ()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (lambda r: _pts_text(r[:49]), "n_points is 49; only the 68-point iBUG layout"),
        (lambda r: _pts_text(r[:67], n_points=68), "n_points says 68 but 67 points"),
        (lambda r: _pts_text(r).replace("{", ""), r"line 4: expected .* the '\{' before the"),
        (lambda r: "version: 1\nn_points: 68\n", "opening '{' is missing"),
        (lambda r: _pts_text(r).replace("}", ""), "closing '}' is missing"),
        (lambda r: _pts_text(r) + "1 2\n", r"line 73: text after the closing '}'"),
        (lambda r: _pts_text(r).replace("version: 1", "version: 2"), "version '2'"),
        (lambda r: _pts_text(r).replace("n_points:  68\n", ""), "no 'n_points:' line"),
        (lambda r: _pts_text(r).replace("n_points:  68", "n_points: many"), "must be an int"),
        (lambda r: "image: a.png\n" + _pts_text(r), "line 1: expected 'version: 1'"),
        (lambda r: "n_points: 68\n" + _pts_text(r), "line 3: 'n_points' is given twice"),
    ],
)
def test_pts_errors(tmp_path, ibug_rows, text, match):
    path = _write(tmp_path, "bad.pts", text(ibug_rows))
    with pytest.raises(KabukiInputError, match=match) as info:
        read_points(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ("1.0 abc", "expected two numbers"),
        ("1 2 3", "expected two numbers"),
        ("nan 3", "non-finite coordinate"),
    ],
)
def test_pts_bad_point_line(tmp_path, ibug_rows, line, match):
    lines = _pts_text(ibug_rows).splitlines()
    lines[3 + 10] = line  # the 11th point, on line 14
    path = _write(tmp_path, "bad.pts", "\n".join(lines))
    with pytest.raises(KabukiInputError, match=f"line 14: {match}"):
        read_points(path)


# --------------------------------------------------------------------------- points: errors


def test_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(MissingInputError, match=r"nope\.json: points file not found"):
        read_points(path)
    with pytest.raises(FileNotFoundError):  # also catchable as the OS error it is
        read_points(path)


def test_unreadable_file(tmp_path, monkeypatch):
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(KabukiInputError, match="is a directory"):
        read_points(tmp_path / "dir.json")
    path = _points_json(tmp_path, {"points": FACE})

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", refuse)
    with pytest.raises(KabukiInputError, match="cannot read points file: Permission denied"):
        read_points(path)


def test_not_text_or_empty(tmp_path):
    with pytest.raises(KabukiInputError, match="not UTF-8 text"):
        read_points(_write(tmp_path, "a.json", b'{"points": {"\xff": 1}}'))
    with pytest.raises(KabukiInputError, match=r"empty \(0 bytes\)"):
        read_points(_write(tmp_path, "b.json", b""))
    # A byte-order mark is fine.
    fp = read_points(_write(tmp_path, "c.json", "\ufeff" + json.dumps({"points": FACE})))
    assert fp.names == tuple(FACE)


def test_bad_json_names_line_and_column(tmp_path):
    path = _write(tmp_path, "a.json", '{\n  "points": {\n    "2.1": [1, 2],,\n  }\n}')
    with pytest.raises(KabukiInputError, match=r"a\.json: invalid JSON at line 3, column 19"):
        read_points(path)


@pytest.mark.parametrize("suffix", [".txt", ""])
def test_unknown_suffix(tmp_path, suffix):
    path = _write(tmp_path, "pts" + suffix, json.dumps({"points": FACE}))
    with pytest.raises(
        KabukiInputError, match=r"unknown points-file type.*expected \.json or \.pts"
    ):
        read_points(path)


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ([1, 2], "top level must be an object.*not a list"),
        (
            {"point": FACE},
            "unknown top-level key 'point'; allowed are 'points', 'extra', 'outline', 'view'",
        ),
        ({"view": "front"}, "no 'points' object"),
        ({"points": [[1, 2]]}, "'points' must be an object"),
        ({"points": {**FACE, "3.99": [1, 2]}}, r"unknown MPEG-4 feature point '3\.99'"),
        ({"points": {**FACE, " 2.1": [1, 2]}}, r"unknown MPEG-4 feature point ' 2\.1'"),
        ({"points": FACE, "view": "frontal"}, "'view' must be one of 'auto', .*, not 'frontal'"),
        ({"points": FACE, "view": 1}, "'view' must be one of .*, not 1$"),
        ({"points": FACE, "extra": {"name": "a"}}, "'extra' must be a list"),
        ({"points": FACE, "extra": [3]}, r"extra\[0\] must be an object"),
    ],
)
def test_structure_errors(tmp_path, doc, match):
    with pytest.raises(KabukiInputError, match=match):
        read_points(_points_json(tmp_path, doc))


@pytest.mark.parametrize(
    "value",
    ["12, 30", 12, [1], [1, 2, 3], ["1", 2], [True, 2], [1, False], [None, 2], {"x": 1}],
)
def test_coordinate_must_be_a_pair_of_numbers(tmp_path, value):
    path = _points_json(tmp_path, {"points": {**FACE, "9.3": value}})
    with pytest.raises(KabukiInputError, match=r"points\['9\.3'\] must be a pair of numbers"):
        read_points(path)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_non_finite_coordinates(tmp_path, literal):
    # Python's json reads these literals (and overflows 1e400 to inf) without complaint.
    text = json.dumps({"points": FACE}).replace("410.0", literal)
    path = _write(tmp_path, "a.json", text)
    with pytest.raises(KabukiInputError, match=r"points\['2\.1'\] has a non-finite coordinate"):
        read_points(path)


def test_duplicate_names(tmp_path):
    text = json.dumps({"points": FACE})[:-2] + ', "3.12": [1, 2]}}'
    with pytest.raises(KabukiInputError, match=r"key '3\.12' appears twice"):
        read_points(_write(tmp_path, "a.json", text))
    extra = [{"name": "m", "vertex": 1, "xy": [1, 2]}, {"name": "m", "vertex": 2, "xy": [3, 4]}]
    with pytest.raises(KabukiInputError, match="point name 'm' appears twice"):
        read_points(_points_json(tmp_path, {"points": FACE, "extra": extra}))


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"name": "m", "xy": [1, 2]}, r"extra\[0\] is missing 'vertex'"),
        ({"vertex": 1}, r"extra\[0\] is missing 'name', 'xy'"),
        ({"name": "m", "vertex": 1, "xy": [1, 2], "v": 0}, "unknown key 'v'"),
        ({"name": "", "vertex": 1, "xy": [1, 2]}, "non-empty string"),
        ({"name": 5, "vertex": 1, "xy": [1, 2]}, "non-empty string"),
        ({"name": "3.5", "vertex": 1, "xy": [1, 2]}, "is an MPEG-4 point name"),
        ({"name": "m", "vertex": -1, "xy": [1, 2]}, r"must lie in \[0, 2147483647\], not -1"),
        ({"name": "m", "vertex": 2.5, "xy": [1, 2]}, r"must be a vertex index \(an integer\)"),
        ({"name": "m", "vertex": 2.0, "xy": [1, 2]}, r"must be a vertex index \(an integer\)"),
        ({"name": "m", "vertex": "3", "xy": [1, 2]}, r"must be a vertex index \(an integer\)"),
        ({"name": "m", "vertex": True, "xy": [1, 2]}, r"must be a vertex index \(an integer\)"),
        ({"name": "m", "vertex": 1, "xy": [1, "2"]}, r"extra\[0\]\['xy'\] must be a pair"),
    ],
)
def test_extra_errors(tmp_path, entry, match):
    with pytest.raises(KabukiInputError, match=match):
        read_points(_points_json(tmp_path, {"points": FACE, "extra": [entry]}))


def test_points_outside_the_image(tmp_path):
    path = _points_json(tmp_path, {"points": FACE})
    with pytest.raises(KabukiInputError, match=r"'2\.1' at \(320, 410\) lies outside the 640×400"):
        read_points(path, image_size=(640, 400))
    with pytest.raises(
        KabukiInputError, match=r"'3\.11' at \(345, 202\).*300×480 image \(and 4 more"
    ):
        read_points(path, image_size=(300, 480))
    # The image's own border belongs to it.
    assert read_points(path, image_size=(390, 410)).names == tuple(FACE)
    extra = [{"name": "m", "vertex": 1, "xy": [-0.5, 10]}]
    with pytest.raises(KabukiInputError, match="'m' at"):
        read_points(_points_json(tmp_path, {"points": FACE, "extra": extra}), image_size=(640, 480))


@pytest.mark.parametrize("size", [(640,), (640, 0), (640.5, 480), "640x480", (True, 480)])
def test_bad_image_size_argument(tmp_path, size):
    with pytest.raises(ValueError, match="image_size must be"):
        read_points(_points_json(tmp_path, {"points": FACE}), image_size=size)


def test_too_few_points(tmp_path):
    three = {n: FACE[n] for n in ("3.12", "3.7", "2.1")}
    with pytest.raises(KabukiInputError, match="has 3 points; at least 4 are needed"):
        read_points(_points_json(tmp_path, {"points": three}))
    # Extras count as correspondences too.
    extra = [{"name": "m", "vertex": 1, "xy": [320, 100]}]
    assert len(read_points(_points_json(tmp_path, {"points": three, "extra": extra})).names) == 3
    with pytest.raises(KabukiInputError, match="has 8 points; at least 9"):
        read_points(_points_json(tmp_path, {"points": FACE}), min_points=9)


def test_degenerate_files(tmp_path):
    line = {n: [100.0 + 10 * i, 50.0 + 5 * i] for i, n in enumerate(FACE)}
    with pytest.raises(KabukiInputError, match=r"pts\.json: all 8 points lie \(nearly\) on one"):
        read_points(_points_json(tmp_path, {"points": line}))
    same = {n: [7.0, 9.0] for n in FACE}
    with pytest.raises(KabukiInputError, match=r"all 8 points coincide at \(7, 9\)"):
        read_points(_points_json(tmp_path, {"points": same}))
    doubled = {**FACE, "3.8": FACE["3.11"]}
    with pytest.raises(KabukiInputError, match=r"points '3\.8' and '3\.11' are at the same"):
        read_points(_points_json(tmp_path, {"points": doubled}))


def test_write_points_needs_json_suffix(tmp_path):
    fp = FeaturePoints.from_dict({"points": FACE})
    with pytest.raises(KabukiInputError, match=r"must end in \.json"):
        write_points(tmp_path / "a.pts", fp)
    assert not (tmp_path / "a.pts").exists()
    with pytest.raises(TypeError, match="FeaturePoints"):
        write_points(tmp_path / "a.json", {"points": FACE})


# --------------------------------------------------------------------------- degeneracy


def _cross(a: float, b: float, angle: float, scale: float, shift: tuple[float, float]):
    """(±a, 0), (0, ±b) rotated, scaled and moved: σ₂/σ₁ = b/a exactly for b ≤ a."""
    base = np.array([[a, 0.0], [-a, 0.0], [0.0, b], [0.0, -b]])
    c, s = np.cos(angle), np.sin(angle)
    return scale * base @ np.array([[c, s], [-s, c]]) + np.array(shift)


@pytest.mark.parametrize("scale", [1e-2, 1.0, 50.0])
@pytest.mark.parametrize("angle", [0.0, 0.7, np.pi / 2])
def test_collinearity_threshold_is_scale_and_rotation_invariant(scale, angle):
    names = ("3.12", "3.7", "9.3", "2.1")
    check_degenerate(_cross(10.0, 0.2, angle, scale, (300.0, 200.0)), names)  # ratio 0.02
    with pytest.raises(KabukiInputError, match=r"on one line.*0\.005 of the spread"):
        check_degenerate(_cross(10.0, 0.05, angle, scale, (300.0, 200.0)), names)
    # A stricter tolerance rejects the first set as well.
    with pytest.raises(KabukiInputError, match=r"at least 0\.05 is needed"):
        check_degenerate(_cross(10.0, 0.2, angle, scale, (300.0, 200.0)), names, rtol=0.05)


def test_degenerate_small_sets_and_source():
    with pytest.raises(KabukiInputError, match=r"^f\.json: no feature points$"):
        check_degenerate(np.zeros((0, 2)), (), source="f.json")
    with pytest.raises(KabukiInputError, match=r"^all 1 points coincide"):
        check_degenerate([[3.0, 4.0]], ["2.1"])
    with pytest.raises(KabukiInputError, match="all 2 points lie"):
        check_degenerate([[3.0, 4.0], [5.0, 1.0]], ["2.1", "9.3"])
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        check_degenerate(np.zeros((3, 3)), ["2.1", "9.3", "3.7"])
    with pytest.raises(ValueError, match="names has 2 entries but xy has 3"):
        check_degenerate(np.zeros((3, 2)), ["2.1", "9.3"])


def test_closed_mouth_and_eyes_may_share_a_pixel():
    pts = {**FACE, "2.2": [320.0, 330.0], "2.3": [320.0, 330.0], "3.1": [370, 195]}
    pts["3.3"] = pts["3.1"]
    check_degenerate(np.array(list(pts.values())), list(pts))
    pts["8.1"] = pts["2.2"]  # outer upper lip midpoint never meets the inner one
    with pytest.raises(KabukiInputError, match=r"'2\.2' and '8\.1'"):
        check_degenerate(np.array(list(pts.values())), list(pts))


# --------------------------------------------------------------------------- images


def _bgr_test_image(h: int = 12, w: int = 16, dtype=np.uint8) -> np.ndarray:
    rng = np.random.default_rng(2)
    top = np.iinfo(dtype).max
    return rng.integers(0, top, size=(h, w, 3), endpoint=True).astype(dtype)


@pytest.mark.parametrize("suffix", [".png", ".tif", ".bmp"])
def test_read_lossless_colour_converts_bgr_to_rgb(tmp_path, suffix):
    bgr = _bgr_test_image()
    path = tmp_path / f"c{suffix}"
    assert cv2.imwrite(str(path), bgr)
    rgb = read_image(path)
    assert rgb.dtype == np.uint8 and rgb.shape == (12, 16, 3)
    np.testing.assert_array_equal(rgb, bgr[:, :, ::-1])


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_read_grey(tmp_path, suffix):
    grey = _bgr_test_image()[:, :, 0]
    path = tmp_path / f"g{suffix}"
    assert cv2.imwrite(str(path), grey)
    np.testing.assert_array_equal(read_image(path), np.stack([grey] * 3, axis=-1))


@pytest.mark.parametrize(("dtype", "suffix"), [(np.uint8, ".png"), (np.uint16, ".png")])
def test_alpha_is_composited_over_white(tmp_path, dtype, suffix):
    top = float(np.iinfo(dtype).max)
    bgr = _bgr_test_image(dtype=dtype)
    alpha = np.random.default_rng(3).integers(0, int(top), size=bgr.shape[:2], endpoint=True)
    alpha[0, 0], alpha[0, 1] = 0, int(top)
    bgra = np.dstack([bgr, alpha.astype(dtype)])
    path = tmp_path / f"a{suffix}"
    assert cv2.imwrite(str(path), bgra)
    a = alpha[:, :, None] / top
    expected = np.round((bgr[:, :, ::-1] / top * a + (1 - a)) * 255).astype(np.uint8)
    rgb = read_image(path)
    np.testing.assert_array_equal(rgb, expected)
    assert (rgb[0, 0] == 255).all()  # fully transparent → paper white


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_16_bit_becomes_8_bit(tmp_path, suffix):
    bgr = _bgr_test_image(dtype=np.uint16)
    bgr[0, 0] = (0, 128, 65535)
    path = tmp_path / f"d{suffix}"
    assert cv2.imwrite(str(path), bgr)
    rgb = read_image(path)
    np.testing.assert_array_equal(rgb, np.round(bgr[:, :, ::-1] / 257.0).astype(np.uint8))
    assert tuple(rgb[0, 0]) == (255, 0, 0)


def _two_tone_bgr() -> np.ndarray:
    img = np.zeros((16, 32, 3), np.uint8)
    img[:, :16] = (0, 0, 255)  # left half red
    img[:, 16:] = (255, 0, 0)  # right half blue
    return img


def test_read_jpeg(tmp_path):
    path = tmp_path / "j.jpg"
    assert cv2.imwrite(str(path), _two_tone_bgr(), [cv2.IMWRITE_JPEG_QUALITY, 100])
    rgb = read_image(path).astype(int)
    assert rgb.shape == (16, 32, 3)
    # Lossy, so compare away from the colour edge with a tolerance.
    np.testing.assert_allclose(rgb[:, :8], np.broadcast_to([255, 0, 0], (16, 8, 3)), atol=4)
    np.testing.assert_allclose(rgb[:, 24:], np.broadcast_to([0, 0, 255], (16, 8, 3)), atol=4)


def test_jpeg_exif_orientation_is_applied(tmp_path):
    ok, buf = cv2.imencode(".jpg", _two_tone_bgr(), [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    data = buf.tobytes()
    # A minimal big-endian EXIF block with one tag: Orientation (0x0112) = 6, "rotate 90° cw".
    ifd = struct.pack(">H", 1) + struct.pack(">HHIHH", 0x0112, 3, 1, 6, 0) + struct.pack(">I", 0)
    exif = b"Exif\x00\x00" + b"MM\x00\x2a" + struct.pack(">I", 8) + ifd
    app1 = b"\xff\xe1" + struct.pack(">H", len(exif) + 2) + exif
    path = _write(tmp_path, "rot.jpg", data[:2] + app1 + data[2:])
    rgb = read_image(path).astype(int)
    assert rgb.shape == (32, 16, 3)
    # Rotated clockwise, the left (red) half is now on top.
    np.testing.assert_allclose(rgb[:8], np.broadcast_to([255, 0, 0], (8, 16, 3)), atol=4)
    np.testing.assert_allclose(rgb[24:], np.broadcast_to([0, 0, 255], (8, 16, 3)), atol=4)


def test_read_image_errors(tmp_path):
    with pytest.raises(MissingInputError, match=r"x\.png: image not found"):
        read_image(tmp_path / "x.png")
    with pytest.raises(KabukiInputError, match=r"empty \(0 bytes\)"):
        read_image(_write(tmp_path, "e.png", b""))
    with pytest.raises(KabukiInputError, match=r"not an image that can be read.*not recognised"):
        read_image(_write(tmp_path, "t.png", "just some text\n"))
    (tmp_path / "d.png").mkdir()
    with pytest.raises(KabukiInputError, match="image is a directory"):
        read_image(tmp_path / "d.png")
    path = tmp_path / "f.tif"
    assert cv2.imwrite(str(path), np.zeros((4, 4, 3), np.float32))
    with pytest.raises(KabukiInputError, match="unsupported pixel type float32"):
        read_image(path)


def test_write_image_round_trip(tmp_path):
    rgb = _bgr_test_image()
    path = write_image(tmp_path / "o.png", rgb)
    np.testing.assert_array_equal(read_image(path), rgb)
    np.testing.assert_array_equal(cv2.imread(str(path)), rgb[:, :, ::-1])  # stored as BGR
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 77, np.uint8)])
    write_image(tmp_path / "o.png", rgba)  # replaces
    np.testing.assert_array_equal(
        cv2.imread(str(path), cv2.IMREAD_UNCHANGED), rgba[:, :, [2, 1, 0, 3]]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.png"]


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((4, 4, 3), np.float32), "must be uint8, not float32"),
        (np.zeros((4, 4), np.uint8), r"shape \(h, w, 3\) or \(h, w, 4\), not \(4, 4\)"),
        (np.zeros((4, 4, 2), np.uint8), r"not \(4, 4, 2\)"),
        (np.zeros((0, 4, 3), np.uint8), r"not \(0, 4, 3\)"),
    ],
)
def test_write_image_errors(tmp_path, image, match):
    with pytest.raises(ValueError, match=match):
        write_image(tmp_path / "o.png", image)
    assert not any(tmp_path.iterdir())


def test_write_image_needspng_bytes(tmp_path):
    with pytest.raises(KabukiInputError, match=r"must end in \.png"):
        write_image(tmp_path / "o.jpg", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(KabukiInputError, match="does not exist"):
        write_image(tmp_path / "no" / "o.png", np.zeros((2, 2, 3), np.uint8))


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_new_and_replace(tmp_path):
    path = atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()
    os.chmod(path, 0o600)
    atomic_write_text(path, "ä\r\nb")
    assert path.read_bytes() == "ä\r\nb".encode()  # no newline translation
    assert path.stat().st_mode & 0o777 == 0o600  # a replaced file keeps its permissions
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_atomic_write_failure_leaves_the_old_file(tmp_path, monkeypatch):
    path = _write(tmp_path, "a.txt", "old")

    def broken_fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="Input/output error"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_atomic_write_errors(tmp_path):
    with pytest.raises(KabukiInputError, match=r"the directory .*missing does not exist"):
        atomic_write_bytes(tmp_path / "missing" / "a", b"x")
    with pytest.raises(KabukiInputError, match="is a directory"):
        atomic_write_bytes(tmp_path, b"x")
    with pytest.raises(TypeError):
        atomic_write_bytes(tmp_path / "a", "text")
    with pytest.raises(TypeError, match="text must be a str"):
        atomic_write_text(tmp_path / "a", b"bytes")
    assert not any(tmp_path.iterdir())


def test_atomic_path(tmp_path):
    target = _write(tmp_path, "mesh.glb", "old")
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".glb" and tmp.name.startswith(".")
        tmp.write_text("new")
        assert target.read_text() == "old"  # not replaced before the block ends
    assert target.read_text() == "new"

    with pytest.raises(RuntimeError, match="writer failed"), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "new"

    with pytest.raises(FileNotFoundError, match="nothing was written"), atomic_path(target):
        pass
    assert [p.name for p in tmp_path.iterdir()] == ["mesh.glb"]
    with pytest.raises(KabukiInputError, match="does not exist"), atomic_path(tmp_path / "x/y"):
        pass


# --------------------------------------------------------------------------- output dirs

OUTPUTS = ["face.glb", "fit.json"]


def test_staged_outputs_success(tmp_path):
    out = tmp_path / "new" / "out"
    with staged_outputs(out, OUTPUTS) as st:
        assert st.path("fit.json").parent != out
        st.path("face.glb").write_bytes(b"glb")
        write_json(st.path("fit.json"), {"ok": True})
        assert not (out / "fit.json").exists()  # nothing in place before the end
    assert _listing(out) == {"face.glb": b"glb", "fit.json": b'{\n  "ok": true\n}\n'}


def test_staged_outputs_failure_leaves_directory_as_it_was(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "face.glb", "old mesh")
    _write(out, "notes.txt", "mine")
    before = _listing(out)
    with (
        pytest.raises(ZeroDivisionError),
        staged_outputs(out, OUTPUTS, overwrite=True) as st,
    ):
        st.path("face.glb").write_bytes(b"new mesh")
        raise ZeroDivisionError("the run fails before writing fit.json")
    assert _listing(out) == before
    # Directories made for a failed run are taken back.
    with pytest.raises(ZeroDivisionError), staged_outputs(tmp_path / "a" / "b", OUTPUTS) as st:
        st.path("fit.json").write_text("{}")
        raise ZeroDivisionError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_existing_outputs_need_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "face.glb", "old")
    _write(out, "fit.json", "{}")
    before = _listing(out)
    with pytest.raises(
        OutputExistsError, match=r"face\.glb, fit\.json exist already; pass --overwrite"
    ):
        prepare_output_dir(out, OUTPUTS)
    with pytest.raises(FileExistsError), staged_outputs(out, OUTPUTS):
        pytest.fail("the block must not run")
    assert _listing(out) == before
    with staged_outputs(out, OUTPUTS, overwrite=True) as st:
        for name in OUTPUTS:
            st.path(name).write_text("new")
    assert _listing(out) == {"face.glb": b"new", "fit.json": b"new"}


def test_output_dir_path_errors(tmp_path):
    blocker = _write(tmp_path, "out", "a file")
    with pytest.raises(KabukiInputError, match="output path exists and is not a directory"):
        prepare_output_dir(blocker, OUTPUTS)
    with pytest.raises(KabukiInputError, match="cannot create the output directory"):
        prepare_output_dir(blocker / "sub", OUTPUTS)
    out = tmp_path / "d"
    (out / "fit.json").mkdir(parents=True)
    with pytest.raises(
        KabukiInputError, match=r"is a directory; cannot write the output fit\.json"
    ):
        prepare_output_dir(out, OUTPUTS, overwrite=True)
    assert blocker.read_text() == "a file"


@pytest.mark.parametrize(
    ("files", "error", "match"),
    [
        (["a/b.png"], ValueError, "plain file name"),
        ([".."], ValueError, "plain file name"),
        ([""], ValueError, "plain file name"),
        (["a.png", "a.png"], ValueError, "listed twice"),
        ("fit.json", TypeError, "not a single string"),
    ],
)
def test_output_names_are_checked(tmp_path, files, error, match):
    with pytest.raises(error, match=match):
        prepare_output_dir(tmp_path / "out", files)
    assert not (tmp_path / "out").exists()


def test_staged_outputs_must_match_the_declaration(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match=r"declared but not written: fit\.json"):
        with staged_outputs(out, OUTPUTS) as st:
            st.path("face.glb").write_text("x")
    with pytest.raises(RuntimeError, match=r"written but not declared: face\.mtl"):
        with staged_outputs(out, OUTPUTS) as st:
            for name in OUTPUTS:
                st.path(name).write_text("x")
            (st.staging / "face.mtl").write_text("x")
    with pytest.raises(ValueError, match=r"'other\.png' is not a declared output"):
        with staged_outputs(out, OUTPUTS) as st:
            st.path("other.png")
    assert _listing(out) == {}


def test_staged_outputs_recheck_clashes_before_moving(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputExistsError, match=r"fit\.json exist"):
        with staged_outputs(out, OUTPUTS) as st:
            for name in OUTPUTS:
                st.path(name).write_text("mine")
            _write(out, "fit.json", "someone else's")  # appears while the run works
    assert _listing(out) == {"fit.json": b"someone else's"}


# --------------------------------------------------------------------------- JSON output


class _DuckArray:
    def __array__(self, dtype=None, copy=None):
        return np.array([1.5, 2.5])


def test_write_json_converts_numpy(tmp_path):
    obj = {
        "matrix": np.eye(2, dtype=np.float32),
        "count": np.int64(3),
        "flag": np.bool_(True),
        "scale": np.float32(0.5),
        "pair": (1, 2.0),
        "file": Path("a/b.png"),
        "duck": _DuckArray(),
        "none": None,
        "nested": [{"v": np.arange(3)}],
    }
    path = write_json(tmp_path / "fit.json", obj)
    assert json.loads(path.read_text()) == {
        "matrix": [[1.0, 0.0], [0.0, 1.0]],
        "count": 3,
        "flag": True,
        "scale": 0.5,
        "pair": [1, 2.0],
        "file": "a/b.png",
        "duck": [1.5, 2.5],
        "none": None,
        "nested": [{"v": [0, 1, 2]}],
    }


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        ({"pose": {"scale": float("nan")}}, r"^\$\.pose\.scale is nan; JSON has no NaN"),
        ({"points": {"3.12": [1.0, np.inf]}}, r"^\$\.points\['3\.12'\]\[1\] is inf"),
        ({"res": np.array([[0.0, 1.0], [-np.inf, 2.0]])}, r"^\$\.res\[1\]\[0\] is -inf"),
        ([np.float64("nan")], r"^\$\[0\] is nan"),
    ],
)
def test_write_json_rejects_non_finite(tmp_path, obj, match):
    with pytest.raises(ValueError, match=match):
        write_json(tmp_path / "fit.json", obj)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        ({1: "a"}, r"\$: dictionary keys must be strings, not 1"),
        ({"a": object()}, r"\$\.a: cannot write a object"),
        ({"a": np.array([1j])}, "dtype complex128"),
    ],
)
def test_write_json_rejects_other_types(tmp_path, obj, match):
    with pytest.raises(TypeError, match=match):
        write_json(tmp_path / "fit.json", obj)
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- outline


OUTLINE = [[230.0, 180.0], [240.0, 300.0], [280.0, 390.0], [320.0, 420.0], [360.0, 390.0]]


def test_outline_round_trip_and_default(tmp_path):
    path = _points_json(tmp_path, {"points": FACE, "outline": OUTLINE})
    fp = read_points(path, image_size=(640, 480))
    np.testing.assert_array_equal(fp.outline, OUTLINE)
    assert fp.outline.dtype == np.float64 and not fp.outline.flags.writeable
    back = read_points(write_points(tmp_path / "back.json", fp))
    np.testing.assert_array_equal(back.outline, OUTLINE)
    assert back.as_dict()["outline"] == OUTLINE
    # Without one: an empty (0, 2) array, and files are written as before.
    plain = read_points(_points_json(tmp_path, {"points": FACE}, "plain.json"))
    assert plain.outline.shape == (0, 2)
    assert "outline" not in plain.as_dict()
    assert read_points(_points_json(tmp_path, {"points": FACE, "outline": []})).outline.size == 0
    # Subsets keep the outline: it belongs to the drawing, not to a named point.
    np.testing.assert_array_equal(fp.subset(["2.1", "9.3"]).outline, OUTLINE)


def test_outline_in_the_constructor():
    fp = FeaturePoints(names=("2.1",), xy=[[1.0, 2.0]], outline=np.array(OUTLINE))
    assert fp.outline.shape == (5, 2)
    with pytest.raises(ValueError, match=r"outline must have shape \(k, 2\)"):
        FeaturePoints(names=(), xy=[], outline=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="outline must be finite"):
        FeaturePoints(names=(), xy=[], outline=[[0.0, np.inf]] * 3)


@pytest.mark.parametrize(
    ("outline", "match"),
    [
        ({"x": 1}, "'outline' must be a list of"),
        ([[1, 2], [3, 4]], "'outline' has 2 vertices; a contour needs at least 3"),
        ([[1, 2], [3, 4], "5,6"], r"outline\[2\] must be a pair of numbers"),
        ([[1, 2], [3, 4], [5, None]], r"outline\[2\] must be a pair"),
        ([[1, 2], [3, 4], [5, 1e999]], r"outline\[2\] has a non-finite coordinate"),
        ([[1, 2], [3, 4], [3, 4], [9, 0]], r"outline\[2\] repeats outline\[1\] at \(3, 4\)"),
        ([[0, 0], [10, 10], [20, 20.01]], "the 3 outline vertices lie \\(nearly\\) on one line"),
        ([[1, 2], [3, 4], [700, 9]], r"point 'outline\[2\]' at \(700, 9\) lies outside"),
    ],
)
def test_outline_errors(tmp_path, outline, match):
    path = _points_json(tmp_path, {"points": FACE, "outline": outline})
    with pytest.raises(KabukiInputError, match=match):
        read_points(path, image_size=(640, 480))


def test_outline_count_is_bounded(tmp_path):
    from kabuki_jax.io import MAX_OUTLINE_POINTS

    t = np.linspace(0, np.pi, MAX_OUTLINE_POINTS)
    ring = np.c_[320 + 200 * np.cos(t), 240 + 200 * np.sin(t)].tolist()
    assert len(read_points(_points_json(tmp_path, {"points": FACE, "outline": ring})).outline) == (
        MAX_OUTLINE_POINTS
    )
    with pytest.raises(KabukiInputError, match=f"has {MAX_OUTLINE_POINTS + 1} vertices; at most"):
        read_points(_points_json(tmp_path, {"points": FACE, "outline": [*ring, [1.0, 1.0]]}))


def test_pts_jaw_line_is_the_outline(tmp_path, ibug_rows):
    fp = read_points(_write(tmp_path, "face.pts", _pts_text(ibug_rows)))
    np.testing.assert_array_equal(fp.outline, ibug_rows[:17])  # landmarks 1–17, in order
    # The named points are as before: the chin (9) is both a point and an outline vertex.
    assert fp.names == tuple(IBUG68_TO_MPEG4[k] for k in sorted(IBUG68_TO_MPEG4))
    np.testing.assert_array_equal(fp.xy[fp.names.index("2.1")], fp.outline[8])
    back = read_points(write_points(tmp_path / "face.json", fp))
    np.testing.assert_array_equal(back.outline, ibug_rows[:17])


def test_pts_outline_is_checked(tmp_path, ibug_rows):
    rows = ibug_rows.copy()
    rows[4] = rows[3]
    with pytest.raises(KabukiInputError, match=r"outline\[4\] repeats outline\[3\]"):
        read_points(_write(tmp_path, "face.pts", _pts_text(rows)))
    rows = ibug_rows.copy()
    rows[0] = [-5.0, 20.0]
    with pytest.raises(KabukiInputError, match=r"'outline\[0\]' at \(-5, 20\) lies outside"):
        read_points(_write(tmp_path, "face.pts", _pts_text(rows)), image_size=(480, 480))


# --------------------------------------------------------------------------- hostile input
# Each failure class found by fuzzing (issue 12), closed at its cause; the fuzz suite
# (tests/test_fuzz.py) checks the same guarantees on generated input.


def _face_text(**replace: str) -> str:
    """The FACE file as JSON text, with literal tokens replaced (to write what json can't)."""
    text = json.dumps({"points": FACE})
    for old, new in replace.items():
        text = text.replace(old, new)
    return text


def test_integer_coordinate_past_float_range(tmp_path):
    # Issue 12, failure 1: float() of such an int overflowed with a plain OverflowError.
    big = "1" + "0" * 309
    path = _write(tmp_path, "big.json", _face_text(**{"250.0": big}))
    with pytest.raises(KabukiInputError, match=r"big\.json: a number of 310 characters"):
        read_points(path)
    # The same value from code reads as the non-finite number it is.
    with pytest.raises(KabukiInputError, match=r"points\['3\.12'\] has a non-finite"):
        FeaturePoints.from_dict({"points": {**FACE, "3.12": [10**309, 0]}})
    with pytest.raises(KabukiInputError, match=r"non-finite coordinate \[250.0, -inf\]"):
        FeaturePoints.from_dict({"points": {**FACE, "3.12": [250, -(10**400)]}})


def test_coordinates_and_vertices_are_bounded():
    with pytest.raises(KabukiInputError, match=r"\[2e\+09, 200\] is farther than 1e\+09 pixels"):
        FeaturePoints.from_dict({"points": {**FACE, "3.12": [2e9, 200]}})
    extra = [{"name": "m", "vertex": 2**31, "xy": [300, 300]}]
    with pytest.raises(KabukiInputError, match=r"must lie in \[0, 2147483647\], not 2147483648"):
        FeaturePoints.from_dict({"points": FACE, "extra": extra})
    extra = [{"name": "m", "vertex": 10**5000, "xy": [300, 300]}]
    with pytest.raises(KabukiInputError, match=r"not an integer of about 5000 digits$"):
        FeaturePoints.from_dict({"points": FACE, "extra": extra})


@pytest.mark.parametrize("where", ["vertex", "unknown key", "string"])
def test_integer_literal_of_thousands_of_digits(tmp_path, where):
    # Issue 12, failure 2: json.loads raised a plain ValueError (Python's 4300-digit limit),
    # which escaped the reader's wrapping.
    digits = "7" * 5000
    extra = [{"name": "m", "vertex": 1, "xy": [300, 300]}]
    text = json.dumps({"points": FACE, "extra": extra})
    if where == "vertex":
        text = text.replace('"vertex": 1', f'"vertex": {digits}')
    elif where == "unknown key":
        text = text[:-1] + f', "n": {digits}}}'
    else:  # inside a string it is only text, and the name's own limit applies
        text = text.replace('"name": "m"', f'"name": "{digits}"')
    path = _write(tmp_path, "digits.json", text)
    match = "has 5000 characters; at most 100" if where == "string" else "a number of 5000 char"
    with pytest.raises(KabukiInputError, match=rf"^{re.escape(str(path))}: .*{match}") as info:
        read_points(path)
    assert len(str(info.value)) < len(str(path)) + 200


@pytest.mark.parametrize(
    "text",
    [
        "[" * 995,
        '{"a":' * 995,
        "[" * 40 + "]" * 40,  # balanced, still too deep
        '{"points": ' + "[" * 100_000,
    ],
)
def test_deep_nesting_is_refused_before_parsing(tmp_path, text):
    # Issue 12, failure 3: json.loads recursed into a RecursionError.
    path = _write(tmp_path, "deep.json", text)
    with pytest.raises(KabukiInputError, match=r"deep\.json: JSON nested \d+ levels deep; at most"):
        read_points(path)


def test_brackets_inside_strings_do_not_count(tmp_path):
    from kabuki_jax.io import MAX_JSON_DEPTH

    name = '[{\\"\\\\' * 20  # brackets, an escaped quote and an escaped backslash, 20 times
    doc = _face_text()[:-1] + f', "extra": [{{"name": "{name}", "vertex": 3, "xy": [1, 2]}}]}}'
    fp = read_points(_write(tmp_path, "names.json", doc))
    assert fp.extra[0].name == '[{"\\' * 20
    assert "[" * (MAX_JSON_DEPTH + 1) not in doc[: doc.index("name")]
    # Exactly at the limit is fine; one more is not.
    ok = '{"points": ' + "[" * (MAX_JSON_DEPTH - 1) + "]" * (MAX_JSON_DEPTH - 1) + "}"
    with pytest.raises(KabukiInputError, match="'points' must be an object"):
        read_points(_write(tmp_path, "ok.json", ok))
    deep = '{"points": ' + "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH + "}"
    with pytest.raises(KabukiInputError, match=f"nested {MAX_JSON_DEPTH + 1} levels"):
        read_points(_write(tmp_path, "deep.json", deep))


def test_large_files_are_refused_unread(tmp_path, monkeypatch):
    from kabuki_jax.io import MAX_POINTS_FILE_BYTES

    path = _write(tmp_path, "huge.json", b" " * (MAX_POINTS_FILE_BYTES + 1))
    with pytest.raises(KabukiInputError, match=r"huge\.json: points file is larger than .*2 MiB"):
        read_points(path)
    # A regular file is read in one piece of its own size (read(n) allocates n bytes first).
    read = []
    real_open = Path.open

    def spy(self, *args, **kwargs):
        f = real_open(self, *args, **kwargs)
        real_read = f.read
        f.read = lambda n=-1: read.append(n) or real_read(n)
        return f

    monkeypatch.setattr(Path, "open", spy)
    small = _points_json(tmp_path, {"points": FACE})
    read_points(small)
    assert read == [small.stat().st_size + 1]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_endless_pipe_is_cut_off_at_the_limit(tmp_path):
    from kabuki_jax.io import MAX_POINTS_FILE_BYTES

    fifo = tmp_path / "endless.json"
    os.mkfifo(fifo)
    written = []

    def write_forever():
        try:
            with open(fifo, "wb") as f:
                while True:
                    f.write(b" " * 65536)
                    written.append(65536)
        except (BrokenPipeError, ValueError):
            pass

    writer = threading.Thread(target=write_forever, daemon=True)
    writer.start()
    with pytest.raises(KabukiInputError, match=r"endless\.json: points file is larger than"):
        read_points(fifo)
    writer.join(timeout=10)
    assert not writer.is_alive()
    assert sum(written) <= MAX_POINTS_FILE_BYTES + 2**20


def test_point_count_is_bounded_before_any_work(tmp_path):
    # Issue 12, failure 4: 6,000 extras peaked at 1.9 GB in the degeneracy check.
    from kabuki_jax.io import MAX_POINTS

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 600, size=(6000, 2))
    extra = [{"name": f"e{i}", "vertex": i, "xy": p} for i, p in enumerate(xy.tolist())]
    path = _points_json(tmp_path, {"points": FACE, "extra": extra})
    with pytest.raises(KabukiInputError, match=rf"has 8 \+ 6000 points .*at most {MAX_POINTS}"):
        read_points(path)
    # At the limit the whole read stays small.
    keep = MAX_POINTS - len(FACE)
    path = _points_json(tmp_path, {"points": FACE, "extra": extra[:keep]}, "most.json")
    tracemalloc.start()
    try:
        fp = read_points(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(fp.extra) == keep
    assert peak < 8 * 2**20, peak


def _doubled_reference(xy: np.ndarray, names, tol: float):
    """Brute force: the first pair (i < j) within tol that may not share a position."""
    from kabuki_jax.io._points import _MAY_COINCIDE

    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            close = np.hypot(*(xy[i] - xy[j])) <= tol
            if close and frozenset((names[i], names[j])) not in _MAY_COINCIDE:
                return i, j
    return None


def test_doubled_points_match_brute_force():
    from kabuki_jax.io._points import _doubled, _unit_scaled

    rng = np.random.default_rng(4)
    fdps = ("2.2", "2.3", "3.1", "3.3", "9.3", "2.1", "3.12", "3.7")
    for trial in range(300):
        n = int(rng.integers(2, 40))
        # Points on a coarse grid near the tolerance, so that near and exact ties are common.
        tol_px = 1e-6 * 500.0
        xy = 500.0 * np.ones((n, 2)) - rng.integers(0, 4, size=(n, 2)) * tol_px * 0.7
        if trial % 3 == 0:
            xy = rng.uniform(0, 500, size=(n, 2))
            xy[rng.integers(n)] = xy[rng.integers(n)]
        names = [fdps[k] if k < len(fdps) else f"e{k}" for k in rng.permutation(n + 8)[:n]]
        u, tol = _unit_scaled(xy)
        found = _doubled(u, tuple(names), tol)
        expect = _doubled_reference(u, names, tol)
        if expect is None:
            assert found is None, (xy, names)
        else:
            assert found is not None
            i, j = found
            assert np.hypot(*(u[i] - u[j])) <= tol and i < j
            assert frozenset((names[i], names[j])) not in _MAY_COINCIDE_FOR_TEST


_MAY_COINCIDE_FOR_TEST = {frozenset(p) for p in (("2.2", "2.3"), ("3.1", "3.3"))}


def test_degeneracy_check_is_linear_in_memory():
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 4000, size=(20_000, 2))
    names = [f"p{i}" for i in range(len(xy))]
    tracemalloc.start()
    try:
        check_degenerate(xy, names)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40 * 2**20, peak  # the (n, n, 2) array alone was 6.4 GB
    xy[17_345] = xy[3]
    with pytest.raises(KabukiInputError, match="points 'p3' and 'p17345' are at the same"):
        check_degenerate(xy, names)
    # Many points in one place: the first three of them hold a refused pair.
    crowd = np.r_[xy[:100], np.repeat(xy[200:201], 50, axis=0)]
    with pytest.raises(KabukiInputError, match="points 'p100' and 'p101' are at the same"):
        check_degenerate(crowd, names[: len(crowd)])
    with pytest.raises(ValueError, match="xy must be finite"):
        check_degenerate([[0.0, 1.0], [np.nan, 2.0]], ["a", "b"])


@pytest.mark.parametrize("colour_type", [0, 2, 6])  # grey, RGB, RGBA
def test_decompression_bomb_is_refused_from_its_header(tmp_path, colour_type):
    # Issue 12, failure 5: a 389 KB PNG declaring 20,000² pixels peaked at 1.75 GB, and under
    # a memory cap the message blamed the format.
    path = _write(tmp_path, "bomb.png", png_bytes(20_000, 20_000, colour_type=colour_type))
    tracemalloc.start()
    try:
        with pytest.raises(
            KabukiInputError,
            match=r"bomb\.png: the image is 20000×20000 = 400,000,000 pixels, more than the "
            r"limit of 67,108,864; pass --max-pixels",
        ):
            read_image(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * 2**20, peak


def test_max_pixels_lowers_and_raises_the_limit(tmp_path):
    from PIL import Image

    path = tmp_path / "small.png"
    write_image(path, np.zeros((30, 40, 3), np.uint8))
    assert read_image(path, max_pixels=1200).shape == (30, 40, 3)
    with pytest.raises(
        KabukiInputError, match="40×30 = 1,200 pixels, more than the limit of 1,199"
    ):
        read_image(path, max_pixels=1199)
    # Past Pillow's own bomb limit (2 × 89,478,485) the header is still read, and Pillow's
    # limit is as it was afterwards. The pixels here are garbage, so decoding then fails.
    before = Image.MAX_IMAGE_PIXELS
    bomb = _write(tmp_path, "bomb.png", png_bytes(20_000, 20_000))
    with pytest.raises(KabukiInputError, match=r"the 20000×20000 image cannot be decoded"):
        read_image(bomb, max_pixels=400_000_000)
    assert Image.MAX_IMAGE_PIXELS == before
    with pytest.raises(KabukiInputError, match=r"is 30000×30000 = 900,000,000 pixels, more than"):
        read_image(_write(tmp_path, "b2.png", png_bytes(30_000, 30_000)), max_pixels=200_000_000)
    assert Image.MAX_IMAGE_PIXELS == before
    for bad in (0, -1, 2**30 + 1, 1.5, True, "10"):
        with pytest.raises(ValueError, match="max_pixels must"):
            read_image(path, max_pixels=bad)


def test_image_files_are_bounded_in_bytes(tmp_path):
    # Eight bytes a pixel and 16 MiB: with max_pixels=1 a file of 16 MiB + 9 bytes is refused.
    path = _write(tmp_path, "big.png", png_bytes(1, 1) + b"\0" * (16 * 2**20))
    with pytest.raises(KabukiInputError, match=r"big\.png: image is larger than the limit of 16"):
        read_image(path, max_pixels=1)


def test_truncated_image_names_the_cause(tmp_path):
    path = tmp_path / "cut.png"
    write_image(path, np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    data = path.read_bytes()
    _write(tmp_path, "cut.png", data[: len(data) // 2])
    with pytest.raises(KabukiInputError, match=r"cut\.png: the 64×64 image cannot be decoded"):
        read_image(path)


def test_16_bit_alpha_conversion_in_blocks_matches_whole(tmp_path, monkeypatch):
    import kabuki_jax.io._images as images

    rng = np.random.default_rng(6)
    img = rng.integers(0, 65535, size=(37, 23, 4), endpoint=True).astype(np.uint16)
    path = tmp_path / "a.png"
    assert cv2.imwrite(str(path), img)
    whole = read_image(path)
    monkeypatch.setattr(images, "_BLOCK_VALUES", 23 * 3 * 2)  # two rows per block
    np.testing.assert_array_equal(read_image(path), whole)
    value = img[:, :, 2::-1].astype(np.float64) / 65535
    a = img[:, :, 3:].astype(np.float64) / 65535
    np.testing.assert_array_equal(whole, np.rint((value * a + 1 - a) * 255).astype(np.uint8))


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"points": FACE, "x" * 10**6: 1}, "unknown top-level key 'xxx"),
        ({"points": {**FACE, "y" * 10**6: [1, 2]}}, "unknown MPEG-4 feature point 'yyy"),
        ({"points": FACE, "view": "z" * 10**6}, "'view' must be one of .*, not 'zzz"),
        (
            {"points": FACE, "extra": [{"name": "n" * 10**6, "vertex": 1, "xy": [1, 2]}]},
            r"extra\[0\]\['name'\] 'nnn.*' has 1000000 characters; at most 100",
        ),
        (
            {"points": FACE, "extra": [{"name": "m", "vertex": 1, "xy": [1, 2], "k" * 10**6: 0}]},
            r"extra\[0\] has unknown key 'kkk",
        ),
        ({"points": {**FACE, "9.3": "w" * 10**6}}, r"must be a pair of numbers .*'www"),
    ],
)
def test_messages_quote_at_most_80_characters(tmp_path, doc, match):
    # Issue 12, problem 7: a 1 MB unknown key gave a 1 MB message.
    path = _points_json(tmp_path, doc)
    with pytest.raises(KabukiInputError, match=match) as info:
        read_points(path)
    message = str(info.value)
    assert len(message) < len(str(path)) + 250, len(message)
    assert "…" in message


def test_pts_messages_quote_at_most_40_characters(tmp_path, ibug_rows):
    lines = _pts_text(ibug_rows).splitlines()
    lines[5] = "q" * 10**6
    with pytest.raises(
        KabukiInputError, match=r"line 6: expected two numbers 'x y', got 'qqq"
    ) as e:
        read_points(_write(tmp_path, "long.pts", "\n".join(lines)))
    assert len(str(e.value)) < len(str(tmp_path)) + 150


def test_quoted():
    from kabuki_jax.io import quoted

    assert quoted("abc") == "'abc'"
    cut = quoted("a" * 200)
    assert cut == "'" + "a" * 79 + "…'" and len(cut) == 82
    assert quoted("\ud800") == "'\\ud800'"
    assert quoted(list(range(1000))) == "a list of 1000 items"
    assert quoted(10**1000) == "an integer of about 1000 digits"
    assert quoted(3) == "3" and quoted(None) == "None"


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("\\ud800", r"'\\ud800' is not valid Unicode \(a lone surrogate at 0\)"),
        ("ok\\udfffok", r"is not valid Unicode \(a lone surrogate at 2\)"),
        ("a" * 101, "has 101 characters; at most 100"),
        ("tab\\tname", r"holds a control character '\\t'"),
        ("nul\\u0000", r"holds a control character '\\x00'"),
    ],
)
def test_unencodable_and_unreasonable_names_are_refused_when_read(tmp_path, name, match):
    # Issue 12, problem 8: a lone surrogate passed, and the CLI failed after the whole fit.
    text = _face_text()[:-1] + f', "extra": [{{"name": "{name}", "vertex": 1, "xy": [1, 2]}}]}}'
    with pytest.raises(KabukiInputError, match=match):
        read_points(_write(tmp_path, "names.json", text))


def test_reasonable_names_are_kept(tmp_path):
    names = ["a" * 100, "ほくろ", "mole (left) — 2", "emoji 🎭"]
    extra = [{"name": n, "vertex": i, "xy": [10 + i, 20 + 3 * i]} for i, n in enumerate(names)]
    fp = read_points(_points_json(tmp_path, {"points": FACE, "extra": extra}))
    assert [e.name for e in fp.extra] == names
    back = read_points(write_points(tmp_path / "back.json", fp))
    assert [e.name for e in back.extra] == names


def test_extra_points_built_in_code_are_checked_too():
    e = ExtraPoint("mole", np.int64(3), (np.float32(1.5), 2))
    assert e == ExtraPoint("mole", 3, (1.5, 2.0)) and type(e.vertex) is int


def test_extra_point_errors():
    for args, match in [
        (("\ud800", 1, (1, 2)), "not valid Unicode"),
        (("a" * 101, 1, (1, 2)), "has 101 characters"),
        (("", 1, (1, 2)), "must be a non-empty string"),
        (("a", -1, (1, 2)), r"must lie in \[0, 2147483647\], not -1"),
        (("a", True, (1, 2)), "vertex must be an integer, not True"),
        (("a", 1, (1, float("nan"))), "xy must be two finite numbers"),
        (("a", 1, (1,)), "xy must be two finite numbers"),
    ]:
        with pytest.raises(ValueError, match=match):
            ExtraPoint(*args)


def test_decoder_complaints_are_caught_also_from_threads(tmp_path, capfd):
    # libpng prints "libpng error: ..." to the process's stderr; it becomes the quoted cause,
    # also when several threads decode at once (one shared redirection of descriptor 2).
    good = tmp_path / "good.png"
    write_image(good, np.random.default_rng(7).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    data = good.read_bytes()
    bad = _write(tmp_path, "bad.png", data[:100] + b"x" * 10 + data[110:])
    errors = []

    def work(i: int) -> None:
        for k in range(10):
            try:
                read_image(bad if (i + k) % 2 else good)
            except KabukiInputError as err:
                errors.append(str(err))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(errors) == 20
    assert all(e.endswith("'libpng error: IDAT: CRC error'") for e in errors), errors[0]
    os.write(2, b"after\n")  # descriptor 2 is the process's stderr again
    assert capfd.readouterr().err == "after\n"
