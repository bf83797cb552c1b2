"""``camera.calibration``: validated in the config, recorded in the session, used by decode,
the per-capture analysis (quality check, ``check``), the arm comparison (camera-in-flange),
``doctor`` and ``info``.

The calibration file here is built from the simulator's true optics (``scene.true_optics``),
not fitted: a fit (``rlff-capture calibrate``) takes minutes, too slow for the default suite
(its own tests are in test_cmd_calibrate.py / test_lf_calibration.py).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from acquisition.camera_calibration import (
    CalibratedQualityHook,
    camera_mismatches,
    recorded_camera_pose,
    session_calibration,
)
from acquisition.cli import main
from acquisition.commands.doctor import diagnose
from acquisition.config import ConfigError, SessionConfig, load_config, parse_config
from acquisition.session import ResumeError, SessionRuntime, run_session
from drivers.base import ArmState, CapturedFile
from drivers.clock import ManualClock
from rlff import extract_rlff
from rlff import session as sf
from rlff.analysis import AnalysisSettings, analyse_lfr
from rlff.calib.result import CalibrationResult
from rlff.lightfield import LightField
from rlff.lytro.calibration import CalibrationStore
from sim.world.simworld import SimWorld
from tests.conftest import sim_config

TRUE_OPTICS = {"focus_distance_m": 0.8, "focal_scale": 1.01,
               "principal_point_offset_px": [1.5, -1.0], "radial_k": [0.08, 0.0],
               "camera_offset": {"xyz_m": [0.003, -0.002, 0.002], "rpy_deg": [0.6, -0.5, 0.4]}}


def _raw(tmp_path: Path, sensor: tuple[int, int] = (256, 192), n_poses: int = 2) -> dict:
    return sim_config(tmp_path, scene={"true_optics": TRUE_OPTICS, "refractive_objects": [],
                                       "lenslet": {"width_px": sensor[0],
                                                   "height_px": sensor[1]}},
                      trajectory={"n_poses": n_poses})


def true_calibration(config: SessionConfig, **changes) -> CalibrationResult:
    """The calibration a perfect board fit finds: the simulator's true H, distortion and
    camera-in-flange."""
    world = SimWorld(config.scene)
    to = world.settings.true_optics
    fields = dict(H=world.true_lightfield_H(), D_m=world.D,
                  distortion=np.asarray(to.radial_k, float),
                  camera_in_flange=config.arm.tool_offset.to_pose() @ to.camera_offset.to_pose(),
                  rms_ray_error_mm=0.0, rms_error_px=0.0, corners_used=0,
                  camera={"serial": "SIM0000001", "zoom_step": 0, "focus_step": 0},
                  session="sim_truth", created_utc="2026-12-15T00:00:00Z")
    return CalibrationResult(**{**fields, **changes})


def _with_calibration(tmp_path: Path, raw: dict, **changes) -> tuple[dict, CalibrationResult]:
    cal = true_calibration(parse_config(raw), **changes)
    path = cal.write(tmp_path / "calibration.json")
    return {**raw, "camera": {**raw["camera"], "calibration": str(path)}}, cal


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, dict, CalibrationResult, Path]:
    """A 2-capture session (1024 x 768 sensor: views big enough for RLFF) recorded with
    ``camera.calibration``."""
    tmp = tmp_path_factory.mktemp("calibrated")
    raw, cal = _with_calibration(tmp, _raw(tmp, (1024, 768)))
    path = run_session(parse_config(raw),
                       runtime=SessionRuntime(out_dir=tmp, clock=ManualClock())).path
    return path, raw, cal, tmp


def _plane_error_m(lf: LightField, truth_m: float) -> float:
    r = extract_rlff(lf)
    r = r[r.lambertian]
    assert len(r) >= 10
    return float(np.median(np.abs(r.pz1 - truth_m)))


def test_session_records_the_calibration_and_info_shows_it(session, capsys) -> None:
    path, raw, _cal, _tmp = session
    contents = sf.read_session(path)
    assert sf.CAMERA_CALIBRATION_ATTACHMENT in contents.attachment_names
    assert contents.attachment(sf.CAMERA_CALIBRATION_ATTACHMENT) == \
        Path(raw["camera"]["calibration"]).read_bytes()
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "camera_calibration.json" in out and "sim_truth" in out


def test_decode_uses_the_recorded_calibration_and_lowers_depth_error(session) -> None:
    """The issue's key test: decoded with the calibration, the RLFF depths of the table are
    far closer to the truth than with the metadata H."""
    path, _raw_cfg, cal, tmp = session
    assert main(["decode", str(path), "--out", str(tmp / "cal"), "--no-h-check"]) == 0
    assert main(["decode", str(path), "--out", str(tmp / "meta"), "--no-h-check",
                 "--metadata-h"]) == 0
    contents = sf.read_session(path)
    record = contents.good_captures[0]
    stem = Path(record.attachment).stem
    calibrated = LightField.load_npz(tmp / "cal" / f"{stem}.npz")
    metadata = LightField.load_npz(tmp / "meta" / f"{stem}.npz")
    assert np.allclose(calibrated.H, cal.H)
    assert not np.allclose(metadata.H, cal.H)
    world = SimWorld(parse_config(_raw_cfg).scene)
    truth = world.settings.true_optics.camera_pose(record.measured_pose).translation_m[2]
    err_cal, err_meta = _plane_error_m(calibrated, truth), _plane_error_m(metadata, truth)
    print(f"RLFF depth error of the table: metadata H {1e3 * err_meta:.1f} mm, calibration "
          f"{1e3 * err_cal:.1f} mm")
    assert err_cal < 0.2 * err_meta


def test_analysis_applies_the_calibration(session) -> None:
    """analyse_lfr (the quality check's and check's per-capture analysis) with the session's
    calibration gives the table's depth; without it (the default) the metadata H's."""
    path, raw, _cal, _tmp = session
    contents = sf.read_session(path)
    cal = session_calibration(contents)
    store = CalibrationStore(contents.attachment(sf.CALIBRATION_ATTACHMENT))
    record = contents.good_captures[0]
    lfr = contents.attachment(record.attachment)
    settings = AnalysisSettings(("rlff-mono",))
    truth = SimWorld(parse_config(raw).scene).settings.true_optics.camera_pose(
        record.measured_pose).translation_m[2]
    errs = []
    for c in (cal, None):
        a = analyse_lfr(lfr, store, settings, calibration=c)
        assert not a.error
        lam = a.rlff[a.rlff.lambertian]
        errs.append(float(np.median(np.abs(lam.pz1 - truth))))
    assert errs[0] < 0.2 * errs[1]


def test_arm_comparison_uses_the_calibrated_camera_in_flange(session) -> None:
    path, raw, cal, _tmp = session
    config = parse_config(raw)
    to = SimWorld(config.scene).settings.true_optics
    record = sf.read_session(path).good_captures[0]
    true_pose = to.camera_pose(record.measured_pose)
    calibrated = recorded_camera_pose(record, cal)
    assert calibrated.is_close(true_pose, 1e-6, 1e-6)
    assert not record.measured_pose.is_close(true_pose, 1e-3, 1e-3)
    assert recorded_camera_pose(record, None).is_close(record.measured_pose, 1e-12, 1e-12)

    class Hook:
        def after_capture(self, pose_index, attempt, captured, state) -> None:
            self.pose = state.pose

    inner = Hook()
    hook = CalibratedQualityHook(inner, config.arm.tool_offset.to_pose(), cal)
    state = ArmState(record.measured_pose, 0.0, 0, 0, False)
    hook.after_capture(0, 1, CapturedFile("x.LFR", b"", 0, 0), state)
    assert inner.pose.is_close(true_pose, 1e-6, 1e-6)


def test_resume_keeps_the_calibration_and_refuses_another(tmp_path: Path) -> None:
    raw, cal = _with_calibration(tmp_path, _raw(tmp_path))
    faulty = {**raw, "capture": {**raw["capture"], "retries": 0},
              "camera": {**raw["camera"], "faults": [{"at_capture": 1, "kind": "timeout"}]}}
    first = run_session(parse_config(faulty), runtime=SessionRuntime(
        out_dir=tmp_path, clock=ManualClock())).path
    assert set(sf.read_session(first).captured_pose_indices()) == {0}  # pose 1 is missing
    config = parse_config(raw)
    resumed = run_session(config, runtime=SessionRuntime(out_dir=tmp_path, resume=first,
                                                         clock=ManualClock())).path
    contents = sf.read_session(resumed)
    assert resumed != first and set(contents.captured_pose_indices()) == {0, 1}
    assert list(contents.attachment_names).count(sf.CAMERA_CALIBRATION_ATTACHMENT) == 1
    assert np.allclose(session_calibration(contents).H, cal.H)
    other = true_calibration(config, session="another").write(tmp_path / "other.json")
    changed = parse_config({**raw, "camera": {**raw["camera"], "calibration": str(other)}})
    with pytest.raises(ResumeError, match="different camera.calibration"):
        run_session(changed, runtime=SessionRuntime(out_dir=tmp_path, resume=first,
                                                    clock=ManualClock()))


@pytest.mark.parametrize("content, reason", [
    (None, "No such file"), ("{", "not JSON"), ('{"format": "x"}', "format"),
    ('{"format": "rlff-calibration/1", "H": [[1]]}', "bad or missing field")])
def test_bad_calibration_file_is_a_config_error_before_any_file(tmp_path: Path, content,
                                                               reason, capsys) -> None:
    raw = _raw(tmp_path)
    cal = tmp_path / "cal.json"
    if content is not None:
        cal.write_text(content)
    raw["camera"]["calibration"] = "cal.json"  # relative to the config file
    cfg_path = tmp_path / "session.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=reason) as e:
        load_config(cfg_path)
    assert "camera.calibration" in str(e.value) and str(cal) in str(e.value)
    assert main(["run", str(cfg_path)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "config error" in err and "calibration" in err and "cal.json" in err
    assert not (tmp_path / "sessions").exists()


def test_relative_calibration_path_resolves_next_to_the_config(tmp_path: Path) -> None:
    raw, _cal = _with_calibration(tmp_path, _raw(tmp_path))
    raw["camera"]["calibration"] = "calibration.json"
    (tmp_path / "cfg").mkdir()
    cfg_path = tmp_path / "cfg" / "session.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match="camera.calibration"):
        load_config(cfg_path)
    (tmp_path / "cfg" / "calibration.json").write_bytes((tmp_path / "calibration.json")
                                                        .read_bytes())
    assert load_config(cfg_path).camera.calibration == tmp_path / "cfg" / "calibration.json"


def _doctor(tmp_path: Path, exposure: dict, **changes):
    raw = _raw(tmp_path)
    raw["camera"]["exposure"] = exposure
    raw, _cal = _with_calibration(tmp_path, raw, **changes)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    return {c.name: c for c in diagnose(cfg_path)}["camera calibration"]


def test_doctor_warns_when_the_calibration_is_for_another_camera(tmp_path: Path) -> None:
    ok = _doctor(tmp_path, {"zoom_step": 0, "focus_step": 0})
    assert ok.ok and not ok.warning and "sim_truth" in ok.detail
    other = _doctor(tmp_path, {"zoom_step": 120, "focus_step": 0},
                    camera={"serial": "B5153300000", "zoom_step": 0, "focus_step": 0})
    assert other.ok and other.warning  # a warning, not a problem: exit code unchanged
    assert "serial B5153300000 (camera: SIM0000001)" in other.detail
    assert "zoom_step 0 (camera: 120)" in other.detail and "focus_step" not in other.detail
    unset = _doctor(tmp_path, {})
    assert unset.warning and "camera.exposure.zoom_step is not set" in unset.detail


def test_camera_mismatches_compares_serial_zoom_focus() -> None:
    cal = CalibrationResult(H=np.eye(5), D_m=1.0, distortion=np.zeros(2),
                            camera_in_flange=None, rms_ray_error_mm=0.0, rms_error_px=0.0,
                            corners_used=0, camera={"serial": "A", "zoom_step": 3,
                                                    "focus_step": 7})
    assert camera_mismatches(cal, "A", 3, 7) == []
    assert len(camera_mismatches(cal, "B", 4, 8)) == 3
    assert json.loads(cal.to_json())["camera"]["serial"] == "A"


def test_online_quality_check_decodes_and_judges_with_the_calibration(tmp_path: Path) -> None:
    """The on-line check's workers get the calibration (analysis with its H) and its verdicts
    compare SfM with the arm's camera pose through the calibrated camera-in-flange."""
    from acquisition.quality.check import QualityPlan, quality_plan_for
    from acquisition.quality.worker import AnalysisJob, analyse_capture, init_worker

    raw = _raw(tmp_path, (1024, 768))
    raw["quality"] = {"enabled": True, "min_features": 0, "recapture_on_fail": False,
                      "densify_on_unregistered": False, "max_wait_s": 0.0}
    raw, cal = _with_calibration(tmp_path, raw)
    config = parse_config(raw)
    started = []

    class KeepingPlan(QualityPlan):
        def start(self, *args, **kwargs):
            started.append(super().start(*args, **kwargs))
            return started[-1]

    plan = quality_plan_for(config)
    path = run_session(config, runtime=SessionRuntime(
        out_dir=tmp_path, clock=ManualClock(), quality=KeepingPlan(plan.q))).path
    contents = sf.read_session(path)
    per_capture = [q for q in contents.quality if not q.get("final")]
    assert len(per_capture) == 2 and len(started[0].verdicts) == 2
    to = SimWorld(config.scene).settings.true_optics
    poses = {c.pose_index: c.measured_pose for c in contents.good_captures}
    for v in started[0].verdicts:
        assert v.arm_pose.is_close(to.camera_pose(poses[v.analysis.pose_index]), 1e-6, 1e-6)
    # the worker's analysis, in process: the calibrated depths of the table
    record = contents.good_captures[0]
    truth = to.camera_pose(record.measured_pose).translation_m[2]
    job = AnalysisJob(0, 1, contents.attachment(record.attachment), "rlff-mono", "fast")
    errs = []
    for c in (cal, None):
        init_worker(contents.attachment(sf.CALIBRATION_ATTACHMENT), c)
        r = analyse_capture(job, keep_rlff=True)
        lam = r.rlff[r.rlff.lambertian]
        errs.append(float(np.median(np.abs(lam.pz1 - truth))))
    init_worker(None)
    assert errs[0] < 0.2 * errs[1]


def test_check_compares_with_the_calibrated_camera_pose(session) -> None:
    """``check`` (acquisition.check.report) decodes with the recorded calibration and compares SfM
    with the arm's camera poses through its camera-in-flange."""
    from acquisition.check.report import check_session

    path, raw, _cal, _tmp = session
    result = check_session(path, methods=("rlff-mono",))
    assert not result.warnings
    to = SimWorld(parse_config(raw).scene).settings.true_optics
    true_m = [to.camera_pose(c.measured_pose).translation_m
              for c in sf.read_session(path).good_captures]
    assert np.allclose(result.arm_m, true_m, atol=1e-9)


def test_apply_calibration_in_place_equals_a_new_array(session) -> None:
    """analyse_lfr resamples in the caller's decode buffer (the batch engine reads views from
    it): in place must give exactly what a new array gets."""
    from rlff.calib.apply import apply_calibration
    from rlff.lytro.container import read_lfr
    from rlff.lytro.decode import decode_lfr, frame_info

    path, _raw_cfg, cal, _tmp = session
    contents = sf.read_session(path)
    f = read_lfr(contents.attachment(contents.good_captures[0].attachment))
    store = CalibrationStore(contents.attachment(sf.CALIBRATION_ATTACHMENT))
    lf = decode_lfr(f, store.for_frame(frame_info(f)))
    fresh = apply_calibration(lf, cal)
    buf = lf.data.copy()
    inplace = apply_calibration(LightField(buf, lf.H, lf.D, weight=lf.weight), cal, out=buf)
    assert inplace.data is buf and np.array_equal(inplace.data, fresh.data)
    with pytest.raises(ValueError, match="out has shape"):
        apply_calibration(lf, cal, out=buf[:1])


def test_extract_does_not_apply_the_calibration_twice(session, capsys) -> None:
    path, raw, _cal, tmp = session
    out = tmp / "twice"
    assert main(["decode", str(path), "--out", str(out), "--no-h-check"]) == 0
    npz = sorted(out.glob("*.npz"))[0]
    capsys.readouterr()
    assert main(["extract", str(npz), "--out", str(tmp / "f.npz"), "--h-check", "off",
                 "--camera-calibration", raw["camera"]["calibration"]]) == 0
    said = capsys.readouterr()
    assert "already has the calibration's H" in " ".join((said.out + said.err).split())


def test_batch_check_plans_and_analyses_with_the_calibration(session) -> None:
    """The Dask engine of ``check`` (acquisition.check.engine*): the plan's arm poses are the true
    camera poses (calibrated camera-in-flange) and each capture is analysed with the H, in a
    cache entry of its own."""
    from acquisition.check.engine import CheckSettings, capture_jobs
    from acquisition.check.plan import plan_session
    from acquisition.check.tasks import analyse

    path, raw, _cal, _tmp = session
    plan = plan_session(path)
    assert plan.checkable and len(plan.camera_calibration_sha256) == 64
    to = SimWorld(parse_config(raw).scene).settings.true_optics
    records = sf.read_session(path).good_captures
    for c, rec in zip(plan.captures, records, strict=True):
        assert c.pose.is_close(to.camera_pose(rec.measured_pose), 1e-6, 1e-6)
    job = capture_jobs(plan, CheckSettings(("rlff-mono",)))[0]
    plain = dataclasses.replace(job, camera_calibration_sha256="", camera_calibration_offset=-1)
    assert job.key != plain.key
    truth = to.camera_pose(records[0].measured_pose).translation_m[2]
    errs = []
    for j in (job, plain):
        r = analyse(j, ("rlff-mono",))
        assert not r.error and r.views
        lam = r.rlff[r.rlff.lambertian]
        errs.append(float(np.median(np.abs(lam.pz1 - truth))))
    assert errs[0] < 0.2 * errs[1]
