"""``rlff-capture doctor`` on simulated, emulated and missing hardware (loopback only)."""

from __future__ import annotations

import pytest
import yaml

from acquisition.commands.doctor import diagnose
from tests.conftest import sim_config


def _write(tmp_path, cfg):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _by_name(checks):
    return {c.name: c for c in checks}


def test_sim_setup_is_ready(tmp_path):
    checks = diagnose(_write(tmp_path, sim_config(tmp_path)))
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]


def test_bad_config_is_the_only_finding(tmp_path):
    cfg = sim_config(tmp_path)
    cfg["arm"]["speed_m_s"] = -1
    (check,) = diagnose(_write(tmp_path, cfg))
    assert not check.ok and "arm.speed_m_s = -1" in check.detail


def _ur_cfg(tmp_path, host):
    cfg = sim_config(tmp_path)
    cfg["arm"] = {**cfg["arm"], "type": "ur", "host": host}
    cfg["arm"].pop("poll_period_s")
    return cfg


def test_unreachable_robot_reports_closed_ports(tmp_path):
    checks = _by_name(diagnose(_write(tmp_path, _ur_cfg(tmp_path, "127.0.0.251")), 0.3))
    assert not checks["arm RTDE port 30004"].ok
    assert "robot's IP" in checks["arm RTDE port 30004"].fix


@pytest.mark.parametrize("local_mode", [False, True])
def test_robot_modes_read_from_the_emulated_dashboard(tmp_path, local_mode):
    pytest.importorskip("rtde_control")
    from sim.emulators.ur_emulator_process import UREmulatorProcess
    from tests.ur_fixtures import next_loopback_host

    with UREmulatorProcess(next_loopback_host(), remote_control=not local_mode) as emu:
        checks = _by_name(diagnose(_write(tmp_path, _ur_cfg(tmp_path, emu.host)), 2.0))
    assert checks["arm RTDE port 30004"].ok and checks["arm robot mode"].ok
    assert checks["arm remote control"].ok is (not local_mode)
    if local_mode:
        assert "Remote Control" in checks["arm remote control"].fix


def test_emulated_illum_reports_battery_and_shots(tmp_path):
    cfg = sim_config(tmp_path)
    cfg["camera"] = {"type": "illum", "adb_key_path": str(tmp_path / "k" / "adbkey"),
                     "usb_timeout_s": 0.02}
    cfg["emulate"] = {"illum_usb": True}
    camera = _by_name(diagnose(_write(tmp_path, cfg)))["camera"]
    assert camera.ok and "battery" in camera.detail and "shots left" in camera.detail


def test_not_enough_disk_for_the_session(tmp_path, monkeypatch):
    import collections
    import shutil

    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**6, 10**6))
    disk = _by_name(diagnose(_write(tmp_path, sim_config(tmp_path))))["disk space"]
    assert not disk.ok and "0.0 GB free" in disk.detail and "session needs up to" in disk.detail
