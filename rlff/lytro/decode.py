"""Decode a raw Lytro LFR (lenslet image) into a calibrated 4-D light field.

Pipeline (all vectorised): unpack (10-bit LE Illum / 12-bit BE F01) -> subtract black and
divide by the white image (devignetting; both on the Bayer mosaic) -> demosaic (OpenCV
bilinear, to RGBA) -> per view row ``j`` one ``cv2.remap`` from the sensor to the hexagonal
lenslet grid (lenslet-major layout, so the sensor is read almost sequentially) and one
``cv2.remap`` along the rows that resamples the hex rows onto a rectangular grid with square
pixels -> ``LF[j, i, l, k, c]`` float32. Both remaps run on 4-channel uint16 images through
float CV_32FC2 maps, OpenCV 5's vectorised path (see ``benchmarks/bench_decode.py``).

Sampling geometry (sensor px, grid of :class:`rlff.lytro.calibration.LensletGrid`): view ``(i, j)``
of ``n x n`` samples the lenslet image at offset ``h ((i - c) u + (j - c) v)`` from its centre,
``h = spacing / n``, ``c = (n - 1) / 2``, ``u`` the unit row direction and ``v`` its normal;
pixel ``(k, l)`` is the virtual lenslet centre ``origin + (a0 + k r) e1 + l e2`` with
``r = |e2| / |e1|`` (square pixels) and ``a0 = 0.5`` on a hex grid. ``H`` follows exactly from
that and the ray model of :class:`rlff.lytro.calibration.PlenopticOptics`; 0-based indices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rlff.lightfield import LightField
from rlff.lytro.calibration import Calibration, CalibrationStore, LensletGrid, PlenopticOptics
from rlff.lytro.container import LfrFile, read_lfr
from rlff.lytro.metadata import FrameInfo, parse_frame_metadata
from rlff.lytro.packing import UnsupportedPacking, packed_size, unpack


class DecodeError(ValueError):
    """A capture cannot be decoded (wrong size for its metadata, no calibration...)."""


class UnsupportedRawFormat(DecodeError):
    """The raw packing or mosaic is not one the decoder implements."""


# OpenCV names a Bayer pattern by the colours at (1, 1), (1, 2); key = colour of pixel (0, 0)
BAYER = {"gr": cv2.COLOR_BayerGB2RGB, "r": cv2.COLOR_BayerBG2RGB,
          "b": cv2.COLOR_BayerRG2RGB, "gb": cv2.COLOR_BayerGR2RGB}
_BAYER_RGBA = {"gr": cv2.COLOR_BayerGB2RGBA, "r": cv2.COLOR_BayerBG2RGBA,
               "b": cv2.COLOR_BayerRG2RGBA, "gb": cv2.COLOR_BayerGR2RGBA}
_SCALE = 16384.0  # devignetted value 1.0 -> this many uint16 counts before demosaicing


def default_n_views(grid: LensletGrid) -> int:
    """Odd number of views per axis covering one lenslet (15 for the Illum's 14.3 px)."""
    n = int(math.ceil(grid.spacing_px - 1e-6))
    return n if n % 2 else n + 1


@dataclass
class SamplingGeometry:
    """Index-to-sensor affine map of a decoded light field (see module docstring)."""

    grid: LensletGrid
    n_views: int

    @property
    def row_ratio(self) -> float:
        return self.grid.row_spacing_px / self.grid.spacing_px if self.grid.hexagonal else 1.0

    @property
    def alpha0(self) -> float:
        return 0.5 if self.grid.hexagonal else 0.0

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(J, I, L, K)."""
        k = int(math.floor((self.grid.n_cols - 1 - self.alpha0) / self.row_ratio + 1e-9)) + 1
        return self.n_views, self.n_views, self.grid.n_rows, k

    def S(self) -> np.ndarray:
        """5x5 map [i, j, k, l, 1] -> [cx, cy, ox, oy, 1] (virtual centre, offset; px)."""
        g = self.grid
        e1, e2, o = np.asarray(g.e1_px), np.asarray(g.e2_px), np.asarray(g.origin_px)
        u = e1 / np.linalg.norm(e1)
        v = np.array([-u[1], u[0]])
        h = g.spacing_px / self.n_views
        c = (self.n_views - 1) / 2.0
        s = np.zeros((5, 5))
        s[0:2, 2] = self.row_ratio * e1
        s[0:2, 3] = e2
        s[0:2, 4] = o + self.alpha0 * e1
        s[2:4, 0] = h * u
        s[2:4, 1] = h * v
        s[2:4, 4] = -c * h * (u + v)
        s[4, 4] = 1.0
        return s

    def H(self, optics: PlenopticOptics) -> np.ndarray:
        """5x5 intrinsics [s, t, u, v, 1] = H [i, j, k, l, 1] (0-based)."""
        m = np.vstack([optics.ray_matrix(), [0, 0, 0, 0, 1]])
        return m @ self.S()

    def hex_maps(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Sensor coordinates (x, y) px float32 of view row ``j``, lenslet-major layout:
        shape (B, I * A), pixel ``(b, i * A + a)`` = lenslet ``(a, b)`` seen from view
        ``(i, j)``. Consecutive outputs stay on the same two sensor rows, so the remap reads
        the sensor almost sequentially (about 2x faster than a view-major layout)."""
        g, n = self.grid, self.n_views
        s = self.S()
        b, a = np.mgrid[0:g.n_rows, 0:g.n_cols].astype(np.float64)
        centre = g.centre(a, b)  # (B, A, 2)
        i = np.arange(n, dtype=np.float64)
        off = np.outer(i, s[2:4, 0]) + j * s[2:4, 1] + s[2:4, 4]  # (I, 2)
        pos = (centre[:, None] + off[None, :, None, :]).astype(np.float32)  # (B, I, A, 2)
        pos = pos.reshape(g.n_rows, n * g.n_cols, 2)
        return pos[..., 0], pos[..., 1]

    def rect_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates into one view row's hex image (B, I * A) of the rectangular samples,
        shape (I * L, K): row ``i * L + l``, column ``k`` (same for every view row ``j``)."""
        _, n_i, n_l, n_k = self.shape
        g = self.grid
        alpha = self.alpha0 + np.arange(n_k) * self.row_ratio
        l_idx = np.arange(n_l)
        x = alpha[None, :] - g.shift(l_idx)[:, None]  # (L, K), in [0, A - 1]
        mx = (np.arange(n_i)[:, None, None] * g.n_cols + x[None]).reshape(n_i * n_l, n_k)
        my = np.broadcast_to(l_idx[None, :, None], (n_i, n_l, n_k)).reshape(n_i * n_l, n_k)
        return mx.astype(np.float32), my.astype(np.float32)


@dataclass
class DecodePlan:
    """Everything precomputed once per (calibration, n_views)."""

    geometry: SamplingGeometry
    hex_maps: list[np.ndarray]  # per view row j: (B, I * A, 2) float32 sensor (x, y) px
    rect_map: np.ndarray  # (I * L, K, 2) float32 (x, y) into one view row's hex image
    gain: np.ndarray  # (H, W) float32: _SCALE / (white - black)
    black: float
    weight: np.ndarray | None = None


def _interleaved(mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """One CV_32FC2 map. OpenCV 5 remaps 4-channel images through float maps with SIMD: about
    4x faster here than 3-channel images through fixed-point CV_16SC2 maps."""
    return np.ascontiguousarray(np.stack([mx, my], axis=-1), dtype=np.float32)


def plan_for(cal: Calibration, n_views: int | None = None) -> DecodePlan:
    """The memoised DecodePlan of a calibration (built on first use; ~0.45 GB of maps and
    ~3 s for a full-size Illum white image)."""
    n = n_views or default_n_views(cal.grid)
    if n in cal.plans:
        return cal.plans[n]  # type: ignore[return-value]
    geom = SamplingGeometry(cal.grid, n)
    hex_maps = [_interleaved(*geom.hex_maps(j)) for j in range(n)]
    rect = _interleaved(*geom.rect_maps())
    black = cal.info.black_level
    span = cal.white.astype(np.float32) - np.float32(black)
    # a 1/35 subsample (strides unrelated to the lenslet pitch) gives the same percentile to
    # ~0.1 % in 1/35 of the time
    top = float(np.percentile(span[::7, ::5], 99.5))
    gain = (_SCALE / np.maximum(span, 0.05 * top)).astype(np.float32)
    del span
    plan = DecodePlan(geom, hex_maps, rect, gain, black)
    flat = np.full_like(gain, _SCALE / max(top, 1.0))
    rgba = devignette(cal.white, flat, cal.info.upper_left_pixel, black, 1.0)
    del flat
    # resampling is linear: resample the channel mean once instead of three channels
    mean = cv2.transform(rgba, np.array([[1 / 3, 1 / 3, 1 / 3, 0]], dtype=np.float32))
    w = _resample_plane(plan, mean.astype(np.float32))
    del rgba
    w *= 1.0 / max(float(np.percentile(w[::2, ::2, ::3, ::3], 99)), 1e-6)
    np.clip(w, 0.0, 1.0, out=w)
    # samples beyond the lenslet's own radius see a neighbouring lenslet: weight them out
    s = geom.S()
    idx = np.arange(n, dtype=float)
    off = (idx[None, :, None] * s[2:4, 0][None, None, :] + idx[:, None, None]
           * s[2:4, 1][None, None, :] + s[2:4, 4])  # (J, I, 2)
    own = np.clip(0.5 * cal.grid.spacing_px + 0.5 - np.linalg.norm(off, axis=-1), 0.0, 1.0)
    w *= own[:, :, None, None].astype(np.float32)
    plan.weight = w
    cal.plans[n] = plan
    return plan


def devignette(raw: np.ndarray, gain: np.ndarray, upper_left: str, black: float,
                scale: float) -> np.ndarray:
    """``(raw - black) * scale * gain`` rounded and saturated to uint16, demosaiced (OpenCV
    bilinear) to RGBA (H, W, 4) uint16 (value 1.0 = _SCALE counts; alpha unused)."""
    if upper_left not in _BAYER_RGBA:
        raise UnsupportedRawFormat(f"unsupported Bayer upper-left pixel {upper_left!r}; "
                                   f"expected one of {sorted(_BAYER_RGBA)}")
    f = cv2.subtract(np.ascontiguousarray(raw), float(black), dtype=cv2.CV_32F)
    mosaic = cv2.multiply(f, gain, scale=float(scale), dtype=cv2.CV_16U)
    del f
    return cv2.cvtColor(mosaic, _BAYER_RGBA[upper_left])


def resample(plan: DecodePlan, raw: np.ndarray, gain: np.ndarray, upper_left: str,
              black: float, scale: float = 1.0, out: np.ndarray | None = None) -> np.ndarray:
    """Devignette, demosaic and resample a raw mosaic into LF (J, I, L, K, 3) float32.

    Per view row ``j``: remap sensor -> lenslet-major hex image, remap hex -> rectangular
    (both uint16 RGBA into reused buffers), drop alpha, then one scaled conversion to float32
    straight into ``out`` (allocated if None; else C-contiguous float32 of the LF shape).
    Raises UnsupportedRawFormat (mosaic) and DecodeError (bad ``out``).
    """
    rgba = devignette(raw, gain, upper_left, black, scale)
    n_j, n_i, n_l, n_k = plan.geometry.shape
    shape = (n_j, n_i, n_l, n_k, 3)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise DecodeError(f"output buffer must be C-contiguous float32 {shape}; got "
                          f"{out.dtype} {out.shape}")
    hexed: np.ndarray | None = None
    rect: np.ndarray | None = None
    rgb: np.ndarray | None = None
    inv = np.float32(1.0 / _SCALE)
    for j in range(n_j):
        hexed = cv2.remap(rgba, plan.hex_maps[j], None, cv2.INTER_LINEAR, dst=hexed,
                          borderMode=cv2.BORDER_REPLICATE)
        rect = cv2.remap(hexed, plan.rect_map, None, cv2.INTER_LINEAR, dst=rect,
                         borderMode=cv2.BORDER_REPLICATE)
        rgb = cv2.cvtColor(rect, cv2.COLOR_RGBA2RGB, dst=rgb)  # 2x faster than a strided cast
        np.multiply(rgb, inv, out=out[j].reshape(n_i * n_l, n_k, 3), dtype=np.float32)
    return out


def _resample_plane(plan: DecodePlan, plane: np.ndarray) -> np.ndarray:
    """Resample one float32 sensor plane (H, W) into (J, I, L, K) float32 (same maps)."""
    n_j, n_i, n_l, n_k = plan.geometry.shape
    out = np.empty((n_j, n_i, n_l, n_k), dtype=np.float32)
    hexed: np.ndarray | None = None
    for j in range(n_j):
        hexed = cv2.remap(plane, plan.hex_maps[j], None, cv2.INTER_LINEAR, dst=hexed,
                          borderMode=cv2.BORDER_REPLICATE)
        cv2.remap(hexed, plan.rect_map, None, cv2.INTER_LINEAR,
                  dst=out[j].reshape(n_i * n_l, n_k), borderMode=cv2.BORDER_REPLICATE)
    return out


def frame_info(lfr: LfrFile) -> FrameInfo:
    """Parsed frame metadata of an LFR (serial, zoom / focus step, packing, levels...).

    Raises rlff.lytro.metadata.MetadataError naming a missing field."""
    return parse_frame_metadata({"metadata": lfr.frame_metadata(),
                                 "privateMetadata": lfr.private_metadata() or {}})


_frame_info = frame_info


def output_shape(calibration: Calibration, n_views: int | None = None) -> tuple[int, ...]:
    """Shape (J, I, L, K, 3) of the light fields ``calibration`` decodes (for ``out=``)."""
    n = n_views or default_n_views(calibration.grid)
    return (*SamplingGeometry(calibration.grid, n).shape, 3)


def decode_raw(raw: np.ndarray, info: FrameInfo, calibration: Calibration | CalibrationStore,
               n_views: int | None = None, out: np.ndarray | None = None) -> LightField:
    """Decode an unpacked raw mosaic (uint16 (H, W)) with its frame metadata.

    ``out`` (optional) is a C-contiguous float32 (J, I, L, K, 3) buffer to decode into, e.g.
    the ``data`` of a previous light field that is no longer needed (saves allocating and
    first-touching ~0.7 GB per full-size decode).
    """
    cal = calibration.for_frame(info) if isinstance(calibration, CalibrationStore) \
        else calibration
    if raw.shape != cal.white.shape:
        raise DecodeError(f"raw image is {raw.shape[1]} x {raw.shape[0]} px but the white image "
                          f"{cal.name!r} is {cal.white.shape[1]} x {cal.white.shape[0]} px")
    plan = plan_for(cal, n_views)
    # normalise capture and white image to their own dynamic ranges (10-bit vs 12-bit)
    scale = ((cal.info.white_level - cal.info.black_level)
             / max(info.white_level - info.black_level, 1e-9))
    data = resample(plan, raw, plan.gain, info.upper_left_pixel, info.black_level, scale,
                     out)
    optics = PlenopticOptics.from_frame_info(info)
    meta = {"white_image": cal.name, "serial": info.serial, "zoom_step": info.zoom_step,
            "focus_step": info.focus_step, "ccm": info.ccm, "gamma": info.gamma}
    return LightField(data, plan.geometry.H(optics), optics.D_m, plan.weight, meta)


def decode_lfr(lfr: bytes | str | Path | LfrFile, calibration: Calibration | CalibrationStore,
               n_views: int | None = None, out: np.ndarray | None = None) -> LightField:
    """Decode a raw LFR capture into ``LF[j, i, l, k, c]`` (float32, devignetted, ~[0, 1]).

    ``out``: see :func:`decode_raw`. ``weight`` is the decoded, normalised white image (low
    at lenslet edges); it is shared by every light field decoded with the same calibration
    (do not modify it in place).
    Raises DecodeError (size mismatch), UnsupportedRawFormat (packing, mosaic) and
    calibration.NoMatchingWhiteImage (no white image for the capture's serial/zoom/focus).
    """
    raw, info = unpack_capture(lfr)
    return decode_raw(raw, info, calibration, n_views, out)


def unpack_capture(lfr: bytes | str | Path | LfrFile) -> tuple[np.ndarray, FrameInfo]:
    """The raw mosaic (uint16 (H, W)) and frame metadata of a capture, checked against each
    other. Raises DecodeError (size mismatch), UnsupportedRawFormat (packing)."""
    f = lfr if isinstance(lfr, LfrFile) else read_lfr(lfr)
    info = _frame_info(f)
    payload = f.raw_image()
    try:
        expected = packed_size(info.width_px, info.height_px, info.bits_per_pixel)
        if len(payload) != expected:
            raise DecodeError(
                f"raw image has {len(payload)} bytes but the metadata says {info.width_px} x "
                f"{info.height_px} px at {info.bits_per_pixel} bit = {expected} bytes")
        raw = unpack(payload, info.width_px, info.height_px, info.bits_per_pixel,
                     info.endianness)
    except UnsupportedPacking as exc:
        raise UnsupportedRawFormat(str(exc)) from None
    return raw, info


def color_correct(lf: LightField, ccm: tuple[float, ...] | None = None,
                  gamma: float | None = None) -> LightField:
    """Preview colours: apply the 3x3 camera-RGB to sRGB matrix and gamma (from metadata)."""
    ccm = ccm if ccm is not None else lf.metadata.get("ccm")
    gamma = gamma if gamma is not None else lf.metadata.get("gamma")
    data = lf.data
    if ccm is not None:
        data = data @ np.asarray(ccm, dtype=np.float32).reshape(3, 3).T
    data = np.clip(data, 0.0, 1.0)
    if gamma:
        data = data ** np.float32(gamma)
    return LightField(data, lf.H, lf.D, lf.weight, lf.metadata)
