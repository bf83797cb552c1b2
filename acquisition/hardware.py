"""Build a session's hardware (arm, camera, sync box) from its config, through the registry."""

from __future__ import annotations

import io
import tarfile

from acquisition.config import SessionConfig
from drivers.base import Arm, LightFieldCamera, SyncBox
from drivers.clock import Clock
from drivers.illum.camera import UsbBusOverride
from drivers.registry import ARMS, CAMERAS, SYNC_BOXES, BuildContext
from sim.emulators.adb_emulator import make_illum_usb
from sim.fakes.rig import SimRig


def build_hardware(config: SessionConfig, clock: Clock) -> tuple[Arm, LightFieldCamera, SyncBox]:
    """Construct (not connect) arm, camera and sync box for a session.

    The simulated backends share one :class:`sim.fakes.rig.SimRig` (the world and the camera's
    true pose); real ones ignore it. With ``emulate.illum_usb`` the real Illum driver is given a
    fake USB bus with an ADB device emulator whose pictures are rendered at the arm's pose.
    """
    shared: list[object] = []
    rig = None
    if "sim" in (config.arm.type, config.camera.type) or config.emulate.illum_usb:
        rig = SimRig(config.scene)
        shared.append(rig)
    arm = ARMS.build(config.arm, BuildContext(clock, tuple(shared)))
    if rig is not None and config.arm.type != "sim":
        rig.pose_source = lambda: arm.state().pose  # a real driver's arm does not publish
    if config.emulate.illum_usb and rig is not None:
        shared.append(_emulated_illum_bus(rig, arm))
    ctx = BuildContext(clock, tuple(shared))
    return arm, CAMERAS.build(config.camera, ctx), SYNC_BOXES.build(config.sync, ctx)


def _emulated_illum_bus(rig: SimRig, arm: Arm) -> UsbBusOverride:
    serial = "SIM0000001"  # the simulated world's white images carry this serial

    def picture() -> bytes:
        pose = rig.camera_pose or arm.state().pose
        return bytes(rig.world.capture_lfr(pose, serial=serial))

    backend, _device, emulator = make_illum_usb(picture, serial=serial)
    with tarfile.open(fileobj=io.BytesIO(rig.world.calibration_archive())) as tar:
        emulator.add_calibration({m.name: tar.extractfile(m).read()  # type: ignore[union-attr]
                                  for m in tar.getmembers() if m.isfile()})
    return UsbBusOverride(backend)
