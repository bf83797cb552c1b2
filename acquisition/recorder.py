"""Session recorder: one MCAP per session, in the layout of :mod:`rlff.session_format`.

Crash safety: the file is unchunked and every capture is followed by a flush and ``fsync``,
so after a capture returns its LFR bytes, event and pose are on disk; a writer killed at any
moment leaves a file that ``rlff-capture recover`` completes.

LFR attachments are streamed to disk without the three in-memory copies the ``mcap`` library's
``add_attachment`` makes (a full Illum LFR is ~52 MB), so peak memory stays near one LFR.
"""

from __future__ import annotations

import base64
import json
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import AttachmentIndex
from mcap.writer import CompressionType, IndexType, Writer

from drivers.base import ArmState, CapturedFile
from drivers.clock import Clock
from rlff import session_format as sf
from rlff.geometry import Pose
from rlff.lytro.container import sha256_hex

_ATTACHMENT_OPCODE = 0x09


class StreamingWriter(Writer):
    """mcap Writer plus an attachment path that streams the payload straight to the file."""

    def __init__(self, stream: BinaryIO) -> None:
        super().__init__(stream, use_chunking=False, compression=CompressionType.NONE,
                         index_types=IndexType.ATTACHMENT | IndexType.METADATA)
        self._out = stream

    def add_attachment_streaming(self, log_time_ns: int, create_time_ns: int, name: str,
                                 media_type: str, data: bytes | memoryview) -> None:
        view = memoryview(data)
        name_b, media_b = name.encode(), media_type.encode()
        body = struct.pack("<QQ", log_time_ns, create_time_ns)
        body += struct.pack("<I", len(name_b)) + name_b
        body += struct.pack("<I", len(media_b)) + media_b
        body += struct.pack("<Q", len(view))
        record_length = len(body) + len(view) + 4
        offset = self._out.tell()
        crc = zlib.crc32(view, zlib.crc32(body))
        self._out.write(struct.pack("<BQ", _ATTACHMENT_OPCODE, record_length))
        self._out.write(body)
        self._out.write(view)
        self._out.write(struct.pack("<I", crc))
        # The summary section is built from these private lists when finish() runs.
        self._Writer__attachment_indexes.append(AttachmentIndex(  # type: ignore[attr-defined]
            offset=offset, length=9 + record_length, log_time=log_time_ns,
            create_time=create_time_ns, data_size=len(view), name=name, media_type=media_type))
        self._Writer__statistics.attachment_count += 1  # type: ignore[attr-defined]


class SessionRecorder:
    """Writes one session file. Not thread-safe: the orchestrator's thread owns it.

    ``path`` must not exist (nothing is ever overwritten); raises FileExistsError.
    """

    def __init__(self, path: str | Path, clock: Clock, fsync: bool = True) -> None:
        self.path = Path(path)
        self.clock = clock
        self._fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        self._writer = StreamingWriter(self._file)
        self._writer.start(profile="", library="rlff-capture")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        for topic, schema_name in sf.TOPIC_SCHEMAS.items():
            schema_id = self._writer.register_schema(
                name=schema_name, encoding="jsonschema",
                data=json.dumps(sf.SCHEMAS[schema_name]).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id)
        self._closed = False
        self._hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sha256")

    # ---- low level -----------------------------------------------------------------------
    def _message(self, topic: str, body: dict[str, Any] | bytes, log_time_ns: int | None = None,
                 publish_time_ns: int | None = None) -> None:
        """Write one message; ``body`` is a JSON-able dict or already-encoded JSON bytes."""
        log = self.clock.wall_ns() if log_time_ns is None else log_time_ns
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self._writer.add_message(self._channels[topic], log, data,
                                 log if publish_time_ns is None else publish_time_ns, seq)

    def checkpoint(self) -> None:
        """Make everything written so far durable (flush + fsync)."""
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    # ---- session-level records -----------------------------------------------------------
    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int | None = None
               ) -> None:
        now = self.clock.wall_ns() if log_time_ns is None else log_time_ns
        self._writer.add_attachment_streaming(now, now, name, media_type, data)

    def record_event(self, kind: str, message: str = "", pose_index: int = -1,
                     details: dict[str, Any] | None = None) -> None:
        self._message(sf.TOPIC_EVENT, {"kind": kind, "message": message,
                                       "pose_index": pose_index, "details": details or {}})

    # ---- arm -----------------------------------------------------------------------------
    def record_arm_state(self, state: ArmState, tool_offset: Pose) -> None:
        """Log one arm sample on /arm/pose, /tf and /arm/state (log time = host wall clock)."""
        wall = state.host_wall_ns
        self._message(sf.TOPIC_POSE, sf.pose_in_frame(state.pose, wall), wall)
        self._message(sf.TOPIC_TF, sf.frame_transform(state.pose, wall), wall)
        flange = state.pose @ tool_offset.inverse()
        self._message(sf.TOPIC_ARM_STATE, {
            "controller_time_s": state.controller_time_s,
            "host_monotonic_ns": state.host_monotonic_ns, "moving": state.moving,
            "robot_mode": state.robot_mode, "safety_mode": state.safety_mode,
            "pose_ur": state.pose.to_ur(), "flange_pose_ur": flange.to_ur()}, wall)

    # ---- captures ------------------------------------------------------------------------
    def record_capture(self, pose_index: int, attempt: int, captured: CapturedFile,
                       state: ArmState, commanded: Pose, tool_offset: Pose,
                       exposure: dict[str, Any], exposure_host_monotonic_ns: int,
                       exposure_source: str, preview: tuple[str, bytes] | None = None,
                       role: str = "planned") -> str:
        """Store a good capture (attachment first, then its event) and make it durable.

        Returns the SHA-256 of the LFR bytes.
        """
        name = sf.capture_attachment_name(pose_index, attempt)
        # hashlib releases the GIL on large buffers: hash while the attachment is written.
        hashing = self._hasher.submit(sha256_hex, captured.data)
        self.attach(name, sf.LFR_MEDIA_TYPE, captured.data, captured.exposure_host_wall_ns)
        digest = hashing.result()
        self._message(sf.TOPIC_CAPTURE, {
            "pose_index": pose_index, "attempt": attempt, "status": "ok", "error": "",
            "role": role,
            "attachment": name, "filename": captured.filename, "camera_path":
            captured.camera_path, "sha256": digest, "size_bytes": len(captured.data),
            "host_monotonic_ns": state.host_monotonic_ns, "host_wall_ns": state.host_wall_ns,
            "controller_time_s": state.controller_time_s,
            "exposure_host_monotonic_ns": exposure_host_monotonic_ns,
            "exposure_source": exposure_source,
            "commanded_pose": commanded.to_dict(), "measured_pose": state.pose.to_dict(),
            "flange_pose": (state.pose @ tool_offset.inverse()).to_dict(),
            "exposure": exposure, "camera_info": captured.info}, captured.exposure_host_wall_ns)
        if preview is not None:
            fmt, data = preview
            self._message(sf.TOPIC_PREVIEW, {
                "timestamp": sf.stamp(captured.exposure_host_wall_ns), "frame_id":
                sf.CAMERA_FRAME, "format": fmt, "data": base64.b64encode(data).decode()},
                captured.exposure_host_wall_ns)
        self.checkpoint()
        return digest

    def record_failed_capture(self, pose_index: int, attempt: int, error: BaseException,
                              state: ArmState | None) -> None:
        body: dict[str, Any] = {"pose_index": pose_index, "attempt": attempt,
                                "status": "failed",
                                "error": f"{type(error).__name__}: {error}"}
        if state is not None:
            body.update(measured_pose=state.pose.to_dict(),
                        controller_time_s=state.controller_time_s,
                        host_monotonic_ns=state.host_monotonic_ns)
        self._message(sf.TOPIC_CAPTURE, body)
        self.checkpoint()

    def record_quality(self, status: dict[str, Any]) -> None:
        self._message(sf.TOPIC_QUALITY, status)

    def record_decision(self, pose_index: int, action: str, reason: str,
                        details: dict[str, Any] | None = None) -> None:
        self._message(sf.TOPIC_DECISION, {"pose_index": pose_index, "action": action,
                                          "reason": reason, "details": details or {}})

    # ---- copying an earlier session (resume) ---------------------------------------------
    def copy_records_from(self, path: str | Path) -> None:
        """Copy every message and attachment of an earlier session file into this one
        (metadata is not copied: the resumed session writes its own)."""
        from mcap.reader import make_reader

        with Path(path).open("rb") as f:
            reader = make_reader(f)
            for _schema, channel, msg in reader.iter_messages(log_time_order=False):
                if channel.topic in self._channels:
                    self._message(channel.topic, bytes(msg.data), msg.log_time,
                                  msg.publish_time)
            for a in reader.iter_attachments():
                self._writer.add_attachment_streaming(a.log_time, a.create_time, a.name,
                                                      a.media_type, a.data)
        self.checkpoint()

    # ---- end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Write the summary and footer; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._hasher.shutdown(wait=True)
        try:
            self._writer.finish()
            self.checkpoint()
        finally:
            self._file.close()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
