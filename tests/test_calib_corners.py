"""Board corners of a light field (rlff.calib.corners): lenslet-edge views are left out by
their white-image response relative to the central view, not by the main lens' vignetting."""

from __future__ import annotations

import numpy as np

from rlff.calib.board import CharucoBoardSpec
from rlff.calib.corners import lightfield_corners
from rlff.lightfield import LightField

SPEC = CharucoBoardSpec((5, 4), 0.03, 0.022, "DICT_4X4_50")


def _lf(weight: np.ndarray) -> LightField:
    board = SPEC.image(30).astype(np.float32) / 255.0  # 120 x 150
    view = np.ones((143, 204), np.float32)
    view[12:132, 27:177] = board
    data = np.repeat(np.broadcast_to(view, (3, 3, 143, 204))[..., None], 3, axis=-1).copy()
    return LightField(data, np.eye(5), 1.0, weight, {})


def test_lenslet_edge_views_are_dropped_image_corner_vignetting_is_not() -> None:
    w = np.ones((3, 3, 143, 204), np.float32)
    w[0, 0] = 0.6  # a lenslet-edge view: 60 % of the central view's response
    w[:, :, :, 102:] *= 0.62  # main-lens vignetting on the right half, every view alike
    ijkl, ids = lightfield_corners(_lf(w), SPEC)
    views = {(int(i), int(j)) for i, j in ijkl[:, :2]}
    assert (0, 0) not in views and len(views) == 8
    per_view = len(ids) // 8
    assert per_view == 12  # 4 x 3 inner corners, right half included in every kept view
    assert np.any(ijkl[:, 2] > 102)
    # with the relative test off, the edge view comes back (absolute weight 0.6 >= 0.5)
    ijkl, _ = lightfield_corners(_lf(w), SPEC, min_view_weight=0.0)
    assert (0, 0) in {(int(i), int(j)) for i, j in ijkl[:, :2]}


def test_no_weight_keeps_every_view() -> None:
    ijkl, ids = lightfield_corners(_lf(None), SPEC)
    assert len({(int(i), int(j)) for i, j in ijkl[:, :2]}) == 9 and len(ids) == 9 * 12
