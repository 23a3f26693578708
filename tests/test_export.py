"""Exported fits: GLB and OBJ round trips through trimesh, fit.json, previews, atomic writes.

One fit of the demo's front drawing (256² texture) is built per module and exported once;
every test reads that export or writes new ones from the same fit, so only one fit compiles.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from kabuki_jax import export
from kabuki_jax.demo import draw_kabuki
from kabuki_jax.export import MIN_PREVIEW_SIZE, OUTPUT_FILES, PREVIEW_VIEWS, export_fit
from kabuki_jax.io import OutputExistsError
from kabuki_jax.pipeline import TextureSettings, fit_drawing

# The demo drawing's truth is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

# float32 round-off on coordinates of at most ~0.3 m, with margin.
F32_ATOL = 1e-7
# The OBJ is written with 7 decimals: a rounding error of at most 5e-8 m.
OBJ_ATOL = 6e-8


@pytest.fixture(scope="module")
def front():
    return draw_kabuki("front")


@pytest.fixture(scope="module")
def fit(front):
    return fit_drawing(front.image, front.points, texture=TextureSettings(size=256))


@pytest.fixture(scope="module")
def exported(fit, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "out"
    paths = export_fit(fit, out, preview_size=192)
    return out, paths


def _read_png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img[:, :, 2::-1] if img.ndim == 3 else img


def _snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    """Every entry of ``directory`` (hidden ones too) with its bytes and mtime."""
    snap = {}
    for p in sorted(directory.iterdir()):
        snap[p.name] = (p.read_bytes() if p.is_file() else b"<dir>", p.stat().st_mtime_ns)
    return snap


def _rotvec_matrix(r: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, NumPy only: the rotation of the rotation vector ``r``."""
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def _glb_mesh(path: Path) -> trimesh.Trimesh:
    scene = trimesh.load(path, process=False)
    assert isinstance(scene, trimesh.Scene)
    assert len(scene.geometry) == 1
    (mesh,) = scene.geometry.values()
    return mesh


# --------------------------------------------------------------------------- the file set


def test_export_writes_exactly_the_declared_files(exported):
    out, paths = exported
    assert set(paths) == set(OUTPUT_FILES)
    assert all(paths[n] == out / n for n in OUTPUT_FILES)
    # Nothing else: no temporary files, no staging directory left behind.
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    assert all((out / n).stat().st_size > 0 for n in OUTPUT_FILES)


# --------------------------------------------------------------------------- GLB


def test_glb_round_trip_keeps_vertices_faces_and_uvs(exported, fit):
    out, _ = exported
    mesh = _glb_mesh(out / "face.glb")
    # trimesh neither merges nor reorders a glTF primitive loaded with process=False, so the
    # indices can be compared exactly; check the counts first so a re-indexing shows as such.
    assert mesh.vertices.shape == fit.vertices.shape
    assert mesh.faces.shape == fit.head.faces.shape
    np.testing.assert_allclose(mesh.vertices, fit.vertices, rtol=0, atol=F32_ATOL)
    np.testing.assert_array_equal(mesh.faces, np.asarray(fit.head.faces))
    # The corner positions of every triangle: independent of how vertices are indexed.
    np.testing.assert_allclose(
        mesh.vertices[mesh.faces], fit.vertices[np.asarray(fit.head.faces)], atol=F32_ATOL
    )
    np.testing.assert_allclose(mesh.visual.uv, fit.head.uvs, atol=1e-6)


def test_glb_force_mesh_load_agrees(exported, fit):
    out, _ = exported
    mesh = trimesh.load(out / "face.glb", force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, fit.vertices, rtol=0, atol=F32_ATOL)
    np.testing.assert_array_equal(mesh.faces, np.asarray(fit.head.faces))


def test_glb_embedded_texture_equals_texture_png(exported, fit):
    out, _ = exported
    mesh = _glb_mesh(out / "face.glb")
    material = mesh.visual.material
    embedded = np.asarray(material.baseColorTexture.convert("RGB"))
    png = _read_png(out / "texture.png")
    assert png.shape == (256, 256, 3)
    np.testing.assert_array_equal(embedded, png)
    np.testing.assert_array_equal(png, fit.texture)


# --------------------------------------------------------------------------- OBJ


def test_mtl_names_the_texture(exported):
    out, _ = exported
    lines = (out / "face.mtl").read_text().splitlines()
    assert "newmtl face" in lines
    assert [ln.split(maxsplit=1)[1] for ln in lines if ln.startswith("map_Kd")] == ["texture.png"]
    obj = (out / "face.obj").read_text().splitlines()
    assert "mtllib face.mtl" in obj
    assert "usemtl face" in obj


def test_obj_round_trip(exported, fit):
    out, _ = exported
    mesh = trimesh.load(out / "face.obj", process=False, maintain_order=True)
    v_ref = np.asarray(fit.vertices)
    f_ref = np.asarray(fit.head.faces)
    assert mesh.vertices.shape == v_ref.shape
    assert mesh.faces.shape == f_ref.shape
    # trimesh builds its vertices from the (v, vt) pairs the faces use; the file pairs vertex
    # i with texture vertex i, so compare triangle corners (index-free) and then the indices.
    np.testing.assert_allclose(mesh.vertices[mesh.faces], v_ref[f_ref], atol=OBJ_ATOL)
    np.testing.assert_allclose(mesh.vertices, v_ref, atol=OBJ_ATOL)
    np.testing.assert_array_equal(mesh.faces, f_ref)
    np.testing.assert_allclose(mesh.visual.uv, fit.head.uvs, atol=1e-7)
    # The material trimesh resolved through face.mtl is the texture image itself.
    image = np.asarray(mesh.visual.material.image.convert("RGB"))
    np.testing.assert_array_equal(image, _read_png(out / "texture.png"))


def test_obj_vertex_lines_are_the_vertices(exported, fit):
    """Independent of trimesh's reader: parse the ``v``/``vt``/``f`` lines directly."""
    out, _ = exported
    rows = [ln.split() for ln in (out / "face.obj").read_text().splitlines()]
    v = np.array([r[1:] for r in rows if r and r[0] == "v"], float)
    vt = np.array([r[1:] for r in rows if r and r[0] == "vt"], float)
    f = [r[1:] for r in rows if r and r[0] == "f"]
    np.testing.assert_allclose(v, fit.vertices, atol=OBJ_ATOL)
    np.testing.assert_allclose(vt, fit.head.uvs, atol=OBJ_ATOL)
    idx = np.array([[c.split("/") for c in face] for face in f], int) - 1
    np.testing.assert_array_equal(idx[..., 0], fit.head.faces)
    np.testing.assert_array_equal(idx[..., 1], fit.head.faces)


# --------------------------------------------------------------------------- fit.json


@pytest.fixture(scope="module")
def summary(exported):
    out, _ = exported
    return json.loads((out / "fit.json").read_text())


def test_fit_json_pose(summary, fit, front):
    pose = summary["pose"]
    np.testing.assert_allclose(pose["rotvec"], np.asarray(fit.pose.rotvec), atol=1e-12)
    np.testing.assert_allclose(pose["translation_px"], np.asarray(fit.pose.t), atol=1e-9)
    assert pose["scale_px_per_unit"] == pytest.approx(float(fit.pose.scale))
    assert pose["camera"] == "ortho" and pose["focal_px"] is None
    # The demo's front drawing is drawn at yaw = pitch = roll = 0 (its known pose).
    true_angles = np.asarray(front.pose.yaw_pitch_roll_deg())
    fitted = [pose["yaw_deg"], pose["pitch_deg"], pose["roll_deg"]]
    np.testing.assert_allclose(fitted, true_angles, atol=3.0)
    assert summary["image_size"] == [front.image.shape[1], front.image.shape[0]]
    assert summary["units"] == "metres"
    assert summary["head"] == "makehuman"  # animate rebuilds its rig on this head


def test_fit_json_levels(summary, fit):
    levels = summary["levels"]
    n = int(fit.deformation.rbf.n_levels)
    assert 1 <= n <= fit.deformation_settings.max_levels
    assert all("gcv" in lv and "loocv" not in lv for lv in levels)  # the default criterion
    assert [lv["level"] for lv in levels] == list(range(n))
    lam = np.array([lv["lambda"] for lv in levels])
    res = np.array([[lv["residual_sum"], lv["residual_max"]] for lv in levels])
    assert np.all(np.isfinite(lam)) and np.all(lam >= 0)
    assert np.all(res >= 0)
    # The largest point residual never exceeds the sum of all of them.
    assert np.all(res[:, 1] <= res[:, 0] + 1e-15)
    np.testing.assert_allclose(lam, np.asarray(fit.deformation.rbf.lam)[:n])
    np.testing.assert_allclose(res[:, 0], np.asarray(fit.deformation.rbf.residual_sum)[:n])


def test_fit_json_fdps_3d_are_the_exported_vertices(summary, fit, exported):
    out, _ = exported
    fdps = summary["fdps_3d"]
    head = fit.head
    assert set(fdps) == set(head.fdp_names)
    glb = _glb_mesh(out / "face.glb").vertices
    np.testing.assert_allclose(fdps["9.3"], glb[head.fdp["9.3"]], rtol=0, atol=F32_ATOL)
    for name in head.fdp_names:
        np.testing.assert_allclose(fdps[name], glb[fit.fdp[name]], atol=F32_ATOL, err_msg=name)


def test_fit_json_projected_fdps(summary, fit, front):
    proj = summary["projected_fdps"]
    assert set(proj) == set(fit.head.fdp_names)
    # Given points: the reconstructed face passes through the clicked pixels.
    for name, xy in zip(front.points.names, front.points.xy, strict=True):
        np.testing.assert_allclose(proj[name], xy, atol=1e-3, err_msg=name)
    # Every point, given or not: the scaled orthographic projection q = t + s·(x, -y) of R·p,
    # recomputed in NumPy from fit.json's own pose and 3D points.
    pose = summary["pose"]
    r = _rotvec_matrix(np.asarray(pose["rotvec"]))
    names = sorted(proj)
    p = np.array([summary["fdps_3d"][n] for n in names]) @ r.T
    q = np.asarray(pose["translation_px"]) + pose["scale_px_per_unit"] * p[:, :2] * [1.0, -1.0]
    np.testing.assert_allclose(np.array([proj[n] for n in names]), q, atol=1e-6)
    assert set(front.points.names) < set(names)  # some were not given and are still there


def test_fit_json_records_the_settings(summary, fit):
    settings = summary["settings"]
    assert settings == {
        "registration": fit.registration_settings.to_json(),
        "deformation": fit.deformation_settings.to_json(),
        "texture": {"size": 256, "fill": "mirror", "face_region": True, "eyes": "painted"},
        "kumadori": None,
        "identity": None,
    }
    assert settings["registration"]["loss"] == {"type": "Huber", "scale_px": None}
    assert settings["registration"]["camera"] == {"type": "Orthographic"}
    assert settings["deformation"]["kernel"] == {"type": "WendlandC2"}  # the default
    assert settings["deformation"]["lambda_floor"] == pytest.approx(1e-2)
    assert settings["deformation"]["shrink"] == pytest.approx(0.6)
    assert summary["status"] == "successful" and summary["warnings"] == []


def test_fit_json_errors_and_points(summary, front):
    assert summary["given_points"] == list(front.points.names)
    assert summary["view"] == front.points.view
    assert max(summary["fit_error_px"].values()) < 1e-3
    assert summary["pose"]["registration_rms_px"] > 0


# --------------------------------------------------------------------------- frame


def test_exported_mesh_is_in_the_model_frame(exported, fit):
    out, _ = exported
    v = _glb_mesh(out / "face.glb").vertices
    head = fit.head
    face = np.asarray(head.regions["face_part"])

    def at(name):
        return v[head.fdp[name]]

    # Face towards +z: the nose tip is the frontmost point of the face.
    assert at("9.3")[2] == pytest.approx(v[face, 2].max(), abs=F32_ATOL)
    assert at("9.3")[2] > at("3.12")[2] and at("9.3")[2] > at("2.1")[2]
    # y up: chin below the mouth, the mouth below the nose, the nose below the eyes.
    eyes_y = min(at("3.12")[1], at("3.7")[1])
    assert at("2.1")[1] < at("8.1")[1] < at("9.3")[1] < eyes_y
    # The subject's left (3.7) at +x, right (3.12) at -x; symmetric front drawing.
    assert at("3.7")[0] > 0 > at("3.12")[0]
    assert at("3.7")[0] == pytest.approx(-at("3.12")[0], abs=1e-4)
    # Metres: a head some 20-30 cm tall.
    assert 0.15 < np.ptp(v[:, 1]) < 0.5


# --------------------------------------------------------------------------- previews


def test_previews_show_the_head(exported):
    out, _ = exported
    fronts = {}
    for view in PREVIEW_VIEWS:
        img = _read_png(out / f"preview_{view}.png")
        assert img.shape[:2] == (192, 192)
        background = np.all(img[..., :3] == img[0, 0, :3], axis=-1)
        # The head covers a good part of the frame, and the corners are background.
        assert 0.2 < 1.0 - background.mean() < 0.95, view
        fronts[view] = background
    # The front view of a symmetric face is symmetric in its silhouette.
    mask = ~fronts["front"]
    assert (mask == mask[:, ::-1]).mean() > 0.95


# --------------------------------------------------------------------------- safety


def test_existing_outputs_are_kept_without_overwrite(fit, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "fit.json").write_text('{"old": true}\n')
    os.utime(out / "fit.json", ns=(1_000_000_000, 1_000_000_000))
    before = _snapshot(out)
    with pytest.raises(OutputExistsError, match=r"fit\.json.*overwrite"):
        export_fit(fit, out, preview_size=MIN_PREVIEW_SIZE)
    assert _snapshot(out) == before


def test_failure_inside_export_leaves_nothing(fit, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "face.glb").write_bytes(b"previous glb")
    (out / "notes.txt").write_text("not ours")
    os.utime(out / "face.glb", ns=(2_000_000_000, 2_000_000_000))
    before = _snapshot(out)
    calls = []

    def broken_preview(*args, **kwargs):
        calls.append(args[1])
        raise RuntimeError("renderer failed")

    monkeypatch.setattr(export, "preview", broken_preview)
    with pytest.raises(RuntimeError, match="renderer failed"):
        export_fit(fit, out, overwrite=True, preview_size=MIN_PREVIEW_SIZE)
    assert calls == ["front"]  # it failed after the mesh files were staged
    after = _snapshot(out)
    assert after == before
    assert not any(n.startswith(".kabuki-staging-") for n in after)


def test_failure_into_a_new_directory_takes_it_back(fit, tmp_path, monkeypatch):
    def broken_preview(*args, **kwargs):
        raise RuntimeError("renderer failed")

    monkeypatch.setattr(export, "preview", broken_preview)
    out = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError, match="renderer failed"):
        export_fit(fit, out, preview_size=MIN_PREVIEW_SIZE)
    assert list(tmp_path.iterdir()) == []


def test_overwrite_replaces_every_output(fit, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in OUTPUT_FILES:
        (out / name).write_bytes(b"old")
    export_fit(fit, out, overwrite=True, preview_size=MIN_PREVIEW_SIZE)
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    assert all((out / n).read_bytes() != b"old" for n in OUTPUT_FILES)
    assert _read_png(out / "preview_side.png").shape[:2] == (MIN_PREVIEW_SIZE,) * 2


@pytest.mark.parametrize("size", [0, MIN_PREVIEW_SIZE - 1, 100.0, True, "256"])
def test_bad_preview_size(fit, tmp_path, size):
    with pytest.raises(ValueError, match="preview_size"):
        export_fit(fit, tmp_path / "out", preview_size=size)
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_a_non_fit(tmp_path):
    with pytest.raises(TypeError, match="FaceFit"):
        export_fit({"vertices": []}, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []
