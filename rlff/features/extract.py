"""The one entry point of RLFF extraction: :func:`extract_rlff` (fast or paper mode)."""

from __future__ import annotations

from typing import Any

from rlff.features.estimate import make_options, prepare_views
from rlff.features.fast import extract_fast
from rlff.features.paper import extract_paper
from rlff.features.types import RLFFError, RLFFSet
from rlff.lightfield import LightField


def extract_rlff(lf: LightField, mode: str = "fast", **options: Any) -> RLFFSet:
    """Extract refracted light-field features from ``lf`` (colour is converted to gray).

    ``mode="paper"`` follows Tsai et al. 2021: SIFT in every view, RootSIFT matching to the
    central view, unconstrained least squares then symmetrisation. ``mode="fast"`` (default)
    detects in the central view only, tracks features into the other views with pyramidal
    Lucas-Kanade and fits a symmetric H2 by weighted least squares, giving ``sigma_pz1/2``.
    Options are the fields of :class:`rlff.features.estimate.RLFFOptions` (e.g. ``min_views``,
    ``max_reprojection_px``, ``slope_inconsistency_threshold``).

    Runs synchronously. Fast mode on a 13x13x434x625 LF with two free cores (``n_threads``
    threads): about 0.2 s with ``max_features=400``, 0.7 s with the default 2000; paper mode
    takes about a minute. Raises :class:`RLFFError` for a
    non-LightField, fewer than 3x3 views, pixel arrays smaller than 16x16, non-finite
    samples, an unknown mode or unknown options.
    Returns an empty RLFFSet when nothing can be detected (e.g. a textureless LF).
    """
    if not isinstance(lf, LightField):
        raise RLFFError(f"extract_rlff needs a rlff.LightField, got {type(lf).__name__}")
    if mode not in ("fast", "paper"):
        raise RLFFError(f"unknown RLFF mode {mode!r}; use 'fast' or 'paper'")
    opts = make_options(mode, lf, **options)
    if mode == "fast":
        return extract_fast(lf, opts)
    views = prepare_views(lf)
    if views is None:
        return RLFFSet.empty()
    return extract_paper(lf, views, opts)
