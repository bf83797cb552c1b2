"""The simulated scene's config section (``scene:``) and the geometry helpers its objects share.

All positions are in the robot base frame (metres). :class:`SceneSettings` is the pydantic model
of the ``scene:`` section of a session config; :meth:`sim.world.objects.Scene.from_settings`
turns it into surfaces the ray caster (:mod:`sim.world.render`) intersects. Opaque surfaces are
Lambertian with a seeded procedural texture (:mod:`sim.world.textures`: blobs, noise or
checker); refractive objects are built by :mod:`sim.world.optics`.

The default ``SceneSettings()`` is a table-top demo: a textured plane on the table (z = 0),
the camera 0.6 m above it looking straight down (``nominal_camera``) and a toric (astigmatic)
thin lens half-way between.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from drivers.settings import PoseSpec, StrictModel
from sim.world.board import BoardSettings
from sim.world.lenslet import LensletSettings
from sim.world.textures import TextureSettings
from sim.world.true_optics import TrueOpticsSettings

Vec3 = tuple[float, float, float]
T_EPS = 1e-9  # smallest accepted ray parameter, m


class SceneError(ValueError):
    """The scene description is geometrically impossible (zero-length normal, ...)."""


def dot3(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot products of the vectors ``a`` (3, N) with one 3-vector ``v`` -> (N,).

    Geometry kernels store N vectors as (3, N) ("structure of arrays"): each coordinate row is
    contiguous, which is ~5x faster than column slices of (N, 3) and avoids tall-skinny BLAS
    calls (slow, and they oversubscribe threads)."""
    return a[0] * v[0] + a[1] * v[1] + a[2] * v[2]


def plane_hit(o: np.ndarray, d: np.ndarray, c_ne: tuple[float, float, float],
              normal: np.ndarray, e1: np.ndarray, e2: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays ``o + t d`` ((3, N) each) against the plane through a centre whose (n, e1, e2)
    coordinates are ``c_ne``: ray parameter t (N,) and in-plane offsets (x1, x2) from the
    centre. Call inside ``np.errstate(divide="ignore", invalid="ignore")``."""
    t = (c_ne[0] - dot3(o, normal)) / dot3(d, normal)
    x1 = dot3(o, e1) + t * dot3(d, e1)
    x1 -= c_ne[1]
    x2 = dot3(o, e2) + t * dot3(d, e2)
    x2 -= c_ne[2]
    return t, x1, x2


class PlanarSurface:
    """Mixin of surfaces lying on the plane through ``center`` spanned by ``e1``, ``e2``
    (unit ``normal``); the dataclass using it declares those fields."""

    center: np.ndarray
    normal: np.ndarray
    e1: np.ndarray
    e2: np.ndarray

    def __post_init__(self) -> None:
        self._c = (float(self.center @ self.normal), float(self.center @ self.e1),
                   float(self.center @ self.e2))  # centre in (n, e1, e2) coordinates

    def _plane_hit(self, o: np.ndarray, d: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return plane_hit(o, d, self._c, self.normal, self.e1, self.e2)


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products of matching vectors of two (3, N) arrays -> (N,)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def unit(v: Vec3 | np.ndarray, name: str = "vector") -> np.ndarray:
    """Normalised copy of ``v``; raises :class:`SceneError` for a (near) zero vector."""
    a = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise SceneError(f"{name} {tuple(a)} has zero length; give a non-zero direction")
    return a / n


def plane_axes(normal: np.ndarray, x_hint: Vec3 | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane axes (e1, e2) with e1 = ``x_hint`` projected into the plane, e2 = e1 x normal.

    With the normal facing a camera whose x axis is ``x_hint``, e1 and e2 are the camera's
    x (right) and y (down) axes. Raises :class:`SceneError` if the hint is parallel to normal.
    """
    h = np.asarray(x_hint, dtype=float)
    e1 = h - normal * float(h @ normal)
    if np.linalg.norm(e1) < 1e-9:
        raise SceneError(f"x_hint {tuple(h)} is parallel to the normal {tuple(normal)}; "
                         "choose an in-plane texture direction")
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(e1, normal)


# ---- settings -------------------------------------------------------------------------------
class PlaneSettings(StrictModel):
    """A finite textured rectangle (Lambertian background)."""

    center_m: Vec3 = (0.4, 0.0, 0.0)
    normal: Vec3 = (0.0, 0.0, 1.0)
    x_hint: Vec3 = Field((1.0, 0.0, 0.0), description="in-plane texture x direction")
    size_m: tuple[float, float] = Field((1.2, 1.2), description="extent along e1, e2 in m")
    texture: TextureSettings = Field(default_factory=TextureSettings)

    @model_validator(mode="after")
    def _positive(self) -> PlaneSettings:
        if min(self.size_m) <= 0:
            raise ValueError(f"plane size_m {self.size_m} must be positive")
        unit(self.normal, "plane normal")
        return self


class BoxSettings(StrictModel):
    """Axis-aligned (in its own frame) textured box; ``rpy_deg`` rotates it about its centre."""

    kind: Literal["box"] = "box"
    center_m: Vec3
    size_m: Vec3 = Field(..., description="edge lengths along the box axes, m")
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    texture: TextureSettings = Field(default_factory=TextureSettings)

    @model_validator(mode="after")
    def _positive(self) -> BoxSettings:
        if min(self.size_m) <= 0:
            raise ValueError(f"box size_m {self.size_m} must be positive")
        return self


class SphereSettings(StrictModel):
    """Textured opaque sphere."""

    kind: Literal["sphere"] = "sphere"
    center_m: Vec3
    radius_m: float = Field(..., gt=0)
    texture: TextureSettings = Field(default_factory=TextureSettings)


class ToricLensSettings(StrictModel):
    """Thin paraxial toric (astigmatic) lens: focal length ``f1_m`` along the meridian at
    ``axis_deg`` from the lens x axis (``x_hint`` projected into the lens plane), ``f2_m``
    perpendicular to it. Negative focal lengths diverge. Circular aperture."""

    kind: Literal["toric_lens"] = "toric_lens"
    center_m: Vec3 = (0.4, 0.0, 0.3)
    normal: Vec3 = (0.0, 0.0, 1.0)
    x_hint: Vec3 = (1.0, 0.0, 0.0)
    f1_m: float = 0.5
    f2_m: float = 1.0
    axis_deg: float = 30.0
    aperture_radius_m: float = Field(0.05, gt=0)
    transmittance: float = Field(0.95, gt=0, le=1)

    @model_validator(mode="after")
    def _focal(self) -> ToricLensSettings:
        if self.f1_m == 0 or self.f2_m == 0:
            raise ValueError("toric lens focal lengths must be non-zero (use a large value "
                             "for a flat meridian)")
        unit(self.normal, "lens normal")
        return self


class GlassSphereSettings(StrictModel):
    """Solid glass ball refracted with Snell's law at both surfaces."""

    kind: Literal["sphere"] = "sphere"
    center_m: Vec3
    radius_m: float = Field(..., gt=0)
    ior: float = Field(1.5, gt=1.0, le=4.0, description="index of refraction")
    transmittance: float = Field(0.95, gt=0, le=1)


class GlassCylinderSettings(StrictModel):
    """Solid glass cylinder with flat end caps, refracted with Snell's law."""

    kind: Literal["cylinder"] = "cylinder"
    center_m: Vec3
    axis: Vec3 = (0.0, 1.0, 0.0)
    radius_m: float = Field(..., gt=0)
    length_m: float = Field(..., gt=0)
    ior: float = Field(1.5, gt=1.0, le=4.0)
    transmittance: float = Field(0.95, gt=0, le=1)

    @model_validator(mode="after")
    def _axis(self) -> GlassCylinderSettings:
        unit(self.axis, "cylinder axis")
        return self


LambertianSettings = Annotated[BoxSettings | SphereSettings, Field(discriminator="kind")]
RefractiveSettings = Annotated[ToricLensSettings | GlassSphereSettings | GlassCylinderSettings,
                               Field(discriminator="kind")]


class SimCameraModel(StrictModel):
    """The simulated light-field camera: views x pixels, view baseline and field of view.

    Builds ``H`` (see :meth:`intrinsics`) of a grid of parallel pinhole views: view (i, j)
    sits at s = baseline (i - ic), t = baseline (j - jc) on z = 0, and pixel (k, l) looks along
    (u, v)/D = pitch (k - kc, l - lc) with pitch = 2 tan(fov_x / 2) / K.
    """

    n_views: tuple[Annotated[int, Field(ge=1, le=64)], Annotated[int, Field(ge=1, le=64)]] = \
        Field((9, 9), description="(J, I) view rows, columns")
    n_pixels: tuple[Annotated[int, Field(ge=1, le=8192)], Annotated[int, Field(ge=1, le=8192)]] \
        = Field((96, 128), description="(L, K) pixel rows, columns")
    fov_x_deg: float = Field(40.0, gt=1, lt=150)
    baseline_m: float = Field(1.0e-3, gt=0, le=0.1, description="spacing of adjacent views")
    plane_separation_m: float = Field(1.0, gt=0, description="D of the two-plane rays")
    supersampling: int = Field(1, ge=1, le=8, description="n x n sub-pixel rays per sample")

    @model_validator(mode="after")
    def _sizes(self) -> SimCameraModel:
        if min(self.n_views) < 1 or min(self.n_pixels) < 2:
            raise ValueError(f"n_views {self.n_views} must be >= 1 and n_pixels "
                             f"{self.n_pixels} >= 2")
        return self

    def intrinsics(self) -> np.ndarray:
        """5x5 ``H`` mapping 0-based [i, j, k, l, 1] to [s, t, u, v, 1] (s, t, u, v in m)."""
        (J, I), (L, K) = self.n_views, self.n_pixels
        b, D = self.baseline_m, self.plane_separation_m
        pitch = 2.0 * math.tan(math.radians(self.fov_x_deg) / 2.0) / K
        h = np.eye(5)
        h[0, 0], h[0, 4] = b, -b * (I - 1) / 2.0
        h[1, 1], h[1, 4] = b, -b * (J - 1) / 2.0
        h[2, 2], h[2, 4] = D * pitch, -D * pitch * (K - 1) / 2.0
        h[3, 3], h[3, 4] = D * pitch, -D * pitch * (L - 1) / 2.0
        return h


class SceneSettings(StrictModel):
    """The ``scene:`` section of a session config (robot base frame, metres)."""

    seed: int = 7
    background_rgb: Vec3 = Field((0.08, 0.08, 0.1), description="radiance of rays that miss")
    planes: list[PlaneSettings] = Field(default_factory=lambda: [PlaneSettings()],
                                        max_length=64)
    lambertian_objects: list[LambertianSettings] = Field(default_factory=list, max_length=64)
    refractive_objects: list[RefractiveSettings] = Field(
        default_factory=lambda: [ToricLensSettings()], max_length=64)
    camera: SimCameraModel = Field(default_factory=SimCameraModel)
    nominal_camera: PoseSpec = Field(
        default_factory=lambda: PoseSpec(xyz_m=(0.4, 0.0, 0.6), rotvec_rad=(math.pi, 0.0, 0.0)),
        description="a camera pose (base frame) that sees the scene; for demos and tests")
    max_bounces: int = Field(8, ge=1, le=64, description="surface interactions per ray")
    boards: list[BoardSettings] = Field(
        default_factory=list, description="ChArUco calibration boards (sim/world/board.py)")
    true_optics: TrueOpticsSettings | None = Field(
        None, description="how the camera's real optics depart from the metadata model and "
        "the nominal camera-in-flange (sim/world/true_optics.py); None: they do not")
    lenslet: LensletSettings | None = Field(
        None, description="lenslet sensor model of LFR captures; None: its defaults with "
        "D_m = camera.plane_separation_m")

    @model_validator(mode="after")
    def _something(self) -> SceneSettings:
        if not self.planes and not self.lambertian_objects and not self.boards:
            raise ValueError("scene has no textured surface: add a plane, a lambertian object "
                             "or a board")
        for c in self.background_rgb:
            if not 0.0 <= c <= 1.0:
                raise ValueError(f"background_rgb {self.background_rgb} must lie in [0, 1]")
        if self.lenslet is not None and self.lenslet.D_m != self.camera.plane_separation_m:
            raise ValueError(f"lenslet.D_m={self.lenslet.D_m} must equal "
                             f"camera.plane_separation_m={self.camera.plane_separation_m}")
        return self
