"""The ordinary ``rlff-capture run`` with ``arm.type: ur`` pointed at the UR controller emulator
(started with ``rlff-capture emulate ur``) and ``camera.type: illum`` on the ADB emulator makes
the same kind of session file as the simulated rig."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import yaml

from acquisition.config import parse_config
from rlff import session as sf
from tests.conftest import REPO_ROOT, sim_config

pytest.importorskip("rtde_control")

from tests.ur_fixtures import cli_ur_emulator  # noqa: E402

CLI = [sys.executable, "-m", "acquisition.cli"]


def test_cli_session_with_ur_emulator_and_emulated_illum(tmp_path):
    with cli_ur_emulator() as host:
        cfg = sim_config(tmp_path, trajectory={"n_poses": 3})
        cfg["arm"] = {**cfg["arm"], "type": "ur", "host": host, "rtde_frequency_hz": 100.0}
        cfg["arm"].pop("poll_period_s")
        cfg["camera"] = {"type": "illum", "adb_key_path": str(tmp_path / "k" / "adbkey"),
                         "usb_timeout_s": 0.02}
        cfg["emulate"] = {"illum_usb": True}
        path = tmp_path / "lab.yaml"
        path.write_text(yaml.safe_dump(cfg))
        out = tmp_path / "out"
        t0 = time.monotonic()
        run = subprocess.run([*CLI, "run", str(path), "--out", str(out)], cwd=REPO_ROOT,
                             capture_output=True, text=True, timeout=180)
        assert run.returncode == 0, run.stderr
        assert time.monotonic() - t0 < 180
    s = sf.read_session(next(out.glob("*.mcap")))
    assert s.captured_pose_indices() == {0, 1, 2}
    assert s.metadata[sf.SESSION_METADATA]["arm_type"] == "ur"
    assert s.metadata[sf.CAMERA_METADATA]["model"] == "Lytro ILLUM"
    assert sf.CALIBRATION_ATTACHMENT in s.attachment_names
    # poses come from the emulated controller through the real ur_rtde client
    planned = [p.translation_m for p in parse_config(cfg).poses()]
    for c in s.good_captures:
        assert abs(c.measured_pose.translation_m - planned[c.pose_index]).max() < 2e-3
        assert c.event["controller_time_s"] > 0
    assert s.pose_samples >= 3
