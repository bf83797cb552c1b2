"""Issue 13 items 15 and 16 through the real CLI and the real ur_rtde client: a session with the
UR controller emulator and the *simulated* camera captures every pose (the camera renders at
the arm's reported pose), and the recorded pose stream shows each move from its start."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from acquisition.commands.doctor import diagnose
from rlff import session as sf
from tests.conftest import REPO_ROOT, sim_config

pytest.importorskip("rtde_control")

from tests.ur_fixtures import cli_ur_emulator  # noqa: E402

CLI = [sys.executable, "-m", "acquisition.cli"]


def test_ur_emulator_with_simulated_camera_records_the_moves(tmp_path):
    with cli_ur_emulator() as host:
        cfg = sim_config(tmp_path, trajectory={"n_poses": 3})
        cfg["arm"] = {**cfg["arm"], "type": "ur", "host": host, "rtde_frequency_hz": 100.0,
                      "speed_m_s": 0.15}
        cfg["arm"].pop("poll_period_s")
        path = tmp_path / "ur_sim.yaml"
        path.write_text(yaml.safe_dump(cfg))
        checks = {c.name: c for c in diagnose(path, 2.0)}
        assert all(c.ok for c in checks.values()), [c for c in checks.values() if not c.ok]
        out = tmp_path / "out"
        run = subprocess.run([*CLI, "run", str(path), "--out", str(out)], cwd=REPO_ROOT,
                             capture_output=True, text=True, timeout=180)
        assert run.returncode == 0, run.stderr
    session = next(out.glob("*.mcap"))
    assert sf.read_session(session).captured_pose_indices() == {0, 1, 2}
    with session.open("rb") as f:
        reader = make_reader(f)
        records = [(ch.topic, json.loads(m.data)) for _, ch, m in
                   reader.iter_messages(topics=["/arm/state", "/capture"])]
    # split the state stream at the captures: the samples of each move
    moves: list[list[dict]] = [[]]
    for topic, body in records:
        if topic == "/capture":
            moves.append([])
        else:
            moves[-1].append(body)
    for before, samples in zip(moves[:-1], moves[1:-1], strict=False):
        moving = [s for s in samples if s["moving"]]
        assert len(moving) >= 3, f"{len(moving)} moving samples in a move"
        start = np.array(before[-1]["pose_ur"][:3]) if before else None
        if start is not None:  # the first sample of a move is near where it started
            first = np.array(samples[0]["pose_ur"][:3])
            assert np.linalg.norm(first - start) < 0.005
