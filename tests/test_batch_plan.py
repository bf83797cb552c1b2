"""What ``check`` analyses: paths, folders and globs; session plans; duplicates counted once."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquisition.batch_plan import (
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

    from acquisition.batch_plan import load_plan, store_plan
    from acquisition.results_cache import ResultsCache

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
