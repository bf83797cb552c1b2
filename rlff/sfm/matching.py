"""Descriptor matching outside COLMAP (end-aware) and COLMAP geometric verification.

RLFF characteristic points carry the same descriptor at both ends; matching them blindly would
pair a front end with a back end. :func:`match_views` therefore matches each end group
separately (mutual nearest neighbour + Lowe ratio test); Lambertian single points and SIFT
points form their own groups. Front (END_FRONT) and back (END_BACK) keypoints are never
matched to each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from rlff.sfm.features import END_BACK, END_FRONT, END_NONE, END_SINGLE, ViewFeatures

#: end labels allowed to match each other (each inner tuple is one matching group)
END_GROUPS: tuple[tuple[int, ...], ...] = ((END_FRONT, END_SINGLE), (END_BACK,), (END_NONE,))


@dataclass(frozen=True)
class MatchingOptions:
    """Putative matching: ``ratio`` (Lowe, on L2 distances), ``mutual`` nearest neighbours,
    ``max_distance`` (on COLMAP uint8 descriptors / 512, i.e. unit-vector L2; None = off)."""

    ratio: float = 0.8
    mutual: bool = True
    max_distance: float | None = None


def match_descriptors(d1: np.ndarray, d2: np.ndarray,
                      options: MatchingOptions = MatchingOptions()) -> np.ndarray:
    """(M, 2) index pairs between descriptor sets (N1, 128) and (N2, 128) (any dtype)."""
    if len(d1) == 0 or len(d2) == 0:
        return np.zeros((0, 2), np.int64)
    a = np.asarray(d1, np.float32) / 512.0
    b = np.asarray(d2, np.float32) / 512.0
    sq = (np.sum(a * a, 1)[:, None] + np.sum(b * b, 1)[None, :] - 2.0 * (a @ b.T))
    dist = np.sqrt(np.maximum(sq, 0.0))
    nn12 = np.argmin(dist, axis=1)
    rows = np.arange(len(a))
    best = dist[rows, nn12]
    keep = np.ones(len(a), bool)
    if len(b) >= 2:
        second = np.partition(dist, 1, axis=1)[:, 1]
        keep &= best < options.ratio * np.maximum(second, 1e-12)
    if options.mutual:
        nn21 = np.argmin(dist, axis=0)
        keep &= nn21[nn12] == rows
    if options.max_distance is not None:
        keep &= best <= options.max_distance
    return np.column_stack([rows[keep], nn12[keep]]).astype(np.int64)


def match_views(f1: ViewFeatures, f2: ViewFeatures,
                options: MatchingOptions = MatchingOptions()) -> np.ndarray:
    """End-aware putative matches (M, 2) of keypoint indices between two images."""
    out = []
    for group in END_GROUPS:
        i1 = np.flatnonzero(np.isin(f1.ends, group))
        i2 = np.flatnonzero(np.isin(f2.ends, group))
        m = match_descriptors(f1.descriptors[i1], f2.descriptors[i2], options)
        if len(m):
            out.append(np.column_stack([i1[m[:, 0]], i2[m[:, 1]]]))
    return np.vstack(out) if out else np.zeros((0, 2), np.int64)


def two_view_options(seed: int = 0, max_error_px: float = 4.0,
                     min_num_inliers: int = 15) -> pycolmap.TwoViewGeometryOptions:
    """COLMAP two-view verification options with a seeded, single-threaded RANSAC."""
    opts = pycolmap.TwoViewGeometryOptions()
    opts.min_num_inliers = min_num_inliers
    opts.ransac.max_error = max_error_px
    opts.ransac.random_seed = seed
    opts.ransac.num_threads = 1
    return opts


def verify_pair(camera1: pycolmap.Camera, f1: ViewFeatures, camera2: pycolmap.Camera,
                f2: ViewFeatures, matches: np.ndarray,
                options: pycolmap.TwoViewGeometryOptions | None = None
                ) -> pycolmap.TwoViewGeometry:
    """COLMAP's calibrated two-view geometric verification of putative ``matches``."""
    opts = two_view_options() if options is None else options
    if len(matches) < 5:
        return pycolmap.TwoViewGeometry()
    return pycolmap.estimate_calibrated_two_view_geometry(
        camera1, f1.keypoints_px.astype(np.float64), camera2,
        f2.keypoints_px.astype(np.float64), np.asarray(matches, np.uint32), opts)


def colmap_match_exhaustive(database_path: str, seed: int = 0, num_threads: int = 1,
                            ratio: float = 0.8) -> None:
    """The paper's approach: COLMAP's own exhaustive SIFT matching + verification (CPU).

    Both ends of an RLFF carry identical descriptors, so COLMAP may match front to back.
    """
    mopts = pycolmap.FeatureMatchingOptions()
    mopts.num_threads = num_threads
    mopts.use_gpu = False
    if hasattr(mopts, "sift") and mopts.sift is not None:
        mopts.sift.max_ratio = ratio
    pycolmap.match_exhaustive(database_path, matching_options=mopts,
                              verification_options=two_view_options(seed),
                              device=pycolmap.Device.cpu)
