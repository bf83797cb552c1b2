"""Fast RLFF extraction (``mode="fast"``, the default): detect once, track, fit symmetric H2.

Differences from the paper (:mod:`rlff.features.paper`):

* SIFT runs on the central view only; each feature is tracked into every other view with
  pyramidal Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) on lightly blurred uint8 views.
  Views are visited ring by ring outwards from the centre; each ring starts from the flow
  predicted by a per-feature linear model ``flow = A [di, dj]`` fitted to the rings already
  tracked, so only the first ring needs a pyramid search.
* Each observation gets a 2x2 localisation covariance ``sigma_r^2 G^-1`` (G: structure
  tensor of the central-view window, sigma_r: the tracking residual), which weights a
  least-squares fit of a *symmetric* H2 directly; its covariance gives ``sigma_pz1/2`` and a
  significance test for the refracted / Lambertian decision.
* Observations far from the first fit are trimmed and the feature refitted once.

Work is spread over ``opts.n_threads`` threads (OpenCV and numpy release the GIL): colour
views are converted to gray per view row, SIFT on the central view runs while the other views
are converted to uint8 and blurred, the views of one ring are tracked concurrently and the
features are fitted in chunks. Results do not depend on the number of threads.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from rlff.features.estimate import (
    RLFFOptions,
    apply_weight_mask,
    check_view_grid,
    estimate_rlff,
    to_uint8,
    uint8_scale,
)
from rlff.features.fit import Observations, inv2
from rlff.features.sift import sift_detect
from rlff.features.types import RLFFSet
from rlff.lightfield import LightField

_MIN_GRADIENT_RMS = 2.0  # grey levels / px: weaker windows (flat, saturated) are not tracked
_SIGMA_FLOOR_GREY = 0.5  # grey levels: quantisation + interpolation floor of the residual
_LK_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.001)
_FIRST_RING_LEVELS = 2  # pyramid levels searched for ring 1 (no flow prediction yet)


class _Serial(Executor):
    """Runs submitted calls immediately in the calling thread (``n_threads == 1``)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        fut: Future = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut

    def map(self, fn: Callable[..., Any], *iterables: Iterable[Any], timeout: float | None = None,
            chunksize: int = 1) -> Iterator[Any]:
        return iter([fn(*args) for args in zip(*iterables, strict=True)])


def _structure_images(img: np.ndarray, win: int) -> np.ndarray:
    """Window sums (3, H, W) of gx^2, gx gy, gy^2 (grey levels^2) of a uint8 image."""
    gx = cv2.Scharr(img, cv2.CV_32F, 1, 0, scale=1.0 / 32.0)
    gy = cv2.Scharr(img, cv2.CV_32F, 0, 1, scale=1.0 / 32.0)
    return np.stack([cv2.boxFilter(a, cv2.CV_32F, (win, win), normalize=False)
                     for a in (gx * gx, gx * gy, gy * gy)])


def _structure_tensor(box: np.ndarray, kl: np.ndarray) -> np.ndarray:
    """Structure tensors (N, 2, 2) at the pixels nearest to ``kl`` (N, 2) from
    :func:`_structure_images`."""
    h, w = box.shape[1:]
    r = np.clip(np.rint(kl[:, 1]).astype(int), 0, h - 1)
    c = np.clip(np.rint(kl[:, 0]).astype(int), 0, w - 1)
    xx, xy, yy = box[:, r, c].astype(np.float64)
    return np.stack([np.stack([xx, xy], -1), np.stack([xy, yy], -1)], -2)


def _rings(n_j: int, n_i: int, jc: int, ic: int) -> list[list[tuple[int, int]]]:
    rings: dict[int, list[tuple[int, int]]] = {}
    for j in range(n_j):
        for i in range(n_i):
            r = max(abs(j - jc), abs(i - ic))
            if r:
                rings.setdefault(r, []).append((j, i))
    return [rings[r] for r in sorted(rings)]


def _fit_linear_flow(flow: np.ndarray, dij: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per feature A (N, 2, 2) with flow (V, N, 2) ~ A @ dij (V, 2), valid (V, N)."""
    m = valid.astype(np.float64)
    f = np.where(valid[..., None], flow, 0.0)
    fd = np.einsum("vna,vb->nab", f, dij)
    dd = (m.T @ (dij[:, :, None] * dij[:, None, :]).reshape(-1, 4)).reshape(-1, 2, 2)
    return np.matmul(fd, inv2(dd + 1e-9 * np.eye(2)))


def track_features(tracked: np.ndarray, kl0: np.ndarray, centre: tuple[int, int],
                   g: np.ndarray, opts: RLFFOptions, pool: Executor | None = None
                   ) -> Observations:
    """Lucas-Kanade tracks of central-view points ``kl0`` (N, 2) px into every view.

    ``tracked`` (J, I, L, K) uint8 views to track in, ``g`` (N, 2, 2) structure tensors of
    the central-view windows (grey levels^2). Views of one ring run concurrently on ``pool``.
    """
    pool = pool or _Serial()
    n_j, n_i, h, w = tracked.shape
    jc, ic = centre
    n, n_v = len(kl0), n_j * n_i
    win = int(opts.lk_window_px)
    half = win // 2
    g_ok = np.linalg.eigvalsh(g)[:, 0] / win ** 2 >= _MIN_GRADIENT_RMS ** 2
    g_inv = inv2(np.where(g_ok[:, None, None], g, np.eye(2)))
    kl_v = np.full((n_v, n, 2), np.nan)  # per view, contiguous rows
    err_v = np.zeros((n_v, n))
    ok_v = np.zeros((n_v, n), bool)
    vc = jc * n_i + ic
    kl_v[vc], ok_v[vc] = kl0, g_ok
    central = tracked[jc, ic]
    pts0 = kl0.astype(np.float32).reshape(-1, 1, 2)
    jj, ii = np.divmod(np.arange(n_v), n_i)
    dij_all = np.stack([ii - ic, jj - jc], -1).astype(np.float64)
    a = np.zeros((n, 2, 2))

    def lk(view: int, pred: np.ndarray, levels: int) -> tuple[np.ndarray, ...]:
        return cv2.calcOpticalFlowPyrLK(
            central, tracked[view // n_i, view % n_i], pts0, pred, winSize=(win, win),
            maxLevel=levels, criteria=_LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)

    for r, ring in enumerate(_rings(n_j, n_i, jc, ic), start=1):
        views = np.array([j * n_i + i for j, i in ring])
        preds = [(kl0 + a @ dij_all[v]).astype(np.float32).reshape(-1, 1, 2) for v in views]
        levels = [_FIRST_RING_LEVELS if r == 1 else 0] * len(views)
        for v, (pts, status, err) in zip(views, pool.map(lk, views, preds, levels),
                                         strict=True):
            # OpenCV leaves position and error undefined (garbage, NaN) for lost points: park
            # them at the central position with zero error, masked out, so no NaN reaches the
            # weighted fit (0 * NaN is NaN).
            pts, err = pts.reshape(-1, 2), err.reshape(-1)
            lost = (status.reshape(-1) != 1) | ~np.isfinite(err) | ~np.isfinite(pts).all(1)
            kl_v[v] = np.where(lost[:, None], kl0, pts)
            err_v[v] = np.where(lost, 0.0, err)
            ok_v[v] = ~lost
        p = kl_v[views]
        ok_v[views] &= (g_ok & (err_v[views] <= opts.lk_max_error)
                        & (p[..., 0] >= half) & (p[..., 0] <= w - 1 - half)
                        & (p[..., 1] >= half) & (p[..., 1] <= h - 1 - half))
        a = _fit_linear_flow(kl_v - kl0, dij_all, ok_v)
    sigma2 = np.maximum(1.25 * err_v.T, _SIGMA_FLOOR_GREY) ** 2
    sigma2[:, vc] = _SIGMA_FLOOR_GREY ** 2
    shape = (n, n_v)
    return Observations(i=np.broadcast_to(ii.astype(float), shape).copy(),
                        j=np.broadcast_to(jj.astype(float), shape).copy(),
                        k=kl_v[..., 0].T.copy(), l=kl_v[..., 1].T.copy(), mask=ok_v.T.copy(),
                        cov=sigma2[..., None, None] * g_inv[:, None])


def _blur_row(data: np.ndarray, j: int, scale: tuple[float, float], sigma_px: float,
              out: np.ndarray) -> None:
    """Views of view row ``j`` to uint8, Gaussian-blurred by ``sigma_px`` (+-2 sigma taps)."""
    ksize = 2 * int(np.ceil(2.0 * sigma_px)) + 1
    for i in range(data.shape[1]):
        to_uint8(data[j, i], scale, out[j, i])
        if sigma_px > 0:
            cv2.GaussianBlur(out[j, i], (ksize, ksize), sigma_px, dst=out[j, i])


def _gray(lf: LightField, pool: Executor) -> np.ndarray:
    """Gray float32 samples (J, I, L, K) of ``lf`` (Rec. 601 weights, as ``LightField.gray``);
    RGB(A) views are converted one view row per task with ``cv2.cvtColor``."""
    data = lf.data
    if data.ndim == 4:
        return data
    if data.shape[-1] not in (3, 4):
        return lf.gray().data
    code = cv2.COLOR_RGB2GRAY if data.shape[-1] == 3 else cv2.COLOR_RGBA2GRAY
    out = np.empty(data.shape[:4], np.float32)

    def row(j: int) -> None:
        for i in range(data.shape[1]):
            cv2.cvtColor(np.ascontiguousarray(data[j, i]), code, dst=out[j, i])

    list(pool.map(row, range(data.shape[0])))
    return out


def extract_fast(lf: LightField, opts: RLFFOptions,
                 timings: dict[str, float] | None = None) -> RLFFSet:
    """Fast-mode RLFFs of ``lf`` (see the module docstring).

    Blocks; uses up to ``opts.n_threads`` threads. ``timings``, if given, receives the wall
    time (s) of each stage, added to any value present: "scale" (gray, range scan), "sift" (SIFT on
    the central view while the other threads convert and blur the views), "blur_wait" (views
    still being blurred after SIFT), "track", "estimate". Raises RLFFError for a view grid
    below 3x3, images below 16x16 px or non-finite samples; returns an empty set for constant
    data.
    """
    clock = _StageClock(timings)
    check_view_grid(lf)
    n_threads = max(1, int(opts.n_threads))
    with (ThreadPoolExecutor(n_threads) if n_threads > 1 else _Serial()) as pool:
        data = _gray(lf, pool)
        scale = uint8_scale(data, pool)
        if scale is None:
            return RLFFSet.empty()
        clock.lap("scale")
        half = int(opts.lk_window_px) // 2
        central = to_uint8(data[lf.center], scale)
        sift = pool.submit(sift_detect, central, opts, border_px=half + 1)
        tracked = np.empty(data.shape, dtype=np.uint8)
        jc, ic = lf.center
        sigma = float(opts.track_blur_sigma_px)
        rows = [jc] + [j for j in range(data.shape[0]) if j != jc]  # centre first
        blurs = [pool.submit(_blur_row, data, j, scale, sigma, tracked) for j in rows]
        blurs[0].result()
        box = pool.submit(_structure_images, tracked[jc, ic], int(opts.lk_window_px))
        kl0, desc = sift.result()
        clock.lap("sift")
        for b in blurs:
            b.result()
        clock.lap("blur_wait")
        if len(kl0) == 0:
            return RLFFSet.empty()
        g = _structure_tensor(box.result(), kl0)
        obs = track_features(tracked, kl0, lf.center, g, opts, pool)
        clock.lap("track")
        apply_weight_mask(lf, obs, opts.min_weight)
        # features are fitted independently: split them over the threads (numpy releases
        # the GIL in its array loops)
        chunks = np.array_split(np.arange(len(kl0)), n_threads if len(kl0) >= 128 else 1)
        parts = pool.map(lambda idx: estimate_rlff(lf, _rows(obs, idx), desc[idx], opts,
                                                   weighted=True, symmetric=True), chunks)
        out = RLFFSet.concat(list(parts))
    clock.lap("estimate")
    return out


def _rows(obs: Observations, idx: np.ndarray) -> Observations:
    """Observations of the features ``idx`` (contiguous indices give views, not copies)."""
    sl = slice(int(idx[0]), int(idx[-1]) + 1) if len(idx) else slice(0, 0)
    return Observations(i=obs.i[sl], j=obs.j[sl], k=obs.k[sl], l=obs.l[sl],
                        mask=obs.mask[sl].copy(),
                        cov=None if obs.cov is None else obs.cov[sl])


class _StageClock:
    """Records wall time (s) between laps into a dict (no-op without one)."""

    def __init__(self, out: dict[str, float] | None) -> None:
        self.out = out
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.out is not None:
            now = time.perf_counter()
            self.out[name] = self.out.get(name, 0.0) + now - self.t
            self.t = now
