"""Corrections of a light field's H that the scene itself determines (no board).

Two kinds, both written as an *index map* ``M`` (5x5) from the light field's 0-based indices
``[i, j, k, l, 1]`` to the indices H was made for, so the corrected intrinsics are ``H @ M``:

* :func:`view_grid_symmetries`: the view grid indexed from the other end or transposed (an
  exported folder named differently from the calibration's decoding). Discrete, so the data
  either clearly support one or none.
* :func:`fit_coupling`: the view-pixel coupling ``[k, l] += C [i - ic, j - jc]`` (views
  re-centred or cropped after calibration shift each view's principal point). Fitted robustly
  (scipy ``least_squares``, soft-L1) to the distance of every feature's flow from H's
  Lambertian flow curve. The component of ``C`` along that curve is a common depth shift no
  scene determines without a board; it is left as calibrated.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from rlff.calib.flows import (
    HConsistency,
    finite_rows,
    h_consistency,
    lambertian_flow,
    slopes_from_flows,
)
from rlff.lightfield import LightField

MIN_FLOWS = 30  # fewer features: nothing is fitted


def view_grid_symmetries(n_view_rows: int, n_view_cols: int) -> dict[str, np.ndarray]:
    """Name -> index map of the view-grid symmetries: flips of i and j and, for a square
    grid, the transpose (``"identity"`` included)."""
    out: dict[str, np.ndarray] = {}
    swaps = (False, True) if n_view_rows == n_view_cols else (False,)
    for swap, fi, fj in itertools.product(swaps, (False, True), (False, True)):
        m = np.eye(5)
        if swap:
            m[[0, 1]] = m[[1, 0]]
        if fi:  # H's i = (I - 1) - stored index
            m[0] = -m[0]
            m[0, 4] += n_view_cols - 1
        if fj:
            m[1] = -m[1]
            m[1, 4] += n_view_rows - 1
        name = "+".join(p for p, on in (("transpose", swap), ("flip_i", fi), ("flip_j", fj))
                        if on) or "identity"
        out[name] = m
    return out


def is_view_symmetry(index_map: np.ndarray) -> bool:
    """True when ``index_map`` only re-orders views (pixel rows of M are the identity's)."""
    m = np.asarray(index_map, dtype=float)
    return bool(np.allclose(m[2:], np.eye(5)[2:]) and np.allclose(np.abs(m[:2, :2]).sum(0), 1)
                and np.allclose(m[:2, 2:4], 0))


def reindex_views(lf: LightField, index_map: np.ndarray) -> LightField:
    """``lf`` with its views re-ordered so that ``lf.H`` applies directly (data and weight
    moved; H, D and metadata kept). Raises ValueError when ``index_map`` is not a symmetry
    of ``lf``'s view grid."""
    m = np.asarray(index_map, dtype=float)
    n_j, n_i = lf.n_view_rows, lf.n_view_cols
    jj, ii = (a.ravel() for a in np.mgrid[0:n_j, 0:n_i])
    src = np.stack([ii, jj, np.zeros(ii.size), np.zeros(ii.size), np.ones(ii.size)])
    ti, tj = np.rint(m @ src).astype(int)[:2]
    if (not is_view_symmetry(m) or min(ti.min(), tj.min()) < 0 or ti.max() >= n_i
            or tj.max() >= n_j or len(set(zip(ti.tolist(), tj.tolist(), strict=True))) != ii.size):
        raise ValueError("index_map is not a symmetry of this light field's view grid")
    data = np.empty_like(lf.data)
    data[tj, ti] = lf.data[jj, ii]
    weight = None
    if lf.weight is not None:
        weight = np.empty_like(lf.weight)
        weight[tj, ti] = lf.weight[jj, ii]
    return LightField(data, lf.H, lf.D, weight=weight, metadata=lf.metadata)


def coupling_index_map(C: np.ndarray, centre_ij: tuple[float, float]) -> np.ndarray:
    """Index map adding ``C @ [i - ic, j - jc]`` to ``[k, l]``: flows seen through
    ``H @ M`` are the stored flows plus ``C`` (px per view); the central view is unchanged."""
    m = np.eye(5)
    m[2:4, 0:2] = C
    m[2:4, 4] = -np.asarray(C, dtype=float) @ np.asarray(centre_ij, dtype=float)
    return m


@dataclass(frozen=True)
class CouplingFit:
    """A fitted view-pixel coupling correction.

    ``C`` (2x2, px per view) has no component along H's Lambertian flow curve; ``sigma`` is
    its one-sigma uncertainty per entry, ``noise_px_per_view`` the flows' robust scatter
    about the curve before the fit, ``consistency`` the score of the corrected H.
    """

    C: np.ndarray
    sigma: np.ndarray
    noise_px_per_view: float
    consistency: HConsistency

    @property
    def determined(self) -> bool:
        """Some entry of C is more than 3 sigma from zero."""
        return bool(np.any(np.abs(self.C) > 3.0 * self.sigma))


def fit_coupling(A: np.ndarray, H: np.ndarray, D: float, centre_ij: tuple[float, float]
                 ) -> CouplingFit | None:
    """Fit ``C`` so that ``H @ coupling_index_map(C, centre_ij)`` makes flows ``A`` (N, 2, 2)
    Lambertian. Blocks for the fit (milliseconds for a thousand features). Returns None for
    fewer than :data:`MIN_FLOWS` finite flows or a degenerate H."""
    from scipy.optimize import least_squares

    A = finite_rows(A)
    if len(A) < MIN_FLOWS:
        return None

    def resid_of(C: np.ndarray) -> np.ndarray:
        ac = A + C
        h2 = np.nan_to_num(slopes_from_flows(ac, H))
        lam = 0.5 * (h2[:, 0, 0] + h2[:, 1, 1])
        return (ac - lambertian_flow(H, lam)).reshape(len(A), 4)

    try:
        r0 = resid_of(np.zeros((2, 2)))
        h2 = np.nan_to_num(slopes_from_flows(A, H))
        lam0 = float(np.median(0.5 * (h2[:, 0, 0] + h2[:, 1, 1])))
        eps = 1e-3 * max(abs(lam0), 1e-3)
        tangent = (lambertian_flow(H, np.array([lam0 + eps]))
                   - lambertian_flow(H, np.array([lam0 - eps]))).reshape(4)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(tangent)) and np.all(np.isfinite(r0))
            and np.linalg.norm(tangent) > 0):
        return None
    q, _ = np.linalg.qr(np.c_[tangent / np.linalg.norm(tangent), np.eye(4)])
    basis = q[:, 1:4].T  # orthonormal complement of the tangent (3, 4)
    noise = max(float(1.4826 * np.median(np.abs(r0 - np.median(r0, axis=0)))), 1e-9)

    def fun(x: np.ndarray) -> np.ndarray:
        return resid_of((x @ basis).reshape(2, 2)).ravel() / noise

    try:
        sol = least_squares(fun, np.zeros(3), loss="soft_l1", f_scale=1.0)
        cov_x = np.linalg.inv(sol.jac.T @ sol.jac) * noise ** 2
    except (ValueError, np.linalg.LinAlgError):
        return None
    C = (sol.x @ basis).reshape(2, 2)
    sigma = np.sqrt(np.maximum(np.diag(basis.T @ cov_x @ basis), 0.0)).reshape(2, 2)
    return CouplingFit(C, sigma, noise, h_consistency(A, H @ coupling_index_map(C, centre_ij),
                                                      D))
