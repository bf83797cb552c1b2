"""Check a session file end to end: every CRC the MCAP format carries, and our own digests.

:func:`check_file` reads the file once, sequentially, and verifies chunk CRCs, attachment
CRCs, the data-section CRC, the summary CRC, metadata digests, and each attachment's SHA-256
against the one recorded when it was written (``/capture`` events for LFRs, ``rlff.digest:``
metadata for the calibration). Blocks for one read of the file (about 2.5 GB for a lab
session); peak memory is about one attachment.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Message

import rlff.session.layout as L
from rlff.session.reader import SessionFileError, is_complete
from rlff.session.records import Truncated, iter_records, summary_crc_ok

AttachmentHook = Callable[[str, bytes], None]


@dataclass
class AttachmentCheck:
    name: str
    size_bytes: int
    crc_ok: bool | None
    sha256: str
    recorded_sha256: str | None = None

    @property
    def ok(self) -> bool:
        """CRC holds and the SHA-256 matches the recorded one (or none was recorded)."""
        return self.crc_ok is not False and self.recorded_sha256 in (None, self.sha256)


@dataclass
class FileCheck:
    path: Path
    complete: bool
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # not damage (e.g. an orphan LFR)
    chunks: int = 0
    chunks_bad: int = 0
    attachments: dict[str, AttachmentCheck] = field(default_factory=dict)
    metadata_checked: int = 0
    data_crc_ok: bool | None = None
    summary_crc_ok: bool | None = None

    @property
    def ok(self) -> bool:
        return self.complete and not self.problems


def check_file(path: str | Path, on_attachment: AttachmentHook | None = None) -> FileCheck:
    """Verify ``path`` completely; ``on_attachment(name, data)`` sees each intact attachment
    (so callers check contents without a second read). Problems are listed, not raised;
    raises SessionFileError only for a missing file or one that is not MCAP at all."""
    path = Path(path)
    if not path.is_file():
        raise SessionFileError(f"session file not found: {path}")
    fc = FileCheck(path, is_complete(path))
    recorded: dict[str, str] = {}  # attachment -> sha256 (events/metadata may follow it)
    with path.open("rb") as f:
        try:
            for rec in iter_records(f):
                if rec.problem:
                    fc.problems.append(rec.problem)
                if rec.opcode == Opcode.CHUNK:
                    fc.chunks += 1
                    fc.chunks_bad += rec.records is None
                    for r in rec.records or []:
                        if isinstance(r, Message):
                            _note_capture(r, recorded)
                elif rec.opcode == Opcode.ATTACHMENT and rec.attachment is not None:
                    a = rec.attachment
                    fc.attachments[a.name] = AttachmentCheck(a.name, len(a.data), rec.crc_ok,
                                                             rec.sha256)
                    if on_attachment is not None and rec.crc_ok is not False:
                        on_attachment(a.name, bytes(a.data))
                elif rec.opcode == Opcode.MESSAGE:  # unchunked files (older sessions)
                    r = Message.read(_body_stream(rec.body), rec.length)
                    _note_capture(r, recorded)
                elif rec.opcode == Opcode.METADATA and rec.metadata is not None:
                    fc.metadata_checked += 1
                    name = rec.metadata.name
                    if name.startswith(L.DIGEST_METADATA_PREFIX) and rec.crc_ok is not False:
                        recorded[name[len(L.DIGEST_METADATA_PREFIX):]] = \
                            rec.metadata.metadata.get("sha256", "")
                elif rec.opcode == Opcode.DATA_END:
                    fc.data_crc_ok = rec.crc_ok
                elif rec.opcode == Opcode.FOOTER and rec.footer is not None:
                    fc.summary_crc_ok = summary_crc_ok(f, rec.offset, rec.footer)
                    if fc.summary_crc_ok is False:
                        fc.problems.append("summary section fails its CRC")
        except Truncated as e:
            fc.problems.append(f"file is incomplete: {e}; run `rlff-capture recover`")
        except ValueError as e:
            fc.problems.append(str(e))
    if not fc.complete and not any("incomplete" in p for p in fc.problems):
        fc.problems.append("file is incomplete (no footer); run `rlff-capture recover`")
    for name, a in fc.attachments.items():
        a.recorded_sha256 = recorded.get(name)
        if a.crc_ok is False:
            continue  # already listed
        if a.recorded_sha256 is None:
            fc.warnings.append(f"attachment {name!r} has no recorded SHA-256 (only its CRC "
                               "was checked; e.g. its capture event was lost in a crash)")
        elif a.recorded_sha256 != a.sha256:
            fc.problems.append(f"attachment {name!r} does not match its recorded SHA-256")
    return fc


def _body_stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _note_capture(m: Message, recorded: dict[str, str]) -> None:
    """Remember the SHA-256 a ``/capture`` event recorded (channel ids are ours: the writer
    registers ``/capture`` with every file, so the topic is recognised by content)."""
    if b'"attachment"' not in m.data or b'"sha256"' not in m.data:
        return
    try:
        body = json.loads(m.data)
    except ValueError:
        return
    if isinstance(body, dict) and body.get("status") == "ok" and "attachment" in body \
            and L.digest_ok(body) is not False:
        recorded[str(body["attachment"])] = str(body.get("sha256", ""))
