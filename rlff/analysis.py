"""One capture's analysis, the same wherever it runs: LFR bytes -> decoded light field -> RLFF
-> SfM features of each requested method, plus picture statistics.

The on-line quality check (in its worker processes) and the offline ``check`` both call
:func:`analyse_lfr`, so a session is judged on-line exactly as it is re-analysed later.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from rlff.calib import check_h
from rlff.calib.apply import apply_calibration
from rlff.calib.result import CalibrationResult
from rlff.features import RLFFSet, extract_rlff
from rlff.lytro.calibration import CalibrationStore
from rlff.lytro.container import read_lfr
from rlff.lytro.decode import decode_raw, output_shape, unpack_capture
from rlff.sfm.features import FrameFeatures, frame_features


@dataclass(frozen=True)
class AnalysisSettings:
    """What to compute: SfM feature ``methods`` (see :data:`rlff.sfm.METHODS`), the RLFF
    ``rlff_mode`` (fast / paper) and how refracted RLFFs enter SfM (``refracted``)."""

    methods: tuple[str, ...]
    rlff_mode: str = "fast"
    refracted: str = "ends"


@dataclass
class FrameAnalysis:
    """Result of :func:`analyse_lfr`.

    ``n_rlff`` RLFFs found, ``n_refracted`` of them refracted; ``saturated_fraction`` share of
    raw sensor pixels at the white level; ``sharpness`` variance of the Laplacian of the grey
    central view ([0, 1] intensities; higher is sharper); ``decode_s`` / ``extract_s`` wall
    times; ``error`` a message when decoding or extraction failed; ``features`` the SfM
    features per method (none when decoding failed; the RLFF methods' have no features when
    extraction failed); ``rlff`` the RLFF set (empty when extraction failed);
    ``h_check`` the verdict of H checked against these RLFFs (:func:`rlff.calib.check_h`:
    "ok", "inconsistent", "corrected" = a correction exists, "inconclusive"; "" when not
    run) and ``h_check_message`` its figures when H does not fit.
    """

    n_rlff: int = 0
    n_refracted: int = 0
    saturated_fraction: float = 0.0
    sharpness: float = 0.0
    decode_s: float = 0.0
    extract_s: float = 0.0
    error: str = ""
    features: dict[str, FrameFeatures] = field(default_factory=dict, repr=False)
    rlff: RLFFSet = field(default_factory=RLFFSet.empty, repr=False)
    h_check: str = ""
    h_check_message: str = ""

    @property
    def refracted_fraction(self) -> float:
        """Share of RLFFs classified refracted; nan when there are none."""
        return self.n_refracted / self.n_rlff if self.n_rlff else float("nan")


def saturated_fraction(raw: np.ndarray, white_level: float) -> float:
    """Share of raw sensor pixels at (or within 1 DN of) the white level, in [0, 1]."""
    return float(np.count_nonzero(raw >= white_level - 1)) / raw.size


def sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of a grey image with values in [0, 1] (blur measure)."""
    g = np.asarray(image, np.float32)
    return float(cv2.Laplacian(g, cv2.CV_32F, ksize=3).var())


def analyse_lfr(lfr: bytes, store: CalibrationStore, settings: AnalysisSettings, *,
                verify: bool = True,
                buffer: Callable[[tuple[int, ...]], np.ndarray] | None = None,
                calibration: CalibrationResult | None = None) -> FrameAnalysis:
    """Decode, measure and extract features of one capture. Blocks ~0.1-3 s (full size).

    ``verify`` checks the container's SHA-1s first (skip it only for bytes already verified);
    ``buffer(shape)`` may return a float32 array of the decoded shape to decode into (a
    caller that analyses many captures reuses one).
    ``calibration`` (a ``calibration.json`` from ``rlff-capture calibrate``): after decoding,
    the light field gets its H with the lens distortion removed
    (:func:`rlff.calib.apply.apply_calibration`; +~0.1 s per view row); None keeps the
    metadata H.
    Decoding and extraction problems (a damaged file, no matching white image, a degenerate
    fit) are reported in ``error``, never raised, so one bad capture does not end a run.
    """
    result = FrameAnalysis()
    t0 = time.perf_counter()
    try:
        raw, info = unpack_capture(read_lfr(lfr, verify=verify))
        result.saturated_fraction = saturated_fraction(raw, info.white_level)
        cal = store.for_frame(info)
        lf = decode_raw(raw, info, cal, out=buffer(output_shape(cal)) if buffer else None)
        if calibration is not None:
            # in place when decoded into the caller's buffer: it still holds the light field
            lf = apply_calibration(lf, calibration, out=lf.data if buffer else None)
    except (ValueError, KeyError) as e:  # LfrFormatError, DecodeError, calibration errors
        result.error = f"cannot decode: {type(e).__name__}: {e}"
        result.decode_s = time.perf_counter() - t0
        return result
    t1 = time.perf_counter()
    result.decode_s = t1 - t0
    result.sharpness = sharpness(lf.gray().central_view())
    try:
        result.rlff = extract_rlff(lf, settings.rlff_mode)  # SIFT methods: the refracted share
    except ValueError as e:  # RLFFError, numpy LinAlgError: this capture gets no RLFF
        result.error = f"feature extraction failed: {type(e).__name__}: {e}"
    try:
        result.features = {m: frame_features(lf, m, result.rlff, refracted=settings.refracted)
                           for m in settings.methods}
    except ValueError as e:
        result.error = result.error or f"feature extraction failed: {type(e).__name__}: {e}"
        result.features = {}
    result.n_rlff = len(result.rlff)
    result.n_refracted = int(np.count_nonzero(result.rlff.refracted))
    if result.n_rlff:  # H against this capture's own features (no second extraction)
        check = check_h(lf, result.rlff)
        result.h_check, result.h_check_message = check.verdict, check.message()
    result.extract_s = time.perf_counter() - t1
    return result
