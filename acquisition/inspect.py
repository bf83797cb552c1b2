"""``rlff-capture info``: what a session file holds (captures, topics with counts, rates and
sizes, compression) and whether every byte of it is intact.

Integrity covers every check the file carries: chunk CRCs, attachment CRCs, the data-section
and summary CRCs, metadata and ``/capture`` digests, each LFR's SHA-256 (recorded at capture
time) and its container SHA-1s, and the calibration archive's SHA-256 (recorded when it was
attached). One sequential read of the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from acquisition import camera_calibration
from rlff import session as S
from rlff.lytro.container import LfrFormatError, read_lfr


@dataclass
class IntegrityReport:
    contents: S.SessionContents | None
    file: S.FileCheck
    sha1_ok: dict[str, str] = field(default_factory=dict)  # attachment -> "ok" or the error
    read_error: str = ""

    @property
    def n_captures(self) -> int:
        """Good captures in the file (0 for a session that crashed before its first)."""
        return len(self.contents.good_captures) if self.contents is not None else 0

    @property
    def sha256_ok(self) -> dict[str, bool]:
        return {n: a.ok for n, a in self.file.attachments.items()}

    @property
    def problems(self) -> list[str]:
        out = list(self.file.problems)
        if self.read_error:
            out.append(self.read_error)
        if self.contents is not None:
            out += self.contents.problems
            out += [f"capture {c.attachment!r} is recorded but its attachment is missing"
                    for c in self.contents.good_captures
                    if c.attachment not in self.file.attachments]
        out += [f"{name}: {err}" for name, err in self.sha1_ok.items() if err != "ok"]
        return list(dict.fromkeys(out))  # the file pass and the reader may name one twice

    @property
    def ok(self) -> bool:
        return self.contents is not None and not self.problems

    @property
    def missing_poses(self) -> list[int]:
        if self.contents is None:
            return []
        try:
            n = int(self.contents.session.get("n_poses", "0"))
        except ValueError:  # a damaged record; already listed among the problems
            return []
        return sorted(set(range(n)) - self.contents.captured_pose_indices())


def check_integrity(path: str | Path) -> IntegrityReport:
    """Verify a session file completely (see the module docstring). Problems are listed in the
    report; raises SessionFileError only for a missing file or one that is not MCAP."""
    sha1: dict[str, str] = {}

    def lfr_check(name: str, data: bytes) -> None:
        if S.parse_capture_attachment_name(name) is None:
            return
        try:
            read_lfr(data, verify=True)
            sha1[name] = "ok"
        except LfrFormatError as e:
            sha1[name] = str(e)

    fc = S.check_file(path, on_attachment=lfr_check)
    try:
        contents: S.SessionContents | None = S.read_session(path)
        error = ""
    except S.SessionFileError as e:
        contents, error = None, str(e)
    return IntegrityReport(contents, fc, sha1, error)


def _mb(n: float) -> str:
    return f"{n / 1e6:.2f}"


def print_info(path: str | Path, console: Console | None = None) -> IntegrityReport:
    """Print the report; returns it (``ok`` False -> the CLI exits 4)."""
    console = console or Console()
    if not console.is_terminal:
        console.width = max(console.width, 140)
    report = check_integrity(path)
    c = report.contents
    if c is None:
        _print_problems(report, console)
        return report
    meta = c.session
    console.print(f"[bold]{c.path}[/]  session [cyan]{meta.get('session_name', '?')}[/]  "
                  f"software {meta.get('software_version', '?')} "
                  f"({meta.get('git_revision', '?')[:10]})")
    _captures_table(report, c, console)
    duration = (c.end_ns - c.start_ns) / 1e9 if c.end_ns else 0.0
    console.print(f"poses planned {meta.get('n_poses', '?')}, captured "
                  f"{len(c.captured_pose_indices())}, missing {report.missing_poses or 'none'}; "
                  f"{len(c.good_captures)} good / {len(c.captures)} attempts; "
                  f"{c.pose_samples} pose samples; duration {duration:.1f} s")
    _topics_table(c, console)
    att_bytes = sum(c.attachment_sizes.values())
    ratio = c.chunk_bytes_uncompressed / c.chunk_bytes_compressed \
        if c.chunk_bytes_compressed else 1.0
    console.print(f"file {_mb(c.file_size_bytes)} MB: {c.chunks} chunks "
                  f"({c.chunk_compression or 'uncompressed'}), message data "
                  f"{_mb(c.chunk_bytes_uncompressed)} MB -> {_mb(c.chunk_bytes_compressed)} MB "
                  f"({ratio:.1f}x); {len(c.attachment_names)} attachments {_mb(att_bytes)} MB")
    console.print(camera_calibration.info_line(c))
    for e in c.events:
        if e.get("kind") not in ("start",):
            console.print(f"  event [magenta]{e.get('kind')}[/]: {e.get('message', '')}")
    fc = report.file
    bad = {n for n, a in fc.attachments.items() if a.crc_ok is False}
    console.print(f"checked: {fc.chunks - fc.chunks_bad}/{fc.chunks} chunk CRCs, "
                  f"{len(fc.attachments) - len(bad)}/{len(fc.attachments)} attachment CRCs, "
                  f"data-section CRC {_word(fc.data_crc_ok)}, summary CRC "
                  f"{_word(fc.summary_crc_ok)}, {fc.metadata_checked} metadata digests")
    if S.CALIBRATION_ATTACHMENT in fc.attachments:
        cal = fc.attachments[S.CALIBRATION_ATTACHMENT]
        console.print(f"calibration {S.CALIBRATION_ATTACHMENT}: SHA-256 "
                      f"{'matches the one recorded at capture time' if cal.ok else 'MISMATCH'}")
    final = next((q for q in c.quality if q.get("final")), None)
    if final is not None:  # the on-line check's session verdict (acquisition.quality.verdict)
        good = final.get("session_verdict") == "good"
        console.print(("[green]" if good else "[red]") + "quality: session verdict "
                      f"{final.get('session_verdict', '?')}" + ("" if good else
                                                                f": {final.get('reason', '')}"))
    _print_problems(report, console)
    return report


def _word(ok: bool | None) -> str:
    return "not recorded" if ok is None else "ok" if ok else "BAD"


def _print_problems(report: IntegrityReport, console: Console) -> None:
    for w in report.file.warnings:
        console.print(f"  [yellow]note[/]: {w}")
    if report.ok:
        n = report.n_captures
        console.print("[yellow]integrity: nothing to verify (0 captures)" if n == 0 else
                      f"[green]integrity: all captures verified ({n})")
        return
    console.print("[red]integrity: PROBLEMS found[/]")
    for p in report.problems:
        console.print(f"  [red]-[/] {p}")


def _captures_table(report: IntegrityReport, c: S.SessionContents, console: Console) -> None:
    table = Table(title="captures")
    for col in ("pose", "attempt", "role", "status", "file", "MB", "SHA-256", "LFR SHA-1",
                "position (m)"):
        table.add_column(col)
    checks = report.file.attachments
    for cap in c.captures:
        name = cap.attachment
        pose = cap.measured_pose
        pos = "" if pose is None else " ".join(f"{v:+.3f}" for v in pose.translation_m)
        sha256 = "" if not cap.ok else "missing" if name not in checks else \
            "ok" if checks[name].ok else "MISMATCH"
        sha1 = "" if not cap.ok else report.sha1_ok.get(name, "missing")
        status = cap.status if cap.ok else f"failed: {cap.event.get('error', '')}"[:60]
        table.add_row(str(cap.pose_index), str(cap.attempt), cap.role, status,
                      str(cap.event.get("filename", "")),
                      _mb(cap.event.get("size_bytes", 0)) if cap.ok else "", sha256, sha1, pos)
    console.print(table)


def _topics_table(c: S.SessionContents, console: Console) -> None:
    table = Table(title="topics")
    for col in ("topic", "schema", "messages", "rate (Hz)", "MB", "first (s)", "last (s)"):
        table.add_column(col, justify="left" if col in ("topic", "schema") else "right")
    for st in sorted(c.topics.values(), key=lambda s: s.topic):
        table.add_row(st.topic, st.schema, str(st.messages), f"{st.rate_hz:.2f}", _mb(st.bytes),
                      f"{(st.start_ns - c.start_ns) / 1e9:.2f}",
                      f"{(st.end_ns - c.start_ns) / 1e9:.2f}")
    console.print(table)
