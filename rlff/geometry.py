"""Rigid-body poses.

A :class:`Pose` is the transform of a child frame expressed in a parent frame:
``p_parent = R @ p_child + t``. Inside the project rotations are 3x3 matrices; Universal
Robots' rotation-vector convention (axis * angle, radians) and Foxglove's quaternions
(x, y, z, w) are converted only at the boundaries that need them.

Camera frames follow the OpenCV convention: x right, y down, z along the optical axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_EPS = 1e-12


def rotvec_to_matrix(rotvec_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector (axis * angle, rad) to a 3x3 rotation matrix."""
    r = np.asarray(rotvec_rad, dtype=float).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < _EPS:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix to rotation vector (rad), robust near 0 and pi."""
    q = matrix_to_quaternion(rotation)  # x, y, z, w with w >= 0
    sin_half = float(np.linalg.norm(q[:3]))
    if sin_half < _EPS:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(sin_half, q[3])
    return q[:3] / sin_half * angle


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix to a unit quaternion ``(x, y, z, w)`` with ``w >= 0``."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s,
                      (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s,
                      (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s,
                      0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quaternion_to_matrix(quat_xyzw: Sequence[float] | np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` to a 3x3 rotation matrix (normalised first)."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=float) / np.linalg.norm(quat_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_angle_rad(rotation: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, in [0, pi]."""
    c = (np.trace(rotation) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


_EYE3 = np.eye(3)


@dataclass(frozen=True, eq=False)
class Pose:
    """Rigid transform: ``translation_m`` (3,) in metres and ``rotation`` (3, 3)."""

    translation_m: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.translation_m, dtype=float).reshape(3).copy()
        r = np.asarray(self.rotation, dtype=float).reshape(3, 3).copy()
        # cheap checks (np.allclose and det cost ~50 us per pose, and every model pose,
        # trajectory and verdict makes thousands): finite, R R^T = I within 1e-6 (NaN fails
        # the comparison), det(R) = +1 (orthonormal rows: the triple product is exactly +-1)
        if not np.isfinite(t).all():
            raise ValueError("Pose has non-finite values")
        a = r.tolist()
        det = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
               - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
               + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))
        if not det > 0.0:
            raise ValueError("Pose has non-finite values" if not np.isfinite(r).all()
                             else "Pose rotation is not orthonormal with det +1")
        if not float(np.abs(r @ r.T - _EYE3).max()) <= 1e-6:
            raise ValueError("Pose rotation is not orthonormal with det +1")
        t.flags.writeable = False
        r.flags.writeable = False
        object.__setattr__(self, "translation_m", t)
        object.__setattr__(self, "rotation", r)

    @staticmethod
    def identity() -> Pose:
        return Pose(np.zeros(3), np.eye(3))

    @staticmethod
    def from_rotvec(x_m: float, y_m: float, z_m: float,
                    rx_rad: float, ry_rad: float, rz_rad: float) -> Pose:
        """From Universal Robots' ``[x, y, z, rx, ry, rz]`` (metres, rotation vector in rad)."""
        return Pose(np.array([x_m, y_m, z_m]), rotvec_to_matrix([rx_rad, ry_rad, rz_rad]))

    @staticmethod
    def from_ur(values: Sequence[float]) -> Pose:
        """From a 6-vector as returned by ``getActualTCPPose()``."""
        if len(values) != 6:
            raise ValueError(f"UR pose needs 6 values, got {len(values)}")
        return Pose.from_rotvec(*[float(v) for v in values])

    def to_ur(self) -> list[float]:
        """To Universal Robots' ``[x, y, z, rx, ry, rz]`` list."""
        return [*map(float, self.translation_m), *map(float, matrix_to_rotvec(self.rotation))]

    @staticmethod
    def from_quaternion(translation_m: Sequence[float], quat_xyzw: Sequence[float]) -> Pose:
        return Pose(np.asarray(translation_m, dtype=float), quaternion_to_matrix(quat_xyzw))

    def quaternion_xyzw(self) -> np.ndarray:
        return matrix_to_quaternion(self.rotation)

    @staticmethod
    def from_matrix(matrix: np.ndarray) -> Pose:
        m = np.asarray(matrix, dtype=float)
        return Pose(m[:3, 3], m[:3, :3])

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    @staticmethod
    def look_at(eye_m: Sequence[float], target_m: Sequence[float],
                up: Sequence[float] = (0.0, 0.0, 1.0)) -> Pose:
        """Camera pose (OpenCV axes) at ``eye_m`` whose optical axis points at ``target_m``.

        Raises ValueError when eye and target coincide or the view direction is parallel to
        ``up``.
        """
        eye = np.asarray(eye_m, dtype=float)
        z = np.asarray(target_m, dtype=float) - eye
        if np.linalg.norm(z) < 1e-9:
            raise ValueError("look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, -np.asarray(up, dtype=float))
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: view direction is parallel to 'up'")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return Pose(eye, np.column_stack([x, y, z]))

    def __matmul__(self, other: Pose) -> Pose:
        return Pose(self.rotation @ other.translation_m + self.translation_m,
                    self.rotation @ other.rotation)

    def inverse(self) -> Pose:
        rt = self.rotation.T
        return Pose(-rt @ self.translation_m, rt)

    def apply(self, points_m: np.ndarray) -> np.ndarray:
        """Transform points ``(..., 3)`` from the child frame into the parent frame."""
        return np.asarray(points_m) @ self.rotation.T + self.translation_m

    def distance_to(self, other: Pose) -> tuple[float, float]:
        """(translation distance in m, rotation angle in rad) between two poses."""
        return (float(np.linalg.norm(self.translation_m - other.translation_m)),
                rotation_angle_rad(self.rotation.T @ other.rotation))

    def interpolate(self, other: Pose, fraction: float) -> Pose:
        """Linear in translation, geodesic (slerp) in rotation; ``fraction`` in [0, 1]."""
        delta = matrix_to_rotvec(self.rotation.T @ other.rotation)
        t = self.translation_m + fraction * (other.translation_m - self.translation_m)
        return Pose(t, self.rotation @ rotvec_to_matrix(fraction * delta))

    def is_close(self, other: Pose, tol_m: float = 1e-9, tol_rad: float = 1e-9) -> bool:
        d_m, d_rad = self.distance_to(other)
        return d_m <= tol_m and d_rad <= tol_rad

    def to_dict(self) -> dict[str, list[float]]:
        return {"translation_m": [float(v) for v in self.translation_m],
                "quaternion_xyzw": [float(v) for v in self.quaternion_xyzw()]}

    @staticmethod
    def from_dict(d: dict[str, Sequence[float]]) -> Pose:
        return Pose.from_quaternion(d["translation_m"], d["quaternion_xyzw"])

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.4f}" for v in self.translation_m)
        r = ", ".join(f"{v:.4f}" for v in matrix_to_rotvec(self.rotation))
        return f"Pose(t_m=[{t}], rotvec_rad=[{r}])"
