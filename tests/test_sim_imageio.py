"""The simulator's LFR files and white images are read by an independent implementation,
imageio's Lytro plugins, at full Illum size, and give back exactly the pixels written."""

from __future__ import annotations

import imageio
import numpy as np
import pytest

from rlff.lytro.container import read_lfr
from sim.world.caldata import caldata_files
from sim.world.lenslet import ILLUM_SIZE_PX, LensletCamera, LensletSettings


def _imageio_raw(path, fmt):
    with imageio.get_reader(path, format=fmt) as reader:
        # imageio scales 10-bit values to [0, 1] as value / 1023
        return np.round(np.asarray(reader.get_data(0), dtype=np.float64) * 1023).astype(
            np.uint16)


@pytest.fixture(scope="module")
def full_camera():
    return LensletCamera(LensletSettings.full_illum(calibration_steps=[(0, 0)]))


def test_full_size_lfr_with_forward_model_metadata_reads_in_imageio(full_camera, tmp_path):
    raw = np.random.default_rng(0).integers(0, 1024, (ILLUM_SIZE_PX[1], ILLUM_SIZE_PX[0]),
                                            dtype=np.uint16)
    path = tmp_path / "IMG_0001.LFR"
    path.write_bytes(full_camera.to_lfr(raw, serial="SIM0000001"))
    np.testing.assert_array_equal(_imageio_raw(path, "lytro-lfr"), raw)
    np.testing.assert_array_equal(read_lfr(path).raw_pixels(), raw)


@pytest.mark.slow
def test_full_size_rendered_capture_and_white_image_read_in_imageio(full_camera, tmp_path):
    rng = np.random.default_rng(1)
    raw = full_camera.raw_image(
        lambda rays: np.tile(0.2 + 0.6 * (np.sin(rays[:, :1] * 3e3) > 0), (1, 3)), rng)
    (tmp_path / "c.LFR").write_bytes(full_camera.to_lfr(raw))
    np.testing.assert_array_equal(_imageio_raw(tmp_path / "c.LFR", "lytro-lfr"), raw)
    files = caldata_files(full_camera, [(0, 0)])
    (tmp_path / "MOD_0000.RAW").write_bytes(files["MOD_0000.RAW"])
    white = full_camera.white_image(zoom_step=0)
    np.testing.assert_array_equal(_imageio_raw(tmp_path / "MOD_0000.RAW", "lytro-illum-raw"),
                                  white)
