"""Driver hardening (issue 13 items 5, 6, 11, 12, 19): hostile device replies become typed
driver errors, shell arguments are quoted, device names match exactly, downloads are capped."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.clock import ManualClock
from drivers.errors import CameraError, CardFull, DownloadInterrupted, SyncBoxError
from drivers.illum.camera import IllumSettings, shell_command
from drivers.sync_box.box import SerialSyncBox, SerialSyncSettings, fit_clock
from tests.test_illum import adb_key, camera, rig  # noqa: F401 - adb_key is a fixture

MS = 1_000_000


# ---- sync box (items 5 and 12) --------------------------------------------------------------
def _sync(port: str, clock: Any, **overrides: Any) -> SerialSyncBox:
    s = SerialSyncSettings(type="serial", port=port, boot_wait_s=0.1, reply_timeout_s=0.2,
                           ping_count=4, **overrides)
    return SerialSyncBox(s, clock)


def _mangle_pings(reply: str):
    """Replace the box counter in every ping reply by ``reply``."""
    def mangle(line: str) -> str:
        parts = line.split()
        if parts and parts[0] == "P" and len(parts) == 3:
            return f"P {parts[1]} {reply}"
        return line
    return mangle


@pytest.mark.parametrize("reply", ["-5", "abc", "5 6", str(10**30), "1e9", "0x10", ""])
def test_garbage_ping_replies_raise_sync_box_error(box_factory: Any, reply: str) -> None:
    clock = ManualClock()
    box = box_factory(clock)
    box.mangle = _mangle_pings(reply)
    with pytest.raises(SyncBoxError):
        _sync(box.port, clock).connect()


def test_negative_box_times_never_reach_a_clock_fit(box_factory: Any) -> None:
    clock = ManualClock()
    box = box_factory(clock)
    sync = _sync(box.port, clock)
    with sync:
        box.mangle = lambda line: (f"P {line.split()[1]} -{line.split()[2]}"
                                   if line.startswith("P ") else line)
        with pytest.raises(SyncBoxError):
            sync.resync()


def test_garbage_trigger_ack_raises_sync_box_error(box_factory: Any) -> None:
    clock = ManualClock()
    box = box_factory(clock)
    sync = _sync(box.port, clock)
    with sync:
        box.mangle = lambda line: "OK T notanumber" if line.startswith("OK T") else line
        with pytest.raises(SyncBoxError, match="OK T"):
            sync.trigger()


def test_garbage_flash_lines_are_ignored(box_factory: Any) -> None:
    clock = ManualClock()
    box = box_factory(clock)
    sync = _sync(box.port, clock)
    with sync:
        sync.arm_trigger()
        box._send("F -12")
        box._send("F " + str(10**30))
        box._send("F abc")
        assert sync.exposure_time_ns(timeout_s=0.1) is None


@pytest.mark.parametrize("drift_ppm", [5_000.0, -2_000.0])
def test_clock_fit_outside_physical_bounds_is_refused(box_factory: Any, drift_ppm: float) -> None:
    clock = ManualClock()
    box = box_factory(clock, drift_ppm=drift_ppm)
    sync = _sync(box.port, clock, ping_interval_s=0.5)
    with pytest.raises(SyncBoxError, match="ppm"):
        sync.connect()


def test_fit_clock_rejects_unphysical_slopes_and_residuals() -> None:
    host = np.arange(8) * 100_000 * MS  # a ping every 100 s
    box = np.arange(8) * 100_000_000
    rtt = np.full(8, 100_000)
    good = fit_clock(box, host, rtt)
    assert abs(good.drift_ppm) < 1e-6
    with pytest.raises(SyncBoxError, match="ppm"):
        fit_clock(box[::-1].copy(), host, rtt)  # box clock runs backwards
    with pytest.raises(SyncBoxError, match="ppm"):
        fit_clock(box * 2, host, rtt)  # twice as fast
    with pytest.raises(SyncBoxError, match="negative"):
        fit_clock(box - 10**9, host, rtt)
    noisy = box + np.array([0, 9000, -9000, 9000, -9000, 9000, -9000, 0])
    with pytest.raises(SyncBoxError, match="residual"):
        fit_clock(noisy, host, rtt)
    assert fit_clock(noisy, host, rtt, max_residual_ns=20e6).pings_used == 8


def test_settings_bound_the_sync_box() -> None:
    for bad in ({"pulse_offset_us": float("nan")}, {"ping_count": True},
                {"reply_timeout_s": 1e308}, {"baud": 10**12}):
        with pytest.raises(ValidationError):
            SerialSyncSettings(type="serial", port="/dev/ttyACM0", **bad)


# ---- Illum over ADB (items 6, 11, 19) -------------------------------------------------------
@pytest.mark.parametrize("root", [
    "/storage/sdcard1/DCIM;touch${IFS}/PWNED;", "/storage/sdcard1/DCIM\n", "DCIM",
    "/storage/../../etc", "/storage/sd card", "/storage/$(reboot)", "/a'b",
])
def test_dcim_root_is_validated_strictly(root: str) -> None:
    with pytest.raises(ValidationError, match="dcim_root"):
        IllumSettings(type="illum", dcim_root=root)


def test_calibration_dirs_are_validated_strictly() -> None:
    with pytest.raises(ValidationError, match="calibration_dirs"):
        IllumSettings(type="illum", calibration_dirs=("/unitdata;rm -rf /",))


def test_shell_arguments_are_quoted() -> None:
    assert shell_command("rm", "/a/IMG_0001.LFR") == "rm /a/IMG_0001.LFR"
    assert shell_command("rm", "/a;touch /PWNED") == "rm '/a;touch /PWNED'"
    assert shell_command("model", "set", "iso", 100) == "model set iso 100"


def test_rm_after_download_is_quoted_and_exact(adb_key: Path) -> None:  # noqa: F811
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, delete_after_download=True) as cam:
        cam.capture()
    rm = [c for c in emu.shell_log if c.startswith("rm")]
    assert rm == ["rm /storage/sdcard1/DCIM/100PHOTO/IMG_0001.LFR"]


def test_device_names_with_a_trailing_newline_are_ignored(adb_key: Path) -> None:  # noqa: F811
    backend, _, emu = rig(adb_key)
    emu.card.dirs.add("/storage/sdcard1/DCIM/100PHOTO\n")
    emu.card.put("/storage/sdcard1/DCIM/100PHOTO\n/IMG_0005.LFR", b"x" * 10, 0)
    emu.card.dirs.add("/storage/sdcard1/DCIM/100PHOTO")
    with camera(backend, adb_key) as cam:
        before = cam.list_pictures()
        assert not any("\n" in p for p in before)
        original = emu._capture

        def capture_and_plant() -> bytes:
            out = original()
            emu.card.put("/storage/sdcard1/DCIM/100PHOTO/IMG_9999.LFR\n", b"evil" * 100, 0)
            return out
        emu._capture = capture_and_plant  # type: ignore[method-assign]
        got = cam.capture()
    assert got.camera_path == "/storage/sdcard1/DCIM/100PHOTO/IMG_0001.LFR"
    assert got.data == emu.card.files[got.camera_path][0]


@pytest.mark.parametrize(("reply", "expected"), [
    ("shotsremaining: -5", -5), ("shotsremaining: 12", 12), ("shotsremaining: lots", None),
])
def test_shots_remaining_sign_is_kept(adb_key: Path, reply: str,  # noqa: F811
                                      expected: int | None) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        emu.shell_overrides["state get shotsremaining"] = reply.encode() + b"\n"
        assert cam.info().shots_remaining == expected
        if expected is not None and expected <= 0:
            with pytest.raises(CardFull):
                cam.capture()


def test_oversized_download_is_cut_at_the_announced_size(adb_key: Path) -> None:  # noqa: F811
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, download_retries=0) as cam:
        emu.oversize_next_download_bytes = 5_000_000
        t0 = time.perf_counter()
        with pytest.raises(DownloadInterrupted, match="more than"):
            cam.capture()
    assert time.perf_counter() - t0 < 10.0


def test_endless_download_is_cut(adb_key: Path) -> None:  # noqa: F811
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, download_retries=0) as cam:
        emu.endless_next_download = True
        t0 = time.perf_counter()
        with pytest.raises(DownloadInterrupted):
            cam.capture()
    assert time.perf_counter() - t0 < 10.0


def test_download_time_cap_uses_the_announced_size() -> None:
    from drivers.illum.camera import CappedBuffer

    now = [0.0]
    buf = CappedBuffer("/x", size=1000, deadline_s=5.0, clock=lambda: now[0])
    buf.write(b"a" * 500)
    now[0] = 6.0
    with pytest.raises(DownloadInterrupted, match="within"):
        buf.write(b"a" * 10)
    buf2 = CappedBuffer("/x", size=10, deadline_s=5.0, clock=lambda: 0.0)
    with pytest.raises(DownloadInterrupted, match="more than"):
        buf2.write(b"a" * 11)


def test_calibration_directory_loop_terminates(adb_key: Path) -> None:  # noqa: F811
    backend, _, emu = rig(adb_key)
    emu.add_calibration({"MOD_0000.RAW": b"r" * 100, "MOD_0000.TXT": b"{}"})
    emu.loop_dirs.add("/unitdata/loop")
    with camera(backend, adb_key) as cam:
        t0 = time.perf_counter()
        with pytest.raises(CameraError, match="loop"):
            cam.calibration_archive()
    assert time.perf_counter() - t0 < 20.0
