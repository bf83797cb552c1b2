"""LFR/LFP container: write/read round trips, imageio interop, the real demo.LFP, corruption."""

from __future__ import annotations

import hashlib
import json
import pickle
import struct
from pathlib import Path

import cv2
import imageio
import imageio.plugins.lytro as imageio_lytro
import numpy as np
import pytest

from rlff.lytro.container import (
    FILE_MAGIC,
    LfrFile,
    LfrFormatError,
    LfrSection,
    read_lfr,
    sha256_hex,
    verify_lfr,
)
from rlff.lytro.container_write import encode_lfr, write_lfr
from rlff.lytro.packing import pack_10bit_le, pack_12bit_be

RNG = np.random.default_rng(7)
ILLUM_H, ILLUM_W = 5368, 7728


def _metadata(width: int, height: int) -> dict:
    return {
        "image": {"width": width, "height": height,
                  "pixelPacking": {"bitsPerPixel": 10, "endianness": "little"},
                  "pixelFormat": {"black": {"r": 64, "gr": 64, "gb": 64, "b": 64},
                                  "white": {"r": 1023, "gr": 1023, "gb": 1023, "b": 1023}},
                  "mosaic": {"tile": "r,gr:gb,b", "upperLeftPixel": "gr"}},
        "camera": {"make": "Lytro, Inc.", "model": "ILLUM"},
        "devices": {"mla": {"lensPitch": 2e-05, "rotation": -0.00055}},
    }


def _jpeg(height: int, width: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", RNG.integers(0, 256, (height, width, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def small() -> tuple[np.ndarray, bytes, bytes]:
    """(pixels, thumbnail JPEG, LFR bytes) for a 12 x 16 image with one extra section."""
    img = RNG.integers(0, 1024, (12, 16), dtype=np.uint16)
    thumb = _jpeg(9, 14)
    data = write_lfr(pack_10bit_le(img), _metadata(16, 12), {"camera": {"serialNumber": "B5"}},
                     thumbnails=[thumb], extra_sections=[b"depth-map-bytes"])
    return img, thumb, data


def _structure(data: bytes) -> list[tuple[int, int, int]]:
    """(header offset, payload offset, payload end) of each section, parsed independently."""
    out, pos = [], 16
    while pos < len(data):
        (size,) = struct.unpack_from(">i", data, pos + 12)
        out.append((pos, pos + 96, pos + 96 + size))
        pos = (pos + 96 + size + 15) // 16 * 16
    return out


# ---------------------------------------------------------------- round trip and layout


def test_round_trip_small(small: tuple[np.ndarray, bytes, bytes]) -> None:
    img, thumb, data = small
    lfr = read_lfr(data)
    assert [s.kind for s in lfr.sections] == ["LFC"] * 11 + ["LFM"]
    assert lfr.raw_image() == pack_10bit_le(img)
    np.testing.assert_array_equal(lfr.raw_pixels(), img)
    assert lfr.frame_metadata() == _metadata(16, 12)
    assert lfr.private_metadata() == {"camera": {"serialNumber": "B5"}}
    assert lfr.thumbnails() == [thumb]
    assert lfr.toc["thumbnails"][0]["width"] == 14 and lfr.toc["thumbnails"][0]["height"] == 9
    extra = lfr.section(lfr.toc["extras"][0]["dataRef"])
    assert extra.payload == b"depth-map-bytes" and extra.kind == "LFC"
    for sec in lfr.sections:
        assert sec.name == "sha1-" + hashlib.sha1(sec.payload).hexdigest()
        assert sec.offset % 16 == 0 and data[sec.offset:sec.offset + 4] == b"\x89LF" + \
            sec.kind[-1].encode()
    assert len(data) % 16 == 0 and data[:16] == FILE_MAGIC + b"\0\0\0\0"


def test_layout_matches_independent_parse(small: tuple[np.ndarray, bytes, bytes]) -> None:
    _, _, data = small
    lfr = read_lfr(data)
    assert [(s.offset, s.payload_offset, s.payload_offset + len(s.payload))
            for s in lfr.sections] == _structure(data)
    for sec in lfr.sections:
        name_field = data[sec.offset + 16:sec.offset + 96]
        assert name_field == sec.name.encode().ljust(80, b"\0")


def test_read_from_path_and_verify(small: tuple[np.ndarray, bytes, bytes], tmp_path: Path) -> None:
    _, _, data = small
    path = tmp_path / "x.lfr"
    path.write_bytes(data)
    assert read_lfr(path).names() == read_lfr(str(path)).names() == read_lfr(data).names()
    assert verify_lfr(path) == [s.name for s in read_lfr(data).sections]


def test_defaults_write_placeholder_thumbnail_and_empty_private() -> None:
    data = write_lfr(b"\x01\x02\x03\x04\x05", {"image": {}})
    lfr = read_lfr(data)
    thumbs = lfr.thumbnails()
    assert len(thumbs) == 1 and cv2.imdecode(np.frombuffer(thumbs[0], np.uint8), 1) is not None
    assert lfr.private_metadata() == {}
    assert len(lfr.sections) == 12


def test_write_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="empty"):
        write_lfr(b"", {})
    with pytest.raises(ValueError, match="not a JPEG"):
        write_lfr(b"raw", {}, thumbnails=[b"\x89PNG not a jpeg"])
    with pytest.raises(ValueError, match="exceed the 11"):
        write_lfr(b"raw", {}, extra_sections=[bytes([i + 1]) for i in range(8)])
    with pytest.raises(ValueError, match="extra section 0 is empty"):
        write_lfr(b"raw", {}, extra_sections=[b""])
    with pytest.raises(ValueError, match="not JSON-serialisable"):
        write_lfr(b"raw", {"t": object()})
    with pytest.raises(ValueError, match="not JSON-serialisable"):
        write_lfr(b"raw", {"x": float("nan")})


def test_section_lookup_and_json_errors(small: tuple[np.ndarray, bytes, bytes]) -> None:
    lfr = read_lfr(small[2])
    missing = "sha1-" + "0" * 40
    with pytest.raises(LfrFormatError, match=missing):
        lfr.section(missing)
    raw = lfr.section(lfr.toc["frames"][0]["frame"]["imageRef"])
    with pytest.raises(LfrFormatError, match="not JSON") as info:
        lfr.json(raw.name)
    assert info.value.offset == raw.payload_offset


def test_file_without_frames_has_no_raw_image() -> None:
    toc = LfrSection.build("LFM", b'{"thumbnails": [], "frames": []}')
    lfr = LfrFile([toc])
    with pytest.raises(LfrFormatError, match="no raw image"):
        lfr.raw_image()
    with pytest.raises(LfrFormatError, match="no frame metadata"):
        lfr.frame_metadata()
    assert lfr.private_metadata() is None and lfr.thumbnails() == []


def test_error_attributes_and_pickle() -> None:
    err = LfrFormatError("bad section magic 00 (expected LFC/LFM)", 1234)
    assert str(err) == "LFR: bad section magic 00 (expected LFC/LFM) at byte 1234"
    assert isinstance(err, ValueError) and err.reason.startswith("bad") and err.offset == 1234
    back = pickle.loads(pickle.dumps(err))
    assert (back.reason, back.offset, str(back)) == (err.reason, err.offset, str(err))


def test_sha256_hex() -> None:
    assert sha256_hex(b"abc") == ("ba7816bf8f01cfea414140de5dae2223"
                                  "b00361a396177a9cb410ff61f20015ad")


# ---------------------------------------------------------------- imageio interop


def _imageio_pixels(path: Path) -> tuple[np.ndarray, dict]:
    reader = imageio.get_reader(path, format="lytro-lfr")
    try:
        im = reader.get_data(0)  # imageio.core.Array of float64 in [0, 1], metadata in .meta
        return np.rint(np.asarray(im) * 1023.0).astype(np.uint16), dict(im.meta)
    finally:
        reader.close()


def test_imageio_reads_small(small: tuple[np.ndarray, bytes, bytes], tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch) -> None:
    img, thumb, data = small
    # imageio hard-wires the Illum sensor size into its decoder; shrink it for this file
    monkeypatch.setattr(imageio_lytro, "LYTRO_ILLUM_IMAGE_SIZE", img.shape)
    path = tmp_path / "small.lfr"
    path.write_bytes(data)
    pixels, meta = _imageio_pixels(path)
    np.testing.assert_array_equal(pixels, img)
    assert meta["metadata"] == _metadata(16, 12)
    assert meta["privateMetadata"] == {"camera": {"serialNumber": "B5"}}
    assert meta["thumbnail"]["image"].shape[:2] == (9, 14)
    assert (meta["thumbnail"]["height"], meta["thumbnail"]["width"]) == (9, 14)


def test_imageio_reads_full_illum_size(tmp_path: Path) -> None:
    img = RNG.integers(0, 1024, (ILLUM_H, ILLUM_W), dtype=np.uint16)
    path = tmp_path / "full.lfr"
    path.write_bytes(write_lfr(pack_10bit_le(img), _metadata(ILLUM_W, ILLUM_H)))
    pixels, meta = _imageio_pixels(path)
    np.testing.assert_array_equal(pixels, img)
    del pixels
    assert meta["metadata"]["image"]["width"] == ILLUM_W
    np.testing.assert_array_equal(read_lfr(path).raw_pixels(), img)


# ---------------------------------------------------------------- the real demo.LFP


@pytest.fixture
def demo(real_data: Path) -> bytes:
    path = real_data / "lytro_illum_container" / "demo.LFP"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    return path.read_bytes()


def test_real_demo_parses_and_verifies(demo: bytes) -> None:
    names = verify_lfr(demo)
    lfr = read_lfr(demo)
    assert names == lfr.names() and len(names) == len(set(names)) >= 2
    assert lfr.sections[0].kind == "LFM" and lfr.sections[0].offset == 16
    assert all(s.kind == "LFC" for s in lfr.sections[1:])
    for sec in lfr.sections:
        assert sec.name == "sha1-" + hashlib.sha1(sec.payload).hexdigest()
    assert [(s.offset, s.payload_offset, s.payload_offset + len(s.payload))
            for s in lfr.sections] == _structure(demo)
    # the last section ends within 16 bytes of the end of the file
    assert 0 <= len(demo) - (_structure(demo)[-1][2]) < 16


def test_real_demo_json_and_refs(demo: bytes) -> None:
    lfr = read_lfr(demo)
    toc = lfr.json(lfr.toc_section.name)
    assert toc == lfr.toc and "lytro" in toc["schema"]
    meta = lfr.frame_metadata()
    assert (meta["image"]["width"], meta["image"]["height"]) == (ILLUM_W, ILLUM_H)
    assert meta["image"]["pixelPacking"] == {"bitsPerPixel": 10, "endianness": "little"}
    assert "serialNumber" in lfr.private_metadata()["camera"]
    with pytest.raises(LfrFormatError, match="no raw image"):
        lfr.raw_image()
    assert lfr.thumbnails() == []
    accel = toc["views"][0]["accelerations"][0]
    jpegs = [lfr.section(p["imageRef"]).payload for p in accel["perImage"]]
    assert jpegs and all(j[:2] == b"\xff\xd8" for j in jpegs)
    depth = lfr.section(accel["depthMap"]["imageRef"])
    with pytest.raises(LfrFormatError, match="not JSON"):
        lfr.json(depth.name)


def test_real_jpeg_as_thumbnail_read_by_imageio(demo: bytes, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """Re-wrap the real frame metadata and a real preview JPEG; imageio decodes both."""
    lfr = read_lfr(demo)
    accel = lfr.toc["views"][0]["accelerations"][0]
    jpeg = lfr.section(accel["perImage"][0]["imageRef"]).payload
    img = RNG.integers(0, 1024, (8, 12), dtype=np.uint16)
    monkeypatch.setattr(imageio_lytro, "LYTRO_ILLUM_IMAGE_SIZE", img.shape)
    path = tmp_path / "rewrapped.lfr"
    path.write_bytes(write_lfr(pack_10bit_le(img), lfr.frame_metadata(),
                               lfr.private_metadata(), thumbnails=[jpeg]))
    pixels, meta = _imageio_pixels(path)
    np.testing.assert_array_equal(pixels, img)
    assert meta["metadata"] == lfr.frame_metadata()
    h, w = meta["thumbnail"]["image"].shape[:2]
    assert (meta["thumbnail"]["height"], meta["thumbnail"]["width"]) == (h, w)


# ---------------------------------------------------------------- corruption


def _cut_points(data: bytes) -> list[int]:
    """Offsets in the file header and inside every section header field and payload."""
    cuts = {0, 1, 5, 11, 12, 14, 15}
    for header, payload, end in _structure(data):
        cuts.update({header + 3, header + 11, header + 13, header + 16, header + 40,
                     header + 95, payload, payload + 1, (payload + end) // 2, end - 1})
    return sorted(cuts)


def _assert_truncations_raise(data: bytes) -> None:
    for cut in _cut_points(data):
        with pytest.raises(LfrFormatError) as info:
            read_lfr(data[:cut])
        assert info.value.offset is not None and 0 <= info.value.offset <= cut, (cut, info.value)


def test_truncated_written_file(small: tuple[np.ndarray, bytes, bytes]) -> None:
    data = small[2]
    _assert_truncations_raise(data)
    # Illum layout: the TOC comes last, so a cut on any section boundary loses it
    for header, _, _ in _structure(data):
        with pytest.raises(LfrFormatError, match="no LFM") as info:
            read_lfr(data[:header])
        assert info.value.offset == header


def test_truncated_real_demo(demo: bytes) -> None:
    _assert_truncations_raise(demo)
    # TOC first: a cut on a section boundary fails verification (the TOC's references are
    # missing); asked to accept that, it parses and lists them
    for header, _, _ in _structure(demo)[1:]:
        with pytest.raises(LfrFormatError, match="absent section"):
            read_lfr(demo[:header])
        cut = read_lfr(demo[:header], allow_missing_refs=True)
        assert cut.missing_refs() and set(cut.missing_refs()) <= set(read_lfr(demo).refs())
    assert read_lfr(demo).missing_refs() == []


def test_zero_length_section_is_skipped(small: tuple[np.ndarray, bytes, bytes]) -> None:
    data = small[2]
    lfm_at = _structure(data)[-1][0]
    padded = data[:lfm_at] + b"\x89LFC\r\n\x1a\n\x00\x00\x00\x00" + b"\0" * 4 + data[lfm_at:]
    assert read_lfr(padded).names() == read_lfr(data).names()


def test_f01_style_toc_and_12bit_raw() -> None:
    """First-generation TOC (picture.frameArray) and the older rawDetails packing schema."""
    img = RNG.integers(0, 4096, (6, 10), dtype=np.uint16)
    raw = LfrSection.build("LFC", pack_12bit_be(img))
    meta = LfrSection.build("LFC", json.dumps({"image": {
        "width": 10, "height": 6,
        "rawDetails": {"pixelPacking": {"endianness": "big", "bitsPerPixel": 12}}}}).encode())
    toc = {"picture": {"frameArray": [{"frame": {"metadataRef": meta.name,
                                                 "imageRef": raw.name}}]}}
    lfm = LfrSection.build("LFM", json.dumps(toc).encode())
    lfr = read_lfr(encode_lfr([lfm, raw, meta]))
    assert [s.kind for s in lfr.sections] == ["LFM", "LFC", "LFC"]
    assert lfr.raw_image() == raw.payload and lfr.private_metadata() is None
    np.testing.assert_array_equal(lfr.raw_pixels(), img)
    assert sorted(lfr.refs()) == sorted([raw.name, meta.name]) and lfr.missing_refs() == []


def test_hostile_toc_nesting_raises_format_error() -> None:
    deep = LfrSection.build("LFM", b"[" * 200_000 + b"]" * 200_000)
    with pytest.raises(LfrFormatError, match="not JSON") as info:
        read_lfr(encode_lfr([deep]))
    assert info.value.offset == 16 + 96
    ref = "sha1-" + "a" * 40
    nested = '{"x": [' * 300 + json.dumps({"imageRef": ref}) + "]}" * 300  # 600 levels deep
    lfr = read_lfr(encode_lfr([LfrSection.build("LFM", nested.encode())]),
                   allow_missing_refs=True)
    assert lfr.missing_refs() == [ref]


def test_encode_lfr_rejects_bad_sections() -> None:
    with pytest.raises(ValueError, match="kind"):
        encode_lfr([LfrSection("XYZ", "sha1-" + "0" * 40, b"x")])
    with pytest.raises(ValueError, match="empty payload"):
        encode_lfr([LfrSection("LFC", "sha1-" + "0" * 40, b"")])
    with pytest.raises(ValueError, match="name"):
        encode_lfr([LfrSection("LFC", "md5-00", b"x")])


def test_flipped_payload_byte_names_section(small: tuple[np.ndarray, bytes, bytes]) -> None:
    data = small[2]
    for sec in read_lfr(data).sections:
        bad = bytearray(data)
        bad[sec.payload_offset + len(sec.payload) // 2] ^= 0x01
        with pytest.raises(LfrFormatError, match=f"SHA-1 mismatch in {sec.kind} section "
                                                 f"{sec.name}") as info:
            read_lfr(bytes(bad))
        assert info.value.offset == sec.offset
    # without verification a flipped raw-image byte goes unnoticed
    raw = read_lfr(data).sections[0]
    bad = bytearray(data)
    bad[raw.payload_offset] ^= 0x80
    assert read_lfr(bytes(bad), verify=False).raw_image() != raw.payload


def test_flipped_byte_in_real_demo(demo: bytes) -> None:
    sec = read_lfr(demo).sections[3]
    bad = bytearray(demo)
    bad[sec.payload_offset + 100] ^= 0xFF
    with pytest.raises(LfrFormatError, match=sec.name) as info:
        read_lfr(bytes(bad))
    assert info.value.offset == sec.offset


def test_bad_magic(small: tuple[np.ndarray, bytes, bytes]) -> None:
    data = small[2]
    with pytest.raises(LfrFormatError, match="bad file magic") as info:
        read_lfr(b"\x89PNG\r\n\x1a\n" + data[8:])
    assert info.value.offset == 0
    second = _structure(data)[1][0]
    bad = bytearray(data)
    bad[second + 3] = ord("X")
    with pytest.raises(LfrFormatError, match=r"bad section magic .* \(expected LFC/LFM\)") as info:
        read_lfr(bytes(bad))
    assert info.value.offset == second


def test_bad_name_and_padding(small: tuple[np.ndarray, bytes, bytes]) -> None:
    data = small[2]
    header, _, end = _structure(data)[0]
    bad = bytearray(data)
    bad[header + 16:header + 21] = b"md5--"
    with pytest.raises(LfrFormatError, match="bad section name") as info:
        read_lfr(bytes(bad))
    assert info.value.offset == header + 16
    if end % 16:
        bad = bytearray(data)
        bad[end] = 7
        with pytest.raises(LfrFormatError, match="non-zero padding") as info:
            read_lfr(bytes(bad))
        assert info.value.offset == end


@pytest.mark.parametrize("data", [b"", b"\x89", b"\x89LFP\r\n", FILE_MAGIC, FILE_MAGIC + b"\0\0",
                                  FILE_MAGIC + b"\0\0\0\0", FILE_MAGIC + b"\xff\xff\xff\xff"])
def test_empty_and_stub_inputs(data: bytes) -> None:
    with pytest.raises(LfrFormatError) as info:
        read_lfr(data)
    assert info.value.offset is not None


def test_random_bytes() -> None:
    for n in (1, 7, 16, 100, 5000):
        with pytest.raises(LfrFormatError) as info:
            read_lfr(RNG.integers(0, 256, n, dtype=np.uint8).tobytes())
        assert info.value.offset == 0
        with pytest.raises(LfrFormatError) as info:
            read_lfr(FILE_MAGIC + b"\0\0\0\0" + RNG.integers(0, 256, n, dtype=np.uint8).tobytes())
        assert info.value.offset is not None and info.value.offset >= 16


@pytest.mark.parametrize("verify", [True, False])
def test_single_byte_fuzz_raises_only_format_errors(small: tuple[np.ndarray, bytes, bytes],
                                                    verify: bool) -> None:
    """Any single-byte change is detected (verify) or at worst parses (no verify); never an
    IndexError / struct.error / UnicodeDecodeError."""
    data = small[2]
    rng = np.random.default_rng(99)
    for pos in rng.integers(0, len(data), 400):
        bad = bytearray(data)
        bad[pos] ^= int(rng.integers(1, 256))
        try:
            read_lfr(bytes(bad), verify=verify)
        except LfrFormatError as exc:
            assert exc.offset is None or 0 <= exc.offset <= len(data)
        else:
            assert not verify, f"change at byte {pos} went undetected"
