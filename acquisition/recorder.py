"""Session recorder: turns driver values (arm states, captured files) into the records of
:mod:`rlff.session` and writes them with its :class:`~rlff.session.SessionWriter`.

Crash safety: after every capture (good or failed) the open chunk is closed and fsynced, so
once a capture returns, its LFR bytes, event and poses are on disk; a writer killed at any
moment leaves a file that ``rlff-capture recover`` completes, losing at most the capture in
flight.

Live view: listeners added to :attr:`SessionRecorder.listeners` see every message after it is
written (see :mod:`acquisition.live.server`); they must not block.
"""

from __future__ import annotations

import base64
import hashlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from drivers.base import ArmState, CapturedFile
from drivers.clock import Clock
from rlff import session as S
from rlff.geometry import Pose


def _sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class SessionRecorder:
    """Writes one session file. Not thread-safe: the orchestrator's thread owns it.

    ``path`` must not exist (nothing is ever overwritten); raises FileExistsError.
    """

    def __init__(self, path: str | Path, clock: Clock, fsync: bool = True) -> None:
        self.clock = clock
        self._writer = S.SessionWriter(path, fsync=fsync)
        self.path = self._writer.path
        self._closed = False
        self._hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sha256")

    @property
    def listeners(self) -> list[S.MessageListener]:
        """Called with ``(topic, log_time_ns, json_bytes)`` after each message is written."""
        return self._writer.listeners

    # ---- low level -----------------------------------------------------------------------
    def _message(self, topic: str, body: dict[str, Any] | bytes, log_time_ns: int | None = None,
                 publish_time_ns: int | None = None) -> None:
        log = self.clock.wall_ns() if log_time_ns is None else log_time_ns
        self._writer.message(topic, body, log, publish_time_ns)

    def checkpoint(self) -> None:
        """Close the open chunk and make everything written so far durable (flush + fsync)."""
        self._writer.checkpoint()

    # ---- session-level records -----------------------------------------------------------
    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, values)

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int | None = None
               ) -> str:
        """Store an attachment raw; returns its SHA-256 (recorded in the file with it,
        except for capture attachments, whose hash goes into their ``/capture`` event)."""
        now = self.clock.wall_ns() if log_time_ns is None else log_time_ns
        return self._writer.attach(name, media_type, data, now)

    def record_event(self, kind: str, message: str = "", pose_index: int = -1,
                     details: dict[str, Any] | None = None) -> None:
        self._message(S.TOPIC_EVENT, {"kind": kind, "message": message,
                                      "pose_index": pose_index, "details": details or {}})

    # ---- arm -----------------------------------------------------------------------------
    def record_arm_state(self, state: ArmState, tool_offset: Pose) -> None:
        """Log one arm sample on /arm/pose, /tf and /arm/state (log time = host wall clock)."""
        wall = state.host_wall_ns
        self._message(S.TOPIC_POSE, S.pose_in_frame(state.pose, wall), wall)
        self._message(S.TOPIC_TF, S.frame_transform(state.pose, wall), wall)
        flange = state.pose @ tool_offset.inverse()
        self._message(S.TOPIC_ARM_STATE, {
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
        name = S.capture_attachment_name(pose_index, attempt)
        t_ns = captured.exposure_host_wall_ns
        # hashlib releases the GIL on large buffers: hash while the attachment is written.
        hashing = self._hasher.submit(_sha256_hex, captured.data)
        self._writer.attach(name, S.LFR_MEDIA_TYPE, captured.data, t_ns)
        digest = hashing.result()
        self._message(S.TOPIC_CAPTURE, S.with_digest({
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
            "exposure": exposure, "camera_info": captured.info}), t_ns)
        if preview is not None:
            fmt, data = preview
            self._message(S.TOPIC_PREVIEW, {
                "timestamp": S.stamp(t_ns), "frame_id": S.CAMERA_FRAME, "format": fmt,
                "data": base64.b64encode(data).decode()}, t_ns)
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
        self._message(S.TOPIC_CAPTURE, S.with_digest(body))
        self.checkpoint()

    def record_quality(self, status: dict[str, Any]) -> None:
        self._message(S.TOPIC_QUALITY, status)

    def record_decision(self, pose_index: int, action: str, reason: str,
                        details: dict[str, Any] | None = None) -> None:
        self._message(S.TOPIC_DECISION, {"pose_index": pose_index, "action": action,
                                         "reason": reason, "details": details or {}})

    def record_sfm(self, points_xyz_m: Any, poses: list[Pose], base_from_sfm: Pose | None
                   ) -> None:
        """The on-line SfM result: sparse points and camera poses in frame ``sfm``, and the
        ``base`` -> ``sfm`` transform when the similarity to the arm is known."""
        now = self.clock.wall_ns()
        self._message(S.TOPIC_SFM_POINTS, S.point_cloud(points_xyz_m, now), now)
        self._message(S.TOPIC_SFM_POSES, S.poses_in_frame(poses, now, S.SFM_FRAME), now)
        if base_from_sfm is not None:
            self._message(S.TOPIC_SFM_TF, S.frame_transform(
                base_from_sfm, now, S.BASE_FRAME, S.SFM_FRAME), now)

    # ---- copying an earlier session (resume) ---------------------------------------------
    def copy_records_from(self, path: str | Path) -> None:
        """Copy every message and attachment of an earlier session file into this one,
        checking every CRC and recorded hash (metadata is not copied: the resumed session
        writes its own; attachment digests are). Raises SessionFileError on damage."""
        S.copy_records(Path(path), self._writer, metadata=False, strict=True)
        self.checkpoint()

    # ---- end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Write the summary and footer; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._hasher.shutdown(wait=True)
        self._writer.close()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
