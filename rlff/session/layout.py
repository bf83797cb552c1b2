"""The session MCAP layout: topics, schemas, attachment and metadata names, message bodies.

One MCAP per capture session. Messages go into zstd-compressed chunks with message indexes,
chunk indexes, statistics and a summary (Foxglove opens it without scanning); the writer
closes and fsyncs the open chunk after every capture, so a crash loses at most the capture in
flight (``rlff-capture recover`` salvages the rest). LFR attachments are stored raw and
bit-exact outside the chunks, and indexed in the summary.

Topics (JSON messages with JSON Schemas, so Foxglove shows them without plugins):

=====================  ==========================  ============================================
topic                  schema                      what
=====================  ==========================  ============================================
``/arm/pose``          ``foxglove.PoseInFrame``    camera (TCP) pose in ``base``, whole stream
``/tf``                ``foxglove.FrameTransform`` ``base`` -> ``camera``, same samples
``/arm/state``         ``rlff.ArmState``           controller clock, modes, flange pose
``/capture``           ``rlff.CaptureEvent``       one per capture attempt (ok or failed)
``/camera/preview``    ``foxglove.CompressedImage`` preview of each good capture
``/session/event``     ``rlff.SessionEvent``       start, faults, retries, stop, resume, end
``/quality/status``    ``rlff.QualityStatus``      on-line check result per capture (plottable)
``/quality/decision``  ``rlff.QualityDecision``    closed-loop action and its reason
``/sfm/poses``         ``foxglove.PosesInFrame``   on-line SfM camera poses, frame ``sfm``
``/sfm/points``        ``foxglove.PointCloud``     on-line SfM sparse points, frame ``sfm``
``/tf_sfm``            ``foxglove.FrameTransform`` ``base`` -> ``sfm`` (the similarity's R, t)
=====================  ==========================  ============================================

Attachments: each good capture's LFR bytes, named ``captures/pose_NNNN_attempt_M.LFR``
(media type ``application/x-lytro-lfr``; its SHA-256 is in the ``/capture`` event); the
camera's calibration as ``calibration/caldata.tar``. Every attachment that is not a capture
gets a ``rlff.digest:<name>`` metadata record with its SHA-256 and size, written with it.

Metadata: ``rlff.session`` (config YAML, software version, git revision, trajectory
fingerprint) and ``rlff.camera``. Every metadata record and every ``/capture`` event carries a
``digest_sha256`` of its own content (:func:`dict_digest`), so a flipped byte in a record the
MCAP format does not checksum is still found.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from rlff.geometry import Pose

__all__ = [
    "BASE_FRAME",
    "CALIBRATION_ATTACHMENT",
    "CAMERA_CALIBRATION_ATTACHMENT",
    "CAMERA_CALIBRATION_MEDIA_TYPE",
    "CALIBRATION_MEDIA_TYPE",
    "CAMERA_FRAME",
    "CAMERA_METADATA",
    "DIGEST_KEY",
    "DIGEST_METADATA_PREFIX",
    "LFR_MEDIA_TYPE",
    "MCAP_MAGIC",
    "RECOVERY_METADATA",
    "SCHEMAS",
    "SESSION_METADATA",
    "SFM_FRAME",
    "TOPIC_ARM_STATE",
    "TOPIC_CAPTURE",
    "TOPIC_DECISION",
    "TOPIC_EVENT",
    "TOPIC_POSE",
    "TOPIC_PREVIEW",
    "TOPIC_QUALITY",
    "TOPIC_SCHEMAS",
    "TOPIC_SFM_POINTS",
    "TOPIC_SFM_POSES",
    "TOPIC_SFM_TF",
    "TOPIC_TF",
    "capture_attachment_name",
    "dict_digest",
    "digest_metadata_name",
    "digest_ok",
    "frame_transform",
    "parse_capture_attachment_name",
    "point_cloud",
    "pose_dict",
    "pose_in_frame",
    "poses_in_frame",
    "stamp",
    "with_digest",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
LFR_MEDIA_TYPE = "application/x-lytro-lfr"
CALIBRATION_MEDIA_TYPE = "application/x-tar"
CALIBRATION_ATTACHMENT = "calibration/caldata.tar"
#: the geometric calibration the session used (``camera.calibration``), byte-exact
CAMERA_CALIBRATION_ATTACHMENT = "calibration/camera_calibration.json"
CAMERA_CALIBRATION_MEDIA_TYPE = "application/json"
SESSION_METADATA = "rlff.session"
CAMERA_METADATA = "rlff.camera"
RECOVERY_METADATA = "rlff.recovery"
DIGEST_METADATA_PREFIX = "rlff.digest:"
DIGEST_KEY = "digest_sha256"
BASE_FRAME = "base"
CAMERA_FRAME = "camera"
SFM_FRAME = "sfm"

TOPIC_POSE = "/arm/pose"
TOPIC_TF = "/tf"
TOPIC_ARM_STATE = "/arm/state"
TOPIC_CAPTURE = "/capture"
TOPIC_PREVIEW = "/camera/preview"
TOPIC_EVENT = "/session/event"
TOPIC_QUALITY = "/quality/status"
TOPIC_DECISION = "/quality/decision"
TOPIC_SFM_POSES = "/sfm/poses"
TOPIC_SFM_POINTS = "/sfm/points"
TOPIC_SFM_TF = "/tf_sfm"


def capture_attachment_name(pose_index: int, attempt: int) -> str:
    return f"captures/pose_{pose_index:04d}_attempt_{attempt}.LFR"


_CAPTURE_NAME = re.compile(r"captures/pose_(\d+)_attempt_(\d+)\.LFR")


def parse_capture_attachment_name(name: str) -> tuple[int, int] | None:
    """``(pose_index, attempt)`` of a capture attachment name, or None for other names."""
    m = _CAPTURE_NAME.fullmatch(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def digest_metadata_name(attachment: str) -> str:
    return DIGEST_METADATA_PREFIX + attachment


# ---- digests --------------------------------------------------------------------------------
def dict_digest(body: dict[str, Any]) -> str:
    """SHA-256 of a JSON-able dict's canonical JSON, the ``digest_sha256`` key left out."""
    canon = json.dumps({k: v for k, v in body.items() if k != DIGEST_KEY}, sort_keys=True,
                       separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(canon.encode()).hexdigest()


def with_digest(body: dict[str, Any]) -> dict[str, Any]:
    return {**body, DIGEST_KEY: dict_digest(body)}


def digest_ok(body: dict[str, Any]) -> bool | None:
    """True/False when ``body`` carries a digest that matches / does not; None without one
    (files written before digests existed)."""
    recorded = body.get(DIGEST_KEY)
    if recorded is None:
        return None
    return recorded == dict_digest(body)


# ---- JSON Schemas ---------------------------------------------------------------------------
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


_POSE = _obj(position=_VEC3, orientation=_QUAT)
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": _obj(timestamp=_TIME, frame_id=_STR, pose=_POSE),
    "foxglove.PosesInFrame": _obj(timestamp=_TIME, frame_id=_STR,
                                  poses={"type": "array", "items": _POSE}),
    "foxglove.FrameTransform": _obj(timestamp=_TIME, parent_frame_id=_STR,
                                    child_frame_id=_STR, translation=_VEC3, rotation=_QUAT),
    "foxglove.CompressedImage": _obj(timestamp=_TIME, frame_id=_STR,
                                     data={"type": "string", "contentEncoding": "base64"},
                                     format=_STR),
    "foxglove.PointCloud": _obj(
        timestamp=_TIME, frame_id=_STR, pose=_POSE, point_stride=_INT,
        fields={"type": "array", "items": _obj(name=_STR, offset=_INT, type=_INT)},
        data={"type": "string", "contentEncoding": "base64"}),
    "rlff.ArmState": _obj(controller_time_s=_NUM, host_monotonic_ns=_INT,
                          moving={"type": "boolean"}, robot_mode=_STR, safety_mode=_STR,
                          pose_ur={"type": "array", "items": _NUM},
                          flange_pose_ur={"type": "array", "items": _NUM}),
    "rlff.CaptureEvent": _obj(
        pose_index=_INT, attempt=_INT,
        status={"type": "string", "enum": ["ok", "failed"]}, error=_STR,
        role={"type": "string", "enum": ["planned", "recapture", "inserted"]},
        attachment=_STR, filename=_STR, sha256=_STR, size_bytes=_INT,
        host_monotonic_ns=_INT, host_wall_ns=_INT, controller_time_s=_NUM,
        exposure_host_monotonic_ns=_INT, exposure_source=_STR,
        commanded_pose={"type": "object"}, measured_pose={"type": "object"},
        flange_pose={"type": "object"}, exposure={"type": "object"}, digest_sha256=_STR),
    "rlff.SessionEvent": _obj(kind=_STR, message=_STR, pose_index=_INT,
                              details={"type": "object"}),
    "rlff.QualityStatus": _obj(pose_index=_INT, attempt=_INT, registered={"type": "boolean"},
                               n_features=_INT, refracted_fraction=_NUM,
                               reprojection_error_px=_NUM, trajectory_error_mm=_NUM,
                               queue_length=_INT, lag_s=_NUM, passed={"type": "boolean"},
                               reason=_STR, register_s=_NUM, matched_captures=_INT),
    "rlff.QualityDecision": _obj(pose_index=_INT, action=_STR, reason=_STR,
                                 details={"type": "object"}),
}

TOPIC_SCHEMAS = {
    TOPIC_POSE: "foxglove.PoseInFrame", TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_ARM_STATE: "rlff.ArmState", TOPIC_CAPTURE: "rlff.CaptureEvent",
    TOPIC_PREVIEW: "foxglove.CompressedImage", TOPIC_EVENT: "rlff.SessionEvent",
    TOPIC_QUALITY: "rlff.QualityStatus", TOPIC_DECISION: "rlff.QualityDecision",
    TOPIC_SFM_POSES: "foxglove.PosesInFrame", TOPIC_SFM_POINTS: "foxglove.PointCloud",
    TOPIC_SFM_TF: "foxglove.FrameTransform",
}


# ---- message bodies -------------------------------------------------------------------------
def stamp(wall_ns: int) -> dict[str, int]:
    return {"sec": wall_ns // 1_000_000_000, "nsec": wall_ns % 1_000_000_000}


def pose_dict(pose: Pose) -> dict[str, dict[str, float]]:
    t, q = pose.translation_m, pose.quaternion_xyzw()
    return {"position": dict(zip("xyz", map(float, t), strict=True)),
            "orientation": dict(zip("xyzw", map(float, q), strict=True))}


def pose_in_frame(pose: Pose, wall_ns: int, frame_id: str = BASE_FRAME) -> dict[str, Any]:
    return {"timestamp": stamp(wall_ns), "frame_id": frame_id, "pose": pose_dict(pose)}


def frame_transform(pose: Pose, wall_ns: int, parent: str = BASE_FRAME,
                    child: str = CAMERA_FRAME) -> dict[str, Any]:
    d = pose_dict(pose)
    return {"timestamp": stamp(wall_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": d["position"], "rotation": d["orientation"]}


def poses_in_frame(poses: Sequence[Pose], wall_ns: int, frame_id: str) -> dict[str, Any]:
    return {"timestamp": stamp(wall_ns), "frame_id": frame_id,
            "poses": [pose_dict(p) for p in poses]}


_FLOAT32 = 7  # foxglove.NumericType.FLOAT32


def point_cloud(points_xyz_m: Any, wall_ns: int, frame_id: str = SFM_FRAME) -> dict[str, Any]:
    """``foxglove.PointCloud`` (JSON) of an (N, 3) array: x, y, z as little-endian float32."""
    pts = np.asarray(points_xyz_m, dtype="<f4").reshape(-1, 3)
    return {"timestamp": stamp(wall_ns), "frame_id": frame_id,
            "pose": pose_dict(Pose.identity()), "point_stride": 12,
            "fields": [{"name": k, "offset": 4 * i, "type": _FLOAT32}
                       for i, k in enumerate("xyz")],
            "data": base64.b64encode(pts.tobytes()).decode()}
