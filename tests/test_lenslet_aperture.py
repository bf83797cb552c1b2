"""The lenslet model's aperture integration (``lenslet.aperture_samples``): a pixel averages
rays over its lenslet's aperture and its own area, as a real plenoptic sensor does, instead of
point-sampling one ray (which renders every edge as an aliased step)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.world.lenslet import LensletCamera, LensletSettings


def _edge_radiance(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Devignetted radiance of a vertical edge (u > u0 bright) and each pixel's lenslet cover
    of the bright side (from its lenslet centre's u, one lenslet wide), over lit pixels."""
    cam = LensletCamera(LensletSettings(width_px=256, height_px=192, read_noise_dn=0.0,
                                        electrons_per_dn=1e9, aperture_samples=n))
    yy, xx = np.mgrid[0:192, 0:256].astype(float)
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    centre, off = cam.nearest_lenslet(xy)
    u = cam.optics.rays(centre, off)[:, 2]
    du = cam.optics.rays(centre + cam.true_grid().e1_px, off)[:, 2] - u  # u per lenslet
    u0 = float(np.median(u)) + 0.3 * float(np.median(du))

    def sampler(rays: np.ndarray) -> np.ndarray:
        return np.repeat((rays[:, 2] > u0).astype(float)[:, None], 3, axis=1)

    raw = cam.raw_image(sampler).astype(float).ravel()
    white = cam.white_image().astype(float).ravel()
    black = cam.settings.black_level
    lit = (white - black) > 0.5 * np.percentile(white - black, 99)
    radiance = (raw[lit] - black) / (white[lit] - black)
    cover = np.clip(0.5 + (u[lit] - u0) / du[lit], 0.0, 1.0)
    return radiance, cover


def test_point_sampling_renders_edges_as_steps() -> None:
    radiance, _ = _edge_radiance(1)
    assert np.mean((radiance > 0.1) & (radiance < 0.9)) < 0.002  # rounding only


def test_aperture_integration_box_filters_over_the_lenslet() -> None:
    radiance, cover = _edge_radiance(3)
    straddle = (cover > 0.2) & (cover < 0.8)
    assert straddle.sum() > 50
    # pixels whose lenslet straddles the edge see the lit fraction of it (to the 1/3 strata)
    assert np.median(np.abs(radiance[straddle] - cover[straddle])) < 0.2
    assert np.mean((radiance[straddle] > 0.1) & (radiance[straddle] < 0.9)) > 0.8
    far = (cover == 0.0) | (cover == 1.0)
    assert np.median(np.abs(radiance[far] - cover[far])) == pytest.approx(0.0, abs=0.02)


def test_aperture_samples_is_bounded() -> None:
    with pytest.raises(ValueError):
        LensletSettings(aperture_samples=0)
