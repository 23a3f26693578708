"""``kabuki-jax fit-batch`` and ``merge-summaries``: a directory of drawings, with bad files,
reruns, shards and an interruption."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from kabuki_jax.camera import Pose, project
from kabuki_jax.cli import main
from kabuki_jax.collection import fit_collection, shard_of
from kabuki_jax.export import GEOMETRY_FILES, OUTPUT_FILES
from kabuki_jax.face import load_head
from kabuki_jax.io import write_image

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

NAMES = ("2.1", "3.12", "3.7", "3.11", "3.8", "8.4", "8.3", "9.3", "4.1", "4.2", "10.9", "10.10")
GOOD = ("alpha", "bravo", "charlie", "delta")
FAST = ["--quiet", "--chunk", "2", "--texture-size", "64"]


def _points(yaw: float) -> dict:
    head = load_head()
    pose = Pose.from_yaw_pitch_roll(yaw, 4.0, -2.0, t=(150.0, 200.0), scale=1200.0)
    xy = np.asarray(project(pose, np.asarray(head.fdp_positions(NAMES), np.float64)))
    return {"points": {n: [float(a), float(b)] for n, (a, b) in zip(NAMES, xy, strict=True)}}


@pytest.fixture(scope="module")
def collection(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("prints")
    for name, yaw in zip(GOOD, (0.0, 20.0, -25.0, 10.0), strict=True):
        (d / f"{name}.json").write_text(json.dumps(_points(yaw)))
    # one drawing with an image: it gets a texture and previews
    write_image(d / "alpha.png", np.full((400, 300, 3), 200, np.uint8))
    (d / "broken.json").write_text('{"points": {"3.12": [1, 2],')
    (d / "few.json").write_text(json.dumps({"points": {"3.12": [1, 2], "3.7": [5, 2]}}))
    (d / "twice.json").write_text(json.dumps(_points(0.0)))
    (d / "twice.pts").write_text("version: 1\n")
    (d / "unreadable.json").write_text(json.dumps(_points(5.0)))
    (d / "unreadable.jpg").write_bytes(b"not a jpeg")
    return d


def _summary(out: Path, name: str = "summary.json") -> dict:
    return json.loads((out / name).read_text())


def _no_partials(out: Path) -> None:
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_fit_batch_reports_and_skips_bad_files(collection, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["fit-batch", str(collection), "--out", str(out), *FAST]) == 1
    summary = _summary(out)
    status = {k: v["status"] for k, v in summary["drawings"].items()}
    assert status == {
        **dict.fromkeys(GOOD, "successful"),
        "broken": "invalid_input",
        "few": "invalid_input",
        "twice": "invalid_input",
        "unreadable": "invalid_input",
    }
    msgs = {k: v["message"] for k, v in summary["drawings"].items()}
    assert "broken.json" in msgs["broken"] and "\n" not in msgs["broken"]
    assert "2 points files" in msgs["twice"]
    assert "unreadable.jpg" in msgs["unreadable"]
    assert summary["complete"] and summary["counts"] == {"invalid_input": 4, "successful": 4}
    assert sorted(p.name for p in (out / "alpha").iterdir()) == sorted(OUTPUT_FILES)
    for name in GOOD[1:]:
        assert sorted(p.name for p in (out / name).iterdir()) == sorted(GEOMETRY_FILES)
        entry = summary["drawings"][name]
        assert entry["max_fit_error_px"] < 1e-3 and entry["output"] == name
        fit = json.loads((out / name / "fit.json").read_text())
        assert fit["pose"]["yaw_deg"] == pytest.approx(entry["pose"]["yaw_deg"])
    assert not (out / "broken").exists()
    _no_partials(out)
    assert "4 successful" in capsys.readouterr().out

    # A rerun fits nothing again: the outputs keep their bytes and times.
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*.glb")}
    assert main(["fit-batch", str(collection), "--out", str(out), *FAST]) == 1
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.glb")} == stamp
    assert _summary(out)["drawings"] == summary["drawings"]


def test_exit_status_zero_when_all_succeed(collection, tmp_path):
    good = tmp_path / "good"
    good.mkdir()
    for name in GOOD[1:]:
        (good / f"{name}.json").write_bytes((collection / f"{name}.json").read_bytes())
    out = tmp_path / "out"
    assert main(["fit-batch", str(good), "--out", str(out), "--no-texture", *FAST]) == 0
    assert _summary(out)["counts"] == {"successful": 3}


def test_shards_are_disjoint_and_merge(collection, tmp_path):
    out = tmp_path / "out"
    for i in range(2):
        argv = ["fit-batch", str(collection), "--out", str(out), "--shard", f"{i}/2", *FAST]
        assert main(argv) in (0, 1)
    parts = [_summary(out, f"summary-{i}-of-2.json")["drawings"] for i in range(2)]
    assert not set(parts[0]) & set(parts[1])
    for i, part in enumerate(parts):
        assert all(shard_of(name, 2) == i for name in part)
    assert main(["merge-summaries", str(out), "--quiet"]) == 1  # four drawings failed
    merged = _summary(out)
    assert set(merged["drawings"]) == {*GOOD, "broken", "few", "twice", "unreadable"}
    assert merged["complete"] and merged["missing_shards"] == []


def test_merge_errors_are_one_line(tmp_path, capsys):
    assert main(["merge-summaries", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no summary-I-of-N.json files" in err[0]
    (tmp_path / "summary-0-of-2.json").write_text("{}")
    assert main(["merge-summaries", str(tmp_path)]) == 2
    assert "not a kabuki-jax fit-batch summary" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--shard", "2/2"], "--shard 2/2: I should lie in"),
        (["--shard", "x"], "expected I/N"),
        (["--chunk", "0"], "--chunk should lie in"),
        (["--workers", "0"], "--workers should lie in"),
    ],
)
def test_fit_batch_argument_errors(collection, tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert main(["fit-batch", str(collection), "--out", str(out), "--quiet", *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_sigint_stops_within_a_chunk_and_a_rerun_goes_on(collection, tmp_path):
    from kabuki_jax.cli import _fit_kwargs, build_parser

    args = build_parser().parse_args(["fit-batch", str(collection), "--out", "x", *FAST])
    settings = _fit_kwargs(args)

    class Bar:  # the progress bar sends Ctrl-C after the first drawing is done
        def __init__(self, total):
            self.n = 0

        def update(self, k):
            self.n += k
            if self.n == 1:
                os.kill(os.getpid(), signal.SIGINT)

        def close(self):
            pass

    out = tmp_path / "out"
    status, counts = fit_collection(collection, out, settings=settings, chunk=2, progress_bar=Bar)
    assert status == 130
    done = _summary(out)["drawings"]
    # "twice" (refused up front) and at most two chunks of two: the one being written when
    # the signal came and the one being fitted; not all eight
    assert 2 <= len(done) <= 5 and sum(counts.values()) == len(done)
    dirs = [p.name for p in out.iterdir() if p.is_dir()]
    assert all((out / d / "fit.json").is_file() for d in dirs)  # whole or absent
    _no_partials(out)
    status, counts = fit_collection(collection, out, settings=settings, chunk=2)
    assert status == 1 and counts == {"invalid_input": 4, "successful": 4}


def test_workers_write_the_same_outputs_as_one(collection, tmp_path):
    """Baking and writing in two threads beside the fit changes nothing in what is written."""
    from kabuki_jax.cli import _fit_kwargs, build_parser
    from kabuki_jax.io import KabukiInputError

    args = build_parser().parse_args(["fit-batch", str(collection), "--out", "x", *FAST])
    settings = _fit_kwargs(args)
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        status, counts = fit_collection(
            collection, out, settings=settings, chunk=2, workers=workers
        )
        assert status == 1 and counts == {"invalid_input": 4, "successful": 4}
        runs[workers] = out
    one, two = (_summary(runs[w])["drawings"] for w in (1, 2))
    assert list(one) == list(two)
    for name in GOOD:
        fit_one, fit_two = (json.loads((runs[w] / name / "fit.json").read_text()) for w in (1, 2))
        del fit_one["timings_s"], fit_two["timings_s"]
        assert fit_one == fit_two
    texture = [(runs[w] / "alpha" / "texture.png").read_bytes() for w in (1, 2)]
    assert texture[0] == texture[1]
    with pytest.raises(KabukiInputError, match="`workers` should be an int"):
        fit_collection(collection, tmp_path / "w0", settings=settings, workers=0)
