"""ChArUco boards: the description (rlff.calib.board) and the simulated board (sim.world.board)."""

from __future__ import annotations

import numpy as np
import pytest

from rlff.calib.board import BoardError, CharucoBoardSpec, detect_charuco
from rlff.geometry import Pose
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld

BOARD = {"center_m": (0.4, 0.0, 0.002), "squares": (6, 5), "square_m": 0.04, "marker_m": 0.03,
         "dictionary": "DICT_4X4_50"}


def test_board_spec_validation_names_the_problem() -> None:
    spec = CharucoBoardSpec((6, 5), 0.04, 0.03, "DICT_4X4_50")
    assert spec.size_m == pytest.approx((0.24, 0.2))
    assert spec.corners_m().shape == (20, 3)
    with pytest.raises(BoardError, match="marker_m"):
        CharucoBoardSpec((6, 5), 0.04, 0.05)
    with pytest.raises(BoardError, match="dictionary"):
        CharucoBoardSpec((6, 5), 0.04, 0.03, "DICT_BOGUS")
    with pytest.raises(BoardError, match="markers"):
        CharucoBoardSpec((12, 10), 0.04, 0.03, "DICT_4X4_50")  # 60 markers > 50
    with pytest.raises(BoardError, match="squares"):
        CharucoBoardSpec((2, 5), 0.04, 0.03)


def test_detect_on_the_board_image_itself() -> None:
    spec = CharucoBoardSpec((6, 5), 0.04, 0.03, "DICT_4X4_50")
    ids, kl = detect_charuco(spec.image(40), spec)
    assert len(ids) == 20
    truth = spec.corners_m()[ids, :2] / 0.04 * 40 - 0.5  # pixel centres at integers
    assert np.abs(kl - truth).max() < 0.1
    empty_ids, empty_kl = detect_charuco(np.full((100, 100), 0.5), spec)
    assert empty_ids.size == 0 and empty_kl.shape == (0, 2)


def test_simulated_board_is_rendered_where_it_is() -> None:
    settings = SceneSettings(refractive_objects=[], boards=[BOARD],
                             camera={"n_views": (5, 5), "n_pixels": (192, 256)})
    world = SimWorld(settings)
    pose = Pose.look_at((0.45, 0.05, 0.45), (0.4, 0.0, 0.0))
    lf = world.render_lightfield(pose)
    spec = settings.boards[0].spec()
    ids, kl = detect_charuco(lf.gray().central_view(), spec)
    assert len(ids) >= 12
    points = world.board_pose().apply(spec.corners_m()[ids])
    proj, _, _, visible = world.project_point(pose, points)
    assert visible.all()
    err = np.hypot(*(kl - proj).T)
    assert np.median(err) < 0.3 and err.max() < 0.6


def test_scene_with_only_a_board_and_bad_board_config() -> None:
    SceneSettings(planes=[], refractive_objects=[], boards=[BOARD])
    with pytest.raises(ValueError, match="marker_m"):
        SceneSettings(boards=[dict(BOARD, marker_m=0.05)])
    with pytest.raises(ValueError, match="no textured surface"):
        SceneSettings(planes=[], refractive_objects=[])
