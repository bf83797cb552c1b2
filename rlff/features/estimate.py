"""Shared RLFF machinery: options, view preparation, fitting, outlier filtering.

Both extraction modes produce padded observation arrays (features x views) of pixel positions
``(k, l)`` in views ``(i, j)``; :func:`estimate_rlff` turns them into an :class:`RLFFSet`.
Fitting is done in normalised coordinates (``s, t`` scaled by their spread, ``u, v`` by the
pixel pitch) so that the normal equations are well conditioned.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, fields, replace
from typing import Any

import cv2
import numpy as np

from rlff.features.fit import (
    Fit,
    Observations,
    antisymmetric_px,
    centre_ray,
    collinearity_r2,
    fit_models,
    normalised_h,
    prepare_fit,
)
from rlff.features.types import RLFFError, RLFFSet
from rlff.lightfield import LightField


@dataclass(frozen=True)
class RLFFOptions:
    """Tunable parameters of RLFF extraction (defaults follow the paper where it gives one).

    ``min_views`` None -> 12/169 of the views (at least 5). ``max_collinearity_r2``: reject
    features whose matched views' (s, t) are nearly collinear, R^2 = 1 - l_min/l_max of their
    scatter matrix (orientation invariant). ``max_residual_px``: RMS image displacement (px)
    of the antisymmetric part of the unconstrained H2. ``max_reprojection_px``: RMS per-view
    reprojection error (px). ``slope_inconsistency_threshold``: refracted if
    |l1 - l2| / |l1 + l2| exceeds it and, when uncertainties exist and ``refracted_n_sigma``
    > 0, |l1 - l2| is that many sigmas significant. ``trim_obs_px``: drop single observations
    farther than this (and 3x the feature's median) from the first fit, then refit (None:
    off). SIFT: ``max_features``, ``sift_contrast_threshold``; paper matching: ``ratio_test``,
    search window ``max_disparity_px_per_view * view distance + search_margin_px``; fast
    tracking: ``lk_window_px`` (odd), ``lk_max_error`` (mean abs grey-level error, 0-255).
    ``track_blur_sigma_px``: Gaussian pre-blur of the views tracked in fast mode (reduces
    the sub-pixel bias of bilinear interpolation). ``lambertian_refit``: fast mode refits
    features classified Lambertian with H2 = -D/Pz I (pz1 == pz2, lower noise).
    ``min_weight``: observations where ``LightField.weight`` is below it are dropped.
    ``n_threads``: threads fast mode may use (1: everything in the calling thread); the
    result does not depend on it.
    """

    min_views: int | None = None
    max_collinearity_r2: float = 0.65
    max_residual_px: float = 0.3
    max_reprojection_px: float = 0.25
    slope_inconsistency_threshold: float = 0.1
    refracted_n_sigma: float = 3.0
    trim_obs_px: float | None = None
    max_features: int = 2000
    sift_contrast_threshold: float = 0.03
    ratio_test: float = 0.8
    max_disparity_px_per_view: float = 1.5
    search_margin_px: float = 2.0
    lk_window_px: int = 11
    lk_max_error: float = 12.0
    track_blur_sigma_px: float = 1.0
    lambertian_refit: bool = True
    min_weight: float = 0.5
    n_threads: int = 2


def make_options(mode: str, lf: LightField, **options: Any) -> RLFFOptions:
    """Mode defaults overridden by ``options``; raises RLFFError for unknown / bad values."""
    names = {f.name for f in fields(RLFFOptions)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise RLFFError(f"unknown RLFF option(s) {unknown}; valid options: {sorted(names)}")
    base = RLFFOptions(trim_obs_px=0.5) if mode == "fast" else RLFFOptions()
    opts = replace(base, **options)
    if opts.min_views is None:
        n = lf.n_view_rows * lf.n_view_cols
        opts = replace(opts, min_views=max(5, math.ceil(12 / 169 * n)))
    if opts.lk_window_px < 5 or opts.lk_window_px % 2 == 0:
        raise RLFFError(f"lk_window_px must be odd and >= 5, got {opts.lk_window_px}")
    if not 0.0 < opts.ratio_test <= 1.0:
        raise RLFFError(f"ratio_test must be in (0, 1], got {opts.ratio_test}")
    if int(opts.n_threads) < 1:
        raise RLFFError(f"n_threads must be >= 1, got {opts.n_threads}")
    if int(opts.min_views) < 3:
        raise RLFFError(f"min_views must be >= 3 (a 2-D fit needs 3 views), got {opts.min_views}")
    return opts


def check_view_grid(lf: LightField) -> None:
    """Raise RLFFError for fewer than 3x3 views or images smaller than 16x16 pixels."""
    if lf.n_view_rows < 3 or lf.n_view_cols < 3:
        raise RLFFError(f"RLFF needs at least 3x3 views (a 2-D set of baselines); got "
                        f"{lf.n_view_rows}x{lf.n_view_cols}")
    if lf.n_pixel_rows < 16 or lf.n_pixel_cols < 16:
        raise RLFFError(f"views of {lf.n_pixel_rows}x{lf.n_pixel_cols} px are too small for "
                        f"feature detection (need >= 16x16)")


def _row_range(data_row: np.ndarray) -> tuple[float, float]:
    flat = data_row.reshape(-1)
    return float(flat.min()), float(flat.max())


def uint8_scale(data: np.ndarray, pool: Executor | None = None) -> tuple[float, float] | None:
    """``(alpha, beta)`` mapping gray samples (J, I, L, K) to uint8 as ``alpha x + beta``.

    The data range (a 2 % margin below the minimum) maps to 5..255. Returns None for constant
    data; raises RLFFError for non-finite samples. ``pool`` splits the scan by view row.
    """
    rows = [data[j] for j in range(data.shape[0])]
    ranges = list(pool.map(_row_range, rows)) if pool is not None else map(_row_range, rows)
    lo_hi = np.array(list(ranges))
    lo, hi = float(lo_hi[:, 0].min()), float(lo_hi[:, 1].max())  # NaN / inf propagate
    if not (math.isfinite(lo) and math.isfinite(hi)):
        n_bad = int(np.count_nonzero(~np.isfinite(data)))
        raise RLFFError(f"light field has {n_bad} non-finite samples; replace them (e.g. "
                        f"np.nan_to_num) and give them weight 0 before extracting RLFF")
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return None
    lo -= 0.02 * (hi - lo)
    alpha = 255.0 / (hi - lo)
    return alpha, -lo * alpha


def to_uint8(view: np.ndarray, scale: tuple[float, float], out: np.ndarray | None = None
             ) -> np.ndarray:
    """One gray view as uint8 with :func:`uint8_scale`'s ``(alpha, beta)`` (saturating)."""
    alpha, beta = scale
    if out is None:
        return cv2.convertScaleAbs(view, alpha=alpha, beta=beta)
    return cv2.convertScaleAbs(view, dst=out, alpha=alpha, beta=beta)


def prepare_views(lf: LightField) -> np.ndarray | None:
    """Gray uint8 copy (J, I, L, K) of the LF scaled to its own range; None if constant.

    Raises RLFFError for fewer than 3x3 views, images smaller than 16x16 pixels or
    non-finite samples.
    """
    check_view_grid(lf)
    data = lf.gray().data
    scale = uint8_scale(data)
    if scale is None:
        return None
    out = np.empty(data.shape, dtype=np.uint8)
    for j in range(data.shape[0]):
        for i in range(data.shape[1]):
            to_uint8(data[j, i], scale, out[j, i])
    return out


def apply_weight_mask(lf: LightField, obs: Observations, min_weight: float) -> None:
    """Drop observations whose nearest-sample ``lf.weight`` is below ``min_weight``."""
    if lf.weight is None:
        return
    jj = np.clip(np.rint(obs.j), 0, lf.n_view_rows - 1).astype(int)
    ii = np.clip(np.rint(obs.i), 0, lf.n_view_cols - 1).astype(int)
    ll = np.clip(np.rint(np.nan_to_num(obs.l)), 0, lf.n_pixel_rows - 1).astype(int)
    kk = np.clip(np.rint(np.nan_to_num(obs.k)), 0, lf.n_pixel_cols - 1).astype(int)
    obs.mask &= lf.weight[jj, ii, ll, kk] >= min_weight


def _to_camera(lf: LightField, h2n: np.ndarray, xn: np.ndarray, sig_st: float, sig_uv: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (H2, X) -> (H2, X) in the units of ``lf.H``."""
    h2 = h2n * (sig_uv / sig_st)
    c = centre_ray(lf)
    x = c[None, 2:4] + sig_uv * xn - np.einsum("nab,b->na", h2, c[:2])
    return h2, x


def _point_xy(h2: np.ndarray, x: np.ndarray) -> np.ndarray:
    """[Px, Py] = -H2^-1 X (N, 2); inf-free pseudo-inverse for singular H2."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.einsum("nab,nb->na", np.linalg.pinv(np.nan_to_num(h2)), x)


def _uncertainty(fit: Fit, vec: np.ndarray, n_views: np.ndarray, ratio: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Variances (N, 2) of the eigenvalues of H2 and (N,) of their difference (camera units).

    First-order perturbation of a symmetric matrix: d lambda_i = v_i^T dH2 v_i. The
    parameter covariance is inflated by the reduced chi^2 when that exceeds 1.
    """
    g = np.stack([vec[:, 0, :] ** 2, 2 * vec[:, 0, :] * vec[:, 1, :], vec[:, 1, :] ** 2],
                 axis=1)  # N, 3 (h11, h12, h22), 2 (eigenvalue)
    dof = np.maximum(2 * n_views - 5, 1)
    ch = fit.cov[:, :3, :3] * (np.maximum(fit.chi2 / dof, 1.0) * ratio ** 2)[:, None, None]
    var_lam = np.einsum("npi,npq,nqi->ni", g, ch, g)
    gd = g[:, :, 0] - g[:, :, 1]
    return var_lam, np.einsum("np,npq,nq->n", gd, ch, gd)


def estimate_rlff(lf: LightField, obs: Observations, descriptors: np.ndarray,
                  opts: RLFFOptions, weighted: bool, symmetric: bool) -> RLFFSet:
    """Fit, filter and package RLFFs from observations; row n of ``obs`` is feature n.

    The central view's observation must be included (its (k, l) is reported). ``weighted``
    uses ``obs.cov``; ``symmetric`` fits a symmetric H2 directly, gives sigma_pz1/2, tests the
    slope inconsistency for significance and (``opts.lambertian_refit``) refits features
    classified Lambertian whose two slopes do not differ significantly with the isotropic
    model H2 = -D/Pz I (then pz1 == pz2).
    """
    n_feat = obs.mask.shape[0]
    if n_feat == 0:
        return RLFFSet.empty()
    hn, sig_st, sig_uv = normalised_h(lf)
    ratio = sig_uv / sig_st
    jc, ic = lf.center
    vc = int(np.flatnonzero((obs.i[0] == ic) & (obs.j[0] == jc))[0])
    k_c, l_c = obs.k[:, vc].copy(), obs.l[:, vc].copy()
    data = prepare_fit(hn, obs, weighted)
    fit = fit_models(hn, obs, weighted, symmetric, data=data)
    if opts.trim_obs_px is not None:
        seen = obs.mask.any(axis=1)  # no warnings.catch_warnings: not thread-safe
        vals = np.where(obs.mask, fit.err_px, np.nan)
        vals[~seen] = 0.0
        med = np.nanmedian(vals, axis=1)
        med[~seen] = np.nan
        limit = np.maximum(opts.trim_obs_px, 3.0 * np.where(np.isnan(med), np.inf, med))
        obs.mask &= ~(fit.err_px > limit[:, None])
        fit = fit_models(hn, obs, weighted, symmetric, data=data)
    n_views = obs.mask.sum(1)
    sq_sum = np.where(obs.mask, fit.err_px ** 2, 0.0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        reproj = np.sqrt(sq_sum / n_views)
    reproj = np.nan_to_num(reproj, nan=np.inf)
    residual = antisymmetric_px(hn, obs, fit.h2_full, data.st)
    r2 = collinearity_r2(hn, obs, data.st)

    lam_n, vec = np.linalg.eigh(np.nan_to_num(fit.h2))
    lam = lam_n * ratio
    h2, x = _to_camera(lf, fit.h2, fit.x, sig_st, sig_uv)
    pxy = _point_xy(h2, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        pz = -lf.D / lam
        si = np.nan_to_num(np.abs(lam[:, 0] - lam[:, 1]) / np.abs(lam[:, 0] + lam[:, 1]))
    theta = (np.arctan2(vec[:, 1, :], vec[:, 0, :]) + np.pi / 2) % np.pi - np.pi / 2
    sig_pz = np.full((n_feat, 2), np.nan)
    refracted = si > opts.slope_inconsistency_threshold
    isotropic = np.zeros(n_feat, dtype=bool)  # slope difference not significant
    if fit.cov is not None:
        var_lam, var_diff = _uncertainty(fit, vec, n_views, ratio)
        with np.errstate(divide="ignore", invalid="ignore"):
            sig_pz = lf.D * np.sqrt(np.maximum(var_lam, 0.0)) / lam ** 2
        n_sigma = opts.refracted_n_sigma if opts.refracted_n_sigma > 0 else 3.0
        isotropic = np.abs(lam[:, 0] - lam[:, 1]) <= n_sigma * np.sqrt(np.maximum(var_diff, 0))
        if opts.refracted_n_sigma > 0:
            refracted &= ~isotropic
    refit = isotropic & ~refracted
    if symmetric and opts.lambertian_refit and np.any(refit):
        iso = fit_models(hn, obs, weighted, symmetric, model="iso", data=data,
                         reprojection=False)
        h2_i, x_i = _to_camera(lf, iso.h2, iso.x, sig_st, sig_uv)
        lam_i = h2_i[:, 0, 0]
        dof = np.maximum(2 * n_views - 3, 1)
        var_i = iso.cov[:, 0, 0] * np.maximum(iso.chi2 / dof, 1.0) * ratio ** 2
        refit &= np.isfinite(lam_i)
        with np.errstate(divide="ignore", invalid="ignore"):
            pz[refit] = (-lf.D / lam_i[refit])[:, None]
            sig_pz[refit] = (lf.D * np.sqrt(np.maximum(var_i[refit], 0.0))
                             / lam_i[refit] ** 2)[:, None]
        pxy[refit] = _point_xy(h2_i[refit], x_i[refit])
    order = np.argsort(np.where(np.isfinite(pz), pz, np.inf), axis=1)
    take = np.take_along_axis
    pz, theta, sig_pz = take(pz, order, 1), take(theta, order, 1), take(sig_pz, order, 1)

    keep = ((n_views >= int(opts.min_views)) & (r2 <= opts.max_collinearity_r2)
            & (residual <= opts.max_residual_px) & (reproj <= opts.max_reprojection_px)
            & np.isfinite(lam).all(1) & np.isfinite(pxy).all(1))
    out = RLFFSet(px=pxy[:, 0], py=pxy[:, 1], pz1=pz[:, 0], pz2=pz[:, 1],
                  theta1=theta[:, 0], theta2=theta[:, 1], k=k_c, l=l_c,
                  descriptors=descriptors, n_views=n_views, residual=residual,
                  reprojection_error=reproj, slope_inconsistency=si,
                  refracted=refracted, sigma_pz1=sig_pz[:, 0], sigma_pz2=sig_pz[:, 1])
    return out.select(keep)
