"""Settings shared by every backend of a role; each backend subclasses them with its own fields.

These are pydantic models so that the session config validates them with messages that name
the offending field. Backends register their settings class with their ``type``
(see :mod:`drivers.registry`).

Every number is finite (``allow_inf_nan=False``: NaN and infinities are refused everywhere,
none of our fields gives infinity a meaning), has a physical range, and a boolean is never
accepted as a number (YAML ``true`` would otherwise count as 1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rlff.geometry import Pose

#: Positions, lengths in a config: metres, generous for any lab (a UR arm reaches 1.3 m).
Coord_m = Annotated[float, Field(ge=-100.0, le=100.0)]
Length_m = Annotated[float, Field(gt=0.0, le=100.0)]
#: Rotation vector components (|rotvec| <= pi for a canonical one; a little slack).
Rotvec_rad = Annotated[float, Field(ge=-10.0, le=10.0)]
Angle_deg = Annotated[float, Field(ge=-3600.0, le=3600.0)]
Vec3_m = tuple[Coord_m, Coord_m, Coord_m]
#: The most poses a session may plan (10,000 full Illum LFRs are 530 GB).
MAX_POSES = 10_000


def _leaf_types(annotation: Any) -> set[Any]:
    origin = get_origin(annotation)
    if origin is Annotated:
        return _leaf_types(get_args(annotation)[0])
    if origin is Literal:
        return set()
    if origin is None:
        return {annotation}
    out: set[Any] = set()
    for arg in get_args(annotation):
        if arg is not Ellipsis:
            out |= _leaf_types(arg)
    return out


def _numbers_only(annotation: Any) -> bool:
    """The field holds numbers (possibly in tuples/lists), never a boolean."""
    leaves = _leaf_types(annotation)
    return bool(leaves & {int, float}) and bool not in leaves and Any not in leaves


def _mark_booleans(value: Any) -> Any:
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean, not a number)"
    if isinstance(value, list | tuple):
        return type(value)(_mark_booleans(v) for v in value)
    return value


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, list | tuple) and any(_has_bool(v) for v in value)


class StrictModel(BaseModel):
    """A model that rejects unknown keys (a typo in a config must not be silently ignored),
    NaN and infinities, and booleans where a number is expected."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_as_numbers(cls, data: Any) -> Any:
        """A boolean given for a numeric field is replaced by a text that fails that field's
        own validation, so the error names the field (and the element of a vector)."""
        if not isinstance(data, dict):
            return data
        for key, value in data.items():
            field = cls.model_fields.get(key) if isinstance(key, str) else None
            if field is not None and _numbers_only(field.annotation) and _has_bool(value):
                data = {**data, key: _mark_booleans(value)}
        return data


class PoseSpec(StrictModel):
    """A pose in a config: position in metres and a rotation vector in radians (UR style),
    or roll/pitch/yaw in degrees (applied as R = Rz(yaw) Ry(pitch) Rx(roll))."""

    xyz_m: Vec3_m = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[Rotvec_rad, Rotvec_rad, Rotvec_rad] | None = None
    rpy_deg: tuple[Angle_deg, Angle_deg, Angle_deg] | None = None

    @model_validator(mode="after")
    def _one_rotation(self) -> PoseSpec:
        if self.rotvec_rad is not None and self.rpy_deg is not None:
            raise ValueError("give either rotvec_rad or rpy_deg, not both")
        return self

    def to_pose(self) -> Pose:
        if self.rpy_deg is not None:
            r, p, y = np.radians(self.rpy_deg)
            rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
            ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
            rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
            return Pose(np.array(self.xyz_m), rz @ ry @ rx)
        return Pose.from_rotvec(*self.xyz_m, *(self.rotvec_rad or (0.0, 0.0, 0.0)))


#: Hard ceilings of any arm config (a UR e-Series TCP tops out near 1 m/s in practice).
MAX_TCP_SPEED_M_S = 3.0
MAX_TCP_ACCELERATION_M_S2 = 20.0


class WorkspaceBox(StrictModel):
    """Axis-aligned box in the robot base frame that the TCP (camera) must stay inside.

    Fails closed: a NaN or infinite point, or a box whose own limits are not finite (one
    built without validation), is never inside."""

    min_m: Vec3_m
    max_m: Vec3_m

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        for axis, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if not lo < hi:
                raise ValueError(f"workspace min_m.{axis}={lo} must be below max_m.{axis}={hi}")
        return self

    def contains(self, position_m: np.ndarray, margin_m: float = 0.0) -> bool:
        return self.violation(position_m, margin_m) is None

    def violation(self, position_m: np.ndarray, margin_m: float = 0.0) -> str | None:
        """Human-readable description of how a point leaves the box, or None if inside.

        Every comparison is written so that NaN counts as outside."""
        p = np.asarray(position_m, dtype=float).reshape(-1)
        lo = np.asarray(self.min_m, dtype=float) + margin_m
        hi = np.asarray(self.max_m, dtype=float) - margin_m
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return f"position {p.tolist()} is not three finite numbers"
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo))
                                                         and np.all(np.isfinite(hi))):
            return f"the workspace box {self.min_m} .. {self.max_m} is not finite"
        for n, axis in enumerate("xyz"):
            if not p[n] >= lo[n]:
                return f"{axis}={p[n]:.4f} m is below the workspace minimum {self.min_m[n]} m"
            if not p[n] <= hi[n]:
                return f"{axis}={p[n]:.4f} m is above the workspace maximum {self.max_m[n]} m"
        return None


class ArmSettings(StrictModel):
    """Settings every arm backend has. The TCP is the camera's optical centre."""

    type: str
    speed_m_s: float = Field(0.1, gt=0, le=MAX_TCP_SPEED_M_S,
                             description="TCP speed of moveL, m/s")
    acceleration_m_s2: float = Field(0.5, gt=0, le=MAX_TCP_ACCELERATION_M_S2,
                                     description="TCP acceleration, m/s^2")
    max_speed_m_s: float = Field(0.25, gt=0, le=MAX_TCP_SPEED_M_S,
                                 description="refuse moves faster than this")
    max_acceleration_m_s2: float = Field(1.2, gt=0, le=MAX_TCP_ACCELERATION_M_S2)
    tool_offset: PoseSpec = Field(default_factory=PoseSpec,
                                  description="camera (TCP) pose in the flange frame")
    workspace: WorkspaceBox
    settle_time_s: float = Field(0.2, ge=0, le=600,
                                 description="wait after each move before capture")
    move_timeout_s: float = Field(30.0, gt=0, le=3600)
    poll_period_s: float = Field(0.02, ge=0.001, le=1.0,
                                 description="pose stream period while moving")

    @model_validator(mode="after")
    def _limits(self) -> ArmSettings:
        if not self.speed_m_s <= self.max_speed_m_s:
            raise ValueError(
                f"speed_m_s={self.speed_m_s} exceeds max_speed_m_s={self.max_speed_m_s}")
        if not self.acceleration_m_s2 <= self.max_acceleration_m_s2:
            raise ValueError(f"acceleration_m_s2={self.acceleration_m_s2} exceeds "
                             f"max_acceleration_m_s2={self.max_acceleration_m_s2}")
        return self


class ExposureSettings(StrictModel):
    """Exposure of the light-field camera."""

    mode: Literal["auto", "manual", "iso_priority", "shutter_priority"] = "manual"
    iso: int = Field(100, ge=80, le=3200)
    shutter_s: float = Field(1 / 60, gt=0, le=32)
    ev_bias: float = Field(0.0, ge=-4, le=4)
    zoom_step: int | None = Field(None, ge=0, le=100_000,
                                  description="lens zoom motor position, None = keep")
    focus_step: int | None = Field(None, ge=0, le=100_000,
                                   description="lens focus motor position, None = keep")


class CameraSettings(StrictModel):
    """Settings every light-field camera backend has."""

    type: str
    exposure: ExposureSettings = Field(default_factory=ExposureSettings)
    capture_timeout_s: float = Field(10.0, gt=0, le=3600)
    calibration: Path | None = Field(
        None, description="calibration.json from `rlff-capture calibrate` (relative to the "
        "config file): its H, distortion and camera-in-flange are used by decode, check and "
        "the quality check; recorded in the session")


class SyncSettings(StrictModel):
    """Settings every sync-box backend has (``type: none`` means no box)."""

    type: str = "none"
