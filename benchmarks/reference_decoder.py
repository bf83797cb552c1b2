"""A straightforward per-lenslet decoder, written the obvious way, as a speed/accuracy baseline.

Same maths as :mod:`rlff.lytro.decode` (devignette, demosaic, sample every lenslet's n x n patch,
interpolate hex rows onto the rectangular grid) but with Python loops over lenslets and
output pixels instead of vectorised ``cv2.remap`` calls.
"""

from __future__ import annotations

import cv2
import numpy as np

from rlff.lytro.calibration import Calibration
from rlff.lytro.decode import BAYER, SamplingGeometry, default_n_views
from rlff.lytro.metadata import FrameInfo


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x0 = np.clip(np.floor(x).astype(int), 0, img.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, img.shape[0] - 2)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    return ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x0 + 1]
            + (1 - fx) * fy * img[y0 + 1, x0] + fx * fy * img[y0 + 1, x0 + 1])


def reference_decode(raw: np.ndarray, info: FrameInfo, cal: Calibration) -> np.ndarray:
    """LF (J, I, L, K, 3) float32 of a raw mosaic, one lenslet at a time."""
    n = default_n_views(cal.grid)
    geom = SamplingGeometry(cal.grid, n)
    g = cal.grid
    span = cal.white.astype(np.float64) - cal.info.black_level
    span = np.maximum(span, 0.05 * np.percentile(span, 99.5))
    devig = (raw.astype(np.float64) - info.black_level) / span
    scaled = np.clip(devig * 16384, 0, 65535).astype(np.uint16)
    rgb = cv2.cvtColor(scaled, BAYER[info.upper_left_pixel]).astype(np.float32) / 16384
    s = geom.S()
    jj, ii = np.mgrid[0:n, 0:n].astype(float)
    off = (ii[..., None] * s[2:4, 0] + jj[..., None] * s[2:4, 1] + s[2:4, 4])  # (J, I, 2)
    hexlf = np.zeros((g.n_rows, g.n_cols, n, n, 3), dtype=np.float32)
    for b in range(g.n_rows):
        for a in range(g.n_cols):
            c = g.centre(np.array(a), np.array(b))
            hexlf[b, a] = _bilinear(rgb, c[0] + off[..., 0], c[1] + off[..., 1])
    J, I, L, K = geom.shape
    out = np.zeros((J, I, L, K, 3), dtype=np.float32)
    for l in range(L):
        shift = float(g.shift(np.array(l)))
        for k in range(K):
            x = geom.alpha0 + k * geom.row_ratio - shift
            a0 = min(int(np.floor(x)), g.n_cols - 2)
            f = x - a0
            out[:, :, l, k] = (1 - f) * hexlf[l, a0] + f * hexlf[l, a0 + 1]
    return out
