"""COLMAP export helpers: image names per capture and view, pixels as 8-bit RGB, bad labels.
(The full export of a real reconstruction is tested in test_batch_check.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from rlff.sfm.database import FrameRecord
from rlff.sfm.export import ExportError, image_names, to_uint8_rgb


def frames(*image_ids: tuple[int, ...]) -> list[FrameRecord]:
    return [FrameRecord(f"capture{n:05d}", n + 1, ids, None) for n, ids in  # type: ignore[arg-type]
            enumerate(image_ids)]


def test_names_say_capture_and_view() -> None:
    assert image_names(frames((1,), (2,)), ["pose_0000_attempt_1", "pose_0001_attempt_2"]) == {
        1: "pose_0000_attempt_1_central.png", 2: "pose_0001_attempt_2_central.png"}
    assert image_names(frames((1, 2)), ["p"]) == {1: "p_left.png", 2: "p_right.png"}


def test_labels_must_fit_the_captures() -> None:
    with pytest.raises(ExportError, match="2 labels for 1 captures"):
        image_names(frames((1,)), ["a", "b"])
    with pytest.raises(ExportError, match="unique"):
        image_names(frames((1,), (2,)), ["a", "a"])


def test_views_become_8_bit_rgb() -> None:
    grey = np.array([[0.0, 0.5], [1.0, 2.0]])
    rgb = to_uint8_rgb(grey)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert rgb[0, 1, 0] == 128 and rgb[1, 1, 2] == 255  # rounded, clipped
    assert to_uint8_rgb(np.full((2, 2, 3), np.nan)).max() == 0
