"""``rlff-capture check PATH... [--workers N] [--scheduler ADDRESS | --cluster slurm ...]``:
re-analyse recorded sessions.

PATHs are session files, folders (searched recursively) or globs. Every good capture is
decoded and its RLFF / SIFT features extracted (one task per capture), then SfM + metrics run
per session and method (one task each), on an embedded Dask cluster sized to the machine
(``--workers N``: N worker processes; ``--workers 0``: everything in this process), on an
existing scheduler (``--scheduler tcp://host:8786``) or on SLURM / PBS (``--cluster slurm``).
Results are cached by content (``--cache-dir``; ``--no-cache`` recomputes), duplicate sessions
are counted once, and the report folder gets the per-session report (``index.html``), the
dataset report (``dataset.html`` / ``.md``) and one COLMAP project per reconstruction
(``colmap/<session>/<method>/``).
Exit codes: 0 written; 2 bad arguments or cluster unreachable; 4 nothing to check (no session,
all unreadable); 130 Ctrl-C (what is cached so far is kept; rerun to continue).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

COMMAND = "check"
EXIT_OK, EXIT_CLUSTER, EXIT_NOTHING, EXIT_INTERRUPTED = 0, 2, 4, 130


def add_parser(sub: Any) -> None:
    from rlff.sfm import METHODS

    p = sub.add_parser(COMMAND, help="re-run RLFF + SfM on recorded sessions; write a report")
    p.add_argument("sessions", type=Path, nargs="+", metavar="PATH",
                   help="session .mcap files, folders of them (recursive) or globs")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    p.add_argument("--rlff-mode", choices=["fast", "paper"], default="fast")
    p.add_argument("--refracted", choices=["ends", "drop", "observed"], default=None,
                   help="how refracted RLFFs enter SfM (ends: the paper's method; default: "
                   "as the session's on-line check, quality.rlff_refracted)")
    p.add_argument("--seeds", type=int, default=3,
                   help="mapper / RANSAC seeds per method (figures are mean +- sd)")
    p.add_argument("--out", type=Path, help="report folder (default: <session>_check for "
                   "one path, else ./check_report)")
    g = p.add_argument_group("where it runs")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core, as memory allows; "
                   "0: no cluster, everything in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="use a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    g.add_argument("--cluster", choices=["slurm", "pbs"],
                   help="start workers as batch jobs through dask-jobqueue")
    g.add_argument("--cluster-jobs", type=int, default=1, help="batch jobs to start")
    g.add_argument("--cluster-cores", type=int, default=4, help="cores per job")
    g.add_argument("--cluster-processes", type=int, default=None,
                   help="workers per job (default: = cores, one thread each)")
    g.add_argument("--cluster-memory", default="16GB", help="memory per job, e.g. 32GB")
    g.add_argument("--cluster-queue", help="partition / queue")
    g.add_argument("--cluster-account", help="account / project to charge")
    g.add_argument("--cluster-walltime", default="01:00:00", help="job time limit")
    g.add_argument("--cluster-extra", action="append", default=[], metavar="DIRECTIVE",
                   help="extra #SBATCH / #PBS directive (repeatable), as "
                   "--cluster-extra=--gres=tmp:10G")
    c = p.add_argument_group("results cache")
    c.add_argument("--cache-dir", type=Path, help="content-addressed results store (default: "
                   "$RLFF_CACHE_DIR or ~/.cache/rlff-capture/check)")
    c.add_argument("--no-cache", action="store_true",
                   help="recompute everything (results are still stored for next time)")
    p.add_argument("--no-export", action="store_true", help="do not write COLMAP projects")


def session_files(path: Path) -> list[Path]:
    """The .mcap files of one PATH; raises FileNotFoundError naming what is missing."""
    from acquisition.check.plan import DatasetError, session_paths

    try:
        return session_paths([path])
    except DatasetError as e:
        raise FileNotFoundError(str(e)) from None


def default_out(paths: list[Path]) -> Path:
    """``<session>_check`` / ``<folder>_check`` next to a single path, else ./check_report."""
    if len(paths) == 1 and paths[0].exists():
        p = paths[0]
        return p.with_name((p.stem if p.is_file() else p.name) + "_check")
    return Path("check_report")


def open_cluster(args: argparse.Namespace) -> Any:
    """The Cluster to run on, or None for the in-process path; raises ClusterError."""
    from acquisition.check.cluster import (
        ClusterOptions,
        connect,
        jobqueue_cluster,
        local_cluster,
        machine_workers,
    )

    if args.scheduler and args.cluster:
        from acquisition.check.cluster import ClusterError

        raise ClusterError("give either --scheduler or --cluster, not both")
    if args.scheduler:
        return connect(args.scheduler)
    if args.cluster:
        return jobqueue_cluster(ClusterOptions(
            args.cluster, args.cluster_jobs, args.cluster_cores,
            args.cluster_processes or args.cluster_cores, args.cluster_memory,
            args.cluster_queue, args.cluster_account, args.cluster_walltime,
            tuple(args.cluster_extra)))
    if args.workers == 0:
        return None
    if args.workers is not None and args.workers < 0:
        from acquisition.check.cluster import ClusterError

        raise ClusterError(f"--workers {args.workers}: give 0 or more")
    return local_cluster(args.workers or machine_workers())


def to_session_checks(sessions: list[Any]) -> list[Any]:
    """Dataset outcomes as :class:`acquisition.check.report.SessionCheck` (the per-session report:
    tables, verdicts, plots); the method records are the same objects."""
    from acquisition.check.report import SessionCheck

    return [SessionCheck(s.name, s.arm_m, s.refracted_fraction, s.methods, s.warnings,
                         s.online_verdict, s.limits) for s in sessions]


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from acquisition.check.cache import ResultsCache, default_cache_dir
    from acquisition.check.cluster import ClusterError
    from acquisition.check.dataset_report import Failure, write_dataset_report
    from acquisition.check.engine import CheckSettings, cached_session, run_distributed, run_serial
    from acquisition.check.plan import (
        DatasetError,
        find_duplicates,
        load_plan,
        plan_session,
        session_paths,
        store_plan,
        unique_names,
    )
    from acquisition.check.progress import DatasetProgress
    from acquisition.check.report import markdown_table, table_rows, write_report

    console = Console(stderr=True, soft_wrap=True)
    if args.seeds < 1:
        console.print(f"[red]bad argument[/]: --seeds {args.seeds}: give 1 or more")
        return EXIT_CLUSTER
    try:
        files = session_paths(args.sessions)
    except DatasetError as e:
        console.print(f"[red]nothing to check[/]: {e}")
        return EXIT_NOTHING
    out = args.out or default_out(args.sessions)
    cache_root = args.cache_dir or default_cache_dir()
    cache = ResultsCache(cache_root)
    cache.remove_stale_temporaries()
    settings = CheckSettings(tuple(args.methods), args.rlff_mode, args.refracted,
                             seeds=args.seeds)
    models = None if args.no_export else out / "colmap"
    t0 = time.perf_counter()
    console.print(f"reading the index of {len(files)} session files ...")
    known = {} if args.no_cache else {f: load_plan(f, cache) for f in files}
    need_cluster = True
    if all(known.get(f) for f in files):  # nothing new: maybe nothing to run at all
        trial = [dataclasses.replace(known[f]) for f in files]  # type: ignore[type-var]
        unique_names(trial)
        need_cluster = not all(
            cached_session(p, settings, str(cache_root), True, None) is not None
            for p in find_duplicates(trial))
        if not need_cluster:
            console.print("every result is in the cache: no cluster started")
    try:
        cluster = open_cluster(args) if need_cluster else None
    except ClusterError as e:
        console.print(f"[red]cluster error[/]: {e}")
        return EXIT_CLUSTER
    try:
        if cluster is not None:
            console.print(f"running on {cluster.description}")
            console.print(f"dashboard: {cluster.dashboard}" if cluster.dashboard else
                          "dashboard: none (install bokeh>=3.1 for the Dask dashboard)")
        new = [f for f in files if not known.get(f)]
        if cluster is not None and new:
            planned = cluster.client.gather(cluster.client.map(plan_session, new, pure=False))
        else:
            planned = [plan_session(f) for f in new]
        for p in planned:
            store_plan(p, cache)
        by_path = {**{f: p for f, p in known.items() if p}, **dict(zip(new, planned,
                                                                       strict=True))}
        plans = [by_path[f] for f in files]
        unique_names(plans)
        todo = find_duplicates(plans)
        notes = [f"{p.name}: {p.note}" for p in plans if p.note]
        failures = [Failure(p.name, "", p.error) for p in plans if p.error]
        n_caps = sum(len(p.captures) for p in todo)
        console.print(f"{len(files)} session files: {len(todo)} to check ({n_caps} captures), "
                      f"{sum(bool(p.duplicate_of) for p in plans)} duplicates, "
                      f"{len(failures)} unreadable or too short")
        for n in notes:
            console.print(f"[yellow]note[/]: {n}")
        with DatasetProgress(console, n_caps, len(todo), cluster) as progress:
            if cluster is None:
                result = run_serial(todo, settings, str(cache_root), not args.no_cache,
                                    models, progress.update)
            else:
                result = run_distributed(cluster.client, todo, settings, str(cache_root),
                                         not args.no_cache, models, progress.update)
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted[/]: {cache.count('captures')} capture results "
                      f"are in the cache ({cache_root}); run the same command to continue")
        return EXIT_INTERRUPTED
    finally:
        if cluster is not None:
            cluster.close()
    failures += result.failures
    if not result.sessions:
        for f in failures:
            console.print(f"[red]failed[/]: {f.session} {f.capture}: {f.reason}")
        console.print("[red]nothing to check[/]: no session could be analysed")
        return EXIT_NOTHING
    wall = time.perf_counter() - t0
    summary = (f"{len(result.sessions)} sessions, {result.n_captures} captures "
               f"({result.n_captures_cached} from the cache), {result.n_sfm} SfM runs "
               f"({result.n_sfm_cached} from the cache), {len(failures)} failures, "
               f"{wall:.1f} s to plan and analyse")
    page = write_report(to_session_checks(result.sessions), out)
    dataset = write_dataset_report(result.sessions, failures, notes, out, summary)
    print(markdown_table(table_rows(to_session_checks(result.sessions))))
    for f in failures:
        console.print(f"[red]failed[/]: {f.session} {f.capture or ''}: {f.reason}")
    console.print(summary)
    console.print(f"report: [bold]{dataset}[/] (per session: {page})")
    if models is not None and any(m.model_dir for s in result.sessions for m in s.methods):
        console.print(f"COLMAP models: {models}/<session>/<method>/sparse/0")
    return EXIT_OK
