"""Serial sync box driver against the fake box on a real pty (pyserial opens the device path)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from drivers.clock import ManualClock, SystemClock
from drivers.errors import SyncBoxError
from drivers.registry import SYNC_BOXES, BuildContext
from drivers.sync_box.box import SerialSyncBox, SerialSyncSettings, fit_clock

MS = 1_000_000


def settings(port: str, **overrides: Any) -> SerialSyncSettings:
    base: dict[str, Any] = dict(type="serial", port=port, boot_wait_s=0.1, reply_timeout_s=0.2)
    return SerialSyncSettings(**{**base, **overrides})


@pytest.fixture
def manual_clock() -> ManualClock:
    return ManualClock()


def test_exposure_time_error_below_1ms_on_the_real_clock(box_factory: Any) -> None:
    clock = SystemClock()
    box = box_factory(clock, offset_us=123_456_789.0, drift_ppm=300.0, ping_jitter_us=150.0,
                      pulse_latency_s=0.005)
    sync = SerialSyncBox(settings(box.port), clock)
    with sync:
        errors = []
        for _ in range(5):
            sync.arm_trigger()
            true_ns = box.flash()
            measured = sync.exposure_time_ns(timeout_s=1.0)
            assert measured is not None
            errors.append(abs(measured - true_ns))
    assert max(errors) < 1 * MS, errors


def test_clock_fit_recovers_offset_and_drift(manual_clock: ManualClock,
                                             box_factory: Any) -> None:
    box = box_factory(manual_clock, offset_us=7.5e9, drift_ppm=250.0, ping_jitter_us=50.0)
    sync = SerialSyncBox(settings(box.port, ping_interval_s=0.5, pings_after_pulse=0),
                         manual_clock)
    with sync:
        manual_clock.advance(120.0)
        fit = sync.resync()
        assert fit.drift_ppm == pytest.approx(250.0, abs=5.0)
        # extrapolate 20 s past the last ping: the drift must be corrected to stay < 1 ms
        future_ns = manual_clock.monotonic_ns() + 20 * 1_000_000_000
        box_us = box.box_us(future_ns)
        assert abs(sync.box_to_host_ns(box_us) - future_ns) < 1 * MS
        naive_ns = fit.host_ref_ns + round(1000.0 * (box_us - fit.box_ref_us))
        assert abs(naive_ns - future_ns) > 3 * MS  # so the test really needs the drift


def test_flash_pulse_maps_to_host_time_with_pulse_offset(manual_clock: ManualClock,
                                                         box_factory: Any) -> None:
    box = box_factory(manual_clock, offset_us=42.0, drift_ppm=-800.0, ping_jitter_us=100.0)
    sync = SerialSyncBox(settings(box.port, pulse_offset_us=1500.0, resync_interval_s=5.0),
                         manual_clock)
    with sync:
        for _ in range(3):
            manual_clock.advance(7.0)  # resync is due at each arm
            sync.arm_trigger()
            true_ns = box.flash(manual_clock.monotonic_ns() + 30 * MS)
            measured = sync.exposure_time_ns(timeout_s=1.0)
            assert measured is not None
            assert abs(measured - (true_ns - 1_500_000)) < 0.2 * MS


def test_trigger_is_acknowledged_with_box_time(manual_clock: ManualClock,
                                               box_factory: Any) -> None:
    box = box_factory(manual_clock, offset_us=1e6, drift_ppm=20.0)
    sync = SerialSyncBox(settings(box.port, fire_trigger=True), manual_clock)
    with sync:
        manual_clock.advance(2.0)
        acked = sync.trigger()
        assert abs(acked - manual_clock.monotonic_ns()) < 0.1 * MS
        sync.arm_trigger()  # fire_trigger: sends T as well
    assert box.triggers == 2
    assert sync.version.startswith("rlff-syncbox")


def test_no_pulse_returns_none_while_the_box_answers(manual_clock: ManualClock,
                                                     box_factory: Any) -> None:
    box = box_factory(manual_clock)
    with SerialSyncBox(settings(box.port), manual_clock) as sync:
        sync.arm_trigger()
        assert sync.exposure_time_ns(timeout_s=0.1) is None


def test_silent_box_fails_to_connect(box_factory: Any) -> None:
    box = box_factory(SystemClock())
    box.silent = True
    sync = SerialSyncBox(settings(box.port), SystemClock())
    with pytest.raises(SyncBoxError, match="did not answer"):
        sync.connect()
    assert not sync.connected
    assert "V" in box.received


def test_box_going_silent_raises_sync_box_error(manual_clock: ManualClock,
                                                box_factory: Any) -> None:
    box = box_factory(manual_clock)
    with SerialSyncBox(settings(box.port), manual_clock) as sync:
        sync.arm_trigger()
        box.silent = True
        with pytest.raises(SyncBoxError, match="stopped answering"):
            sync.exposure_time_ns(timeout_s=0.1)


def test_missing_port_raises_sync_box_error() -> None:
    with pytest.raises(SyncBoxError, match="cannot open"):
        SerialSyncBox(settings("/dev/does-not-exist-rlff"), SystemClock()).connect()


def test_fit_clock_drops_slow_round_trips() -> None:
    box = np.arange(0, 20_000_000, 1_000_000, dtype=np.int64)  # 20 pings over 20 s
    host = 5_000_000_000 + np.round(box * 1000.1).astype(np.int64)
    rtt = np.full(box.shape, 200_000, dtype=np.int64)
    host[7] += 40_000_000  # a reply delayed by 40 ms ...
    rtt[7] = 80_000_000  # ... shows up as a slow round trip
    fit = fit_clock(box, host, rtt)
    assert fit.pings_used == 19
    assert fit.drift_ppm == pytest.approx(-100.0, abs=0.02)  # host/box 1000.1 ns/us: box slow
    assert abs(fit.to_host_ns(25_000_000) - (5_000_000_000 + 25_000_000 * 1000.1)) < 1000


def test_registry_builds_the_serial_box(manual_clock: ManualClock, box_factory: Any) -> None:
    box = box_factory(manual_clock)
    sync = SYNC_BOXES.build(settings(box.port), BuildContext(clock=manual_clock))
    assert isinstance(sync, SerialSyncBox)
    with sync:
        assert sync.fit is not None and sync.fit.pings_used >= 3
