"""Every notebook runs (as the jupytext percent-format script it is) and prints sane numbers."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

NOTEBOOKS = pathlib.Path(__file__).resolve().parent.parent / "notebooks"
_KEY = re.compile(r"^([A-Za-z0-9_]+) = ([-+0-9.eE]+|True|False)\b", re.M)


def run_notebook(name: str, tmp_path) -> dict[str, float | bool]:
    # KABUKI_BATCH_N: notebook 04's collection at the size its check needs (≥ 100), not 240.
    env = dict(os.environ, MPLBACKEND="Agg", KABUKI_FIG_DIR=str(tmp_path), KABUKI_BATCH_N="100")
    env.pop("JAX_ENABLE_X64", None)  # notebooks run as a user would: float32 by default
    proc = subprocess.run(
        [sys.executable, str(NOTEBOOKS / name)],
        cwd=NOTEBOOKS.parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    values: dict[str, float | bool] = {}
    for key, value in _KEY.findall(proc.stdout):
        values[key] = value == "True" if value in ("True", "False") else float(value)
    return values


def test_every_notebook_is_tested():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.py"))
    assert names == sorted(CHECKS), "add a check for each notebook"


def _check_00(v):
    assert v["vertices"] > 1000 and v["faces"] > 1000
    assert 0.05 < v["ES0"] < 0.075 and 0.04 < v["MW0"] < 0.065


def _check_01(v):
    # figure 2: small radius exact but spiky gaps, large radius smooth but misses, multilevel both
    assert v["line_max_error_small"] < 1e-4 and v["line_max_gap_small"] > 0.1
    assert v["line_max_error_large"] > 1e-2
    assert v["line_max_error_multilevel"] < 1e-4
    assert v["line_max_gap_multilevel"] < 0.5 * v["line_max_gap_small"]
    # figure 3: the point stays inside its surrounding feature points only with the multilevel
    assert v["inside_multilevel"] is True
    # figure 4: convergence by level on Franke, exact at the data in float32
    for k in ("cauchy", "gaussian", "wendland_c4"):
        assert v[f"franke_rms_final_{k}"] < v[f"franke_rms_level0_{k}"]
        assert v[f"franke_residual_max_final_{k}"] < 1e-5
    assert v["tune_final_score"] < v["tune_initial_score"]
    # soft rows (row_levels): the exact points still met, the noisy guides not interpolated
    # (measured wiggle 0.07 soft against 0.95 exact) but closer to the curve than the points
    # alone (RMS 0.031 against 0.072)
    assert v["soft_rows_hard_max_error"] < 1e-4
    assert v["soft_rows_wiggle_soft"] < 0.3 * v["soft_rows_wiggle_exact"]
    assert v["soft_rows_rms_soft"] < 0.7 * v["soft_rows_rms_only"]


def _check_02(v):
    assert v["demo_max_point_error_px"] < 1e-3
    assert v["demo_levels"] >= 2
    # issue 9: prior and stereo keep the points exact; front + profile as one head (float32)
    assert v["prior_max_point_error_px"] < 1e-3 and v["stereo_max_point_error_px"] < 1e-3
    assert v["multiview_points_seen_twice"] >= 10 and v["multiview_max_point_error_px"] < 1e-2
    assert v["err3d_front_mm"] < v["err3d_rigid_mm"]
    assert v["err3d_multiview_mm"] <= 0.9 * min(v["err3d_front_mm"], v["err3d_profile_mm"])


def _check_03(v):
    assert v["kumadori_max_fdp_error_px_multilevel"] < 0.05
    assert v["kumadori_max_fdp_error_px_single"] > 1.0
    assert v["kumadori_levels_multilevel"] >= 2
    assert 0.04 < v["cylinder_radius_m"] < 0.1
    assert v["oshiguma_max_fdp_error_px_cylindrical"] < 0.05
    assert v["oshiguma_texel_error_cylindrical"] < 0.5 * v["oshiguma_texel_error_frontal"]


def _check_05(v):
    assert v["fap_max_rel_error"] < 5e-3 and v["faps_checked"] >= 100
    assert v["mie_frames"] == 75 and v["mie_neutral_max_dev_m"] == 0
    assert v["mie_mouth_open_mm"] > 5
    assert v["glb_targets"] == v["rig_targets"] and v["glb_keyframes"] == 75
    if "sharaku_mouth_open_mm" in v:
        assert v["sharaku_mouth_open_mm"] > 3 and v["sharaku_neutral_max_dev_m"] == 0


def _check_04(v):
    assert v["batch_n"] >= 100
    assert v["batch_success_fraction"] > 0.95
    assert v["pose_error_median_deg"] < 6.0  # the faces are not the generic head
    assert v["fdp_error_max_px"] < 1e-2  # float32: the points are met to rounding
    assert v["face_3d_error_median_mm"] < v["generic_3d_error_median_mm"]
    assert v["better_than_generic_fraction"] > 0.8
    assert v["throughput_drawings_per_s"] > 0


CHECKS = {
    "00_generic_head.py": _check_00,
    "01_multilevel_rbf.py": _check_01,
    "02_drawing_to_3d.py": _check_02,
    "03_kumadori.py": _check_03,
    "05_animation.py": _check_05,
    "04_batch.py": _check_04,
}


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_notebook_runs_and_prints_sane_numbers(name, tmp_path):
    if not (NOTEBOOKS / name).is_file():
        pytest.fail(f"notebook {name} is missing")
    CHECKS[name](run_notebook(name, tmp_path))
