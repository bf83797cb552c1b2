"""What ``check`` analyses: paths, folders and globs; session plans; duplicates counted once."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquisition.check.plan import (
    CapturePlan,
    DatasetError,
    SessionPlan,
    find_duplicates,
    plan_session,
    session_paths,
    unique_names,
)


def touch(p: Path) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"")
    return p


def test_paths_folders_and_globs_each_once(tmp_path: Path) -> None:
    a, b = touch(tmp_path / "d" / "a.mcap"), touch(tmp_path / "d" / "sub" / "b.mcap")
    c = touch(tmp_path / "c.mcap")
    touch(tmp_path / "d" / "notes.txt")
    assert session_paths([tmp_path / "d"]) == sorted([a.resolve(), b.resolve()])
    assert session_paths([str(tmp_path / "*.mcap"), tmp_path / "d", c]) == sorted(
        p.resolve() for p in (a, b, c))
    with pytest.raises(DatasetError, match="not found"):
        session_paths([tmp_path / "nope.mcap"])
    with pytest.raises(DatasetError, match="no .mcap session files match"):
        session_paths([str(tmp_path / "x*.mcap")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no .mcap session files in"):
        session_paths([tmp_path / "empty"])


def test_unreadable_session_is_a_planned_failure_not_an_exception(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all")
    plan = plan_session(bad)
    assert not plan.checkable and "not an MCAP file" in plan.error


def plan(name: str, hashes: str) -> SessionPlan:
    return SessionPlan(Path(f"/x/{name}.mcap"), name, calibration_sha256="c" * 64, captures=[
        CapturePlan(f"pose_{n:04d}_attempt_1", "a", 0, h * 64, {}) for n, h in enumerate(hashes)])


def test_copies_with_the_same_lfrs_are_counted_once_keeping_the_original() -> None:
    plans = [plan("s-resumed1", "abc"), plan("s", "abc"), plan("s.recovered", "abc"),
             plan("other", "xyz")]
    kept = find_duplicates(plans)
    assert [p.name for p in kept] == ["s", "other"]
    assert plans[0].duplicate_of == plans[2].duplicate_of == "s"
    assert "same LFRs of s; counted once" in plans[0].note


def test_a_partial_session_inside_its_resumed_copy_is_counted_once() -> None:
    partial, resumed = plan("s", "ab"), plan("s-resumed1", "abc")
    assert find_duplicates([partial, resumed]) == [resumed]
    assert partial.duplicate_of == "s-resumed1" and "subset" in partial.note


def test_sessions_sharing_some_captures_are_both_kept() -> None:
    assert len(find_duplicates([plan("a", "ab"), plan("b", "bc")])) == 2


def test_names_made_unique_across_folders() -> None:
    plans = [SessionPlan(Path("/d1/s.mcap"), "s"), SessionPlan(Path("/d2/s.mcap"), "s"),
             SessionPlan(Path("/d2/t.mcap"), "t")]
    unique_names(plans)
    assert [p.name for p in plans] == ["d1_s", "d2_s", "t"]


def test_plans_are_kept_per_exact_file(tmp_path: Path) -> None:
    import os

    from acquisition.check.cache import ResultsCache
    from acquisition.check.plan import load_plan, store_plan

    cache = ResultsCache(tmp_path / "cache")
    f = tmp_path / "bad.mcap"
    f.write_bytes(b"not an mcap at all")
    assert load_plan(f, cache) is None
    store_plan(plan_session(f), cache)
    again = load_plan(f, cache)
    assert again is not None and "not an MCAP file" in again.error and again.path == f
    f.write_bytes(b"not an mcap either!")  # changed: planned again
    os.utime(f, ns=(1, 1))
    assert load_plan(f, cache) is None


@pytest.mark.timeout(300)
def test_plan_carries_the_recorded_online_verdict_refracted_mode_and_limits(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from acquisition.check.report import check_session
    from rlff import session as sf
    from tests.batch_fixtures import make_sessions

    quality = {"rlff_refracted": "observed", "max_pose_residual_deg": 2.5}
    (path,) = make_sessions(tmp_path, 1, n_poses=4, quality={0: quality})
    plan = plan_session(path)
    assert not plan.error and plan.online_verdict == ""  # no on-line check ran
    assert plan.refracted == "observed" and plan.limits.max_pose_residual_deg == 2.5
    assert [(c.pose_index, c.attempt, c.role) for c in plan.captures][:2] == [
        (0, 1, "planned"), (1, 1, "planned")]
    final = {"pose_index": -1, "final": True, "session_verdict": "bad",
             "reason": "pose 2: pose residual 9.0 mm > 5 mm"}
    read = sf.read_session  # as if the on-line check had recorded its end-of-session verdict
    monkeypatch.setattr(sf, "read_session", lambda p: dataclasses.replace(
        read(p), quality=[{"pose_index": 0}, final]))
    plan = plan_session(path)
    assert plan.online_verdict == "bad: pose 2: pose residual 9.0 mm > 5 mm"
    assert check_session(path, ("sift-mono",), seeds=1).online_verdict == plan.online_verdict
