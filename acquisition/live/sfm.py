"""A picture of the on-line SfM model for the file and the live view: sparse points and the
estimated capture poses, put in the arm's ``base`` frame by the same similarity the quality
check uses for its trajectory error (or left in the model's own frame when it is not yet
determined). Runs in the quality check's SfM thread; reads the model, never changes it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlff.geometry import Pose
from rlff.metrics import DegenerateAlignmentError, align_trajectory
from rlff.sfm import SfmResult

MAX_POINTS = 20_000  # a bounded message: every k-th point beyond this


@dataclass
class SfmSnapshot:
    points_m: np.ndarray  # (N, 3)
    poses: list[Pose]
    aligned_to_base: bool  # True: points and poses are in ``base``; False: model frame


def sfm_snapshot(result: SfmResult, arm_poses: list[Pose],
                 trajectory: list[Pose | None] | None = None) -> SfmSnapshot | None:
    """None while there is no model. ``arm_poses``: the arm pose of each view added, in the
    order they were added (as ``result.trajectory()`` lists them; pass that list as
    ``trajectory`` when it is at hand, it is the costly part at hundreds of captures)."""
    if not result.reconstructions:
        return None
    rec = result.reconstructions[0]
    pts = np.array([p.xyz for p in rec.points3D.values()], dtype=float).reshape(-1, 3)
    if len(pts) > MAX_POINTS:
        pts = pts[:: -(-len(pts) // MAX_POINTS)]
    trajectory = result.trajectory() if trajectory is None else trajectory
    poses = [p for p in trajectory if p is not None]
    if result.prior_aligned:
        return SfmSnapshot(pts, poses, True)
    idx = [i for i, p in enumerate(trajectory) if p is not None and i < len(arm_poses)]
    try:
        sim = align_trajectory([trajectory[i] for i in idx],  # type: ignore[misc]
                               [arm_poses[i] for i in idx])
    except (DegenerateAlignmentError, ValueError):
        return SfmSnapshot(pts, poses, False)
    pts = sim.scale * pts @ np.asarray(sim.rotation).T + np.asarray(sim.translation)
    return SfmSnapshot(pts, [sim.apply_pose(p) for p in poses], True)
