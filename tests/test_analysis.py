"""The one per-capture analysis (rlff.analysis) that the on-line check and `check` share."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlff.analysis import AnalysisSettings, FrameAnalysis, analyse_lfr
from rlff.geometry import Pose
from rlff.lytro.calibration import CalibrationStore
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld
from tests.test_quality import SCENE  # the small refractive scene of the quality tests


@pytest.fixture(scope="module")
def capture() -> tuple[bytes, CalibrationStore, SimWorld]:
    world = SimWorld(SceneSettings.model_validate(SCENE))
    lfr = bytes(world.capture_lfr(Pose.from_rotvec(0.4, 0.0, 0.5, math.pi, 0.0, 0.0)))
    return lfr, CalibrationStore(world.calibration_archive()), world


def test_one_capture_gives_features_for_every_method_and_picture_figures(capture) -> None:
    lfr, store, _ = capture
    a = analyse_lfr(lfr, store, AnalysisSettings(("rlff-mono", "sift-mono")))
    assert a.error == ""
    assert set(a.features) == {"rlff-mono", "sift-mono"}
    assert a.n_rlff == len(a.rlff) > 20
    assert a.features["sift-mono"].views[0].n > 20
    assert 0 <= a.refracted_fraction <= 1 and a.n_refracted > 0  # the toric lens is in view
    assert 0 <= a.saturated_fraction < 0.05 and a.sharpness > 0


def test_decoding_into_a_reused_buffer_gives_the_same_result(capture) -> None:
    lfr, store, _ = capture
    settings = AnalysisSettings(("sift-mono",))
    buffers: list[np.ndarray] = []

    def buffer(shape: tuple[int, ...]) -> np.ndarray:
        buffers.append(np.full(shape, np.nan, np.float32))
        return buffers[-1]

    a, b = analyse_lfr(lfr, store, settings), analyse_lfr(lfr, store, settings, buffer=buffer)
    assert len(buffers) == 1
    np.testing.assert_array_equal(a.features["sift-mono"].views[0].keypoints_px,
                                  b.features["sift-mono"].views[0].keypoints_px)


def test_a_damaged_capture_is_a_reported_error_not_an_exception(capture) -> None:
    lfr, store, _ = capture
    damaged = bytearray(lfr)
    damaged[len(damaged) // 2] ^= 0xFF
    a = analyse_lfr(bytes(damaged), store, AnalysisSettings(("rlff-mono",)))
    assert isinstance(a, FrameAnalysis)
    assert a.error.startswith("cannot decode") and "SHA-1" in a.error
    assert a.features == {} and a.n_rlff == 0
