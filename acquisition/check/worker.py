"""Dask worker preload for ``check``'s local cluster (``preload=["acquisition.check.worker"]``).

Ctrl-C in the terminal reaches every process of the group; the ``check`` process handles it
(cancels, stops the cluster, says how to continue). Worker processes ignore SIGINT, so they do
not print their own tracebacks; they stop when the cluster is closed.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


def dask_setup(worker: Any) -> None:
    """Called by Dask in each worker process at start-up."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
