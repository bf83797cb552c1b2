"""``rlff-capture info SESSION.mcap``: captures, poses, duration and integrity checks."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from acquisition.exitcodes import EXIT_FILE, EXIT_OK
from acquisition.inspect import print_info

COMMAND = "info"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="list captures and check integrity of a session file")
    p.add_argument("file", type=Path)


def run(args: argparse.Namespace) -> int:
    report = print_info(args.file, Console())
    return EXIT_OK if report.ok else EXIT_FILE
