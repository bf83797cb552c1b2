"""Offline quality check of recorded sessions and its report (tables, plots, one HTML page).

:func:`check_session` re-runs decode + RLFF + batch SfM on every good capture of a session
file for each method; :func:`write_report` writes ``metrics.csv``, ``metrics.md``, one
trajectory plot per session and method (estimated vs arm, per-frame error), the paper's
cumulative histogram (images incorporated vs refracted-feature ratio), the geometric verdict
per capture (``verdicts.csv``, a table and ``residuals_<session>.png``) and ``index.html``.
Every method runs with ``seeds`` mapper / RANSAC seeds: convergence is a rate, trajectory
errors are mean +- sd over the converged runs; the per-capture verdicts come from seed 0.
"""

from __future__ import annotations

import csv
import dataclasses
import html
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from acquisition.camera_calibration import recorded_camera_pose, session_calibration  # noqa: E402
from acquisition.config import QualitySection  # noqa: E402
from acquisition.quality.verdict import (  # noqa: E402
    CaptureVerdict,
    GeometryLimits,
    judge_geometry,
    residuals_for,
    session_verdict,
)
from rlff import session as sf  # noqa: E402
from rlff.analysis import AnalysisSettings, analyse_lfr  # noqa: E402
from rlff.geometry import Pose  # noqa: E402
from rlff.lytro.calibration import CalibrationStore  # noqa: E402
from rlff.metrics import (  # noqa: E402
    DegenerateAlignmentError,
    fit_pose_sim3,
    running_trajectory_error,
    scene_metrics,
)
from rlff.sfm import METHODS, FrameFeatures, SfmOptions, SfmResult, reconstruct  # noqa: E402
from rlff.sfm.incremental import image_observation_errors, image_track_lengths  # noqa: E402

#: definitions of the report's quantities (also written into metrics.md and index.html)
METRIC_DEFINITIONS = """\
- converged: every capture registered in one model; runs_converged: over the mapper seeds.
- features_per_image: keypoints per image (RLFF methods: one RLFF counts once).
- precision: geometrically verified / putative matches; matching_score: verified / features.
- n_points3d, track_length: 3-D points of the model and their mean number of observations.
- trajectory_error_mm / _deg: mean relative instantaneous error between consecutive captures
  after a Sim3 alignment to the arm (mean over converged seeds; _sd_mm its sd).
- per capture: motion residual = distance between its SfM displacement to a registered
  neighbour (within two captures) and the arm's, after a robust Sim3 of SfM to the arm poses
  (centres and orientations), the smallest over its neighbours; rotation residual = angle
  between its SfM and arm orientations; position = distance of the centres (drifts, not
  judged); a capture passes when registered and within max_pose_residual_mm / _deg and
  max_reprojection_px. verdict: good when every pose has a passing capture.
"""


class CheckError(ValueError):
    """A session cannot be checked (no captures, no calibration archive)."""


@dataclass
class MethodResult:
    """One method on one session (Tables I and II, the aligned trajectory for the plots, the
    seeds' spread and the geometric verdict). Errors in mm / deg; nan when undetermined."""

    method: str
    converged: bool
    n_images: int
    n_registered: int
    features_per_image: float = math.nan
    precision: float = math.nan
    matching_score: float = math.nan
    n_points3d: float = math.nan
    track_length: float = math.nan
    trajectory_error_mm: float = math.nan
    trajectory_error_deg: float = math.nan
    registered: list[bool] = field(default_factory=list)
    estimated_m: list[list[float] | None] = field(default_factory=list)
    position_error_mm: list[float] = field(default_factory=list)
    trajectory_error_sd_mm: float = math.nan
    runs_converged: str = ""  #: "k/N" over the mapper seeds
    verdict: str = ""  #: geometric session verdict of this method (seed 0)
    verdicts: list[dict[str, object]] = field(default_factory=list)  #: per capture
    putative_per_image: float = math.nan
    inliers_per_image: float = math.nan
    putative_match_ratio: float = math.nan
    model_dir: str = ""  #: exported COLMAP project (relative to the report), "" if none


@dataclass
class SessionCheck:
    """All methods on one session; ``refracted_fraction`` per capture (RLFF)."""

    name: str
    arm_m: list[list[float]]
    refracted_fraction: list[float]
    methods: list[MethodResult]
    warnings: list[str] = field(default_factory=list)
    online_verdict: str = ""  #: the recorded on-line session verdict, if any
    limits: GeometryLimits = field(default_factory=GeometryLimits)


def _aligned_positions(traj: list[Pose | None], arm: list[Pose]) -> list[list[float] | None]:
    idx = [i for i, p in enumerate(traj) if p is not None]
    est = [traj[i] for i in idx]
    ref = [arm[i] for i in idx]
    try:  # centres and orientations: determined for a straight path too
        sim = fit_pose_sim3(est, ref)  # type: ignore[arg-type]
    except DegenerateAlignmentError:
        return [None] * len(traj)
    return [None if p is None else sim.apply_pose(p).translation_m.tolist() for p in traj]


def recorded_quality(s: sf.SessionContents) -> QualitySection:
    """The quality section of the session's own config (defaults when it has none)."""
    try:
        cfg = yaml.safe_load(s.metadata.get(sf.SESSION_METADATA, {}).get("config_yaml", ""))
        return QualitySection.model_validate((cfg or {}).get("quality", {}))
    except (yaml.YAMLError, ValueError, AttributeError):
        return QualitySection()


def capture_verdicts(res: SfmResult, arm: list[Pose], keys: list[tuple[int, int, str]],
                     limits: GeometryLimits) -> list[CaptureVerdict]:
    """The geometric verdict of each capture of a batch result (``keys``: pose index,
    attempt, role per capture)."""
    traj = res.trajectory()
    residuals = residuals_for(traj, arm, limits)
    rec = res.reconstructions[0] if res.reconstructions else None
    n_reg = sum(p is not None for p in traj)
    out = []
    for k, (pose, attempt, role) in enumerate(keys):
        ids = res.frames[k].image_ids
        err = np.concatenate([image_observation_errors(rec, i) for i in ids]) if rec else []
        tracks = np.concatenate([image_track_lengths(rec, i) for i in ids]) if rec else []
        reproj = float(np.mean(err)) if len(err) else math.nan
        r = residuals[k]
        passed, reason = judge_geometry(traj[k] is not None, r, reproj, limits, n_reg)
        out.append(CaptureVerdict(
            pose, attempt, role, traj[k] is not None, passed, reason,
            math.nan if r is None else r.translation_mm,
            math.nan if r is None else r.rotation_deg,
            math.nan if r is None else r.position_mm, reproj,
            float(np.mean(tracks)) if len(tracks) else math.nan))
    return out


def recorded_online_verdict(s: sf.SessionContents) -> str:
    """The on-line check's recorded session verdict (``good: ok``), "" when none was recorded."""
    online = next((q for q in s.quality if q.get("final")), None)
    return "" if online is None else \
        f"{online.get('session_verdict', '?')}: {online.get('reason', '')}"


def method_result(frames: list[FrameFeatures], arm: list[Pose],
                  keys: list[tuple[int, int, str]], method: str, options: SfmOptions,
                  seeds: int, limits: GeometryLimits) -> tuple[MethodResult, SfmResult]:
    """One method on one session's captures (``frames``, their arm poses and ``keys``: pose
    index, attempt, role): SfM with ``seeds`` mapper seeds (``options.seed``, then 1 ..
    seeds-1), Tables I/II metrics, trajectory error mean +- sd over the converged seeds and
    the geometric verdict per capture of the first run. Returns the result and the first
    run's reconstruction (for an export). Blocks: seconds per seed; raises SfmError /
    SfmFeatureError when SfM cannot run. Used by :func:`check_session` and by the batch
    ``check`` (:mod:`acquisition.check.tasks`), so both give the same figures."""
    res = reconstruct(frames, options)
    m = scene_metrics(res)
    traj = res.trajectory()
    err = running_trajectory_error(traj, arm)
    errs = [err[0]] if err and m.converged else []
    n_conv = int(m.converged)
    for seed in range(1, seeds):
        other = reconstruct(frames, dataclasses.replace(options, seed=seed))
        e = running_trajectory_error(other.trajectory(), arm)
        n_conv += int(other.converged)
        if e is not None and other.converged:
            errs.append(e[0])
    verdicts = capture_verdicts(res, arm, keys, limits)
    pos = _aligned_positions(traj, arm)
    perr = [math.nan if p is None else 1000 * float(np.linalg.norm(np.subtract(
        p, a.translation_m))) for p, a in zip(pos, arm, strict=True)]
    return MethodResult(
        method, m.converged, len(frames), sum(p is not None for p in traj),
        m.features_per_image, m.precision, m.matching_score, m.n_points3d, m.track_length,
        err[0] if err else math.nan, err[1] if err else math.nan,
        [p is not None for p in traj], pos, perr,
        float(np.std(errs, ddof=1)) if len(errs) > 1 else math.nan,
        f"{n_conv}/{seeds}", session_verdict(verdicts).summary(),
        [v.to_dict() for v in verdicts], m.putative_per_image, m.inliers_per_image,
        m.putative_match_ratio), res


def check_session(path: str | Path, methods: tuple[str, ...] = METHODS, rlff_mode: str = "fast",
                  options: SfmOptions | None = None, refracted: str | None = None,
                  seeds: int = 3) -> SessionCheck:
    """Re-run everything on one session file, each method with ``seeds`` mapper seeds
    (blocks: seconds per capture, method and seed). ``refracted`` None: as the session's
    on-line check did (its ``quality.rlff_refracted``).

    Raises SessionFileError (unreadable file) and CheckError (nothing to check).
    """
    if seeds < 1:
        raise CheckError(f"seeds must be >= 1, got {seeds}")
    options = options or SfmOptions(init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                                    abs_pose_min_num_inliers=15)
    s = sf.read_session(path)
    captures = [c for c in s.good_captures if c.measured_pose is not None]
    if len(captures) < 2:
        raise CheckError(f"{path}: {len(captures)} good captures; SfM needs at least 2")
    if sf.CALIBRATION_ATTACHMENT not in s.attachment_names:
        raise CheckError(f"{path} has no {sf.CALIBRATION_ATTACHMENT}; cannot decode")
    store = CalibrationStore(s.attachment(sf.CALIBRATION_ATTACHMENT))
    recorded = recorded_quality(s)
    limits = GeometryLimits.of(recorded)
    settings = AnalysisSettings(tuple(methods), rlff_mode, refracted or recorded.rlff_refracted)
    camera_cal = session_calibration(s)  # camera.calibration, when the session recorded one
    analyses, arm, keys = [], [], []
    warnings: list[str] = []
    for c in captures:
        a = analyse_lfr(s.attachment(c.attachment), store, settings, calibration=camera_cal)
        if a.error:
            warnings.append(f"pose {c.pose_index} attempt {c.attempt}: {a.error}")
        if not a.features:  # not decoded, or no features to match: left out of SfM
            continue
        analyses.append(a)
        arm.append(recorded_camera_pose(c, camera_cal))
        keys.append((c.pose_index, c.attempt, str(c.event.get("role", "planned"))))
    refr = [a.refracted_fraction for a in analyses]
    results = [method_result([a.features[m] for a in analyses], arm, keys, m, options, seeds,
                             limits)[0] for m in methods]
    return SessionCheck(Path(path).stem, [a.translation_m.tolist() for a in arm], refr,
                        results, warnings, recorded_online_verdict(s), limits)


COLUMNS = ("session", "method", "converged", "n_registered", "n_images", "features_per_image",
           "precision", "matching_score", "n_points3d", "track_length", "trajectory_error_mm",
           "trajectory_error_deg", "trajectory_error_sd_mm", "runs_converged", "verdict")
VERDICT_COLUMNS = ("session", "method", "pose_index", "attempt", "role", "registered",
                   "residual_mm", "residual_deg", "position_mm", "reprojection_px",
                   "track_length", "passed", "reason")


def verdict_rows(checks: list[SessionCheck]) -> list[dict[str, object]]:
    """One row per session, method and capture (the geometric verdict)."""
    return [{"session": c.name, "method": m.method,
             **{k: v.get(k, math.nan) for k in VERDICT_COLUMNS[2:]}}
            for c in checks for m in c.methods for v in m.verdicts]


def table_rows(checks: list[SessionCheck]) -> list[dict[str, object]]:
    rows = []
    for c in checks:
        for m in c.methods:
            d = asdict(m)
            rows.append({"session": c.name, **{k: d[k] for k in COLUMNS[1:]}})
    return rows


def _fmt(v: object) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _table(columns: tuple[str, ...], rows: list[dict[str, object]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r[k]) for k in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _html_table(columns: tuple[str, ...], rows: list[dict[str, object]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r[k]))}</td>" for k in columns)
                   + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def markdown_table(rows: list[dict[str, object]]) -> str:
    """Tables I and II, one row per session and method."""
    return _table(COLUMNS, rows)


def _save(fig: Figure, path: Path) -> Path:
    """Lay out, write (PNG, 110 dpi) and close a report figure; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    return _save(fig, path)


def plot_residuals(check: SessionCheck, path: Path) -> Path:
    """Per-capture motion and rotation residuals against the arm, per method, with the limits."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.0))
    for m in check.methods:
        t = [v.get("residual_mm", math.nan) for v in m.verdicts]
        r = [v.get("residual_deg", math.nan) for v in m.verdicts]
        ax.plot(range(len(t)), t, "-o", ms=4, label=m.method)
        ax2.plot(range(len(r)), r, "-o", ms=4, label=m.method)
        bad = [k for k, v in enumerate(m.verdicts) if not v["passed"]]
        ax.plot(bad, [t[k] if math.isfinite(float(t[k])) else 0.0 for k in bad], "rx", ms=9)
    ax.axhline(check.limits.max_pose_residual_mm, color="r", ls=":", label="limit")
    ax2.axhline(check.limits.max_pose_residual_deg, color="r", ls=":", label="limit")
    ax.set(xlabel="capture", ylabel="motion residual vs arm (mm)",
           title=f"{check.name}: geometric verdict (x = failed)")
    ax2.set(xlabel="capture", ylabel="rotation residual vs arm (deg)")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path)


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
    return _save(fig, path)


def write_report(checks: list[SessionCheck], out_dir: str | Path) -> Path:
    """Write CSV, Markdown, PNGs and ``index.html`` into ``out_dir``; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(checks)
    with (out / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    vrows = verdict_rows(checks)
    with (out / "verdicts.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=VERDICT_COLUMNS)
        w.writeheader()
        w.writerows(vrows)
    online = [f"{c.name} (on-line check): {c.online_verdict}" for c in checks if c.online_verdict]
    md = markdown_table(rows)
    vmd = _table(VERDICT_COLUMNS, vrows)
    (out / "metrics.md").write_text(
        "## Tables I and II\n\n" + md + "\n## Geometric verdict per capture\n\n"
        + "".join(f"- {o}\n" for o in online) + "\n" + vmd
        + "\n## Definitions\n\n" + METRIC_DEFINITIONS)
    pngs = [plot_trajectory(c, out / f"trajectory_{c.name}.png") for c in checks]
    pngs += [plot_residuals(c, out / f"residuals_{c.name}.png") for c in checks]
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
            "<h2>Geometric verdict per capture</h2>"
            + "".join(f"<p>{html.escape(o)}</p>" for o in online) + _html_table(
                VERDICT_COLUMNS, vrows) + "<h2>Definitions</h2><pre>"
            + html.escape(METRIC_DEFINITIONS) + "</pre>"
            f"<h2>Cumulative histogram</h2><img src='{hist.name}'>{imgs}</body></html>")
    (out / "index.html").write_text(page)
    return out / "index.html"
