"""Issue 13 item 9: with ``arm.isolate_sdk`` ur_rtde runs in a supervised child process, so a
crash inside it (SIGSEGV) is a lost connection the driver reconnects from, not a dead
session."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from drivers.clock import SystemClock  # noqa: E402
from drivers.errors import ArmDisconnected  # noqa: E402
from drivers.ur.arm import URArm  # noqa: E402
from drivers.ur.settings import URArmSettings  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from sim.emulators.ur_emulator_process import UREmulatorProcess  # noqa: E402
from tests.ur_fixtures import next_loopback_host  # noqa: E402


def _settings(host: str, **overrides: object) -> URArmSettings:
    base: dict[str, object] = {
        "host": host, "rtde_frequency_hz": 100.0, "speed_m_s": 0.1, "isolate_sdk": True,
        "acceleration_m_s2": 0.5, "reconnect_delay_s": 0.2, "reconnect_attempts": 2,
        "workspace": {"min_m": (-0.8, -0.8, 0.05), "max_m": (0.8, 0.8, 0.9)}}
    return URArmSettings(**{**base, **overrides})


def test_isolated_sdk_moves_and_survives_a_crash_of_ur_rtde() -> None:
    with UREmulatorProcess(next_loopback_host(), unlock_delay_s=0.3,
                           max_frequency_hz=125.0) as emu:
        arm = URArm(_settings(emu.host), SystemClock())
        with arm:
            start = arm.state().pose
            target = Pose(start.translation_m + np.array([0.0, 0.02, 0.0]), start.rotation)
            samples: list[bool] = []
            st = arm.move_to(target, on_state=lambda s: samples.append(s.moving))
            assert st.pose.distance_to(target)[0] < 2e-3 and any(samples)
            pid = arm._process.pid
            os.kill(pid, signal.SIGSEGV)  # what ur_rtde did on a dropped connection
            back = Pose(start.translation_m, start.rotation)
            st = arm.move_to(back)  # reconnects with a new child, then moves
            assert arm.reconnects >= 1 and arm._process.pid != pid
            assert st.pose.distance_to(back)[0] < 2e-3


def test_isolated_sdk_gives_up_with_arm_disconnected() -> None:
    with UREmulatorProcess(next_loopback_host(), max_frequency_hz=125.0) as emu:
        arm = URArm(_settings(emu.host, reconnect_attempts=1), SystemClock())
        arm.connect()
        try:
            emu.stop()
            os.kill(arm._process.pid, signal.SIGSEGV)
            with pytest.raises(ArmDisconnected):
                arm.state()
        finally:
            arm.disconnect()
