"""Least-squares fitting of the RLFF ray model for batches of features (shared by both modes).

Observations are padded arrays (features x views). Fitting runs in normalised coordinates
(``s, t`` centred and divided by their spread over the views, ``u, v`` centred and divided by
the pixel pitch) so that the normal equations are well conditioned and ``u, v`` residuals are
in pixels; :func:`normalised_h` gives the matching intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlff.features.types import RLFFError
from rlff.lightfield import LightField


@dataclass
class Observations:
    """Padded observations of N features in V views: arrays (N, V); ``cov`` (N, V, 2, 2) px^2."""

    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    l: np.ndarray
    mask: np.ndarray
    cov: np.ndarray | None = None


def inv2(a: np.ndarray) -> np.ndarray:
    """Closed-form inverse of (..., 2, 2) matrices (no singularity check)."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    out = np.empty_like(a)
    out[..., 0, 0], out[..., 1, 1] = a[..., 1, 1] / det, a[..., 0, 0] / det
    out[..., 0, 1], out[..., 1, 0] = -a[..., 0, 1] / det, -a[..., 1, 0] / det
    return out


def _solve_batched(normal: np.ndarray, rhs: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve symmetric (N, P, P) x = (N, P); returns (x, inverse, ok), singular systems NaN.

    A system counts as singular when its 2-norm condition number (eigenvalue ratio of the
    symmetric positive semi-definite normal matrix) reaches 1e10.
    """
    n, p = rhs.shape
    ev = np.linalg.eigvalsh(normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond_ok = (ev[:, 0] > 0) & (ev[:, -1] < 1e10 * ev[:, 0])
    safe = np.where(cond_ok[:, None, None], normal, np.eye(p)[None])
    inv = np.linalg.inv(safe)
    x = np.matmul(inv, rhs[..., None])[..., 0]
    x[~cond_ok] = np.nan
    return x, inv, cond_ok


# Parameter selection: the u row of the model is phi . (P_u theta), the v row phi . (P_v theta),
# with phi = [s, t, 1]. "full": theta = (h11, h12, x1, h21, h22, x2); "sym": (h11, h12, h22,
# x1, x2); "iso": (h, x1, x2).
_SELECT: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "full": (np.eye(3, 6), np.eye(3, 6, 3)),
    "sym": (np.array([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 1, 0]], float),
            np.array([[0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 1]], float)),
    "iso": (np.array([[1, 0, 0], [0, 0, 0], [0, 1, 0]], float),
            np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1]], float)),
}


@dataclass
class Moments:
    """Weighted second moments of phi = [s, t, 1] over the views of each feature.

    ``a, b, c`` (N, 3, 3): sums of w_uu, w_uv, w_vv times phi phi^T; ``gu, gv`` (N, 3): sums
    of phi (w_uu u + w_uv v) and phi (w_uv u + w_vv v). Enough for every model's normal
    equations.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    gu: np.ndarray
    gv: np.ndarray


def moment_basis(st: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 15, V) products phi_p phi_q (9, row-major), phi_p u (3), phi_p v (3) with
    phi = [s, t, 1], from ``st``, ``uv`` (N, V, 2); independent of the weights."""
    s, t, u, v = st[..., 0], st[..., 1], uv[..., 0], uv[..., 1]
    ss, st_, tt = s * s, s * t, t * t
    return np.stack([ss, st_, s, st_, tt, t, s, t, np.ones_like(s),
                     s * u, t * u, u, s * v, t * v, v], axis=1)


def moments(basis: np.ndarray, w: np.ndarray) -> Moments:
    """Moments from :func:`moment_basis` and weight components ``w`` (N, V, 3) =
    (w_uu, w_uv, w_vv) of each observation's symmetric 2x2 weight (0 = unused)."""
    m = np.matmul(basis, w)  # N, 15, 3 (weight)
    n = len(m)
    return Moments(a=m[:, :9, 0].reshape(n, 3, 3), b=m[:, :9, 1].reshape(n, 3, 3),
                   c=m[:, :9, 2].reshape(n, 3, 3), gu=m[:, 9:12, 0] + m[:, 12:15, 1],
                   gv=m[:, 9:12, 1] + m[:, 12:15, 2])


def weighted_fit(mom: Moments, model: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted LS of uv = H2 st + X from :func:`moments`.

    ``model``: "full" (P = 6: h11, h12, x1, h21, h22, x2), "sym" (P = 5: h11, h12, h22, x1,
    x2) or "iso" (H2 = h I, P = 3: h, x1, x2). Returns H2 (N, 2, 2), X (N, 2) and the
    parameter covariance (N, P, P) (inverse normal matrix; NaN parameters when singular).
    """
    pu, pv = _SELECT[model]
    b_uv = pu.T @ mom.b @ pv
    normal = pu.T @ mom.a @ pu + b_uv + np.swapaxes(b_uv, 1, 2) + pv.T @ mom.c @ pv
    rhs = mom.gu @ pu + mom.gv @ pv
    x, cov, _ = _solve_batched(normal, rhs)
    if model == "iso":
        h2 = x[:, 0, None, None] * np.eye(2)
        xx = x[:, 1:3]
    elif model == "sym":
        h2 = np.stack([np.stack([x[:, 0], x[:, 1]], -1), np.stack([x[:, 1], x[:, 2]], -1)], -2)
        xx = x[:, 3:5]
    else:
        h2 = np.stack([x[:, 0:2], x[:, 3:5]], axis=-2)
        xx = x[:, [2, 5]]
    return h2, xx, cov


@dataclass
class Fit:
    h2_full: np.ndarray  # N, 2, 2 unconstrained (normalised units)
    h2: np.ndarray  # N, 2, 2 symmetric
    x: np.ndarray  # N, 2
    cov: np.ndarray | None  # N, 5, 5 (symmetric weighted fit only)
    chi2: np.ndarray  # N weighted residual sum of squares of the symmetric model
    err_px: np.ndarray | None  # N, V per-observation reprojection error (px)


def centre_ray(lf: LightField) -> np.ndarray:
    """Ray (4,) through the middle of the view grid and of the image."""
    return lf.rays((lf.n_view_cols - 1) / 2, (lf.n_view_rows - 1) / 2,
                   (lf.n_pixel_cols - 1) / 2, (lf.n_pixel_rows - 1) / 2)


def normalised_h(lf: LightField) -> tuple[np.ndarray, float, float]:
    """(Hn, sigma_st, sigma_uv): H with s, t and u, v centred and scaled to ~unit spread."""
    jj, ii = np.meshgrid(np.arange(lf.n_view_rows), np.arange(lf.n_view_cols), indexing="ij")
    c = lf.rays(ii.ravel(), jj.ravel(), (lf.n_pixel_cols - 1) / 2, (lf.n_pixel_rows - 1) / 2)
    sig_st = float(np.sqrt(np.mean(np.sum((c[:, :2] - c[:, :2].mean(0)) ** 2, axis=1))))
    sig_uv = float(np.sqrt(abs(np.linalg.det(lf.H[2:4, 2:4]))))
    if not (sig_st > 0 and sig_uv > 0):
        raise RLFFError("H gives no spread of s, t over views or no u, v change over pixels")
    centre = centre_ray(lf)
    t = np.eye(5)
    t[0:2, 0:2] /= sig_st
    t[2:4, 2:4] /= sig_uv
    t[0:2, 4] = -centre[:2] / sig_st
    t[2:4, 4] = -centre[2:4] / sig_uv
    return t @ lf.H, sig_st, sig_uv


def apply2(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Per-feature 2x2 matrices (N, 2, 2) applied to vectors (N, V, 2) -> (N, V, 2)."""
    return np.matmul(x, np.swapaxes(m, 1, 2))


def _apply2_el(m: np.ndarray, x0: np.ndarray, x1: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature 2x2 matrices (N, 2, 2) applied to vector components (N, V) elementwise."""
    return (m[:, 0, 0, None] * x0 + m[:, 0, 1, None] * x1,
            m[:, 1, 0, None] * x0 + m[:, 1, 1, None] * x1)


def rays_n(hn: np.ndarray, obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    """Normalised rays of the observations: (st, uv), each (N, V, 2); NaN k, l read as 0."""
    k, l = np.nan_to_num(obs.k), np.nan_to_num(obs.l)
    r = np.empty(obs.i.shape + (4,))
    for row in range(4):
        h = hn[row]
        r[..., row] = h[0] * obs.i + h[1] * obs.j + h[2] * k + h[3] * l + h[4]
    return r[..., 0:2], r[..., 2:4]


def _reprojection_px(hn: np.ndarray, obs: Observations, h2: np.ndarray, x: np.ndarray
                     ) -> np.ndarray:
    """Pixel distance (N, V) from each observation to the model's (k, l) in its view (i, j).

    Solves ray(i, j, k, l) on the model exactly, since s, t may depend on k, l through H.
    """
    hs_kl, hu_kl = hn[0:2, 2:4], hn[2:4, 2:4]
    s0 = hn[0, 0] * obs.i + hn[0, 1] * obs.j + hn[0, 4]
    t0 = hn[1, 0] * obs.i + hn[1, 1] * obs.j + hn[1, 4]
    u0 = hn[2, 0] * obs.i + hn[2, 1] * obs.j + hn[2, 4]
    v0 = hn[3, 0] * obs.i + hn[3, 1] * obs.j + hn[3, 4]
    mat = hu_kl[None] - np.einsum("nab,bc->nac", h2, hs_kl)
    ok = np.isfinite(mat).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.nan_to_num(mat))) > 1e-12)
    safe = np.where(ok[:, None, None], np.nan_to_num(mat), np.eye(2))
    hx0, hx1 = _apply2_el(h2, s0, t0)
    r0 = np.nan_to_num(hx0 + x[:, 0, None] - u0)
    r1 = np.nan_to_num(hx1 + x[:, 1, None] - v0)
    k_pred, l_pred = _apply2_el(inv2(safe), r0, r1)
    err = np.hypot(k_pred - obs.k, l_pred - obs.l)
    err[~ok] = np.inf
    return np.where(obs.mask, err, np.nan)


def _obs_weights(hn: np.ndarray, obs: Observations, weighted: bool) -> np.ndarray:
    """(N, V, 3) components (w_uu, w_uv, w_vv) of the inverse covariances of normalised
    (u, v); identity if unweighted; 0 for masked observations."""
    m = obs.mask.astype(np.float64)
    w = np.zeros(m.shape + (3,))
    if weighted and obs.cov is not None:
        (p, q), (r, s) = hn[2:4, 2:4]
        c00, c01, c11 = obs.cov[..., 0, 0], obs.cov[..., 0, 1], obs.cov[..., 1, 1]
        # cov_uv = hu cov hu^T for symmetric cov, then its inverse in closed form
        e00 = p * p * c00 + 2 * p * q * c01 + q * q * c11
        e01 = p * r * c00 + (p * s + q * r) * c01 + q * s * c11
        e11 = r * r * c00 + 2 * r * s * c01 + s * s * c11
        det = np.where(obs.mask, e00 * e11 - e01 * e01, 1.0)
        scale = m / det
        w[..., 0], w[..., 1], w[..., 2] = e11 * scale, -e01 * scale, e00 * scale
        return w
    w[..., 0], w[..., 2] = m, m
    return w


@dataclass
class FitData:
    """Per-observation inputs of :func:`fit_models` that do not change when observations are
    dropped: normalised rays ``st, uv`` (N, V, 2) and weight components ``w`` (N, V, 3) of the
    observations in ``mask`` (N, V) (0 elsewhere), ``basis`` from :func:`moment_basis`."""

    st: np.ndarray
    uv: np.ndarray
    w: np.ndarray
    mask: np.ndarray
    basis: np.ndarray  # N, 15, V from moment_basis


def prepare_fit(hn: np.ndarray, obs: Observations, weighted: bool) -> FitData:
    """Rays and weights of ``obs`` for repeated :func:`fit_models` calls on shrinking masks."""
    st, uv = rays_n(hn, obs)
    return FitData(st, uv, _obs_weights(hn, obs, weighted), obs.mask.copy(),
                   moment_basis(st, uv))


def fit_models(hn: np.ndarray, obs: Observations, weighted: bool, symmetric: bool,
               model: str = "sym", data: FitData | None = None,
               reprojection: bool = True) -> Fit:
    """Unconstrained fit plus the constrained model: ``symmetric`` -> weighted LS of
    ``model`` ("sym" or "iso"), else the paper's symmetrisation of the unconstrained H2.

    ``data`` from :func:`prepare_fit` (same ``weighted``) saves recomputing rays and weights;
    ``obs.mask`` may only have lost observations since (else RLFFError). Without
    ``reprojection`` the returned ``err_px`` is None.
    """
    if data is None:
        data = prepare_fit(hn, obs, weighted)
    elif np.any(obs.mask & ~data.mask):
        raise RLFFError("observations were added to obs.mask after prepare_fit; call "
                        "prepare_fit again")
    st, uv = data.st, data.uv
    m = obs.mask.astype(np.float64)
    w = data.w * m[..., None]
    mom = moments(data.basis, w)
    h2_full = np.full((m.shape[0], 2, 2), np.nan)
    if model != "iso":
        h2_full, _, _ = weighted_fit(mom, "full")
    if symmetric:
        h2, x, cov = weighted_fit(mom, model)
    else:  # paper: symmetrise, then recover X with the reconstructed H_R
        h2 = 0.5 * (h2_full + np.swapaxes(h2_full, -1, -2))
        resid = uv - apply2(h2, st)
        x = (resid * m[..., None]).sum(1) / np.maximum(m.sum(1), 1.0)[:, None]
        cov = None
    hs0, hs1 = _apply2_el(np.nan_to_num(h2), st[..., 0], st[..., 1])
    xf = np.nan_to_num(x)
    r0 = uv[..., 0] - hs0 - xf[:, 0, None]
    r1 = uv[..., 1] - hs1 - xf[:, 1, None]
    chi2 = (w[..., 0] * r0 * r0 + 2 * w[..., 1] * r0 * r1 + w[..., 2] * r1 * r1).sum(1)
    err = _reprojection_px(hn, obs, h2, x) if reprojection else None
    return Fit(h2_full, h2, x, cov, chi2, err)


def collinearity_r2(hn: np.ndarray, obs: Observations, st: np.ndarray | None = None
                    ) -> np.ndarray:
    """Per feature R^2 = 1 - l_min / l_max of the scatter of its views' (s, t) (1: a line).

    ``st`` (N, V, 2): the normalised (s, t) of ``obs`` if already computed."""
    st = rays_n(hn, obs)[0] if st is None else st
    m = obs.mask[..., None].astype(np.float64)
    cnt = np.maximum(m.sum(1), 1.0)  # N, 1
    d = (st - ((st * m).sum(1) / cnt)[:, None, :]) * m
    scatter = np.matmul(np.swapaxes(d, 1, 2), d)
    ev = np.linalg.eigvalsh(scatter)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = 1.0 - ev[:, 0] / ev[:, 1]
    return np.where(ev[:, 1] > 0, r2, 1.0)


def antisymmetric_px(hn: np.ndarray, obs: Observations, h2_full: np.ndarray,
                     st: np.ndarray | None = None) -> np.ndarray:
    """RMS image displacement (px) caused by the antisymmetric part of H2 over the views.

    ``st`` (N, V, 2): the normalised (s, t) of ``obs`` if already computed."""
    st = rays_n(hn, obs)[0] if st is None else st
    m = obs.mask[..., None].astype(np.float64)
    cnt = np.maximum(m.sum(1), 1.0)  # N, 1
    d = st - ((st * m).sum(1) / cnt)[:, None, :]
    anti = 0.5 * (h2_full - np.swapaxes(h2_full, -1, -2))
    disp = apply2(np.linalg.inv(hn[2:4, 2:4]) @ anti, d)
    return np.sqrt((np.sum(disp ** 2, -1) * m[..., 0]).sum(1) / cnt[:, 0])
