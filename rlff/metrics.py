"""Evaluation metrics of SfM runs (definitions of Tsai et al., RA-L 2021, after LiFF).

Per scene (one :class:`rlff.sfm.mapping.SfmResult`), :func:`scene_metrics`:

* ``converged``: all images registered in one model; over scenes, :func:`pass_rate` (%).
* ``features_per_image``: keypoints per image; ``putative_per_image`` / ``inliers_per_image``:
  putative / geometrically verified matches summed over all image pairs, divided by the
  number of images (each match counted once).
* ``putative_match_ratio`` = putative / features; ``precision`` = inliers / putative;
  ``matching_score`` = inliers / features (ratios of the per-image means).
* ``n_points3d``: 3-D points of the largest model; ``track_length``: its mean track length.
* RLFF methods: feature, match and 3-D point counts are halved (one RLFF = two points);
  stereo methods: track lengths are halved (each capture observes a point twice).

Trajectory accuracy against the arm: :func:`align_sim3` (Umeyama), then
:func:`relative_pose_errors` between consecutive captures (mm, deg).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from rlff.geometry import Pose, rotation_angle_rad


class DegenerateAlignmentError(ValueError):
    """Camera centres do not constrain a similarity (fewer than 3, coincident or collinear)."""


@dataclass(frozen=True)
class SceneMetrics:
    """Per-scene metrics (see module docstring for definitions)."""

    converged: bool
    n_images: int
    n_registered: int
    features_per_image: float
    putative_per_image: float
    inliers_per_image: float
    putative_match_ratio: float
    precision: float
    matching_score: float
    n_points3d: float
    track_length: float


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b > 0 else float("nan")


def match_metrics(n_features: Sequence[int], n_putative: Sequence[int],
                  n_inliers: Sequence[int], count_scale: float = 1.0) -> dict[str, float]:
    """Per-image means and ratios from per-image feature counts and per-pair match counts."""
    n_img = len(n_features)
    feats = count_scale * float(np.sum(n_features)) / n_img if n_img else float("nan")
    put = count_scale * float(np.sum(n_putative)) / n_img if n_img else float("nan")
    inl = count_scale * float(np.sum(n_inliers)) / n_img if n_img else float("nan")
    return {"features_per_image": feats, "putative_per_image": put, "inliers_per_image": inl,
            "putative_match_ratio": _ratio(put, feats), "precision": _ratio(inl, put),
            "matching_score": _ratio(inl, feats)}


def scene_metrics(result: object) -> SceneMetrics:
    """Metrics of an :class:`rlff.sfm.mapping.SfmResult` (duck-typed)."""
    frames = result.frames  # type: ignore[attr-defined]
    method = frames[0].features.method if frames else ""
    count_scale = 0.5 if method in ("rlff-mono", "rlff-stereo") else 1.0
    track_scale = 0.5 if method.endswith("stereo") else 1.0
    feats = [v.n for f in frames for v in f.features.views]
    stats = list(result.pair_stats.values())  # type: ignore[attr-defined]
    mm = match_metrics(feats, [s.n_putative for s in stats], [s.n_inliers for s in stats],
                       count_scale)
    recs = result.reconstructions  # type: ignore[attr-defined]
    best = recs[0] if recs else None
    n_reg = int(best.num_reg_images()) if best is not None else 0
    n_pts = count_scale * best.num_points3D() if best is not None else 0.0
    track = track_scale * best.compute_mean_track_length() if best is not None and \
        best.num_points3D() else float("nan")
    return SceneMetrics(converged=bool(result.converged),  # type: ignore[attr-defined]
                        n_images=len(feats), n_registered=n_reg, n_points3d=float(n_pts),
                        track_length=float(track), **mm)


def pass_rate(converged: Sequence[bool]) -> tuple[int, float]:
    """(number of scenes converged, % of scenes converged)."""
    n = len(converged)
    k = int(sum(bool(c) for c in converged))
    return k, 100.0 * k / n if n else float("nan")


# ---- trajectory ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sim3:
    """``x_target = scale * R @ x_source + t``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply_pose(self, world_from_cam: Pose) -> Pose:
        """Map a camera pose of the source world into the target world (rotation + centre)."""
        return Pose(self.scale * self.rotation @ world_from_cam.translation_m + self.translation,
                    self.rotation @ world_from_cam.rotation)


def umeyama(source: np.ndarray, target: np.ndarray, rel_tol: float = 1e-6) -> Sim3:
    """Least-squares similarity source -> target of (N, 3) point sets (Umeyama 1991).

    Raises DegenerateAlignmentError for N < 3 or (near-)collinear / coincident source or
    target points (relative second singular value below ``rel_tol``).
    """
    src = np.asarray(source, float).reshape(-1, 3)
    dst = np.asarray(target, float).reshape(-1, 3)
    if len(src) != len(dst):
        raise ValueError(f"umeyama: {len(src)} source vs {len(dst)} target points")
    if len(src) < 3:
        raise DegenerateAlignmentError(
            f"Sim3 alignment needs >= 3 camera centres, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    for name, x in (("estimated", xs), ("reference", xd)):
        sv = np.linalg.svd(x, compute_uv=False)
        if sv[0] <= 1e-12 or sv[1] / sv[0] < rel_tol:
            raise DegenerateAlignmentError(
                f"{name} camera centres are coincident or collinear (singular values "
                f"{sv.round(9).tolist()}); the rotation about their line is undetermined. "
                "Capture a trajectory that is not a straight line, or compare relative poses "
                "without alignment")
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[2, 2] = -1.0
    rot = u @ s @ vt
    var_s = np.sum(xs * xs) / len(src)
    scale = float(np.trace(np.diag(d) @ s) / var_s)
    return Sim3(scale, rot, mu_d - scale * rot @ mu_s)


def align_sim3(estimated: Sequence[Pose], reference: Sequence[Pose]) -> Sim3:
    """Sim3 taking estimated camera centres onto reference (e.g. arm) centres."""
    return umeyama(np.array([p.translation_m for p in estimated]),
                   np.array([p.translation_m for p in reference]))


def relative_pose_errors(estimated: Sequence[Pose | None], reference: Sequence[Pose],
                         sim3: Sim3 | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Relative instantaneous errors between consecutive captures: (mm (M,), deg (M,)).

    Poses are world_from_camera; ``estimated`` are aligned with ``sim3`` (fitted on the
    registered ones when None). Pairs with an unregistered (None) capture are skipped.
    """
    if len(estimated) != len(reference):
        raise ValueError("estimated and reference trajectories differ in length")
    idx = [i for i, p in enumerate(estimated) if p is not None]
    if sim3 is None:
        sim3 = align_sim3([estimated[i] for i in idx], [reference[i] for i in idx])
    est = {i: sim3.apply_pose(estimated[i]) for i in idx}  # type: ignore[arg-type]
    t_err, r_err = [], []
    for a, b in zip(range(len(reference) - 1), range(1, len(reference)), strict=True):
        if a not in est or b not in est:
            continue
        d_est = est[a].inverse() @ est[b]
        d_ref = reference[a].inverse() @ reference[b]
        t_err.append(1000.0 * float(np.linalg.norm(d_est.translation_m - d_ref.translation_m)))
        r_err.append(np.degrees(rotation_angle_rad(d_est.rotation.T @ d_ref.rotation)))
    return np.array(t_err), np.array(r_err)


def orientation_alignment(estimated: Sequence[Pose], reference: Sequence[Pose]) -> Sim3:
    """Similarity for camera paths whose centres are collinear (a sideways sweep), where
    :func:`align_sim3` on centres alone is undetermined: the rotation is the mean of
    ``R_ref_i R_est_i^T`` over the cameras (projected onto SO(3)), the scale matches the spread
    of the centres, the translation their means. Raises DegenerateAlignmentError for < 2
    distinct centres.
    """
    src = np.array([p.translation_m for p in estimated]).reshape(-1, 3)
    dst = np.array([p.translation_m for p in reference]).reshape(-1, 3)
    if len(src) < 2 or len(src) != len(dst):
        raise DegenerateAlignmentError(
            f"orientation alignment needs >= 2 paired camera centres, got {len(src)}")
    spread_s = float(np.sqrt(np.sum((src - src.mean(0)) ** 2)))
    spread_d = float(np.sqrt(np.sum((dst - dst.mean(0)) ** 2)))
    if spread_s <= 1e-12 or spread_d <= 1e-12:
        raise DegenerateAlignmentError("camera centres coincide; the scale is undetermined")
    m = sum(r.rotation @ e.rotation.T for e, r in zip(estimated, reference, strict=True))
    u, _, vt = np.linalg.svd(m)
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    scale = spread_d / spread_s
    return Sim3(scale, rotation, dst.mean(0) - scale * rotation @ src.mean(0))


def align_trajectory(estimated: Sequence[Pose], reference: Sequence[Pose]) -> Sim3:
    """Sim3 on camera centres, or from the camera orientations where the centres are
    collinear. Raises DegenerateAlignmentError when neither is determined."""
    try:
        return align_sim3(estimated, reference)
    except DegenerateAlignmentError:
        return orientation_alignment(estimated, reference)


def running_trajectory_error(estimated: Sequence[Pose | None], reference: Sequence[Pose]
                             ) -> tuple[float, float] | None:
    """Mean relative (mm, deg) error for an on-line check, or None while undetermined.

    Like :func:`trajectory_error`, but falls back to :func:`orientation_alignment` for collinear
    centres and returns None (instead of raising) with fewer than two consecutive registered
    captures.
    """
    idx = [i for i, p in enumerate(estimated) if p is not None]
    if len(idx) < 2:
        return None
    try:
        sim3 = align_trajectory([estimated[i] for i in idx],  # type: ignore[misc]
                                [reference[i] for i in idx])
    except DegenerateAlignmentError:
        return None
    t, r = relative_pose_errors(estimated, reference, sim3)
    if len(t) == 0:
        return None
    return float(t.mean()), float(r.mean())


def trajectory_error(estimated: Sequence[Pose | None],
                     reference: Sequence[Pose]) -> tuple[float, float]:
    """Mean relative instantaneous (translation mm, rotation deg) error over the sequence."""
    t, r = relative_pose_errors(estimated, reference)
    if len(t) == 0:
        raise DegenerateAlignmentError("no two consecutive captures are registered")
    return float(t.mean()), float(r.mean())


def hand_eye(base_from_gripper: Sequence[Pose], world_from_camera: Sequence[Pose],
             method: int = cv2.CALIB_HAND_EYE_TSAI, scale: float = 1.0) -> Pose:
    """gripper_from_camera via ``cv2.calibrateHandEye``.

    ``world_from_camera`` are SfM (or target) camera poses; ``scale`` multiplies their
    translations (1 for metric stereo; the Sim3 scale for mono). Needs >= 3 motions with
    non-parallel rotation axes; raises ValueError otherwise.
    """
    if len(base_from_gripper) != len(world_from_camera) or len(base_from_gripper) < 3:
        raise ValueError("hand_eye needs >= 3 paired arm and camera poses")
    cams = [Pose(scale * p.translation_m, p.rotation).inverse() for p in world_from_camera]
    r_cam2gripper, t_cam2gripper = cv2.calibrateHandEye(
        [p.rotation for p in base_from_gripper], [p.translation_m for p in base_from_gripper],
        [c.rotation for c in cams], [c.translation_m for c in cams], method=method)
    return Pose(np.asarray(t_cam2gripper).reshape(3), np.asarray(r_cam2gripper))


# ---- per-capture pose residuals against the arm (the quality check's geometric verdict) -----
@dataclass(frozen=True)
class PoseResidual:
    """A registered capture's SfM pose, brought into the reference (arm) frame by a Sim3,
    against the reference pose.

    ``translation_mm``: its motion relative to its registered neighbours (the two previous and
    two next registered captures): the distance between the SfM displacement to a neighbour
    and the arm's, the smallest over them (so one bad capture does not fail its neighbours).
    ``rotation_deg``: angle between its SfM and arm orientations.
    ``position_mm``: distance between the camera centres (absolute; grows with slow drift along
    a long path, so it is reported, not judged). ``inlier``: part of the set the Sim3 was
    fitted on.
    """

    translation_mm: float
    rotation_deg: float
    position_mm: float = math.nan
    inlier: bool = True


def fit_pose_sim3(estimated: Sequence[Pose], reference: Sequence[Pose],
                  lever_m: float | None = None) -> Sim3:
    """Sim3 taking estimated camera poses onto reference poses, on centres *and* orientations.

    Each pose contributes its centre and the three points one lever arm along its camera axes
    (``lever_m`` in reference units; default the RMS spread of the reference centres, at least
    1 cm; on the estimated side the lever is scaled by the ratio of the centres' spreads), then
    :func:`umeyama` fits all of them. Unlike :func:`align_sim3` this is determined for a
    straight (collinear) path and for two captures. Raises DegenerateAlignmentError for fewer
    than two poses or coincident centres.
    """
    if len(estimated) != len(reference):
        raise ValueError(f"fit_pose_sim3: {len(estimated)} estimated vs {len(reference)} "
                         "reference poses")
    if len(estimated) < 2:
        raise DegenerateAlignmentError(
            f"a pose Sim3 needs >= 2 camera poses, got {len(estimated)}")
    src = np.array([p.translation_m for p in estimated])
    dst = np.array([p.translation_m for p in reference])
    spread_s = float(np.sqrt(np.mean(np.sum((src - src.mean(0)) ** 2, axis=1))))
    spread_d = float(np.sqrt(np.mean(np.sum((dst - dst.mean(0)) ** 2, axis=1))))
    if spread_s <= 1e-12 or spread_d <= 1e-12:
        raise DegenerateAlignmentError("camera centres coincide; the scale is undetermined")
    lever_d = max(spread_d, 0.01) if lever_m is None else float(lever_m)
    lever_s = lever_d * spread_s / spread_d
    pts_s = [src] + [src + lever_s * np.array([p.rotation[:, k] for p in estimated])
                     for k in range(3)]
    pts_d = [dst] + [dst + lever_d * np.array([p.rotation[:, k] for p in reference])
                     for k in range(3)]
    return umeyama(np.vstack(pts_s), np.vstack(pts_d))


def _residuals(sim3: Sim3, estimated: Sequence[Pose | None], reference: Sequence[Pose],
               idx: list[int], inliers: set[int]) -> dict[int, PoseResidual]:
    aligned = {i: sim3.apply_pose(estimated[i]) for i in idx}  # type: ignore[arg-type]
    out = {}
    for n, i in enumerate(idx):
        a, ref = aligned[i], reference[i]
        moves = [1000.0 * float(np.linalg.norm(
            (a.translation_m - aligned[j].translation_m)
            - (ref.translation_m - reference[j].translation_m)))
            for j in idx[max(0, n - 2):n] + idx[n + 1:n + 3]]
        out[i] = PoseResidual(
            min(moves), float(np.degrees(rotation_angle_rad(a.rotation.T @ ref.rotation))),
            1000.0 * float(np.linalg.norm(a.translation_m - ref.translation_m)), i in inliers)
    return out


def pose_residuals(estimated: Sequence[Pose | None], reference: Sequence[Pose],
                   outlier_mm: float = math.inf, outlier_deg: float = math.inf,
                   min_registered: int = 3) -> list[PoseResidual | None]:
    """Per-capture residuals of SfM poses against reference (arm) poses after a robust Sim3.

    ``estimated[i]`` is world_from_camera in SfM units (None: not registered), ``reference[i]``
    the arm's camera pose. The Sim3 (:func:`fit_pose_sim3`) is fitted on the registered
    captures; while the worst inlier's residual exceeds ``outlier_mm`` or ``outlier_deg`` and
    more than ``min_registered`` inliers remain, that capture is taken out and the Sim3
    refitted, so one bad capture does not spread its error over the good ones (its neighbours'
    motion residuals still include it). Returns one :class:`PoseResidual` per capture: None
    where unregistered, or for every capture while fewer than ``min_registered`` are
    registered (the geometry is not determined yet).
    """
    if len(estimated) != len(reference):
        raise ValueError("estimated and reference trajectories differ in length")
    idx = [i for i, p in enumerate(estimated) if p is not None]
    out: list[PoseResidual | None] = [None] * len(estimated)
    if len(idx) < max(2, min_registered):
        return out
    inliers = list(idx)
    res: dict[int, PoseResidual] = {}
    while True:
        try:
            sim3 = fit_pose_sim3([estimated[i] for i in inliers],  # type: ignore[misc]
                                 [reference[i] for i in inliers])
        except DegenerateAlignmentError:
            return out
        res = _residuals(sim3, estimated, reference, idx, set(inliers))
        # the worst inlier by its own error: orientation, and position for the Sim3 fit
        worst = max(inliers, key=lambda i: max(res[i].translation_mm / outlier_mm,
                                               res[i].rotation_deg / outlier_deg))
        bad = res[worst].translation_mm > outlier_mm or res[worst].rotation_deg > outlier_deg
        if not bad or len(inliers) <= max(2, min_registered):
            break
        inliers.remove(worst)
    for i in idx:
        out[i] = res[i]
    return out
