"""``check`` over a dataset: serial vs Dask identical, cache reuse, duplicates, COLMAP export,
and faults (a failing capture, a worker killed mid-task, Ctrl-C)."""

from __future__ import annotations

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

from acquisition import batch_tasks
from acquisition.batch import CheckSettings, DatasetRun, run_distributed, run_serial
from acquisition.batch_plan import find_duplicates, plan_session, session_paths
from tests.batch_fixtures import make_sessions
from tests.conftest import REPO_ROOT

pytestmark = pytest.mark.timeout(180)  # each test takes seconds; a hang fails, not blocks
METHODS = ("sift-mono", "rlff-mono")
SETTINGS = CheckSettings(METHODS)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two small sessions of 5 captures and a .recovered copy of the first."""
    d = tmp_path_factory.mktemp("dataset")
    first, _ = make_sessions(d, 2, n_poses=5)
    shutil.copy(first, first.with_name(first.stem + ".recovered.mcap"))
    return d


@pytest.fixture(scope="module")
def cluster():
    from acquisition.batch_cluster import local_cluster

    c = local_cluster(2, memory_limit=2 * 2**30)
    yield c
    c.close()


def plans_of(folder: Path):
    return find_duplicates([plan_session(p) for p in session_paths([folder])])


def as_json(run: DatasetRun) -> str:
    """Everything a run reports except timings and cache counts."""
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
    from acquisition.report import check_session

    plans = plans_of(dataset)
    serial = run_serial(plans, SETTINGS, None, True, tmp_path / "m0")
    dist = run_distributed(cluster.client, plans, SETTINGS, None, True, tmp_path / "m2")
    assert as_json(serial).replace('"m0/', '"m/') == as_json(dist).replace('"m2/', '"m/')
    assert serial.n_captures == dist.n_captures == 10 and not serial.failures
    today = check_session(plans[0].path, METHODS)
    for old, new in zip(today.methods, serial.sessions[0].methods, strict=True):
        assert (old.method, old.converged, old.n_registered) == (
            new.method, new.converged, new.n_registered)
        np.testing.assert_equal([old.trajectory_error_mm, old.n_points3d, old.precision],
                                [new.trajectory_error_mm, new.n_points3d, new.precision])
    assert today.refracted_fraction == serial.sessions[0].refracted_fraction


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

    from acquisition.batch_cluster import local_cluster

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
                 "--cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"running on scheduler {address}" in err and "counted once" in err
    assert (tmp_path / "rep" / "dataset.html").is_file()
    assert (tmp_path / "rep" / "index.html").is_file()
    assert list((tmp_path / "rep" / "colmap").glob("*/sift-mono/sparse/0/images.bin"))
    assert cluster.n_workers() == 2  # connecting and disconnecting left the cluster running
    # the same command again: plans and results are cached, so no scheduler is even needed
    code = main(["check", str(dataset), "--scheduler", "tcp://127.0.0.1:9", "--methods",
                 "sift-mono", "--cache-dir", str(tmp_path / "cache"), "--out",
                 str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert code == 0 and "every result is in the cache: no cluster started" in err, err
    assert "(10 from the cache)" in err
