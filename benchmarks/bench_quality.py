"""The on-line quality check over a long session: does its cost per capture grow?

Run: ``python benchmarks/bench_quality.py [--captures 200] [--path orbit|scan] [--seeds 2]
[--period-s 1.0]``.

1. Renders a long simulated session with the demo config's scene, sensor and method
   (``configs/sim_demo.yaml``), along one of two paths with about 10 mm between captures:
   ``orbit`` (the default; the product's ``arc`` trajectory: one turn of radius 0.3 m,
   0.55 m above the table's centre, aimed at it, so the end closes the loop) or ``scan``
   (a serpentine looking straight down from 0.6 m, rows 0.39 m long and 30 mm apart: every
   row sees what the earlier ones saw, so tracks grow with every row). Each capture is
   decoded and its features extracted as the check's workers do (``--features FILE`` keeps
   them for the next run).
2. Feeds the features to the on-line model exactly as the check's SfM thread does
   (:func:`acquisition.quality.check.sfm_options` / ``online_options``), once with the
   bounded method and once with the earlier full re-map, side by side, per seed. Per capture
   it measures the register time against model size (median, p95 per bin of 50 captures,
   slope per 100 captures). The check's lag behind the arm is replayed from the measured
   times for an arm delivering a capture every ``--period-s`` (a capture waits while the
   previous one, or a global refinement started while the queue was empty, runs).
   Then the end-of-session refinement, the final trajectory error against the arm
   (relative, as the check reports it, and absolute after a Sim3), and the process's
   memory (RSS above the level before the model was made) at 20 captures and at the end.
3. ``--stages`` instead times decode / extract / register per capture on a short sweep
   (the earlier benchmark), ``--verdict-only`` the geometric verdict alone.
"""

from __future__ import annotations

import argparse
import math
import pickle
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from acquisition.config import QualitySection, load_config  # noqa: E402
from acquisition.live.sfm import sfm_snapshot  # noqa: E402
from acquisition.quality.check import (  # noqa: E402
    ONLINE_WINDOW,
    judge,
    online_options,
    sfm_options,
)
from acquisition.quality.verdict import GeometryLimits, residuals_for  # noqa: E402
from acquisition.quality.worker import AnalysisJob, analyse_capture, init_worker  # noqa: E402
from acquisition.trajectory import ArcTrajectory  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.metrics import align_trajectory, running_trajectory_error  # noqa: E402
from rlff.sfm import FrameFeatures, IncrementalSfM  # noqa: E402

DEMO = ROOT / "configs" / "sim_demo.yaml"
ROW = 40  # captures per row


def session_poses(path: str, n: int) -> list[Pose]:
    if path == "orbit":
        return ArcTrajectory(type="arc", target_m=(0.4, 0.0, 0.0), radius_m=0.3,
                             height_m=0.55, start_angle_deg=0.0,
                             end_angle_deg=360.0 * (n - 1) / n, n_poses=n).poses()
    if path != "scan":
        raise SystemExit(f"unknown --path {path!r}: use orbit or scan")
    poses = []
    for k in range(n):
        row, i = divmod(k, ROW)
        y = -0.195 + 0.01 * (i if row % 2 == 0 else ROW - 1 - i)
        poses.append(Pose.from_rotvec(0.34 + 0.03 * (row % 5), y, 0.6, math.pi, 0, 0))
    return poses


_WORLD = None


def _init_render() -> None:
    global _WORLD
    from sim.world.simworld import SimWorld
    _WORLD = SimWorld(load_config(DEMO).scene)
    init_worker(_WORLD.calibration_archive())


def _render(args: tuple[int, Pose, str, str]) -> FrameFeatures | None:
    n, pose, method, refracted = args
    assert _WORLD is not None
    a = analyse_capture(AnalysisJob(n, 1, _WORLD.capture_lfr(pose, frame_index=n), method,
                                    "fast", refracted=refracted))
    return a.features if judge(a, QualitySection(method=method))[0] else None  # type: ignore[arg-type]


def session_features(n: int, path: str, q: QualitySection,
                     cache: Path | None) -> list[tuple[Pose, FrameFeatures]]:
    if cache is not None and cache.is_file():
        data = pickle.loads(cache.read_bytes())
        if len(data) >= n:
            print(f"features of {n} captures from {cache}")
            return data[:n]
    poses = session_poses(path, n)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2, initializer=_init_render) as pool:
        feats = list(pool.map(_render, [(k, p, q.method, q.rlff_refracted)
                                        for k, p in enumerate(poses)]))
    data = [(p, f) for p, f in zip(poses, feats, strict=True) if f is not None]
    print(f"rendered and analysed {n} captures in {time.perf_counter() - t0:.0f} s "
          f"({n - len(data)} failed the picture checks)")
    if cache is not None:
        cache.write_bytes(pickle.dumps(data))
    return data


@dataclass
class Run:
    method: str
    seed: int
    register_s: list[float] = field(default_factory=list)
    register_cpu_s: list[float] = field(default_factory=list)  # the process's CPU time
    verdict_s: list[float] = field(default_factory=list)  # the rest of the SfM thread's work
    model_size: list[int] = field(default_factory=list)
    lag_s: list[float] = field(default_factory=list)
    max_queue: int = 0
    n_refinements: int = 0
    refinements_s: float = 0.0
    max_refinement_s: float = 0.0
    final_refine_s: float = 0.0
    registered: int = 0
    rel_mm: float = math.nan
    rel_deg: float = math.nan
    abs_mm: float = math.nan
    rss20_mb: float = math.nan
    rss_end_mb: float = math.nan
    rss_base_mb: float = math.nan


def run_check(data: list[tuple[Pose, FrameFeatures]], q: QualitySection, method: str,
              seed: int, period_s: float) -> Run:
    proc = psutil.Process()
    out = Run(method, seed, rss_base_mb=proc.memory_info().rss / 2**20)
    online = online_options(q.model_copy(update={"sfm_online": method}))
    options = replace(sfm_options(q), seed=seed)
    arm: list[Pose] = []
    free_at, finishes = 0.0, []
    peak = 0.0
    with IncrementalSfM(options, online=online) as sfm:
        for k, (pose, ff) in enumerate(data):
            c0 = time.process_time()
            st = sfm.add_view(ff, pose)
            out.register_cpu_s.append(time.process_time() - c0)
            arm.append(pose)
            t0 = time.perf_counter()  # what the check's SfM thread does next, per capture
            result = sfm.result()
            traj = result.trajectory()
            running_trajectory_error(traj[-ONLINE_WINDOW:], arm[-ONLINE_WINDOW:])
            residuals_for(traj[-ONLINE_WINDOW:], arm[-ONLINE_WINDOW:], GeometryLimits.of(q))
            sfm_snapshot(result, arm, traj)
            out.verdict_s.append(time.perf_counter() - t0)
            arrive = k * period_s
            start = max(arrive, free_at)
            free_at = start + st.elapsed_s + out.verdict_s[-1]
            finishes.append(free_at)
            out.register_s.append(st.elapsed_s)
            out.model_size.append(st.model_n_frames)
            out.lag_s.append(free_at - arrive)
            queued = sum(1 for j in range(k + 1, len(data)) if j * period_s < free_at)
            out.max_queue = max(out.max_queue, queued)
            if queued == 0 and sfm.refinement_due:  # the check refines only when idle
                g = sfm.refine_if_due()
                out.n_refinements += 1
                out.refinements_s += g
                out.max_refinement_s = max(out.max_refinement_s, g)
                free_at += g
            rss = proc.memory_info().rss / 2**20 - out.rss_base_mb
            peak = max(peak, rss)
            if k == 19:
                out.rss20_mb = peak
        out.final_refine_s = sfm.refine()
        out.rss_end_mb = max(peak, proc.memory_info().rss / 2**20 - out.rss_base_mb)
        traj = sfm.result().trajectory()
    out.registered = sum(p is not None for p in traj)
    err = running_trajectory_error(traj, arm)
    if err is not None:
        out.rel_mm, out.rel_deg = err
    idx = [i for i, p in enumerate(traj) if p is not None]
    sim = align_trajectory([traj[i] for i in idx], [arm[i] for i in idx])  # type: ignore[misc]
    d = [np.linalg.norm(sim.apply_pose(traj[i]).translation_m - arm[i].translation_m)  # type: ignore[arg-type]
         for i in idx]
    out.abs_mm = 1000 * float(np.sqrt(np.mean(np.square(d))))
    return out


def mean_sd(values: list[float], fmt: str = ".2f") -> str:
    if len(values) == 1:
        return format(values[0], fmt)
    return f"{format(statistics.mean(values), fmt)} ± {format(statistics.stdev(values), fmt)}"


def report(runs: list[Run], n: int) -> None:
    bins = [(lo, min(lo + 50, n)) for lo in range(0, n, 50)]
    for method in dict.fromkeys(r.method for r in runs):
        rs = [r for r in runs if r.method == method]
        print(f"\n== {method} ({len(rs)} seed{'s' if len(rs) > 1 else ''}) ==")
        t = np.array([r.register_s for r in rs])  # seeds x captures
        for lo, hi in bins:
            seg = t[:, max(lo, 2):hi].ravel()
            ok_med, ok_p95 = np.median(seg) <= 0.15, np.percentile(seg, 95) <= 0.3
            print(f"  captures {lo + 1:3d}-{hi:3d}: register median {np.median(seg):.3f} s, "
                  f"p95 {np.percentile(seg, 95):.3f} s, max {seg.max():.3f} s "
                  f"(targets 0.15 / 0.3 s: {'met' if ok_med and ok_p95 else 'MISSED'})")
        k = np.arange(t.shape[1])
        slopes = [1e5 * np.polyfit(k[10:], row[10:], 1)[0] for row in t]
        c = np.array([r.register_cpu_s for r in rs])
        cpu_slopes = [1e5 * np.polyfit(k[10:], row[10:], 1)[0] for row in c]
        print(f"  slope of register time: {mean_sd(slopes, '.1f')} ms per 100 captures "
              f"(target <= 10: {'met' if max(slopes) <= 10 else 'MISSED'}); of its CPU time "
              f"(less sensitive to other load): {mean_sd(cpu_slopes, '.1f')} ms per 100")
        v = np.array([r.verdict_s for r in rs])
        print(f"  rest of the check per capture (verdict, trajectory error, live-view "
              f"snapshot): median {1000 * np.median(v[:, 10:30]):.1f} ms at captures 11-30, "
              f"{1000 * np.median(v[:, -20:]):.1f} ms at the last 20")
        print(f"  lag behind the arm: median {mean_sd([float(np.median(r.lag_s)) for r in rs])} s,"
              f" max {mean_sd([max(r.lag_s) for r in rs])} s; most captures queued "
              f"{max(r.max_queue for r in rs)}")
        n_ref = mean_sd([r.n_refinements for r in rs], '.0f')
        print(f"  global refinements during the session: {n_ref} taking "
              f"{mean_sd([r.refinements_s for r in rs])} s in all (longest "
              f"{mean_sd([r.max_refinement_s for r in rs])} s); end-of-session refinement "
              f"{mean_sd([r.final_refine_s for r in rs])} s")
        print(f"  registered {mean_sd([r.registered for r in rs], '.0f')} / {n}; final trajectory "
              f"error: relative {mean_sd([r.rel_mm for r in rs], '.3f')} mm "
              f"{mean_sd([r.rel_deg for r in rs], '.3f')} deg, absolute (Sim3) "
              f"{mean_sd([r.abs_mm for r in rs], '.2f')} mm RMS")
        print(f"  memory of the check (RSS above start): {mean_sd([r.rss20_mb for r in rs], '.0f')}"
              f" MB at 20 captures, {mean_sd([r.rss_end_mb for r in rs], '.0f')} MB at {n} "
              f"(process {mean_sd([r.rss_base_mb + r.rss20_mb for r in rs], '.0f')} -> "
              f"{mean_sd([r.rss_base_mb + r.rss_end_mb for r in rs], '.0f')} MB)")
    methods = list(dict.fromkeys(r.method for r in runs))
    if len(methods) == 2:
        a, b = ([r for r in runs if r.method == m] for m in methods)
        ra = np.median(np.concatenate([r.register_s[-50:] for r in b])) / \
            np.median(np.concatenate([r.register_s[-50:] for r in a]))
        print(f"\n{methods[1]} / {methods[0]}, register time over the last 50 captures: {ra:.1f}x;"
              f" final relative error {statistics.mean(r.rel_mm for r in a):.3f} mm ({methods[0]}) "
              f"vs {statistics.mean(r.rel_mm for r in b):.3f} mm ({methods[1]})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=200)
    ap.add_argument("--path", default="orbit", help="orbit or scan")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--period-s", type=float, default=1.0,
                    help="arm's time per capture (move, settle, trigger, download)")
    ap.add_argument("--methods", default="bounded,remap")
    ap.add_argument("--features", type=Path, help="cache of the rendered captures' features")
    ap.add_argument("--stages", action="store_true", help="time decode / extract / register")
    ap.add_argument("--poses", type=int, default=10, help="--stages: captures")
    ap.add_argument("--full", action="store_true", help="--stages: full-size Illum sensor")
    ap.add_argument("--verdict-only", action="store_true", help="only time the verdict")
    args = ap.parse_args()
    if args.verdict_only:
        verdict_timing()
        return
    if args.stages:
        stages(args.poses, args.full)
        return
    q = load_config(DEMO).quality
    data = session_features(args.captures, args.path, q, args.features)
    runs = []
    for method in args.methods.split(","):
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            runs.append(run_check(data, q, method, seed, args.period_s))
            print(f"{method} seed {seed}: {time.perf_counter() - t0:.0f} s")
    report(runs, len(data))


def stages(n_poses: int, full: bool) -> None:
    """Decode + extract + register per capture on a short sideways sweep."""
    from sim.world.lenslet import LensletSettings
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    lenslet = LensletSettings.full_illum(calibration_steps=[(0, 0)]) if full else \
        LensletSettings(calibration_steps=[(0, 0)])
    world = SimWorld(SceneSettings(lenslet=lenslet))
    init_worker(world.calibration_archive())
    poses = [Pose.from_rotvec(0.4, -0.06 + 0.12 * n / (n_poses - 1), 0.6, math.pi, 0, 0)
             for n in range(n_poses)]
    q = QualitySection(method="rlff-mono")
    rows = []
    with IncrementalSfM(sfm_options(q), online=online_options(q)) as sfm:
        for n, pose in enumerate(poses):
            lfr = world.capture_lfr(pose, frame_index=n)
            t0 = time.perf_counter()
            a = analyse_capture(AnalysisJob(n, 1, lfr, q.method, "fast"))
            ok, _ = judge(a, q)
            st = sfm.add_view(a.features, pose) if ok and a.features is not None else None
            total = time.perf_counter() - t0
            rows.append((a.decode_s, a.extract_s, st.elapsed_s if st else 0.0, total))
            print(f"capture {n:2d}: decode {a.decode_s:5.2f} s  extract {a.extract_s:5.2f} s  "
                  f"register {rows[-1][2]:5.2f} s  total {total:5.2f} s")
    med = np.median(np.array(rows), axis=0)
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
