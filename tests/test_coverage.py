"""The NBV's coverage term (coverage.py) against brute force: which never-observed cells a
position can see (occlusion by known-occupied cells), the fraction of each cell's footprint in
the image, the yaw gradient against finite differences, and its place in the NBV objective."""

import math

import numpy as np
import pytest
import torch

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_torch
from drake_riskview.config import NbvConfig, RenderConfig
from drake_riskview.coverage import UnseenCells, coverage_gain, unseen_cells, visible_fraction
from drake_riskview.fisher import fisher_diagonal
from drake_riskview.grid import GridSpec
from drake_riskview.nbv import select_view
from drake_riskview.observed import OCCUPIED, UNKNOWN, ObservedSpace
from drake_riskview.splats import GaussianMap

F64 = torch.float64
X_BC = X_BC_from_mount([0.0, 0.0, 0.6])
CAM = PinholeCamera.from_fov(40, 30, math.radians(60.0), 0.1, 8.0)
P_WO = np.array([0.537, 0.413, 0.6])  # the camera point: generic, so no ray grazes a cell edge


def corridor_world() -> ObservedSpace:
    """A 6 x 4 x 1.2 m grid (h = 0.1 m) around the camera: behind the camera (-x) a seen wall
    (occupied) at x ∈ [-1.5, -1.4] m, the space between observed free and unknown space behind
    it; observed free within 0.5 m of the camera; unknown elsewhere (the corridor ahead, +x)."""
    grid = GridSpec.from_bounds([-3.0, -1.6, 0.0], [3.0, 2.4, 1.2], 0.1)
    obs = ObservedSpace(grid)
    p = grid.points().reshape(*grid.shape, 3)
    near = np.linalg.norm(p[..., :2] - P_WO[:2], axis=-1) < 0.5
    obs.free_count[near | ((p[..., 0] > -1.35) & (p[..., 0] < P_WO[0]))] = 1
    wall = (p[..., 0] > -1.55) & (p[..., 0] < -1.35)
    obs.hit_count[wall] = 1
    return obs


def brute_force_visible_unknown(obs: ObservedSpace, p_WO, max_range: float) -> set:
    """Cells that are UNKNOWN, within range, and whose centre the camera point reaches without
    passing an OCCUPIED cell: the segment sampled every h/200."""
    grid, state = obs.grid, obs.state
    out = set()
    for idx in np.ndindex(*grid.shape):
        c = grid.index_to_world(np.array(idx))
        if state[idx] != UNKNOWN or np.linalg.norm(c[:2] - p_WO[:2]) > max_range:
            continue
        n = int(np.linalg.norm(c - p_WO) / grid.spacing * 200) + 2
        pts = p_WO + np.linspace(0.0, 1.0, n)[:, None] * (c - p_WO)
        cells = grid.world_to_index(pts)
        ok = grid.contains_index(cells) & np.any(cells != np.array(idx), axis=1)
        if not np.any(state[tuple(cells[ok].T)] == OCCUPIED):
            out.add(idx)
    return out


def cells_of(obs, max_range=2.0, weight=lambda q: np.ones(len(q)), region=None):
    region = region or (lambda q: np.ones(len(q), bool))
    return unseen_cells(obs, region, P_WO, max_range, weight, params_per_splat=4)


def gain(cells: UnseenCells, yaw: float, camera=CAM) -> float:
    X = X_WC_torch(torch.tensor(P_WO[:2], dtype=F64), torch.tensor(yaw, dtype=F64), X_BC)
    return float(coverage_gain(cells, camera, X))


def test_unseen_cells_equal_brute_force_ray_marching():
    obs = corridor_world()
    cells = cells_of(obs)
    got = {tuple(int(v) for v in i) for i in obs.grid.world_to_index(cells.p_WU)}
    want = brute_force_visible_unknown(obs, P_WO, 2.0)
    assert len(want) > 1000
    assert got == want
    # The wall hides everything behind it: no cell beyond x = -1.55 is counted.
    assert cells.p_WU[:, 0].min() > -1.55


def test_value_is_params_per_splat_times_the_proximity_weight():
    obs = corridor_world()
    cells = cells_of(obs, weight=lambda q: np.exp(-0.5 * np.linalg.norm(q[:, :2] - P_WO[:2], axis=1)))
    v = np.exp(-0.5 * np.linalg.norm(cells.p_WU[:, :2] - P_WO[:2], axis=1))
    np.testing.assert_allclose(cells.value, 4.0 * v)
    assert cells.half_width == pytest.approx(0.05)


def test_visible_fraction_equals_sampled_footprint_overlap():
    r = np.random.default_rng(0)
    p = np.c_[r.uniform(0.3, 3.0, 400), r.uniform(-2.0, 2.0, 400), r.uniform(0.0, 1.2, 400)]
    X = X_WC_torch(torch.zeros(2, dtype=F64), torch.tensor(0.1, dtype=F64), X_BC)
    f = visible_fraction(torch.as_tensor(p), 0.05, CAM, X).numpy()
    Xn = X.numpy()
    p_C = (p - Xn[:3, 3]) @ Xn[:3, :3]
    s = np.linspace(-1, 1, 201)[None, :]
    for i in range(len(p)):
        x, y, z = p_C[i]
        u, v, w = CAM.fx * x / z + CAM.cx, CAM.fy * y / z + CAM.cy, CAM.fx * 0.05 / z
        fu = np.mean((u + w * s >= -0.5) & (u + w * s <= CAM.width - 0.5))
        fv = np.mean((v + w * s >= -0.5) & (v + w * s <= CAM.height - 0.5))
        assert f[i] == pytest.approx(fu * fv, abs=0.011)
    assert 0 < (f == 1).sum() < len(f) and (f == 0).sum() > 0 and ((f > 0) & (f < 1)).sum() > 0


def test_a_view_into_the_unseen_corridor_beats_one_into_the_seen_wall():
    obs = corridor_world()
    cells = cells_of(obs)
    ahead, wall = gain(cells, 0.0), gain(cells, math.pi)
    assert ahead > 100.0
    # Toward the wall: free space, the wall, and the unknown behind it hidden by the wall.
    assert wall < 0.02 * ahead
    obs.hit_count[(obs.grid.points()[:, 0] > 1.0).reshape(obs.grid.shape)] = 1  # the corridor seen
    assert gain(cells_of(obs), 0.0) < 0.5 * ahead


def test_occlusion_by_a_known_occupied_cell_removes_what_it_hides():
    obs = corridor_world()
    before = cells_of(obs)
    grid = obs.grid
    p = grid.points().reshape(*grid.shape, 3)
    block = (np.abs(p[..., 0] - 1.2) < 0.06) & (np.abs(p[..., 1] - P_WO[1]) < 0.3)
    obs.hit_count[block] = 1
    after = cells_of(obs)
    hidden_x = after.p_WU[np.abs(after.p_WU[:, 1] - P_WO[1]) < 0.05, 0]
    assert len(after) < len(before) - 40
    assert hidden_x.max() < 1.2  # straight behind the block, nothing is left
    assert gain(after, 0.0) < gain(before, 0.0)


def test_yaw_gradient_matches_finite_differences():
    cells = cells_of(corridor_world())
    for yaw in (0.3, 1.1, 2.0, -0.7):
        y = torch.tensor(yaw, dtype=F64, requires_grad=True)
        X = X_WC_torch(torch.tensor(P_WO[:2], dtype=F64), y, X_BC)
        (g,) = torch.autograd.grad(coverage_gain(cells, CAM, X), [y])
        h = 1e-6
        fd = (gain(cells, yaw + h) - gain(cells, yaw - h)) / (2 * h)
        assert float(g) == pytest.approx(fd, rel=1e-4, abs=1e-6)
        assert abs(fd) > 1.0  # the test point is not on a plateau


def test_the_objective_adds_the_coverage_term_and_the_nbv_turns_to_the_unseen():
    """With no splat masked, select_view is led by the coverage term alone: it reaches the dense
    sweep's optimum, which looks down the unseen corridor, not at the seen wall (the nominal
    yaw); without the term there is nothing to gain and the view stays nominal."""
    r = np.random.default_rng(1)
    n = 200
    p = np.c_[r.uniform(-1.4, -1.0, n), r.uniform(-1.0, 1.5, n), r.uniform(0.2, 1.0, n)]
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=F64)  # noqa: E731
    gmap = GaussianMap.from_activated(t(p), t(np.full(n, 0.1))[:, None], t(np.full(n, 0.8)),
                                      t(r.uniform(0, 1, (n, 3))))
    cells = cells_of(corridor_world())
    cfg = NbvConfig(render_scale=1.0)
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=RenderConfig(backend="torch"))
    mask, w = np.zeros(n, bool), np.ones(n)
    with_cov = select_view(gmap, P_WO[:2], math.pi, CAM, X_BC, mask, w, cfg, coverage=cells, **kw)
    without = select_view(gmap, P_WO[:2], math.pi, CAM, X_BC, mask, w, cfg, **kw)
    assert without.yaw == pytest.approx(math.pi) and without.evaluations == 0
    dense = max(gain(cells, y) for y in np.linspace(-math.pi, math.pi, 360, endpoint=False))
    assert with_cov.eig == pytest.approx(gain(cells, with_cov.yaw), rel=1e-9)
    assert with_cov.eig >= 0.98 * dense
    assert abs(math.remainder(with_cov.yaw, 2 * math.pi)) < math.pi / 2  # toward +x, the corridor
    assert with_cov.nominal_eig < 0.02 * with_cov.eig
