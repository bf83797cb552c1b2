"""``rlff-capture check`` arguments and where it runs: local, a scheduler, SLURM / PBS."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquisition.check.cluster import (
    ClusterError,
    ClusterOptions,
    connect,
    machine_workers,
    make_jobqueue_cluster,
)
from acquisition.cli import build_parser, main


def test_parser_takes_several_paths_and_the_cluster_options() -> None:
    args = build_parser().parse_args(["check", "a.mcap", "sessions/", "x/*.mcap",
                                      "--workers", "2", "--no-cache", "--cluster", "slurm",
                                      "--cluster-jobs", "3", "--cluster-extra=--gres=x"])
    assert args.sessions == [Path("a.mcap"), Path("sessions/"), Path("x/*.mcap")]
    assert (args.workers, args.no_cache, args.cluster, args.cluster_jobs) == (2, True,
                                                                              "slurm", 3)
    assert args.cluster_extra == ["--gres=x"]


def test_nothing_to_check_is_exit_4_with_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    assert main(["check", str(tmp_path / "empty"), "--workers", "0"]) == 4
    err = capsys.readouterr().err
    assert "no .mcap session files" in err and "Traceback" not in err


def test_scheduler_and_cluster_together_are_refused(tmp_path: Path, capsys) -> None:
    (tmp_path / "s.mcap").write_bytes(b"")
    code = main(["check", str(tmp_path / "s.mcap"), "--scheduler", "tcp://127.0.0.1:1",
                 "--cluster", "slurm", "--cache-dir", str(tmp_path / "c")])
    assert code == 2 and "either --scheduler or --cluster" in capsys.readouterr().err


def test_unreachable_scheduler_is_a_clear_error() -> None:
    with pytest.raises(ClusterError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        connect("tcp://127.0.0.1:9", timeout_s=1.0)


@pytest.mark.parametrize("kind, directive", [("slurm", "#SBATCH"), ("pbs", "#PBS")])
def test_jobqueue_job_script_carries_the_options(kind: str, directive: str) -> None:
    cluster = make_jobqueue_cluster(ClusterOptions(kind, cores=8, processes=8, memory="32GB",
                                                   queue="short", walltime="02:00:00"))
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert directive in script and "short" in script and "02:00:00" in script
    assert "--nworkers 8" in script and "--nthreads 1" in script
    assert "export OMP_NUM_THREADS=1" in script


def test_unknown_cluster_kind_is_refused() -> None:
    with pytest.raises(ClusterError, match="unknown cluster kind"):
        make_jobqueue_cluster(ClusterOptions("lsf"))


def test_local_cluster_is_sized_by_cores_and_memory() -> None:
    assert 1 <= machine_workers() <= (__import__("os").cpu_count() or 1)
    assert machine_workers(memory_per_worker=2**60) == 1  # never zero
