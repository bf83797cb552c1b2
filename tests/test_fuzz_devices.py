"""Fuzz: hostile device replies through the emulators (issue 13). Whatever the sync box or the
camera answers, the drivers return sane values or raise their own typed errors (SyncBoxError,
CameraError): never KeyError, ValueError, OverflowError or a hang."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.clock import ManualClock
from drivers.errors import CameraError, SyncBoxError
from drivers.sync_box.box import SerialSyncBox, SerialSyncSettings
from sim.emulators.fake_sync_box import FakeSyncBox
from tests.test_illum import camera, rig

FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])

NUMBERISH = st.one_of(
    st.integers(-2**80, 2**80).map(str), st.floats(allow_nan=True).map(repr),
    st.sampled_from(["", "-0", "+5", "0x1f", "1e9", "9" * 40, "nan", "inf", "5 6", "-",
                     "\x00", "１２３"]),
    st.text(alphabet=st.characters(codec="ascii", exclude_characters="\n\r"), max_size=12))


# ---- sync box -------------------------------------------------------------------------------
@settings(FUZZ, max_examples=40)
@given(kind=st.sampled_from(["P", "OK T", "F"]), reply=NUMBERISH)
def test_hostile_sync_box_replies(kind: str, reply: str) -> None:
    clock = ManualClock()
    with FakeSyncBox(clock, drift_ppm=100.0) as box:
        sync = SerialSyncBox(SerialSyncSettings(
            type="serial", port=box.port, boot_wait_s=0.1, reply_timeout_s=0.05, ping_count=3,
            pings_after_pulse=0, fire_trigger=kind == "OK T"), clock)

        def mangle(line: str) -> str:
            parts = line.split()
            if kind == "P" and parts[:1] == ["P"] and len(parts) == 3:
                return f"P {parts[1]} {reply}"
            if kind == "OK T" and line.startswith("OK T"):
                return f"OK T {reply}"
            return line
        box.mangle = mangle
        t0 = time.perf_counter()
        try:
            with sync:
                clock.advance(1.0)
                sync.arm_trigger()
                if kind == "F":
                    box._send(f"F {reply}")
                t = sync.exposure_time_ns(timeout_s=0.05)
                assert t is None or isinstance(t, int)
        except SyncBoxError as e:
            assert str(e)
        assert time.perf_counter() - t0 < 5.0


# ---- Illum over ADB -------------------------------------------------------------------------
SHELL = ["state get shotsremaining", "batgauge", "getprop ro.build.display.id",
         "lyt captureBlocking 0"]


@pytest.fixture(scope="module")
def key(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from adb_shell.auth.keygen import keygen

    path = tmp_path_factory.mktemp("fuzzkey") / "adbkey"
    keygen(str(path))
    return path


def test_hostile_camera_replies(key: Path) -> None:
    backend, _, emu = rig(key)
    cam = camera(backend, key, download_retries=0)
    outcomes = {"ok": 0, "camera_error": 0}

    @settings(FUZZ, max_examples=60)
    @given(command=st.sampled_from([*SHELL, "names", "sizes"]),
           reply=st.one_of(NUMBERISH, st.binary(max_size=40).map(
               lambda b: b.decode("latin-1"))))
    def case(command: str, reply: str) -> None:
        emu.shell_overrides.clear()
        emu.extra_entries.clear()
        if command == "names":
            emu.extra_entries["/storage/sdcard1/DCIM"] = [(reply, 0o40775, 4096)]
            emu.extra_entries["/storage/sdcard1/DCIM/100PHOTO"] = [(reply, 0o100664, 7)]
        elif command == "sizes":
            emu.extra_entries["/storage/sdcard1/DCIM/100PHOTO"] = [
                ("IMG_9998.LFR", 0o100664, abs(hash(reply)) % 2**32)]
        else:
            emu.shell_overrides[command] = reply.encode("utf-8", "replace")
        try:
            info = cam.info()
            assert info.shots_remaining is None or isinstance(info.shots_remaining, int)
            assert info.battery_percent is None or math.isfinite(info.battery_percent)
            got = cam.capture()
            assert got.data == emu.card.files[got.camera_path][0]
            outcomes["ok"] += 1
        except CameraError as e:
            assert str(e)
            outcomes["camera_error"] += 1
            if not cam.connected:
                cam.connect()

    with cam:
        case()
    assert sum(outcomes.values()) >= 30, outcomes
