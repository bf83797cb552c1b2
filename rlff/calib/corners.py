"""Board corners of a decoded light field: ChArUco detection in every sub-aperture view.

Views near the edge of the lenslet images are sampled where the lenslet's disc falls off:
their samples mix (through demosaicing and interpolation) with the dark gap between lenslets,
and their corners are pulled towards the centre views. On the simulated calibration session
that bias alone took the fitted view baseline 9 % below truth (views kept down to half the
white-image response) against 1 % when only views with 90 % of the central view's response
are kept. The test is relative to the central view at the same pixel, so the main lens'
vignetting towards the image corners (which lowers every view there alike) does not remove
the image corners, which the distortion needs.
"""

from __future__ import annotations

import numpy as np

from rlff.calib.board import CharucoBoardSpec, detect_charuco
from rlff.lightfield import LightField


def lightfield_corners(lf: LightField, spec: CharucoBoardSpec, min_weight: float = 0.5,
                       min_corners: int = 6, min_view_weight: float = 0.9
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``(ijkl (N, 4), point ids (N,))`` of the board corners found in every view of ``lf``
    (sub-pixel; views scaled to the central view's 99.5th percentile). With ``lf.weight``,
    corners on samples whose weight is below ``min_weight`` or below ``min_view_weight``
    times the central view's weight at the same pixel (lenslet-edge views) are dropped, and
    views whose every sample is so are not searched. Blocks ~1-3 ms per view."""
    gray = lf.gray()
    ref = float(np.percentile(gray.central_view(), 99.5)) or 1.0
    jc, ic = lf.center
    w_centre = None if lf.weight is None else np.maximum(lf.weight[jc, ic], 1e-6)
    ijkl, ids = [], []
    for j in range(lf.n_view_rows):
        for i in range(lf.n_view_cols):
            if w_centre is not None and not np.any(lf.weight[j, i] >= min_view_weight
                                                   * w_centre):
                continue
            pid, kl = detect_charuco(np.clip(gray.view(j, i) / ref, 0.0, 1.0), spec,
                                     min_corners)
            if not len(pid):
                continue
            if lf.weight is not None:
                kk = np.clip(np.rint(kl[:, 0]).astype(int), 0, lf.n_pixel_cols - 1)
                ll = np.clip(np.rint(kl[:, 1]).astype(int), 0, lf.n_pixel_rows - 1)
                w = lf.weight[j, i, ll, kk]
                keep = (w >= min_weight) & (w >= min_view_weight * w_centre[ll, kk])
                pid, kl = pid[keep], kl[keep]
            ijkl.append(np.c_[np.full(len(pid), i), np.full(len(pid), j), kl])
            ids.append(pid)
    if not ids:
        return np.zeros((0, 4)), np.zeros(0, int)
    return np.concatenate(ijkl).astype(float), np.concatenate(ids).astype(int)
