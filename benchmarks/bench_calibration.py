"""Calibration benchmark: a simulated board session through ``rlff-capture calibrate``.

Runs (or takes with ``--session``) the ``configs/sim_calibration.yaml`` session -- a simulated
camera whose true optics depart from the metadata model (focus not at infinity, focal scale,
principal-point offset, radial distortion, camera-in-flange off by mm and a degree) -- then
prints, against the issue's targets:

* wall time of the calibration (decoding + corners + fit + hand-eye) per capture;
* H's scale entries vs truth (%; target within 1 %), principal point (px; 0.5 px),
  distortion's effect over the view (px; 0.2 px), camera-in-flange (mm, deg; 1 mm, 0.2 deg)
  next to the config's nominal one, the RMS ray reprojection error against the noise floor
  (the same corners through the simulator's true camera, distortion and board poses; target
  within 1.2x);
* RLFF depth error on a held-out textured plane decoded with the metadata H and with the
  calibration (target: at least 5x lower).

The session and the calibration go through the public CLI (``rlff-capture run CONFIG`` then
``rlff-capture calibrate SESSION``; the calibrate wall time is of that command); the noise
floor needs the corners, so they are found again in-process (``--no-floor`` skips it).

``--full N``: the timing target instead -- a calibration session of N captures (one distance,
a straight pose and N - 1 tilted ones) on the full-size Illum sensor (7728 x 5368), through
``rlff-capture run`` and ``rlff-capture calibrate --min-captures 3``; prints the calibrate
wall time and its extrapolation to 20 captures (x 20 / N, fixed costs included).

Run: ``python benchmarks/bench_calibration.py [--config C.yaml] [--session S.mcap]
[--out DIR] [--no-floor] [--full N]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from acquisition.commands.calibrate import calibrate_session  # noqa: E402
from acquisition.config import load_config  # noqa: E402
from rlff import extract_rlff  # noqa: E402
from rlff.calib.apply import apply_calibration  # noqa: E402
from rlff.calib.lf_fit import (  # noqa: E402
    distorted_rays,
    distortion_effect_px,
    gauge_fixed_H,
    ray_residuals_m,
)
from rlff.calib.result import CalibrationResult  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.calibration import CalibrationStore  # noqa: E402
from rlff.lytro.decode import decode_lfr  # noqa: E402
from sim.world.simworld import SimWorld  # noqa: E402

CONFIG = ROOT / "configs" / "sim_calibration.yaml"


def plane_depth_error(world: SimWorld, cal: CalibrationResult, pose: Pose
                      ) -> tuple[float, float, int]:
    """Median |Pz - truth| (m) of RLFFs on the table plane, metadata H vs calibration."""
    store = CalibrationStore(world.calibration_archive())
    lf = decode_lfr(world.capture_lfr(pose, frame_index=999), store)
    true_cam = world.settings.true_optics.camera_pose(pose)
    truth = float(true_cam.translation_m[2])  # the table is z = 0, camera looks down
    errs = []
    for field in (lf, apply_calibration(lf, cal)):
        r = extract_rlff(field)
        r = r[r.lambertian]
        errs.append(float(np.median(np.abs(r.pz1 - truth))))
    return errs[0], errs[1], len(r)


def noise_floor_px(world: SimWorld, sc, H_true: np.ndarray) -> float:
    """RMS (px) of the inlier corners' ray errors through the true camera and board poses."""
    to = world.settings.true_optics
    obs, board = sc.obs, world.board_pose()
    pts = np.empty((len(obs.capture), 3))
    for c, pose in enumerate(sc.measured_poses):
        sel = obs.capture == c
        pts[sel] = (to.camera_pose(pose).inverse() @ board).apply(
            obs.board_points_m[obs.point[sel]])
    res = ray_residuals_m(distorted_rays(H_true, np.asarray(to.radial_k), obs.ijkl, world.D),
                          pts, world.D)
    px = np.hypot(*res.T) / (pts[:, 2] * H_true[2, 2] / world.D)
    return float(np.sqrt(np.mean(px[sc.fit.inliers] ** 2)))


def model_direction_error_px(H: np.ndarray, dist: np.ndarray, H_true: np.ndarray,
                             dist_true: np.ndarray, shape: tuple[int, int, int, int],
                             D: float, n: int = 21) -> tuple[float, float]:
    """(RMS, max) over views x pixels of the difference (px) between the ray directions of
    the fitted model (H, distortion) and the true one: what the calibration gets wrong,
    all terms together (pixel scale and distortion trade against each other)."""
    J, I, L, K = shape
    kk, ll = np.meshgrid(np.linspace(0, K - 1, n), np.linspace(0, L - 1, n))
    err = []
    for j in (0, J // 2, J - 1):
        for i in (0, I // 2, I - 1):
            ijkl = np.c_[np.full(kk.size, i), np.full(kk.size, j), kk.ravel(), ll.ravel()]
            a = distorted_rays(H, dist, ijkl, D)[:, 2:4]
            b = distorted_rays(H_true, dist_true, ijkl, D)[:, 2:4]
            err.append(np.hypot((a - b)[:, 0] / H_true[2, 2], (a - b)[:, 1] / H_true[3, 3]))
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def _cli(*args: str) -> float:
    """Run ``rlff-capture ARGS`` (this tree first on the path); its wall time (s). Raises
    CalledProcessError when it fails."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "acquisition.cli", *args], check=True, env=env)
    return time.perf_counter() - t


def _session_file(folder: Path) -> Path:
    return max(folder.glob("*.mcap"), key=lambda p: p.stat().st_mtime)


def full_size_timing(config_path: Path, n: int, out: Path) -> None:
    """Record N full-size captures and time ``rlff-capture calibrate`` on them."""
    cfg = yaml.safe_load(config_path.read_text())
    lens = cfg["scene"].setdefault("lenslet", {})
    lens.update(width_px=7728, height_px=5368, focal_length_m=1.5e-2)  # the Illum's sensor
    traj = cfg["trajectory"]
    traj.update(distances_m=[float(np.median(traj["distances_m"]))],
                tilts_deg=[max(traj["tilts_deg"])], n_azimuths=max(n - 1, 2))
    full = out / "full_size.yaml"
    full.write_text(yaml.safe_dump(cfg))
    n_poses = len(load_config(full).poses())
    t_run = _cli("run", str(full), "--out", str(out / "full"), "--no-live", "--no-quality")
    session = _session_file(out / "full")
    print(f"full-size session: {n_poses} captures at 7728 x 5368 recorded in {t_run:.0f} s")
    t_cal = _cli("calibrate", str(session), "--out", str(out / "full_calibration.json"),
                 "--min-captures", "3")
    per = t_cal / n_poses
    print(f"calibrate (full size, decoding included): {t_cal:.1f} s for {n_poses} captures = "
          f"{per:.1f} s per capture -> 20 captures ~ {20 * per:.0f} s (x 20 / {n_poses}, "
          f"fixed costs included; target <= 300 s) on {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=CONFIG, help="calibration session config")
    ap.add_argument("--session", type=Path, help="an existing session of that config")
    ap.add_argument("--out", type=Path, help="folder for the session and calibration")
    ap.add_argument("--no-floor", action="store_true", help="skip the noise floor (it finds "
                    "the corners again in-process)")
    ap.add_argument("--full", type=int, metavar="N", help="time N full-size captures instead")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_cal_"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"load {os.getloadavg()[0]:.2f}")
    if args.full:
        full_size_timing(args.config, args.full, out)
        return
    config = load_config(args.config)
    session = args.session
    if session is None:
        t = _cli("run", str(args.config), "--out", str(out), "--no-live", "--no-quality")
        session = _session_file(out)
        print(f"session: {t:.1f} s ({len(config.poses())} captures)")
    cal_path = out / "calibration.json"
    wall = _cli("calibrate", str(session), "--out", str(cal_path))
    cal = CalibrationResult.read(cal_path)
    n = len(cal.per_capture)
    world = SimWorld(config.scene)
    shape = world.lenslet.lf_shape()
    print(f"calibrate: {wall:.1f} s for {n} captures ({wall / max(n, 1):.2f} s per capture; "
          f"views {shape[2]} x {shape[3]} px)")
    jc, ic = (v // 2 for v in world.lenslet.lf_shape()[:2])
    truth = gauge_fixed_H(world.true_lightfield_H(), (ic, jc))
    for r in range(4):
        print(f"H[{r},{r}] {cal.H[r, r]:.6g} vs true {truth[r, r]:.6g}: "
              f"{100 * (cal.H[r, r] / truth[r, r] - 1):+.3f} % (target within 1 %)")
    for row, name in ((2, "x"), (3, "y")):
        pp = -cal.H[row, 4] / cal.H[row, row] + truth[row, 4] / truth[row, row]
        print(f"principal point {name}: {pp:+.3f} px (target within 0.5 px)")
    for row in (2, 3):
        print(f"view-pixel coupling H[{row},{row - 2}] {cal.H[row, row - 2]:.4g} vs true "
              f"{truth[row, row - 2]:.4g}")
    true_k = np.asarray(world.settings.true_optics.radial_k)
    effect = distortion_effect_px(cal.distortion, true_k, truth, world.lenslet.lf_shape()[2:])
    print(f"distortion {np.round(cal.distortion, 4).tolist()} vs true {true_k.tolist()}: "
          f"effect differs by {effect:.3f} px over the view (target 0.2 px)")
    rms_dir, max_dir = model_direction_error_px(cal.H, cal.distortion, truth, true_k, shape,
                                                world.D)
    print(f"whole model (H + distortion) vs truth, ray directions over corner/centre views: "
          f"RMS {rms_dir:.3f} px, max {max_dir:.3f} px")
    nominal = config.arm.tool_offset.to_pose()
    true_cif = nominal @ config.scene.true_optics.camera_offset.to_pose()
    for label, x in (("nominal (config)", nominal), ("calibrated", cal.camera_in_flange)):
        dt, dr = x.distance_to(true_cif)
        print(f"camera-in-flange {label}: {1e3 * dt:.3f} mm, {np.degrees(dr):.3f} deg from "
              f"truth (target 1 mm, 0.2 deg)")
    print(f"RMS ray reprojection error {cal.rms_ray_error_mm:.4f} mm, {cal.rms_error_px:.3f} "
          f"px; hand-eye RMS {cal.hand_eye_rms_mm:.4f} mm; corners {cal.corners_used}")
    if not args.no_floor:
        sc = calibrate_session(session)
        floor = noise_floor_px(world, sc, world.true_lightfield_H())
        print(f"noise floor (true camera, same inlier corners) {floor:.3f} px: fit / floor = "
              f"{cal.rms_error_px / floor:.2f} (target <= 1.2)")
    pose = Pose.look_at((0.25, 0.2, 0.33), (0.25, 0.2, 0.0), (1.0, 0.0, 0.0))
    before, after, n_feat = plane_depth_error(world, cal, pose)
    print(f"held-out plane, RLFF depth error (median |Pz - truth|, {n_feat} features): "
          f"metadata H {1e3 * before:.2f} mm, calibration {1e3 * after:.2f} mm: "
          f"{before / max(after, 1e-12):.1f}x lower (target >= 5x)")


if __name__ == "__main__":
    main()
