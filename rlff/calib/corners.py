"""Board corners of a decoded light field: ChArUco detection in every sub-aperture view."""

from __future__ import annotations

import numpy as np

from rlff.calib.board import CharucoBoardSpec, detect_charuco
from rlff.lightfield import LightField


def lightfield_corners(lf: LightField, spec: CharucoBoardSpec, min_weight: float = 0.5,
                       min_corners: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """``(ijkl (N, 4), point ids (N,))`` of the board corners found in every view of ``lf``
    (sub-pixel; views scaled to the central view's 99.5th percentile). Corners on samples
    whose ``lf.weight`` is below ``min_weight`` (lenslet edges) are dropped. Blocks ~1-3 ms
    per view."""
    gray = lf.gray()
    ref = float(np.percentile(gray.central_view(), 99.5)) or 1.0
    ijkl, ids = [], []
    for j in range(lf.n_view_rows):
        for i in range(lf.n_view_cols):
            pid, kl = detect_charuco(np.clip(gray.view(j, i) / ref, 0.0, 1.0), spec,
                                     min_corners)
            if not len(pid):
                continue
            if lf.weight is not None:
                kk = np.clip(np.rint(kl[:, 0]).astype(int), 0, lf.n_pixel_cols - 1)
                ll = np.clip(np.rint(kl[:, 1]).astype(int), 0, lf.n_pixel_rows - 1)
                keep = lf.weight[j, i, ll, kk] >= min_weight
                pid, kl = pid[keep], kl[keep]
            ijkl.append(np.c_[np.full(len(pid), i), np.full(len(pid), j), kl])
            ids.append(pid)
    if not ids:
        return np.zeros((0, 4)), np.zeros(0, int)
    return np.concatenate(ijkl).astype(float), np.concatenate(ids).astype(int)
