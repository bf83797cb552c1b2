"""Dataset-level report of ``check``: Tables I and II over all sessions (mean ± sd), a
per-session table, duplicates and failures with their reasons.

Files written into the report folder (next to the per-session report of
:mod:`acquisition.check.report` and the COLMAP models under ``colmap/``):

* ``dataset.md`` / ``dataset.html`` — Table I (per method: sessions converged, sessions whose
  geometric verdict is good, and mean ± sd
  over sessions of features, putative and inlier matches per image, putative-match ratio,
  precision, matching score, 3-D points, track length), Table II (relative trajectory error
  in mm and degrees after Sim3 alignment, mean ± sd over converged sessions), the per-session
  table (with each session's spread over mapper seeds and its verdict), the recorded on-line
  verdicts, duplicate sessions counted once, and failures;
* ``sessions.csv`` — one row per session and method; ``failures.csv`` — session, capture,
  reason.
"""

from __future__ import annotations

import csv
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from acquisition.check.report import MethodResult
from acquisition.quality.verdict import GeometryLimits

TABLE1 = ("features_per_image", "putative_per_image", "inliers_per_image",
          "putative_match_ratio", "precision", "matching_score", "n_points3d", "track_length")
TABLE2 = ("trajectory_error_mm", "trajectory_error_deg")
SESSION_COLUMNS = ("session", "method", "converged", "runs_converged", "n_registered",
                   "n_images", *TABLE1, *TABLE2, "trajectory_error_sd_mm", "verdict")


#: one method on one session: the same record as the per-session report's (Tables I / II,
#: the aligned trajectory for the plots, the seeds' spread, the geometric verdict per capture)
MethodOutcome = MethodResult


@dataclass
class SessionOutcome:
    """All methods on one session, the captures used and what went wrong on the way."""

    name: str
    path: str
    labels: list[str]
    arm_m: list[list[float]]
    refracted_fraction: list[float]
    methods: list[MethodOutcome]
    warnings: list[str] = field(default_factory=list)
    online_verdict: str = ""  #: the recorded on-line session verdict, if any
    limits: GeometryLimits = field(default_factory=GeometryLimits)


@dataclass(frozen=True)
class Failure:
    """What could not be analysed: a session (``capture`` empty), a capture or a method."""

    session: str
    capture: str
    reason: str


def mean_sd(values: Sequence[float]) -> tuple[float, float, int]:
    """(mean, sample sd, n) of the finite values; nan where undetermined (sd needs n >= 2)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


def fmt_pm(mean: float, sd: float) -> str:
    """``12.3 ± 1.2`` (3 significant digits); ``n/a`` for nan; no ``±`` without an sd."""
    if not math.isfinite(mean):
        return "n/a"
    return f"{mean:.3g}" if not math.isfinite(sd) else f"{mean:.3g} ± {sd:.2g}"


def _by_method(sessions: Sequence[SessionOutcome]) -> dict[str, list[MethodOutcome]]:
    out: dict[str, list[MethodOutcome]] = {}
    for s in sessions:
        for m in s.methods:
            out.setdefault(m.method, []).append(m)
    return out


def table_one(sessions: Sequence[SessionOutcome]) -> list[dict[str, str]]:
    """Table I rows: method, ``passed`` (k/N (pct) converged), ``verdict_good`` (sessions whose
    geometric verdict is GOOD), then mean ± sd of each TABLE1 column."""
    rows = []
    for method, ms in _by_method(sessions).items():
        k = sum(m.converged for m in ms)
        good = sum(m.verdict.startswith("session verdict: GOOD") for m in ms)
        row = {"method": method, "passed": f"{k}/{len(ms)} ({100 * k / len(ms):.0f}%)",
               "verdict_good": f"{good}/{len(ms)}"}
        for col in TABLE1:
            row[col] = fmt_pm(*mean_sd([getattr(m, col) for m in ms])[:2])
        rows.append(row)
    return rows


def table_two(sessions: Sequence[SessionOutcome]) -> list[dict[str, str]]:
    """Table II rows: trajectory error mean ± sd over the converged sessions of each method."""
    rows = []
    for method, ms in _by_method(sessions).items():
        ok = [m for m in ms if m.converged]
        row = {"method": method, "n_converged": str(len(ok))}
        for col in TABLE2:
            row[col] = fmt_pm(*mean_sd([getattr(m, col) for m in ok])[:2])
        rows.append(row)
    return rows


def session_rows(sessions: Sequence[SessionOutcome]) -> list[dict[str, object]]:
    """One row per session and method with SESSION_COLUMNS."""
    return [{"session": s.name, **{c: getattr(m, c) for c in SESSION_COLUMNS[1:]}}
            for s in sessions for m in s.methods]


def _cell(v: object) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def markdown(rows: Sequence[dict[str, object]], columns: Sequence[str]) -> str:
    """A Markdown table of ``rows`` (missing cells empty)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _html_table(rows: Sequence[dict[str, object]], columns: Sequence[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(r.get(c, '')))}</td>"
                                    for c in columns) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_dataset_report(sessions: Sequence[SessionOutcome], failures: Sequence[Failure],
                         notes: Sequence[str], out_dir: str | Path,
                         summary: str = "") -> Path:
    """Write ``dataset.md``, ``dataset.html``, ``sessions.csv``, ``failures.csv``; returns the
    HTML path. ``notes`` (e.g. duplicates counted once) and ``summary`` (one line: sessions,
    captures, time) head the report. Raises OSError when the folder cannot be written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t1, t2, per = table_one(sessions), table_two(sessions), session_rows(sessions)
    c1, c2 = ("method", "passed", "verdict_good", *TABLE1), ("method", "n_converged", *TABLE2)
    online = [f"{s.name}: {s.online_verdict}" for s in sessions if s.online_verdict]
    fails = [{"session": f.session, "capture": f.capture, "reason": f.reason} for f in failures]
    models = [{"session": s.name, "method": m.method, "model": m.model_dir}
              for s in sessions for m in s.methods if m.model_dir]
    with (out / "sessions.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SESSION_COLUMNS)
        w.writeheader()
        w.writerows(per)
    with (out / "failures.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=("session", "capture", "reason"))
        w.writeheader()
        w.writerows(fails)
    md = [f"# Dataset check\n\n{summary}\n" if summary else "# Dataset check\n",
          "## Table I (mean ± sd over sessions)\n", markdown(t1, c1),
          "## Table II: relative trajectory error (converged sessions, mean ± sd)\n",
          markdown(t2, c2), "## Sessions\n", markdown(per, SESSION_COLUMNS)]
    if online:
        md += ["## Recorded on-line verdicts\n", "".join(f"- {o}\n" for o in online)]
    if notes:
        md += ["## Notes\n", "".join(f"- {n}\n" for n in notes)]
    md += ["## Failures\n", markdown(fails, ("session", "capture", "reason"))
           if fails else "none\n"]
    if models:
        md += ["## COLMAP models\n", markdown(models, ("session", "method", "model"))]
    (out / "dataset.md").write_text("\n".join(md))
    parts = [f"<p>{html.escape(summary)}</p>" if summary else "",
             "<h2>Table I (mean ± sd over sessions)</h2>", _html_table(t1, c1),
             "<h2>Table II: relative trajectory error (converged sessions)</h2>",
             _html_table(t2, c2), "<h2>Sessions</h2>", _html_table(per, SESSION_COLUMNS)]
    if online:
        parts.append("<h2>Recorded on-line verdicts</h2><ul>" + "".join(
            f"<li>{html.escape(o)}</li>" for o in online) + "</ul>")
    if notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>"
                                                   for n in notes) + "</ul>")
    parts += ["<h2>Failures</h2>", _html_table(fails, ("session", "capture", "reason"))
              if fails else "<p>none</p>"]
    if models:
        parts += ["<h2>COLMAP models</h2>", _html_table(models, ("session", "method", "model"))]
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>rlff dataset check"
            "</title><style>body{font-family:sans-serif;margin:2em}table{border-collapse:"
            "collapse}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}</style>"
            "</head><body><h1>Dataset check</h1>" + "".join(parts)
            + "<p><a href='index.html'>per-session plots</a></p></body></html>")
    (out / "dataset.html").write_text(page)
    return out / "dataset.html"
