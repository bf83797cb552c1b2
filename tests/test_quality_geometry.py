"""The quality check's geometric verdict, on simulated sessions with the fakes.

The camera renders each capture at the simulated camera's true pose; faults make the arm
report something else: a pose 10 mm off (``FakeArm`` ``pose_offset`` fault), a camera mounted
other than the config's ``tool_offset`` says, or a picture of an unrelated view (replayed).
Each must fail with a reason naming the residual; a clean session passes every capture.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest
from rich.console import Console

from acquisition.inspect import print_info
from acquisition.quality.check import quality_plan_for
from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from rlff import session as sf
from rlff.geometry import Pose

N_POSES, START_Y, STEP_Y, Z_M = 6, -0.05, 0.02, 0.6
#: the textured table only, the demo's sensor: SfM is accurate, so the verdict is about poses
SCENE = {"seed": 5, "refractive_objects": [],
         "planes": [{"center_m": [0.4, 0.0, 0.0], "size_m": [1.2, 1.2],
                     "texture": {"kind": "blobs", "feature_size_m": 0.015}}],
         "lenslet": {"calibration_steps": [[0, 0]]}}
QUALITY = {"enabled": True, "method": "sift-mono", "max_wait_s": 60.0, "min_features": 20,
           "recapture_on_fail": False, "densify_on_unregistered": False}


def config(make_sim_config, tmp_path: Path, arm: dict | None = None,
           camera: dict | None = None, **quality: object):
    return make_sim_config(
        arm={"tool_offset": {"xyz_m": [0.0, 0.0, 0.08]}, **(arm or {})},
        camera=camera or {"type": "sim", "exposure_latency_s": 0.01},
        trajectory={"type": "linear", "start_m": [0.4, START_Y, Z_M],
                    "length_m": STEP_Y * (N_POSES - 1), "n_poses": N_POSES},
        scene=SCENE, quality={**QUALITY, **quality})


def run(cfg) -> sf.SessionContents:
    outcome = run_session(cfg, runtime=SessionRuntime(clock=ManualClock(),
                                                      quality=quality_plan_for(cfg)))
    contents = sf.read_session(outcome.path)
    assert outcome.result.status == "complete", outcome.result.message
    return contents


def final(s: sf.SessionContents) -> dict:
    last = s.quality[-1]
    assert last["pose_index"] == -1 and last["final"]
    return last


def per_capture(s: sf.SessionContents) -> list[dict]:
    return [q for q in s.quality if q["pose_index"] >= 0]


def test_clean_session_passes_every_capture(make_sim_config, tmp_path):
    s = run(config(make_sim_config, tmp_path))
    verdict = final(s)
    assert verdict["session_verdict"] == "good", verdict["reason"]
    assert len(verdict["captures"]) == N_POSES
    assert all(c["passed"] and c["registered"] for c in verdict["captures"])
    assert max(c["residual_mm"] for c in verdict["captures"]) < 3.0  # limit: 5 mm
    assert all(q["passed"] for q in per_capture(s)[2:])  # the first two wait for a model


def test_pose_reported_10_mm_away_fails_naming_the_residual(make_sim_config, tmp_path):
    # from the move to pose 4 on, the arm reports a position 10 mm from the true one
    faults = [{"at_move": 4, "kind": "pose_offset", "offset_m": [0.01, 0.0, 0.0]}]
    s = run(config(make_sim_config, tmp_path, arm={"faults": faults}))
    verdict = final(s)
    assert verdict["session_verdict"] == "bad"
    bad = {c["pose_index"]: c for c in verdict["captures"] if not c["passed"]}
    assert list(bad) == [4]
    assert "pose residual" in bad[4]["reason"] and "mm" in bad[4]["reason"]
    assert bad[4]["residual_mm"] == pytest.approx(10.0, abs=2.5)
    assert "pose 4: pose residual" in verdict["reason"]
    online = next(q for q in per_capture(s) if q["pose_index"] == 4)  # 5 registered: judged
    out = io.StringIO()
    print_info(s.path, Console(file=out, width=200))
    assert "quality: session verdict bad: pose 4: pose residual" in out.getvalue()
    assert not online["passed"] and "pose residual" in online["reason"]


def test_wrong_tool_offset_fails_naming_the_residual(make_sim_config, tmp_path):
    # the camera is really mounted turned 8 deg about its optical axis; the config says 0
    mount = {"xyz_m": [0.0, 0.0, 0.08], "rpy_deg": [0.0, 0.0, 8.0]}
    s = run(config(make_sim_config, tmp_path, arm={"camera_mount": mount}))
    verdict = final(s)
    assert verdict["session_verdict"] == "bad"
    failed = [c for c in verdict["captures"] if not c["passed"]]
    assert failed and all("pose residual" in c["reason"] for c in failed)


def test_unrelated_view_fails_naming_the_residual(make_sim_config, tmp_path):
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    world = SimWorld(SceneSettings.model_validate(SCENE))
    folder = tmp_path / "replay"
    folder.mkdir()
    down = (math.pi, 0.0, 0.0)
    ys = [START_Y + k * STEP_Y for k in range(N_POSES)]
    ys[3] = ys[3] + 0.035  # the 4th picture shows another part of the table
    for k, y in enumerate(ys):
        (folder / f"{k:04d}.LFR").write_bytes(world.capture_lfr(
            Pose.from_rotvec(0.4, y, Z_M, *down), frame_index=k))
    (tmp_path / "caldata.tar").write_bytes(world.calibration_archive())
    s = run(config(make_sim_config, tmp_path, camera={
        "type": "sim", "source": "replay", "replay_path": str(folder),
        "exposure_latency_s": 0.01}, calibration_archive=str(tmp_path / "caldata.tar")))
    verdict = final(s)
    assert verdict["session_verdict"] == "bad"
    bad = {c["pose_index"]: c for c in verdict["captures"] if not c["passed"]}
    assert list(bad) == [3] and "pose residual" in bad[3]["reason"]
