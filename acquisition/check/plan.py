"""What ``check`` will analyse: session files from paths, folders and globs; their captures;
duplicate sessions.

:func:`session_paths` expands the command line; :func:`plan_session` reads one session's
index (never its LFRs) into a :class:`SessionPlan`: the good captures with their recorded LFR
SHA-256 and arm pose, the calibration archive's SHA-256, and what the session's on-line check
used and found (``quality.rlff_refracted``, the geometric limits, the recorded verdict).
:func:`find_duplicates` groups sessions whose captures are the same LFRs (a session, its
``.recovered`` copy and its ``-resumedN`` copies) so each is analysed and counted once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acquisition.camera_calibration import recorded_camera_pose, session_calibration
from acquisition.check.cache import ResultsCache
from acquisition.check.report import recorded_online_verdict, recorded_quality
from acquisition.quality.verdict import GeometryLimits
from rlff import session as sf
from rlff.geometry import Pose

GLOB_CHARS = frozenset("*?[")


class DatasetError(ValueError):
    """Nothing to check: a path that does not exist, a folder or glob without sessions."""


def session_paths(paths: list[Path] | list[str]) -> list[Path]:
    """Session files named by ``paths`` (files, folders searched recursively, globs), sorted,
    each once. Raises DatasetError naming the first path that gives no session file."""
    found: dict[Path, None] = {}
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            files = sorted(p.rglob("*.mcap"))
            if not files:
                raise DatasetError(f"no .mcap session files in {p}")
        elif p.is_file():
            files = [p]
        elif GLOB_CHARS & set(str(raw)):
            files = sorted(Path(g) for g in glob.glob(str(raw), recursive=True)
                           if g.endswith(".mcap") and Path(g).is_file())
            if not files:
                raise DatasetError(f"no .mcap session files match {raw}")
        else:
            raise DatasetError(f"session file not found: {p}")
        for f in files:
            found.setdefault(f.resolve(), None)
    return sorted(found)


@dataclass(frozen=True)
class CapturePlan:
    """One good capture: ``label`` (``pose_NNNN_attempt_M``), its attachment, the SHA-256
    recorded for its LFR, the measured arm pose (``Pose.to_dict`` form), and its pose index,
    attempt and role (the keys of the geometric verdict)."""

    label: str
    attachment: str
    offset: int
    lfr_sha256: str
    arm_pose: dict[str, Any]
    pose_index: int = -1
    attempt: int = 0
    role: str = "planned"

    @property
    def pose(self) -> Pose:
        return Pose.from_dict(self.arm_pose)


@dataclass
class SessionPlan:
    """One session file as ``check`` sees it; ``error`` says why it cannot be checked."""

    path: Path
    name: str
    calibration_sha256: str = ""
    calibration_offset: int = 0
    captures: list[CapturePlan] = field(default_factory=list)
    error: str = ""
    duplicate_of: str = ""  #: name of the session counted in its place
    note: str = ""
    refracted: str = "drop"  #: the session's recorded ``quality.rlff_refracted``
    limits: GeometryLimits = field(default_factory=GeometryLimits)  #: recorded quality limits
    online_verdict: str = ""  #: the recorded on-line session verdict ("" when none)
    #: the recorded camera calibration (``camera.calibration``), "" / -1 when none
    camera_calibration_sha256: str = ""
    camera_calibration_offset: int = -1

    @property
    def checkable(self) -> bool:
        return not self.error and not self.duplicate_of

    @property
    def lfr_hashes(self) -> frozenset[str]:
        return frozenset(c.lfr_sha256 for c in self.captures)


def plan_session(path: Path) -> SessionPlan:
    """Read the session's index and calibration archive (blocks: reads the archive once).

    Never raises for a bad session: the reason is put in ``error``.
    """
    plan = SessionPlan(Path(path), Path(path).stem)
    try:
        s = sf.read_session(path)
        captures = [c for c in s.good_captures if c.measured_pose is not None]
        if len(captures) < 2:
            plan.error = f"{len(captures)} good captures; SfM needs at least 2"
            return plan
        if sf.CALIBRATION_ATTACHMENT not in s.attachment_names:
            plan.error = f"no {sf.CALIBRATION_ATTACHMENT}; cannot decode"
            return plan
        recorded = recorded_quality(s)
        plan.refracted, plan.limits = recorded.rlff_refracted, GeometryLimits.of(recorded)
        plan.online_verdict = recorded_online_verdict(s)
        plan.calibration_offset = s.attachment_offsets[sf.CALIBRATION_ATTACHMENT]
        plan.calibration_sha256 = hashlib.sha256(
            s.attachment(sf.CALIBRATION_ATTACHMENT)).hexdigest()
        camera_cal = session_calibration(s)  # arm poses through its camera-in-flange
        if camera_cal is not None:
            plan.camera_calibration_offset = \
                s.attachment_offsets[sf.CAMERA_CALIBRATION_ATTACHMENT]
            plan.camera_calibration_sha256 = hashlib.sha256(
                s.attachment(sf.CAMERA_CALIBRATION_ATTACHMENT)).hexdigest()
        for c in captures:
            digest = str(c.event.get("sha256", ""))
            if len(digest) != 64:
                plan.error = f"pose {c.pose_index} attempt {c.attempt}: no LFR SHA-256 recorded"
                return plan
            plan.captures.append(CapturePlan(
                f"pose_{c.pose_index:04d}_attempt_{c.attempt}", c.attachment,
                s.attachment_offsets.get(c.attachment, -1), digest,
                dict(c.event["measured_pose"]) if camera_cal is None
                else recorded_camera_pose(c, camera_cal).to_dict(), c.pose_index, c.attempt,
                str(c.event.get("role", "planned"))))
    except (sf.SessionFileError, OSError, ValueError, KeyError) as e:
        plan.error = f"unreadable: {e}"
        recovered = Path(path).with_name(Path(path).stem + ".recovered.mcap")
        if "incomplete" in str(e) and recovered.is_file():
            plan.note = f"its salvaged copy {recovered.name} is checked instead"
    return plan


def unique_names(plans: list[SessionPlan]) -> None:
    """Make ``name`` unique (in place): a stem that occurs in several folders gets its
    folder name prepended (``folder_stem``), then a counter."""
    seen: dict[str, int] = {}
    stems = [p.name for p in plans]
    for p in plans:
        if stems.count(p.name) > 1:
            p.name = f"{p.path.parent.name}_{p.name}"
        if p.name in seen:
            seen[p.name] += 1
            p.name = f"{p.name}_{seen[p.name]}"
        else:
            seen[p.name] = 0


def _preference(plan: SessionPlan) -> tuple[int, int, int, str]:
    """Which of several copies to keep: most captures, then not a recovered/resumed copy,
    then the shortest name."""
    copy = int(".recovered" in plan.name or "-resumed" in plan.name)
    return (-len(plan.captures), copy, len(plan.name), str(plan.path))


def find_duplicates(plans: list[SessionPlan]) -> list[SessionPlan]:
    """Mark sessions whose LFRs all appear in another checked session (same LFR SHA-256s,
    or a subset: a partial session and its resumed copy); sets ``duplicate_of`` and
    ``note`` in place and returns the plans to analyse. Ties keep the original (not
    ``.recovered`` / ``-resumedN``) copy."""
    live = sorted((p for p in plans if not p.error), key=_preference)
    kept: list[SessionPlan] = []
    for p in live:
        keeper = next((k for k in kept if p.lfr_hashes <= k.lfr_hashes), None)
        if keeper is None:
            kept.append(p)
            continue
        p.duplicate_of = keeper.name
        same = "the same" if p.lfr_hashes == keeper.lfr_hashes else "a subset of the"
        p.note = (f"duplicate: its {len(p.captures)} captures are {same} LFRs of "
                  f"{keeper.name}; counted once")
    order = {id(p): n for n, p in enumerate(plans)}
    return sorted(kept, key=lambda p: order[id(p)])


# ---- plans kept in the results cache (a rerun does not re-read or re-hash) ----------------
def _plan_fields(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"kind": "plan", "version": 2, "path": str(path.resolve()), "size": st.st_size,
            "mtime_ns": st.st_mtime_ns}


def store_plan(plan: SessionPlan, cache: ResultsCache) -> None:
    """Remember ``plan`` for this exact file (path, size, modification time)."""
    doc = {"name": plan.name, "calibration_sha256": plan.calibration_sha256,
           "calibration_offset": plan.calibration_offset, "error": plan.error,
           "note": plan.note, "captures": [dataclasses.asdict(c) for c in plan.captures],
           "refracted": plan.refracted, "limits": dataclasses.asdict(plan.limits),
           "online_verdict": plan.online_verdict,
           "camera_calibration_sha256": plan.camera_calibration_sha256,
           "camera_calibration_offset": plan.camera_calibration_offset}
    with contextlib.suppress(OSError):  # the cache is an optimisation
        cache.store_arrays("plans", _plan_fields(plan.path), {}, doc)


def load_plan(path: Path, cache: ResultsCache) -> SessionPlan | None:
    """The plan stored for this file, or None (new, changed or never planned)."""
    try:
        hit = cache.load_arrays("plans", _plan_fields(path))
    except OSError:
        return None
    if hit is None:
        return None
    d = hit[1]
    return SessionPlan(path, d["name"], d["calibration_sha256"], d["calibration_offset"],
                       [CapturePlan(**c) for c in d["captures"]], d["error"], "", d["note"],
                       d["refracted"], GeometryLimits(**d["limits"]), d["online_verdict"],
                       d.get("camera_calibration_sha256", ""),
                       d.get("camera_calibration_offset", -1))
