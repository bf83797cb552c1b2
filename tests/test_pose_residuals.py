"""Per-capture pose residuals against the arm (rlff.metrics.pose_residuals, fit_pose_sim3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlff.geometry import Pose, rotvec_to_matrix
from rlff.metrics import DegenerateAlignmentError, fit_pose_sim3, pose_residuals


def arm_path(n: int = 8, step_m: float = 0.017) -> list[Pose]:
    """A straight sideways path, camera looking down (collinear centres)."""
    return [Pose.from_rotvec(0.4, -0.06 + k * step_m, 0.6, math.pi, 0.0, 0.0) for k in range(n)]


def to_sfm_frame(poses: list[Pose], scale: float = 3.7) -> list[Pose]:
    """The same poses in an arbitrary SfM frame (rotation, translation, scale)."""
    r = rotvec_to_matrix([0.3, -1.1, 0.4])
    t = np.array([1.0, -2.0, 0.5])
    return [Pose(scale * r @ p.translation_m + t, r @ p.rotation) for p in poses]


def test_exact_poses_have_zero_residual_on_a_collinear_path() -> None:
    arm = arm_path()
    res = pose_residuals(to_sfm_frame(arm), arm)
    assert all(r is not None and r.translation_mm < 1e-6 and r.rotation_deg < 1e-6 for r in res)


def test_a_pose_reported_10_mm_away_is_the_outlier() -> None:
    arm = arm_path()
    sfm = to_sfm_frame(arm)  # where the pictures were taken
    reported = list(arm)
    reported[3] = Pose(arm[3].translation_m + np.array([0.01, 0.0, 0.0]), arm[3].rotation)
    res = pose_residuals(sfm, reported, outlier_mm=3.0, outlier_deg=1.0)
    assert res[3] is not None and not res[3].inlier
    assert res[3].translation_mm == pytest.approx(10.0, abs=0.5)
    assert res[3].position_mm == pytest.approx(10.0, abs=0.5)
    others = [r for k, r in enumerate(res) if k != 3 and r]
    assert max(r.translation_mm for r in others) < 0.5  # neighbours keep one good neighbour
    assert max(r.position_mm for r in others) < 0.5
    # without the robust step the fault shifts the fit and every position with it
    plain = pose_residuals(sfm, reported)
    assert max(r.position_mm for k, r in enumerate(plain) if k != 3 and r) > 0.5


def test_a_wrong_camera_rotation_shows_as_a_rotation_residual() -> None:
    arm = arm_path()
    wrong = rotvec_to_matrix([0.0, 0.0, math.radians(10.0)])  # tool offset off by 10 deg
    reported = [Pose(p.translation_m, p.rotation @ wrong) for p in arm]
    res = pose_residuals(to_sfm_frame(arm), reported, outlier_mm=3.0, outlier_deg=1.0)
    assert max(r.rotation_deg for r in res if r) > 2.0


def test_unregistered_and_undetermined_captures_have_no_residual() -> None:
    arm = arm_path(5)
    sfm: list[Pose | None] = list(to_sfm_frame(arm))
    sfm[1] = None
    res = pose_residuals(sfm, arm)
    assert res[1] is None and all(r is not None for k, r in enumerate(res) if k != 1)
    assert pose_residuals([sfm[0], sfm[2], None, None, None], arm) == [None] * 5


def test_fit_needs_two_distinct_centres() -> None:
    arm = arm_path(2)
    fit_pose_sim3(to_sfm_frame(arm), arm)  # two captures suffice with orientations
    with pytest.raises(DegenerateAlignmentError):
        fit_pose_sim3([arm[0], arm[0]], [arm[0], arm[1]])


def test_judge_geometry_fails_closed_and_names_the_limit() -> None:
    from acquisition.quality.verdict import GeometryLimits, judge_geometry
    from rlff.metrics import PoseResidual

    lim = GeometryLimits(5.0, 3.0, 2.0, online_min_registered=5)
    ok = PoseResidual(1.0, 0.5, 2.0)
    assert judge_geometry(True, ok, 0.4, lim, 6) == (True, "ok")
    assert judge_geometry(False, ok, 0.4, lim, 6) == (False, "not registered in the SfM model")
    assert judge_geometry(True, None, math.nan, lim, 4, 5)[0]  # not judged yet, registered
    assert not judge_geometry(True, None, 0.4, lim, 6)[0]  # undetermined after that
    bad_t = judge_geometry(True, PoseResidual(10.2, 0.5), 0.4, lim, 6)
    assert bad_t == (False, "pose residual 10.2 mm > 5 mm (SfM motion vs arm motion to its "
                            "neighbours, after Sim3)")
    assert "3.50 deg > 3 deg" in judge_geometry(True, PoseResidual(1.0, 3.5), 0.4, lim, 6)[1]
    assert "2.50 px > 2 px" in judge_geometry(True, ok, 2.5, lim, 6)[1]
    for nan in (PoseResidual(math.nan, 0.5), PoseResidual(1.0, math.nan)):
        assert not judge_geometry(True, nan, 0.4, lim, 6)[0]  # NaN is never within a limit
    assert "undetermined" in judge_geometry(True, ok, math.nan, lim, 6)[1]
