"""Universal Robots arm driver on ur_rtde (``arm.type: ur``).

Three connections to the controller: RTDEReceiveInterface (pose stream), RTDEControlInterface
(uploads ur_rtde's control script on port 30003 and commands it through RTDE registers) and a
DashboardClient (unlock protective stop). Moves are sent asynchronously (``moveL``/``moveJ_IK``
with ``asynchronous=True``) so :meth:`Arm.move_to` keeps polling the pose stream.

Every SDK call goes through :meth:`URArm._sdk`, which converts ur_rtde's exceptions
(``RuntimeError``, ``ValueError``) into :mod:`drivers.errors` types. A lost connection is
retried ``reconnect_attempts`` times (a fresh set of interfaces each time), then
:class:`ArmDisconnected` is raised with advice.

Note: ur_rtde's constructors hold Python's GIL while they wait for the controller, so
:meth:`connect` blocks every Python thread of the process until the controller answers.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from drivers.base import Arm, ArmState
from drivers.clock import Clock
from drivers.errors import ArmDisconnected, ArmError, ArmFault, ArmTimeout, WorkspaceViolation
from drivers.registry import ARMS, BuildContext
from drivers.ur.settings import URArmSettings
from rlff.geometry import Pose

T = TypeVar("T")

#: RTDE outputs the driver reads (a short recipe keeps the 500 Hz stream cheap).
RTDE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "robot_mode",
                  "safety_mode", "runtime_state", "robot_status_bits", "safety_status_bits"]
ROBOT_MODES = {-1: "no_controller", 0: "disconnected", 1: "confirm_safety", 2: "booting",
               3: "power_off", 4: "power_on", 5: "idle", 6: "backdrive", 7: "running",
               8: "updating_firmware"}
SAFETY_MODES = {1: "normal", 2: "reduced", 3: "protective_stop", 4: "recovery",
                5: "safeguard_stop", 6: "emergency_stop", 7: "emergency_stop",
                8: "violation", 9: "fault", 10: "validate_joint_id", 11: "undefined",
                12: "safeguard_stop", 13: "safeguard_stop"}
_SPEED_EPS_M_S, _SPEED_EPS_RAD_S = 1e-4, 1e-3


class URArm(Arm):
    """A UR arm whose TCP is the camera. Construct, then :meth:`connect` (or ``with``)."""

    settings: URArmSettings

    def __init__(self, settings: URArmSettings, clock: Clock) -> None:
        super().__init__(settings, clock)
        self._control: Any = None
        self._receive: Any = None
        self._dashboard: Any = None
        self._process: Any = None  # the supervised ur_rtde child (isolate_sdk)
        self._last_timestamp = -1.0
        self._last_change_ns = 0
        self.reconnects = 0  #: reconnections since connect() (for logs and tests)

    # ---- the one SDK seam -----------------------------------------------------------------
    def _sdk(self, what: str, fn: Callable[..., T], *args: Any) -> T:
        """Call ur_rtde ``fn(*args)``; its errors become drivers.errors types.

        Raises WorkspaceViolation (ur_rtde refused an argument range; nothing was sent),
        ArmFault (unlock refused), ArmError (remote control off, registers in use, variable
        unsupported: operator action needed) or ArmDisconnected (socket errors, timeouts).
        """
        try:
            return fn(*args)
        except ValueError as exc:
            raise WorkspaceViolation(f"{what} refused by ur_rtde: {exc}; nothing moved") from exc
        except RuntimeError as exc:
            msg = str(exc)
            if "remote control" in msg:
                raise ArmError(f"{what}: the robot is in local mode. On the teach pendant "
                               "enable Remote Control (Settings > System > Remote Control) "
                               "and switch the pendant to Remote") from exc
            if "already in use" in msg:
                raise ArmError(f"{what}: {msg}") from exc
            if "not found by the controller" in msg:
                raise ArmError(f"{what}: PolyScope too old for this driver: {msg}") from exc
            if "Unlock protective stop failure" in msg:
                raise ArmFault(f"{what}: {msg}", kind="protective_stop") from exc
            raise ArmDisconnected(f"{what} failed talking to {self.settings.host}: {msg}") \
                from exc

    # ---- connection ---------------------------------------------------------------------
    def connect(self) -> None:
        """Open dashboard, receive and control interfaces (uploading the control script) and
        set the TCP offset. Blocks; raises ArmDisconnected (after the configured retries) or
        ArmError when the controller refuses (local mode, registers in use)."""
        if self._connected:
            return
        try:
            self._open()
        except ArmDisconnected as exc:
            self._reconnect(str(exc))
        self._connected = True

    def _constructors(self) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
        """Dashboard, receive and control constructors: ur_rtde's own, or proxies to a fresh
        supervised child process (``isolate_sdk``), so a crash in ur_rtde is a lost
        connection here, not a dead session."""
        if self.settings.isolate_sdk:
            from drivers.ur.sdk_process import SdkProcess

            proc = self._process = SdkProcess()
            return (lambda *a: proc.new("dashboard", "dashboard", *a),
                    lambda *a: proc.new("receive", "receive", *a),
                    lambda *a: proc.new("control", "control", *a))
        import dashboard_client
        import rtde_control
        import rtde_receive

        return (dashboard_client.DashboardClient, rtde_receive.RTDEReceiveInterface,
                rtde_control.RTDEControlInterface)

    def _open(self) -> None:
        host, hz = self.settings.host, float(self.settings.rtde_frequency_hz)
        try:
            new_dashboard, new_receive, new_control = self._constructors()
            self._dashboard = self._sdk("dashboard connect", new_dashboard, host, 29999, False)
            self._sdk("dashboard connect", self._dashboard.connect)
            self._receive = self._sdk("RTDE receive connect", new_receive, host, hz,
                                      RTDE_VARIABLES)
            self._control = self._sdk("RTDE control connect", new_control, host, hz)
            if not self._sdk("setTcp", self._control.setTcp, self.tool_offset.to_ur()):
                raise ArmFault(f"the controller at {host} refused setTcp"
                               f"({self.tool_offset.to_ur()}); is it protective-stopped?")
            self._wait_fresh_sample()
        except ArmError:
            self._close_sdk()
            raise
        self._last_timestamp, self._last_change_ns = -1.0, self.clock.monotonic_ns()

    def _wait_fresh_sample(self, timeout_s: float = 1.0, periods: float = 2.0) -> None:
        """Block until the receive stream carries samples newer than the control stream's
        last acknowledgement (the two RTDE connections are not synchronised)."""
        r = self._receive
        t0 = float(self._sdk("getTimestamp", r.getTimestamp))
        deadline = self.clock.monotonic_ns() + timeout_s * 1e9
        while float(self._sdk("getTimestamp", r.getTimestamp)) < \
                t0 + periods / self.settings.rtde_frequency_hz:
            if self.clock.monotonic_ns() > deadline:
                raise ArmDisconnected(f"the RTDE stream from {self.settings.host} does not "
                                      "advance")
            self.clock.sleep(0.002)

    def _stream_advances(self) -> bool:
        """The receive stream delivers new samples (ur_rtde's isConnected() can stay True
        after the controller closed the socket). Blocks up to ~3 RTDE periods, >= 50 ms."""
        try:
            self._wait_fresh_sample(max(0.05, 3.0 / self.settings.rtde_frequency_hz), 0.5)
        except ArmDisconnected:
            return False
        return True

    def _link_ok(self) -> bool:
        """Both RTDE connections are up (never raises)."""
        try:
            return (self._receive is not None and self._control is not None
                    and bool(self._sdk("isConnected", self._receive.isConnected))
                    and bool(self._sdk("isConnected", self._control.isConnected)))
        except ArmError:
            return False

    def _close_sdk(self) -> None:
        """Drop the interfaces. ur_rtde's destructors disconnect (0.5 s each); an explicit
        disconnect() as well would only double that wait."""
        dashboard = self._dashboard
        self._control = self._receive = self._dashboard = None
        if dashboard is not None:
            with contextlib.suppress(ArmError):
                self._sdk("disconnect", dashboard.disconnect)
        process, self._process = self._process, None
        if process is not None:
            process.close()

    def _reconnect(self, reason: str) -> None:
        """Rebuild every interface, ``reconnect_attempts`` tries ``reconnect_delay_s`` apart.
        Raises ArmDisconnected (and marks the arm disconnected) when all fail."""
        last = reason
        for _ in range(self.settings.reconnect_attempts):
            self.clock.sleep(self.settings.reconnect_delay_s)
            self._close_sdk()
            try:
                self._open()
                self.reconnects += 1
                return
            except ArmDisconnected as exc:
                last = str(exc)
        self._close_sdk()
        self._connected = False
        raise ArmDisconnected(
            f"lost the connection to the UR controller at {self.settings.host} ({reason}); "
            f"{self.settings.reconnect_attempts} reconnect attempt(s) failed, last: {last}. "
            "Check the network cable and the robot's IP, that the controller is powered on "
            "and in Remote Control, then connect() again")

    def disconnect(self) -> None:
        """Stop the control script and close every connection. Never raises."""
        if self._control is not None:
            with contextlib.suppress(ArmError):
                self._sdk("stopScript", self._control.stopScript)
        self._close_sdk()
        self._connected = False

    # ---- state --------------------------------------------------------------------------
    def state(self) -> ArmState:
        """One sample of the pose stream. Reconnects (bounded) when the stream closed or has
        not advanced for ``stale_state_s``; raises ArmDisconnected, NotConnectedError."""
        self._require_connected()
        now = self.clock.monotonic_ns()
        stale = now - self._last_change_ns > self.settings.stale_state_s * 1e9
        if stale or not self._link_ok():
            self._reconnect("the RTDE stream stopped" if stale else "the RTDE stream closed")
            now = self.clock.monotonic_ns()
        r = self._receive
        timestamp = float(self._sdk("getTimestamp", r.getTimestamp))
        pose = Pose.from_ur(self._sdk("getActualTCPPose", r.getActualTCPPose))
        speed = np.asarray(self._sdk("getActualTCPSpeed", r.getActualTCPSpeed), dtype=float)
        robot_mode = int(self._sdk("getRobotMode", r.getRobotMode))
        safety_mode = int(self._sdk("getSafetyMode", r.getSafetyMode))
        status = self._sdk("getAsyncOperationProgressEx",
                           self._control.getAsyncOperationProgressEx)
        if timestamp != self._last_timestamp:
            self._last_timestamp, self._last_change_ns = timestamp, now
        moving = (bool(status.isAsyncOperationRunning())
                  or float(np.linalg.norm(speed[:3])) > _SPEED_EPS_M_S
                  or float(np.linalg.norm(speed[3:])) > _SPEED_EPS_RAD_S)
        return ArmState(pose=pose, controller_time_s=timestamp, host_monotonic_ns=now,
                        host_wall_ns=self.clock.wall_ns(), moving=moving,
                        robot_mode=ROBOT_MODES.get(robot_mode, f"mode_{robot_mode}"),
                        safety_mode=SAFETY_MODES.get(safety_mode, f"mode_{safety_mode}"))

    # ---- motion -------------------------------------------------------------------------
    def _send_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        s = self.settings
        for attempt in range(2):
            if not self._link_ok() or not self._stream_advances():
                self._reconnect("the RTDE connection closed")
            c = self._control
            if s.move == "linear":
                ok = self._sdk("moveL", c.moveL, target.to_ur(), speed_m_s, acceleration_m_s2,
                               True)
            else:
                ok = self._sdk("moveJ_IK", c.moveJ_IK, target.to_ur(), s.joint_speed_rad_s,
                               s.joint_acceleration_rad_s2, True)
            if ok:
                return
            if attempt == 0 and not self._link_ok():
                continue  # the link dropped under the command: reconnect and send again
            self._explain_refusal(f"move to {target}")

    def _explain_refusal(self, what: str) -> None:
        """A command returned False: raise the reason as ArmFault / ArmTimeout."""
        st = self.state()
        if st.protective_stopped:
            raise ArmFault(f"{what} refused: the arm is in {st.safety_mode}; inspect the "
                           "cause, then recover()", kind=st.safety_mode)
        if not self._sdk("isProgramRunning", self._control.isProgramRunning):
            raise ArmFault(f"{what} refused: the ur_rtde control script is not running (stopped "
                           "on the pendant?); call recover() to re-upload it",
                           kind="program_stopped")
        raise ArmTimeout(f"{what}: the controller did not acknowledge the command")

    def move_to(self, target: Pose, timeout_s: float | None = None,
                on_state: Callable[[ArmState], None] | None = None) -> ArmState:
        """Base-class move, plus: a protective stop is recovered and the move retried once
        when ``auto_unlock_protective_stop`` is set; a move cut short by a reconnect is
        re-sent once; a stop short of the target raises ArmFault(kind="stopped_short")."""
        retried = False
        while True:
            reconnects = self.reconnects
            try:
                st = super().move_to(target, timeout_s, on_state)
            except ArmFault as exc:
                if (retried or not self.settings.auto_unlock_protective_stop
                        or exc.kind != "protective_stop"):
                    raise
                retried = True
                self.recover()
                continue
            dist_m, angle_rad = st.pose.distance_to(target)
            if dist_m <= self.settings.position_tolerance_m and \
                    angle_rad <= self.settings.angle_tolerance_rad:
                return st
            if self.reconnects != reconnects and not retried:
                retried = True
                continue
            raise ArmFault(f"the arm stopped {dist_m * 1000:.1f} mm / {angle_rad:.4f} rad short "
                           f"of {target} ({st.safety_mode})", kind="stopped_short")

    def stop(self) -> None:
        """stopL / stopJ; never raises."""
        c = self._control
        if c is None:
            return
        with contextlib.suppress(Exception):
            if self.settings.move == "linear":
                self._sdk("stopL", c.stopL, self.settings.stop_deceleration_m_s2, False)
            else:
                self._sdk("stopJ", c.stopJ, 2.0, False)

    def recover(self) -> None:
        """Unlock a protective stop (retrying through the controller's 5 s hold-off until
        ``recover_timeout_s``), then re-upload the control script. Raises ArmFault."""
        self._require_connected()
        deadline = self.clock.monotonic_ns() + self.settings.recover_timeout_s * 1e9
        while True:
            try:
                self._sdk("unlockProtectiveStop", self._dashboard.unlockProtectiveStop)
                break
            except ArmFault as exc:
                if self.clock.monotonic_ns() > deadline:
                    raise ArmFault(f"could not unlock the protective stop within "
                                   f"{self.settings.recover_timeout_s} s: {exc}") from exc
                self.clock.sleep(0.25)
        while self.state().protective_stopped or \
                not self._sdk("reuploadScript", self._control.reuploadScript):
            if self.clock.monotonic_ns() > deadline:
                raise ArmFault("the protective stop was unlocked but the control script "
                               "could not be restarted; check the pendant")
            self.clock.sleep(0.05)
        while not self._sdk("isProgramRunning", self._control.isProgramRunning):
            if self.clock.monotonic_ns() > deadline:
                raise ArmFault("the control script did not start after recovery")
            self.clock.sleep(0.01)


@ARMS.register("ur", URArmSettings)
def _build_ur_arm(settings: URArmSettings, context: BuildContext) -> URArm:
    return URArm(settings, context.clock)
