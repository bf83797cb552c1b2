"""Lenslet forward model: geometry, white images, metadata and files."""

from __future__ import annotations

import io
import json
import tarfile

import numpy as np
import pytest

from rlff.lytro.container import read_lfr
from rlff.lytro.metadata import parse_frame_metadata
from rlff.lytro.packing import unpack_10bit_le
from sim.world.caldata import write_caldata_folder
from sim.world.lenslet import LensletCamera, LensletSettings

SMALL = dict(width_px=448, height_px=320)


@pytest.fixture(scope="module")
def cam() -> LensletCamera:
    return LensletCamera(LensletSettings(**SMALL))


@pytest.fixture(scope="module")
def white(cam: LensletCamera) -> np.ndarray:
    return cam.white_image()


def test_white_image_peaks_at_true_centres(cam: LensletCamera, white: np.ndarray) -> None:
    grid = cam.true_grid()
    centres = grid.centres().reshape(-1, 2)
    x, y = np.rint(centres).astype(int).T
    at_centres = white[y, x].astype(float)
    s = cam.settings
    assert white.dtype == np.uint16 and white.shape == (s.height_px, s.width_px)
    # spot centres are bright; the hex gap between three lenslets is dark
    gap_xy = centres + np.array(grid.e1_px) / 2 + np.array(grid.e2_px) / 3
    inside = (gap_xy[:, 0] < s.width_px - 1) & (gap_xy[:, 1] < s.height_px - 1)
    gx, gy = np.rint(gap_xy[inside]).astype(int).T
    gap = white[gy, gx].astype(float)
    assert np.median(at_centres) > s.black_level + 0.5 * (s.white_level - s.black_level)
    assert np.median(gap) < s.black_level + 0.2 * (np.median(at_centres) - s.black_level)


def test_true_grid_matches_settings() -> None:
    s = LensletSettings(**SMALL, rotation_rad=0.003)
    g = LensletCamera(s).true_grid()
    assert g.spacing_px == pytest.approx(s.lens_pitch_m / s.pixel_pitch_m)
    assert g.rotation_rad == pytest.approx(0.003)
    assert g.row_spacing_px == pytest.approx(g.spacing_px * np.sqrt(3) / 2)
    c = g.centres()
    r = g.spacing_px / 2
    assert c[..., 0].min() >= r and c[..., 0].max() <= s.width_px - 1 - r
    assert c[..., 1].min() >= r and c[..., 1].max() <= s.height_px - 1 - r


def test_nearest_lenslet_is_nearest(cam: LensletCamera) -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform([20, 20], [400, 280], size=(500, 2))
    centre, off = cam.nearest_lenslet(xy)
    all_c = cam.true_grid().centres().reshape(-1, 2)
    d_all = np.min(np.linalg.norm(xy[:, None] - all_c[None], axis=2), axis=1)
    assert np.allclose(np.linalg.norm(off, axis=1), d_all, atol=1e-9)
    assert np.allclose(centre + off, xy)


def test_raw_image_uses_the_ray_model_and_noise_seed(cam: LensletCamera) -> None:
    seen: list[np.ndarray] = []

    def sampler(rays: np.ndarray) -> np.ndarray:
        seen.append(rays)
        return np.full((len(rays), 3), 0.5)

    a = cam.raw_image(sampler, np.random.default_rng(3))
    b = cam.raw_image(sampler, np.random.default_rng(3))
    c = cam.raw_image(sampler, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    rays = np.concatenate(seen)
    assert rays.shape[1] == 4 and np.all(np.isfinite(rays))
    white = cam.white_image().astype(float) - cam.settings.black_level
    lit = white > 200
    ratio = (a[lit].astype(float) - cam.settings.black_level) / white[lit]
    assert np.median(ratio) == pytest.approx(0.5, abs=0.02)


def test_metadata_parses_and_lfr_round_trips(cam: LensletCamera, white: np.ndarray) -> None:
    md = cam.metadata("SN123", zoom_step=17, focus_step=-40)
    info = parse_frame_metadata(md)
    assert (info.width_px, info.height_px) == (448, 320)
    assert info.bits_per_pixel == 10 and info.endianness == "little"
    assert info.upper_left_pixel == "gr" and info.black_level == 64
    assert (info.zoom_step, info.focus_step) == (17, -40)
    assert info.lens_pitch_m == pytest.approx(2e-5)
    lfr = read_lfr(cam.to_lfr(white, "SN123"))
    assert lfr.private_metadata()["camera"]["serialNumber"] == "SN123"
    raw = unpack_10bit_le(lfr.raw_image(), 448, 320)
    assert np.array_equal(raw, white)


def test_calibration_archive_layout(cam: LensletCamera, white: np.ndarray, tmp_path) -> None:
    data = cam.calibration_archive([(0, 0), (0, 300), (500, 0)], serial="SN9")
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        names = sorted(tar.getnames())
        assert names == ["MOD_0000.RAW", "MOD_0000.TXT", "MOD_0001.RAW", "MOD_0001.TXT",
                         "MOD_0002.RAW", "MOD_0002.TXT", "manifest.json"]
        txt = json.loads(tar.extractfile("MOD_0001.TXT").read())
        raw = unpack_10bit_le(tar.extractfile("MOD_0000.RAW").read(), 448, 320)
    assert "master" in txt  # same layout as a real Illum white-image TXT
    info = parse_frame_metadata(txt)
    assert (info.serial, info.zoom_step, info.focus_step) == ("SN9", 0, 300)
    assert np.array_equal(raw, white)
    folder = write_caldata_folder(cam, tmp_path / "cal", [(0, 0)], serial="SN9")
    assert (folder / "MOD_0000.RAW").stat().st_size == 448 * 320 * 10 // 8


def test_accepts_foreign_settings_object() -> None:
    class Cam:
        plane_separation_m = 2.0

    class Scene:
        camera = Cam()

    assert LensletCamera(Scene()).D == 2.0
