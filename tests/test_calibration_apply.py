"""A calibration used on a light field (rlff.calib.apply) and its file (rlff.calib.result)."""

from __future__ import annotations

import numpy as np
import pytest

from rlff import extract_rlff
from rlff.calib.apply import apply_calibration
from rlff.calib.result import CalibrationFileError, CalibrationResult
from rlff.geometry import Pose
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld
from sim.world.true_optics import TrueOpticsSettings


def _world(**true_optics) -> SimWorld:
    to = TrueOpticsSettings(**true_optics) if true_optics else None
    return SimWorld(SceneSettings(refractive_objects=[], true_optics=to,
                                  camera={"supersampling": 2}))


def _cal(H, k) -> CalibrationResult:
    return CalibrationResult(H=H, D_m=1.0, distortion=np.asarray(k, float),
                             camera_in_flange=Pose.from_rotvec(0, 0, 0.08, 0, 0, 0.1),
                             rms_ray_error_mm=0.01, rms_error_px=0.07, corners_used=100)


def test_distortion_is_removed_by_resampling() -> None:
    ideal_w, dist_w = _world(), _world(radial_k=(0.5, 0.0))
    pose = ideal_w.settings.nominal_camera.to_pose()
    ideal, distorted = ideal_w.render_lightfield(pose), dist_w.render_lightfield(pose)
    fixed = apply_calibration(distorted, _cal(distorted.H, (0.5, 0.0)))
    inner = np.s_[:, :, 8:-8, 8:-8]
    before = np.abs(distorted.data[inner] - ideal.data[inner]).mean()
    after = np.abs(fixed.data[inner] - ideal.data[inner]).mean()
    assert after < 0.3 * before


def test_calibrated_H_removes_the_focus_depth_bias() -> None:
    w = _world(focus_distance_m=1.5)
    lf = w.render_lightfield(w.settings.nominal_camera.to_pose())
    true_h = lf.H.copy()
    true_h[2:4] -= lf.H[0:2] * (lf.D / 1.5)  # what a board calibration finds
    before = np.median(extract_rlff(lf).pz1)
    after = np.median(extract_rlff(apply_calibration(lf, _cal(true_h, (0, 0)))).pz1)
    assert abs(after - 0.6) < 0.01 < abs(before - 0.6)


def test_calibration_file_round_trip_and_errors(tmp_path) -> None:
    cal = _cal(np.eye(5), (0.1, -0.02))
    back = CalibrationResult.read(cal.write(tmp_path / "c.json"))
    assert np.allclose(back.H, cal.H) and np.allclose(back.distortion, cal.distortion)
    assert back.camera_in_flange.is_close(cal.camera_in_flange, 1e-12, 1e-12)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(CalibrationFileError, match="not JSON"):
        CalibrationResult.read(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"format": "x"}')
    with pytest.raises(CalibrationFileError, match="format"):
        CalibrationResult.read(tmp_path / "other.json")
    lf = _world().render_lightfield(Pose.from_rotvec(0.4, 0, 0.6, np.pi, 0, 0))
    with pytest.raises(ValueError, match="D_m"):
        apply_calibration(lf, CalibrationResult(**{**cal.__dict__, "D_m": 2.0}))
