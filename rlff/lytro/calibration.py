"""Lenslet calibration: hexagonal grid model, its estimation from white images, the plenoptic
ray model, and a store of white images selected by camera serial, zoom and focus step.

Coordinates are sensor pixels, 0-based, pixel centres at integers, ``x`` = column, ``y`` = row.
A :class:`LensletGrid` puts lenslet ``(a, b)`` (column ``a``, row ``b``, both 0-based over the
lenslets fully on the sensor) at::

    centre(a, b) = origin + (a + shift(b)) * e1 + b * e2,
    shift(b) = 0.5 * ((b + row_phase) % 2) if hexagonal else 0

``e1`` steps to the next lenslet in a row, ``e2`` to the next row (perpendicular to the rows for
a regular hex grid, length ``|e1| * sqrt(3) / 2``).

The ray model (:class:`PlenopticOptics`) is the one both the simulator and the decoder use: a
sensor pixel at offset ``o`` (px) from the centre ``c`` (px) of its lenslet image sees the ray
through the main-lens point ``s = o * pitch * F / d_mla`` (``F`` main lens to MLA distance,
here the focal length, so the camera is focused at infinity) whose direction is set by the
lenslet position: ``u = D * (c - c0) * pitch / F`` (image inverted, so ``u`` grows with the
column). This is linear, so a decoder's index-to-ray map H is exact.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
import tarfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from rlff.lytro.metadata import FrameInfo, parse_frame_metadata
from rlff.lytro.packing import unpack


class CalibrationError(ValueError):
    """A white image or calibration archive cannot be used (message says why and what to do)."""


class NoMatchingWhiteImage(CalibrationError):
    """No white image matches the capture's camera serial / zoom / focus step."""


@dataclass(frozen=True)
class LensletGrid:
    """Lenslet centre model in sensor pixels (see the module docstring)."""

    origin_px: tuple[float, float]
    e1_px: tuple[float, float]
    e2_px: tuple[float, float]
    hexagonal: bool = True
    row_phase: int = 0
    n_cols: int = 0
    n_rows: int = 0

    @property
    def spacing_px(self) -> float:
        """Distance between neighbouring lenslets in a row (px)."""
        return float(np.hypot(*self.e1_px))

    @property
    def row_spacing_px(self) -> float:
        return float(np.hypot(*self.e2_px))

    @property
    def rotation_rad(self) -> float:
        """Angle of the rows against the sensor x axis (rad, positive towards +y)."""
        return float(math.atan2(self.e1_px[1], self.e1_px[0]))

    def shift(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b)
        return 0.5 * ((b + self.row_phase) % 2) if self.hexagonal else np.zeros(b.shape)

    def centre(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Centres (..., 2) = (x, y) px of lenslets (a, b), fractional ``a`` allowed."""
        a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        alpha = a + self.shift(b.astype(int))
        o, e1, e2 = (np.asarray(v) for v in (self.origin_px, self.e1_px, self.e2_px))
        return o + alpha[..., None] * e1 + b[..., None] * e2

    def centres(self) -> np.ndarray:
        """All full-lenslet centres, shape (n_rows, n_cols, 2)."""
        b, a = np.mgrid[0:self.n_rows, 0:self.n_cols]
        return self.centre(a, b)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, object]) -> LensletGrid:
        return LensletGrid(**{k: tuple(v) if isinstance(v, list) else v  # type: ignore[arg-type]
                              for k, v in d.items()})

    @staticmethod
    def from_lattice(c0: np.ndarray, e1: np.ndarray, e2: np.ndarray, hexagonal: bool,
                     width: int, height: int) -> LensletGrid:
        """Index the lenslets fully inside a ``width x height`` sensor of the lattice
        ``c0 + (a + 0.5 (b % 2)) e1 + b e2`` (``c0`` a lenslet centre, rows alternate)."""
        c0, e1, e2 = (np.asarray(v, dtype=float) for v in (c0, e1, e2))
        r = 0.5 * float(np.hypot(*e1))
        span = int(max(width, height) / min(np.hypot(*e1), np.hypot(*e2))) + 4
        bb, aa = np.mgrid[-span:span + 1, -span:span + 1]
        alpha = aa + (0.5 * (bb % 2) if hexagonal else 0.0)
        pts = c0 + alpha[..., None] * e1 + bb[..., None] * e2
        inside = ((pts[..., 0] >= r) & (pts[..., 0] <= width - 1 - r)
                  & (pts[..., 1] >= r) & (pts[..., 1] <= height - 1 - r))
        counts = inside.sum(axis=1)
        rows = np.flatnonzero(counts >= 0.5 * counts.max())
        if rows.size < 2:
            raise CalibrationError("lenslet grid leaves fewer than 2 full rows on the sensor")
        lo_b = np.array([alpha[b][inside[b]].min() for b in rows])
        hi_b = np.array([alpha[b][inside[b]].max() for b in rows])

        def area(r0: int, r1: int) -> float:  # full-lenslet count of rows r0..r1 (inclusive)
            return (r1 - r0 + 1) * max(hi_b[r0:r1 + 1].min() - lo_b[r0:r1 + 1].max(), 0.0)

        r0, r1 = 0, rows.size - 1
        while r1 - r0 > 1:
            best = max((area(r0 + 1, r1), 0), (area(r0, r1 - 1), 1))
            if best[0] <= area(r0, r1):
                break
            r0, r1 = (r0 + 1, r1) if best[1] == 0 else (r0, r1 - 1)
        b0, b1 = int(rows[r0]), int(rows[r1])
        lo, hi = float(lo_b[r0:r1 + 1].max()), float(hi_b[r0:r1 + 1].min())
        b_first = b0 - span
        if hexagonal:
            alpha0 = math.ceil(2.0 * lo - 1e-9) / 2.0
            row0_shift = 0.5 * (b_first % 2)
            frac = (alpha0 - row0_shift) % 1.0
            phase = 0 if min(frac, 1.0 - frac) < 1e-6 else 1
            n_cols = int(math.floor(hi - alpha0 - 0.5 + 1e-9)) + 1
        else:
            alpha0, phase = float(math.ceil(lo - 1e-9)), 0
            n_cols = int(math.floor(hi - alpha0 + 1e-9)) + 1
        origin = c0 + alpha0 * e1 + b_first * e2
        return LensletGrid((float(origin[0]), float(origin[1])), (float(e1[0]), float(e1[1])),
                           (float(e2[0]), float(e2[1])), hexagonal, phase, n_cols, b1 - b0 + 1)


@dataclass(frozen=True)
class PlenopticOptics:
    """Thin-lens plenoptic 1.0 ray model (see module docstring); lengths in metres."""

    pixel_pitch_m: float
    mla_distance_m: float  # MLA to sensor
    main_lens_distance_m: float  # main lens to MLA (= focal length: focused at infinity)
    optical_centre_px: tuple[float, float]
    D_m: float = 1.0

    @staticmethod
    def from_frame_info(info: FrameInfo, D_m: float = 1.0) -> PlenopticOptics:
        """From metadata: pixelPitch, mla.sensorOffset.z, lens.focalLength, opticalCenterOffset.

        Raises CalibrationError when the focal length or MLA distance is missing.
        """
        if info.focal_length_m is None or info.mla_sensor_offset_m is None:
            raise CalibrationError("frame metadata lacks devices.lens.focalLength or "
                                   "devices.mla.sensorOffset.z needed for the ray model")
        cx = (info.width_px - 1) / 2 + info.optical_center_offset_m[0] / info.pixel_pitch_m
        cy = (info.height_px - 1) / 2 + info.optical_center_offset_m[1] / info.pixel_pitch_m
        return PlenopticOptics(info.pixel_pitch_m, info.mla_sensor_offset_m[2],
                               info.focal_length_m, (cx, cy), D_m)

    def ray_matrix(self) -> np.ndarray:
        """4x5 M with [s, t, u, v] = M @ [cx, cy, ox, oy, 1] (centre and offset in px)."""
        p, F = self.pixel_pitch_m, self.main_lens_distance_m
        m = np.zeros((4, 5))
        m[0, 2] = m[1, 3] = p * F / self.mla_distance_m
        m[2, 0] = m[3, 1] = self.D_m * p / F
        m[2, 4] = -self.D_m * p / F * self.optical_centre_px[0]
        m[3, 4] = -self.D_m * p / F * self.optical_centre_px[1]
        return m

    def rays(self, centre_px: np.ndarray, offset_px: np.ndarray) -> np.ndarray:
        """Rays (N, 4) of sensor positions given as lenslet centre + offset (N, 2) each."""
        c, o = np.asarray(centre_px, float), np.asarray(offset_px, float)
        ext = np.concatenate([c, o, np.ones(c.shape[:-1] + (1,))], axis=-1)
        return ext @ self.ray_matrix().T


# ---- grid estimation ---------------------------------------------------------------------
def _flatten_cfa(white: np.ndarray) -> np.ndarray:
    """Divide each of the 4 CFA phases by its 99th percentile (removes colour response)."""
    img = white.astype(np.float32)
    for dy in (0, 1):
        for dx in (0, 1):
            plane = img[dy::2, dx::2]
            plane /= max(float(np.percentile(plane, 99)), 1e-6)
    return img


def _refine_centroids(img: np.ndarray, pts: np.ndarray, sigma: float, iters: int = 4,
                      chunk: int = 20000) -> np.ndarray:
    """Gaussian-windowed centroids, re-centred ``iters`` times (sub-pixel spot centres)."""
    rad = int(math.ceil(2.0 * sigma))
    dy, dx = np.mgrid[-rad:rad + 1, -rad:rad + 1]
    dx, dy = dx.ravel().astype(np.float32), dy.ravel().astype(np.float32)
    h, w = img.shape
    out = pts.astype(np.float64).copy()
    for start in range(0, len(out), chunk):
        p = out[start:start + chunk]
        for _ in range(iters):
            ix, iy = np.rint(p[:, 0]).astype(int), np.rint(p[:, 1]).astype(int)
            xs = np.clip(ix[:, None] + dx.astype(int), 0, w - 1)
            ys = np.clip(iy[:, None] + dy.astype(int), 0, h - 1)
            vals = img[ys, xs]
            rx, ry = xs - p[:, :1], ys - p[:, 1:]
            wgt = vals * np.exp(-(rx * rx + ry * ry) / (2 * sigma * sigma))
            tot = np.maximum(wgt.sum(axis=1), 1e-12)
            step = np.stack([(wgt * rx).sum(axis=1), (wgt * ry).sum(axis=1)], axis=1)
            p = p + step / tot[:, None]
        out[start:start + chunk] = p
    return out


def _fit_lattice(pts: np.ndarray, c0: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                 hexagonal: bool, radius: float) -> tuple[np.ndarray, ...]:
    """Assign lattice indices to points within ``radius`` px of c0, least-squares fit."""
    sel = pts[np.hypot(*(pts - c0).T) <= radius]
    basis = np.column_stack([e1, e2])
    ab = np.linalg.solve(basis, (sel - c0).T).T
    b = np.rint(ab[:, 1])
    sh = 0.5 * (b % 2) if hexagonal else 0.0
    a = np.rint(ab[:, 0] - sh)
    design = np.column_stack([np.ones_like(a), a + sh, b])
    coef, *_ = np.linalg.lstsq(design, sel, rcond=None)
    resid = np.hypot(*(design @ coef - sel).T)
    keep = resid < 1.0
    coef, *_ = np.linalg.lstsq(design[keep], sel[keep], rcond=None)
    return coef[0], coef[1], coef[2], float(np.sqrt(np.mean(resid[keep] ** 2)))


def _low_pass(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of ``sigma_px`` computed at a reduced resolution (~10x faster than a
    full-size blur for the wide kernels used here); same shape and dtype as ``img``."""
    h, w = img.shape
    f = max(1, min(int(sigma_px / 3.0), h // 8, w // 8))
    small = cv2.resize(img, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_px / f)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _refinement_subset(peaks: np.ndarray, centre: np.ndarray,
                       max_refined: int) -> tuple[int, np.ndarray]:
    """Indices of the spots to refine: the ``max_refined / 2`` nearest the centre (first, in
    order of distance) then an even raster-order stride through the rest; returns
    ``(number of central spots, indices)``. All spots when there are at most ``max_refined``."""
    order = np.argsort(np.hypot(*(peaks - centre).T), kind="stable")
    if len(peaks) <= max_refined:
        return len(peaks), order
    n_dense = max_refined // 2
    rest = np.sort(order[n_dense:])  # raster order: the stride covers the sensor evenly
    step = int(math.ceil(len(rest) / (max_refined - n_dense)))
    return n_dense, np.concatenate([order[:n_dense], rest[::step]])


def estimate_grid(white: np.ndarray, expected_pitch_px: float | None = None,
                  max_refined: int = 30000) -> LensletGrid:
    """Estimate the lenslet grid of a raw white image (uint16 (H, W) Bayer) to sub-pixel.

    ``expected_pitch_px`` (e.g. lensPitch / pixelPitch) only guides the spot detector. At most
    ``max_refined`` spot centroids are refined and fitted (all the central ones plus an even
    sample of the rest; a full Illum image has ~230k): the lattice fit is as good and the
    full-size estimate takes ~2 s instead of ~12 s.
    Raises CalibrationError when too few lenslet spots are found.
    """
    img = _flatten_cfa(np.asarray(white))
    h, w = img.shape
    p0 = expected_pitch_px or 14.29
    smooth = cv2.GaussianBlur(img, (0, 0), p0 / 5.0)
    # divide out the slow vignetting falloff: its gradient across a spot pulls the centroid
    # towards the brighter side (a spacing bias, large on small sensors)
    smooth /= np.maximum(_low_pass(img, 2.0 * p0), 1e-3)
    smooth *= 1.0 / max(float(np.percentile(smooth[::3, ::3], 99)), 1e-6)
    k = max(3, int(p0 * 0.6) | 1)
    peaks = (smooth >= cv2.dilate(smooth, np.ones((k, k), np.uint8))) & (smooth > 0.3)
    ys, xs = np.nonzero(peaks)
    if xs.size < 50:
        raise CalibrationError(f"only {xs.size} lenslet spots found in the white image; is it "
                               "a white image (uniform exposure through the lenslets)?")
    # spots whose centroid window is cut by the sensor edge have biased centroids: drop them
    edge = math.ceil(p0 / 2.0)
    inner = (xs >= edge) & (xs <= w - 1 - edge) & (ys >= edge) & (ys <= h - 1 - edge)
    xs, ys = xs[inner], ys[inner]
    if xs.size < 50:
        raise CalibrationError(f"only {xs.size} lenslet spots found away from the sensor "
                               "edges; the white image is too small to calibrate")
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    peaks = np.column_stack([xs, ys]).astype(float)
    dense, sel = _refinement_subset(peaks, centre, max_refined)
    pts = _refine_centroids(smooth, peaks[sel], p0 / 4.0)
    near = pts[:dense]  # every spot of the central patch: neighbour vectors
    tree = cKDTree(near)
    dist, idx = tree.query(near, k=7)
    vec = near[np.minimum(idx[:, 1:], dense - 1)] - near[:, None, :]
    vec = vec[(dist[:, 1:] > 0.6 * p0) & (dist[:, 1:] < 1.4 * p0)]
    horiz = vec[(vec[:, 0] > 0) & (np.abs(vec[:, 1]) < 0.3 * vec[:, 0])]
    down = vec[vec[:, 1] > 0.5 * p0]
    if len(horiz) < 10 or len(down) < 10:
        raise CalibrationError("white image spots do not form a regular lenslet grid")
    e1 = np.median(horiz, axis=0)
    hexagonal = float(np.median(np.abs(down[:, 0]))) > 0.25 * p0
    if hexagonal:
        right = down[down[:, 0] > 0]
        left = down[down[:, 0] <= 0]
        e2 = 0.5 * (np.median(right, axis=0) + np.median(left, axis=0))
    else:
        e2 = np.median(down, axis=0)
    c0 = pts[int(np.argmin(np.hypot(*(pts - centre).T)))]
    for radius in (15 * p0, 40 * p0, 120 * p0, np.inf):
        c0, e1, e2, rms = _fit_lattice(pts, c0, e1, e2, hexagonal, radius)
    if rms > 0.5:
        raise CalibrationError(f"lenslet grid fit is poor (rms residual {rms:.2f} px)")
    return LensletGrid.from_lattice(c0, e1, e2, hexagonal, w, h)


# ---- one white image and the store -----------------------------------------------------
class Calibration:
    """One white image (raw uint16 Bayer), its metadata and lenslet grid.

    Decoding plans (resampling maps, H, weights) are memoised on the object by
    :func:`rlff.lytro.decode.decode_lfr`, so they are computed once per calibration.
    """

    def __init__(self, white: np.ndarray, info: FrameInfo, grid: LensletGrid | None = None,
                 name: str = "") -> None:
        white = np.asarray(white)
        if white.shape != (info.height_px, info.width_px):
            raise CalibrationError(f"white image {name!r} is {white.shape[::-1]} px but its "
                                   f"metadata says {info.width_px} x {info.height_px}")
        self.white = white
        self.info = info
        self.name = name
        pitch = info.lens_pitch_m / info.pixel_pitch_m if info.lens_pitch_m else None
        self.grid = grid if grid is not None else estimate_grid(white, pitch)
        self.plans: dict[object, object] = {}

    @property
    def optics(self) -> PlenopticOptics:
        return PlenopticOptics.from_frame_info(self.info)

    def __repr__(self) -> str:
        g = self.grid
        return (f"Calibration({self.name!r}, zoom={self.info.zoom_step}, "
                f"focus={self.info.focus_step}, spacing={g.spacing_px:.3f}px, "
                f"rotation={g.rotation_rad * 1e3:.3f}mrad)")


@dataclass(frozen=True)
class WhiteImageEntry:
    """A white image inside a calibration archive: ``MOD_NNNN.RAW`` + its ``.TXT`` metadata."""

    name: str
    info: FrameInfo
    raw_member: str


class CalibrationStore:
    """White images of a caldata archive (tar bytes/path or folder of MOD_NNNN.RAW/.TXT).

    Grids are estimated lazily and cached as JSON in ``cache_dir`` keyed by the archive's
    SHA-256, so a decoding session estimates each white image's grid once.
    """

    def __init__(self, source: bytes | str | Path, cache_dir: str | Path | None = None) -> None:
        self._files = _ArchiveFiles(source)
        self.sha256 = self._files.sha256
        self.cache_path = (Path(cache_dir) / f"lenslet-grids-{self.sha256}.json"
                           if cache_dir is not None else None)
        self._grids: dict[str, dict[str, object]] = {}
        if self.cache_path is not None and self.cache_path.is_file():
            self._grids = json.loads(self.cache_path.read_text(encoding="utf-8"))
        self.entries = self._scan()
        self._calibrations: dict[str, Calibration] = {}

    def _scan(self) -> list[WhiteImageEntry]:
        names = self._files.names()
        manifest: dict[str, dict[str, object]] = {}
        for n in names:
            if "manifest" in n.lower() and n.lower().endswith(".json"):
                doc = json.loads(self._files.read(n))
                for item in doc.get("whiteImages", doc.get("entries", [])):
                    manifest[Path(str(item["file"])).stem] = item
        entries = []
        for n in sorted(names):
            if not re.fullmatch(r"(?i)(.*/)?MOD_\d+\.TXT", n):
                continue
            stem = n[:-4]
            raw = next((m for m in names if m[:-4] == stem and m.upper().endswith(".RAW")), None)
            if raw is None:
                raise CalibrationError(f"calibration archive has {n} but no matching .RAW")
            info = parse_frame_metadata(self._files.read(n).decode("utf-8"))
            extra = manifest.get(Path(stem).name, {})
            info = replace(info, **{k: extra[m] for k, m in (
                ("zoom_step", "zoomStep"), ("focus_step", "focusStep"), ("serial", "serial"))
                if m in extra})
            entries.append(WhiteImageEntry(Path(stem).name, info, raw))
        if not entries:
            raise CalibrationError(f"no MOD_NNNN.TXT/.RAW white images in {self._files.label}")
        return entries

    @property
    def serials(self) -> list[str]:
        return sorted({str(e.info.serial) for e in self.entries})

    def calibration(self, name: str) -> Calibration:
        """The Calibration of entry ``name`` (grid from the cache or estimated and cached)."""
        if name in self._calibrations:
            return self._calibrations[name]
        entry = next((e for e in self.entries if e.name == name), None)
        if entry is None:
            raise NoMatchingWhiteImage(f"no white image {name!r}; have "
                                       f"{[e.name for e in self.entries]}")
        info = entry.info
        white = unpack(self._files.read(entry.raw_member), info.width_px, info.height_px,
                       info.bits_per_pixel, info.endianness)
        grid = LensletGrid.from_dict(self._grids[name]) if name in self._grids else None
        cal = Calibration(white, info, grid, name)
        if name not in self._grids:
            self._grids[name] = cal.grid.to_dict()
            if self.cache_path is not None:
                self.cache_path.parent.mkdir(parents=True, exist_ok=True)
                self.cache_path.write_text(json.dumps(self._grids, indent=1), encoding="utf-8")
        self._calibrations[name] = cal
        return cal

    def select(self, serial: str | None, zoom_step: int | None,
               focus_step: int | None) -> Calibration:
        """White image for a capture: same camera serial, nearest zoom step, then nearest focus
        step. Raises NoMatchingWhiteImage naming what was asked and what is available."""
        cands = [e for e in self.entries if serial is None or e.info.serial is None
                 or str(e.info.serial) == str(serial)]
        if not cands:
            avail = self.available()
            have = "; ".join(f"{n}: serial {s}, zoom {z}, focus {f}"
                             for n, s, z, f in avail[:6]) or "no white images"
            have += f"; ... {len(avail)} in all" if len(avail) > 6 else ""
            raise NoMatchingWhiteImage(
                f"no white image for camera serial {serial!r} (capture at zoom step "
                f"{zoom_step}, focus step {focus_step}); this archive has serials "
                f"{self.serials} ({have}). Load the caldata archive of camera {serial}.")
        if zoom_step is not None:
            best = min(abs((e.info.zoom_step or 0) - zoom_step) for e in cands)
            cands = [e for e in cands if abs((e.info.zoom_step or 0) - zoom_step) == best]
        if focus_step is not None:
            best = min(abs((e.info.focus_step or 0) - focus_step) for e in cands)
            cands = [e for e in cands if abs((e.info.focus_step or 0) - focus_step) == best]
        return self.calibration(cands[0].name)

    def for_frame(self, info: FrameInfo) -> Calibration:
        """The white image matching a capture's frame metadata (serial, zoom, focus)."""
        return self.select(info.serial, info.zoom_step, info.focus_step)

    def available(self) -> list[tuple[str, str | None, int | None, int | None]]:
        """(name, serial, zoom_step, focus_step) of every white image."""
        return [(e.name, e.info.serial, e.info.zoom_step, e.info.focus_step)
                for e in self.entries]


class _ArchiveFiles:
    """Uniform read access to a tar (bytes or path) or a folder."""

    def __init__(self, source: bytes | str | Path) -> None:
        self._dir: Path | None = None
        self._tar: tarfile.TarFile | None = None
        if isinstance(source, bytes | bytearray):
            data = bytes(source)
            self.label = "<calibration tar bytes>"
        elif Path(source).is_dir():
            self._dir = Path(source)
            self.label = str(source)
            h = hashlib.sha256()
            for p in sorted(self._dir.iterdir()):
                h.update(p.name.encode())
                h.update(hashlib.sha256(p.read_bytes()).digest())
            self.sha256 = h.hexdigest()
            return
        else:
            path = Path(source)
            if not path.is_file():
                raise CalibrationError(f"calibration archive {path} does not exist")
            self.label = str(path)
            h = hashlib.sha256()
            with path.open("rb") as f:  # streamed: a real caldata tar is several GB
                for chunk in iter(lambda: f.read(1 << 22), b""):
                    h.update(chunk)
            self.sha256 = h.hexdigest()
            self._open_tar(path=path)
            return
        self.sha256 = hashlib.sha256(data).hexdigest()
        self._open_tar(data=data)

    def _open_tar(self, path: Path | None = None, data: bytes | None = None) -> None:
        try:
            if path is not None:
                self._tar = tarfile.open(path)  # noqa: SIM115 (kept open, members read lazily)
            else:
                self._tar = tarfile.open(fileobj=io.BytesIO(data or b""))  # noqa: SIM115
        except tarfile.TarError as exc:
            raise CalibrationError(f"{self.label} is not a tar archive ({exc})") from None

    def names(self) -> list[str]:
        if self._dir is not None:
            return [p.name for p in self._dir.iterdir() if p.is_file()]
        assert self._tar is not None
        return [m.name for m in self._tar.getmembers() if m.isfile()]

    def read(self, name: str) -> bytes:
        if self._dir is not None:
            return (self._dir / name).read_bytes()
        assert self._tar is not None
        fh = self._tar.extractfile(name)
        if fh is None:
            raise CalibrationError(f"{self.label}: cannot read member {name}")
        return fh.read()
