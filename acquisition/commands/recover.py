"""``rlff-capture recover SESSION.mcap [--out FILE]``: salvage a file whose writer died."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from acquisition.exitcodes import EXIT_OK, console
from rlff.session import recover

COMMAND = "recover"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="salvage a session file whose writer died")
    p.add_argument("file", type=Path)
    p.add_argument("--out", type=Path)


def run(args: argparse.Namespace) -> int:
    r = recover(args.file, args.out)
    if r.was_complete:
        console.print(f"{r.source} was already complete; copied anyway")
    for d in r.dropped:
        console.print(f"[yellow]dropped[/]: {d}")
    console.print(f"recovered {r.messages} messages, {r.attachments} attachments, "
                  f"{r.metadata} metadata records (stopped at: {r.stopped_at})\n"
                  f"wrote [bold]{r.output}[/]; continue the session with "
                  f"`rlff-capture run CONFIG --resume {r.output}`")
    return EXIT_OK
