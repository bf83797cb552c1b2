"""The on-line quality check: per-capture analysis in worker processes (``worker.py``), the
growing SfM model and closed loop (``check.py``) and the geometric verdict against the arm
(``verdict.py``)."""
