"""A stateful simulated light-field camera implementing :class:`drivers.base.LightFieldCamera`.

Two sources of pictures:

- ``render``: the simulated world seen from the arm's true pose (:class:`sim.fakes.rig.SimRig`),
  through the lenslet forward model, as a real LFR file.
- ``replay``: the LFR files of an earlier session MCAP (each served when the arm is at the pose
  it was recorded at) or of a folder of ``*.LFR`` files (served in name order).

It enforces what the real camera does (no capture before ``connect``, a picture takes its
exposure + transfer time on the injected clock, downloads are checked with the container's
SHA-1s) and injects faults by capture number: timeout, USB disconnect, corrupted file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from drivers.base import CameraInfo, CapturedFile, LightFieldCamera
from drivers.clock import Clock
from drivers.errors import (
    CameraDisconnected,
    CameraError,
    CaptureTimeout,
    CorruptCapture,
    NotConnectedError,
)
from drivers.registry import CAMERAS, BuildContext
from drivers.settings import CameraSettings, ExposureSettings, StrictModel
from rlff.lytro.container import LfrFormatError, read_lfr
from sim.fakes.rig import SimRig


class CameraFaultSpec(StrictModel):
    """Inject a fault into capture number ``at_capture`` (0-based, counting every attempt)."""

    at_capture: int = Field(ge=0, le=1_000_000)
    kind: Literal["timeout", "disconnect", "corrupt"]


class SimCameraSettings(CameraSettings):
    type: Literal["sim"] = "sim"
    source: Literal["render", "replay"] = "render"
    replay_path: Path | None = Field(None, description="session .mcap or folder of .LFR files")
    replay_tolerance_m: float = Field(0.002, gt=0, le=1.0,
                                      description="pose match for MCAP replay")
    serial: str = Field("SIM0000001", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    exposure_latency_s: float = Field(0.05, ge=0, le=600,
                                      description="trigger to picture ready")
    transfer_rate_mb_s: float = Field(40.0, gt=0, le=100_000,
                                     description="simulated USB download rate")
    faults: list[CameraFaultSpec] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _replay_needs_path(self) -> SimCameraSettings:
        if self.source == "replay":
            if self.replay_path is None:
                raise ValueError("source 'replay' needs replay_path (a session .mcap or a "
                                 "folder of .LFR files)")
            if not self.replay_path.exists():
                raise ValueError(f"replay_path {self.replay_path} does not exist")
        return self


class FakeCamera(LightFieldCamera):
    settings: SimCameraSettings

    def __init__(self, settings: SimCameraSettings, clock: Clock, rig: SimRig | None = None
                 ) -> None:
        super().__init__(settings, clock)
        self._rig = rig
        self._captures = 0
        self._unplugged = False
        self._replay: _Replay | None = None
        if settings.source == "render" and rig is None:
            raise CameraError("the simulated camera in 'render' mode needs the simulated rig")

    def connect(self) -> None:
        # A real camera re-enumerates after a replug; so does this one.
        self._unplugged = False
        if self.settings.source == "replay" and self._replay is None:
            self._replay = _Replay.load(self.settings.replay_path)  # type: ignore[arg-type]
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    def _send_exposure(self, exposure: ExposureSettings) -> None:
        self._check()

    def info(self) -> CameraInfo:
        self._check()
        return CameraInfo(model="Simulated Lytro Illum", serial=self.settings.serial,
                          firmware="sim", battery_percent=100.0,
                          shots_remaining=max(0, 4000 - self._captures))

    def capture(self, timeout_s: float | None = None) -> CapturedFile:
        self._check()
        index = self._captures
        self._captures += 1
        fault = next((f.kind for f in self.settings.faults if f.at_capture == index), None)
        timeout = timeout_s or self.settings.capture_timeout_s
        if fault == "timeout":
            self.clock.sleep(timeout)
            raise CaptureTimeout(f"no picture within {timeout:.1f} s (simulated)")
        if fault == "disconnect":
            self._unplugged = True
            self._connected = False
            raise CameraDisconnected("camera went away during capture (simulated USB unplug); "
                                     "reconnect it")
        self.clock.sleep(self.settings.exposure_latency_s)
        exposed_mono, exposed_wall = self.clock.monotonic_ns(), self.clock.wall_ns()
        filename, data = self._picture(index)
        self.clock.sleep(len(data) / (self.settings.transfer_rate_mb_s * 1e6))
        if fault == "corrupt":
            corrupted = bytearray(data)
            corrupted[len(corrupted) // 2] ^= 0xFF
            data = bytes(corrupted)
        try:
            read_lfr(data, verify=True)
        except LfrFormatError as e:
            raise CorruptCapture(f"{filename} failed its integrity check: {e}") from e
        return CapturedFile(filename=filename, data=data,
                            exposure_host_monotonic_ns=exposed_mono,
                            exposure_host_wall_ns=exposed_wall,
                            camera_path=f"/storage/sdcard1/DCIM/100PHOTO/{filename}",
                            info={"serial": self.settings.serial, "source": self.settings.source})

    def calibration_archive(self) -> bytes | None:
        if self.settings.source == "replay":
            return self._replay.calibration if self._replay else None
        from sim.world.simworld import SimWorldError

        try:
            return self._rig.world.calibration_archive()  # type: ignore[no-any-return]
        except SimWorldError:  # this world has no lenslet model, hence no white images
            return None

    def _picture(self, index: int) -> tuple[str, bytes]:
        filename = f"IMG_{index + 1:04d}.LFR"
        if self._replay is not None:
            return self._replay.picture(index, self._rig.camera_pose if self._rig else None,
                                        self.settings.replay_tolerance_m)
        pose = self._rig.camera_pose
        if pose is None:
            raise CameraError("the simulated arm has not reported a pose yet")
        return filename, self._rig.world.capture_lfr(pose, serial=self.settings.serial,
                                                     frame_index=index)

    def _check(self) -> None:
        if self._unplugged:
            raise CameraDisconnected("camera is unplugged; reconnect it")
        if not self._connected:
            raise NotConnectedError("FakeCamera: call connect() first")


class _Replay:
    """Recorded pictures: with poses (from a session MCAP) or in order (from a folder)."""

    def __init__(self, items: list[tuple[str, bytes, np.ndarray | None]],
                 calibration: bytes | None) -> None:
        if not items:
            raise CameraError("nothing to replay: no LFR files found")
        self.items = items
        self.calibration = calibration

    @staticmethod
    def load(path: Path) -> _Replay:
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in (".lfr", ".lfp"))
            return _Replay([(p.name, p.read_bytes(), None) for p in files], None)
        from rlff import session as sf

        session = sf.read_session(path)
        items = []
        for c in session.good_captures:
            pose = c.measured_pose
            items.append((str(c.event.get("filename") or Path(c.attachment).name),
                          session.attachment(c.attachment),
                          None if pose is None else pose.translation_m))
        calibration = (session.attachment(sf.CALIBRATION_ATTACHMENT)
                       if sf.CALIBRATION_ATTACHMENT in session.attachment_names else None)
        return _Replay(items, calibration)

    def picture(self, index: int, pose: Any, tolerance_m: float) -> tuple[str, bytes]:
        if pose is None or self.items[0][2] is None:
            if index >= len(self.items):
                raise CameraError(f"replay exhausted after {len(self.items)} pictures")
            name, data, _ = self.items[index]
            return name, data
        dists = [float(np.linalg.norm(p - pose.translation_m)) for _, _, p in self.items]
        best = int(np.argmin(dists))
        if dists[best] > tolerance_m:
            raise CameraError(f"no recorded picture within {tolerance_m * 1e3:.1f} mm of the "
                              f"current pose (nearest {dists[best] * 1e3:.1f} mm)")
        name, data, _ = self.items[best]
        return name, data


@CAMERAS.register("sim", SimCameraSettings)
def _build(settings: SimCameraSettings, ctx: BuildContext) -> FakeCamera:
    return FakeCamera(settings, ctx.clock, ctx.get(SimRig))
