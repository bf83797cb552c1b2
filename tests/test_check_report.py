"""Offline check report: tables, plots, HTML, and the ``check`` subcommand's argument handling."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from acquisition.check.report import (
    COLUMNS,
    MethodResult,
    SessionCheck,
    markdown_table,
    table_rows,
    write_report,
)
from acquisition.commands.check import session_files


def fake_check(name: str = "s1") -> SessionCheck:
    arm = [[0.4, -0.06 + 0.03 * n, 0.5] for n in range(5)]
    methods = []
    for k, method in enumerate(("rlff-mono", "sift-mono")):
        est = [None if (k == 1 and n == 4) else [x, y + 0.001 * k, z] for n, (x, y, z)
               in enumerate(arm)]
        err = [math.nan if p is None else 1.0 * k for p in est]
        verdicts = [{"pose_index": n, "attempt": 1, "role": "planned",
                     "registered": p is not None, "passed": p is not None and n != 2,
                     "reason": "ok" if n != 2 else "pose residual 9.0 mm > 5 mm",
                     "residual_mm": 9.0 if n == 2 else 0.5, "residual_deg": 0.2}
                    for n, p in enumerate(est)]
        methods.append(MethodResult(method, k == 0, 5, 5 - k, 120.0, 0.9, 0.5, 60.0, 3.0,
                                    0.5 + k, 0.1, [p is not None for p in est], est, err,
                                    0.05, "3/3", "session verdict: BAD", verdicts))
    return SessionCheck(name, arm, [0.0, 0.1, 0.2, 0.3, 0.4], methods)


def test_report_writes_tables_plots_and_html(tmp_path: Path) -> None:
    page = write_report([fake_check("a"), fake_check("b")], tmp_path / "rep")
    out = page.parent
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 4 and tuple(rows[0]) == COLUMNS
    assert rows[1]["method"] == "sift-mono" and rows[1]["n_registered"] == "4"
    md = (out / "metrics.md").read_text().splitlines()
    table = md[md.index("## Tables I and II") + 2:]
    assert table[0].startswith("| session | method") and table[6] == ""
    assert "trajectory_error_sd_mm" in table[0] and "| 3/3 | session verdict: BAD |" in table[2]
    assert "## Definitions" in md and any(line.startswith("- per capture") for line in md)
    verdicts = list(csv.DictReader((out / "verdicts.csv").open()))
    assert len(verdicts) == 2 * 2 * 5
    bad = [v for v in verdicts if v["passed"] == "False"]
    assert {v["pose_index"] for v in bad} == {"2", "4"}  # a residual, and unregistered
    assert "pose residual 9.0 mm" in page.read_text()
    for png in ("cumulative_histogram.png", "trajectory_a.png", "trajectory_b.png",
                "residuals_a.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert png in page.read_text()


def test_markdown_formats_numbers_compactly() -> None:
    text = markdown_table(table_rows([fake_check()]))
    assert "| s1 | rlff-mono | True | 5 | 5 | 120 | 0.9 | 0.5 | 60 | 3 | 0.5 | 0.1 |" in text


def test_session_files_from_file_or_folder(tmp_path: Path) -> None:
    (tmp_path / "b.mcap").write_bytes(b"")
    (tmp_path / "a.mcap").write_bytes(b"")
    assert [p.name for p in session_files(tmp_path)] == ["a.mcap", "b.mcap"]
    assert session_files(tmp_path / "a.mcap") == [tmp_path / "a.mcap"]
    with pytest.raises(FileNotFoundError, match="no .mcap"):
        session_files(tmp_path / "empty" if (tmp_path / "empty").mkdir() is None else tmp_path)
    with pytest.raises(FileNotFoundError, match="not found"):
        session_files(tmp_path / "nope.mcap")


def test_cli_knows_the_check_command() -> None:
    from acquisition.cli import build_parser

    args = build_parser().parse_args(["check", "x.mcap", "--methods", "sift-mono",
                                      "--out", "rep"])
    assert args.command == "check" and args.methods == ["sift-mono"]
    assert args.out == Path("rep")
