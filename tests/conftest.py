"""Shared fixtures. Real data lives outside the repo in ../shared/data/real (or $RLFF_REAL_DATA)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def real_data_dir() -> Path:
    env = os.environ.get("RLFF_REAL_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data" / "real"


@pytest.fixture
def real_data() -> Path:
    """Folder of the real light-field files; skips the test with a clear message if absent."""
    d = real_data_dir()
    if not d.is_dir():
        pytest.skip(f"real light-field data not found at {d} (set RLFF_REAL_DATA to its folder)")
    return d


def sim_config(tmp_path: Path, **sections: dict) -> dict:
    """A small, fast simulated session config as a dict; ``sections`` update its sections."""
    cfg = {
        "session": {"name": "test_session", "output_dir": str(tmp_path / "sessions")},
        "arm": {"type": "sim", "speed_m_s": 0.2, "acceleration_m_s2": 1.0,
                "settle_time_s": 0.01, "poll_period_s": 0.01,
                "workspace": {"min_m": [0.1, -0.4, 0.3], "max_m": [0.7, 0.4, 0.9]}},
        "camera": {"type": "sim", "exposure_latency_s": 0.01, "capture_timeout_s": 1.0},
        "capture": {"retries": 2, "retry_delay_s": 0.0},
        "trajectory": {"type": "linear", "start_m": [0.4, -0.03, 0.6], "length_m": 0.06,
                       "n_poses": 4},
        # a tiny scene and sensor so a capture renders in ~0.1 s
        "scene": {"seed": 3, "camera": {"n_views": [5, 5], "n_pixels": [24, 32]},
                  "lenslet": {"width_px": 256, "height_px": 192}},
    }
    for name, values in sections.items():
        if values is None:
            cfg.pop(name, None)
        else:
            cfg[name] = {**cfg.get(name, {}), **values}
    return cfg


@pytest.fixture
def make_sim_config(tmp_path: Path):
    """Factory: ``make_sim_config(arm={...}, ...)`` -> validated SessionConfig."""
    from acquisition.config import parse_config

    def make(**sections: dict):
        return parse_config(sim_config(tmp_path, **sections))

    return make


@pytest.fixture
def box_factory() -> Iterator[Any]:
    """Fake serial sync boxes on ptys, ``make(clock, **faults)``; stopped after the test."""
    from sim.emulators.fake_sync_box import FakeSyncBox

    boxes: list[Any] = []

    def make(clock: Any, **kwargs: Any) -> Any:
        box = FakeSyncBox(clock, **kwargs).start()
        boxes.append(box)
        return box
    yield make
    for box in boxes:
        box.stop()
