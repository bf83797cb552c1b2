"""Offline quality check of recorded sessions and its report (tables, plots, one HTML page).

:func:`check_session` re-runs decode + RLFF + batch SfM on every good capture of a session
file for each method; :func:`write_report` writes ``metrics.csv``, ``metrics.md``, one
trajectory plot per session and method (estimated vs arm, per-frame error), the paper's
cumulative histogram (images incorporated vs refracted-feature ratio) and ``index.html``.
"""

from __future__ import annotations

import csv
import html
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from acquisition.camera_calibration import recorded_camera_pose, session_calibration  # noqa: E402
from rlff import session_format as sf  # noqa: E402
from rlff.analysis import AnalysisSettings, analyse_lfr  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.calibration import CalibrationStore  # noqa: E402
from rlff.metrics import (  # noqa: E402
    DegenerateAlignmentError,
    align_trajectory,
    running_trajectory_error,
    scene_metrics,
)
from rlff.sfm import METHODS, SfmOptions, reconstruct  # noqa: E402


class CheckError(ValueError):
    """A session cannot be checked (no captures, no calibration archive)."""


@dataclass
class MethodResult:
    """One method on one session. Errors in mm / deg; nan when undetermined."""

    method: str
    converged: bool
    n_images: int
    n_registered: int
    features_per_image: float
    precision: float
    matching_score: float
    n_points3d: float
    track_length: float
    trajectory_error_mm: float
    trajectory_error_deg: float
    registered: list[bool] = field(default_factory=list)
    estimated_m: list[list[float] | None] = field(default_factory=list)
    position_error_mm: list[float] = field(default_factory=list)


@dataclass
class SessionCheck:
    """All methods on one session; ``refracted_fraction`` per capture (RLFF)."""

    name: str
    arm_m: list[list[float]]
    refracted_fraction: list[float]
    methods: list[MethodResult]
    warnings: list[str] = field(default_factory=list)


def _aligned_positions(traj: list[Pose | None], arm: list[Pose]) -> list[list[float] | None]:
    idx = [i for i, p in enumerate(traj) if p is not None]
    est = [traj[i] for i in idx]
    ref = [arm[i] for i in idx]
    try:
        sim = align_trajectory(est, ref)  # type: ignore[arg-type]
    except DegenerateAlignmentError:
        return [None] * len(traj)
    return [None if p is None else sim.apply_pose(p).translation_m.tolist() for p in traj]


def check_session(path: str | Path, methods: tuple[str, ...] = METHODS, rlff_mode: str = "fast",
                  options: SfmOptions | None = None, refracted: str = "ends") -> SessionCheck:
    """Re-run everything on one session file (blocks: seconds per capture and method).

    Raises SessionFileError (unreadable file) and CheckError (nothing to check).
    """
    options = options or SfmOptions(init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                                    abs_pose_min_num_inliers=15)
    s = sf.read_session(path)
    captures = [c for c in s.good_captures if c.measured_pose is not None]
    if len(captures) < 2:
        raise CheckError(f"{path}: {len(captures)} good captures; SfM needs at least 2")
    if sf.CALIBRATION_ATTACHMENT not in s.attachment_names:
        raise CheckError(f"{path} has no {sf.CALIBRATION_ATTACHMENT}; cannot decode")
    store = CalibrationStore(s.attachment(sf.CALIBRATION_ATTACHMENT))
    settings = AnalysisSettings(tuple(methods), rlff_mode, refracted)
    camera_cal = session_calibration(s)  # camera.calibration, when the session recorded one
    analyses, arm = [], []
    warnings: list[str] = []
    for c in captures:
        a = analyse_lfr(s.attachment(c.attachment), store, settings, calibration=camera_cal)
        if a.error:
            warnings.append(f"pose {c.pose_index} attempt {c.attempt}: {a.error}")
        if a.error.startswith("cannot decode"):
            continue
        analyses.append(a)
        arm.append(recorded_camera_pose(c, camera_cal))
    refr = [a.refracted_fraction for a in analyses]
    results = []
    for method in methods:
        frames = [a.features[method] for a in analyses]
        res = reconstruct(frames, options)
        m = scene_metrics(res)
        traj = res.trajectory()
        err = running_trajectory_error(traj, arm)
        pos = _aligned_positions(traj, arm)
        perr = [math.nan if p is None else 1000 * float(np.linalg.norm(np.subtract(
            p, a.translation_m))) for p, a in zip(pos, arm, strict=True)]
        results.append(MethodResult(
            method, m.converged, len(frames), sum(p is not None for p in traj),
            m.features_per_image, m.precision, m.matching_score, m.n_points3d, m.track_length,
            err[0] if err else math.nan, err[1] if err else math.nan,
            [p is not None for p in traj], pos, perr))
    return SessionCheck(Path(path).stem, [a.translation_m.tolist() for a in arm], refr,
                        results, warnings)


COLUMNS = ("session", "method", "converged", "n_registered", "n_images", "features_per_image",
           "precision", "matching_score", "n_points3d", "track_length", "trajectory_error_mm",
           "trajectory_error_deg")


def table_rows(checks: list[SessionCheck]) -> list[dict[str, object]]:
    rows = []
    for c in checks:
        for m in c.methods:
            d = asdict(m)
            rows.append({"session": c.name, **{k: d[k] for k in COLUMNS[1:]}})
    return rows


def _fmt(v: object) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def markdown_table(rows: list[dict[str, object]]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r[k]) for k in COLUMNS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def plot_trajectory(check: SessionCheck, path: Path) -> Path:
    """Top view of arm vs estimated (aligned) centres per method, and per-frame errors."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    arm = np.array(check.arm_m) * 1000
    ax.plot(arm[:, 0], arm[:, 1], "k-o", lw=2, ms=5, label="arm (reference)")
    for m in check.methods:
        pts = np.array([p if p is not None else [np.nan] * 3 for p in m.estimated_m]) * 1000
        ax.plot(pts[:, 0], pts[:, 1], "--x", ms=6, label=m.method)
        ax2.plot(range(len(m.position_error_mm)), m.position_error_mm, "-o", ms=4,
                 label=f"{m.method} ({m.n_registered}/{m.n_images} registered)")
    ax.set(xlabel="x (mm, base frame)", ylabel="y (mm)", title=f"{check.name}: camera centres")
    ax.axis("equal")
    ax.legend(fontsize=8)
    ax2.set(xlabel="capture", ylabel="position error after alignment (mm)",
            title="per-frame error vs arm")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_cumulative_histogram(checks: list[SessionCheck], path: Path) -> Path:
    """Images incorporated (registered) with refracted ratio <= x, per method (paper Fig.)."""
    ratios = np.array([r for c in checks for r in c.refracted_fraction], float)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    xs = np.linspace(0, max(0.05, float(np.nanmax(ratios)) if ratios.size else 1.0), 200)
    ax.step(xs, [np.sum(ratios <= x) for x in xs], "k:", where="post", label="all images")
    for n, method in enumerate(m.method for m in checks[0].methods):
        reg = np.array([r for c in checks for r in c.methods[n].registered], bool)
        # thick-to-thin and dashed so methods that incorporate the same images stay visible
        ax.step(xs, [np.sum((ratios <= x) & reg) for x in xs], where="post", label=method,
                lw=5.0 - 1.1 * n, ls=("-", "--", "-.", ":")[n % 4], alpha=0.85)
    ax.set(xlabel="refracted-feature ratio of the image", ylabel="images incorporated (cumul.)",
           title="Images incorporated vs refracted-feature ratio")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(checks: list[SessionCheck], out_dir: str | Path) -> Path:
    """Write CSV, Markdown, PNGs and ``index.html`` into ``out_dir``; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(checks)
    with (out / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    md = markdown_table(rows)
    (out / "metrics.md").write_text(md)
    pngs = [plot_trajectory(c, out / f"trajectory_{c.name}.png") for c in checks]
    hist = plot_cumulative_histogram(checks, out / "cumulative_histogram.png")
    cells = "".join(f"<th>{html.escape(c)}</th>" for c in COLUMNS)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r[k]))}</td>" for k in COLUMNS)
                   + "</tr>" for r in rows)
    imgs = "".join(f'<h2>{html.escape(p.stem)}</h2><img src="{p.name}">' for p in pngs)
    notes = [f"{c.name}: {w}" for c in checks for w in c.warnings]
    warn = "" if not notes else "<h2>Warnings</h2><ul>" + "".join(
        f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
    if notes:
        (out / "warnings.txt").write_text("\n".join(notes) + "\n")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>rlff check</title>"
            "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
            "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}img{max-width:100%}"
            "</style></head><body><h1>Quality check</h1>"
            f"<table><tr>{cells}</tr>{body}</table>{warn}"
            f"<h2>Cumulative histogram</h2><img src='{hist.name}'>{imgs}</body></html>")
    (out / "index.html").write_text(page)
    return out / "index.html"
