"""Settings of the Universal Robots arm backend (``arm.type: ur``).

ur_rtde 1.6 fixes the controller ports (RTDE 30004, script 30003, dashboard 29999; the control
interface opens its own dashboard connection on 29999), so only the host is configurable; an
emulator therefore listens on its own loopback address 127.0.0.N with the standard ports.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from drivers.settings import ArmSettings


class URArmSettings(ArmSettings):
    """A UR e-Series / CB3 arm driven through ur_rtde (RTDE + the uploaded control script)."""

    type: Literal["ur"] = "ur"
    host: str = Field(min_length=1, max_length=253, pattern=r"^[A-Za-z0-9.:-]+$",
                      description="controller IP address (or 127.0.0.N for the emulator)")
    rtde_frequency_hz: float = Field(500.0, ge=1, le=500,
                                     description="RTDE stream rate; 500 e-Series, 125 CB3")
    move: Literal["linear", "joint"] = Field(
        "linear", description="linear: moveL (straight TCP path, speed in m/s); "
        "joint: moveJ_IK (joint-space path, speed in rad/s)")
    auto_unlock_protective_stop: bool = Field(
        False, description="unlock a protective stop without asking (after the controller's "
        "5 s hold-off), re-upload the script and retry the move once; false: ArmFault")
    reconnect_attempts: int = Field(3, ge=0, le=100, description="tries after a lost connection")
    reconnect_delay_s: float = Field(1.0, ge=0, le=600,
                                     description="wait before each reconnect try")
    joint_speed_rad_s: float = Field(0.5, gt=0, le=6.3, description="moveJ joint speed, rad/s")
    joint_acceleration_rad_s2: float = Field(1.0, gt=0, le=40, description="moveJ accel, rad/s^2")
    max_joint_speed_rad_s: float = Field(1.0, gt=0, le=6.3, description="refuse faster joint moves")
    max_joint_acceleration_rad_s2: float = Field(3.0, gt=0, le=40)
    stop_deceleration_m_s2: float = Field(2.0, gt=0, le=40, description="stopL deceleration, m/s^2")
    recover_timeout_s: float = Field(15.0, gt=0, le=600, description="give up unlocking after this")
    stale_state_s: float = Field(1.0, gt=0, le=60, description="a pose stream that has not "
                                 "advanced for this long counts as a lost connection")
    position_tolerance_m: float = Field(0.002, gt=0, le=0.1, description="target reached within")
    angle_tolerance_rad: float = Field(0.005, gt=0, le=0.5)
    isolate_sdk: bool = Field(False, description="run ur_rtde in a supervised child process: "
                              "a crash there becomes a lost connection (reconnect or abort), "
                              "not a dead session")

    @model_validator(mode="after")
    def _joint_limits(self) -> URArmSettings:
        if self.joint_speed_rad_s > self.max_joint_speed_rad_s:
            raise ValueError(f"joint_speed_rad_s={self.joint_speed_rad_s} exceeds "
                             f"max_joint_speed_rad_s={self.max_joint_speed_rad_s}")
        if self.joint_acceleration_rad_s2 > self.max_joint_acceleration_rad_s2:
            raise ValueError(f"joint_acceleration_rad_s2={self.joint_acceleration_rad_s2} "
                             f"exceeds max_joint_acceleration_rad_s2="
                             f"{self.max_joint_acceleration_rad_s2}")
        return self
