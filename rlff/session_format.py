"""The session MCAP layout: topics, schemas, attachment names, and a reader.

One MCAP per capture session, unchunked so every record is on disk as soon as it is written
(a crash loses at most the record being written; ``rlff-capture recover`` salvages the rest).

Topics (JSON messages with JSON Schemas, so Foxglove shows them without plugins):

=====================  =========================  =============================================
topic                  schema                      what
=====================  =========================  =============================================
``/arm/pose``          ``foxglove.PoseInFrame``    camera (TCP) pose in ``base``, whole stream
``/tf``                ``foxglove.FrameTransform`` ``base`` -> ``camera``, same samples
``/arm/state``         ``rlff.ArmState``           controller clock, modes, flange pose
``/capture``           ``rlff.CaptureEvent``       one per capture attempt (ok or failed)
``/camera/preview``    ``foxglove.CompressedImage`` preview of each good capture
``/session/event``     ``rlff.SessionEvent``       start, faults, retries, stop, resume, end
``/quality/status``    ``rlff.QualityStatus``      on-line check result per capture
``/quality/decision``  ``rlff.QualityDecision``    closed-loop action and its reason
=====================  =========================  =============================================

Attachments: each good capture's LFR bytes, bit-exact, named
``captures/pose_NNNN_attempt_M.LFR`` (media type ``application/x-lytro-lfr``); the camera's
calibration as ``calibration/caldata.tar``; the geometric camera calibration the session used
(``camera.calibration``, a ``calibration.json`` from ``rlff-capture calibrate``) as
``calibration/camera_calibration.json``. Metadata: ``rlff.session`` (config YAML, software
version, git revision, trajectory fingerprint) and ``rlff.camera``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rlff.geometry import Pose

LFR_MEDIA_TYPE = "application/x-lytro-lfr"
CALIBRATION_MEDIA_TYPE = "application/x-tar"
CALIBRATION_ATTACHMENT = "calibration/caldata.tar"
CAMERA_CALIBRATION_ATTACHMENT = "calibration/camera_calibration.json"
CAMERA_CALIBRATION_MEDIA_TYPE = "application/json"
SESSION_METADATA = "rlff.session"
CAMERA_METADATA = "rlff.camera"
BASE_FRAME = "base"
CAMERA_FRAME = "camera"

TOPIC_POSE = "/arm/pose"
TOPIC_TF = "/tf"
TOPIC_ARM_STATE = "/arm/state"
TOPIC_CAPTURE = "/capture"
TOPIC_PREVIEW = "/camera/preview"
TOPIC_EVENT = "/session/event"
TOPIC_QUALITY = "/quality/status"
TOPIC_DECISION = "/quality/decision"


def capture_attachment_name(pose_index: int, attempt: int) -> str:
    return f"captures/pose_{pose_index:04d}_attempt_{attempt}.LFR"


_CAPTURE_NAME = re.compile(r"^captures/pose_(\d+)_attempt_(\d+)\.LFR$")


def parse_capture_attachment_name(name: str) -> tuple[int, int] | None:
    """``(pose_index, attempt)`` of a capture attachment name, or None for other names."""
    m = _CAPTURE_NAME.match(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


# ---- JSON Schemas ---------------------------------------------------------------------------
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": _obj(timestamp=_TIME, frame_id={"type": "string"},
                                 pose=_obj(position=_VEC3, orientation=_QUAT)),
    "foxglove.FrameTransform": _obj(timestamp=_TIME, parent_frame_id={"type": "string"},
                                    child_frame_id={"type": "string"}, translation=_VEC3,
                                    rotation=_QUAT),
    "foxglove.CompressedImage": _obj(timestamp=_TIME, frame_id={"type": "string"},
                                     data={"type": "string", "contentEncoding": "base64"},
                                     format={"type": "string"}),
    "rlff.ArmState": _obj(controller_time_s={"type": "number"},
                          host_monotonic_ns={"type": "integer"}, moving={"type": "boolean"},
                          robot_mode={"type": "string"}, safety_mode={"type": "string"},
                          pose_ur={"type": "array", "items": {"type": "number"}},
                          flange_pose_ur={"type": "array", "items": {"type": "number"}}),
    "rlff.CaptureEvent": _obj(
        pose_index={"type": "integer"}, attempt={"type": "integer"},
        status={"type": "string", "enum": ["ok", "failed"]}, error={"type": "string"},
        role={"type": "string", "enum": ["planned", "recapture", "inserted"]},
        attachment={"type": "string"}, filename={"type": "string"},
        sha256={"type": "string"}, size_bytes={"type": "integer"},
        host_monotonic_ns={"type": "integer"}, host_wall_ns={"type": "integer"},
        controller_time_s={"type": "number"}, exposure_host_monotonic_ns={"type": "integer"},
        exposure_source={"type": "string"},
        commanded_pose={"type": "object"}, measured_pose={"type": "object"},
        flange_pose={"type": "object"}, exposure={"type": "object"}),
    "rlff.SessionEvent": _obj(kind={"type": "string"}, message={"type": "string"},
                              pose_index={"type": "integer"}, details={"type": "object"}),
    "rlff.QualityStatus": _obj(pose_index={"type": "integer"}, attempt={"type": "integer"},
                               registered={"type": "boolean"}, n_features={"type": "integer"},
                               refracted_fraction={"type": "number"},
                               reprojection_error_px={"type": "number"},
                               trajectory_error_mm={"type": "number"},
                               queue_length={"type": "integer"}, lag_s={"type": "number"},
                               passed={"type": "boolean"}, reason={"type": "string"}),
    "rlff.QualityDecision": _obj(pose_index={"type": "integer"}, action={"type": "string"},
                                 reason={"type": "string"}, details={"type": "object"}),
}

TOPIC_SCHEMAS = {
    TOPIC_POSE: "foxglove.PoseInFrame", TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_ARM_STATE: "rlff.ArmState", TOPIC_CAPTURE: "rlff.CaptureEvent",
    TOPIC_PREVIEW: "foxglove.CompressedImage", TOPIC_EVENT: "rlff.SessionEvent",
    TOPIC_QUALITY: "rlff.QualityStatus", TOPIC_DECISION: "rlff.QualityDecision",
}


def stamp(wall_ns: int) -> dict[str, int]:
    return {"sec": wall_ns // 1_000_000_000, "nsec": wall_ns % 1_000_000_000}


def pose_in_frame(pose: Pose, wall_ns: int) -> dict[str, Any]:
    t, q = pose.translation_m, pose.quaternion_xyzw()
    return {"timestamp": stamp(wall_ns), "frame_id": BASE_FRAME,
            "pose": {"position": dict(zip("xyz", map(float, t), strict=True)),
                     "orientation": dict(zip("xyzw", map(float, q), strict=True))}}


def frame_transform(pose: Pose, wall_ns: int) -> dict[str, Any]:
    t, q = pose.translation_m, pose.quaternion_xyzw()
    return {"timestamp": stamp(wall_ns), "parent_frame_id": BASE_FRAME,
            "child_frame_id": CAMERA_FRAME,
            "translation": dict(zip("xyz", map(float, t), strict=True)),
            "rotation": dict(zip("xyzw", map(float, q), strict=True))}


# ---- reading --------------------------------------------------------------------------------
class SessionFileError(ValueError):
    """A session MCAP cannot be read (not MCAP, incomplete, or not one of ours)."""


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

    @property
    def good_captures(self) -> list[CaptureRecord]:
        return [c for c in self.captures if c.ok]

    def attempts_used(self) -> dict[int, int]:
        """Highest attempt number per pose, from events and attachment names alike (a
        capture whose writer died between attachment and event still used its number)."""
        used: dict[int, int] = {}
        pairs = [(c.pose_index, c.attempt) for c in self.captures]
        pairs += [p for p in map(parse_capture_attachment_name, self.attachment_names) if p]
        for pose, attempt in pairs:
            used[pose] = max(used.get(pose, 0), attempt)
        return used

    def captured_pose_indices(self) -> set[int]:
        """Planned poses that have a good capture (closed-loop extras do not count)."""
        return {c.pose_index for c in self.good_captures if c.role == "planned"}

    @property
    def session(self) -> dict[str, str]:
        return self.metadata.get(SESSION_METADATA, {})

    def iter_attachments(self, prefix: str = "") -> Iterator[tuple[str, bytes]]:
        """Yield ``(name, data)`` of attachments whose name starts with ``prefix``, one at a
        time (so a long session is never all in memory); only those are read."""
        for name in self.attachment_names:
            if name.startswith(prefix):
                yield name, self.attachment(name)

    def attachment(self, name: str) -> bytes:
        """One attachment's bytes, read by seeking to it (not by scanning the file)."""
        from mcap.records import Attachment
        from mcap.stream_reader import StreamReader

        if name not in self.attachment_offsets:
            raise SessionFileError(f"{self.path}: no attachment named {name!r}")
        with self.path.open("rb") as f:
            f.seek(self.attachment_offsets[name])
            record = next(StreamReader(f, skip_magic=True).records)
        if not isinstance(record, Attachment) or record.name != name:
            raise SessionFileError(f"{self.path}: attachment index for {name!r} is wrong")
        return bytes(record.data)


def _reader(f: Any) -> Any:
    from mcap.reader import make_reader

    return make_reader(f)


def is_complete(path: str | Path) -> bool:
    """True when the file ends with the MCAP footer magic (the writer finished it)."""
    p = Path(path)
    with p.open("rb") as f:
        f.seek(0, 2)
        size = f.tell()
        if size < 16:
            return False
        f.seek(size - 8)
        return f.read(8) == b"\x89MCAP0\r\n"


def read_session(path: str | Path) -> SessionContents:
    """Read the messages and metadata of a finished session file.

    Raises SessionFileError naming the problem (missing file, not MCAP, incomplete: run
    ``rlff-capture recover`` first).
    """
    path = Path(path)
    if not path.is_file():
        raise SessionFileError(f"session file not found: {path}")
    with path.open("rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise SessionFileError(f"{path} is not an MCAP file (bad magic)")
    if not is_complete(path):
        raise SessionFileError(
            f"{path} is incomplete (its writer did not finish it); salvage it with "
            f"`rlff-capture recover {path}`")
    captures: list[CaptureRecord] = []
    events: list[dict[str, Any]] = []
    quality: list[dict[str, Any]] = []
    decisions: list[dict[str, Any]] = []
    n_pose = 0
    start = end = 0
    try:
        with path.open("rb") as f:
            reader = _reader(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                start = message.log_time if not start else min(start, message.log_time)
                end = max(end, message.log_time)
                topic = channel.topic
                if topic == TOPIC_POSE:
                    n_pose += 1
                    continue
                if topic not in (TOPIC_CAPTURE, TOPIC_EVENT, TOPIC_QUALITY, TOPIC_DECISION):
                    continue
                body = json.loads(message.data)
                if topic == TOPIC_CAPTURE:
                    captures.append(CaptureRecord(int(body["pose_index"]), int(body["attempt"]),
                                                  str(body["status"]), message.log_time, body))
                elif topic == TOPIC_EVENT:
                    events.append({**body, "log_time_ns": message.log_time})
                elif topic == TOPIC_QUALITY:
                    quality.append(body)
                else:
                    decisions.append(body)
            offsets = {i.name: i.offset for i in reader.get_summary().attachment_indexes}
    except SessionFileError:
        raise
    except Exception as e:  # the mcap reader raises many types on damaged files
        raise SessionFileError(f"{path}: cannot read MCAP: {e}") from e
    if SESSION_METADATA not in metadata:
        raise SessionFileError(f"{path} is an MCAP file but not an rlff capture session "
                               f"(no {SESSION_METADATA!r} metadata)")
    return SessionContents(path, metadata, captures, events, n_pose, quality, decisions,
                           list(offsets), start, end, offsets)
