"""ur_rtde in a supervised child process (``arm.isolate_sdk: true``).

ur_rtde is a C++ library; on a dropped connection it has been seen to crash the whole process
(SIGSEGV in ``RTDE::isDataAvailable``), taking the session file down without a footer or an
abort event. With isolation, the three ur_rtde interfaces live in a child process and every
call is a small request over a pipe. If the child dies, the call raises ``RuntimeError``, which
the driver's SDK seam turns into :class:`drivers.errors.ArmDisconnected`: the normal
reconnect-or-abort path then runs (a new child per reconnect), and the session ends with its
abort event and a closed file.

Cost: one pipe round trip per SDK call (tens of microseconds); ``state()`` makes six.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from multiprocessing.connection import Connection
from typing import Any

#: How long one SDK call may take in the child before it counts as hung (ur_rtde's own
#: timeouts are shorter; constructors wait for the controller).
CALL_TIMEOUT_S = 60.0


class SdkProcess:
    """One child process holding ur_rtde objects by name. Not thread-safe."""

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited threads or sockets
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child,), name="ur_rtde", daemon=True)
        self._proc.start()
        child.close()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def new(self, name: str, kind: str, *args: Any) -> SdkProxy:
        """Construct ``kind`` ("dashboard", "receive", "control") in the child as ``name``.
        Raises RuntimeError / ValueError as ur_rtde does, RuntimeError if the child died."""
        self.call("", f"new:{kind}:{name}", *args)
        return SdkProxy(self, name)

    def call(self, name: str, method: str, *args: Any) -> Any:
        """Call ``method`` of object ``name`` in the child; re-raises its RuntimeError and
        ValueError. Raises RuntimeError when the child is gone or hangs (then it is killed)."""
        try:
            self._conn.send((name, method, args))
            if not self._conn.poll(CALL_TIMEOUT_S):
                self.kill()
                raise RuntimeError(f"ur_rtde child process hung in {method}; killed")
            ok, value = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self._proc.join(timeout=1.0)
            raise RuntimeError(f"the ur_rtde child process died (exit code "
                               f"{self._proc.exitcode}) during {method}") from exc
        if ok:
            return value
        kind, message = value
        raise (ValueError if kind == "ValueError" else RuntimeError)(message)

    def close(self, timeout_s: float = 5.0) -> None:
        """Let the child drop its objects (ur_rtde disconnects) and exit; kill it if it does
        not. Never raises."""
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        self._proc.join(timeout=timeout_s)
        self.kill()
        self._conn.close()

    def kill(self) -> None:
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)


class SdkProxy:
    """Stands in for a ur_rtde interface: ``proxy.moveL(...)`` runs in the child."""

    def __init__(self, process: SdkProcess, name: str) -> None:
        self._process, self._name = process, name

    def __getattr__(self, method: str) -> Any:
        if method.startswith("_"):
            raise AttributeError(method)

        def call(*args: Any) -> Any:
            value = self._process.call(self._name, method, *args)
            return _AsyncStatus(value) if method == "getAsyncOperationProgressEx" else value
        return call


class _AsyncStatus:
    """The part of ur_rtde's AsyncOperationStatus the driver reads."""

    def __init__(self, running: bool) -> None:
        self._running = running

    def isAsyncOperationRunning(self) -> bool:  # noqa: N802 - ur_rtde's name
        return self._running


def _construct(kind: str, args: tuple[Any, ...]) -> Any:
    if kind == "dashboard":
        import dashboard_client

        return dashboard_client.DashboardClient(*args)
    if kind == "receive":
        import rtde_receive

        return rtde_receive.RTDEReceiveInterface(*args)
    if kind == "control":
        import rtde_control

        return rtde_control.RTDEControlInterface(*args)
    raise ValueError(f"unknown ur_rtde interface {kind!r}")


def _plain(value: Any) -> Any:
    """A picklable form of an SDK return value (ur_rtde returns lists, numbers, bools)."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if hasattr(value, "isAsyncOperationRunning"):
        return bool(value.isAsyncOperationRunning())
    try:
        return [float(v) for v in value]
    except TypeError:
        return str(value)


def _serve(conn: Connection) -> None:  # pragma: no cover - runs in the child process
    objects: dict[str, Any] = {}
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            break
        if request is None:
            break
        name, method, args = request
        try:
            if method.startswith("new:"):
                _, kind, new_name = method.split(":", 2)
                objects.pop(new_name, None)
                objects[new_name] = _construct(kind, tuple(args))
                result: Any = True
            else:
                result = _plain(getattr(objects[name], method)(*args))
            conn.send((True, result))
        except (RuntimeError, ValueError, KeyError, AttributeError, TypeError) as exc:
            kind = "ValueError" if isinstance(exc, ValueError) else "RuntimeError"
            conn.send((False, (kind, f"{type(exc).__name__}: {exc}")))
    objects.clear()
