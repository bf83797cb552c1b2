"""Benchmarks for the Illum ADB stack and the sync box (run: python benchmarks/bench_illum_sync.py).

Prints: download throughput through the full host stack (adb-shell + pyusb transport + fake
backend + ADB emulator) for ADB payload sizes of 4 KiB (old adbd, as on the Illum) and 256 KiB,
and the sync box exposure-time error on the real clock over a pty.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adb_shell.auth.keygen import keygen  # noqa: E402

from drivers.clock import SystemClock  # noqa: E402
from drivers.illum.camera import IllumCamera, IllumSettings  # noqa: E402
from drivers.sync_box.box import SerialSyncBox, SerialSyncSettings  # noqa: E402
from rlff.lytro.container_write import write_lfr  # noqa: E402
from sim.emulators.adb_emulator import make_illum_usb  # noqa: E402
from sim.emulators.fake_sync_box import FakeSyncBox  # noqa: E402


def bench_download(size_mb: float, maxdata: int, key: Path) -> float:
    lfr = write_lfr(bytes(range(256)) * int(size_mb * 4096), {"bench": True})
    pub = key.with_name("adbkey.pub").read_bytes()
    backend, _, _ = make_illum_usb(lambda: lfr, authorized_keys=[pub], maxdata=maxdata)
    settings = IllumSettings(type="illum", adb_key_path=str(key), usb_timeout_s=0.05)
    with IllumCamera(settings, SystemClock(), usb_backend=backend) as cam:
        t0 = time.perf_counter()
        shot = cam.capture()
        dt = time.perf_counter() - t0
    assert shot.data == lfr
    return len(lfr) / dt / 1e6


def bench_sync(n: int = 30) -> list[float]:
    clock = SystemClock()
    with FakeSyncBox(clock, offset_us=1e8, drift_ppm=300.0, ping_jitter_us=150.0) as box:
        sync = SerialSyncBox(SerialSyncSettings(type="serial", port=box.port, boot_wait_s=0.1),
                             clock)
        with sync:
            errs = []
            for _ in range(n):
                sync.arm_trigger()
                true_ns = box.flash()
                got = sync.exposure_time_ns(1.0)
                assert got is not None
                errs.append(abs(got - true_ns) / 1e3)
    return errs


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "adbkey"
        keygen(str(key))
        for maxdata in (4096, 256 * 1024):
            rate = bench_download(8.0, maxdata, key)
            print(f"capture+download 8 MB LFR, ADB payload {maxdata // 1024:>3} KiB: "
                  f"{rate:6.1f} MB/s (host-stack ceiling, no USB link)")
    errs = bench_sync()
    print(f"sync box exposure-time error over {len(errs)} pulses (300 ppm drift, 150 us ping "
          f"jitter): median {statistics.median(errs):.0f} us, max {max(errs):.0f} us "
          f"(budget 1000 us, ratio max/budget {max(errs) / 1000:.2f})")


if __name__ == "__main__":
    main()
