"""Tests for kabuki_jax.io: points files, images, JSON and atomic output."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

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
    with pytest.raises(KabukiInputError, match="not an image that can be read.*not recognised"):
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


def test_write_image_needs_png(tmp_path):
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
