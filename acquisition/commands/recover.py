"""``rlff-capture recover SESSION.mcap [--out FILE]``: salvage a file whose writer died."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

from acquisition.exitcodes import EXIT_OK, console
from rlff.session import recover

COMMAND = "recover"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="salvage a session file whose writer died")
    p.add_argument("file", type=Path)
    p.add_argument("--out", type=Path)


def stop_reason(stopped_at: str) -> str:
    """The reader's stop reason for people: ``EndOfFile at byte 9000000:`` -> ``the file
    ends inside a record at byte 9000000 (the writer was cut off)``."""
    m = re.fullmatch(r"(\w+) at byte (\d+):\s*(.*)", stopped_at.strip(), re.DOTALL)
    if m is None:
        return stopped_at
    kind, offset, detail = m.groups()
    if kind in ("EndOfFile", "EOFError") or not detail:
        return f"the file ends inside a record at byte {offset} (the writer was cut off)"
    return f"a damaged record at byte {offset} ({kind}: {' '.join(detail.split())})"


def run(args: argparse.Namespace) -> int:
    r = recover(args.file, args.out)
    if r.was_complete:
        console.print(f"{r.source} was already complete; copied anyway")
    for d in r.dropped:
        console.print(f"[yellow]dropped[/]: {d}")
    console.print(f"recovered {r.messages} messages, {r.attachments} attachments, "
                  f"{r.metadata} metadata records; stopped at {stop_reason(r.stopped_at)}\n"
                  f"wrote [bold]{r.output}[/]; continue the session with "
                  f"`rlff-capture run CONFIG --resume {r.output}`")
    return EXIT_OK
