"""Dataset report: mean ± sd over sessions, Tables I and II, per-session table, failures."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from acquisition.check.dataset_report import (
    Failure,
    MethodOutcome,
    SessionOutcome,
    fmt_pm,
    mean_sd,
    table_one,
    table_two,
    write_dataset_report,
)


def outcome(name: str, err_mm: float, converged: bool = True,
            online: str = "") -> SessionOutcome:
    verdict = "session verdict: GOOD (4/4 captures passed)" if converged else \
        "session verdict: BAD (2/4 captures passed): pose 2: not registered in the SfM model"
    m = MethodOutcome("sift-mono", converged, 4, 4 if converged else 2, features_per_image=100.0,
                      precision=0.5, trajectory_error_mm=err_mm, trajectory_error_deg=0.1,
                      trajectory_error_sd_mm=0.25, runs_converged="3/3" if converged else "1/3",
                      verdict=verdict)
    return SessionOutcome(name, f"/x/{name}.mcap", ["a", "b", "c", "d"], [[0, 0, 0]] * 4,
                          [0.1] * 4, [m], online_verdict=online)


def test_mean_sd_ignores_nan_and_needs_two_for_sd() -> None:
    assert mean_sd([1.0, 3.0, math.nan]) == (2.0, math.sqrt(2.0), 2)
    m, sd, n = mean_sd([5.0])
    assert (m, n) == (5.0, 1) and math.isnan(sd)
    assert math.isnan(mean_sd([])[0])
    assert fmt_pm(2.0, 1.41421) == "2 ± 1.4" and fmt_pm(5.0, math.nan) == "5"
    assert fmt_pm(math.nan, 1.0) == "n/a"


def test_tables_over_sessions() -> None:
    sessions = [outcome("a", 2.0), outcome("b", 4.0), outcome("c", 100.0, converged=False)]
    (t1,) = table_one(sessions)
    assert t1["passed"] == "2/3 (67%)" and t1["features_per_image"] == "100 ± 0"
    assert t1["verdict_good"] == "2/3"
    (t2,) = table_two(sessions)  # the unconverged session's error is not averaged in
    assert t2["n_converged"] == "2" and t2["trajectory_error_mm"] == "3 ± 1.4"


def test_report_files_list_sessions_notes_and_failures(tmp_path: Path) -> None:
    page = write_dataset_report([outcome("a", 2.0), outcome("b", 4.0, False, "bad: pose 2")],
                                [Failure("b", "pose_0002_attempt_1", "cannot decode: bad")],
                                ["a.recovered: duplicate of a; counted once"], tmp_path,
                                "2 sessions")
    text = (tmp_path / "dataset.md").read_text()
    assert "## Table I" in text and "## Table II" in text and "counted once" in text
    assert "cannot decode: bad" in text and "cannot decode: bad" in page.read_text()
    rows = list(csv.DictReader((tmp_path / "sessions.csv").open()))
    assert [r["session"] for r in rows] == ["a", "b"] and rows[1]["trajectory_error_mm"] == "4.0"
    assert (rows[1]["runs_converged"], rows[1]["trajectory_error_sd_mm"]) == ("1/3", "0.25")
    assert rows[1]["verdict"].startswith("session verdict: BAD") and "pose 2" in rows[1]["verdict"]
    assert "## Recorded on-line verdicts" in text and "- b: bad: pose 2" in text
    assert "b: bad: pose 2" in page.read_text() and "verdict_good" in text
    fails = list(csv.DictReader((tmp_path / "failures.csv").open()))
    assert fails == [{"session": "b", "capture": "pose_0002_attempt_1",
                      "reason": "cannot decode: bad"}]
