"""The simulated arm: trapezoidal motion on the injected clock, controller clock, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.clock import ManualClock
from drivers.errors import ArmDisconnected, ArmFault, ArmTimeout
from drivers.motion import move_duration_s
from drivers.registry import ARMS, BuildContext
from rlff.geometry import Pose, rotation_angle_rad


def _arm(make_sim_config, clock, **arm):
    config = make_sim_config(arm={"home": {"xyz_m": [0.4, 0.0, 0.6],
                                           "rotvec_rad": [math.pi, 0, 0]}, **arm})
    return ARMS.build(config.arm, BuildContext(clock=clock))


def test_move_takes_the_trapezoid_time_on_the_clock(make_sim_config):
    clock = ManualClock()
    arm = _arm(make_sim_config, clock, command_latency_s=0.0, poll_period_s=0.001)
    with arm:
        target = Pose.from_rotvec(0.4, 0.1, 0.6, math.pi, 0, 0)
        t0 = clock.monotonic_ns()
        speeds = []
        last = [arm.state()]

        def sample(st):
            dt = (st.host_monotonic_ns - last[0].host_monotonic_ns) / 1e9
            if dt > 0:
                speeds.append(st.pose.distance_to(last[0].pose)[0] / dt)
            last[0] = st

        arm.move_to(target, on_state=sample)
        elapsed = (clock.monotonic_ns() - t0) / 1e9
    expected = move_duration_s(0.1, 0.2, 1.0)
    assert abs(elapsed - expected) < 0.002
    assert max(speeds) <= 0.2 * 1.001 and max(speeds) > 0.19


def test_controller_clock_runs_with_the_host_clock(make_sim_config):
    clock = ManualClock()
    with _arm(make_sim_config, clock) as arm:
        a = arm.state()
        clock.advance(1.5)
        b = arm.state()
    assert math.isclose(b.controller_time_s - a.controller_time_s, 1.5)
    assert a.controller_time_s >= 3600  # the controller booted long before


def test_protective_stop_freezes_part_way_and_needs_recovery(make_sim_config):
    clock = ManualClock()
    arm = _arm(make_sim_config, clock, faults=[{"at_move": 0, "kind": "protective_stop",
                                                 "after_fraction": 0.5}])
    with arm:
        target = Pose.from_rotvec(0.4, 0.1, 0.6, math.pi, 0, 0)
        with pytest.raises(ArmFault, match="protective_stop"):
            arm.move_to(target)
        y = arm.state().pose.translation_m[1]
        assert 0.04 < y < 0.06  # stopped half-way
        with pytest.raises(ArmFault, match="recover first"):
            arm.move_to(target)
        arm.recover()
        assert arm.move_to(target).pose.is_close(target, tol_m=1e-9, tol_rad=1e-9)


def test_emergency_stop_cannot_be_recovered_remotely(make_sim_config):
    arm = _arm(make_sim_config, ManualClock(), faults=[{"at_move": 0, "kind": "emergency_stop"}])
    with arm:
        with pytest.raises(ArmFault):
            arm.move_to(Pose.from_rotvec(0.4, 0.1, 0.6, math.pi, 0, 0))
        with pytest.raises(ArmFault, match="e-stop"):
            arm.recover()


def test_timeout_and_disconnect(make_sim_config):
    clock = ManualClock()
    arm = _arm(make_sim_config, clock, faults=[{"at_move": 0, "kind": "timeout"},
                                               {"at_move": 1, "kind": "disconnect"}])
    with arm:
        with pytest.raises(ArmTimeout, match="the arm was stopped"):
            arm.move_to(Pose.from_rotvec(0.4, 0.1, 0.6, math.pi, 0, 0), timeout_s=3.0)
        assert not arm.state().moving
        with pytest.raises(ArmDisconnected):
            arm.move_to(Pose.from_rotvec(0.4, -0.1, 0.6, math.pi, 0, 0))
        with pytest.raises(ArmDisconnected):
            arm.state()


def test_position_noise_is_seeded_repeatability(make_sim_config):
    target = Pose.from_rotvec(0.4, 0.05, 0.6, math.pi, 0, 0)
    errors = []
    for seed in (1, 1, 2):
        with _arm(make_sim_config, ManualClock(), position_noise_m=2e-5, seed=seed) as arm:
            errors.append(arm.move_to(target).pose.translation_m - target.translation_m)
    np.testing.assert_array_equal(errors[0], errors[1])
    assert 0 < np.linalg.norm(errors[2]) < 1e-4 and not np.allclose(errors[0], errors[2])


def test_pose_offset_fault_reports_a_pose_away_from_the_camera(make_sim_config):
    from sim.fakes.arm import FakeArm, SimArmSettings
    from sim.fakes.rig import SimRig

    config = make_sim_config(arm={"home": {"xyz_m": [0.4, 0.0, 0.6],
                                           "rotvec_rad": [math.pi, 0, 0]},
                                  "faults": [{"at_move": 1, "kind": "pose_offset",
                                              "offset_m": [0.01, 0.0, 0.0]}]})
    assert isinstance(config.arm, SimArmSettings)
    rig, clock = SimRig(), ManualClock()
    with FakeArm(config.arm, clock, rig) as arm:
        targets = [Pose.from_rotvec(0.4, y, 0.6, math.pi, 0, 0) for y in (0.02, 0.04, 0.06)]
        gaps = []
        for t in targets:
            arm.move_to(t)
            reported = arm.state().pose
            gaps.append(np.linalg.norm(reported.translation_m - rig.camera_pose.translation_m))
            assert rig.camera_pose.is_close(t, 1e-9, 1e-9)  # the picture is taken at the target
    assert gaps == pytest.approx([0.0, 0.01, 0.0], abs=1e-12)  # only after move 1


def test_camera_mount_other_than_tool_offset_moves_the_camera(make_sim_config):
    from sim.fakes.arm import FakeArm
    from sim.fakes.rig import SimRig

    config = make_sim_config(arm={"tool_offset": {"xyz_m": [0.0, 0.0, 0.08]},
                                  "camera_mount": {"xyz_m": [0.0, 0.0, 0.08],
                                                   "rpy_deg": [0.0, 0.0, 8.0]}})
    rig, clock = SimRig(), ManualClock()
    with FakeArm(config.arm, clock, rig) as arm:
        target = Pose.from_rotvec(0.4, 0.02, 0.6, math.pi, 0, 0)
        arm.move_to(target)
        assert arm.state().pose.is_close(target, 1e-9, 1e-9)  # what the config believes
        cam = rig.camera_pose
    assert np.allclose(cam.translation_m, target.translation_m)
    assert math.degrees(rotation_angle_rad(target.rotation.T @ cam.rotation)) == pytest.approx(8.0)
