"""Fuzzing the readers: every input gives a valid result or a `KabukiInputError`.

Hypothesis generates points files (JSON and iBUG ``.pts``) and image files, from plausible to
hostile: wrong types, huge and non-finite numbers, unknown and over-long names, lone
surrogates, deep nesting, truncated and spliced bytes, forged image headers. For each, the
reader must either return a result that meets every documented guarantee (checked here, and
read back through the writer) or raise `KabukiInputError` with a one-line message that starts
with the file. Any other exception is a failure. Memory is traced for each input.

The number of examples is small for CI and deterministic; ``KABUKI_FUZZ_EXAMPLES=5000`` (and
``KABUKI_FUZZ_RANDOM=1`` for fresh seeds) fuzzes deeper by hand. `test_worst_case_files_*`
then reads the largest inputs the documented limits allow in a separate process and checks
its memory and time.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
import textwrap
import tracemalloc
import zlib
from pathlib import Path

import cv2
import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from kabuki_jax.face import FDP_TABLE
from kabuki_jax.io import (
    MAX_COORDINATE,
    MAX_IMAGE_PIXELS,
    MAX_NAME_LENGTH,
    MAX_OUTLINE_POINTS,
    MAX_POINTS,
    MAX_POINTS_FILE_BYTES,
    MAX_VERTEX_INDEX,
    VIEWS,
    FeaturePoints,
    KabukiInputError,
    read_image,
    read_points,
    write_points,
)

EXAMPLES = int(os.environ.get("KABUKI_FUZZ_EXAMPLES", "120"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=not os.environ.get("KABUKI_FUZZ_RANDOM"),
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# capfd is reset by hand for every example.
FUZZ_WITH_FIXTURE = settings(
    FUZZ, suppress_health_check=[*FUZZ.suppress_health_check, HealthCheck.function_scoped_fixture]
)
WIDTH, HEIGHT = 640, 480
FDP_NAMES = sorted(FDP_TABLE)

# --------------------------------------------------------------------------- strategies

HOSTILE_TEXT = st.sampled_from(
    ["", " ", "2.1 ", "3.12\n", "\ud800", "a\udfffb", "\x00", "\t", "é", "🎭", "[", '"', "\\"]
)
TEXT = st.one_of(st.text(max_size=8), HOSTILE_TEXT, st.text(min_size=90, max_size=120))
NUMBER = st.one_of(
    st.floats(-1e3, 1e3),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.integers(10**300, 10**330),  # past float64 as integers
    st.sampled_from([0, -0.0, 1e308, -1e308, 5e-324, 2**31, 2**63, 1e9, 1e9 + 1]),
)
JSON = st.recursive(
    st.one_of(st.none(), st.booleans(), NUMBER, TEXT),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(TEXT, inner, max_size=4)),
    max_leaves=8,
)
COORD = st.one_of(st.floats(0, WIDTH), st.floats(0, HEIGHT), st.integers(0, HEIGHT), NUMBER)
PAIR = st.one_of(
    st.tuples(st.floats(0, WIDTH), st.floats(0, HEIGHT)).map(list),  # plausible
    st.lists(COORD, min_size=2, max_size=2),
    st.lists(COORD, max_size=3),
    JSON,
)
NAME = st.one_of(st.sampled_from(FDP_NAMES), TEXT)
EXTRA = st.one_of(
    st.fixed_dictionaries(
        {
            "name": st.one_of(TEXT, JSON),
            "vertex": st.one_of(st.integers(0, 10**4), JSON),
            "xy": PAIR,
        },
        optional={"junk": JSON},
    ),
    JSON,
)
POINTS = st.one_of(st.dictionaries(NAME, PAIR, max_size=14), JSON)
DOCUMENT = st.one_of(
    st.fixed_dictionaries(
        {"points": POINTS},
        optional={
            "extra": st.one_of(st.lists(EXTRA, max_size=5), JSON),
            "outline": st.one_of(st.lists(PAIR, max_size=12), JSON),
            "view": st.one_of(st.sampled_from(VIEWS), JSON),
            "other": JSON,
        },
    ),
    JSON,
)


PLAIN_NAME = st.text(st.characters(categories=["L", "N", "Zs", "Pd"]), min_size=1, max_size=12)


@st.composite
def plausible_documents(draw):
    """Mostly valid files: a random face of 4–14 points, maybe extras and an outline."""
    names = draw(st.lists(st.sampled_from(FDP_NAMES), min_size=4, max_size=14, unique=True))
    xy = st.tuples(st.floats(0, WIDTH), st.floats(0, HEIGHT)).map(list)
    doc = {"points": {n: draw(xy) for n in names}}
    if draw(st.booleans()):
        doc["extra"] = [
            {
                "name": draw(PLAIN_NAME),
                "vertex": draw(st.integers(0, 9999)),
                "xy": draw(xy),
            }
            for _ in range(draw(st.integers(0, 3)))
        ]
    if draw(st.booleans()):
        doc["outline"] = draw(st.lists(xy, min_size=3, max_size=30))
    if draw(st.booleans()):
        doc["view"] = draw(st.sampled_from(VIEWS))
    return doc


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` truncated, spliced, bit-flipped, or flooded with brackets and digits."""
    how = draw(st.sampled_from(["keep"] * 5 + ["cut", "flip", "insert", "splice", "flood"]))
    if how == "keep" or not data:
        return data
    at = draw(st.integers(0, len(data) - 1))
    if how == "cut":
        return data[:at]
    if how == "flip":
        bit = draw(st.integers(0, 7))
        return data[:at] + bytes([data[at] ^ (1 << bit)]) + data[at + 1 :]
    if how == "insert":
        return data[:at] + draw(st.binary(max_size=16)) + data[at:]
    if how == "splice":
        end = draw(st.integers(at, len(data)))
        return data[:at] + draw(st.binary(max_size=8)) + data[end:]
    flood = draw(st.sampled_from([b"[", b"{", b'{"a":', b"9", b'"\\', b"\\", b"\n", b"[1,"]))
    return data[:at] + flood * draw(st.integers(1, 3000)) + data[at:]


@st.composite
def points_json_bytes(draw) -> bytes:
    doc = draw(st.one_of(plausible_documents(), DOCUMENT))
    text = json.dumps(doc, ensure_ascii=draw(st.booleans()), allow_nan=True)
    data = text.encode("utf-8", "surrogatepass")  # a lone surrogate becomes invalid UTF-8
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    return draw(mutated(data))


PTS_TOKEN = st.one_of(
    st.floats(0, HEIGHT).map(lambda v: f"{v:.3f}"),
    st.sampled_from(["nan", "inf", "-1", "1e999", "0x10", "1_0", "", "1,2", "7" * 400]),
    st.text(max_size=6).filter(lambda t: "\n" not in t and "\r" not in t),
)


@st.composite
def pts_bytes(draw) -> bytes:
    n = draw(st.sampled_from([68] * 6 + [67, 69, 0, 5]))
    if draw(st.integers(0, 4)) == 0:  # hostile rows
        rows = [" ".join(draw(st.lists(PTS_TOKEN, max_size=3))) for _ in range(n)]
    else:
        rows = [
            f"{draw(st.floats(0, WIDTH)):.3f} {draw(st.floats(0, HEIGHT)):.3f}" for _ in range(n)
        ]
    header = draw(
        st.sampled_from(
            [
                *[f"version: 1\nn_points: {n}\n"] * 4,
                f"n_points: {n}\n",
                "version: 2\nn_points: 68\n",
                "version: 1\nn_points: 68\nn_points: 68\n",
                "version: 1\nn_points: " + "9" * 5000 + "\n",
                "",
            ]
        )
    )
    text = header + "{\n" + "\n".join(rows) + "\n}\n"
    newline = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return draw(mutated(text.replace("\n", newline).encode("utf-8", "surrogatepass")))


# --------------------------------------------------------------------------- the guarantees


def _one_line_naming(err: KabukiInputError, path: Path) -> None:
    message = str(err)
    assert message.startswith(f"{path}: "), message
    assert "\n" not in message and "\r" not in message, message
    # Quoted input is cut to 80 characters; a message is never much longer than its parts.
    assert len(message) < len(str(path)) + 400, message


def _assert_valid_points(fp: FeaturePoints, image_size, tmp: Path) -> None:
    assert isinstance(fp, FeaturePoints)
    assert all(n in FDP_TABLE for n in fp.names)
    assert fp.xy.shape == (len(fp.names), 2) and fp.xy.dtype == np.float64
    assert 4 <= len(fp.names) + len(fp.extra) <= MAX_POINTS
    every = list(fp.names) + [e.name for e in fp.extra]
    assert len(set(every)) == len(every)
    for e in fp.extra:
        assert isinstance(e.name, str) and 0 < len(e.name) <= MAX_NAME_LENGTH
        e.name.encode("utf-8")  # never a lone surrogate
        assert e.name not in FDP_TABLE
        assert isinstance(e.vertex, int) and 0 <= e.vertex <= MAX_VERTEX_INDEX
    assert fp.outline.ndim == 2 and fp.outline.shape[1] == 2
    assert len(fp.outline) == 0 or 3 <= len(fp.outline) <= MAX_OUTLINE_POINTS
    coords = np.concatenate([fp.xy, np.array([e.xy for e in fp.extra]).reshape(-1, 2), fp.outline])
    assert np.isfinite(coords).all() and (np.abs(coords) <= MAX_COORDINATE).all()
    if image_size is not None:
        w, h = image_size
        assert ((coords >= 0) & (coords <= [w, h])).all()
    assert fp.view in VIEWS
    # What was accepted is written and read back exactly.
    back = read_points(write_points(tmp / "back.json", fp), image_size=image_size)
    assert back.names == fp.names and back.extra == fp.extra and back.view == fp.view
    np.testing.assert_array_equal(back.xy, fp.xy)
    np.testing.assert_array_equal(back.outline, fp.outline)


def _traced(fn):
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def _read_or_refuse(read, data: bytes, name: str, tmp: Path):
    """Read ``data`` as the file ``tmp/name``: (result, traced peak), or (None, 0) if refused."""
    path = tmp / name
    path.write_bytes(data)
    try:
        result, peak = _traced(lambda: read(path))
    except KabukiInputError as err:
        _one_line_naming(err, path)
        event("refused")
        return None, 0
    event("accepted")
    return result, peak


def _read_points_case(data: bytes, suffix: str, image_size) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        read = lambda path: read_points(path, image_size=image_size)
        fp, peak = _read_or_refuse(read, data, f"fuzz{suffix}", Path(tmp))
        if fp is not None:
            # The inputs here are at most a few hundred KB; reading one costs a few MB at most.
            assert peak < 32 * 2**20, peak
            _assert_valid_points(fp, image_size, Path(tmp))


IMAGE_SIZE = st.sampled_from([None, (WIDTH, HEIGHT), (WIDTH, HEIGHT), (50, 50)])


@FUZZ
@given(data=points_json_bytes(), image_size=IMAGE_SIZE)
def test_fuzz_points_json(data, image_size):
    _read_points_case(data, ".json", image_size)


@FUZZ
@given(data=pts_bytes(), image_size=IMAGE_SIZE)
def test_fuzz_points_pts(data, image_size):
    _read_points_case(data, ".pts", image_size)


@FUZZ
@given(doc=st.one_of(plausible_documents(), DOCUMENT))
def test_fuzz_from_dict(doc):
    # The same checks for data built in code, where Python ints of any size can arrive.
    try:
        fp = FeaturePoints.from_dict(doc, source="doc")
    except KabukiInputError as err:
        assert str(err).startswith("doc: ") and "\n" not in str(err)
        assert len(str(err)) < 400
        return
    with tempfile.TemporaryDirectory() as tmp:
        _assert_valid_points(fp, None, Path(tmp))


# --------------------------------------------------------------------------- images


def _seed_image(kind: str, h: int, w: int, rng: np.random.Generator) -> bytes:
    channels = {"grey": 1, "rgb": 3, "rgba": 4, "grey16": 1, "rgb16": 3}[kind.split(".")[0]]
    dtype = np.uint16 if "16" in kind else np.uint8
    img = rng.integers(0, np.iinfo(dtype).max, size=(h, w, channels), endpoint=True, dtype=dtype)
    ok, buf = cv2.imencode("." + kind.split(".")[1], img)
    assert ok
    return buf.tobytes()


SEED_KINDS = [
    "grey.png",
    "rgb.png",
    "rgba.png",
    "grey16.png",
    "rgb16.png",
    "rgb.jpg",
    "grey.jpg",
    "rgb.tif",
    "rgba.tif",
    "rgb16.tif",
    "rgb.bmp",
    "rgb.webp",
    "grey.pgm",
    "rgb.ppm",
]


def _forge_png_size(data: bytes, width: int, height: int, fix_crc: bool) -> bytes:
    if not data.startswith(b"\x89PNG") or len(data) < 33:
        return data
    ihdr = data[12:16] + struct.pack(">II", width, height) + data[24:29]
    crc = struct.pack(">I", zlib.crc32(ihdr)) if fix_crc else data[29:33]
    return data[:12] + ihdr + crc + data[33:]


@st.composite
def image_bytes(draw) -> bytes:
    kind = draw(st.sampled_from(SEED_KINDS))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    data = _seed_image(kind, draw(st.integers(1, 12)), draw(st.integers(1, 12)), rng)
    if kind.endswith(".png") and draw(st.integers(0, 3)) == 0:
        size = st.sampled_from([0, 1, 63, 64, 65, 4096, 20_000, 2**31 - 1, 2**32 - 1])
        data = _forge_png_size(data, draw(size), draw(size), draw(st.booleans()))
    if draw(st.integers(0, 5)) == 0:
        data = draw(st.sampled_from([b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"II*\x00", b"BM"]))
        data += draw(st.binary(max_size=64))
    return draw(mutated(data))


MAX_FUZZ_PIXELS = 4096  # so that a forged header within the limit stays cheap to decode


@settings(
    FUZZ, suppress_health_check=[*FUZZ.suppress_health_check, HealthCheck.function_scoped_fixture]
)
@given(data=image_bytes())
def test_fuzz_read_image(data, capfd):
    with tempfile.TemporaryDirectory() as tmp:
        read = lambda path: read_image(path, max_pixels=MAX_FUZZ_PIXELS)
        img, peak = _read_or_refuse(read, data, "fuzz.img", Path(tmp))
        if img is not None:
            assert isinstance(img, np.ndarray) and img.dtype == np.uint8
            assert img.ndim == 3 and img.shape[2] == 3 and img.flags.c_contiguous
            assert 0 < img.shape[0] * img.shape[1] <= MAX_FUZZ_PIXELS
            # Decoded and converted: at most 16 bytes a pixel, and the file itself.
            assert peak < 16 * MAX_FUZZ_PIXELS + 2 * len(data) + 2**20, peak
    # Nothing reached the process's stderr (libpng and OpenCV print there directly).
    _, err = capfd.readouterr()
    assert err == "", err


# --------------------------------------------------------------------------- worst cases


def _worst_case_points() -> dict[str, bytes]:
    """The largest and most awkward points files under the documented limits."""
    limit = MAX_POINTS_FILE_BYTES
    rng = np.random.default_rng(0)
    face = {
        n: [float(x), float(y)]
        for n, (x, y) in zip(
            ("3.12", "3.7", "9.3", "8.4", "8.3", "2.1"), rng.uniform(100, 400, (6, 2)), strict=True
        )
    }
    extra = [
        {"name": f"extra point {i}", "vertex": i, "xy": p}
        for i, p in enumerate(rng.uniform(0, 600, (MAX_POINTS - len(face), 2)).tolist())
    ]
    t = np.linspace(0, 2 * np.pi, MAX_OUTLINE_POINTS, endpoint=False)
    ring = np.c_[300 + 250 * np.cos(t), 300 + 250 * np.sin(t)].tolist()
    valid = json.dumps({"points": face, "extra": extra, "outline": ring}).encode()
    assert len(valid) < limit
    pairs = b'{"points": {}, "outline": [' + b"[0,0]," * 11_999 + b"[0,0]]}"
    nested = b"[" * 31 + b"]" * 31 + b","
    return {
        "valid_at_the_limits.json": valid,
        "brackets.json": b"[" * limit,
        "balanced_at_depth_31.json": b"[" + nested * ((limit - 2) // len(nested) - 1) + b"[]]",
        "pairs.json": pairs,
        "empty_lists.json": b"[" + b"[]," * (limit // 3 - 2) + b"[]]",
        "empty_objects.json": b"[" + b"{}," * (limit // 3 - 2) + b"{}]",
        "digits.json": b"7" * limit,
        "floats.json": b"[" + b"0.5," * (limit // 4 - 2) + b"0.5]",
        "short_strings.json": b"[" + b'"ab",' * (limit // 5 - 2) + b'"ab"]',
        "long_string.json": b'["' + b"a" * (limit - 4) + b'"]',
        "escaped_quotes.json": b'"' + b'\\"' * (limit // 2 - 1),
        "unicode_escapes.json": b'"' + b"\\ud800" * (limit // 6 - 1) + b'"',
        "many_keys.json": b"{" + b",".join(b'"%d": 0' % i for i in range(limit // 12)) + b"}",
        "blank_lines.pts": b"\n" * limit,
        "spaces_lines.pts": b"  \n" * (limit // 3),
        "one_long_line.pts": b"version: 1\nn_points: 68\n{\n" + b"1" * (limit - 40) + b"\n}\n",
    }


WORST_CASE_CHILD = textwrap.dedent(
    """
    import json, resource, sys, time, tracemalloc
    from pathlib import Path
    from kabuki_jax.io import KabukiInputError, read_image, read_points

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    report = {}
    for line in sys.stdin:
        kind, name, max_pixels = line.split()
        path = Path(name)
        tracemalloc.start()
        t0 = time.perf_counter()
        try:
            if kind == "points":
                read_points(path)
            else:
                read_image(path, max_pixels=int(max_pixels))
            outcome = "read"
        except KabukiInputError as err:
            outcome = str(err)
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        report[path.name] = {"outcome": outcome, "seconds": seconds, "peak": peak}
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base
    print(json.dumps({"files": report, "rss_growth_kib": grown}))
    """
)


def png_bytes(width: int, height: int, idat: bytes = b"", colour_type: int = 0) -> bytes:
    """An 8-bit PNG declaring width × height; its pixel data ``idat`` may be anything."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data)
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour_type, 0, 0, 0)
    idat = idat or zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _png_bomb(side: int) -> bytes:
    """A real PNG of side × side zero pixels (grey), compressed about 1000 : 1."""
    z = zlib.compressobj(6)
    row = b"\0" * (side + 1)
    return png_bytes(side, side, b"".join(z.compress(row) for _ in range(side)) + z.flush())


def test_worst_case_files_stay_within_bounds(tmp_path):
    """The largest inputs the limits allow, read in a fresh process: memory and time bounded."""
    jobs = []
    for name, data in _worst_case_points().items():
        (tmp_path / name).write_bytes(data)
        jobs.append(("points", tmp_path / name, 0))
    side = 2048  # images: max_pixels = side², with a file at the limit of each kind
    rng = np.random.default_rng(1)
    images = {
        "bomb_9000.png": _png_bomb(9000),
        "at_limit_grey.png": _png_bomb(side),
        "at_limit_rgba16.png": cv2.imencode(
            ".png",
            rng.integers(0, 65535, (side, side, 4), dtype=np.uint16),
            [cv2.IMWRITE_PNG_COMPRESSION, 0],
        )[1].tobytes(),
        "at_limit_rgb.jpg": cv2.imencode(
            ".jpg", rng.integers(0, 255, (side, side, 3), dtype=np.uint8)
        )[1].tobytes(),
        "over_limit_by_one.png": _forge_png_size(_png_bomb(side), side, side + 1, True),
    }
    for name, data in images.items():
        (tmp_path / name).write_bytes(data)
        # The bomb meets the default limit, 8192²; the others the limit of side².
        jobs.append(("image", tmp_path / name, MAX_IMAGE_PIXELS if "bomb" in name else side**2))
    stdin = "".join(f"{kind} {path} {mp}\n" for kind, path, mp in jobs)
    run = subprocess.run(
        [sys.executable, "-c", WORST_CASE_CHILD],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert run.stderr == "", run.stderr  # nothing printed by the C libraries either
    report = json.loads(run.stdout)
    files = report["files"]
    for name, r in files.items():
        # A hang detector, not a speed target: reading any of these takes well under a second
        # on one core (see the README's Limits).
        assert r["seconds"] < 30, (name, r)
    for name in _worst_case_points():
        # Bounded through the file-size and container limits: below 20 times the file size.
        assert files[name]["peak"] < 20 * MAX_POINTS_FILE_BYTES, (name, files[name])
    assert files["valid_at_the_limits.json"]["outcome"] == "read"
    assert "nested" in files["brackets.json"]["outcome"]
    assert "a number of" in files["digits.json"]["outcome"]
    assert "has 12000 vertices; at most 10000" in files["pairs.json"]["outcome"]
    for name in ("balanced_at_depth_31.json", "empty_lists.json", "empty_objects.json"):
        assert "arrays and objects; a points file needs at most" in files[name]["outcome"]
    pixels = side * side
    # Issue 12, failure 5: a bomb is refused from its header, at the cost of reading the file.
    assert "9000×9000 = 81,000,000 pixels" in files["bomb_9000.png"]["outcome"]
    assert files["bomb_9000.png"]["peak"] < 2 * len(images["bomb_9000.png"]) + 2**20
    assert "more than the limit" in files["over_limit_by_one.png"]["outcome"]
    for name in ("at_limit_grey.png", "at_limit_rgba16.png", "at_limit_rgb.jpg"):
        assert files[name]["outcome"] == "read", (name, files[name])
        # The documented bound: at most 16 bytes a pixel (16-bit RGBA; 6 for 8-bit RGB) above
        # the file's own size, as traced by NumPy, through which OpenCV allocates its output.
        bound = (16 if "16" in name else 6) * pixels + len(images[name]) + 2**23
        assert files[name]["peak"] < bound, (name, files[name])
    # And the whole process, C allocations included, grew by less than the largest of them.
    largest = max(len(d) for d in images.values())
    assert report["rss_growth_kib"] * 1024 < 16 * pixels + 2 * largest + 64 * 2**20, report
