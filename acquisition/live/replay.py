"""``rlff-capture view SESSION.mcap``: serve a recorded session to Foxglove through the same
WebSocket server and channels as the live view, with play / pause / speed / seek from
Foxglove's playback bar (the server's ``PlaybackControl`` capability).

The messages (not the LFR attachments) are read once through the file's indexes; playback
re-publishes them in log-time order against a clock the client controls.
"""

from __future__ import annotations

import bisect
import threading
import time
from pathlib import Path

from foxglove.websocket import (
    Capability,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
)

from acquisition.live.server import LiveView
from rlff import session as S
from rlff.geometry import Pose


class SessionPlayer(ServerListener):
    """Plays one session file on a :class:`LiveView`. :meth:`run` blocks until :meth:`stop`
    (or Ctrl-C); raises SessionFileError for unreadable files, LiveError when the port is
    taken."""

    def __init__(self, path: str | Path, host: str = "127.0.0.1", port: int = 8765,
                 speed: float = 1.0) -> None:
        contents = S.read_session(path)  # checks the file and reads what views need
        self.messages: list[tuple[int, str, bytes]] = []
        with Path(path).open("rb") as f:
            for _s, channel, m in S.open_reader(f).iter_messages(log_time_order=True):
                self.messages.append((m.log_time, channel.topic, bytes(m.data)))
        self._times = [t for t, _, _ in self.messages]
        planned = sorted({c.pose_index: c.commanded_pose for c in contents.captures
                          if c.commanded_pose is not None}.items())
        poses: list[Pose] = [p for _, p in planned if p is not None]
        self.start_ns = self._times[0] if self._times else 0
        self.end_ns = self._times[-1] if self._times else 0
        self.view = LiveView(host, port, poses)
        self.speed = speed
        self.playing = True
        self.current_ns = self.start_ns
        self._next = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()

    # ---- ServerListener ------------------------------------------------------------------
    def on_playback_control_request(self, request: PlaybackControlRequest
                                    ) -> PlaybackState | None:
        with self._lock:
            self.playing = request.playback_command == PlaybackCommand.Play
            self.speed = request.playback_speed or self.speed
            did_seek = request.seek_time is not None
            if request.seek_time is not None:
                self.seek(request.seek_time)
            return self._state(did_seek, request.request_id)

    @property
    def next_index(self) -> int:
        """Index in :attr:`messages` of the next message to publish."""
        return self._next

    def seek(self, t_ns: int) -> None:
        """Jump to ``t_ns``: the next message published is the first at or after it."""
        self.current_ns = min(max(int(t_ns), self.start_ns), self.end_ns)
        self._next = bisect.bisect_left(self._times, self.current_ns)

    def _state(self, did_seek: bool = False, request_id: str | None = None) -> PlaybackState:
        status = PlaybackStatus.Ended if self._next >= len(self.messages) else \
            PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused
        return PlaybackState(status=status, current_time=self.current_ns,
                             playback_speed=self.speed, did_seek=did_seek,
                             request_id=request_id)

    # ---- loop ----------------------------------------------------------------------------
    def start(self) -> SessionPlayer:
        self.view.start(capabilities=[Capability.PlaybackControl, Capability.Time],
                        server_listener=self,
                        playback_time_range=(self.start_ns, self.end_ns))
        return self

    def step(self, dt_s: float) -> int:
        """Advance the clock by ``dt_s`` (scaled by speed) when playing and publish what is
        due; returns how many messages were published."""
        with self._lock:
            if self.playing:
                self.current_ns = min(self.end_ns, self.current_ns + int(dt_s * self.speed
                                                                           * 1e9))
            n = 0
            while self._next < len(self.messages) and \
                    self.messages[self._next][0] <= self.current_ns:
                t, topic, data = self.messages[self._next]
                self.view.publish_now(topic, t, data)
                self._next += 1
                n += 1
            self.view.broadcast_time(self.current_ns)
            if self._next >= len(self.messages) and self.playing:
                self.playing = False
                self.view.broadcast_playback_state(self._state())
            return n

    def run(self, period_s: float = 0.02) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(period_s)
            now = time.monotonic()
            self.step(now - last)
            last = now

    def stop(self) -> None:
        self._stop.set()
        self.view.close()
