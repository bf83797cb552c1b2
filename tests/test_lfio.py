"""Light-field file I/O and real Lytro metadata parsing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rlff.lfio import (
    load_subaperture_folder,
    read_eslf,
    toolbox_H_to_zero_based,
    write_eslf,
    write_preview,
)
from rlff.lightfield import LightField
from rlff.lytro.metadata import MetadataError, parse_frame_metadata, read_lfp_metadata


def test_real_illum_white_image_metadata(real_data) -> None:
    info = parse_frame_metadata(real_data / "lytro_illum_metadata" / "lenslet_whiteimage.TXT")
    assert (info.width_px, info.height_px) == (7728, 5368)
    assert (info.bits_per_pixel, info.endianness) == (10, "little")
    assert info.black_level == 64 and info.white_level == 1023
    assert info.upper_left_pixel == "gr"
    assert info.lens_pitch_m == pytest.approx(2e-5, rel=1e-6)
    assert info.pixel_pitch_m == pytest.approx(1.4e-6, rel=1e-6)
    assert info.mla_rotation_rad == pytest.approx(-0.00055235880427062511)
    assert info.mla_sensor_offset_m[2] == pytest.approx(4.06e-5, rel=1e-6)
    assert (info.zoom_step, info.focus_step) == (-1040, -300)
    assert info.serial == "B5143909630"
    assert info.ccm is not None and len(info.ccm) == 9


def test_real_f01_frame_metadata(real_data) -> None:
    info = parse_frame_metadata(real_data / "lytro_illum_metadata" / "IMG_0001__frame_F01.json")
    assert (info.width_px, info.height_px, info.bits_per_pixel) == (3280, 3280, 12)
    assert info.endianness == "big" and info.upper_left_pixel == "b"
    assert info.black_level == 168 and info.white_level == 4095
    assert info.lens_pitch_m == pytest.approx(1.389859962463379e-05)


def test_real_demo_lfp_metadata(real_data) -> None:
    info = read_lfp_metadata(real_data / "lytro_illum_container" / "demo.LFP")
    assert (info.width_px, info.height_px) == (7728, 5368)
    assert (info.bits_per_pixel, info.endianness, info.upper_left_pixel) == (10, "little", "gr")
    assert info.lens_pitch_m == pytest.approx(2e-5)
    assert info.mla_rotation_rad == pytest.approx(-0.0008558133849874139)
    assert (info.zoom_step, info.focus_step) == (123, 814)
    assert info.focal_length_m == pytest.approx(0.013886307535794439)


def test_missing_fields_are_named() -> None:
    with pytest.raises(MetadataError, match="pixelPacking"):
        parse_frame_metadata({"image": {"width": 4, "height": 4}})
    with pytest.raises(MetadataError, match="no Lytro frame metadata"):
        parse_frame_metadata(json.dumps({"foo": 1}))


def test_f01_subaperture_folder_with_converted_H(real_data) -> None:
    folder = real_data / "lytro_f01_flowers"
    lf = load_subaperture_folder(folder, h_check="off")  # the H check: tests/test_h_check.py
    assert lf.data.shape == (10, 10, 256, 256, 3)
    assert lf.data.min() >= 0.0 and lf.data.max() <= 1.0 and lf.data.std() > 0.01
    cal = json.loads((folder / "CalInfo.json").read_text())
    H1 = np.asarray(cal["EstCamIntrinsicsH"])
    i0, j0, k0, l0 = lf.metadata["crop_offset_ijkl"]
    assert (i0, j0, k0, l0) == (0, 0, 61, 61)
    # our 0-based sample (i, j, k, l) is the toolbox's 1-based (i+i0+1, ..., l+l0+1)
    idx = np.array([3, 5, 100, 200])
    ours = lf.rays(*idx)
    theirs = (H1 @ np.r_[idx + [i0, j0, k0, l0] + 1, 1.0])[:4]
    assert np.allclose(ours, theirs)
    # the views really are the named row / column: view row 1 col 10 file
    assert not np.allclose(lf.view(0, 0), lf.view(0, 9))


def test_toolbox_conversion_identity_shift() -> None:
    H0 = toolbox_H_to_zero_based(np.eye(5))
    assert np.allclose(H0 @ np.array([0, 0, 0, 0, 1.0]), [1, 1, 1, 1, 1])


def test_eslf_round_trip_and_preview(tmp_path) -> None:
    rng = np.random.default_rng(0)
    data = rng.uniform(0, 1, (3, 5, 4, 6, 3)).astype(np.float32)
    lf = LightField(data, np.eye(5))
    path = write_eslf(lf, tmp_path / "lf.eslf.png", bits=16)
    back = read_eslf(path, n_views=(3, 5))
    assert back.data.shape == data.shape
    assert np.allclose(back.data, data, atol=1.0 / 65535 + 1e-6)
    assert np.allclose(back.data[1, 2, 3, 4], data[1, 2, 3, 4], atol=1e-4)
    with pytest.raises(ValueError, match="multiple"):
        read_eslf(path, n_views=(7, 5))
    prev = write_preview(lf, tmp_path / "p.png", views_dir=tmp_path / "views")
    assert prev.is_file() and len(list((tmp_path / "views").glob("view_*.png"))) == 15


def test_f01_view_order_is_detected_from_the_disparity(real_data) -> None:
    import cv2

    folder = real_data / "lytro_f01_flowers"
    lf = load_subaperture_folder(folder, h_check="off")
    assert lf.metadata["view_order"] == "col_row"  # this export steps RR horizontally

    def shift(a, b):
        (dx, dy), _ = cv2.phaseCorrelate(a.mean(-1).astype(np.float32),
                                         b.mean(-1).astype(np.float32))
        return dx, dy

    dx, dy = shift(lf.view(5, 0), lf.view(5, 9))  # along a view row: horizontal disparity
    assert abs(dx) > 3 and abs(dy) < 0.5
    dx, dy = shift(lf.view(0, 5), lf.view(9, 5))  # along a view column: vertical disparity
    assert abs(dy) > 3 and abs(dx) < 0.5
    named = load_subaperture_folder(folder, view_order="row_col", h_check="off")
    assert np.array_equal(named.view(2, 7), lf.view(7, 2))
    with pytest.raises(ValueError, match="view_order"):
        load_subaperture_folder(folder, view_order="sideways")
