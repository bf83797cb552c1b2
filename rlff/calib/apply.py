"""Use a calibration: a decoded light field with the calibrated H and its distortion removed."""

from __future__ import annotations

import cv2
import numpy as np

from rlff.calib.result import CalibrationResult
from rlff.lightfield import LightField


def undistort_directions(d: np.ndarray, k: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Directions (N, 2) ``x`` with ``x (1 + k1 |x|^2 + k2 |x|^4) = d`` (fixed point)."""
    x = np.array(d, dtype=np.float64, copy=True)
    for _ in range(iterations):
        rr = np.sum(x * x, axis=1, keepdims=True)
        x = d / (1.0 + k[0] * rr + k[1] * rr * rr)
    return x


def apply_calibration(lf: LightField, cal: CalibrationResult, out: np.ndarray | None = None
                      ) -> LightField:
    """``lf`` resampled so that sample ``n`` is the ray ``cal.H @ n`` (distortion removed:
    each view is remapped with bilinear interpolation) and carrying ``cal.H``. Blocks ~0.1 s
    per 15x15x433x620 view row. ``out`` (shape and dtype of ``lf.data``; may be ``lf.data``
    itself: each view is resampled from itself only) receives the data instead of a new
    array. Raises ValueError when ``cal.D_m`` differs from ``lf.D`` or ``out`` does not fit."""
    if abs(cal.D_m - lf.D) > 1e-12 * max(1.0, lf.D):
        raise ValueError(f"calibration D_m {cal.D_m} differs from the light field's D {lf.D}")
    H, k, D = np.asarray(cal.H, float), np.asarray(cal.distortion, float), lf.D
    L, K = lf.n_pixel_rows, lf.n_pixel_cols
    kk, ll = np.meshgrid(np.arange(K, dtype=np.float64), np.arange(L, dtype=np.float64))
    if out is not None and (out.shape != lf.data.shape or out.dtype != lf.data.dtype):
        raise ValueError(f"out has shape {out.shape} {out.dtype}, the light field "
                         f"{lf.data.shape} {lf.data.dtype}")
    data = np.empty_like(lf.data) if out is None else out
    weight = None if lf.weight is None else np.empty_like(lf.weight)
    for j in range(lf.n_view_rows):
        for i in range(lf.n_view_cols):
            # the ideal (undistorted) direction of each output pixel ...
            d = np.c_[(H[2, 0] * i + H[2, 1] * j + H[2, 2] * kk.ravel() + H[2, 3] * ll.ravel()
                       + H[2, 4]),
                      (H[3, 0] * i + H[3, 1] * j + H[3, 2] * kk.ravel() + H[3, 3] * ll.ravel()
                       + H[3, 4])] / D
            # ... is recorded where the camera's distorted direction equals it
            x = undistort_directions(d, k) * D
            a = H[2:4, 2:4]
            rhs = x - (H[2:4, 0] * i + H[2:4, 1] * j + H[2:4, 4])
            src = np.linalg.solve(a, rhs.T).T
            mx = src[:, 0].reshape(L, K).astype(np.float32)
            my = src[:, 1].reshape(L, K).astype(np.float32)
            data[j, i] = cv2.remap(lf.data[j, i], mx, my, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE).reshape(data[j, i].shape)
            if weight is not None:
                weight[j, i] = cv2.remap(lf.weight[j, i], mx, my, cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    meta = dict(lf.metadata, calibration=cal.session or "calibration.json")
    return LightField(data, H, D, weight=weight, metadata=meta)
