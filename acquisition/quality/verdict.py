"""The quality check's geometric verdict: is each capture where the arm says it is?

Every registered capture's SfM pose is brought to metres and into the arm's base frame by a
Sim3 fitted over the registered captures (:func:`rlff.metrics.pose_residuals`: centres and
orientations, robust to single bad captures) and compared with the arm's camera pose (the
flange pose through the camera-in-flange ``tool_offset``): its motion to its registered
neighbours against the arm's (translation residual, mm) and its orientation (rotation
residual, deg). A capture passes only if it is
registered, its translation and rotation residuals are within ``quality.max_pose_residual_mm``
/ ``quality.max_pose_residual_deg`` and the mean reprojection error of its observations within
``quality.max_reprojection_px``; an unregistered capture has failed. Limits fail closed: NaN is
never within them. Used on-line (:mod:`acquisition.quality.check`) and by ``check``
(:mod:`acquisition.check.report`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from rlff.geometry import Pose
from rlff.metrics import PoseResidual, pose_residuals

#: registered captures needed before a residual is determined (a Sim3 on fewer is exact)
MIN_REGISTERED = 3


@dataclass(frozen=True)
class GeometryLimits:
    """Limits of the geometric verdict (``quality.max_pose_residual_mm`` etc.)."""

    max_pose_residual_mm: float = 5.0
    max_pose_residual_deg: float = 3.0
    max_reprojection_px: float = 2.0
    #: on-line, registered captures needed before a capture's residual is judged (the first
    #: models of a short, straight path are often still ambiguous; the end-of-session verdict
    #: judges every capture from MIN_REGISTERED on)
    online_min_registered: int = 5

    @staticmethod
    def of(q: Any) -> GeometryLimits:
        """From a config section with the ``max_*`` fields (QualitySection)."""
        return GeometryLimits(q.max_pose_residual_mm, q.max_pose_residual_deg,
                              q.max_reprojection_px, q.geometry_min_registered)


def within(value: float, limit: float) -> bool:
    """``value <= limit``, False for NaN (fail closed)."""
    return bool(value <= limit)


def judge_geometry(registered: bool, residual: PoseResidual | None, reprojection_px: float,
                   limits: GeometryLimits, n_registered: int,
                   min_registered: int = MIN_REGISTERED) -> tuple[bool, str]:
    """(passed, reason) of one capture that reached SfM; the reason names the failed limit.

    With fewer than ``min_registered`` captures registered the pose is not judged yet (a
    registered capture passes for now; the end-of-session verdict judges it again); a
    residual that is still undetermined after that fails.
    """
    if not registered:
        return False, "not registered in the SfM model"
    if n_registered < max(min_registered, MIN_REGISTERED):
        return True, f"ok (pose not judged yet: {n_registered} registered)"
    if residual is None:
        return False, "pose residual undetermined (degenerate alignment)"
    t, r = residual.translation_mm, residual.rotation_deg
    if not within(t, limits.max_pose_residual_mm):
        return False, (f"pose residual {t:.1f} mm > {limits.max_pose_residual_mm:g} mm "
                       "(SfM motion vs arm motion to its neighbours, after Sim3)")
    if not within(r, limits.max_pose_residual_deg):
        return False, (f"pose residual {r:.2f} deg > {limits.max_pose_residual_deg:g} deg "
                       "(SfM orientation vs arm after Sim3)")
    if not within(reprojection_px, limits.max_reprojection_px):
        return False, (f"reprojection error {reprojection_px:.2f} px > "
                       f"{limits.max_reprojection_px:g} px" if not math.isnan(reprojection_px)
                       else "reprojection error undetermined (no observations in the model)")
    return True, "ok"


def residuals_for(trajectory: Sequence[Pose | None], arm: Sequence[Pose],
                  limits: GeometryLimits) -> list[PoseResidual | None]:
    """Per-capture residuals (None: unregistered / undetermined) with the limits as outlier
    thresholds of the robust Sim3."""
    return pose_residuals(trajectory, arm, limits.max_pose_residual_mm,
                          limits.max_pose_residual_deg, MIN_REGISTERED)


@dataclass(frozen=True)
class CaptureVerdict:
    """Final verdict of one capture (one row of the verdict table)."""

    pose_index: int
    attempt: int
    role: str
    registered: bool
    passed: bool
    reason: str
    residual_mm: float = math.nan
    residual_deg: float = math.nan
    position_mm: float = math.nan
    reprojection_px: float = math.nan
    track_length: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        return {k: v for k, v in d.items() if not (isinstance(v, float) and math.isnan(v))}


@dataclass
class SessionVerdict:
    """``good`` when every planned pose has a passing capture and the geometry is determined;
    ``reasons`` name each pose that has none (and why)."""

    good: bool
    reasons: list[str]
    captures: list[CaptureVerdict] = field(default_factory=list)
    refine_s: float = math.nan  #: wall time of the end-of-session global refinement
    #: the on-line model's global refinements during the session (count, total and longest
    #: wall time, captures that arrived while one ran) and how it grew
    refinements: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> str:
        n_ok = sum(c.passed for c in self.captures)
        head = f"session verdict: {'GOOD' if self.good else 'BAD'} ({n_ok}/{len(self.captures)}" \
               " captures passed)"
        return head if self.good else head + ": " + "; ".join(self.reasons)

    def status(self) -> dict[str, Any]:
        """JSON body of the final ``/quality/status`` message (``pose_index`` -1)."""
        return {"pose_index": -1, "attempt": 0, "final": True,
                "session_verdict": "good" if self.good else "bad", "passed": self.good,
                "reason": "; ".join(self.reasons) or "ok", "reasons": self.reasons,
                "captures": [c.to_dict() for c in self.captures],
                **({} if math.isnan(self.refine_s) else {"global_refinement_s": self.refine_s}),
                **self.refinements}


def session_verdict(captures: Sequence[CaptureVerdict]) -> SessionVerdict:
    """Combine final capture verdicts: per pose index, a passing capture (any attempt, a
    re-capture or an inserted view for it) makes the pose good."""
    reasons: list[str] = []
    if sum(c.registered for c in captures) < MIN_REGISTERED:
        reasons.append(f"only {sum(c.registered for c in captures)} captures registered "
                       f"(< {MIN_REGISTERED}): the geometry cannot be checked")
    for pose in sorted({c.pose_index for c in captures}):
        mine = [c for c in captures if c.pose_index == pose]
        if not any(c.passed for c in mine):
            reasons.append(f"pose {pose}: {mine[-1].reason}")
    return SessionVerdict(not reasons, reasons, list(captures))
