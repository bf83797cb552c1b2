"""A sequential pass over an MCAP file's records that checks every CRC the format carries.

The ``mcap`` library's readers check chunk CRCs and the data-section CRC, but not attachment
CRCs (``Attachment.read`` skips them) and not the summary CRC. This pass reads the record
framing itself (opcode, length, body, as the MCAP specification lays it out) and checks:

- each chunk's CRC of its uncompressed records (and that it decompresses at all);
- each attachment's CRC of its record body;
- the data-section CRC in ``DataEnd`` (over every byte before it);
- the summary CRC in the ``Footer``.

A CRC field of 0 means "not computed" in MCAP and is reported as unchecked, not as damage.
Used by ``info`` (:mod:`rlff.session.integrity`) and ``recover`` (:mod:`rlff.session.recover`).
"""

from __future__ import annotations

import hashlib
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Chunk, Footer, McapRecord, Metadata
from mcap.stream_reader import breakup_chunk

import rlff.session.layout as L

MAX_RECORD_BYTES = 4 * 2**30
_READ_BLOCK = 8 * 1024 * 1024


class Truncated(Exception):
    """The file ends inside a record (its writer died while writing it)."""


@dataclass
class RawRecord:
    """One top-level record. ``crc_ok``: True/False for records with a CRC, None without one
    (or CRC 0). ``problem`` names what is wrong (empty when intact)."""

    offset: int
    opcode: int
    length: int
    body: bytes
    crc_ok: bool | None = None
    problem: str = ""
    sha256: str = ""  # attachments only: SHA-256 of the payload
    records: list[McapRecord] | None = None  # chunks only: what the chunk holds, if intact
    attachment: Attachment | None = None
    metadata: Metadata | None = None
    footer: Footer | None = None

    @property
    def size_bytes(self) -> int:
        return 9 + self.length


def _read_exact(f: BinaryIO, n: int, crc: list[int]) -> bytes:
    chunks = []
    left = n
    while left > 0:
        block = f.read(min(left, _READ_BLOCK))
        if not block:
            raise Truncated(f"file ends {left} bytes before the end of a record")
        crc[0] = zlib.crc32(block, crc[0])
        chunks.append(block)
        left -= len(block)
    return b"".join(chunks) if len(chunks) != 1 else chunks[0]


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _check_attachment(rec: RawRecord) -> None:
    body = rec.body
    stored = struct.unpack_from("<I", body, len(body) - 4)[0]
    try:
        att = Attachment.read(_stream(body))
    except Exception as e:  # noqa: BLE001 - any parse failure is damage
        rec.crc_ok, rec.problem = False, f"attachment record unreadable ({e})"
        return
    rec.attachment = att
    rec.sha256 = hashlib.sha256(att.data).hexdigest()
    if stored == 0:
        rec.crc_ok = None
        return
    rec.crc_ok = zlib.crc32(memoryview(body)[:-4]) == stored
    if not rec.crc_ok:
        rec.problem = f"attachment {att.name!r} fails its CRC"


def _check_chunk(rec: RawRecord) -> None:
    try:
        chunk = Chunk.read(_stream(rec.body))
        rec.records = breakup_chunk(chunk, validate_crc=True)
        rec.crc_ok = True if chunk.uncompressed_crc != 0 else None
    except Exception as e:  # noqa: BLE001 - CRC mismatch, bad zstd frame, bad framing
        rec.records, rec.crc_ok = None, False
        rec.problem = f"chunk at byte {rec.offset} is damaged ({type(e).__name__}: {e})"


def _check_metadata(rec: RawRecord) -> None:
    try:
        rec.metadata = Metadata.read(_stream(rec.body))
    except Exception as e:  # noqa: BLE001
        rec.problem = f"metadata record at byte {rec.offset} unreadable ({e})"
        return
    ok = L.digest_ok(dict(rec.metadata.metadata))
    rec.crc_ok = ok
    if ok is False:
        rec.problem = f"metadata {rec.metadata.name!r} fails its digest"


def iter_records(f: BinaryIO, *, check: bool = True, skip_attachments: bool = False
                 ) -> Iterator[RawRecord]:
    """Yield every top-level record after the magic, checked (``check``). Stops after the
    footer. ``skip_attachments``: seek past attachment bodies (their ``body`` is empty and
    the data-section CRC is not checked). Raises Truncated when the file ends inside a
    record, ValueError on a bad magic or an impossible record length (framing damaged)."""
    crc = [0]
    magic = _read_exact(f, 8, crc)
    if magic != L.MCAP_MAGIC:
        raise ValueError("not an MCAP file (bad magic)")
    offset = 8
    data_crc_before = 0
    while True:
        data_crc_before = crc[0]
        head = _read_exact(f, 9, crc)
        opcode, length = struct.unpack("<BQ", head)
        if length > MAX_RECORD_BYTES:
            raise ValueError(f"record at byte {offset} claims {length} bytes: framing damaged")
        if skip_attachments and opcode == Opcode.ATTACHMENT:
            f.seek(length, 1)
            if f.tell() > os.fstat(f.fileno()).st_size:
                raise Truncated("file ends inside an attachment")
            offset += 9 + length
            continue
        body = _read_exact(f, length, crc)
        rec = RawRecord(offset, opcode, length, body)
        if check:
            if opcode == Opcode.ATTACHMENT:
                _check_attachment(rec)
            elif opcode == Opcode.CHUNK:
                _check_chunk(rec)
            elif opcode == Opcode.METADATA:
                _check_metadata(rec)
            elif opcode == Opcode.DATA_END:
                stored = struct.unpack_from("<I", body)[0] if length >= 4 else 0
                rec.crc_ok = None if stored == 0 else stored == data_crc_before
                if rec.crc_ok is False:
                    rec.problem = "data-section CRC does not match the data"
        if opcode == Opcode.FOOTER:
            try:
                rec.footer = Footer.read(_stream(body))
            except Exception as e:  # noqa: BLE001
                rec.problem = f"footer unreadable ({e})"
            yield rec
            return
        yield rec
        offset += rec.size_bytes


def summary_crc_ok(f: BinaryIO, footer_offset: int, footer: Footer) -> bool | None:
    """Check the footer's summary CRC (None when the writer left it 0)."""
    if footer.summary_crc == 0:
        return None
    start = footer.summary_start or footer_offset
    f.seek(start)
    data = f.read(footer_offset + 1 + 8 + 8 + 8 - start)  # summary + footer up to its crc
    return zlib.crc32(data) == footer.summary_crc


def read_attachment(f: BinaryIO, offset: int) -> RawRecord:
    """The attachment record at ``offset`` (from the summary's index), its CRC checked
    (``crc_ok``, ``problem``) and its payload hashed (``sha256``). Raises Truncated, or
    ValueError when there is no attachment record at ``offset``."""
    f.seek(offset)
    head = f.read(9)
    if len(head) < 9:
        raise Truncated(f"file ends before the attachment at byte {offset}")
    opcode, length = struct.unpack("<BQ", head)
    if opcode != Opcode.ATTACHMENT or length > MAX_RECORD_BYTES:
        raise ValueError(f"no attachment record at byte {offset} (index or file damaged)")
    body = f.read(length)
    if len(body) < length:
        raise Truncated(f"file ends inside the attachment at byte {offset}")
    rec = RawRecord(offset, opcode, length, body)
    _check_attachment(rec)
    return rec
