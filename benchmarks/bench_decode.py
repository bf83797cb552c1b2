"""Benchmark: decode a full-size Illum raw (7728 x 5368) into a 15 x 15 x 433 x 620 RGB LF.

Prints, after the calibration (grid, maps, weights) is built once:

* ``decode_lfr`` wall time (median, min, max) and CPU time (all threads) per decode, each
  into a freshly allocated LF, and again decoding into a reused buffer (``out=``, what a
  session decode loop does);
* the peak memory of one decode (tracemalloc: numpy + OpenCV buffers) and the process max RSS;
* the machine load average before and after (this machine is shared: wall times under load
  are inflated, CPU time much less so);
* the per-lenslet reference decoder's time on the same input, the speed ratio and the largest
  difference between the two.

The capture is synthesised cheaply from the simulated white image (decode time does not
depend on image content). Usage: ``python benchmarks/bench_decode.py [--runs 7] [--small]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.reference_decoder import reference_decode
from rlff.lightfield import LightField
from rlff.lytro.calibration import Calibration
from rlff.lytro.decode import decode_lfr, plan_for
from sim.world.lenslet import LensletCamera, LensletSettings

TARGET_S = 1.5


def _timed(fn: Callable[[], LightField], runs: int,
           reuse: bool = False) -> tuple[list[float], list[float], LightField]:
    walls, cpus = [], []
    lf: LightField | None = fn()  # warm-up (first touch of OpenCV buffers)
    for _ in range(runs):
        if not reuse:
            lf = None  # at most one LF alive, as in a decode loop
        w0, c0 = time.perf_counter(), time.process_time()
        lf = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    assert lf is not None
    return walls, cpus, lf


def _report(label: str, walls: list[float], cpus: list[float]) -> None:
    med = statistics.median(walls)
    verdict = "meets" if med < TARGET_S else "MISSES"
    print(f"{label}: wall median {med:.3f} s (min {min(walls):.3f}, max {max(walls):.3f}) "
          f"over {len(walls)} runs, {verdict} the < {TARGET_S} s target; CPU median "
          f"{statistics.median(cpus):.3f} s (min {min(cpus):.3f})")


def _rss_gb() -> float:
    """Current resident set size (GB) from /proc (0 where unavailable)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1e6
    except OSError:
        pass
    return 0.0


def _stages(lfr: bytes, cal: Calibration) -> None:
    """Wall time of each stage of one decode (same calls as decode_lfr)."""
    from rlff.lytro.container import read_lfr
    from rlff.lytro.decode import devignette, frame_info, resample
    from rlff.lytro.packing import unpack

    t = [time.perf_counter()]
    f = read_lfr(lfr)
    info = frame_info(f)
    t.append(time.perf_counter())
    raw = unpack(f.raw_image(), info.width_px, info.height_px, info.bits_per_pixel,
                 info.endianness)
    t.append(time.perf_counter())
    plan = plan_for(cal)
    devignette(raw, plan.gain, info.upper_left_pixel, info.black_level, 1.0)
    t.append(time.perf_counter())
    resample(plan, raw, plan.gain, info.upper_left_pixel, info.black_level)
    t.append(time.perf_counter())
    d = np.diff(t)
    print(f"stages of one decode: read LFR {d[0]:.3f} s, unpack {d[1]:.3f} s, devignette + "
          f"demosaic {d[2]:.3f} s, devignette + demosaic + 2 x 15 remaps into a new LF "
          f"{d[3]:.3f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--small", action="store_true", help="1/6-size sensor (quick check)")
    ap.add_argument("--skip-reference", action="store_true")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    settings = LensletSettings() if args.small else LensletSettings.full_illum()
    cam = LensletCamera(settings)
    t0 = time.perf_counter()
    white = cam.white_image()
    rng = np.random.default_rng(0)
    x = np.arange(settings.width_px, dtype=np.float32)
    y = np.arange(settings.height_px, dtype=np.float32)
    span = white.astype(np.float32) - settings.black_level  # float32 throughout: small RSS
    span *= 0.5 + 0.4 * np.sin(x / 90.0)[None, :] * np.cos(y / 70.0)[:, None]
    span += settings.black_level
    span += rng.standard_normal(white.shape, dtype=np.float32) * 2.0
    raw = span.clip(0, 1023).astype(np.uint16)
    del span
    lfr = cam.to_lfr(raw)
    print(f"synthesised {settings.width_px} x {settings.height_px} capture + white image in "
          f"{time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    cal = Calibration(white, cam.frame_info(), name="bench")
    t_grid = time.perf_counter() - t0
    t0 = time.perf_counter()
    plan_for(cal)
    t_plan = time.perf_counter() - t0
    print(f"calibration: grid estimate {t_grid:.2f} s, maps + weights {t_plan:.2f} s "
          f"(once per white image)")

    print(f"process RSS with calibration, capture and raw in memory: {_rss_gb():.2f} GB")
    _stages(lfr, cal)
    walls, cpus, lf = _timed(lambda: decode_lfr(lfr, cal), args.runs)
    _report(f"decode_lfr -> LF {lf.data.shape}, new array each", walls, cpus)
    reused = _timed(lambda: decode_lfr(lfr, cal, out=lf.data), args.runs, reuse=True)
    _report("decode_lfr(out=reused buffer)", *reused[:2])
    del lf, reused
    tracemalloc.start()
    lf = decode_lfr(lfr, cal)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"peak traced memory of one decode {peak / 1e9:.2f} GB (target < 3 GB; the LF itself "
          f"is {lf.data.nbytes / 1e9:.2f} GB); process max RSS {rss_gb:.2f} GB (includes "
          f"calibration maps, capture, synthesis)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.skip_reference:
        return
    info = cam.frame_info()
    t0 = time.perf_counter()
    ref = reference_decode(raw, info, cal)
    t_ref = time.perf_counter() - t0
    diff = np.abs(ref - lf.data)
    print(f"reference per-lenslet decoder: {t_ref:.2f} s; |difference| max {diff.max():.4f}, "
          f"mean {diff.mean():.5f}")
    print(f"speed-up of decode_lfr over the reference: {t_ref / statistics.median(walls):.1f}x")


if __name__ == "__main__":
    main()
