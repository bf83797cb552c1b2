"""Paper-style Tables I and II on simulated sequences (Tsai et al., RA-L 2021).

Run: ``python benchmarks/bench_paper_tables.py [--captures 12] [--only N]`` (minutes).
Sequences: 4 refractive object kinds (glass sphere, glass cylinder, toric lens, a glass-like
shape = cylinder + sphere stacked) x 3 camera motions (sideways, approach, diagonal) in front
of a textured table, 10-20 captures each, rendered through the lenslet model and decoded.
Table I: pass rate, features / putative / inliers per image, precision, matching score,
3-D points, track length, per method. Table II: mean relative trajectory error vs the arm.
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
from rlff.metrics import pass_rate, running_trajectory_error, scene_metrics  # noqa: E402
from rlff.sfm import METHODS, SfmOptions, frame_features, reconstruct  # noqa: E402

OBJECTS = {
    "sphere": [{"kind": "sphere", "center_m": [0.4, 0.0, 0.08], "radius_m": 0.05}],
    "cylinder": [{"kind": "cylinder", "center_m": [0.4, 0.0, 0.08], "radius_m": 0.04,
                  "length_m": 0.2, "axis": [1.0, 0.0, 0.0]}],
    "toric": [{"kind": "toric_lens", "center_m": [0.4, 0.0, 0.25], "f1_m": 0.3, "f2_m": 0.8,
               "aperture_radius_m": 0.06}],
    "glass": [{"kind": "cylinder", "center_m": [0.4, 0.0, 0.06], "radius_m": 0.035,
               "length_m": 0.12, "axis": [0.0, 0.0, 1.0]},
              {"kind": "sphere", "center_m": [0.4, 0.0, 0.16], "radius_m": 0.04}],
}
MOTIONS = ("sideways", "approach", "diagonal")


def poses_for(motion: str, n: int) -> list[Pose]:
    f = np.linspace(0.0, 1.0, n)
    if motion == "sideways":
        xyz = [(0.4, -0.08 + 0.16 * t, 0.55) for t in f]
    elif motion == "approach":
        xyz = [(0.4, 0.03, 0.65 - 0.2 * t) for t in f]
    else:
        xyz = [(0.4, -0.08 + 0.16 * t, 0.62 - 0.12 * t) for t in f]
    return [Pose.from_rotvec(*p, math.pi, 0.0, 0.0) for p in xyz]


def run_sequence(obj: str, motion: str, n: int, seed: int,
                 priors: bool = False, refracted: str = "ends",
                 run_seed: int = 0) -> dict[str, tuple]:
    """One sequence; ``run_seed`` sets the mapper / RANSAC seed and the sensor noise."""
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    scene = SceneSettings.model_validate({
        "seed": seed, "refractive_objects": OBJECTS[obj],
        "planes": [{"center_m": [0.4, 0.0, 0.0], "size_m": [1.2, 1.2],
                    "texture": {"kind": "blobs", "feature_size_m": 0.02}}],
        "lenslet": {"width_px": 960, "height_px": 672, "focal_length_m": 1.87e-3,
                    "calibration_steps": [[0, 0]], "lens_pitch_m": 1e-5,
                    "mla_distance_m": 2.03e-5}})
    world = SimWorld(scene)
    store = CalibrationStore(world.calibration_archive())
    arm = poses_for(motion, n)
    lfs = [decode_lfr(world.capture_lfr(p, frame_index=1000 * run_seed + k), store)
           for k, p in enumerate(arm)]
    rlffs = [extract_rlff(lf, "fast") for lf in lfs]
    refr = float(np.mean([np.mean(r.refracted) if len(r) else 0.0 for r in rlffs]))
    out = {}
    opts = SfmOptions(init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                      abs_pose_min_num_inliers=15, seed=run_seed)
    with_priors = SfmOptions(**{**opts.__dict__, "use_pose_priors": True})
    for method in METHODS:
        frames = [frame_features(lf, method, r, refracted=refracted)
                  for lf, r in zip(lfs, rlffs, strict=True)]
        res = reconstruct(frames, opts)
        err = running_trajectory_error(res.trajectory(), arm)
        out[method] = (scene_metrics(res), err, refr)
        if priors:  # the arm's poses in the incremental mapper: what the check measures changes
            res_p = reconstruct(frames, with_priors, world_from_central=arm)
            out[method + " +priors"] = (scene_metrics(res_p),
                                        running_trajectory_error(res_p.trajectory(), arm), refr)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--captures", type=int, default=12, help="captures per sequence (10-20)")
    ap.add_argument("--only", type=int, default=None, help="run the first N sequences only")
    ap.add_argument("--refracted", choices=["ends", "drop", "observed"], default="ends",
                    help="how refracted RLFFs enter SfM (ends: the paper's method)")
    ap.add_argument("--seeds", type=int, default=3,
                    help="runs per sequence (mapper seed and sensor noise); figures are "
                    "mean +- sd over all runs")
    ap.add_argument("--pose-priors", action="store_true",
                    help="also run every method with the arm poses as mapper priors")
    ap.add_argument("--workers", type=int, default=None,
                    help="record the sequences as sessions and analyse them through `check`'s "
                    "Dask machinery on N workers (0: in-process); see paper_tables_dask.py")
    ap.add_argument("--sessions-dir", type=Path, help="with --workers: where the sessions go "
                    "(reused when it has some; default: a temporary folder)")
    args = ap.parse_args()
    seqs = [(o, m) for o in OBJECTS for m in MOTIONS][:args.only]
    if args.workers is not None:
        import tempfile

        from benchmarks.paper_tables_dask import run as run_dask

        run_dask(seqs, OBJECTS, poses_for, args.captures, args.workers, args.refracted,
                 args.sessions_dir or Path(tempfile.mkdtemp(prefix="paper_tables_")))
        return
    methods = [*METHODS, *(f"{m} +priors" for m in METHODS if args.pose_priors)]
    results: dict[str, list] = {m: [] for m in methods}
    t0 = time.perf_counter()
    for k, (obj, motion) in enumerate(seqs):
        for run_seed in range(args.seeds):
            r = run_sequence(obj, motion, args.captures, seed=k + 1, priors=args.pose_priors,
                             refracted=args.refracted, run_seed=run_seed)
            line = "  ".join(f"{m}: {'ok' if r[m][0].converged else '--'} "
                             f"{r[m][1][0] if r[m][1] else float('nan'):6.2f} mm"
                             for m in METHODS)
            print(f"{obj:8s} {motion:8s} seed {run_seed} refracted "
                  f"{100 * r[METHODS[0]][2]:4.1f}%  {line}", flush=True)
            for m in methods:
                results[m].append(r[m])
    print(f"\n{len(seqs)} sequences x {args.seeds} seeds x {args.captures} captures in "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("Table I (mean +- sd over sequences and seeds; pass = converged runs)\n"
          "method | pass | feat/img | put/img | inl/img | put.ratio | precision | "
          "match.score | 3D pts | track")
    for m in METHODS:
        ms = [x[0] for x in results[m]]
        k, pct = pass_rate([x.converged for x in ms])

        def mean(attr: str, ms: list = ms) -> str:
            v = np.array([getattr(x, attr) for x in ms], float)
            return f"{np.nanmean(v):.3g} +- {np.nanstd(v, ddof=1) if len(v) > 1 else 0:.2g}"
        print(f"{m:11s} | {k}/{len(ms)} ({pct:3.0f}%) | {mean('features_per_image')} | "
              f"{mean('putative_per_image')} | {mean('inliers_per_image')} | "
              f"{mean('putative_match_ratio')} | {mean('precision')} | "
              f"{mean('matching_score')} | {mean('n_points3d')} | {mean('track_length')}")
    print("\nTable II | relative trajectory error (converged runs), mean +- sd: mm | deg")
    for m in methods:
        errs = np.array([x[1] for x in results[m] if x[0].converged and x[1] is not None])
        if len(errs):
            sd = np.std(errs, axis=0, ddof=1) if len(errs) > 1 else np.zeros(2)
            print(f"{m:11s} | {errs[:, 0].mean():7.2f} +- {sd[0]:5.2f} | "
                  f"{errs[:, 1].mean():6.3f} +- {sd[1]:5.3f}  (n={len(errs)})")
        else:
            print(f"{m:11s} | n/a (no converged sequence)")


if __name__ == "__main__":
    main()
