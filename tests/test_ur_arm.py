"""The UR driver with the REAL ur_rtde client against the protocol emulator (child process).

Each test gets its own loopback address 127.0.0.N (the emulator uses the standard ports).
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.base import ArmState
from drivers.clock import SystemClock
from drivers.errors import ArmDisconnected, ArmError, ArmFault, WorkspaceViolation
from drivers.registry import ARMS, BuildContext
from drivers.ur.arm import URArm
from drivers.ur.settings import URArmSettings
from rlff.geometry import Pose
from sim.emulators.ur_emulator_process import UREmulatorProcess

pytest.importorskip("rtde_control")

_HOSTS = itertools.count(0)
MOVEL = 3


def _next_host() -> str:
    n = (os.getpid() * 7 + next(_HOSTS)) % 200 + 30  # 127.0.0.30 .. 229, spread per process
    return f"127.0.0.{n}"


@pytest.fixture
def ur_emulator(request: pytest.FixtureRequest) -> Iterator[UREmulatorProcess]:
    """A UR controller emulator on a fresh 127.0.0.N; indirect parametrisation with a dict
    passes options (e.g. ``{"remote_control": False}``)."""
    kwargs = {"unlock_delay_s": 0.3, "max_frequency_hz": 125.0,
              **getattr(request, "param", {})}
    with UREmulatorProcess(_next_host(), **kwargs) as emu:
        yield emu


def _settings(host: str, **overrides: object) -> URArmSettings:
    base: dict[str, object] = {
        "host": host, "rtde_frequency_hz": 100.0, "speed_m_s": 0.1,
        "acceleration_m_s2": 0.5, "reconnect_delay_s": 0.2, "reconnect_attempts": 3,
        "tool_offset": {"xyz_m": (0.0, 0.0, 0.1)},
        "workspace": {"min_m": (-0.8, -0.8, 0.05), "max_m": (0.8, 0.8, 0.9)}}
    return URArmSettings(**{**base, **overrides})


@pytest.fixture
def arm(ur_emulator: UREmulatorProcess) -> Iterator[URArm]:
    a = URArm(_settings(ur_emulator.host), SystemClock())
    a.connect()
    yield a
    a.disconnect()


def _shifted(pose: Pose, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> Pose:
    return Pose(pose.translation_m + np.array([dx, dy, dz]), pose.rotation)


def test_registry_builds_ur_arm() -> None:
    s = _settings("127.0.0.2")
    assert isinstance(ARMS.build(s, BuildContext(clock=SystemClock())), URArm)
    with pytest.raises(ValueError, match="joint_speed_rad_s"):
        _settings("127.0.0.2", joint_speed_rad_s=2.0, max_joint_speed_rad_s=1.0)


def test_connect_reads_pose_with_tool_offset_and_timestamp(arm: URArm,
                                                            ur_emulator: UREmulatorProcess
                                                            ) -> None:
    st1 = arm.state()
    time.sleep(0.1)
    st2 = arm.state()
    assert st2.controller_time_s - st1.controller_time_s == pytest.approx(0.1, abs=0.05)
    assert st1.pose.is_close(ur_emulator.tcp_pose, 1e-6, 1e-6)
    # the emulator's flange points down (rx = pi): a 0.1 m tool along +z ends up 0.1 m lower
    assert st1.pose.translation_m[2] == pytest.approx(0.3, abs=1e-6)
    assert (st1.robot_mode, st1.safety_mode, st1.moving) == ("running", "normal", False)


def test_move_linear_reaches_target_at_commanded_speed(arm: URArm) -> None:
    start = arm.state().pose
    target = _shifted(start, dx=0.08, dy=-0.03)
    samples: list[ArmState] = []
    t0 = time.monotonic()
    final = arm.move_to(target, on_state=samples.append)
    elapsed = time.monotonic() - t0
    assert final.pose.is_close(target, 1e-3, 1e-3)
    assert not final.moving
    length = float(np.linalg.norm([0.08, 0.03]))
    assert elapsed == pytest.approx(length / 0.1 + 0.1 / 0.5, rel=0.25)
    inside = [s for s in samples if 0.01 < np.linalg.norm(s.pose.translation_m
                                                          - start.translation_m) < length - 0.01]
    assert len(inside) >= 10, "intermediate poses are reported while moving"
    times = np.array([s.controller_time_s for s in samples])
    xs = np.array([s.pose.translation_m for s in samples])
    speeds = np.linalg.norm(np.diff(xs, axis=0), axis=1) / np.maximum(np.diff(times), 1e-9)
    assert float(np.percentile(speeds[np.diff(times) > 0], 90)) == pytest.approx(0.1, rel=0.2)


def test_move_joint_mode_reaches_target(ur_emulator: UREmulatorProcess) -> None:
    with URArm(_settings(ur_emulator.host, move="joint"), SystemClock()) as a:
        target = _shifted(a.state().pose, dz=0.05)
        assert a.move_to(target).pose.is_close(target, 1e-3, 1e-3)


def test_target_outside_workspace_refused_nothing_sent(arm: URArm,
                                                       ur_emulator: UREmulatorProcess) -> None:
    before = ur_emulator.tcp_pose
    with pytest.raises(WorkspaceViolation, match="above the workspace maximum"):
        arm.move_to(_shifted(before, dx=1.0))
    arm.settings = arm.settings.model_copy(update={"speed_m_s": 1.0})  # skips validation
    with pytest.raises(WorkspaceViolation, match="speed"):
        arm.move_to(_shifted(before, dx=0.01))
    assert MOVEL not in ur_emulator.commands
    assert ur_emulator.tcp_pose.is_close(before, 1e-9, 1e-9)


def test_protective_stop_mid_move_raises_then_recover(arm: URArm,
                                                      ur_emulator: UREmulatorProcess) -> None:
    start = arm.state().pose
    target = _shifted(start, dx=0.1)
    ur_emulator.inject_protective_stop(after_move_s=0.3)
    with pytest.raises(ArmFault) as info:
        arm.move_to(target)
    assert info.value.kind == "protective_stop"
    stopped = arm.state()
    assert stopped.protective_stopped
    travelled = float(np.linalg.norm(stopped.pose.translation_m - start.translation_m))
    assert 0.005 < travelled < 0.09, "stopped part-way"
    with pytest.raises(ArmFault, match="protective_stop"):
        arm.move_to(target)  # refused while stopped
    arm.recover()
    assert arm.state().safety_mode == "normal"
    assert arm.move_to(target).pose.is_close(target, 1e-3, 1e-3)


def test_auto_unlock_finishes_the_move(ur_emulator: UREmulatorProcess) -> None:
    settings = _settings(ur_emulator.host, auto_unlock_protective_stop=True)
    with URArm(settings, SystemClock()) as a:
        target = _shifted(a.state().pose, dy=0.06)
        ur_emulator.inject_protective_stop(after_move_s=0.2)
        assert a.move_to(target).pose.is_close(target, 1e-3, 1e-3)


def test_dropped_connection_reconnects(arm: URArm, ur_emulator: UREmulatorProcess) -> None:
    target = _shifted(arm.state().pose, dx=0.03)
    ur_emulator.drop_connection(refuse_s=0.3)
    assert arm.move_to(target).pose.is_close(target, 1e-3, 1e-3)
    assert arm.reconnects >= 1


def test_dropped_connection_gives_up_after_bounded_retries(ur_emulator: UREmulatorProcess
                                                           ) -> None:
    settings = _settings(ur_emulator.host, reconnect_attempts=2, reconnect_delay_s=0.1)
    a = URArm(settings, SystemClock())
    a.connect()
    try:
        ur_emulator.drop_connection(refuse_s=30.0)
        t0 = time.monotonic()
        with pytest.raises(ArmDisconnected, match="2 reconnect attempt"):
            for _ in range(100):
                a.state()
                time.sleep(0.02)
        assert time.monotonic() - t0 < 10.0
        assert not a.connected
    finally:
        a.disconnect()


@pytest.mark.parametrize("ur_emulator", [{"remote_control": False}], indirect=True)
def test_local_mode_is_reported(ur_emulator: UREmulatorProcess) -> None:
    with pytest.raises(ArmError, match="Remote Control"):
        URArm(_settings(ur_emulator.host), SystemClock()).connect()
