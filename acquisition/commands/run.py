"""``rlff-capture run CONFIG [--out DIR] [--resume FILE] [--quality/--no-quality]
[--live HOST:PORT | --no-live]``."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from rich.markup import escape

from acquisition.config import load_config
from acquisition.exitcodes import EXIT_ABORTED, EXIT_INTERRUPTED, EXIT_OK, console
from acquisition.live.server import parse_host_port
from acquisition.progress import make_progress, plural
from acquisition.quality.check import quality_plan_for
from acquisition.session import SessionRuntime, run_session

COMMAND = "run"


def add_parser(sub: Any) -> None:
    p = sub.add_parser(COMMAND, help="run (or resume) a capture session from a config")
    p.add_argument("config", type=Path)
    p.add_argument("--out", type=Path, help="folder for the session MCAP "
                   "(default: session.output_dir of the config)")
    p.add_argument("--resume", type=Path, help="continue an interrupted session file")
    p.add_argument("--quality", action=argparse.BooleanOptionalAction, default=None,
                   help="force the on-line quality check on or off")
    live = p.add_mutually_exclusive_group()
    live.add_argument("--live", metavar="HOST:PORT", help="serve the session live to Foxglove "
                      "on HOST:PORT (default: the live: section, 127.0.0.1:8765)")
    live.add_argument("--no-live", action="store_true", help="no live view")


def _sigterm_as_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def operator_prompt(message: str) -> bool:
    """Ask the operator at the terminal; no terminal means no (abort)."""
    if not sys.stdin.isatty():
        console.print(f"[red]{message}[/] — no operator terminal, aborting")
        return False
    answer = input(f"{message}. Type 'yes' to recover and continue, anything else aborts: ")
    return answer.strip().lower() == "yes"


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.quality is not None:
        config = config.model_copy(update={"quality": config.quality.model_copy(
            update={"enabled": args.quality})})
    if args.live is not None or args.no_live:
        host, port = parse_host_port(args.live) if args.live else (config.live.host,
                                                                     config.live.port)
        config = config.model_copy(update={"live": config.live.model_copy(
            update={"enabled": not args.no_live, "host": host, "port": port})})
    progress = make_progress()
    console.print(f"session [bold]{config.session.name}[/]: "
                  f"{plural(len(config.poses()), 'pose')}; "
                  f"connecting {config.arm.type} arm, {config.camera.type} camera"
                  + (f", {config.sync.type} sync box" if config.sync.type != "none" else "")
                  + (" (resuming " + str(args.resume) + ")" if args.resume else "") + " ...")
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    runtime = SessionRuntime(out_dir=args.out, resume=args.resume, progress=progress,
                             quality=quality_plan_for(config, progress),
                             operator=operator_prompt, live=True)
    try:
        outcome = run_session(config, runtime=runtime)
    finally:
        progress.stop()
    r = outcome.result
    console.print(f"session file: [bold]{outcome.path}[/]  "
                  f"({plural(len(r.captured), 'pose')} captured this run; open it in "
                  f"Foxglove, or `rlff-capture info {outcome.path}`)")
    if r.ok:
        console.print(f"[green]{r.status}[/]: {escape(r.message or 'all poses captured')}")
        return EXIT_OK
    verb = "interrupted" if r.status == "interrupted" else "aborted"
    console.print(f"[red]session {verb}[/]: {escape(' '.join(r.message.split()))}")
    if outcome.closed_ok:
        console.print(f"Resume with: rlff-capture run {args.config} --resume {outcome.path}")
    else:
        recovered = outcome.path.with_name(outcome.path.stem + ".recovered.mcap")
        console.print(f"The file could not be closed (disk full?). Free space, then: "
                      f"rlff-capture recover {outcome.path} && rlff-capture run {args.config} "
                      f"--resume {recovered}")
    return EXIT_INTERRUPTED if r.status == "interrupted" else EXIT_ABORTED
