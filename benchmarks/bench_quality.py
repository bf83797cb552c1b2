"""On-line quality check timing: decode + extract + register per capture (target < 3 s median).

Run: ``python benchmarks/bench_quality.py [--poses N] [--method rlff-mono] [--full]``.
Renders a sideways sweep in SimWorld (default lenslet sensor, or ``--full`` for the
Illum-sized one), then times each stage of the on-line update in this process, and the
geometric verdict (pose residuals against the arm) alone at growing session sizes
(target: at most 50 ms per capture).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.config import QualitySection  # noqa: E402
from acquisition.quality.check import ONLINE_WINDOW, judge, sfm_options  # noqa: E402
from acquisition.quality.verdict import GeometryLimits, residuals_for  # noqa: E402
from acquisition.quality.worker import AnalysisJob, analyse_capture, init_worker  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.sfm import IncrementalSfM  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=10)
    ap.add_argument("--method", default="rlff-mono")
    ap.add_argument("--full", action="store_true", help="full-size Illum sensor (slow render)")
    ap.add_argument("--verdict-only", action="store_true", help="only time the verdict")
    args = ap.parse_args()
    verdict_timing()
    if args.verdict_only:
        return
    from sim.world.lenslet import LensletSettings
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    lenslet = LensletSettings.full_illum(calibration_steps=[(0, 0)]) if args.full else \
        LensletSettings(calibration_steps=[(0, 0)])
    world = SimWorld(SceneSettings(lenslet=lenslet))
    init_worker(world.calibration_archive())
    poses = [Pose.from_rotvec(0.4, -0.06 + 0.12 * n / (args.poses - 1), 0.6, math.pi, 0, 0)
             for n in range(args.poses)]
    q = QualitySection(method=args.method)
    rows = []
    with IncrementalSfM(sfm_options(q)) as sfm:
        for n, pose in enumerate(poses):
            lfr = world.capture_lfr(pose, frame_index=n)
            t0 = time.perf_counter()
            a = analyse_capture(AnalysisJob(n, 1, lfr, args.method, "fast"))
            ok, _ = judge(a, q)
            st = sfm.add_view(a.features, pose) if ok and a.features is not None else None
            total = time.perf_counter() - t0
            rows.append((a.decode_s, a.extract_s, st.elapsed_s if st else 0.0, total))
            print(f"capture {n:2d}: decode {a.decode_s:5.2f} s  extract {a.extract_s:5.2f} s  "
                  f"register {rows[-1][2]:5.2f} s  total {total:5.2f} s  "
                  f"rlff {a.n_rlff:4d}  registered {bool(st and st.registered)}")
    r = np.array(rows)
    med = np.median(r, axis=0)
    print(f"median: decode {med[0]:.2f} s, extract {med[1]:.2f} s, register {med[2]:.2f} s, "
          f"total {med[3]:.2f} s (target < 3 s: {'met' if med[3] < 3 else 'MISSED'})")


def verdict_timing() -> None:
    """Time :func:`residuals_for` (run once per capture) on synthetic noisy SfM poses."""
    rng = np.random.default_rng(0)
    for n in (8, 50, 200, 500):
        arm = [Pose.from_rotvec(0.4, 0.01 * k, 0.6, math.pi, 0, 0) for k in range(n)]
        sfm = [Pose(2.0 * p.translation_m + rng.normal(0, 1e-4, 3), p.rotation) for p in arm]
        sfm[n // 2] = Pose(sfm[n // 2].translation_m + 0.02, sfm[n // 2].rotation)  # one bad
        t0 = time.perf_counter()
        reps = 20
        for _ in range(reps):
            residuals_for(sfm[-ONLINE_WINDOW:], arm[-ONLINE_WINDOW:], GeometryLimits())
        ms = 1000 * (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        residuals_for(sfm, arm, GeometryLimits())
        final_ms = 1000 * (time.perf_counter() - t0)
        print(f"verdict at {n:3d} registered captures: on-line {ms:6.2f} ms per capture "
              f"(target <= 50 ms: {'met' if ms <= 50 else 'MISSED'}); end of session, once: "
              f"{final_ms:6.1f} ms")


if __name__ == "__main__":
    main()
