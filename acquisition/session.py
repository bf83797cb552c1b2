"""Run one capture session from a validated config: name the file, connect the hardware,
record the session's metadata, hand over to the orchestrator, always close cleanly.

Resuming: an earlier session file (complete or recovered) is checked against the config, its
records are copied into a new file, and only the poses without a good capture are visited.
The earlier file is never modified.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from acquisition.camera_calibration import (
    config_calibration,
    resume_calibration_problem,
    session_calibration,
    start_quality,
)
from acquisition.config import ConfigError, SessionConfig
from acquisition.hardware import build_hardware
from acquisition.live.server import start_live
from acquisition.orchestrator import (
    DEFAULT_CAPTURE_BYTES,
    SPACE_MARGIN_BYTES,
    Orchestrator,
    ProgressSink,
    QualityPlan,
    SessionResult,
    StorageError,
    disk_free_bytes,
)
from acquisition.recorder import SessionRecorder
from drivers.clock import Clock, SystemClock
from rlff import session as sf


class ResumeError(ValueError):
    """The file to resume from does not belong to this config."""


@dataclass
class SessionOutcome:
    path: Path
    result: SessionResult
    resumed_from: Path | None = None
    closed_ok: bool = True  # False: the footer could not be written (run `recover` first)


def software_version() -> str:
    try:
        return importlib_metadata.version("rlff-capture")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def session_path(config: SessionConfig, out_dir: Path | None, clock: Clock) -> Path:
    folder = Path(out_dir) if out_dir else config.session.output_dir
    stamp = dt.datetime.fromtimestamp(clock.wall_ns() / 1e9, dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = folder / f"{config.session.name}_{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = folder / f"{config.session.name}_{stamp}_{n}.mcap"
    return path


def resumed_path(previous: Path, out_dir: Path | None) -> Path:
    folder = Path(out_dir) if out_dir else previous.parent
    stem = previous.stem.split("-resumed")[0]
    n = 1
    while (path := folder / f"{stem}-resumed{n}.mcap").exists():
        n += 1
    return path


def check_resumable(config: SessionConfig, contents: sf.SessionContents) -> None:
    """Raise ResumeError unless ``contents`` was recorded from a compatible config and none
    of its records fails its digest."""
    if contents.problems:
        raise ResumeError(f"cannot resume {contents.path}: {contents.problems[0]}; check it "
                          f"with `rlff-capture info {contents.path}`")
    meta = contents.session
    checks = {
        "session.name": (meta.get("session_name"), config.session.name),
        "trajectory (planned poses)": (meta.get("trajectory_sha256"),
                                       config.trajectory_fingerprint()),
        "camera.type": (meta.get("camera_type"), config.camera.type),
        "arm.type": (meta.get("arm_type"), config.arm.type),
    }
    for what, (recorded, now) in checks.items():
        if recorded == now:
            continue
        if what.startswith("trajectory"):
            n_then, n_now = meta.get("n_poses", "?"), len(config.poses())
            differs = (f"{n_then} vs {n_now} poses" if str(n_then) != str(n_now)
                       else f"the same {n_now} poses but at different positions")
            raise ResumeError(f"cannot resume {contents.path}: its planned trajectory differs "
                              f"from this config's ({differs}); resume with the config it was "
                              "recorded with")
        raise ResumeError(f"cannot resume {contents.path}: its {what} is {recorded!r} but "
                          f"this config has {now!r}; resume with the config it was "
                          "recorded with")


@dataclass(frozen=True)
class SessionRuntime:
    """What a session needs besides its config: where the file goes (``out_dir``, default
    ``session.output_dir``), the file to ``resume``, the clock, the progress display, the
    on-line quality check (``acquisition.quality.check.quality_plan_for``) and the operator
    prompt."""

    out_dir: Path | None = None
    resume: Path | None = None
    clock: Clock = field(default_factory=SystemClock)
    progress: ProgressSink | None = None
    quality: QualityPlan | None = None
    operator: Callable[[str], bool] | None = None
    live: bool = False  # serve the session live when config.live.enabled (the CLI sets it)


def run_session(config: SessionConfig, *, runtime: SessionRuntime | None = None
                ) -> SessionOutcome:
    """Run (or resume) a session; blocks until it ends. Returns the file and the result.

    Raises ResumeError / SessionFileError for a bad ``runtime.resume`` file, DriverError when
    the hardware cannot be connected, ConfigError when the quality check has no calibration or
    the output folder is a file, StorageError when the disk cannot take the file (then no file
    is left behind) — all before anything moves. Resuming a session that already holds every
    pose returns a ``complete`` result at once and writes nothing.
    """
    rt = runtime or SessionRuntime()
    clock, resume, out_dir = rt.clock, rt.resume, rt.out_dir
    poses = config.poses()
    folder = Path(out_dir) if out_dir else (Path(resume).parent if resume
                                            else config.session.output_dir)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"the output folder {folder} exists and is not a folder; choose "
                          "another --out or session.output_dir")
    previous = sf.read_session(resume) if resume else None
    if previous is not None:
        check_resumable(config, previous)
    skip = frozenset(previous.captured_pose_indices()) if previous else frozenset()
    attempts = previous.attempts_used() if previous else {}
    camera_cal = config_calibration(config)
    if camera_cal is not None and previous is not None and \
            (problem := resume_calibration_problem(camera_cal[0], previous)):
        raise ResumeError(problem)
    recorded_cal = camera_cal[1] if camera_cal else \
        (session_calibration(previous) if previous is not None else None)
    if previous is not None and skip >= set(range(len(poses))):
        return SessionOutcome(previous.path, SessionResult(
            "complete", message=f"{previous.path.name} already holds all {len(poses)} poses; "
            "nothing to resume, no file written"), previous.path)
    arm, camera, sync = build_hardware(config, clock)
    with contextlib.ExitStack() as hw:
        # Connect everything before creating the file: a camera that is not there costs no
        # half-empty session file. Leaving this block stops the arm and disconnects.
        for device in (arm, camera, sync):
            hw.enter_context(device)
        info = camera.info()
        calibration = camera.calibration_archive()
        if calibration is None and previous is not None and \
                sf.CALIBRATION_ATTACHMENT in previous.attachment_names:
            calibration = previous.attachment(sf.CALIBRATION_ATTACHMENT)
        quality_tar = rt.quality.calibration(calibration) if rt.quality else None
        path = resumed_path(resume, out_dir) if resume else session_path(config, out_dir, clock)
        need = DEFAULT_CAPTURE_BYTES + SPACE_MARGIN_BYTES + len(calibration or b"") + (
            previous.path.stat().st_size if previous is not None else 0)
        free = disk_free_bytes(path.parent)
        if free < need:
            raise StorageError(f"only {free / 1e6:.0f} MB free in {path.parent}, the session "
                               f"file needs at least {need / 1e6:.0f} MB to start; nothing was "
                               "written")
        recorder = _start_recorder(path, clock)
        closed_ok = True
        live = None
        try:
            try:
                if previous is not None:
                    recorder.copy_records_from(previous.path)
                    recorder.record_event("resumed", f"resumed from {previous.path.name}",
                                          details={"captured": sorted(skip)})
                recorder.add_metadata(sf.SESSION_METADATA, _session_metadata(config, previous))
                recorder.add_metadata(sf.CAMERA_METADATA, {
                    "model": info.model, "serial": info.serial, "firmware": info.firmware})
                if calibration is not None and (previous is None or sf.CALIBRATION_ATTACHMENT
                                                not in previous.attachment_names):
                    recorder.attach(sf.CALIBRATION_ATTACHMENT, sf.CALIBRATION_MEDIA_TYPE,
                                    calibration)
                if camera_cal is not None and (previous is None or sf.CAMERA_CALIBRATION_ATTACHMENT
                                               not in previous.attachment_names):
                    recorder.attach(sf.CAMERA_CALIBRATION_ATTACHMENT,
                                    sf.CAMERA_CALIBRATION_MEDIA_TYPE, camera_cal[0])
                recorder.checkpoint()
            except OSError as e:  # nothing worth keeping yet: leave no broken file behind
                with contextlib.suppress(Exception):
                    recorder.close()
                _discard(recorder.path)
                raise StorageError(f"cannot write the session file {recorder.path}: "
                                   f"{e.strerror or e}; nothing was kept") from None
            live = start_live(config.live, poses, recorder.listeners,
                              rt.progress.note if rt.progress else None) \
                if rt.live and config.live.enabled else None
            quality = start_quality(rt.quality, quality_tar, recorder, recorded_cal,
                                    arm.tool_offset)
            orchestrator = Orchestrator(arm, camera, sync, recorder, clock, config.capture,
                                        rt.progress, quality, rt.operator)
            try:
                result = orchestrator.run(poses, skip, attempts)
            finally:
                if quality is not None:
                    with contextlib.suppress(Exception):  # closing twice after a failure is ok
                        quality.close()
        finally:
            try:
                recorder.close()  # the file first: nothing the live view does can hold it open
            except OSError:  # disk full at the footer: the records before it are salvageable
                closed_ok = False
            if live is not None and not live.close() and rt.progress is not None:
                rt.progress.note("live view: a client did not let go; it is dropped at exit")
    return SessionOutcome(path, result, previous.path if previous else None, closed_ok)


def _start_recorder(path: Path, clock: Clock) -> SessionRecorder:
    """Create the session file; on a write failure leave no (empty) file behind and raise
    StorageError."""
    try:
        return SessionRecorder(path, clock)
    except OSError as e:
        if isinstance(e, FileExistsError):
            raise
        _discard(path)
        raise StorageError(f"cannot create the session file {path}: {e.strerror or e}; "
                           "nothing was written") from None


def _discard(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def _session_metadata(config: SessionConfig, previous: sf.SessionContents | None
                      ) -> dict[str, Any]:
    return {
        "session_name": config.session.name,
        "operator": config.session.operator,
        "notes": config.session.notes,
        "software_version": software_version(),
        "git_revision": git_revision(),
        "config_yaml": config.to_yaml(),
        "config_path": str(config.source_path or ""),
        "trajectory_sha256": config.trajectory_fingerprint(),
        "n_poses": str(len(config.poses())),
        "arm_type": config.arm.type,
        "camera_type": config.camera.type,
        "sync_type": config.sync.type,
        "resumed_from": str(previous.path) if previous else "",
    }
