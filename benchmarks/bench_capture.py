"""Capture-session benchmarks (issue: capture sessions).

1. Orchestration overhead per capture: a session with the fake arm and a replaying fake camera
   on a manual clock, so simulated motion, exposure and transfer take no wall time and what is
   left is ours (move/poll loop, pose stream, SHA-256, SHA-1 verification, MCAP write, fsync).
   Target: median < 50 ms.
2. Recording a full-size Illum LFR (~52 MB): sustained MB/s to local disk and peak extra memory
   (tracemalloc) of our streaming attachment path, beside the mcap library's own
   ``add_attachment`` in the same run. Target: >= 300 MB/s, peak < 2x one LFR.

Run: ``python benchmarks/bench_capture.py [--captures 40] [--lfr-repeats 8]``. Prints one
``name value unit`` line per figure for later comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.config import parse_config  # noqa: E402
from acquisition.recorder import SessionRecorder  # noqa: E402
from acquisition.session import SessionRuntime, run_session  # noqa: E402
from drivers.base import ArmState, CapturedFile  # noqa: E402
from drivers.clock import ManualClock  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.container_write import write_lfr  # noqa: E402

ILLUM_W, ILLUM_H = 7728, 5368


class TimingProgress:
    def __init__(self) -> None:
        self.stamps: list[float] = []

    def start(self, total: int, done: int) -> None:
        self.stamps.append(time.perf_counter())

    def update(self, done: int, status: str) -> None:
        self.stamps.append(time.perf_counter())

    def note(self, message: str) -> None:
        return None


def bench_overhead(n_captures: int, tmp: Path) -> list[float]:
    lfr_dir = tmp / "lfr"
    lfr_dir.mkdir()
    rng = np.random.default_rng(0)
    for k in range(4):  # small real LFR files: overhead, not payload size, is measured here
        raw = rng.integers(0, 256, 1_000_000, dtype=np.uint8).tobytes()
        (lfr_dir / f"IMG_{k:04d}.LFR").write_bytes(write_lfr(raw, {"image": {}}))
    config = parse_config({
        "session": {"name": "bench", "output_dir": str(tmp / "out")},
        "arm": {"type": "sim", "speed_m_s": 0.2, "settle_time_s": 0.2, "poll_period_s": 0.02,
                "workspace": {"min_m": [-1, -1, 0], "max_m": [1, 1, 1.5]}},
        "camera": {"type": "sim", "source": "replay", "replay_path": str(lfr_dir),
                   "exposure_latency_s": 0.5},
        "trajectory": {"type": "linear", "start_m": [0.4, -0.2, 0.6], "length_m": 0.4,
                       "n_poses": n_captures},
    })
    # Replay from a folder serves files in order: repeat them for a long session.
    files = sorted(lfr_dir.iterdir())
    for k in range(len(files), n_captures):
        (lfr_dir / f"IMG_{k:04d}.LFR").write_bytes(files[k % len(files)].read_bytes())
    progress = TimingProgress()
    run_session(config, runtime=SessionRuntime(
        out_dir=tmp / "out", clock=ManualClock(), progress=progress))
    return np.diff(progress.stamps).tolist()


def _full_size_lfr() -> bytes:
    raw = np.random.default_rng(1).integers(0, 256, ILLUM_W * ILLUM_H * 10 // 8,
                                            dtype=np.uint8).tobytes()
    return write_lfr(raw, {"image": {"width": ILLUM_W, "height": ILLUM_H}})


class _Recording:
    """One session file being written, with one LFR recorded per call, ours or the library's."""

    def __init__(self, tmp: Path, lfr: bytes, streaming: bool) -> None:
        self.clock = ManualClock()
        self.pose = Pose.identity()
        self.lfr, self.streaming = lfr, streaming
        self.path = tmp / f"rec_{'ours' if streaming else 'mcap'}.mcap"
        self.rec = SessionRecorder(self.path, self.clock)
        self.k = 0

    def record_one(self) -> None:
        c, pose = self.clock, self.pose
        if self.streaming:
            state = ArmState(pose, 0.0, c.monotonic_ns(), c.wall_ns(), False)
            cap = CapturedFile("IMG_0001.LFR", self.lfr, 0, c.wall_ns())
            self.rec.record_capture(self.k, 1, cap, state, pose, pose, {}, 0, "camera")
        else:  # the library's own attachment path, same fsync per capture
            self.rec._writer.add_attachment(c.wall_ns(), c.wall_ns(), f"a{self.k}",
                                            "application/x-lytro-lfr", self.lfr)
            self.rec.checkpoint()
        self.k += 1

    def close(self) -> None:
        self.rec.close()
        self.path.unlink()


def bench_recording(lfr: bytes, repeats: int, tmp: Path) -> dict[str, float]:
    """Median MB/s of ours and the library's, interleaved capture by capture (so disk and
    cache state affect both alike), and each path's peak extra memory (tracemalloc)."""
    ours, lib = _Recording(tmp, lfr, True), _Recording(tmp, lfr, False)
    times: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(repeats):
        for r in (ours, lib):
            t0 = time.perf_counter()
            r.record_one()
            times[r.streaming].append(time.perf_counter() - t0)
    peaks = {}
    for r in (ours, lib):
        tracemalloc.start()
        r.record_one()
        peaks[r.streaming] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        r.close()
    mb = len(lfr) / 1e6
    return {"ours_mb_s": mb / statistics.median(times[True]),
            "lib_mb_s": mb / statistics.median(times[False]),
            "ours_peak": peaks[True], "lib_peak": peaks[False]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=40)
    ap.add_argument("--lfr-repeats", type=int, default=10)
    ap.add_argument("--json", type=Path, help="also write the figures here, to compare runs")
    args = ap.parse_args()
    figures: dict[str, float] = {"load_average_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as d:
        tmp = Path(d)
        per_capture = bench_overhead(args.captures, tmp)
        med = statistics.median(per_capture) * 1e3
        p90 = float(np.percentile(per_capture, 90)) * 1e3
        figures.update(orchestration_overhead_median_ms=med, orchestration_overhead_p90_ms=p90)
        print(f"orchestration_overhead_median {med:.1f} ms  (p90 {p90:.1f} ms, "
              f"{len(per_capture)} captures; target < 50 ms: {'met' if med < 50 else 'MISSED'})")
        lfr = _full_size_lfr()
        mb = len(lfr) / 1e6
        rec = bench_recording(lfr, args.lfr_repeats, tmp)
        ours, lib, ours_peak, lib_peak = (rec["ours_mb_s"], rec["lib_mb_s"], rec["ours_peak"],
                                          rec["lib_peak"])
        figures.update(lfr_size_mb=mb, record_streaming_mb_s=ours, record_library_mb_s=lib,
                       record_streaming_peak_mb=ours_peak / 1e6,
                       record_library_peak_mb=lib_peak / 1e6)
        print(f"lfr_size {mb:.1f} MB")
        print(f"record_throughput_streaming {ours:.0f} MB/s median, incl. SHA-256  (target >= 300: "
              f"{'met' if ours >= 300 else 'MISSED'})")
        print(f"record_throughput_mcap_add_attachment {lib:.0f} MB/s  "
              f"(ratio ours/library {ours / lib:.2f}x)")
        print(f"record_peak_extra_memory_streaming {ours_peak / 1e6:.1f} MB "
              f"= {ours_peak / len(lfr):.2f}x one LFR (target < 2x: "
              f"{'met' if ours_peak < 2 * len(lfr) else 'MISSED'})")
        print(f"record_peak_extra_memory_mcap_add_attachment {lib_peak / 1e6:.1f} MB "
              f"= {lib_peak / len(lfr):.2f}x one LFR")
    figures["load_average_after"] = os.getloadavg()[0]
    print(f"load average before/after: {figures['load_average_before']:.2f} / "
          f"{figures['load_average_after']:.2f} on {os.cpu_count()} cores")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
