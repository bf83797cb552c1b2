"""On-line quality check: RLFF + SfM after each capture, and the closed loop on its results.

Data flow (the arm never waits unless ``quality.max_wait_s`` > 0):

1. :meth:`QualityChecker.after_capture` (orchestrator thread) hands the LFR bytes to a
   ``ProcessPoolExecutor`` (``quality.workers`` processes) that decodes, checks the picture
   (saturation, sharpness) and extracts features (:mod:`acquisition.quality.worker`).
2. One SfM thread takes the finished analyses in capture order and registers each good view
   into the current COLMAP model (:class:`rlff.sfm.IncrementalSfM`, continuing the model).
   With ``quality.sfm_online: bounded`` (the default) that work per capture does not grow
   with the session; the global refinement it needs now and then (each 10 % of growth) runs
   only when no capture is waiting (:attr:`QualityChecker.refinements` records each).
3. Whenever the orchestrator calls in, finished verdicts are published
   (``recorder.record_quality``, schema ``rlff.QualityStatus``, plus progress notes) and the
   policies of :mod:`acquisition.quality.check` decide: ``recapture`` a picture that failed
   (few features, saturated, blurred; shorter shutter when saturated), ``insert`` a view
   half-way between the last registered pose and one that did not register, or ``stop`` when
   ``stop_when_registered`` captures are registered (and the error target is met).
4. The geometric verdict (:mod:`acquisition.quality.verdict`): a capture passes only if it
   registered and its SfM pose agrees with the arm's within ``quality.max_pose_residual_mm``
   / ``_deg`` and its reprojection error within ``quality.max_reprojection_px``; a capture that
   registered but disagrees is re-captured like a bad picture. When the session ends
   (:meth:`QualityChecker.close`) every verdict is recomputed against the final model and a
   session verdict (good, or bad with the reasons) is published on ``/quality/status``
   (``pose_index`` -1, ``final`` true) and in the progress display.
"""

from __future__ import annotations

import math
import multiprocessing
import queue
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from acquisition.config import ConfigError, QualitySection, SessionConfig
from acquisition.live.sfm import SfmSnapshot, sfm_snapshot
from acquisition.orchestrator import ProgressSink, QualityAction
from acquisition.quality.verdict import (
    CaptureVerdict,
    GeometryLimits,
    SessionVerdict,
    judge_geometry,
    residuals_for,
    session_verdict,
)
from acquisition.quality.worker import AnalysisJob, CaptureAnalysis, analyse_capture, init_worker
from acquisition.recorder import SessionRecorder
from drivers.base import ArmState, CapturedFile
from rlff.calib.result import CalibrationResult
from rlff.geometry import Pose
from rlff.metrics import running_trajectory_error
from rlff.sfm import IncrementalSfM, OnlineOptions, SfmOptions

#: captures the on-line geometric verdict fits its Sim3 on (the newest), so its cost per
#: capture does not grow with the session; the end-of-session verdict uses all of them
ONLINE_WINDOW = 30


@dataclass(frozen=True)
class Refinement:
    """One global refinement of the on-line model during the session: its size, the
    captures queued for the check when it started (the check starts one only when none is)
    and when it ended (those arrived meanwhile and waited for it), and its wall time."""

    model_n_frames: int
    queued_at_start: int
    queued_at_end: int
    elapsed_s: float


@dataclass
class Verdict:
    """The check's result for one capture (one ``rlff.QualityStatus`` message)."""

    analysis: CaptureAnalysis
    arm_pose: Pose
    passed: bool
    reason: str
    registered: bool = False
    reprojection_error_px: float = math.nan
    trajectory_error_mm: float = math.nan
    trajectory_error_deg: float = math.nan
    model_n_frames: int = 0
    register_s: float = 0.0
    lag_s: float = 0.0
    queue_length: int = 0
    pose_residual_mm: float = math.nan
    pose_residual_deg: float = math.nan
    track_length: float = math.nan
    matched_captures: int = 0  #: earlier captures it was matched with (bounded on-line SfM)
    #: why it failed: "picture" (before SfM), "unregistered", "geometry"; "" when passed
    failure: str = ""
    sfm: SfmSnapshot | None = None  # the model after this capture (file + live view)

    @property
    def key(self) -> tuple[int, int]:
        return self.analysis.pose_index, self.analysis.attempt

    def status(self) -> dict[str, Any]:
        """JSON body for ``/quality/status`` (nan values are left out)."""
        a = self.analysis
        body: dict[str, Any] = {
            "pose_index": a.pose_index, "attempt": a.attempt, "role": a.role,
            "registered": self.registered, "n_features": a.n_rlff
            if a.features is None or a.features.is_rlff else a.n_keypoints,
            "n_rlff": a.n_rlff, "n_refracted": a.n_refracted, "n_keypoints": a.n_keypoints,
            "refracted_fraction": a.refracted_fraction, "saturated_fraction":
            a.saturated_fraction, "sharpness": a.sharpness,
            "reprojection_error_px": self.reprojection_error_px,
            "trajectory_error_mm": self.trajectory_error_mm,
            "trajectory_error_deg": self.trajectory_error_deg,
            "model_n_frames": self.model_n_frames, "queue_length": self.queue_length,
            "lag_s": self.lag_s, "decode_s": a.decode_s, "extract_s": a.extract_s,
            "register_s": self.register_s, "pose_residual_mm": self.pose_residual_mm,
            "pose_residual_deg": self.pose_residual_deg, "track_length": self.track_length,
            "matched_captures": self.matched_captures, "passed": self.passed, "reason": self.reason,
            "h_check": a.h_check, "h_check_message": a.h_check_message}
        return {k: v for k, v in body.items() if not (isinstance(v, float) and math.isnan(v))}

    def note(self) -> str:
        a = self.analysis
        err = "" if math.isnan(self.pose_residual_mm) else \
            f", residual {self.pose_residual_mm:.1f} mm {self.pose_residual_deg:.2f} deg"
        reg = "registered" if self.registered else "NOT registered"
        return (f"check pose {a.pose_index + 1} attempt {a.attempt}: {reg}, {a.n_rlff} RLFF "
                f"({100 * a.refracted_fraction if a.n_rlff else 0:.0f}% refracted){err}, "
                f"lag {self.lag_s:.1f} s, queue {self.queue_length}"
                + ("" if self.passed else f" - {self.reason}")
                + (" - H check: features inconsistent with H or mostly refracted (see "
                   "/quality/status h_check_message)"
                   if a.h_check in ("inconsistent", "corrected") else ""))


def judge(analysis: CaptureAnalysis, q: QualitySection) -> tuple[bool, str]:
    """Picture-level checks (before SfM): (passed, reason naming the failed check)."""
    if analysis.error:
        return False, analysis.error
    if analysis.saturated_fraction > q.max_saturated_fraction:
        return False, (f"saturated: {100 * analysis.saturated_fraction:.1f}% of pixels at "
                       f"white level > {100 * q.max_saturated_fraction:.1f}%")
    if q.min_sharpness > 0 and analysis.sharpness < q.min_sharpness:
        return False, f"blurred: sharpness {analysis.sharpness:.2e} < {q.min_sharpness:.2e}"
    n = analysis.n_rlff if q.method.startswith("rlff") else analysis.n_keypoints
    if n < q.min_features:
        return False, f"too few features: {n} < {q.min_features}"
    return True, "ok"


def online_options(q: QualitySection) -> OnlineOptions:
    """How the on-line model grows; its global refinements are run by the check when idle."""
    return OnlineOptions(q.sfm_online, q.sfm_window_captures, q.sfm_neighbour_captures,
                         inline_global=False)


def sfm_options(q: QualitySection) -> SfmOptions:
    return SfmOptions(seed=0, num_threads=q.num_threads,
                      init_min_tri_angle_deg=q.sfm_init_min_tri_angle_deg,
                      init_min_num_inliers=q.sfm_init_min_num_inliers,
                      abs_pose_min_num_inliers=q.sfm_abs_pose_min_num_inliers,
                      min_num_inliers=min(15, q.sfm_abs_pose_min_num_inliers))


class QualityChecker:
    """The orchestrator's :class:`QualityHook`. Owned by the orchestrator thread; internally
    one SfM thread and ``q.workers`` processes. ``calibration_tar``: the caldata archive."""

    def __init__(self, q: QualitySection, calibration_tar: bytes,
                 recorder: SessionRecorder | None = None,
                 progress: ProgressSink | None = None,
                 camera_calibration: CalibrationResult | None = None) -> None:
        self.q, self.recorder, self.progress = q, recorder, progress
        self.verdicts: list[Verdict] = []
        self.session: SessionVerdict | None = None  #: set by close()
        self.limits = GeometryLimits.of(q)
        self._pool = ProcessPoolExecutor(
            q.workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=init_worker, initargs=(calibration_tar, camera_calibration))
        self._todo: queue.Queue[tuple[Future[CaptureAnalysis], Pose, float] | None] = \
            queue.Queue()
        self._done: queue.Queue[Verdict | BaseException] = queue.Queue()
        self._in_flight = 0
        self._latest: dict[int, int] = {}  # pose -> latest attempt submitted
        self._decided: set[tuple[int, int]] = set()
        self._recaptures: dict[int, int] = {}
        self._inserted_for: set[int] = set()
        self._extra = 0
        self._next_role = "planned"
        self._stopped = False
        self.sfm: IncrementalSfM | None = None
        self.refinements: list[Refinement] = []  #: written by the SfM thread
        self._thread = threading.Thread(target=self._sfm_loop, name="quality-sfm", daemon=True)
        self._thread.start()

    # ---- QualityHook ---------------------------------------------------------------------
    def after_capture(self, pose_index: int, attempt: int, captured: CapturedFile,
                      state: ArmState) -> None:
        """Queue the capture for analysis; returns at once (never blocks on the check)."""
        job = AnalysisJob(pose_index, attempt, captured.data, self.q.method, self.q.rlff_mode,
                          self._next_role, self.q.rlff_refracted)
        self._next_role = "planned"
        self._latest[pose_index] = attempt
        self._in_flight += 1
        self._todo.put((self._pool.submit(analyse_capture, job), state.pose,
                        time.monotonic()))
        self._collect()

    def next_action(self, pose_index: int) -> QualityAction | None:
        """The next closed-loop action; waits up to ``max_wait_s`` for this pose's check."""
        key = (pose_index, self._latest.get(pose_index, -1))
        deadline = time.monotonic() + self.q.max_wait_s
        self._collect()
        while self.q.max_wait_s > 0 and key[1] >= 0 and not self._has(key) and \
                time.monotonic() < deadline:
            self._collect(timeout_s=min(0.2, max(0.0, deadline - time.monotonic())))
        return self._decide(pose_index)

    def drain(self) -> None:
        """Block until every queued capture is analysed and registered."""
        while self._in_flight > 0:
            self._collect(timeout_s=1.0)

    def close(self) -> None:
        """Stop the SfM thread and the worker processes (pending work is dropped)."""
        self._todo.put(None)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._thread.join(timeout=30)
        self._collect()

    # ---- results -------------------------------------------------------------------------
    def _has(self, key: tuple[int, int]) -> bool:
        return any(v.key == key for v in self.verdicts)

    def _collect(self, timeout_s: float = 0.0) -> None:
        """Publish finished verdicts (orchestrator thread: the recorder is not thread-safe)."""
        block = timeout_s > 0
        while True:
            try:
                item = self._done.get(block=block, timeout=timeout_s if block else None)
            except queue.Empty:
                return
            block = False
            if isinstance(item, SessionVerdict):
                self._publish_session(item)
                continue
            self._in_flight -= 1
            if isinstance(item, BaseException):
                raise item
            item.queue_length = self._in_flight
            self.verdicts.append(item)
            if self.recorder is not None:
                self.recorder.record_quality(item.status())
                if item.sfm is not None:
                    self.recorder.record_sfm(item.sfm.points_m, item.sfm.poses,
                                             Pose.identity() if item.sfm.aligned_to_base
                                             else None)
            item.sfm = None  # recorded; keeping every snapshot would grow as N^2
            if self.progress is not None:
                self.progress.note(item.note())

    def _publish_session(self, verdict: SessionVerdict) -> None:
        self.session = verdict
        if self.recorder is not None:
            self.recorder.record_quality(verdict.status())
        if self.progress is not None:
            self.progress.note(verdict.summary())

    def _sfm_loop(self) -> None:
        """SfM thread: register analysed captures in capture order; on the end marker, the
        final verdicts against the final model."""
        everything: list[Verdict] = []
        in_model: list[Verdict] = []
        try:
            self.sfm = IncrementalSfM(sfm_options(self.q), online=online_options(self.q))
            arm_poses: list[Pose] = []
            while (item := self._todo.get()) is not None:
                future, arm_pose, t_submit = item
                try:
                    analysis = future.result()
                except BaseException as e:  # worker crashed or was cancelled
                    self._done.put(e)
                    continue
                passed, reason = judge(analysis, self.q)
                v = Verdict(analysis, arm_pose, passed, reason, failure="" if passed
                            else "picture")
                everything.append(v)
                if passed and analysis.features is not None:
                    st = self.sfm.add_view(analysis.features, arm_pose)
                    arm_poses.append(arm_pose)
                    in_model.append(v)
                    v.registered, v.register_s = st.registered, st.elapsed_s
                    v.reprojection_error_px, v.model_n_frames = st.reprojection_error_px, \
                        st.model_n_frames
                    v.track_length, v.matched_captures = st.mean_track_length, \
                        st.n_matched_captures
                    result = self.sfm.result()
                    traj = result.trajectory()
                    # bounded work per capture: error and verdict over the latest captures
                    err = running_trajectory_error(traj[-ONLINE_WINDOW:],
                                                   arm_poses[-ONLINE_WINDOW:])
                    if err is not None:
                        v.trajectory_error_mm, v.trajectory_error_deg = err
                    res = residuals_for(traj[-ONLINE_WINDOW:], arm_poses[-ONLINE_WINDOW:],
                                        self.limits)[-1]
                    if res is not None:
                        v.pose_residual_mm, v.pose_residual_deg = \
                            res.translation_mm, res.rotation_deg
                    v.passed, v.reason = judge_geometry(
                        v.registered, res, v.reprojection_error_px, self.limits,
                        sum(p is not None for p in traj), self.limits.online_min_registered)
                    v.failure = "" if v.passed else \
                        "geometry" if v.registered else "unregistered"
                    v.sfm = sfm_snapshot(result, arm_poses, traj)
                analysis.features = None  # free memory; the model holds what it needs
                v.lag_s = time.monotonic() - t_submit
                self._done.put(v)
                if self._todo.empty() and self.sfm.refinement_due:
                    queued = self._todo.qsize()
                    elapsed_s = self.sfm.refine_if_due()
                    self.refinements.append(Refinement(v.model_n_frames, queued,
                                                       self._todo.qsize(), elapsed_s))
            self._done.put(self._final(everything, in_model))
        except BaseException as e:  # surfaced in the orchestrator thread by _collect
            self._done.put(e)
        finally:
            if self.sfm is not None:
                self.sfm.close()

    def _final(self, everything: list[Verdict], in_model: list[Verdict]) -> SessionVerdict:
        """Every capture judged again against the final model; the session verdict."""
        assert self.sfm is not None
        refine_s = self.sfm.refine()
        traj = self.sfm.result().trajectory()
        res = residuals_for(traj, [v.arm_pose for v in in_model], self.limits)
        n_reg = sum(p is not None for p in traj)
        final: dict[int, CaptureVerdict] = {}
        for k, v in enumerate(in_model):
            r = res[k]
            reprojection_px, track_length = self.sfm.frame_stats(k)
            passed, reason = judge_geometry(traj[k] is not None, r, reprojection_px,
                                            self.limits, n_reg)
            final[id(v)] = CaptureVerdict(
                v.analysis.pose_index, v.analysis.attempt, v.analysis.role,
                traj[k] is not None, passed, reason,
                math.nan if r is None else r.translation_mm,
                math.nan if r is None else r.rotation_deg,
                math.nan if r is None else r.position_mm,
                reprojection_px, track_length)
        verdict = session_verdict([final.get(id(v)) or CaptureVerdict(
            v.analysis.pose_index, v.analysis.attempt, v.analysis.role, False, False, v.reason)
            for v in everything])
        verdict.refine_s = refine_s
        done = self.refinements
        verdict.refinements = {
            "sfm_online": self.q.sfm_online, "n_global_refinements": len(done),
            "global_refinements_s": sum(r.elapsed_s for r in done),
            "longest_global_refinement_s": max((r.elapsed_s for r in done), default=0.0),
            "captures_waited_for_refinement": sum(r.queued_at_end for r in done)}
        return verdict

    # ---- policies ------------------------------------------------------------------------
    def _decide(self, pose_index: int) -> QualityAction | None:
        q = self.q
        for v in self.verdicts:
            if v.key in self._decided:
                continue
            self._decided.add(v.key)
            a = v.analysis
            budget = self._extra < q.max_extra_captures
            if not v.passed and v.failure != "unregistered" and q.recapture_on_fail and budget \
                    and a.role != "inserted" \
                    and self._recaptures.get(a.pose_index, 0) < q.max_recaptures_per_pose \
                    and a.attempt == self._latest.get(a.pose_index):
                self._recaptures[a.pose_index] = self._recaptures.get(a.pose_index, 0) + 1
                self._extra += 1
                scale = q.recapture_exposure_scale if v.reason.startswith("saturated") else None
                if a.pose_index == pose_index:
                    self._next_role = "recapture"
                    return QualityAction("recapture", f"pose {a.pose_index} attempt "
                                         f"{a.attempt} failed: {v.reason}", None, scale)
                self._next_role = "inserted"
                return QualityAction("insert", f"re-capture pose {a.pose_index} (arm has moved "
                                     f"on) after attempt {a.attempt} failed: {v.reason}",
                                     v.arm_pose, scale)
            model_exists = v.model_n_frames > 0
            if q.densify_on_unregistered and budget and not v.registered and model_exists \
                    and a.role == "planned" and a.pose_index not in self._inserted_for \
                    and a.attempt == self._latest.get(a.pose_index):
                last = self._last_registered_before(v)
                if last is not None:
                    self._inserted_for.add(a.pose_index)
                    self._extra += 1
                    self._next_role = "inserted"
                    return QualityAction("insert", f"pose {a.pose_index} did not register "
                                         f"({v.reason}); inserting a view half-way from pose "
                                         f"{last.analysis.pose_index}",
                                         last.arm_pose.interpolate(v.arm_pose, 0.5))
        return self._stop_action()

    def _last_registered_before(self, v: Verdict) -> Verdict | None:
        earlier = [w for w in self.verdicts[:self.verdicts.index(v)] if w.registered]
        return earlier[-1] if earlier else None

    def _stop_action(self) -> QualityAction | None:
        q = self.q
        if self._stopped or q.stop_when_registered is None or not self.verdicts:
            return None
        last = self.verdicts[-1]
        if last.model_n_frames < q.stop_when_registered:
            return None
        if q.stop_max_error_mm is not None and not (
                last.trajectory_error_mm <= q.stop_max_error_mm):
            return None
        self._stopped = True
        target = "" if q.stop_max_error_mm is None else \
            f" and trajectory error {last.trajectory_error_mm:.2f} <= {q.stop_max_error_mm} mm"
        return QualityAction("stop", f"target met: {last.model_n_frames} captures registered "
                             f">= {q.stop_when_registered}{target}")


# ---- wiring ---------------------------------------------------------------------------------
class QualityPlan:
    """The on-line check a session will run (:class:`acquisition.orchestrator.QualityPlan`)."""

    def __init__(self, q: QualitySection, progress: ProgressSink | None = None) -> None:
        self.q, self.progress = q, progress

    def calibration(self, from_camera: bytes | None) -> bytes:
        """The white images to decode with: the camera's, else ``quality.calibration_archive``.
        Raises ConfigError when there are none (before the session file exists)."""
        if from_camera is not None:
            return from_camera
        archive = self.q.calibration_archive
        if archive is not None:
            if not archive.is_file():
                raise ConfigError(f"quality.calibration_archive {archive} does not exist")
            return archive.read_bytes()
        raise ConfigError("quality.enabled = true but the camera gave no calibration "
                          "archive and quality.calibration_archive is not set; set it to "
                          "the camera's caldata tar, or set quality.enabled: false")

    def start(self, calibration_tar: bytes, recorder: SessionRecorder, *,
              camera_calibration: CalibrationResult | None = None) -> QualityChecker:
        """Start the worker processes and the SfM thread; returns the orchestrator's hook.
        ``camera_calibration``: decode with its H and undistortion."""
        return QualityChecker(self.q, calibration_tar, recorder, self.progress,
                              camera_calibration)


def quality_plan_for(config: SessionConfig, progress: ProgressSink | None = None
                     ) -> QualityPlan | None:
    """The session's quality check, or None when ``quality.enabled`` is off."""
    return QualityPlan(config.quality, progress) if config.quality.enabled else None
