"""Writing Lytro LFR containers in the Illum's own layout (11 LFC sections, then the LFM table
of contents), so that independent readers such as imageio's ``lytro-lfr`` accept them.
Import ``write_lfr`` / ``encode_lfr`` from :mod:`rlff.lytro.container`."""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from rlff.lytro.container import (
    FILE_MAGIC,
    ILLUM_LFC_COUNT,
    MAGIC_BY_KIND,
    NAME_LEN,
    NAME_RE,
    LfrSection,
    pad_len,
)


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF marker, or None if ``data`` is not a parsable JPEG."""
    if data[:2] != b"\xff\xd8":
        return None
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:
            pos += 1
            continue
        (seg_len,) = struct.unpack_from(">H", data, pos + 2)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > len(data):
                return None
            height, width = struct.unpack_from(">HH", data, pos + 5)
            return width, height
        pos += 2 + seg_len
    return None


def _placeholder_thumbnail() -> bytes:
    """A small mid-grey JPEG written when the caller gives no thumbnail (imageio needs one)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((16, 16, 3), 128, dtype=np.uint8))
    if not ok:  # pragma: no cover - cv2 always encodes this
        raise RuntimeError("OpenCV could not encode the placeholder thumbnail")
    return buf.tobytes()


def _json_bytes(obj: Any, what: str) -> bytes:
    if not isinstance(obj, dict):
        raise TypeError(f"{what} must be a dict, got {type(obj).__name__}")
    try:
        return json.dumps(obj, indent="\t", ensure_ascii=True, allow_nan=False).encode("ascii")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} is not JSON-serialisable: {exc}") from None


def _encode_section(sec: LfrSection) -> bytes:
    name = sec.name.encode("ascii").ljust(NAME_LEN, b"\0")
    header = MAGIC_BY_KIND[sec.kind] + struct.pack(">i", len(sec.payload)) + name
    return header + sec.payload + b"\0" * pad_len(len(sec.payload))


def encode_lfr(sections: Sequence[LfrSection]) -> bytes:
    """Serialise ``sections`` in the given order after the LFP file header (any layout).

    Section names are written as given (``LfrSection.build`` names them by SHA-1). Raises
    ``ValueError`` for an unknown kind, an empty payload or a malformed name.
    """
    for i, sec in enumerate(sections):
        if sec.kind not in MAGIC_BY_KIND:
            raise ValueError(f"encode_lfr: section {i} has kind {sec.kind!r}, expected LFM/LFC")
        if not sec.payload:
            raise ValueError(f"encode_lfr: section {i} ({sec.name}) has an empty payload")
        if not NAME_RE.fullmatch(sec.name):
            raise ValueError(f"encode_lfr: section {i} name {sec.name!r} is not 'sha1-<40 hex>'")
    return b"".join([FILE_MAGIC, struct.pack(">i", 0), *(_encode_section(s) for s in sections)])


def write_lfr(raw_image: bytes, metadata: dict[str, Any],
              private_metadata: dict[str, Any] | None = None,
              thumbnails: Sequence[bytes] = (), extra_sections: Sequence[bytes] = ()) -> bytes:
    """Build an Illum-layout LFR: file header, 11 LFC sections, then the LFM TOC.

    LFC order: raw image, frame metadata JSON, private metadata JSON (``{}`` when None, because
    imageio requires ``privateMetadataRef``), thumbnails (a 16x16 grey JPEG placeholder when
    none are given, because imageio reads ``thumbnails[0]``), ``extra_sections`` (listed in the
    TOC under ``extras[*].dataRef``), then small JSON filler sections up to the 11 LFC sections
    imageio's reader expects. Thumbnails must be JPEG (their size goes into the TOC).

    Raises ``ValueError`` for an empty raw image or section, a non-JPEG thumbnail, metadata that
    is not JSON-serialisable, or more than 11 LFC sections in total.
    """
    if not raw_image:
        raise ValueError("write_lfr: raw_image is empty")
    thumbs = list(thumbnails) or [_placeholder_thumbnail()]
    extras = list(extra_sections)
    lfc = [LfrSection.build("LFC", bytes(raw_image)),
           LfrSection.build("LFC", _json_bytes(metadata, "metadata")),
           LfrSection.build("LFC", _json_bytes(private_metadata or {}, "private_metadata"))]
    thumb_entries = []
    for i, thumb in enumerate(thumbs):
        size = _jpeg_size(bytes(thumb))
        if size is None:
            raise ValueError(f"write_lfr: thumbnail {i} is not a JPEG image (no SOF marker)")
        sec = LfrSection.build("LFC", bytes(thumb))
        lfc.append(sec)
        thumb_entries.append({"imageRef": sec.name, "width": size[0], "height": size[1],
                              "representation": "jpeg"})
    extra_entries = []
    for i, extra in enumerate(extras):
        if not extra:
            raise ValueError(f"write_lfr: extra section {i} is empty")
        sec = LfrSection.build("LFC", bytes(extra))
        lfc.append(sec)
        extra_entries.append({"dataRef": sec.name})
    if len(lfc) > ILLUM_LFC_COUNT:
        raise ValueError(f"write_lfr: {len(lfc)} LFC sections exceed the {ILLUM_LFC_COUNT} of "
                         "the Illum layout (imageio's reader reads exactly 11); pass fewer "
                         "thumbnails or extra sections")
    filler = 0
    while len(lfc) < ILLUM_LFC_COUNT:
        lfc.append(LfrSection.build("LFC", _json_bytes({"rlffFiller": filler}, "filler")))
        filler += 1
    toc = {
        "schema": "http://schema.lytro.com/lfp/picture/2.1.4/picture_schema.json",
        "generators": ["rlff"],
        "frames": [{"frame": {"metadataRef": lfc[1].name, "imageRef": lfc[0].name,
                              "privateMetadataRef": lfc[2].name}}],
        "thumbnails": thumb_entries,
        "extras": extra_entries,
        "views": [],
        "annotations": [],
    }
    return encode_lfr([*lfc, LfrSection.build("LFM", _json_bytes(toc, "table of contents"))])
