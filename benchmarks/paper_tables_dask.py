"""``bench_paper_tables.py --workers N``: the same simulated sequences recorded as session files
(the simulated arm and camera through the orchestrator, one task per sequence) and analysed
through ``check``'s machinery (:mod:`acquisition.check.engine`: capture tasks, SfM tasks, the
results cache), on N local Dask workers (0: in-process). Tables I and II come from
:mod:`acquisition.check.dataset_report` (mean ± sd over sequences).

The captures are rendered by the simulated camera of a session (its own noise stream), so the
figures are close to, not identical with, the in-memory path of ``bench_paper_tables.py``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from acquisition.check.cluster import local_cluster
from acquisition.check.dataset_report import TABLE1, TABLE2, markdown, table_one, table_two
from acquisition.check.engine import CheckSettings, run_distributed, run_serial
from acquisition.check.plan import find_duplicates, plan_session, session_paths
from rlff.sfm import METHODS


def record_sequence(obj_spec: list[dict[str, Any]], poses_ur: list[list[float]], seed: int,
                    name: str, out_dir: str) -> str:
    """Record one sequence as a simulated session (blocks: rendering); returns its path."""
    from acquisition.config import parse_config
    from acquisition.session import SessionRuntime, run_session
    from drivers.clock import ManualClock
    from tests.conftest import sim_config

    cfg = sim_config(Path(out_dir), session={"name": name, "output_dir": out_dir},
                     trajectory=None, scene=None)
    cfg["trajectory"] = {"type": "waypoints", "poses_ur": poses_ur}
    cfg["scene"] = {
        "seed": seed, "refractive_objects": obj_spec,
        "planes": [{"center_m": [0.4, 0.0, 0.0], "size_m": [1.2, 1.2],
                    "texture": {"kind": "blobs", "feature_size_m": 0.02}}],
        "lenslet": {"width_px": 960, "height_px": 672, "focal_length_m": 1.87e-3,
                    "calibration_steps": [[0, 0]], "lens_pitch_m": 1e-5,
                    "mla_distance_m": 2.03e-5}}
    outcome = run_session(parse_config(cfg), runtime=SessionRuntime(
        out_dir=Path(out_dir), clock=ManualClock()))
    return str(outcome.path)


def run(seqs: list[tuple[str, str]], objects: dict[str, Any], poses: Any, n_captures: int,
        workers: int, refracted: str, sessions_dir: Path, seeds: int = 3) -> None:
    """Record (when ``sessions_dir`` has no sessions yet) and check with ``seeds`` mapper seeds
    per method; prints Tables I and II."""
    t0 = time.perf_counter()
    cluster = local_cluster(workers) if workers > 0 else None
    try:
        if not list(sessions_dir.glob("*.mcap")):
            sessions_dir.mkdir(parents=True, exist_ok=True)
            jobs = [(objects[o], [[*p.translation_m.tolist(), math.pi, 0.0, 0.0]
                                  for p in poses(m, n_captures)], k + 1, f"{o}_{m}",
                     str(sessions_dir)) for k, (o, m) in enumerate(seqs)]
            if cluster is not None:
                futs = [cluster.client.submit(record_sequence, *j, pure=False) for j in jobs]
                cluster.client.gather(futs)
            else:
                for j in jobs:
                    record_sequence(*j)
            print(f"recorded {len(jobs)} sequences in {time.perf_counter() - t0:.0f} s "
                  f"into {sessions_dir}", flush=True)
        plans = find_duplicates([plan_session(p) for p in session_paths([sessions_dir])])
        settings = CheckSettings(METHODS, refracted=refracted, seeds=seeds)
        t1 = time.perf_counter()
        if cluster is None:
            result = run_serial(plans, settings, None, True, None)
        else:
            result = run_distributed(cluster.client, plans, settings, None, True, None)
    finally:
        if cluster is not None:
            cluster.close()
    where = f"{workers} workers" if workers else "in-process"
    print(f"\n{len(result.sessions)} sequences x {n_captures} captures checked in "
          f"{time.perf_counter() - t1:.0f} s ({where}); {len(result.failures)} failures\n")
    print("Table I (mean ± sd over sequences)")
    print(markdown(table_one(result.sessions), ("method", "passed", "verdict_good", *TABLE1)))
    print("Table II: relative trajectory error, converged sequences (mean ± sd)")
    print(markdown(table_two(result.sessions), ("method", "n_converged", *TABLE2)))
    for f in result.failures:
        print(f"failed: {f.session} {f.capture}: {f.reason}")
