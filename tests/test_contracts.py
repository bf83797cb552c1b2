"""Contract tests: every implementation of a hardware role honours the same interface.

Cameras: the fake camera and the real Illum driver (against the ADB device emulator on a fake
USB bus). Sync boxes: "none" and the real serial driver (against a fake box on a pty). Arms: the
fake arm (the UR driver against the UR controller emulator is added when its emulator is
importable; see tests/test_ur_arm.py for its own protocol tests).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from acquisition.config import parse_config
from drivers.base import Arm, LightFieldCamera, SyncBox
from drivers.clock import ManualClock, SystemClock
from drivers.errors import NotConnectedError, WorkspaceViolation
from drivers.registry import ARMS, CAMERAS, SYNC_BOXES, BuildContext
from rlff.geometry import Pose
from rlff.lytro.container import read_lfr
from tests.conftest import sim_config


# ---- cameras --------------------------------------------------------------------------------
@contextmanager
def fake_camera(tmp_path) -> Iterator[LightFieldCamera]:
    from acquisition.hardware import build_hardware

    config = parse_config(sim_config(tmp_path))
    arm, camera, _ = build_hardware(config, ManualClock())
    with arm:
        arm.move_to(config.poses()[0])
        yield camera


@contextmanager
def illum_on_emulator(tmp_path) -> Iterator[LightFieldCamera]:
    from acquisition.hardware import build_hardware

    cfg = sim_config(tmp_path, camera=None)
    cfg["camera"] = {"type": "illum", "adb_key_path": str(tmp_path / "key" / "adbkey"),
                     "usb_timeout_s": 0.02, "capture_timeout_s": 2.0}
    cfg["emulate"] = {"illum_usb": True}
    config = parse_config(cfg)
    arm, camera, _ = build_hardware(config, ManualClock())
    with arm:
        arm.move_to(config.poses()[0])
        yield camera


CAMERA_IMPLEMENTATIONS = {"sim": fake_camera, "illum-on-adb-emulator": illum_on_emulator}


@pytest.fixture(params=sorted(CAMERA_IMPLEMENTATIONS))
def camera_factory(request):
    return CAMERA_IMPLEMENTATIONS[request.param]


def test_camera_refuses_capture_before_connect(camera_factory, tmp_path):
    with camera_factory(tmp_path) as camera, pytest.raises(NotConnectedError):
        camera.capture()


def test_camera_captures_a_verified_lfr_with_timestamps(camera_factory, tmp_path):
    with camera_factory(tmp_path) as camera, camera:
        camera.apply_settings(camera.settings.exposure)
        info = camera.info()
        assert info.serial and info.model
        first, second = camera.capture(), camera.capture()
        for cap in (first, second):
            assert cap.filename.upper().endswith(".LFR")
            read_lfr(cap.data, verify=True)  # every container SHA-1 matches
            assert cap.exposure_host_wall_ns > 0
        assert second.exposure_host_monotonic_ns >= first.exposure_host_monotonic_ns
        assert first.filename != second.filename


def test_camera_provides_calibration_white_images(camera_factory, tmp_path):
    import io
    import tarfile

    with camera_factory(tmp_path) as camera, camera:
        archive = camera.calibration_archive()
        assert archive is not None
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            names = tar.getnames()
        assert any(n.endswith(".RAW") for n in names) and any(n.endswith(".TXT") for n in names)


def test_camera_disconnect_is_idempotent(camera_factory, tmp_path):
    with camera_factory(tmp_path) as camera:
        camera.connect()
        camera.disconnect()
        camera.disconnect()
        assert not camera.connected


# ---- sync boxes -----------------------------------------------------------------------------
@contextmanager
def null_box(tmp_path) -> Iterator[SyncBox]:
    config = parse_config(sim_config(tmp_path))
    yield SYNC_BOXES.build(config.sync, BuildContext(clock=ManualClock()))


@contextmanager
def serial_box_on_pty(tmp_path) -> Iterator[SyncBox]:
    from drivers.sync_box.box import SerialSyncSettings
    from sim.emulators.fake_sync_box import FakeSyncBox

    clock = SystemClock()
    with FakeSyncBox(clock=clock, offset_us=2.5e6, drift_ppm=100) as box:
        settings = SerialSyncSettings(type="serial", port=box.port, boot_wait_s=0.5,
                                      ping_count=6)
        yield SYNC_BOXES.build(settings, BuildContext(clock=clock))


SYNC_IMPLEMENTATIONS = {"none": null_box, "serial-on-pty": serial_box_on_pty}


@pytest.mark.parametrize("name", sorted(SYNC_IMPLEMENTATIONS))
def test_sync_box_contract(name, tmp_path):
    with SYNC_IMPLEMENTATIONS[name](tmp_path) as box:
        with box:
            box.arm_trigger()
            t = box.exposure_time_ns(timeout_s=0.2)
            assert t is None or isinstance(t, int)
        assert not box.connected


# ---- arms -----------------------------------------------------------------------------------
def _arm_settings(tmp_path, **arm: Any):
    return parse_config(sim_config(tmp_path, arm=arm)).arm


@contextmanager
def fake_arm(tmp_path) -> Iterator[Arm]:
    yield ARMS.build(_arm_settings(tmp_path), BuildContext(clock=ManualClock()))


ARM_IMPLEMENTATIONS = {"sim": fake_arm}
try:  # the real UR driver against the UR controller emulator, when it is available
    from tests.ur_fixtures import ur_arm_on_emulator

    ARM_IMPLEMENTATIONS["ur-on-emulator"] = ur_arm_on_emulator
except ImportError:
    pass


@pytest.fixture(params=sorted(ARM_IMPLEMENTATIONS))
def arm_factory(request):
    return ARM_IMPLEMENTATIONS[request.param]


def test_arm_refuses_motion_before_connect(arm_factory, tmp_path):
    with arm_factory(tmp_path) as arm, pytest.raises(NotConnectedError):
        arm.move_to(Pose.from_rotvec(0.4, 0.0, 0.6, np.pi, 0, 0))


def test_arm_moves_and_reports_the_pose_with_controller_time(arm_factory, tmp_path):
    with arm_factory(tmp_path) as arm, arm:
        target = Pose.from_rotvec(0.42, 0.03, 0.55, np.pi, 0, 0)
        samples = []
        final = arm.move_to(target, on_state=samples.append)
        assert final.pose.is_close(target, tol_m=2e-3, tol_rad=5e-3)
        assert not final.moving
        assert len(samples) >= 2
        times = [s.controller_time_s for s in samples]
        assert times == sorted(times) and times[-1] > times[0]


def test_arm_refuses_targets_outside_the_workspace(arm_factory, tmp_path):
    with arm_factory(tmp_path) as arm, arm:
        before = arm.state().pose
        with pytest.raises(WorkspaceViolation, match="workspace"):
            arm.move_to(Pose.from_rotvec(0.4, 0.0, 1.5, np.pi, 0, 0))
        assert arm.state().pose.is_close(before, tol_m=1e-6, tol_rad=1e-6)
        # settings that skipped validation (model_copy) are still refused at run time
        arm.settings = arm.settings.model_copy(update={"speed_m_s": 5.0})
        with pytest.raises(WorkspaceViolation, match="speed"):
            arm.move_to(Pose.from_rotvec(0.41, 0.0, 0.6, np.pi, 0, 0))


def test_arm_context_exit_stops_and_disconnects(arm_factory, tmp_path):
    with arm_factory(tmp_path) as arm:
        with pytest.raises(RuntimeError), arm:
            arm.start_move(Pose.from_rotvec(0.4, 0.2, 0.6, np.pi, 0, 0))
            raise RuntimeError("operator error mid-move")
        assert not arm.connected


def test_registries_know_every_backend_type():
    import acquisition.backends  # noqa: F401  (importing it registers every backend)

    assert {"sim", "ur"} <= set(ARMS.types())
    assert {"sim", "illum"} <= set(CAMERAS.types())
    assert {"none", "serial"} <= set(SYNC_BOXES.types())
