"""``trajectory.type: calibration``: board-viewing poses, tilts, workspace check, the config."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from acquisition.config import ConfigError, load_config
from acquisition.trajectory import TrajectorySpec

SPEC = TypeAdapter(TrajectorySpec)
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "sim_calibration.yaml"
BASE = {"type": "calibration", "board_center_m": [0.4, 0.0, 0.0], "distances_m": [0.3, 0.4],
        "tilts_deg": [20.0, 35.0], "n_azimuths": 4}


def _poses(**kw):
    return SPEC.validate_python({**BASE, **kw}).poses()


def _tilt_deg(pose, normal=(0, 0, 1)) -> float:
    return math.degrees(math.acos(np.clip(-pose.rotation[:, 2] @ np.asarray(normal), -1, 1)))


def test_poses_view_the_board_from_every_distance_and_tilt() -> None:
    poses = _poses(aim_spread_m=0.02)
    assert len(poses) == 2 * (1 + 2 * 4)
    centre = np.array([0.4, 0.0, 0.0])
    for p in poses:
        # the optical axis passes within the aim spread of the board centre
        to_c = centre - p.translation_m
        off = to_c - (to_c @ p.rotation[:, 2]) * p.rotation[:, 2]
        assert np.linalg.norm(off) <= 0.02 + 1e-9
        assert p.rotation[:, 2] @ to_c > 0  # looking towards it
    tilts = sorted({round(_tilt_deg(p)) for p in poses})
    assert tilts == [0, 20, 35]
    # opposite azimuths: +-35 deg about both board axes
    dirs = np.array([p.rotation[:, 2] for p in poses if round(_tilt_deg(p)) == 35])
    assert dirs[:, 0].max() > 0.5 and dirs[:, 0].min() < -0.5
    assert dirs[:, 1].max() > 0.5 and dirs[:, 1].min() < -0.5
    dist = {round(float(np.linalg.norm(p.translation_m - centre)), 3) for p in _poses()}
    assert dist == {0.3, 0.4}


def test_roll_turns_the_camera_about_its_axis() -> None:
    a, b = _poses(roll_deg=[0.0, 30.0])[:2]
    assert _tilt_deg(a) == pytest.approx(0.0, abs=1e-9)
    assert abs(b.rotation[:, 2] @ a.rotation[:, 2]) < 1.0  # b is tilted: its own axis
    c = _poses(roll_deg=[30.0])[0]
    assert np.allclose(c.rotation[:, 2], a.rotation[:, 2])
    assert math.degrees(math.acos(c.rotation[:, 0] @ a.rotation[:, 0])) == pytest.approx(30.0)


@pytest.mark.parametrize(("override", "message"), [
    ({"tilts_deg": [10.0, 20.0]}, "at least 30"),
    ({"tilts_deg": [35.0, 85.0]}, r"\(0, 80\)"),
    ({"distances_m": [0.3, -0.1]}, "positive"),
    ({"up": [0.0, 0.0, 1.0]}, "parallel"),
    ({"n_azimuths": 1}, "greater than or equal to 2"),
])
def test_bad_calibration_trajectories_are_rejected(override, message) -> None:
    with pytest.raises(ValidationError, match=message):
        SPEC.validate_python({**BASE, **override})


def test_sim_calibration_config_is_valid_and_workspace_checked(tmp_path: Path) -> None:
    config = load_config(CONFIG)
    poses = config.poses()
    assert len(poses) == 27
    assert max(_tilt_deg(p) for p in poses) >= 30
    assert config.scene is not None and config.scene.boards and config.scene.true_optics
    text = CONFIG.read_text().replace("min_m: [0.05, -0.35, 0.15]", "min_m: [0.05, -0.35, 0.3]")
    small = tmp_path / "small.yaml"
    small.write_text(text)
    with pytest.raises(ConfigError, match="outside arm.workspace"):
        load_config(small)
