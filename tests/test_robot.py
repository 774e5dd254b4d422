"""The simulated RGB-D robot: depth against closed forms, RGB content, intrinsics, frames."""

import math

import numpy as np
import pytest

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose
from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.robot import RgbdRig, add_robot_and_scene

TINY = SCENARIOS_DIR / "tiny_room.yaml"
WALL_W_INNER_X = 0.05  # tiny room: west wall centred on x = 0, 0.1 m thick


@pytest.fixture(scope="module")
def rig():
    return RgbdRig(load_scenario(TINY))


@pytest.fixture(scope="module")
def pitched_rig():
    s = load_scenario(TINY)
    s.camera.mount_pitch = 0.6
    s.camera.mount_xyz = [0.1, 0.05, 0.7]
    return RgbdRig(s)


def test_depth_of_a_wall_matches_the_analytic_distance(rig):
    # Base at x = 1.0 facing -x (the west wall); the camera sits 0.15 m ahead of the base.
    x_base = 1.0
    _, depth, _ = rig.render(x_base, 1.0, math.pi)
    expected = x_base - rig.scenario.camera.mount_xyz[0] - WALL_W_INNER_X
    H, W = depth.shape
    centre = depth[H // 2 - 5: H // 2 + 5, W // 2 - 5: W // 2 + 5]
    assert np.all(np.abs(centre - expected) < 0.01), (centre.min(), centre.max(), expected)
    # Depth is along the optical axis: constant over the whole wall (upper half of the image).
    upper = depth[: H // 3, W // 3: 2 * W // 3]
    assert np.all(np.abs(upper - expected) < 0.01)


def test_depth_of_the_floor_matches_ray_plane_intersections(pitched_rig):
    """Every floor pixel of a pitched camera has the depth of its ray's hit on z = 0: checks the
    intrinsics, the mount pose and the base pose together."""
    rig = pitched_rig
    x, y, yaw = 1.0, 1.4, 0.3
    _, depth, X_WC = rig.render(x, y, yaw)
    cam = rig.camera
    rays_C = cam.pixel_rays()  # [H, W, 3] with unit z
    d_W = rays_C @ X_WC[:3, :3].T
    t = -X_WC[2, 3] / d_W[..., 2]  # depth along the optical axis (ray has z_C = 1)
    hit = X_WC[:3, 3] + t[..., None] * d_W
    # Floor pixels: hit inside the room, well away from all obstacles and walls.
    on_floor = (d_W[..., 2] < 0) & (hit[..., 0] > 1.05) & (hit[..., 0] < 1.6) \
        & (hit[..., 1] > 1.2) & (hit[..., 1] < 2.0)
    assert on_floor.sum() > 200
    err = np.abs(depth[on_floor] - t[on_floor])
    assert err.max() < 0.01, err.max()


def test_rgb_is_not_blank_and_has_texture(rig):
    rgb, _, _ = rig.render(0.6, 1.0, 0.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (120, 160, 3)
    assert rgb.std() > 10
    # Textured surfaces: many distinct colours, and neighbouring pixels differ on walls.
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 200
    assert np.abs(np.diff(rgb[:40].astype(int), axis=1)).mean() > 1.0


def test_intrinsics_match_the_config(rig):
    cfg = rig.scenario.camera
    expected = PinholeCamera.from_fov(cfg.width, cfg.height, cfg.fov_y, cfg.near, cfg.far)
    assert rig.camera == expected
    for cam in (rig.handles.sensor.default_color_render_camera().core(),
                rig.handles.sensor.default_depth_render_camera().core()):
        k = cam.intrinsics()
        assert (k.width(), k.height()) == (cfg.width, cfg.height)
        assert k.focal_x() == pytest.approx(expected.fx) and k.focal_y() == pytest.approx(expected.fy)
        assert k.center_x() == pytest.approx(expected.cx) and k.center_y() == pytest.approx(expected.cy)
        assert k.fov_y() == pytest.approx(cfg.fov_y)
    dr = rig.handles.sensor.default_depth_render_camera().depth_range()
    assert (dr.min_depth(), dr.max_depth()) == (cfg.near, cfg.far)


def test_X_WC_matches_camera_conventions(pitched_rig):
    rig = pitched_rig
    cfg = rig.scenario.camera
    np.testing.assert_allclose(rig.X_BC, X_BC_from_mount(cfg.mount_xyz, cfg.mount_pitch))
    for pose in [(0.5, 1.0, 0.0), (2.5, 0.8, -2.0), (1.0, 2.0, 3.0)]:
        _, _, X_WC = rig.render(*pose)
        np.testing.assert_allclose(X_WC, X_WC_from_pose(*pose, rig.X_BC), atol=1e-12)


def test_depth_out_of_range_is_inf(rig):
    s = load_scenario(TINY)
    s.camera.far = 1.0
    short = RgbdRig(s)
    _, depth, _ = short.render(3.4, 1.6, math.pi)  # the west wall is ~3.2 m away
    assert np.isinf(depth[10, 80])


def test_robot_composes_into_a_caller_diagram():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    builder = DiagramBuilder()
    h = add_robot_and_scene(builder, load_scenario(TINY))
    src = builder.AddSystem(ConstantVectorSource(np.array([1.0, 1.0, math.pi])))
    builder.Connect(src.get_output_port(), h.base_pose_input)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    depth = h.depth_output.Eval(h.sensor.GetMyContextFromRoot(ctx)).data[:, :, 0]
    assert abs(depth[60, 80] - (1.0 - 0.15 - WALL_W_INNER_X)) < 0.01
    X_WC = h.X_WC_output.Eval(h.sensor.GetMyContextFromRoot(ctx)).GetAsMatrix4()
    np.testing.assert_allclose(X_WC, X_WC_from_pose(1.0, 1.0, math.pi, h.X_BC), atol=1e-12)
