"""Terminal progress for a session: a live bar on a terminal, plain lines in logs and CI."""

from __future__ import annotations

import sys
import time
from typing import IO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def plural(n: int, word: str) -> str:
    """``1 pose``, ``2 poses``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


class RichProgress:
    """pose k/N, elapsed, ETA and the last capture's status on one live line."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self._bar = Progress(TextColumn("[bold]capturing"), BarColumn(), MofNCompleteColumn(),
                             TextColumn("poses"), TimeElapsedColumn(), TextColumn("ETA"),
                             TimeRemainingColumn(), TextColumn("{task.fields[status]}"),
                             console=self.console, transient=False)
        self._task = None

    def start(self, total: int, done: int) -> None:
        self._bar.start()
        self._task = self._bar.add_task("session", total=total, completed=done, status="")

    def update(self, done: int, status: str) -> None:
        if self._task is not None:
            self._bar.update(self._task, completed=done, status=status)

    def note(self, message: str) -> None:
        self._bar.console.print(f"  [yellow]{message}")
        if self._task is not None:
            self._bar.update(self._task, status=message)

    def stop(self) -> None:
        self._bar.stop()


class PlainProgress:
    """One line per pose with elapsed time and ETA (for logs, CI and pipes)."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self.stream = stream or sys.stderr
        self._t0 = time.monotonic()
        self._total = 0
        self._start_done = 0

    def start(self, total: int, done: int) -> None:
        self._t0, self._total, self._start_done = time.monotonic(), total, done
        print(f"capturing {total - done} of {total} poses", file=self.stream, flush=True)

    def update(self, done: int, status: str) -> None:
        elapsed = time.monotonic() - self._t0
        rate = (done - self._start_done) / elapsed if elapsed > 0 else 0.0
        eta = (self._total - done) / rate if rate > 0 else float("nan")
        print(f"pose {done}/{self._total}  elapsed {elapsed:6.1f} s  ETA {eta:6.1f} s  {status}",
              file=self.stream, flush=True)

    def note(self, message: str) -> None:
        print(f"  {message}", file=self.stream, flush=True)

    def stop(self) -> None:
        return None


def make_progress() -> RichProgress | PlainProgress:
    return RichProgress() if sys.stderr.isatty() else PlainProgress()
