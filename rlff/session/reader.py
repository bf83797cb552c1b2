"""Read a session MCAP: messages and metadata in full, attachments on demand by index.

Reading goes through the ``mcap`` library's seeking reader with chunk-CRC validation; a
``/capture`` event or metadata record whose own digest does not match is listed in
:attr:`SessionContents.problems` (nothing damaged is returned as if it were intact).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import SeekingReader

import rlff.session.layout as L
from rlff.geometry import Pose
from rlff.session.records import Truncated, read_attachment


class SessionFileError(ValueError):
    """A session MCAP cannot be read (not MCAP, incomplete, damaged, or not one of ours)."""


@dataclass
class CaptureRecord:
    """One capture attempt as recorded on ``/capture``."""

    pose_index: int
    attempt: int
    status: str
    log_time_ns: int
    event: dict[str, Any]

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def role(self) -> str:
        return str(self.event.get("role", "planned"))

    @property
    def attachment(self) -> str:
        return str(self.event.get("attachment", ""))

    @property
    def measured_pose(self) -> Pose | None:
        d = self.event.get("measured_pose")
        return Pose.from_dict(d) if d else None

    @property
    def commanded_pose(self) -> Pose | None:
        d = self.event.get("commanded_pose")
        return Pose.from_dict(d) if d else None

    @property
    def digest_ok(self) -> bool | None:
        return L.digest_ok(self.event)


@dataclass
class TopicStats:
    """What one topic holds (for ``info``)."""

    topic: str
    schema: str
    messages: int = 0
    bytes: int = 0
    start_ns: int = 0
    end_ns: int = 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def rate_hz(self) -> float:
        return (self.messages - 1) / self.duration_s if self.messages > 1 and \
            self.duration_s > 0 else 0.0


@dataclass
class SessionContents:
    """Everything but the big payloads of a session file; attachments are loaded on demand."""

    path: Path
    metadata: dict[str, dict[str, str]]
    captures: list[CaptureRecord]
    events: list[dict[str, Any]]
    pose_samples: int
    quality: list[dict[str, Any]] = field(default_factory=list)
    decisions: list[dict[str, Any]] = field(default_factory=list)
    attachment_names: list[str] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    attachment_offsets: dict[str, int] = field(default_factory=dict)  # from the summary
    attachment_sizes: dict[str, int] = field(default_factory=dict)
    topics: dict[str, TopicStats] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)  # digests that do not match
    chunks: int = 0
    chunk_compression: str = ""  # "zstd", "lz4", "" (none), or several joined by "+"
    chunk_bytes_compressed: int = 0
    chunk_bytes_uncompressed: int = 0
    file_size_bytes: int = 0

    @property
    def good_captures(self) -> list[CaptureRecord]:
        return [c for c in self.captures if c.ok]

    def attempts_used(self) -> dict[int, int]:
        """Highest attempt number per pose, from events and attachment names alike (a
        capture whose writer died between attachment and event still used its number)."""
        used: dict[int, int] = {}
        pairs = [(c.pose_index, c.attempt) for c in self.captures]
        pairs += [p for p in map(L.parse_capture_attachment_name, self.attachment_names) if p]
        for pose, attempt in pairs:
            used[pose] = max(used.get(pose, 0), attempt)
        return used

    def captured_pose_indices(self) -> set[int]:
        """Planned poses that have a good capture (closed-loop extras do not count)."""
        return {c.pose_index for c in self.good_captures if c.role == "planned"}

    @property
    def session(self) -> dict[str, str]:
        return self.metadata.get(L.SESSION_METADATA, {})

    def recorded_sha256(self) -> dict[str, str]:
        """Attachment name -> SHA-256 recorded when it was written (capture events and
        ``rlff.digest:`` metadata)."""
        out = {c.attachment: str(c.event.get("sha256", "")) for c in self.good_captures}
        for name, values in self.metadata.items():
            if name.startswith(L.DIGEST_METADATA_PREFIX):
                out[name[len(L.DIGEST_METADATA_PREFIX):]] = values.get("sha256", "")
        return out

    def iter_attachments(self, prefix: str = "") -> Iterator[tuple[str, bytes]]:
        """Yield ``(name, data)`` of attachments whose name starts with ``prefix``, one at a
        time (so a long session is never all in memory); only those are read."""
        for name in self.attachment_names:
            if name.startswith(prefix):
                yield name, self.attachment(name)

    def attachment(self, name: str) -> bytes:
        """One attachment's bytes, read by seeking to it (not by scanning the file), after
        checking its CRC and the SHA-256 recorded when it was written (``/capture`` event or
        ``rlff.digest:`` metadata). Raises SessionFileError naming the damage."""
        if name not in self.attachment_offsets:
            raise SessionFileError(f"{self.path}: no attachment named {name!r}")
        try:
            with self.path.open("rb") as f:
                rec = read_attachment(f, self.attachment_offsets[name])
        except (Truncated, ValueError) as e:
            raise SessionFileError(f"{self.path}: attachment {name!r}: {e}") from e
        if rec.attachment is None or rec.attachment.name != name:
            raise SessionFileError(f"{self.path}: attachment index for {name!r} is wrong")
        recorded = self.recorded_sha256().get(name)
        if rec.crc_ok is False or (recorded and recorded != rec.sha256):
            what = "fails its CRC" if rec.crc_ok is False else \
                "does not match the SHA-256 recorded when it was written"
            raise SessionFileError(f"{self.path}: attachment {name!r} {what} (damaged); "
                                   f"`rlff-capture recover {self.path}` drops it")
        return bytes(rec.attachment.data)


def is_complete(path: str | Path) -> bool:
    """True when the file ends with the MCAP footer magic (the writer finished it)."""
    p = Path(path)
    with p.open("rb") as f:
        f.seek(0, 2)
        size = f.tell()
        if size < 16:
            return False
        f.seek(size - 8)
        return f.read(8) == L.MCAP_MAGIC


def _check_readable(path: Path) -> None:
    if not path.is_file():
        raise SessionFileError(f"session file not found: {path}")
    with path.open("rb") as f:
        if f.read(8) != L.MCAP_MAGIC:
            raise SessionFileError(f"{path} is not an MCAP file (bad magic)")
    if not is_complete(path):
        raise SessionFileError(
            f"{path} is incomplete (its writer did not finish it); salvage it with "
            f"`rlff-capture recover {path}`")


def _damaged(path: Path, e: Exception) -> SessionFileError:
    return SessionFileError(f"{path}: damaged or unreadable MCAP ({type(e).__name__}: {e}); "
                            f"`rlff-capture recover {path}` salvages the intact records")


def read_session(path: str | Path) -> SessionContents:
    """Read the messages and metadata of a finished session file, checking chunk CRCs.

    Raises SessionFileError naming the problem (missing file, not MCAP, incomplete or damaged:
    run ``rlff-capture recover`` first; not an rlff session).
    """
    path = Path(path)
    _check_readable(path)
    c = SessionContents(path, {}, [], [], 0)
    try:
        with path.open("rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise SessionFileError(f"{path} has no summary section")
            c.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                _take(c, channel.topic, _schema.name if _schema else "", message.log_time,
                      message.data)
            kinds = sorted({ci.compression for ci in summary.chunk_indexes})
            c.chunks, c.chunk_compression = len(summary.chunk_indexes), "+".join(kinds)
            c.chunk_bytes_compressed = sum(ci.compressed_size for ci in summary.chunk_indexes)
            c.chunk_bytes_uncompressed = sum(ci.uncompressed_size
                                             for ci in summary.chunk_indexes)
            c.file_size_bytes = f.seek(0, 2)
            for i in summary.attachment_indexes:
                c.attachment_offsets[i.name] = i.offset
                c.attachment_sizes[i.name] = i.data_size
    except SessionFileError:
        raise
    except Exception as e:  # the mcap reader raises many types on damaged files
        raise _damaged(path, e) from e
    c.attachment_names = list(c.attachment_offsets)
    if L.SESSION_METADATA not in c.metadata:
        raise SessionFileError(f"{path} is an MCAP file but not an rlff capture session "
                               f"(no {L.SESSION_METADATA!r} metadata)")
    for name, values in c.metadata.items():
        if L.digest_ok(values) is False:
            c.problems.append(f"metadata {name!r} fails its digest")
    for cap in c.captures:
        if cap.digest_ok is False:
            c.problems.append(f"/capture event of pose {cap.pose_index} attempt "
                              f"{cap.attempt} fails its digest")
    return c


def _take(c: SessionContents, topic: str, schema: str, log_time: int, data: bytes) -> None:
    st = c.topics.get(topic)
    if st is None:
        st = c.topics[topic] = TopicStats(topic, schema, start_ns=log_time)
    st.messages += 1
    st.bytes += len(data)
    st.start_ns, st.end_ns = min(st.start_ns, log_time), max(st.end_ns, log_time)
    c.start_ns = log_time if not c.start_ns else min(c.start_ns, log_time)
    c.end_ns = max(c.end_ns, log_time)
    if topic == L.TOPIC_POSE:
        c.pose_samples += 1
        return
    if topic not in (L.TOPIC_CAPTURE, L.TOPIC_EVENT, L.TOPIC_QUALITY, L.TOPIC_DECISION):
        return
    body = json.loads(data)
    if topic == L.TOPIC_CAPTURE:
        c.captures.append(CaptureRecord(int(body["pose_index"]), int(body["attempt"]),
                                        str(body["status"]), log_time, body))
    elif topic == L.TOPIC_EVENT:
        c.events.append({**body, "log_time_ns": log_time})
    elif topic == L.TOPIC_QUALITY:
        c.quality.append(body)
    else:
        c.decisions.append(body)


def read_capture(path: str | Path, pose_index: int, attempt: int | None = None
                 ) -> CaptureRecord | None:
    """One good capture's ``/capture`` event (latest attempt unless ``attempt``), found through
    the summary: the capture's attachment index gives its log time, and the chunk index the
    one chunk to decompress. Nothing else is read. None when the pose has no good capture.

    Raises SessionFileError for unreadable or damaged files.
    """
    path = Path(path)
    _check_readable(path)
    try:
        with path.open("rb") as f:
            return _read_capture(SeekingReader(f, validate_crcs=True), pose_index, attempt)
    except SessionFileError:
        raise
    except Exception as e:
        raise _damaged(path, e) from e


def _read_capture(reader: SeekingReader, pose_index: int, attempt: int | None
                  ) -> CaptureRecord | None:
    summary = reader.get_summary()
    if summary is None:
        return None
    found: list[tuple[int, int]] = []
    for i in summary.attachment_indexes:
        key = L.parse_capture_attachment_name(i.name)
        if key and key[0] == pose_index and (attempt is None or key[1] == attempt):
            found.append((key[1], i.log_time))
    for att, t_ns in sorted(found, reverse=True):
        for _s, _ch, msg in reader.iter_messages(topics=[L.TOPIC_CAPTURE], starting_at=t_ns,
                                                 ending_at=t_ns):
            body = json.loads(msg.data)
            if body.get("pose_index") == pose_index and body.get("attempt") == att:
                return CaptureRecord(pose_index, att, str(body["status"]), msg.log_time, body)
    return None


def open_reader(f: BinaryIO) -> SeekingReader:
    """The ``mcap`` seeking reader with chunk-CRC validation, for callers that need more."""
    return SeekingReader(f, validate_crcs=True)
