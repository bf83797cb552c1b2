"""The calibration file (``calibration.json``) written by ``rlff-capture calibrate``.

Keys: ``format`` ("rlff-calibration/1"), ``H`` (5x5, 0-based, [s, t, u, v, 1] = H [i, j, k,
l, 1]), ``D_m``, ``distortion`` (radial k1, k2 of the ray direction (u, v)/D),
``camera_in_flange`` (``{"t_m": [...], "rotvec_rad": [...]}``), ``rms_ray_error_mm``,
``rms_error_px``, ``per_capture`` (name, corners, rms mm), ``corners_used``,
``skipped_captures`` (name, reason), ``camera`` (serial, zoom_step, focus_step: what the
calibration is valid for), ``created_utc``, ``board``, ``session``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlff.geometry import Pose

FORMAT = "rlff-calibration/1"


class CalibrationFileError(ValueError):
    """A calibration file is unreadable or lacks a field (the message names it)."""


@dataclass
class CalibrationResult:
    """Everything ``calibration.json`` holds (see the module docstring)."""

    H: np.ndarray
    D_m: float
    distortion: np.ndarray
    camera_in_flange: Pose | None
    rms_ray_error_mm: float
    rms_error_px: float
    corners_used: int
    per_capture: list[dict[str, Any]] = field(default_factory=list)
    skipped_captures: list[dict[str, str]] = field(default_factory=list)
    camera: dict[str, Any] = field(default_factory=dict)
    board: dict[str, Any] = field(default_factory=dict)
    session: str = ""
    created_utc: str = ""
    hand_eye_rms_mm: float | None = None

    def to_json(self) -> str:
        d = asdict(self)
        d["H"] = np.asarray(self.H).tolist()
        d["distortion"] = np.asarray(self.distortion).tolist()
        d["camera_in_flange"] = None if self.camera_in_flange is None else {
            "t_m": self.camera_in_flange.translation_m.tolist(),
            "rotvec_rad": self.camera_in_flange.to_ur()[3:]}
        return json.dumps({"format": FORMAT, **d}, indent=2)

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(self.to_json(), encoding="utf-8")
        return path

    @staticmethod
    def read(path: str | Path) -> CalibrationResult:
        """Read a ``calibration.json``; raises FileNotFoundError or CalibrationFileError."""
        return CalibrationResult.from_json(Path(path).read_bytes(), source=str(path))

    @staticmethod
    def from_json(text: str | bytes, source: str = "calibration") -> CalibrationResult:
        """Parse the text of a ``calibration.json`` (e.g. a session's attachment); raises
        CalibrationFileError naming ``source``."""
        path = source
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CalibrationFileError(f"{path}: not JSON ({e})") from None
        if not isinstance(d, dict):
            raise CalibrationFileError(f"{path}: not a calibration (top level is not an object)")
        if d.get("format") != FORMAT:
            raise CalibrationFileError(f"{path}: format {d.get('format')!r}, expected {FORMAT}")
        try:
            cif = d["camera_in_flange"]
            pose = None if cif is None else Pose.from_ur([*cif["t_m"], *cif["rotvec_rad"]])
            result = CalibrationResult(
                H=np.asarray(d["H"], float), D_m=float(d["D_m"]),
                distortion=np.asarray(d["distortion"], float), camera_in_flange=pose,
                rms_ray_error_mm=float(d["rms_ray_error_mm"]),
                rms_error_px=float(d["rms_error_px"]), corners_used=int(d["corners_used"]),
                per_capture=list(d.get("per_capture", [])),
                skipped_captures=list(d.get("skipped_captures", [])),
                camera=dict(d.get("camera", {})), board=dict(d.get("board", {})),
                session=str(d.get("session", "")), created_utc=str(d.get("created_utc", "")),
                hand_eye_rms_mm=d.get("hand_eye_rms_mm"))
            if result.H.shape != (5, 5) or not np.all(np.isfinite(result.H)):
                raise ValueError(f"H must be a finite 5x5 matrix, got shape {result.H.shape}")
            k = result.distortion
            if k.ndim != 1 or k.size < 2 or not np.all(np.isfinite(k)):
                raise ValueError("distortion must be two finite numbers (k1, k2)")
            return result
        except (KeyError, TypeError, ValueError) as e:
            raise CalibrationFileError(f"{path}: bad or missing field ({e})") from None
