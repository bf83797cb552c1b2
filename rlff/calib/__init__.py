"""Calibration of the light-field camera: checking H against the data (no board needed).

* :mod:`rlff.calib.flows` -- per-feature view-to-view flows and how an H explains them.
* :mod:`rlff.calib.h_refine` -- corrections of H the scene itself determines.
* :mod:`rlff.calib.h_check` -- the check, its typed warning and applying its correction.
"""

from rlff.calib.flows import HConsistency, flows_from_features, h_consistency
from rlff.calib.h_check import (
    HCalibrationWarning,
    HCheck,
    apply_h_check,
    check_h,
    warn_h_check,
)

__all__ = ["HCalibrationWarning", "HCheck", "HConsistency", "apply_h_check", "check_h",
           "flows_from_features", "h_consistency", "warn_h_check"]
