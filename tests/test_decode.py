"""Decoder round trip through the lenslet forward model, grid accuracy, selection, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rlff.lytro import calibration as calmod
from rlff.lytro.calibration import (
    Calibration,
    CalibrationStore,
    NoMatchingWhiteImage,
    estimate_grid,
)
from rlff.lytro.container import read_lfr
from rlff.lytro.container_write import write_lfr
from rlff.lytro.decode import DecodeError, UnsupportedRawFormat, color_correct, decode_lfr
from rlff.lytro.packing import pack_12bit_be
from sim.world.lenslet import LensletCamera, LensletSettings

SERIAL = "SIM0000042"


def plane_sampler(depth_m: float = 0.5, period_m: float = 0.08):
    """Smooth colour texture on the plane z = depth (camera frame), rays with D = 1."""
    f = 2 * np.pi / period_m

    def sample(rays: np.ndarray) -> np.ndarray:
        s, t, u, v = rays.T
        x, y = s + u * depth_m, t + v * depth_m
        return np.stack([0.5 + 0.3 * np.sin(f * x), 0.5 + 0.3 * np.cos(0.8 * f * y),
                         0.45 + 0.2 * np.sin(f * (x + y))], axis=1)
    return sample


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / np.mean((a - b) ** 2)))


@pytest.fixture(scope="module")
def setup():
    cam = LensletCamera(LensletSettings(width_px=768, height_px=544))
    store = CalibrationStore(cam.calibration_archive([(0, 0), (0, 500), (600, 0), (600, 500)],
                                                     serial=SERIAL))
    sampler = plane_sampler()
    raw = cam.raw_image(sampler, np.random.default_rng(5))
    return cam, store, sampler, cam.to_lfr(raw, SERIAL)


def test_round_trip_psnr_inner_views(setup) -> None:
    cam, store, sampler, lfr = setup
    lf = decode_lfr(lfr, store)
    J, I, L, K = lf.data.shape[:4]
    assert (J, I) == (15, 15) and lf.data.shape[4] == 3
    assert cam.lf_shape()[2:] == (L, K)
    jj, ii, ll, kk = np.meshgrid(np.arange(4, 11), np.arange(4, 11), np.arange(1, L - 1),
                                 np.arange(1, K - 1), indexing="ij")
    ref = sampler(lf.rays(ii, jj, kk, ll).reshape(-1, 4)).reshape(jj.shape + (3,))
    got = lf.data[4:11, 4:11, 1:-1, 1:-1]
    assert psnr(got, ref) >= 30.0
    # decoded H is close to the forward model's ideal H (grid error only)
    assert np.allclose(lf.H, cam.lightfield_H(), rtol=0, atol=1e-4)
    assert lf.weight is not None and lf.weight.shape == (J, I, L, K)
    assert lf.weight[7, 7].mean() > 0.8 and lf.weight[0, 0].mean() < 0.3


def test_decode_is_cached_per_calibration(setup) -> None:
    _, store, _, lfr = setup
    a = decode_lfr(lfr, store)
    b = decode_lfr(read_lfr(lfr), store)
    assert np.array_equal(a.data, b.data) and a.weight is b.weight


@pytest.mark.parametrize("rotation_rad, offset_px, hexagonal", [
    (0.0, (0.0, 0.0), True),
    (-5.5e-4, (-7.98, -0.73), True),
    (0.004, (3.3, -5.1), True),
    (-0.012, (-6.7, 2.2), True),
    (0.002, (1.5, 4.2), False),
])
def test_grid_estimate_accuracy(rotation_rad: float, offset_px: tuple[float, float],
                                hexagonal: bool) -> None:
    cam = LensletCamera(LensletSettings(width_px=640, height_px=448, rotation_rad=rotation_rad,
                                        offset_px=offset_px, hexagonal=hexagonal))
    truth = cam.true_grid()
    est = estimate_grid(cam.white_image(noise=True), 14.3)
    assert est.hexagonal == hexagonal
    assert abs(est.spacing_px - truth.spacing_px) < 0.05
    assert abs(est.rotation_rad - truth.rotation_rad) < 0.5e-3
    assert abs(est.n_rows - truth.n_rows) <= 1 and abs(est.n_cols - truth.n_cols) <= 2
    # every estimated centre lies on a true lenslet centre
    _, off = cam.nearest_lenslet(est.centres().reshape(-1, 2))
    assert np.max(np.linalg.norm(off, axis=1)) < 0.1  # edge spots dropped, falloff removed


def test_select_by_serial_zoom_focus(setup) -> None:
    _, store, _, _ = setup
    assert store.select(SERIAL, 550, 400).name == "MOD_0003"
    assert store.select(SERIAL, 100, 300).name == "MOD_0001"
    assert store.select(SERIAL, -50, 0).name == "MOD_0000"
    with pytest.raises(NoMatchingWhiteImage, match=r"OTHER.*SIM0000042"):
        store.select("OTHER", 0, 0)


def test_grid_cache_avoids_re_estimation(setup, tmp_path, monkeypatch) -> None:
    cam = setup[0]
    archive = cam.calibration_archive([(0, 0)], serial=SERIAL)
    first = CalibrationStore(archive, cache_dir=tmp_path)
    grid = first.select(SERIAL, 0, 0).grid
    assert first.cache_path is not None and first.cache_path.is_file()
    assert first.sha256 in first.cache_path.name

    def boom(*a, **k):
        raise AssertionError("grid re-estimated despite the cache")

    monkeypatch.setattr(calmod, "estimate_grid", boom)
    second = CalibrationStore(archive, cache_dir=tmp_path)
    assert second.select(SERIAL, 0, 0).grid == grid


def test_twelve_bit_capture_decodes_like_ten_bit(setup) -> None:
    cam, store, _, lfr = setup
    f = read_lfr(lfr)
    md = f.frame_metadata()
    raw10 = f.raw_pixels().astype(np.uint16)
    md["image"]["pixelPacking"] = {"bitsPerPixel": 12, "endianness": "big"}
    md["image"]["pixelFormat"]["black"] = {k: 256 for k in ("r", "gr", "gb", "b")}
    md["image"]["pixelFormat"]["white"] = {k: 4092 for k in ("r", "gr", "gb", "b")}
    lfr12 = write_lfr(pack_12bit_be(raw10 * 4), md, f.private_metadata())
    a, b = decode_lfr(lfr, store), decode_lfr(lfr12, store)
    assert np.allclose(a.data, b.data, atol=2e-3)


def test_errors_are_clear(setup) -> None:
    cam, store, _, lfr = setup
    f = read_lfr(lfr)
    md, pm = f.frame_metadata(), f.private_metadata()
    bad = json.loads(json.dumps(md))
    bad["image"]["width"] = 700
    with pytest.raises(DecodeError, match="bytes"):
        decode_lfr(write_lfr(f.raw_image(), bad, pm), store)
    bad = json.loads(json.dumps(md))
    bad["image"]["pixelPacking"]["bitsPerPixel"] = 8
    with pytest.raises(UnsupportedRawFormat):
        decode_lfr(write_lfr(f.raw_image(), bad, pm), store)
    with pytest.raises(NoMatchingWhiteImage, match="serial"):
        decode_lfr(write_lfr(f.raw_image(), md, {"camera": {"serialNumber": "X1"}}), store)
    other = LensletCamera(LensletSettings(width_px=640, height_px=448))
    cal = Calibration(other.white_image(), other.frame_info(SERIAL), name="small")
    with pytest.raises(DecodeError, match="white image"):
        decode_lfr(lfr, cal)


def test_color_correct_applies_ccm_and_gamma(setup) -> None:
    _, store, _, lfr = setup
    lf = decode_lfr(lfr, store)
    out = color_correct(lf, ccm=(0, 1, 0, 1, 0, 0, 0, 0, 1), gamma=0.5)
    assert np.allclose(out.data[..., 0], np.clip(lf.data[..., 1], 0, 1) ** 0.5, atol=1e-6)


def test_simworld_capture_round_trip_matches_render_rays() -> None:
    """A SimWorld capture (its lenslet model, scene with a toric lens) decoded with the world's
    own caldata archive matches the world's radiance at the decoder's sample rays."""
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    settings = SceneSettings(lenslet=LensletSettings(width_px=640, height_px=448))
    world = SimWorld(settings)
    pose = settings.nominal_camera.to_pose()
    lf = decode_lfr(world.capture_lfr(pose), CalibrationStore(world.calibration_archive()))
    J, I, L, K = lf.data.shape[:4]
    assert world.lenslet.lf_shape() == (J, I, L, K)
    assert np.allclose(lf.H, world.lenslet.lightfield_H(), rtol=0, atol=1e-4)
    jj, ii, ll, kk = np.meshgrid(np.arange(4, 11), np.arange(4, 11), np.arange(1, L - 1),
                                 np.arange(1, K - 1), indexing="ij")
    rays = lf.rays(ii, jj, kk, ll).reshape(-1, 4)
    ref = world.render_rays(pose, rays).reshape(jj.shape + (3,))
    got = lf.data[4:11, 4:11, 1:-1, 1:-1]
    assert psnr(got, ref) >= 30.0
    # the scene is textured enough for this to mean something: one pixel off is far worse
    assert psnr(got[:, :, :, 1:], ref[:, :, :, :-1]) < psnr(got, ref) - 6.0
    assert psnr(got[:, :, 1:], ref[:, :, :-1]) < psnr(got, ref) - 6.0
