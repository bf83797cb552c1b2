"""Salvage a session file whose writer died (power cut, ``kill -9``, full disk).

Reads records in order until the first incomplete or damaged one and writes every complete
schema, channel, message, attachment and metadata record to a new, properly finished file.
The damaged file is left untouched.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from acquisition.recorder import StreamingWriter
from rlff.session_format import is_complete


class RecoverError(ValueError):
    """The file cannot be salvaged (not MCAP, or nothing readable)."""


@dataclass
class RecoveryReport:
    source: Path
    output: Path
    messages: int
    attachments: int
    metadata: int
    stopped_at: str
    was_complete: bool


def recover(path: str | Path, out: str | Path | None = None) -> RecoveryReport:
    """Write ``<stem>.recovered.mcap`` (or ``out``) from the readable part of ``path``.

    Raises RecoverError for a file that is not MCAP; FileExistsError if ``out`` exists.
    """
    src = Path(path)
    if not src.is_file():
        raise RecoverError(f"file not found: {src}")
    dst = Path(out) if out else src.with_name(src.stem + ".recovered.mcap")
    with src.open("rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise RecoverError(f"{src} is not an MCAP file (bad magic); nothing to recover")
    counts = {"messages": 0, "attachments": 0, "metadata": 0}
    stopped = "end of file"
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with src.open("rb") as fin, open(dst, "xb") as fout:
        writer = StreamingWriter(fout)
        writer.start(profile="", library="rlff-capture recover")
        try:
            for record in StreamReader(fin, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding,
                                                                   record.data)
                elif isinstance(record, Channel):
                    channel_ids[record.id] = writer.register_channel(
                        record.topic, record.message_encoding,
                        schema_ids.get(record.schema_id, 0), record.metadata)
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(channel_ids[record.channel_id], record.log_time,
                                       record.data, record.publish_time, record.sequence)
                    counts["messages"] += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment_streaming(record.log_time, record.create_time,
                                                    record.name, record.media_type, record.data)
                    counts["attachments"] += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    counts["metadata"] += 1
        except (McapError, EOFError, ValueError, KeyError, UnicodeDecodeError,
                struct.error) as e:  # a truncated record surfaces as any of these
            stopped = f"{type(e).__name__} at byte {fin.tell()}: {e}"
        writer.add_metadata("rlff.recovery", {"source": str(src), "stopped_at": stopped,
                                              **{k: str(v) for k, v in counts.items()}})
        writer.finish()
    return RecoveryReport(src, dst, counts["messages"], counts["attachments"],
                          counts["metadata"], stopped, is_complete(src))
