"""UR driver + emulator figures: connect time, command acknowledgement latency, pose-stream
rate and the emulator's CPU use, at a few RTDE rates. Run: ``python benchmarks/bench_ur.py``.
"""

from __future__ import annotations

import time

import numpy as np

from drivers.clock import SystemClock
from drivers.ur.arm import URArm
from drivers.ur.settings import URArmSettings
from sim.emulators.ur_emulator_process import UREmulatorProcess


def _child_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0  # utime + stime, clock ticks


def run(rate_hz: float, host: str) -> None:
    settings = URArmSettings(host=host, rtde_frequency_hz=rate_hz,
                             workspace={"min_m": (-1, -1, 0), "max_m": (1, 1, 1)})
    with UREmulatorProcess(host, max_frequency_hz=rate_hz) as emu:
        t0 = time.perf_counter()
        arm = URArm(settings, SystemClock())
        arm.connect()
        connect_s = time.perf_counter() - t0
        start = arm.state().pose
        acks = []
        for i in range(10):
            target = start.translation_m + np.array([0.0, 0.0, 0.001 * (i % 2)])
            t = time.perf_counter()
            arm.start_move(type(start)(target, start.rotation))
            acks.append(time.perf_counter() - t)
            arm.stop()
        stamps = set()
        pid = emu._proc.pid if emu._proc else 0  # noqa: SLF001 - benchmark introspection
        cpu0, w0 = _child_cpu_s(pid), time.perf_counter()
        while time.perf_counter() - w0 < 2.0:
            stamps.add(arm.state().controller_time_s)
            time.sleep(0.0005)
        cpu = (_child_cpu_s(pid) - cpu0) / (time.perf_counter() - w0)
        arm.disconnect()
    print(f"{rate_hz:6.0f} Hz  connect {connect_s * 1000:6.1f} ms  moveL ack median "
          f"{np.median(acks) * 1000:5.1f} ms (= {np.median(acks) * rate_hz:4.1f} periods)  "
          f"distinct samples {len(stamps) / 2.0:6.1f}/s  emulator CPU {cpu * 100:5.1f} %")


if __name__ == "__main__":
    for n, rate in enumerate((125.0, 500.0)):
        run(rate, f"127.0.0.{252 + n}")
