"""Per-feature view-to-view flows of a light field and how well an H explains them.

A Lambertian point moves linearly across the views: its pixel follows
``[k, l] = [k0, l0] + A [i - i0, j - j0]`` with a 2x2 *flow* ``A`` (pixels per view) that
depends only on the data. H turns a flow into the feature's ray slopes ``H2 = Q P^-1`` with
``P = H_st,ij + H_st,kl A`` and ``Q = H_uv,ij + H_uv,kl A`` (the blocks of H acting on view
and on pixel indices). A right H gives Lambertian points an isotropic, symmetric ``H2``:
equal depths along x and y. Pure numpy; nothing here blocks or raises for bad data (NaN
propagates, non-finite rows are ignored by the scores).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlff.features import RLFFSet

SLOPE_INCONSISTENCY_THRESHOLD = 0.1  # as RLFFOptions.slope_inconsistency_threshold
SYSTEMATIC_MIN = 0.05  # |median (lx - ly) / (|lx| + |ly|)| above this ...
SYSTEMATIC_N_SE = 4.0  # ... and this many standard errors from zero: systematic x/y disagreement


def h_blocks(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(H_st,ij, H_st,kl, H_uv,ij, H_uv,kl)``: the 2x2 blocks of a 5x5 H."""
    H = np.asarray(H, dtype=float)
    return H[0:2, 0:2], H[0:2, 2:4], H[2:4, 0:2], H[2:4, 2:4]


def slopes_from_features(rlffs: RLFFSet, D: float) -> np.ndarray:
    """Symmetric slope matrices H2 (N, 2, 2) of RLFFs: ``sum_k (-D / pz_k) v_k v_k^T``."""
    with np.errstate(divide="ignore"):
        lam = np.stack([-D / rlffs.pz1, -D / rlffs.pz2], -1)  # pz = inf -> 0
    th = np.stack([rlffs.theta1, rlffs.theta2], -1)
    v = np.stack([np.cos(th), np.sin(th)], -2)  # N, 2 (xy), 2 (k)
    return np.einsum("nak,nk,nbk->nab", v, lam, v)


def flows_from_features(rlffs: RLFFSet, H: np.ndarray, D: float) -> np.ndarray:
    """Flows A (N, 2, 2), pixels per view, of features extracted with intrinsics ``H``.

    Inverts ``H2 P = Q``: ``A = (H2 H_st,kl - H_uv,kl)^-1 (H_uv,ij - H2 H_st,ij)``, so no
    second extraction is needed. Rows whose system is singular are NaN.
    """
    h2 = slopes_from_features(rlffs, D)
    a_ij, a_kl, b_ij, b_kl = h_blocks(H)
    lhs = h2 @ a_kl - b_kl
    rhs = b_ij - h2 @ a_ij
    out = np.full_like(h2, np.nan)
    with np.errstate(all="ignore"):
        ok = np.isfinite(lhs).all(axis=(1, 2)) & (np.abs(np.linalg.det(lhs)) > 1e-300)
    if np.any(ok):
        out[ok] = np.linalg.solve(lhs[ok], rhs[ok])
    return out


def slopes_from_flows(A: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Slope matrices H2 (N, 2, 2) that ``H`` gives flows ``A`` (N, 2, 2); not symmetrised
    (for a consistent H they come out symmetric)."""
    a_ij, a_kl, b_ij, b_kl = h_blocks(H)
    with np.errstate(all="ignore"):
        return (b_ij + b_kl @ A) @ np.linalg.pinv(a_ij + a_kl @ A)


def lambertian_flow(H: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Flows (N, 2, 2) ``H`` assigns to Lambertian points of slope ``lam`` (N,) (= -D/Pz):
    ``A = -(H_uv,kl - lam H_st,kl)^-1 (H_uv,ij - lam H_st,ij)``."""
    a_ij, a_kl, b_ij, b_kl = h_blocks(H)
    lam = np.asarray(lam, dtype=float)[:, None, None]
    return -np.linalg.solve(b_kl - lam * a_kl, b_ij - lam * a_ij)


def anisotropy(m: np.ndarray) -> np.ndarray:
    """``sqrt(2) |M - tr(M)/2 I|_F / |tr M|`` per matrix (N, 2, 2): the RLFF slope
    inconsistency |l1 - l2| / |l1 + l2| for a symmetric M; an antisymmetric part adds to it.
    Non-finite results are inf."""
    tr = m[:, 0, 0] + m[:, 1, 1]
    dev = m - 0.5 * tr[:, None, None] * np.eye(2)
    with np.errstate(divide="ignore", invalid="ignore"):
        si = math.sqrt(2.0) * np.linalg.norm(dev, axis=(1, 2)) / np.abs(tr)
    return np.nan_to_num(si, nan=np.inf)


def isotropic_flow_fraction(A: np.ndarray) -> float:
    """Fraction of flows that are isotropic (``A ~ d I``): the data look like a Lambertian
    scene seen by a camera with square views and pixels, whatever H says."""
    return float(np.mean(anisotropy(A) <= SLOPE_INCONSISTENCY_THRESHOLD)) if len(A) else 0.0


@dataclass(frozen=True)
class HConsistency:
    """How well an H explains features' flows as Lambertian points (figures only).

    ``lambertian_fraction``: share of features whose slopes are isotropic;
    ``front_fraction``: share in front of the camera (mean slope -> positive depth);
    ``plausible_fraction``: share that are both (what a Lambertian scene shows through a
    right H). ``median_pz_x_m`` / ``median_pz_y_m``: median depths from the x slope ``H2[0, 0]`` and
    the y slope ``H2[1, 1]`` (units of H; metres when metric). ``xy_disagreement``: median of
    ``(lx - ly) / (|lx| + |ly|)``, ``xy_disagreement_se`` its robust standard error.
    """

    n_features: int
    lambertian_fraction: float
    front_fraction: float
    plausible_fraction: float
    median_pz_x_m: float
    median_pz_y_m: float
    xy_disagreement: float
    xy_disagreement_se: float

    @property
    def systematic_xy(self) -> bool:
        """x and y slopes disagree systematically (not by scatter)."""
        d, se = abs(self.xy_disagreement), self.xy_disagreement_se
        return bool(d > SYSTEMATIC_MIN and d > SYSTEMATIC_N_SE * se)


def finite_rows(A: np.ndarray) -> np.ndarray:
    """The flows of ``A`` (N, 2, 2) with all entries finite."""
    return A[np.isfinite(A).all(axis=(1, 2))]


def h_consistency(A: np.ndarray, H: np.ndarray, D: float = 1.0) -> HConsistency:
    """Score ``H`` on flows ``A`` (N, 2, 2); non-finite flows are ignored."""
    A = finite_rows(A)
    n = len(A)
    if n == 0:
        return HConsistency(0, *([math.nan] * 7))
    h2 = np.nan_to_num(slopes_from_flows(A, H), nan=0.0, posinf=0.0, neginf=0.0)
    iso = anisotropy(h2) <= SLOPE_INCONSISTENCY_THRESHOLD
    front = (h2[:, 0, 0] + h2[:, 1, 1]) * D < 0  # slope -D/Pz < 0: Pz > 0
    lx, ly = h2[:, 0, 0], h2[:, 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (lx - ly) / (np.abs(lx) + np.abs(ly))
        pzx, pzy = -D / lx, -D / ly
    r = r[np.isfinite(r)]
    med = float(np.median(r)) if len(r) else math.nan
    mad = 1.4826 * float(np.median(np.abs(r - med))) if len(r) else math.nan
    return HConsistency(
        n_features=n, lambertian_fraction=float(np.mean(iso)),
        front_fraction=float(np.mean(front)), plausible_fraction=float(np.mean(iso & front)),
        median_pz_x_m=_finite_median(pzx), median_pz_y_m=_finite_median(pzy),
        xy_disagreement=med, xy_disagreement_se=1.2533 * mad / math.sqrt(max(len(r), 1)))


def _finite_median(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else math.nan
