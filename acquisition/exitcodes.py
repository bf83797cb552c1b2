"""The exit codes of ``rlff-capture`` and the console its messages go to (stderr).

0 success; 2 bad config or arguments (nothing moved, no file written); 3 session aborted by a
fault (the message says how to resume); 4 unreadable or damaged file; 5 ``doctor`` found
problems (each row says how to fix it); 130 interrupted (Ctrl-C: arm stopped, file closed).
"""

from __future__ import annotations

from rich.console import Console

EXIT_OK, EXIT_CONFIG, EXIT_ABORTED, EXIT_FILE, EXIT_INTERRUPTED = 0, 2, 3, 4, 130
EXIT_PROBLEMS = 5  # doctor: the set-up has problems

console = Console(stderr=True, soft_wrap=True)
