"""Running ``check`` over a dataset: capture tasks, then SfM tasks per session, on a Dask
cluster or in-process; results gathered into
:class:`~acquisition.check.dataset_report.SessionOutcome`.

:func:`run_serial` runs every task of the session plans (:mod:`acquisition.check.plan`) here,
one after another (``--workers 0``); :func:`run_distributed` runs them on a
``distributed.Client``: capture tasks as they fit, then it submits a session's SfM tasks (one
per method) as soon as its captures are done, with priority, so finished sessions free their
workers' memory early. Both paths call the same task functions in the same order per session,
so they give the same results. A task lost with a killed worker is re-run by Dask (its future
stays the same, so nothing is counted twice); a task that still fails is reported as a
failure of that capture or method and the run goes on.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acquisition.check.dataset_report import Failure, SessionOutcome
from acquisition.check.plan import SessionPlan
from acquisition.check.tasks import (
    CaptureJob,
    SfmJob,
    SfmTaskResult,
    capture_task,
    load_cached_sfm,
    options_dict,
    sfm_task,
)
from rlff.sfm import SfmOptions

FAILED = ("error", "cancelled")  #: future states of a task that will not deliver a result
ProgressFn = Callable[[str, str], None]  #: (kind "capture" | "session", session name)


@dataclass(frozen=True)
class CheckSettings:
    """What ``check`` computes. ``rlff_mode`` and ``refracted`` are feature settings (in the
    capture cache key; ``refracted`` None: each session's recorded
    ``quality.rlff_refracted``, as :func:`acquisition.check.report.check_session`); the methods,
    SfM ``options`` and ``seeds`` only in the SfM key, so changing them reuses every analysed
    capture."""

    methods: tuple[str, ...]
    rlff_mode: str = "fast"
    refracted: str | None = None
    options: SfmOptions = SfmOptions(init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                                     abs_pose_min_num_inliers=15)
    seeds: int = 3

    def refracted_for(self, plan: SessionPlan) -> str:
        """The refracted mode used on ``plan``'s session."""
        return self.refracted or plan.refracted


@dataclass
class DatasetRun:
    """What a run produced: outcomes of checked sessions, failures, counts and timings."""

    sessions: list[SessionOutcome] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)
    n_captures: int = 0
    n_captures_cached: int = 0
    n_sfm: int = 0
    n_sfm_cached: int = 0
    capture_worker_s: float = 0.0
    sfm_worker_s: float = 0.0
    wall_s: float = 0.0


def capture_jobs(plan: SessionPlan, settings: CheckSettings) -> list[CaptureJob]:
    """One job per planned capture of the session."""
    return [CaptureJob(plan.name, str(plan.path), c.label, c.attachment, c.offset,
                       c.lfr_sha256, plan.calibration_offset, plan.calibration_sha256,
                       settings.methods, settings.rlff_mode, settings.refracted_for(plan),
                       (c.pose_index, c.attempt, c.role), plan.camera_calibration_offset,
                       plan.camera_calibration_sha256)
            for c in plan.captures]


def sfm_jobs(plan: SessionPlan, settings: CheckSettings, models_dir: Path | None
             ) -> list[SfmJob]:
    """One job per method; the COLMAP project of each goes to ``models_dir/<session>/<method>``."""
    opts = options_dict(settings.options)
    return [SfmJob(plan.name, m, settings.refracted_for(plan), opts,
                   str(models_dir / plan.name / m) if models_dir is not None else "",
                   settings.seeds, plan.limits)
            for m in settings.methods]


def collect(plan: SessionPlan, results: list[SfmTaskResult], run: DatasetRun,
            models_dir: Path | None, lost: dict[str, str]) -> None:
    """Fold one session's SfM results (in method order) into ``run``."""
    # the captures used are the same for every method; take them from one that ran
    first = next((r for r in results if r.outcome is not None), results[0])
    run.n_captures += len(first.capture_errors) + len(first.labels) + len(lost)
    run.n_captures_cached += first.captures_cached
    run.capture_worker_s += first.captures_worker_s
    errors = {**lost, **first.capture_errors}
    for label, reason in sorted(errors.items()):
        run.failures.append(Failure(plan.name, label, reason))
    warnings = [f"{label}: {w}" for label, w in sorted(first.capture_warnings.items())]
    methods = []
    for r in results:
        run.n_sfm += 1
        run.n_sfm_cached += r.cached
        run.sfm_worker_s += r.worker_s
        if r.outcome is None:
            run.failures.append(Failure(plan.name, "", f"{r.method}: {r.error}"))
            continue
        if models_dir is not None and (models_dir / plan.name / r.method).is_dir():
            r.outcome.model_dir = f"{models_dir.name}/{plan.name}/{r.method}"
        methods.append(r.outcome)
    pose_of = {c.label: c.pose for c in plan.captures}
    if methods:
        run.sessions.append(SessionOutcome(
            plan.name, str(plan.path), first.labels,
            [pose_of[x].translation_m.tolist() for x in first.labels],
            first.refracted_fraction, methods, warnings, plan.online_verdict, plan.limits))


def cached_session(plan: SessionPlan, settings: CheckSettings, cache_root: str | None,
                   read_cache: bool, models_dir: Path | None) -> list[SfmTaskResult] | None:
    """Every method's result of a session analysed before with these settings (read from the
    cache here, no task), or None when one is missing."""
    if not cache_root or not read_cache:
        return None
    keys = [j.key for j in capture_jobs(plan, settings)]
    poses = [c.arm_pose for c in plan.captures]
    ids = [(c.pose_index, c.attempt, c.role) for c in plan.captures]
    results = []
    for job in sfm_jobs(plan, settings, models_dir):
        r = load_cached_sfm(job, keys, poses, ids, cache_root)
        if r is None:
            return None
        results.append(r)
    return results


def _collect_cached(plan: SessionPlan, results: list[SfmTaskResult], run: DatasetRun,
                    models_dir: Path | None, progress: ProgressFn | None) -> None:
    collect(plan, results, run, models_dir, {})
    if progress:
        for _ in plan.captures:
            progress("capture", plan.name)
        progress("session", plan.name)


def _finish(run: DatasetRun, plans: list[SessionPlan], t0: float) -> DatasetRun:
    """Sessions and failures in plan order (the same whatever order tasks finished in)."""
    order = {p.name: n for n, p in enumerate(plans)}
    run.sessions.sort(key=lambda s: order[s.name])
    run.failures.sort(key=lambda f: (order.get(f.session, -1), f.capture, f.reason))
    run.wall_s = time.perf_counter() - t0
    return run


def run_serial(plans: list[SessionPlan], settings: CheckSettings, cache_root: str | None,
               read_cache: bool, models_dir: Path | None,
               progress: ProgressFn | None = None,
               capture_fn: Callable[..., Any] = capture_task) -> DatasetRun:
    """Every task in this process, session by session (blocks for the whole run).

    ``capture_fn`` replaces :func:`capture_task` (same signature; for fault injection)."""
    run, t0 = DatasetRun(), time.perf_counter()
    for plan in plans:
        cached = cached_session(plan, settings, cache_root, read_cache, models_dir)
        if cached is not None:
            _collect_cached(plan, cached, run, models_dir, progress)
            continue
        captures = []
        for job in capture_jobs(plan, settings):
            captures.append(capture_fn(job, cache_root, read_cache))
            if progress:
                progress("capture", plan.name)
        poses = [c.arm_pose for c in plan.captures]
        results = [sfm_task(j, captures, poses, cache_root, read_cache)
                   for j in sfm_jobs(plan, settings, models_dir)]
        collect(plan, results, run, models_dir, {})
        if progress:
            progress("session", plan.name)
    return _finish(run, plans, t0)


def run_distributed(client: Any, plans: list[SessionPlan], settings: CheckSettings,
                    cache_root: str | None, read_cache: bool, models_dir: Path | None,
                    progress: ProgressFn | None = None, retries: int = 2,
                    capture_fn: Callable[..., Any] = capture_task) -> DatasetRun:
    """The same tasks on a ``distributed.Client`` (blocks until all are done).

    Capture results stay on the workers and go straight to the SfM tasks; only the (small)
    SfM results come back here. KeyboardInterrupt cancels what is left and is re-raised.
    """
    from distributed import as_completed

    run, t0 = DatasetRun(), time.perf_counter()
    token = uuid.uuid4().hex[:8]
    lost_keys: set[str] = set()  # capture tasks that failed for good
    order = {p.name: n for n, p in enumerate(plans)}
    pending: dict[str, tuple[SessionPlan, list[Any], dict[str, str]]] = {}
    owner: dict[str, str] = {}  # future key -> session
    kinds: dict[str, str] = {}
    sfm_of: dict[str, list[Any]] = {}
    futures = []
    n_plans = len(plans)
    for n, plan in enumerate(plans):
        cached = cached_session(plan, settings, cache_root, read_cache, models_dir)
        if cached is not None:  # nothing to run
            _collect_cached(plan, cached, run, models_dir, progress)
            continue
        jobs = capture_jobs(plan, settings)
        futs = [client.submit(capture_fn, j, cache_root, read_cache, pure=False,
                              retries=retries, priority=n_plans - n,
                              key=f"capture-{token}-{n}-{j.label}")
                for j in jobs]
        pending[plan.name] = (plan, futs, {})
        for f in futs:
            owner[f.key], kinds[f.key] = plan.name, "capture"
        futures += futs
    remaining = {name: len(v[1]) for name, v in pending.items()}
    done = as_completed(futures, with_results=False)
    try:
        for fut in done:
            name = owner[fut.key]
            plan, capture_futs, lost = pending[name]
            if kinds[fut.key] == "capture":
                if fut.status in FAILED:  # e.g. KilledWorker: it killed workers too often
                    label = plan.captures[capture_futs.index(fut)].label
                    lost_keys.add(fut.key)
                    lost[label] = f"task failed: {type(fut.exception()).__name__}: " \
                                  f"{fut.exception()}"
                if progress:
                    progress("capture", name)
                remaining[name] -= 1
                if remaining[name] == 0:
                    ok = [(f, c.arm_pose) for f, c in zip(capture_futs, plan.captures,
                                                           strict=True) if f.key not in lost_keys]
                    sfm = [client.submit(sfm_task, j, [f for f, _ in ok], [p for _, p in ok],
                                         cache_root, read_cache, pure=False, retries=retries,
                                         priority=10 * n_plans,
                                         key=f"sfm-{token}-{order[name]}-{j.method}")
                           for j in sfm_jobs(plan, settings, models_dir)]
                    sfm_of[name] = sfm
                    for f in sfm:
                        owner[f.key], kinds[f.key] = name, "sfm"
                        done.add(f)
                    remaining[name] = len(sfm)
            else:
                remaining[name] -= 1
                if remaining[name] == 0:
                    results = []
                    for f, j in zip(sfm_of[name], sfm_jobs(plan, settings, None), strict=True):
                        if f.status not in FAILED:
                            results.append(f.result())
                        else:
                            results.append(SfmTaskResult(name, j.method, None, error=(
                                f"task failed: {type(f.exception()).__name__}")))
                    collect(plan, results, run, models_dir, lost)
                    for f in capture_futs + sfm_of.pop(name):
                        f.release()
                    if progress:
                        progress("session", name)
    except KeyboardInterrupt:
        client.cancel([f for f in futures] + [f for v in sfm_of.values() for f in v])
        raise
    return _finish(run, plans, t0)
