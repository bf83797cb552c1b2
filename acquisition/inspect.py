"""``rlff-capture info``: what a session file holds and whether every capture is intact."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from acquisition import camera_calibration
from rlff import session_format as sf
from rlff.lytro.container import LfrFormatError, read_lfr, sha256_hex


@dataclass
class IntegrityReport:
    contents: sf.SessionContents
    sha256_ok: dict[str, bool] = field(default_factory=dict)
    sha1_ok: dict[str, str] = field(default_factory=dict)  # attachment -> "ok" or the error

    @property
    def ok(self) -> bool:
        return all(self.sha256_ok.values()) and all(v == "ok" for v in self.sha1_ok.values()) \
            and all(c.attachment in self.sha256_ok for c in self.contents.good_captures)

    @property
    def missing_poses(self) -> list[int]:
        n = int(self.contents.session.get("n_poses", "0"))
        return sorted(set(range(n)) - self.contents.captured_pose_indices())


def check_integrity(path: str | Path) -> IntegrityReport:
    """Read a session and verify every capture's SHA-256 (recorded) and LFR SHA-1s (container).

    Raises SessionFileError for unreadable files.
    """
    contents = sf.read_session(path)
    report = IntegrityReport(contents)
    expected = {c.attachment: c.event.get("sha256") for c in contents.good_captures}
    for name, data in contents.iter_attachments("captures/"):
        report.sha256_ok[name] = expected.get(name) == sha256_hex(data)
        try:
            read_lfr(data, verify=True)
            report.sha1_ok[name] = "ok"
        except LfrFormatError as e:
            report.sha1_ok[name] = str(e)
    return report


def print_info(path: str | Path, console: Console | None = None) -> IntegrityReport:
    console = console or Console()
    if not console.is_terminal:
        console.width = max(console.width, 140)
    report = check_integrity(path)
    c = report.contents
    meta = c.session
    duration = (c.end_ns - c.start_ns) / 1e9 if c.end_ns else 0.0
    console.print(f"[bold]{c.path}[/]  session [cyan]{meta.get('session_name', '?')}[/]  "
                  f"software {meta.get('software_version', '?')} "
                  f"({meta.get('git_revision', '?')[:10]})")
    table = Table(title="captures")
    for col in ("pose", "attempt", "role", "status", "file", "MB", "SHA-256", "LFR SHA-1",
                "position (m)"):
        table.add_column(col)
    for cap in c.captures:
        name = cap.attachment
        pose = cap.measured_pose
        pos = "" if pose is None else " ".join(f"{v:+.3f}" for v in pose.translation_m)
        sha256 = "" if not cap.ok else ("ok" if report.sha256_ok.get(name) else "MISMATCH")
        sha1 = "" if not cap.ok else report.sha1_ok.get(name, "missing")
        status = cap.status if cap.ok else f"failed: {cap.event.get('error', '')}"[:60]
        table.add_row(str(cap.pose_index), str(cap.attempt), cap.role, status,
                      str(cap.event.get("filename", "")),
                      f"{cap.event.get('size_bytes', 0) / 1e6:.2f}" if cap.ok else "",
                      sha256, sha1, pos)
    console.print(table)
    console.print(f"poses planned {meta.get('n_poses', '?')}, captured "
                  f"{len(c.captured_pose_indices())}, missing {report.missing_poses or 'none'}; "
                  f"{len(c.good_captures)} good / {len(c.captures)} attempts; "
                  f"{c.pose_samples} pose samples; duration {duration:.1f} s")
    console.print(camera_calibration.info_line(c))
    for e in c.events:
        if e.get("kind") not in ("start",):
            console.print(f"  event [magenta]{e.get('kind')}[/]: {e.get('message', '')}")
    final = next((q for q in c.quality if q.get("final")), None)
    if final is not None:  # the on-line quality check's session verdict (acquisition.verdict)
        good = final.get("session_verdict") == "good"
        console.print(("[green]" if good else "[red]") + "quality: session verdict "
                      f"{final.get('session_verdict', '?')}" + ("" if good else
                                                                f": {final.get('reason', '')}"))
    console.print("[green]integrity: all captures verified" if report.ok
                  else "[red]integrity: PROBLEMS found (see table)")
    return report
