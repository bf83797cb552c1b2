from __future__ import annotations

import cv2
import numpy as np

from acquisition.preview import MIN_PREVIEW_WIDTH_PX, preview_of
from rlff.geometry import Pose
from rlff.lytro.container_write import write_lfr
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld


def _decode(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img


def test_raw_preview_shows_the_scene():
    world = SimWorld(SceneSettings.model_validate({"lenslet": {"width_px": 256,
                                                               "height_px": 192}}))
    pose = Pose.from_rotvec(0.4, 0.0, 0.6, np.pi, 0, 0)
    fmt, data = preview_of(world.capture_lfr(pose))
    img = _decode(data)
    assert fmt == "jpeg" and img.shape[1] >= MIN_PREVIEW_WIDTH_PX
    assert img.std() > 20  # textured, not a flat grey placeholder
    # a different pose sees a different part of the table
    _, other = preview_of(world.capture_lfr(Pose.from_rotvec(0.4, 0.1, 0.6, np.pi, 0, 0)))
    assert np.abs(_decode(other).astype(float) - img).mean() > 5


def test_real_thumbnail_is_preferred_and_garbage_gives_none():
    thumb = cv2.imencode(".jpg", np.full((120, 160, 3), 200, np.uint8))[1].tobytes()
    lfr = write_lfr(b"\0" * 400, {"image": {"width": 20, "height": 16}}, thumbnails=[thumb])
    assert preview_of(lfr) == ("jpeg", thumb)
    assert preview_of(b"not an lfr at all") is None


def test_raw_preview_is_in_colour_when_the_mosaic_is_known():
    world = SimWorld(SceneSettings.model_validate({"lenslet": {"width_px": 256,
                                                               "height_px": 192}}))
    _, data = preview_of(world.capture_lfr(Pose.from_rotvec(0.4, 0.0, 0.6, np.pi, 0, 0)))
    img = _decode(data)
    assert img.ndim == 3 and img.shape[2] == 3
    # not three copies of one grey channel
    assert np.abs(img[..., 0].astype(float) - img[..., 2]).mean() > 1
