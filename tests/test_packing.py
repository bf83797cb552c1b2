"""Lytro raw bit packings: round trips, hand-built vectors, imageio's decoder, real metadata."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.plugins.lytro as imageio_lytro
import numpy as np
import pytest

from rlff.lytro.packing import (
    UnsupportedPacking,
    pack,
    pack_10bit_le,
    pack_12bit_be,
    packed_size,
    unpack,
    unpack_10bit_le,
    unpack_12bit_be,
)

RNG = np.random.default_rng(20210415)


@pytest.mark.parametrize("height,width", [(1, 4), (2, 6), (6, 8), (7, 12), (31, 44), (3, 4)])
def test_10bit_round_trip(height: int, width: int) -> None:
    img = RNG.integers(0, 1024, (height, width), dtype=np.uint16)
    packed = pack_10bit_le(img)
    assert len(packed) == height * width * 5 // 4 == packed_size(width, height, 10)
    out = unpack_10bit_le(packed, width, height)
    assert out.dtype == np.uint16 and out.shape == (height, width)
    np.testing.assert_array_equal(out, img)


@pytest.mark.parametrize("height,width", [(1, 2), (3, 2), (5, 6), (1, 3 * 2), (17, 30)])
def test_12bit_round_trip(height: int, width: int) -> None:
    img = RNG.integers(0, 4096, (height, width), dtype=np.uint16)
    packed = pack_12bit_be(img)
    assert len(packed) == height * width * 3 // 2 == packed_size(width, height, 12)
    np.testing.assert_array_equal(unpack_12bit_be(packed, width, height), img)


def test_10bit_hand_built_vector() -> None:
    # pixels 1023, 0, 512, 3 -> MSB bytes 0xFF, 0x00, 0x80, 0x00; LSB byte: p0 low bits 0b11 in
    # bits 0-1, p3 low bits 0b11 in bits 6-7 -> 0b11000011.
    img = np.array([[1023, 0, 512, 3]], dtype=np.uint16)
    assert pack_10bit_le(img) == bytes([0xFF, 0x00, 0x80, 0x00, 0xC3])
    np.testing.assert_array_equal(unpack_10bit_le(bytes([0xFF, 0x00, 0x80, 0x00, 0xC3]), 4, 1),
                                  img)
    # each pixel's low bits land in its own 2-bit field
    for k in range(4):
        one = np.zeros((1, 4), dtype=np.uint16)
        one[0, k] = 1
        assert pack_10bit_le(one)[4] == 1 << (2 * k)


def test_12bit_hand_built_vector() -> None:
    img = np.array([[0xABC, 0x123]], dtype=np.uint16)
    assert pack_12bit_be(img) == bytes([0xAB, 0xC1, 0x23])
    np.testing.assert_array_equal(unpack_12bit_be(b"\xab\xc1\x23", 2, 1), img)


def test_unpack_accepts_uint8_array_and_rejects_other_dtypes() -> None:
    img = RNG.integers(0, 1024, (4, 8), dtype=np.uint16)
    packed = np.frombuffer(pack_10bit_le(img), dtype=np.uint8)
    np.testing.assert_array_equal(unpack_10bit_le(packed, 8, 4), img)
    with pytest.raises(ValueError, match="uint8"):
        unpack_10bit_le(packed.astype(np.uint16), 8, 4)


def test_imageio_10bit_decoder_agrees(monkeypatch: pytest.MonkeyPatch) -> None:
    """imageio's Illum decoder (hard-wired to the sensor size, patched here) on the same bytes."""
    height, width = 40, 64
    monkeypatch.setattr(imageio_lytro, "LYTRO_ILLUM_IMAGE_SIZE", (height, width))
    data = RNG.integers(0, 256, height * width * 5 // 4, dtype=np.uint8).tobytes()
    ref = imageio_lytro.LytroIllumRawFormat.rearrange_bits(
        np.frombuffer(data, dtype=np.uint8).astype(np.uint16))
    ours = unpack_10bit_le(data, width, height)
    np.testing.assert_array_equal(np.rint(ref * 1023.0).astype(np.uint16), ours)
    assert pack_10bit_le(ours) == data


def test_imageio_12bit_decoder_agrees(monkeypatch: pytest.MonkeyPatch) -> None:
    height, width = 30, 50
    monkeypatch.setattr(imageio_lytro, "LYTRO_F01_IMAGE_SIZE", (height, width))
    data = RNG.integers(0, 256, height * width * 3 // 2, dtype=np.uint8).tobytes()
    ref = imageio_lytro.LytroF01RawFormat.rearrange_bits(
        np.frombuffer(data, dtype=np.uint8).astype(np.uint16))
    ours = unpack_12bit_be(data, width, height)
    np.testing.assert_array_equal(np.rint(ref * 4095.0).astype(np.uint16), ours)
    assert pack_12bit_be(ours) == data


@pytest.mark.parametrize("bad", [1024, 4000, -1])
def test_10bit_rejects_out_of_range(bad: int) -> None:
    img = np.zeros((2, 4), dtype=np.int32)
    img[1, 2] = bad
    with pytest.raises(ValueError, match="0..1023"):
        pack_10bit_le(img)


def test_12bit_rejects_out_of_range() -> None:
    with pytest.raises(ValueError, match="0..4095"):
        pack_12bit_be(np.full((2, 2), 4096, dtype=np.uint16))


def test_pack_rejects_float_and_non_2d() -> None:
    with pytest.raises(ValueError, match="integer"):
        pack_10bit_le(np.zeros((2, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="2-D"):
        pack_10bit_le(np.zeros(8, dtype=np.uint16))


@pytest.mark.parametrize("height,width", [(3, 5), (1, 1), (1, 7)])
def test_10bit_rejects_pixel_count_not_multiple_of_4(height: int, width: int) -> None:
    with pytest.raises(ValueError, match="multiple of 4"):
        pack_10bit_le(np.zeros((height, width), dtype=np.uint16))
    with pytest.raises(ValueError, match="multiple of 4"):
        unpack_10bit_le(b"\0" * 10, width, height)


def test_12bit_rejects_odd_pixel_count() -> None:
    with pytest.raises(ValueError, match="multiple of 2"):
        unpack_12bit_be(b"\0" * 9, 3, 1)


@pytest.mark.parametrize("width,height", [(0, 4), (-4, 1), (4, 0)])
def test_rejects_non_positive_size(width: int, height: int) -> None:
    with pytest.raises(ValueError, match="positive"):
        unpack_10bit_le(b"", width, height)


def test_size_mismatch_names_expected_and_got() -> None:
    with pytest.raises(ValueError, match=r"expected 10 bytes, got 9 bytes"):
        unpack_10bit_le(b"\0" * 9, 8, 1)
    with pytest.raises(ValueError, match=r"expected 6 bytes, got 7 bytes"):
        unpack(b"\0" * 7, 4, 1, 12, "big")


@pytest.mark.parametrize("endian", ["little", "littleEndian", "LE", "Little"])
def test_dispatch_10bit(endian: str) -> None:
    img = RNG.integers(0, 1024, (4, 4), dtype=np.uint16)
    assert pack(img, 10, endian) == pack_10bit_le(img)
    np.testing.assert_array_equal(unpack(pack_10bit_le(img), 4, 4, 10, endian), img)


def test_dispatch_12bit() -> None:
    img = RNG.integers(0, 4096, (2, 4), dtype=np.uint16)
    np.testing.assert_array_equal(unpack(pack(img, 12, "big"), 4, 2, 12, "bigEndian"), img)


@pytest.mark.parametrize("bits,endian", [(10, "big"), (12, "little"), (16, "little"), (8, "big"),
                                         (10, "middle")])
def test_dispatch_unsupported(bits: int, endian: str) -> None:
    with pytest.raises(UnsupportedPacking, match=f"{bits} bits per pixel") as info:
        unpack(b"\0" * 15, 4, 3, bits, endian)
    assert isinstance(info.value, ValueError)
    with pytest.raises(UnsupportedPacking):
        pack(np.zeros((2, 4), dtype=np.uint16), bits, endian)


def _packing_of(meta: dict) -> tuple[int, int, int, str]:
    image = meta["image"]
    packing = image.get("pixelPacking") or image["rawDetails"]["pixelPacking"]
    return image["width"], image["height"], packing["bitsPerPixel"], packing["endianness"]


def test_real_metadata_packings_are_supported(real_data: Path) -> None:
    """The real Illum white-image and F01 frame metadata name packings we implement."""
    illum = json.loads((real_data / "lytro_illum_metadata" / "lenslet_whiteimage.TXT").read_text())
    frame = illum["master"]["picture"]["frameArray"][0]["frame"]["metadata"]
    width, height, bits, endian = _packing_of(frame)
    assert (bits, endian) == (10, "little")
    img = RNG.integers(0, 1024, (4, width), dtype=np.uint16)  # 4 full-width sensor rows
    np.testing.assert_array_equal(unpack(pack(img, bits, endian), width, 4, bits, endian), img)
    assert packed_size(width, height, bits) == width * height * 10 // 8

    f01 = json.loads((real_data / "lytro_illum_metadata" / "IMG_0001__frame_F01.json").read_text())
    width, height, bits, endian = _packing_of(f01)
    assert (bits, endian) == (12, "big")
    assert packed_size(width, height, bits) == width * height * 12 // 8
