"""Live view: a Foxglove WebSocket client watches a simulated session; a stalled client costs
the file nothing; the shipped layout is the generated one; replay serves a recorded file."""

from __future__ import annotations

import json
import threading
import time

import pytest

from acquisition.live.layout import layout_json
from acquisition.live.replay import SessionPlayer
from acquisition.live.server import LiveView, parse_host_port
from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from rlff import session as S
from rlff.geometry import Pose
from tests.conftest import REPO_ROOT
from tests.foxglove_client import FoxgloveClient, StalledClient, free_port


class StatusCheck:
    """A stand-in quality check that publishes one ``/quality/status`` per capture."""

    def __init__(self, recorder):
        self.recorder = recorder

    def after_capture(self, pose_index, attempt, captured, state):
        self.recorder.record_quality({"pose_index": pose_index, "attempt": attempt,
                                      "registered": pose_index > 0, "passed": True,
                                      "n_features": 100 + pose_index, "reason": "ok"})

    def next_action(self, pose_index):
        return None

    def drain(self):
        return None

    def close(self):
        return None


class StatusPlan:
    def calibration(self, from_camera):
        return b"caldata"

    def start(self, calibration_tar, recorder):
        return StatusCheck(recorder)


def _config(make_sim_config, port, n_poses=6, latency_s=0.15):
    return make_sim_config(camera={"exposure_latency_s": latency_s},
                           trajectory={"n_poses": n_poses},
                           live={"enabled": True, "host": "127.0.0.1", "port": port})


def _run_in_thread(config, tmp_path, clock=None):
    out: dict = {}

    def target():
        out["outcome"] = run_session(config, runtime=SessionRuntime(
            out_dir=tmp_path / "out", clock=clock or ManualClock(), quality=StatusPlan(),
            live=True))

    t = threading.Thread(target=target)
    t.start()
    return t, out


def test_a_client_receives_poses_a_preview_and_a_quality_status_during_a_session(
        make_sim_config, tmp_path):
    from drivers.clock import SystemClock

    port = free_port()
    config = _config(make_sim_config, port, latency_s=0.3)
    thread, out = _run_in_thread(config, tmp_path, SystemClock())
    client = FoxgloveClient(f"ws://127.0.0.1:{port}")
    try:
        wanted = {S.TOPIC_POSE, S.TOPIC_PREVIEW, S.TOPIC_QUALITY, "/live/plan",
                  "/camera/calibration", "/log"}
        assert client.wait_for(wanted, timeout_s=60), {t: len(m) for t, m in
                                                       client.messages.items()}
    finally:
        thread.join(timeout=120)
        client.close()
    assert out["outcome"].result.status == "complete"
    assert client.schema_names[S.TOPIC_POSE] == "foxglove.PoseInFrame"
    assert client.schema_names["/live/plan"] == "foxglove.SceneUpdate"
    pose = json.loads(client.messages[S.TOPIC_POSE][-1][1])
    assert pose["frame_id"] == "base" and set(pose["pose"]["position"]) == {"x", "y", "z"}
    preview = json.loads(client.messages[S.TOPIC_PREVIEW][-1][1])
    assert preview["format"] in ("jpeg", "png") and preview["data"]
    status = json.loads(client.messages[S.TOPIC_QUALITY][-1][1])
    assert status["passed"] is True and status["n_features"] >= 100
    # what the client saw live is what the file holds
    s = S.read_session(out["outcome"].path)
    file_poses = [json.dumps(json.loads(d)) for d in _file_messages(s.path, S.TOPIC_POSE)]
    live_poses = [json.dumps(json.loads(d)) for _, d in client.messages[S.TOPIC_POSE]]
    assert live_poses and set(live_poses) <= set(file_poses)


def _file_messages(path, topic):
    with path.open("rb") as f:
        return [bytes(m.data) for _s, _c, m in S.open_reader(f).iter_messages(topics=[topic])]


def test_a_client_that_never_reads_loses_no_pose_in_the_file(make_sim_config, tmp_path):
    baseline = run_session(_config(make_sim_config, 0, latency_s=0.01).model_copy(
        update={"live": _config(make_sim_config, 0).live.model_copy(
            update={"enabled": False})}),
        runtime=SessionRuntime(out_dir=tmp_path / "base", clock=ManualClock(),
                               quality=StatusPlan()))
    port = free_port()
    config = _config(make_sim_config, port, latency_s=0.01).model_copy(update={
        "live": _config(make_sim_config, port).live.model_copy(
            update={"queue_size": 4, "client_backlog": 1})})
    view_started = threading.Event()
    stalled: list[StalledClient] = []

    def connect_stalled():
        stalled.append(StalledClient(f"ws://127.0.0.1:{port}", timeout_s=60))
        view_started.set()

    threading.Thread(target=connect_stalled, daemon=True).start()
    thread, out = _run_in_thread(config, tmp_path)
    thread.join(timeout=120)
    assert out["outcome"].result.status == "complete"
    assert view_started.wait(5) and stalled, "the stalled client never subscribed"
    want = _file_messages(baseline.path, S.TOPIC_POSE)
    got = _file_messages(out["outcome"].path, S.TOPIC_POSE)
    assert len(got) == len(want) > 0  # every pose sample, stalled client or not
    assert got == want
    for c in stalled:
        c.close()


def test_live_view_drops_live_copies_when_its_queue_is_full_and_never_blocks():
    view = LiveView("127.0.0.1", 0, [Pose.identity()], queue_size=2)  # not started: no reader
    t0 = time.perf_counter()
    for k in range(1000):
        view.listener(S.TOPIC_POSE, k, b"{}")
    assert view.dropped == 998
    assert time.perf_counter() - t0 < 1.0


def test_parse_host_port():
    assert parse_host_port("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_host_port(":9000") == ("127.0.0.1", 9000)
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_host_port("localhost")
    with pytest.raises(ValueError, match="0..65535"):
        parse_host_port("h:70000")


def test_shipped_foxglove_layout_is_the_generated_one():
    shipped = (REPO_ROOT / "configs" / "foxglove_layout.json").read_text()
    assert shipped == layout_json()
    text = json.dumps(json.loads(shipped))
    for topic in (S.TOPIC_PREVIEW, S.TOPIC_QUALITY, "/live/plan", "/log"):
        assert topic in text


def test_view_serves_a_recorded_session_with_pause_and_seek(make_sim_config, tmp_path):
    outcome = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "out", clock=ManualClock(), quality=StatusPlan()))
    port = free_port()
    player = SessionPlayer(outcome.path, "127.0.0.1", port).start()
    client = FoxgloveClient(f"ws://127.0.0.1:{port}")
    try:
        time.sleep(0.5)  # let the client subscribe
        first = player.step(0.0)  # what is due at the start time
        assert 0 < first < len(player.messages)
        player.playing = False
        assert player.step(10.0) == 0  # paused: the clock stands still
        player.playing = True
        n = player.step((player.end_ns - player.start_ns) / 1e9 + 1)
        assert first + n == len(player.messages)
        assert client.wait_for({S.TOPIC_POSE, S.TOPIC_CAPTURE}, timeout_s=10)
        mid = player.messages[len(player.messages) // 2][0]
        player.seek(mid)
        k = player.next_index
        assert player.messages[k][0] >= mid > player.messages[k - 1][0]
    finally:
        client.close()
        player.stop()


def test_closing_with_a_stalled_client_is_bounded():
    port = free_port()
    view = LiveView("127.0.0.1", port, [Pose.identity()], client_backlog=4).start()
    client = StalledClient(f"ws://127.0.0.1:{port}")
    try:
        big = json.dumps({"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "camera",
                          "format": "jpeg", "data": "A" * 300_000}).encode()
        t0 = time.perf_counter()
        for k in range(300):  # far more than the client's socket buffers hold
            view.listener(S.TOPIC_PREVIEW, k, big)
            time.sleep(0.002)
        assert time.perf_counter() - t0 < 10  # handing over never waited for the client
        t0 = time.perf_counter()
        view.close(timeout_s=2.0)
        assert time.perf_counter() - t0 < 4.0  # the end of a session is never held
    finally:
        client.close()


def test_image_size_reads_jpeg_and_png_headers():
    import cv2
    import numpy as np

    from acquisition.live.server import image_size

    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".jpg", ".png"):
        ok, buf = cv2.imencode(ext, img)
        assert ok and image_size(buf.tobytes()) == (53, 37)
    assert image_size(b"not an image") is None


def test_a_taken_port_leaves_the_session_without_a_live_view(make_sim_config, tmp_path):
    port = free_port()
    first = LiveView("127.0.0.1", port, []).start()
    notes: list[str] = []

    class Notes:
        def start(self, total, done):
            return None

        def update(self, done, status):
            return None

        def note(self, message):
            notes.append(message)

    try:
        outcome = run_session(_config(make_sim_config, port, n_poses=2, latency_s=0.01),
                              runtime=SessionRuntime(out_dir=tmp_path / "out",
                                                     clock=ManualClock(), progress=Notes(),
                                                     live=True))
    finally:
        first.close()
    assert outcome.result.status == "complete"
    assert any("cannot listen" in n and "without a live view" in n for n in notes), notes
    assert S.read_session(outcome.path).captured_pose_indices() == {0, 1}
