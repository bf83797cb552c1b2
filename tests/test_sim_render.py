"""Simulated world: settings validation, rendering, ground truth across poses, captures."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from rlff.geometry import Pose, rotvec_to_matrix
from rlff.lytro.container import read_lfr
from sim.world.groundtruth import project_point
from sim.world.render import render_rays
from sim.world.scene import (
    BoxSettings,
    PlaneSettings,
    SceneSettings,
    SimCameraModel,
    SphereSettings,
    TextureSettings,
)
from sim.world.simworld import SimWorld

SMALL = SimCameraModel(n_views=(5, 5), n_pixels=(48, 64))


@pytest.fixture(scope="module")
def world() -> SimWorld:
    return SimWorld(SceneSettings())


@pytest.fixture(scope="module")
def pose(world: SimWorld) -> Pose:
    return world.settings.nominal_camera.to_pose()


def _bilinear(img: np.ndarray, k: np.ndarray, l: np.ndarray) -> np.ndarray:
    return cv2.remap(img, k.astype(np.float32)[None], l.astype(np.float32)[None],
                     cv2.INTER_LINEAR)[0]


# ---- settings ---------------------------------------------------------------------------------
def test_settings_reject_unknown_keys_with_the_key_named() -> None:
    with pytest.raises(ValidationError, match="colour"):
        SceneSettings.model_validate({"colour": 1})
    with pytest.raises(ValidationError, match="radius"):
        SceneSettings.model_validate({"refractive_objects": [
            {"kind": "sphere", "center_m": [0, 0, 0], "radius": 0.1}]})


@pytest.mark.parametrize("bad,needle", [
    ({"refractive_objects": [{"kind": "sphere", "center_m": [0, 0, 0], "radius_m": -1}]},
     "radius_m"),
    ({"refractive_objects": [{"kind": "toric_lens", "f1_m": 0.0}]}, "non-zero"),
    ({"refractive_objects": [{"kind": "prism"}]}, "prism"),
    ({"refractive_objects": [{"kind": "sphere", "center_m": [0, 0, 0], "radius_m": 0.1,
                              "ior": 0.9}]}, "ior"),
    ({"camera": {"n_views": [0, 9]}}, "n_views"),
    ({"planes": [{"normal": [0, 0, 0]}]}, "zero length"),
    ({"planes": [], "lambertian_objects": []}, "no textured surface"),
    ({"background_rgb": [2, 0, 0]}, "background_rgb"),
    ({"lenslet": {"D_m": 2.0}}, "plane_separation_m"),
])
def test_settings_reject_bad_values(bad: dict, needle: str) -> None:
    with pytest.raises(ValidationError, match=needle):
        SceneSettings.model_validate(bad)


def test_settings_from_config_dict_round_trip() -> None:
    cfg = {"seed": 3, "refractive_objects": [
        {"kind": "cylinder", "center_m": [0.4, 0, 0.3], "radius_m": 0.02, "length_m": 0.1},
        {"kind": "toric_lens", "axis_deg": 10}],
        "lambertian_objects": [{"kind": "box", "center_m": [0.3, 0.1, 0.02],
                                "size_m": [0.05, 0.05, 0.04]}]}
    s = SceneSettings.model_validate(cfg)
    assert [o.kind for o in s.refractive_objects] == ["cylinder", "toric_lens"]
    assert SceneSettings.model_validate(s.model_dump()) == s


# ---- rendering ------------------------------------------------------------------------------
def test_render_shape_range_and_intrinsics(world: SimWorld, pose: Pose) -> None:
    lf = world.render_lightfield(pose)
    J, I, L, K = world.lf_shape
    assert lf.data.shape == (J, I, L, K, 3) and lf.data.dtype == np.float32
    assert lf.data.min() >= 0.0 and lf.data.max() <= 1.0 and lf.data.std() > 0.05
    np.testing.assert_allclose(lf.rays(I // 2, J // 2, (K - 1) / 2, (L - 1) / 2), 0.0,
                               atol=1e-15)  # central view, central pixel: the optical axis
    assert lf.D == world.D


def test_render_is_seeded_and_reproducible(pose: Pose) -> None:
    a = SimWorld(SceneSettings(camera=SMALL)).render_lightfield(pose).data
    b = SimWorld(SceneSettings(camera=SMALL)).render_lightfield(pose).data
    c = SimWorld(SceneSettings(camera=SMALL, seed=8)).render_lightfield(pose).data
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 0.05


def test_render_rays_validates_shape(world: SimWorld, pose: Pose) -> None:
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        world.render_rays(pose, np.zeros((3, 3)))


def test_render_rays_matches_the_light_field(world: SimWorld, pose: Pose) -> None:
    lf = world.render_lightfield(pose)
    J, I, L, K = world.lf_shape
    j, i, l, k = 1, I - 2, L // 3, K // 4
    rays = lf.rays(i, j, k, l)
    by_world = world.render_rays(pose, rays[None])
    by_arrays = render_rays(world.scene, pose, *rays, world.D)
    np.testing.assert_allclose(by_world[0], lf.data[j, i, l, k], atol=1e-6)
    np.testing.assert_array_equal(by_arrays, by_world)


def test_lambertian_point_has_same_radiance_in_every_view(world: SimWorld, pose: Pose) -> None:
    """Rays through a non-refracted feature, u = -D/Pz (s - Px), all see the same colour."""
    gt = world.ground_truth(pose)
    idx = np.flatnonzero(~gt.refracted())[::7]
    s, t = np.meshgrid(np.linspace(-4e-3, 4e-3, 9), np.linspace(-4e-3, 4e-3, 9))
    st = np.stack([s.ravel(), t.ravel()], 1)
    for n in idx:
        uv = -world.D / gt.Pz1[n] * (st - [gt.Px[n], gt.Py[n]])
        rgb = world.render_rays(pose, np.hstack([st, uv]))
        assert np.ptp(rgb, axis=0).max() < 1e-4


def test_refracted_point_is_seen_along_the_model_rays(world: SimWorld, pose: Pose) -> None:
    """Through the toric lens, rays on the RLFF model's H2 see one colour; the Lambertian
    model (equal slopes at the true depth) does not."""
    gt = world.ground_truth(pose)
    refr = np.flatnonzero(gt.refracted())  # the lens sits on the optical axis: pick the
    J, I, L, K = world.lf_shape            # feature nearest the image centre (far from the rim)
    n = refr[np.argmin(np.linalg.norm(gt.kl[refr] - [(K - 1) / 2, (L - 1) / 2], axis=1))]
    s, t = np.meshgrid(np.linspace(-4e-3, 4e-3, 9), np.linspace(-4e-3, 4e-3, 9))
    st = np.stack([s.ravel(), t.ravel()], 1)
    model = world.render_rays(pose, np.hstack([st, (gt.H2[n] @ (st - [gt.Px[n], gt.Py[n]]).T).T]))
    assert np.ptp(model, axis=0).max() < 1e-4
    naive = -world.D / gt.points_cam[n, 2] * (st - gt.points_cam[n, :2])
    assert np.ptp(world.render_rays(pose, np.hstack([st, naive])), axis=0).max() > 1e-2


def test_supersampling_averages_sub_pixel_rays(pose: Pose) -> None:
    one = SimWorld(SceneSettings(camera=SMALL)).render_lightfield(pose).data
    cam4 = SMALL.model_copy(update={"supersampling": 3})
    three = SimWorld(SceneSettings(camera=cam4)).render_lightfield(pose).data
    assert three.shape == one.shape
    assert 0 < np.abs(three - one).mean() < 0.1
    assert three.std() < one.std()  # box filtering smooths


# ---- ground truth and poses -------------------------------------------------------------------
def test_lambertian_point_reprojects_with_the_relative_pose(world: SimWorld, pose: Pose) -> None:
    gt_a = world.ground_truth(pose)
    lam = ~gt_a.refracted()
    # pose B: 3 cm to the side and 4 deg of rotation
    delta = Pose(np.array([0.03, -0.01, 0.02]), rotvec_to_matrix([0.02, -0.06, 0.03]))
    pose_b = pose @ delta
    kl_b, refr_b, ok, vis = project_point(world.scene, pose_b, gt_a.points_base[lam])
    assert ok.mean() > 0.9  # points hidden behind the lens rim have no solution
    assert vis[ok].all()  # nothing opaque stands between the camera and the table
    direct = ok & (refr_b < 0)  # some are now seen through the lens; compare the direct ones
    p_b = (pose_b.inverse() @ pose).apply(gt_a.points_cam[lam][direct])  # relative pose
    h = world.H
    k = (world.D * p_b[:, 0] / p_b[:, 2] - h[2, 4]) / h[2, 2]
    l = (world.D * p_b[:, 1] / p_b[:, 2] - h[3, 4]) / h[3, 3]
    np.testing.assert_allclose(kl_b[direct], np.stack([k, l], 1), atol=1e-6)
    # and the rendered pixels there show the same texture in both views
    J, I, L, K = world.lf_shape
    view_a = world.render_lightfield(pose).data[J // 2, I // 2]
    view_b = world.render_lightfield(pose_b).data[J // 2, I // 2]
    inside = (k > 1) & (k < K - 2) & (l > 1) & (l < L - 2)
    ka, la = gt_a.kl[lam][direct][inside].T
    col_a = _bilinear(view_a, ka, la)
    col_b = _bilinear(view_b, k[inside], l[inside])
    assert inside.sum() > 20
    assert np.median(np.abs(col_a - col_b)) < 0.03


def test_project_point_through_the_lens_matches_ground_truth(world: SimWorld,
                                                             pose: Pose) -> None:
    gt = world.ground_truth(pose)
    r = gt.refracted()
    kl, refr, ok, vis = project_point(world.scene, pose, gt.points_base[r])
    assert ok.all() and vis.all() and np.all(refr == gt.refractor[r])
    np.testing.assert_allclose(kl, gt.kl[r], atol=1e-6)


def test_project_point_reports_occlusion(pose: Pose) -> None:
    """A table point under an opaque box projects (converges) but is not visible."""
    box = BoxSettings(center_m=(0.4, 0.0, 0.05), size_m=(0.1, 0.1, 0.1))
    world = SimWorld(SceneSettings(camera=SMALL, refractive_objects=[],
                                   lambertian_objects=[box]))
    pts = np.array([[0.4, 0.0, 0.0], [0.4, 0.2, 0.0]])  # under the box; beside it
    kl, refr, ok, vis = world.project_point(pose, pts)
    np.testing.assert_array_equal(ok, [True, True])
    np.testing.assert_array_equal(vis, [False, True])
    np.testing.assert_array_equal(refr, [-1, -1])
    np.testing.assert_allclose(kl[0], [(SMALL.n_pixels[1] - 1) / 2, (SMALL.n_pixels[0] - 1) / 2],
                               atol=1e-6)


def test_ground_truth_records_pose_and_objects(world: SimWorld, pose: Pose) -> None:
    gt = world.ground_truth(pose)
    assert gt.camera_pose.is_close(pose)
    assert gt.refractor_names == ["toric_lens0"]
    assert 0 < gt.refracted().sum() < len(gt)
    np.testing.assert_allclose(pose.apply(gt.points_cam), gt.points_base, atol=1e-12)
    assert gt.characteristic_points().shape == (len(gt), 6)


# ---- files ----------------------------------------------------------------------------------
def test_preview_png_is_the_central_view(world: SimWorld, pose: Pose) -> None:
    png = world.preview_png(pose)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    J, I, L, K = world.lf_shape
    assert img.shape == (L, K, 3)
    central = world.render_lightfield(pose).central_view()
    assert np.abs(img / 255.0 - central).max() <= 0.5 / 255 + 1e-6


def test_capture_lfr_is_a_deterministic_raw_lfr(pose: Pose) -> None:
    w = SimWorld(SceneSettings(camera=SMALL))
    a = w.capture_lfr(pose, serial="SIM0000042", frame_index=3)
    assert a == w.capture_lfr(pose, serial="SIM0000042", frame_index=3)
    f = read_lfr(a)
    raw = f.raw_pixels()
    assert raw.shape == (w.lenslet.settings.height_px, w.lenslet.settings.width_px)
    assert raw.std() > 10  # a scene, not a blank frame
    assert f.private_metadata()["camera"]["serialNumber"] == "SIM0000042"
    moved = Pose(pose.translation_m + [0.05, 0, 0], pose.rotation)
    raw_moved = read_lfr(w.capture_lfr(moved, "SIM0000042", 3)).raw_pixels()
    assert np.abs(raw.astype(float) - raw_moved).mean() > 5


def test_nominal_camera_looks_at_the_table(world: SimWorld, pose: Pose) -> None:
    axis_base = pose.rotation @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(axis_base, [0.0, 0.0, -1.0], atol=1e-12)
    assert math.isclose(pose.translation_m[2], 0.6)


@pytest.mark.parametrize("kind", ["blobs", "noise", "checker"])
def test_lambertian_objects_and_textures(kind: str, pose: Pose) -> None:
    """A textured box on the table: features on its top are Lambertian at the top's depth."""
    settings = SceneSettings(
        camera=SMALL, refractive_objects=[],
        planes=[PlaneSettings(texture=TextureSettings(kind=kind))],
        lambertian_objects=[
            BoxSettings(center_m=(0.4, 0.0, 0.05), size_m=(0.12, 0.12, 0.1),
                        texture=TextureSettings(kind=kind)),
            SphereSettings(center_m=(0.55, 0.1, 0.05), radius_m=0.05)])
    world = SimWorld(settings)
    gt = world.ground_truth(pose, grid_step_px=4)
    on_box = gt.surface == 1
    assert on_box.sum() >= 4 and (gt.surface == 2).any() and (gt.surface == 0).any()
    np.testing.assert_allclose(gt.points_cam[on_box, 2], 0.5, atol=1e-9)
    np.testing.assert_allclose(gt.Pz1[on_box], 0.5, rtol=1e-7)
    np.testing.assert_allclose(gt.Pz2, gt.Pz1, rtol=1e-7)
    view = world.render_lightfield(pose).central_view()
    assert view.std() > 0.03  # textured, not flat
