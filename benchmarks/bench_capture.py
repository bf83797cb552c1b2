"""Capture-session benchmarks (issues: capture sessions; Foxglove live view + indexed files).

1. Orchestration overhead per capture: a session with the fake arm and a replaying fake camera
   on a manual clock, so simulated motion, exposure and transfer take no wall time and what is
   left is ours (move/poll loop, pose stream, SHA-256, SHA-1 verification, MCAP write, fsync).
   Target: median < 50 ms. Run with the live view off, on with no client, with one reading
   client and with one client that never reads: extra ms per capture (target <= 5 ms) and
   poses in the file (must be equal).
2. Recording a full-size Illum LFR (~52 MB) through the recorder (mcap's public
   ``add_attachment`` + chunk close + fsync, SHA-256 in parallel): MB/s beside a plain
   ``write`` + ``fsync`` of the same bytes, and peak extra memory (tracemalloc).
   Target: >= 300 MB/s.
3. A 100-capture session file: open the summary and read one capture's pose through the
   indexes (``rlff.session.read_capture``) against a full scan of the file (the only way to
   find it in the old unindexed layout); target <= 50 ms. And message-data compression
   (zstd chunks): target >= 3x.

Run: ``python benchmarks/bench_capture.py [--captures 40] [--lfr-repeats 8]``. Prints one
``name value unit`` line per figure for later comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import NonSeekingReader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from acquisition.config import parse_config  # noqa: E402
from acquisition.recorder import SessionRecorder  # noqa: E402
from acquisition.session import SessionRuntime, run_session  # noqa: E402
from drivers.base import ArmState, CapturedFile  # noqa: E402
from drivers.clock import ManualClock  # noqa: E402
from rlff import session as S  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.container_write import write_lfr  # noqa: E402
from tests.foxglove_client import free_port  # noqa: E402

ILLUM_W, ILLUM_H = 7728, 5368


class TimingProgress:
    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.wall: list[float] = []

    def start(self, total: int, done: int) -> None:
        self.stamps.append(time.perf_counter())
        self.wall.append(time.time())

    def update(self, done: int, status: str) -> None:
        self.stamps.append(time.perf_counter())
        self.wall.append(time.time())

    def note(self, message: str) -> None:
        return None


def bench_overhead(n_captures: int, tmp: Path, live: str = "off"
                   ) -> tuple[list[float], int]:
    """Per-capture wall times and the number of poses in the file. ``live``: off, idle (server,
    no client), reading (one subscribed client), stalled (one client that never reads). With a
    client (its own process, started with the session), only captures after it has subscribed
    are timed."""
    lfr_dir = tmp / f"lfr_{live}"
    lfr_dir.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(4):  # small real LFR files: overhead, not payload size, is measured here
        raw = rng.integers(0, 256, 1_000_000, dtype=np.uint8).tobytes()
        (lfr_dir / f"IMG_{k:04d}.LFR").write_bytes(write_lfr(raw, {"image": {}}))
    port = free_port()
    config = parse_config({
        "session": {"name": "bench", "output_dir": str(tmp / "out")},
        "arm": {"type": "sim", "speed_m_s": 0.2, "settle_time_s": 0.2, "poll_period_s": 0.02,
                "workspace": {"min_m": [-1, -1, 0], "max_m": [1, 1, 1.5]}},
        "camera": {"type": "sim", "source": "replay", "replay_path": str(lfr_dir),
                   "exposure_latency_s": 0.5},
        "trajectory": {"type": "linear", "start_m": [0.4, -0.2, 0.6], "length_m": 0.4,
                       "n_poses": n_captures},
        "live": {"enabled": live != "off", "port": port},
    })
    # Replay from a folder serves files in order: repeat them for a long session.
    files = sorted(lfr_dir.iterdir())
    for k in range(len(files), n_captures):
        (lfr_dir / f"IMG_{k:04d}.LFR").write_bytes(files[k % len(files)].read_bytes())
    progress = TimingProgress()
    client = None
    if live in ("reading", "stalled"):  # a client in its own process, as Foxglove would be
        client = subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "foxglove_client.py"),
             f"ws://127.0.0.1:{port}", *(["--stalled"] if live == "stalled" else [])],
            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
            text=True)
    outcome = run_session(config, runtime=SessionRuntime(
        out_dir=tmp / "out", clock=ManualClock(), progress=progress, live=live != "off"))
    stamps = progress.stamps
    if client is not None:
        client.kill()
        out = client.communicate()[0].split()
        since = float(out[1]) if len(out) > 1 else float("inf")  # captures once subscribed
        stamps = [t for t, w in zip(progress.stamps, progress.wall, strict=True) if w >= since]
    n_pose = S.read_session(outcome.path).topics[S.TOPIC_POSE].messages
    return np.diff(stamps).tolist(), n_pose


def _full_size_lfr() -> bytes:
    raw = np.random.default_rng(1).integers(0, 256, ILLUM_W * ILLUM_H * 10 // 8,
                                            dtype=np.uint8).tobytes()
    return write_lfr(raw, {"image": {"width": ILLUM_W, "height": ILLUM_H}})


def bench_recording(lfr: bytes, repeats: int, tmp: Path) -> dict[str, float]:
    """Median MB/s of the recorder, of the ``mcap`` library's ``add_attachment`` (+ flush +
    fsync) and of a plain write + fsync of the same bytes, interleaved capture by capture (so
    disk and cache state affect all alike), and the recorder's peak extra memory
    (tracemalloc: Python allocations only; the SDK's writer buffers in Rust)."""
    clock, pose = ManualClock(), Pose.identity()
    rec = SessionRecorder(tmp / "rec.mcap", clock)
    plain = (tmp / "plain.bin").open("xb")
    lib_file = (tmp / "lib.mcap").open("xb")
    lib = Writer(lib_file, enable_data_crcs=True)
    lib.start()
    times: dict[str, list[float]] = {"ours": [], "plain": [], "lib": []}

    def ours(k: int) -> None:
        state = ArmState(pose, 0.0, clock.monotonic_ns(), clock.wall_ns(), False)
        cap = CapturedFile("IMG_0001.LFR", lfr, 0, clock.wall_ns())
        rec.record_capture(k, 1, cap, state, pose, pose, {}, 0, "camera")

    for k in range(repeats):
        t0 = time.perf_counter()
        ours(k)
        times["ours"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        plain.write(lfr)
        plain.flush()
        os.fsync(plain.fileno())
        times["plain"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        lib.add_attachment(k, k, f"a{k}", S.LFR_MEDIA_TYPE, lfr)
        lib.flush()
        os.fsync(lib_file.fileno())
        times["lib"].append(time.perf_counter() - t0)
    tracemalloc.start()
    ours(repeats)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rec.close()
    plain.close()
    lib.finish()
    lib_file.close()
    mb = len(lfr) / 1e6
    return {"ours_mb_s": mb / statistics.median(times["ours"]),
            "plain_mb_s": mb / statistics.median(times["plain"]),
            "lib_mb_s": mb / statistics.median(times["lib"]), "ours_peak": peak}


def write_long_session(path: Path, n: int, lfr_bytes: int, samples: int) -> None:
    """A session file shaped like a lab one: per capture ``samples`` arm samples (3 messages
    each), a JPEG-sized preview and an LFR of ``lfr_bytes``."""
    clock = ManualClock()
    rng = np.random.default_rng(0)
    lfr = write_lfr(rng.integers(0, 256, lfr_bytes, dtype=np.uint8).tobytes(), {"image": {}})
    preview = ("jpeg", rng.integers(0, 256, 40_000, dtype=np.uint8).tobytes())
    with SessionRecorder(path, clock) as rec:
        rec.add_metadata(S.SESSION_METADATA, {"session_name": "bench", "n_poses": str(n)})
        for k in range(n):
            for j in range(samples):
                clock.advance(0.008)
                p = Pose.from_rotvec(0.4 + 0.004 * k + 1e-5 * j, -0.1, 0.6, np.pi, 0, 0)
                state = ArmState(p, 0.008 * j, clock.monotonic_ns(), clock.wall_ns(), True)
                rec.record_arm_state(state, Pose.identity())
            cap = CapturedFile(f"IMG_{k:04d}.LFR", lfr, clock.monotonic_ns(), clock.wall_ns())
            rec.record_capture(k, 1, cap, state, p, Pose.identity(), {}, 0, "camera", preview)
            rec.record_quality({"pose_index": k, "attempt": 1, "passed": True})


def bench_seek(tmp: Path, n: int, lfr_bytes: int, samples: int) -> dict[str, float]:
    path = tmp / "long.mcap"
    write_long_session(path, n, lfr_bytes, samples)
    os.sync()
    target = n // 2
    indexed, scan = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        cap = S.read_capture(path, target)
        indexed.append(time.perf_counter() - t0)
        assert cap is not None and cap.measured_pose is not None
        t0 = time.perf_counter()
        with path.open("rb") as f:  # what the old, unindexed layout allowed: read it all
            for _s, ch, m in NonSeekingReader(f).iter_messages():
                if ch.topic == S.TOPIC_CAPTURE and json.loads(m.data)["pose_index"] == target:
                    break
        scan.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    contents = S.read_session(path)
    read_all = time.perf_counter() - t0
    preview = contents.topics[S.TOPIC_PREVIEW].bytes
    raw = contents.chunk_bytes_uncompressed
    with path.open("rb") as f:
        chunk_idx = S.open_reader(f).get_summary().chunk_indexes
    return {"file_mb": path.stat().st_size / 1e6, "indexed_ms": 1e3 * statistics.median(indexed),
            "scan_ms": 1e3 * statistics.median(scan), "read_session_ms": 1e3 * read_all,
            "message_mb": raw / 1e6, "compressed_mb": contents.chunk_bytes_compressed / 1e6,
            "ratio": raw / contents.chunk_bytes_compressed,
            "preview_share": preview / max(1, sum(t.bytes for t in contents.topics.values())),
            "chunks": len(chunk_idx)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=200)
    ap.add_argument("--lfr-repeats", type=int, default=10)
    ap.add_argument("--seek-captures", type=int, default=100)
    ap.add_argument("--seek-lfr-mb", type=int, default=5, help="LFR size in the 100-capture "
                    "file (52 for a full lab session; needs ~5 GB of disk)")
    ap.add_argument("--json", type=Path, help="also write the figures here, to compare runs")
    args = ap.parse_args()
    figures: dict[str, float] = {"load_average_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as d:
        tmp = Path(d)
        base = None
        for live in ("off", "idle", "reading", "stalled"):
            per_capture, n_pose = bench_overhead(args.captures, tmp / live, live)
            med = statistics.median(per_capture) * 1e3
            p90 = float(np.percentile(per_capture, 90)) * 1e3
            base = med if base is None else base
            figures.update({f"overhead_live_{live}_median_ms": med,
                            f"overhead_live_{live}_p90_ms": p90,
                            f"poses_in_file_live_{live}": n_pose})
            verdict = "met" if med - base <= 5 else "MISSED"
            extra = "" if live == "off" else \
                f"; extra {med - base:+.1f} ms (target <= 5: {verdict})"
            print(f"orchestration_overhead_live_{live}_median {med:.1f} ms  (p90 {p90:.1f} ms, "
                  f"{len(per_capture)} captures, {n_pose} poses in the file{extra})")
        lfr = _full_size_lfr()
        mb = len(lfr) / 1e6
        rec = bench_recording(lfr, args.lfr_repeats, tmp)
        figures.update(lfr_size_mb=mb, record_mb_s=rec["ours_mb_s"],
                       plain_write_fsync_mb_s=rec["plain_mb_s"],
                       mcap_library_mb_s=rec["lib_mb_s"],
                       record_peak_mb=rec["ours_peak"] / 1e6)
        print(f"lfr_size {mb:.1f} MB")
        print(f"record_throughput {rec['ours_mb_s']:.0f} MB/s median, incl. SHA-256, CRCs, "
              f"fsync (target >= 300: {'met' if rec['ours_mb_s'] >= 300 else 'MISSED'})")
        print(f"plain_write_fsync {rec['plain_mb_s']:.0f} MB/s  (ratio recorder/plain "
              f"{rec['ours_mb_s'] / rec['plain_mb_s']:.2f}x)")
        print(f"mcap_library_add_attachment {rec['lib_mb_s']:.0f} MB/s  (ratio recorder/library "
              f"{rec['ours_mb_s'] / rec['lib_mb_s']:.2f}x)")
        print(f"record_peak_extra_memory {rec['ours_peak'] / 1e6:.1f} MB = "
              f"{rec['ours_peak'] / len(lfr):.2f}x one LFR")
        seek = bench_seek(tmp, args.seek_captures, args.seek_lfr_mb * 1_000_000, 250)
        figures.update({f"seek_{k}": v for k, v in seek.items()})
        print(f"session_{args.seek_captures}_captures {seek['file_mb']:.0f} MB "
              f"({seek['chunks']} chunks)")
        print(f"one_capture_pose_indexed {seek['indexed_ms']:.1f} ms (target <= 50: "
              f"{'met' if seek['indexed_ms'] <= 50 else 'MISSED'}); full scan "
              f"{seek['scan_ms']:.0f} ms; ratio {seek['scan_ms'] / seek['indexed_ms']:.0f}x; "
              f"read_session (all messages via index) {seek['read_session_ms']:.0f} ms")
        print(f"message_compression {seek['ratio']:.2f}x ({seek['message_mb']:.1f} MB -> "
              f"{seek['compressed_mb']:.1f} MB; previews are "
              f"{100 * seek['preview_share']:.0f}% of message bytes; target >= 3x: "
              f"{'met' if seek['ratio'] >= 3 else 'MISSED'})")
    figures["load_average_after"] = os.getloadavg()[0]
    print(f"load average before/after: {figures['load_average_before']:.2f} / "
          f"{figures['load_average_after']:.2f} on {os.cpu_count()} cores")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
