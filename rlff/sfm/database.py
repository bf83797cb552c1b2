"""Writing captures into a COLMAP database: cameras, rig, frames, features, matches, priors.

One rig is created from the first capture: its reference sensor is ``views[0]`` (the central
view for mono, the left view for stereo), the right view is fixed at the light field's known
offset so a stereo reconstruction is metric. Cameras are ``PINHOLE`` with known intrinsics
(``has_prior_focal_length``), in COLMAP's pixel convention.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from rlff.geometry import Pose
from rlff.sfm.features import FrameFeatures, PinholeView, ViewFeatures


class SfmDatabaseError(RuntimeError):
    """The COLMAP database cannot accept the capture (e.g. different cameras)."""


@dataclass
class FrameRecord:
    """Database ids of one capture: ``image_ids`` per sensor (reference sensor first)."""

    name: str
    frame_id: int
    image_ids: tuple[int, ...]
    features: FrameFeatures


@dataclass
class SfmDatabase:
    """A COLMAP database being filled capture by capture (``path`` is created / opened)."""

    path: Path
    db: pycolmap.Database = field(init=False)
    camera_ids: tuple[int, ...] = field(default=(), init=False)
    cameras: tuple[pycolmap.Camera, ...] = field(default=(), init=False)
    rig_id: int = field(default=-1, init=False)
    frames: list[FrameRecord] = field(default_factory=list, init=False)
    features: dict[int, ViewFeatures] = field(default_factory=dict, init=False)
    _pinholes: tuple[PinholeView, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.db = pycolmap.Database.open(str(self.path))

    def close(self) -> None:
        self.db.close()

    # ---- rig -----------------------------------------------------------------------------
    def _ensure_rig(self, ff: FrameFeatures) -> None:
        if self.rig_id >= 0:
            if len(ff.cameras) != len(self._pinholes) or any(
                    not np.allclose(a.K, b.K, rtol=1e-6, atol=1e-6) or a.view_ji != b.view_ji
                    for a, b in zip(ff.cameras, self._pinholes, strict=True)):
                raise SfmDatabaseError(
                    "capture cameras differ from the first capture's; one SfM run needs one "
                    "light-field camera calibration and one method")
            return
        cams, ids = [], []
        for pin in ff.cameras:
            cam = pycolmap.Camera(model="PINHOLE", width=pin.width_px, height=pin.height_px,
                                  params=pin.colmap_params())
            cam.has_prior_focal_length = True
            ids.append(self.db.write_camera(cam))
            cam.camera_id = ids[-1]
            cams.append(cam)
        rig = pycolmap.Rig()
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, ids[0]))
        ref = ff.cameras[0]
        for pin, cid in zip(ff.cameras[1:], ids[1:], strict=True):
            # p_sensor = p_lf - c_sensor = p_ref + (c_ref - c_sensor); axes are shared
            offset = ref.centre_m - pin.centre_m
            rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid),
                           pycolmap.Rigid3d(pycolmap.Rotation3d(), offset))
        self.rig_id = self.db.write_rig(rig)
        self.camera_ids, self.cameras, self._pinholes = tuple(ids), tuple(cams), ff.cameras

    # ---- frames --------------------------------------------------------------------------
    def add_frame(self, ff: FrameFeatures, name: str,
                  world_from_central: Pose | None = None,
                  prior_sigma_m: float = 0.005, write_descriptors: bool = False) -> FrameRecord:
        """Write one capture (images, frame, keypoints; optional descriptors and position prior).

        ``world_from_central`` (e.g. from the arm) gives a position prior for the reference
        sensor's centre with isotropic standard deviation ``prior_sigma_m``.
        """
        self._ensure_rig(ff)
        frame = pycolmap.Frame()
        frame.rig_id = self.rig_id
        image_ids = []
        for s, (cid, view) in enumerate(zip(self.camera_ids, ff.views, strict=True)):
            iid = self.db.write_image(pycolmap.Image(name=f"{name}_s{s}", camera_id=cid))
            self.db.write_keypoints(iid, view.keypoints_px.astype(np.float32))
            if write_descriptors:
                self.db.write_descriptors(iid, pycolmap.FeatureDescriptors(
                    pycolmap.FeatureExtractorType.SIFT, view.descriptors))
            frame.add_data_id(pycolmap.data_t(
                pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid), iid))
            self.features[iid] = view
            image_ids.append(iid)
        frame_id = self.db.write_frame(frame)
        if world_from_central is not None:
            ref_in_central = ff.cameras[0].centre_m - ff.central.centre_m
            prior = pycolmap.PosePrior()
            prior.corr_data_id = pycolmap.data_t(
                pycolmap.sensor_t(pycolmap.SensorType.CAMERA, self.camera_ids[0]), image_ids[0])
            prior.position = world_from_central.apply(ref_in_central)
            prior.position_covariance = np.eye(3) * prior_sigma_m ** 2
            prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
            self.db.write_pose_prior(prior)
        rec = FrameRecord(name, frame_id, tuple(image_ids), ff)
        self.frames.append(rec)
        return rec

    def camera_of(self, image_id: int) -> pycolmap.Camera:
        """The COLMAP camera of a written image."""
        for rec in self.frames:
            if image_id in rec.image_ids:
                return self.cameras[rec.image_ids.index(image_id)]
        raise KeyError(f"image {image_id} not in this database")

    def write_pair(self, image_id1: int, image_id2: int, matches: np.ndarray,
                   geometry: pycolmap.TwoViewGeometry | None) -> None:
        """Store putative ``matches`` and (if given) the verified two-view geometry."""
        self.db.write_matches(image_id1, image_id2, np.asarray(matches, np.uint32))
        if geometry is not None:
            self.db.write_two_view_geometry(image_id1, image_id2, geometry)
