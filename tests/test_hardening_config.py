"""Config hardening (issue 13 items 1, 7, 8, 13, 19): every number finite and in a physical range,
no booleans as numbers, bounded sizes, a strict YAML loader, and one-line messages."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from acquisition.config import ConfigError, load_config, parse_config
from drivers.errors import WorkspaceViolation
from drivers.settings import WorkspaceBox
from rlff.geometry import Pose
from tests.conftest import sim_config

NAN, INF = float("nan"), float("inf")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    return path


def _dump(cfg: dict[str, Any]) -> str:
    return yaml.safe_dump(cfg, sort_keys=False)


# ---- item 1: NaN must never be inside ------------------------------------------------------
@pytest.mark.parametrize("key", ["min_m", "max_m"])
def test_nan_workspace_is_rejected(tmp_path: Path, key: str) -> None:
    cfg = sim_config(tmp_path)
    cfg["arm"]["workspace"][key] = [NAN, NAN, NAN]
    with pytest.raises(ConfigError, match=rf"arm\.workspace\.{key}.*finite"):
        parse_config(cfg)


def test_nan_workspace_from_yaml_text_is_rejected(tmp_path: Path) -> None:
    text = _dump(sim_config(tmp_path)).replace("- 0.9\n", "- .nan\n")
    assert ".nan" in text
    with pytest.raises(ConfigError, match="finite"):
        load_config(_write(tmp_path, text))


def test_workspace_violation_fails_closed() -> None:
    box = WorkspaceBox(min_m=(0, 0, 0), max_m=(1, 1, 1))
    assert box.violation(np.array([0.5, 0.5, 0.5])) is None
    assert box.violation(np.array([0.5, NAN, 0.5])) is not None
    assert box.violation(np.array([INF, 0.5, 0.5])) is not None
    assert not box.contains(np.array([0.5, NAN, 0.5]))
    # a box that escaped validation (model_construct) with NaN limits contains nothing
    broken = WorkspaceBox.model_construct(min_m=(NAN, NAN, NAN), max_m=(NAN, NAN, NAN))
    assert broken.violation(np.array([0.5, 0.5, 0.5])) is not None
    assert not broken.contains(np.array([0.5, 0.5, 0.5]))


def test_check_target_at_run_time_fails_closed(make_sim_config: Any) -> None:
    from drivers.clock import ManualClock
    from sim.fakes.arm import FakeArm as SimArm

    config = make_sim_config()
    ws = WorkspaceBox.model_construct(min_m=(NAN, NAN, NAN), max_m=(NAN, NAN, NAN))
    arm = SimArm(config.arm, ManualClock())
    arm.settings = config.arm.model_copy(update={"workspace": ws})  # escaped validation
    with pytest.raises(WorkspaceViolation):
        arm.check_target(Pose.from_rotvec(0.4, 0.0, 3.0, math.pi, 0, 0))
    ws_ok = config.arm.workspace
    arm.settings = config.arm.model_copy(update={"workspace": ws_ok, "speed_m_s": NAN})
    with pytest.raises(WorkspaceViolation):
        arm.check_target(Pose.from_rotvec(0.4, 0.0, 0.5, math.pi, 0, 0))
    with pytest.raises(ValueError, match="non-finite"):  # a NaN target cannot even be built
        Pose(np.array([0.4, NAN, 0.5]), np.eye(3))


# ---- item 13: physical ranges, no booleans, bounded sizes ----------------------------------
@pytest.mark.parametrize(("section", "key", "value"), [
    ("arm", "settle_time_s", INF),
    ("arm", "poll_period_s", 1e308),
    ("arm", "move_timeout_s", INF),
    ("arm", "max_speed_m_s", INF),
    ("arm", "speed_m_s", 1e6),
    ("arm", "acceleration_m_s2", NAN),
    ("capture", "retry_delay_s", INF),
    ("camera", "capture_timeout_s", 1e308),
    ("camera", "exposure_latency_s", INF),
    ("trajectory", "n_poses", 10**12),
    ("trajectory", "n_poses", 10**7),
    ("trajectory", "length_m", 1e308),
    ("quality", "max_wait_s", INF),
])
def test_out_of_range_numbers_are_rejected(tmp_path: Path, section: str, key: str,
                                           value: float) -> None:
    cfg = sim_config(tmp_path)
    cfg.setdefault(section, {})[key] = value
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"{section}\.{key}"):
        parse_config(cfg)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize(("section", "key"), [
    ("arm", "speed_m_s"), ("arm", "settle_time_s"), ("capture", "retries"),
    ("camera", "capture_timeout_s"), ("trajectory", "n_poses"), ("trajectory", "length_m"),
    ("quality", "min_features"), ("quality", "workers"),
])
def test_booleans_are_not_numbers(tmp_path: Path, section: str, key: str) -> None:
    cfg = sim_config(tmp_path)
    cfg.setdefault(section, {})[key] = True
    with pytest.raises(ConfigError, match=rf"{section}\.{key}.*boolean"):
        parse_config(cfg)


def test_boolean_inside_a_vector_is_rejected(tmp_path: Path) -> None:
    cfg = sim_config(tmp_path)
    cfg["trajectory"]["start_m"] = [0.4, True, 0.6]
    with pytest.raises(ConfigError, match=r"trajectory\.start_m.*boolean"):
        parse_config(cfg)


@pytest.mark.parametrize("traj", [
    {"type": "grid", "center_m": [0.4, 0, 0.6], "rows": 100_000, "cols": 100_000,
     "spacing_m": 1e-9},
    {"type": "grid", "center_m": [0.4, 0, 0.6], "rows": 200, "cols": 200, "spacing_m": 1e-6},
    {"type": "waypoints", "poses_ur": [[0.4, 0, 0.6, 3.14, 0, 0]] * 200_000},
    {"type": "arc", "target_m": [0.4, 0, 0.4], "radius_m": 0.1, "start_angle_deg": 0,
     "end_angle_deg": 90, "n_poses": 10_000_000},
])
def test_huge_trajectories_are_refused_quickly(tmp_path: Path, traj: dict[str, Any]) -> None:
    cfg = sim_config(tmp_path)
    cfg["trajectory"] = traj
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="trajectory"):
        parse_config(cfg)
    assert time.perf_counter() - t0 < 3.0


def test_waypoint_file_with_nan_or_too_many_rows(tmp_path: Path) -> None:
    cfg = sim_config(tmp_path)
    f = tmp_path / "w.csv"
    f.write_text("0.4,0,0.6,3.14,0,0\n0.4,nan,0.6,3.14,0,0\n")
    cfg["trajectory"] = {"type": "waypoints", "file": str(f)}
    with pytest.raises(ConfigError, match="row 2.*finite"):
        parse_config(cfg)
    f.write_text("0.4,0,0.6,3.14,0,0\n" * 20_001)
    with pytest.raises(ConfigError, match="more than"):
        parse_config(cfg)


def test_deep_list_nesting_is_a_config_error(tmp_path: Path) -> None:
    path = _write(tmp_path, "session:\n  notes: " + "[" * 10_000 + "]" * 10_000 + "\n")
    with pytest.raises(ConfigError, match="nested deeper"):
        load_config(path)


# ---- items 7 and 8: aliases, duplicate keys -----------------------------------------------
def test_alias_bomb_is_refused_fast(tmp_path: Path) -> None:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    base = _dump(sim_config(tmp_path))
    text = "\n".join(lines) + "\n" + base.replace("session:\n", "session:\n  notes: *a9\n", 1)
    path = _write(tmp_path, text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="anchors|aliases"):
        load_config(path)
    assert time.perf_counter() - t0 < 2.0


def test_duplicate_section_names_both_lines(tmp_path: Path) -> None:
    base = _dump(sim_config(tmp_path))
    text = base + "arm:\n  type: sim\n  workspace: {min_m: [-9, -9, -9], max_m: [9, 9, 9]}\n"
    first = 1 + base.splitlines().index("arm:")
    second = 1 + len(base.splitlines())
    with pytest.raises(ConfigError, match=rf"duplicate key 'arm' on line {first} and line "
                                          rf"{second}"):
        load_config(_write(tmp_path, text))


def test_duplicate_nested_key(tmp_path: Path) -> None:
    text = _dump(sim_config(tmp_path)).replace("  speed_m_s: 0.2\n",
                                               "  speed_m_s: 0.2\n  speed_m_s: 0.25\n")
    with pytest.raises(ConfigError, match="duplicate key 'speed_m_s'"):
        load_config(_write(tmp_path, text))


# ---- item 19: one-line messages, output_dir a file -----------------------------------------
def test_yaml_syntax_error_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, "session: [unclosed\narm: {\n"))
    assert "\n" not in str(info.value) and "line" in str(info.value)


def test_output_dir_that_is_a_file_is_a_config_error(tmp_path: Path) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    cfg = sim_config(tmp_path)
    cfg["session"]["output_dir"] = str(f)
    with pytest.raises(ConfigError, match="session.output_dir.*not a folder"):
        parse_config(cfg)


def test_every_message_is_one_line_for_a_vector_overflow(tmp_path: Path) -> None:
    cfg = sim_config(tmp_path)
    cfg["trajectory"]["direction"] = [1e200, 1e200, 0]
    with _no_warnings(), pytest.raises(ConfigError) as info:
        parse_config(cfg)
    assert "\n" not in str(info.value)


class _no_warnings:  # noqa: N801 - used as a context manager name
    def __enter__(self) -> None:
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc: object) -> None:
        self._cm.__exit__(*exc)


def test_shipped_configs_still_validate() -> None:
    from tests.conftest import REPO_ROOT

    for name in ("sim_demo.yaml", "lab_ur_illum.yaml"):
        assert load_config(REPO_ROOT / "configs" / name).poses()
