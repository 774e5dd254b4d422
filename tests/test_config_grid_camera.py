"""Scenario config loading/validation, the shared grid, and camera conventions."""

import copy
import dataclasses
import math
import re
import typing

import numpy as np
import pytest
import torch

from drake_riskview.camera import (
    PinholeCamera, X_BC_from_mount, X_WC_from_pose, X_WC_torch, backproject_depth,
)
from drake_riskview.config import (
    NONNEGATIVE_FIELDS, POSITIVE_FIELDS, UNIT_FIELDS, Preset, Scenario, apply_preset, dump_scenario,
    field_value, load_scenario, validate_scenario,
)
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import CONNECTIVITY, GridSpec, connectivity_problem, diagonal_steps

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
        (MINIMAL + "risk: {mode: underwater}\n", "risk.mode is 'underwater'; use ground or aerial"),
        (MINIMAL + "planning: {connectivity: 6}\n", r"planning.connectivity 6 does not fit a 2-D grid.*'ground'"),
        (MINIMAL + "risk: {mode: aerial}\n", r"planning.connectivity 8 does not fit a 3-D grid.*'aerial'"),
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


def test_connectivity_is_the_face_or_the_whole_neighbourhood_of_a_grid():
    for ndim, (face, whole) in CONNECTIVITY.items():
        assert (face, whole) == (2 * ndim, 3**ndim - 1)  # face neighbours; all neighbours
        assert not diagonal_steps(ndim, face) and diagonal_steps(ndim, whole)
        assert connectivity_problem(ndim, face) is None and connectivity_problem(ndim, whole) is None
    assert connectivity_problem(3, 8) == ("connectivity 8 does not fit a 3-D grid; use 4 or 8 (2-D), "
                                          "6 or 26 (3-D)")
    with pytest.raises(InputError, match="does not fit a 2-D grid"):
        diagonal_steps(2, 26)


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


def _float_fields(obj, name=""):
    """Every float field (dotted name) of a config dataclass, nested sections included, the
    optional ones (None until set) too."""
    out = []
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        v, dotted = getattr(obj, f.name), f"{name}.{f.name}" if name else f.name
        if dataclasses.is_dataclass(v):
            out += _float_fields(v, dotted)
        elif isinstance(v, float) or hints[f.name] == typing.Optional[float]:
            out.append(dotted)
    return out


def _with(s: Scenario, dotted: str, value) -> Scenario:
    s = copy.deepcopy(s)
    *path, leaf = dotted.split(".")
    setattr(field_value(s, ".".join(path)) if path else s, leaf, value)
    return s


GOOD = Scenario(reference_waypoints=[[0.6, 1.0], [3.4, 1.6]])


def test_every_float_field_rejects_nan_and_inf_by_name():
    names = _float_fields(GOOD)
    sections = {f.name for f in dataclasses.fields(Scenario) if dataclasses.is_dataclass(getattr(GOOD, f.name))}
    assert {n.split(".")[0] for n in names} >= sections  # the walk reaches every section
    validate_scenario(GOOD)
    for name in names:
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(ConfigError, match=re.escape(f"{name} must be a finite number")):
                validate_scenario(_with(GOOD, name, bad))
    with pytest.raises(ConfigError, match=re.escape("camera.mount_xyz[2] must be a finite number")):
        validate_scenario(_with(GOOD, "camera.mount_xyz", [0.1, 0.0, math.nan]))


@pytest.mark.parametrize("fields, value, rule", [(POSITIVE_FIELDS, 0, "> 0"),
                                                 (NONNEGATIVE_FIELDS, -1, ">= 0"),
                                                 (UNIT_FIELDS, 1.5, "in [0, 1]")])
def test_range_tables_name_the_field(fields, value, rule):
    for name in fields:
        current = field_value(GOOD, name)
        v = float(value) if current is None else type(current)(value)  # None: an optional float
        with pytest.raises(ConfigError, match=re.escape(f"{name} must be {rule}")):
            validate_scenario(_with(GOOD, name, v))


def test_duplicate_keys_are_named_even_when_nested():
    text = MINIMAL + "risk:\n  epsilon: 0.1\n  mode: ground\n  epsilon: 0.2\n"
    with pytest.raises(ConfigError, match=r"duplicate key 'epsilon' at line \d+ \(first at line \d+\)"):
        load_scenario(data=text)


def test_file_errors_name_the_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(MINIMAL + "camera: {fov_y: wide}\n")
    with pytest.raises(ConfigError, match=re.escape(f"{p}: camera.fov_y must be a number (float), got 'wide'")):
        load_scenario(p)


def test_unreadable_scenario_file_is_a_config_error(tmp_path):
    p = tmp_path / "binary.yaml"
    p.write_bytes(b"\xff\xfe\x00name: x")
    with pytest.raises(ConfigError, match=re.escape(f"cannot read scenario {p}")):
        load_scenario(p)


def test_paper_preset_layers_over_the_scenario_and_default_keeps_it():
    from drake_riskview.config import PRESETS_DIR

    base = load_scenario()
    paper = load_scenario(preset="paper")
    assert apply_preset(base, Preset.PAPER) == paper
    assert load_scenario(preset=Preset.DEFAULT) == base and apply_preset(base, "default") == base
    p = paper
    assert (p.planning.mask_beta1, p.planning.mask_beta2, p.planning.gamma) == (0.2, 1.1, 0.10)
    assert (p.planning.gamma_reference, p.planning.mask_shape) == ("body", "ball")
    assert (p.nbv.param_set, p.nbv.eig_form, p.nbv.fisher_lambda) == ("full", "paper", 0.01)
    assert (p.nbv.stop_rule, p.mapping.prior_views) == ("nominal_gain", "current")
    assert 0.0 <= p.mapping.depth_weight < 1.0
    # Fields the preset does not name keep the scenario's values.
    assert p.reference_waypoints == base.reference_waypoints and p.nbv.min_step == base.nbv.min_step
    assert p.planning.waypoint_spacing == base.planning.waypoint_spacing
    assert p.source_dir == base.source_dir
    # Each field the preset names differs from the tuned default (else it says nothing), but
    # λ, which the default's split EIG form does not read.
    import yaml

    named = yaml.safe_load((PRESETS_DIR / "paper.yaml").read_text())
    for section, values in named.items():
        for key, v in values.items():
            assert field_value(p, f"{section}.{key}") == v
            assert field_value(base, f"{section}.{key}") != v or key == "fisher_lambda", f"{section}.{key}"
    with pytest.raises(ConfigError, match="preset is 'papr'; use default or paper"):
        load_scenario(preset="papr")
    with pytest.raises(ConfigError, match="nbv.eig_form is 'both'; use split or paper"):
        load_scenario(data=MINIMAL + "nbv: {eig_form: both}\n")


def test_paper_scaled_reads_the_paper_for_its_agent_and_scales_it_to_our_body():
    base = load_scenario()
    r = base.robot.radius
    sc = apply_preset(base, Preset.PAPER_SCALED)
    paper = apply_preset(base, Preset.PAPER)
    assert sc.planning.gamma == pytest.approx(r) and sc.planning.gamma_reference == "alpha"
    assert sc.planning.mask_beta1 == pytest.approx(0.2 * r / 0.1)
    assert sc.planning.mask_beta2 == pytest.approx(1.1 * 0.1 / r)
    assert sc.planning.mask_on == "reference" and sc.planning.mask_shape == "ball"
    assert sc.nbv == paper.nbv and sc.mapping == paper.mapping  # the paper's other definitions
    small = dataclasses.replace(base, robot=dataclasses.replace(base.robot, radius=0.1))
    p = apply_preset(small, "paper_scaled").planning  # the paper's own agent: its values as printed
    assert (p.gamma, p.mask_beta1, p.mask_beta2) == pytest.approx((0.10, 0.2, 1.1))


def test_paper_scaled_mask_holds_splats_at_an_unsafe_subgoal_and_none_far_from_obstacles():
    """A wall of splats at x = 2; α(q) = distance to the wall. The reference goal 0.1 m from it
    (unsafe: α < γ = r) gets a ball of 0.5·exp(−0.44·0.1) = 0.48 m that holds wall splats; the
    literal paper preset's ball there (0.2·exp(−0.11) = 0.18 m) holds some too, but at a safe
    waypoint 2 m from the wall neither holds any (r_mask < α ≤ the distance to every splat)."""
    from drake_riskview.cores import mask_waypoints, path_forward_mask

    sc = apply_preset(load_scenario(), Preset.PAPER_SCALED)
    wall = np.array([[2.0, y, z] for y in np.linspace(-2, 2, 41) for z in np.linspace(0.1, 1.5, 15)])

    class Field:  # α = the x-distance to the wall (the AV@R of thin splats)
        @staticmethod
        def at_uncapped(p):
            return np.abs(2.0 - np.asarray(p, float)[:, 0])

    h = sc.camera.mount_xyz[2]
    start, unsafe_goal = np.array([0.0, 0.0]), np.array([1.9, 0.0])
    local_path = np.array([[0.5, 0.0], [1.0, 0.0]])  # the safe path stops short of the goal
    centers = mask_waypoints(local_path, start, unsafe_goal, sc.planning)
    assert np.allclose(centers, [start, unsafe_goal])
    mask = path_forward_mask(centers, Field, sc.planning, h)
    assert mask.contains(wall).sum() > 0
    far = path_forward_mask(np.array([[0.0, 0.0]]), Field, sc.planning, h)
    assert far.contains(wall).sum() == 0
    on_path = path_forward_mask(mask_waypoints(local_path, start, unsafe_goal,
                                               dataclasses.replace(sc.planning, mask_on="local_path")),
                                Field, sc.planning, h)
    assert on_path.contains(wall).sum() == 0  # on the safe local path the mask stays empty
