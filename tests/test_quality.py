"""On-line quality check and closed loop, through ``acquisition.session.run_session``.

Pictures are rendered once per module (SimWorld, small lenslet sensor) and replayed by the
simulated camera from a folder in capture order, so each test decides exactly which capture is
bad: a saturated frame (re-capture), a view of an unrelated part of the table (does not
register: inserted view), or simply enough good views (early stop).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from acquisition.config import ConfigError, QualitySection
from acquisition.quality.check import judge, quality_plan_for
from acquisition.quality.worker import CaptureAnalysis
from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from rlff import session as sf
from rlff.geometry import Pose
from rlff.metrics import running_trajectory_error

START_Y, STEP_Y, N_POSES = -0.06, 0.03, 5
SCENE = {
    "seed": 3,
    "planes": [{"center_m": [0.4, 0.0, 0.0], "size_m": [1.2, 1.2],
                "texture": {"kind": "blobs", "feature_size_m": 0.02}}],
    "refractive_objects": [{"kind": "toric_lens", "center_m": [0.4, 0.0, 0.2],
                            "aperture_radius_m": 0.04, "f1_m": 0.3, "f2_m": 0.6}],
    "lenslet": {"width_px": 960, "height_px": 672, "focal_length_m": 1.87e-3,
                "calibration_steps": [[0, 0]], "lens_pitch_m": 1e-5, "mla_distance_m": 2.03e-5},
}


def pose_at(y_m: float) -> Pose:
    return Pose.from_rotvec(0.4, y_m, 0.5, math.pi, 0.0, 0.0)


@pytest.fixture(scope="module")
def pictures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path | bytes]:
    """LFR bytes of the five planned poses, a mid pose, a far view, a saturated frame, and the
    calibration archive on disk."""
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    world = SimWorld(SceneSettings.model_validate(SCENE))
    root = tmp_path_factory.mktemp("pictures")
    out: dict[str, Path | bytes] = {}
    for n in range(N_POSES):
        out[f"v{n}"] = world.capture_lfr(pose_at(START_Y + n * STEP_Y), frame_index=n)
    out["mid23"] = world.capture_lfr(pose_at(START_Y + 2.5 * STEP_Y), frame_index=10)
    out["far"] = world.capture_lfr(pose_at(0.35), frame_index=11)
    s = world.settings.lenslet
    full = np.full((s.height_px, s.width_px), s.white_level, np.uint16)
    out["saturated"] = bytes(world.lenslet.to_lfr(full, "SIM0000001", 12))
    tar = root / "caldata.tar"
    tar.write_bytes(world.calibration_archive())
    out["caldata"] = tar
    return out


def replay_config(make_sim_config, tmp_path: Path, pictures: dict, order: list[str],
                  **quality: object):
    folder = tmp_path / "replay"
    folder.mkdir()
    for n, name in enumerate(order):
        (folder / f"{n:04d}.LFR").write_bytes(pictures[name])
    return make_sim_config(
        camera={"type": "sim", "source": "replay", "replay_path": str(folder),
                "exposure_latency_s": 0.01},
        trajectory={"type": "linear", "start_m": [0.4, START_Y, 0.5],
                    "length_m": STEP_Y * (N_POSES - 1), "n_poses": N_POSES},
        scene=SCENE,
        quality={"enabled": True, "method": "rlff-mono", "max_wait_s": 60.0,
                 "min_features": 20, "calibration_archive": str(pictures["caldata"]),
                 # these tests are about the picture checks and the closed loop on this tiny
                 # sensor; the pose limits of the geometric verdict are tested in
                 # test_quality_geometry.py, on a scene where SfM is accurate
                 "max_pose_residual_mm": 1000.0, "max_pose_residual_deg": 180.0,
                 "max_reprojection_px": 100.0, **quality})


def run(config) -> sf.SessionContents:
    """The session; ``quality`` holds the per-capture statuses, ``final`` the session verdict
    (the last /quality/status message)."""
    outcome = run_session(config, runtime=SessionRuntime(
        clock=ManualClock(), quality=quality_plan_for(config)))
    contents = sf.read_session(outcome.path)
    contents.result = outcome.result  # type: ignore[attr-defined]
    final = [q for q in contents.quality if q.get("final")]
    assert len(final) == 1 and contents.quality[-1] is final[0]
    contents.final = final[0]  # type: ignore[attr-defined]
    contents.quality = [q for q in contents.quality if not q.get("final")]
    return contents


def test_online_check_publishes_status_per_capture(make_sim_config, tmp_path, pictures):
    config = replay_config(make_sim_config, tmp_path, pictures, [f"v{n}" for n in range(5)])
    s = run(config)
    assert s.result.status == "complete", s.result.message  # type: ignore[attr-defined]
    assert [(q["pose_index"], q["attempt"]) for q in s.quality] == [(n, 1) for n in range(5)]
    assert all(q["n_rlff"] >= 20 for q in s.quality)
    assert all(q["passed"] == q["registered"] for q in s.quality)  # unregistered = failed
    assert all(0 <= q["refracted_fraction"] <= 1 and q["queue_length"] >= 0
               and q["lag_s"] > 0 for q in s.quality)
    assert not s.quality[0]["registered"]  # one view cannot make a model
    assert s.quality[0]["reason"] == "not registered in the SfM model"
    assert s.final["session_verdict"] == "good"  # type: ignore[attr-defined]
    assert s.final["global_refinement_s"] > 0  # type: ignore[attr-defined]  # recorded
    assert [c["pose_index"] for c in s.final["captures"]] == list(range(5))  # type: ignore
    assert all(q["registered"] for q in s.quality[2:])
    last = s.quality[-1]
    assert last["model_n_frames"] == 5 and 0 < last["reprojection_error_px"] < 2.0
    assert 0 <= last["trajectory_error_mm"] < 30.0  # 30 mm steps; mono scale is fitted
    assert s.decisions == []
    assert_messages_match_schema(s.quality, "rlff.QualityStatus")


def assert_messages_match_schema(messages: list[dict], schema_name: str) -> None:
    """Every declared field has its declared JSON type (a NaN must be left out, not null)."""
    from rlff.session import SCHEMAS

    kinds = {"number": (int, float), "integer": (int,), "string": (str,), "boolean": (bool,),
             "object": (dict,), "array": (list,)}
    props = SCHEMAS[schema_name]["properties"]
    bad = [(n, k, v) for n, m in enumerate(messages) for k, v in m.items() if k in props
           and (not isinstance(v, kinds[props[k]["type"]])
                or (props[k]["type"] in ("number", "integer") and isinstance(v, bool)))]
    assert not bad, bad


def test_the_schema_check_catches_a_null_number():
    with pytest.raises(AssertionError):
        assert_messages_match_schema([{"trajectory_error_mm": None}], "rlff.QualityStatus")


def test_saturated_capture_is_recaptured_with_shorter_shutter(make_sim_config, tmp_path,
                                                               pictures):
    order = ["v0", "saturated", "v1", "v2", "v3", "v4"]
    config = replay_config(make_sim_config, tmp_path, pictures, order)
    s = run(config)
    assert s.result.status == "complete"  # type: ignore[attr-defined]
    bad = next(q for q in s.quality if q["pose_index"] == 1 and q["attempt"] == 1)
    assert not bad["passed"] and bad["reason"].startswith("saturated")
    assert [d["action"] for d in s.decisions] == ["recapture"]
    assert s.decisions[0]["pose_index"] == 1 and "saturated" in s.decisions[0]["reason"]
    redo = next(c for c in s.captures if c.pose_index == 1 and c.attempt == 2)
    assert redo.event["role"] == "recapture"
    assert redo.event["exposure"]["shutter_s"] == pytest.approx(
        config.camera.exposure.shutter_s * config.quality.recapture_exposure_scale)
    good = next(q for q in s.quality if q["pose_index"] == 1 and q["attempt"] == 2)
    assert not good["reason"].startswith("saturated")  # on-line it may wait for a model
    final = next(c for c in s.final["captures"]  # type: ignore[attr-defined]
                 if c["pose_index"] == 1 and c["attempt"] == 2)
    assert final["passed"] and final["registered"]


def test_unregistered_view_gets_an_intermediate_pose(make_sim_config, tmp_path, pictures):
    order = ["v0", "v1", "v2", "far", "mid23", "v4"]
    config = replay_config(make_sim_config, tmp_path, pictures, order)
    s = run(config)
    far = next(q for q in s.quality if q["pose_index"] == 3 and q["attempt"] == 1)
    assert not far["passed"] and not far["registered"]
    assert far["reason"] == "not registered in the SfM model"
    inserts = [d for d in s.decisions if d["action"] == "insert"]
    assert len(inserts) == 1 and "did not register" in inserts[0]["reason"]
    inserted = next(c for c in s.captures if c.event.get("role") == "inserted")
    expected_y = START_Y + 2.5 * STEP_Y  # half-way between poses 2 and 3
    assert inserted.event["commanded_pose"]["translation_m"][1] == pytest.approx(
        expected_y, abs=1e-3)
    mid = next(q for q in s.quality if q["role"] == "inserted")
    assert mid["registered"]


def test_stops_early_when_enough_views_registered(make_sim_config, tmp_path, pictures):
    config = replay_config(make_sim_config, tmp_path, pictures, [f"v{n}" for n in range(5)],
                           stop_when_registered=3)
    s = run(config)
    result = s.result  # type: ignore[attr-defined]
    assert result.status == "stopped_early" and "3 captures registered" in result.message
    assert len([c for c in s.good_captures]) == 3
    assert [d["action"] for d in s.decisions] == ["stop"]


def test_judge_names_the_failed_check() -> None:
    q = QualitySection(min_features=30, min_sharpness=1e-3, max_saturated_fraction=0.05)
    ok = CaptureAnalysis(0, 1, "planned", n_rlff=50, n_keypoints=60, sharpness=0.01)
    assert judge(ok, q) == (True, "ok")
    few = CaptureAnalysis(0, 1, "planned", n_rlff=10, n_keypoints=60, sharpness=0.01)
    assert judge(few, q)[1].startswith("too few features: 10")
    blur = CaptureAnalysis(0, 1, "planned", n_rlff=50, sharpness=1e-4)
    assert judge(blur, q)[1].startswith("blurred")
    sat = CaptureAnalysis(0, 1, "planned", n_rlff=50, sharpness=0.01, saturated_fraction=0.5)
    assert judge(sat, q)[1].startswith("saturated: 50.0%")
    sift = QualitySection(method="sift-mono", min_features=30)
    assert judge(few, sift) == (True, "ok")  # SIFT methods count keypoints


def test_factory_without_calibration_raises(make_sim_config, tmp_path, pictures):
    config = replay_config(make_sim_config, tmp_path, pictures, ["v0"])
    config = config.model_copy(update={"quality": config.quality.model_copy(
        update={"calibration_archive": tmp_path / "missing.tar"})})
    with pytest.raises(ConfigError, match="calibration_archive"):
        run(config)
    assert quality_plan_for(config.model_copy(update={"quality": QualitySection()})) is None


def test_running_trajectory_error_handles_collinear_paths() -> None:
    ref = [Pose.from_rotvec(0.0, 0.01 * n, 0.5, math.pi, 0, 0) for n in range(4)]
    est = [Pose(p.translation_m * 3.0, p.rotation) for p in ref]  # scaled model
    t_mm, r_deg = running_trajectory_error(est, ref)  # type: ignore[misc]
    assert t_mm == pytest.approx(0.0, abs=1e-9) and r_deg == pytest.approx(0.0, abs=1e-6)
    assert running_trajectory_error([est[0], None, None, None], ref) is None


def test_a_capture_whose_extraction_fails_is_reported_not_raised(pictures, monkeypatch):
    import rlff.analysis
    from acquisition.quality.worker import AnalysisJob, analyse_capture, init_worker

    def broken(lf, mode):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    init_worker(Path(pictures["caldata"]).read_bytes())
    monkeypatch.setattr(rlff.analysis, "extract_rlff", broken)
    out = analyse_capture(AnalysisJob(0, 1, pictures["v0"], "rlff-mono", "fast", "planned"))
    assert out.error.startswith("feature extraction failed: LinAlgError")
    assert judge(out, QualitySection()) == (False, out.error)
