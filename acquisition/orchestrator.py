"""The capture loop: for each pose, move, settle, trigger, capture, download, record.

The orchestrator owns no hardware lifetime (the caller's ``with`` blocks do: leaving them
stops the arm) and no file naming (the caller gives it a :class:`SessionRecorder`). It turns
every fault into a recorded event and a :class:`SessionResult` that says how to resume.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

from acquisition.config import CaptureSection
from acquisition.preview import preview_of
from acquisition.recorder import SessionRecorder
from drivers.base import Arm, ArmState, CapturedFile, LightFieldCamera, SyncBox
from drivers.clock import Clock
from drivers.errors import (
    ArmFault,
    CameraDisconnected,
    CameraError,
    CardFull,
    DriverError,
)
from rlff.calib.result import CalibrationResult
from rlff.geometry import Pose


class ProgressSink(Protocol):
    def start(self, total: int, done: int) -> None: ...

    def update(self, done: int, status: str) -> None: ...

    def note(self, message: str) -> None: ...


class QualityHook(Protocol):
    """What the orchestrator asks of the on-line quality check (see acquisition.quality.check)."""

    def after_capture(self, pose_index: int, attempt: int, captured: CapturedFile,
                      state: ArmState) -> None: ...

    def next_action(self, pose_index: int) -> QualityAction | None: ...

    def drain(self) -> None: ...

    def close(self) -> None: ...


class QualityPlan(Protocol):
    """How a session starts its on-line quality check (see acquisition.quality.check.QualityPlan).

    The session calls :meth:`calibration` *before* it creates the file (so a missing
    calibration costs no file), then :meth:`start` once the recorder exists."""

    def calibration(self, from_camera: bytes | None) -> bytes: ...

    def start(self, calibration_tar: bytes, recorder: SessionRecorder, *,
              camera_calibration: CalibrationResult | None = None) -> QualityHook: ...


@dataclass(frozen=True)
class QualityAction:
    """A closed-loop decision: ``recapture`` this pose, ``insert`` an extra pose, ``stop``."""

    kind: Literal["recapture", "insert", "stop"]
    reason: str
    pose: Pose | None = None
    exposure_scale: float | None = None  # recapture with the shutter time scaled by this


@dataclass
class SessionResult:
    status: Literal["complete", "aborted", "interrupted", "stopped_early"]
    captured: list[int] = field(default_factory=list)
    message: str = ""
    failed_pose: int | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("complete", "stopped_early")


class CaptureFailed(CameraError):
    """A pose could not be captured within the configured retries."""


class StorageError(RuntimeError):
    """The session file cannot take another capture (disk full, write failed)."""


#: A full Illum LFR is ~53 MB; until the first picture says otherwise, expect this much.
DEFAULT_CAPTURE_BYTES = 60_000_000
#: Room kept free beyond the next capture: its preview, messages, the abort event, the footer.
SPACE_MARGIN_BYTES = 16_000_000


def disk_free_bytes(folder: Path) -> int:
    """Free bytes on the file system holding ``folder`` (or its nearest existing parent)."""
    probe = Path(folder).absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return shutil.disk_usage(probe).free


class NullProgress:
    def start(self, total: int, done: int) -> None:
        return None

    def update(self, done: int, status: str) -> None:
        return None

    def note(self, message: str) -> None:
        return None


class Orchestrator:
    def __init__(self, arm: Arm, camera: LightFieldCamera, sync: SyncBox,
                 recorder: SessionRecorder, clock: Clock, capture: CaptureSection,
                 progress: ProgressSink | None = None,
                 quality: QualityHook | None = None,
                 operator: Callable[[str], bool] | None = None,
                 free_bytes: Callable[[], int] | None = None) -> None:
        self.arm, self.camera, self.sync = arm, camera, sync
        self.recorder, self.clock, self.capture_cfg = recorder, clock, capture
        self.progress = progress or NullProgress()
        self.quality = quality
        self.operator = operator or (lambda message: False)
        self._last_status = ""
        self._attempts: dict[int, int] = {}
        self._total = 0
        self._expected_bytes = DEFAULT_CAPTURE_BYTES
        self.free_bytes = free_bytes or (lambda: disk_free_bytes(recorder.path.parent))

    def _name(self, n: int) -> str:
        """How messages name pose index ``n``: 1-based, of the planned total ("pose 2/8")."""
        return f"pose {n + 1}/{self._total}"

    # ---- public --------------------------------------------------------------------------
    def run(self, poses: Sequence[Pose], skip: frozenset[int] = frozenset(),
            attempts_so_far: dict[int, int] | None = None) -> SessionResult:
        """Visit every pose not in ``skip``; blocks until done, aborted or interrupted.

        KeyboardInterrupt is caught: the arm is stopped, the event recorded, and an
        ``interrupted`` result returned. A full disk (checked before every capture) or a
        failed write of the session file aborts the same way, recording the abort event if
        the file still takes it. Hardware is not disconnected here.
        """
        self._attempts = dict(attempts_so_far or {})
        self._total = len(poses)
        todo = [n for n in range(len(poses)) if n not in skip]
        done = len(poses) - len(todo)
        result = SessionResult("complete", captured=[])
        self.progress.start(len(poses), done)
        self.recorder.record_event("start", f"{len(todo)} of {len(poses)} poses to capture",
                                   details={"skipped": sorted(skip)})
        current = -1
        try:
            for n in todo:
                current = n
                action = self._visit(n, poses[n])
                result.captured.append(n)
                done += 1
                self.progress.update(done, self._last_status)
                if action is not None and action.kind == "stop":
                    result.status = "stopped_early"
                    result.message = action.reason
                    break
            if self.quality is not None:
                self._quality_call("drain")
                self._apply_quality(current, poses[current] if current >= 0 else None)
        except KeyboardInterrupt:
            self._safe_stop()
            result.status, result.failed_pose = "interrupted", current
            result.message = f"interrupted by the operator at {self._name(current)}"
            self.recorder.record_event("interrupted", result.message, current)
        except (DriverError, CaptureFailed) as e:
            self._safe_stop()
            result.status, result.failed_pose = "aborted", current
            result.message = f"{self._name(current)}: {type(e).__name__}: {e}"
            self.recorder.record_event("abort", result.message, current,
                                       {"error_type": type(e).__name__})
        except (StorageError, OSError) as e:
            self._safe_stop()
            result.status, result.failed_pose = "aborted", current
            why = e if isinstance(e, StorageError) else \
                f"writing the session file failed ({e.strerror or e})"
            result.message = f"{self._name(current)}: {why}"
            with contextlib.suppress(Exception):  # the file may not take even this
                self.recorder.record_event("abort", result.message, current,
                                           {"error_type": type(e).__name__})
        else:
            self.recorder.record_event(result.status, result.message or "all poses captured")
        return result

    # ---- one pose ------------------------------------------------------------------------
    def _visit(self, n: int, pose: Pose) -> QualityAction | None:
        self._move(n, pose)
        state = self._settle()
        self._capture(n, pose, state)
        return self._apply_quality(n, pose)

    def _move(self, n: int, pose: Pose) -> ArmState:
        record = self._record_state if self.capture_cfg.record_pose_stream else None
        while True:
            try:
                return self.arm.move_to(pose, on_state=record)
            except ArmFault as e:
                self.recorder.record_event("arm_fault", str(e), n, {"kind": e.kind})
                if not self.capture_cfg.ask_operator_on_protective_stop or not \
                        self.operator(f"{e}. Make the cell safe, then confirm to recover"):
                    raise
                self.arm.recover()
                self.recorder.record_event("arm_recovered", "operator confirmed", n)

    def _settle(self) -> ArmState:
        self.clock.sleep(self.arm.settings.settle_time_s)
        state = self.arm.state()
        self._record_state(state)
        return state

    def _capture(self, n: int, commanded: Pose, state: ArmState, role: str = "planned"
                 ) -> CapturedFile:
        """Capture at pose ``n`` with retries. ``role``: planned, recapture or inserted (a
        closed-loop extra view between poses). Raises CaptureFailed, CardFull."""
        attempts = self.capture_cfg.retries + 1
        last: BaseException | None = None
        for _ in range(attempts):
            self._check_space()
            # Attempt numbers run on across retries, recaptures and inserted views of a pose,
            # so every attachment name is unique.
            attempt = self._attempts[n] = self._attempts.get(n, 0) + 1
            try:
                self.sync.arm_trigger()
                captured = self.camera.capture()
                sync_ns = self.sync.exposure_time_ns()
            except CardFull:
                raise
            except CameraError as e:
                last = e
                self.recorder.record_failed_capture(n, attempt, e, state)
                self._last_status = (f"{self._name(n)}: attempt {attempt} failed "
                                     f"({type(e).__name__})")
                self.progress.note(self._last_status)
                self._recover_camera(e)
                self.clock.sleep(self.capture_cfg.retry_delay_s)
                continue
            exposure_ns = sync_ns if sync_ns is not None else captured.exposure_host_monotonic_ns
            preview = preview_of(captured.data) if self.capture_cfg.preview else None
            self.recorder.record_capture(
                n, attempt, captured, state, commanded, self.arm.tool_offset,
                self.camera.exposure.model_dump(mode="json"), exposure_ns,
                "sync_box" if sync_ns is not None else "camera", preview, role)
            self._expected_bytes = max(self._expected_bytes, len(captured.data))
            self._last_status = f"{self._name(n)}: ok ({len(captured.data) / 1e6:.1f} MB)"
            self._quality_call("after_capture", n, attempt, captured, state)
            return captured
        raise CaptureFailed(f"no good capture after {attempts} attempts; last error: {last}")

    def _check_space(self) -> None:
        """Raise StorageError unless the disk holds the next capture with margin to spare."""
        need = self._expected_bytes + SPACE_MARGIN_BYTES
        free = self.free_bytes()
        if free < need:
            raise StorageError(f"only {free / 1e6:.0f} MB free next to the session file, a "
                               f"capture needs up to {need / 1e6:.0f} MB; free space, then "
                               "resume")

    def _recover_camera(self, error: CameraError) -> None:
        if isinstance(error, CameraDisconnected) and self.capture_cfg.reconnect_camera:
            self.camera.disconnect()
            self.camera.connect()  # raises CameraNotFound etc.; re-applies the exposure
            self.recorder.record_event("camera_reconnected", str(error))

    # ---- closed loop ---------------------------------------------------------------------
    def _apply_quality(self, n: int, pose: Pose | None) -> QualityAction | None:
        action = self._quality_call("next_action", n)
        while action is not None and action.kind != "stop":
            self.recorder.record_decision(n, action.kind, action.reason)
            self.progress.note(f"quality: {action.kind} at {self._name(n)} ({action.reason})")
            target = pose if action.kind == "recapture" else action.pose
            if target is not None:
                self._move(n, target)  # zero-length for a recapture where the arm already is
                state = self._settle()
                role = "recapture" if action.kind == "recapture" else "inserted"
                if action.exposure_scale is None:
                    self._capture(n, target, state, role=role)
                else:
                    self._capture_scaled(n, target, state, role, action.exposure_scale)
            action = self._quality_call("next_action", n)
        if action is not None:
            self.recorder.record_decision(n, "stop", action.reason)
        return action

    def _capture_scaled(self, n: int, target: Pose, state: ArmState, role: str,
                        shutter_scale: float) -> None:
        """One capture with the shutter time scaled, then the camera's exposure restored."""
        nominal = self.camera.exposure
        self.camera.apply_settings(nominal.model_copy(
            update={"shutter_s": nominal.shutter_s * shutter_scale}))
        try:
            self._capture(n, target, state, role=role)
        finally:
            self.camera.apply_settings(nominal)

    def _quality_call(self, method: str, *args: object) -> QualityAction | None:
        """Call the quality check; if it fails, record why and go on capturing without it
        (a broken check must never cost the session)."""
        if self.quality is None:
            return None
        try:
            return getattr(self.quality, method)(*args)  # type: ignore[no-any-return]
        except (KeyboardInterrupt, DriverError):
            raise
        except Exception as e:
            message = f"quality check stopped ({type(e).__name__}: {e}); capturing goes on"
            self.recorder.record_event("quality_check_failed", message,
                                       details={"error_type": type(e).__name__})
            self.progress.note(message)
            quality, self.quality = self.quality, None
            with contextlib.suppress(Exception):
                quality.close()
            return None

    # ---- helpers -------------------------------------------------------------------------
    def _record_state(self, state: ArmState) -> None:
        self.recorder.record_arm_state(state, self.arm.tool_offset)

    def _safe_stop(self) -> None:
        self.arm.stop()  # by contract never raises
