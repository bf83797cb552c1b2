"""RLFF extraction as published (Tsai, Corke, Peynot, Dansereau, RA-L 2021): ``mode="paper"``.

1. SIFT in every sub-aperture view; RootSIFT descriptors; each central-view feature is matched
   to each other view by Euclidean descriptor distance with Lowe's ratio test inside a search
   window that grows with the view's distance from the centre (small LF baseline).
2. Observations [i, j, k, l] become rays through H; [u, v] = H2 [s, t] + X is solved by
   unconstrained least squares (2x3 unknowns), H2 symmetrised and eigendecomposed, X
   re-estimated with the reconstructed H_R.
3. Features are filtered by number of views, collinearity of views, the antisymmetric
   residual of H2 and the reprojection error (see :mod:`rlff.features.estimate`).

The SIFT detection helpers here are shared with ``mode="fast"``.
"""

from __future__ import annotations

import numpy as np

from rlff.features.estimate import RLFFOptions, apply_weight_mask, estimate_rlff
from rlff.features.fit import Observations
from rlff.features.sift import sift_detect
from rlff.features.types import RLFFSet
from rlff.lightfield import LightField


def _match_view(kl_c: np.ndarray, desc_c: np.ndarray, kl_v: np.ndarray, desc_v: np.ndarray,
                radius_px: float, ratio: float) -> np.ndarray:
    """Index into view features of each central feature's match, -1 if none (ratio test,
    search window, one-to-one by best distance)."""
    n = len(kl_c)
    match = np.full(n, -1, dtype=int)
    if len(kl_v) == 0 or n == 0:
        return match
    d2 = np.maximum(2.0 - 2.0 * desc_c @ desc_v.T, 0.0)  # unit-norm descriptors
    far = (np.abs(kl_c[:, None, 0] - kl_v[None, :, 0]) > radius_px) | (
        np.abs(kl_c[:, None, 1] - kl_v[None, :, 1]) > radius_px)
    d2[far] = np.inf
    if d2.shape[1] >= 2:
        part = np.partition(d2, 1, axis=1)
        best, second = part[:, 0], part[:, 1]
    else:
        best, second = d2[:, 0], np.full(n, np.inf)
    idx = np.argmin(d2, axis=1)
    ok = np.isfinite(best) & (np.sqrt(best) < ratio * np.sqrt(second))
    # one-to-one: a view feature goes to the central feature closest in descriptor space
    cand = np.flatnonzero(ok)
    cand = cand[np.argsort(best[cand])]
    _, first = np.unique(idx[cand], return_index=True)
    winners = cand[first]
    match[winners] = idx[winners]
    return match


def extract_paper(lf: LightField, views: np.ndarray, opts: RLFFOptions) -> RLFFSet:
    """Paper-mode RLFFs of ``lf`` given its gray uint8 views (J, I, L, K)."""
    n_j, n_i = views.shape[:2]
    jc, ic = lf.center
    kl_c, desc_c = sift_detect(views[jc, ic], opts)
    n = len(kl_c)
    if n == 0:
        return RLFFSet.empty()
    shape = (n, n_j * n_i)
    obs = Observations(i=np.zeros(shape), j=np.zeros(shape), k=np.full(shape, np.nan),
                       l=np.full(shape, np.nan), mask=np.zeros(shape, bool))
    for j in range(n_j):
        for i in range(n_i):
            v = j * n_i + i
            obs.i[:, v], obs.j[:, v] = i, j
            if (j, i) == (jc, ic):
                obs.k[:, v], obs.l[:, v] = kl_c[:, 0], kl_c[:, 1]
                obs.mask[:, v] = True
                continue
            kl_v, desc_v = sift_detect(views[j, i], opts, limit=False)
            radius = opts.max_disparity_px_per_view * max(abs(j - jc), abs(i - ic)) \
                + opts.search_margin_px
            m = _match_view(kl_c, desc_c, kl_v, desc_v, radius, opts.ratio_test)
            ok = m >= 0
            obs.k[ok, v], obs.l[ok, v] = kl_v[m[ok], 0], kl_v[m[ok], 1]
            obs.mask[:, v] = ok
    apply_weight_mask(lf, obs, opts.min_weight)
    return estimate_rlff(lf, obs, desc_c, opts, weighted=False, symmetric=False)
