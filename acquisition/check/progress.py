"""Progress of a dataset check on the terminal: captures and sessions done, ETA, workers.

One ``rich`` progress display with two bars (captures, sessions); the capture bar's
description carries the number of connected workers, refreshed at most once a second.
Without a terminal (output piped) rich prints nothing until the end; :meth:`update` is cheap.
"""

from __future__ import annotations

import time
from types import TracebackType
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class DatasetProgress:
    """Context manager; ``update("capture" | "session", session_name)`` after each task."""

    def __init__(self, console: Console, n_captures: int, n_sessions: int,
                 cluster: Any = None) -> None:
        self.cluster = cluster
        self.progress = Progress(TextColumn("{task.description:<28}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(),
                                 TextColumn("ETA"), TimeRemainingColumn(),
                                 console=console, transient=False)
        self.captures = self.progress.add_task(self._label(), total=n_captures)
        self.sessions = self.progress.add_task("sessions", total=n_sessions)
        self._checked = 0.0

    def _label(self) -> str:
        if self.cluster is None:
            return "captures (in-process)"
        try:
            n = self.cluster.n_workers()
        except (OSError, RuntimeError, KeyError):
            return "captures"
        return f"captures ({n} workers)"

    def update(self, kind: str, session: str) -> None:
        task = self.captures if kind == "capture" else self.sessions
        self.progress.advance(task)
        now = time.monotonic()
        if now - self._checked > 1.0:
            self._checked = now
            self.progress.update(self.captures, description=self._label())

    def __enter__(self) -> DatasetProgress:
        self.progress.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.progress.stop()
