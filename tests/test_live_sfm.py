"""The on-line SfM result goes into the file: sparse points and capture poses, aligned to the
arm's ``base`` frame once the similarity is determined."""

from __future__ import annotations

import base64
import json

import numpy as np

from rlff import session as S
from tests.test_quality import N_POSES, pictures, replay_config, run  # noqa: F401 - fixture


def test_sfm_points_and_poses_are_recorded_next_to_the_arm(make_sim_config, tmp_path,
                                                          pictures):  # noqa: F811
    s = run(replay_config(make_sim_config, tmp_path, pictures,
                          [f"v{n}" for n in range(N_POSES)]))
    assert s.topics[S.TOPIC_SFM_POINTS].messages >= 1
    with s.path.open("rb") as f:
        reader = S.open_reader(f)
        last = {ch.topic: json.loads(m.data) for _s, ch, m in reader.iter_messages(
            topics=[S.TOPIC_SFM_POINTS, S.TOPIC_SFM_POSES, S.TOPIC_SFM_TF])}
    cloud = last[S.TOPIC_SFM_POINTS]
    pts = np.frombuffer(base64.b64decode(cloud["data"]), "<f4").reshape(-1, 3)
    assert len(pts) >= 10 and np.isfinite(pts).all() and cloud["point_stride"] == 12
    poses = last[S.TOPIC_SFM_POSES]["poses"]
    assert len(poses) >= 3
    assert S.TOPIC_SFM_TF in last  # aligned to base
    arm = np.array([c.measured_pose.translation_m for c in s.good_captures])
    est = np.array([[p["position"][k] for k in "xyz"] for p in poses])
    assert len(est) == len(arm)  # every view registered, listed in capture order
    err = np.linalg.norm(est - arm, axis=1)
    # aligned to base: on average within one 30 mm step of its own arm pose, and in the same
    # order along the path (the check's accuracy itself is the quality-check issue's business;
    # unaligned, the model's frame is arbitrary and these fail by metres)
    assert err.mean() < 0.03, err
    step = arm[-1] - arm[0]
    assert np.all(np.diff(est @ step) > 0), est
