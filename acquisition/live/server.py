"""Live view of a running session in Foxglove, through ``foxglove-sdk``'s WebSocket server.

The recorder calls :meth:`LiveView.listener` after each message it has written to the file;
the listener only puts the message in a bounded queue (``put_nowait``: when the queue is full
the *live* copy is dropped and counted; the file already has it). One publisher thread takes
messages from the queue and publishes them on the server:

- every file topic, same name, schema and JSON bytes (``/arm/pose``, ``/tf``, ``/capture``,
  ``/camera/preview``, ``/quality/status``, ``/sfm/*`` ...);
- ``/live/plan`` (``foxglove.SceneUpdate``): the planned path and a frustum per planned pose,
  captured ones green, the current target highlighted;
- ``/camera/calibration`` (``foxglove.CameraCalibration``): pinhole model of the preview
  image (central view), sent with every preview;
- ``/log`` (``foxglove.Log``): session events and quality decisions.

The server's own per-client queue (``message_backlog_size``) bounds what a slow client can
hold back: a stalled or absent client never slows the capture.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import queue
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import foxglove
import numpy as np
from foxglove import Channel, Context, Schema
from foxglove.channels import CameraCalibrationChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (
    CameraCalibration,
    Color,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    SceneEntity,
    SceneUpdate,
    Timestamp,
)
from foxglove.websocket import Capability

from rlff import session as S
from rlff.geometry import Pose

TOPIC_PLAN = "/live/plan"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_LOG = "/log"
_LEVELS = {"abort": LogLevel.Error, "arm_fault": LogLevel.Error,
           "quality_check_failed": LogLevel.Warning, "interrupted": LogLevel.Warning,
           "camera_reconnected": LogLevel.Warning}
_GREY, _GREEN = Color(r=0.6, g=0.6, b=0.6, a=0.8), Color(r=0.1, g=0.8, b=0.2, a=1.0)
_TARGET, _PATH = Color(r=1.0, g=0.8, b=0.0, a=1.0), Color(r=0.3, g=0.5, b=1.0, a=1.0)


class LiveError(RuntimeError):
    """The live server could not start (e.g. the port is in use)."""


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, ``PORT``) -> (host, port). Raises ValueError."""
    host, _, port = text.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise ValueError(f"--live {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765") from None
    if not 0 <= port_n <= 65535:
        raise ValueError(f"--live {text!r}: port must be 0..65535")
    return host or "127.0.0.1", port_n


def _ts(wall_ns: int) -> Timestamp:
    return Timestamp(sec=wall_ns // 1_000_000_000, nsec=wall_ns % 1_000_000_000)


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding the picture; None when
    neither header is found."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    i = 2 if data[:2] == b"\xff\xd8" else len(data)
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker, length = data[i + 1], struct.unpack(">H", data[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return int(w), int(h)
        i += 2 + length
    return None


def frustum_points(pose: Pose, hfov_rad: float, aspect: float, depth_m: float) -> list[Point3]:
    """Line-list points of a camera frustum (OpenCV axes: +z forward) in the parent frame."""
    hw = depth_m * math.tan(hfov_rad / 2)
    hh = hw / aspect
    apex = np.zeros(3)
    corners = [np.array([sx * hw, sy * hh, depth_m]) for sx, sy in
               ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    segs = [(apex, c) for c in corners] + [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    pts = pose.apply(np.array([p for seg in segs for p in seg]))
    return [Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in pts]


class LiveView:
    """A WebSocket server publishing the session as it is recorded. Start with :meth:`start`
    (raises LiveError); :meth:`listener` never blocks; :meth:`close` stops everything."""

    def __init__(self, host: str, port: int, poses: Sequence[Pose], *,
                 queue_size: int = 1000, client_backlog: int = 256, hfov_deg: float = 60.0,
                 frustum_depth_m: float = 0.04) -> None:
        self.host, self.port = host, port
        self.poses = list(poses)
        self.hfov_rad = math.radians(hfov_deg)
        self.frustum_depth_m = frustum_depth_m
        self.client_backlog = client_backlog
        self.dropped = 0
        self.published = 0
        self._queue: queue.Queue[tuple[str, int, bytes] | None] = queue.Queue(queue_size)
        self._captured: set[int] = set()
        self._target = 0
        self._aspect = 4 / 3
        self._frusta_cache: tuple[float, list[list[Point3]]] | None = None
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._channels: dict[str, Channel] = {}

    # ---- lifetime ------------------------------------------------------------------------
    def start(self, *, capabilities: list[Capability] | None = None,
              server_listener: Any = None,
              playback_time_range: tuple[int, int] | None = None) -> LiveView:
        """Start the server and the publisher thread. Raises LiveError (port in use, bad
        host). The keyword arguments are passed to ``foxglove.start_server`` (replay)."""
        self._ctx = Context()
        try:
            self._server = foxglove.start_server(
                name="rlff-capture", host=self.host, port=self.port, context=self._ctx,
                message_backlog_size=self.client_backlog, capabilities=capabilities,
                server_listener=server_listener, playback_time_range=playback_time_range)
        except Exception as e:  # the SDK raises its own error types for bind failures
            raise LiveError(f"live view: cannot listen on {self.host}:{self.port} ({e})") from e
        self.port = self._server.port
        for topic, schema_name in S.TOPIC_SCHEMAS.items():
            self._channels[topic] = Channel(
                topic, schema=Schema(name=schema_name, encoding="jsonschema",
                                     data=json.dumps(S.SCHEMAS[schema_name]).encode()),
                message_encoding="json", context=self._ctx)
        self._plan = SceneUpdateChannel(TOPIC_PLAN, context=self._ctx)
        self._calibration = CameraCalibrationChannel(TOPIC_CALIBRATION, context=self._ctx)
        self._log = LogChannel(TOPIC_LOG, context=self._ctx)
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()
        self._queue.put_nowait((TOPIC_PLAN, 0, b""))  # first picture of the plan
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def close(self, timeout_s: float = 3.0) -> bool:
        """Publish what is queued, stop the thread and the server; blocks at most about
        ``timeout_s`` (a client that stopped reading can hold the server's shutdown: it is
        then left to the process's exit). Returns True when everything stopped in time.
        Safe to call twice."""
        thread, server = self._thread, self._server
        self._thread = self._server = None
        if thread is None and server is None:
            return True

        def stop() -> None:
            if thread is not None:
                with contextlib.suppress(queue.Full):
                    self._queue.put(None, timeout=timeout_s)
                thread.join(timeout=timeout_s)
            if server is not None:
                server.stop()

        stopper = threading.Thread(target=stop, name="live-view-stop", daemon=True)
        stopper.start()
        stopper.join(timeout=timeout_s)
        return not stopper.is_alive()

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- capture thread ------------------------------------------------------------------
    def listener(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Hand one recorded message to the live view; never blocks (drops when full)."""
        try:
            self._queue.put_nowait((topic, log_time_ns, data))
        except queue.Full:
            self.dropped += 1

    def publish_now(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Publish in the calling thread (replay: the player owns the pace)."""
        self._publish(topic, log_time_ns, data)

    def broadcast_time(self, t_ns: int) -> None:
        if self._server is not None:
            self._server.broadcast_time(t_ns)

    def broadcast_playback_state(self, state: Any) -> None:
        if self._server is not None:
            self._server.broadcast_playback_state(state)

    # ---- publisher thread ----------------------------------------------------------------
    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, t_ns, data = item
            try:
                self._publish(topic, t_ns, data)
            except Exception:  # noqa: BLE001 - one bad message must not end the live view
                self.dropped += 1
            time.sleep(0)  # hand the GIL back at once: the capture thread goes first

    def _publish(self, topic: str, t_ns: int, data: bytes) -> None:
        if topic == TOPIC_PLAN:
            if self._plan.has_sinks():
                self._plan.log(self._scene(t_ns))
            return
        channel = self._channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=t_ns)
            self.published += 1
        if topic == S.TOPIC_CAPTURE:
            body = json.loads(data)
            if body.get("status") == "ok" and body.get("role", "planned") == "planned":
                self._captured.add(int(body["pose_index"]))
                self._target = next((n for n in range(len(self.poses))
                                     if n not in self._captured), len(self.poses))
            if self._plan.has_sinks():  # built only while someone watches
                self._plan.log(self._scene(t_ns), log_time=t_ns)
        elif topic == S.TOPIC_PREVIEW and self._calibration.has_sinks():
            self._calibration.log(self._camera_calibration(json.loads(data), t_ns),
                                  log_time=t_ns)
        elif topic in (S.TOPIC_EVENT, S.TOPIC_DECISION, S.TOPIC_QUALITY) and \
                self._log.has_sinks():
            self._log.log(self._log_message(topic, json.loads(data), t_ns), log_time=t_ns)

    def _frusta(self) -> list[list[Point3]]:
        """Frustum line points per planned pose, computed once per preview aspect ratio."""
        if self._frusta_cache is None or self._frusta_cache[0] != self._aspect:
            self._frusta_cache = (self._aspect, [
                frustum_points(p, self.hfov_rad, self._aspect, self.frustum_depth_m)
                for p in self.poses])
        return self._frusta_cache[1]

    def _scene(self, t_ns: int) -> SceneUpdate:
        """Three line lists (to capture grey, captured green, the target yellow) and the path:
        a few primitives whatever the number of poses."""
        frusta = self._frusta()
        groups: dict[str, list[Point3]] = {"todo": [], "done": [], "target": []}
        for n, pts in enumerate(frusta):
            key = "target" if n == self._target else "done" if n in self._captured else "todo"
            groups[key].extend(pts)
        path = [Point3(x=float(p.translation_m[0]), y=float(p.translation_m[1]),
                       z=float(p.translation_m[2])) for p in self.poses]
        lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=2.0,
                               scale_invariant=True, color=_PATH, points=path)]
        for key, colour, width in (("todo", _GREY, 1.5), ("done", _GREEN, 1.5),
                                   ("target", _TARGET, 4.0)):
            if groups[key]:
                lines.append(LinePrimitive(type=LinePrimitiveLineType.LineList, color=colour,
                                           scale_invariant=True, thickness=width,
                                           points=groups[key]))
        return SceneUpdate(entities=[SceneEntity(timestamp=_ts(t_ns), frame_id=S.BASE_FRAME,
                                                 id="plan", lines=lines)])

    def _camera_calibration(self, preview: dict[str, Any], t_ns: int) -> CameraCalibration:
        size = image_size(base64.b64decode(preview["data"]))
        w, h = size if size is not None else (320, 224)
        self._aspect = w / h
        f_px = (w / 2) / math.tan(self.hfov_rad / 2)
        cx, cy = (w - 1) / 2, (h - 1) / 2
        return CameraCalibration(
            timestamp=_ts(t_ns), frame_id=S.CAMERA_FRAME, width=w, height=h,
            distortion_model="plumb_bob", D=[0.0] * 5,
            K=[f_px, 0, cx, 0, f_px, cy, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
            P=[f_px, 0, cx, 0, 0, f_px, cy, 0, 0, 0, 1, 0])

    @staticmethod
    def _log_message(topic: str, body: dict[str, Any], t_ns: int) -> Log:
        if topic == S.TOPIC_EVENT:
            kind = str(body.get("kind", ""))
            return Log(timestamp=_ts(t_ns), level=_LEVELS.get(kind, LogLevel.Info),
                       name="session", message=f"{kind}: {body.get('message', '')}")
        if topic == S.TOPIC_DECISION:
            return Log(timestamp=_ts(t_ns), level=LogLevel.Warning, name="quality",
                       message=f"{body.get('action')} at pose {body.get('pose_index')}: "
                               f"{body.get('reason', '')}")
        passed = bool(body.get("passed"))
        return Log(timestamp=_ts(t_ns), level=LogLevel.Info if passed else LogLevel.Warning,
                   name="quality",
                   message=f"pose {body.get('pose_index')}/{body.get('attempt')}: "
                           f"{'registered' if body.get('registered') else 'not registered'}, "
                           f"{body.get('reason', '')}")


def start_live(settings: Any, poses: Sequence[Pose], listeners: list[Any],
               note: Any = None) -> LiveView | None:
    """Start the live view from a ``live:`` config section and hook it into ``listeners``
    (the recorder's). Returns None, after telling ``note(message)``, when it cannot start:
    the session goes on without it (a live view is never worth a lost session)."""
    view = LiveView(settings.host, settings.port, poses, queue_size=settings.queue_size,
                    client_backlog=settings.client_backlog, hfov_deg=settings.hfov_deg)
    try:
        view.start()
    except LiveError as e:
        if note is not None:
            note(f"{e}; the session goes on without a live view")
        return None
    listeners.append(view.listener)
    if note is not None:
        note(f"live view: {view.url} (Foxglove: Open connection -> Foxglove WebSocket; "
             "layout configs/foxglove_layout.json)")
    return view
