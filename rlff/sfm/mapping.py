"""Batch SfM with pycolmap's incremental mapper on captures written by :mod:`rlff.sfm.database`.

Steps, one small function each: :func:`match_and_verify_pair` (end-aware matching +
verification), :func:`match_all` (all image pairs), :func:`pipeline_options` (known, fixed
intrinsics and rig, seeded, ``num_threads``), :func:`run_mapper`, :func:`reconstruct` (all of
the above). Poses of the central view come back via :meth:`SfmResult.world_from_central`.
"""

from __future__ import annotations

import itertools
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from rlff.geometry import Pose
from rlff.metrics import DegenerateAlignmentError, umeyama
from rlff.sfm.database import FrameRecord, SfmDatabase
from rlff.sfm.features import FrameFeatures
from rlff.sfm.matching import (
    MatchingOptions,
    colmap_match_exhaustive,
    match_views,
    two_view_options,
    verify_pair,
)


class SfmError(RuntimeError):
    """SfM could not run (bad inputs or options); failure to converge is not an error."""


@dataclass(frozen=True)
class SfmOptions:
    """Options of one SfM run.

    ``matcher``: ``"ends"`` (match outside COLMAP, front/back ends kept apart) or ``"colmap"``
    (the paper's approach: identical descriptors for both ends, COLMAP exhaustive matching).
    ``use_pose_priors`` uses arm positions (sigma ``prior_sigma_m``) in the mapper.
    ``init_min_num_inliers`` / ``abs_pose_min_num_inliers``: verified matches the initial
    pair / 2D-3D correspondences a newly registered image need (COLMAP's defaults 100 / 30;
    lower them for small sensors with few features).
    """

    matcher: str = "ends"
    matching: MatchingOptions = MatchingOptions()
    seed: int = 0
    num_threads: int = 1
    verify_max_error_px: float = 4.0
    min_num_inliers: int = 15
    init_min_tri_angle_deg: float = 16.0
    min_model_size: int = 3
    init_min_num_inliers: int = 100
    abs_pose_min_num_inliers: int = 30
    use_pose_priors: bool = False
    prior_sigma_m: float = 0.005
    quiet: bool = True


@dataclass(frozen=True)
class PairStats:
    """Putative and geometrically verified (inlier) match counts of one image pair."""

    n_putative: int
    n_inliers: int


@dataclass
class SfmResult:
    """Models (largest first), the captures and per-pair match statistics."""

    reconstructions: list[pycolmap.Reconstruction]
    frames: list[FrameRecord]
    pair_stats: dict[tuple[int, int], PairStats] = field(default_factory=dict)
    prior_aligned: bool = False  #: models were put in the arm (pose-prior) frame

    @property
    def n_images(self) -> int:
        return sum(len(f.image_ids) for f in self.frames)

    @property
    def converged(self) -> bool:
        """All images registered in one model."""
        return bool(self.reconstructions) and \
            self.reconstructions[0].num_reg_images() == self.n_images

    def world_from_central(self, frame_index: int, model: int = 0) -> Pose | None:
        """Central-view pose (world_from_camera, model units) of a capture, None if unregistered."""
        if model >= len(self.reconstructions):
            return None
        return frame_pose(self.reconstructions[model], self.frames[frame_index])

    def trajectory(self, model: int = 0) -> list[Pose | None]:
        return [self.world_from_central(i, model) for i in range(len(self.frames))]


def frame_pose(rec: pycolmap.Reconstruction, frame: FrameRecord) -> Pose | None:
    """world_from_central of a capture in ``rec`` (None if its frame is not registered)."""
    ref_id = frame.image_ids[0]
    if not rec.exists_image(ref_id) or not rec.image(ref_id).has_pose:
        return None
    m = rec.image(ref_id).cam_from_world().matrix()
    ff = frame.features
    # p_central = p_ref + (c_ref - c_central), axes shared
    ref_from_world = Pose(m[:, 3], m[:, :3])
    central_from_ref = Pose(ff.cameras[0].centre_m - ff.central.centre_m, np.eye(3))
    return (central_from_ref @ ref_from_world).inverse()


def align_to_priors(rec: pycolmap.Reconstruction, frames: Sequence[FrameRecord],
                    world_from_central: Sequence[Pose]) -> bool:
    """Sim3-align ``rec`` so its central-view centres fit the arm's (Umeyama); in place.

    COLMAP's own prior alignment fails for coplanar prior positions (a common arm path), so
    this is applied after mapping. Returns False (model untouched) when fewer than 3
    registered captures or their centres are collinear.
    """
    pairs = [(p, world_from_central[i]) for i, f in enumerate(frames)
             if (p := frame_pose(rec, f)) is not None]
    try:
        sim = umeyama(np.array([p.translation_m for p, _ in pairs]),
                      np.array([q.translation_m for _, q in pairs]))
    except DegenerateAlignmentError:
        return False
    rec.transform(pycolmap.Sim3d(sim.scale, pycolmap.Rotation3d(sim.rotation), sim.translation))
    return True


def match_and_verify_pair(db: SfmDatabase, image_id1: int, image_id2: int,
                          options: SfmOptions) -> PairStats:
    """End-aware putative matching, COLMAP verification, both written to the database."""
    f1, f2 = db.features[image_id1], db.features[image_id2]
    matches = match_views(f1, f2, options.matching)
    geo = verify_pair(db.camera_of(image_id1), f1, db.camera_of(image_id2), f2, matches,
                      two_view_options(options.seed, options.verify_max_error_px,
                                       options.min_num_inliers))
    db.write_pair(image_id1, image_id2, matches, geo)
    return PairStats(len(matches), len(geo.inlier_matches))


def match_new_frame(db: SfmDatabase, frame: FrameRecord, options: SfmOptions,
                    previous: Sequence[FrameRecord]) -> dict[tuple[int, int], PairStats]:
    """Match a capture's images with each other and with all images of ``previous``."""
    stats = {}
    for a, b in itertools.combinations(frame.image_ids, 2):
        stats[(a, b)] = match_and_verify_pair(db, a, b, options)
    for other in previous:
        for a in other.image_ids:
            for b in frame.image_ids:
                stats[(a, b)] = match_and_verify_pair(db, a, b, options)
    return stats


def match_all(db: SfmDatabase, options: SfmOptions) -> dict[tuple[int, int], PairStats]:
    """Match every image pair of the database (``options.matcher`` decides how)."""
    if options.matcher == "colmap":
        colmap_match_exhaustive(str(db.path), options.seed, options.num_threads,
                                options.matching.ratio)
        return read_pair_stats(db)
    if options.matcher != "ends":
        raise SfmError(f"unknown matcher {options.matcher!r}; use 'ends' or 'colmap'")
    stats: dict[tuple[int, int], PairStats] = {}
    for n, frame in enumerate(db.frames):
        stats.update(match_new_frame(db, frame, options, db.frames[:n]))
    return stats


def read_pair_stats(db: SfmDatabase) -> dict[tuple[int, int], PairStats]:
    """Per-pair putative / inlier counts read back from the database."""
    pair_ids, matches = db.db.read_all_matches()
    inl_ids, inl = db.db.read_two_view_geometry_num_inliers()
    inliers = dict(zip(inl_ids, inl, strict=True))
    out = {}
    for pid, m in zip(pair_ids, matches, strict=True):
        a, b = pycolmap.pair_id_to_image_pair(pid)
        out[(int(a), int(b))] = PairStats(len(m), int(inliers.get(pid, 0)))
    return out


def pipeline_options(options: SfmOptions) -> pycolmap.IncrementalPipelineOptions:
    """Incremental mapper options: intrinsics and rig fixed, seeded, ``num_threads``."""
    o = pycolmap.IncrementalPipelineOptions()
    o.ba_refine_focal_length = False
    o.ba_refine_principal_point = False
    o.ba_refine_extra_params = False
    o.ba_refine_sensor_from_rig = False
    o.mapper.abs_pose_refine_focal_length = False
    o.mapper.abs_pose_refine_extra_params = False
    o.mapper.init_min_tri_angle = options.init_min_tri_angle_deg
    o.min_model_size = options.min_model_size
    o.mapper.init_min_num_inliers = options.init_min_num_inliers
    o.mapper.abs_pose_min_num_inliers = options.abs_pose_min_num_inliers
    o.min_num_matches = options.min_num_inliers
    o.extract_colors = False
    o.random_seed = options.seed
    o.mapper.random_seed = options.seed
    o.triangulation.random_seed = options.seed
    o.num_threads = options.num_threads
    o.mapper.num_threads = options.num_threads
    o.use_prior_position = options.use_pose_priors
    return o


def set_quiet(quiet: bool) -> None:
    """Silence COLMAP's INFO/WARNING log lines (glog ``minloglevel``)."""
    pycolmap.logging.minloglevel = 2 if quiet else 0


def run_mapper(db: SfmDatabase, options: SfmOptions) -> list[pycolmap.Reconstruction]:
    """pycolmap's incremental mapper on the database; models sorted largest first."""
    set_quiet(options.quiet)
    pycolmap.set_random_seed(options.seed)
    manager = pycolmap.ReconstructionManager()
    pycolmap.IncrementalPipeline(pipeline_options(options), db.db, manager).run()
    recs = [pycolmap.Reconstruction(manager.get(i)) for i in range(manager.size())]
    return sorted(recs, key=lambda r: r.num_reg_images(), reverse=True)


def reconstruct(frames: Sequence[FrameFeatures], options: SfmOptions = SfmOptions(),
                world_from_central: Sequence[Pose] | None = None,
                workdir: str | Path | None = None) -> SfmResult:
    """Batch SfM of captures (one method); arm poses give priors if ``use_pose_priors``.

    The database is written to ``workdir`` (a temporary directory when None). Raises SfmError
    on inconsistent inputs; a run that does not converge returns normally (see
    :attr:`SfmResult.converged`).
    """
    if len(frames) < 2:
        raise SfmError(f"SfM needs at least 2 captures, got {len(frames)}")
    if options.use_pose_priors and (world_from_central is None
                                    or len(world_from_central) != len(frames)):
        raise SfmError("use_pose_priors needs one arm pose per capture")
    set_quiet(options.quiet)
    with tempfile.TemporaryDirectory(prefix="rlff_sfm_") as tmp:
        root = Path(workdir) if workdir is not None else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        db_path = root / "database.db"
        if db_path.exists():
            db_path.unlink()
        db = SfmDatabase(db_path)
        try:
            for n, ff in enumerate(frames):
                prior = world_from_central[n] if options.use_pose_priors and \
                    world_from_central is not None else None
                db.add_frame(ff, f"capture{n:05d}", prior, options.prior_sigma_m,
                             write_descriptors=options.matcher == "colmap")
            stats = match_all(db, options)
            recs = run_mapper(db, options)
        finally:
            db.close()
    aligned = False
    if options.use_pose_priors and world_from_central is not None:
        aligned = all([align_to_priors(r, db.frames, world_from_central) for r in recs]) \
            and bool(recs)
    return SfmResult(recs, list(db.frames), stats, aligned)
