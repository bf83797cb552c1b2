"""``rlff-capture emulate DEVICE [options]``: run a protocol emulator in the foreground."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

COMMAND = "emulate"
EMULATORS = {"ur": "sim.emulators.ur_emulator"}


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="run a device emulator (ur)")
    p.add_argument("device", choices=sorted(EMULATORS))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="emulator options, e.g. --host")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(EMULATORS[args.device])  # the emulators load on demand
    return int(module.main(args.rest))
