"""File hardening (issue 13 items 4 and 14): an LFR whose TOC points at an absent section fails
verification; hostile frame metadata raises MetadataError; ``decode`` exits 4 with one line."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from acquisition.cli import main
from rlff.lytro.container import LfrFormatError, LfrSection, read_lfr, verify_lfr
from rlff.lytro.container_write import encode_lfr
from rlff.lytro.metadata import MetadataError, parse_frame_metadata
from tests.test_fuzz_lfr import META

GOOD_META: dict[str, Any] = META  # the fuzz suite's minimal valid frame metadata


def _lfr(toc_frame: dict[str, Any], sections: list[LfrSection]) -> bytes:
    lfm = LfrSection.build("LFM", json.dumps({"frames": [{"frame": toc_frame}]}).encode())
    return encode_lfr([*sections, lfm])


# ---- item 4 --------------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["imageRef", "metadataRef", "privateMetadataRef"])
def test_reference_to_an_absent_section_fails_verification(key: str) -> None:
    raw = LfrSection.build("LFC", b"\0" * 240)
    meta = LfrSection.build("LFC", json.dumps(GOOD_META).encode())
    priv = LfrSection.build("LFC", b"{}")
    refs = {"imageRef": raw, "metadataRef": meta, "privateMetadataRef": priv}
    frame = {k: s.name for k, s in refs.items()}
    present = [s for k, s in refs.items() if k != key]
    data = _lfr(frame, present)
    with pytest.raises(LfrFormatError, match="absent|no section"):
        read_lfr(data, verify=True)
    with pytest.raises(LfrFormatError, match="absent|no section"):
        verify_lfr(data)
    # the complete file verifies; an explicit opt-out still parses the cut one
    assert verify_lfr(_lfr(frame, list(refs.values())))
    assert read_lfr(data, verify=True, allow_missing_refs=True).missing_refs() == \
        [refs[key].name]


def test_illum_driver_check_rejects_a_missing_image() -> None:
    from drivers.errors import CorruptCapture
    from drivers.illum.camera import IllumCamera

    meta = LfrSection.build("LFC", json.dumps(GOOD_META).encode())
    data = _lfr({"imageRef": "sha1-" + "b" * 40, "metadataRef": meta.name}, [meta])
    with pytest.raises(CorruptCapture):
        IllumCamera._verify("/x/IMG_0001.LFR", data)


# ---- item 14 -------------------------------------------------------------------------------
def _mutate(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    meta = copy.deepcopy(GOOD_META)
    cur = meta
    for p in path[:-1]:
        cur = cur[p]
    cur[path[-1]] = value
    return meta


HOSTILE = [
    (("image",), 5), (("image",), None), (("image",), [1, 2]), (("image", "width"), None),
    (("image", "width"), "wide"), (("image", "width"), -16), (("image", "width"), 10**12),
    (("image", "width"), 1.5), (("image", "width"), True), (("image", "height"), float("nan")),
    (("image", "pixelPacking"), "10bit"), (("image", "pixelPacking", "bitsPerPixel"), 99),
    (("image", "pixelPacking", "endianness"), "middle"),
    (("image", "pixelFormat", "black"), [64]), (("image", "pixelFormat", "white", "r"), None),
    (("image", "pixelFormat", "white", "r"), float("inf")),
    (("image", "mosaic"), 7), (("image", "mosaic", "upperLeftPixel"), "purple"),
    (("devices",), "none"), (("devices", "sensor", "pixelPitch"), -1.0),
    (("devices", "sensor", "pixelPitch"), float("nan")), (("devices", "mla"), [1]),
    (("devices", "mla", "sensorOffset"), {"x": "a"}), (("devices", "mla", "lensPitch"), None),
    (("devices", "lens"), 3), (("devices", "lens", "zoomStep"), 1e30),
    (("camera",), 3), (("camera", "model"), {"a": 1}),
]


def test_good_metadata_parses() -> None:
    info = parse_frame_metadata(GOOD_META)
    assert (info.width_px, info.height_px, info.bits_per_pixel) == (16, 12, 10)


@pytest.mark.parametrize(("path", "value"), HOSTILE)
def test_hostile_metadata_raises_metadata_error(path: tuple[str, ...], value: Any) -> None:
    with pytest.raises(MetadataError):
        parse_frame_metadata(_mutate(path, value))


@pytest.mark.parametrize("obj", [[], 5, "[1,2]", "{\"frames\": 3}", "{\"frames\": [5]}",
                                 "{\"picture\": {\"frameArray\": [null]}}", b"\xff\xfe",
                                 "{\"master\": 1}", "{" * 100_000])
def test_hostile_metadata_documents(obj: Any) -> None:
    with pytest.raises(MetadataError):
        parse_frame_metadata(obj)


def test_decode_exits_4_on_hostile_metadata(tmp_path: Path, capsys: pytest.CaptureFixture
                                            ) -> None:
    raw = LfrSection.build("LFC", b"\0" * 240)
    meta = LfrSection.build("LFC", json.dumps(_mutate(("image", "width"), None)).encode())
    lfr = tmp_path / "IMG_0001.LFR"
    lfr.write_bytes(_lfr({"imageRef": raw.name, "metadataRef": meta.name}, [raw, meta]))
    from sim.world.lenslet import LensletCamera, LensletSettings

    cal = tmp_path / "cal.tar"
    cal.write_bytes(LensletCamera(LensletSettings(width_px=256, height_px=192))
                    .calibration_archive([(0, 0)]))
    code = main(["decode", str(lfr), "--calibration", str(cal), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 4, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
