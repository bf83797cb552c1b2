"""``rlff-capture plan``: validate a config, show the poses, estimate the duration, plot the path.

Nothing moves, no hardware is contacted and no folder is created. For a simulated camera (or
the emulated Illum) one capture is rendered and timed, since rendering dominates such a run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from acquisition.config import SessionConfig
from acquisition.progress import plural
from drivers.motion import pose_move_s
from rlff.geometry import Pose

ILLUM_CAPTURE_S = 4.0  # capture + download of one full-size LFR over USB 2


@dataclass
class PlanSummary:
    poses: list[Pose]
    move_s: float
    settle_s: float
    capture_s: float
    path_m: float
    render_each_s: float = 0.0  # measured time to render one simulated capture (0: real camera)

    @property
    def total_s(self) -> float:
        return self.move_s + self.settle_s + self.capture_s


def summarise(config: SessionConfig) -> PlanSummary:
    poses = config.poses()
    arm = config.arm
    move_s = path_m = 0.0
    for a, b in zip(poses, poses[1:], strict=False):
        d_m, d_rad = a.distance_to(b)
        path_m += d_m
        move_s += pose_move_s(d_m, d_rad, arm.speed_m_s, arm.acceleration_m_s2)
    # a real Illum: ~1 s capture + ~3 s download; a simulated one: its configured latency
    # and transfer time plus the render time, measured on one capture
    render_s = 0.0
    if config.camera.type == "sim" or config.emulate.illum_usb:
        render_s, size = measure_render(config, poses[0])
        capture_each = render_s + getattr(config.camera, "exposure_latency_s", 0.0) + \
            size / (getattr(config.camera, "transfer_rate_mb_s", 40.0) * 1e6) + 0.05
        if config.emulate.illum_usb:
            capture_each += size / 20e6  # the emulated USB transfer
    else:
        capture_each = ILLUM_CAPTURE_S
    return PlanSummary(poses, move_s, arm.settle_time_s * len(poses),
                       capture_each * len(poses), path_m, render_s)


def measure_render(config: SessionConfig, pose: Pose) -> tuple[float, int]:
    """(seconds, bytes) of rendering one simulated LFR at ``pose`` (replay mode: 0 s)."""
    if getattr(config.camera, "source", "render") != "render":
        return 0.0, 0
    from sim.world.scene import SceneSettings
    from sim.world.simworld import SimWorld

    world = SimWorld(config.scene or SceneSettings())
    t0 = time.perf_counter()
    data = world.capture_lfr(pose)
    return time.perf_counter() - t0, len(data)


def print_plan(config: SessionConfig, console: Console | None = None) -> PlanSummary:
    console = console or Console()
    s = summarise(config)
    table = Table(title=f"{config.session.name}: {plural(len(s.poses), 'pose')} "
                        f"({config.trajectory.type})")
    for col in ("#", "x (m)", "y (m)", "z (m)", "rx", "ry", "rz (rad)", "step (mm)"):
        table.add_column(col, justify="right")
    prev = None
    for n, p in enumerate(s.poses):
        ur = p.to_ur()
        step = "" if prev is None else f"{prev.distance_to(p)[0] * 1e3:.1f}"
        table.add_row(str(n + 1), *(f"{v:+.4f}" for v in ur), step)
        prev = p
    console.print(table)
    console.print(f"all poses inside the workspace box {config.arm.workspace.min_m} .. "
                  f"{config.arm.workspace.max_m}; speed {config.arm.speed_m_s} m/s "
                  f"<= limit {config.arm.max_speed_m_s} m/s")
    console.print(f"path {s.path_m:.3f} m; estimated duration {s.total_s:.1f} s "
                  f"(moves {s.move_s:.1f} s, settling {s.settle_s:.1f} s, "
                  f"captures {s.capture_s:.1f} s"
                  + (f", of which rendering {s.render_each_s:.2f} s per simulated capture, "
                     "measured" if s.render_each_s else "") + ")")
    return s


def plot_plan(config: SessionConfig, path: str | Path, frustum_m: float = 0.03) -> Path:
    """Write a PNG of the 3-D camera path with a small frustum at every pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    poses = config.poses()
    centres = np.array([p.translation_m for p in poses])
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*centres.T, "-o", color="tab:blue", markersize=3, label="camera path")
    corners = np.array([[-1, -0.75, 1.5], [1, -0.75, 1.5], [1, 0.75, 1.5], [-1, 0.75, 1.5]])
    for p in poses:
        pts = p.apply(corners * frustum_m)
        for c in pts:
            ax.plot(*np.stack([p.translation_m, c]).T, color="tab:gray", linewidth=0.6)
        ring = np.vstack([pts, pts[:1]])
        ax.plot(*ring.T, color="tab:orange", linewidth=0.8)
    lo, hi = np.array(config.arm.workspace.min_m), np.array(config.arm.workspace.max_m)
    for axis in range(3):  # the 12 edges of the workspace box
        others = [a for a in range(3) if a != axis]
        for u in (lo, hi):
            for v in (lo, hi):
                start = lo.copy()
                start[others[0]], start[others[1]] = u[others[0]], v[others[1]]
                end = start.copy()
                end[axis] = hi[axis]
                ax.plot(*np.stack([start, end]).T, color="tab:red", linewidth=0.6, alpha=0.6)
    ax.set_box_aspect(tuple(hi - lo))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{config.session.name}: {len(poses)} poses, workspace box in red")
    ax.legend(loc="upper left")
    out = Path(path)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"folder for the plot does not exist: {out.parent}")
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
