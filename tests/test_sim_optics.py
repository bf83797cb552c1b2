"""Optics of the simulated world: thin toric lens ground truth, Snell sphere / cylinder, TIR."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlff.geometry import Pose
from sim.world.groundtruth import ground_truth
from sim.world.objects import Scene
from sim.world.optics import (
    GlassCylinder,
    GlassSphere,
    ball_lens_focal_length,
    refract,
    thin_lens_characteristic_points,
)
from sim.world.render import camera_rays_to_base, trace
from sim.world.scene import (
    GlassCylinderSettings,
    GlassSphereSettings,
    PlaneSettings,
    SceneSettings,
    ToricLensSettings,
)

LOOK_DOWN = Pose.from_rotvec(0.4, 0.0, 0.6, math.pi, 0.0, 0.0)  # camera 0.6 m above the table


def _lens_in_camera(scene: Scene, pose: Pose) -> tuple[float, np.ndarray, np.ndarray]:
    """(lens depth, 2x2 power in camera x/y, lens centre xy) of the scene's first thin lens."""
    lens = scene.refractive[0]
    c = pose.inverse().apply(lens.center)
    e = np.stack([lens.e1 @ pose.rotation, lens.e2 @ pose.rotation])  # rows: e1, e2 in camera
    assert np.allclose(e[:, 2], 0.0), "test assumes a lens parallel to the image plane"
    b = e[:, :2].T
    return float(c[2]), b @ lens.power @ b.T, c[:2]


def _final_crossing(scene: Scene, pose: Pose, rays: np.ndarray, D: float,
                    z_cam: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame xy where the traced rays' final segments cross z = z_cam, and the index
    of the refractive object each ray crossed (-1: none)."""
    o, d = camera_rays_to_base(pose, rays, D)
    tr = trace(scene, o, d, shade=False)
    oc = (tr.last_origin - pose.translation_m) @ pose.rotation
    dc = tr.last_direction @ pose.rotation
    lam = (z_cam - oc[:, 2]) / dc[:, 2]
    return oc[:, :2] + lam[:, None] * dc[:, :2], tr.refractor


@pytest.mark.parametrize("axis_deg,f1,f2", [(30.0, 0.5, 1.0), (-70.0, 0.8, -2.0), (0.0, 1.2, 0.4)])
def test_toric_lens_rays_satisfy_rlff_model(axis_deg: float, f1: float, f2: float) -> None:
    settings = SceneSettings(refractive_objects=[ToricLensSettings(axis_deg=axis_deg, f1_m=f1,
                                                                   f2_m=f2)])
    scene = Scene.from_settings(settings)
    D = settings.camera.plane_separation_m
    gt = ground_truth(scene, LOOK_DOWN)
    refr = np.flatnonzero(gt.refracted())
    assert refr.size >= 10, "the default lens must cover part of the central view"
    z_l, power, c_xy = _lens_in_camera(scene, LOOK_DOWN)
    s, t = np.meshgrid(np.linspace(-4e-3, 4e-3, 5), np.linspace(-4e-3, 4e-3, 5))
    st = np.stack([s.ravel(), t.ravel()], axis=1)
    for n in refr[:: max(1, refr.size // 8)]:
        # the rays the model predicts must reach the textured point exactly
        uv = (gt.H2[n] @ (st - [gt.Px[n], gt.Py[n]]).T).T
        xy, via = _final_crossing(scene, LOOK_DOWN, np.hstack([st, uv]), D,
                                  gt.points_cam[n, 2])
        through = via == gt.refractor[n]  # rays near the rim may pass beside the lens
        assert through.sum() >= 5
        np.testing.assert_allclose(xy[through], np.broadcast_to(
            gt.points_cam[n, :2], xy[through].shape), atol=1e-9)
        # and the finite-difference ground truth equals the closed form
        px, py, pz1, pz2, th1, h2 = thin_lens_characteristic_points(z_l, power, c_xy,
                                                                    gt.points_cam[n], D)
        np.testing.assert_allclose(gt.H2[n], h2, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose([gt.Px[n], gt.Py[n]], [px, py], atol=1e-8)
        np.testing.assert_allclose([gt.Pz1[n], gt.Pz2[n]], [pz1, pz2], rtol=1e-6)
        assert gt.Pz1[n] <= gt.Pz2[n]
        dtheta = (gt.theta1[n] - th1 + math.pi / 2) % math.pi - math.pi / 2
        assert abs(dtheta) < 1e-6
        np.testing.assert_allclose(gt.theta2[n] - gt.theta1[n], math.pi / 2)
        assert gt.asymmetry[n] < 1e-6


def test_toric_lens_theta_follows_axis() -> None:
    """The meridian with the stronger power (f1 = 0.5 m) is the far focal line (Pz2)."""
    settings = SceneSettings(refractive_objects=[ToricLensSettings(axis_deg=25.0)])
    gt = ground_truth(Scene.from_settings(settings), LOOK_DOWN)
    r = gt.refracted()
    # lens normal towards the camera, x_hint = camera x: lens axes (e1, e2) = camera (x, y)
    theta2 = np.mod(gt.theta2[r], math.pi)
    np.testing.assert_allclose(theta2, math.radians(25.0), atol=1e-6)
    assert np.all(gt.Pz2[r] > gt.Pz1[r] + 0.1)


def test_lambertian_points_have_equal_slopes() -> None:
    settings = SceneSettings(refractive_objects=[])
    gt = ground_truth(Scene.from_settings(settings), LOOK_DOWN)
    assert len(gt) > 50 and not gt.refracted().any()
    np.testing.assert_allclose(gt.Pz1, gt.points_cam[:, 2], rtol=1e-8)
    np.testing.assert_allclose(gt.Pz2, gt.points_cam[:, 2], rtol=1e-8)
    np.testing.assert_allclose(np.stack([gt.Px, gt.Py], 1), gt.points_cam[:, :2], atol=1e-9)
    np.testing.assert_allclose(gt.points_cam[:, 2], 0.6, atol=1e-9)  # the table plane


def _through(obj: GlassSphere | GlassCylinder, o: np.ndarray, d: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intersect and transmit (N, 3) rays (the kernels take (3, N)); outputs (N, 3)."""
    t = obj.intersect(o.T.copy(), d.T.copy())
    assert np.all(np.isfinite(t)), "every test ray must hit the object"
    o2, d2, w, alive = obj.transmit(o.T.copy(), d.T.copy(), t)
    return o2.T, d2.T, w, alive


def _axial_parallel_rays(heights: np.ndarray, lateral: str = "x") -> tuple[np.ndarray, np.ndarray]:
    """Rays along +z at small transverse offsets, starting at z = -1 m."""
    o = np.zeros((heights.size, 3))
    o[:, 0 if lateral == "x" else 1] = heights
    o[:, 2] = -1.0
    d = np.tile([0.0, 0.0, 1.0], (heights.size, 1))
    return o, d


@pytest.mark.parametrize("ior,radius", [(1.5, 0.02), (1.8, 0.05)])
def test_ball_lens_paraxial_focus(ior: float, radius: float) -> None:
    ball = GlassSphere(np.zeros(3), radius, ior, 1.0)
    f = ball_lens_focal_length(radius, ior)
    h = radius * np.array([1e-4, -2e-4, 3e-4])
    o, d = _axial_parallel_rays(h)
    o2, d2, _, alive = _through(ball, o, d)
    assert alive.all()
    # exit slope is -h / f and the exit ray crosses the axis f behind the centre
    np.testing.assert_allclose(d2[:, 0] / d2[:, 2], -h / f, rtol=1e-6)
    z_cross = o2[:, 2] - o2[:, 0] * d2[:, 2] / d2[:, 0]
    np.testing.assert_allclose(z_cross, f, rtol=1e-6)


def test_cylinder_focuses_in_one_axis_only() -> None:
    ior, radius = 1.5, 0.03
    cyl = GlassCylinder(np.zeros(3), np.array([0.0, 1.0, 0.0]), radius, 0.2, ior, 1.0)
    f = ball_lens_focal_length(radius, ior)
    h = radius * np.array([1e-4, 2e-4])
    o, d = _axial_parallel_rays(h, "x")
    o2, d2, _, _ = _through(cyl, o, d)
    np.testing.assert_allclose(d2[:, 0] / d2[:, 2], -h / f, rtol=1e-6)
    o, d = _axial_parallel_rays(h * 100, "y")  # offsets along the axis: no focusing at all
    o2, d2, _, _ = _through(cyl, o, d)
    np.testing.assert_allclose(d2, np.tile([0.0, 0.0, 1.0], (2, 1)), atol=1e-12)
    np.testing.assert_allclose(o2[:, 1], h * 100, atol=1e-12)


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_snell_ground_truth_matches_paraxial_optics(kind: str) -> None:
    """On the optical axis the tracer's characteristic points equal a paraxial calculation:
    ball / cylinder cross-section = thin lens of focal f at the centre; along the cylinder
    axis the glass acts as a slab of thickness 2R (depth shortened by 2R (1 - 1/n))."""
    ior, radius, zc = 1.5, 0.04, 0.3
    obj = (GlassSphereSettings(center_m=(0.4, 0.0, 0.6 - zc), radius_m=radius, ior=ior)
           if kind == "sphere" else
           GlassCylinderSettings(center_m=(0.4, 0.0, 0.6 - zc), axis=(0.0, 1.0, 0.0),
                                 radius_m=radius, length_m=0.3, ior=ior))
    settings = SceneSettings(refractive_objects=[obj], planes=[PlaneSettings()])
    scene = Scene.from_settings(settings)
    D = settings.camera.plane_separation_m
    gt = ground_truth(scene, LOOK_DOWN, grid_step_px=1)
    on_axis = np.flatnonzero(np.linalg.norm(gt.points_cam[:, :2], axis=1) < 2e-3)
    assert on_axis.size >= 1
    n = on_axis[np.argmin(np.linalg.norm(gt.points_cam[on_axis, :2], axis=1))]
    assert gt.refractor[n] == 0
    f = ball_lens_focal_length(radius, ior)
    q = np.array([0.0, 0.0, gt.points_cam[n, 2]])
    power = np.diag([1.0 / f, 1.0 / f if kind == "sphere" else 0.0])
    _, _, pz1, pz2, _, h2 = thin_lens_characteristic_points(zc, power, np.zeros(2), q, D)
    if kind == "cylinder":  # camera y = -base y = cylinder axis: slab behaviour
        pz_slab = q[2] - 2 * radius * (1 - 1 / ior)
        h2 = np.diag([h2[0, 0], -D / pz_slab])
    # off-axis by < 2 mm: first-order agreement
    np.testing.assert_allclose(gt.H2[n], h2, rtol=2e-3, atol=2e-3 * abs(h2).max())


def test_refract_snell_and_total_internal_reflection() -> None:
    n = np.array([[0.0, 0.0, -1.0]] * 3)
    ang = np.radians([10.0, 30.0, 60.0])
    d = np.stack([np.sin(ang), np.zeros(3), np.cos(ang)], 1)
    out, tir = refract(d.T, n.T, 1.5)  # glass -> air, critical angle 41.8 deg
    out = out.T
    np.testing.assert_array_equal(tir, [False, False, True])
    np.testing.assert_allclose(out[:2, 0], 1.5 * np.sin(ang[:2]))  # Snell's law
    np.testing.assert_allclose(out[2], [np.sin(ang[2]), 0.0, -np.cos(ang[2])])  # mirror


def test_light_pipe_total_internal_reflection() -> None:
    """A steep ray entering the cap of a long rod reflects off its wall and leaves the other
    cap with its entry direction (parallel caps), never through the wall."""
    rod = GlassCylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.005, 0.05, 1.5, 1.0)
    ang = math.radians(40.0)  # inside: 25.4 deg to the axis, 64.6 deg on the wall (> 41.8)
    o = np.array([[0.0, 0.0, -0.0251]])
    d = np.array([[math.sin(ang), 0.0, math.cos(ang)]])
    o2, d2, _, alive = _through(rod, o, d)
    assert alive.all()
    assert o2[0, 2] == pytest.approx(0.025, abs=1e-12)  # exits through the far cap
    np.testing.assert_allclose(np.abs(d2[0]), np.abs(d[0]), atol=1e-12)


def test_trapped_rays_are_dropped() -> None:
    """Rays that keep reflecting inside (here: a rod so long they run out of reflections)
    are reported dead, not returned as if they had exited."""
    rod = GlassCylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.001, 2.0, 1.5, 1.0)
    ang = math.radians(60.0)
    o = np.array([[0.0, 0.0, -1.0001]])
    d = np.array([[math.sin(ang), 0.0, math.cos(ang)]])
    _, _, _, alive = _through(rod, o, d)
    assert not alive.any()
