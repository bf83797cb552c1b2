"""``rlff-capture check SESSION.mcap|FOLDER [--methods ...] [--out DIR]``: offline check.

Re-runs decode + RLFF + SfM on every good capture of each session and writes a report
(``metrics.md``/``.csv``, trajectory plots, the cumulative histogram, ``index.html``).
Exit codes: 0 written; 4 unreadable session or nothing to check.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

COMMAND = "check"


def add_parser(sub: Any) -> None:
    from rlff.sfm import METHODS

    p = sub.add_parser(COMMAND, help="re-run RLFF + SfM on recorded sessions; write a report")
    p.add_argument("sessions", type=Path, help="a session .mcap or a folder of them")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    p.add_argument("--rlff-mode", choices=["fast", "paper"], default="fast")
    p.add_argument("--refracted", choices=["ends", "drop", "observed"], default=None,
                   help="how refracted RLFFs enter SfM (ends: the paper's method; default: "
                   "as the session's on-line check, quality.rlff_refracted)")
    p.add_argument("--seeds", type=int, default=3,
                   help="mapper / RANSAC seeds per method (figures are mean +- sd)")
    p.add_argument("--out", type=Path, help="report folder (default: <session>_check)")


def session_files(path: Path) -> list[Path]:
    """The .mcap files to check; raises FileNotFoundError naming what is missing."""
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"no .mcap session files in {path}")
        return files
    if not path.is_file():
        raise FileNotFoundError(f"session file not found: {path}")
    return [path]


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from acquisition.report import (
        CheckError,
        check_session,
        markdown_table,
        table_rows,
        write_report,
    )

    console = Console(stderr=True)
    files = session_files(args.sessions)
    out = args.out or args.sessions.with_name(args.sessions.stem + "_check")
    checks = []
    for f in files:
        console.print(f"checking {f.name} ({', '.join(args.methods)}) ...")
        try:
            checks.append(check_session(f, tuple(args.methods), args.rlff_mode,
                                        refracted=args.refracted, seeds=args.seeds))
        except CheckError as e:
            console.print(f"[red]skipped[/]: {e}")
    if not checks:
        console.print("[red]nothing to check[/]")
        return 4
    page = write_report(checks, out)
    print(markdown_table(table_rows(checks)))
    for c in checks:
        if c.online_verdict:
            print(f"{c.name}: on-line check {c.online_verdict}")
        for m in c.methods:
            print(f"{c.name} {m.method}: {m.verdict}")
    console.print(f"report: [bold]{page}[/]")
    return 0
