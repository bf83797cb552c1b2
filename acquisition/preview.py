"""A small preview image for each capture (shown in Foxglove as ``foxglove.CompressedImage``).

The camera's own thumbnail when the LFR carries a real one; otherwise the raw lenslet image,
demosaiced to colour when its metadata names the Bayer mosaic, averaged over each lenslet
(every lenslet's mean is one pixel of the scene as seen through the main lens), which costs
one unpack, one demosaic and one resize — no calibration, no decoding.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from rlff.lytro.container import LfrFile, LfrFormatError, read_lfr
from rlff.lytro.decode import BAYER

MIN_THUMBNAIL_PX = 64  # smaller ones are placeholders
MAX_PREVIEW_WIDTH_PX = 800
MIN_PREVIEW_WIDTH_PX = 320  # small sensors are upsampled so the preview is readable


def image_format(data: bytes) -> str | None:
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


def _decoded_width(data: bytes) -> int:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return 0 if img is None else int(img.shape[1])


def _get(d: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    return d


def _upper_left(meta: Any) -> str | None:
    mosaic = (_get(meta, "image", "rawDetails", "mosaic") or _get(meta, "image", "mosaic")
              or _get(meta, "devices", "sensor", "mosaic"))
    upper = mosaic.get("upperLeftPixel") if isinstance(mosaic, dict) else None
    return upper if upper in BAYER else None


def raw_preview_jpeg(lfr: LfrFile) -> bytes:
    """JPEG of the raw image averaged per lenslet, in colour when the frame metadata names its
    Bayer mosaic (demosaiced, grey-world balanced), else grey. Raises LfrFormatError /
    ValueError."""
    raw = lfr.raw_pixels().astype(np.float32)
    meta = lfr.frame_metadata()
    black = _get(meta, "image", "pixelFormat", "black", "gr")
    white = _get(meta, "image", "pixelFormat", "white", "gr")
    lo = float(black) if black is not None else float(np.percentile(raw, 1))
    hi = float(white) if white is not None else float(np.percentile(raw, 99.5))
    lens = _get(meta, "devices", "mla", "lensPitch")
    pixel = _get(meta, "devices", "sensor", "pixelPitch")
    pitch_px = float(lens) / float(pixel) if lens and pixel else 8.0
    h, w = raw.shape
    lin = np.clip((raw - lo) / max(hi - lo, 1.0), 0.0, 1.0)
    upper = _upper_left(meta)
    if upper is not None and h % 2 == 0 and w % 2 == 0:
        rgb = cv2.cvtColor((lin * 65535).astype(np.uint16), BAYER[upper]).astype(np.float32)
        lin = rgb / 65535.0
    width = max(16, min(MAX_PREVIEW_WIDTH_PX, round(w / pitch_px)))
    small = cv2.resize(lin, (width, max(16, round(h * width / w))), interpolation=cv2.INTER_AREA)
    if small.ndim == 3:  # grey-world white balance: the scene's mean is taken as neutral
        means = small.reshape(-1, 3).mean(axis=0)
        small = small * (means.mean() / np.maximum(means, 1e-6))
    norm = np.clip(small, 0.0, 1.0) ** (1 / 2.2)
    luma = norm if norm.ndim == 2 else norm.mean(axis=2)
    p_lo, p_hi = np.percentile(luma, [1, 99])  # auto-levels: lenslet vignetting dims it all
    img = (np.clip((norm - p_lo) / max(p_hi - p_lo, 1e-6), 0.0, 1.0) * 255).astype(np.uint8)
    if width < MIN_PREVIEW_WIDTH_PX:
        scale = MIN_PREVIEW_WIDTH_PX / width
        img = cv2.resize(img, (MIN_PREVIEW_WIDTH_PX, round(img.shape[0] * scale)),
                         interpolation=cv2.INTER_LINEAR)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # OpenCV encodes BGR
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError("JPEG encoding of the preview failed")
    return buf.tobytes()


def preview_of(lfr_bytes: bytes) -> tuple[str, bytes] | None:
    """(format, image bytes) for a capture that already passed its integrity check, or None
    when the file carries neither a usable thumbnail nor a raw image it can describe."""
    try:
        lfr = read_lfr(lfr_bytes, verify=False)
        for thumb in lfr.thumbnails():
            fmt = image_format(thumb)
            if fmt and _decoded_width(thumb) >= MIN_THUMBNAIL_PX:
                return fmt, thumb
        return "jpeg", raw_preview_jpeg(lfr)
    except (LfrFormatError, ValueError):
        return None
