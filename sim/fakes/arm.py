"""A stateful simulated arm implementing :class:`drivers.base.Arm`.

It integrates each commanded linear move with a trapezoidal velocity profile on the injected
clock, keeps its own controller clock, and enforces the real preconditions (no motion before
``connect``, workspace and speed limits, no motion while protectively stopped). Faults are
injected by move number: a protective stop part-way through a move, a move that never
finishes (timeout), a dropped connection, or ``pose_offset``: from that move on (until the next
move) the arm reports a pose ``offset_m`` away from where the camera really is (a fault the
quality check's geometric verdict must catch). ``camera_mount`` puts the simulated camera
somewhere else in the flange than the configured ``tool_offset`` (a wrong tool offset).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from drivers.base import Arm, ArmState
from drivers.clock import Clock
from drivers.errors import ArmDisconnected, ArmFault
from drivers.motion import distance_at_m, move_duration_s, pose_move_s
from drivers.registry import ARMS, BuildContext
from drivers.settings import ArmSettings, PoseSpec, StrictModel
from rlff.geometry import Pose, rotvec_to_matrix
from sim.fakes.rig import SimRig


class ArmFaultSpec(StrictModel):
    """Inject a fault during move number ``at_move`` (0-based) once ``after_fraction`` of it
    has been travelled."""

    at_move: int = Field(ge=0)
    kind: Literal["protective_stop", "emergency_stop", "timeout", "disconnect", "pose_offset"]
    after_fraction: float = Field(0.5, ge=0, le=1)
    recoverable: bool = True
    offset_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="pose_offset: reported minus true camera position, m")


class SimArmSettings(ArmSettings):
    type: Literal["sim"] = "sim"
    home: PoseSpec | None = Field(
        None, description="start pose; default: workspace centre, camera looking down")
    command_latency_s: float = Field(0.002, ge=0)
    position_noise_m: float = Field(0.0, ge=0, description="repeatability, 1-sigma per axis")
    rotation_noise_rad: float = Field(0.0, ge=0)
    controller_uptime_s: float = Field(3600.0, ge=0, description="controller clock at boot")
    seed: int = 0
    faults: list[ArmFaultSpec] = Field(default_factory=list)
    camera_mount: PoseSpec | None = Field(
        None, description="where the simulated camera really is in the flange frame "
        "(None: at tool_offset); differing from tool_offset simulates a wrong tool offset")


@dataclass
class _Motion:
    start: Pose
    target: Pose
    start_ns: int
    duration_s: float
    distance_m: float
    speed_m_s: float
    acceleration_m_s2: float
    fault: ArmFaultSpec | None

    def fraction_at(self, elapsed_s: float) -> float:
        """Fraction of the path travelled: the translation's trapezoid, stretched in time when
        the rotation is the slower part of the move."""
        if elapsed_s >= self.duration_s:
            return 1.0
        if self.distance_m <= 1e-9:
            return elapsed_s / self.duration_s
        translation_s = move_duration_s(self.distance_m, self.speed_m_s, self.acceleration_m_s2)
        t = elapsed_s * translation_s / self.duration_s
        return distance_at_m(t, self.distance_m, self.speed_m_s,
                             self.acceleration_m_s2) / self.distance_m


class FakeArm(Arm):
    settings: SimArmSettings

    def __init__(self, settings: SimArmSettings, clock: Clock, rig: SimRig | None = None
                 ) -> None:
        super().__init__(settings, clock)
        self._rig = rig
        self._rng = np.random.default_rng(settings.seed)
        home = settings.home.to_pose() if settings.home else Pose(  # tool pointing down
            np.mean([settings.workspace.min_m, settings.workspace.max_m], axis=0),
            rotvec_to_matrix([np.pi, 0.0, 0.0]))
        self._pose = home
        self._report_offset_m = np.zeros(3)
        # true camera = reported TCP @ tool_offset^-1 @ camera_mount
        self._tcp_to_camera = self.tool_offset.inverse() @ settings.camera_mount.to_pose() \
            if settings.camera_mount is not None else None
        self._motion: _Motion | None = None
        self._moves_sent = 0
        self._safety = "normal"
        self._dropped = False
        self._boot_ns = clock.monotonic_ns()
        self._publish(home)

    # connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        self._dropped = False
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    # motion -------------------------------------------------------------------------------
    def _send_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        self._check_link()
        self._advance()
        if self._safety != "normal":
            raise ArmFault(f"cannot move: arm is in {self._safety}; recover first",
                           kind=self._safety)
        actual = self._with_noise(target)
        dist_m, angle_rad = self._pose.distance_to(actual)
        duration = pose_move_s(dist_m, angle_rad, speed_m_s, acceleration_m_s2)
        faults = [f for f in self.settings.faults if f.at_move == self._moves_sent]
        fault = next((f for f in faults if f.kind != "pose_offset"), None)
        offset = next((f.offset_m for f in faults if f.kind == "pose_offset"), (0.0, 0.0, 0.0))
        self._report_offset_m = np.asarray(offset, float)
        start_ns = self.clock.monotonic_ns() + round(self.settings.command_latency_s * 1e9)
        self._motion = _Motion(self._pose, actual, start_ns, duration, dist_m, speed_m_s,
                              acceleration_m_s2, fault)
        self._moves_sent += 1

    def state(self) -> ArmState:
        self._require_connected()
        self._check_link()
        moving = self._advance()
        now = self.clock.monotonic_ns()
        return ArmState(
            pose=Pose(self._pose.translation_m + self._report_offset_m, self._pose.rotation),
            controller_time_s=self.settings.controller_uptime_s + (now - self._boot_ns) / 1e9,
            host_monotonic_ns=now, host_wall_ns=self.clock.wall_ns(), moving=moving,
            robot_mode="running", safety_mode=self._safety)

    def stop(self) -> None:
        if self._motion is not None and not self._dropped:
            self._advance()
            self._motion = None

    def recover(self) -> None:
        self._require_connected()
        if self._safety == "normal":
            return
        if self._safety == "emergency_stop":
            raise ArmFault("emergency stop: release the e-stop and restart the controller",
                           kind="emergency_stop")
        self._safety = "normal"

    # internals ----------------------------------------------------------------------------
    def _check_link(self) -> None:
        if self._dropped:
            raise ArmDisconnected("lost connection to the simulated controller")

    def _advance(self) -> bool:
        """Bring the pose up to the clock; returns True while a move is in progress."""
        m = self._motion
        if m is None:
            return False
        elapsed_s = max(0.0, (self.clock.monotonic_ns() - m.start_ns) / 1e9)
        fraction = m.fraction_at(elapsed_s)
        if m.fault is not None and fraction >= m.fault.after_fraction:
            self._pose = m.start.interpolate(m.target, m.fault.after_fraction)
            self._publish(self._pose)
            return self._trigger(m.fault)
        self._pose = m.start.interpolate(m.target, fraction)
        self._publish(self._pose)
        if fraction >= 1.0:
            self._motion = None
            return False
        return True

    def _trigger(self, fault: ArmFaultSpec) -> bool:
        if fault.kind == "timeout":
            return True  # stalled: never arrives
        self._motion = None
        if fault.kind == "disconnect":
            self._dropped = True
            raise ArmDisconnected("lost connection to the simulated controller mid-move")
        self._safety = fault.kind
        return False

    def _with_noise(self, target: Pose) -> Pose:
        s = self.settings
        if s.position_noise_m == 0 and s.rotation_noise_rad == 0:
            return target
        dt = self._rng.normal(0, s.position_noise_m, 3)
        dr = rotvec_to_matrix(self._rng.normal(0, s.rotation_noise_rad, 3))
        return Pose(target.translation_m + dt, target.rotation @ dr)

    def _publish(self, pose: Pose) -> None:
        if self._rig is not None:
            camera = pose if self._tcp_to_camera is None else pose @ self._tcp_to_camera
            self._rig.camera_pose = camera  # type: ignore[attr-defined]


@ARMS.register("sim", SimArmSettings)
def _build(settings: SimArmSettings, ctx: BuildContext) -> FakeArm:
    return FakeArm(settings, ctx.clock, ctx.get(SimRig))
