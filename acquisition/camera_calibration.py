"""The geometric camera calibration (``camera.calibration``: a ``calibration.json`` written by
``rlff-capture calibrate``) as a session uses it.

One place for every consumer: the bytes a session records
(:data:`rlff.session.CAMERA_CALIBRATION_ATTACHMENT`), the calibration a recorded session
used (:func:`session_calibration`, for ``decode``, ``check`` and the quality check), the arm's
camera pose through the calibrated camera-in-flange (:func:`camera_pose_from_tcp`,
:func:`recorded_camera_pose`, :class:`CalibratedQualityHook`) and the comparison with the
connected camera (:func:`camera_mismatches`, for ``doctor``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from acquisition.config import SessionConfig
from acquisition.orchestrator import QualityAction, QualityHook, QualityPlan
from acquisition.recorder import SessionRecorder
from drivers.base import ArmState, CapturedFile
from rlff import session as sf
from rlff.calib.result import CalibrationFileError, CalibrationResult
from rlff.geometry import Pose


def config_calibration(config: SessionConfig) -> tuple[bytes, CalibrationResult] | None:
    """The file named by ``camera.calibration`` (its bytes, to record, and parsed), or None.

    ``load_config`` already checked it; raises OSError / CalibrationFileError if it changed
    since."""
    path = config.camera.calibration
    if path is None:
        return None
    data = Path(path).read_bytes()
    return data, CalibrationResult.from_json(data, source=str(path))


def session_calibration(contents: sf.SessionContents) -> CalibrationResult | None:
    """The camera calibration a session recorded, or None when it recorded none.

    Raises CalibrationFileError when the attachment is not a calibration."""
    if sf.CAMERA_CALIBRATION_ATTACHMENT not in contents.attachment_names:
        return None
    return CalibrationResult.from_json(contents.attachment(sf.CAMERA_CALIBRATION_ATTACHMENT),
                                       source=f"{contents.path}:"
                                       f"{sf.CAMERA_CALIBRATION_ATTACHMENT}")


def describe(cal: CalibrationResult) -> str:
    """One line naming a calibration: its session, date, camera and RMS error."""
    cam = cal.camera
    return (f"session {cal.session or '?'} of {cal.created_utc or '?'}, camera "
            f"{cam.get('serial', '?')} zoom {cam.get('zoom_step', '?')} focus "
            f"{cam.get('focus_step', '?')}, RMS {cal.rms_error_px:.2f} px")


def info_line(contents: sf.SessionContents) -> str:
    """``info``'s line saying which camera calibration a session used."""
    try:
        cal = session_calibration(contents)
    except CalibrationFileError as e:
        return f"camera calibration: [red]unreadable[/] ({e})"
    if cal is None:
        return "camera calibration: none (metadata H, nominal arm.tool_offset)"
    return f"camera calibration: {sf.CAMERA_CALIBRATION_ATTACHMENT} ({describe(cal)})"


def camera_pose_from_tcp(tcp_pose: Pose, tool_offset: Pose, cal: CalibrationResult | None
                         ) -> Pose:
    """The camera pose in base: the arm's TCP pose (flange @ ``tool_offset``) with the
    calibration's camera-in-flange in place of the nominal offset (unchanged without one)."""
    if cal is None or cal.camera_in_flange is None:
        return tcp_pose
    return tcp_pose @ tool_offset.inverse() @ cal.camera_in_flange


def recorded_camera_pose(record: sf.CaptureRecord, cal: CalibrationResult | None
                         ) -> Pose | None:
    """A recorded capture's camera pose in base: its flange pose @ the calibration's
    camera-in-flange, else the measured (TCP) pose as recorded."""
    flange = record.event.get("flange_pose")
    if cal is None or cal.camera_in_flange is None or not flange:
        return record.measured_pose
    return Pose.from_dict(flange) @ cal.camera_in_flange


class CalibratedQualityHook:
    """Wraps the on-line quality check so it judges SfM against the arm's camera pose through
    the calibrated camera-in-flange (see :func:`camera_pose_from_tcp`); everything else is
    the wrapped hook's."""

    def __init__(self, hook: QualityHook, tool_offset: Pose, cal: CalibrationResult) -> None:
        self._hook, self._tool_offset, self._cal = hook, tool_offset, cal

    def after_capture(self, pose_index: int, attempt: int, captured: CapturedFile,
                      state: ArmState) -> None:
        pose = camera_pose_from_tcp(state.pose, self._tool_offset, self._cal)
        self._hook.after_capture(pose_index, attempt, captured,
                                 dataclasses.replace(state, pose=pose))

    def next_action(self, pose_index: int) -> QualityAction | None:
        return self._hook.next_action(pose_index)

    def drain(self) -> None:
        self._hook.drain()

    def close(self) -> None:
        self._hook.close()

    def __getattr__(self, name: str) -> Any:  # e.g. the checker's ``verdicts``
        return getattr(self._hook, name)


def camera_mismatches(cal: CalibrationResult, serial: str, zoom_step: int | None,
                      focus_step: int | None) -> list[str]:
    """How the calibration's camera (serial, zoom, focus) differs from the connected one;
    empty when it matches. A zoom or focus the config leaves unset (None) cannot be
    compared and is reported as such."""
    cam = cal.camera
    out = []
    if cam.get("serial") is not None and str(cam["serial"]) != str(serial):
        out.append(f"serial {cam['serial']} (camera: {serial})")
    for key, now in (("zoom_step", zoom_step), ("focus_step", focus_step)):
        was = cam.get(key)
        if was is None:
            continue
        if now is None:
            out.append(f"{key} {was} (camera.exposure.{key} is not set, so not checked)")
        elif int(was) != int(now):
            out.append(f"{key} {was} (camera: {now})")
    return out


def resume_calibration_problem(data: bytes, previous: sf.SessionContents) -> str | None:
    """Resuming: why the config's calibration file (``data``) is not the one the earlier file
    recorded, or None when it is (or the earlier file recorded none)."""
    if sf.CAMERA_CALIBRATION_ATTACHMENT not in previous.attachment_names:
        return None
    if previous.attachment(sf.CAMERA_CALIBRATION_ATTACHMENT) == data:
        return None
    return (f"cannot resume {previous.path}: it was recorded with a different "
            f"camera.calibration ({sf.CAMERA_CALIBRATION_ATTACHMENT}); resume with the "
            "calibration file it was recorded with")


def start_quality(plan: QualityPlan | None, calibration_tar: bytes | None,
                  recorder: SessionRecorder, cal: CalibrationResult | None,
                  tool_offset: Pose) -> QualityHook | None:
    """Start the session's on-line check (None when off or without white images); with a
    camera calibration its workers decode with it and it judges SfM against the arm through
    the calibrated camera-in-flange (:class:`CalibratedQualityHook`)."""
    if plan is None or calibration_tar is None:
        return None
    if cal is None:
        return plan.start(calibration_tar, recorder)
    hook = plan.start(calibration_tar, recorder, camera_calibration=cal)
    return CalibratedQualityHook(hook, tool_offset, cal) if cal.camera_in_flange else hook
