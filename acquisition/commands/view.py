"""``rlff-capture view SESSION.mcap [--live HOST:PORT] [--speed X]``: serve a recorded
session to Foxglove (play, pause, speed and seek from Foxglove's playback bar)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from acquisition.exitcodes import EXIT_CONFIG, EXIT_OK, console
from acquisition.live.replay import SessionPlayer
from acquisition.live.server import LiveError, parse_host_port

COMMAND = "view"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="serve a recorded session to Foxglove (play/pause/seek)")
    p.add_argument("file", type=Path)
    p.add_argument("--live", metavar="HOST:PORT", default="127.0.0.1:8765",
                   help="where to listen (default 127.0.0.1:8765)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1)")


def run(args: argparse.Namespace) -> int:
    """Blocks until Ctrl-C (exit 0). SessionFileError (exit 4) for unreadable files; exit 2
    when the address cannot be listened on."""
    host, port = parse_host_port(args.live)
    if not args.speed > 0:
        raise ValueError(f"--speed {args.speed}: must be > 0")
    player = SessionPlayer(args.file, host, port, speed=args.speed)
    try:
        player.start()
    except LiveError as e:
        console.print(f"[red]error[/]: {e}")
        return EXIT_CONFIG
    console.print(f"serving {args.file} on {player.view.url} "
                  f"({len(player.messages)} messages, "
                  f"{(player.end_ns - player.start_ns) / 1e9:.1f} s); in Foxglove: Open "
                  "connection -> Foxglove WebSocket, layout configs/foxglove_layout.json; "
                  "Ctrl-C stops")
    try:
        player.run()
    except KeyboardInterrupt:
        console.print("stopped")
    finally:
        player.stop()
    return EXIT_OK
