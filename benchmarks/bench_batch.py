"""Many drawings at once: the batched core against eos-py, and fit-batch against a warm loop.

Run: ``python benchmarks/bench_batch.py [--quick]`` → ``benchmarks/RESULTS_batch.md``.

1. Geometry only (registration + deformation, 55–75 points per drawing, float32): the
   marginal time per drawing, from two batch sizes so that start-up and compilation cancel,
   against eos-py's ``fit_shape_and_pose`` (C++, Surrey model, 68 iBUG points) in the same run.
2. Full output (1024² textures and every file): ``kabuki-jax fit-batch`` against a warm
   Python loop of ``fit_drawing`` + ``export_fit``.
3. Scaling: time and peak memory for B = 100, 1,000, 10,000 drawings, geometry only, each
   in a fresh process (peak RSS is per process).

The eos model files are non-commercial (``../shared/data/eos_share``): used here only as the
reference being measured against.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EOS_SHARE = ROOT.parent / "shared" / "data" / "eos_share"
RESULTS = ROOT / "benchmarks" / "RESULTS_batch.md"


def _geometry_times(sizes, repeats, chunk):
    """Seconds for fit_drawings over B drawings (geometry only), warm, best of ``repeats``."""
    import kabuki_jax as kj
    from kabuki_jax.collection import synthetic_collection

    head = kj.load_head("makehuman")  # the collection's faces and extra points are its
    drawings = synthetic_collection(max(sizes), seed=1)
    points = [d.points for d in drawings]
    kj.fit_drawings(None, points[:chunk], texture=None, chunk=chunk, head=head)  # compile
    out = {}
    for b in sizes:
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            items = kj.fit_drawings(None, points[:b], texture=None, chunk=chunk, head=head)
            runs.append(time.perf_counter() - t0)
        out[b] = min(runs)
        ok = sum(it.ok for it in items)
        print(f"  geometry B={b}: {out[b]:.2f} s ({ok}/{b} successful)", flush=True)
    n_pts = [len(p.names) + len(p.extra) for p in points]
    return out, (min(n_pts), max(n_pts))


def _eos_times(n, repeats):
    """Seconds per eos fit_shape_and_pose on synthetic iBUG landmarks of its own model."""
    import eos
    import numpy as np

    s = str(EOS_SHARE)
    model = eos.morphablemodel.load_model(f"{s}/sfm_shape_3448.bin")
    blend = eos.morphablemodel.load_blendshapes(f"{s}/expression_blendshapes_3448.bin")
    mm = eos.morphablemodel.MorphableModel(
        model.get_shape_model(),
        blend,
        color_model=eos.morphablemodel.PcaModel(),
        vertex_definitions=None,
        texture_coordinates=model.get_texture_coordinates(),
    )
    mapper = eos.core.LandmarkMapper(f"{s}/ibug_to_sfm.txt")
    mean = np.asarray(model.get_shape_model().get_mean()).reshape(-1, 3)
    ids = [i for i in range(1, 69) if mapper.convert(str(i)) is not None]
    verts = mean[[int(mapper.convert(str(i))) for i in ids]]
    rng = np.random.default_rng(2)
    sets = []
    for _ in range(n):
        yaw = np.radians(rng.uniform(-40, 40))
        r = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        p = verts @ r.T
        xy = np.stack([512 + 3.0 * p[:, 0], 512 - 3.0 * p[:, 1]], 1) + rng.normal(
            0, 0.5, (len(ids), 2)
        )
        sets.append(
            [
                eos.core.Landmark(str(i), [float(x), float(y)])
                for i, (x, y) in zip(ids, xy, strict=True)
            ]
        )
    eos.fitting.fit_shape_and_pose(mm, sets[0], mapper, 1024, 1024, 5, None, 30.0)  # warm
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for lms in sets:
            eos.fitting.fit_shape_and_pose(mm, lms, mapper, 1024, 1024, 5, None, 30.0)
        runs.append((time.perf_counter() - t0) / n)
    return min(runs), len(ids)


def _write_collection(directory: Path, n: int, size: int = 1024) -> None:
    import numpy as np

    from kabuki_jax.collection import synthetic_collection
    from kabuki_jax.io import write_image, write_points

    rng = np.random.default_rng(3)
    for i, d in enumerate(synthetic_collection(n, seed=4)):
        write_points(directory / f"d{i:04d}.json", d.points)
        img = np.clip(200 + rng.normal(0, 20, (size, size, 3)), 0, 255).astype(np.uint8)
        write_image(directory / f"d{i:04d}.png", img)


def _full_output(n: int, workers: tuple[int | None, ...] = (None,)):
    """fit-batch on n drawings with 1024² images vs a warm loop of fit_drawing + export_fit;
    fit-batch once per ``workers`` entry (``None``: its default, the usable cores)."""
    import kabuki_jax as kj
    from kabuki_jax.cli import main
    from kabuki_jax.io import read_image, read_points

    head = kj.load_head("makehuman")  # the collection's faces and extra points are its
    work = Path(tempfile.mkdtemp(prefix="kj-bench-"))
    try:
        src = work / "in"
        src.mkdir()
        _write_collection(src, n)
        names = sorted(p.stem for p in src.glob("*.json"))
        # warm both paths (compilation, first texture bake) on one drawing
        warm = work / "warm"
        warm.mkdir()
        shutil.copy(src / f"{names[0]}.json", warm)
        shutil.copy(src / f"{names[0]}.png", warm)
        warm_argv = ["fit-batch", str(warm), "--out", str(work / "warm-out"), "--quiet"]
        main([*warm_argv, "--chunk", str(n), "--head", "makehuman"])
        image = read_image(src / f"{names[0]}.png")
        warm_points = read_points(src / f"{names[0]}.json")
        kj.export_fit(kj.fit_drawing(image, warm_points, head=head), work / "w2")

        t0 = time.perf_counter()
        for name in names:
            image = read_image(src / f"{name}.png")
            points = read_points(src / f"{name}.json", image_size=image.shape[1::-1])
            kj.export_fit(kj.fit_drawing(image, points, head=head), work / "loop" / name)
        loop = time.perf_counter() - t0

        batch = {}
        for w in workers:
            argv = ["fit-batch", str(src), "--out", str(work / f"batch-{w}"), "--quiet"]
            argv += ["--head", "makehuman"]
            argv += ["--chunk", str(n)] + ([] if w is None else ["--workers", str(w)])
            t0 = time.perf_counter()
            rc = main(argv)
            batch[w] = (time.perf_counter() - t0) / n
            assert rc == 0, rc
        stages = json.loads((work / "loop" / names[-1] / "fit.json").read_text())["timings_s"]
        return loop / n, batch if len(workers) > 1 else batch[workers[0]], stages
    finally:
        shutil.rmtree(work, ignore_errors=True)


SCALING_CHILD = """
import resource, sys, time
import kabuki_jax as kj
from kabuki_jax.collection import synthetic_collection
MAKEHUMAN = kj.load_head("makehuman")  # the collection's faces and extra points are its
b, chunk = int(sys.argv[1]), int(sys.argv[2])
pool = [d.points for d in synthetic_collection(min(b, 1000), seed=5)]
points = [pool[i % len(pool)] for i in range(b)]  # a long stream, never held as fits
t0 = time.perf_counter()
ok = 0
for item in kj.iter_fit_drawings(None, points, texture=None, chunk=chunk, head=MAKEHUMAN):
    ok += item.ok
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the parent across exec.
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0].split()[1]
print(time.perf_counter() - t0, ok, hwm)
"""


def _scaling(sizes, chunk):
    rows = []
    for b in sizes:
        proc = subprocess.run(
            [sys.executable, "-c", SCALING_CHILD, str(b), str(chunk)],
            capture_output=True,
            text=True,
            check=True,
        )
        seconds, ok, rss_kb = proc.stdout.split()[-3:]
        rows.append((b, float(seconds), int(ok), int(rss_kb) / 1024))
        print(f"  scaling B={b}: {float(seconds):.1f} s, peak RSS {int(rss_kb) / 1024:.0f} MiB")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    args = ap.parse_args()
    quick = args.quick
    chunk = 32 if quick else 64
    sizes = (chunk, 2 * chunk) if quick else (64, 256)
    only = os.environ.get("KJ_BENCH_SCALING_ONLY")  # e.g. "100,1000": just those rows
    if only:
        print(json.dumps(_scaling(tuple(int(b) for b in only.split(",")), chunk)))
        return
    full_only = os.environ.get("KJ_BENCH_FULL_ONLY")  # e.g. "16": the full-output row only,
    if full_only:  # fit-batch with one worker thread and with its default side by side
        loop_s, batch_s, stages = _full_output(int(full_only), (1, None))
        row = {"full_loop_s": loop_s, "full_batch_s": batch_s, "stages": stages}
        print(json.dumps({**row, "load": os.getloadavg(), "cores": os.cpu_count()}, default=str))
        return
    import jax

    device = f"{jax.devices()[0].platform} × {jax.local_device_count()}"
    print(f"geometry only, float32, chunk {chunk}, {device}", flush=True)
    times, (lo, hi) = _geometry_times(sizes, 1 if quick else 3, chunk)
    marginal = (times[sizes[1]] - times[sizes[0]]) / (sizes[1] - sizes[0])
    print(f"  marginal {1e3 * marginal:.2f} ms/drawing", flush=True)
    eos_s, eos_n = _eos_times(20 if quick else 100, 1 if quick else 3)
    print(f"  eos fit_shape_and_pose {1e3 * eos_s:.2f} ms/drawing ({eos_n} points)", flush=True)
    if os.environ.get("KJ_BENCH_GEOMETRY_ONLY"):  # the geometry row and eos's, side by side
        row = {"marginal_ms": 1e3 * marginal, "eos_ms": 1e3 * eos_s, "geometry_s": times}
        print(json.dumps({**row, "load": os.getloadavg(), "cores": os.cpu_count()}, default=str))
        return
    n_full = 4 if quick else 16
    loop_s, batch_s, stages = _full_output(n_full)
    print(f"full output: loop {loop_s:.2f} s/drawing, fit-batch {batch_s:.2f} s/drawing")
    scale_sizes = (100, 300) if quick else (100, 1000, 10000)
    scaling = _scaling(scale_sizes, chunk)
    report = {
        "device": device,
        "chunk": chunk,
        "points": [lo, hi],
        "geometry_s": times,
        "marginal_ms": 1e3 * marginal,
        "eos_ms": 1e3 * eos_s,
        "eos_points": eos_n,
        "full_loop_s": loop_s,
        "full_batch_s": batch_s,
        "full_n": n_full,
        "loop_stages_s": stages,
        "scaling": scaling,
        "load": os.getloadavg(),
        "peak_rss_parent_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    print(json.dumps(report, indent=1, default=str))
    if not quick:
        (ROOT / "benchmarks" / "results_batch.json").write_text(
            json.dumps(report, indent=1, default=str) + "\n"
        )


if __name__ == "__main__":
    main()
