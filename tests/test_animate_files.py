"""kabuki_jax.animate files: sequence readers and their errors, the GLB, the GIF, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kabuki_jax.animate import (
    N_FAPS,
    FapSequence,
    animate,
    build_rig,
    glb_bytes,
    mie_sequence,
    read_arkit_csv,
    read_fap,
    read_fap_json,
    read_sequence,
    write_fap,
    write_rig,
)
from kabuki_jax.animate._animate import _rotvec_matrix, pose_vertices
from kabuki_jax.cli import main
from kabuki_jax.face import load_head
from kabuki_jax.io import KabukiInputError, write_image

# The ground truth here is made of MakeHuman morph targets (conftest.makehuman_default,
# conftest.paper_pipeline).
pytestmark = pytest.mark.usefixtures("makehuman_default", "paper_pipeline")

pygltflib = pytest.importorskip("pygltflib")


@pytest.fixture(scope="module")
def rig():
    head = load_head()
    return build_rig(head, head.vertices, np.full((32, 32, 3), 170, np.uint8))


# ------------------------------------------------------------------------------ readers


def fap_text(frames: list[dict[int, float]], fps=25) -> str:
    lines = [f"2.1 test {fps} {len(frames)}"]
    for t, fr in enumerate(frames):
        mask = ["1" if (i + 1) in fr else "0" for i in range(N_FAPS)]
        lines.append(" ".join(mask))
        lines.append(" ".join([str(t), *(str(fr[n]) for n in sorted(fr))]))
    return "\n".join(lines) + "\n"


def test_fap_file_holds_unset_faps_at_their_last_value(tmp_path):
    p = tmp_path / "a.fap"
    p.write_text(fap_text([{3: 100, 19: 50}, {3: 200}, {19: -10}]), encoding="utf-8")
    seq = read_fap(p)
    assert seq.fps == 25 and seq.n_frames == 3 and seq.name == "test"
    assert seq.values[:, 2].tolist() == [100, 200, 200]
    assert seq.values[:, 18].tolist() == [50, 50, -10]
    assert not seq.values[:, [0, 1, 3]].any()


def test_fap_file_round_trip(tmp_path):
    seq = mie_sequence(fps=10.0, seconds=1.0)
    back = read_fap(write_fap(tmp_path / "mie.fap", seq))
    assert back.fps == 10.0 and np.allclose(back.values, seq.values, rtol=1e-5, atol=1e-3)


def test_json_form_by_number_and_name(tmp_path):
    p = tmp_path / "a.json"
    p.write_text(json.dumps({"fps": 30, "frames": [{"3": 120, "raise_l_i_eyebrow": 40}, {}]}))
    seq = read_fap_json(p)
    assert seq.fps == 30 and seq.values[0, 2] == 120 and seq.values[0, 30] == 40
    assert not seq.values[1].any()


LIVE_LINK_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,JawOpen,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw"
)


def test_arkit_csv_as_capture_apps_write_it(rig, tmp_path):
    p = tmp_path / "take.csv"
    p.write_text(
        LIVE_LINK_HEADER + "\n"
        "00:00:00:00.000,52,0.0,0.0,0.0,0.0,0.0,0.1\n"
        "00:00:00:01.000,52,0.8,0.5,0.2,0.1,0.0,0.1\n"
    )
    seq = read_arkit_csv(p, known=rig.blend_names)
    assert seq.names == ("EyeBlinkLeft", "JawOpen") and seq.fps == 60
    assert seq.weights[1].tolist() == [0.8, 0.5]
    assert seq.head_rotation[1].tolist() == [0.2, 0.1, 0.0]
    anim = animate(rig, seq)
    assert np.array_equal(anim.vertices[0], rig.vertices)
    expected = rig.vertices + 0.8 * rig.targets[rig.blend_index("eyeBlink_L")]
    expected = expected + 0.5 * rig.targets[rig.blend_index("jawOpen")]
    R = _rotvec_matrix(anim.head_rotation[1])
    expected = (expected - rig.pivot) @ R.T + rig.pivot
    raw = pose_vertices(
        rig, anim.weights, anim.eye_rotation, anim.eye_offset, anim.head_rotation, collide=False
    )
    assert np.abs(raw[1] - expected).max() < 1e-6


BAD_FILES = {
    "unknown_fap_json": ("a.json", '{"fps": 25, "frames": [{"69": 10}]}', "unknown FAP number 69"),
    "unknown_fap_name": ("a.json", '{"frames": [{"open_mouth": 10}]}', "unknown FAP 'open_mouth'"),
    "fap_mask_columns": ("a.fap", "2.1 x 25 1\n" + "0 " * 69 + "\n0\n", "has 69"),
    "fap_value_columns": (
        "a.fap",
        "2.1 x 25 1\n0 0 1" + " 0" * 65 + "\n0 10 20\n",
        "expected the frame number and 1 values",
    ),
    "fap_nan": ("a.fap", "2.1 x 25 1\n0 0 1" + " 0" * 65 + "\n0 nan\n", "not finite"),
    "fap_frame_count": ("a.fap", "2.1 x 25 3\n0 0 1" + " 0" * 65 + "\n0 5\n", "announces 3 frames"),
    "fap_empty": ("a.fap", "", "empty"),
    "json_empty": ("a.json", "   \n", "no content"),
    "json_nan": ("a.json", '{"frames": [{"3": NaN}]}', "finite number"),
    "csv_unknown_name": (
        "a.csv",
        "EyeBlinkLeft,JawWide\n0.1,0.2\n",
        "unknown blend-shape name 'JawWide'",
    ),
    "csv_columns": (
        "a.csv",
        "EyeBlinkLeft,JawOpen\n0.1,0.2,0.3\n",
        "3 columns, but the header has 2",
    ),
    "csv_nan": ("a.csv", "EyeBlinkLeft,JawOpen\n0.1,nan\n", "not finite"),
    "csv_empty": ("a.csv", "", "empty"),
    "csv_no_frames": ("a.csv", "EyeBlinkLeft\n", "no frames"),
    "fap_header": ("a.fap", "2.1 x 25\n", "header should be"),
    "fap_fps": ("a.fap", "2.1 x 0 1\n" + "0 " * 68 + "\n0\n", "fps should lie in"),
    "fap_mask_values": ("a.fap", "2.1 x 25 1\n2" + " 0" * 67 + "\n0\n", "0 or 1"),
    "fap_high_level": ("a.fap", "2.1 x 25 1\n1" + " 0" * 67 + "\n0 3\n", "high-level"),
    "fap_word": ("a.fap", "2.1 x 25 1\n0 0 1" + " 0" * 65 + "\n0 wide\n", "not a number"),
    "json_syntax": ("a.json", '{"frames": [', "invalid JSON"),
    "json_no_frames": ("a.json", '{"fps": 25}', "frames"),
    "json_frame_type": ("a.json", '{"frames": [[3, 10]]}', "should be an object"),
    "json_bool": ("a.json", '{"frames": [{"3": true}]}', "finite number"),
    "json_high_level": ("a.json", '{"frames": [{"1": 2}]}', "not supported"),
    "suffix": ("a.txt", "3 100", "unknown sequence type"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_sequence_files_raise_one_line(rig, tmp_path, case):
    name, text, message = BAD_FILES[case]
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(KabukiInputError, match=message) as info:
        read_sequence(p, known=rig.blend_names)
    assert "\n" not in str(info.value) and str(p) in str(info.value)


def test_bad_sequence_arrays_raise(rig):
    with pytest.raises(KabukiInputError, match="shape"):
        animate(rig, np.zeros((4, 12)))
    with pytest.raises(KabukiInputError, match="not finite"):
        FapSequence(np.full((2, N_FAPS), np.nan))
    with pytest.raises(KabukiInputError, match="fps"):
        FapSequence(np.zeros((2, N_FAPS)), fps=0)


# ---------------------------------------------------------------------------------- GLB


@pytest.fixture(scope="module")
def mie(rig):
    return animate(rig, mie_sequence(fps=10.0, seconds=1.5))


@pytest.fixture(scope="module")
def gltf(mie, tmp_path_factory):
    path = tmp_path_factory.mktemp("glb") / "animated.glb"
    path.write_bytes(glb_bytes(mie))
    return pygltflib.GLTF2().load(str(path)), path


def _accessor(g, index) -> np.ndarray:
    acc = g.accessors[index]
    view = g.bufferViews[acc.bufferView]
    blob = g.binary_blob()
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
    dtype = np.uint32 if acc.componentType == 5125 else np.float32
    start = view.byteOffset + (acc.byteOffset or 0)
    a = np.frombuffer(blob, dtype, acc.count * width, start)
    return a.reshape(acc.count, width) if width > 1 else a


def test_glb_reloads_with_named_morph_targets_and_keyframes(rig, mie, gltf):
    g, _ = gltf
    names = [m.name for m in g.meshes]
    assert names == ["face", "eye_left", "eye_right"]
    for m in g.meshes:
        assert m.extras["targetNames"] == list(rig.target_names)
        assert len(m.primitives[0].targets) == len(rig.target_names)
    (anim,) = g.animations
    assert anim.name == "mie"
    times = _accessor(g, anim.samplers[0].input)
    assert np.allclose(times, np.arange(mie.n_frames) / 10.0)
    by_target = {(c.target.node, c.target.path): anim.samplers[c.sampler] for c in anim.channels}
    face_node = next(i for i, n in enumerate(g.nodes) if n.name == "face")
    weights = _accessor(g, by_target[(face_node, "weights")].output)
    assert np.allclose(weights.reshape(mie.n_frames, -1), mie.weights, atol=1e-6)
    assert g.images[0].mimeType == "image/png"
    assert g.materials[0].pbrMetallicRoughness.baseColorTexture.index == 0


def test_glb_plays_what_animate_computes(rig, mie, gltf):
    """Rebuild a frame of the face from the GLB alone and compare with animate()."""
    g, _ = gltf
    t = 12
    face = next(i for i, n in enumerate(g.nodes) if n.name == "face")
    prim = g.meshes[g.nodes[face].mesh].primitives[0]
    pos = _accessor(g, prim.attributes.POSITION).astype(np.float64)
    for k, target in enumerate(prim.targets):
        pos = pos + mie.weights[t, k] * _accessor(g, target["POSITION"])
    root = g.nodes[0]
    x, y, z, w = _accessor(g, g.animations[0].samplers[0].output)[t]
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    world = (pos + np.asarray(g.nodes[face].translation)) @ R.T + np.asarray(root.translation)
    linear = pose_vertices(
        rig, mie.weights, mie.eye_rotation, mie.eye_offset, mie.head_rotation, collide=False
    )[t]
    assert np.abs(world - linear[rig.eye_label < 0]).max() < 1e-5


def test_glb_loads_in_trimesh(gltf):
    import trimesh

    scene = trimesh.load(str(gltf[1]), force="scene")
    assert len(scene.geometry) == 3


# ---------------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def fit_dir(rig, tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    write_rig(rig, d / "rig.npz")
    write_image(d / "texture.png", np.full((32, 32, 3), 120, np.uint8))
    return d


def test_cli_animate_plays_the_mie_by_default(fit_dir, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "anim"
    assert main(["animate", str(fit_dir), "--out", str(out), "--size", "48", "--quiet"]) == 0
    assert (out / "animated.glb").is_file() and (out / "animation.gif").is_file()
    with Image.open(out / "animation.gif") as im:
        total = 0
        for i in range(im.n_frames):
            im.seek(i)
            total += im.info["duration"]
    assert total == pytest.approx(3000, abs=100)  # 75 frames at 25 fps
    assert "75 frames at 25 fps" in capsys.readouterr().out


def test_cli_animate_with_a_fap_file_and_fps(fit_dir, tmp_path):
    faps = tmp_path / "open.fap"
    faps.write_text(fap_text([{3: 0}, {3: 400}, {3: 800}], fps=25))
    out = tmp_path / "anim"
    args = ["animate", str(fit_dir), "--out", str(out), "--faps", str(faps), "--fps", "5"]
    assert main([*args, "--size", "32", "--quiet"]) == 0
    g = pygltflib.GLTF2().load(str(out / "animated.glb"))
    times = _accessor(g, g.animations[0].samplers[0].input)
    assert np.allclose(times, [0.0, 0.2, 0.4])


@pytest.mark.parametrize(
    "flag,name,text,message",
    [
        ("--faps", "bad.json", '{"frames": [{"99": 1}]}', "unknown FAP number 99"),
        ("--faps", "bad.fap", "2.1 x 25 1\n" + "0 " * 60 + "\n0\n", "has 60"),
        ("--weights", "bad.csv", "jawOpen,lipWobble\n0,0\n", "unknown blend-shape name"),
        ("--weights", "bad.csv", "jawOpen\nnan\n", "not finite"),
        ("--weights", "empty.csv", "", "empty"),
        ("--faps", "weights.csv", "jawOpen\n0\n", "takes a .fap or .json"),
    ],
)
def test_cli_animate_bad_input_one_line_and_nothing_written(
    fit_dir, tmp_path, capsys, flag, name, text, message
):
    p = tmp_path / name
    p.write_text(text)
    out = tmp_path / "anim"
    assert main(["animate", str(fit_dir), "--out", str(out), flag, str(p), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kabuki-jax: error: ") and err.count("\n") == 1 and message in err
    assert not out.exists()


def test_cli_animate_refuses_a_missing_fit_dir_and_existing_outputs(fit_dir, tmp_path, capsys):
    out = tmp_path / "anim"
    assert main(["animate", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "FIT_DIR" in capsys.readouterr().err and not out.exists()
    out.mkdir()
    (out / "animated.glb").write_bytes(b"keep")
    assert main(["animate", str(fit_dir), "--out", str(out), "--quiet"]) == 2
    assert (out / "animated.glb").read_bytes() == b"keep"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "animated.glb" in err and "exist" in err
    assert sorted(p.name for p in out.iterdir()) == ["animated.glb"]


def test_mp4_is_written_when_imageio_ffmpeg_is_installed(fit_dir, tmp_path):
    from kabuki_jax.animate import mp4_available

    out = tmp_path / "anim"
    assert main(["animate", str(fit_dir), "--out", str(out), "--size", "32", "--quiet"]) == 0
    assert (out / "animation.mp4").is_file() == mp4_available()
    if mp4_available():
        assert (out / "animation.mp4").read_bytes()[4:8] == b"ftyp"


def test_a_fit_dir_without_a_rig_is_rebuilt_from_its_glb(rig, tmp_path):
    from kabuki_jax.animate import load_fit_dir

    head = load_head()
    d = tmp_path / "fit"
    d.mkdir()
    head.to_trimesh(rig.vertices).export(str(d / "face.glb"), file_type="glb")
    rebuilt = load_fit_dir(d)
    assert np.array_equal(rebuilt.vertices, rig.vertices)
    assert rebuilt.target_names == rig.target_names
    assert np.abs(rebuilt.targets - rig.targets).max() < 1e-6


def test_a_fit_dir_on_another_mesh_is_refused(tmp_path):
    import trimesh

    from kabuki_jax.animate import load_fit_dir

    d = tmp_path / "fit"
    d.mkdir()
    trimesh.creation.icosphere().export(str(d / "face.glb"), file_type="glb")
    with pytest.raises(KabukiInputError, match="not on the makehuman head"):
        load_fit_dir(d)


def test_a_fit_dir_is_rebuilt_on_the_head_its_fit_json_names(tmp_path):
    import json

    import trimesh

    from kabuki_jax.animate import load_fit_dir

    d = tmp_path / "fit"
    d.mkdir()
    trimesh.creation.icosphere().export(str(d / "face.glb"), file_type="glb")
    (d / "fit.json").write_text(json.dumps({"head": "ict"}), encoding="utf-8")
    with pytest.raises(KabukiInputError, match="not on the ict head"):
        load_fit_dir(d)


def test_a_damaged_rig_file_is_one_line(tmp_path):
    from kabuki_jax.animate import read_rig

    p = tmp_path / "rig.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(KabukiInputError, match="not a kabuki-jax animation rig") as info:
        read_rig(p)
    assert "\n" not in str(info.value)


def test_cli_animate_checks_the_frame_size(fit_dir, tmp_path, capsys):
    out = tmp_path / "anim"
    assert main(["animate", str(fit_dir), "--out", str(out), "--size", "4"]) == 2
    assert "--size" in capsys.readouterr().err and not out.exists()
