"""The two kinds of ``check`` task: one capture (decode + RLFF + SfM features, through
:func:`rlff.analysis.analyse_lfr`) and one SfM run (a session and a method: SfM + metrics).
Plain functions of plain data, so the same code runs in-process (``--workers 0``) and on Dask
workers.

A capture task decodes into one light-field buffer per worker process (so a worker holds one
full-size light field at a time) and returns only what SfM and the report need
(:class:`CaptureResult`: the RLFFs, the SfM features per method, the views the SfM cameras
look through as 8-bit images); it never raises for a bad capture (the reason is in
``error``). With a cache (:mod:`acquisition.check.cache`) a capture whose LFR, calibration
and feature settings were analysed before is read back instead of decoded, and an SfM run
whose captures, poses, method and options were seen before is read back instead of re-run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import shutil
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acquisition.check.cache import ResultsCache, canonical_json, entry_key
from acquisition.check.dataset_report import MethodOutcome
from acquisition.check.report import method_result
from acquisition.quality.verdict import GeometryLimits
from rlff import session as sf
from rlff.analysis import AnalysisSettings, analyse_lfr
from rlff.calib.result import CalibrationResult
from rlff.features import RLFFSet
from rlff.geometry import Pose
from rlff.lytro.calibration import CalibrationStore
from rlff.sfm import FrameFeatures, SfmOptions, ViewFeatures
from rlff.sfm.export import export_colmap, to_uint8_rgb
from rlff.sfm.features import PinholeView

#: bump when what a task computes changes (invalidates that kind's cached entries)
TASK_VERSION = 1  #: capture tasks
SFM_VERSION = 2  #: SfM tasks (2: seeds, verdicts, pose+orientation alignment)


@dataclass(frozen=True)
class CaptureJob:
    """One capture to analyse: where its LFR and calibration are in the session file, and
    the feature settings (``methods``, ``rlff_mode``, ``refracted``); ``capture_id`` is not
    in the cache key (the same LFR gives the same features whatever its role)."""

    session: str
    path: str
    label: str
    attachment: str
    lfr_offset: int
    lfr_sha256: str
    calibration_offset: int
    calibration_sha256: str
    methods: tuple[str, ...]
    rlff_mode: str = "fast"
    refracted: str = "ends"
    capture_id: tuple[int, int, str] = (-1, 0, "planned")  #: pose index, attempt, role
    camera_calibration_offset: int = -1  #: the recorded camera.calibration; -1: none
    camera_calibration_sha256: str = ""

    def cache_fields(self) -> dict[str, Any]:
        """The capture entry's key. The methods are not in it: an entry holds the features
        of every method computed so far and serves any subset of them."""
        fields = {"kind": "capture", "version": TASK_VERSION, "lfr_sha256": self.lfr_sha256,
                  "calibration_sha256": self.calibration_sha256, "rlff_mode": self.rlff_mode,
                  "refracted": self.refracted}
        if self.camera_calibration_sha256:  # decoded with it: another entry
            fields["camera_calibration_sha256"] = self.camera_calibration_sha256
        return fields

    @property
    def key(self) -> str:
        return entry_key(self.cache_fields())


@dataclass
class CaptureResult:
    """Everything later steps need from one capture (no light field)."""

    session: str
    label: str
    key: str
    capture_id: tuple[int, int, str] = (-1, 0, "planned")  #: pose index, attempt, role
    error: str = ""  #: the capture could not be analysed (left out of SfM)
    warning: str = ""  #: e.g. RLFF extraction failed (the capture has no RLFFs)
    cached: bool = False
    worker_s: float = 0.0
    refracted_fraction: float = math.nan
    rlff: RLFFSet = field(default_factory=RLFFSet.empty)
    features: dict[str, FrameFeatures] = field(default_factory=dict)
    views: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)  #: (j, i) -> RGB


# ---- (de)serialisation for the cache ---------------------------------------------------------
_VIEW_FIELDS = ("keypoints_px", "descriptors", "ends", "source_index")


def _camera_meta(c: PinholeView, arrays: dict[str, np.ndarray], prefix: str) -> list[Any]:
    arrays[f"{prefix}.K"], arrays[f"{prefix}.centre_m"] = c.K, c.centre_m
    return [c.width_px, c.height_px, list(c.view_ji)]


def _camera(meta: list[Any], arrays: dict[str, np.ndarray], prefix: str) -> PinholeView:
    w, h, ji = meta
    return PinholeView(arrays[f"{prefix}.K"], arrays[f"{prefix}.centre_m"], int(w), int(h),
                       (int(ji[0]), int(ji[1])))


def result_to_arrays(r: CaptureResult) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A capture result as named arrays + JSON metadata (the ``.npz`` entry's content)."""
    arrays: dict[str, np.ndarray] = {f"rlff.{f.name}": np.asarray(getattr(r.rlff, f.name))
                                     for f in dataclasses.fields(RLFFSet)}
    methods: dict[str, Any] = {}
    for m, ff in r.features.items():
        for n, v in enumerate(ff.views):
            for name in _VIEW_FIELDS:
                arrays[f"ff.{m}.v{n}.{name}"] = getattr(v, name)
        methods[m] = {"cameras": [_camera_meta(c, arrays, f"ff.{m}.c{n}")
                                  for n, c in enumerate(ff.cameras)],
                      "central": _camera_meta(ff.central, arrays, f"ff.{m}.central"),
                      "n_views": len(ff.views)}
    for (j, i), img in r.views.items():
        arrays[f"view.{j}.{i}"] = img
    meta = {"warning": r.warning, "methods": methods, "worker_s": r.worker_s,
            "refracted_fraction": r.refracted_fraction}
    return arrays, meta


def result_from_arrays(job: CaptureJob, arrays: dict[str, np.ndarray],
                       meta: dict[str, Any]) -> CaptureResult:
    """Inverse of :func:`result_to_arrays` (``cached`` set)."""
    r = CaptureResult(job.session, job.label, job.key, job.capture_id, warning=meta["warning"],
                      cached=True,
                      worker_s=float(meta["worker_s"]),
                      refracted_fraction=float(meta["refracted_fraction"]))
    r.rlff = RLFFSet(**{f.name: arrays[f"rlff.{f.name}"] for f in dataclasses.fields(RLFFSet)})
    for m, d in meta["methods"].items():
        views = tuple(ViewFeatures(*(arrays[f"ff.{m}.v{n}.{name}"] for name in _VIEW_FIELDS))
                      for n in range(d["n_views"]))
        cams = tuple(_camera(c, arrays, f"ff.{m}.c{n}") for n, c in enumerate(d["cameras"]))
        r.features[m] = FrameFeatures(m, views, cams, _camera(d["central"], arrays,
                                                              f"ff.{m}.central"))
    for k, v in arrays.items():
        if k.startswith("view."):
            _, j, i = k.split(".")
            r.views[(int(j), int(i))] = v
    return r


# ---- worker state: calibration archives (two kept) and one light-field buffer ----------------
_STORES: OrderedDict[str, CalibrationStore] = OrderedDict()
_BUFFER: list[np.ndarray] = []


def decode_buffer(shape: tuple[int, ...]) -> np.ndarray:
    """The worker's one float32 light-field buffer, (re)allocated when the shape changes."""
    if not _BUFFER or _BUFFER[0].shape != shape:
        _BUFFER[:] = [np.empty(shape, np.float32)]
    return _BUFFER[0]


def read_attachment(path: str, name: str, offset: int) -> bytes:
    """One attachment of a session file, read at its (planned) offset without reading the
    session's messages. Raises SessionFileError when the index does not match."""
    if offset < 0:
        raise sf.SessionFileError(f"{path}: no attachment named {name!r}")
    index = sf.SessionContents(Path(path), {}, [], [], 0, attachment_offsets={name: offset})
    return index.attachment(name)


def calibration_store(job: CaptureJob) -> CalibrationStore:
    """The session's calibration archive, parsed once per worker (two kept, least recent
    dropped). Raises ValueError when the archive's SHA-256 is not the planned one."""
    sha256 = job.calibration_sha256
    if sha256 in _STORES:
        _STORES.move_to_end(sha256)
        return _STORES[sha256]
    data = read_attachment(job.path, sf.CALIBRATION_ATTACHMENT, job.calibration_offset)
    if hashlib.sha256(data).hexdigest() != sha256:
        raise ValueError(f"{sf.CALIBRATION_ATTACHMENT} changed since the check was planned")
    _STORES[sha256] = CalibrationStore(data)
    while len(_STORES) > 2:
        _STORES.popitem(last=False)
    return _STORES[sha256]


def camera_calibration(job: CaptureJob) -> CalibrationResult | None:
    """The session's recorded camera calibration (None when it recorded none). Raises
    ValueError when it changed since the check was planned or is not a calibration."""
    if not job.camera_calibration_sha256:
        return None
    data = read_attachment(job.path, sf.CAMERA_CALIBRATION_ATTACHMENT,
                           job.camera_calibration_offset)
    if hashlib.sha256(data).hexdigest() != job.camera_calibration_sha256:
        raise ValueError(f"{sf.CAMERA_CALIBRATION_ATTACHMENT} changed since the check was "
                         "planned")
    return CalibrationResult.from_json(data, source=sf.CAMERA_CALIBRATION_ATTACHMENT)


def read_lfr(job: CaptureJob) -> bytes:
    """The capture's LFR bytes, checked against the SHA-256 recorded at capture time."""
    data = read_attachment(job.path, job.attachment, job.lfr_offset)
    if hashlib.sha256(data).hexdigest() != job.lfr_sha256:
        raise ValueError(f"{job.attachment}: LFR SHA-256 differs from the one recorded")
    return data


def analyse(job: CaptureJob, methods: tuple[str, ...]) -> CaptureResult:
    """Decode and extract (blocks ~0.1-3 s); errors are returned in ``error``."""
    out = CaptureResult(job.session, job.label, job.key, job.capture_id)
    try:
        lfr = read_lfr(job)
        store = calibration_store(job)
        camera_cal = camera_calibration(job)
    except (ValueError, KeyError, OSError) as e:  # SessionFileError, damaged archive
        out.error = f"cannot read: {type(e).__name__}: {e}"
        return out
    a = analyse_lfr(lfr, store, AnalysisSettings(methods, job.rlff_mode, job.refracted),
                    verify=True, buffer=decode_buffer, calibration=camera_cal)
    if not a.features:
        out.error = a.error or "no features"
        return out
    out.warning, out.rlff, out.features = a.error, a.rlff, a.features
    out.refracted_fraction = a.refracted_fraction
    lf_data = _BUFFER[0]  # analyse_lfr decoded into it: data[j, i] is view (j, i)
    for ff in a.features.values():
        for cam in ff.cameras:
            if cam.view_ji not in out.views:
                out.views[cam.view_ji] = to_uint8_rgb(lf_data[cam.view_ji])
    return out


def capture_task(job: CaptureJob, cache_root: str | None = None,
                 read_cache: bool = True) -> CaptureResult:
    """Analyse one capture, or read it back from the cache (blocks ~0.1-3 s when decoding).

    Never raises for a bad capture or file: the reason is returned in ``error``; a cache that
    cannot be written costs the reuse (noted in ``warning``), not the result.
    """
    t0 = time.perf_counter()
    cache = ResultsCache(cache_root) if cache_root else None
    hit = cache.load_arrays("captures", job.cache_fields()) if cache is not None else None
    have = tuple(hit[1]["methods"]) if hit is not None else ()
    if hit is not None and read_cache and set(job.methods) <= set(have):
        return result_from_arrays(job, *hit)
    methods = tuple(dict.fromkeys(job.methods + have))  # keep what the entry had
    try:
        out = analyse(job, methods)
    except Exception as e:  # noqa: BLE001 -- one capture's failure is reported, not raised
        out = CaptureResult(job.session, job.label, job.key, job.capture_id,
                            error=f"{type(e).__name__}: {e}")
    out.worker_s = time.perf_counter() - t0
    if cache is not None and not out.error:
        try:
            cache.store_arrays("captures", job.cache_fields(), *result_to_arrays(out))
        except OSError as e:
            out.warning = "; ".join(filter(None, [out.warning, f"not cached: {e}"]))
    if not out.error:  # only the methods asked for travel on
        out.features = {m: out.features[m] for m in job.methods}
    return out


# ---- SfM runs ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SfmJob:
    """One method on one session's analysed captures: ``seeds`` mapper seeds, the geometric
    verdict with the session's recorded ``limits``."""

    session: str
    method: str
    refracted: str
    options: dict[str, Any]  #: ``SfmOptions`` fields (``matching`` as a dict)
    export_dir: str  #: where the COLMAP project goes ("" = no export)
    seeds: int = 3
    limits: GeometryLimits = GeometryLimits()

    def sfm_options(self) -> SfmOptions:
        from rlff.sfm.matching import MatchingOptions

        d = dict(self.options)
        d["matching"] = MatchingOptions(**d["matching"])
        return SfmOptions(**d)


@dataclass
class SfmTaskResult:
    """Outcome of :func:`sfm_task`; ``error`` when the method could not run at all."""

    session: str
    method: str
    outcome: MethodOutcome | None
    error: str = ""
    cached: bool = False
    worker_s: float = 0.0
    capture_errors: dict[str, str] = field(default_factory=dict)  #: label -> reason
    capture_warnings: dict[str, str] = field(default_factory=dict)
    labels: list[str] = field(default_factory=list)  #: captures used, in order
    refracted_fraction: list[float] = field(default_factory=list)
    captures_cached: int = 0  #: of the session's captures, read back from the cache
    captures_worker_s: float = 0.0  #: their task time (decode + features, or cache read)


def options_dict(options: SfmOptions) -> dict[str, Any]:
    """``SfmOptions`` as plain JSON-able data (nested dataclasses as dicts)."""
    return dataclasses.asdict(options)


def run_sfm(job: SfmJob, used: list[CaptureResult], arm: list[Pose],
            export_to: Path | None) -> MethodOutcome:
    """One method on the captures ``used`` (:func:`acquisition.check.report.method_result`: SfM
    over the seeds, metrics, verdicts) and the first run's COLMAP export (blocks: seconds per
    seed); raises SfmError / SfmFeatureError."""
    frames = [c.features[job.method] for c in used]
    out, res = method_result(frames, arm, [c.capture_id for c in used], job.method,
                             job.sfm_options(), job.seeds, job.limits)
    if export_to is not None and res.reconstructions:
        views = {iid: c.views[cam.view_ji] for f, c in zip(res.frames, used, strict=True)
                 for iid, cam in zip(f.image_ids, f.features.cameras, strict=True)
                 if cam.view_ji in c.views}
        export_colmap(res.reconstructions[0], res.frames, [c.label for c in used], export_to,
                      views)
    return out


def sfm_cache_fields(job: SfmJob, capture_keys: list[str], arm_poses: list[dict[str, Any]],
                     capture_ids: list[tuple[int, int, str]]) -> dict[str, Any]:
    """The SfM entry's key: the captures used (their cache keys, in order), their arm poses
    and pose index / attempt / role, the method, the refracted mode, the SfM options, the
    seeds and the verdict's limits."""
    return {"kind": "sfm", "version": SFM_VERSION, "captures": list(capture_keys),
            "arm_poses": [canonical_json(p) for p in arm_poses], "method": job.method,
            "refracted": job.refracted, "options": job.options, "seeds": job.seeds,
            "limits": dataclasses.asdict(job.limits),
            "capture_ids": [list(i) for i in capture_ids]}


def load_cached_sfm(job: SfmJob, capture_keys: list[str], arm_poses: list[dict[str, Any]],
                    capture_ids: list[tuple[int, int, str]], cache_root: str
                    ) -> SfmTaskResult | None:
    """The cached result of this SfM run (its COLMAP project copied to ``job.export_dir``), or
    None. Reads a few small files: a rerun of a finished session needs no task at all."""
    t0 = time.perf_counter()
    hit = ResultsCache(cache_root).load_dir("sessions", sfm_cache_fields(
        job, capture_keys, arm_poses, capture_ids))
    if hit is None:
        return None
    try:
        doc = json.loads((hit / "result.json").read_text())
        outcome = MethodOutcome(**doc.pop("outcome"))
    except (OSError, ValueError, TypeError, KeyError):
        return None
    out = SfmTaskResult(**doc, outcome=outcome)
    out.cached, out.captures_cached = True, len(capture_keys)
    if job.export_dir and (hit / "colmap").is_dir():
        shutil.rmtree(job.export_dir, ignore_errors=True)
        shutil.copytree(hit / "colmap", job.export_dir)
    out.worker_s = time.perf_counter() - t0
    return out


def _result_json(r: SfmTaskResult) -> str:
    doc = {"session": r.session, "method": r.method, "outcome": dataclasses.asdict(r.outcome),
           "capture_warnings": r.capture_warnings, "labels": r.labels,
           "refracted_fraction": r.refracted_fraction}
    return json.dumps(doc, allow_nan=True)


def sfm_task(job: SfmJob, captures: list[CaptureResult], arm_poses: list[dict[str, Any]],
             cache_root: str | None = None, read_cache: bool = True) -> SfmTaskResult:
    """SfM + metrics of one method on one session's captures (``arm_poses`` one per capture,
    ``Pose.to_dict`` form), or read back from the cache. Captures with an ``error`` are left
    out. Never raises for bad data: the reason is returned in ``error``."""
    t0 = time.perf_counter()
    out = SfmTaskResult(job.session, job.method, None)
    used, arm, poses = [], [], []
    for c, p in zip(captures, arm_poses, strict=True):
        if c.error:
            out.capture_errors[c.label] = c.error
            continue
        if c.warning:
            out.capture_warnings[c.label] = c.warning
        used.append(c)
        poses.append(p)
        arm.append(Pose.from_dict(p))
    keys, ids = [c.key for c in used], [c.capture_id for c in used]
    if cache_root and read_cache:
        hit = load_cached_sfm(job, keys, poses, ids, cache_root)
        if hit is not None:
            hit.capture_errors = out.capture_errors
            hit.captures_cached = sum(c.cached for c in captures)
            hit.captures_worker_s = sum(c.worker_s for c in captures)
            return hit
    out.captures_cached = sum(c.cached for c in captures)
    out.captures_worker_s = sum(c.worker_s for c in captures)
    out.labels = [c.label for c in used]
    out.refracted_fraction = [c.refracted_fraction for c in used]
    export_to = Path(job.export_dir) if job.export_dir else None
    try:
        out.outcome = run_sfm(job, used, arm, export_to)
    except Exception as e:  # noqa: BLE001 -- SfmError, SfmFeatureError, pycolmap errors
        out.error = f"{type(e).__name__}: {e}"
        out.worker_s = time.perf_counter() - t0
        return out
    if cache_root:
        doc = _result_json(out)

        def fill(d: Path) -> None:
            (d / "result.json").write_text(doc)
            if export_to is not None and export_to.is_dir():
                shutil.copytree(export_to, d / "colmap")

        with contextlib.suppress(OSError):  # a full cache disk costs the reuse, not the result
            ResultsCache(cache_root).store_dir("sessions", sfm_cache_fields(job, keys, poses,
                                                                            ids), fill)
    out.worker_s = time.perf_counter() - t0
    return out
