"""``check`` over a dataset: serial vs Dask identical, cache reuse, duplicates, COLMAP export,
and faults (a failing capture, a worker killed mid-task, Ctrl-C)."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from acquisition.check import tasks as batch_tasks
from acquisition.check.engine import (
    CheckSettings,
    DatasetRun,
    capture_jobs,
    run_distributed,
    run_serial,
)
from acquisition.check.plan import find_duplicates, plan_session, session_paths
from tests.batch_fixtures import make_sessions
from tests.conftest import REPO_ROOT

pytestmark = pytest.mark.timeout(180)  # each test takes seconds; a hang fails, not blocks
METHODS = ("sift-mono", "rlff-mono")
RECORDED_QUALITY = {"rlff_refracted": "ends", "max_pose_residual_mm": 4.0}
SEEDS = 2  #: mapper seeds per method (the spread and runs_converged need two)
SETTINGS = CheckSettings(METHODS, seeds=SEEDS)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two small sessions of 5 captures and a .recovered copy of the first; the second's
    on-line check was configured with other refracted handling and limits than the default."""
    d = tmp_path_factory.mktemp("dataset")
    # 960 x 672: large enough that SfM registers every capture (residuals are compared)
    first, _ = make_sessions(d, 2, n_poses=5, lenslet_px=(960, 672),
                             quality={1: RECORDED_QUALITY})
    shutil.copy(first, first.with_name(first.stem + ".recovered.mcap"))
    return d


@pytest.fixture(scope="module")
def cluster():
    from acquisition.check.cluster import local_cluster

    c = local_cluster(2, memory_limit=2 * 2**30)
    yield c
    c.close()


def plans_of(folder: Path):
    return find_duplicates([plan_session(p) for p in session_paths([folder])])


def as_json(run: object) -> str:
    """Everything a run (or one record) reports except timings and cache counts."""
    if not isinstance(run, DatasetRun):
        return json.dumps(dataclasses.asdict(run), sort_keys=True)  # type: ignore[arg-type]
    return json.dumps({"sessions": [dataclasses.asdict(s) for s in run.sessions],
                       "failures": [dataclasses.asdict(f) for f in run.failures]},
                      sort_keys=True)


def test_duplicates_counted_once(dataset: Path) -> None:
    plans = [plan_session(p) for p in session_paths([dataset])]
    kept = find_duplicates(plans)
    assert len(plans) == 3 and len(kept) == 2
    assert sum(bool(p.duplicate_of) for p in plans) == 1
    assert all(".recovered" not in p.name for p in kept)


def test_two_workers_give_the_serial_results_and_todays_check(dataset: Path, cluster,
                                                              tmp_path: Path) -> None:
    from acquisition.check.report import check_session

    plans = plans_of(dataset)
    serial = run_serial(plans, SETTINGS, None, True, tmp_path / "m0")
    dist = run_distributed(cluster.client, plans, SETTINGS, None, True, tmp_path / "m2")
    assert as_json(serial).replace('"m0/', '"m/') == as_json(dist).replace('"m2/', '"m/')
    assert serial.n_captures == dist.n_captures == 10 and not serial.failures
    assert [p.refracted for p in plans] == ["drop", "ends"]  # as each session recorded
    assert plans[1].limits.max_pose_residual_mm == 4.0
    assert {j.refracted for p in plans for j in capture_jobs(p, dataclasses.replace(
        SETTINGS, refracted="observed"))} == {"observed"}  # --refracted overrides
    today = check_session(plans[1].path, METHODS, seeds=SEEDS)  # its recorded "ends"
    batch = serial.sessions[1]
    for old, new in zip(today.methods, batch.methods, strict=True):
        # every field, verdicts and the seeds' spread included (JSON: nan equals nan)
        assert as_json(dataclasses.replace(new, model_dir="")) == as_json(old)
        assert old.runs_converged.endswith(f"/{SEEDS}") and old.verdict.startswith(
            "session verdict:")
        assert len(old.verdicts) == old.n_images
    judged = [v["residual_mm"] for m in batch.methods for v in m.verdicts if "residual_mm" in v]
    assert len(judged) >= 5  # the comparison covers real residuals, not only "unregistered"
    assert today.refracted_fraction == batch.refracted_fraction
    assert (today.online_verdict, today.limits) == (batch.online_verdict, batch.limits)
    assert today.online_verdict == plans[1].online_verdict


def test_colmap_export_opens_in_pycolmap_with_its_images(dataset: Path, tmp_path: Path) -> None:
    run = run_serial(plans_of(dataset), SETTINGS, None, True, tmp_path / "colmap")
    exported = [(s, m) for s in run.sessions for m in s.methods if m.model_dir]
    assert exported, "no reconstruction to export"
    for s, m in exported:
        project = tmp_path / m.model_dir
        rec = pycolmap.Reconstruction(str(project / "sparse" / "0"))
        assert rec.num_reg_images() >= m.n_registered >= 2
        for image in rec.images.values():
            assert image.name.endswith("_central.png")
            assert image.name.split("_central")[0] in s.labels
            assert (project / "images" / image.name).stat().st_size > 1000


def test_rerun_reads_the_cache_and_sfm_only_change_decodes_nothing(
        dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    plans, cache = plans_of(dataset), str(tmp_path / "cache")
    first = run_serial(plans, SETTINGS, cache, True, None)
    assert first.n_captures_cached == 0 and first.n_sfm_cached == 0

    def no_decoding(*args: object) -> None:
        raise AssertionError("decoded although cached")

    monkeypatch.setattr(batch_tasks, "analyse_lfr", no_decoding)
    again = run_serial(plans, SETTINGS, cache, True, None)
    assert as_json(again) == as_json(first)
    assert again.n_captures_cached == 10 and again.n_sfm_cached == 4
    sfm_changed = dataclasses.replace(SETTINGS, methods=("sift-mono",), options=dataclasses.replace(
        SETTINGS.options, seed=1, init_min_num_inliers=20))
    other = run_serial(plans, sfm_changed, cache, True, None)
    assert other.n_captures_cached == 10 and other.n_sfm_cached == 0 and not other.failures
    assert other.n_sfm == 2
    forced = run_serial(plans[:1], SETTINGS, cache, False, None)  # --no-cache: decodes again
    assert forced.n_captures_cached == 0
    assert sum(bool(f.capture) for f in forced.failures) == 5  # each tried to decode


def test_a_capture_that_cannot_be_analysed_is_a_reported_failure(dataset: Path,
                                                                  tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    shutil.copy(next(dataset.glob("s1_*.mcap")), bad)
    plan = plan_session(bad)
    with bad.open("r+b") as f:  # damage the LFR of one capture inside the session file
        f.seek(plan.captures[2].offset + 4000)
        byte = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte[0] ^ 0xFF]))
    run = run_serial([plan_session(bad)], SETTINGS, None, True, None)
    assert [f.capture for f in run.failures] == [plan.captures[2].label]
    assert "SHA-256" in run.failures[0].reason or "Error" in run.failures[0].reason
    (session,) = run.sessions
    assert len(session.labels) == 4 and plan.captures[2].label not in session.labels


def killing_capture_task(marker_dir, job, cache_root, read_cache):
    """Kills its worker process the first time it sees the third capture of a session."""
    marker = Path(marker_dir) / f"killed-{job.session}"
    if job.label.startswith("pose_0002") and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return batch_tasks.capture_task(job, cache_root, read_cache)


def test_a_worker_killed_mid_task_loses_and_duplicates_nothing(dataset: Path, cluster,
                                                               tmp_path: Path) -> None:
    plans = plans_of(dataset)
    dist = run_distributed(cluster.client, plans, SETTINGS, None, True, None,
                           capture_fn=functools.partial(killing_capture_task, str(tmp_path)))
    assert len(list(tmp_path.glob("killed-*"))) == 2  # a worker died in each session
    serial = run_serial(plans, SETTINGS, None, True, None)
    assert as_json(dist) == as_json(serial)
    assert dist.n_captures == 10 and not dist.failures
    for s in dist.sessions:
        assert len(s.labels) == len(set(s.labels)) == 5


def always_killing_capture_task(job, cache_root, read_cache):
    """A capture that kills every worker that tries it (as one that runs out of memory)."""
    if job.label.startswith("pose_0001"):
        os.kill(os.getpid(), signal.SIGKILL)
    return batch_tasks.capture_task(job, cache_root, read_cache)


def test_a_capture_that_keeps_killing_workers_is_a_reported_failure(dataset: Path) -> None:
    import dask
    import distributed  # noqa: F401 -- loads its config defaults before they are overridden

    from acquisition.check.cluster import local_cluster

    plans = plans_of(dataset)[:1]
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        c = local_cluster(2, memory_limit=2 * 2**30)
    try:
        run = run_distributed(c.client, plans, SETTINGS, None, True, None,
                              capture_fn=always_killing_capture_task)
    finally:
        c.close()
    assert [f.capture for f in run.failures] == ["pose_0001_attempt_1"], run.failures
    assert "KilledWorker" in run.failures[0].reason
    (session,) = run.sessions
    assert len(session.labels) == 4 and "pose_0001_attempt_1" not in session.labels


@pytest.mark.parametrize("workers", ["0", "1"])
def test_ctrl_c_leaves_the_cache_consistent_and_a_rerun_finishes(dataset: Path, tmp_path: Path,
                                                                 workers: str) -> None:
    cache, out = tmp_path / "cache", tmp_path / "report"
    cmd = [sys.executable, "-m", "acquisition.cli", "check", str(dataset), "--workers", workers,
           "--methods", *METHODS, "--cache-dir", str(cache), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(cache.rglob("*.npz")) and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: to every process of the group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "run the same command to continue" in err and "Traceback" not in err
    assert not list(cache.rglob("*.tmp-*"))
    entries = list(cache.rglob("*.npz"))
    assert entries
    for p in entries:  # every entry is complete
        with np.load(p) as z:
            assert "__meta__" in z.files
    done = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert "from the cache" in done.stderr and (out / "dataset.md").is_file()
    assert "counted once" in (out / "dataset.md").read_text()


def test_check_on_a_running_scheduler_writes_the_reports_and_models(dataset: Path, cluster,
                                                                    tmp_path: Path,
                                                                    capsys) -> None:
    from acquisition.cli import main

    address = cluster.client.scheduler.address
    code = main(["check", str(dataset), "--scheduler", address, "--methods", "sift-mono",
                 "--seeds", "2", "--cache-dir", str(tmp_path / "cache"), "--out",
                 str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"running on scheduler {address}" in err and "counted once" in err
    assert (tmp_path / "rep" / "dataset.html").is_file()
    assert (tmp_path / "rep" / "index.html").is_file()
    verdicts = list(csv.DictReader((tmp_path / "rep" / "verdicts.csv").open()))
    assert len(verdicts) == 10 and {v["method"] for v in verdicts} == {"sift-mono"}
    assert all(v["reason"] for v in verdicts)
    metrics = list(csv.DictReader((tmp_path / "rep" / "metrics.csv").open()))
    assert [m["runs_converged"][-2:] for m in metrics] == ["/2", "/2"]
    assert all(m["verdict"].startswith("session verdict:") for m in metrics)
    assert len(list((tmp_path / "rep").glob("residuals_*.png"))) == 2
    assert list((tmp_path / "rep" / "colmap").glob("*/sift-mono/sparse/0/images.bin"))
    assert cluster.n_workers() == 2  # connecting and disconnecting left the cluster running
    # the same command again: plans and results are cached, so no scheduler is even needed
    code = main(["check", str(dataset), "--scheduler", "tcp://127.0.0.1:9", "--methods",
                 "sift-mono", "--seeds", "2", "--cache-dir", str(tmp_path / "cache"), "--out",
                 str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert code == 0 and "every result is in the cache: no cluster started" in err, err
    assert "(10 from the cache)" in err


def test_sfm_cache_key_holds_seeds_refracted_limits_and_capture_roles() -> None:
    from acquisition.quality.verdict import GeometryLimits

    job = batch_tasks.SfmJob("s", "rlff-mono", "drop", {"seed": 0}, "", 3, GeometryLimits())
    args = (["k1", "k2"], [{"p": 1}, {"p": 2}], [(0, 1, "planned"), (1, 1, "planned")])
    base = batch_tasks.sfm_cache_fields(job, *args)
    assert batch_tasks.sfm_cache_fields(job, *args) == base
    for changed in (dataclasses.replace(job, seeds=1), dataclasses.replace(job, refracted="ends"),
                    dataclasses.replace(job, limits=GeometryLimits(max_pose_residual_mm=4.0))):
        assert batch_tasks.sfm_cache_fields(changed, *args) != base
    assert batch_tasks.sfm_cache_fields(job, *args[:2], [(0, 1, "planned"), (1, 2, "recapture")]
                                        ) != base


def test_seeds_below_one_is_a_bad_argument(tmp_path: Path, capsys) -> None:
    from acquisition.cli import main

    assert main(["check", str(tmp_path), "--seeds", "0", "--workers", "0"]) == 2
    assert "--seeds 0" in capsys.readouterr().err
