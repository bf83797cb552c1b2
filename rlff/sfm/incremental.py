"""On-line SfM: add one capture at a time, continuing the existing model.

:class:`IncrementalSfM` keeps a COLMAP database (in a temporary directory unless one is
given). Each :meth:`IncrementalSfM.add_view` writes the capture, matches it (end-aware) with
earlier captures and verifies the pairs, then places it in the model. Two ways, chosen by
:class:`OnlineOptions`:

- ``bounded`` (the default; work per capture does not grow with the session): the capture is
  matched with the ``window_captures`` newest captures and the ``neighbour_captures`` older
  ones nearest to it (by arm position, else the newest capture's co-visible ones), then
  registered, triangulated and refined locally by :class:`rlff.sfm.streaming.StreamingMapper`.
  A global refinement is due each time the model grew by ``global_growth_ratio``; it runs
  inside :meth:`IncrementalSfM.add_view` when ``inline_global`` or while the model is
  smaller than ``inline_global_below`` captures (then it takes milliseconds), else when the
  caller calls :meth:`IncrementalSfM.refine_if_due` (the quality check does, when idle).
- ``remap`` (the earlier method, kept for comparison): matched with every earlier capture,
  and the model continued by pycolmap's ``IncrementalPipeline.reconstruct_sub_model`` over
  the whole database, which ends with a global bundle adjustment (cost grows with the model).
"""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from rlff.geometry import Pose
from rlff.sfm.database import FrameRecord, SfmDatabase
from rlff.sfm.features import FrameFeatures
from rlff.sfm.mapping import (
    PairStats,
    SfmOptions,
    SfmResult,
    frame_pose,
    match_new_frame,
    pipeline_options,
    set_quiet,
)
from rlff.sfm.streaming import StreamingMapper

#: the on-line methods of :class:`OnlineOptions`
ONLINE_METHODS = ("bounded", "remap")


@dataclass(frozen=True)
class OnlineOptions:
    """How the on-line model grows (see the module docstring).

    ``window_captures`` newest and ``neighbour_captures`` nearest older captures are matched
    with each new one; ``global_growth_ratio``: a global refinement is due when the number of
    registered captures grew by this factor (COLMAP's ``ba_global_frames_ratio``);
    ``inline_global``: run it inside :meth:`IncrementalSfM.add_view` (else the caller runs
    :meth:`IncrementalSfM.refine_if_due`), as it always is for models smaller than
    ``inline_global_below`` captures, which also re-map at once when a capture does not
    register (a young model is fragile, and cheap to redo).
    """

    method: str = "bounded"
    window_captures: int = 6
    neighbour_captures: int = 3
    global_growth_ratio: float = 1.1
    inline_global: bool = True
    inline_global_below: int = 20

    def __post_init__(self) -> None:
        if self.method not in ONLINE_METHODS:
            raise ValueError(f"unknown on-line SfM method {self.method!r}; use one of "
                             f"{', '.join(ONLINE_METHODS)}")
        if self.window_captures < 1 or self.neighbour_captures < 0:
            raise ValueError("window_captures must be >= 1 and neighbour_captures >= 0, got "
                             f"{self.window_captures} and {self.neighbour_captures}")
        if not self.global_growth_ratio > 1.0:
            raise ValueError(f"global_growth_ratio must be > 1, got {self.global_growth_ratio}")


@dataclass(frozen=True)
class ViewStatus:
    """Outcome of adding one capture.

    ``n_inliers``: observations of the capture's images that see a 3-D point of the model;
    ``reprojection_error_px``: their mean reprojection error (nan if none);
    ``elapsed_s``: wall time of the whole :meth:`IncrementalSfM.add_view` call;
    ``mean_track_length``: mean number of images that see each of those 3-D points (nan if
    none). The remaining fields say how much work the call did.
    """

    index: int
    registered: bool
    n_inliers: int
    reprojection_error_px: float
    n_putative: int
    n_verified: int
    model_n_frames: int
    model_n_points3d: int
    elapsed_s: float
    mean_track_length: float = float("nan")
    #: earlier captures the new one was matched with (bounded: at most window + neighbours)
    n_matched_captures: int = 0
    #: wall time (s) of a global refinement run inside this call (0: none ran)
    global_refinement_s: float = 0.0
    #: earlier captures that could be registered only after this one
    late_registered: int = 0
    remapped: bool = False  #: a full re-map ran in this call


def image_track_lengths(rec: pycolmap.Reconstruction, image_id: int) -> np.ndarray:
    """Track lengths of the 3-D points an image observes (empty if unregistered)."""
    if not rec.exists_image(image_id) or not rec.image(image_id).has_pose:
        return np.zeros(0)
    return np.array([rec.point3D(p.point3D_id).track.length()
                     for p in rec.image(image_id).points2D if p.has_point3D()], float)


def image_observation_errors(rec: pycolmap.Reconstruction, image_id: int) -> np.ndarray:
    """Reprojection errors (px) of an image's 2-D points that have a 3-D point."""
    if not rec.exists_image(image_id) or not rec.image(image_id).has_pose:
        return np.zeros(0)
    img = rec.image(image_id)
    obs = [(p.xy, rec.point3D(p.point3D_id).xyz) for p in img.points2D if p.has_point3D()]
    if not obs:
        return np.zeros(0)
    xy = np.array([o[0] for o in obs])
    xyz = np.array([o[1] for o in obs])
    m = img.cam_from_world().matrix()
    cam_pts = xyz @ m[:, :3].T + m[:, 3]
    proj = img.camera.img_from_cam(cam_pts, check_cheirality=False)
    return np.linalg.norm(proj - xy, axis=1)


class IncrementalSfM:
    """Incremental, on-line SfM over captures of one method (not thread-safe).

    ``workdir``: where ``database.db`` goes (a temporary directory, removed on
    :meth:`close`, when None). ``online``: how the model grows (:class:`OnlineOptions`).
    """

    def __init__(self, options: SfmOptions | None = None,
                 workdir: str | Path | None = None,
                 online: OnlineOptions | None = None) -> None:
        options = SfmOptions() if options is None else options
        if options.matcher != "ends":
            raise ValueError("IncrementalSfM supports matcher='ends' only")
        self.options = options
        self.online = OnlineOptions() if online is None else online
        self._tmp = tempfile.TemporaryDirectory(prefix="rlff_isfm_") if workdir is None \
            else None
        root = Path(self._tmp.name if self._tmp is not None else workdir)  # type: ignore[arg-type]
        root.mkdir(parents=True, exist_ok=True)
        db_path = root / "database.db"
        if db_path.exists():
            db_path.unlink()
        self.db = SfmDatabase(db_path)
        self._remap_model: pycolmap.Reconstruction | None = None
        self.pair_stats: dict[tuple[int, int], PairStats] = {}
        self.statuses: list[ViewStatus] = []
        self._arm_positions: list[np.ndarray | None] = []
        self._frame_of_image: dict[int, int] = {}  # image id -> capture index
        self._pipeline_options = pipeline_options(options)
        if self.online.method == "bounded":
            # one capture at a time leaves threads nothing to share (COLMAP's BA goes
            # multi-threaded above 50,000 residuals), and each COLMAP thread draws from its
            # own random generator, so with a pool the result depends on which thread ran
            # what: one thread keeps the model repeatable
            self._pipeline_options.num_threads = 1
            self._pipeline_options.mapper.num_threads = 1
        self._stream = StreamingMapper(
            self.db, self._pipeline_options, self.online.global_growth_ratio,
            pending_window=self.online.window_captures,
            small_model_frames=self.online.inline_global_below) \
            if self.online.method == "bounded" else None
        self._quiet = options.quiet
        set_quiet(options.quiet)
        pycolmap.set_random_seed(options.seed)

    # ---- public --------------------------------------------------------------------------
    @property
    def frames(self) -> list[FrameRecord]:
        return self.db.frames

    @property
    def reconstruction(self) -> pycolmap.Reconstruction | None:
        """The current model (None until an initial pair was found)."""
        return self._stream.reconstruction if self._stream is not None else self._remap_model

    @property
    def n_global_refinements(self) -> int:
        """Global refinements run so far (bounded method; the end-of-session one included)."""
        return self._stream.n_global_refinements if self._stream is not None else 0

    def add_view(self, features: FrameFeatures, arm_pose: Pose | None = None) -> ViewStatus:
        """Add one capture (``arm_pose``: world_from_central, used as prior if enabled, and
        to pick the captures to match with). Blocks for matching and registration: bounded
        work with the ``bounded`` method (plus a global refinement when one is due and it
        runs inline). Raises SfmDatabaseError for a capture from other cameras."""
        t0 = time.perf_counter()
        index = len(self.db.frames)
        prior = arm_pose if self.options.use_pose_priors else None
        rec = self.db.add_frame(features, f"capture{index:05d}", prior,
                                self.options.prior_sigma_m)
        self._arm_positions.append(None if arm_pose is None else arm_pose.translation_m)
        self._frame_of_image.update(dict.fromkeys(rec.image_ids, index))
        partners = self._partners(index)
        stats = match_new_frame(self.db, rec, self.options, partners)
        self.pair_stats.update(stats)
        late, remapped, global_s = 0, False, 0.0
        if self._stream is not None:
            outcome = self._stream.add_capture(
                rec, [(a, b, self.db.db.read_two_view_geometry(a, b)) for a, b in stats])
            late, remapped = outcome.late_registered, outcome.remapped
            if self._stream.refinement_due and (self.online.inline_global
                                                or self._stream.is_small):
                global_s = self._stream.refine_global()
        elif len(self.db.frames) >= 2:
            self._map()
        status = self._status(index, rec, stats, time.perf_counter() - t0,
                              n_matched_captures=len(partners), global_refinement_s=global_s,
                              late_registered=late, remapped=remapped)
        self.statuses.append(status)
        return status

    @property
    def refinement_due(self) -> bool:
        """A global refinement is due (bounded method: the model grew by the ratio)."""
        return self._stream is not None and self._stream.refinement_due

    def refine_if_due(self) -> float:
        """Run the global refinement if one is due; its wall time in s (0 when none ran)."""
        if self._stream is None or not self._stream.refinement_due:
            return 0.0
        return self._stream.refine_global()

    def result(self) -> SfmResult:
        """The current model as an :class:`SfmResult` (for metrics)."""
        rec = self.reconstruction
        return SfmResult([] if rec is None else [rec], list(self.db.frames),
                         dict(self.pair_stats))

    def world_from_central(self, frame_index: int) -> Pose | None:
        rec = self.reconstruction
        return None if rec is None else frame_pose(rec, self.db.frames[frame_index])

    def refine(self) -> float:
        """One global refinement of the current model (intrinsics and rig fixed), e.g. at
        the end of a session; returns its wall time in s (0 when there is no model).
        Blocks for about a second per hundred captures."""
        if self.reconstruction is None:
            return 0.0
        set_quiet(self._quiet)  # glog's level is process-wide; another model may have changed it
        if self._stream is not None:
            return self._stream.refine_global()
        t0 = time.perf_counter()
        o = pycolmap.BundleAdjustmentOptions()
        o.refine_focal_length = False
        o.refine_principal_point = False
        o.refine_extra_params = False
        o.refine_sensor_from_rig = False
        o.print_summary = not self._quiet
        pycolmap.bundle_adjustment(self.reconstruction, o)
        return time.perf_counter() - t0

    def frame_stats(self, frame_index: int) -> tuple[float, float]:
        """(mean reprojection error px, mean track length) of a capture's observations in the
        current model; nan when it is not registered."""
        rec = self.reconstruction
        if rec is None:
            return float("nan"), float("nan")
        ids = self.db.frames[frame_index].image_ids
        err = np.concatenate([image_observation_errors(rec, i) for i in ids])
        tracks = np.concatenate([image_track_lengths(rec, i) for i in ids])
        return (float(err.mean()) if len(err) else float("nan"),
                float(tracks.mean()) if len(tracks) else float("nan"))

    def close(self) -> None:
        self.db.close()
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> IncrementalSfM:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- internals -----------------------------------------------------------------------
    def _partners(self, index: int) -> Sequence[FrameRecord]:
        """The earlier captures to match capture ``index`` with."""
        if self._stream is None:
            return self.db.frames[:index]
        w = self.online.window_captures
        chosen = set(range(max(0, index - w), index))
        older = range(0, max(0, index - w))
        m = self.online.neighbour_captures
        here = self._arm_positions[index]
        if m and len(older):
            positions = [self._arm_positions[i] for i in older]
            if here is not None and all(q is not None for q in positions):
                d = np.linalg.norm(np.array(positions, float) - here, axis=1)
                chosen.update(older[k] for k in np.argsort(d, kind="stable")[:m])
            else:
                chosen.update(self._covisible(older, m))
        return [self.db.frames[i] for i in sorted(chosen)]

    def _covisible(self, older: range, m: int) -> list[int]:
        """Of ``older``, the ``m`` captures sharing most 3-D points with the newest capture
        in the model (used when there are no arm poses to go by). Walks the tracks of the
        newest capture's points, so it costs the same at any session length."""
        rec = self.reconstruction
        if rec is None:
            return []
        newest = next((f for f in reversed(self.db.frames[:-1])
                       if frame_pose(rec, f) is not None), None)
        if newest is None:
            return []
        seen = {p.point3D_id for i in newest.image_ids for p in rec.image(i).points2D
                if p.has_point3D()}
        shared: Counter[int] = Counter()
        for point_id in seen:
            for element in rec.point3D(point_id).track.elements:
                k = self._frame_of_image[element.image_id]
                if k < older.stop:
                    shared[k] += 1
        return [k for n, k in sorted(((n, k) for k, n in shared.items()), reverse=True)[:m]]

    def _map(self) -> None:
        cache = pycolmap.DatabaseCache.create(self.db.db, pycolmap.DatabaseCacheOptions())
        manager = pycolmap.ReconstructionManager()
        pipeline = pycolmap.IncrementalPipeline(self._pipeline_options, cache, manager)
        if self._remap_model is None:
            pipeline.run()
            if manager.size() > 0:
                best = max(range(manager.size()), key=lambda i: manager.get(i).num_reg_images())
                self._remap_model = pycolmap.Reconstruction(manager.get(best))
            return
        mapper = pycolmap.IncrementalMapper(cache)
        pipeline.reconstruct_sub_model(mapper, self._pipeline_options.get_mapper(),
                                       self._remap_model)
        if frame_pose(self._remap_model, self.db.frames[-1]) is None:
            # Continuing could not place the new capture (e.g. too few 2D-3D matches with
            # the existing points); re-map all captures and keep that model if it is larger.
            self._remap(cache)

    def _remap(self, cache: pycolmap.DatabaseCache) -> None:
        manager = pycolmap.ReconstructionManager()
        pycolmap.IncrementalPipeline(self._pipeline_options, cache, manager).run()
        if manager.size() == 0 or self._remap_model is None:
            return
        best = max(range(manager.size()), key=lambda i: manager.get(i).num_reg_images())
        if manager.get(best).num_reg_images() > self._remap_model.num_reg_images():
            self._remap_model = pycolmap.Reconstruction(manager.get(best))

    def _status(self, index: int, frame: FrameRecord, stats: dict[tuple[int, int], PairStats],
                elapsed_s: float, **work: int | float | bool) -> ViewStatus:
        rec = self.reconstruction
        errors = np.concatenate([image_observation_errors(rec, i) for i in frame.image_ids]) \
            if rec is not None else np.zeros(0)
        registered = rec is not None and frame_pose(rec, frame) is not None
        tracks = np.concatenate([image_track_lengths(rec, i) for i in frame.image_ids]) \
            if rec is not None else np.zeros(0)
        return ViewStatus(
            index=index, registered=registered, n_inliers=int(len(errors)),
            reprojection_error_px=float(errors.mean()) if len(errors) else float("nan"),
            n_putative=sum(s.n_putative for s in stats.values()),
            n_verified=sum(s.n_inliers for s in stats.values()),
            model_n_frames=0 if rec is None else int(rec.num_reg_frames()),
            model_n_points3d=0 if rec is None else int(rec.num_points3D()),
            elapsed_s=elapsed_s,
            mean_track_length=float(tracks.mean()) if len(tracks) else float("nan"),
            **work)  # type: ignore[arg-type]
