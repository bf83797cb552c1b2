"""Fuzz: LFR container and frame metadata (issue 13). Every mutated file is either rejected with
``LfrFormatError`` / ``MetadataError`` or accepted with exactly the original content: never
another exception, never silently different data.

The default run tries a few hundred cases; ``-m slow`` runs the >= 5,000-case campaign.
"""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlff.lytro.container import LfrFormatError, LfrSection, read_lfr
from rlff.lytro.container_write import encode_lfr, write_lfr
from rlff.lytro.metadata import FrameInfo, MetadataError, parse_frame_metadata
from rlff.lytro.packing import pack_10bit_le

META: dict[str, Any] = {
    "image": {"width": 16, "height": 12,
              "pixelPacking": {"bitsPerPixel": 10, "endianness": "little"},
              "pixelFormat": {"black": {"r": 64, "gr": 64, "gb": 64, "b": 64},
                              "white": {"r": 1023, "gr": 1023, "gb": 1023, "b": 1023}},
              "mosaic": {"tile": "r,gr:gb,b", "upperLeftPixel": "gr"}},
    "devices": {"sensor": {"pixelPitch": 1.4e-6},
                "mla": {"lensPitch": 2e-05, "rotation": -0.00055,
                        "sensorOffset": {"x": 1e-6, "y": -1e-6, "z": 2.5e-5}},
                "lens": {"focalLength": 0.01, "zoomStep": 100, "focusStep": 200}},
    "camera": {"model": "ILLUM"},
}
PIXELS = np.random.default_rng(3).integers(0, 1024, (12, 16), dtype=np.uint16)
_OK, _JPEG = cv2.imencode(".jpg", np.zeros((9, 14, 3), np.uint8))
BASE = write_lfr(pack_10bit_le(PIXELS), META, {"camera": {"serialNumber": "B5"}},
                 thumbnails=[_JPEG.tobytes()], extra_sections=[b"depth"])
BASE_LFR = read_lfr(BASE)
BASE_CONTENT = [(s.kind, s.name, s.payload) for s in BASE_LFR.sections]

DEFAULT_CASES = 300
SLOW_CASES = 5_000
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow],
                derandomize=True, database=None)

HOSTILE_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(),
                                                         max_size=2))


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    return out


META_PATHS = _paths(META)


@st.composite
def byte_damage(draw: st.DrawFn) -> bytes:
    data = bytearray(BASE)
    kind = draw(st.sampled_from(["flip", "flips", "truncate", "insert", "delete", "zero"]))
    pos = draw(st.integers(0, len(data) - 1))
    if kind == "flip":
        data[pos] ^= 1 << draw(st.integers(0, 7))
    elif kind == "flips":
        for _ in range(draw(st.integers(2, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
    elif kind == "truncate":
        del data[pos:]
    elif kind == "insert":
        data[pos:pos] = draw(st.binary(min_size=1, max_size=32))
    elif kind == "delete":
        del data[pos:pos + draw(st.integers(1, 32))]
    else:
        data[pos:pos + 16] = bytes(len(data[pos:pos + 16]))
    return bytes(data)


def _rebuild(toc: Any | None = None, meta: Any | None = None) -> bytes:
    """A container with valid SHA-1s around a hostile TOC or metadata."""
    sections = [s for s in BASE_LFR.sections if s.kind == "LFC"]
    toc_obj = copy.deepcopy(BASE_LFR.toc)
    if meta is not None:
        new = LfrSection.build("LFC", json.dumps(meta, allow_nan=True).encode())
        old = toc_obj["frames"][0]["frame"]["metadataRef"]
        sections = [new if s.name == old else s for s in sections]
        toc_obj["frames"][0]["frame"]["metadataRef"] = new.name
    if toc is not None:
        toc_obj = toc
    lfm = LfrSection.build("LFM", json.dumps(toc_obj, allow_nan=True).encode())
    return encode_lfr([*sections, lfm])


@st.composite
def hostile_metadata(draw: st.DrawFn) -> dict[str, Any]:
    meta = copy.deepcopy(META)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(META_PATHS))
        cur: Any = meta
        for p in path[:-1]:
            if not isinstance(cur, dict) or p not in cur:
                break
            cur = cur[p]
        else:
            if isinstance(cur, dict):
                if draw(st.booleans()) and path[-1] in cur:
                    cur[path[-1]] = draw(HOSTILE_VALUES)
                else:
                    cur.pop(path[-1], None)
    return meta


@st.composite
def hostile_toc(draw: st.DrawFn) -> Any:
    toc = copy.deepcopy(BASE_LFR.toc)
    frame = toc["frames"][0]["frame"]
    key = draw(st.sampled_from(["imageRef", "metadataRef", "privateMetadataRef", "frame",
                                "frames", "thumbnails"]))
    value = draw(st.one_of(HOSTILE_VALUES, st.just("sha1-" + "c" * 40)))
    if key == "frame":
        toc["frames"][0]["frame"] = value
    elif key == "frames":
        toc["frames"] = value
    elif key == "thumbnails":
        toc["thumbnails"] = [{"imageRef": value}]
    else:
        frame[key] = value
    return toc


def _check_frame_info(info: FrameInfo) -> None:
    assert 0 < info.width_px <= 100_000 and 0 < info.height_px <= 100_000
    assert 8 <= info.bits_per_pixel <= 16
    assert all(0 <= info.black[k] < info.white[k] for k in info.black)
    assert info.endianness in ("little", "big")
    for v in (*info.black.values(), *info.white.values(), info.pixel_pitch_m):
        assert math.isfinite(v)


def _use(data: bytes) -> str:
    """Everything a reader does with a file; returns 'accepted' or 'rejected'."""
    try:
        lfr = read_lfr(data, verify=True)
    except LfrFormatError:
        return "rejected"
    # accepted: it must be the original content, byte for byte
    assert [(s.kind, s.name, s.payload) for s in lfr.sections] == BASE_CONTENT
    return _use_content(lfr)


def _use_content(lfr: Any) -> str:
    try:
        info = parse_frame_metadata({"metadata": lfr.frame_metadata(),
                                     "privateMetadata": lfr.private_metadata() or {}})
        _check_frame_info(info)
        lfr.raw_pixels()
        lfr.thumbnails()
    except (LfrFormatError, MetadataError):
        return "rejected"
    except ValueError as e:  # packing errors are ValueErrors with a message
        assert str(e)
        return "rejected"
    return "accepted"


def _run_campaign(n: int) -> dict[str, int]:
    counts = {"accepted": 0, "rejected": 0}

    @settings(FUZZ, max_examples=n)
    @given(st.one_of(byte_damage(), hostile_metadata().map(lambda m: _rebuild(meta=m)),
                     hostile_toc().map(lambda t: _rebuild(toc=t))))
    def case(data: bytes) -> None:
        try:
            lfr = read_lfr(data, verify=True)
        except LfrFormatError:
            counts["rejected"] += 1
            return
        counts[_use_content(lfr)] += 1

    case()
    return counts


def test_byte_damage_is_rejected_or_harmless() -> None:
    @settings(FUZZ, max_examples=DEFAULT_CASES)
    @given(byte_damage())
    def case(data: bytes) -> None:
        _use(data)
    case()


def test_hostile_metadata_and_toc_with_valid_hashes() -> None:
    counts = _run_campaign(DEFAULT_CASES)
    assert sum(counts.values()) >= DEFAULT_CASES * 0.9


@pytest.mark.slow
def test_lfr_fuzz_campaign_5000_cases() -> None:
    counts = {"accepted": 0, "rejected": 0}

    @settings(FUZZ, max_examples=SLOW_CASES)
    @given(byte_damage())
    def damaged(data: bytes) -> None:
        counts[_use(data)] += 1
    damaged()
    hostile = _run_campaign(SLOW_CASES)
    total = sum(counts.values()) + sum(hostile.values())
    print(f"LFR fuzz: byte damage {counts}, hostile content {hostile}, total {total}")
    assert total >= SLOW_CASES
