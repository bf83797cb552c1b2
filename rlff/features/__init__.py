"""Refracted light-field features: the RLFF set, shared estimation, fast and paper extraction.

``extract_rlff(lf, mode)`` is the entry point; :mod:`rlff.features.estimate` (options, views,
the fit of one feature's rays) is shared by :mod:`rlff.features.fast` (central-view SIFT tracked
with Lucas-Kanade) and :mod:`rlff.features.paper` (SIFT in every view, as Tsai et al. 2021);
:mod:`rlff.features.sift` detects SIFT/RootSIFT for both.
"""

from rlff.features.extract import extract_rlff
from rlff.features.overlay import render_overlay_png
from rlff.features.types import RLFFError, RLFFSet

__all__ = ["RLFFError", "RLFFSet", "extract_rlff", "render_overlay_png"]
