"""COLMAP's incremental mapper fed one capture at a time, with bounded work per capture.

pycolmap (>= 4.1) lets a correspondence graph and an observation manager grow image by image
(``CorrespondenceGraph`` left un-finalised, ``ObservationManager.add_image``). This module
keeps one :class:`pycolmap.DatabaseCache`, one :class:`pycolmap.IncrementalMapper` and its
reconstruction alive for the whole session, and per capture does what COLMAP's own
incremental pipeline does per image: register it (2D-3D pose), triangulate its new points,
and refine locally (the capture and its most co-visible neighbours, ``ba_local_num_images``).
Global refinement (of a grown model: a robust bundle adjustment of all of it) is left to
:meth:`StreamingMapper.refine_global`, which the caller runs when
:attr:`StreamingMapper.refinement_due` (the model grew by ``global_growth_ratio`` since the
last one), ideally when it is idle. A full re-map happens only when registration fails: at
once while the model is small (a young model is fragile and cheap to redo), else after
repeated failures and at most once per ``global_growth_ratio`` of growth; also when the
global refinement of a young model filters most of its points away.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pycolmap

from rlff.sfm.database import FrameRecord, SfmDatabase


def _load_libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, "malloc_trim") else None


_LIBC = _load_libc()


def release_free_memory() -> None:
    """Give the heap pages freed by a bundle adjustment back to the OS (glibc keeps them:
    without this the process grows by ~0.4 MB per capture it never uses again); a no-op
    where the C library has no ``malloc_trim``."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


@dataclass(frozen=True)
class AddOutcome:
    """What :meth:`StreamingMapper.add_capture` did: ``registered`` (the new capture),
    ``late_registered`` (earlier captures that could be placed only now), ``remapped``
    (a full re-map ran), ``bootstrap`` (the model does not exist yet or was just made)."""

    registered: bool
    late_registered: int = 0
    remapped: bool = False
    bootstrap: bool = False


class StreamingMapper:
    """One growing COLMAP model over the captures of an :class:`SfmDatabase` (not
    thread-safe). ``pending_window``: how many of the newest unregistered captures are
    retried after each registration; ``remap_after_failures``: consecutive failures before a
    full re-map is tried once the model has ``small_model_frames`` registered captures;
    ``local_refinements``: rounds of local bundle adjustment per capture (COLMAP runs up to
    two, the second without the robust loss; on our long sessions the second changed no
    final pose measurably and cost a tenth of the time per capture)."""

    def __init__(self, db: SfmDatabase, options: pycolmap.IncrementalPipelineOptions,
                 global_growth_ratio: float = 1.1, pending_window: int = 6,
                 remap_after_failures: int = 3, small_model_frames: int = 20,
                 local_refinements: int = 1) -> None:
        if global_growth_ratio <= 1.0:
            raise ValueError(f"global_growth_ratio must be > 1, got {global_growth_ratio}")
        self.db = db
        self.options = options
        self.global_growth_ratio = global_growth_ratio
        self.pending_window = pending_window
        self.remap_after_failures = remap_after_failures
        self.small_model_frames = small_model_frames
        self.local_refinements = local_refinements
        self.cache = pycolmap.DatabaseCache()
        self.reconstruction: pycolmap.Reconstruction | None = None
        self.n_global_refinements = 0
        self._mapper: pycolmap.IncrementalMapper | None = None
        self._mapper_options = options.get_mapper()
        self._frames_at_global = 0
        self._frames_at_remap = 0
        self._failures = 0
        self._pending: list[FrameRecord] = []
        self._rig_added = False

    # ---- growing the model ----------------------------------------------------------------
    def add_capture(self, frame: FrameRecord,
                    pairs: Iterable[tuple[int, int, pycolmap.TwoViewGeometry]]) -> AddOutcome:
        """Add a capture written to the database and its verified pairs (image ids and
        two-view geometry; pairs with fewer than ``options.min_num_matches`` inliers are
        ignored), then register it. Blocks for the registration, triangulation and local
        bundle adjustment (tens of ms), or for a full re-map after repeated failures."""
        self._add_to_cache(frame, pairs)
        if self.reconstruction is None:
            made = self._bootstrap()
            return AddOutcome(made and self.is_registered(frame), bootstrap=True)
        rec = self.reconstruction
        rec.add_frame(self.cache.frame(frame.frame_id))
        mapper = self._mapper
        assert mapper is not None
        for image_id in frame.image_ids:  # all first: a rig's images correspond to each other
            rec.add_image(self.cache.image(image_id))
        for image_id in frame.image_ids:
            mapper.observation_manager.add_image(image_id)
        if self._register(frame):
            self._failures = 0
            return AddOutcome(True, late_registered=self._retry_pending())
        self._pending = (self._pending + [frame])[-self.pending_window:]
        self._failures += 1
        if self.is_small or (self._failures >= self.remap_after_failures and len(
                self.db.frames) >= self.global_growth_ratio * max(self._frames_at_remap, 1)):
            self._frames_at_remap = len(self.db.frames)
            remapped = self._remap()
            return AddOutcome(self.is_registered(frame), remapped=remapped)
        return AddOutcome(False)

    @property
    def is_small(self) -> bool:
        """The model has fewer than ``small_model_frames`` registered captures."""
        rec = self.reconstruction
        return rec is None or rec.num_reg_frames() < self.small_model_frames

    @property
    def refinement_due(self) -> bool:
        """The model grew by ``global_growth_ratio`` since the last global refinement."""
        rec = self.reconstruction
        return rec is not None and \
            rec.num_reg_frames() >= self.global_growth_ratio * max(self._frames_at_global, 1)

    def refine_global(self) -> float:
        """Global refinement; returns its wall time in s (0 without a model). Blocks for
        about 1 s per 100 captures.

        A young model (under ``small_model_frames``) gets COLMAP's iterative global
        refinement (bundle adjustment, re-triangulation, track merging, filtering); when
        the filtering empties it, its geometry was degenerate (too short a baseline) and a
        re-map from every capture starts it afresh. A grown model gets a bundle adjustment
        of every registered capture and point with a Cauchy loss and nothing else: on our
        200-capture orbits re-triangulating and merging tracks made the final trajectory
        1.9x worse against the arm (1.59 vs 0.83 mm RMS after a Sim3)."""
        rec, mapper = self.reconstruction, self._mapper
        if rec is None or mapper is None:
            return 0.0
        t0 = time.perf_counter()
        o = self.options
        if self.is_small:
            n_points = rec.num_points3D()
            mapper.iterative_global_refinement(
                o.ba_global_max_refinements, o.ba_global_max_refinement_change,
                self._mapper_options, o.get_global_bundle_adjustment(), o.get_triangulation(),
                False)  # keep the model's frame: the live view and verdicts follow it
            if rec.num_points3D() < 0.5 * n_points:
                self._remap()
        else:
            ba = o.get_global_bundle_adjustment()
            ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
            ba.print_summary = False
            pycolmap.bundle_adjustment(rec, ba)
        rec = self.reconstruction
        assert rec is not None
        self._frames_at_global = rec.num_reg_frames()
        self.n_global_refinements += 1
        release_free_memory()
        return time.perf_counter() - t0

    def is_registered(self, frame: FrameRecord) -> bool:
        rec = self.reconstruction
        if rec is None or not rec.exists_image(frame.image_ids[0]):
            return False
        return bool(rec.image(frame.image_ids[0]).has_pose)

    # ---- internals -----------------------------------------------------------------------
    def _add_to_cache(self, frame: FrameRecord,
                      pairs: Iterable[tuple[int, int, pycolmap.TwoViewGeometry]]) -> None:
        if not self._rig_added:
            self.cache.add_rig(self.db.db.read_rig(self.db.rig_id))
            for camera in self.db.cameras:
                self.cache.add_camera(camera)
            self._rig_added = True
        self.cache.add_frame(self.db.db.read_frame(frame.frame_id))
        for camera, image_id in zip(self.db.cameras, frame.image_ids, strict=True):
            image = pycolmap.Image(
                name=f"{frame.name}_{image_id}",
                keypoints=self.db.features[image_id].keypoints_px.astype(np.float64),
                camera_id=camera.camera_id, image_id=image_id)
            image.frame_id = frame.frame_id
            self.cache.add_image(image)
        graph = self.cache.correspondence_graph
        for a, b, geometry in pairs:
            if len(geometry.inlier_matches) >= self.options.min_num_matches:
                graph.add_two_view_geometry(a, b, geometry)

    def _bootstrap(self) -> bool:
        """While there is no model: COLMAP's pipeline (initial pair, then every capture)."""
        if len(self.db.frames) < 2:
            return False
        rec = self._run_pipeline()
        if rec is None:
            return False
        self._adopt(rec)
        return True

    def _run_pipeline(self) -> pycolmap.Reconstruction | None:
        manager = pycolmap.ReconstructionManager()
        pycolmap.IncrementalPipeline(self.options, self.cache, manager).run()
        if manager.size() == 0:
            return None
        return manager.get(max(range(manager.size()),
                               key=lambda i: manager.get(i).num_reg_frames()))

    def _adopt(self, rec: pycolmap.Reconstruction) -> None:
        self.reconstruction = rec
        self._mapper = pycolmap.IncrementalMapper(self.cache)
        self._mapper.begin_reconstruction(rec)
        self._frames_at_global = rec.num_reg_frames()
        self._pending = [f for f in self.db.frames[-self.pending_window:]
                         if not self.is_registered(f)]

    def _register(self, frame: FrameRecord) -> bool:
        mapper = self._mapper
        assert mapper is not None
        ref = frame.image_ids[0]
        if not mapper.register_next_image(self._mapper_options, ref):
            return False
        o = self.options
        for image_id in frame.image_ids:
            mapper.triangulate_image(o.get_triangulation(), image_id)
        mapper.iterative_local_refinement(
            self.local_refinements, o.ba_local_max_refinement_change,
            self._mapper_options, o.get_local_bundle_adjustment(), o.get_triangulation(), ref)
        release_free_memory()
        return True

    def _retry_pending(self) -> int:
        placed = [f for f in self._pending if self._register(f)]
        self._pending = [f for f in self._pending if f not in placed]
        return len(placed)

    def _remap(self) -> bool:
        """Re-map every capture; keep that model if it registers more captures (or as many,
        with more points)."""
        rec = self._run_pipeline()
        current = self.reconstruction
        if rec is None or current is None or (rec.num_reg_frames(), rec.num_points3D()) <= (
                current.num_reg_frames(), current.num_points3D()):
            return False
        self._adopt(rec)
        return True
