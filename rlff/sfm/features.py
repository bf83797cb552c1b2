"""2-D features for COLMAP from light fields: RLFF characteristic points or SIFT.

Four feeding methods (Tsai et al., RA-L 2021):

* ``rlff-mono``: each RLFF becomes its two characteristic points ``(px, py, pz1)`` (front end
  of the interval of Sturm) and ``(px, py, pz2)`` (back end) projected into the central view's
  pinhole camera; a Lambertian RLFF (``pz1 == pz2``) becomes one point.
* ``rlff-stereo``: the same points projected into two views of the central view row, left and
  right of the centre (a stereo rig with the light field's own, known baseline).
* ``sift-mono`` / ``sift-stereo``: OpenCV SIFT on the central view / on the two views.

Conventions: RLFF points are metres in the light field's ray frame (that of ``lf.H``, OpenCV
axes); keypoints handed to COLMAP use COLMAP's pixel convention (centre of the upper-left
pixel at (0.5, 0.5)), i.e. 0-based index coordinates + 0.5; descriptors use COLMAP's SIFT
``uint8`` scaling (``round(512 * d)`` clipped to 255 of an L2-unit RootSIFT vector).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Protocol

import cv2
import numpy as np

from rlff.lightfield import LightField

METHODS: tuple[str, ...] = ("rlff-mono", "rlff-stereo", "sift-mono", "sift-stereo", "rlff-hybrid")

END_FRONT = 0  #: characteristic point at pz1 (near end of the interval of Sturm)
END_BACK = 1  #: characteristic point at pz2 (far end)
END_SINGLE = 2  #: Lambertian RLFF (zero-length interval): one point
END_NONE = 3  #: conventional 2-D feature (SIFT)


class SfmFeatureError(ValueError):
    """Features or cameras cannot be built from the given light field / RLFF set."""


class RLFFLike(Protocol):
    """The fields of ``rlff.features.RLFFSet`` that SfM uses (equal-length arrays)."""

    px: np.ndarray
    py: np.ndarray
    pz1: np.ndarray
    pz2: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class PinholeView:
    """Pinhole model of one sub-aperture view.

    ``K`` maps normalised coordinates to 0-based pixel indices (pixel centres at integers);
    ``centre_m`` is the view's centre of projection in the light field's ray frame; its axes
    are those of the ray frame. ``view_ji`` is the (row, column) of the view.
    """

    K: np.ndarray
    centre_m: np.ndarray
    width_px: int
    height_px: int
    view_ji: tuple[int, int]

    def colmap_params(self) -> list[float]:
        """COLMAP ``PINHOLE`` parameters ``fx, fy, cx, cy`` in COLMAP's pixel convention."""
        return [float(self.K[0, 0]), float(self.K[1, 1]),
                float(self.K[0, 2]) + 0.5, float(self.K[1, 2]) + 0.5]

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) ray-frame points; returns ((N, 2) COLMAP pixels, (N,) valid mask).

        Valid means in front of the view (z > 0) and inside the image.
        """
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3) - self.centre_m
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p @ self.K.T)[:, :2] / z[:, None] + 0.5
        ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= self.width_px)
        ok &= (uv[:, 1] >= 0) & (uv[:, 1] <= self.height_px)
        return uv, ok


@dataclass(frozen=True)
class ViewFeatures:
    """Features of one image for COLMAP.

    ``keypoints_px`` (N, 2) COLMAP pixels, ``descriptors`` (N, 128) uint8, ``ends`` (N,) one of
    END_* per keypoint, ``source_index`` (N,) index of the RLFF / SIFT keypoint it came from.
    """

    keypoints_px: np.ndarray
    descriptors: np.ndarray
    ends: np.ndarray
    source_index: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.keypoints_px)
        if self.descriptors.shape != (n, 128) or self.descriptors.dtype != np.uint8:
            raise SfmFeatureError(
                f"descriptors must be ({n}, 128) uint8, got {self.descriptors.shape} "
                f"{self.descriptors.dtype}")
        if self.keypoints_px.shape != (n, 2) or len(self.ends) != n or len(
                self.source_index) != n:
            raise SfmFeatureError("keypoints, ends and source_index lengths differ")

    @property
    def n(self) -> int:
        return len(self.keypoints_px)


@dataclass(frozen=True)
class FrameFeatures:
    """All images of one capture: one view (mono) or a left/right pair (stereo).

    ``central`` is the central view's pinhole camera; the SfM camera pose of the capture is
    reported for it. ``views[0]`` / ``cameras[0]`` is the rig's reference sensor.
    """

    method: str
    views: tuple[ViewFeatures, ...]
    cameras: tuple[PinholeView, ...]
    central: PinholeView

    @property
    def is_rlff(self) -> bool:
        return self.method.startswith("rlff")


def view_camera(lf: LightField, j: int, i: int) -> PinholeView:
    """Pinhole camera of view (j, i) derived from ``lf.H`` (raises SfmFeatureError).

    Normalised coordinates of the view are affine in (k, l): ``x = u / D``; the centre of
    projection is the depth where the view's rays cross (``s`` independent of k).
    """
    h, d = lf.H, lf.D
    a = np.array([[h[2, 2], h[2, 3], h[2, 0] * i + h[2, 1] * j + h[2, 4]],
                  [h[3, 2], h[3, 3], h[3, 0] * i + h[3, 1] * j + h[3, 4]],
                  [0.0, 0.0, d]]) / d
    if a[0, 0] <= 0 or a[1, 1] <= 0:
        raise SfmFeatureError(
            f"H gives non-positive pixel pitch in direction (H[2,2]={h[2, 2]}, H[3,3]="
            f"{h[3, 3]}); expected OpenCV axes with k, l increasing along x, y")
    K = np.linalg.inv(a)
    z_c = -d * 0.5 * (h[0, 2] / h[2, 2] + h[1, 3] / h[3, 3])
    s = h[0, 0] * i + h[0, 1] * j + h[0, 4] + (h[2, 0] * i + h[2, 1] * j + h[2, 4]) * z_c / d
    t = h[1, 0] * i + h[1, 1] * j + h[1, 4] + (h[3, 0] * i + h[3, 1] * j + h[3, 4]) * z_c / d
    return PinholeView(K, np.array([s, t, z_c]), lf.n_pixel_cols, lf.n_pixel_rows, (j, i))


def central_camera(lf: LightField) -> PinholeView:
    """Pinhole camera of the central view."""
    return view_camera(lf, *lf.center)


def stereo_cameras(lf: LightField,
                   half_offset_views: int | None = None) -> tuple[PinholeView, PinholeView]:
    """(left, right) views of the central row at ``i0 -/+ half_offset_views``.

    Default offset: one view in from the outermost (the outer views are usually vignetted).
    """
    j0, i0 = lf.center
    d = max(1, (lf.n_view_cols - 1) // 2 - 1) if half_offset_views is None else half_offset_views
    if d < 1 or i0 - d < 0 or i0 + d >= lf.n_view_cols:
        raise SfmFeatureError(
            f"stereo offset {d} views does not fit {lf.n_view_cols} view columns")
    return view_camera(lf, j0, i0 - d), view_camera(lf, j0, i0 + d)


def rootsift_to_colmap(descriptors: np.ndarray) -> np.ndarray:
    """(N, 128) float RootSIFT (any scale) -> COLMAP uint8 (``round(512 * d)``, clip 255)."""
    d = np.asarray(descriptors, dtype=np.float64).reshape(-1, 128)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(norm > 0, norm, 1.0)
    return np.clip(np.round(512.0 * d), 0, 255).astype(np.uint8)


def sift_to_rootsift(descriptors: np.ndarray) -> np.ndarray:
    """Raw SIFT (N, 128) -> RootSIFT (L1-normalise, square root; L2-unit)."""
    d = np.maximum(np.asarray(descriptors, dtype=np.float64).reshape(-1, 128), 0.0)
    l1 = d.sum(axis=1, keepdims=True)
    return np.sqrt(d / np.where(l1 > 0, l1, 1.0))


def characteristic_points(rlff: RLFFLike, lambertian_tol_m: float = 1e-6
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """((M, 3) points m, (M,) END_* labels, (M,) RLFF index) of an RLFF set."""
    px, py = np.asarray(rlff.px, float), np.asarray(rlff.py, float)
    z1, z2 = np.asarray(rlff.pz1, float), np.asarray(rlff.pz2, float)
    n = len(px)
    if not (len(py) == len(z1) == len(z2) == len(rlff.descriptors) == n):
        raise SfmFeatureError("RLFF arrays px, py, pz1, pz2, descriptors differ in length")
    single = np.abs(z2 - z1) <= lambertian_tol_m
    idx = np.arange(n)
    front = np.column_stack([px, py, z1])
    back = np.column_stack([px, py, z2])[~single]
    ends = np.concatenate([np.where(single, END_SINGLE, END_FRONT),
                           np.full(len(back), END_BACK)]).astype(np.int8)
    return np.vstack([front, back]), ends, np.concatenate([idx, idx[~single]])


def rlff_view_features(rlff: RLFFLike, camera: PinholeView,
                       lambertian_tol_m: float = 1e-6) -> ViewFeatures:
    """Characteristic points of ``rlff`` projected into ``camera`` (points outside dropped)."""
    pts, ends, src = characteristic_points(rlff, lambertian_tol_m)
    uv, ok = camera.project(pts)
    desc = rootsift_to_colmap(np.asarray(rlff.descriptors))
    return ViewFeatures(uv[ok], desc[src[ok]], ends[ok], src[ok])


#: value range of light-field samples (``LightField.data``: white = 1; values above are kept
#: by decoders and simulators and are clipped here, never taken as a different scale)
LIGHTFIELD_RANGE: tuple[float, float] = (0.0, 1.0)


def to_uint8(image: np.ndarray, value_range: tuple[float, float]) -> np.ndarray:
    """Grey or RGB image -> uint8 grey, mapping ``value_range`` (lo, hi) to 0..255, clipped.

    The range is declared by the caller, never guessed from the data: a [0, 1] image whose
    values reach 1.01 is still a [0, 1] image. Raises SfmFeatureError for an empty range.
    """
    lo, hi = float(value_range[0]), float(value_range[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise SfmFeatureError(f"value_range {value_range} must be finite with hi > lo")
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3:
        img = img[..., :3] @ np.array([0.299, 0.587, 0.114]) if img.shape[2] >= 3 else img[..., 0]
    return np.clip(np.round((img - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)


def sift_view_features(image: np.ndarray, max_features: int = 8000,
                       contrast_threshold: float = 0.02,
                       value_range: tuple[float, float] = LIGHTFIELD_RANGE) -> ViewFeatures:
    """OpenCV SIFT on one view (grey or RGB; ``value_range`` maps to 0..255, e.g. (0, 255)
    for 8-bit data; raises SfmFeatureError for an empty range)."""
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(to_uint8(image, value_range), None)
    if desc is None or len(kps) == 0:
        return ViewFeatures(np.zeros((0, 2)), np.zeros((0, 128), np.uint8),
                            np.zeros(0, np.int8), np.zeros(0, np.int64))
    uv = np.array([kp.pt for kp in kps], dtype=np.float64) + 0.5
    n = len(kps)
    return ViewFeatures(uv, rootsift_to_colmap(sift_to_rootsift(desc)),
                        np.full(n, END_NONE, np.int8), np.arange(n))


REFRACTED_HANDLING = ("ends", "drop", "observed")


def _fields(rlff: RLFFLike, keep: np.ndarray | None = None) -> dict[str, np.ndarray]:
    names = ("px", "py", "pz1", "pz2", "descriptors", "k", "l", "refracted")
    out = {n: np.array(getattr(rlff, n)) for n in names if hasattr(rlff, n)}
    return out if keep is None else {n: v[keep] for n, v in out.items()}


def _on_observed_ray(f: dict[str, np.ndarray], central: PinholeView, which: np.ndarray) -> None:
    """Move features ``which`` onto the central-view ray through their pixel (k, l), at the
    mid depth (Pz1 + Pz2) / 2, as one point (pz1 = pz2); in place."""
    z = 0.5 * (f["pz1"] + f["pz2"]) - central.centre_m[2]
    ray = np.linalg.inv(central.K) @ np.vstack([f["k"], f["l"], np.ones(len(z))])  # 0-based px
    f["px"] = np.where(which, central.centre_m[0] + ray[0] * z, f["px"])
    f["py"] = np.where(which, central.centre_m[1] + ray[1] * z, f["py"])
    mid = z + central.centre_m[2]
    f["pz1"] = np.where(which, mid, f["pz1"])
    f["pz2"] = np.where(which, mid, f["pz2"])


def refracted_as(rlff: RLFFLike, central: PinholeView, how: str) -> RLFFLike:
    """The RLFF set as it enters SfM.

    Lambertian RLFFs (``refracted`` False) become one point on the central-view ray through the
    pixel where the feature is seen, at their depth: in the central view exactly the detected
    keypoint (not a projection of the noisy depth estimate), one keypoint per feature (the fit
    leaves Pz1 and Pz2 slightly apart; projected separately they were two keypoints with one
    descriptor at two wrong pixels). Refracted RLFFs: ``ends`` (the paper's method) both
    characteristic points (Pz1 and Pz2 ends); ``drop`` left out; ``observed`` one point on the
    ray where seen, at the mid depth. Sets without ``refracted``, ``k``, ``l`` (e.g. synthetic
    ones) are returned as they are.
    """
    if how not in REFRACTED_HANDLING:
        raise SfmFeatureError(f"refracted handling {how!r}: choose one of {REFRACTED_HANDLING}")
    if not all(hasattr(rlff, n) for n in ("refracted", "k", "l")):
        return rlff
    refracted = np.asarray(rlff.refracted, bool)  # type: ignore[attr-defined]
    f = _fields(rlff, ~refracted if how == "drop" else None)
    r = f["refracted"].astype(bool)
    _on_observed_ray(f, central, ~r | (r & (how == "observed")))
    return SimpleNamespace(**f)  # type: ignore[return-value]


def hybrid_view_features(lf: LightField, rlff: RLFFLike, central: PinholeView,
                         refracted: str = "drop", exclusion_frac: float = 0.05,
                         max_sift_features: int = 8000,
                         value_range: tuple[float, float] = LIGHTFIELD_RANGE,
                         min_lambertian_fraction: float = 0.25) -> ViewFeatures:
    """``rlff-hybrid``: SIFT of the central view where it is Lambertian, plus the refracted
    RLFFs as ``refracted`` says (:func:`refracted_as`; ``drop`` = none).

    SIFT keypoints closer than ``exclusion_frac`` x image width to a refracted RLFF are removed
    (refraction covers regions, so SIFT points next to a refracted feature are refracted too)
    -- unless fewer than ``min_lambertian_fraction`` of them would remain: then the refractor
    covers (nearly) the whole view, acts like part of the camera's optics, and all SIFT
    keypoints are kept (a mostly refracted view has too little else to register on).
    """
    sift = sift_view_features(lf.gray().view(*central.view_ji), max_sift_features,
                              value_range=value_range)
    is_refr = np.asarray(getattr(rlff, "refracted", np.zeros(len(rlff.px), bool)), bool)
    keep = np.ones(sift.n, bool)
    if is_refr.any() and sift.n and hasattr(rlff, "k"):
        kl = np.column_stack([np.asarray(rlff.k)[is_refr],  # type: ignore[attr-defined]
                              np.asarray(rlff.l)[is_refr]]) + 0.5  # type: ignore[attr-defined]
        d2 = np.sum((sift.keypoints_px[:, None, :] - kl[None, :, :]) ** 2, axis=2)
        keep = d2.min(axis=1) > (exclusion_frac * central.width_px) ** 2
        if np.count_nonzero(keep) < min_lambertian_fraction * sift.n:
            keep = np.ones(sift.n, bool)
    parts = [ViewFeatures(sift.keypoints_px[keep], sift.descriptors[keep], sift.ends[keep],
                          sift.source_index[keep])]
    if refracted != "drop" and is_refr.any():
        only = SimpleNamespace(**_fields(rlff, is_refr))
        parts.append(rlff_view_features(refracted_as(only, central, refracted), central))
    return ViewFeatures(np.vstack([p.keypoints_px for p in parts]),
                        np.vstack([p.descriptors for p in parts]),
                        np.concatenate([p.ends for p in parts]).astype(np.int8),
                        np.concatenate([p.source_index for p in parts]))


def frame_features(lf: LightField, method: str, rlff: RLFFLike | None = None,
                   stereo_half_offset_views: int | None = None,
                   max_sift_features: int = 8000, refracted: str = "ends",
                   value_range: tuple[float, float] = LIGHTFIELD_RANGE) -> FrameFeatures:
    """Features of one capture for ``method`` in METHODS (``rlff`` needed for rlff-*);
    ``refracted``: how refracted RLFFs enter (:func:`refracted_as`); ``value_range``: the
    range of ``lf.data`` that maps to black..white for SIFT (declared, never guessed).
    Raises SfmFeatureError for an unknown method or a missing RLFF set."""
    if method not in METHODS:
        raise SfmFeatureError(f"unknown SfM method {method!r}; choose one of {METHODS}")
    central = central_camera(lf)
    cams: Sequence[PinholeView]
    cams = (central,) if not method.endswith("stereo") else stereo_cameras(
        lf, stereo_half_offset_views)
    if method.startswith("rlff") and rlff is None:
        raise SfmFeatureError(f"method {method!r} needs the light field's RLFF set")
    if method == "rlff-hybrid":
        views: tuple[ViewFeatures, ...] = (hybrid_view_features(
            lf, rlff, central, refracted, max_sift_features=max_sift_features,  # type: ignore[arg-type]
            value_range=value_range),)
    elif method.startswith("rlff"):
        moved = refracted_as(rlff, central, refracted)  # type: ignore[arg-type]
        views = tuple(rlff_view_features(moved, c) for c in cams)
    else:
        g = lf.gray()
        views = tuple(sift_view_features(g.view(*c.view_ji), max_sift_features,
                                         value_range=value_range) for c in cams)
    return FrameFeatures(method, views, tuple(cams), central)
