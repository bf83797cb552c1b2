"""Salvage a session file whose writer died (power cut, ``kill -9``, full disk) or that was
damaged on disk.

Two passes over the source, which is never modified:

1. chunks and metadata only (attachment bodies are skipped by seeking): collect the SHA-256
   recorded for every attachment (``/capture`` events, ``rlff.digest:`` metadata);
2. copy every intact record into a new, finished, indexed file: messages of chunks whose CRC
   holds, attachments whose CRC holds *and* whose SHA-256 matches the recorded one (an
   attachment with no recorded hash is kept only when its CRC holds), metadata verbatim.

Nothing damaged is ever re-signed: a chunk or attachment that fails its check is dropped and
named in the report (and in the ``rlff.recovery`` metadata), a ``/capture`` event that fails
its own digest is dropped (its pose is then captured again on resume), and a metadata record
that fails its digest is copied with its old digest, so it stays flagged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

import rlff.session.layout as L
from rlff.session.reader import SessionFileError, is_complete
from rlff.session.records import RawRecord, Truncated, iter_records
from rlff.session.writer import SessionWriter


class RecoverError(ValueError):
    """The file cannot be salvaged (missing, or not MCAP)."""


@dataclass
class RecoveryReport:
    source: Path
    output: Path
    messages: int
    attachments: int
    metadata: int
    stopped_at: str
    was_complete: bool
    dropped: list[str] = field(default_factory=list)


def recover(path: str | Path, out: str | Path | None = None, *, fsync: bool = True
            ) -> RecoveryReport:
    """Write ``<stem>.recovered.mcap`` (or ``out``) from the intact part of ``path``.

    Blocks for two reads of the source and one write. Raises RecoverError for a file that is
    missing or not MCAP; FileExistsError if the output exists.
    """
    src = Path(path)
    if not src.is_file():
        raise RecoverError(f"file not found: {src}")
    with src.open("rb") as f:
        if f.read(8) != L.MCAP_MAGIC:
            raise RecoverError(f"{src} is not an MCAP file (bad magic); nothing to recover")
    dst = Path(out) if out else src.with_name(src.stem + ".recovered.mcap")
    with SessionWriter(dst, fsync=fsync, library="rlff-capture recover") as writer:
        rep = copy_records(src, writer, metadata=True, strict=False)
        rep.output = dst
        writer.copy_metadata(L.RECOVERY_METADATA, L.with_digest({
            "source": str(src), "stopped_at": rep.stopped_at,
            "messages": str(rep.messages), "attachments": str(rep.attachments),
            "metadata": str(rep.metadata), "dropped": json.dumps(rep.dropped)}))
    return rep


def copy_records(src: Path, writer: SessionWriter, *, metadata: bool, strict: bool
                 ) -> RecoveryReport:
    """Copy the intact records of ``src`` into ``writer`` (see the module docstring).
    ``metadata``: copy every metadata record (else only the ``rlff.digest:`` ones, which
    belong to attachments). ``strict``: raise SessionFileError naming the first damaged or
    missing record instead of dropping it (resume must not silently lose anything)."""
    recorded, schemas, channels = _first_pass(src)
    rep = RecoveryReport(src, writer.path, 0, 0, 0, "end of file", is_complete(src))
    with src.open("rb") as fin:
        try:
            for rec in iter_records(fin):
                if rec.opcode == Opcode.METADATA and not metadata and rec.metadata is not None \
                        and not rec.metadata.name.startswith(L.DIGEST_METADATA_PREFIX):
                    continue
                _copy(rec, writer, recorded, schemas, channels, rep)
                if strict and rep.dropped:
                    raise SessionFileError(f"{src}: {rep.dropped[0]}; salvage it with "
                                           f"`rlff-capture recover {src}` first")
        except Truncated:
            rep.stopped_at = (f"the file ends inside a record (byte {fin.tell()}): its writer "
                              "stopped while writing it")
        except ValueError as e:
            if isinstance(e, SessionFileError):
                raise
            rep.stopped_at = f"unreadable from byte {fin.tell()}: {e}"
    if strict and rep.stopped_at != "end of file":
        raise SessionFileError(f"{src}: {rep.stopped_at}; run `rlff-capture recover {src}`")
    return rep


def _first_pass(src: Path) -> tuple[dict[str, str], dict[int, Schema], dict[int, Channel]]:
    """The SHA-256 recorded for each attachment, and every schema and channel definition
    found in intact chunks or the summary (a channel is defined once, in the chunk where it
    is first used: if that chunk is damaged, the summary's copy still names its topic)."""
    out: dict[str, str] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def take(r: object) -> None:
        if isinstance(r, Message):
            _note(r.data, out)
        elif isinstance(r, Schema):
            schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            channels.setdefault(r.id, r)

    with src.open("rb") as f:
        try:
            for rec in iter_records(f, skip_attachments=True):
                if rec.opcode == Opcode.CHUNK:
                    for r in rec.records or []:
                        take(r)
                elif rec.opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
                    take(_top_level(rec))
                elif rec.opcode == Opcode.METADATA and rec.metadata is not None and \
                        rec.crc_ok is not False and \
                        rec.metadata.name.startswith(L.DIGEST_METADATA_PREFIX):
                    out[rec.metadata.name[len(L.DIGEST_METADATA_PREFIX):]] = \
                        rec.metadata.metadata.get("sha256", "")
        except (Truncated, ValueError):
            pass
    return out, schemas, channels


def _top_level(rec: RawRecord) -> Schema | Channel | Message:
    stream = ReadDataStream(BytesIO(rec.body))
    if rec.opcode == Opcode.SCHEMA:
        return Schema.read(stream)
    if rec.opcode == Opcode.CHANNEL:
        return Channel.read(stream)
    return Message.read(stream, rec.length)


def _note(data: bytes, out: dict[str, str]) -> None:
    if b'"sha256"' not in data:
        return
    try:
        body = json.loads(data)
    except ValueError:
        return
    if isinstance(body, dict) and body.get("status") == "ok" and "attachment" in body and \
            L.digest_ok(body) is not False:
        out[str(body["attachment"])] = str(body.get("sha256", ""))


def _copy(rec: RawRecord, writer: SessionWriter, recorded: dict[str, str],
          schemas: dict[int, Schema], channels: dict[int, Channel], rep: RecoveryReport
          ) -> None:
    if rec.opcode == Opcode.CHUNK:
        if rec.records is None:
            rep.dropped.append(rec.problem)
            return
        for r in rec.records:
            _copy_inner(r, writer, schemas, channels, rep)
    elif rec.opcode == Opcode.MESSAGE:  # unchunked files (older sessions)
        _copy_inner(_top_level(rec), writer, schemas, channels, rep)
    elif rec.opcode == Opcode.ATTACHMENT:
        a = rec.attachment
        if a is None or rec.crc_ok is False:
            rep.dropped.append(rec.problem)
            return
        want = recorded.get(a.name)
        if want is not None and want != rec.sha256:
            rep.dropped.append(f"attachment {a.name!r} does not match its recorded SHA-256")
            return
        writer.attach(a.name, a.media_type, a.data, a.log_time, a.create_time, rec.sha256,
                      record_digest=False)
        rep.attachments += 1
    elif rec.opcode == Opcode.METADATA and rec.metadata is not None:
        writer.copy_metadata(rec.metadata.name, dict(rec.metadata.metadata))
        rep.metadata += 1
        if rec.problem:
            rep.dropped.append(f"kept, flagged: {rec.problem}")


def _copy_inner(r: object, writer: SessionWriter, schemas: dict[int, Schema],
                channels: dict[int, Channel], rep: RecoveryReport) -> None:
    if not isinstance(r, Message) or r.channel_id not in channels:
        return  # schemas and channels are known from the first pass
    ch = channels[r.channel_id]
    s = schemas.get(ch.schema_id)
    writer.channel_for(ch.topic, s.name if s else "", s.encoding if s else "",
                       s.data if s else b"", ch.message_encoding)
    if ch.topic == L.TOPIC_CAPTURE:
        try:
            ok = L.digest_ok(json.loads(r.data))
        except ValueError:
            ok = False
        if ok is False:
            rep.dropped.append("a /capture event that fails its digest")
            return
    writer.message(ch.topic, bytes(r.data), r.log_time, r.publish_time)
    rep.messages += 1
