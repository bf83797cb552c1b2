"""Session config: YAML in, one validated, typed :class:`SessionConfig` out.

Backend sections (``arm``, ``camera``, ``sync``) are validated by the settings class that the
backend registered for its ``type``, so each backend owns its fields. Any problem raises
:class:`ConfigError` with one message naming the field and the offending value, before anything
moves or any file is created.

The YAML is read with :mod:`acquisition.strict_yaml` (no aliases, no duplicate keys, bounded
depth and size); every number must be finite and within its field's physical range (see
:class:`drivers.settings.StrictModel`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, Field, SerializeAsAny, ValidationError, field_validator

import acquisition.backends  # noqa: F401  (registers every backend)
from acquisition.strict_yaml import StrictYamlError
from acquisition.strict_yaml import loads as strict_yaml_loads
from acquisition.trajectory import TrajectorySpec
from drivers.registry import ARMS, CAMERAS, SYNC_BOXES, Registry
from drivers.settings import MAX_POSES, ArmSettings, CameraSettings, StrictModel, SyncSettings
from rlff.calib.result import CalibrationFileError, CalibrationResult
from rlff.geometry import Pose
from sim.world.scene import SceneSettings


class ConfigError(ValueError):
    """The session config is invalid; the message names the field and value."""


class SessionSection(StrictModel):
    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.-]+$")
    output_dir: Path = Path("sessions")
    operator: str = Field("", max_length=200)
    notes: str = Field("", max_length=20_000)

    @field_validator("output_dir")
    @classmethod
    def _folder(cls, value: Path) -> Path:
        """An existing path that is not a folder can never hold a session: refuse it now,
        before any hardware connects (nothing is created here)."""
        if "\0" in str(value):
            raise ValueError("a path cannot contain a NUL character")
        if value.exists() and not value.is_dir():
            raise ValueError(f"{value} exists and is not a folder")
        return value


class CaptureSection(StrictModel):
    """What the orchestrator does around each capture."""

    retries: int = Field(2, ge=0, le=10, description="extra attempts after a failed capture")
    retry_delay_s: float = Field(0.5, ge=0, le=600)
    reconnect_camera: bool = True
    ask_operator_on_protective_stop: bool = Field(
        False, description="after a protective stop ask the operator at the terminal; on "
        "'yes' recover and go on (no terminal, or any other answer: abort)")
    record_pose_stream: bool = True
    preview: bool = True


class QualitySection(StrictModel):
    """On-line quality check (RLFF + SfM after each capture)."""

    enabled: bool = False
    method: Literal["rlff-mono", "rlff-stereo", "sift-mono", "sift-stereo",
                    "rlff-hybrid"] = Field(
        "rlff-hybrid", description="SfM features: rlff-hybrid = SIFT where the view is "
        "Lambertian, RLFF to find where it is refracted (best in benchmarks/bench_sfm.py); "
        "the paper's rlff-mono, rlff-stereo, sift-mono, sift-stereo")
    rlff_mode: Literal["fast", "paper"] = "fast"
    rlff_refracted: Literal["ends", "drop", "observed"] = Field(
        "drop", description="refracted RLFFs in SfM: drop = left out (best in "
        "benchmarks/bench_sfm.py), ends = both characteristic points (the paper), or "
        "observed = one point where the feature is seen")
    min_features: int = Field(30, ge=0, le=1_000_000)
    max_saturated_fraction: float = Field(0.05, ge=0, le=1)
    recapture_on_fail: bool = True
    recapture_exposure_scale: float = Field(0.5, gt=0, le=100)
    densify_on_unregistered: bool = True
    stop_when_registered: int | None = Field(None, ge=2, le=MAX_POSES)
    max_extra_captures: int = Field(10, ge=0, le=MAX_POSES)
    num_threads: int = Field(2, ge=1, le=256)
    workers: int = Field(1, ge=1, le=8)
    max_recaptures_per_pose: int = Field(1, ge=0, le=10, description="re-captures of one pose")
    min_sharpness: float = Field(0.0, ge=0, le=1e6, description="variance of the Laplacian of the "
                                 "central view ([0, 1] grey); below: blurred; 0 = off")
    stop_max_error_mm: float | None = Field(
        None, gt=0, le=1e6, description="accuracy target for stop_when_registered: running mean "
        "relative trajectory error vs the arm (over the newest 30 captures) must be at most "
        "this")
    max_wait_s: float = Field(0.0, ge=0, le=3600, description="how long the loop may wait after a "
                              "capture for its check (0: never stall the arm; late "
                              "re-captures become inserted views at the failed pose)")
    max_pose_residual_mm: float = Field(
        5.0, gt=0, le=1000, description="geometric verdict: a registered capture fails when its "
        "motion to its registered neighbours (SfM, Sim3-fitted to the arm) differs from the "
        "arm's by more than this")
    max_pose_residual_deg: float = Field(
        3.0, gt=0, le=180, description="same, for the angle between its SfM and arm orientations")
    max_reprojection_px: float = Field(
        2.0, gt=0, le=1000, description="a capture fails when the mean reprojection error of its "
        "observations exceeds this")
    geometry_min_registered: int = Field(
        5, ge=3, le=1_000_000, description="on-line, captures registered before a capture's "
        "pose residual is judged (the end-of-session verdict judges every capture)")
    sfm_init_min_tri_angle_deg: float = Field(2.0, gt=0, le=90)
    sfm_init_min_num_inliers: int = Field(30, ge=5, le=1_000_000)
    sfm_abs_pose_min_num_inliers: int = Field(15, ge=5, le=1_000_000)
    sfm_online: Literal["bounded", "remap"] = Field(
        "bounded", description="how the on-line model grows: bounded = each capture matched "
        "with the newest and the nearest captures, registered and refined locally, a global "
        "refinement when the model grew by 10 % and the check is idle (work per capture does "
        "not grow with the session); remap = matched with every capture and the whole model "
        "re-mapped (the earlier method; cost grows with the session)")
    sfm_window_captures: int = Field(6, ge=1, le=1000, description="bounded: newest captures "
                                     "each capture is matched with")
    sfm_neighbour_captures: int = Field(3, ge=0, le=1000, description="bounded: older captures "
                                        "nearest to the arm pose it is also matched with")
    calibration_archive: Path | None = Field(
        None, description="caldata tar to decode with when the session records none")


class EmulateSection(StrictModel):
    """Run real drivers against in-process protocol emulators (no hardware needed)."""

    illum_usb: bool = Field(False, description="camera.type illum talks to an ADB device "
                            "emulator on a fake USB bus; its pictures are rendered from the "
                            "simulated world (scene) at the arm's reported pose")


class LiveSection(StrictModel):
    """Live view in Foxglove during ``rlff-capture run`` (a foxglove-sdk WebSocket server)."""

    enabled: bool = Field(True, description="serve the session live while it is recorded")
    host: str = Field("127.0.0.1", min_length=1, max_length=253,
                      description="interface to listen on (loopback: this machine only)")
    port: int = Field(8765, ge=0, le=65535, description="0 picks a free port")
    queue_size: int = Field(1000, ge=1, le=100_000, description="messages waiting for the "
                            "live view; when full, live copies are dropped (never the file's)")
    client_backlog: int = Field(256, ge=1, le=100_000,
                                description="messages queued per client before it drops")
    hfov_deg: float = Field(60.0, gt=0, lt=180, description="preview field of view for the "
                            "frusta and the camera calibration shown live")


class SessionConfig(BaseModel):
    """The whole session. ``source_path`` and ``raw`` remember where it came from."""

    model_config = {"extra": "forbid", "frozen": True, "allow_inf_nan": False}

    session: SessionSection
    arm: SerializeAsAny[ArmSettings]
    camera: SerializeAsAny[CameraSettings]
    sync: SerializeAsAny[SyncSettings] = Field(default_factory=SyncSettings)
    capture: CaptureSection = Field(default_factory=CaptureSection)
    trajectory: TrajectorySpec
    scene: SceneSettings | None = None
    quality: QualitySection = Field(default_factory=QualitySection)
    live: LiveSection = Field(default_factory=LiveSection)
    emulate: EmulateSection = Field(default_factory=EmulateSection)
    source_path: Path | None = Field(None, exclude=True)

    def poses(self) -> list[Pose]:
        return self.trajectory.poses()

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)

    def trajectory_fingerprint(self) -> str:
        """SHA-256 of the planned poses (rounded to 1 um / 1 urad); resume compares it."""
        rows = [[round(v, 6) for v in p.to_ur()] for p in self.poses()]
        return hashlib.sha256(json.dumps(rows).encode()).hexdigest()


def load_config(path: str | Path) -> SessionConfig:
    """Read and validate a YAML session config. Raises ConfigError (nothing else).

    The YAML may not use anchors/aliases or repeat a key, nest deeper than 32 levels or be
    longer than 1 MB; numbers must be finite (see :mod:`acquisition.strict_yaml`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        raw = strict_yaml_loads(path.read_text(encoding="utf-8"))
    except StrictYamlError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the config: {e}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return parse_config(raw, source=path)


def parse_config(raw: dict[str, Any], source: Path | None = None) -> SessionConfig:
    """Validate an already-parsed config mapping. Raises ConfigError."""
    where = f"{source}: " if source else ""
    raw = dict(raw)
    traj = raw.get("trajectory")
    if isinstance(traj, dict) and traj.get("type") == "waypoints" and traj.get("file"):
        base = source.parent if source else Path.cwd()
        f = Path(traj["file"])
        raw["trajectory"] = {**traj, "file": str(f if f.is_absolute() else base / f)}
    cam = raw.get("camera")
    if isinstance(cam, dict) and isinstance(cam.get("calibration"), str):
        base = source.parent if source else Path.cwd()
        f = Path(cam["calibration"])
        raw["camera"] = {**cam, "calibration": str(f if f.is_absolute() else base / f)}
    _reject_renamed_keys(raw, where)
    sections = {
        "arm": (ARMS, ArmSettings),
        "camera": (CAMERAS, CameraSettings),
        "sync": (SYNC_BOXES, SyncSettings),
    }
    for name, (registry, _base) in sections.items():
        if name in raw:
            raw[name] = _validate_backend(registry, name, raw[name], where)
    if "scene" in raw and raw["scene"] is not None:
        raw["scene"] = _validate_scene(raw["scene"], where)
    try:
        config = SessionConfig.model_validate({**raw, "source_path": source})
    except ValidationError as e:
        raise ConfigError(where + _describe(e)) from None
    _check_poses(config, where)
    _check_camera_calibration(config, where)
    return config


def _check_camera_calibration(config: SessionConfig, where: str) -> None:
    """``camera.calibration`` must be a readable calibration.json (before anything connects)."""
    path = config.camera.calibration
    if path is None:
        return
    try:
        CalibrationResult.read(path)
    except (OSError, CalibrationFileError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ConfigError(f"{where}camera.calibration = {str(path)!r}: {reason}") from None


RENAMED_KEYS = {
    ("capture", "on_protective_stop"): "capture.ask_operator_on_protective_stop: true (was "
    "wait_and_recover) or false (was abort)",
    ("arm", "on_protective_stop"): "arm.auto_unlock_protective_stop: true (was "
    "wait_and_recover) or false (was abort)",
}


def _reject_renamed_keys(raw: dict[str, Any], where: str) -> None:
    for (section, key), instead in RENAMED_KEYS.items():
        value = raw.get(section)
        if isinstance(value, dict) and key in value:
            raise ConfigError(f"{where}{section}.{key} was renamed; use {instead}")


def _validate_backend(registry: Registry[Any], section: str, value: Any, where: str) -> Any:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}{section}: expected a mapping, got {value!r}")
    type_name = value.get("type", "none" if section == "sync" else None)
    if type_name is None:
        raise ConfigError(f"{where}{section}.type is missing; choose one of {registry.types()}")
    if type_name not in registry.types():
        raise ConfigError(f"{where}{section}.type = {type_name!r} is not known; "
                          f"choose one of {registry.types()}")
    try:
        return registry.settings_cls(type_name).model_validate({**value, "type": type_name})
    except ValidationError as e:
        raise ConfigError(where + _describe(e, prefix=section)) from None


def _validate_scene(value: Any, where: str) -> SceneSettings:
    """Validate the simulator's scene section with the simulator's own settings model."""
    try:
        return SceneSettings.model_validate(value)
    except ValidationError as e:
        raise ConfigError(where + _describe(e, prefix="scene")) from None


def _check_poses(config: SessionConfig, where: str) -> None:
    try:
        with np.errstate(all="raise"):  # an overflow is a config error, never a warning
            poses = config.poses()
    except (ValueError, FileNotFoundError, FloatingPointError, OverflowError) as e:
        raise ConfigError(f"{where}trajectory: {e}") from None
    if len(poses) > MAX_POSES:
        raise ConfigError(f"{where}trajectory has {len(poses)} poses, more than the "
                          f"{MAX_POSES} a session may have")
    if not poses:
        raise ConfigError(f"{where}trajectory has zero poses; a session needs at least one")
    for n, pose in enumerate(poses):
        problem = config.arm.workspace.violation(pose.translation_m)
        if problem:
            raise ConfigError(f"{where}trajectory pose {n} ({pose}) is outside "
                              f"arm.workspace: {problem}")


def _describe(error: ValidationError, prefix: str = "") -> str:
    """First pydantic error as 'field.path = value: reason'."""
    first = error.errors()[0]
    loc = [str(p) for p in first["loc"]]
    # Drop discriminator tags that pydantic inserts (e.g. trajectory.linear.start_m).
    if loc and loc[0] == "trajectory" and len(loc) > 1 and loc[1] in _TRAJECTORY_TYPES:
        loc.pop(1)
    field = ".".join(([prefix] if prefix else []) + loc) or prefix or "config"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        return f"{field}: unknown key (value {first.get('input')!r}); check the spelling"
    if first["type"] == "missing":
        return f"{field}: required field is missing"
    value = first.get("input")
    shown = "{...}" if isinstance(value, dict) else repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return " ".join(f"{field} = {shown}: {msg}".split())


_TRAJECTORY_TYPES = {"linear", "approach", "diagonal", "grid", "arc", "waypoints",
                     "calibration"}
