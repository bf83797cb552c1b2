"""Orchestrator fault handling on simulated hardware, with an exact (manual) clock."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader

from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from rlff import session as sf


def run(config, tmp_path, **kw):
    return run_session(config, runtime=SessionRuntime(
        out_dir=tmp_path / "out", clock=ManualClock(), **kw))


def test_complete_session_records_every_pose_once(make_sim_config, tmp_path):
    outcome = run(make_sim_config(), tmp_path)
    assert outcome.result.status == "complete" and outcome.result.captured == [0, 1, 2, 3]
    s = sf.read_session(outcome.path)
    assert [c.pose_index for c in s.good_captures] == [0, 1, 2, 3]
    assert s.pose_samples > 4  # the stream while moving, not just one sample per capture
    # capture time stamps follow the manual clock exactly and increase
    t = [c.event["exposure_host_monotonic_ns"] for c in s.good_captures]
    assert t == sorted(t) and len(set(t)) == 4
    # measured poses are the commanded ones (no noise configured)
    for c in s.good_captures:
        assert c.measured_pose.is_close(c.commanded_pose, tol_m=1e-9, tol_rad=1e-9)


def test_protective_stop_aborts_records_event_and_stops_arm(make_sim_config, tmp_path):
    config = make_sim_config(arm={"faults": [{"at_move": 2, "kind": "protective_stop"}]})
    outcome = run(config, tmp_path)
    r = outcome.result
    assert r.status == "aborted" and r.failed_pose == 2 and r.captured == [0, 1]
    assert "ArmFault" in r.message
    s = sf.read_session(outcome.path)
    kinds = [e["kind"] for e in s.events]
    assert "arm_fault" in kinds and "abort" in kinds
    assert s.captured_pose_indices() == {0, 1}


def test_protective_stop_with_operator_recovery_completes(make_sim_config, tmp_path):
    config = make_sim_config(arm={"faults": [{"at_move": 1, "kind": "protective_stop"}]},
                             capture={"ask_operator_on_protective_stop": True})
    asked = []
    outcome = run(config, tmp_path, operator=lambda msg: asked.append(msg) or True)
    assert outcome.result.status == "complete" and len(asked) == 1
    kinds = [e["kind"] for e in sf.read_session(outcome.path).events]
    assert kinds.index("arm_fault") < kinds.index("arm_recovered")


def test_operator_declines_recovery_aborts(make_sim_config, tmp_path):
    config = make_sim_config(arm={"faults": [{"at_move": 1, "kind": "protective_stop"}]},
                             capture={"ask_operator_on_protective_stop": True})
    assert run(config, tmp_path, operator=lambda msg: False).result.status == "aborted"


@pytest.mark.parametrize("kind", ["timeout", "corrupt", "disconnect"])
def test_camera_fault_then_success_is_retried(make_sim_config, tmp_path, kind):
    config = make_sim_config(camera={"faults": [{"at_capture": 1, "kind": kind}]})
    outcome = run(config, tmp_path)
    assert outcome.result.status == "complete"
    s = sf.read_session(outcome.path)
    pose1 = [c for c in s.captures if c.pose_index == 1]
    assert [c.status for c in pose1] == ["failed", "ok"] and pose1[1].attempt == 2
    expected = {"timeout": "CaptureTimeout", "corrupt": "CorruptCapture",
                "disconnect": "CameraDisconnected"}[kind]
    assert expected in pose1[0].event["error"]
    if kind == "disconnect":
        assert "camera_reconnected" in [e["kind"] for e in s.events]


def test_capture_failing_beyond_retries_aborts(make_sim_config, tmp_path):
    faults = [{"at_capture": n, "kind": "timeout"} for n in (1, 2, 3)]
    config = make_sim_config(camera={"faults": faults}, capture={"retries": 2})
    outcome = run(config, tmp_path)
    assert outcome.result.status == "aborted" and outcome.result.failed_pose == 1
    assert "no good capture after 3 attempts" in outcome.result.message


def test_arm_timeout_and_disconnect_abort(make_sim_config, tmp_path):
    for kind, error in (("timeout", "ArmTimeout"), ("disconnect", "ArmDisconnected")):
        config = make_sim_config(arm={"faults": [{"at_move": 1, "kind": kind}],
                                      "move_timeout_s": 2.0})
        outcome = run(config, tmp_path)
        assert outcome.result.status == "aborted", kind
        assert error in outcome.result.message


def test_keyboard_interrupt_stops_and_closes_file(make_sim_config, tmp_path):
    calls = {"n": 0}

    class InterruptingProgress:
        def start(self, total, done): ...
        def note(self, message): ...

        def update(self, done, status):
            calls["n"] += 1
            if done == 2:
                raise KeyboardInterrupt

    outcome = run(make_sim_config(), tmp_path, progress=InterruptingProgress())
    assert outcome.result.status == "interrupted"
    assert sf.is_complete(outcome.path)  # footer written: the file is a valid MCAP
    s = sf.read_session(outcome.path)
    assert s.captured_pose_indices() == {0, 1}
    assert "interrupted" in [e["kind"] for e in s.events]


def test_resume_skips_captured_poses(make_sim_config, tmp_path):
    config = make_sim_config(arm={"faults": [{"at_move": 2, "kind": "protective_stop"}]})
    first = run(config, tmp_path)
    assert first.result.status == "aborted"
    second = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "out", resume=first.path, clock=ManualClock()))
    assert second.result.status == "complete" and second.result.captured == [2, 3]
    s = sf.read_session(second.path)
    assert sorted(c.pose_index for c in s.good_captures) == [0, 1, 2, 3]
    assert "resumed" in [e["kind"] for e in s.events]
    assert first.path.exists() and second.path != first.path


def test_resume_refuses_a_different_trajectory(make_sim_config, tmp_path):
    from acquisition.session import ResumeError

    first = run(make_sim_config(), tmp_path)
    other = make_sim_config(trajectory={"n_poses": 5})
    with pytest.raises(ResumeError, match="trajectory"):
        run_session(other, runtime=SessionRuntime(
            out_dir=tmp_path / "out", resume=first.path, clock=ManualClock()))


def test_session_file_reads_with_plain_mcap_reader(make_sim_config, tmp_path):
    outcome = run(make_sim_config(), tmp_path)
    with outcome.path.open("rb") as f:
        reader = make_reader(f)
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        assert {sf.TOPIC_POSE, sf.TOPIC_TF, sf.TOPIC_CAPTURE} <= topics
        names = [a.name for a in reader.iter_attachments()]
    assert sorted(n for n in names if n.startswith("captures/")) == [
        sf.capture_attachment_name(n, 1) for n in range(4)]


def test_camera_missing_at_connect_creates_no_file_and_leaves_arm_stopped(tmp_path):
    from acquisition.config import parse_config
    from drivers.errors import CameraError
    from tests.conftest import sim_config

    cfg = sim_config(tmp_path)
    cfg["camera"] = {"type": "illum", "adb_key_path": str(tmp_path / "k" / "adbkey"),
                     "usb_timeout_s": 0.02}  # no emulator: there is no camera on this bus
    config = parse_config(cfg)
    with pytest.raises(CameraError):
        run_session(config, runtime=SessionRuntime(out_dir=tmp_path / "out", clock=ManualClock()))
    assert not (tmp_path / "out").exists()  # not even the output folder


def test_a_failing_quality_check_is_recorded_and_capture_goes_on(make_sim_config, tmp_path):
    class BrokenCheck:
        closed = False

        def after_capture(self, pose_index, attempt, captured, state):
            if pose_index == 1:
                raise RuntimeError("SfM thread died")

        def next_action(self, pose_index):
            return None

        def drain(self):
            return None

        def close(self):
            BrokenCheck.closed = True

    class BrokenPlan:
        def calibration(self, from_camera):
            return b"caldata"

        def start(self, calibration_tar, recorder):
            return BrokenCheck()

    outcome = run_session(make_sim_config(), runtime=SessionRuntime(
        out_dir=tmp_path / "out", clock=ManualClock(), quality=BrokenPlan()))
    assert outcome.result.status == "complete" and outcome.result.captured == [0, 1, 2, 3]
    events = sf.read_session(outcome.path).events
    failed = [e for e in events if e["kind"] == "quality_check_failed"]
    assert len(failed) == 1 and "SfM thread died" in failed[0]["message"]
    assert BrokenCheck.closed
