"""Where ``check`` runs its tasks: an embedded Dask ``LocalCluster`` sized to the machine, an
existing scheduler (``--scheduler tcp://host:8786``) or a SLURM / PBS cluster started through
``dask-jobqueue`` (``--cluster slurm``).

Each worker is one process with one thread, so it holds one full-size light field at a time;
its memory limit is the machine's memory divided by the workers (LocalCluster) or
``--cluster-memory`` divided by ``--cluster-processes`` (jobqueue). Workers get
``OMP_NUM_THREADS=1``. For a remote or jobqueue cluster the session files, the report folder
(``--out``) and the cache must be on a file system the workers see at the same paths.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from typing import Any

import psutil

#: memory one worker needs for a full-size Illum capture (raw, 0.7 GB light field, features)
WORKER_MEMORY_BYTES = 3 * 2**30
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
JOBQUEUE_KINDS = ("slurm", "pbs")
#: a worker is sent one task at a time (no queue on the worker): when a capture kills its
#: worker, no innocent task queued there is counted as a suspect of the crash
SCHEDULER_CONFIG = {"distributed.scheduler.worker-saturation": 1.0}


class ClusterError(RuntimeError):
    """The cluster cannot be started or reached (message says which and why)."""


@dataclass(frozen=True)
class ClusterOptions:
    """``--cluster`` options (dask-jobqueue; one job = ``processes`` workers)."""

    kind: str
    jobs: int = 1
    cores: int = 4
    processes: int = 4
    memory: str = "16GB"
    queue: str | None = None
    account: str | None = None
    walltime: str = "01:00:00"
    job_extra: tuple[str, ...] = ()


def machine_workers(memory_per_worker: int = WORKER_MEMORY_BYTES) -> int:
    """Workers this machine can run: one per core, fewer when memory is short (>= 1)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    by_memory = psutil.virtual_memory().total // memory_per_worker
    return max(1, min(cores or 1, int(by_memory)))


def has_dashboard() -> bool:
    """True when bokeh is installed (Dask serves its dashboard only then)."""
    return importlib.util.find_spec("bokeh") is not None


@dataclass
class Cluster:
    """A connected client, what it runs on, and how to stop it (:meth:`close`)."""

    client: Any
    description: str
    dashboard: str | None
    cluster: Any = None

    def n_workers(self) -> int:
        return len(self.client.nthreads())

    def close(self) -> None:
        """Disconnect; stops the cluster only if this program started it."""
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def local_cluster(n_workers: int, memory_limit: int | None = None) -> Cluster:
    """An embedded LocalCluster of ``n_workers`` single-threaded processes (blocks ~1 s)."""
    import dask
    from distributed import Client, LocalCluster

    total = psutil.virtual_memory().total
    limit = memory_limit or max(WORKER_MEMORY_BYTES // 3, total // max(1, n_workers))
    dash = has_dashboard()
    try:  # ":0": a free port (the HTTP server runs even without bokeh)
        with dask.config.set(SCHEDULER_CONFIG):
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   memory_limit=limit, dashboard_address=":0",
                                   silence_logs=50, env=dict(WORKER_ENV),
                                   preload=["acquisition.check.worker"])
        client = Client(cluster)
    except (RuntimeError, OSError, TimeoutError) as e:
        raise ClusterError(f"cannot start a local Dask cluster of {n_workers} workers: "
                           f"{e}") from None
    return Cluster(client, f"local cluster: {n_workers} workers x 1 thread, "
                           f"{limit / 2**30:.1f} GiB each",
                   client.dashboard_link if dash else None, cluster)


def connect(address: str, timeout_s: float = 30.0) -> Cluster:
    """Client of an existing scheduler; raises ClusterError when it cannot be reached."""
    from distributed import Client

    try:
        client = Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {e}") from None
    # served by the scheduler (if bokeh is installed there)
    link = client.dashboard_link if "dashboard" in client.scheduler_info().get(
        "services", {}) else None
    return Cluster(client, f"scheduler {address}", link)


def jobqueue_cluster(opts: ClusterOptions) -> Cluster:
    """Start ``opts.jobs`` batch jobs through dask-jobqueue (returns without waiting for the
    jobs to start: tasks wait in the scheduler until workers join)."""
    cls = make_jobqueue_cluster(opts)
    cls.scale(jobs=opts.jobs)
    from distributed import Client

    client = Client(cls)
    return Cluster(client, f"{opts.kind} cluster: {opts.jobs} jobs x {opts.processes} "
                           f"workers ({opts.memory} per job, queue {opts.queue or 'default'})",
                   client.dashboard_link if has_dashboard() else None, cls)


def make_jobqueue_cluster(opts: ClusterOptions) -> Any:
    """The (not yet scaled) dask-jobqueue cluster object; raises ClusterError."""
    if opts.kind not in JOBQUEUE_KINDS:
        raise ClusterError(f"unknown cluster kind {opts.kind!r}; choose one of {JOBQUEUE_KINDS}")
    try:
        import dask_jobqueue
    except ImportError:
        raise ClusterError("--cluster needs dask-jobqueue (pip install dask-jobqueue)") from None
    cls = dask_jobqueue.SLURMCluster if opts.kind == "slurm" else dask_jobqueue.PBSCluster
    kw: dict[str, Any] = {"cores": opts.cores, "processes": opts.processes,
                          "memory": opts.memory, "walltime": opts.walltime,
                          "queue": opts.queue, "account": opts.account,
                          "job_script_prologue": [f"export {k}={v}" for k, v in WORKER_ENV.items()],
                          "job_extra_directives": list(opts.job_extra)}
    if not has_dashboard():
        kw["scheduler_options"] = {"dashboard_address": None}
    import dask

    try:
        with dask.config.set(SCHEDULER_CONFIG):  # its scheduler runs in this process
            return cls(**{k: v for k, v in kw.items() if v is not None})
    except (ValueError, TypeError, OSError) as e:
        raise ClusterError(f"cannot set up the {opts.kind} cluster: {e}") from None
