"""Settings shared by every backend of a role; each backend subclasses them with its own fields.

These are pydantic models so that the session config validates them with messages that name
the offending field. Backends register their settings class with their ``type``
(see :mod:`drivers.registry`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rlff.geometry import Pose


class StrictModel(BaseModel):
    """A model that rejects unknown keys (a typo in a config must not be silently ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseSpec(StrictModel):
    """A pose in a config: position in metres and a rotation vector in radians (UR style),
    or roll/pitch/yaw in degrees (applied as R = Rz(yaw) Ry(pitch) Rx(roll))."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[float, float, float] | None = None
    rpy_deg: tuple[float, float, float] | None = None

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


class WorkspaceBox(StrictModel):
    """Axis-aligned box in the robot base frame that the TCP (camera) must stay inside."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        for axis, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if lo >= hi:
                raise ValueError(f"workspace min_m.{axis}={lo} must be below max_m.{axis}={hi}")
        return self

    def contains(self, position_m: np.ndarray, margin_m: float = 0.0) -> bool:
        p = np.asarray(position_m, dtype=float)
        return bool(np.all(p >= np.add(self.min_m, margin_m))
                    and np.all(p <= np.subtract(self.max_m, margin_m)))

    def violation(self, position_m: np.ndarray) -> str | None:
        """Human-readable description of how a point leaves the box, or None if inside."""
        p = np.asarray(position_m, dtype=float)
        for n, axis in enumerate("xyz"):
            if p[n] < self.min_m[n]:
                return f"{axis}={p[n]:.4f} m is below the workspace minimum {self.min_m[n]} m"
            if p[n] > self.max_m[n]:
                return f"{axis}={p[n]:.4f} m is above the workspace maximum {self.max_m[n]} m"
        return None


class ArmSettings(StrictModel):
    """Settings every arm backend has. The TCP is the camera's optical centre."""

    type: str
    speed_m_s: float = Field(0.1, gt=0, description="TCP speed of moveL, m/s")
    acceleration_m_s2: float = Field(0.5, gt=0, description="TCP acceleration, m/s^2")
    max_speed_m_s: float = Field(0.25, gt=0, description="refuse moves faster than this")
    max_acceleration_m_s2: float = Field(1.2, gt=0)
    tool_offset: PoseSpec = Field(default_factory=PoseSpec,
                                  description="camera (TCP) pose in the flange frame")
    workspace: WorkspaceBox
    settle_time_s: float = Field(0.2, ge=0, description="wait after each move before capture")
    move_timeout_s: float = Field(30.0, gt=0)
    poll_period_s: float = Field(0.02, gt=0, description="pose stream period while moving")

    @model_validator(mode="after")
    def _limits(self) -> ArmSettings:
        if self.speed_m_s > self.max_speed_m_s:
            raise ValueError(
                f"speed_m_s={self.speed_m_s} exceeds max_speed_m_s={self.max_speed_m_s}")
        if self.acceleration_m_s2 > self.max_acceleration_m_s2:
            raise ValueError(f"acceleration_m_s2={self.acceleration_m_s2} exceeds "
                             f"max_acceleration_m_s2={self.max_acceleration_m_s2}")
        return self


class ExposureSettings(StrictModel):
    """Exposure of the light-field camera."""

    mode: Literal["auto", "manual", "iso_priority", "shutter_priority"] = "manual"
    iso: int = Field(100, ge=80, le=3200)
    shutter_s: float = Field(1 / 60, gt=0, le=32)
    ev_bias: float = Field(0.0, ge=-4, le=4)
    zoom_step: int | None = Field(None, description="lens zoom motor position, None = keep")
    focus_step: int | None = Field(None, description="lens focus motor position, None = keep")


class CameraSettings(StrictModel):
    """Settings every light-field camera backend has."""

    type: str
    exposure: ExposureSettings = Field(default_factory=ExposureSettings)
    capture_timeout_s: float = Field(10.0, gt=0)
    calibration: Path | None = Field(
        None, description="calibration.json from `rlff-capture calibrate` (relative to the "
        "config file): its H, distortion and camera-in-flange are used by decode, check and "
        "the quality check; recorded in the session")


class SyncSettings(StrictModel):
    """Settings every sync-box backend has (``type: none`` means no box)."""

    type: str = "none"
