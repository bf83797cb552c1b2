"""The simulated rig: one world and the camera's true pose, shared by the fake arm and camera.

The fake arm writes the pose it physically reached; the fake camera renders the world from it,
just as a real camera sees wherever the real arm put it. With a real arm driver (e.g. the UR
driver on the controller emulator) nobody writes the pose: ``pose_source`` (the arm's own
``state().pose``) is asked instead.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from rlff.geometry import Pose
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld


class SimRig:
    """Thread-safe: the arm's motion thread and the orchestrator both use it."""

    def __init__(self, scene: SceneSettings | None = None) -> None:
        self._scene = scene or SceneSettings()
        self._world: SimWorld | None = None
        self._lock = threading.Lock()
        self._camera_pose: Pose | None = None
        self.pose_source: Callable[[], Pose] | None = None

    @property
    def world(self) -> SimWorld:
        """The simulated world, built on first use (scene set-up takes a moment)."""
        with self._lock:
            if self._world is None:
                self._world = SimWorld(self._scene)
            return self._world

    @property
    def camera_pose(self) -> Pose | None:
        """True camera pose in the robot base frame, or None before the arm reports one.
        Falls back to ``pose_source`` (which may raise the arm's DriverError)."""
        with self._lock:
            pose = self._camera_pose
        if pose is None and self.pose_source is not None:
            return self.pose_source()
        return pose

    @camera_pose.setter
    def camera_pose(self, pose: Pose) -> None:
        with self._lock:
            self._camera_pose = pose
