"""Lenslet (plenoptic 1.0) forward model of a Lytro Illum: rays -> raw Bayer sensor image.

Every sensor pixel sees one ray: its nearest lenslet centre ``c`` and its offset ``o`` from it
give ``(s, t, u, v)`` through :class:`rlff.lytro.calibration.PlenopticOptics` (the same linear ray
model the decoder uses, so a decoder that finds the grid recovers these rays exactly). With
``aperture_samples: n > 1`` the pixel instead averages ``n x n`` rays over what a real one
integrates: the lenslet's aperture (its cell, spanned by the lattice vectors: the spatial
sample ``u, v``) and the pixel's own area (the main-lens sub-aperture ``s, t``), so views are
box-filtered over one lenslet as a real camera's are, not point-sampled (aliased). The
pixel value is ``black + exposure (white - black) V(pixel) response[colour] L(ray)`` plus shot
and read noise, where ``V`` is the vignetting (a soft disc per lenslet times a radial falloff)
and ``L`` the radiance returned by the caller's ``ray_sampler``. GRBG mosaic, 10-bit packing.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pydantic import Field

from drivers.settings import StrictModel
from rlff.lytro.calibration import LensletGrid, PlenopticOptics
from rlff.lytro.container_write import write_lfr
from rlff.lytro.decode import SamplingGeometry, default_n_views
from rlff.lytro.metadata import parse_frame_metadata
from rlff.lytro.packing import pack_10bit_le
from sim.world.caldata import caldata_tar

RaySampler = Callable[[np.ndarray], np.ndarray]
ILLUM_SIZE_PX = (7728, 5368)
_CFA = np.array([[1, 0], [2, 1]])  # GRBG: channel index (R=0, G=1, B=2) at (row % 2, col % 2)


class LensletSettings(StrictModel):
    """Simulated Illum sensor + microlens array (defaults: ~1/6 of the Illum's linear size)."""

    width_px: int = Field(1288, ge=64, le=16_384, description="sensor columns (Illum 7728)")
    height_px: int = Field(896, ge=64, le=16_384, description="sensor rows (Illum 5368)")
    pixel_pitch_m: float = Field(1.4e-6, ge=1e-7, le=1e-4)
    lens_pitch_m: float = Field(2.0e-5, ge=1e-6, le=1e-3,
                                description="lenslet pitch (Illum 20 um)")
    rotation_rad: float = Field(-5.5e-4, ge=-0.05, le=0.05, description="grid rotation")
    offset_px: tuple[float, float] = Field(
        (-7.98, -0.73), description="a lenslet centre relative to the sensor centre (x, y) px")
    hexagonal: bool = True
    scale_y: float = Field(1.0, gt=0.9, lt=1.1, description="row spacing scale (mla.scaleFactor)")
    mla_distance_m: float = Field(4.06e-5, gt=0, description="MLA to sensor (sensorOffset.z)")
    focal_length_m: float = Field(2.5e-3, gt=0, description="main lens; MLA sits at its focus")
    D_m: float = Field(1.0, gt=0, description="two-plane separation of the ray model")
    spot_fill: float = Field(0.96, gt=0.3, le=1.2, description="spot radius / (pitch / 2)")
    vignetting: float = Field(0.3, ge=0, lt=1, description="relative falloff at the corner")
    black_level: int = Field(64, ge=0)
    white_level: int = Field(1023, le=1023)
    exposure: float = Field(0.85, gt=0, le=1, description="white-image level at spot centre")
    response_rgb: tuple[float, float, float] = (0.776, 1.0, 0.734)
    read_noise_dn: float = Field(0.5, ge=0)
    electrons_per_dn: float = Field(20.0, gt=0, description="shot noise: var = signal / this")
    aperture_samples: int = Field(
        1, ge=1, le=8, description="rays per pixel along each axis, averaged over the lenslet "
        "aperture and the pixel area (1: one ray, point sampling; 3: 9 rays)")
    seed: int = 0
    zoom_step: int = 0
    focus_step: int = 0
    calibration_steps: list[tuple[int, int]] = Field(
        default_factory=lambda: [(0, 0), (0, 500), (600, 0), (600, 500)],
        description="(zoom_step, focus_step) of the white images in the caldata archive")

    @staticmethod
    def full_illum(**overrides: Any) -> LensletSettings:
        """Full-size Illum sensor (7728 x 5368) with a matching field of view."""
        base = {"width_px": ILLUM_SIZE_PX[0], "height_px": ILLUM_SIZE_PX[1],
                "focal_length_m": 1.5e-2}
        return LensletSettings(**{**base, **overrides})


class LensletCamera:
    """Forward model; accepts LensletSettings, or any settings object (e.g. the world's
    SceneSettings) from which only ``.lenslet`` (if present) and ``camera.plane_separation_m``
    are used."""

    def __init__(self, settings: LensletSettings | Any | None = None) -> None:
        if not isinstance(settings, LensletSettings):
            inner = getattr(settings, "lenslet", None)
            if isinstance(inner, LensletSettings):
                settings = inner
            else:
                d = getattr(getattr(settings, "camera", None), "plane_separation_m", 1.0)
                settings = LensletSettings(D_m=float(d))
        self.settings: LensletSettings = settings
        s = settings
        self.D = s.D_m
        p = s.lens_pitch_m / s.pixel_pitch_m
        th = s.rotation_rad
        row = p * (math.sqrt(3) / 2 if s.hexagonal else 1.0) * s.scale_y
        self._e1 = p * np.array([math.cos(th), math.sin(th)])
        self._e2 = row * np.array([-math.sin(th), math.cos(th)])
        self._c0 = np.array([(s.width_px - 1) / 2, (s.height_px - 1) / 2]) + np.asarray(s.offset_px)
        self.optics = PlenopticOptics(s.pixel_pitch_m, s.mla_distance_m, s.focal_length_m,
                                      ((s.width_px - 1) / 2, (s.height_px - 1) / 2), s.D_m)

    # ---- geometry ----------------------------------------------------------------------
    def true_grid(self) -> LensletGrid:
        """The exact lenslet-centre model (full lenslets indexed like the decoder's)."""
        s = self.settings
        return LensletGrid.from_lattice(self._c0, self._e1, self._e2, s.hexagonal,
                                        s.width_px, s.height_px)

    def lightfield_H(self, n_views: int | None = None) -> np.ndarray:
        """H of a light field decoded with the true grid (what an ideal decoder returns)."""
        g = self.true_grid()
        return SamplingGeometry(g, n_views or default_n_views(g)).H(self.optics)

    def lf_shape(self, n_views: int | None = None) -> tuple[int, int, int, int]:
        g = self.true_grid()
        return SamplingGeometry(g, n_views or default_n_views(g)).shape

    def nearest_lenslet(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(centre (N, 2), offset (N, 2)) px of the nearest lenslet centre to each pixel."""
        basis = np.column_stack([self._e1, self._e2])
        ab = (xy - self._c0) @ np.linalg.inv(basis).T
        best_c = np.zeros_like(xy)
        best_d = np.full(len(xy), np.inf)
        for db in (0.0, 1.0):
            b = np.floor(ab[:, 1]) + db
            sh = 0.5 * (b % 2) if self.settings.hexagonal else 0.0
            for da in (0.0, 1.0):
                a = np.floor(ab[:, 0] - sh) + da
                c = self._c0 + np.outer(a + sh, self._e1) + np.outer(b, self._e2)
                d = np.hypot(*(xy - c).T)
                better = d < best_d
                best_d[better], best_c[better] = d[better], c[better]
        return best_c, xy - best_c

    def vignetting(self, xy: np.ndarray, offset: np.ndarray, zoom_step: int = 0) -> np.ndarray:
        """Relative white-image response V in [0, 1] of pixels at ``xy`` with lenslet offset."""
        s = self.settings
        radius = s.spot_fill * 0.5 * s.lens_pitch_m / s.pixel_pitch_m
        d = np.hypot(*offset.T)
        disc = np.clip(radius + 0.5 - d, 0.0, 1.0)  # ~1 px soft edge (pixel area coverage)
        centre = np.array([(s.width_px - 1) / 2, (s.height_px - 1) / 2])
        r2 = np.sum((xy - centre) ** 2, axis=1) / float(np.sum(centre ** 2))
        fall = 1.0 - s.vignetting * (1.0 + zoom_step / 4000.0) * r2
        return disc * np.clip(fall, 0.05, 1.0)

    # ---- images ------------------------------------------------------------------------
    def _render(self, ray_sampler: RaySampler | None, rng: np.random.Generator | None,
                zoom_step: int = 0, rows_per_chunk: int = 256) -> np.ndarray:
        s = self.settings
        out = np.empty((s.height_px, s.width_px), dtype=np.uint16)
        span = (s.white_level - s.black_level) * s.exposure
        resp = np.asarray(s.response_rgb)
        xs = np.arange(s.width_px, dtype=np.float64)
        for y0 in range(0, s.height_px, rows_per_chunk):
            y1 = min(y0 + rows_per_chunk, s.height_px)
            yy, xx = np.meshgrid(np.arange(y0, y1, dtype=np.float64), xs, indexing="ij")
            xy = np.column_stack([xx.ravel(), yy.ravel()])
            centre, off = self.nearest_lenslet(xy)
            ch = _CFA[yy.ravel().astype(int) % 2, xx.ravel().astype(int) % 2]
            signal = span * self.vignetting(xy, off, zoom_step) * resp[ch]
            if ray_sampler is not None:
                lit = signal > 1e-3
                radiance = np.zeros(len(xy))
                rgb = self._integrated(ray_sampler, centre[lit], off[lit])
                radiance[lit] = rgb[np.arange(len(rgb)), ch[lit]]
                signal = signal * np.clip(radiance, 0.0, None)
            dn = s.black_level + signal
            if rng is not None:
                sigma = np.sqrt(s.read_noise_dn ** 2 + signal / s.electrons_per_dn)
                dn = dn + rng.standard_normal(len(dn)) * sigma
            out[y0:y1] = np.clip(np.rint(dn), 0, s.white_level).reshape(y1 - y0, s.width_px)
        return out

    def _integrated(self, ray_sampler: RaySampler, centre: np.ndarray, off: np.ndarray
                    ) -> np.ndarray:
        """Radiance (N, 3) of pixels with lenslet centre / offset (N, 2): one ray, or the mean
        of ``aperture_samples**2`` stratified rays over the lenslet cell (``u, v``) and the
        pixel area (``s, t``; the two strata paired by a fixed permutation)."""
        n = self.settings.aperture_samples
        if n == 1:
            return np.asarray(ray_sampler(self.optics.rays(centre, off)))
        g = (np.arange(n) + 0.5) / n - 0.5
        cell = [(a, b) for a in g for b in g]
        perm = np.random.default_rng(n).permutation(len(cell))  # decorrelate the two strata
        acc = np.zeros((len(centre), 3))
        for m, (a, b) in enumerate(cell):
            pa, pb = cell[perm[m]]
            dc = a * self._e1 + b * self._e2
            acc += np.asarray(ray_sampler(self.optics.rays(centre + dc, off + (pa, pb))))
        return acc / len(cell)

    def raw_image(self, ray_sampler: RaySampler,
                  rng: np.random.Generator | None = None) -> np.ndarray:
        """Raw GRBG mosaic uint16 (H, W) DN of the scene ``ray_sampler(rays (N, 4)) -> (N, 3)``.

        ``rng`` draws the noise (default: seeded from ``settings.seed``).
        """
        rng = rng if rng is not None else np.random.default_rng(self.settings.seed)
        return self._render(ray_sampler, rng)

    def white_image(self, zoom_step: int = 0, noise: bool = False) -> np.ndarray:
        """White image (uniform radiance 1) uint16 (H, W); noise-free unless ``noise``."""
        rng = np.random.default_rng([self.settings.seed, zoom_step]) if noise else None
        return self._render(None, rng, zoom_step)

    # ---- metadata and files ------------------------------------------------------------
    def metadata(self, serial: str = "SIM0000001", zoom_step: int | None = None,
                 focus_step: int | None = None) -> dict[str, Any]:
        """Illum-style frame metadata (public 1.3.x schema field names)."""
        s = self.settings
        lvl = {"r": s.black_level, "gr": s.black_level, "gb": s.black_level, "b": s.black_level}
        wl = {k: s.white_level for k in lvl}
        mosaic = {"tile": "r,gr:gb,b", "upperLeftPixel": "gr"}
        off = np.asarray(s.offset_px) * s.pixel_pitch_m
        return {
            "camera": {"make": "Lytro, Inc.", "model": "ILLUM", "firmware": "rlff-sim"},
            "image": {"width": s.width_px, "height": s.height_px, "orientation": 1,
                      "pixelPacking": {"bitsPerPixel": 10, "endianness": "little"},
                      "pixelFormat": {"black": lvl, "white": wl, "rightShift": 0},
                      "mosaic": mosaic,
                      "color": {"ccm": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "gamma": 0.4,
                                "whiteBalanceGain": {"r": 1.0, "gr": 1.0, "gb": 1.0,
                                                     "b": 1.0}}},
            "devices": {
                "sensor": {"pixelPitch": s.pixel_pitch_m, "bitsPerPixel": 10, "mosaic": mosaic,
                           "normalizedResponses": [{"cct": 5100, "r": s.response_rgb[0],
                                                    "gr": 1, "gb": 1, "b": s.response_rgb[2]}]},
                "mla": {"tiling": "hexUniformRowMajor" if s.hexagonal else "squareRowMajor",
                        "lensPitch": s.lens_pitch_m, "rotation": s.rotation_rad,
                        "scaleFactor": {"x": 1.0, "y": s.scale_y},
                        "sensorOffset": {"x": float(off[0]), "y": float(off[1]),
                                         "z": s.mla_distance_m}},
                "lens": {"focalLength": s.focal_length_m,
                         "zoomStep": s.zoom_step if zoom_step is None else zoom_step,
                         "focusStep": s.focus_step if focus_step is None else focus_step,
                         "opticalCenterOffset": {"x": 0.0, "y": 0.0}, "fNumber": 2.0},
            },
        }

    @staticmethod
    def private_metadata(serial: str) -> dict[str, Any]:
        return {"camera": {"serialNumber": serial}, "devices": {"sensor": {
            "sensorSerial": "0x" + hashlib.sha1(serial.encode()).hexdigest()[:8]}}}

    def to_lfr(self, raw: np.ndarray, serial: str = "SIM0000001", frame_index: int = 0) -> bytes:
        """A raw LFR file (bytes) of ``raw`` with this camera's metadata."""
        md = self.metadata(serial)
        md["rlffSim"] = {"frameIndex": int(frame_index), "model": "lenslet"}
        return write_lfr(pack_10bit_le(raw), md, self.private_metadata(serial))

    def calibration_archive(self, steps: Sequence[tuple[int, int]] | None = None,
                            serial: str = "SIM0000001") -> bytes:
        """caldata tar (bytes) of white images at (zoom_step, focus_step) ``steps``."""
        return caldata_tar(self, steps or self.settings.calibration_steps, serial)

    def frame_info(self, serial: str = "SIM0000001") -> Any:
        """Parsed FrameInfo of :meth:`metadata` (for callers decoding raw arrays)."""
        return parse_frame_metadata({"metadata": self.metadata(serial),
                                     "privateMetadata": self.private_metadata(serial)})
