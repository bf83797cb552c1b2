"""Illum driver through the full stack: IllumCamera -> adb-shell -> UsbAdbTransport -> pyusb ->
fake pyusb backend -> ADB device emulator (written from the protocol spec, not adb-shell)."""

from __future__ import annotations

import io
import itertools
import tarfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from drivers.clock import ManualClock
from drivers.errors import (
    CameraAuthRejected,
    CameraDisconnected,
    CameraError,
    CameraNotFound,
    CameraPermissionDenied,
    CaptureTimeout,
    CardFull,
    CorruptCapture,
    DownloadInterrupted,
)
from drivers.illum.camera import IllumCamera, IllumSettings, UsbBusOverride
from drivers.registry import CAMERAS, BuildContext
from drivers.settings import ExposureSettings
from rlff.lytro.container import read_lfr
from rlff.lytro.container_write import write_lfr
from sim.emulators.adb_emulator import AdbDeviceEmulator, make_illum_usb
from sim.emulators.fake_usb import FakeUsbBackend, FakeUsbDevice

FAST = dict(usb_timeout_s=0.02, command_timeout_s=0.5, auth_timeout_s=0.3,
            download_stall_timeout_s=0.3, capture_timeout_s=0.4)


@pytest.fixture(scope="module")
def adb_key(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from adb_shell.auth.keygen import keygen

    path = tmp_path_factory.mktemp("adbkey") / "adbkey"
    keygen(str(path))
    return path


def lfr_maker() -> Callable[[], bytes]:
    """Each call returns a different valid LFR (~70 kB raw image, several sync DATA chunks)."""
    counter = itertools.count(1)

    def make() -> bytes:
        n = next(counter)
        raw = bytes((i * n + n) % 251 for i in range(70_000))
        return write_lfr(raw, {"image": {"width": 350, "height": 200}, "shot": n})
    return make


def rig(adb_key: Path, *, authorized: bool = True, others: list[FakeUsbDevice] | None = None,
        **emu_kwargs: Any) -> tuple[FakeUsbBackend, FakeUsbDevice, AdbDeviceEmulator]:
    keys = [adb_key.with_name("adbkey.pub").read_bytes()] if authorized else []
    return make_illum_usb(lfr_maker(), other_devices=others, authorized_keys=keys, **emu_kwargs)


def camera(backend: FakeUsbBackend, key: Path, clock: ManualClock | None = None,
           **overrides: Any) -> IllumCamera:
    settings = IllumSettings(type="illum", adb_key_path=str(key), **{**FAST, **overrides})
    return IllumCamera(settings, clock or ManualClock(), usb_backend=backend)


# ---- connect and auth ---------------------------------------------------------------------
def test_connect_with_known_key_sets_up_camera_and_reports_info(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key, accept_new_keys=False)
    with camera(backend, adb_key) as cam:
        assert emu.auth_prompts == 0
        assert emu.model["InactivityTimeoutSeconds"] == "0"
        assert emu.model["exposureMode"] == "EXPOSURE_MANUAL"
        assert emu.model["iso"] == "100"
        info = cam.info()
    assert info.serial == "B5151500001"
    assert info.battery_percent == 87.0
    assert info.firmware == emu.firmware
    assert info.shots_remaining == emu.card.shots_remaining() > 0


def test_unknown_key_is_offered_once_and_then_remembered(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key, authorized=False, accept_new_keys=True)
    with camera(backend, adb_key):
        assert emu.auth_prompts == 1
    with camera(backend, adb_key):
        assert emu.auth_prompts == 1  # signature accepted, no new prompt


def test_rejected_key_raises_auth_rejected(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key, authorized=False, accept_new_keys=False)
    cam = camera(backend, adb_key)
    with pytest.raises(CameraAuthRejected, match="Allow USB debugging"):
        cam.connect()
    assert emu.auth_prompts == 1 and not cam.connected


def test_missing_key_is_generated_on_first_use(adb_key: Path, tmp_path: Path) -> None:
    backend, _, emu = rig(adb_key, authorized=False, accept_new_keys=True)
    key = tmp_path / "new" / "adbkey"
    with camera(backend, key):
        pass
    assert key.is_file() and key.with_name("adbkey.pub").is_file()
    assert key.stat().st_mode & 0o077 == 0
    assert emu.auth_prompts == 1


# ---- USB errors -----------------------------------------------------------------------------
def test_not_found_lists_the_devices_seen(adb_key: Path) -> None:
    mouse = FakeUsbDevice(0x046D, 0xC077, manufacturer="Logitech", product="USB Optical Mouse",
                          interface_class=(3, 1, 2), function=None)
    backend = FakeUsbBackend([mouse])
    with pytest.raises(CameraNotFound) as err:
        camera(backend, adb_key).connect()
    assert "046d:c077" in str(err.value) and "Logitech" in str(err.value)
    assert "24cf" in str(err.value)


def test_permission_denied_mentions_udev(adb_key: Path) -> None:
    backend, dev, _ = rig(adb_key)
    dev.permission_denied = True
    with pytest.raises(CameraPermissionDenied, match="udev"):
        camera(backend, adb_key).connect()


def test_serial_filter_picks_the_right_camera(adb_key: Path) -> None:
    backend, dev_a, _ = rig(adb_key, serial="B5151500001")
    _, dev_b, emu_b = rig(adb_key, serial="B5151500002")
    dev_b.address = 9
    backend.devices.append(dev_b)
    with camera(backend, adb_key, serial="B5151500002") as cam:
        assert cam.info().serial == "B5151500002"
        assert emu_b.shell_log  # the second camera got the commands
    with pytest.raises(CameraNotFound, match="B5151500009"):
        camera(backend, adb_key, serial="B5151500009").connect()


def test_unplugged_camera_raises_disconnected(adb_key: Path) -> None:
    backend, dev, _ = rig(adb_key)
    cam = camera(backend, adb_key)
    cam.connect()
    dev.unplug()
    with pytest.raises(CameraDisconnected):
        cam.info()
    cam.disconnect()
    dev.replug()
    with camera(backend, adb_key) as again:
        assert again.info().serial == "B5151500001"


# ---- capture --------------------------------------------------------------------------------
def test_capture_downloads_identical_bytes_through_the_full_stack(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    clock = ManualClock()
    progress: list[tuple[str, int, int]] = []
    with camera(backend, adb_key, clock=clock) as cam:
        cam.progress = lambda path, done, total: progress.append((path, done, total))
        first = cam.capture()
        clock.advance(1.5)
        second = cam.capture()
    path1 = "/storage/sdcard1/DCIM/100PHOTO/IMG_0001.LFR"
    assert first.camera_path == path1 and first.filename == "IMG_0001.LFR"
    assert first.data == emu.card.files[path1][0]
    assert second.data == emu.card.files["/storage/sdcard1/DCIM/100PHOTO/IMG_0002.LFR"][0]
    assert first.data != second.data
    assert read_lfr(second.data).json(read_lfr(second.data).names()[1]) is not None
    assert second.exposure_host_monotonic_ns - first.exposure_host_monotonic_ns == 1_500_000_000
    assert first.info["download_attempts"] == 1
    assert progress[-1][1] == progress[-1][2] == len(second.data)
    assert emu.shell_log.count("lyt captureBlocking 0") == 2


def test_delete_after_download_removes_the_file(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, delete_after_download=True) as cam:
        shot = cam.capture()
    assert shot.camera_path not in emu.card.files
    assert shot.info["deleted_from_card"] is True


def test_new_photo_folder_is_found(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    emu.files_per_folder = 1
    with camera(backend, adb_key) as cam:
        cam.capture()
        shot = cam.capture()
    assert shot.camera_path == "/storage/sdcard1/DCIM/200PHOTO/IMG_0001.LFR"


def test_apply_settings_sends_model_commands(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        cam.apply_settings(ExposureSettings(mode="shutter_priority", shutter_s=0.004,
                                            ev_bias=-1.0, focus_step=800, zoom_step=1522))
        assert emu.model["exposureMode"] == "EXPOSURE_SHUTTER_PRIORITY"
        assert float(emu.model["shutterSpeed"]) == pytest.approx(0.004)
        assert float(emu.model["ExposureCompensation"]) == -1.0
        assert float(emu.model["focusPos"]) == pytest.approx(800 / 1645, abs=1e-6)
        assert float(emu.model["zoomPos"]) == pytest.approx(1.0)
        with pytest.raises(CameraError, match="focusPos"):
            cam.apply_settings(ExposureSettings(focus_step=5000))


def test_capture_timeout_then_camera_still_usable(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        emu.hang_next_capture = True
        with pytest.raises(CaptureTimeout):
            cam.capture()
        assert cam.capture().filename == "IMG_0001.LFR"


def test_download_interrupted_then_retried(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        emu.stall_download_after_bytes = 20_000
        shot = cam.capture()
    assert shot.info["download_attempts"] == 2
    assert shot.data == emu.card.files[shot.camera_path][0]


def test_download_interrupted_without_retries_raises(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, download_retries=0) as cam:
        emu.stall_download_after_bytes = 20_000
        with pytest.raises(DownloadInterrupted, match="still on the card"):
            cam.capture()


def test_unplug_during_download_raises_disconnected(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        emu.unplug_during_download_after_bytes = 10_000
        with pytest.raises(CameraDisconnected, match="no longer on USB"):
            cam.capture()


def test_corrupt_file_on_card_raises_corrupt_capture(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key, download_retries=1) as cam:
        emu.corrupt_next_capture = True
        with pytest.raises(CorruptCapture, match="SHA-1"):
            cam.capture()


def test_card_full_raises_before_capturing(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    with camera(backend, adb_key) as cam:
        emu.card.full = True
        with pytest.raises(CardFull, match="full"):
            cam.capture()
    assert "lyt captureBlocking 0" not in emu.shell_log


# ---- calibration and registry ---------------------------------------------------------------
def test_calibration_archive_is_a_tar_of_the_calibration_files(adb_key: Path) -> None:
    backend, _, emu = rig(adb_key)
    emu.add_calibration({"caldata/MOD_0000.RAW": bytes(range(200)) * 50,
                         "caldata/MOD_0000.TXT": b'{"exposure": 1}'})
    with camera(backend, adb_key) as cam:
        archive = cam.calibration_archive()
    assert archive is not None
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        names = set(tar.getnames())
        raw = tar.extractfile("caldata/MOD_0000.RAW")
        assert raw is not None and raw.read() == bytes(range(200)) * 50
    assert {"caldata/MOD_0000.RAW", "caldata/MOD_0000.TXT", "unit_info.json"} <= names


def test_calibration_archive_none_when_absent(adb_key: Path) -> None:
    backend, _, _ = rig(adb_key)
    with camera(backend, adb_key, calibration_dirs=("/nowhere", "/also/missing")) as cam:
        assert cam.calibration_archive() is None


def test_registry_builds_the_illum_with_a_simulated_bus(adb_key: Path) -> None:
    backend, _, _ = rig(adb_key)
    settings = IllumSettings(type="illum", adb_key_path=str(adb_key), **FAST)
    ctx = BuildContext(clock=ManualClock(), shared=(UsbBusOverride(backend),))
    cam = CAMERAS.build(settings, ctx)
    assert isinstance(cam, IllumCamera)
    with cam:
        assert cam.capture().filename == "IMG_0001.LFR"
