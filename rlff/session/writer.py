"""Write a session MCAP through ``foxglove-sdk``'s public MCAP writer (``foxglove.open_mcap``).

Messages go into zstd chunks (message + chunk indexes, statistics, summary); attachments are
raw records outside the chunks, indexed in the summary. Every CRC the format has is written:
chunk CRCs, attachment CRCs, the summary CRC and the data-section CRC.

Why this writer and not the ``mcap`` library's: its attachments are written from Rust without
the Python-side copies the ``mcap`` writer makes (four copies of a 52 MB LFR), which keeps
LFR recording at the speed of a plain ``write`` + ``fsync`` (``benchmarks/bench_capture.py``).
Each writer has its own ``foxglove.Context``, so nothing else logged in the process (the live
view, other sessions) reaches the file.

Crash safety: :meth:`SessionWriter.checkpoint` closes the open chunk (``Writer.flush``) and
fsyncs; the recorder calls it after every capture, so ``kill -9`` loses at most what was
written since (the capture in flight).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from foxglove import Channel, Context, Schema, open_mcap
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

import rlff.session.layout as L

# (topic, log_time_ns, JSON bytes): called after each message is written to the file.
MessageListener = Callable[[str, int, bytes], None]

CHUNK_SIZE_BYTES = 4 * 1024 * 1024
_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


class SessionWriter:
    """One session file. Not thread-safe: one thread owns it.

    ``path`` must not exist (nothing is ever overwritten): raises FileExistsError. Methods
    block on disk I/O; :meth:`checkpoint` blocks until the data is on disk (fsync).
    """

    def __init__(self, path: str | Path, *, fsync: bool = True, compression: str = "zstd",
                 chunk_size_bytes: int = CHUNK_SIZE_BYTES,
                 library: str = "rlff-capture") -> None:
        self.path = Path(path)
        self._fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; a session file is never overwritten")
        self._ctx = Context()
        options = MCAPWriteOptions(
            compression=_COMPRESSION[compression], profile="", chunk_size=chunk_size_bytes,
            use_chunks=True, emit_statistics=True, emit_summary_offsets=True,
            emit_message_indexes=True, emit_chunk_indexes=True, repeat_channels=True,
            repeat_schemas=True, calculate_chunk_crcs=True, calculate_data_section_crc=True,
            calculate_summary_section_crc=True, calculate_attachment_crcs=True,
            compression_threads=0)
        self._writer = open_mcap(self.path, allow_overwrite=False, context=self._ctx,
                                 writer_options=options)
        self._fd = os.open(self.path, os.O_RDONLY)  # for fsync: the writer has no fileno
        self.library = library
        self._channels: dict[str, Channel] = {}
        self.listeners: list[MessageListener] = []
        for topic, schema_name in L.TOPIC_SCHEMAS.items():
            self.channel_for(topic, schema_name, "jsonschema",
                             json.dumps(L.SCHEMAS[schema_name]).encode(), "json")
        self._closed = False

    @property
    def topics(self) -> list[str]:
        return list(self._channels)

    def message(self, topic: str, body: dict[str, Any] | bytes, log_time_ns: int,
                publish_time_ns: int | None = None) -> bytes:
        """Write one message (a JSON-able dict or JSON bytes); returns the bytes written.
        Listeners are called afterwards; one that raises is removed (the file comes first).
        ``publish_time_ns`` is accepted for copies; the writer records the log time."""
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self._channels[topic].log(data, log_time=log_time_ns)
        for listener in list(self.listeners):
            try:
                listener(topic, log_time_ns, data)
            except Exception:  # noqa: BLE001 - a broken live view must never cost the file
                self.listeners.remove(listener)
        return data

    def channel_for(self, topic: str, schema_name: str, schema_encoding: str,
                    schema_data: bytes, message_encoding: str) -> None:
        """Register a topic that is not in the layout (copying a foreign file)."""
        if topic in self._channels:
            return
        schema = Schema(name=schema_name, encoding=schema_encoding, data=schema_data) \
            if schema_name else None
        self._channels[topic] = Channel(topic, schema=schema, message_encoding=message_encoding,
                                        context=self._ctx)

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int,
               create_time_ns: int | None = None, sha256: str | None = None,
               record_digest: bool = True) -> str:
        """Write an attachment raw (bit-exact). Attachments that are not
        captures get a ``rlff.digest:<name>`` metadata record (captures carry theirs in the
        ``/capture`` event) unless ``record_digest`` is False (a copy whose digest record is
        copied too). ``sha256``: a hash already computed by the caller. Returns the SHA-256 when
        it was given or computed, else "" (captures: the caller hashes them in parallel)."""
        self._writer.attach(log_time=log_time_ns, create_time=log_time_ns
                            if create_time_ns is None else create_time_ns, name=name,
                            media_type=media_type, data=data)
        if record_digest and L.parse_capture_attachment_name(name) is None:
            sha256 = sha256 or hashlib.sha256(data).hexdigest()
            self.add_metadata(L.digest_metadata_name(name),
                              {"sha256": sha256, "size_bytes": str(len(data))})
        return sha256 or ""

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record (values as strings) with its own ``digest_sha256``."""
        body = {k: str(v) for k, v in values.items() if k != L.DIGEST_KEY}
        self._writer.write_metadata(name, L.with_digest(body))

    def copy_metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record exactly as read elsewhere: its digest is kept, never renewed
        (a damaged record stays recognisably damaged)."""
        self._writer.write_metadata(name, dict(values))

    def checkpoint(self) -> None:
        """Close the open chunk and make everything written so far durable (flush + fsync)."""
        self._writer.flush()
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        """Write the summary and footer and close the file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
            if self._fsync:
                os.fsync(self._fd)
        finally:
            for channel in self._channels.values():
                channel.close()
            os.close(self._fd)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
