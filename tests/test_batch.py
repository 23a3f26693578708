"""The batched core: a batch equals a loop of single fits, bad drawings get a status instead
of stopping the batch, new settings values reuse the compilation, devices share the work.

The drawings are the head morphed by its own shape targets and projected with known poses;
the fits see only the projected feature points.
"""

import json
import os
import subprocess
import sys
import textwrap
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import kabuki_jax as kj
from kabuki_jax import batch
from kabuki_jax.camera import Perspective, Pose, project
from kabuki_jax.face import load_head
from kabuki_jax.io import FeaturePoints
from kabuki_jax.render import camera_from_pose, visible_vertices

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

SIZE = (600, 800)
BLANK = np.full((SIZE[1], SIZE[0], 3), 255, np.uint8)
GROUPS = ("2", "3", "4", "5", "8", "9", "10", "11")
SHAPE = {"nose-scale-horiz-incr": 0.8, "mouth-scale-horiz-incr": 0.6, "l-eye-scale-incr": 0.5}
# (yaw, pitch, roll, view hint)
POSES = [(0.0, 5.0, -3.0, "front"), (35.0, 0.0, 4.0, "auto"), (-50.0, -6.0, 0.0, "right")]
F32 = jnp.float32


@pytest.fixture(scope="module")
def head():
    return load_head()


def drawn(head, yaw, pitch, roll, view="auto", noise=0.0, seed=0):
    truth = head.morph(SHAPE).astype(np.float64)
    pose = Pose.from_yaw_pitch_roll(yaw, pitch, roll, t=(300.0, 400.0), scale=2500.0)
    seen = visible_vertices(truth, head.faces, camera_from_pose(pose, SIZE))
    names = tuple(n for n in head.fdp_names if n.split(".")[0] in GROUPS and seen[head.fdp[n]])
    vertices = [head.fdp[n] for n in names]
    xy = np.asarray(project(pose, truth[vertices]))
    # Noise per vertex: names on one vertex (11.4 and 11.5 on a bald head) stay together.
    xy = xy + np.random.default_rng(seed).normal(0.0, noise, (len(truth), 2))[vertices]
    return FeaturePoints(names, xy, view=view)


def swapped(points: FeaturePoints) -> FeaturePoints:
    """The same pixels with every left/right label swapped (a common annotation mistake)."""
    from kabuki_jax.face import FDP_TABLE

    names = tuple(FDP_TABLE[n].mirror or n for n in points.names)
    return FeaturePoints(names, points.xy, view=points.view)


@pytest.fixture(scope="module")
def collection(head):
    good = [drawn(head, *p, noise=0.3, seed=i) for i, p in enumerate(POSES)]
    too_few = FeaturePoints(("3.12", "3.7", "9.3"), [(250, 350), (350, 350), (300, 420)])
    return [good[0], too_few, good[1], swapped(good[0]), good[2]]


@pytest.fixture(scope="module")
def batch_items(collection):
    return kj.fit_drawings(None, collection, texture=None, dtype=F32, chunk=4)


def _pixels(fit, vertices=None):
    return np.asarray(project(fit.pose, fit.vertices if vertices is None else vertices))


def test_a_drawings_fit_does_not_depend_on_its_batch(collection, batch_items):
    # Each drawing alone (padded to the same chunk) gives the very same numbers as in the
    # batch with other drawings, bad ones and padding around it.
    assert [it.index for it in batch_items] == list(range(len(collection)))
    assert sum(it.fit is not None for it in batch_items) == 4
    for points, item in zip(collection, batch_items, strict=True):
        (alone,) = kj.fit_drawings(None, [points], texture=None, dtype=F32, chunk=4)
        assert alone.status == item.status
        if item.fit is None:
            continue
        assert np.asarray(item.fit.registration.rms).dtype == np.float32
        assert np.abs(_pixels(item.fit) - _pixels(alone.fit)).max() <= 1e-5


def test_batch_equals_a_loop_of_fit_drawing_float32(collection, batch_items):
    # fit_drawing is the batch of one. On a CPU each drawing of a chunk runs unbatched
    # (`default_group() == 1`) in a program whose shapes depend only on the drawing's own
    # bucket (padded point and constraint counts), so the loop and the batch agree to the
    # last bit; the issue asks for 1e-5 px in float32.
    for points, item in zip(collection, batch_items, strict=True):
        single = kj.fit_drawing(None, points, texture=None, dtype=F32, throw=False)
        if item.fit is None:
            assert single is None
            continue
        assert item.status == single.status
        np.testing.assert_allclose(
            item.fit.registration.errors, single.registration.errors, atol=1e-5
        )
        assert np.abs(_pixels(item.fit) - _pixels(single)).max() <= 1e-5


def test_bad_drawings_get_a_status_and_do_not_stop_the_batch(batch_items, collection):
    statuses = [it.status for it in batch_items]
    assert statuses == ["successful", "invalid_input", "successful", "faces_away", "successful"]
    assert "at least 4 are needed" in batch_items[1].message
    assert batch_items[1].fit is None
    away = batch_items[3]
    assert away.message == "the points fit only a head facing away: are left and right swapped?"
    assert not away.ok and away.fit.status == "faces_away"
    for i in (0, 2, 4):
        fit = batch_items[i].fit
        assert fit.ok and fit.message == ""
        assert max(fit.point_errors_px().values()) < 1e-2  # float32 fits meet the points
    yaws = [float(batch_items[i].fit.pose.yaw_pitch_roll_deg()[0]) for i in (0, 2, 4)]
    np.testing.assert_allclose(yaws, [p[0] for p in POSES], atol=1.5)


def test_single_fit_raises_where_the_batch_records(collection):
    with pytest.raises(kj.FitError, match="facing away: are left and right swapped"):
        kj.fit_drawing(None, collection[3], texture=None, dtype=F32)
    with pytest.raises(kj.io.KabukiInputError, match="at least 4 are needed"):
        kj.fit_drawing(None, collection[1], texture=None, dtype=F32)
    with pytest.raises(kj.io.KabukiInputError, match="at least 4 are needed"):
        kj.fit_drawings(None, collection, texture=None, dtype=F32, chunk=4, throw=True)


def test_pose_against_the_view_hint_warns_and_is_recorded(head):
    profile_called_front = drawn(head, 90.0, 0.0, 0.0, view="front")
    with pytest.warns(kj.KabukiViewWarning, match="contradicts the view 'front'"):
        fit = kj.fit_drawing(None, profile_called_front, texture=None, dtype=F32)
    assert fit.ok and abs(float(fit.pose.yaw_pitch_roll_deg()[0]) - 90.0) < 2.0
    (text,) = fit.warnings
    summary = json.loads(json.dumps(kj.export.fit_summary(fit)))
    assert summary["warnings"] == [text]
    # The batch records it without warning (chunk=1: the program fit_drawing just compiled).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (item,) = kj.fit_drawings(None, [profile_called_front], texture=None, dtype=F32, chunk=1)
    assert item.fit.warnings == (text,)


def test_a_side_view_hint_keeps_the_pose_on_its_side(head):
    for yaw, view in ((40.0, "left"), (-40.0, "right")):
        fit = kj.fit_drawing(None, drawn(head, yaw, 0.0, 0.0, view=view), texture=None, dtype=F32)
        assert np.sign(float(fit.pose.yaw_pitch_roll_deg()[0])) == np.sign(yaw)
        assert fit.warnings == () and int(fit.registration.candidate) in (0, 1, 2)


def test_symmetric_points_fit_frontally(head):
    # Points drawn exactly symmetric: the mirror pair of candidate poses sits at opposite
    # yaws with equal losses, so rounding would pick the side. The frontal pose is kept, for
    # the points and for tiny asymmetric changes of them alike.
    from kabuki_jax.register import register

    names = ("3.12", "3.7", "3.11", "3.8", "8.4", "8.3", "9.3", "2.1")
    model = np.asarray(head.fdp_positions(names), np.float64)
    xy = np.stack([300.0 + 2000.0 * 0.8 * model[:, 0], 400.0 - 2000.0 * model[:, 1]], axis=1)
    swap = [1, 0, 3, 2, 5, 4, 6, 7]
    xy[:, 0] = 300.0 + 0.5 * ((xy[:, 0] - 300.0) - (xy[swap, 0] - 300.0))  # exactly symmetric
    for dx in (0.0, 1e-4, -1e-4):
        jittered = xy.copy()
        jittered[0, 0] += dx
        fit = register(model, jittered)
        assert abs(float(fit.pose.yaw_pitch_roll_deg()[0])) < 1e-3


def test_new_settings_values_do_not_recompile(collection):
    points = collection[0]
    kwargs = dict(texture=None, dtype=F32)

    def settings(i):
        registration = kj.RegistrationSettings(
            camera=kj.Orthographic() if i % 2 else Perspective(3000.0 + 500 * i),
            loss=kj.Huber(delta=1.0 + i),
            fix={"roll_deg": float(i)} if i else None,
            ambiguity=0.01 * (i + 1),
        )
        deformation = kj.DeformationSettings(
            shrink=0.5 + 0.1 * i, tol=1e-6 * (i + 1), lambda_floor=1e-4 * (i + 1), symmetric=i != 1
        )
        return dict(registration=registration, deformation=deformation)

    kj.fit_drawing(None, points, **settings(0), **kwargs)
    before = batch.TRACE_COUNT
    fits = [kj.fit_drawing(None, points, **settings(i), **kwargs) for i in (1, 2, 3)]
    assert batch.TRACE_COUNT == before
    # ... and the new values took effect.
    assert [f.registration_settings.to_json()["loss"]["scale_px"] for f in fits] == [2.0, 3.0, 4.0]
    rolls = [float(f.pose.yaw_pitch_roll_deg()[2]) for f in fits]
    np.testing.assert_allclose(rolls, [1.0, 2.0, 3.0], atol=1e-4)
    assert float(fits[1].pose.focal) == pytest.approx(4000.0)


SHARDED = textwrap.dedent(
    """
    import json, jax, numpy as np, kabuki_jax as kj
    from kabuki_jax.io import FeaturePoints
    assert jax.local_device_count() == 2, jax.devices()
    pts = [FeaturePoints(tuple(n), np.asarray(xy), view=v) for n, xy, v in POINTS]
    chunk, shards = kj.batch._geometry_chunk, []

    def spy(*args):  # where the compiled chunk's results live, before they come to the host
        out = chunk(*args)
        shards.append([s.data.shape[0] for s in out.registration.rms.addressable_shards])
        return out

    kj.batch._geometry_chunk = spy
    head = kj.load_head("makehuman")  # the collection's faces are made of its shape targets
    # identity=None: this process has no conftest, so the module's paper_pipeline is spelt out
    items = kj.fit_drawings(None, pts, head=head, texture=None, chunk=4, identity=None)
    print(json.dumps({
        "status": [it.status for it in items],
        "errors": [np.asarray(it.fit.registration.errors).tolist() for it in items],
        "given": [np.asarray(it.fit.deformation.projected).tolist() for it in items],
        "shards": shards,
    }))
    """
)


def test_sharded_over_two_host_devices(head, collection, batch_items):
    # The float32 chunk of four, split over two (host) devices: each holds, and so computes,
    # half of the chunk, and the results are those of one device to float32 rounding. The
    # two good drawings of one shape bucket (64 points, 64 constraints): one compilation in
    # the fresh process (the third good drawing, another bucket, would add a second).
    good = [0, 4]
    keys = {batch._prepare(0, None, collection[i], head, None, False, True).key for i in good}
    assert keys == {(64, 64, 0)}
    points = [[list(p.names), p.xy.tolist(), p.view] for p in (collection[i] for i in good)]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env.pop("JAX_ENABLE_X64", None)
    code = f"POINTS = {points!r}\n" + SHARDED
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1200
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == ["successful"] * len(good)
    # One chunk (one shape bucket), split two and two over the devices.
    assert out["shards"] == [[2, 2]]
    # Split over devices, each device's rows run vmapped together (one row of each device
    # per step), not one at a time as on one CPU device, so float32 rounds differently and
    # the solver may stop a step apart within its sqrt(eps) tolerance: 1.9e-3 px seen in the
    # registration errors (of 0.3–5 px). The deformation then meets each drawing's points.
    for k, i in enumerate(good):
        fit = batch_items[i].fit
        np.testing.assert_allclose(out["errors"][k], fit.registration.errors, atol=5e-3)
        np.testing.assert_allclose(out["given"][k], fit.deformation.projected, atol=5e-3)
        np.testing.assert_allclose(out["given"][k], fit.image_points, atol=1e-2)


@pytest.mark.parametrize(("prior", "deform"), [(False, False), (True, False), (False, True)])
def test_the_outline_splits_buckets_only_when_a_stage_fits_it(head, collection, prior, deform):
    """The identity prior and the deformation (``DeformationSettings(outline=True)``) match
    the drawn outline; with neither, a drawing with an outline shares a bucket (and a compiled
    program) with one without. Only the deformation adds constraint rows for it."""
    plain = collection[0]
    outlined = FeaturePoints(
        plain.names, plain.xy, view=plain.view, outline=[(200.0, 300.0), (210.0, 420.0)] * 5
    )
    a, b = (batch._prepare(0, None, p, head, None, prior, deform) for p in (plain, outlined))
    assert a.key[2] == 0
    assert b.key[2] == (32 if prior or deform else 0)  # ten points, bucket of 32
    assert b.constraints == a.constraints + (20 if deform else 0)  # two rows each at most


def test_compiled_fits_run_with_one_blas_thread():
    """``blas_limited`` (every compiled fit's wrapper) holds BLAS to one thread while the call
    runs, including its asynchronous result, and restores the count after."""
    import threadpoolctl

    from kabuki_jax._blas import blas_limited

    def blas_threads():
        return [
            i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"
        ]

    seen = []

    @blas_limited
    def fit(x):
        seen.append(blas_threads())
        return jnp.linalg.svd(x)[1]

    before = blas_threads()
    out = fit(jnp.eye(3))
    assert seen[0] and all(n == 1 for n in seen[0])
    assert blas_threads() == before
    np.testing.assert_allclose(np.asarray(out), 1.0, rtol=1e-6)


@pytest.mark.parametrize("idle", [False, True])
def test_eager_fits_keep_blas_threads_only_when_large_and_idle(idle, monkeypatch):
    import threadpoolctl

    from kabuki_jax import _blas

    def blas_threads():
        return [
            i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"
        ]

    before = blas_threads()
    monkeypatch.setattr(_blas, "_idle_core", lambda: idle)
    with _blas.eager_fit_threads(_blas.THREADS_FROM - 1) as kept:
        assert all(n == 1 for n in blas_threads())
    assert kept is False
    with _blas.eager_fit_threads(_blas.THREADS_FROM) as kept:
        inside = blas_threads()
    assert kept is idle
    assert inside == before if idle else all(n == 1 for n in inside)
    assert blas_threads() == before


@pytest.mark.parametrize(("idle_jiffies", "expected"), [(150, True), (100, False)])
def test_an_idle_core_is_measured_from_proc_stat(idle_jiffies, expected, monkeypatch):
    from kabuki_jax import _blas

    samples = iter([(0, 0), (idle_jiffies, 200)])  # 200 jiffies of 2 CPUs
    monkeypatch.setattr(_blas, "_cpu_times", lambda: next(samples))
    monkeypatch.setattr(_blas.os, "cpu_count", lambda: 2)
    assert _blas._idle_core(sample_s=0.0) is expected
    # Without /proc/stat the load average decides; it counts the caller itself (about 1).
    monkeypatch.setattr(_blas, "_cpu_times", lambda: None)
    load = 1.0 if expected else 2.0
    monkeypatch.setattr(_blas.os, "getloadavg", lambda: (load, 0.0, 0.0))
    assert _blas._idle_core() is expected
