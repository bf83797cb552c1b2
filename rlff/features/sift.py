"""SIFT detection and RootSIFT descriptors, shared by the fast and the paper RLFF paths."""

from __future__ import annotations

import cv2
import numpy as np

from rlff.features.estimate import RLFFOptions


def rootsift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise, square root; unit L2 norm."""
    d = np.asarray(desc, dtype=np.float32)
    d = d / np.maximum(np.abs(d).sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(d).astype(np.float32)


def sift_detect(img_u8: np.ndarray, opts: RLFFOptions, border_px: float = 0.0,
                limit: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints (N, 2) as (k, l) px and RootSIFT descriptors (N, 128) of one view.

    Keypoints at the same location (SIFT's multiple orientations) are merged, keeping the
    strongest; with ``limit`` at most ``opts.max_features`` by response; those within
    ``border_px`` of the image edge are dropped.
    """
    n_keep = 2 * opts.max_features if limit else 0  # OpenCV keeps the best before describing
    sift = cv2.SIFT_create(nfeatures=n_keep, contrastThreshold=opts.sift_contrast_threshold)
    kps, desc = sift.detectAndCompute(img_u8, None)
    if not kps or desc is None:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    kl = np.array([kp.pt for kp in kps], dtype=np.float64)
    resp = np.array([kp.response for kp in kps])
    h, w = img_u8.shape
    inside = ((kl[:, 0] >= border_px) & (kl[:, 0] <= w - 1 - border_px)
              & (kl[:, 1] >= border_px) & (kl[:, 1] <= h - 1 - border_px))
    order = np.argsort(-resp)
    order = order[inside[order]]
    _, first = np.unique(np.round(kl[order] * 4.0), axis=0, return_index=True)
    keep = order[np.sort(first)]
    if limit:
        keep = keep[: opts.max_features]
    return kl[keep], rootsift(desc[keep])
