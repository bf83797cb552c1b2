"""A minimal Foxglove WebSocket client for tests, on the ``websockets`` package.

``foxglove-sdk`` has no client; this one speaks the subprotocol its server accepts
(``foxglove.sdk.v1``, the successor of ``foxglove.websocket.v1``: JSON ``serverInfo`` /
``advertise`` / ``subscribe``, binary message data ``0x01 | subscription u32 | time u64 |
payload``).
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import defaultdict
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def connect_retrying(url: str, timeout_s: float = 30.0, **kwargs: Any) -> ClientConnection:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2, **kwargs)
            return ws.__enter__()  # websockets wants the context-manager protocol
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


class FoxgloveClient:
    """Subscribes to every advertised channel and keeps what it receives, per topic."""

    def __init__(self, url: str, timeout_s: float = 30.0) -> None:
        self.ws = connect_retrying(url, timeout_s)
        self.channels: dict[int, dict[str, Any]] = {}
        self.subscriptions: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.schema_names: dict[str, str] = {}
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        self._subscribe(msg["channels"])
                elif frame[0] == 1:
                    sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                    topic = self.subscriptions.get(sub)
                    if topic is not None:
                        self.messages[topic].append((t_ns, bytes(frame[13:])))
        except ConnectionClosed:
            return

    def _subscribe(self, channels: list[dict[str, Any]]) -> None:
        subs = []
        for ch in channels:
            sub_id = len(self.subscriptions) + 1
            self.channels[ch["id"]] = ch
            self.subscriptions[sub_id] = ch["topic"]
            self.schema_names[ch["topic"]] = ch.get("schemaName", "")
            subs.append({"id": sub_id, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def wait_for(self, topics: set[str], timeout_s: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(self.messages.get(t) for t in topics):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self.ws.close()
        self._thread.join(timeout=5)


class StalledClient:
    """Subscribes to everything, then never reads again (its socket buffers fill up)."""

    def __init__(self, url: str, timeout_s: float = 30.0) -> None:
        self.ws = connect_retrying(url, timeout_s, max_queue=1, ping_interval=None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = json.loads(self.ws.recv(timeout=timeout_s))
            if msg.get("op") == "advertise":
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i + 1, "channelId": ch["id"]}
                    for i, ch in enumerate(msg["channels"])]}))
                return

    def close(self) -> None:
        self.ws.close()


if __name__ == "__main__":  # a client in its own process (benchmarks): URL [--stalled]
    import sys

    client = StalledClient(sys.argv[1], 60) if "--stalled" in sys.argv else \
        FoxgloveClient(sys.argv[1], 60)
    if isinstance(client, FoxgloveClient):
        client.wait_for({"/arm/pose"}, 60)  # subscribed and receiving
    print(f"subscribed {time.time()}", flush=True)
    while True:
        time.sleep(1)
