"""Refracted light-field features (RLFF): the :class:`RLFFSet` type.

An RLFF (Tsai, Corke, Peynot, Dansereau, RA-L 2021) describes how the rays of one image feature
vary across the sub-aperture views of a light field. In the relative two-plane
parameterisation of :mod:`rlff.lightfield` every observation ``[s, t, u, v]`` of the feature
obeys::

    [u, v]^T = H2 [s, t]^T + X,   H2 = V S V^-1,   S = diag(-D/Pz1, -D/Pz2),   X = -H2 [Px, Py]^T

A Lambertian point has ``Pz1 == Pz2`` (its depth); a feature seen through a toric lens has two
focal lines at ``Pz1`` and ``Pz2`` (metres) along image directions ``theta1`` and ``theta2``
(radians, in the s-t plane, wrapped to [-pi/2, pi/2)). ``Px, Py`` (metres) are where the ray
bundle's centre crosses the plane z = 0 scaled back to the point
(``[Px, Py] = -H2^-1 X``).

Known limitation (as in the paper): a spherical lens bends rays equally in every direction,
so ``Pz1 == Pz2`` and such features are indistinguishable from Lambertian points at the
virtual image depth; only astigmatic (toric / cylindrical) refraction is detected.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

_FLOAT_FIELDS = ("px", "py", "pz1", "pz2", "theta1", "theta2", "k", "l", "residual",
                 "reprojection_error", "slope_inconsistency", "sigma_pz1", "sigma_pz2")


class RLFFError(ValueError):
    """RLFF extraction cannot run on this input (bad light field, bad options)."""


def _f64(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=np.float64)


@dataclass
class RLFFSet:
    """N refracted light-field features as parallel numpy arrays (all of length N).

    Units: ``px, py, pz1, pz2`` in the units of ``LightField.H`` (metres for a calibrated
    camera); ``theta1, theta2`` in rad; ``k, l`` pixel column / row of the feature in the
    central view (0-based, pixel centres at integers); ``descriptors`` (N, 128) float32
    RootSIFT of the central view; ``n_views`` number of views used in the fit;
    ``residual`` (px) RMS image displacement the antisymmetric part of the unconstrained H2
    produces over the observed views; ``reprojection_error`` (px) RMS over views of the
    observation-to-model distance; ``slope_inconsistency`` |l1 - l2| / |l1 + l2| of the
    eigenvalues of H2; ``refracted`` the Lambertian / refracted decision; ``sigma_pz1``,
    ``sigma_pz2`` one-sigma uncertainty of pz1, pz2 (same units; NaN when not estimated).
    ``pz1 <= pz2`` always; ``theta1`` belongs to ``pz1``.
    """

    px: np.ndarray = field(default_factory=_f64)
    py: np.ndarray = field(default_factory=_f64)
    pz1: np.ndarray = field(default_factory=_f64)
    pz2: np.ndarray = field(default_factory=_f64)
    theta1: np.ndarray = field(default_factory=_f64)
    theta2: np.ndarray = field(default_factory=_f64)
    k: np.ndarray = field(default_factory=_f64)
    l: np.ndarray = field(default_factory=_f64)
    descriptors: np.ndarray = field(default_factory=lambda: np.zeros((0, 128), np.float32))
    n_views: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    residual: np.ndarray = field(default_factory=_f64)
    reprojection_error: np.ndarray = field(default_factory=_f64)
    slope_inconsistency: np.ndarray = field(default_factory=_f64)
    refracted: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    sigma_pz1: np.ndarray = field(default_factory=_f64)
    sigma_pz2: np.ndarray = field(default_factory=_f64)

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.float64).reshape(-1))
        self.n_views = np.asarray(self.n_views, dtype=np.int32).reshape(-1)
        self.refracted = np.asarray(self.refracted, dtype=bool).reshape(-1)
        desc = np.asarray(self.descriptors, dtype=np.float32)
        self.descriptors = desc.reshape(-1, 128) if desc.size else np.zeros((0, 128), np.float32)
        n = len(self.px)
        if len(self.sigma_pz1) == 0 and n:
            self.sigma_pz1 = np.full(n, np.nan)
        if len(self.sigma_pz2) == 0 and n:
            self.sigma_pz2 = np.full(n, np.nan)
        bad = {f.name: len(getattr(self, f.name)) for f in fields(self)
               if len(getattr(self, f.name)) != n}
        if bad:
            raise RLFFError(f"RLFFSet arrays must all have length {n} (len(px)); got {bad}")

    def __len__(self) -> int:
        return int(len(self.px))

    def __repr__(self) -> str:
        return f"RLFFSet(n={len(self)}, refracted={int(self.refracted.sum())})"

    @staticmethod
    def empty() -> RLFFSet:
        """An RLFFSet with no features."""
        return RLFFSet()

    @staticmethod
    def concat(sets: list[RLFFSet]) -> RLFFSet:
        """All features of ``sets``, in order, as one RLFFSet."""
        if not sets:
            return RLFFSet.empty()
        return RLFFSet(**{f.name: np.concatenate([getattr(r, f.name) for r in sets])
                          for f in fields(RLFFSet)})

    def select(self, index: np.ndarray | slice) -> RLFFSet:
        """Subset by boolean mask, integer indices or slice."""
        return RLFFSet(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def __getitem__(self, index: np.ndarray | slice) -> RLFFSet:
        return self.select(index)

    @property
    def lambertian(self) -> np.ndarray:
        """Boolean mask of features classified Lambertian (``~refracted``)."""
        return ~self.refracted

    def to_dict(self) -> dict[str, np.ndarray]:
        """Field name -> array (copies)."""
        return {f.name: np.array(getattr(self, f.name)) for f in fields(self)}

    def to_structured(self) -> np.ndarray:
        """One numpy structured array (N,) with one field per attribute (descriptor (128,))."""
        dtype = []
        for f in fields(self):
            a = getattr(self, f.name)
            dtype.append((f.name, a.dtype, a.shape[1:]) if a.ndim > 1 else (f.name, a.dtype))
        out = np.zeros(len(self), dtype=dtype)
        for f in fields(self):
            out[f.name] = getattr(self, f.name)
        return out

    def save_npz(self, path: str | Path) -> Path:
        """Write every field as an array of the same name to an ``.npz`` file."""
        path = Path(path)
        np.savez(path, **self.to_dict())
        return path

    @staticmethod
    def load_npz(path: str | Path) -> RLFFSet:
        """Read a file written by :meth:`save_npz`; raises RLFFError if fields are missing."""
        with np.load(Path(path)) as z:
            names = [f.name for f in fields(RLFFSet)]
            missing = set(names) - {"sigma_pz1", "sigma_pz2"} - set(z.files)
            if missing:
                raise RLFFError(f"{path}: .npz lacks RLFF arrays {sorted(missing)}")
            return RLFFSet(**{n: z[n] for n in names if n in z.files})
