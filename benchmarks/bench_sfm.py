"""SfM methods on simulated refractive sequences, mean +- sd over seeds (issue 11).

Run: ``python benchmarks/bench_sfm.py [--seeds 3] [--families demo half full] [--motions
sideways approach] [--captures 8]`` (minutes). Each sequence is rendered through the lenslet
sensor model of ``configs/sim_demo.yaml``, decoded, RLFF-extracted once, and reconstructed by
every method; seed k sets both the sensor noise and the mapper / RANSAC seed. Prints per
family and method: convergence rate (all captures registered), mean +- sd of the relative
trajectory error (mm per step, Sim3-aligned to the arm; converged runs), refracted share.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rlff.features import extract_rlff  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.calibration import CalibrationStore  # noqa: E402
from rlff.lytro.decode import decode_lfr  # noqa: E402
from rlff.metrics import running_trajectory_error, scene_metrics  # noqa: E402
from rlff.sfm import SfmOptions, frame_features, reconstruct  # noqa: E402

DEMO_LENSLET = {"width_px": 1932, "height_px": 1344, "focal_length_m": 3.75e-3}
FAMILIES = {  # refractive objects; the table (textured plane at z = 0) is always there
    "demo": [{"kind": "toric_lens"}],  # the demo's lens (scene defaults)
    "half": [{"kind": "toric_lens", "center_m": [0.55, 0.0, 0.45], "aperture_radius_m": 0.15,
              "f1_m": 0.8, "f2_m": 1.6, "axis_deg": 30.0}],
    "full": [{"kind": "toric_lens", "center_m": [0.4, 0.0, 0.45], "aperture_radius_m": 0.3,
              "f1_m": 0.8, "f2_m": 1.6, "axis_deg": 30.0}],
}
METHODS = [("sift-mono", "ends"), ("sift-stereo", "ends"), ("rlff-mono", "ends"),
           ("rlff-stereo", "ends"), ("rlff-mono", "drop"), ("rlff-hybrid", "drop")]


def arm_poses(motion: str, n: int) -> list[Pose]:
    f = np.linspace(0.0, 1.0, n)
    if motion == "sideways":
        xyz = [(0.4, -0.06 + 0.12 * t, 0.6) for t in f]
    else:  # approach
        xyz = [(0.4, 0.01, 0.64 - 0.1 * t) for t in f]
    return [Pose.from_rotvec(*p, math.pi, 0.0, 0.0) for p in xyz]


def sequence(family: str, motion: str, n: int, seed: int) -> dict[str, tuple[bool, float]]:
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    scene = SceneSettings.model_validate({"seed": 7, "refractive_objects": FAMILIES[family],
                                          "lenslet": DEMO_LENSLET})
    world = SimWorld(scene)
    store = CalibrationStore(world.calibration_archive())
    arm = arm_poses(motion, n)
    # the sensor noise is drawn from (scene seed, frame index): seed k -> frames 1000 k + i
    lfs = [decode_lfr(world.capture_lfr(p, frame_index=1000 * seed + k), store)
           for k, p in enumerate(arm)]
    rlffs = [extract_rlff(lf, "fast") for lf in lfs]
    refr = float(np.mean([np.mean(r.refracted) for r in rlffs]))
    opts = SfmOptions(seed=seed, init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                      abs_pose_min_num_inliers=15, min_num_inliers=15)
    out: dict[str, tuple[bool, float]] = {"_refracted": (True, refr)}
    for method, refracted in METHODS:
        frames = [frame_features(lf, method, r, refracted=refracted)
                  for lf, r in zip(lfs, rlffs, strict=True)]
        res = reconstruct(frames, opts)
        err = running_trajectory_error(res.trajectory(), arm)
        out[f"{method}/{refracted}"] = (scene_metrics(res).converged,
                                         err[0] if err else math.nan)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES))
    ap.add_argument("--motions", nargs="+", default=["sideways", "approach"])
    ap.add_argument("--methods", nargs="+", default=None,
                    help="method/refracted pairs, e.g. sift-mono/ends rlff-hybrid/drop")
    args = ap.parse_args()
    if args.methods:
        METHODS[:] = [tuple(m.split("/", 1)) for m in args.methods]  # type: ignore[misc]
    t0 = time.perf_counter()
    for fam in args.families:
        rows: dict[str, list[tuple[bool, float]]] = {}
        for motion in args.motions:
            for seed in range(args.seeds):
                r = sequence(fam, motion, args.captures, seed)
                for k, v in r.items():
                    rows.setdefault(k, []).append(v)
                print(f"  {fam} {motion} seed {seed}: refracted {100 * r['_refracted'][1]:.0f}% "
                      + " ".join(f"{k}={'ok' if c else '--'}{e:.2f}" for k, (c, e) in r.items()
                                 if not k.startswith("_")), flush=True)
        refr = rows.pop("_refracted")
        base = rows["sift-mono/ends"]
        base_err = np.nanmean([e for c, e in base if c]) if any(c for c, _ in base) else math.nan
        print(f"\n{fam}: refracted share {100 * np.mean([e for _, e in refr]):.0f}% "
              f"({len(refr)} runs)\n  method              converged   error mm (mean +- sd)"
              "  vs sift-mono")
        for k, v in rows.items():
            errs = [e for c, e in v if c and math.isfinite(e)]
            m = float(np.mean(errs)) if errs else math.nan
            sd = float(np.std(errs, ddof=1)) if len(errs) > 1 else math.nan
            print(f"  {k:18s} {sum(c for c, _ in v):2d}/{len(v):2d}   {m:7.2f} +- {sd:5.2f}"
                  f"        {m / base_err:5.2f}x")
        print(flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
