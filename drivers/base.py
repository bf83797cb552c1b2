"""One small interface per hardware role: :class:`Arm`, :class:`LightFieldCamera`, :class:`SyncBox`.

Real drivers (``drivers/``) and fakes (``sim/``) implement these; the orchestrator knows
nothing else. All three are context managers: leaving the ``with`` block, normally or by an
exception or Ctrl-C, stops the arm and disconnects.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Self

import numpy as np

from drivers.clock import Clock
from drivers.errors import ArmFault, ArmTimeout, NotConnectedError, WorkspaceViolation
from drivers.settings import ArmSettings, CameraSettings, ExposureSettings, SyncSettings
from rlff.geometry import Pose


class _Connectable(ABC):
    _connected: bool = False

    @abstractmethod
    def connect(self) -> None:
        """Open the connection. Blocks until the device answers; raises a DriverError."""

    @abstractmethod
    def disconnect(self) -> None:
        """Close the connection; safe to call twice and after a failure. Never raises."""

    @property
    def connected(self) -> bool:
        return self._connected

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnectedError(f"{type(self).__name__}: call connect() first")

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.disconnect()


# ---- arm ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArmState:
    """One sample of the arm: camera (TCP) pose in the base frame and the three clocks."""

    pose: Pose
    controller_time_s: float
    host_monotonic_ns: int
    host_wall_ns: int
    moving: bool
    robot_mode: str = "running"
    safety_mode: str = "normal"

    @property
    def protective_stopped(self) -> bool:
        return self.safety_mode in ("protective_stop", "emergency_stop")


class Arm(_Connectable):
    """A robot arm that moves the camera (its TCP) to poses in the robot base frame.

    Subclasses implement the primitives ``_send_move``, ``state``, ``stop``; the base class
    adds the safety check and the blocking, polled :meth:`move_to`.
    """

    def __init__(self, settings: ArmSettings, clock: Clock) -> None:
        self.settings = settings
        self.clock = clock
        self.tool_offset = settings.tool_offset.to_pose()

    # primitives ---------------------------------------------------------------------------
    @abstractmethod
    def _send_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        """Start a linear move of the TCP to ``target``; returns at once."""

    @abstractmethod
    def state(self) -> ArmState:
        """Current pose and modes. Raises ArmDisconnected, NotConnectedError."""

    @abstractmethod
    def stop(self) -> None:
        """Decelerate to a stop. Never raises: it is called on every error path."""

    def recover(self) -> None:
        """Clear a protective stop so moves can continue. Raises ArmFault if impossible."""
        raise ArmFault(f"{type(self).__name__} cannot recover from a protective stop")

    # checked, blocking moves --------------------------------------------------------------
    def check_target(self, target: Pose) -> None:
        """Raise WorkspaceViolation if ``target`` or the speed is outside the configured limits.

        Fails closed: NaN anywhere (target, speed, or limits) is refused."""
        problem = self.settings.workspace.violation(target.translation_m)
        if problem is None and not np.all(np.isfinite(target.rotation)):
            problem = "its rotation is not finite"
        if problem:
            raise WorkspaceViolation(f"target {target} refused: {problem}; nothing moved")
        speed = self.settings.speed_m_s
        if not 0 < speed <= self.settings.max_speed_m_s:
            raise WorkspaceViolation(f"speed {speed} m/s is not within (0, max_speed_m_s="
                                     f"{self.settings.max_speed_m_s}]; nothing moved")

    def start_move(self, target: Pose) -> None:
        """Check then start a move; returns at once. Raises WorkspaceViolation, ArmError."""
        self._require_connected()
        self.check_target(target)
        self._send_move(target, self.settings.speed_m_s, self.settings.acceleration_m_s2)

    def move_to(self, target: Pose, timeout_s: float | None = None,
                on_state: Callable[[ArmState], None] | None = None) -> ArmState:
        """Move to ``target`` and block until it is reached, polling the pose stream.

        ``on_state`` receives every polled sample (the recorder logs them). Raises
        WorkspaceViolation before anything moves, ArmTimeout (after stopping the arm) when
        ``timeout_s`` (default ``settings.move_timeout_s``) passes, ArmFault on a safety stop,
        ArmDisconnected when the controller goes away.
        """
        self.start_move(target)
        timeout_ns = round((timeout_s or self.settings.move_timeout_s) * 1e9)
        start = self.clock.monotonic_ns()
        while True:
            st = self.state()
            if on_state is not None:
                on_state(st)
            if st.protective_stopped:
                self.stop()
                raise ArmFault(f"{st.safety_mode} while moving to {target}",
                               kind=st.safety_mode)
            if not st.moving:
                return st
            if self.clock.monotonic_ns() - start > timeout_ns:
                self.stop()
                raise ArmTimeout(f"move to {target} did not finish within "
                                 f"{timeout_ns / 1e9:.1f} s; the arm was stopped")
            self.clock.sleep(self.settings.poll_period_s)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._connected:
            with contextlib.suppress(Exception):
                self.stop()
        self.disconnect()


# ---- camera ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CapturedFile:
    """A picture as downloaded from the camera, bit-exact."""

    filename: str
    data: bytes
    exposure_host_monotonic_ns: int
    exposure_host_wall_ns: int
    camera_path: str = ""
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CameraInfo:
    model: str
    serial: str
    firmware: str = ""
    battery_percent: float | None = None
    shots_remaining: int | None = None


class LightFieldCamera(_Connectable):
    """A light-field camera that captures raw lenslet pictures (LFR files)."""

    def __init__(self, settings: CameraSettings, clock: Clock) -> None:
        self.settings = settings
        self.clock = clock
        self._exposure = settings.exposure

    @property
    def exposure(self) -> ExposureSettings:
        """The exposure settings in force: the config's until :meth:`apply_settings` changes
        them. The camera owns this value; ``connect`` (re)applies it."""
        return self._exposure

    def apply_settings(self, exposure: ExposureSettings) -> None:
        """Send exposure settings to the camera; on success they become :attr:`exposure`.
        Blocks for the device round trips. Raises CameraError."""
        self._send_exposure(exposure)
        self._exposure = exposure

    @abstractmethod
    def _send_exposure(self, exposure: ExposureSettings) -> None:
        """Backend hook: send ``exposure`` to the device. Raises CameraError."""

    @abstractmethod
    def capture(self, timeout_s: float | None = None) -> CapturedFile:
        """Expose, wait for the picture and download it. Blocks up to ``timeout_s``
        (default ``settings.capture_timeout_s``). Raises CaptureTimeout, CameraDisconnected,
        DownloadInterrupted, CorruptCapture, CardFull."""

    @abstractmethod
    def info(self) -> CameraInfo:
        """Model, serial number, battery and shots remaining. Raises CameraError."""

    def calibration_archive(self) -> bytes | None:
        """The camera's white-image calibration data as a tar (``MOD_NNNN.RAW/.TXT``), if the
        backend can provide it; recorded once per session so a session file decodes alone."""
        return None


# ---- sync box -------------------------------------------------------------------------------
class SyncBox(_Connectable):
    """A trigger / flash-sync box that timestamps exposures in host time."""

    def __init__(self, settings: SyncSettings, clock: Clock) -> None:
        self.settings = settings
        self.clock = clock

    @abstractmethod
    def arm_trigger(self) -> None:
        """Prepare for the next exposure (e.g. fire the trigger or open the sync window)."""

    @abstractmethod
    def exposure_time_ns(self, timeout_s: float = 2.0) -> int | None:
        """Host-monotonic time (ns) of the last flash-sync pulse, or None if the box saw
        none within ``timeout_s``. Raises SyncBoxError when the box stops answering."""


class NullSyncBox(SyncBox):
    """``sync.type: none`` — no box; exposure times come from the camera driver."""

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    def arm_trigger(self) -> None:
        return None

    def exposure_time_ns(self, timeout_s: float = 2.0) -> int | None:
        return None
