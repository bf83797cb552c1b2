"""SfM benchmark: synthetic batch vs incremental timing, and SimWorld methods comparison.

Run: ``python benchmarks/bench_sfm.py [--sim] [--views N]``. Prints convergence, trajectory
error (mm / deg, after Sim3 to the reference poses), match metrics and wall times.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rlff.geometry import Pose  # noqa: E402
from rlff.metrics import scene_metrics, trajectory_error  # noqa: E402
from rlff.sfm import IncrementalSfM, SfmOptions, frame_features, reconstruct  # noqa: E402


def _report(name: str, result, poses: list[Pose], elapsed_s: float) -> None:
    m = scene_metrics(result)
    try:
        t_mm, r_deg = trajectory_error(result.trajectory(), poses)
    except ValueError as exc:
        t_mm = r_deg = float("nan")
        print(f"  ({name}: no trajectory error: {exc})")
    print(f"{name:22s} converged={m.converged!s:5s} reg={m.n_registered}/{m.n_images} "
          f"feat/img={m.features_per_image:7.1f} inl/img={m.inliers_per_image:7.1f} "
          f"prec={m.precision:5.3f} pts={m.n_points3d:6.0f} track={m.track_length:5.2f} "
          f"err={t_mm:7.3f} mm {r_deg:6.3f} deg  time={elapsed_s:6.2f} s")


def synthetic(n_views: int) -> None:
    from test_sfm import Scene, make_lf, translating_poses  # synthetic helpers

    lf, scene, poses = make_lf(), Scene(n_points=600), translating_poses(n_views)
    frames = [frame_features(lf, "rlff-mono", scene.rlff(p)) for p in poses]
    t0 = time.perf_counter()
    result = reconstruct(frames, SfmOptions(seed=0))
    _report("synthetic batch", result, poses, time.perf_counter() - t0)
    t0 = time.perf_counter()
    with IncrementalSfM(SfmOptions(seed=0, init_min_tri_angle_deg=4.0)) as sfm:
        per_view = [sfm.add_view(f, p).elapsed_s for f, p in zip(frames, poses, strict=True)]
        _report("synthetic incremental", sfm.result(), poses, time.perf_counter() - t0)
    print(f"  per-view add_view time: mean {1000 * np.mean(per_view):.1f} ms, "
          f"max {1000 * np.max(per_view):.1f} ms, last {1000 * per_view[-1]:.1f} ms")


def simworld(n_views: int) -> None:
    from rlff.features import extract_rlff
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    settings = SceneSettings()
    world = SimWorld(settings)
    nom = settings.nominal_camera
    base = Pose.from_rotvec(*nom.xyz_m, *nom.rotvec_rad)
    poses = [base @ Pose(np.array([0.03 * np.cos(a), 0.03 * np.sin(a), 0.0]), np.eye(3))
             for a in np.linspace(0, 1.5 * np.pi, n_views)]
    t0 = time.perf_counter()
    lfs = [world.render_lightfield(p) for p in poses]
    print(f"render {len(lfs)} LFs {lfs[0].data.shape}: {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    rlffs = [extract_rlff(lf, "fast") for lf in lfs]
    print(f"RLFF extraction: {time.perf_counter() - t0:.1f} s, {[len(r) for r in rlffs]}")
    opts = SfmOptions(seed=0, init_min_tri_angle_deg=2.0)
    for method in ("sift-mono", "sift-stereo", "rlff-mono", "rlff-stereo"):
        frames = [frame_features(lf, method, r) for lf, r in zip(lfs, rlffs, strict=True)]
        t0 = time.perf_counter()
        result = reconstruct(frames, opts)
        _report(f"sim {method}", result, poses, time.perf_counter() - t0)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--sim", action="store_true", help="also run SimWorld renders")
    args = ap.parse_args()
    synthetic(args.views)
    if args.sim:
        simworld(args.views)
