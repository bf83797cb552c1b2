"""RLFF extraction: container type, bad input, accuracy on simulated toric lenses, real F01 data.

Accuracy runs on ``sim.world.simworld.SimWorld`` renders (thin toric lenses over a textured table,
ground truth from ``SimWorld.ground_truth``) and cross-checks on the analytic generator of
``tests/rlff_synth.py`` (H with view-pixel coupling terms, a spherical lens).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import rlff_synth as rs

from rlff.calib import HCalibrationWarning
from rlff.features import RLFFError, RLFFSet, extract_rlff, render_overlay_png
from rlff.lfio import load_subaperture_folder
from rlff.lightfield import LightField

sim_world = pytest.importorskip("sim.world.simworld")
from drivers.settings import PoseSpec  # noqa: E402
from sim.world.groundtruth import ground_truth  # noqa: E402
from sim.world.scene import SceneSettings, SimCameraModel, ToricLensSettings  # noqa: E402

# ---- SimWorld scene: camera 0.5 m above a textured table, three toric lenses ------------------
LENSES = [  # (centre, f1, f2, axis): converging, diverging, mixed; two heights
    ToricLensSettings(center_m=(0.35, -0.045, 0.25), f1_m=0.5, f2_m=2.0, axis_deg=20,
                      aperture_radius_m=0.035),
    ToricLensSettings(center_m=(0.45, -0.045, 0.25), f1_m=-0.4, f2_m=-3.0, axis_deg=-50,
                      aperture_radius_m=0.035),
    ToricLensSettings(center_m=(0.355, 0.05, 0.2), f1_m=0.7, f2_m=-1.0, axis_deg=75,
                      aperture_radius_m=0.035),
]


def _gt_at(gt, n_cols: int, n_rows: int, k: np.ndarray, l: np.ndarray) -> dict:
    """Ground truth interpolated at (k, l) from a 1-px grid; NaN near silhouettes."""
    idx = np.full((n_rows, n_cols), -1)
    idx[np.rint(gt.kl[:, 1] - 0.5).astype(int), np.rint(gt.kl[:, 0] - 0.5).astype(int)] = \
        np.arange(len(gt))
    names = {"px": gt.Px, "py": gt.Py, "pz1": gt.Pz1, "pz2": gt.Pz2, "theta1": gt.theta1}
    out = {n: np.full(len(k), np.nan) for n in names}
    out["ref"] = np.full(len(k), -2)
    for f, (kf, lf_) in enumerate(zip(k, l, strict=True)):
        k0, l0 = int(np.floor(kf - 0.5)), int(np.floor(lf_ - 0.5))
        if k0 < 3 or l0 < 3 or k0 + 4 >= n_cols or l0 + 4 >= n_rows:
            continue
        nb = idx[l0 - 3:l0 + 5, k0 - 3:k0 + 5]  # the tracking window must see one surface
        if (nb < 0).any() or (gt.refractor[nb] != gt.refractor[nb[0, 0]]).any():
            continue
        a, b = kf - 0.5 - k0, lf_ - 0.5 - l0
        w = {(0, 0): (1 - a) * (1 - b), (0, 1): a * (1 - b), (1, 0): (1 - a) * b, (1, 1): a * b}
        for n, arr in names.items():
            out[n][f] = sum(wt * arr[idx[l0 + dl, k0 + dk]] for (dl, dk), wt in w.items())
        out["ref"][f] = gt.refractor[nb[0, 0]]
    return out


@pytest.fixture(scope="module")
def sim_case():
    settings = SceneSettings(
        refractive_objects=LENSES,
        camera=SimCameraModel(n_views=(13, 13), n_pixels=(128, 128)),
        nominal_camera=PoseSpec(xyz_m=(0.4, 0.0, 0.5), rotvec_rad=(np.pi, 0.0, 0.0)))
    world = sim_world.SimWorld(settings)
    pose = settings.nominal_camera.to_pose()
    lf = world.render_lightfield(pose)
    gt = ground_truth(world.scene, pose, grid_step_px=1)
    fast = extract_rlff(lf)
    paper = extract_rlff(lf, mode="paper")
    return lf, gt, fast, paper


def _rel_errors(r: RLFFSet, g: dict, sel: np.ndarray) -> np.ndarray:
    return np.abs(np.r_[(r.pz1[sel] - g["pz1"][sel]) / g["pz1"][sel],
                        (r.pz2[sel] - g["pz2"][sel]) / g["pz2"][sel]])


def _angle_err_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (a - b + np.pi / 2) % np.pi - np.pi / 2
    return np.degrees(np.abs(d))


@pytest.mark.parametrize("mode", ["fast", "paper"])
def test_sim_accuracy(sim_case, mode: str) -> None:
    lf, gt, fast, paper = sim_case
    r = fast if mode == "fast" else paper
    g = _gt_at(gt, lf.n_pixel_cols, lf.n_pixel_rows, r.k, r.l)
    lamb, refr = g["ref"] == -1, g["ref"] >= 0
    assert lamb.sum() >= 20 and refr.sum() >= 15, (lamb.sum(), refr.sum())
    lamb_tol = 0.002 if mode == "fast" else 0.004  # paper: eigenvalue split of noisy H2
    assert np.median(_rel_errors(r, g, lamb)) < lamb_tol
    assert np.median(_rel_errors(r, g, refr)) < 0.01
    for lens in range(len(LENSES)):  # every lens, not only on average
        sel = g["ref"] == lens
        if sel.sum() >= 3:
            assert np.median(_rel_errors(r, g, sel)) < 0.01, lens
    dxy = np.hypot(r.px - g["px"], r.py - g["py"])
    assert np.median(dxy[lamb]) < 1e-3 and np.percentile(dxy[lamb], 80) < 1e-3
    assert np.median(dxy[refr]) < 1e-3
    astig = refr & (np.abs(g["pz2"] - g["pz1"]) > 0.1 * np.abs(g["pz1"]))
    assert np.median(_angle_err_deg(r.theta1[astig], g["theta1"][astig])) < 2.0
    # classification: Lambertian features are Lambertian; strongly astigmatic ones refracted
    assert r.refracted[lamb].mean() < 0.05
    si_true = np.abs(1 / g["pz1"] - 1 / g["pz2"]) / np.abs(1 / g["pz1"] + 1 / g["pz2"])
    strong = refr & (si_true > 0.15)
    assert strong.sum() >= 5 and r.refracted[strong].mean() > 0.8


def test_fast_finds_what_paper_finds(sim_case) -> None:
    _, _, fast, paper = sim_case
    assert len(paper) > 30
    d = np.hypot(paper.k[:, None] - fast.k[None], paper.l[:, None] - fast.l[None])
    assert (d.min(axis=1) < 0.5).mean() >= 0.8


def test_sim_uncertainty_is_calibrated(sim_case) -> None:
    lf = sim_case[0]
    rng = np.random.default_rng(3)
    noisy = LightField(np.clip(lf.data + rng.normal(0, 0.01, lf.data.shape), 0, 1)
                       .astype(np.float32), lf.H, lf.D)
    r = extract_rlff(noisy)
    g = _gt_at(sim_case[1], lf.n_pixel_cols, lf.n_pixel_rows, r.k, r.l)
    sel = g["ref"] >= -1
    assert np.all(np.isfinite(r.sigma_pz1)) and np.all(r.sigma_pz1 > 0)
    z = np.abs(r.pz1[sel] - g["pz1"][sel]) / r.sigma_pz1[sel]
    assert 0.2 < np.median(z) < 3.0  # |error| / sigma: ~0.67 if perfectly calibrated
    assert np.median(_rel_errors(r, g, g["ref"] == -1)) < 0.01


# ---- analytic generator: H with view-pixel coupling, spherical lens -------------------------
@pytest.fixture(scope="module")
def synth_case():
    scene = rs.standard_scene()
    lf = scene.render(rs.make_h(13, 112, 112), 13, 112, 112)
    return scene, lf, extract_rlff(lf)


def test_synth_accuracy_and_spherical_limitation(synth_case) -> None:
    scene, lf, r = synth_case
    g = scene.ground_truth(lf, r.k, r.l, margin_m=0.008)
    lamb = (g["lens"] < 0) & g["clean"]
    toric = np.isin(g["lens"], [0, 1, 2]) & g["clean"]
    sphere = (g["lens"] == 3) & g["clean"]
    assert lamb.sum() >= 8 and toric.sum() >= 10 and sphere.sum() >= 3
    assert np.median(_rel_errors(r, g, lamb)) < 0.002
    assert np.median(_rel_errors(r, g, toric)) < 0.01
    assert r.refracted[toric].mean() > 0.8
    # a spherical lens bends rays equally in all directions: it looks Lambertian, at the
    # depth of its virtual image (known limitation of RLFF)
    assert not r.refracted[sphere].any()
    assert np.median(_rel_errors(r, g, sphere)) < 0.01
    assert np.all(np.abs(g["pz1"][sphere] - 0.5) > 0.05)  # virtual image, not the plane


# ---- RLFFSet container ------------------------------------------------------------------------
def test_rlffset_roundtrip(tmp_path: Path, synth_case) -> None:
    r = synth_case[2]
    assert len(r) > 0 and np.all(r.pz1 <= r.pz2)
    assert r.descriptors.shape == (len(r), 128) and r.descriptors.dtype == np.float32
    assert np.allclose(np.linalg.norm(r.descriptors, axis=1), 1.0, atol=1e-4)  # RootSIFT
    d = r.to_dict()
    assert set(d) >= {"px", "py", "pz1", "pz2", "theta1", "theta2", "k", "l", "descriptors",
                      "n_views", "residual", "reprojection_error", "slope_inconsistency",
                      "refracted", "sigma_pz1", "sigma_pz2"}
    s = r.to_structured()
    assert s.shape == (len(r),) and s["descriptors"].shape == (len(r), 128)
    back = RLFFSet.load_npz(r.save_npz(tmp_path / "f.npz"))
    for name, arr in d.items():
        np.testing.assert_array_equal(getattr(back, name), arr)
    assert len(RLFFSet.empty()) == 0 and len(r[r.refracted]) == int(r.refracted.sum())
    with pytest.raises(RLFFError, match="length"):
        RLFFSet(px=np.zeros(3), py=np.zeros(2))


def test_fast_result_does_not_depend_on_threads(synth_case) -> None:
    _, lf, r = synth_case  # default n_threads=2
    serial = extract_rlff(lf, n_threads=1)
    assert len(serial) == len(r) > 0
    for name, arr in r.to_dict().items():
        np.testing.assert_array_equal(getattr(serial, name), arr, err_msg=name)


def test_points_lost_by_the_tracker_never_poison_the_fit(synth_case, monkeypatch) -> None:
    """OpenCV leaves position and error undefined (here: NaN, as seen on real decodes) for
    points Lucas-Kanade loses; they must be masked, not turn the weighted fit into NaN."""
    import rlff.features.fast as fast

    real_lk = cv2.calcOpticalFlowPyrLK
    rng = np.random.default_rng(0)

    def lossy_lk(*args, **kwargs):
        pts, status, err = real_lk(*args, **kwargs)
        lost = rng.random(len(status)) < 0.1
        status[lost], err[lost], pts[lost] = 0, np.nan, np.nan
        return pts, status, err

    monkeypatch.setattr(fast.cv2, "calcOpticalFlowPyrLK", lossy_lk)
    _, lf, r = synth_case
    out = extract_rlff(lf)
    assert 0.5 * len(r) < len(out) <= 1.1 * len(r)
    assert np.all(np.isfinite(out.pz1)) and np.all(np.isfinite(out.pz2))


@pytest.mark.parametrize("channels", [3, 4])
def test_fast_colour_matches_gray(synth_case, channels: int) -> None:
    """RGB(A) views are converted per view; the result matches the gray light field's."""
    _, lf, r = synth_case
    tint = np.array([1.0, 0.8, 0.6, 0.3][:channels], np.float32)
    colour = LightField(lf.data[..., None] * tint, lf.H, lf.D)
    gray = LightField(colour.gray().data, lf.H, lf.D)
    rc, rg = extract_rlff(colour), extract_rlff(gray)
    assert len(rg) > 0.9 * len(r) and abs(len(rc) - len(rg)) <= 0.02 * len(rg)
    d = np.hypot(rc.k[:, None] - rg.k[None], rc.l[:, None] - rg.l[None])
    near = d.min(axis=1) < 0.01  # uint8 rounding may differ by one grey level in places
    assert near.mean() > 0.95
    np.testing.assert_allclose(rc.pz1[near], rg.pz1[d.argmin(axis=1)[near]], rtol=1e-3)


def test_paper_mode_has_no_sigma(sim_case) -> None:
    paper = sim_case[3]
    assert len(paper) and np.all(np.isnan(paper.sigma_pz1)) and np.all(paper.n_views >= 12)


def test_overlay_png(tmp_path: Path, synth_case) -> None:
    _, lf, r = synth_case
    path = render_overlay_png(lf, r, tmp_path / "overlay.png")
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] > 100
    render_overlay_png(lf, RLFFSet.empty(), tmp_path / "empty.png")


# ---- bad input ----------------------------------------------------------------------------------
def _lf(shape: tuple[int, ...], fill: float | None = None, seed: int = 0) -> LightField:
    data = (np.random.default_rng(seed).random(shape) if fill is None
            else np.full(shape, fill)).astype(np.float32)
    return LightField(data, rs.make_h(max(shape[0], 1), shape[2], shape[3]))


def test_bad_input() -> None:
    with pytest.raises(RLFFError, match="LightField"):
        extract_rlff(np.zeros((9, 9, 64, 64)))  # type: ignore[arg-type]
    with pytest.raises(RLFFError, match="3x3 views"):
        extract_rlff(_lf((1, 1, 64, 64)))
    with pytest.raises(RLFFError, match="3x3 views"):
        extract_rlff(_lf((1, 9, 64, 64)))
    with pytest.raises(RLFFError, match="too small"):
        extract_rlff(_lf((9, 9, 8, 8)))
    nan_lf = _lf((9, 9, 64, 64))
    nan_lf.data[3, 4, 10, 10] = np.nan
    with pytest.raises(RLFFError, match="non-finite"):
        extract_rlff(nan_lf)
    inf_lf = _lf((9, 9, 64, 64))
    inf_lf.data[8, 0, 63, 0] = -np.inf
    for mode in ("fast", "paper"):
        with pytest.raises(RLFFError, match="1 non-finite"):
            extract_rlff(inf_lf, mode=mode)
    with pytest.raises(RLFFError, match="n_threads"):
        extract_rlff(_lf((9, 9, 64, 64)), n_threads=0)
    with pytest.raises(RLFFError, match="unknown RLFF mode"):
        extract_rlff(_lf((9, 9, 64, 64)), mode="fastest")
    with pytest.raises(RLFFError, match="unknown RLFF option"):
        extract_rlff(_lf((9, 9, 64, 64)), n_min=3)


@pytest.mark.parametrize("mode", ["fast", "paper"])
def test_textureless_gives_empty(mode: str) -> None:
    assert len(extract_rlff(_lf((9, 9, 64, 64), fill=0.5), mode=mode)) == 0
    smooth = _lf((9, 9, 64, 64), fill=0.5)
    smooth.data += np.linspace(0, 0.2, 64, dtype=np.float32)[None, None, None, :]
    assert len(extract_rlff(smooth, mode=mode)) == 0


def test_random_noise_lf_is_rejected() -> None:
    """Independent noise in every view: nothing is consistent across views."""
    r = extract_rlff(_lf((9, 9, 96, 96)))
    assert len(r) <= 2


# ---- real data: Lytro F01 flowers ---------------------------------------------------------------
def test_real_f01_mostly_lambertian(real_data: Path) -> None:
    folder = real_data / "lytro_f01_flowers"
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    # the plain user path: the loader checks the CalInfo H against the views and corrects the
    # view-grid indexing (tests/test_h_check.py); no H built by hand here
    with pytest.warns(HCalibrationWarning):
        lf = load_subaperture_folder(folder, calinfo=folder / "CalInfo.json")
    r = extract_rlff(lf)
    assert len(r) > 100
    lamb_fraction = 1.0 - r.refracted.mean()
    print(f"F01: {len(r)} RLFFs, Lambertian fraction {lamb_fraction:.3f}")
    assert lamb_fraction > 0.8
    assert np.median(r.reprojection_error) < 0.1
    # borders and saturated corners do not crash: a clipped, over-exposed copy still works
    bright = LightField(np.clip(lf.data * 3.0, 0, 1), lf.H, lf.D)
    assert len(extract_rlff(bright)) > 0
