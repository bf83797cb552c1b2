"""H checked against the light field itself (rlff.calib): real F01 data and simulated scenes."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from rlff import LightField, extract_rlff
from rlff.calib import HCalibrationWarning, apply_h_check, check_h, warn_h_check
from rlff.calib.flows import flows_from_features, h_consistency
from rlff.calib.h_refine import coupling_index_map, reindex_views, view_grid_symmetries
from rlff.lfio import load_subaperture_folder
from sim.world.scene import SceneSettings, ToricLensSettings
from sim.world.simworld import SimWorld


def _render(**scene) -> LightField:
    world = SimWorld(SceneSettings(**scene))
    return world.render_lightfield(world.settings.nominal_camera.to_pose())


@pytest.fixture(scope="module")
def sim_lf() -> LightField:
    return _render()  # the demo scene: a textured table seen partly through a toric lens


def _f01(real_data: Path) -> Path:
    folder = real_data / "lytro_f01_flowers"
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    return folder


# ---- the real F01 light field -------------------------------------------------------------
def test_f01_plain_loader_path_is_mostly_lambertian(real_data: Path) -> None:
    """The user path: loader with the folder's CalInfo.json, then extract_rlff -- no H by hand."""
    folder = _f01(real_data)
    with pytest.warns(HCalibrationWarning, match=r"0\.\d % of \d+ features look Lambertian"):
        lf = load_subaperture_folder(folder, calinfo=folder / "CalInfo.json")
    r = extract_rlff(lf)
    lamb = 1.0 - r.refracted.mean()
    print(f"F01 through the loader: {len(r)} RLFFs, Lambertian {lamb:.3f}, median pz1 "
          f"{np.median(r.pz1):.3f} pz2 {np.median(r.pz2):.3f}")
    assert len(r) > 100 and lamb >= 0.8
    assert np.median(r.pz1) > 0 and np.median(r.pz2) / np.median(r.pz1) < 1.1  # x ~ y depth
    assert lf.metadata["h_check"]["verdict"] == "corrected"
    # H is the calibration's, untouched: the views were re-ordered instead
    raw = load_subaperture_folder(folder, h_check="off")
    assert np.array_equal(lf.H, raw.H)
    assert np.array_equal(lf.view(0, 0), raw.view(9, 9))


def test_f01_without_correction_warns_and_stays_astigmatic(real_data: Path) -> None:
    """The bad case the check exists for: H as loaded makes every feature astigmatic."""
    folder = _f01(real_data)
    with pytest.warns(HCalibrationWarning, match="No correction"):
        lf = load_subaperture_folder(folder, h_check="warn")
    assert lf.metadata["h_check"]["verdict"] == "inconsistent"
    r = extract_rlff(lf)
    assert 1.0 - r.refracted.mean() < 0.1
    check = check_h(lf, r)  # from the features already extracted: no second extraction
    assert check.given is not None and check.given.systematic_xy
    assert check.median_reprojection_px < 0.1  # the slopes are consistent across views
    assert "consistent across views" in check.message()
    assert check.verdict == "corrected" and check.correction == "flip_i+flip_j"
    with pytest.raises(ValueError, match="h_check"):
        load_subaperture_folder(folder, h_check="maybe")


# ---- simulated scenes -----------------------------------------------------------------------
def test_correct_simulator_H_is_left_alone_without_warning(sim_lf: LightField) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", HCalibrationWarning)
        check = check_h(sim_lf)
        warn_h_check(check)
    assert check.verdict == "ok" and check.fits and check.message() == ""
    out = apply_h_check(sim_lf, check)
    assert np.array_equal(out.H, sim_lf.H) and np.array_equal(out.data, sim_lf.data)


def test_refracting_scene_is_not_corrected_into_lambertian() -> None:
    """A toric lens filling the view: genuinely astigmatic, H right. Warned, never 'fixed'."""
    lf = _render(refractive_objects=[ToricLensSettings(aperture_radius_m=0.3, axis_deg=0.0)])
    r = extract_rlff(lf)
    assert r.refracted.mean() > 0.8
    check = check_h(lf, r)
    assert check.verdict == "inconsistent"  # most features astigmatic: said so ...
    assert "refractive" in check.message()
    out = apply_h_check(lf, check)  # ... but nothing changes
    assert np.array_equal(out.H, lf.H) and np.array_equal(out.data, lf.data)
    assert extract_rlff(out).refracted.mean() > 0.8


def test_view_grid_indexed_from_the_other_end_is_found(sim_lf: LightField) -> None:
    flipped = LightField(np.ascontiguousarray(sim_lf.data[::-1, ::-1]), sim_lf.H, sim_lf.D)
    check = check_h(flipped)
    assert check.verdict == "corrected" and check.correction == "flip_i+flip_j"
    assert check.given is not None and check.given.front_fraction < 0.1  # depths negative
    with pytest.warns(HCalibrationWarning, match="front of the camera"):
        warn_h_check(check)
    assert np.array_equal(apply_h_check(flipped, check).data, sim_lf.data)


@pytest.mark.parametrize("c_y", [0.05, 0.1])
def test_view_pixel_coupling_error_is_refined(sim_lf: LightField, c_y: float) -> None:
    """Views re-centred in y after calibration: the x/y difference is fitted, the common
    depth offset (undetermined without a board) is not invented."""
    jc, ic = sim_lf.center
    wrong = LightField(sim_lf.data,
                       sim_lf.H @ coupling_index_map(np.diag([0.0, c_y]), (ic, jc)), sim_lf.D)
    check = check_h(wrong)
    assert check.verdict == "corrected" and check.correction == "coupling"
    assert check.coupling is not None
    C = check.coupling.C
    assert C[1, 1] - C[0, 0] == pytest.approx(-c_y, abs=0.01 * c_y + 2e-3)
    assert abs(C[0, 1]) < 3e-3 and abs(C[1, 0]) < 3e-3
    fixed = apply_h_check(wrong, check)
    r = extract_rlff(fixed)
    lamb = r.lambertian
    ratio = np.median(r.pz2[lamb]) / np.median(r.pz1[lamb])
    assert r.refracted.mean() < 0.4 and ratio < 1.03  # the toric lens's share stays refracted
    # the refined H fits the data on a second look
    assert check_h(fixed).verdict == "ok"


def test_flows_round_trip_and_symmetries(sim_lf: LightField) -> None:
    r = extract_rlff(sim_lf)
    A = flows_from_features(r, sim_lf.H, sim_lf.D)
    # identical flows recovered through a different (coupled) H's features
    jc, ic = sim_lf.center
    m = coupling_index_map(np.array([[0.02, 0.0], [0.0, -0.03]]), (ic, jc))
    r2 = extract_rlff(LightField(sim_lf.data, sim_lf.H @ m, sim_lf.D))
    A2 = flows_from_features(r2, sim_lf.H @ m, sim_lf.D)
    assert np.median(A[:, 0, 0]) == pytest.approx(np.median(A2[:, 0, 0]), abs=2e-3)
    c = h_consistency(A, sim_lf.H, sim_lf.D)
    assert c.front_fraction == 1.0 and not c.systematic_xy
    syms = view_grid_symmetries(9, 9)
    assert len(syms) == 8 and len(view_grid_symmetries(9, 7)) == 4
    t = reindex_views(sim_lf, syms["transpose"])
    assert np.array_equal(t.view(2, 5), sim_lf.view(5, 2))
    with pytest.raises(ValueError, match="symmetry"):
        reindex_views(sim_lf, m)


def test_too_few_features_is_inconclusive() -> None:
    flat = LightField(np.full((5, 5, 32, 32), 0.5, np.float32), np.eye(5))
    check = check_h(flat)
    assert check.verdict == "inconclusive" and check.fits
    tiny = LightField(np.random.default_rng(0).uniform(size=(5, 5, 8, 8)), np.eye(5))
    assert check_h(tiny).verdict == "inconclusive"  # too small for RLFF: no exception


def test_per_capture_analysis_reports_the_h_check() -> None:
    """The on-line quality check and `check` see the verdict (rlff.analysis)."""
    from rlff.analysis import AnalysisSettings, analyse_lfr
    from rlff.lytro.calibration import CalibrationStore
    from sim.world.lenslet import LensletSettings

    # big enough for ~90 RLFFs (a smaller sensor gives too few for a verdict)
    settings = SceneSettings(lenslet=LensletSettings(width_px=1280, height_px=896))
    world = SimWorld(settings)
    lfr = world.capture_lfr(settings.nominal_camera.to_pose())
    result = analyse_lfr(lfr, CalibrationStore(world.calibration_archive()),
                         AnalysisSettings(("rlff-mono",)))
    assert result.n_rlff >= 30 and result.h_check == "ok"  # decoder's H = simulator's
    assert result.h_check_message == ""


def test_quality_status_carries_the_h_check() -> None:
    from acquisition.quality.check import Verdict
    from acquisition.quality.worker import CaptureAnalysis
    from rlff.geometry import Pose

    a = CaptureAnalysis(0, 1, "planned", n_rlff=40, n_refracted=38, h_check="inconsistent",
                        h_check_message="H does not fit this light field: ...")
    v = Verdict(a, Pose.identity(), True, "")
    assert v.status()["h_check"] == "inconsistent"
    assert v.status()["h_check_message"].startswith("H does not fit")
    assert "H check" in v.note()
    ok = Verdict(CaptureAnalysis(0, 1, "planned", n_rlff=40, h_check="ok"), Pose.identity(),
                 True, "")
    assert "H check" not in ok.note()
