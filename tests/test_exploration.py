"""Frontier exploration without pydrake: the frontier chosen against a brute-force search on
random grids (always inside the safe observed set, reachable, next to unknown space, with the
lowest score), and the supervisor's exploration on synthetic snapshots: a goal hidden beyond the
observed space is reached by frontier moves, an enclosed goal ends with "no reachable frontier",
and the exploration budget is named when it runs out."""

import dataclasses
import heapq
import math

import numpy as np
import pytest

from drake_riskview.config import LoopConfig, PlanningConfig
from drake_riskview.exploration import escape_path, nearest_to_goal, select_frontier
from drake_riskview.grid import GridSpec
from drake_riskview.protocol import (
    LocalPlanResult,
    PlanKind,
    PlanSnapshot,
    Progress,
    RiskSnapshot,
    SupervisorPhase,
)
from drake_riskview.supervisor import SupervisorState, supervisor_step

OFFSETS = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]


def _brute_costs(safe, start, h):
    """Dijkstra over the 8-connected safe cells (the start always allowed), metres."""
    cost = np.full(safe.shape, np.inf)
    cost[start] = 0.0
    heap = [(0.0, start)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > cost[i, j]:
            continue
        for a, b in OFFSETS:
            u, v = i + a, j + b
            if 0 <= u < safe.shape[0] and 0 <= v < safe.shape[1] and safe[u, v]:
                nd = d + h * math.hypot(a, b)
                if nd < cost[u, v] - 1e-12:
                    cost[u, v] = nd
                    heapq.heappush(heap, (nd, (u, v)))
    return cost


def _brute_frontier_scores(safe, observed, alpha, gamma, grid, p, goal, visited, radius, reach):
    """{cell: score} of every admissible frontier, by definition, cell by cell."""
    start = tuple(grid.world_to_index(p))
    cost = _brute_costs(safe, start, grid.spacing)
    unknown = ~observed & (alpha >= gamma)
    out = {}
    for i, j in np.ndindex(safe.shape):
        c = grid.index_to_world([i, j])
        near_unknown = any(np.linalg.norm(c - grid.index_to_world(u)) <= reach
                           for u in np.argwhere(unknown))
        skipped = any(np.linalg.norm(c - np.asarray(v)) <= radius for v in visited)
        if safe[i, j] and observed[i, j] and near_unknown and np.isfinite(cost[i, j]) and not skipped:
            out[(i, j)] = cost[i, j] + np.linalg.norm(c - goal)
    return out


def test_selected_frontier_lies_in_the_safe_observed_set_and_has_the_lowest_score():
    rng = np.random.default_rng(7)
    grid = GridSpec((0.0, 0.0), 0.25, (14, 11))
    gamma, found, empty = 0.3, 0, 0
    for trial in range(150):
        alpha = rng.uniform(0.0, 1.0, grid.shape)
        observed = rng.uniform(size=grid.shape) < rng.uniform(0.3, 0.9)
        # The safe set is a subset of the observed set, sometimes with extra unsafe cells.
        safe = observed & (alpha >= gamma) & (rng.uniform(size=grid.shape) < 0.9)
        p = rng.uniform(grid.lower, grid.upper)
        goal = rng.uniform(grid.lower, grid.upper)
        visited = [tuple(rng.uniform(grid.lower, grid.upper)) for _ in range(trial % 3)]
        reach = (0.25, 0.4, 0.6)[trial % 3]  # metres: one cell, with diagonals, two cells
        f = select_frontier(safe, observed, alpha, grid, p, goal, gamma=gamma, connectivity=8,
                            reach=reach, visited=visited, visited_radius=0.4)
        want = _brute_frontier_scores(safe, observed, alpha, gamma, grid, p, goal, visited, 0.4, reach)
        if f is None:
            assert want == {}
            empty += 1
            continue
        found += 1
        i, j = (int(v) for v in f.cell)
        assert safe[i, j] and observed[i, j]  # the risk rule: never outside the safe observed set
        assert (i, j) in want and f.score == pytest.approx(min(want.values()))
        assert f.score == pytest.approx(want[(i, j)])
        np.testing.assert_allclose(f.point, grid.index_to_world([i, j]))
    assert found > 50 and empty > 5  # both outcomes were exercised


def test_escape_path_leaves_the_unsafe_set_never_getting_riskier():
    rng = np.random.default_rng(11)
    grid = GridSpec((0.0, 0.0), 0.25, (12, 10))
    gamma, escapes, footprint_only = 0.5, 0, 0
    for _ in range(150):
        alpha = rng.uniform(0.0, 1.0, grid.shape)
        observed = rng.uniform(size=grid.shape) < 0.8
        # Some cells of alpha >= gamma are kept out by the footprint rule (never-observed space
        # within the robot's radius): the robot standing on one leaves it too.
        safe = observed & (alpha >= gamma) & (rng.uniform(size=grid.shape) < 0.8)
        p = rng.uniform(grid.lower, grid.upper)
        s = tuple(grid.world_to_index(p))
        path = escape_path(safe, observed, alpha, grid, p, 8, gamma)
        floor = min(alpha[s], gamma)  # never riskier than the robot's cell, nor below gamma
        allowed = safe | (observed & (alpha >= floor))
        cost = _brute_costs(allowed, s, grid.spacing)
        if safe[s] or not np.isfinite(cost[safe]).any():
            assert path is None
            continue
        escapes += 1
        footprint_only += bool(alpha[s] >= gamma and observed[s])
        cells = [tuple(c) for c in grid.world_to_index(path)]
        assert cells[0] == s and safe[cells[-1]] and not any(safe[c] for c in cells[:-1])
        assert all(observed[c] and alpha[c] >= floor for c in cells[1:-1])  # the last is safe
        steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        assert np.all(steps <= grid.spacing * math.sqrt(2) + 1e-9)  # neighbouring cells
        assert steps.sum() == pytest.approx(cost[safe].min())  # the nearest safe cell
    assert escapes > 30 and footprint_only > 3


def test_nearest_to_goal_is_the_reachable_safe_cell_nearest_the_goal():
    rng = np.random.default_rng(5)
    grid = GridSpec((0.0, 0.0), 0.25, (12, 10))
    for _ in range(100):
        safe = rng.uniform(size=grid.shape) < 0.6
        p, goal = rng.uniform(grid.lower, grid.upper, (2, 2))
        s = tuple(grid.world_to_index(p))
        cost = _brute_costs(safe, s, grid.spacing)
        ok = safe & np.isfinite(cost)
        got = nearest_to_goal(safe, grid, p, goal, 8)
        if not ok.any():
            assert got is None
            continue
        cells = np.argwhere(ok)
        d = np.linalg.norm(grid.index_to_world(cells) - goal, axis=1)
        point, path_cost = got
        assert np.linalg.norm(point - goal) == pytest.approx(d.min())
        c = tuple(grid.world_to_index(point))
        assert ok[c] and path_cost == pytest.approx(cost[c])


def test_no_frontier_without_unknown_space_or_when_walls_face_the_robot():
    grid = GridSpec((0.0, 0.0), 0.5, (8, 6))
    safe = np.ones(grid.shape, bool)
    alpha = np.full(grid.shape, 2.0)
    p, goal = np.array([1.0, 1.0]), np.array([3.0, 2.25])
    assert select_frontier(safe, safe, alpha, grid, p, goal, gamma=0.5, connectivity=8, reach=0.5) is None
    # Not observed but next to a mapped surface (alpha < gamma): blocked, not unknown.
    observed = safe.copy()
    observed[6:] = False
    safe[6:] = False
    alpha[6:] = 0.1
    assert select_frontier(safe, observed, alpha, grid, p, goal, gamma=0.5, connectivity=8, reach=0.5) is None
    alpha[7:] = 2.0  # the unknown beyond the wall is not next to any safe cell
    assert select_frontier(safe, observed, alpha, grid, p, goal, gamma=0.5, connectivity=8, reach=0.5) is None
    alpha[6:] = 2.0  # unknown right beyond the observed set: the row x = 2.5 m is the frontier
    f = select_frontier(safe, observed, alpha, grid, p, goal, gamma=0.5, connectivity=8, reach=0.5)
    assert f.cell[0] == 5 and f.point[1] == pytest.approx(2.0)  # the lowest path cost + distance to the goal


# ---- the supervisor on synthetic snapshots ----------------------------------------------------
GRID = GridSpec((0.0, 0.0), 0.25, (41, 13))  # 10 x 3 m
WALL_X = 5.0  # metres: a wall across the corridor with a gap at y >= 2 m
# Metres: loop.frontier_reach in these runs, less than the wall's 0.6 m thickness, so the cells
# before the wall are not frontiers of the never-observed space behind it.
REACH = 0.5


def _corridor(seen_to: float, *, gap: bool = True, captures: int = 1) -> RiskSnapshot:
    """Observed free up to x = seen_to metres (and never behind the wall); the wall cells are
    mapped (alpha < gamma), the rest of the corridor is free space."""
    xy = GRID.points().reshape(*GRID.shape, 2)
    wall = np.abs(xy[..., 0] - WALL_X) < 0.3
    if gap:
        wall &= xy[..., 1] < 2.0
    alpha = np.where(wall, 0.05, 2.0)
    observed = (xy[..., 0] <= seen_to) & ~wall
    return RiskSnapshot(grid=GRID, alpha=alpha, safe=observed.copy(), threshold=0.3, observed_free=observed,
                        map_version=captures, capture_count=captures)


def _corridor_plan_fn(goal, goal_calls):
    """The goal plans once it is observed free; other targets (frontiers) always plan. Appends
    (delta, margin) of each call for the goal to goal_calls."""
    def plan_fn(start, target, risk, delta, margin):
        cell = tuple(risk.grid.world_to_index(target))
        if np.allclose(target, goal):
            goal_calls.append((delta, margin))
        if np.allclose(target, goal) and not risk.safe[cell]:
            return LocalPlanResult(ok=False, reason="no_proxy: goal cell is unsafe (not observed free yet)")
        return LocalPlanResult(ok=True, path=np.linspace(start, target, 3)[1:], subgoal=np.asarray(target))
    return plan_fn


def _drive(reference, reveal, loop, planning=None, steps=80, goal_calls=None):
    """Run the supervisor, executing each plan at once: a PATH moves the robot to its end, and
    every plan reveals the map up to `reveal(x_robot)` metres."""
    planning = planning or PlanningConfig(gamma=0.3)
    goal_calls = [] if goal_calls is None else goal_calls
    plan_fn = _corridor_plan_fn(np.asarray(reference[-1], float), goal_calls)
    s, pose, captures = SupervisorState(), np.array([*reference[0], 0.0]), 1
    risk = None
    for _ in range(steps):
        s = supervisor_step(s, time_s=0.0, reference=np.asarray(reference, float), pose=pose,
                            risk=risk, progress=Progress(done_plan_id=s.plan.plan_id if s.plan else 0,
                                                         captures_requested=captures),
                            plan_fn=plan_fn, loop=loop, planning=planning)
        if s.phase != SupervisorPhase.RUNNING:
            return s, pose
        if s.plan.kind == PlanKind.PATH:
            pose = np.array([*s.plan.path[-1], 0.0])
        captures += 1
        risk = reveal(pose[0], captures)
    return s, pose


def test_supervisor_explores_frontiers_until_a_hidden_goal_is_observed():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    # Each stop reveals 2 m ahead of the robot (never behind the wall except through the gap).
    s, pose = _drive(reference, lambda x, c: _corridor(x + 2.0, captures=c), LoopConfig(frontier_reach=REACH, seed_views=2))
    assert s.phase == SupervisorPhase.GOAL_REACHED, s.events
    # Each stop approaches the goal as far as the safe set reaches, then looks around there.
    assert s.explorations >= 2 and sum("approach the goal" in e for _, e in s.events) == 4
    np.testing.assert_allclose(pose[:2], reference[-1])


def test_supervisor_stops_with_no_reachable_frontier_when_the_goal_is_enclosed():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    # The wall has no gap and everything this side of it is observed: nothing left to explore.
    s, _ = _drive(reference, lambda x, c: _corridor(WALL_X, gap=False, captures=c),
                  LoopConfig(frontier_reach=REACH, seed_views=2))
    assert s.phase == SupervisorPhase.UNREACHABLE and "no reachable frontier" in s.reason, s.reason
    assert "waypoint 1 [9.0, 0.5]" in s.reason


def test_supervisor_reads_the_snapshots_safe_threshold_not_raw_gamma():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    # The snapshot's threshold is 0.3 m (e.g. radius + gamma under the paper's body reading):
    # the wall cells (alpha 0.05) are mapped, not unknown, whatever planning.gamma says. Read
    # raw, gamma = 0.01 would make them unknown and every cell before the wall a frontier.
    s, _ = _drive(reference, lambda x, c: _corridor(WALL_X, gap=False, captures=c),
                  LoopConfig(frontier_reach=REACH, seed_views=2), PlanningConfig(gamma=0.01))
    assert s.phase == SupervisorPhase.UNREACHABLE and "no reachable frontier" in s.reason, s.reason
    assert not any("frontier move" in e for _, e in s.events), s.events


def test_supervisor_names_the_exploration_budget_when_it_runs_out():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    loop = LoopConfig(frontier_reach=REACH, seed_views=2, max_explorations=1)
    s, _ = _drive(reference, lambda x, c: _corridor(x + 2.0, captures=c), loop)
    assert s.phase == SupervisorPhase.UNREACHABLE and "loop.max_explorations=1" in s.reason


def test_delta_grows_over_the_first_retries_then_stays_until_the_frontiers_run_out():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    planning = PlanningConfig(gamma=0.3, max_explore_retries=2)
    calls = []
    # Nothing beyond x = 2.5 m is ever revealed: the robot works along the frontier column, each
    # move farther from the goal (no progress), until every frontier cell has been visited.
    s, _ = _drive(reference, lambda x, c: _corridor(2.5, captures=c), LoopConfig(frontier_reach=REACH, seed_views=2),
                  planning, goal_calls=calls)
    assert s.phase == SupervisorPhase.UNREACHABLE and "no reachable frontier" in s.reason, s.reason
    g, r0, m0 = planning.proxy_radius_growth, planning.proxy_radius, planning.region_margin
    # Retries: 0 at the start, 0 again at the column (progress); then each move + the look at its
    # end add 2, with delta and the region capped at max_explore_retries = 2. The moves: approach
    # the column (once: its cell is then visited), three frontier moves along it, then none left.
    want = [0, 0, 2, 2, 2]
    np.testing.assert_allclose(calls, [(r0 * g**k, m0 * g**k) for k in want])
    assert sum("frontier move" in e for _, e in s.events) == 3
    assert sum("approach the goal" in e for _, e in s.events) == 1


def test_supervisor_standing_in_the_unsafe_set_first_leaves_it():
    reference = [[0.5, 0.5], [9.0, 0.5]]
    risk = _corridor(9.5)
    alpha = risk.alpha.copy()
    xy = GRID.points().reshape(*GRID.shape, 2)
    # The map refined under the robot at (2, 0.5): alpha rises away from a post at (2, 0).
    near = np.linalg.norm(xy - [2.0, 0.0], axis=-1)
    alpha = np.where(near < 1.0, near * 0.5, alpha)
    safe = risk.observed_free & (alpha >= 0.3)
    risk = RiskSnapshot(grid=GRID, alpha=alpha, safe=safe, threshold=0.3, observed_free=risk.observed_free,
                        map_version=3, capture_count=3)
    last = PlanSnapshot(plan_id=4, kind=PlanKind.PATH, path=np.array([[2.0, 0.5]]), segment=1)
    s = SupervisorState(plan=last, next_id=5)

    def plan_fn(start, target, risk, delta, margin):
        return LocalPlanResult(ok=False, reason="no_proxy: no reachable safe cell")

    s = supervisor_step(s, time_s=1.0, reference=np.asarray(reference), pose=np.array([2.0, 0.5, 0.0]),
                        risk=risk, progress=Progress(done_plan_id=4, captures_requested=3),
                        plan_fn=plan_fn, loop=LoopConfig(), planning=PlanningConfig(gamma=0.3))
    assert s.plan.kind == PlanKind.PATH and s.plan.explore and "escape" in s.events[-1][1]
    end = tuple(GRID.world_to_index(s.plan.path[-1]))
    assert safe[end] and np.linalg.norm(s.plan.path[-1] - [2.0, 0.0]) == pytest.approx(0.75, abs=0.01)


# ---- the supervisor with the real planner (cores.plan_local_path) ------------------------------
def _disc_room(goal_alpha_gap: float):
    """A 6 x 2 m room, all observed free, with a post of radius 0.3 m at (4, 1): alpha is the
    distance to the post's surface, so the goal (4, 1.6) sits `goal_alpha_gap` metres inside the
    unsafe band, and the safest cells lie ever farther from the goal."""
    from drake_riskview.config import Scenario

    sc = Scenario()
    sc.planning.gamma = 0.3 + goal_alpha_gap
    sc.planning.waypoint_spacing = 0.5
    grid = GridSpec((0.0, 0.0), 0.1, (61, 21))
    alpha = np.linalg.norm(grid.points() - [4.0, 1.0], axis=1).reshape(grid.shape) - 0.3
    free = np.ones(grid.shape, bool)
    risk = RiskSnapshot(grid=grid, alpha=alpha, safe=alpha >= sc.planning.gamma, threshold=sc.planning.gamma,
                        observed_free=free, map_version=1, capture_count=1)
    return sc, risk


def _drive_real_planner(sc, risk: RiskSnapshot, reference, steps: int):
    """Run the supervisor with `cores.plan_local_path` on a fixed map, executing each plan at
    once; every commanded PATH must keep its waypoints in the snapshot's safe set. -> (final
    state, the PATH ends [2] metres in order)."""
    import functools

    from drake_riskview.cores import plan_local_path

    plan_fn = functools.partial(plan_local_path, scenario=sc)
    s, pose, ends = SupervisorState(), np.array([*reference[0], 0.0]), []
    for captures in range(1, steps):
        s = supervisor_step(s, time_s=0.0, reference=reference, pose=pose, risk=risk,
                            progress=Progress(done_plan_id=s.plan.plan_id if s.plan else 0,
                                              captures_requested=captures),
                            plan_fn=plan_fn, loop=LoopConfig(frontier_reach=REACH, seed_views=2), planning=sc.planning)
        if s.phase != SupervisorPhase.RUNNING:
            break
        if s.plan.kind == PlanKind.PATH:
            cells = risk.grid.world_to_index(s.plan.path)
            assert np.all(risk.safe[tuple(cells.T)]), s.events[-1]  # never outside Q^f
            pose = np.array([*s.plan.path[-1], 0.0])
            ends.append(pose[:2])
        risk = dataclasses.replace(risk, capture_count=captures + 1)
    return s, ends


def test_an_unsafe_goal_is_reached_within_tolerance_without_backing_away_from_it():
    # The goal cell stays unsafe (alpha 0.3 < gamma 0.35), but safe cells lie within the goal
    # tolerance of it. The paper's proxy (argmax alpha in the ball) lies farther out, and a δ
    # widened by retries picks cells ever farther from the goal: those are no progress; the
    # robot approaches the safe cell nearest the goal instead and reaches the waypoint.
    sc, risk = _disc_room(0.05)
    reference, goal = np.array([[1.0, 1.0], [4.0, 1.6]]), np.array([4.0, 1.6])
    s, ends = _drive_real_planner(sc, risk, reference, steps=40)
    dists = [np.linalg.norm(e - goal) for e in ends]
    assert s.phase == SupervisorPhase.GOAL_REACHED, s.events
    assert np.all(np.diff(dists) < 0), dists  # every move brings the robot closer to the goal
    assert any("approach the goal" in e for _, e in s.events)


def test_a_last_short_approach_into_the_goal_tolerance_is_taken():
    # The robot stands 0.35 m from the unsafe goal after a look-around; the safe cell nearest
    # the goal lies 0.1 m from it but only 0.25 m (less than the tolerance) from the robot.
    import functools

    from drake_riskview.cores import plan_local_path

    sc, risk = _disc_room(0.05)
    reference, pose = np.array([[1.0, 1.0], [4.0, 1.6]]), np.array([4.0, 1.95, 0.0])
    look = PlanSnapshot(plan_id=3, kind=PlanKind.LOOK, path=np.zeros((0, 2)), segment=1)
    s = SupervisorState(plan=look, next_id=4)
    for plan_id in (3, 4):
        s = supervisor_step(s, time_s=0.0, reference=reference, pose=pose, risk=risk,
                            progress=Progress(done_plan_id=plan_id, captures_requested=1),
                            plan_fn=functools.partial(plan_local_path, scenario=sc), loop=LoopConfig(),
                            planning=sc.planning)
        if s.plan.kind == PlanKind.PATH:
            pose = np.array([*s.plan.path[-1], 0.0])
    assert s.phase == SupervisorPhase.GOAL_REACHED, s.events
    assert any("approach the goal to [4.0, 1.7]" in e for _, e in s.events), s.events


def test_every_path_the_supervisor_commands_stays_in_the_snapshots_safe_set():
    # Random rooms with the real planner: Q^f is the footprint-aware set (safe_set with the
    # observed-free mask and the robot's radius), stricter than alpha >= gamma & observed free.
    # Whatever the supervisor commands (plans, proxies, approaches, frontier moves) keeps every
    # waypoint in Q^f (the map is fixed, so the robot never has to escape from outside it).
    from drake_riskview.config import Scenario
    from drake_riskview.planning import safe_set

    rng = np.random.default_rng(4)
    grid = GridSpec((0.0, 0.0), 0.1, (40, 30))
    sc = Scenario()
    sc.planning.gamma, sc.robot.radius = 0.3, 0.15
    paths = 0
    for _ in range(12):
        posts = rng.uniform([0.0, 0.0], [4.0, 3.0], (6, 2))
        alpha = np.min(np.linalg.norm(grid.points()[:, None] - posts[None], axis=-1), axis=1)
        alpha = alpha.reshape(grid.shape) - 0.1
        free = np.linalg.norm(grid.points() - rng.uniform([1.0, 1.0], [3.0, 2.0]), axis=1) < 1.6
        free = free.reshape(grid.shape)
        safe = safe_set(alpha, 0.3, grid, observed_free=free, radius=0.15)
        if not safe.any():
            continue
        risk = RiskSnapshot(grid=grid, alpha=alpha, safe=safe, threshold=0.3, observed_free=free,
                            map_version=1, capture_count=1)
        start = grid.index_to_world(np.argwhere(safe)[rng.integers(safe.sum())])
        reference = np.array([start, rng.uniform([0.2, 0.2], [3.8, 2.8])])
        paths += len(_drive_real_planner(sc, risk, reference, steps=30)[1])
    assert paths > 10
