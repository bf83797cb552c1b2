"""Seeded procedural textures for the simulated world's Lambertian surfaces, and bilinear
texture lookup. ``TextureSettings`` is the ``texture:`` entry of planes and objects."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from drivers.settings import StrictModel


class TextureSettings(StrictModel):
    """Procedural texture. ``seed`` None derives one from the scene seed and object index."""

    kind: Literal["blobs", "noise", "checker"] = "blobs"
    seed: int | None = None
    feature_size_m: float = Field(0.012, gt=0, description="typical blob / cell size, m")
    texels_per_m: float = Field(800.0, gt=0, le=20000, description="texture resolution")
    contrast: float = Field(1.0, gt=0, le=1.0, description="1 = full [0.03, 0.97] range")


def make_texture(settings: TextureSettings, size_m: tuple[float, float], seed: int) -> np.ndarray:
    """RGB float32 texture image (rows along e2, cols along e1) covering ``size_m``.

    Deterministic in ``seed``; values in [0.03, 0.97]. Features are at least ~2 texels wide
    so bilinear sampling does not alias badly.
    """
    rng = np.random.default_rng(seed)
    tpm = settings.texels_per_m
    w = max(8, min(4096, round(size_m[0] * tpm)))
    h = max(8, min(4096, round(size_m[1] * tpm)))
    feat_px = max(2.0, settings.feature_size_m * tpm)
    if settings.kind == "checker":
        cell = max(2, round(feat_px))
        ny, nx = -(-h // cell), -(-w // cell)
        colors = rng.uniform(0.0, 1.0, (ny, nx, 3))
        parity = (np.add.outer(np.arange(ny), np.arange(nx)) % 2)[..., None]
        colors = 0.15 + 0.7 * np.where(parity == 1, colors * 0.35, 0.65 + colors * 0.35)
        img = np.repeat(np.repeat(colors, cell, axis=0), cell, axis=1)[:h, :w]
    elif settings.kind == "noise":
        img = np.zeros((h, w, 3))
        for octave, amp in ((1.0, 1.0), (0.5, 0.5), (0.25, 0.25)):
            step = max(2.0, feat_px * octave * 2.0)
            coarse = rng.uniform(-1, 1, (max(2, int(h / step) + 2), max(2, int(w / step) + 2), 3))
            img += amp * cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    else:  # blobs: sparse coloured impulses blurred at three scales
        img = np.zeros((h, w, 3), np.float32)
        for scale in (0.5, 1.0, 2.0):
            sigma = max(1.0, feat_px * scale / 2.0)
            n = max(4, int(w * h / (feat_px * scale * 1.6) ** 2))
            imp = np.zeros((h, w, 3), np.float32)
            imp[rng.integers(0, h, n), rng.integers(0, w, n)] = rng.uniform(-1, 1, (n, 3))
            img += cv2.GaussianBlur(imp, (0, 0), sigma) * np.float32(sigma * 2.5)
    img = img - img.mean()
    spread = float(np.percentile(np.abs(img), 99)) or 1.0
    img = 0.5 + 0.47 * settings.contrast * np.clip(img / spread, -1.0, 1.0)
    return np.ascontiguousarray(img, dtype=np.float32)


def sample_texture(image: np.ndarray, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``image`` at texel coordinates (N,) -> (N, 3) float32 (reflect)."""
    n = x_px.shape[0]
    if n == 0:
        return np.zeros((0, 3), np.float32)
    width = 4096
    rows = -(-n // width)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = x_px, y_px
    out = cv2.remap(image, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REFLECT_101)
    return out.reshape(-1, 3)[:n]
