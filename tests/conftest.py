"""Test configuration.

The library never switches on 64-bit floats; the tests do, so that float64 paths are covered.
Tests that check float32 behaviour pass float32 arrays explicitly.

Every signature of the whole ``kabuki_jax`` package (``CHECKED``: all its subpackages and
modules) is checked at run time by jaxtyping with beartype, as optimistix's suite does: the
import hook below instruments the package before any test imports it, so every call a test
makes, and every call the library makes inside itself, has its arguments and return value
checked against the annotations, array shapes and dtypes included. (Not pytest's
``--jaxtyping-packages``: it cannot take a checker configured with arguments.) beartype runs
with PEP 484's numeric tower, so an ``int`` is a ``float`` as the annotations mean it.
beartype checks one random item of a container, not all of them.

Tests that hand the library wrong types on purpose, to test its own error messages, run with
the ``unchecked`` fixture (listed in ``_UNCHECKED`` with the reason), so that they see what a
user without the hook sees. Set ``KABUKI_JAXTYPING=0`` to run the suite without the checks.
"""

import os
import pathlib

import jaxtyping

CHECKED = ["kabuki_jax"]
if os.environ.get("KABUKI_JAXTYPING", "1") != "0":
    jaxtyping.install_import_hook(
        CHECKED, "beartype.beartype(conf=beartype.BeartypeConf(is_pep484_tower=True))"
    )

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
PRINTS = SHARED / "data" / "prints"


@pytest.fixture
def unchecked():
    """Switches jaxtyping's runtime checks off for one test (they are read at call time)."""
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", False)


# Tests that hand the library wrong types on purpose, to test its own error messages (what a
# user without the hook sees): "file::test" → why it runs unchecked. Each runs with the
# `unchecked` fixture; everything else in the suite runs checked.
_UNCHECKED = {
    "test_rbf.py::test_fit_errors": "wrong shapes and types for fit_rbf's own errors",
    "test_rbf.py::test_tune_kernel_errors": "wrong types for tune_kernel's own errors",
    "test_rbf.py::test_kernel_resolution": "unknown kernel objects for the kernel lookup's error",
    "test_rbf.py::test_sparse_option_errors": "wrong option types for the sparse solver's errors",
    "test_register.py::test_errors": "wrong shapes for register's own errors",
    "test_pipeline.py::test_settings_are_checked_when_made": "wrong setting types, own errors",
    "test_fidelity_fit.py::test_stereo_targets_recover_depth": "ends with stereo='yes'",
    "test_fidelity_fit.py::test_identity_settings_are_checked": "identity='on'",
    "test_pipeline.py::test_bad_image_and_arguments": "texture=256, a dict for FeaturePoints",
    "test_multiview.py::test_input_errors_name_the_view": "one FeaturePoints for a list, a dict",
    # io
    "test_io.py::test_bad_image_size_argument": "image_size (640,), 640.5, '640x480'",
    "test_io.py::test_degenerate_small_sets_and_source": "a (3, 3) xy for the shape error",
    "test_io.py::test_write_image_errors": "float32 and 2-D images for write_image's errors",
    "test_io.py::test_atomic_write_errors": "str to atomic_write_bytes, bytes to ..._text",
    "test_io.py::test_outline_in_the_constructor": "a (3, 3) outline for the shape error",
    "test_io.py::test_max_pixels_lowers_and_raises_the_limit": "max_pixels 1.5 and '10'",
    "test_io.py::test_extra_point_errors": "a 1-tuple xy for ExtraPoint's own error",
    # face, render, demo
    "test_face_model.py::test_morph_errors": "a str weight, a list for a mapping",
    "test_face_model.py::test_fdp_positions_errors": "a str and int names, too few vertices",
    "test_face_model.py::test_with_feature_points_errors": "1.5 for an index, a list",
    "test_face_model.py::test_constructor_validates": "uvs, vertices of the wrong shapes",
    "test_render.py::test_save_png_errors": "float and 2-channel images for save_png's errors",
    "test_render.py::test_camera_errors": "kind='fisheye', (2, 2) rotations, float sizes",
    "test_render.py::test_mesh_input_errors": "2-D vertices, a str mesh, float faces",
    "test_render.py::test_render_option_errors": "wrong shapes and dtypes of every option",
    "test_render.py::test_label_and_visibility_errors": "2-D and float images, a list",
    "test_demo.py::test_draw_kabuki_rejects_bad_view": "view=None",
    "test_demo.py::test_draw_kabuki_rejects_bad_size": "size (100,), (300.0, 400), 300",
    "test_export.py::test_bad_preview_size": "preview_size 100.0 and '256'",
    "test_demo.py::test_demo_face_rejects_bad_seed": "seed 1.5 and '0'",
    "test_edit_widgets.py::test_constructor_errors": "a dict for FeaturePoints, a str fit",
    "test_heads.py::test_identity_basis_validates": "(2, 3) modes, std of the wrong length",
    "test_heads.py::test_face_model_checks_identity_and_ibug": "an array for the IdentityBasis",
    "test_shape.py::test_shape_head_errors": "a str for the head",
    # texture
    "test_texture.py::test_camera_from_pose_errors": "a str for the pose",
    "test_texture.py::test_drawing_texture_errors": "2-D and float32 images, eyes='glass', ...",
    "test_texture.py::test_kumadori_errors": "parameterisation='spherical', wrong shapes",
    "test_texture.py::test_face_region_errors": "face_region='outline'",
    "test_texture.py::test_drawing_sources_errors": "short and uint8 `seen`, a 2-D image",
}


# Every compiled program keeps its machine code in memory maps until JAX's caches drop it, and
# a Linux process may hold at most vm.max_map_count (65,530 by default) of them. One module of
# fits holds thousands (test_outline_deform: 8,400; test_deform: 8,600; test_rbf: 29,800), so
# a worker that runs half the suite can reach the limit, where XLA's compiler fails or crashes
# the worker (a segfault in backend_compile, seen once). Past MAX_MAPS the caches are cleared
# between modules (8,400 → 1,150 measured), so a worker holds at most MAX_MAPS plus one
# module's; below it, modules keep sharing compiled programs.
MAX_MAPS = 10_000


def _map_count() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux: no such limit to watch
        return 0


@pytest.fixture(autouse=True, scope="module")
def _bounded_memory_maps():
    yield
    if _map_count() > MAX_MAPS:
        import gc

        jax.clear_caches()
        gc.collect()


# The files that take longest, longest first (seconds on 2 shared cores, 2026-12-21). Under
# `--dist loadfile` each file goes whole to the next free worker in this order, so the long
# ones start first and the two workers finish together; the rest follow in collection order.
# Only the schedule depends on it: a file missing here runs last.
_LONGEST_FIRST = (
    "test_notebooks.py",  # 507: six notebooks, each a process of its own
    "test_rbf.py",  # 391
    "test_batch.py",  # 346
    "test_animate.py",  # 335
    "test_shape.py",  # 199
    "test_fidelity_fit.py",  # 174
    "test_multiview.py",  # 174
    "test_outline_deform.py",  # 158
    "test_pipeline.py",  # 148
    "test_register.py",  # 139
    "test_deform.py",  # 109
    "test_edit_api.py",  # 94
    "test_slide.py",  # 86
    "test_cli.py",  # 76
    "test_edit_browser.py",  # 67
    "test_export.py",  # 62
)


def pytest_collection_modifyitems(items):
    for item in items:
        if f"{item.path.name}::{item.originalname}" in _UNCHECKED:
            item.fixturenames.append("unchecked")
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: keeps file order


@pytest.fixture(scope="session")
def sharaku_print() -> pathlib.Path:
    """The real Sharaku print from ../shared; tests that need it skip cleanly without it."""
    path = PRINTS / "sharaku_oniji_met37358.jpg"
    if not path.is_file():
        pytest.skip(f"shared development print not available at {path}")
    return path


@pytest.fixture(scope="module")
def makehuman_default():
    """The MakeHuman head as the default head (``load_head()``, the pipeline, the command)
    for the tests of one module: for modules whose ground truth is made of MakeHuman morph
    targets (the demo's actor, ``head.morph``) and fitted with the default head, so that they
    stay right whichever head is ``DEFAULT_HEAD`` (both heads are fitted in
    ``test_sharaku_points``, ``test_texture``'s and ``test_animate``'s two-head tests)."""
    import kabuki_jax.face._model as model

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(model, "DEFAULT_HEAD", "makehuman")
        yield


@pytest.fixture(scope="module")
def paper_pipeline():
    """No identity prior by default (the paper's registration and RBF alone, as
    ``identity=None``) for the tests of one module whose ground truth is made of the fitted
    head's own morph targets: the RBF alone recovers those almost exactly, and the prior's
    modes, which cannot follow them, would blur what the module measures (measured in
    :func:`kabuki_jax.batch.resolve_identity`). The prior's own tests pass it explicitly."""
    import kabuki_jax.batch as batch

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(batch, "_default_identity", lambda head: None)
        yield
