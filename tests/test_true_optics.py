"""The simulated camera's true optics depart from the metadata model (sim.world.true_optics)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rlff import extract_rlff
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld
from sim.world.true_optics import TrueOpticsSettings

PLANE_DEPTH_M = 0.6  # the default table plane seen from the nominal camera


def _lf(true_optics: TrueOpticsSettings | None, pose=None):
    w = SimWorld(SceneSettings(refractive_objects=[], true_optics=true_optics))
    return w.render_lightfield(pose or w.settings.nominal_camera.to_pose())


def _shift_px(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    (dx, dy), _ = cv2.phaseCorrelate(a.mean(-1).astype(np.float32), b.mean(-1).astype(np.float32))
    return dx, dy


def test_identity_true_optics_is_the_model() -> None:
    model = _lf(None)
    same = _lf(TrueOpticsSettings())
    assert np.allclose(model.data, same.data, atol=1e-5) and np.array_equal(model.H, same.H)


def test_focus_not_at_infinity_biases_rlff_depth_as_predicted() -> None:
    z_f = 1.5
    r = extract_rlff(_lf(TrueOpticsSettings(focus_distance_m=z_f)))
    z_model = 1.0 / (1.0 / PLANE_DEPTH_M - 1.0 / z_f)  # the model reads the coupling as depth
    assert np.median(r.pz1[r.lambertian]) == pytest.approx(z_model, rel=0.03)
    r0 = extract_rlff(_lf(None))
    assert np.median(r0.pz1) == pytest.approx(PLANE_DEPTH_M, rel=0.01)


def test_principal_point_offset_and_distortion_move_the_image() -> None:
    model = _lf(None)
    shifted = _lf(TrueOpticsSettings(principal_point_offset_px=(2.0, 0.0)))
    dx, dy = _shift_px(model.central_view(), shifted.central_view())
    assert abs(abs(dx) - 2.0) < 0.2 and abs(dy) < 0.2
    distorted = _lf(TrueOpticsSettings(radial_k=(0.5, 0.0))).central_view()
    c, m = model.central_view(), distorted
    h, w = c.shape[:2]
    centre = np.s_[h // 2 - 16:h // 2 + 16, w // 2 - 16:w // 2 + 16]
    corner = np.s_[0:32, 0:32]
    assert np.hypot(*_shift_px(c[corner], m[corner])) > 3 * np.hypot(*_shift_px(c[centre],
                                                                               m[centre]))


def test_camera_offset_is_the_true_camera_in_flange() -> None:
    w = SimWorld(SceneSettings(refractive_objects=[]))
    pose = w.settings.nominal_camera.to_pose()
    to = TrueOpticsSettings(camera_offset={"xyz_m": (0.004, 0.0, 0.0), "rpy_deg": (0, 0, 1.0)})
    assert np.allclose(_lf(to, pose).data, w.render_lightfield(to.camera_pose(pose)).data)
    assert not np.allclose(_lf(to, pose).data, w.render_lightfield(pose).data, atol=0.05)


def test_bad_true_optics_values_are_rejected() -> None:
    with pytest.raises(ValueError, match="focus_distance_m"):
        SceneSettings(true_optics={"focus_distance_m": -1.0})
    with pytest.raises(ValueError, match="focal_scale"):
        SceneSettings(true_optics={"focal_scale": 3.0})


def test_lfr_captures_go_through_the_true_optics_but_keep_the_model_metadata() -> None:
    from rlff.lytro.calibration import CalibrationStore
    from rlff.lytro.decode import decode_lfr
    from sim.world.lenslet import LensletSettings

    depths = {}
    for name, to in (("model", None), ("true", TrueOpticsSettings(focus_distance_m=1.5))):
        w = SimWorld(SceneSettings(refractive_objects=[], true_optics=to,
                                   lenslet=LensletSettings(width_px=1280, height_px=896)))
        lf = decode_lfr(w.capture_lfr(w.settings.nominal_camera.to_pose()),
                        CalibrationStore(w.calibration_archive()))
        depths[name] = float(np.median(extract_rlff(lf).pz1))
        if name == "model":
            h_model = lf.H
    assert np.array_equal(lf.H, h_model)  # the decoder's H comes from the same metadata
    assert depths["true"] > 1.3 * depths["model"]  # ... so its depths are wrong
