"""The emulated UR controller's state: TCP motion, safety, registers and the control script.

ur_rtde uploads a URScript (``rtde_control``) that polls RTDE input registers; this module
emulates what that script does rather than interpreting URScript: it reads the command id from
input int register 0 (+ the offset the uploaded script declares), the arguments from input
double registers 0..7 and the ``async`` flag from input int register 1, and answers through
output int register 0 (1 = ready for a command, 2 = done with it) and register 2 (async
operation status: op id in bits 24-30, write count in bits 16-23, running in bit 15).

Motion: moveL moves the TCP on a straight line with a trapezoidal speed profile at the
commanded speed (m/s) and acceleration (m/s^2), the orientation interpolated in proportion;
a pure rotation uses the speed as rad/s. moveJ_IK uses the same straight path but times it in
"joint" units: the larger of the rotation angle and translation / ``JOINT_REACH_M`` at the
commanded rad/s (a real moveJ path is curved; the end pose and timing scale are what matter
here). Joint angles are not modelled (``actual_q`` stays at a fixed home configuration).
All methods are thread-safe; times are controller seconds from :meth:`now`.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from rlff.geometry import Pose, matrix_to_rotvec, rotation_angle_rad, rotvec_to_matrix

JOINT_REACH_M = 0.5
HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
READY, DONE = 1, 2
# commands the script answers at once without the ready/done handshake (servo/speed family)
_REALTIME = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58}
MOVEJ, MOVEJ_IK, MOVEL, SET_TCP, PROTECTIVE_STOP, STOPL, STOPJ = 1, 2, 3, 29, 31, 33, 34
IS_STEADY, STOP_SCRIPT = 47, 255


@dataclass
class Profile:
    """Piecewise-constant-acceleration path parameter ``s(t)``: phases (t0, s0, v0, a)."""

    phases: list[tuple[float, float, float, float]]
    end_t: float

    @staticmethod
    def trapezoid(t0: float, length: float, v: float, a: float) -> Profile:
        if length <= 0 or v <= 0 or a <= 0:
            return Profile([(t0, 0.0, 0.0, 0.0)], t0)
        t_acc = v / a
        if a * t_acc * t_acc >= length:  # triangular: never reaches v
            t_acc = math.sqrt(length / a)
            v = a * t_acc
            cruise = 0.0
        else:
            cruise = (length - a * t_acc * t_acc) / v
        s1 = 0.5 * a * t_acc * t_acc
        return Profile([(t0, 0.0, 0.0, a), (t0 + t_acc, s1, v, 0.0),
                        (t0 + t_acc + cruise, s1 + v * cruise, v, -a)],
                       t0 + 2 * t_acc + cruise)

    def at(self, t: float) -> tuple[float, float]:
        """(s, ds/dt) at time ``t`` (clamped to the profile's end)."""
        t = min(t, self.end_t)
        t0, s0, v0, a = self.phases[0]
        for phase in self.phases:
            if phase[0] <= t:
                t0, s0, v0, a = phase
        dt = max(0.0, t - t0)
        return s0 + v0 * dt + 0.5 * a * dt * dt, max(0.0, v0 + a * dt)


@dataclass
class Motion:
    """A straight move from ``start`` to ``target``; ``length`` is in path units."""

    start: Pose
    target: Pose
    length: float
    profile: Profile
    is_async: bool

    def pose_at(self, t: float) -> tuple[Pose, float]:
        s, v = self.profile.at(t)
        f = 1.0 if self.length <= 0 else min(1.0, s / self.length)
        p = self.start.translation_m + f * (self.target.translation_m - self.start.translation_m)
        rel = self.start.rotation.T @ self.target.rotation
        rot = self.start.rotation @ rotvec_to_matrix(f * matrix_to_rotvec(rel))
        return Pose(p, rot), v

    def decelerate(self, t: float, a: float) -> None:
        """Replace the rest of the profile by a stop at deceleration ``a`` from time ``t``."""
        s, v = self.profile.at(t)
        a = max(a, 1e-6)
        self.profile = Profile([(t, s, v, -a)], t + v / a)


@dataclass
class ControllerState:
    """Everything the RTDE stream reports."""

    tcp_offset: Pose = field(default_factory=Pose.identity)
    flange: Pose = field(default_factory=lambda: Pose.from_rotvec(0.3, -0.1, 0.4,
                                                                    math.pi, 0.0, 0.0))
    safety_mode: int = SAFETY_NORMAL
    runtime_state: int = RUNTIME_STOPPED
    in_int: list[int] = field(default_factory=lambda: [0] * 48)
    in_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    out_int: list[int] = field(default_factory=lambda: [0] * 48)
    out_double: list[float] = field(default_factory=lambda: [0.0] * 48)


class URController:
    """Emulated controller + control script. ``unlock_delay_s``: like the real controller,
    a protective stop cannot be unlocked until this long after it happened."""

    def __init__(self, unlock_delay_s: float = 5.0, remote_control: bool = True) -> None:
        self.lock = threading.RLock()
        self.s = ControllerState()
        self.unlock_delay_s = unlock_delay_s
        self.remote_control = remote_control
        self._t0 = time.monotonic()
        self.q = list(HOME_Q)
        self._motion: Motion | None = None
        self._blocking_until: float | None = None  # a synchronous command is executing
        self._executing = False
        self._reg_off = 0
        self._op_id = 0
        self._wr_count = 0
        self._ps_time = -1e9
        self._ps_after_move_s: float | None = None
        self._ps_at: float | None = None
        self.commands: list[int] = []  # every command id the script processed (for tests)

    def now(self) -> float:
        """Controller time in seconds since the emulator started."""
        return time.monotonic() - self._t0

    # ---- reported state -----------------------------------------------------------------
    def tcp_pose(self, t: float | None = None) -> tuple[Pose, np.ndarray]:
        """TCP pose and 6-vector TCP speed (m/s, rad/s) at controller time ``t``."""
        with self.lock:
            t = self.now() if t is None else t
            flange = self.s.flange
            speed = np.zeros(6)
            if self._motion is not None:
                tcp, v = self._motion.pose_at(t)
                m = self._motion
                if m.length > 0 and v > 0:
                    d = m.target.translation_m - m.start.translation_m
                    rv = matrix_to_rotvec(m.start.rotation.T @ m.target.rotation)
                    speed[:3] = d * v / m.length
                    speed[3:] = m.start.rotation @ rv * v / m.length
                return tcp, speed
            return flange @ self.s.tcp_offset, speed

    @property
    def protective_stopped(self) -> bool:
        return self.s.safety_mode == SAFETY_PROTECTIVE_STOP

    def snapshot(self) -> dict[str, object]:
        """Values of every output variable the emulator supports, at this instant."""
        with self.lock:
            t = self.now()
            self.step(t)
            pose, speed = self.tcp_pose(t)
            s = self.s
            ps = self.protective_stopped
            values: dict[str, object] = {
                "timestamp": t, "actual_TCP_pose": pose.to_ur(), "target_TCP_pose": pose.to_ur(),
                "actual_TCP_speed": list(speed), "target_TCP_speed": list(speed),
                "robot_mode": ROBOT_MODE_RUNNING, "safety_mode": s.safety_mode,
                "safety_status": s.safety_mode, "runtime_state": s.runtime_state,
                "robot_status_bits": 0b1 | (0b10 if s.runtime_state == RUNTIME_PLAYING else 0),
                "safety_status_bits": (1 << 2) if ps else 1, "speed_scaling": 1.0,
                "target_speed_fraction": 1.0, "actual_q": self.q, "target_q": self.q,
                "joint_mode": [253] * 6, "actual_main_voltage": 48.0,
                "actual_robot_voltage": 48.0, "actual_execution_time": 0.2,
                "actual_tool_accelerometer": [0.0, 0.0, 9.81], "payload_cog": [0.0] * 3,
                "joint_temperatures": [30.0] * 6, "payload": 0.5,
            }
            for i in range(48):
                values[f"output_int_register_{i}"] = s.out_int[i]
                values[f"output_double_register_{i}"] = s.out_double[i]
                values[f"input_int_register_{i}"] = s.in_int[i]
                values[f"input_double_register_{i}"] = s.in_double[i]
            return values

    def default_value(self, typ: str) -> object:
        return {"VECTOR6D": [0.0] * 6, "VECTOR3D": [0.0] * 3, "VECTOR6INT32": [0] * 6,
                "VECTOR6UINT32": [0] * 6, "DOUBLE": 0.0, "BOOL": False}.get(typ, 0)

    # ---- inputs, program, safety ------------------------------------------------------------
    def write_inputs(self, values: dict[str, object]) -> None:
        """Apply a client's input package (register names -> values) and run the script."""
        with self.lock:
            for name, v in values.items():
                if name.startswith("input_int_register_"):
                    self.s.in_int[int(name.rsplit("_", 1)[1])] = int(v)  # type: ignore[call-overload]
                elif name.startswith("input_double_register_"):
                    self.s.in_double[int(name.rsplit("_", 1)[1])] = float(v)  # type: ignore[arg-type]
            self.step(self.now())

    def load_script(self, script: str) -> bool:
        """Start an uploaded program (ignored when not in remote control). True if started."""
        with self.lock:
            if not self.remote_control:
                return False
            m = re.search(r"reg_offset_int\s*=\s*(?:#[^\n]*\n)?\s*(\d+)", script)
            off = int(m.group(1)) if m and int(m.group(1)) in (0, 24) else 0
            self._reg_off = off
            self._executing = False
            self._blocking_until = None
            self.s.runtime_state = RUNTIME_PLAYING
            self._write_async(-1)
            self.s.out_int[off] = READY
            return True

    def stop_program(self) -> None:
        with self.lock:
            self._halt(self.now(), decel=3.0)
            self.s.runtime_state = RUNTIME_STOPPED

    def protective_stop(self, after_move_s: float | None = None) -> None:
        """Protective stop now, or ``after_move_s`` seconds after the next move starts."""
        with self.lock:
            if after_move_s is not None:
                self._ps_after_move_s = after_move_s
                return
            t = self.now()
            self._halt(t, decel=None)
            self.s.safety_mode = SAFETY_PROTECTIVE_STOP
            self.s.runtime_state = RUNTIME_STOPPED
            self._ps_time = t

    def unlock_protective_stop(self) -> str:
        """Dashboard ``unlock protective stop``; returns the controller's answer line."""
        with self.lock:
            if not self.protective_stopped:
                return "Protective stop releasing"
            if self.now() - self._ps_time < self.unlock_delay_s:
                return (f"Cannot unlock protective stop until {self.unlock_delay_s:g}s after "
                        "occurrence. Always inspect cause of protective stop before unlocking")
            self.s.safety_mode = SAFETY_NORMAL
            return "Protective stop releasing"

    # ---- the control script ---------------------------------------------------------------
    def step(self, t: float) -> None:
        """Advance motion and the emulated script to time ``t`` (call often)."""
        with self.lock:
            if self._ps_at is not None and t >= self._ps_at:
                self._ps_at = None
                self.protective_stop()
            m = self._motion
            if m is not None and t >= m.profile.end_t:
                pose, _ = m.pose_at(m.profile.end_t)
                self.s.flange = pose @ self.s.tcp_offset.inverse()
                self._motion = None
                if m.is_async:
                    self._write_async(-1)
            if self.s.runtime_state != RUNTIME_PLAYING:
                return
            off = self._reg_off
            if self._blocking_until is not None:
                if self._motion is not None or t < self._blocking_until:
                    return
                self._blocking_until = None
                self.s.out_int[off] = DONE
            cmd = self.s.in_int[off]
            if cmd in _REALTIME:
                self._process(cmd, t)
                self.s.out_int[off] = READY
            elif cmd == 0:
                self._executing = False
                self.s.out_int[off] = READY
            elif not self._executing:
                self._executing = True
                self._process(cmd, t)

    def _process(self, cmd: int, t: float) -> None:
        off = self._reg_off
        d = self.s.in_double[off:off + 8]
        is_async = self.s.in_int[off + 1] == 1
        self.commands.append(cmd)
        sync_wait = False
        if cmd in (MOVEL, MOVEJ_IK):
            self._start_move(Pose.from_ur(d[:6]), d[6], d[7], cmd == MOVEJ_IK, is_async, t)
            sync_wait = not is_async
        elif cmd == MOVEJ:
            self.q = list(d[:6])
        elif cmd in (STOPL, STOPJ):
            if self._motion is not None and self._motion.is_async:
                self._write_async(-1)
            self._halt(t, decel=d[0])
            sync_wait = not is_async
        elif cmd == SET_TCP:
            pose, _ = self.tcp_pose(t)
            flange = pose @ self.s.tcp_offset.inverse()
            self.s.tcp_offset = Pose.from_ur(d[:6])
            self.s.flange = flange
        elif cmd == IS_STEADY:
            self.s.out_int[off + 1] = int(self._motion is None)
        elif cmd == PROTECTIVE_STOP:
            self.protective_stop()
        elif cmd == STOP_SCRIPT:
            self._halt(t, decel=3.0)
            self.s.runtime_state = RUNTIME_STOPPED
            return
        if sync_wait:
            self._blocking_until = t
        else:
            self.s.out_int[off] = DONE

    def _start_move(self, target: Pose, v: float, a: float, joint: bool, is_async: bool,
                    t: float) -> None:
        if self._motion is not None:
            self._halt(t, decel=None)
        start, _ = self.tcp_pose(t)
        dist = float(np.linalg.norm(target.translation_m - start.translation_m))
        angle = rotation_angle_rad(start.rotation.T @ target.rotation)
        length = max(angle, dist / JOINT_REACH_M) if joint else (dist if dist > 1e-9 else angle)
        self._motion = Motion(start, target, length, Profile.trapezoid(t, length, v, a),
                              is_async)
        if is_async:
            self._write_async(0)
        if self._ps_after_move_s is not None:
            self._ps_at = t + self._ps_after_move_s
            self._ps_after_move_s = None

    def _halt(self, t: float, decel: float | None) -> None:
        """Stop the current motion: decelerate at ``decel`` (path units/s^2) or at once."""
        m = self._motion
        if m is None:
            return
        if decel is None or decel <= 0:
            pose, _ = m.pose_at(t)
            self.s.flange = pose @ self.s.tcp_offset.inverse()
            self._motion = None
        else:
            m.decelerate(t, decel)
            m.is_async = False

    def _write_async(self, value: int) -> None:
        self._wr_count = (self._wr_count + 1) % 128
        if value == 0:
            self._op_id = (self._op_id + 1) % 128
        reg = self._wr_count * 65536 + self._op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self.s.out_int[self._reg_off + 2] = reg
