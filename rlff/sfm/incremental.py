"""On-line SfM: add one capture at a time, continuing the existing model.

:class:`IncrementalSfM` keeps a COLMAP database (in a temporary directory unless one is
given). Each :meth:`IncrementalSfM.add_view` writes the capture, matches it with all earlier
captures (end-aware) and verifies the pairs; then, while no model exists, it tries pycolmap's
full incremental pipeline (initial pair + registration); once a model exists it continues that
model (``IncrementalPipeline.reconstruct_sub_model`` on the existing reconstruction: new images
are registered, triangulated and bundle-adjusted; earlier ones are not re-mapped).
"""

from __future__ import annotations

import tempfile
import time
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


@dataclass(frozen=True)
class ViewStatus:
    """Outcome of adding one capture.

    ``n_inliers``: observations of the capture's images that see a 3-D point of the model;
    ``reprojection_error_px``: their mean reprojection error (nan if none);
    ``elapsed_s``: wall time of the whole :meth:`IncrementalSfM.add_view` call;
    ``mean_track_length``: mean number of images that see each of those 3-D points (nan if
    none).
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
    :meth:`close`, when None).
    """

    def __init__(self, options: SfmOptions | None = None,
                 workdir: str | Path | None = None) -> None:
        options = SfmOptions() if options is None else options
        if options.matcher != "ends":
            raise ValueError("IncrementalSfM supports matcher='ends' only")
        self.options = options
        self._tmp = tempfile.TemporaryDirectory(prefix="rlff_isfm_") if workdir is None \
            else None
        root = Path(self._tmp.name if self._tmp is not None else workdir)  # type: ignore[arg-type]
        root.mkdir(parents=True, exist_ok=True)
        db_path = root / "database.db"
        if db_path.exists():
            db_path.unlink()
        self.db = SfmDatabase(db_path)
        self.reconstruction: pycolmap.Reconstruction | None = None
        self.pair_stats: dict[tuple[int, int], PairStats] = {}
        self.statuses: list[ViewStatus] = []
        self._pipeline_options = pipeline_options(options)
        self._quiet = options.quiet
        set_quiet(options.quiet)
        pycolmap.set_random_seed(options.seed)

    # ---- public --------------------------------------------------------------------------
    @property
    def frames(self) -> list[FrameRecord]:
        return self.db.frames

    def add_view(self, features: FrameFeatures, arm_pose: Pose | None = None) -> ViewStatus:
        """Add one capture (``arm_pose``: world_from_central, used as prior if enabled)."""
        t0 = time.perf_counter()
        index = len(self.db.frames)
        prior = arm_pose if self.options.use_pose_priors else None
        rec = self.db.add_frame(features, f"capture{index:05d}", prior,
                                self.options.prior_sigma_m)
        stats = match_new_frame(self.db, rec, self.options, self.db.frames[:-1])
        self.pair_stats.update(stats)
        if len(self.db.frames) >= 2:
            self._map()
        status = self._status(index, rec, stats, time.perf_counter() - t0)
        self.statuses.append(status)
        return status

    def result(self) -> SfmResult:
        """The current model as an :class:`SfmResult` (for metrics)."""
        recs = [] if self.reconstruction is None else [self.reconstruction]
        return SfmResult(recs, list(self.db.frames), dict(self.pair_stats))

    def world_from_central(self, frame_index: int) -> Pose | None:
        if self.reconstruction is None:
            return None
        return frame_pose(self.reconstruction, self.db.frames[frame_index])

    def refine(self) -> float:
        """One global bundle adjustment of the current model (intrinsics and rig fixed), e.g.
        at the end of a session; returns its wall time in s (0 when there is no model).
        Blocks for about a second per hundred captures."""
        if self.reconstruction is None:
            return 0.0
        t0 = time.perf_counter()
        o = pycolmap.BundleAdjustmentOptions()
        o.refine_focal_length = False
        o.refine_principal_point = False
        o.refine_extra_params = False
        o.refine_sensor_from_rig = False
        o.print_summary = not self._quiet
        set_quiet(self._quiet)  # glog's level is process-wide; another model may have changed it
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
    def _map(self) -> None:
        cache = pycolmap.DatabaseCache.create(self.db.db, pycolmap.DatabaseCacheOptions())
        manager = pycolmap.ReconstructionManager()
        pipeline = pycolmap.IncrementalPipeline(self._pipeline_options, cache, manager)
        if self.reconstruction is None:
            pipeline.run()
            if manager.size() > 0:
                best = max(range(manager.size()), key=lambda i: manager.get(i).num_reg_images())
                self.reconstruction = pycolmap.Reconstruction(manager.get(best))
            return
        mapper = pycolmap.IncrementalMapper(cache)
        pipeline.reconstruct_sub_model(mapper, self._pipeline_options.get_mapper(),
                                       self.reconstruction)
        if frame_pose(self.reconstruction, self.db.frames[-1]) is None:
            # Continuing could not place the new capture (e.g. too few 2D-3D matches with
            # the existing points); re-map all captures and keep that model if it is larger.
            self._remap(cache)

    def _remap(self, cache: pycolmap.DatabaseCache) -> None:
        manager = pycolmap.ReconstructionManager()
        pycolmap.IncrementalPipeline(self._pipeline_options, cache, manager).run()
        if manager.size() == 0 or self.reconstruction is None:
            return
        best = max(range(manager.size()), key=lambda i: manager.get(i).num_reg_images())
        if manager.get(best).num_reg_images() > self.reconstruction.num_reg_images():
            self.reconstruction = pycolmap.Reconstruction(manager.get(best))

    def _status(self, index: int, frame: FrameRecord, stats: dict[tuple[int, int], PairStats],
                elapsed_s: float) -> ViewStatus:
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
            mean_track_length=float(tracks.mean()) if len(tracks) else float("nan"))
