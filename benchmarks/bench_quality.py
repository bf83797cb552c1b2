"""On-line quality check timing: decode + extract + register per capture (target < 3 s median).

Run: ``python benchmarks/bench_quality.py [--poses N] [--method rlff-mono] [--full]``.
Renders a sideways sweep in SimWorld (default lenslet sensor, or ``--full`` for the
Illum-sized one), then times each stage of the on-line update in this process.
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
from acquisition.quality import judge, sfm_options  # noqa: E402
from acquisition.quality_worker import AnalysisJob, analyse_capture, init_worker  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.sfm import IncrementalSfM  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=10)
    ap.add_argument("--method", default="rlff-mono")
    ap.add_argument("--full", action="store_true", help="full-size Illum sensor (slow render)")
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
