"""Levenberg-Marquardt for calibration problems: a few global unknowns plus one small block of
unknowns per group of residuals (a board pose per capture), robust to outliers.

``scipy.optimize.least_squares`` with a sparse Jacobian solves each trust-region step
inexactly (LSMR); on a calibration, where the pixel scale, the radial distortion and the
board distances are strongly correlated, that stalls far from the minimum (on the simulated
27-capture session: still moving after 1,000 evaluations, principal point 0.4-1 px off).
Here the normal equations are small (globals + 6 per capture, ~200 unknowns) and solved
exactly every iteration, and the Jacobian is taken by forward differences in
``n_global + block_size`` residual evaluations (every block's q-th unknown is stepped at
once: a residual depends on its own group's block only). The robust loss is soft-L1 on each
observation's residual norm (iteratively reweighted). Pure numpy / scipy; blocks for the
solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix


@dataclass
class BlockLMResult:
    """``x`` solution, ``residuals`` at it, ``converged`` (step or cost change below the
    tolerances before ``max_iter``), ``iterations``, ``cost`` (robust, 0.5 sum rho)."""

    x: np.ndarray
    residuals: np.ndarray
    converged: bool
    iterations: int
    cost: float


def _robust(res: np.ndarray, dim: int, f_scale: float) -> tuple[float, np.ndarray]:
    """Soft-L1 cost of observations (residual vectors of ``dim``) and IRLS weights per row."""
    e2 = np.sum(res.reshape(-1, dim) ** 2, axis=1) / f_scale ** 2
    cost = float(f_scale ** 2 * np.sum(np.sqrt(1.0 + e2) - 1.0))
    return cost, np.repeat(1.0 / np.sqrt(1.0 + e2), dim)


def block_lm(fun: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, n_global: int,
             row_group: np.ndarray, block_size: int, x_scale: np.ndarray, f_scale: float,
             obs_dim: int = 2, max_iter: int = 100, xtol: float = 1e-10,
             ftol: float = 1e-12) -> BlockLMResult:
    """Minimise the soft-L1 cost of ``fun(x)`` (residual vector, ``obs_dim`` consecutive
    entries per observation) over ``x = [globals (n_global), block 0, block 1, ...]``.

    ``row_group[r]`` is the block residual ``r`` depends on (besides the globals);
    ``x_scale`` the typical size of each unknown (finite-difference steps, damping);
    ``f_scale`` the residual size above which the loss grows linearly. Stops when the scaled
    step is below ``xtol`` or the relative cost decrease below ``ftol``. Raises ValueError
    for inconsistent sizes. Blocks for ``max_iter`` iterations at most.
    """
    x = np.asarray(x0, dtype=float).copy()
    scale = np.asarray(x_scale, dtype=float)
    row_group = np.asarray(row_group, dtype=int)
    n = len(x)
    n_blocks = (n - n_global) // block_size
    if n_global + n_blocks * block_size != n or len(scale) != n:
        raise ValueError("x0 / x_scale do not match n_global + k * block_size unknowns")
    r = fun(x)
    if len(r) != len(row_group):
        raise ValueError(f"fun returned {len(r)} residuals, row_group has {len(row_group)}")
    cost, w = _robust(r, obs_dim, f_scale)
    rows = np.arange(len(r))
    lam, converged, it = 1e-3, False, 0
    for it in range(1, max_iter + 1):  # noqa: B007 -- the count is reported
        cols, vals = [], []
        for q in range(n_global):  # the globals: one evaluation each
            h = 1e-6 * scale[q]
            xp = x.copy()
            xp[q] += h
            cols.append(np.full(len(r), q))
            vals.append((fun(xp) - r) / h)
        for q in range(block_size):  # every block's q-th unknown at once
            idx = n_global + block_size * np.arange(n_blocks) + q
            h = 1e-6 * scale[idx]
            xp = x.copy()
            xp[idx] += h
            cols.append(n_global + block_size * row_group + q)
            vals.append((fun(xp) - r) / h[row_group])
        J = csr_matrix((np.concatenate(vals), (np.tile(rows, len(cols)),
                                               np.concatenate(cols))), shape=(len(r), n))
        Js = J.multiply(scale[None, :]).tocsr()  # in scaled unknowns
        A = (Js.T @ Js.multiply(w[:, None])).toarray()
        g = Js.T @ (w * r)
        diag = np.maximum(np.diag(A), 1e-12 * max(np.diag(A).max(), 1e-300))
        while True:
            try:
                step = -np.linalg.solve(A + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                if lam > 1e12:
                    return BlockLMResult(x, r, False, it, cost)
                continue
            x_new = x + step * scale
            r_new = fun(x_new)
            cost_new, w_new = _robust(r_new, obs_dim, f_scale)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            lam *= 4.0
            if lam > 1e12:
                return BlockLMResult(x, r, True, it, cost)  # no descent left: at the minimum
        small_step = np.linalg.norm(step) < xtol * (np.linalg.norm(x / scale) + xtol)
        small_drop = cost - cost_new <= ftol * cost
        x, r, w, cost = x_new, r_new, w_new, cost_new
        lam = max(lam / 3.0, 1e-9)
        if small_step or small_drop:
            converged = True
            break
    return BlockLMResult(x, r, converged, it, cost)
