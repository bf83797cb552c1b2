"""Vectorised numpy ray caster for the simulated light-field world.

Rays come in the camera frame as relative two-plane coordinates (s, t, u, v) with plane
separation D: the ray passes (s, t, 0) and (s + u, t + v, D). They are moved to the base
frame with the camera pose, then repeatedly intersected with every surface of the scene: an
opaque (Lambertian, textured) hit ends the ray, a refractive hit replaces the ray by the one
leaving the object. The object just left is skipped at the next step (all objects are convex
or planar, so a ray cannot hit the same one twice in a row).

Large batches are split into chunks and cast on two threads (numpy and OpenCV release the GIL).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from rlff.geometry import Pose
from rlff.lightfield import LightField
from sim.world.objects import Scene

CHUNK_RAYS = 1 << 16
_WORKERS = min(2, os.cpu_count() or 1)


@dataclass
class TraceResult:
    """Per-ray outcome of :func:`trace`, base frame, m; vectors are (N, 3).

    ``surface`` index into ``scene.surfaces`` of the opaque surface hit (-1: miss / trapped);
    ``refractor`` index into ``scene.refractive`` of the first refractive object crossed (-1:
    none); ``hit`` the opaque hit point (nan for misses; None when traced with ``shade``);
    ``last_origin``/``last_direction`` the final straight segment when traced without
    ``shade`` (direction not unit for rays never refracted and cast with non-unit
    directions; with ``shade`` they are the input rays);
    ``weight`` the transmittance product.
    """

    hit: np.ndarray | None
    surface: np.ndarray
    refractor: np.ndarray
    last_origin: np.ndarray
    last_direction: np.ndarray
    weight: np.ndarray
    radiance: np.ndarray | None = None


def camera_rays_soa(camera_pose: Pose, rays: np.ndarray, D: float, dtype: type = np.float64,
                    normalize: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) camera-frame rays (s, t, u, v) -> base-frame origins and directions, each (3, N)
    (unit directions with ``normalize``; otherwise their camera-z component is 1). Computed
    in float64, returned in ``dtype``. Every surface of the scene accepts non-unit directions.
    """
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 4)
    rot, tr = camera_pose.rotation, camera_pose.translation_m
    n = r.shape[0]
    o = np.empty((3, n), dtype)
    d = np.empty((3, n), dtype)
    du = (r[:, 2] * (1.0 / D)).astype(dtype)
    dv = (r[:, 3] * (1.0 / D)).astype(dtype)
    inv = 1.0 / np.sqrt(du * du + dv * dv + 1.0) if normalize else None
    for a in range(3):
        o[a] = r[:, 0] * rot[a, 0] + r[:, 1] * rot[a, 1] + tr[a]
        d[a] = du * rot[a, 0] + dv * rot[a, 1] + rot[a, 2]
        if inv is not None:
            d[a] *= inv
    return o, d


def camera_rays_to_base(camera_pose: Pose, rays: np.ndarray, D: float,
                        dtype: type = np.float64, normalize: bool = True
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`camera_rays_soa` but returns (N, 3) origins and directions."""
    o, d = camera_rays_soa(camera_pose, rays, D, dtype, normalize)
    return o.T, d.T


def trace(scene: Scene, o: np.ndarray, d: np.ndarray, shade: bool = True) -> TraceResult:
    """Cast base-frame rays ``o + t d`` given as (N, 3) arrays; see :func:`trace_soa`."""
    return trace_soa(scene, np.ascontiguousarray(np.asarray(o).T),
                     np.ascontiguousarray(np.asarray(d).T), shade)


def trace_soa(scene: Scene, o: np.ndarray, d: np.ndarray, shade: bool = True) -> TraceResult:
    """Cast base-frame rays ``o + t d``, (3, N) arrays, through the scene (single thread).

    Works in the dtype of ``o`` (float32 for rendering, float64 for ground truth). With
    ``shade`` the result carries ``radiance`` (N, 3) float32: texture x transmittance,
    ``scene.settings.background_rgb`` for rays that leave the scene, 0 for trapped rays.
    Vector results in the :class:`TraceResult` are (N, 3) (transposed views).
    """
    n = o.shape[1]
    surfaces = scene.surfaces
    n_opaque = len(scene.opaque)
    hit = None if shade else np.full((3, n), np.nan, dtype=o.dtype)
    last_o, last_d = (o, d) if shade else (o.copy(), d.copy())  # final segments (not shade)
    surface = np.full(n, -1, np.int32)
    refractor = np.full(n, -1, np.int32)
    weight = np.ones(n, np.float32)
    radiance = np.zeros((n, 3), np.float32) if shade else None
    background = np.asarray(scene.settings.background_rgb, np.float32)
    # the active rays: their origins / directions (3, M), ids into the N rays, last object
    oa, da, ids, la = o, d, np.arange(n), None
    refracted = False
    for _ in range(scene.settings.max_bounces):
        if ids.size == 0:
            break
        best_t = np.full(ids.size, np.inf, dtype=o.dtype)
        best = np.full(ids.size, -1, np.int32)
        closer = np.empty(ids.size, bool)
        for idx, surf in enumerate(surfaces):
            t = surf.intersect(oa, da)
            np.less(t, best_t, out=closer)
            if la is not None:
                closer &= la != idx
            np.copyto(best_t, t, where=closer)
            np.putmask(best, closer, idx)
        if shade:
            miss = ids[best < 0]
            radiance[miss] = background * weight[miss, None]
        with np.errstate(invalid="ignore"):
            p_all = oa + best_t * da if n_opaque else None  # inf / nan where missed
        next_o, next_d, next_ids, next_last = [], [], [], []
        for idx, surf in enumerate(surfaces):
            sel = np.flatnonzero(best == idx)
            if sel.size == 0:
                continue
            whole = sel.size == ids.size  # every active ray hit this surface: no gathers
            rays = ids if whole else ids[sel]
            if idx < n_opaque:
                p = p_all if whole else p_all[:, sel]
                surface[rays] = idx
                if shade:
                    rgb = surf.shade(p)
                    if refracted:  # some rays crossed glass: apply transmittance
                        rgb *= weight[rays, None]
                    radiance[rays] = rgb
                else:
                    hit[:, rays] = p
                continue
            o2, d2, w, alive = surf.transmit(oa[:, sel], da[:, sel], best_t[sel])
            refracted = True
            first = refractor[rays] < 0
            refractor[rays[first]] = idx - n_opaque
            weight[rays] *= w
            weight[rays[~alive]] = 0.0
            if not shade:
                last_o[:, rays], last_d[:, rays] = o2, d2
            next_o.append(o2[:, alive])
            next_d.append(d2[:, alive].astype(o.dtype, copy=False))
            next_ids.append(rays[alive])
            next_last.append(np.full(int(alive.sum()), idx, np.int32))
        if not next_ids:
            ids = ids[:0]
            break
        oa = np.concatenate(next_o, axis=1).astype(o.dtype, copy=False)
        da = np.concatenate(next_d, axis=1)
        ids, la = np.concatenate(next_ids), np.concatenate(next_last)
    if shade and ids.size:  # out of bounces: absorbed
        radiance[ids] = 0.0
    return TraceResult(None if hit is None else hit.T, surface, refractor, last_o.T, last_d.T,
                       weight, radiance)


def render_rays(scene: Scene, camera_pose: Pose, s: np.ndarray, t: np.ndarray,
                u: np.ndarray, v: np.ndarray, D: float) -> np.ndarray:
    """Radiance (N, 3) float32 of camera-frame rays given as arrays s, t, u, v (m, broadcast,
    flattened), plane separation ``D`` (m); ``camera_pose`` is the camera in the base frame."""
    arrays = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (s, t, u, v)))
    return render_ray_array(scene, camera_pose, np.stack([a.ravel() for a in arrays], 1), D)


def render_ray_array(scene: Scene, camera_pose: Pose, rays: np.ndarray, D: float
                     ) -> np.ndarray:
    """Radiance (N, 3) float32 of camera-frame rays (N, 4) = (s, t, u, v), plane separation D.

    ``camera_pose`` is the camera in the base frame. Chunks run on up to two threads.
    """
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 4)
    out = np.empty((r.shape[0], 3), np.float32)
    starts = list(range(0, r.shape[0], CHUNK_RAYS))

    def work(a: int) -> None:
        o, d = camera_rays_soa(camera_pose, r[a:a + CHUNK_RAYS], D, np.float32,
                               normalize=False)
        out[a:a + CHUNK_RAYS] = trace_soa(scene, o, d, shade=True).radiance

    if len(starts) <= 1 or _WORKERS == 1:
        for a in starts:
            work(a)
    else:
        with ThreadPoolExecutor(_WORKERS) as pool:
            list(pool.map(work, starts))
    return out


def lightfield_rays(H: np.ndarray, shape: tuple[int, int, int, int],
                    offset_kl: tuple[float, float] = (0.0, 0.0),
                    view_rows: range | None = None) -> np.ndarray:
    """Rays (n*I*L*K, 4) of samples ``data[j, i, l, k]`` (C order) for ``view_rows`` j (default
    all), pixel coordinates shifted by ``offset_kl`` (sub-pixel supersampling)."""
    J, I, L, K = shape
    rows = range(J) if view_rows is None else view_rows
    j, i, l, k = np.meshgrid(np.asarray(rows, float), np.arange(I, dtype=float),
                             np.arange(L) + offset_kl[1], np.arange(K) + offset_kl[0],
                             indexing="ij", sparse=True)
    h = np.asarray(H, float)
    out = np.empty((len(rows), I, L, K, 4))
    for r in range(4):
        out[..., r] = h[r, 0] * i + h[r, 1] * j + h[r, 2] * k + h[r, 3] * l + h[r, 4]
    return out.reshape(-1, 4)


def render_lightfield(scene: Scene, camera_pose: Pose, H: np.ndarray, D: float,
                      shape: tuple[int, int, int, int], supersampling: int = 1,
                      ray_map: Callable[[np.ndarray], np.ndarray] | None = None) -> LightField:
    """Render a (J, I, L, K, 3) RGB float32 light field in [0, 1] with intrinsics ``H``.

    ``supersampling`` n > 1 averages n x n rays spread over each pixel (anti-aliasing).
    ``ray_map`` (optional) maps H's rays (N, 4) to the rays actually traced (true optics that
    depart from H); the result still carries ``H``.
    """
    J, I, L, K = shape
    data = np.zeros((J, I, L, K, 3), np.float32)
    offsets = (np.arange(supersampling) + 0.5) / supersampling - 0.5
    rows_per_batch = max(1, (8 * CHUNK_RAYS) // (I * L * K))
    for j0 in range(0, J, rows_per_batch):
        rows = range(j0, min(J, j0 + rows_per_batch))
        for dy in offsets:
            for dx in offsets:
                rays = lightfield_rays(H, shape, (dx, dy), rows)
                if ray_map is not None:
                    rays = ray_map(rays)
                rgb = render_ray_array(scene, camera_pose, rays, D)
                data[rows.start:rows.stop] += rgb.reshape(len(rows), I, L, K, 3)
    if supersampling > 1:
        data /= supersampling * supersampling
    np.clip(data, 0.0, 1.0, out=data)
    return LightField(data, H, D, metadata={"source": "sim", "camera_pose": camera_pose.to_dict()})
