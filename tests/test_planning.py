"""Safe local planning: A* optimality vs scipy's Dijkstra, safe-set paths, proxy subgoal, typed
failures, waypoints and the forward mask."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from drake_riskview.config import PlanningConfig
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import GridSpec
from drake_riskview.planning import (
    PlanStatus,
    astar,
    extract_waypoints,
    forward_mask,
    grid_graph,
    neighbour_offsets,
    plan_segment,
    proxy_radius_for_retry,
)


def path_cost(idx, spacing, mult=None):
    steps = np.diff(idx, axis=0)
    L = spacing * np.linalg.norm(steps, axis=1)
    if mult is not None:
        L = L * mult[tuple(idx[1:].T)]
    return L.sum()


@pytest.mark.parametrize("shape, conn", [((40, 30), 4), ((40, 30), 8), ((12, 10, 9), 6), ((12, 10, 9), 26)])
@pytest.mark.parametrize("penalty", [False, True])
def test_astar_cost_equals_dijkstra(shape, conn, penalty):
    rng = np.random.default_rng(len(shape) * 100 + conn + penalty)
    for trial in range(6):
        free = rng.uniform(size=shape) > 0.3
        s = tuple(rng.integers(0, n) for n in shape)
        t = tuple(rng.integers(0, n) for n in shape)
        free[t] = True
        free[s] = rng.uniform() < 0.5  # the start may itself be blocked (it is still allowed)
        mult = 1.0 + rng.uniform(0, 3, size=shape) if penalty else None
        idx, cost, _, _ = astar(free, s, t, 0.1, conn, multiplier=mult)
        G = grid_graph(free, 0.1, conn, start=s, multiplier=mult)
        ref = dijkstra(G, indices=int(np.ravel_multi_index(s, shape)))[np.ravel_multi_index(t, shape)]
        if not np.isfinite(ref):
            assert idx is None and cost == math.inf
            continue
        assert cost == pytest.approx(ref, rel=1e-12, abs=1e-12)
        assert tuple(idx[0]) == s and tuple(idx[-1]) == t
        steps = np.diff(idx, axis=0)
        allowed = {tuple(d) for d in neighbour_offsets(len(shape), conn)}
        assert all(tuple(d) in allowed for d in steps)
        assert all(free[tuple(c)] for c in idx[1:])
        assert path_cost(idx, 0.1, mult) == pytest.approx(cost, rel=1e-12)


def field_with_wall(gap: bool):
    """A 2-D field on a 6 m × 4 m grid: a wall at x = 3 m (α low), with or without a gap."""
    grid = GridSpec((0.0, 0.0), 0.1, (61, 41))
    x, y = np.meshgrid(*grid.axes(), indexing="ij")
    wall_d = np.abs(x - 3.0)
    if gap:
        wall_d = np.where(np.abs(y - 3.0) < 0.5, 2.0, wall_d)
    alpha = np.minimum(wall_d, 2.0) - 0.1
    return grid, alpha


CFG = PlanningConfig(gamma=0.3, region_margin=3.0, proxy_radius=1.0, waypoint_spacing=0.5)


def test_path_stays_in_the_safe_set_and_is_optimal():
    grid, alpha = field_with_wall(gap=True)
    plan = plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], CFG)
    assert plan.status is PlanStatus.OK and plan.ok and not plan.is_proxy
    assert np.allclose(plan.path[0], [1.0, 1.0]) and np.allclose(plan.path[-1], [5.0, 1.0])
    idx = grid.world_to_index(plan.path)
    assert np.all(alpha[tuple(idx.T)] >= CFG.gamma)
    # Independent optimum on the same region.
    lo, hi = plan.region
    sl = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
    safe = alpha[sl] >= CFG.gamma
    G = grid_graph(safe, grid.spacing, 8)
    s, t = grid.world_to_index([1.0, 1.0]) - lo, grid.world_to_index([5.0, 1.0]) - lo
    ref = dijkstra(G, indices=int(np.ravel_multi_index(s, safe.shape)))[np.ravel_multi_index(t, safe.shape)]
    assert plan.cost == pytest.approx(ref, rel=1e-12)
    # Waypoints: path cells, ~0.5 m apart, ending at the goal.
    assert np.allclose(plan.waypoints[-1], [5.0, 1.0])
    assert all(any(np.allclose(w, p) for p in plan.path) for w in plan.waypoints)


def test_unreachable_goal_is_typed_and_fast():
    grid, alpha = field_with_wall(gap=False)
    plan = plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], CFG)
    assert plan.status is PlanStatus.UNREACHABLE and not plan.ok and len(plan.path) == 0
    assert "connected" in plan.reason


def test_outside_grid_is_typed():
    grid, alpha = field_with_wall(gap=True)
    assert plan_segment(alpha, grid, [1.0, 1.0], [50.0, 1.0], CFG).status is PlanStatus.GOAL_OUTSIDE
    assert plan_segment(alpha, grid, [-5.0, 1.0], [5.0, 1.0], CFG).status is PlanStatus.START_OUTSIDE


@pytest.mark.parametrize("reachable_only", [True, False])
def test_proxy_subgoal_is_the_argmax_in_the_ball(reachable_only):
    rng = np.random.default_rng(7)
    grid = GridSpec((0.0, 0.0), 0.1, (41, 41))
    alpha = rng.uniform(0.0, 1.0, size=grid.shape)
    alpha[:, :8] = 1.0  # a safe corridor along y = 0 .. 0.7 m for the start
    goal = np.array([2.0, 2.0])
    alpha[tuple(grid.world_to_index(goal))] = 0.0  # the reference waypoint is unsafe
    cfg = dataclasses.replace(CFG, gamma=0.5, proxy_reachable_only=reachable_only, region_margin=3.0)
    plan = plan_segment(alpha, grid, [0.2, 0.2], goal, cfg)
    assert plan.is_proxy
    pts = grid.points()
    in_ball = (np.linalg.norm(pts - goal, axis=1) <= cfg.proxy_radius) & (alpha.ravel() >= cfg.gamma)
    if not reachable_only:
        best = alpha.ravel()[in_ball].max()
        assert alpha[tuple(grid.world_to_index(plan.subgoal))] == best
        assert plan.status in (PlanStatus.PROXY, PlanStatus.UNREACHABLE)
    else:
        assert plan.status is PlanStatus.PROXY
        from scipy import ndimage
        lab, _ = ndimage.label(alpha >= cfg.gamma, structure=np.ones((3, 3)))
        reach = (lab == lab[tuple(grid.world_to_index([0.2, 0.2]))]).ravel()
        best = alpha.ravel()[in_ball & reach].max()
        assert alpha[tuple(grid.world_to_index(plan.subgoal))] == best
        assert np.allclose(plan.path[-1], plan.subgoal)
        idx = grid.world_to_index(plan.path[1:])
        assert np.all(alpha[tuple(idx.T)] >= cfg.gamma)


def test_no_proxy_and_observed_mask_and_start_exemption():
    grid, alpha = field_with_wall(gap=True)
    # Goal inside the wall and δ too small to reach safe cells: no proxy.
    plan = plan_segment(alpha, grid, [1.0, 1.0], [3.0, 1.0], dataclasses.replace(CFG, proxy_radius=0.2))
    assert plan.status is PlanStatus.NO_PROXY and plan.is_proxy and plan.subgoal is None
    # Never-observed cells are unsafe: only the start's half is observed.
    obs = np.zeros(grid.shape, dtype=bool)
    obs[:25] = True
    plan = plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], CFG, observed_free=obs)
    assert plan.status is PlanStatus.NO_PROXY
    # The start cell may be unsafe: the robot leaves it.
    a2 = alpha.copy()
    a2[tuple(grid.world_to_index([1.0, 1.0]))] = -1.0
    assert plan_segment(a2, grid, [1.0, 1.0], [5.0, 1.0], CFG).status is PlanStatus.OK
    assert proxy_radius_for_retry(CFG, 2) == pytest.approx(CFG.proxy_radius * CFG.proxy_radius_growth**2)


def test_expansion_budget_and_bad_inputs():
    grid, alpha = field_with_wall(gap=True)
    plan = plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], dataclasses.replace(CFG, max_expansions=5))
    assert plan.status is PlanStatus.BUDGET
    with pytest.raises(InputError, match="NaN"):
        plan_segment(np.where(alpha > 1, np.nan, alpha), grid, [1.0, 1.0], [5.0, 1.0], CFG)
    with pytest.raises(InputError, match="z_goal"):
        plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0, 0.0], CFG)


def test_aerial_3d_plan():
    grid = GridSpec((0.0, 0.0, 0.0), 0.2, (16, 12, 10))
    p = grid.points()
    d = np.linalg.norm(p - [1.5, 1.1, 0.9], axis=1) - 0.6  # a ball obstacle
    alpha = d.reshape(grid.shape)
    cfg = dataclasses.replace(CFG, connectivity=26, gamma=0.2)
    plan = plan_segment(alpha, grid, [0.2, 1.1, 0.9], [2.8, 1.1, 0.9], cfg)
    assert plan.status is PlanStatus.OK
    idx = grid.world_to_index(plan.path)
    assert np.all(alpha[tuple(idx.T)] >= cfg.gamma)


def test_waypoints_spacing():
    path = np.stack([np.arange(11) * 0.1, np.zeros(11)], axis=1)
    w = extract_waypoints(path, 0.3)
    assert np.allclose(w[:, 0], [0.3, 0.6, 0.9, 1.0])


def test_forward_mask_contains_and_select(rng):
    path = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    a = np.array([0.5, np.inf])
    m = forward_mask(path, a, 1.5, 1.0)
    assert m.radii[0] == pytest.approx(1.5 * math.exp(-0.5)) and m.radii[1] == 0.0
    pts = rng.uniform(-2, 2, size=(2000, 3))
    ref = np.linalg.norm(pts - path[0], axis=1) <= m.radii[0]
    assert np.array_equal(m.contains(pts), ref)
    assert np.array_equal(m.select(pts), np.nonzero(ref)[0])
    # 2-D centres (ground planning): vertical cylinders over x-y.
    m2 = forward_mask(path[:, :2], np.array([0.5, 0.5]), 1.5, 1.0)
    ref2 = np.min(np.linalg.norm(pts[:, None, :2] - path[None, :, :2], axis=2), axis=1) <= m2.radii[0]
    assert np.array_equal(m2.contains(pts), ref2)
    # The x-y box holds every point inside, and it is tight: the discs touch each of its sides.
    lo, hi = m2.xy_bounds()
    inside = pts[ref2, :2]
    assert np.all(inside >= lo) and np.all(inside <= hi)
    r = m2.radii[0]
    np.testing.assert_allclose([*lo, *hi], [-r, -r, 1.0 + r, r])
    with pytest.raises(InputError):
        forward_mask(path, np.array([np.nan, 0.0]), 1.5, 1.0)


def test_ground_pipeline_wall_with_door():
    """Splats on a wall with a door -> ground risk field -> plan through the door."""
    from drake_riskview.config import RiskConfig
    from drake_riskview.risk_field import RiskField, ground_grid

    rng = np.random.default_rng(2)
    y = rng.uniform(0.0, 4.0, 4000)
    z = rng.uniform(0.0, 1.5, 4000)
    keep = np.abs(y - 3.0) > 0.6  # a 1.2 m door around y = 3
    means = np.stack([np.full(keep.sum(), 3.0), y[keep], z[keep]], axis=1)
    scales = rng.uniform(0.02, 0.1, size=(len(means), 1))
    rcfg = RiskConfig(mode="ground", grid_spacing=0.1)
    body = (0.1, 1.2)
    rf = RiskField(ground_grid([0.0, 0.0], [6.0, 4.0], rcfg, body), rcfg, body_z=body)
    alpha = rf.compute(means, scales, np.ones(len(means)))
    plan = plan_segment(alpha, rf.planning_grid, [1.0, 1.0], [5.0, 1.0], CFG)
    assert plan.status is PlanStatus.OK
    assert np.all(rf.at(plan.path) >= CFG.gamma)
    crossing = plan.path[np.argmin(np.abs(plan.path[:, 0] - 3.0))]
    assert abs(crossing[1] - 3.0) < 0.6
    a_wp = rf.at(plan.waypoints)
    mask = forward_mask(plan.waypoints, a_wp, 1.5, 1.0)
    sel = mask.select(means)
    # Brute force: a mean is selected iff its x-y lies within 1.5 exp(-α(z_k)) of some waypoint.
    d = np.linalg.norm(means[:, None, :2] - plan.waypoints[None, :, :2], axis=2)  # [N, K]
    expect = np.nonzero((d <= 1.5 * np.exp(-a_wp)[None, :]).any(axis=1))[0]
    assert len(expect) > 0 and np.array_equal(sel, expect)


def test_start_equals_goal():
    grid, alpha = field_with_wall(gap=True)
    plan = plan_segment(alpha, grid, [1.0, 1.0], [1.0, 1.0], CFG)
    assert plan.status is PlanStatus.OK and plan.cost == 0.0
    assert np.allclose(plan.waypoints, [[1.0, 1.0]]) and len(plan.path) == 1


def test_bad_planning_config_names_the_field():
    from drake_riskview.errors import ConfigError

    grid, alpha = field_with_wall(gap=True)
    with pytest.raises(ConfigError, match="connectivity"):
        plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], dataclasses.replace(CFG, connectivity=26))
    with pytest.raises(ConfigError, match="waypoint_spacing"):
        plan_segment(alpha, grid, [1.0, 1.0], [5.0, 1.0], dataclasses.replace(CFG, waypoint_spacing=0.0))


def test_astar_rejects_cells_outside_the_grid_and_bad_multipliers():
    free = np.ones((5, 4), dtype=bool)
    with pytest.raises(InputError, match="goal"):
        astar(free, (0, 0), (5, 0), 0.1, 8)
    with pytest.raises(InputError, match="start"):
        astar(free, (-1, 0), (1, 1), 0.1, 8)
    with pytest.raises(InputError, match="multiplier"):
        astar(free, (0, 0), (1, 1), 0.1, 8, multiplier=np.full((5, 4), 0.5))
    with pytest.raises(InputError, match="connectivity"):
        astar(free, (0, 0), (1, 1), 0.1, 6)


# ------------------------------------------------------------------------------------------------
# The paper preset's γ (a margin beyond the body) and mask (balls at the camera's height)
# ------------------------------------------------------------------------------------------------
def _paper_planning():
    from drake_riskview.config import load_scenario

    return load_scenario(preset="paper")


def test_paper_gamma_is_a_margin_beyond_the_robot_body():
    import dataclasses

    from drake_riskview.config import safe_threshold

    sc = _paper_planning()
    pc, r = sc.planning, sc.robot.radius
    assert safe_threshold(pc, r) == pytest.approx(r + 0.10)
    grid = GridSpec((0.0, 0.0), 0.1, (41, 21))
    alpha = np.full(grid.shape, 2.0)
    alpha[30, 10] = r + 0.05  # the goal cell: α >= γ, but inside the body + γ
    cfg = dataclasses.replace(pc, region_margin=1.0)
    plan = plan_segment(alpha, grid, [1.0, 1.0], [3.0, 1.0], cfg, robot_radius=r)
    assert plan.status is PlanStatus.PROXY and f"threshold={r + 0.1}" in plan.reason
    as_alpha = dataclasses.replace(cfg, gamma_reference="alpha")
    assert plan_segment(alpha, grid, [1.0, 1.0], [3.0, 1.0], as_alpha).status is PlanStatus.OK
    with pytest.raises(InputError, match="pass robot_radius"):
        plan_segment(alpha, grid, [1.0, 1.0], [3.0, 1.0], cfg)
    with pytest.raises(ConfigError, match="planning.gamma_reference is 'skin'"):
        plan_segment(alpha, grid, [1.0, 1.0], [3.0, 1.0], dataclasses.replace(cfg, gamma_reference="skin"))


def test_paper_mask_is_balls_at_the_camera_height_with_its_betas():
    import dataclasses

    from drake_riskview.planning import path_mask

    sc = _paper_planning()
    h = sc.camera.mount_xyz[2]
    path = np.array([[1.0, 1.0], [2.0, 1.0]])
    alpha = np.array([0.05, 0.4])
    m = path_mask(path, alpha, sc.planning, camera_height=h)
    np.testing.assert_allclose(m.radii, 0.2 * np.exp(-1.1 * alpha), rtol=1e-15)
    np.testing.assert_allclose(m.centers, [[1.0, 1.0, h], [2.0, 1.0, h]])
    r0 = m.radii[0]
    pts = np.array([[1.0, 1.0, h + 0.9 * r0],  # inside the ball above the waypoint
                    [1.0, 1.0, h + 1.1 * r0],  # just above the ball, inside its cylinder
                    [1.0, 1.0, 0.0],  # on the floor under the waypoint
                    [1.0 + 0.7 * r0, 1.0 - 0.7 * r0, h]])  # inside, off-axis
    np.testing.assert_array_equal(m.contains(pts), [True, False, False, True])
    cyl = path_mask(path, alpha, dataclasses.replace(sc.planning, mask_shape="cylinder"), camera_height=h)
    np.testing.assert_array_equal(cyl.contains(pts), [True, True, True, True])


def test_a_given_safe_set_is_the_whole_rule_path_proxy_and_goal_test():
    """With the loop's Q^f (stricter than alpha >= gamma & observed free: the footprint rule),
    the plan equals the plan on a field where every cell outside Q^f is unsafe: no path cell but
    the start, and no (proxy) subgoal, lies outside it, whatever alpha says there."""
    rng = np.random.default_rng(3)
    grid = GridSpec((0.0, 0.0), 0.1, (30, 24))
    cfg = dataclasses.replace(CFG, gamma=0.3, region_margin=1.0, proxy_radius=0.8)
    outcomes = set()
    for _ in range(60):
        alpha = rng.uniform(0.0, 1.0, grid.shape)
        alpha[:, 10:14] = rng.uniform(0.6, 1.0, (30, 4))  # a corridor along x, mostly safe
        observed = rng.uniform(size=grid.shape) < 0.95
        safe = (alpha >= cfg.gamma) & observed & (rng.uniform(size=grid.shape) < 0.85)
        start, goal = np.array([0.2, 1.2]), rng.uniform([1.0, 0.2], [2.8, 2.2])
        got = plan_segment(alpha, grid, start, goal, cfg, observed_free=observed, safe=safe)
        want = plan_segment(np.where(safe, alpha, 0.0), grid, start, goal, cfg)
        assert got.status is want.status and got.is_proxy == want.is_proxy
        np.testing.assert_array_equal(got.path, want.path)
        if got.ok:
            cells = grid.world_to_index(got.path[1:])
            assert np.all(safe[tuple(cells.T)]) and safe[tuple(grid.world_to_index(got.subgoal))]
        outcomes.add(got.status)
    assert {PlanStatus.OK, PlanStatus.PROXY} <= outcomes


def test_no_proxy_reason_names_the_footprint_when_alpha_and_observation_allow_the_goal():
    grid, alpha = field_with_wall(gap=True)
    safe = alpha >= CFG.gamma
    goal = np.array([5.0, 1.0])
    safe[np.linalg.norm(grid.points() - goal, axis=1).reshape(grid.shape) <= 0.5] = False
    plan = plan_segment(alpha, grid, [1.0, 1.0], goal, dataclasses.replace(CFG, proxy_radius=0.3),
                        safe=safe)
    assert plan.status is PlanStatus.NO_PROXY and "footprint" in plan.reason, plan.reason
    with pytest.raises(InputError, match="safe has shape"):
        plan_segment(alpha, grid, [1.0, 1.0], goal, CFG, safe=safe[:-1])
