"""Camera trajectories: the motions of the reference paper's dataset and of everyday lab use.

Every trajectory yields full 6-DoF camera (TCP) poses in the robot base frame. Orientation is
either fixed (``orientation``) or aimed at a point (``look_at_m``), so sideways and approach
sequences keep the camera's attitude constant as in the paper, while orbits keep the object
centred.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from acquisition.strict_yaml import StrictYamlError
from acquisition.strict_yaml import loads as strict_yaml_loads
from drivers.settings import (
    MAX_POSES,
    Angle_deg,
    Coord_m,
    Length_m,
    PoseSpec,
    Rotvec_rad,
    StrictModel,
    Vec3_m,
)
from rlff.calib.board import BoardError, CharucoBoardSpec
from rlff.geometry import Pose, rotvec_to_matrix

Vec3 = Vec3_m  # positions and directions: finite, within +-100 m
PoseCount = Annotated[int, Field(ge=1, le=MAX_POSES)]
WaypointRow = tuple[Coord_m, Coord_m, Coord_m, Rotvec_rad, Rotvec_rad, Rotvec_rad]


class Orientation(StrictModel):
    """Fixed camera orientation, or aim the optical axis at ``look_at_m``."""

    rotvec_rad: tuple[Rotvec_rad, Rotvec_rad, Rotvec_rad] | None = None
    rpy_deg: tuple[Angle_deg, Angle_deg, Angle_deg] | None = None
    look_at_m: Vec3 | None = None
    up: Vec3 = (0.0, 0.0, 1.0)

    @model_validator(mode="after")
    def _one(self) -> Orientation:
        given = [v for v in (self.rotvec_rad, self.rpy_deg, self.look_at_m) if v is not None]
        if len(given) > 1:
            raise ValueError("give one of rotvec_rad, rpy_deg, look_at_m")
        return self

    def pose_at(self, position_m: np.ndarray) -> Pose:
        if self.look_at_m is not None:
            return Pose.look_at(position_m, self.look_at_m, self.up)
        rotation = PoseSpec(rotvec_rad=self.rotvec_rad, rpy_deg=self.rpy_deg).to_pose().rotation
        return Pose(position_m, rotation)


class _Base(StrictModel):
    """Default orientation: optical axis straight down (UR's usual tool-down rotvec (pi, 0, 0))."""

    orientation: Orientation = Field(
        default_factory=lambda: Orientation(rotvec_rad=(math.pi, 0.0, 0.0)))


class LinearTrajectory(_Base):
    """Sideways: ``n_poses`` evenly spaced from ``start_m`` along ``direction`` for ``length_m``."""

    type: Literal["linear"]
    start_m: Vec3
    direction: Vec3 = (0.0, 1.0, 0.0)
    length_m: Length_m
    n_poses: PoseCount

    def poses(self) -> list[Pose]:
        d = _unit(self.direction, "direction")
        return [self.orientation.pose_at(np.add(self.start_m, d * s))
                for s in _steps(self.length_m, self.n_poses)]


class ApproachTrajectory(_Base):
    """Towards an object: from ``start_m`` towards ``target_m`` by ``distance_m`` in total."""

    type: Literal["approach"]
    start_m: Vec3
    target_m: Vec3
    distance_m: Length_m
    n_poses: PoseCount

    def poses(self) -> list[Pose]:
        d = _unit(np.subtract(self.target_m, self.start_m), "target_m - start_m")
        return [self.orientation.pose_at(np.add(self.start_m, d * s))
                for s in _steps(self.distance_m, self.n_poses)]


class DiagonalTrajectory(_Base):
    """Linear + approach: sideways by ``length_m`` while closing in by ``approach_m``."""

    type: Literal["diagonal"]
    start_m: Vec3
    direction: Vec3 = (0.0, 1.0, 0.0)
    approach_direction: Vec3 = (1.0, 0.0, 0.0)
    length_m: Length_m
    approach_m: Length_m
    n_poses: PoseCount

    def poses(self) -> list[Pose]:
        side = _unit(self.direction, "direction")
        fwd = _unit(self.approach_direction, "approach_direction")
        fr = _steps(1.0, self.n_poses)
        return [self.orientation.pose_at(np.add(self.start_m, side * f * self.length_m
                                                + fwd * f * self.approach_m)) for f in fr]


class GridTrajectory(_Base):
    """A ``rows x cols`` grid centred on ``center_m``, spanned by ``row_direction`` and
    ``col_direction``, visited boustrophedon (snake order, no long return moves)."""

    type: Literal["grid"]
    center_m: Vec3
    rows: PoseCount
    cols: PoseCount
    spacing_m: Length_m
    row_direction: Vec3 = (0.0, 0.0, -1.0)
    col_direction: Vec3 = (0.0, 1.0, 0.0)

    @model_validator(mode="after")
    def _size(self) -> GridTrajectory:
        if self.rows * self.cols > MAX_POSES:
            raise ValueError(f"rows x cols = {self.rows} x {self.cols} is more than the "
                             f"{MAX_POSES} poses a session may have")
        return self

    def poses(self) -> list[Pose]:
        r_dir = _unit(self.row_direction, "row_direction")
        c_dir = _unit(self.col_direction, "col_direction")
        out = []
        for r in range(self.rows):
            cols = range(self.cols) if r % 2 == 0 else reversed(range(self.cols))
            for c in cols:
                offset = (r - (self.rows - 1) / 2) * r_dir + (c - (self.cols - 1) / 2) * c_dir
                out.append(self.orientation.pose_at(np.add(self.center_m,
                                                           offset * self.spacing_m)))
        return out


class ArcTrajectory(StrictModel):
    """Orbit around ``target_m`` about the vertical axis at ``radius_m`` and ``height_m``
    above the target, from ``start_angle_deg`` to ``end_angle_deg``; always aimed at the target."""

    type: Literal["arc"]
    target_m: Vec3
    radius_m: Length_m
    height_m: Coord_m = 0.0
    start_angle_deg: Angle_deg
    end_angle_deg: Angle_deg
    n_poses: PoseCount
    up: Vec3 = (0.0, 0.0, 1.0)

    def poses(self) -> list[Pose]:
        angles = np.radians(np.linspace(self.start_angle_deg, self.end_angle_deg, self.n_poses))
        t = np.asarray(self.target_m)
        return [Pose.look_at(t + [self.radius_m * math.cos(a), self.radius_m * math.sin(a),
                                  self.height_m], t, self.up) for a in angles]


class WaypointsTrajectory(StrictModel):
    """Explicit poses, inline or from a CSV/YAML file (``x,y,z,rx,ry,rz``: metres, UR
    rotation vector in radians). A relative ``file`` is resolved against the config's folder."""

    type: Literal["waypoints"]
    poses_ur: list[WaypointRow] | None = Field(None, max_length=MAX_POSES)
    file: Path | None = None

    @model_validator(mode="after")
    def _one(self) -> WaypointsTrajectory:
        if (self.poses_ur is None) == (self.file is None):
            raise ValueError("give exactly one of poses_ur or file")
        return self

    def poses(self) -> list[Pose]:
        rows = self.poses_ur if self.poses_ur is not None else load_waypoints(self.file)
        return [Pose(np.array(r[:3]), rotvec_to_matrix(r[3:])) for r in rows]


class CalibrationBoard(StrictModel):
    """The printed ChArUco board as measured (``trajectory.board``; rlff.calib.board)."""

    squares: tuple[int, int] = (5, 4)
    square_m: float = Field(0.03, gt=0, description="measured square side, m")
    marker_m: float = Field(0.022, gt=0, description="measured marker side, m")
    dictionary: str = "DICT_4X4_50"

    def spec(self) -> CharucoBoardSpec:
        return CharucoBoardSpec(tuple(self.squares), self.square_m, self.marker_m,
                                self.dictionary)

    @model_validator(mode="after")
    def _valid(self) -> CalibrationBoard:
        try:
            self.spec()
        except BoardError as e:
            raise ValueError(str(e)) from None
        return self


class CalibrationTrajectory(StrictModel):
    """Poses viewing a calibration board (``rlff-capture calibrate``): at every distance in
    ``distances_m`` from the aim point, one pose straight along the board normal and, for
    every tilt in ``tilts_deg`` (angle between the optical axis and the normal), poses from
    ``n_azimuths`` directions evenly around the normal (so a tilt appears as +- tilt). Aim
    points cycle over the board centre and ``aim_spread_m`` either side along the board axes,
    so the board falls on different parts of the field of view; ``roll_deg`` rolls the camera
    about its axis alternately. Always aimed at the board; ``up`` picks the image's up
    direction (must not be the normal)."""

    type: Literal["calibration"]
    board: CalibrationBoard = Field(default_factory=CalibrationBoard)
    board_center_m: Vec3
    board_normal: Vec3 = (0.0, 0.0, 1.0)
    distances_m: list[float] = Field(min_length=1)
    tilts_deg: list[float] = Field(default_factory=lambda: [20.0, 35.0], min_length=1)
    n_azimuths: int = Field(4, ge=2, le=36)
    aim_spread_m: float = Field(0.0, ge=0)
    roll_deg: list[float] = Field(default_factory=lambda: [0.0])
    up: Vec3 = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _geometry(self) -> CalibrationTrajectory:
        if min(self.distances_m) <= 0:
            raise ValueError(f"distances_m {self.distances_m} must all be positive")
        if not all(0 < t < 80 for t in self.tilts_deg):
            raise ValueError(f"tilts_deg {self.tilts_deg} must lie in (0, 80)")
        if max(self.tilts_deg) < 30:
            raise ValueError(f"tilts_deg {self.tilts_deg}: a calibration needs tilts of at "
                             "least 30 deg (focal length and distortion are not separable "
                             "from views that all face the board)")
        n = _unit(self.board_normal, "board_normal")
        if np.linalg.norm(np.cross(n, _unit(self.up, "up"))) < 0.5:
            raise ValueError("up must not be (nearly) parallel to board_normal")
        return self

    def poses(self) -> list[Pose]:
        n = _unit(self.board_normal, "board_normal")
        e1 = _unit(np.cross(self.up, n), "up x board_normal")
        e2 = np.cross(n, e1)
        c = np.asarray(self.board_center_m, float)
        aims = [c] + [c + sign * self.aim_spread_m * e for e in (e1, e2) for sign in (1, -1)]
        if self.aim_spread_m == 0:
            aims = [c]
        out: list[Pose] = []
        for d in self.distances_m:
            dirs = [n] + [math.cos(math.radians(t)) * n + math.sin(math.radians(t))
                          * (math.cos(a) * e1 + math.sin(a) * e2)
                          for t in self.tilts_deg
                          for a in np.arange(self.n_azimuths) * 2 * math.pi / self.n_azimuths]
            for v in dirs:
                aim = aims[len(out) % len(aims)]
                roll = math.radians(self.roll_deg[len(out) % len(self.roll_deg)])
                pose = Pose.look_at(aim + d * v, aim, self.up)
                out.append(pose @ Pose(np.zeros(3), rotvec_to_matrix([0.0, 0.0, roll])))
        return out


def load_waypoints(path: Path | None) -> list[tuple[float, ...]]:
    """Read ``x,y,z,rx,ry,rz`` rows from CSV (header optional) or YAML (list of 6-lists).

    Raises FileNotFoundError naming the path, ValueError naming the bad row.
    """
    if path is None or not Path(path).is_file():
        raise FileNotFoundError(f"waypoints file not found: {path}")
    path = Path(path)
    if path.stat().st_size > MAX_WAYPOINT_FILE_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes, more than the "
                         f"{MAX_WAYPOINT_FILE_BYTES} a waypoints file may have")
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            rows = strict_yaml_loads(path.read_text()) or []
        except StrictYamlError as e:
            raise ValueError(f"{path}: not valid YAML: {e}") from None
        if not isinstance(rows, list):
            raise ValueError(f"{path}: expected a list of [x, y, z, rx, ry, rz] rows")
    else:
        with path.open(newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
        if rows and not _is_number(rows[0][0]):
            rows = rows[1:]
    if len(rows) > MAX_POSES:
        raise ValueError(f"{path}: {len(rows)} rows, more than the {MAX_POSES} poses a "
                         "session may have")
    out = []
    for n, row in enumerate(rows, 1):
        try:
            if isinstance(row, str | bytes) or any(isinstance(v, bool) for v in row):
                raise TypeError
            values = tuple(float(v) for v in row)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{path}: row {n} is not six numbers: {str(row)[:80]}") from None
        if len(values) != 6:
            raise ValueError(f"{path}: row {n} has {len(values)} values, expected 6 "
                             "(x, y, z, rx, ry, rz)")
        if not all(math.isfinite(v) for v in values) or max(map(abs, values[:3])) > 100 \
                or max(map(abs, values[3:])) > 10:
            raise ValueError(f"{path}: row {n} is not six finite numbers within +-100 m and "
                             f"+-10 rad: {values}")
        out.append(values)
    return out


MAX_WAYPOINT_FILE_BYTES = 2_000_000

TrajectorySpec = Annotated[
    LinearTrajectory | ApproachTrajectory | DiagonalTrajectory | GridTrajectory
    | ArcTrajectory | WaypointsTrajectory | CalibrationTrajectory, Field(discriminator="type")]


def _unit(v: object, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if not n >= 1e-12:
        raise ValueError(f"{name} must be a non-zero vector")
    return a / n


def _steps(total: float, n: int) -> np.ndarray:
    return np.linspace(0.0, total, n) if n > 1 else np.zeros(1)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


# ---- timing ---------------------------------------------------------------------------------
def path_length_m(poses: list[Pose]) -> float:
    return float(sum(a.distance_to(b)[0] for a, b in zip(poses, poses[1:], strict=False)))
