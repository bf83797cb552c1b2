"""Refractive objects: a thin paraxial toric lens and thick glass sphere / cylinder (Snell).

Every object offers the two calls the ray caster needs (base frame, m; N rays stored as
(3, N) arrays, one contiguous row per coordinate, see :func:`sim.world.scene.dot3`):

* ``intersect(o, d) -> t`` (N,): ray parameter of the first hit of rays ``o + t d`` from
  outside, ``inf`` for a miss (directions need not be unit);
* ``transmit(o, d, t) -> (o2, d2, weight, alive)``: the ray that leaves the object (origin on
  its far surface, unit direction), a radiance factor, and False for rays that were trapped
  (total internal reflection more than ``MAX_INTERNAL`` times).

The thin lens acts in its own frame (normal n, in-plane axes e1, e2): a ray with slopes
m = (d·e1, d·e2) / (d·n) hitting at lens coordinates x leaves with m' = m - P x, P the 2x2
power matrix (1/m). With the lens parallel to the camera's image plane this is exactly the
RLFF model: see :func:`thin_lens_characteristic_points` for the closed-form ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.world.scene import (
    GlassCylinderSettings,
    GlassSphereSettings,
    PlanarSurface,
    RefractiveSettings,
    SceneError,
    ToricLensSettings,
    dot3,
    plane_axes,
    rowdot,
    unit,
)

MAX_INTERNAL = 6  # internal reflections followed inside a solid before the ray is dropped
_T_EPS = 1e-9


def toric_power_matrix(f1_m: float, f2_m: float, axis_rad: float) -> np.ndarray:
    """2x2 power matrix (1/m): power 1/f1 along the meridian at ``axis_rad``, 1/f2 across."""
    c, s = math.cos(axis_rad), math.sin(axis_rad)
    v = np.array([[c, -s], [s, c]])
    return v @ np.diag([1.0 / f1_m, 1.0 / f2_m]) @ v.T


def refract(d: np.ndarray, normal: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Snell's law for unit directions ``d`` (3, N) at unit normals (3, N) facing the incoming
    ray (d·normal < 0); ``eta`` = n_incident / n_transmitted. Returns (new unit direction,
    TIR mask (N,)); where TIR is True the returned direction is the mirror reflection."""
    cos_i = -rowdot(d, normal)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    tir = k < 0.0
    refr = eta * d + (eta * cos_i - np.sqrt(np.maximum(k, 0.0))) * normal
    refl = d + (2.0 * cos_i) * normal
    out = np.where(tir, refl, refr)
    return out / np.sqrt(rowdot(out, out)), tir


def ball_lens_focal_length(radius_m: float, ior: float) -> float:
    """Paraxial effective focal length of a ball lens, measured from its centre (m)."""
    return ior * radius_m / (2.0 * (ior - 1.0))


def thin_lens_characteristic_points(
        lens_z_m: float, power: np.ndarray, lens_center_xy_m: np.ndarray,
        point_m: np.ndarray, D: float) -> tuple[float, float, float, float, float, np.ndarray]:
    """Exact RLFF ground truth of a point behind a thin lens parallel to the image plane.

    Camera frame: the lens lies on z = ``lens_z_m`` centred at ``lens_center_xy_m``, with power
    matrix ``power`` (2x2, 1/m, in camera x/y). The rays through ``point_m`` (behind the lens)
    satisfy [u, v] = H2 ([s, t] - [Px, Py]), H2 = V diag(-D/Pz1, -D/Pz2) V^T.
    Returns (Px, Py, Pz1, Pz2, theta1_rad, H2) with Pz1 <= Pz2 (inf for a parallel bundle).
    """
    q = np.asarray(point_m, float)
    dz = q[2] - lens_z_m
    eye = np.eye(2)
    m = q[2] * eye - dz * lens_z_m * power
    a = eye - dz * power
    h2 = -D * np.linalg.solve(m, a)
    pxy = np.linalg.solve(a, q[:2] - dz * power @ np.asarray(lens_center_xy_m, float))
    p_eval, p_vec = np.linalg.eigh(power)
    with np.errstate(divide="ignore"):
        pz = (q[2] - dz * lens_z_m * p_eval) / (1.0 - dz * p_eval)
    pz = np.where(np.abs(1.0 - dz * p_eval) < 1e-15, np.inf, pz)
    order = np.argsort(pz)
    v1 = p_vec[:, order[0]]
    theta1 = math.atan2(v1[1], v1[0]) % math.pi
    return float(pxy[0]), float(pxy[1]), float(pz[order[0]]), float(pz[order[1]]), theta1, h2


@dataclass
class ThinToricLens(PlanarSurface):
    """Thin paraxial toric lens (circular aperture)."""

    center: np.ndarray
    normal: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    power: np.ndarray  # 2x2, 1/m, in (e1, e2)
    aperture_radius_m: float
    transmittance: float
    name: str = "toric_lens"
    opaque: bool = field(default=False, init=False)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            t, x1, x2 = self._plane_hit(o, d)
            ok = (t > _T_EPS) & (x1 * x1 + x2 * x2 <= self.aperture_radius_m ** 2)
        return np.where(ok, t, np.inf)

    def transmit(self, o: np.ndarray, d: np.ndarray, t: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        p = o + t * d
        dn = dot3(d, self.normal)
        sign = np.where(dn >= 0, 1.0, -1.0).astype(o.dtype)
        dn = np.abs(dn)
        x1 = dot3(p, self.e1) - self._c[1]
        x2 = dot3(p, self.e2) - self._c[2]
        pw = self.power
        m1 = dot3(d, self.e1) / dn - (pw[0, 0] * x1 + pw[0, 1] * x2)
        m2 = dot3(d, self.e2) / dn - (pw[1, 0] * x1 + pw[1, 1] * x2)
        d2 = (sign * self.normal[:, None] + m1 * self.e1[:, None] + m2 * self.e2[:, None])
        d2 = d2.astype(o.dtype, copy=False)
        d2 /= np.sqrt(rowdot(d2, d2))
        n = p.shape[1]
        return p, d2, np.full(n, self.transmittance), np.ones(n, bool)


class _SnellSolid:
    """Convex glass solid. Subclasses give ``interval(o, d)`` -> (t_in, t_out), the ray
    parameters where the line enters and leaves the solid (t_in > t_out: a miss), and
    ``normal(p)``, the outward unit normal at surface points ``p``."""

    ior: float
    transmittance: float
    name: str
    opaque = False

    def interval(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def normal(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        t_in, t_out = self.interval(o, d)
        return np.where((t_in <= t_out) & (t_in > _T_EPS), t_in, np.inf)

    def transmit(self, o: np.ndarray, d: np.ndarray, t: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        p = o + t * d
        d = d / np.sqrt(rowdot(d, d))
        d, tir = refract(d, self.normal(p), 1.0 / self.ior)  # no TIR into a denser medium
        alive = ~tir
        out_p = p
        out_d = d
        pending = np.flatnonzero(alive)
        for _ in range(MAX_INTERNAL + 1):
            if pending.size == 0:
                break
            pp, dd = out_p[:, pending], out_d[:, pending]
            _, t_out = self.interval(pp, dd)
            hit = pp + np.maximum(t_out, 0.0) * dd
            new_d, tir = refract(dd, -self.normal(hit), self.ior)
            out_p[:, pending], out_d[:, pending] = hit, new_d
            pending = pending[tir]  # totally reflected rays stay inside
        alive[pending] = False
        weight = np.full(o.shape[1], self.transmittance ** 2)
        return out_p, out_d, weight, alive


@dataclass
class GlassSphere(_SnellSolid):
    center: np.ndarray
    radius_m: float
    ior: float
    transmittance: float
    name: str = "glass_sphere"

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """First hit from outside; only t is computed (hot path of the renderer)."""
        q = o - self.center[:, None].astype(o.dtype)
        b = rowdot(q, d)
        dd = rowdot(d, d)
        disc = b * b - dd * (rowdot(q, q) - self.radius_m ** 2)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / dd
        return np.where((disc >= 0) & (t > _T_EPS), t, np.inf)

    def interval(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = o - self.center[:, None]
        a = rowdot(d, d)
        b = rowdot(q, d)
        disc = b * b - a * (rowdot(q, q) - self.radius_m ** 2)
        root = np.sqrt(np.maximum(disc, 0.0))
        t_in = np.where(disc >= 0, (-b - root) / a, np.inf)
        t_out = np.where(disc >= 0, (-b + root) / a, -np.inf)
        return t_in, t_out

    def normal(self, p: np.ndarray) -> np.ndarray:
        return (p - self.center[:, None]) * (1.0 / self.radius_m)


@dataclass
class GlassCylinder(_SnellSolid):
    center: np.ndarray
    axis: np.ndarray
    radius_m: float
    length_m: float
    ior: float
    transmittance: float
    name: str = "glass_cylinder"

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """First hit from outside (hot path of the renderer): side quadratic without forming
        perpendicular components; rays (nearly) parallel to the axis take the exact path."""
        axis = self.axis.astype(o.dtype)
        q = o - self.center[:, None].astype(o.dtype)
        qa, da = dot3(q, axis), dot3(d, axis)
        dd = rowdot(d, d)
        a = dd - da * da  # |d_perp|^2
        side = a > (64 * np.finfo(o.dtype).eps) * dd
        b = rowdot(q, d) - qa * da
        disc = b * b - a * (rowdot(q, q) - qa * qa - self.radius_m ** 2)
        half = self.length_m / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(disc)
            ts0 = (-b - root) / a
            ts1 = (-b + root) / a
            tc0 = (-half - qa) / da
            tc1 = (half - qa) / da
            t_in = np.maximum(ts0, np.minimum(tc0, tc1))
            t_out = np.minimum(ts1, np.maximum(tc0, tc1))
            ok = (disc >= 0) & side & (t_in <= t_out) & (t_in > _T_EPS)
        t = np.where(ok, t_in, np.inf)
        par = np.flatnonzero(~side)
        if par.size:
            t[par] = super().intersect(o[:, par].astype(np.float64),
                                       d[:, par].astype(np.float64))
        return t

    def interval(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact (float64, all special cases) entry / exit parameters."""
        q = o - self.center[:, None]
        qa, da = dot3(q, self.axis), dot3(d, self.axis)
        dd = rowdot(d, d)
        a = dd - da * da
        b = rowdot(q, d) - qa * da
        c = rowdot(q, q) - qa * qa - self.radius_m ** 2
        disc = b * b - a * c
        side = a > 1e-24 * dd
        half = self.length_m / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
            inside = np.where(c < 0, -np.inf, np.inf)  # parallel rays: all or nothing
            ts0 = np.where(side, np.where(disc >= 0, (-b - root) / a, np.inf), inside)
            ts1 = np.where(side, np.where(disc >= 0, (-b + root) / a, -np.inf), -inside)
            tc0 = (-half - qa) / da
            tc1 = (half - qa) / da
        parallel = np.abs(da) <= 1e-12 * np.sqrt(dd)
        in_slab = np.where(np.abs(qa) <= half, -np.inf, np.inf)
        tlo = np.where(parallel, in_slab, np.minimum(tc0, tc1))
        thi = np.where(parallel, -in_slab, np.maximum(tc0, tc1))
        return np.maximum(ts0, tlo), np.minimum(ts1, thi)

    def normal(self, p: np.ndarray) -> np.ndarray:
        """Side (radial) or cap normal, whichever surface ``p`` lies on (nearest in relative
        terms: r / R versus |axial| / (L / 2))."""
        q = p - self.center[:, None]
        qa = dot3(q, self.axis)
        radial = q - qa * self.axis[:, None]
        r = np.sqrt(rowdot(radial, radial))
        on_side = r / self.radius_m >= np.abs(qa) / (self.length_m / 2.0)
        n_side = radial / np.maximum(r, 1e-300)
        n_cap = np.sign(qa) * self.axis[:, None]
        return np.where(on_side, n_side, n_cap)


RefractiveObject = ThinToricLens | GlassSphere | GlassCylinder


def build_refractive(settings: RefractiveSettings, name: str) -> RefractiveObject:
    """Runtime object for one ``refractive_objects`` entry. Raises SceneError on bad input."""
    if isinstance(settings, ToricLensSettings):
        normal = unit(settings.normal, "lens normal")
        e1, e2 = plane_axes(normal, settings.x_hint)
        power = toric_power_matrix(settings.f1_m, settings.f2_m, math.radians(settings.axis_deg))
        return ThinToricLens(np.asarray(settings.center_m, float), normal, e1, e2, power,
                             settings.aperture_radius_m, settings.transmittance, name)
    if isinstance(settings, GlassSphereSettings):
        return GlassSphere(np.asarray(settings.center_m, float), settings.radius_m,
                           settings.ior, settings.transmittance, name)
    if isinstance(settings, GlassCylinderSettings):
        return GlassCylinder(np.asarray(settings.center_m, float),
                             unit(settings.axis, "cylinder axis"), settings.radius_m,
                             settings.length_m, settings.ior, settings.transmittance, name)
    raise SceneError(f"unknown refractive object {settings!r}")
