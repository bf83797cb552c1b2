"""The part of the on-line quality check that runs in worker processes: decode + extract.

:func:`analyse_capture` turns one capture's LFR bytes, through the one per-capture analysis
:func:`rlff.analysis.analyse_lfr` that ``check`` uses too, into everything the closed loop
needs to judge the picture and to register it (the SfM features of the chosen method), without
touching the COLMAP model (that stays in the main process, see :mod:`acquisition.quality.check`).
It runs in a
``concurrent.futures.ProcessPoolExecutor`` whose workers were started with
:func:`init_worker`, so the calibration archive (white images, several MB) crosses the process
boundary once per worker, not once per capture.

Everything returned is plain data (numpy arrays, dataclasses) so it pickles back cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from rlff.analysis import AnalysisSettings, FrameAnalysis, analyse_lfr
from rlff.calib.result import CalibrationResult
from rlff.features import RLFFSet
from rlff.lytro.calibration import CalibrationStore
from rlff.sfm.features import FrameFeatures

_STORE: CalibrationStore | None = None
_STORE_SHA: str | None = None
_CAMERA_CALIBRATION: CalibrationResult | None = None
_BUFFER: np.ndarray | None = None


class QualityWorkerError(RuntimeError):
    """The worker cannot analyse captures (no calibration archive to decode with)."""


@dataclass(frozen=True)
class AnalysisJob:
    """One capture to analyse. ``lfr`` are the raw LFR bytes as recorded."""

    pose_index: int
    attempt: int
    lfr: bytes
    method: str
    rlff_mode: str
    role: str = "planned"
    refracted: str = "ends"


@dataclass
class CaptureAnalysis:
    """Result of :func:`analyse_capture`.

    ``n_rlff`` RLFFs found, ``n_refracted`` of them refracted (``refracted_fraction`` their
    share, nan when none), ``n_keypoints`` keypoints handed to SfM (first view),
    ``saturated_fraction`` share of raw sensor pixels at the white level, ``sharpness`` variance
    of the Laplacian of the central view (grey, [0, 1] intensities; higher is sharper),
    ``decode_s`` / ``extract_s`` wall times in the worker, ``error`` a message when the capture
    could not be decoded (then ``features`` is None), ``h_check`` / ``h_check_message`` H
    checked against the capture's RLFFs (:attr:`rlff.analysis.FrameAnalysis.h_check`).
    """

    pose_index: int
    attempt: int
    role: str
    n_rlff: int = 0
    n_refracted: int = 0
    n_keypoints: int = 0
    saturated_fraction: float = 0.0
    sharpness: float = 0.0
    decode_s: float = 0.0
    extract_s: float = 0.0
    error: str = ""
    features: FrameFeatures | None = field(default=None, repr=False)
    rlff: RLFFSet | None = field(default=None, repr=False)
    h_check: str = ""
    h_check_message: str = ""

    @property
    def refracted_fraction(self) -> float:
        return self.n_refracted / self.n_rlff if self.n_rlff else float("nan")


#: the figures a capture analysis takes over from :class:`rlff.analysis.FrameAnalysis` as they
#: are (every field both have, except the per-method features and the RLFF set)
FRAME_FIGURES = tuple(sorted({f.name for f in fields(CaptureAnalysis)}
                             & {f.name for f in fields(FrameAnalysis)} - {"features", "rlff"}))


def init_worker(calibration_tar: bytes | None,
                camera_calibration: CalibrationResult | None = None) -> None:
    """Process-pool initializer: remember the camera's calibration archive (caldata tar) and
    the geometric camera calibration to decode with (``camera.calibration``, if any)."""
    global _STORE, _STORE_SHA, _CAMERA_CALIBRATION
    _CAMERA_CALIBRATION = camera_calibration
    if calibration_tar is None:
        _STORE, _STORE_SHA = None, None
        return
    _STORE = CalibrationStore(calibration_tar)
    _STORE_SHA = _STORE.sha256


def _output_buffer(shape: tuple[int, ...]) -> np.ndarray:
    """One light-field buffer per worker, reused by every decode (a full-size Illum LF is
    0.7 GB: allocating and first-touching it each time costs more than the remaps)."""
    global _BUFFER
    if _BUFFER is None or _BUFFER.shape != shape:
        _BUFFER = np.empty(shape, np.float32)
    return _BUFFER


def analyse_capture(job: AnalysisJob, keep_rlff: bool = False) -> CaptureAnalysis:
    """Decode, check and extract features of one capture (runs in a worker; blocks ~0.1-3 s).

    Decoding and extraction problems (bad file, no matching white image, a degenerate fit)
    are reported in ``error``, not raised, so one bad capture does not end the check.
    Raises QualityWorkerError when the worker was started without a calibration archive.
    """
    if _STORE is None:
        raise QualityWorkerError(
            "the quality worker has no calibration archive: the session recorded none "
            "(calibration/caldata.tar) and quality.calibration_archive is not set")
    settings = AnalysisSettings((job.method,), job.rlff_mode, job.refracted)
    # the download's SHA-1s were checked by the driver and the bytes are unchanged since
    r = analyse_lfr(job.lfr, _STORE, settings, verify=False, buffer=_output_buffer,
                    calibration=_CAMERA_CALIBRATION)
    features = r.features.get(job.method)
    return CaptureAnalysis(
        job.pose_index, job.attempt, job.role,
        n_keypoints=features.views[0].n if features is not None else 0, features=features,
        rlff=r.rlff if keep_rlff and not r.error else None,
        **{name: getattr(r, name) for name in FRAME_FIGURES})
