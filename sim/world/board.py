"""A ChArUco calibration board in the simulated world (``scene.boards``).

The board is a textured plane whose texture is the board image
(:meth:`rlff.calib.board.CharucoBoardSpec.image`), so it is rendered through every camera
model -- the pinhole grid and the lenslet sensor -- like any other surface.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, model_validator

from drivers.settings import StrictModel
from rlff.calib.board import BoardError, CharucoBoardSpec
from rlff.geometry import Pose

Vec3 = tuple[float, float, float]


class BoardSettings(StrictModel):
    """One printed ChArUco board lying in the scene. ``normal`` faces the camera; board x runs
    along ``x_hint`` projected into the plane (as a plane's texture does)."""

    center_m: Vec3 = (0.4, 0.0, 0.0)
    normal: Vec3 = (0.0, 0.0, 1.0)
    x_hint: Vec3 = (1.0, 0.0, 0.0)
    squares: tuple[int, int] = (8, 6)
    square_m: float = Field(0.03, gt=0)
    marker_m: float = Field(0.022, gt=0)
    dictionary: str = "DICT_5X5_100"
    texels_per_square: int = Field(120, ge=16, le=1024)

    @model_validator(mode="after")
    def _valid_board(self) -> BoardSettings:
        try:
            self.spec()
        except BoardError as e:
            raise ValueError(str(e)) from None
        return self

    def spec(self) -> CharucoBoardSpec:
        return CharucoBoardSpec(tuple(self.squares), self.square_m, self.marker_m,
                                self.dictionary)

    def texture(self) -> np.ndarray:
        """RGB float32 board image in [0.03, 0.97] (printed black is not perfectly black)."""
        g = self.spec().image(self.texels_per_square).astype(np.float32) / 255.0
        return np.repeat((0.03 + 0.94 * g)[..., None], 3, axis=2)

    def board_pose(self, e1: np.ndarray, e2: np.ndarray) -> Pose:
        """Board frame (OpenCV: origin at the first square's outer corner, z into the board)
        in the base frame, given the plane's in-plane axes."""
        w, h = self.spec().size_m
        origin = np.asarray(self.center_m, float) - 0.5 * w * e1 - 0.5 * h * e2
        return Pose(origin, np.column_stack([e1, e2, np.cross(e1, e2)]))
