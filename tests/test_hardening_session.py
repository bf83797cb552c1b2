"""Session and CLI hardening (issue 13 items 10, 15-19): a full disk or a failed write ends the
session cleanly; check-only commands change nothing; messages and exit codes are consistent."""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from acquisition import orchestrator as orch
from acquisition import session as session_mod
from acquisition.cli import main
from acquisition.config import ConfigError, parse_config
from acquisition.orchestrator import StorageError
from acquisition.recorder import SessionRecorder
from acquisition.session import ResumeError, SessionRuntime, check_resumable, run_session
from drivers.clock import ManualClock
from rlff import session as sf
from tests.conftest import REPO_ROOT, sim_config

CLI = [sys.executable, "-m", "acquisition.cli"]


def _run(config: Any, out: Path, **kw: Any) -> Any:
    return run_session(config, runtime=SessionRuntime(out_dir=out, clock=ManualClock(), **kw))


def _write_cfg(tmp_path: Path, cfg: dict[str, Any]) -> Path:
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


# ---- item 10: disk full, write failures -----------------------------------------------------
def test_disk_filling_up_aborts_before_the_next_capture(make_sim_config: Any, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"n": 0}

    def free(_folder: Path) -> int:
        calls["n"] += 1
        return 10**12 if calls["n"] <= 2 else 1_000_000  # room for two captures only

    monkeypatch.setattr(orch, "disk_free_bytes", free)
    outcome = _run(make_sim_config(), tmp_path / "out")
    r = outcome.result
    assert r.status == "aborted" and r.captured == [0, 1] and r.failed_pose == 2
    assert "MB free" in r.message and "\n" not in r.message
    assert outcome.closed_ok and sf.is_complete(outcome.path)
    s = sf.read_session(outcome.path)
    assert [e["kind"] for e in s.events][-1] == "abort"
    assert s.captured_pose_indices() == {0, 1}


def test_write_failure_mid_session_ends_cleanly(make_sim_config: Any, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    original = SessionRecorder.record_capture
    calls = {"n": 0}

    def failing(self: SessionRecorder, *a: Any, **k: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, *a, **k)

    monkeypatch.setattr(SessionRecorder, "record_capture", failing)
    outcome = _run(make_sim_config(), tmp_path / "out")
    r = outcome.result
    assert r.status == "aborted" and r.captured == [0, 1]
    assert "No space left on device" in r.message and "pose 3/4" in r.message
    s = sf.read_session(outcome.path)
    assert "abort" in [e["kind"] for e in s.events]


def test_footer_write_failure_points_to_recover(make_sim_config: Any, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture) -> None:
    original_close = SessionRecorder.close

    def close(self: SessionRecorder) -> None:
        original_close(self)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(SessionRecorder, "close", close)
    monkeypatch.setattr(orch, "disk_free_bytes", lambda _f: 0)  # abort at the first capture
    cfg_path = _write_cfg(tmp_path, sim_config(tmp_path))
    code = main(["run", str(cfg_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 3
    assert "rlff-capture recover" in err and "Traceback" not in err


def test_no_space_at_start_leaves_no_file(make_sim_config: Any, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setattr(session_mod, "disk_free_bytes", lambda _f: 0)
    out = tmp_path / "out"
    with pytest.raises(StorageError, match="MB free"):
        _run(make_sim_config(), out)
    assert not list(out.glob("*")) if out.exists() else True
    cfg_path = _write_cfg(tmp_path, sim_config(tmp_path))
    assert main(["run", str(cfg_path), "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "storage error" in err and len(err.strip().splitlines()) <= 2
    assert not list(out.glob("*.mcap")) if out.exists() else True


def test_a_file_that_cannot_be_written_is_removed(make_sim_config: Any, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(self: SessionRecorder) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(SessionRecorder, "checkpoint", broken)
    out = tmp_path / "out"
    with pytest.raises(StorageError, match="nothing was kept"):
        _run(make_sim_config(), out)
    assert list(out.glob("*.mcap")) == []


# ---- item 18: resuming a complete session ---------------------------------------------------
def test_resuming_a_complete_session_writes_nothing(make_sim_config: Any, tmp_path: Path) -> None:
    config = make_sim_config()
    first = _run(config, tmp_path / "out")
    assert first.result.status == "complete"
    again = _run(config, tmp_path / "out", resume=first.path)
    assert again.result.ok and "already holds all 4 poses" in again.result.message
    assert sorted(p.name for p in (tmp_path / "out").glob("*.mcap")) == [first.path.name]


# ---- item 19: output folder, messages -------------------------------------------------------
def test_out_that_is_a_file_is_refused_before_hardware(make_sim_config: Any, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "hostname"
    f.write_text("x")

    def no_hardware(*_a: Any, **_k: Any) -> Any:
        raise AssertionError("hardware was built")

    monkeypatch.setattr(session_mod, "build_hardware", no_hardware)
    with pytest.raises(ConfigError, match="not a folder"):
        _run(make_sim_config(), f)


def test_resume_mismatch_names_the_pose_counts(make_sim_config: Any, tmp_path: Path) -> None:
    first = _run(make_sim_config(), tmp_path / "out")
    contents = sf.read_session(first.path)
    with pytest.raises(ResumeError, match="4 vs 5 poses"):
        check_resumable(make_sim_config(trajectory={"n_poses": 5}), contents)
    with pytest.raises(ResumeError, match="same 4 poses but at different positions"):
        check_resumable(make_sim_config(trajectory={"length_m": 0.05}), contents)


def test_progress_messages_count_poses_from_one(make_sim_config: Any, tmp_path: Path) -> None:
    notes: list[str] = []

    class Sink:
        def start(self, total: int, done: int) -> None: ...

        def update(self, done: int, status: str) -> None:
            notes.append(f"{done}|{status}")

        def note(self, message: str) -> None:
            notes.append(message)

    config = make_sim_config(camera={"faults": [{"at_capture": 1, "kind": "timeout"}]})
    _run(config, tmp_path / "out", progress=Sink())
    assert notes[0].startswith("1|pose 1/4: ok")
    assert any(n.startswith("pose 2/4: attempt 1 failed") for n in notes)
    assert notes[-1].startswith("4|pose 4/4: ok")


def test_info_on_a_session_without_captures(make_sim_config: Any, tmp_path: Path) -> None:
    config = make_sim_config(arm={"faults": [{"at_move": 0, "kind": "protective_stop"}]})
    outcome = _run(config, tmp_path / "out")
    assert outcome.result.captured == []
    res = subprocess.run([*CLI, "info", str(outcome.path)], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=120)
    text = res.stdout + res.stderr
    assert "all captures verified" not in text and "nothing to verify (0 captures)" in text


def test_recover_stop_reason_is_readable() -> None:
    from acquisition.commands.recover import stop_reason

    assert stop_reason("EndOfFile at byte 9000000: ") == \
        "the file ends inside a record at byte 9000000 (the writer was cut off)"
    assert "CRC" in stop_reason("InvalidCrc at byte 12: CRC mismatch")


def test_version_and_plural(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.startswith("rlff-capture ")
    from acquisition.progress import plural

    assert (plural(1, "pose"), plural(2, "pose"), plural(0, "pose")) == \
        ("1 pose", "2 poses", "0 poses")


def test_exit_2_messages_are_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("session: [unclosed\narm: {\n")
    res = subprocess.run([*CLI, "plan", str(cfg)], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    overflow = sim_config(tmp_path)
    overflow["trajectory"]["direction"] = [1e200, 1e200, 0]
    res = subprocess.run([*CLI, "plan", str(_write_cfg(tmp_path, overflow))], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr


# ---- item 17: check-only commands change nothing --------------------------------------------
def test_plan_writes_only_its_picture_next_to_the_config(tmp_path: Path) -> None:
    cfg = sim_config(tmp_path)
    cfg["session"]["output_dir"] = str(tmp_path / "never" / "created")
    path = _write_cfg(tmp_path, cfg)
    before = set(tmp_path.rglob("*"))
    res = subprocess.run([*CLI, "plan", str(path)], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert set(tmp_path.rglob("*")) - before == {tmp_path / "test_session_plan.png"}
    out = tmp_path / "plots"
    out.mkdir()
    res = subprocess.run([*CLI, "plan", str(path), "--out", str(out)], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and (out / "test_session_plan.png").is_file()
    assert not (tmp_path / "never").exists()


def test_plan_counts_render_time_for_the_simulator(tmp_path: Path) -> None:
    from acquisition.plan import summarise

    config = parse_config(sim_config(tmp_path))
    s = summarise(config)
    assert s.render_each_s > 0
    latency = config.camera.exposure_latency_s  # type: ignore[attr-defined]
    assert s.capture_s >= len(s.poses) * (latency + s.render_each_s)


def test_doctor_does_not_create_an_adb_key(tmp_path: Path) -> None:
    from acquisition.commands.doctor import diagnose

    cfg = sim_config(tmp_path)
    key = tmp_path / "keys" / "adbkey"
    cfg["camera"] = {"type": "illum", "adb_key_path": str(key), "usb_timeout_s": 0.02}
    checks = {c.name: c for c in diagnose(_write_cfg(tmp_path, cfg))}
    assert not checks["camera ADB key"].ok and "does not create" in checks["camera ADB key"].detail
    cfg["emulate"] = {"illum_usb": True}  # the emulated camera is probed with a throwaway key
    checks = {c.name: c for c in diagnose(_write_cfg(tmp_path, cfg))}
    assert checks["camera"].ok, checks["camera"]
    assert not key.exists() and not key.parent.exists()


def test_doctor_exit_codes(tmp_path: Path) -> None:
    good = _write_cfg(tmp_path, sim_config(tmp_path))
    assert main(["doctor", str(good)]) == 0
    bad = sim_config(tmp_path)
    bad["arm"]["speed_m_s"] = -1
    assert main(["doctor", str(_write_cfg(tmp_path, bad))]) == 2
    cfg = sim_config(tmp_path)
    cfg["camera"] = {"type": "illum", "adb_key_path": str(tmp_path / "nokey")}
    assert main(["doctor", str(_write_cfg(tmp_path, cfg))]) == 5


def test_emulate_ur_ctrl_c_exits_130() -> None:
    pytest.importorskip("rtde_control")
    import signal
    import time

    from tests.ur_fixtures import next_loopback_host

    proc = subprocess.Popen([*CLI, "emulate", "ur", "--host", next_loopback_host()],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    assert "listening" in proc.stdout.readline()
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 130
