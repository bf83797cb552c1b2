"""Small simulated sessions for the dataset-check tests and benchmark (a few seconds each)."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import sim_config

#: a textured table and a glass sphere on a 480 x 336 px sensor: ~0.15 s per capture to check
SMALL_SCENE = {
    "seed": 3, "camera": None,
    "lenslet": {"width_px": 480, "height_px": 336, "focal_length_m": 1.87e-3,
                "calibration_steps": [[0, 0]], "lens_pitch_m": 1e-5,
                "mla_distance_m": 2.03e-5},
    "planes": [{"center_m": [0.4, 0.0, 0.0], "size_m": [1.2, 1.2],
                "texture": {"kind": "blobs", "feature_size_m": 0.02}}],
    "refractive_objects": [{"kind": "sphere", "center_m": [0.4, 0.0, 0.08],
                            "radius_m": 0.05}],
}


def make_sessions(out: Path, n_sessions: int, n_poses: int = 5,
                  lenslet_px: tuple[int, int] = (480, 336)) -> list[Path]:
    """Record ``n_sessions`` simulated sessions (different seeds and paths) into ``out``."""
    from acquisition.config import parse_config
    from acquisition.session import SessionRuntime, run_session
    from drivers.clock import ManualClock

    paths = []
    for k in range(n_sessions):
        scene = {**SMALL_SCENE, "seed": 3 + k,
                 "lenslet": {**SMALL_SCENE["lenslet"], "width_px": lenslet_px[0],
                             "height_px": lenslet_px[1]}}
        cfg = sim_config(out, session={"name": f"s{k}", "output_dir": str(out)},
                         trajectory={"n_poses": n_poses, "length_m": 0.08,
                                     "start_m": [0.4, -0.04 + 0.005 * k, 0.55]},
                         scene=scene)
        cfg["scene"].pop("camera", None)
        paths.append(run_session(parse_config(cfg), runtime=SessionRuntime(
            out_dir=out, clock=ManualClock())).path)
    return paths
