"""The simulated camera: renders at the arm's true pose, or replays recorded data."""

from __future__ import annotations

import pytest

from acquisition.hardware import build_hardware
from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from drivers.errors import CameraDisconnected, CameraError, CaptureTimeout, CorruptCapture
from rlff import session as sf
from rlff.geometry import Pose


def test_replay_of_a_session_serves_each_pose_its_recorded_picture(make_sim_config, tmp_path):
    first = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "a", clock=ManualClock()))
    replay = make_sim_config(camera={"source": "replay", "replay_path": str(first.path)})
    second = run_session(replay, runtime=SessionRuntime(
        out_dir=tmp_path / "b", clock=ManualClock()))
    a, b = sf.read_session(first.path), sf.read_session(second.path)
    sha = {c.pose_index: c.event["sha256"] for c in a.good_captures}
    assert {c.pose_index: c.event["sha256"] for c in b.good_captures} == sha
    # the calibration of the recorded session travels with the replay
    assert b.attachment(sf.CALIBRATION_ATTACHMENT) == a.attachment(sf.CALIBRATION_ATTACHMENT)


def test_replay_refuses_a_pose_that_was_never_recorded(make_sim_config, tmp_path):
    first = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "a", clock=ManualClock()))
    config = make_sim_config(camera={"source": "replay", "replay_path": str(first.path)})
    arm, camera, _ = build_hardware(config, ManualClock())
    with arm, camera:
        arm.move_to(Pose.from_rotvec(0.45, 0.2, 0.5, 3.14159, 0, 0))
        with pytest.raises(CameraError, match="no recorded picture within"):
            camera.capture()


def test_replay_of_a_folder_serves_files_in_order(make_sim_config, tmp_path):
    folder = tmp_path / "lfr"
    folder.mkdir()
    first = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "a", clock=ManualClock()))
    s = sf.read_session(first.path)
    for c in s.good_captures:
        (folder / f"IMG_{c.pose_index:04d}.LFR").write_bytes(s.attachment(c.attachment))
    config = make_sim_config(camera={"source": "replay", "replay_path": str(folder)})
    _, camera, _ = build_hardware(config, ManualClock())
    with camera:
        got = [camera.capture().data for _ in range(4)]
        with pytest.raises(CameraError, match="replay exhausted"):
            camera.capture()
    assert got == [s.attachment(c.attachment) for c in s.good_captures]


def test_faults_and_time_on_the_injected_clock(make_sim_config):
    config = make_sim_config(camera={"exposure_latency_s": 0.25, "faults": [
        {"at_capture": 0, "kind": "timeout"}, {"at_capture": 1, "kind": "corrupt"},
        {"at_capture": 2, "kind": "disconnect"}]})
    clock = ManualClock()
    arm, camera, _ = build_hardware(config, clock)
    with arm, camera:
        arm.move_to(config.poses()[0])
        t0 = clock.monotonic_ns()
        with pytest.raises(CaptureTimeout):
            camera.capture(timeout_s=2.0)
        assert clock.monotonic_ns() - t0 == 2_000_000_000  # it waited the full timeout
        with pytest.raises(CorruptCapture, match="integrity"):
            camera.capture()
        with pytest.raises(CameraDisconnected):
            camera.capture()
        with pytest.raises(CameraDisconnected, match="unplugged"):
            camera.info()
        camera.connect()  # replugged
        t1 = clock.monotonic_ns()
        cap = camera.capture()
        assert cap.exposure_host_monotonic_ns - t1 == 250_000_000
