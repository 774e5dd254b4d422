"""Scenario config loading/validation, the shared grid, and camera conventions."""

import math

import numpy as np
import pytest
import torch

from drake_riskview.camera import (
    PinholeCamera, X_BC_from_mount, X_WC_from_pose, X_WC_torch, backproject_depth,
)
from drake_riskview.config import Scenario, dump_scenario, load_scenario
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import GridSpec

MINIMAL = "reference_waypoints: [[0, 0], [1, 1]]\n"


def test_load_minimal_and_round_trip():
    s = load_scenario(data=MINIMAL + "risk: {epsilon: 0.1}\n")
    assert isinstance(s, Scenario) and s.risk.epsilon == 0.1
    again = load_scenario(data=dump_scenario(s))
    assert again == s


@pytest.mark.parametrize(
    "text, needle",
    [
        (MINIMAL + "risk: {epsilonn: 0.1}\n", "epsilonn"),  # unknown key
        (MINIMAL + "risk: {epsilon: 1.5}\n", "risk.epsilon"),
        ("reference_waypoints: [[0, 0]]\n", "reference_waypoints"),
        (MINIMAL + "scene: {kind: castle}\n", "scene.kind"),
        (MINIMAL + "robot: [1, 2\n", "cannot read"),  # malformed YAML
    ],
)
def test_bad_scenarios_name_the_problem(text, needle):
    with pytest.raises(ConfigError, match=needle):
        load_scenario(data=text)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_scenario(tmp_path / "nope.yaml")


def test_grid_round_trip():
    g = GridSpec.from_bounds([-1.0, 0.0], [1.0, 0.5], 0.1)
    assert g.shape == (21, 6)
    pts = g.points()
    idx = g.world_to_index(pts)
    assert np.array_equal(g.flat(idx), np.arange(g.size))
    assert np.allclose(g.index_to_world(g.unflat(np.arange(g.size))), pts)
    assert not g.contains([5.0, 0.0])
    with pytest.raises(InputError):
        GridSpec((0.0, 0.0), -1.0, (3, 3))


def test_camera_intrinsics_match_drake():
    from pydrake.systems.sensors import CameraInfo

    cam = PinholeCamera.from_fov(160, 120, math.radians(60))
    info = CameraInfo(160, 120, math.radians(60))
    assert np.allclose(cam.K(), info.intrinsic_matrix())
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (80, 60) and math.isclose(half.fov_y, cam.fov_y, rel_tol=1e-9)


def test_camera_frames_and_backprojection():
    X_BC = X_BC_from_mount([0.1, 0.0, 0.5], pitch=0.0)
    X_WC = X_WC_from_pose(1.0, 2.0, math.pi / 2, X_BC)
    # Optical axis (+z_C) points along the base heading (+y_W for yaw = 90°); +y_C points down.
    assert np.allclose(X_WC[:3, 2], [0, 1, 0], atol=1e-12)
    assert np.allclose(X_WC[:3, 1], [0, 0, -1], atol=1e-12)
    cam = PinholeCamera.from_fov(8, 6, 1.0)
    depth = np.full((6, 8), 2.0)
    depth[0, 0], depth[0, 1], depth[0, 2] = np.nan, np.inf, 0.0
    p_WQ, pix = backproject_depth(depth, cam, X_WC)
    assert len(p_WQ) == 45
    # Every valid point lies 2 m in front of the camera along its optical axis.
    assert np.allclose((p_WQ - X_WC[:3, 3]) @ X_WC[:3, 2], 2.0)
    with pytest.raises(InputError):
        backproject_depth(np.ones((3, 3)), cam, X_WC)


def test_torch_pose_matches_numpy_and_is_differentiable():
    X_BC = X_BC_from_mount([0.15, 0.0, 0.6], pitch=0.1)
    yaw = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    X = X_WC_torch(torch.tensor([1.0, -2.0], dtype=torch.float64), yaw, X_BC)
    assert np.allclose(X.detach().numpy(), X_WC_from_pose(1.0, -2.0, 0.7, X_BC))
    X[0, 2].backward()
    assert yaw.grad is not None and torch.isfinite(yaw.grad)
