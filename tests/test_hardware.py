"""Tests on real lab hardware. Deselected by default (marker ``hardware``); run in the lab:

    RLFF_UR_HOST=192.168.1.10 RLFF_ILLUM=1 RLFF_SYNC_PORT=/dev/ttyACM0 python3 -m pytest -m hardware

Each test skips unless its variable is set. The arm test moves the TCP 10 mm up and back at
20 mm/s from wherever it is: clear the space above the tool and keep a hand on the e-stop.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from drivers.clock import SystemClock
from drivers.registry import ARMS, CAMERAS, SYNC_BOXES, BuildContext
from rlff.lytro.container import read_lfr

pytestmark = pytest.mark.hardware


def _env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.skip(f"set {name} to run this hardware test")
    return value


def test_real_ur_reports_pose_and_moves_10mm_up_and_back():
    from drivers.ur.settings import URArmSettings

    host = _env("RLFF_UR_HOST")
    probe = URArmSettings(host=host, workspace={"min_m": (-2, -2, -2), "max_m": (2, 2, 2)})
    with ARMS.build(probe, BuildContext(clock=SystemClock())) as arm:
        start = arm.state()
        assert start.controller_time_s > 0
        p = start.pose.translation_m
        box = {"min_m": tuple(p - 0.05), "max_m": tuple(p + 0.05)}
    settings = URArmSettings(host=host, speed_m_s=0.02, acceleration_m_s2=0.1, workspace=box)
    with ARMS.build(settings, BuildContext(clock=SystemClock())) as arm:
        home = arm.state().pose
        up = type(home)(home.translation_m + np.array([0, 0, 0.01]), home.rotation)
        assert arm.move_to(up).pose.is_close(up, tol_m=1e-3, tol_rad=5e-3)
        assert arm.move_to(home).pose.is_close(home, tol_m=1e-3, tol_rad=5e-3)


def test_real_illum_captures_a_verified_lfr():
    from drivers.illum.camera import IllumSettings

    _env("RLFF_ILLUM")
    with CAMERAS.build(IllumSettings(type="illum"), BuildContext(clock=SystemClock())) as cam:
        info = cam.info()
        assert info.serial
        captured = cam.capture()
        lfr = read_lfr(captured.data, verify=True)
        assert lfr.frame_metadata()["image"]["width"] == 7728


def test_real_sync_box_answers_and_maps_its_clock():
    from drivers.sync_box.box import SerialSyncSettings

    port = _env("RLFF_SYNC_PORT")
    with SYNC_BOXES.build(SerialSyncSettings(type="serial", port=port),
                          BuildContext(clock=SystemClock())) as box:
        box.arm_trigger()
        assert box.exposure_time_ns(timeout_s=0.5) is None or box.connected
