"""A picture of an RLFF set over the central view (for people, not for the pipeline)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rlff.features.types import RLFFSet
from rlff.lightfield import LightField


def render_overlay_png(lf: LightField, rlffs: RLFFSet, path: str | Path,
                       vmax: float = 0.5) -> Path:
    """Save the central view with features coloured by slope inconsistency (PNG).

    Lambertian features are drawn as circles, refracted ones as triangles; the colour scale
    runs from 0 to ``vmax``. Blocks while writing; raises OSError if ``path`` is unwritable.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    img = np.asarray(lf.central_view(), dtype=np.float64)
    lo, hi = np.nanpercentile(img, [0.5, 99.5]) if img.size else (0.0, 1.0)
    img = np.clip((img - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    h, w = img.shape[:2]
    fig = Figure(figsize=(max(4.0, w / 100.0), max(3.0, h / 100.0) + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0.0, vmax=1.0)
    sc = None
    for mask, marker in ((~rlffs.refracted, "o"), (rlffs.refracted, "^")):
        if np.any(mask):
            sc = ax.scatter(rlffs.k[mask], rlffs.l[mask], c=rlffs.slope_inconsistency[mask],
                            cmap="jet", vmin=0.0, vmax=vmax, s=18, marker=marker,
                            edgecolors="white", linewidths=0.4)
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="slope inconsistency |l1-l2|/|l1+l2|", shrink=0.8)
    ax.set_title(f"RLFF: {len(rlffs)} features, {int(rlffs.refracted.sum())} refracted")
    ax.set_axis_off()
    fig.savefig(path, bbox_inches="tight")
    return path
