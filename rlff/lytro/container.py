"""Lytro LFP / LFR container: read, verify and write.

Layout (checked against a real Illum ``.LFP`` and imageio's ``lytro-lfr`` reader):

* file header: 12-byte magic ``89 4C 46 50 0D 0A 1A 0A 00 00 00 01`` ("\\x89LFP..."), a 4-byte
  big-endian length (0 in every known file) and that many header bytes, padded to 16 bytes;
* then sections, each starting on a 16-byte boundary: 12-byte magic (``\\x89LFM...`` for the
  JSON table of contents, ``\\x89LFC...`` for content), a 4-byte big-endian payload length, an
  80-byte name field (``sha1-<40 hex>`` of the payload, NUL-padded), the payload, and zero
  padding up to the next multiple of 16 bytes (the last section's padding may be short). A
  zero-length section is just its 16-byte magic + length, without a name (like the file header,
  and as imageio and python-lfp-reader parse it); it is skipped.

Sections may come in any order: the Illum writes 11 LFC sections then the LFM, files written by
Lytro's desktop software put the LFM first. The table of contents (TOC) refers to sections by
name, e.g. ``frames[0].frame.imageRef``; it may also hold the frame metadata inline
(``frames[0].frame.metadata``), as the real demo file does. First-generation (F01) files keep
the frame under ``picture.frameArray[0].frame`` instead; both are understood. Processed F01
``-stk.lfp`` files refer to frame sections that live in the original raw file, so verification
accepts absent references only when asked to (``read_lfr(..., allow_missing_refs=True)``, see
``LfrFile.missing_refs``).

Every malformed input raises ``LfrFormatError`` (a ``ValueError``) with the byte offset of the
problem; nothing here raises ``IndexError``, ``struct.error`` or ``json`` errors.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

__all__ = [
    "FILE_MAGIC",
    "LFC_MAGIC",
    "LFM_MAGIC",
    "LfrFile",
    "LfrFormatError",
    "LfrSection",
    "read_lfr",
    "sha256_hex",
    "verify_lfr",
]

FILE_MAGIC = b"\x89LFP\r\n\x1a\n\x00\x00\x00\x01"
LFM_MAGIC = b"\x89LFM\r\n\x1a\n\x00\x00\x00\x00"
LFC_MAGIC = b"\x89LFC\r\n\x1a\n\x00\x00\x00\x00"
_KIND_BY_MAGIC = {LFM_MAGIC: "LFM", LFC_MAGIC: "LFC"}
MAGIC_BY_KIND = {v: k for k, v in _KIND_BY_MAGIC.items()}
MAGIC_LEN = 12
LENGTH_LEN = 4
NAME_LEN = 80
SECTION_HEADER_LEN = MAGIC_LEN + LENGTH_LEN + NAME_LEN  # 96
ALIGN = 16
#: LFC sections the Illum writes (and imageio's reader insists on) before the LFM.
ILLUM_LFC_COUNT = 11
NAME_RE = re.compile(r"sha1-[0-9a-f]{40}")


class LfrFormatError(ValueError):
    """The input is not a well-formed LFR/LFP container.

    ``reason`` is the bare problem; ``offset`` the byte offset in the file where it was found
    (``None`` when the problem is not tied to a position, e.g. a missing TOC entry).
    """

    def __init__(self, reason: str, offset: int | None = None) -> None:
        self.reason = reason
        self.offset = offset
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"LFR: {reason}{where}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.reason, self.offset))


@dataclass(frozen=True)
class LfrSection:
    """One section: ``kind`` "LFM" or "LFC", ``name`` "sha1-<40 hex>", raw ``payload``.

    ``offset`` is the byte offset of the section header in the file it was read from, -1 for a
    section that was built in memory.
    """

    kind: str
    name: str
    payload: bytes = field(repr=False)
    offset: int = -1

    @classmethod
    def build(cls, kind: str, payload: bytes) -> LfrSection:
        """Make a new section named by the SHA-1 of ``payload``."""
        return cls(kind, "sha1-" + hashlib.sha1(payload).hexdigest(), bytes(payload), -1)

    @property
    def payload_offset(self) -> int:
        """Byte offset of the payload in the file (-1 for in-memory sections)."""
        return self.offset + SECTION_HEADER_LEN if self.offset >= 0 else -1


def sha256_hex(data: bytes) -> str:
    """SHA-256 of ``data`` as 64 lowercase hex digits (for content addressing in recordings)."""
    return hashlib.sha256(data).hexdigest()


def _iter_refs(node: Any) -> Iterator[str]:
    """Yield every string value of a TOC key ending in "Ref" (section references).

    Iterative, so a deeply nested TOC cannot exhaust the Python stack.
    """
    stack = [node]
    while stack:
        item = stack.pop()
        children = item.items() if isinstance(item, dict) else enumerate(item)
        for key, value in children:
            if isinstance(key, str) and key.endswith("Ref") and isinstance(value, str):
                yield value
            elif isinstance(value, dict | list):
                stack.append(value)


@dataclass
class LfrFile:
    """A parsed container: its ``sections`` in file order (exactly one is the LFM TOC)."""

    sections: list[LfrSection]

    @cached_property
    def _by_name(self) -> dict[str, LfrSection]:
        index: dict[str, LfrSection] = {}
        for sec in self.sections:
            index.setdefault(sec.name, sec)
        return index

    @cached_property
    def toc_section(self) -> LfrSection:
        """The LFM section. Raises ``LfrFormatError`` if there is none or more than one."""
        lfm = [s for s in self.sections if s.kind == "LFM"]
        if len(lfm) != 1:
            raise LfrFormatError(
                f"expected exactly one LFM table-of-contents section, found {len(lfm)}"
                + (" (file truncated?)" if not lfm else ""))
        return lfm[0]

    @cached_property
    def toc(self) -> dict[str, Any]:
        """The table of contents (parsed JSON of the LFM section)."""
        return self._parse_json(self.toc_section)

    def names(self) -> list[str]:
        """Names of all sections in file order."""
        return [s.name for s in self.sections]

    def section(self, name: str) -> LfrSection:
        """The section called ``name``; raises ``LfrFormatError`` naming it if absent."""
        try:
            return self._by_name[name]
        except KeyError:
            raise LfrFormatError(
                f"no section named {name!r} in the file (truncated file, or a processed LFP "
                "whose TOC refers to sections of the original raw LFR)") from None

    def refs(self) -> list[str]:
        """Every section name the TOC refers to (values of keys ending in "Ref")."""
        return [r for r in _iter_refs(self.toc) if NAME_RE.fullmatch(r)]

    def missing_refs(self) -> list[str]:
        """TOC references with no section in this file.

        Empty for complete files (camera LFRs, the Illum demo LFP). Non-empty for a file cut on
        a section boundary, and legitimately for processed first-generation ``-stk.lfp`` /
        ``-dm.lfp`` files, whose frame refs point into the original raw file.
        """
        return [r for r in self.refs() if r not in self._by_name]

    @staticmethod
    def _parse_json(sec: LfrSection) -> dict[str, Any]:
        try:
            value = json.loads(sec.payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise LfrFormatError(
                f"section {sec.name} ({sec.kind}) is not JSON: {exc}",
                sec.payload_offset if sec.offset >= 0 else None) from None
        if not isinstance(value, dict):
            raise LfrFormatError(f"section {sec.name} holds JSON {type(value).__name__}, "
                                 "expected an object", sec.payload_offset)
        return value

    def json(self, name: str) -> dict[str, Any]:
        """Parse section ``name`` as a JSON object; ``LfrFormatError`` if absent or not JSON."""
        return self._parse_json(self.section(name))

    def _frame(self) -> dict[str, Any] | None:
        """``frames[0].frame`` (Illum TOC) or ``picture.frameArray[0].frame`` (F01 TOC)."""
        frames = self.toc.get("frames")
        if frames is None:
            picture = self.toc.get("picture")
            frames = picture.get("frameArray") if isinstance(picture, dict) else None
        if not isinstance(frames, list) or not frames or not isinstance(frames[0], dict):
            return None
        frame = frames[0].get("frame")
        return frame if isinstance(frame, dict) else None

    def _frame_json(self, key: str) -> dict[str, Any] | None:
        """``frames[0].frame.<key>Ref`` as JSON, else the inline ``<key>`` object, else None."""
        frame = self._frame()
        if frame is None:
            return None
        ref = frame.get(key + "Ref")
        if isinstance(ref, str):
            return self.json(ref)
        inline = frame.get(key)
        return inline if isinstance(inline, dict) else None

    def frame_metadata(self) -> dict[str, Any]:
        """Public frame metadata (image size, packing, sensor, MLA, lens...).

        Raises ``LfrFormatError`` if the TOC has neither ``frames[0].frame.metadataRef`` nor an
        inline ``metadata`` object.
        """
        meta = self._frame_json("metadata")
        if meta is None:
            raise LfrFormatError("file has no frame metadata (TOC has no "
                                 "frames[0].frame.metadataRef or .metadata)")
        return meta

    def private_metadata(self) -> dict[str, Any] | None:
        """Private metadata (camera and sensor serial numbers) or None if the file has none."""
        return self._frame_json("privateMetadata")

    def raw_image(self) -> bytes:
        """Packed raw sensor bytes of ``frames[0]``; ``LfrFormatError`` if the file has none."""
        frame = self._frame()
        ref = frame.get("imageRef") if frame is not None else None
        if not isinstance(ref, str):
            raise LfrFormatError("file has no raw image (TOC has no frames[0].frame.imageRef); "
                                 "it may be a processed LFP holding only previews")
        return self.section(ref).payload

    def raw_pixels(self) -> np.ndarray:
        """Decode ``raw_image()`` to a uint16 (height, width) array using the frame metadata.

        Reads width/height and the packing from ``image`` (Illum schema: ``image.pixelPacking``,
        older schema: ``image.rawDetails.pixelPacking``). Raises ``LfrFormatError`` when the
        metadata lacks them, ``packing.UnsupportedPacking`` / ``ValueError`` from decoding.
        """
        from rlff.lytro.packing import unpack

        image = self.frame_metadata().get("image")
        try:
            packing = image.get("pixelPacking") or image["rawDetails"]["pixelPacking"]
            width, height = int(image["width"]), int(image["height"])
            bits, endian = int(packing["bitsPerPixel"]), str(packing["endianness"])
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise LfrFormatError(f"frame metadata lacks image size or pixel packing ({exc!r})"
                                 ) from None
        return unpack(self.raw_image(), width, height, bits, endian)

    def thumbnails(self) -> list[bytes]:
        """Payloads (JPEG bytes) of every ``thumbnails[*].imageRef`` in TOC order."""
        thumbs = self.toc.get("thumbnails")
        if not isinstance(thumbs, list):
            return []
        return [self.section(t["imageRef"]).payload for t in thumbs
                if isinstance(t, dict) and isinstance(t.get("imageRef"), str)]


def pad_len(n: int) -> int:
    return -n % ALIGN


def _load(source: bytes | bytearray | memoryview | str | os.PathLike[str]) -> bytes:
    if isinstance(source, bytes | bytearray | memoryview):
        return bytes(source)
    if isinstance(source, str | os.PathLike):
        with open(source, "rb") as fh:
            return fh.read()
    raise TypeError(f"read_lfr needs bytes or a path, got {type(source).__name__}")


def _read_u32(data: bytes, pos: int, what: str) -> int:
    if pos + LENGTH_LEN > len(data):
        raise LfrFormatError(f"file truncated inside the {what} length field", pos)
    (value,) = struct.unpack_from(">i", data, pos)
    if value < 0:
        raise LfrFormatError(f"negative {what} length {value}", pos)
    return value


def _parse_section(data: bytes, pos: int) -> tuple[LfrSection | None, int]:
    """Parse the section whose header starts at ``pos``; return it and the next offset.

    A zero-length section is only its 16-byte magic + length (no name) and yields None.
    """
    magic = data[pos:pos + MAGIC_LEN]
    kind = _KIND_BY_MAGIC.get(magic)
    if kind is None:
        if len(magic) < MAGIC_LEN and (LFM_MAGIC.startswith(magic) or LFC_MAGIC.startswith(magic)):
            raise LfrFormatError("file truncated inside a section magic", pos)
        raise LfrFormatError(f"bad section magic {magic.hex(' ')} (expected LFC/LFM)", pos)
    size = _read_u32(data, pos + MAGIC_LEN, f"{kind} section")
    name_pos = pos + MAGIC_LEN + LENGTH_LEN
    if size == 0:  # header-only section without a name field, as imageio/lfp-reader read it
        return None, name_pos
    raw_name = data[name_pos:name_pos + NAME_LEN]
    if len(raw_name) < NAME_LEN:
        raise LfrFormatError(f"file truncated inside the name field of an {kind} section",
                             name_pos)
    text = raw_name.rstrip(b"\0")
    name = text.decode("ascii", errors="replace")
    if b"\0" in text or not NAME_RE.fullmatch(name):
        raise LfrFormatError(f"bad section name {text[:60]!r} (expected NUL-padded "
                             "'sha1-<40 lowercase hex>')", name_pos)
    start = pos + SECTION_HEADER_LEN
    end = start + size
    if end > len(data):
        raise LfrFormatError(f"file truncated inside the payload of {kind} section {name} "
                             f"(needs {size} bytes, {len(data) - start} present)", start)
    pad = data[end:end + pad_len(end)]
    if pad.strip(b"\0"):
        raise LfrFormatError(f"non-zero padding after {kind} section {name}", end)
    return LfrSection(kind, name, data[start:end], pos), end + len(pad)


def read_lfr(source: bytes | bytearray | memoryview | str | os.PathLike[str],
             verify: bool = True, *, allow_missing_refs: bool = False) -> LfrFile:
    """Parse an LFR/LFP container from bytes or a file path.

    With ``verify`` every section's SHA-1 is checked against its name, and every section the
    TOC refers to (``imageRef``, ``metadataRef``, ``privateMetadataRef``, thumbnails...) must
    be in the file: a file cut on a section boundary, or whose TOC was altered, fails.
    ``allow_missing_refs=True`` accepts absent references (processed first-generation
    ``-stk.lfp`` files refer to sections of the original raw file; ``LfrFile.missing_refs()``
    lists them). Always checks that there is exactly one LFM section and that it is a JSON
    object. Raises ``LfrFormatError`` for any malformed input, ``OSError`` if a path cannot
    be read. Blocks while reading the file (a full Illum LFR is ~53 MB).
    """
    data = _load(source)
    if len(data) < MAGIC_LEN or data[:MAGIC_LEN] != FILE_MAGIC:
        if not data:
            raise LfrFormatError("empty input, not an LFR/LFP file", 0)
        if FILE_MAGIC.startswith(data[:MAGIC_LEN]):
            raise LfrFormatError("file truncated inside the LFP file magic", len(data))
        raise LfrFormatError(f"bad file magic {data[:MAGIC_LEN].hex(' ')} "
                             "(expected 89 4c 46 50 0d 0a 1a 0a 00 00 00 01, '\\x89LFP')", 0)
    header_len = _read_u32(data, MAGIC_LEN, "file header")
    pos = MAGIC_LEN + LENGTH_LEN + header_len
    if pos > len(data):
        raise LfrFormatError(f"file truncated inside the {header_len}-byte file header",
                             MAGIC_LEN + LENGTH_LEN)
    pos += pad_len(pos)
    sections: list[LfrSection] = []
    while pos < len(data):
        sec, pos = _parse_section(data, pos)
        if sec is None:
            continue
        if verify:
            digest = hashlib.sha1(sec.payload).hexdigest()
            if sec.name != "sha1-" + digest:
                raise LfrFormatError(f"SHA-1 mismatch in {sec.kind} section {sec.name}: payload "
                                     f"hashes to sha1-{digest} (file corrupted)", sec.offset)
        sections.append(sec)
    lfm = [s for s in sections if s.kind == "LFM"]
    if not lfm:
        raise LfrFormatError("no LFM table-of-contents section before the end of the file "
                             "(file truncated?)", len(data))
    if len(lfm) > 1:
        raise LfrFormatError("more than one LFM table-of-contents section", lfm[1].offset)
    lfr = LfrFile(sections)
    _ = lfr.toc  # raises if the LFM payload is not a JSON object
    if verify and not allow_missing_refs:
        missing = lfr.missing_refs()
        if missing:
            raise LfrFormatError(f"the table of contents refers to {len(missing)} absent "
                                 f"section(s), first {missing[0]} (file truncated or altered)")
    return lfr


def verify_lfr(source: bytes | bytearray | memoryview | str | os.PathLike[str]) -> list[str]:
    """Check the structure, every SHA-1 and that every TOC reference is present; return the
    verified section names in file order.

    Raises ``LfrFormatError`` naming the first bad or absent section.
    """
    return read_lfr(source, verify=True).names()


# The writer lives in its own module; re-exported here so ``rlff.lytro.container`` is the one API.
