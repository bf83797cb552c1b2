"""Benchmark of the simulated light-field world (sim/): render and ground-truth timings.

Run: ``python benchmarks/bench_sim.py``. Prints wall-clock figures and their ratio to the
targets: the default CI-sized LF (< 0.3 s), a 13 x 13 x 256 x 256 RGB LF of a scene with one
refractive object (< 3 s on 2 cores) for each refractive kind, and ground truth.
The machine may be shared: the best of ``--repeat`` runs is reported.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

from sim.world.scene import (
    GlassCylinderSettings,
    GlassSphereSettings,
    SceneSettings,
    SimCameraModel,
    ToricLensSettings,
)
from sim.world.simworld import SimWorld


def best_of(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Smallest wall-clock time and smallest process CPU time (s) of ``repeat`` calls."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def report(name: str, times: tuple[float, float], target_s: float, n_rays: int) -> None:
    """One line: wall time, CPU time, ratio of wall time to the target, throughput."""
    wall, cpu = times
    status = "ok" if wall <= target_s else "MISS"
    print(f"{name:<40s} wall {wall:6.3f} s  cpu {cpu:6.3f} s  target {target_s:4.2f} s  "
          f"ratio {wall / target_s:4.2f}  {n_rays / wall / 1e6:5.2f} Mrays/s  {status}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-full", action="store_true",
                        help="skip the full-size Illum lenslet raw + white image (~1 min)")
    args = parser.parse_args()

    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores "
          "(wall times assume the cores are free; cpu = process CPU time over both threads)")
    default = SimWorld(SceneSettings())
    pose = default.settings.nominal_camera.to_pose()
    n = 1
    for v in default.lf_shape:
        n *= v
    report(f"default LF {default.lf_shape}", best_of(
        lambda: default.render_lightfield(pose), args.repeat), 0.3, n)
    t_gt, _ = best_of(lambda: default.ground_truth(pose), args.repeat)
    print(f"{'ground truth (default scene)':<40s} wall {t_gt:6.3f} s  "
          f"({len(default.ground_truth(pose))} features)")
    t_cap, c_cap = best_of(lambda: default.capture_lfr(pose), 1)
    print(f"{'capture_lfr (lenslet model, default)':<40s} wall {t_cap:6.3f} s  cpu {c_cap:6.3f} s")

    big_cam = SimCameraModel(n_views=(13, 13), n_pixels=(256, 256))
    objects = {
        "toric_lens": ToricLensSettings(),
        "glass sphere": GlassSphereSettings(center_m=(0.4, 0.0, 0.25), radius_m=0.05),
        "glass cylinder": GlassCylinderSettings(center_m=(0.4, 0.0, 0.25), radius_m=0.03,
                                                length_m=0.2),
    }
    for name, obj in objects.items():
        world = SimWorld(SceneSettings(camera=big_cam, refractive_objects=[obj]))
        report(f"13x13x256x256 LF, {name}", best_of(
            lambda w=world: w.render_lightfield(pose), args.repeat), 3.0, 13 * 13 * 256 * 256)
    if not args.skip_full:
        bench_full_illum(pose)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


def bench_full_illum(pose: object) -> None:
    """Full-size Illum (7728 x 5368) lenslet raw image of the default scene + its white image:
    target under 60 s."""
    from sim.world.lenslet import LensletSettings

    lenslet = LensletSettings.full_illum(calibration_steps=[(0, 0)])
    world = SimWorld(SceneSettings(lenslet=lenslet))
    t0, c0 = time.perf_counter(), time.process_time()
    lfr = world.capture_lfr(pose)  # type: ignore[arg-type]
    t_raw, c_raw = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    caldata = world.calibration_archive()
    t_white, c_white = time.perf_counter() - t0, time.process_time() - c0
    total = t_raw + t_white
    print(f"{'full Illum raw LFR (7728x5368)':<40s} wall {t_raw:6.1f} s  cpu {c_raw:6.1f} s  "
          f"({len(lfr) / 1e6:.1f} MB)")
    print(f"{'full Illum white image + caldata tar':<40s} wall {t_white:6.1f} s  cpu "
          f"{c_white:6.1f} s  ({len(caldata) / 1e6:.1f} MB)")
    print(f"{'full Illum raw + white image':<40s} wall {total:6.1f} s  target 60 s  "
          f"ratio {total / 60:4.2f}  {'ok' if total <= 60 else 'MISS'}")


if __name__ == "__main__":
    main()
