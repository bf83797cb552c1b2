"""A protocol-level Universal Robots controller that the real ur_rtde client connects to.

Listens on one loopback address (127.0.0.0/8) with the controller's standard ports, which
ur_rtde does not let a client change: RTDE 30004 (:mod:`sim.emulators.ur_rtde_protocol`), the script
port 30003 (receives ur_rtde's ``rtde_control`` script and "runs" it, see
:mod:`sim.emulators.ur_controller`) and the dashboard server 29999. Use a distinct 127.0.0.N per
emulator. An optional line-based *test control* port (``control_port``) lets another process
inject faults: ``protective_stop [after_move_s]``, ``drop [refuse_s]``, ``pose``, ``commands``.

ur_rtde's Python constructors keep the GIL while they wait for the controller, so a client in
the same process as the emulator's threads deadlocks: tests run the emulator in a child
process through :class:`sim.emulators.ur_emulator_process.UREmulatorProcess` (same API as
:class:`UREmulator`).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import os
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator

from rlff.geometry import Pose
from sim.emulators import ur_rtde_protocol as rp
from sim.emulators.lifecycle import StartStop
from sim.emulators.ur_controller import URController
from sim.emulators.ur_dashboard import dashboard_reply

RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT = 30004, 30003, 29999
CONTROLLER_VERSION = (5, 11, 1, 108318)


def check_loopback(host: str) -> None:
    """Raise ValueError unless ``host`` is an IPv4 loopback address (127.0.0.0/8)."""
    try:
        ok = ipaddress.ip_address(host) in ipaddress.ip_network("127.0.0.0/8")
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"emulator host {host!r} must be a loopback address 127.0.0.N")


class UREmulator(StartStop):
    """Emulated UR e-Series controller (PolyScope 5.11) on ``host``; threads in this process.

    ``unlock_delay_s``: a protective stop can be unlocked only this long after it happened
    (5 s on a real controller). ``max_frequency_hz`` caps the RTDE output rate a client asks
    for. ``remote_control=False`` emulates local mode (dashboard says so; scripts ignored).
    """

    def __init__(self, host: str = "127.0.0.1", *, unlock_delay_s: float = 5.0,
                 max_frequency_hz: float = 500.0, remote_control: bool = True,
                 control_port: int | None = None) -> None:
        check_loopback(host)
        self.host = host
        self.max_frequency_hz = max_frequency_hz
        self.control_port = control_port
        self.controller = URController(unlock_delay_s, remote_control)
        self._stop = threading.Event()
        self._listeners: list[socket.socket] = []
        self._conns: set[socket.socket] = set()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._refuse_until = 0.0
        self._input_owners: dict[str, socket.socket] = {}

    # ---- public API ---------------------------------------------------------------------
    def start(self) -> None:
        """Bind every port and serve in background threads. Raises OSError if a port is
        taken (another emulator or a real controller's software on the same address)."""
        ports: list[tuple[int, Callable[[socket.socket], None]]] = [
            (RTDE_PORT, self._serve_rtde), (SCRIPT_PORT, self._serve_script),
            (DASHBOARD_PORT, self._serve_dashboard)]
        if self.control_port:
            ports.append((self.control_port, self._serve_control))
        try:
            for port, handler in ports:
                lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                lsock.bind((self.host, port))
                lsock.listen(8)
                self._listeners.append(lsock)
                self._spawn(self._accept_loop, lsock, handler)
        except OSError:
            self.stop()
            raise

    def stop(self) -> None:
        """Close every socket and join the threads. Safe to call twice."""
        self._stop.set()
        for s in self._listeners:
            with contextlib.suppress(OSError):
                s.close()
        self._close_conns()
        for t in self._threads:
            t.join(timeout=2.0)
        self._listeners.clear()

    def inject_protective_stop(self, after_move_s: float | None = None) -> None:
        """Protective stop now, or ``after_move_s`` s after the next move command starts."""
        self.controller.protective_stop(after_move_s)

    def drop_connection(self, refuse_s: float = 0.0) -> None:
        """Close every client connection (like a pulled cable) and refuse new ones for
        ``refuse_s`` seconds (they are accepted and closed at once)."""
        with self._lock:
            self._refuse_until = time.monotonic() + refuse_s
        self._close_conns()

    @property
    def tcp_pose(self) -> Pose:
        """Current TCP pose in the base frame."""
        self.controller.step(self.controller.now())
        return self.controller.tcp_pose()[0]

    @property
    def commands(self) -> list[int]:
        """Command ids the emulated control script has processed, oldest first."""
        return list(self.controller.commands)


    # ---- plumbing -----------------------------------------------------------------------
    def _spawn(self, fn: Callable[..., None], *args: object) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        self._threads.append(t)
        t.start()

    def _close_conns(self) -> None:
        with self._lock:
            conns = list(self._conns)
            self._conns.clear()
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                c.close()

    def _accept_loop(self, lsock: socket.socket, handler: Callable[[socket.socket], None]
                     ) -> None:
        lsock.settimeout(0.2)  # close() does not wake a blocked accept() on Linux
        while not self._stop.is_set():
            try:
                conn, _ = lsock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(None)
            if time.monotonic() < self._refuse_until:
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.add(conn)
            self._spawn(self._run_handler, handler, conn)

    def _run_handler(self, handler: Callable[[socket.socket], None], conn: socket.socket
                     ) -> None:
        try:
            handler(conn)
        except (OSError, ValueError):
            pass
        finally:
            with self._lock:
                self._conns.discard(conn)
                for name in [n for n, c in self._input_owners.items() if c is conn]:
                    del self._input_owners[name]
            with contextlib.suppress(OSError):
                conn.close()

    # ---- RTDE ---------------------------------------------------------------------------
    def _serve_rtde(self, conn: socket.socket) -> None:
        reader = rp.FrameReader()
        output: rp.Recipe | None = None
        inputs: dict[int, rp.Recipe] = {}
        started = False
        next_send = 0.0
        while not self._stop.is_set():
            period = 1.0 / min(output.frequency_hz or 125.0, self.max_frequency_hz) \
                if output else 0.1
            wait = max(0.0, next_send - time.monotonic()) if started else 0.1
            readable, _, _ = select.select([conn], [], [], wait)
            if readable:
                data = conn.recv(65536)
                if not data:
                    return
                for msg_type, payload in reader.feed(data):
                    reply: bytes | None = None
                    if msg_type == rp.REQUEST_PROTOCOL_VERSION:
                        reply = bytes([1])
                    elif msg_type == rp.GET_URCONTROL_VERSION:
                        reply = b"".join(v.to_bytes(4, "big") for v in CONTROLLER_VERSION)
                    elif msg_type == rp.SETUP_OUTPUTS:
                        output = rp.output_recipe(1, payload)
                        reply = output.reply()
                    elif msg_type == rp.SETUP_INPUTS:
                        with self._lock:
                            owned = {n for n, c in self._input_owners.items() if c is not conn}
                            recipe = rp.input_recipe(len(inputs) + 1, payload, owned)
                            if recipe.valid:
                                for n in recipe.names:
                                    if rp.is_input_register(n):
                                        self._input_owners[n] = conn
                        if recipe.valid:
                            inputs[recipe.recipe_id] = recipe
                        reply = recipe.reply()
                    elif msg_type == rp.START:
                        started = output is not None and output.valid
                        next_send = time.monotonic()
                        reply = bytes([int(started)])
                    elif msg_type == rp.PAUSE:
                        started = False
                        reply = bytes([1])
                    elif msg_type == rp.DATA_PACKAGE and payload and payload[0] in inputs:
                        self.controller.write_inputs(inputs[payload[0]].unpack(payload[1:]))
                    if reply is not None:
                        conn.sendall(rp.frame(msg_type, reply))
            if started and output is not None and time.monotonic() >= next_send:
                values = self.controller.snapshot()
                for name, typ in zip(output.names, output.types, strict=True):
                    if name not in values:
                        values[name] = self.controller.default_value(typ)
                conn.sendall(rp.frame(rp.DATA_PACKAGE, output.pack(values)))
                next_send = max(next_send + period, time.monotonic() - period)

    # ---- script port --------------------------------------------------------------------
    def _serve_script(self, conn: socket.socket) -> None:
        buffer = ""
        while not self._stop.is_set():
            readable, _, _ = select.select([conn], [], [], 0.2)
            if not readable:
                continue
            data = conn.recv(65536)
            if not data:
                return
            buffer += data.decode("utf-8", "replace")
            # a program is complete at its unindented closing "end" line
            lines = [ln for ln in buffer.splitlines() if ln.strip()]
            if lines and lines[-1].rstrip() == "end":
                start = buffer.find("def ")
                if start >= 0:
                    self.controller.load_script(buffer[start:])
                buffer = ""

    # ---- dashboard ----------------------------------------------------------------------
    def _serve_dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        for line in _lines(conn, self._stop):
            answer = dashboard_reply(self.controller, line)
            conn.sendall(answer.encode() + b"\n")
            if line.strip() == "quit":
                return

    # ---- test control -------------------------------------------------------------------
    def _serve_control(self, conn: socket.socket) -> None:
        for line in _lines(conn, self._stop):
            words = line.split()
            verb, args = (words[0], words[1:]) if words else ("", [])
            if verb == "protective_stop":
                self.inject_protective_stop(float(args[0]) if args else None)
                answer = "ok"
            elif verb == "drop":
                self.drop_connection(float(args[0]) if args else 0.0)
                answer = "ok"
            elif verb == "pose":
                answer = " ".join(f"{v:.9f}" for v in self.tcp_pose.to_ur())
            elif verb == "commands":
                answer = " ".join(map(str, self.commands))
            else:
                answer = "ok" if verb == "ping" else f"error: unknown command {verb!r}"
            conn.sendall(answer.encode() + b"\n")


def _lines(conn: socket.socket, stop: threading.Event) -> Iterator[str]:
    """Newline-terminated lines received on ``conn`` until EOF or ``stop`` is set."""
    buffer = b""
    while not stop.is_set():
        readable, _, _ = select.select([conn], [], [], 0.2)
        if not readable:
            continue
        data = conn.recv(4096)
        if not data:
            return
        buffer += data
        while b"\n" in buffer:
            line, buffer = buffer.split(b"\n", 1)
            yield line.decode("utf-8", "replace").strip()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def main(argv: list[str] | None = None) -> int:
    """CLI: ``rlff-capture emulate ur --host 127.0.0.N``; serves until Ctrl-C (exit 130) or
    SIGTERM (exit 0)."""
    parser = argparse.ArgumentParser(prog="rlff-capture emulate ur",
                                     description="Emulated UR controller for ur_rtde.")
    parser.add_argument("--host", default="127.0.0.2", help="loopback address to bind")
    parser.add_argument("--control-port", type=int, default=None,
                        help="also serve the test control port (fault injection)")
    parser.add_argument("--unlock-delay", type=float, default=5.0,
                        help="seconds before a protective stop may be unlocked")
    parser.add_argument("--max-frequency", type=float, default=500.0,
                        help="cap on the RTDE output rate, Hz")
    parser.add_argument("--local-mode", action="store_true",
                        help="emulate a robot that is not in remote control")
    parser.add_argument("--parent-pid", type=int, default=None,
                        help="exit when this process is gone (used by UREmulatorProcess)")
    args = parser.parse_args(argv)
    try:
        emulator = UREmulator(args.host, unlock_delay_s=args.unlock_delay,
                              max_frequency_hz=args.max_frequency,
                              remote_control=not args.local_mode,
                              control_port=args.control_port)
        emulator.start()
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    with contextlib.suppress(ValueError):  # not in the main thread
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"UR emulator listening on {args.host}: RTDE {RTDE_PORT}, script {SCRIPT_PORT}, "
          f"dashboard {DASHBOARD_PORT}" + (f", control {args.control_port}"
                                           if args.control_port else ""), flush=True)
    interrupted = False
    try:
        while not stop.wait(0.1):
            if args.parent_pid is not None and not _alive(args.parent_pid):
                break
    except KeyboardInterrupt:
        interrupted = True  # Ctrl-C: the shell convention is exit status 130
    finally:
        emulator.stop()
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
