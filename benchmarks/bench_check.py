"""Benchmark: ``check`` over a dataset — today's serial check vs the Dask path on 1 and 2
workers, a cached rerun, the scheduler's overhead per task, and an estimate for a large
dataset on a cluster.

Run: ``python benchmarks/bench_check.py [--sessions 6] [--captures 6] [--data DIR]
[--full-size]`` (a few minutes on 2 cores). All timings in one run, side by side:

* A: today's serial check (:func:`acquisition.check.report.check_session`, one session after the
  other, in this process);
* S: the new in-process path (``--workers 0``), no cache;
* W1 / W2: a LocalCluster of 1 / 2 single-threaded worker processes, fresh cache (cluster
  start-up reported separately and not in these times);
* C: the cached rerun with unchanged settings (2 workers, and in-process), and the whole
  command (``rlff-capture check DIR --workers 2``: interpreter, planning, cluster start-up,
  report) first and cached;
* the scheduler's overhead per task (2,000 empty tasks through the same cluster);
* ``--full-size``: one synthetic full-size Illum capture through the same analysis (decode +
  RLFF + features) for the per-capture cost in the estimate (slow: ~1 min to synthesise).

Targets (issue 15): W2 >= 1.7x faster than W1; C >= 20x faster than the first run. The machine
is shared: the load average is printed before and after; wall times under load are inflated.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.check.cluster import local_cluster  # noqa: E402
from acquisition.check.engine import CheckSettings, DatasetRun, run_distributed, run_serial  # noqa: E402
from acquisition.check.plan import find_duplicates, plan_session, session_paths  # noqa: E402
from rlff.sfm import METHODS  # noqa: E402

TARGET_WORKERS = 1.7
TARGET_CACHE = 20.0
# the large-dataset estimate
N_SESSIONS, N_CAPTURES, N_WORKERS, LFR_MB = 1000, 20, 50, 52.0


def load() -> str:
    return f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"


def noop(x: int) -> int:
    return x


def scheduler_overhead_s(client: object, n: int = 2000) -> float:
    """Wall time per empty task, submitted at once and waited for as they finish."""
    from distributed import as_completed

    t0 = time.perf_counter()
    futs = client.map(noop, range(n), pure=False)  # type: ignore[attr-defined]
    for _ in as_completed(futs):
        pass
    return (time.perf_counter() - t0) / n


def cpu_s() -> float:
    """User + system CPU seconds of this process so far."""
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


CPU: dict[str, float] = {}  # run label -> worker CPU seconds


def timed_dask(n_workers: int, plans: list, settings: CheckSettings, cache: Path,
               read_cache: bool = True, label: str = "") -> tuple[DatasetRun, float, float]:
    """(run, wall s of the run, cluster start-up s) on a fresh LocalCluster; the workers'
    CPU seconds during the run go to ``CPU[label]``."""
    t0 = time.perf_counter()
    cluster = local_cluster(n_workers)
    cluster.client.run(noop, 0)  # workers up and importable
    startup = time.perf_counter() - t0
    try:
        before = sum(cluster.client.run(cpu_s).values())
        t0 = time.perf_counter()
        run = run_distributed(cluster.client, plans, settings, str(cache), read_cache, None)
        wall = time.perf_counter() - t0
        CPU[label] = sum(cluster.client.run(cpu_s).values()) - before
        return run, wall, startup
    finally:
        cluster.close()


def full_size_capture_s() -> float:
    """Wall time of one synthetic full-size Illum capture through analyse_lfr (all methods)."""
    import numpy as np

    from rlff.analysis import AnalysisSettings, analyse_lfr
    from rlff.lytro.calibration import CalibrationStore
    from sim.world.lenslet import LensletCamera, LensletSettings

    settings = LensletSettings.full_illum()
    cam = LensletCamera(settings)
    white = cam.white_image()
    x = np.arange(settings.width_px, dtype=np.float32)
    y = np.arange(settings.height_px, dtype=np.float32)
    span = white.astype(np.float32) - settings.black_level
    span *= 0.5 + 0.4 * np.sin(x / 90.0)[None, :] * np.cos(y / 70.0)[:, None]
    span += settings.black_level
    lfr = cam.to_lfr(span.clip(0, 1023).astype(np.uint16))
    del span
    store = CalibrationStore(cam.calibration_archive(steps=[(0, 0)]))
    a = analyse_lfr(lfr, store, AnalysisSettings(METHODS))  # warm-up: grid estimate
    t0 = time.perf_counter()
    a = analyse_lfr(lfr, store, AnalysisSettings(METHODS))
    dt = time.perf_counter() - t0
    print(f"full-size capture: {dt:.2f} s (decode {a.decode_s:.2f} s, extract "
          f"{a.extract_s:.2f} s){' error: ' + a.error if a.error else ''}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=6)
    ap.add_argument("--captures", type=int, default=6, help="captures per session")
    ap.add_argument("--data", type=Path, help="use (or create) the sessions in this folder")
    ap.add_argument("--pairs", type=int, default=0, metavar="K",
                    help="only time 1 vs 2 workers, K alternating pairs (less drift from a "
                    "changing machine load), then stop")
    ap.add_argument("--sensor", default="960x672", metavar="WxH",
                    help="simulated sensor size of the sessions (960x672: every capture "
                    "registers; smaller sensors no longer reconstruct)")
    ap.add_argument("--full-size", action="store_true",
                    help="also time one full-size Illum capture (slow)")
    args = ap.parse_args()
    print(load())
    tmp = Path(tempfile.mkdtemp(prefix="bench_check_"))
    data = args.data or tmp / "sessions"
    if not list(data.glob("*.mcap")):
        from tests.batch_fixtures import make_sessions

        t0 = time.perf_counter()
        w, h = (int(v) for v in args.sensor.split("x"))
        make_sessions(data, args.sessions, args.captures, lenslet_px=(w, h))
        print(f"recorded {args.sessions} sessions x {args.captures} captures in "
              f"{time.perf_counter() - t0:.1f} s")
    files = session_paths([data])
    plans = find_duplicates([plan_session(p) for p in files])
    n_caps = sum(len(p.captures) for p in plans)
    settings = CheckSettings(METHODS)
    n_tasks = n_caps + len(plans) * len(METHODS)
    print(f"{len(plans)} sessions, {n_caps} captures, methods {', '.join(METHODS)}: "
          f"{n_tasks} tasks")

    if args.pairs:
        ratios = []
        for k in range(args.pairs):
            _, a, _ = timed_dask(1, plans, settings, tmp / f"p1_{k}", label="W1")
            _, b, _ = timed_dask(2, plans, settings, tmp / f"p2_{k}", label="W2")
            ratios.append(a / b)
            print(f"pair {k + 1}: 1 worker {a:.1f} s ({CPU['W1'] / a:.2f} cores), 2 workers "
                  f"{b:.1f} s ({CPU['W2'] / b:.2f} cores): {a / b:.2f}x; {load()}", flush=True)
        med = statistics.median(ratios)
        print(f"2 workers vs 1, median of {args.pairs}: {med:.2f}x ("
              f"{'meets' if med >= TARGET_WORKERS else 'MISSES'} the >= {TARGET_WORKERS}x target)")
        shutil.rmtree(tmp, ignore_errors=True)
        return

    from acquisition.check.report import check_session

    loads = []
    t0 = time.perf_counter()
    for p in plans:
        check_session(p.path, METHODS)
    t_today = time.perf_counter() - t0
    loads.append(f"A {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    serial = run_serial(plans, settings, None, True, None)
    t_serial = time.perf_counter() - t0
    loads.append(f"S {os.getloadavg()[0]:.1f}")
    w1, t_w1, up1 = timed_dask(1, plans, settings, tmp / "cache1", label="W1")
    loads.append(f"W1 {os.getloadavg()[0]:.1f}")
    w2, t_w2, up2 = timed_dask(2, plans, settings, tmp / "cache2", label="W2")
    loads.append(f"W2 {os.getloadavg()[0]:.1f}")
    c2, t_c2, _ = timed_dask(2, plans, settings, tmp / "cache2")
    t0 = time.perf_counter()
    cs = run_serial(plans, settings, str(tmp / "cache2"), True, None)
    t_cs = time.perf_counter() - t0
    assert c2.n_captures_cached == n_caps and cs.n_sfm_cached == len(plans) * len(METHODS)
    same = json.dumps([asdict(s) for s in serial.sessions]) == json.dumps(
        [asdict(s) for s in w2.sessions])
    print(f"2-worker results identical to the in-process ones: {same}")

    cli = [sys.executable, "-m", "acquisition.cli", "check", str(data), "--workers", "2",
           "--cache-dir", str(tmp / "cache_cli"), "--out", str(tmp / "report")]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    t_cli = []
    for _ in range(2):  # first run, then the cached rerun: everything a user waits for
        t0 = time.perf_counter()
        subprocess.run(cli, env=env, check=True, capture_output=True)
        t_cli.append(time.perf_counter() - t0)
    loads.append(f"CLI {os.getloadavg()[0]:.1f}")

    cluster = local_cluster(2)
    try:
        cluster.client.run(noop, 0)
        overhead = statistics.median(scheduler_overhead_s(cluster.client) for _ in range(3))
    finally:
        cluster.close()
    cap_s = w2.capture_worker_s / max(1, w2.n_captures)
    sfm_s = w2.sfm_worker_s / max(1, w2.n_sfm)
    busy = w2.capture_worker_s + w2.sfm_worker_s
    print(f"\n{'path':44s} {'wall s':>8s} {'vs today':>9s}")
    print(f"load average during the runs: {', '.join(loads)}")
    for label, t in [("A  today's serial check (check_session)", t_today),
                     ("S  new path in-process (--workers 0)", t_serial),
                     (f"W1 1 worker (start-up {up1:.1f} s not counted)", t_w1),
                     (f"W2 2 workers (start-up {up2:.1f} s not counted)", t_w2),
                     ("C  cached rerun, 2 workers", t_c2),
                     ("C  cached rerun, in-process", t_cs)]:
        print(f"{label:44s} {t:8.2f} {t_today / t:8.2f}x")
    print(f"worker CPU during the run: W1 {CPU['W1']:.1f} s = {CPU['W1'] / t_w1:.2f} cores "
          f"used, W2 {CPU['W2']:.1f} s = {CPU['W2'] / t_w2:.2f} cores used (an idle 2-core "
          f"machine gives ~1 and ~2)")
    print(f"end to end (rlff-capture check DIR --workers 2: start-up, planning, cluster, "
          f"report): first {t_cli[0]:.1f} s, cached rerun {t_cli[1]:.1f} s = "
          f"{t_cli[0] / t_cli[1]:.1f}x")
    ratio = t_w1 / t_w2
    print(f"\n2 workers vs 1: {ratio:.2f}x ({'meets' if ratio >= TARGET_WORKERS else 'MISSES'}"
          f" the >= {TARGET_WORKERS}x target)")
    cached = t_w2 / t_c2
    print(f"cached rerun vs first run (2 workers): {cached:.1f}x ("
          f"{'meets' if cached >= TARGET_CACHE else 'MISSES'} the >= {TARGET_CACHE:.0f}x "
          f"target); in-process {t_serial / t_cs:.1f}x")
    print(f"task time in workers (2-worker run): capture {cap_s * 1000:.0f} ms, SfM run "
          f"{sfm_s * 1000:.0f} ms (per session and method); workers busy "
          f"{100 * busy / (2 * t_w2):.0f}% of 2 x wall")
    print(f"scheduler overhead: {overhead * 1000:.2f} ms per empty task (2 workers); worker "
          f"time not in a task in the 2-worker run (start, waits for a session's captures, "
          f"transfers, tail): {1000 * max(0.0, 2 * t_w2 - busy) / n_tasks:.0f} ms per task")

    full_s = full_size_capture_s() if args.full_size else 1.0
    src = "measured" if args.full_size else "the issue's ~1 s figure (run --full-size)"
    caps = N_SESSIONS * N_CAPTURES
    sfm_full = sfm_s * (N_CAPTURES / max(1, args.captures)) ** 2  # exhaustive matching ~ n^2
    compute_h = (caps * full_s + N_SESSIONS * len(METHODS) * sfm_full) / N_WORKERS / 3600
    sched_h = (caps + N_SESSIONS * len(METHODS)) * overhead / 3600
    storage_gb = caps * LFR_MB / 1000
    print(f"\nestimate: {N_SESSIONS} sessions x {N_CAPTURES} captures on {N_WORKERS} workers"
          f"\n  captures: {caps} x {full_s:.2f} s ({src}) / {N_WORKERS} = "
          f"{caps * full_s / N_WORKERS / 3600:.2f} h"
          f"\n  SfM: {N_SESSIONS} x {len(METHODS)} methods x {sfm_full:.1f} s (measured "
          f"{sfm_s:.2f} s at {args.captures} captures, x (20/{args.captures})^2 for "
          f"exhaustive matching) / {N_WORKERS} = "
          f"{N_SESSIONS * len(METHODS) * sfm_full / N_WORKERS / 3600:.2f} h"
          f"\n  scheduler: {caps + N_SESSIONS * len(METHODS)} tasks x {overhead * 1000:.1f} ms"
          f" = {sched_h * 60:.1f} min if serialised (the scheduler is one process)"
          f"\n  storage: {storage_gb:.0f} GB of LFRs read once in {compute_h:.2f} h = "
          f"{storage_gb * 1000 / max(1e-9, compute_h * 3600):.0f} MB/s sustained "
          f"({storage_gb * 1000 / max(1e-9, caps * full_s / N_WORKERS):.0f} MB/s while "
          f"decoding)")
    shutil.rmtree(tmp, ignore_errors=True)
    print(load())


if __name__ == "__main__":
    main()
