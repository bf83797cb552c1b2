"""A fake serial sync box on a pseudo-terminal, speaking the protocol of drivers/sync_box.py.

:class:`FakeSyncBox` opens a pty pair (``os.openpty``) and answers on the master side in a
thread; the driver opens the slave path (``box.port``) with pyserial like a real
``/dev/ttyACM0``. The box clock is ``box_us = offset_us + (host_ns - host_origin_ns) *
(1 + drift_ppm * 1e-6) / 1000`` where ``host_ns`` comes from the given clock (the same clock
the driver uses, e.g. a :class:`drivers.clock.ManualClock`), plus optional uniform jitter on
ping replies (``ping_jitter_us``, modelling asymmetric USB-serial latency).

:meth:`flash` simulates a hot-shoe pulse at a host time: the ``F <box_us>`` line is written
after ``pulse_latency_s`` of real time. ``silent = True`` makes the box ignore everything.
``mangle`` (a function of each outgoing line; None drops it) makes a hostile or broken box:
negative or garbage counters, extra fields, overflowing numbers.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import threading
import time
import tty
from collections.abc import Callable
from types import TracebackType
from typing import Self

from drivers.clock import Clock, SystemClock

VERSION_LINE = "V rlff-syncbox 1 (fake)"


class FakeSyncBox:
    """Context manager; ``start()`` / ``stop()`` run the answering thread."""

    def __init__(self, clock: Clock | None = None, offset_us: float = 5_000_000.0,
                 drift_ppm: float = 0.0, pulse_latency_s: float = 0.0,
                 ping_jitter_us: float = 0.0, seed: int = 0) -> None:
        self.clock = clock or SystemClock()
        self.offset_us = offset_us
        self.drift_ppm = drift_ppm
        self.pulse_latency_s = pulse_latency_s
        self.ping_jitter_us = ping_jitter_us
        self.silent = False
        self.mangle: Callable[[str], str | None] | None = None
        self.triggers = 0
        self.received: list[str] = []
        self._rng = random.Random(seed)
        self._origin_ns = self.clock.monotonic_ns()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._write_lock = threading.Lock()
        self._timers: list[threading.Timer] = []

    # ---- clock ------------------------------------------------------------------------------
    def box_us(self, host_ns: int | None = None) -> int:
        """The box counter (us) at host monotonic time ``host_ns`` (default: now)."""
        t = self.clock.monotonic_ns() if host_ns is None else host_ns
        return round(self.offset_us + (t - self._origin_ns) * (1 + self.drift_ppm * 1e-6) / 1e3)

    # ---- life cycle -------------------------------------------------------------------------
    def start(self) -> Self:
        self._thread = threading.Thread(target=self._run, name="fake-sync-box", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for timer in self._timers:
            timer.cancel()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # ---- events -----------------------------------------------------------------------------
    def flash(self, host_ns: int | None = None) -> int:
        """A flash-sync pulse at host time ``host_ns`` (default now); returns that host time."""
        t = self.clock.monotonic_ns() if host_ns is None else host_ns
        line = f"F {self.box_us(t)}"
        if self.pulse_latency_s > 0:
            timer = threading.Timer(self.pulse_latency_s, self._send, args=(line,))
            self._timers.append(timer)
            timer.start()
        else:
            self._send(line)
        return t

    def _send(self, line: str) -> None:
        if self.silent or self._stop.is_set():
            return
        if self.mangle is not None:
            mangled = self.mangle(line)
            if mangled is None:
                return
            line = mangled
        with self._write_lock, contextlib.suppress(OSError):
            os.write(self._master, (line + "\n").encode("utf-8", "replace"))

    def _answer(self, line: str) -> None:
        self.received.append(line)
        parts = line.split()
        if self.silent or not parts:
            return
        if parts == ["V"]:
            self._send(VERSION_LINE)
        elif parts[0] == "P" and len(parts) == 2:
            jitter = self._rng.uniform(-self.ping_jitter_us, self.ping_jitter_us)
            self._send(f"P {parts[1]} {round(self.box_us() + jitter)}")
        elif parts == ["T"]:
            self.triggers += 1
            self._send(f"OK T {self.box_us()}")
        else:
            self._send(f"ERR unknown command {line!r}")

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.02)
                if not ready:
                    continue
                buf += os.read(self._master, 4096)
            except OSError:
                time.sleep(0.01)
                continue
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                self._answer(raw.decode("ascii", "replace").strip())
