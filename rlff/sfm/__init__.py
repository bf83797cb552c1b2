"""Structure from motion fed by RLFF or SIFT features (pycolmap 4): the public entry points.

Typical batch use::

    frames = [frame_features(lf, "rlff-mono", extract_rlff(lf, mode)) for lf in lfs]
    result = reconstruct(frames, SfmOptions(seed=0, num_threads=1))
    result.converged, result.trajectory()

On-line use: :class:`IncrementalSfM` (``add_view(features, arm_pose) -> ViewStatus``).
The pipeline, one module per step: :mod:`~rlff.sfm.features` (keypoints and cameras of a light
field per method), :mod:`~rlff.sfm.matching` (descriptor matching and geometric verification),
:mod:`~rlff.sfm.database` (the COLMAP database), :mod:`~rlff.sfm.mapping` (batch mapping) and
:mod:`~rlff.sfm.incremental` (the growing on-line model). Metrics of a result:
:mod:`rlff.metrics`.
"""

from rlff.sfm.features import (
    METHODS,
    FrameFeatures,
    SfmFeatureError,
    ViewFeatures,
    frame_features,
)
from rlff.sfm.incremental import IncrementalSfM, OnlineOptions, ViewStatus
from rlff.sfm.mapping import SfmError, SfmOptions, SfmResult, reconstruct

__all__ = [
    "METHODS", "FrameFeatures", "IncrementalSfM", "OnlineOptions", "SfmError",
    "SfmFeatureError", "SfmOptions", "SfmResult", "ViewFeatures", "ViewStatus",
    "frame_features", "reconstruct",
]
