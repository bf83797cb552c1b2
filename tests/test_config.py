"""Config validation: good configs load, bad ones fail with one message naming field and value."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from acquisition.config import ConfigError, load_config, parse_config
from tests.conftest import REPO_ROOT, sim_config


def test_shipped_configs_validate():
    demo = load_config(REPO_ROOT / "configs" / "sim_demo.yaml")
    assert demo.arm.type == "sim" and demo.camera.type == "sim"
    assert len(demo.poses()) == 8
    lab = load_config(REPO_ROOT / "configs" / "lab_ur_illum.yaml")
    assert lab.arm.type == "ur" and lab.camera.type == "illum"
    assert len(lab.poses()) >= 10


@pytest.mark.parametrize(("change", "expected"), [
    (lambda c: c["arm"].update(speeed_m_s=0.1), r"arm\.speeed_m_s: unknown key"),
    (lambda c: c["arm"].update(speed_m_s="fast"), r"arm\.speed_m_s = 'fast'"),
    (lambda c: c["arm"].update(speed_m_s=0.5), r"speed_m_s=0\.5 exceeds max_speed_m_s"),
    (lambda c: c["trajectory"].update(start_m=[0.4, -0.03, 1.5]),
     r"trajectory pose 0 .* outside arm\.workspace: z=1\.5000 m is above"),
    (lambda c: c["trajectory"].update(n_poses=0), r"trajectory\.n_poses = 0"),
    (lambda c: c.update(trajectory={"type": "waypoints", "poses_ur": []}),
     r"trajectory has zero poses"),
    (lambda c: c.update(trajectory={"type": "waypoints", "file": "missing.csv"}),
     r"waypoints file not found: .*missing\.csv"),
    (lambda c: c["trajectory"].update(type="spiral"), r"trajectory"),
    (lambda c: c["arm"].update(type="kuka"), r"arm\.type = 'kuka' is not known"),
    (lambda c: c["camera"].update(exposure={"iso": 50}), r"camera\.exposure\.iso = 50"),
    (lambda c: c.update(bogus={}), r"bogus: unknown key"),
    (lambda c: c.update(capture={"on_protective_stop": "wait_and_recover"}),
     r"capture\.on_protective_stop was renamed; use capture\.ask_operator_on_protective_stop"),
    (lambda c: c["arm"].update(on_protective_stop="abort"),
     r"arm\.on_protective_stop was renamed; use arm\.auto_unlock_protective_stop"),
    (lambda c: c["scene"].update(sed=1), r"scene\.sed: unknown key"),
    (lambda c: c["arm"].update(workspace={"min_m": [0, 0, 1], "max_m": [1, 1, 0]}),
     r"workspace min_m\.z=1\.0 must be below max_m\.z=0\.0"),
    (lambda c: c["camera"].update(source="replay"), r"replay_path"),
])
def test_bad_config_names_field_and_value(tmp_path, change, expected):
    cfg = sim_config(tmp_path)
    change(cfg)
    with pytest.raises(ConfigError, match=expected):
        parse_config(cfg)


def test_missing_config_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("session: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    bad.write_text("- just a list\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(bad)


def test_waypoints_file_resolved_relative_to_config(tmp_path):
    (tmp_path / "wp.csv").write_text(
        "x,y,z,rx,ry,rz\n0.4,0,0.6,3.14159,0,0\n0.4,0.02,0.6,3.14159,0,0\n")
    cfg = sim_config(tmp_path)
    cfg["trajectory"] = {"type": "waypoints", "file": "wp.csv"}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    poses = load_config(path).poses()
    assert len(poses) == 2 and abs(poses[1].translation_m[1] - 0.02) < 1e-12


def test_cli_bad_config_exits_nonzero_and_writes_nothing(tmp_path):
    cfg = sim_config(tmp_path)
    cfg["trajectory"]["start_m"] = [0.4, -0.03, 2.0]
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "acquisition.cli", "run", str(path),
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO_ROOT)
    assert proc.returncode == 2
    assert "trajectory pose 0" in proc.stderr and "z=2.0000 m is above" in proc.stderr
    assert not out.exists()
    assert not Path(cfg["session"]["output_dir"]).exists()
