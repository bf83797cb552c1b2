"""Run :class:`sim.emulators.ur_emulator.UREmulator` in a child process and drive it from here.

Needed whenever the real ur_rtde client runs in this process: its constructors hold the GIL
while they wait for the controller, which would starve an in-process emulator's threads.
The child is ``python -m sim.emulators.ur_emulator`` with a test control port; it exits by
itself when this process dies.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time

from rlff.geometry import Pose
from sim.emulators.lifecycle import StartStop
from sim.emulators.ur_emulator import check_loopback


class UREmulatorProcess(StartStop):
    """:class:`UREmulator` in a child process (needed when ur_rtde runs in this process),
    driven through the test control port. Same public API."""

    def __init__(self, host: str = "127.0.0.1", *, unlock_delay_s: float = 5.0,
                 max_frequency_hz: float = 500.0, remote_control: bool = True,
                 control_port: int = 30100, start_timeout_s: float = 10.0) -> None:
        check_loopback(host)
        self.host, self.control_port = host, control_port
        self._args = ["--host", host, "--control-port", str(control_port),
                      "--unlock-delay", str(unlock_delay_s),
                      "--max-frequency", str(max_frequency_hz), "--parent-pid", str(os.getpid())]
        if not remote_control:
            self._args.append("--local-mode")
        self._timeout = start_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start the child and wait until it answers. Raises RuntimeError if it does not."""
        self._proc = subprocess.Popen([sys.executable, "-m", "sim.emulators.ur_emulator",
                                       *self._args],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + self._timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode() if self._proc.stderr else ""
                raise RuntimeError(f"UR emulator on {self.host} exited: {err.strip()}")
            with contextlib.suppress(OSError):
                if self._ask("ping") == "ok":
                    return
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"UR emulator on {self.host} did not start within {self._timeout} s")

    def stop(self) -> None:
        """Terminate the child (kill it if it does not exit within 3 s). Safe to call twice."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._proc = None

    def _ask(self, line: str) -> str:
        with socket.create_connection((self.host, self.control_port), timeout=2.0) as s:
            s.sendall(line.encode() + b"\n")
            data = b""
            while not data.endswith(b"\n"):
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
        return data.decode().strip()

    def inject_protective_stop(self, after_move_s: float | None = None) -> None:
        self._ask("protective_stop" + ("" if after_move_s is None else f" {after_move_s}"))

    def drop_connection(self, refuse_s: float = 0.0) -> None:
        self._ask(f"drop {refuse_s}")

    @property
    def tcp_pose(self) -> Pose:
        return Pose.from_ur([float(v) for v in self._ask("pose").split()])

    @property
    def commands(self) -> list[int]:
        return [int(v) for v in self._ask("commands").split()]

