"""The UR driver against the UR controller emulator (a child process on its own 127.0.0.N)."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

pytest.importorskip("rtde_control")

from drivers.base import Arm  # noqa: E402
from drivers.clock import SystemClock  # noqa: E402
from drivers.registry import ARMS, BuildContext  # noqa: E402
from sim.emulators.ur_emulator_process import UREmulatorProcess  # noqa: E402

_HOSTS = itertools.count(0)


def next_loopback_host() -> str:
    """A loopback address unlikely to be used by another test process (127.0.0.30-229)."""
    return f"127.0.0.{(os.getpid() * 13 + next(_HOSTS) + 100) % 200 + 30}"


@contextmanager
def ur_arm_on_emulator(tmp_path: Any) -> Iterator[Arm]:
    from acquisition.config import parse_config
    from tests.conftest import sim_config

    with UREmulatorProcess(next_loopback_host(), unlock_delay_s=0.3,
                           max_frequency_hz=125.0) as emu:
        cfg = sim_config(tmp_path)
        cfg["arm"] = {**cfg["arm"], "type": "ur", "host": emu.host, "rtde_frequency_hz": 100.0,
                      "reconnect_delay_s": 0.2}
        cfg["arm"].pop("poll_period_s")
        settings = parse_config(cfg).arm
        yield ARMS.build(settings, BuildContext(clock=SystemClock()))


@contextmanager
def cli_ur_emulator() -> Iterator[str]:
    """`rlff-capture emulate ur` on a fresh loopback address (as a lab user starts it); yields
    the host, and stops the emulator on exit."""
    import subprocess
    import sys

    from tests.conftest import REPO_ROOT

    host = next_loopback_host()
    emu = subprocess.Popen([sys.executable, "-m", "acquisition.cli", "emulate", "ur", "--host",
                            host, "--max-frequency", "125"], cwd=REPO_ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert emu.stdout is not None
        line = emu.stdout.readline()
        assert f"listening on {host}" in line, line + (emu.stderr.read() if emu.stderr else "")
        yield host
    finally:
        emu.terminate()
        emu.wait(timeout=20)
