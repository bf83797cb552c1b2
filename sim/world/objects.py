"""The runtime scene: textured Lambertian planes and solids, and the :class:`Scene` that
assembles them with the refractive objects of :mod:`sim.world.optics` from :class:`SceneSettings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.settings import PoseSpec
from rlff.geometry import Pose
from sim.world.optics import RefractiveObject, build_refractive
from sim.world.scene import (
    T_EPS,
    BoxSettings,
    PlanarSurface,
    SceneSettings,
    dot3,
    plane_axes,
    unit,
)
from sim.world.textures import make_texture, sample_texture


# ---- runtime surfaces -----------------------------------------------------------------------
@dataclass
class TexturedPlane(PlanarSurface):
    """Finite Lambertian rectangle; texel (x, y) = ((p - c)·e1 + w/2, (p - c)·e2 + h/2) * tpm."""

    center: np.ndarray
    normal: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    half_size_m: tuple[float, float]
    texture: np.ndarray
    texels_per_m: float
    name: str = "plane"
    opaque: bool = field(default=True, init=False)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Ray parameter (N,) of the hit (inf for a miss) for rays o + t d, (3, N) each."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t, x1, x2 = self._plane_hit(o, d)
            ok = (t > T_EPS) & (np.abs(x1) <= self.half_size_m[0])
            ok &= np.abs(x2) <= self.half_size_m[1]
        return np.where(ok, t, np.inf)

    def shade(self, p: np.ndarray) -> np.ndarray:
        """Radiance (N, 3) of surface points (3, N)."""
        x = (dot3(p, self.e1) - (self._c[1] - self.half_size_m[0])) * self.texels_per_m - 0.5
        y = (dot3(p, self.e2) - (self._c[2] - self.half_size_m[1])) * self.texels_per_m - 0.5
        return sample_texture(self.texture, x, y)


@dataclass
class TexturedSolid:
    """Lambertian box or sphere (convex), textured by tri-planar projection in its frame."""

    pose: Pose  # object frame in base frame
    half_extent_m: np.ndarray  # box half sizes, or (r, r, r) for a sphere
    is_sphere: bool
    texture: np.ndarray
    texels_per_m: float
    name: str = "solid"
    opaque: bool = field(default=True, init=False)

    def _local(self, p: np.ndarray, is_point: bool) -> list[np.ndarray]:
        """Object-frame coordinates (3 rows of (N,)) of points or directions (3, N)."""
        r = self.pose.rotation
        q = p - self.pose.translation_m[:, None].astype(p.dtype) if is_point else p
        return [dot3(q, r[:, k]) for k in range(3)]

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Ray parameter (N,) of the first hit from outside (inf for a miss); (3, N) rays."""
        ol, dl = self._local(o, True), self._local(d, False)
        if self.is_sphere:
            rad = float(self.half_extent_m[0])
            b = ol[0] * dl[0] + ol[1] * dl[1] + ol[2] * dl[2]
            a = dl[0] * dl[0] + dl[1] * dl[1] + dl[2] * dl[2]
            c = ol[0] * ol[0] + ol[1] * ol[1] + ol[2] * ol[2] - rad * rad
            disc = b * b - a * c
            with np.errstate(invalid="ignore"):
                t = (-b - np.sqrt(disc)) / a
            return np.where((disc >= 0) & (t > T_EPS), t, np.inf)
        t_near = np.full(o.shape[1], -np.inf, o.dtype)
        t_far = np.full(o.shape[1], np.inf, o.dtype)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                t1 = (-self.half_extent_m[k] - ol[k]) / dl[k]
                t2 = (self.half_extent_m[k] - ol[k]) / dl[k]
                t_near = np.fmax(t_near, np.minimum(t1, t2))  # fmax/fmin skip nan (0/0)
                t_far = np.fmin(t_far, np.maximum(t1, t2))
        return np.where((t_near <= t_far) & (t_near > T_EPS), t_near, np.inf)

    def shade(self, p: np.ndarray) -> np.ndarray:
        """Radiance (N, 3) of surface points (3, N): the face's two in-plane coordinates
        index the texture, faces offset from each other."""
        pl = np.stack(self._local(p, True))
        scaled = pl / np.maximum(self.half_extent_m, 1e-12)[:, None]
        axis = np.argmax(np.abs(scaled), axis=0)
        a_idx = np.where(axis == 0, 1, 0)
        b_idx = np.where(axis == 2, 1, 2)
        cols = np.arange(pl.shape[1])
        big = float(self.half_extent_m.max())
        a = pl[a_idx, cols] + big
        b = pl[b_idx, cols] + big + axis * 2.2 * big
        h, w = self.texture.shape[:2]
        x = np.mod(a * self.texels_per_m, w)
        y = np.mod(b * self.texels_per_m, h)
        return sample_texture(self.texture, x, y)


@dataclass
class Scene:
    """Runtime scene: opaque surfaces and refractive objects (see :mod:`sim.world.optics`)."""

    settings: SceneSettings
    opaque: list[TexturedPlane | TexturedSolid]
    refractive: list[RefractiveObject]

    @property
    def surfaces(self) -> list:
        """All surfaces in a fixed order: opaque first, then refractive."""
        return [*self.opaque, *self.refractive]

    @staticmethod
    def from_settings(settings: SceneSettings) -> Scene:
        """Build textures (seeded) and geometry. Raises :class:`SceneError` on bad geometry."""
        opaque: list[TexturedPlane | TexturedSolid] = []
        for n, ps in enumerate(settings.planes):
            normal = unit(ps.normal, "plane normal")
            e1, e2 = plane_axes(normal, ps.x_hint)
            seed = ps.texture.seed if ps.texture.seed is not None else settings.seed * 1000 + n
            tex = make_texture(ps.texture, ps.size_m, seed)
            opaque.append(TexturedPlane(np.asarray(ps.center_m, float), normal, e1, e2,
                                        (ps.size_m[0] / 2, ps.size_m[1] / 2), tex,
                                        tex.shape[1] / ps.size_m[0], name=f"plane{n}"))
        for n, bs in enumerate(settings.boards):
            normal = unit(bs.normal, "board normal")
            e1, e2 = plane_axes(normal, bs.x_hint)
            tex = bs.texture()
            w, h = bs.spec().size_m
            opaque.append(TexturedPlane(np.asarray(bs.center_m, float), normal, e1, e2,
                                        (w / 2, h / 2), tex, tex.shape[1] / w, name=f"board{n}"))
        for n, ob in enumerate(settings.lambertian_objects):
            seed = (ob.texture.seed if ob.texture.seed is not None
                    else settings.seed * 1000 + 500 + n)
            if isinstance(ob, BoxSettings):
                half = np.asarray(ob.size_m, float) / 2
                rot = PoseSpec(xyz_m=ob.center_m, rpy_deg=ob.rpy_deg).to_pose()
                is_sphere = False
            else:
                half = np.full(3, ob.radius_m)
                rot = Pose(np.asarray(ob.center_m, float), np.eye(3))
                is_sphere = True
            extent = float(2.2 * 3 * half.max())
            tex = make_texture(ob.texture, (extent, extent), seed)
            opaque.append(TexturedSolid(rot, half, is_sphere, tex, ob.texture.texels_per_m,
                                        name=f"{ob.kind}{n}"))
        refractive = [build_refractive(rs, f"{rs.kind}{n}")
                      for n, rs in enumerate(settings.refractive_objects)]
        return Scene(settings, opaque, refractive)
