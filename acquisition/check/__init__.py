"""``rlff-capture check``: re-analysing recorded sessions, on Dask or in-process.

``plan.py`` reads each session's index (captures, recorded settings, duplicates), ``tasks.py``
holds the per-capture and per-session tasks, ``engine.py`` runs them (``cluster.py`` starts or
connects the cluster, ``worker.py`` sets workers up), ``cache.py`` is the content-addressed
results store, ``progress.py`` the progress display; ``report.py`` writes the per-session
report and ``dataset_report.py`` the dataset report."""
