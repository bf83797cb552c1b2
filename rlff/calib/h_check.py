"""Check a light field's H against the light field itself, warn, and correct where determined.

:func:`check_h` recovers every feature's view-to-view flow from RLFFs (extracted once with
``lf.H``) and asks whether H makes them Lambertian (:mod:`rlff.calib.flows`). When most
features look astigmatic or x and y depths disagree systematically, it searches the
corrections the data determine (:mod:`rlff.calib.h_refine`): first the view-grid symmetries,
then, when the scene's raw flows are isotropic (a Lambertian scene seen by a square camera),
the view-pixel coupling. A correction is accepted only when it makes most features consistent,
removes any systematic x/y disagreement and, for the symmetries, clearly beats every other
candidate -- so a correct H is left alone (its identity wins or ties, ties keep it), and a
refracting scene is not "corrected": no view symmetry removes real astigmatism, and the
coupling is not fitted when the raw flows themselves are anisotropic.

:class:`HCalibrationWarning` is raised by :func:`warn_h_check` with the figures;
:func:`apply_h_check` returns the corrected light field.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rlff.calib.flows import (
    HConsistency,
    finite_rows,
    flows_from_features,
    h_consistency,
    isotropic_flow_fraction,
)
from rlff.calib.h_refine import (
    CouplingFit,
    coupling_index_map,
    fit_coupling,
    is_view_symmetry,
    reindex_views,
    view_grid_symmetries,
)
from rlff.features import RLFFError, RLFFSet, extract_rlff
from rlff.lightfield import LightField

MIN_FEATURES = 30  # fewer features: inconclusive (no verdict, no warning)
WARN_LAMBERTIAN_FRACTION = 0.5  # below: "most features look astigmatic"
WARN_FRONT_FRACTION = 0.5  # below: "most features lie behind the camera"
ACCEPT_MIN_FRACTION = 0.6  # a correction must make at least this fraction consistent ...
ACCEPT_MIN_GAIN = 0.3  # ... gain this much (unless it only removes a systematic x/y bias) ...
ACCEPT_MIN_MARGIN = 0.2  # ... and, for a view symmetry, beat every other one by this much
CHECK_MAX_FEATURES = 600  # features check_h extracts when none are given


class HCalibrationWarning(UserWarning):
    """H does not fit the light field: most features look astigmatic, or x and y depths
    disagree systematically. The message carries the figures and what was done."""


@dataclass(frozen=True)
class HCheck:
    """Result of :func:`check_h`.

    ``verdict``: "ok", "inconsistent" (H does not fit, no correction supported), "corrected"
    (``H @ index_map`` fits) or "inconclusive" (too few features). ``index_map`` (5x5) maps
    the light field's indices to those H was made for (identity unless corrected);
    ``correction`` names it ("identity", "flip_i+flip_j", "coupling", ...). ``candidates``:
    the score of every correction tried; ``coupling``: the coupling fit, if one was accepted;
    ``median_reprojection_px``: how consistently the features' rays follow one slope across
    the views (median RMS over views of the observation-to-model distance, px).
    """

    verdict: str
    given: HConsistency | None
    corrected: HConsistency | None = None
    correction: str = "identity"
    index_map: np.ndarray = field(default_factory=lambda: np.eye(5))
    candidates: dict[str, HConsistency] = field(default_factory=dict)
    coupling: CouplingFit | None = None
    median_reprojection_px: float = float("nan")

    @property
    def fits(self) -> bool:
        """True when H as given fits the data (or the check could not tell)."""
        return self.verdict in ("ok", "inconclusive")

    def message(self) -> str:
        """One paragraph with the figures (empty when H fits)."""
        if self.fits or self.given is None:
            return ""
        g = self.given
        text = (f"H does not fit this light field: {100 * g.lambertian_fraction:.1f} % of "
                f"{g.n_features} features look Lambertian, {100 * g.front_fraction:.1f} % lie in "
                f"front of the camera; median depth from x slopes "
                f"{g.median_pz_x_m:.3g}, from y slopes {g.median_pz_y_m:.3g} (units of H); "
                f"x/y slope disagreement {g.xy_disagreement:+.3f} +- "
                f"{g.xy_disagreement_se:.3f}; slopes consistent across views to "
                f"{self.median_reprojection_px:.3f} px (median).")
        if self.verdict == "corrected" and self.corrected is not None:
            c = self.corrected
            if self.coupling is None:
                how = f"the view grid re-indexed ({self.correction})"
            else:
                how = (f"the view-pixel coupling refined by C = "
                       f"{np.round(self.coupling.C, 4).tolist()} px/view (the common depth "
                       f"offset is not determined without a board and is kept)")
            text += (f" Corrected with {how}: {100 * c.lambertian_fraction:.1f} % Lambertian "
                     f"({100 * c.front_fraction:.1f} % in front), "
                     f"depths x {c.median_pz_x_m:.3g} / y {c.median_pz_y_m:.3g}.")
        else:
            text += (" No correction is supported by the data: the scene may be mostly "
                     "refractive, or H needs a board calibration (rlff-capture calibrate).")
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (for metadata and reports)."""
        return {"verdict": self.verdict, "correction": self.correction,
                "median_reprojection_px": self.median_reprojection_px,
                "index_map": np.asarray(self.index_map).tolist(),
                "given": asdict(self.given) if self.given else None,
                "corrected": asdict(self.corrected) if self.corrected else None,
                "coupling_px_per_view": None if self.coupling is None
                else self.coupling.C.tolist(),
                "message": self.message()}


def _fits(c: HConsistency) -> bool:
    return (c.lambertian_fraction >= WARN_LAMBERTIAN_FRACTION
            and c.front_fraction >= WARN_FRONT_FRACTION and not c.systematic_xy)


def _accept(c: HConsistency, given: HConsistency) -> bool:
    """A correction's score ``c`` is good enough to replace ``given``."""
    if c.plausible_fraction < ACCEPT_MIN_FRACTION or c.systematic_xy:
        return False
    if c.plausible_fraction >= given.plausible_fraction + ACCEPT_MIN_GAIN:
        return True
    return given.systematic_xy and c.plausible_fraction >= given.plausible_fraction - 0.05


def check_h(lf: LightField, features: RLFFSet | None = None,
            allow_correction: bool = True) -> HCheck:
    """Check ``lf.H`` against ``lf``'s own features; find a correction if it does not fit.

    ``features``: RLFFs already extracted from ``lf`` with ``lf.H`` (then nothing is
    extracted); otherwise up to :data:`CHECK_MAX_FEATURES` are (blocks ~0.1-0.5 s). Never
    raises for data it cannot judge (too few features, views too small for RLFF): verdict
    "inconclusive".
    """
    if features is None:
        try:
            features = extract_rlff(lf, max_features=CHECK_MAX_FEATURES)
        except RLFFError:
            return HCheck("inconclusive", None)
    A = finite_rows(flows_from_features(features, lf.H, lf.D))
    if len(A) < MIN_FEATURES:
        return HCheck("inconclusive", None)
    reproj = float(np.median(features.reprojection_error))
    given = h_consistency(A, lf.H, lf.D)
    if _fits(given):
        return HCheck("ok", given, median_reprojection_px=reproj)
    if not allow_correction:
        return HCheck("inconsistent", given, median_reprojection_px=reproj)
    sym = view_grid_symmetries(lf.n_view_rows, lf.n_view_cols)
    table = {name: h_consistency(A, lf.H @ m, lf.D) for name, m in sym.items()}
    ranked = sorted(table, key=lambda k: -table[k].plausible_fraction)
    best = ranked[0]
    runner_up = table[ranked[1]].plausible_fraction if len(ranked) > 1 else 0.0
    if (best != "identity" and _accept(table[best], given)
            and table[best].plausible_fraction >= runner_up + ACCEPT_MIN_MARGIN):
        return HCheck("corrected", given, table[best], best, sym[best], table,
                      median_reprojection_px=reproj)
    if isotropic_flow_fraction(A) >= ACCEPT_MIN_FRACTION:
        jc, ic = lf.center
        fit = fit_coupling(A, lf.H, lf.D, (ic, jc))
        if fit is not None:
            table["coupling"] = fit.consistency
            if fit.determined and _accept(fit.consistency, given):
                return HCheck("corrected", given, fit.consistency, "coupling",
                              coupling_index_map(fit.C, (ic, jc)), table, fit, reproj)
    return HCheck("inconsistent", given, candidates=table, median_reprojection_px=reproj)


def warn_h_check(check: HCheck, stacklevel: int = 2) -> None:
    """Issue an :class:`HCalibrationWarning` with the figures when H does not fit."""
    if not check.fits:
        warnings.warn(check.message(), HCalibrationWarning, stacklevel=stacklevel + 1)


def apply_h_check(lf: LightField, check: HCheck) -> LightField:
    """``lf`` with the check's correction applied: views re-ordered for a view-grid symmetry
    (H kept), ``H @ index_map`` for a coupling correction; ``lf`` itself when uncorrected.
    The check's summary is stored in ``metadata["h_check"]``."""
    meta = dict(lf.metadata, h_check=check.to_dict())
    if check.verdict != "corrected":
        return LightField(lf.data, lf.H, lf.D, weight=lf.weight, metadata=meta)
    if is_view_symmetry(check.index_map):
        out = reindex_views(lf, check.index_map)
        out.metadata = meta
        return out
    return LightField(lf.data, lf.H @ check.index_map, lf.D, weight=lf.weight, metadata=meta)
