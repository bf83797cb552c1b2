"""Serial sync box: timestamps the camera's hot-shoe flash-sync pulse in host time.

Line protocol (ASCII, ``\\n``-terminated, 115200 8N1 by default; ``<box_us>`` is the box's
64-bit microsecond counter since power-up, decimal):

=====================  ==========================  ==========================================
host -> box            box -> host                 meaning
=====================  ==========================  ==========================================
``V``                  ``V <name> <version>``      identify (``V rlff-syncbox 1``)
``P <token>``          ``P <token> <box_us>``      ping; ``token`` is echoed (any non-space)
``T``                  ``OK T <box_us>``           pulse the trigger output now (optional)
(none)                 ``F <box_us>``              a flash-sync pulse started at ``box_us``
(anything else)        ``ERR <text>``              unknown command
=====================  ==========================  ==========================================

Clock mapping: each ping is bracketed by host monotonic times t0 (sent) and t1 (reply read);
the box stamped its reply at roughly (t0 + t1) / 2. A least-squares line
``host_ns = a + b * box_us`` over the ping midpoints (pings with a round trip above
``1.5 x`` the median are dropped) gives the offset and the drift (``b`` ns per box us).
Pings are repeated every ``resync_interval_s`` while the box is used, over a window of
``fit_window_s``, so drift keeps being tracked, and ``pings_after_pulse`` pings follow each
pulse so its time is interpolated between pings rather than extrapolated (an Arduino's
ceramic resonator can drift by 0.1-0.5 %, i.e. milliseconds per second). Serial reads wait
in real time; the host timestamps come from the injected :class:`drivers.clock.Clock`.

Replies are parsed strictly: a counter is 1-19 decimal digits (no sign, no exponent) below
2^63, and the clock fit must be physical (|drift| <= ``max_drift_ppm``, rms residual <=
``max_fit_residual_us``); anything else raises :class:`SyncBoxError` (a malformed ``F`` line
is logged and ignored, so its exposure falls back to the camera's time).
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field

from drivers.base import SyncBox
from drivers.clock import Clock
from drivers.errors import SyncBoxError
from drivers.registry import SYNC_BOXES, BuildContext
from drivers.settings import SyncSettings

_LOG = logging.getLogger(__name__)
PROTOCOL_NAME = "rlff-syncbox"
_COUNTER_RE = re.compile(r"[0-9]{1,19}")
MAX_BOX_US = 2**63 - 1
#: A pulse mapped further than this from the host's "now" is nonsense (bad fit or bad line).
PULSE_WINDOW_NS = 60 * 1_000_000_000


def parse_box_us(text: str, line: str) -> int:
    """The box counter in ``text`` (a field of ``line``); SyncBoxError unless it is a plain
    unsigned decimal below 2^63."""
    if not _COUNTER_RE.fullmatch(text) or int(text) > MAX_BOX_US:
        raise SyncBoxError(f"the sync box sent a malformed time {text[:30]!r} in "
                           f"{line[:60]!r}; expected an unsigned microsecond counter")
    return int(text)


class SerialSyncSettings(SyncSettings):
    """The serial sync box. Times in seconds unless the name says otherwise."""

    port: str = Field(..., min_length=1, max_length=256,
                      description="serial device, e.g. /dev/ttyACM0")
    baud: int = Field(115200, ge=300, le=4_000_000)
    reply_timeout_s: float = Field(0.5, gt=0, le=60, description="wait for one reply")
    ping_count: int = Field(16, ge=3, le=1000, description="pings per (re)synchronisation")
    ping_interval_s: float = Field(0.01, ge=0, le=10, description="pause between pings")
    resync_interval_s: float = Field(30.0, gt=0, le=86_400)
    fit_window_s: float = Field(300.0, gt=0, le=86_400,
                                description="pings older than this are dropped")
    pings_after_pulse: int = Field(4, ge=0, le=100, description="pings right after each pulse "
                                   "so its time is interpolated, not extrapolated (0 = off)")
    boot_wait_s: float = Field(2.0, ge=0, le=60,
                               description="Arduinos reset when the port opens")
    fire_trigger: bool = Field(False, description="send T in arm_trigger()")
    pulse_offset_us: float = Field(0.0, ge=-1e6, le=1e6, description="known lag of the sync "
                                   "pulse after the exposure start; subtracted")
    max_drift_ppm: float = Field(1000.0, gt=0, le=10_000, description="refuse a clock fit "
                                 "whose rate differs more from the host's (a broken box)")
    max_fit_residual_us: float = Field(2000.0, gt=0, le=1e6, description="refuse a clock "
                                       "fit whose rms residual exceeds this ping jitter budget")


@dataclass(frozen=True)
class ClockFit:
    """host_ns = host_ref_ns + slope_ns_per_us * (box_us - box_ref_us)."""

    box_ref_us: int
    host_ref_ns: int
    slope_ns_per_us: float
    residual_rms_ns: float
    pings_used: int

    def to_host_ns(self, box_us: float) -> int:
        return self.host_ref_ns + round(self.slope_ns_per_us * (box_us - self.box_ref_us))

    @property
    def drift_ppm(self) -> float:
        """Rate error of the box clock against the host clock (positive: box runs fast)."""
        return (1000.0 / self.slope_ns_per_us - 1.0) * 1e6


def fit_clock(box_us: np.ndarray, host_ns: np.ndarray, rtt_ns: np.ndarray,
              max_drift_ppm: float = 1000.0, max_residual_ns: float = 2e6) -> ClockFit:
    """Least-squares line through (box_us, host_ns), dropping pings with a slow round trip.
    With fewer than two points or no spread in box time the slope is fixed at 1000 ns/us.

    Raises SyncBoxError for a fit outside physical bounds: |drift| above ``max_drift_ppm``
    (or a box clock running backwards) or an rms residual above ``max_residual_ns``."""
    try:
        box, host, rtt = (np.asarray(a, dtype=np.int64) for a in (box_us, host_ns, rtt_ns))
    except (OverflowError, ValueError, TypeError) as exc:
        raise SyncBoxError(f"sync box clock fit: times out of range ({exc})") from None
    if box.size == 0 or np.any(box < 0):
        raise SyncBoxError("sync box clock fit: no pings, or negative box times")
    keep = rtt <= 1.5 * np.median(rtt) + 1
    box, host = box[keep], host[keep]
    b0, h0 = int(box[-1]), int(host[-1])
    x, y = (box - b0).astype(float), (host - h0).astype(float)
    if len(x) >= 2 and np.ptp(x) > 0:
        slope, intercept = np.polyfit(x, y, 1)
    else:
        slope, intercept = 1000.0, float(np.mean(y - 1000.0 * x))
    resid = y - (intercept + slope * x)
    fit = ClockFit(b0, h0 + round(intercept), float(slope),
                   float(np.sqrt(np.mean(resid**2))), int(len(x)))
    # a short fit (a few pings over 0.1 s) has a large slope uncertainty: only a drift beyond
    # the limit by more than 6 standard errors is a broken box, not jitter
    spread = float(np.sum((x - x.mean()) ** 2)) if len(x) > 2 else 0.0
    se_ppm = (float(np.sqrt(np.sum(resid**2) / (len(x) - 2) / spread)) / 1000.0 * 1e6
              if spread > 0 else 0.0)
    if not (np.isfinite(fit.slope_ns_per_us) and fit.slope_ns_per_us > 0
            and abs(fit.drift_ppm) - 6 * se_ppm <= max_drift_ppm):
        raise SyncBoxError(f"sync box clock fit is not physical: drift {fit.drift_ppm:.4g} ppm "
                           f"(+-{se_ppm:.0f} ppm; limit sync.max_drift_ppm = "
                           f"{max_drift_ppm:g}); the box clock is broken or its replies are "
                           "garbage (a board clocked by a ceramic resonator can need 6000)")
    if not fit.residual_rms_ns <= max_residual_ns:
        raise SyncBoxError(f"sync box clock fit residual {fit.residual_rms_ns / 1e3:.0f} us rms "
                           f"exceeds the jitter budget {max_residual_ns / 1e3:.0f} us; the "
                           "serial link is too noisy or the box times are garbage")
    return fit


@SYNC_BOXES.register("serial", SerialSyncSettings)
class SerialSyncBox(SyncBox):
    """pyserial driver of the box. Not thread-safe: one caller at a time."""

    settings: SerialSyncSettings

    def __init__(self, settings: SerialSyncSettings, context: BuildContext | Clock) -> None:
        clock = context.clock if isinstance(context, BuildContext) else context
        super().__init__(settings, clock)
        self._port: Any = None
        self._rx = bytearray()
        self._pings: list[tuple[int, int, int]] = []  # (box_us, host_mid_ns, rtt_ns)
        self._flashes: list[int] = []
        self._token = 0
        self.fit: ClockFit | None = None
        self.version = ""
        self._last_sync_ns = 0

    # ---- port I/O ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port, check the version, synchronise clocks. Raises SyncBoxError."""
        try:
            import serial
        except ImportError as exc:  # pragma: no cover - pyserial is a dependency
            raise SyncBoxError("pyserial is not installed (pip install pyserial)") from exc
        s = self.settings
        try:
            self._port = serial.Serial(s.port, s.baud, timeout=0.02, write_timeout=1.0)
        except (serial.SerialException, OSError) as exc:
            raise SyncBoxError(f"cannot open the sync box port {s.port}: {exc}; check the "
                               f"cable, the port name and membership of the dialout group") \
                from exc
        try:
            self._handshake()
            self.resync()
        except SyncBoxError:
            self.disconnect()
            raise
        self._connected = True

    def _handshake(self) -> None:
        deadline = time.monotonic() + self.settings.boot_wait_s + self.settings.reply_timeout_s
        while True:
            self._write("V")
            line = self._wait(lambda ln: ln.startswith("V "), self.settings.reply_timeout_s,
                              raise_on_timeout=False)
            if line is not None:
                self.version = line[2:].strip()
                if not self.version.startswith(PROTOCOL_NAME):
                    raise SyncBoxError(f"{self.settings.port} answered {line!r}, not an "
                                       f"{PROTOCOL_NAME}; wrong port or firmware?")
                return
            if time.monotonic() > deadline:
                raise SyncBoxError(f"the sync box on {self.settings.port} did not answer "
                                   f"'V' within {self.settings.boot_wait_s + 0.5:.1f} s: is the "
                                   f"firmware flashed and the baud rate {self.settings.baud}?")

    def disconnect(self) -> None:
        self._connected = False
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # closing must never raise
                _LOG.debug("closing the sync box port failed", exc_info=True)

    def _write(self, line: str) -> None:
        if self._port is None:
            raise SyncBoxError("the sync box port is not open; call connect()")
        try:
            self._port.write((line + "\n").encode("ascii"))
            self._port.flush()
        except Exception as exc:
            raise SyncBoxError(f"writing to the sync box failed: {exc}") from exc

    def _read_lines(self) -> list[str]:
        try:
            chunk = self._port.read(max(1, self._port.in_waiting))
        except Exception as exc:
            raise SyncBoxError(f"reading from the sync box failed: {exc}") from exc
        self._rx += chunk
        lines = []
        while b"\n" in self._rx:
            raw, _, rest = self._rx.partition(b"\n")
            self._rx = bytearray(rest)
            lines.append(raw.decode("ascii", "replace").strip())
        return [ln for ln in lines if ln]

    def _dispatch(self, line: str) -> None:
        """Record unsolicited lines (flash pulses); malformed ones are logged and dropped."""
        parts = line.split()
        if parts[:1] == ["F"]:
            try:
                if len(parts) != 2:
                    raise SyncBoxError(f"malformed pulse line {line[:60]!r}")
                self._flashes.append(parse_box_us(parts[1], line))
            except SyncBoxError as exc:
                _LOG.warning("sync box pulse ignored: %s", exc)
        elif parts[:1] == ["ERR"]:
            _LOG.warning("sync box error: %s", line[:200])

    def _wait(self, match: Any, timeout_s: float, raise_on_timeout: bool = True) -> str | None:
        """Read and dispatch lines until ``match(line)``; None (or SyncBoxError) on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            for line in self._read_lines():
                self._dispatch(line)
                if match(line):
                    return line
            if time.monotonic() > deadline:
                if raise_on_timeout:
                    raise SyncBoxError(f"the sync box on {self.settings.port} stopped answering "
                                       f"(no reply within {timeout_s:.2f} s); check its USB cable")
                return None

    # ---- clock mapping ----------------------------------------------------------------------
    def ping(self) -> tuple[int, int, int]:
        """One ping: (box_us, host midpoint ns, round trip ns). Raises SyncBoxError."""
        self._token += 1
        token = f"h{self._token}"
        t0 = self.clock.monotonic_ns()
        self._write(f"P {token}")
        line = self._wait(lambda ln: ln.split()[:2] == ["P", token],
                          self.settings.reply_timeout_s)
        t1 = self.clock.monotonic_ns()
        assert line is not None
        parts = line.split()
        if len(parts) != 3:
            raise SyncBoxError(f"the sync box sent a malformed ping reply {line[:60]!r}; "
                               "expected 'P <token> <box_us>'")
        box_us = parse_box_us(parts[2], line)
        if self._pings and box_us < self._pings[-1][0] - self.settings.max_fit_residual_us:
            raise SyncBoxError(f"the sync box clock went backwards ({box_us} us after "
                               f"{self._pings[-1][0]} us): did the box reset?")
        return box_us, (t0 + t1) // 2, t1 - t0

    def resync(self, count: int | None = None) -> ClockFit:
        """Ping ``count`` (default ``ping_count``) times and refit over the window.
        Raises SyncBoxError."""
        count = self.settings.ping_count if count is None else count
        for i in range(count):
            self._pings.append(self.ping())
            if i + 1 < count:
                self.clock.sleep(self.settings.ping_interval_s)
        now = self.clock.monotonic_ns()
        window_ns = round(self.settings.fit_window_s * 1e9)
        self._pings = [p for p in self._pings if now - p[1] <= window_ns]
        box, host, rtt = (np.array(c) for c in zip(*self._pings, strict=True))
        self.fit = fit_clock(box, host, rtt, self.settings.max_drift_ppm,
                             self.settings.max_fit_residual_us * 1e3)
        self._last_sync_ns = now
        _LOG.debug("sync box clock fit: drift %.2f ppm, rms %.0f ns over %d pings",
                   self.fit.drift_ppm, self.fit.residual_rms_ns, self.fit.pings_used)
        return self.fit

    def _maybe_resync(self) -> None:
        due = round(self.settings.resync_interval_s * 1e9)
        if self.fit is None or self.clock.monotonic_ns() - self._last_sync_ns >= due:
            self.resync()

    def box_to_host_ns(self, box_us: float) -> int:
        """Host monotonic ns of a box time (us). Raises SyncBoxError before the first sync."""
        if self.fit is None:
            raise SyncBoxError("the sync box clock is not synchronised yet; call connect()")
        return self.fit.to_host_ns(box_us)

    # ---- SyncBox ----------------------------------------------------------------------------
    def trigger(self) -> int:
        """Pulse the trigger output; host ns at which the box did it. Raises SyncBoxError."""
        self._require_connected()
        self._write("T")
        line = self._wait(lambda ln: ln.split()[:2] == ["OK", "T"],
                          self.settings.reply_timeout_s)
        assert line is not None
        parts = line.split()
        if len(parts) != 3:
            raise SyncBoxError(f"the sync box sent a malformed trigger reply {line[:60]!r}; "
                               "expected 'OK T <box_us>'")
        return self.box_to_host_ns(parse_box_us(parts[2], line))

    def arm_trigger(self) -> None:
        """Forget earlier pulses (resyncing first if due); fire the trigger if configured."""
        self._require_connected()
        self._maybe_resync()
        self._read_lines()
        self._flashes.clear()
        if self.settings.fire_trigger:
            self.trigger()

    def exposure_time_ns(self, timeout_s: float = 2.0) -> int | None:
        """Host monotonic ns of the latest flash pulse since :meth:`arm_trigger`; waits up to
        ``timeout_s`` for one, then pings: None if the box answers, SyncBoxError if not."""
        self._require_connected()
        if not self._flashes:
            self._wait(lambda ln: ln.startswith("F "), timeout_s, raise_on_timeout=False)
        if not self._flashes:
            self.ping()  # raises SyncBoxError if the box went silent
            return None
        box_us = self._flashes[-1] - self.settings.pulse_offset_us
        self._flashes.clear()
        if self.settings.pings_after_pulse:
            self.resync(self.settings.pings_after_pulse)
        host_ns = self.box_to_host_ns(box_us)
        now = self.clock.monotonic_ns()
        if not abs(host_ns - now) <= PULSE_WINDOW_NS:
            raise SyncBoxError(f"the sync pulse at box time {box_us:.0f} us maps to "
                               f"{(host_ns - now) / 1e9:+.3g} s from now; the box clock or "
                               "its pulse line is wrong")
        return host_ns
