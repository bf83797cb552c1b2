"""SfM on synthetic captures: 3-D points seen by known cameras, consistent random descriptors."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from rlff.geometry import Pose, rotvec_to_matrix
from rlff.lightfield import LightField
from rlff.metrics import scene_metrics, trajectory_error
from rlff.sfm import (
    FrameFeatures,
    IncrementalSfM,
    SfmOptions,
    ViewFeatures,
    frame_features,
    reconstruct,
)
from rlff.sfm.features import (
    END_BACK,
    END_FRONT,
    END_NONE,
    END_SINGLE,
    central_camera,
    characteristic_points,
    rootsift_to_colmap,
    stereo_cameras,
)
from rlff.sfm.matching import match_views

F_PX, W_PX, H_PX, BASE_M = 150.0, 160, 120, 0.01


def make_lf(n_views: int = 5) -> LightField:
    """Small synthetic LF: view pitch BASE_M, focal F_PX, principal point at image centre."""
    c = n_views // 2
    cx, cy = (W_PX - 1) / 2, (H_PX - 1) / 2
    h = np.zeros((5, 5))
    h[0, 0] = h[1, 1] = BASE_M
    h[0, 4] = h[1, 4] = -BASE_M * c
    h[2, 2] = h[3, 3] = 1.0 / F_PX
    h[2, 4], h[3, 4] = -cx / F_PX, -cy / F_PX
    h[4, 4] = 1.0
    return LightField(np.zeros((n_views, n_views, H_PX, W_PX), np.float32), h, D=1.0)


@dataclass
class FakeRLFF:
    px: np.ndarray
    py: np.ndarray
    pz1: np.ndarray
    pz2: np.ndarray
    descriptors: np.ndarray


class Scene:
    """World points with a back end ``dz_m`` behind (along world z) for refracted ones."""

    def __init__(self, n_points: int = 250, seed: int = 1, dz_m: float = 0.06) -> None:
        rng = np.random.default_rng(seed)
        self.points = rng.uniform([-0.35, -0.25, 0.9], [0.35, 0.25, 1.3], (n_points, 3))
        self.refracted = rng.random(n_points) < 0.5
        self.dz = np.where(self.refracted, dz_m, 0.0)
        self.desc = np.abs(rng.normal(size=(n_points, 128))).astype(np.float32)

    def rlff(self, world_from_cam: Pose) -> FakeRLFF:
        p = world_from_cam.inverse().apply(self.points)
        return FakeRLFF(p[:, 0], p[:, 1], p[:, 2], p[:, 2] + self.dz, self.desc)


def translating_poses(n: int) -> list[Pose]:
    """Cameras translating in a plane (R = I keeps back ends consistent world points)."""
    return [Pose(np.array([-0.12 + 0.24 * i / (n - 1), 0.04 * np.sin(1.3 * i), 0.0]), np.eye(3))
            for i in range(n)]


def test_central_and_stereo_cameras_from_H() -> None:
    lf = make_lf()
    cam = central_camera(lf)
    assert np.allclose(cam.K, [[F_PX, 0, (W_PX - 1) / 2], [0, F_PX, (H_PX - 1) / 2], [0, 0, 1]])
    assert np.allclose(cam.centre_m, 0.0)
    left, right = stereo_cameras(lf)
    assert left.view_ji == (2, 1) and right.view_ji == (2, 3)
    assert np.allclose(right.centre_m - left.centre_m, [2 * BASE_M, 0, 0])
    # a point on the optical axis projects to the principal point in COLMAP pixels (+0.5)
    uv, ok = cam.project(np.array([[0.0, 0.0, 1.0]]))
    assert ok[0] and np.allclose(uv[0], [W_PX / 2, H_PX / 2])


def test_characteristic_points_and_projection() -> None:
    lf = make_lf()
    r = FakeRLFF(np.array([0.1, 0.0]), np.array([0.0, -0.05]), np.array([1.0, 2.0]),
                 np.array([1.5, 2.0]), np.ones((2, 128), np.float32))
    pts, ends, src = characteristic_points(r)
    assert ends.tolist() == [END_FRONT, END_SINGLE, END_BACK]
    assert src.tolist() == [0, 1, 0]
    ff = frame_features(lf, "rlff-mono", r)
    kp = ff.views[0].keypoints_px
    cx, cy = (W_PX - 1) / 2 + 0.5, (H_PX - 1) / 2 + 0.5
    assert np.allclose(kp, [[cx + F_PX * 0.1, cy], [cx, cy - F_PX * 0.025],
                            [cx + F_PX * 0.1 / 1.5, cy]])
    # both ends share the RLFF's descriptor, scaled like COLMAP SIFT
    d = ff.views[0].descriptors
    assert np.array_equal(d[0], d[2]) and d.dtype == np.uint8
    assert int(d[0, 0]) == round(512 / np.sqrt(128))
    stereo = frame_features(lf, "rlff-stereo", r)
    assert len(stereo.views) == 2
    # the left view sees the point further right (disparity f * b / z)
    dx = stereo.views[0].keypoints_px[0, 0] - stereo.views[1].keypoints_px[0, 0]
    assert dx == pytest.approx(F_PX * 2 * BASE_M / 1.0)


def test_rootsift_to_colmap_saturates() -> None:
    d = np.zeros((1, 128))
    d[0, 0] = 1.0
    assert rootsift_to_colmap(d)[0, 0] == 255


def test_front_and_back_ends_never_match_each_other() -> None:
    lf = make_lf()
    scene = Scene()
    poses = translating_poses(3)
    f = [frame_features(lf, "rlff-mono", scene.rlff(p)).views[0] for p in poses]
    m = match_views(f[0], f[1])
    assert len(m) > 100
    e0, e1 = f[0].ends[m[:, 0]], f[1].ends[m[:, 1]]
    assert not np.any((e0 == END_FRONT) & (e1 == END_BACK))
    assert not np.any((e0 == END_BACK) & (e1 == END_FRONT))
    assert np.all(f[0].source_index[m[:, 0]] == f[1].source_index[m[:, 1]])
    assert np.any(e0 == END_BACK)  # back ends do get matched (to back ends)


def _assert_trajectory(result, poses, tol_mm: float, tol_deg: float) -> None:
    traj = result.trajectory()
    assert all(p is not None for p in traj)
    t_mm, r_deg = trajectory_error(traj, poses)
    assert t_mm < tol_mm and r_deg < tol_deg


def test_rlff_mono_all_registered_and_trajectory_exact() -> None:
    lf, scene, poses = make_lf(), Scene(), translating_poses(7)
    frames = [frame_features(lf, "rlff-mono", scene.rlff(p)) for p in poses]
    result = reconstruct(frames, SfmOptions(seed=3))
    assert result.converged
    _assert_trajectory(result, poses, 0.05, 0.01)
    m = scene_metrics(result)
    assert m.converged and m.n_registered == 7
    assert m.precision > 0.9 and m.track_length > 3


def test_rlff_stereo_is_metric_without_alignment_scale() -> None:
    lf, scene = make_lf(), Scene(seed=2)
    rot = [rotvec_to_matrix([0.0, 0.03 * i, 0.01 * i]) for i in range(6)]
    poses = [Pose(p.translation_m, r) for p, r in zip(translating_poses(6), rot, strict=True)]
    scene.dz[:] = 0.0  # rotating cameras: Lambertian features only
    frames = [frame_features(lf, "rlff-stereo", scene.rlff(p)) for p in poses]
    result = reconstruct(frames, SfmOptions(seed=0))
    assert result.converged
    traj = result.trajectory()
    # metric: distances between captures match the reference without any scaling
    for a, b in ((0, 5), (1, 3)):
        d_est = np.linalg.norm(traj[a].translation_m - traj[b].translation_m)
        d_ref = np.linalg.norm(poses[a].translation_m - poses[b].translation_m)
        assert d_est == pytest.approx(d_ref, rel=1e-3)
    _assert_trajectory(result, poses, 0.05, 0.01)


def test_colmap_matcher_option_on_plain_features() -> None:
    """The paper's approach (COLMAP's own matching) runs; features without ends here."""
    lf, scene, poses = make_lf(), Scene(seed=4), translating_poses(5)
    cam = central_camera(lf)
    frames = []
    for p in poses:
        uv, ok = cam.project(p.inverse().apply(scene.points))
        n = int(ok.sum())
        view = ViewFeatures(uv[ok], rootsift_to_colmap(scene.desc[ok]),
                            np.full(n, END_NONE, np.int8), np.flatnonzero(ok))
        frames.append(FrameFeatures("sift-mono", (view,), (cam,), cam))
    result = reconstruct(frames, SfmOptions(matcher="colmap", seed=1))
    assert result.converged
    assert sum(s.n_inliers for s in result.pair_stats.values()) > 0
    _assert_trajectory(result, poses, 0.05, 0.01)


def test_pose_priors_put_model_in_arm_frame() -> None:
    lf, scene, poses = make_lf(), Scene(seed=5), translating_poses(6)
    frames = [frame_features(lf, "rlff-mono", scene.rlff(p)) for p in poses]
    result = reconstruct(frames, SfmOptions(seed=0, use_pose_priors=True, prior_sigma_m=0.001),
                         world_from_central=poses)
    assert result.converged and result.prior_aligned
    centres = np.array([p.translation_m for p in result.trajectory()])
    assert np.allclose(centres, [p.translation_m for p in poses], atol=2e-3)


def test_incremental_sfm_registers_views_one_by_one() -> None:
    lf, scene, poses = make_lf(), Scene(seed=6), translating_poses(7)
    with IncrementalSfM(SfmOptions(seed=0, init_min_tri_angle_deg=4.0)) as sfm:
        statuses = [sfm.add_view(frame_features(lf, "rlff-mono", scene.rlff(p)), p)
                    for p in poses]
        traj = [sfm.world_from_central(i) for i in range(len(poses))]
    assert not statuses[0].registered
    assert all(s.registered for s in statuses[2:])
    last = statuses[-1]
    assert last.model_n_frames == 7 and last.n_inliers > 100
    assert last.reprojection_error_px < 0.1 and last.elapsed_s > 0
    assert all(p is not None for p in traj)
    t_mm, r_deg = trajectory_error(traj, poses)
    assert t_mm < 0.1 and r_deg < 0.01


def test_simworld_rlff_mono_converges() -> None:
    """SimWorld renders around the nominal pose: RLFF-mono registers all captures."""
    sim_world = pytest.importorskip("sim.world.simworld")
    from rlff.features import extract_rlff
    from sim.world.scene import SceneSettings

    settings = SceneSettings()
    world = sim_world.SimWorld(settings)
    nom = settings.nominal_camera
    base = Pose.from_rotvec(*nom.xyz_m, *nom.rotvec_rad)
    poses = [base @ Pose(np.array([0.03 * np.cos(a), 0.03 * np.sin(a), 0.0]), np.eye(3))
             for a in np.linspace(0, 1.5 * np.pi, 6)]
    frames = []
    for p in poses:
        lf = world.render_lightfield(p)
        frames.append(frame_features(lf, "rlff-mono", extract_rlff(lf, "fast")))
    # Small sensor, 3 cm baseline at 0.6 m: few points triangulate well, so COLMAP's default
    # inlier thresholds (100 / 30) leave a view out depending on a handful of features.
    options = SfmOptions(seed=0, init_min_tri_angle_deg=2.0, init_min_num_inliers=30,
                         abs_pose_min_num_inliers=15)
    result = reconstruct(frames, options)
    assert result.converged
    t_mm, r_deg = trajectory_error(result.trajectory(), poses)
    assert t_mm < 10.0 and r_deg < 2.0


def test_refracted_handling_options() -> None:
    """ends (the paper's) keeps both characteristic points, drop removes refracted
    features, observed puts each where it is seen in the central view."""
    from types import SimpleNamespace

    from rlff.lightfield import LightField
    from rlff.sfm.features import SfmFeatureError, central_camera, refracted_as

    H = np.eye(5)
    H[0, 0] = H[1, 1] = 1e-3                       # s, t from view index (m)
    H[2, 2] = H[3, 3] = 2e-3                       # u, v from pixel index
    H[2, 4] = H[3, 4] = -2e-3 * 31.5
    lf = LightField(np.zeros((5, 5, 64, 64), np.float32), H, 1.0)
    cam = central_camera(lf)
    desc = np.abs(np.random.default_rng(0).normal(size=(2, 128))).astype(np.float32)
    rl = SimpleNamespace(px=np.array([0.01, -0.02]), py=np.array([0.0, 0.01]),
                         pz1=np.array([0.5, 0.4]), pz2=np.array([0.5, 0.7]),
                         k=np.array([40.0, 12.0]), l=np.array([31.0, 20.0]),
                         descriptors=desc, refracted=np.array([False, True]))
    ends = refracted_as(rl, cam, "ends")
    np.testing.assert_array_equal(ends.pz2, [0.5, 0.7])  # refracted: both ends kept
    assert ends.px[1] == rl.px[1] and ends.pz1[1] == rl.pz1[1]
    dropped = refracted_as(rl, cam, "drop")
    assert len(dropped.px) == 1 and dropped.pz1[0] == 0.5
    seen = refracted_as(rl, cam, "observed")
    uv, ok = cam.project(np.column_stack([seen.px, seen.py, seen.pz1]))
    np.testing.assert_allclose(uv[1], [12.5, 20.5], atol=1e-9)  # where it is seen
    assert seen.pz1[1] == seen.pz2[1] == pytest.approx(0.55)
    for moved in (ends, dropped, seen):
        # Lambertian: one point exactly where the feature is seen (k, l), at its depth,
        # not a projection of the (noisy) characteristic point
        uv, _ = cam.project(np.column_stack([moved.px, moved.py, moved.pz1])[:1])
        np.testing.assert_allclose(uv[0], [40.5, 31.5], atol=1e-9)
        assert moved.pz1[0] == moved.pz2[0] == 0.5
    pts, ends_lbl, _ = characteristic_points(ends)
    assert list(ends_lbl) == [END_SINGLE, END_FRONT, END_BACK]  # no duplicated Lambertian end
    with pytest.raises(SfmFeatureError, match="choose one of"):
        refracted_as(rl, cam, "mirror")


def test_sift_range_is_declared_not_guessed() -> None:
    """A [0, 1] light field whose values reach 1.01 (noise, devignetting) still gives SIFT
    features; the old max-based guess took it as 0-255 and found none."""
    from rlff.sfm.features import SfmFeatureError, sift_view_features, to_uint8

    rng = np.random.default_rng(3)
    img = np.clip(rng.random((96, 128)), 0, 1).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 1.5) * 0.9
    img = (img - img.min()) / (img.max() - img.min())
    over = img.copy()
    over[10, 10] = 1.01
    n_ref = sift_view_features(img).n
    assert n_ref > 20
    assert sift_view_features(over).n == pytest.approx(n_ref, rel=0.05)  # old code: 0
    assert to_uint8(np.array([[0.0, 0.5, 1.01]]), (0.0, 1.0)).tolist() == [[0, 128, 255]]
    assert to_uint8(np.array([[0.0, 127.5, 255.0]]), (0.0, 255.0)).tolist() == [[0, 128, 255]]
    with pytest.raises(SfmFeatureError, match="value_range"):
        to_uint8(img, (1.0, 1.0))


def test_frame_features_of_a_lightfield_reaching_1_01() -> None:
    """frame_features on a light field with values up to 1.01: SIFT methods find the same
    features as on the clipped one."""
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.random((H_PX, W_PX)).astype(np.float32), (0, 0), 1.5)
    base = (base - base.min()) / (base.max() - base.min())
    data = np.ascontiguousarray(np.broadcast_to(base * 1.01, (5, 5, H_PX, W_PX)))
    lf = LightField(data.astype(np.float32), make_lf().H, D=1.0)
    assert lf.data.max() > 1.0
    clipped = LightField(np.clip(lf.data, 0, 1), lf.H, D=1.0)
    for method in ("sift-mono", "sift-stereo"):
        n = frame_features(lf, method).views[0].n
        assert n > 20 and n == pytest.approx(frame_features(clipped, method).views[0].n, rel=0.1)


def test_hybrid_drops_sift_points_in_refracted_regions() -> None:
    """rlff-hybrid: central-view SIFT without the points next to refracted RLFFs; when
    (nearly) the whole view is refracted it keeps them all."""
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.random((H_PX, W_PX)).astype(np.float32), (0, 0), 1.5)
    base = (base - base.min()) / (base.max() - base.min())
    lf = LightField(np.ascontiguousarray(np.broadcast_to(base, (5, 5, H_PX, W_PX))),
                    make_lf().H, D=1.0)
    sift = frame_features(lf, "sift-mono").views[0]
    left = sift.keypoints_px[:, 0] < W_PX / 2
    kl = sift.keypoints_px[left] - 0.5  # refracted RLFFs on the left half
    n = len(kl)

    def rl(refr: np.ndarray) -> SimpleNamespace:
        return SimpleNamespace(px=np.zeros(n), py=np.zeros(n), pz1=np.full(n, 0.5),
                               pz2=np.full(n, 0.6), k=kl[:, 0], l=kl[:, 1],
                               descriptors=np.ones((n, 128), np.float32), refracted=refr)

    hybrid = frame_features(lf, "rlff-hybrid", rl(np.ones(n, bool)), refracted="drop")
    kept = hybrid.views[0].keypoints_px
    assert 0 < len(kept) < sift.n and np.all(kept[:, 0] > W_PX / 2 - 0.05 * W_PX - 1)
    assert hybrid.views[0].n == pytest.approx(sift.n - left.sum(), abs=0.2 * sift.n)
    # all Lambertian: hybrid is plain SIFT; with ends, the refracted RLFFs are added
    assert frame_features(lf, "rlff-hybrid", rl(np.zeros(n, bool))).views[0].n == sift.n
    ends = frame_features(lf, "rlff-hybrid", rl(np.ones(n, bool)), refracted="ends").views[0]
    assert set(np.unique(ends.ends)) == {END_NONE, END_FRONT, END_BACK}
    everywhere = SimpleNamespace(px=np.zeros(sift.n), py=np.zeros(sift.n),
                                 pz1=np.full(sift.n, 0.5), pz2=np.full(sift.n, 0.6),
                                 k=sift.keypoints_px[:, 0] - 0.5,
                                 l=sift.keypoints_px[:, 1] - 0.5,
                                 descriptors=np.ones((sift.n, 128), np.float32),
                                 refracted=np.ones(sift.n, bool))
    covered = frame_features(lf, "rlff-hybrid", everywhere, refracted="drop").views[0]
    assert covered.n == sift.n  # the refractor covers the view: SIFT is all there is
