"""The on-line model's work per capture is bounded (issue: long sessions).

Counted, not timed: how many earlier captures each new one is matched with, whether a global
refinement ran inside a capture's registration, how many global refinements a session
needs. The earlier full re-map method is run on the same captures to show that the counts
do grow there (the assertions can fail).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlff.geometry import Pose
from rlff.metrics import trajectory_error
from rlff.sfm import IncrementalSfM, OnlineOptions, SfmOptions, frame_features
from tests.test_sfm import Scene, make_lf

N = 26
WINDOW, NEIGHBOURS = 4, 2
OPTIONS = SfmOptions(seed=0, init_min_tri_angle_deg=1.0)


def sweep(n: int, back: bool = False) -> list[Pose]:
    """Sideways captures (R = I) weaving 5 mm either side of a line, out and, with
    ``back``, half of the way back 2 cm beside the outward path (so the last ones see what
    earlier ones saw)."""
    xs = list(np.linspace(-0.12, 0.12, n))
    ys = [0.005 * math.sin(0.5 * i) for i in range(n)]
    if back:
        xs, ys = xs + xs[::-1][: n // 2], ys + [0.02] * (n // 2)
    return [Pose(np.array([x, y, 0.0]), np.eye(3)) for x, y in zip(xs, ys, strict=True)]


def run(method: str, poses: list[Pose], inline_global: bool = False,
        refine_when_idle: bool = True, features: str = "rlff-mono", arm: bool = True):
    lf, scene = make_lf(), Scene(seed=6)
    online = OnlineOptions(method, WINDOW, NEIGHBOURS, inline_global=inline_global,
                           inline_global_below=10)
    with IncrementalSfM(OPTIONS, online=online) as sfm:
        statuses, idle_refinements = [], 0
        for p in poses:
            statuses.append(sfm.add_view(frame_features(lf, features, scene.rlff(p)),
                                         p if arm else None))
            if refine_when_idle and sfm.refine_if_due() > 0:
                idle_refinements += 1
        before_final = sfm.n_global_refinements
        final_s = sfm.refine()
        traj = [sfm.world_from_central(i) for i in range(len(poses))]
        pairs = set(sfm.pair_stats)
        frames = [f.image_ids for f in sfm.frames]
    return statuses, idle_refinements, before_final, final_s, traj, pairs, frames


def test_bounded_method_matches_each_capture_with_a_bounded_set():
    statuses, *_, traj, _, _ = run("bounded", sweep(N))
    assert [s.n_matched_captures for s in statuses] == \
        [min(i, WINDOW + NEIGHBOURS) for i in range(N)]
    assert all(s.registered for s in statuses[5:])  # once the initial pair's baseline is there
    assert all(p is not None for p in traj)


def test_bounded_method_on_a_stereo_rig():
    """Two images per capture (a rig): both registered with the capture, metric poses."""
    statuses, _, _, _, traj, _, frames = run("bounded", sweep(16), features="rlff-stereo")
    assert all(len(ids) == 2 for ids in frames)
    assert all(s.registered for s in statuses[5:])
    t_mm, r_deg = trajectory_error(traj, sweep(16))
    assert t_mm < 0.1 and r_deg < 0.01


def test_full_remap_method_matches_with_every_capture():
    """The unbounded earlier method: the same count grows with the session."""
    statuses, *_ = run("remap", sweep(12))
    assert [s.n_matched_captures for s in statuses] == list(range(12))
    assert statuses[-1].n_matched_captures > WINDOW + NEIGHBOURS


def test_no_capture_waits_for_a_global_refinement_once_the_model_is_grown():
    statuses, idle, before_final, final_s, traj, *_ = run("bounded", sweep(N))
    grown = [s for s in statuses if s.model_n_frames >= 10]
    assert len(grown) > 10
    assert all(s.global_refinement_s == 0.0 for s in grown)  # none inside add_view
    # by growth: 10 % more registered captures each time, so few over the session
    assert 1 <= idle <= math.ceil(math.log(N / 10) / math.log(1.1)) + 1
    assert before_final >= idle and final_s > 0
    t_mm, r_deg = trajectory_error(traj, sweep(N))
    assert t_mm < 0.5 and r_deg < 0.05


def test_inline_global_refinement_runs_inside_add_view():
    statuses, idle, *_ = run("bounded", sweep(N), inline_global=True)
    assert idle == 0  # nothing left for the caller
    assert any(s.global_refinement_s > 0 for s in statuses if s.model_n_frames >= 10)


def test_returning_path_is_matched_with_the_nearest_earlier_captures():
    poses = sweep(20, back=True)  # 20 out, 10 back
    statuses, _, _, _, traj, pairs, frames = run("bounded", poses)
    last = len(poses) - 1  # back near capture 10, 1 cm aside: far from the newest in time
    nearest = sorted(range(last - WINDOW), key=lambda i: float(np.linalg.norm(
        poses[i].translation_m - poses[last].translation_m)))[:NEIGHBOURS]
    for i in nearest:
        assert (frames[i][0], frames[last][0]) in pairs
    assert all(s.registered for s in statuses[5:])
    assert all(p is not None for p in traj)


def test_without_arm_poses_neighbours_come_from_the_model():
    """No arm pose to go by: the older captures matched are those sharing most points with
    the newest registered one; still a bounded set, and the path still registers."""
    poses = sweep(20, back=True)
    statuses, _, _, _, traj, pairs, frames = run("bounded", poses, arm=False)
    assert max(s.n_matched_captures for s in statuses) <= WINDOW + NEIGHBOURS
    assert all(s.registered for s in statuses[5:])
    last = len(poses) - 1
    older = [i for i in range(last - WINDOW) if (frames[i][0], frames[last][0]) in pairs]
    assert len(older) == NEIGHBOURS  # co-visible older captures were found and matched
    t_mm, r_deg = trajectory_error(traj, poses)
    assert t_mm < 0.5 and r_deg < 0.05


def test_online_options_reject_bad_values():
    with pytest.raises(ValueError, match="unknown on-line SfM method 'fast'"):
        OnlineOptions("fast")
    with pytest.raises(ValueError, match="window_captures must be >= 1"):
        OnlineOptions(window_captures=0)
    with pytest.raises(ValueError, match="global_growth_ratio must be > 1"):
        OnlineOptions(global_growth_ratio=1.0)


# ---- the on-line check of a session with the fakes ------------------------------------------
def test_quality_check_refines_only_when_idle_and_records_it(make_sim_config, tmp_path):
    from acquisition.quality.check import quality_plan_for
    from acquisition.session import SessionRuntime, run_session
    from drivers.clock import ManualClock
    from rlff import session as sf
    from tests.test_quality_geometry import QUALITY, SCENE

    n_poses = 26
    cfg = make_sim_config(
        arm={"tool_offset": {"xyz_m": [0.0, 0.0, 0.08]}},
        camera={"type": "sim", "exposure_latency_s": 0.01},
        trajectory={"type": "linear", "start_m": [0.4, -0.13, 0.6], "length_m": 0.25,
                    "n_poses": n_poses},
        scene=SCENE, quality=QUALITY)
    plan = quality_plan_for(cfg)
    assert plan is not None
    checkers = []
    start = plan.start

    def keep(*args, **kwargs):
        checkers.append(start(*args, **kwargs))
        return checkers[-1]

    plan.start = keep  # type: ignore[method-assign]
    outcome = run_session(cfg, runtime=SessionRuntime(clock=ManualClock(), quality=plan))
    assert outcome.result.status == "complete", outcome.result.message
    s = sf.read_session(outcome.path)
    per_capture = [q for q in s.quality if q["pose_index"] >= 0]
    final = s.quality[-1]
    assert len(per_capture) == n_poses and final["final"]
    window = cfg.quality.sfm_window_captures + cfg.quality.sfm_neighbour_captures
    assert [q["matched_captures"] for q in per_capture] == \
        [min(i, window) for i in range(n_poses)]
    refinements = checkers[0].refinements
    assert refinements, "the model grew past 20 captures: a global refinement was due"
    assert all(r.queued_at_start == 0 for r in refinements)  # only while the check is idle
    assert all(r.model_n_frames >= 20 for r in refinements)  # younger ones run inline
    assert final["sfm_online"] == "bounded"
    assert final["n_global_refinements"] == len(refinements)
    assert final["global_refinement_s"] > 0  # the end-of-session one, recorded
    assert final["captures_waited_for_refinement"] == sum(r.queued_at_end for r in refinements)
    assert final["session_verdict"] == "good", final["reason"]
