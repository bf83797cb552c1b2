"""Structure from motion fed by RLFF or SIFT features (pycolmap 4): the public entry points.

Typical batch use::

    frames = [frame_features(lf, "rlff-mono", extract_rlff(lf, mode)) for lf in lfs]
    result = reconstruct(frames, SfmOptions(seed=0, num_threads=1))
    result.converged, result.trajectory()

On-line use: :class:`IncrementalSfM` (``add_view(features, arm_pose) -> ViewStatus``).
Metrics of a result: :mod:`rlff.metrics`.
"""

from __future__ import annotations

from rlff.sfm.database import FrameRecord, SfmDatabase, SfmDatabaseError
from rlff.sfm.features import (
    END_BACK,
    END_FRONT,
    END_NONE,
    END_SINGLE,
    METHODS,
    FrameFeatures,
    PinholeView,
    SfmFeatureError,
    ViewFeatures,
    central_camera,
    characteristic_points,
    frame_features,
    rlff_view_features,
    rootsift_to_colmap,
    sift_view_features,
    stereo_cameras,
    view_camera,
)
from rlff.sfm.incremental import IncrementalSfM, ViewStatus
from rlff.sfm.mapping import (
    PairStats,
    SfmError,
    SfmOptions,
    SfmResult,
    frame_pose,
    match_all,
    pipeline_options,
    reconstruct,
    run_mapper,
)
from rlff.sfm.matching import MatchingOptions, match_descriptors, match_views, verify_pair

__all__ = [
    "END_BACK", "END_FRONT", "END_NONE", "END_SINGLE", "METHODS", "FrameFeatures",
    "FrameRecord", "IncrementalSfM", "MatchingOptions", "PairStats", "PinholeView",
    "SfmDatabase", "SfmDatabaseError", "SfmError", "SfmFeatureError", "SfmOptions",
    "SfmResult", "ViewFeatures", "ViewStatus", "central_camera", "characteristic_points",
    "frame_features", "frame_pose", "match_all", "match_descriptors", "match_views",
    "pipeline_options", "reconstruct", "rlff_view_features", "rootsift_to_colmap",
    "run_mapper", "sift_view_features", "stereo_cameras", "verify_pair", "view_camera",
]
