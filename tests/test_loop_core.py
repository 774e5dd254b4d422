"""The loop's pure cores without pydrake: the supervisor's and the base's step functions, the
handshake rules of the loop protocol, the safe set and local waypoints, the obstacle-splat
rule, the frustum test and wrap_angle; and that the evaluation and metrics modules pull in no
pydrake.systems."""

import dataclasses
import itertools
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from drake_riskview.base_motion import (
    BaseMotionState,
    base_motion_step,
    nominal_heading,
    nominal_view_yaw,
)
from drake_riskview.camera import PinholeCamera, frustum_mask, make_X, wrap_angle
from drake_riskview.config import LoopConfig, PlanningConfig, RiskConfig, RobotConfig
from drake_riskview.grid import GridSpec
from drake_riskview.planning import (
    extract_waypoints,
    local_waypoints,
    region_margin_for_retry,
    safe_set,
)
from drake_riskview.protocol import (
    BaseMode,
    LocalPlanResult,
    MapHandle,
    NbvRecord,
    NbvYaws,
    PlanKind,
    PlanSnapshot,
    Progress,
    RiskRegion,
    RiskSnapshot,
    StageTimer,
    SupervisorPhase,
    capture_due,
    risk_covers,
    nbv_request_due,
    risk_update_due,
    with_nbv_choice,
)
from drake_riskview.risk_field import obstacle_mask
from drake_riskview.supervisor import (
    SupervisorState,
    planner_reference,
    reference_resolution,
    risk_region,
    supervisor_step,
    thin_reference,
)

REFERENCE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])


def _snapshot(captures, safe_value=True, shape=(5, 4)):
    grid = GridSpec((0.0, 0.0), 0.5, shape)
    return RiskSnapshot(grid=grid, alpha=np.ones(shape), safe=np.full(shape, safe_value),
                        threshold=PlanningConfig().gamma, observed_free=None, map_version=captures, capture_count=captures)


def _step(s, plan_fn, pose, risk, progress, loop=None, planning=None):
    return supervisor_step(s, time_s=0.0, reference=REFERENCE, pose=np.asarray(pose, float),
                           risk=risk, progress=progress, plan_fn=plan_fn,
                           loop=loop or LoopConfig(seed_views=4), planning=planning or PlanningConfig())


def test_stage_timer_keeps_each_stages_total_calls_mean_and_slowest_call():
    t = StageTimer()
    for stage, seconds in (("nbv", 0.2), ("mapping", 0.5), ("nbv", 0.6), ("nbv", 0.1)):
        t.add(stage, seconds)
    assert t.as_dict() == {"mapping": {"total_s": 0.5, "calls": 1, "mean_s": 0.5, "max_s": 0.5},
                           "nbv": {"total_s": 0.9, "calls": 3, "mean_s": 0.3, "max_s": 0.6}}


def test_supervisor_seeds_waits_for_every_capture_then_plans_each_waypoint():
    goals = []

    def plan_fn(start, goal, risk, delta, margin):
        goals.append(goal.copy())
        return LocalPlanResult(ok=True, path=np.linspace(start, goal, 5), subgoal=goal)

    s = _step(SupervisorState(), plan_fn, [0, 0, 0.3], None, Progress())
    assert s.plan.kind == PlanKind.LOOK and len(s.plan.yaws) == 4 and s.plan.yaws[0] == 0.3
    seeded = s
    # Look done but the field holds 3 of 4 captures: the very same state comes back.
    assert _step(s, plan_fn, [0, 0, 0], _snapshot(3), Progress(done_plan_id=1, captures_requested=4)) is s
    s = _step(s, plan_fn, [0, 0, 0], _snapshot(4), Progress(done_plan_id=1, captures_requested=4))
    assert seeded.plan.kind == PlanKind.LOOK  # the input state is not mutated
    assert s.plan.kind == PlanKind.PATH and s.segment == 1 and s.plan.plan_id == 2
    np.testing.assert_allclose(goals[-1], REFERENCE[1])
    s = _step(s, plan_fn, [2.0, 0.05, 0], _snapshot(5), Progress(done_plan_id=2, captures_requested=5))
    assert s.segment == 2 and s.plan.plan_id == 3
    s = _step(s, plan_fn, [2.0, 1.9, 0], _snapshot(6), Progress(done_plan_id=3, captures_requested=6))
    assert s.phase == SupervisorPhase.GOAL_REACHED and s.plans == 2 and len(goals) == 2


def test_supervisor_with_nothing_safe_stops_with_no_reachable_frontier():
    calls = []

    def plan_fn(start, goal, risk, delta, margin):
        calls.append((delta, margin))
        return LocalPlanResult(ok=False, reason="no safe cell within delta of the goal")

    planning = PlanningConfig(max_explore_retries=2)
    loop = LoopConfig(seed_views=4, explore_views=3)
    s = _step(SupervisorState(), plan_fn, [0, 0, 0], None, Progress(), loop, planning)
    for _ in range(10):
        s = _step(s, plan_fn, [0, 0, 0], _snapshot(0, safe_value=False),
                  Progress(done_plan_id=s.plan.plan_id), loop, planning)
        if s.phase != SupervisorPhase.RUNNING:
            break
    # Nothing to explore: max_explore_retries looks with a growing delta refine the map, then stop.
    assert s.phase == SupervisorPhase.UNREACHABLE
    assert "no reachable frontier" in s.reason and "no safe cell" in s.reason
    assert s.explorations == 2 and s.plan.kind == PlanKind.LOOK and len(s.plan.yaws) == 3
    g = planning.proxy_radius_growth
    assert calls == [(planning.proxy_radius * g**i, planning.region_margin * g**i) for i in range(3)]


@pytest.mark.parametrize("explore", [False, True])
def test_supervisor_proxy_counts_as_reached_but_a_frontier_move_does_not(explore):
    goals = []

    def plan_fn(start, goal, risk, delta, margin):
        goals.append(np.asarray(goal).copy())
        return LocalPlanResult(ok=True, path=np.linspace(start, goal, 3)[1:], subgoal=goal)

    reference = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    last = PlanSnapshot(plan_id=5, kind=PlanKind.PATH, path=np.array([[1.0, 0.0]]),
                        subgoal=np.array([1.0, 0.0]), is_proxy=True, segment=1, explore=explore)
    s = SupervisorState(segment=1, plan=last, next_id=6)
    new = supervisor_step(s, time_s=1.0, reference=reference, pose=np.array([1.0, 0.0, 0.0]),
                          risk=_snapshot(2), progress=Progress(done_plan_id=5, captures_requested=2),
                          plan_fn=plan_fn, loop=LoopConfig(), planning=PlanningConfig())
    # A proxy of waypoint 1 reached -> on to waypoint 2; a frontier move's end -> still waypoint 1,
    # and the robot first looks around there (starting toward the waypoint) before replanning.
    assert new.segment == (1 if explore else 2)
    if explore:
        assert goals == [] and new.plan.kind == PlanKind.LOOK and new.plan.yaws[0] == 0.0
        assert "observe at the end of an exploration move" in new.events[-1][1]
    else:
        np.testing.assert_allclose(goals[-1], reference[2])


def _motion(s, plan=None, nbv=None, captures=0, robot=None, loop=None):
    return base_motion_step(s, time_s=0.0, dt=0.1, plan=plan, nbv=nbv, map_captures=captures,
                            robot=robot or RobotConfig(speed=0.5, yaw_rate=1.0),
                            loop=loop or LoopConfig())


def test_base_motion_drives_at_speed_asks_for_the_view_and_captures():
    plan = PlanSnapshot(plan_id=3, kind=PlanKind.PATH, path=np.array([[1.0, 0.0]]))
    s0 = BaseMotionState(pose=np.zeros(3))
    s = _motion(s0, plan)
    assert s.mode == BaseMode.DRIVE and s0.mode == BaseMode.IDLE
    ticks, tol = 0, LoopConfig().waypoint_tolerance
    while s.mode == BaseMode.DRIVE:
        s = _motion(s, plan)
        ticks += 1
        x = 0.05 * ticks  # speed × dt per tick, snapped onto the waypoint once within tolerance
        assert s.pose[0] == pytest.approx(1.0 if 1.0 - x <= tol + 1e-12 else x)
    assert ticks == 19 and s.mode == BaseMode.WAIT_NBV and s.nbv_request == (3, 0, 0)
    assert _motion(s, plan, NbvYaws(3, np.array([np.nan]), np.zeros(1), np.zeros(1))).mode == BaseMode.WAIT_NBV
    s = _motion(s, plan, NbvYaws(3, np.array([0.25]), np.zeros(1), np.zeros(1)))
    assert s.mode == BaseMode.TURN and s.target_yaw == 0.25 and s.nbv_request is None
    while s.mode == BaseMode.TURN:
        s = _motion(s, plan)
    assert s.pose[2] == pytest.approx(0.25) and s.captures_requested == 1
    assert _motion(s, plan, captures=0).mode == BaseMode.WAIT_CAPTURE
    s = _motion(s, plan, captures=1)
    assert s.mode == BaseMode.IDLE and s.done_plan_id == 3
    assert _motion(s, plan, captures=1).mode == BaseMode.IDLE  # a done plan is not taken again


def _through_waypoint(s, plan, yaw, loop):
    """Drive to the plan's current waypoint, answer its NBV with `yaw` and run until the base
    has moved on; -> (state, the yaws of the captures taken on the way)."""
    k, taken = s.k, []
    nbv = NbvYaws(plan.plan_id, np.full(len(plan.path), yaw), np.zeros(len(plan.path)), np.zeros(len(plan.path)))
    while s.mode != BaseMode.IDLE and (s.k == k):
        before = s.captures_requested
        s = _motion(s, plan, nbv, captures=s.captures_requested, loop=loop)
        if s.captures_requested > before:
            taken.append(float(s.pose[2]))
    return s, taken


@pytest.mark.parametrize("forward", [False, True])
def test_capture_forward_adds_the_forward_view_after_the_nbv_view(forward):
    plan = PlanSnapshot(plan_id=1, kind=PlanKind.PATH, path=np.array([[1.0, 0.0], [1.0, 1.0]]))
    loop = LoopConfig(capture_forward=forward)
    s = _motion(BaseMotionState(pose=np.zeros(3)), plan, loop=loop)
    s, taken = _through_waypoint(s, plan, -1.0, loop)  # NBV looks away from the next leg (+y)
    want = [-1.0, math.pi / 2] if forward else [-1.0]
    np.testing.assert_allclose(taken, want, atol=LoopConfig().yaw_tolerance)
    assert s.k == 1 and s.mode == BaseMode.DRIVE and not s.forward_taken
    # At the last waypoint the NBV view already is the forward one (the arriving heading): one capture.
    s, taken = _through_waypoint(s, plan, math.pi / 2, loop)
    np.testing.assert_allclose(taken, [math.pi / 2], atol=LoopConfig().yaw_tolerance)
    assert s.mode == BaseMode.IDLE and s.done_plan_id == 1


def test_nominal_view_heads_along_the_path_and_look_plans_turn_first():
    path = np.array([[0.0, 0.0], [0.0, 1.0]])
    assert nominal_heading(path, 0, 0.7) == pytest.approx(math.pi / 2)
    assert nominal_heading(path, 1, 0.7) == pytest.approx(math.pi / 2)
    assert nominal_heading(path[:1], 0, 0.7) == 0.7
    assert nominal_view_yaw(path[:1], 0) == 0.0  # no direction at all: the arriving one, 0
    # A zero-length next segment: the arriving direction.
    assert nominal_view_yaw(np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]]), 1) == pytest.approx(math.pi / 4)
    look = PlanSnapshot(plan_id=2, kind=PlanKind.LOOK, path=np.zeros((0, 2)), yaws=np.array([1.0, 2.0]))
    s = _motion(BaseMotionState(pose=np.zeros(3), done_plan_id=1), look)
    assert s.mode == BaseMode.TURN and s.target_yaw == 1.0


def test_safe_set_matches_a_brute_force_footprint_test():
    rng = np.random.default_rng(3)
    grid = GridSpec((0.0, 0.0), 0.1, (30, 25))
    alpha = rng.uniform(0.0, 1.0, grid.shape)
    free = rng.uniform(size=grid.shape) > 0.05
    blocked = ~free & (rng.uniform(size=grid.shape) > 0.3)
    radius, gamma = 0.17, 0.2
    got = safe_set(alpha, gamma, grid, observed_free=free, blocked=blocked, radius=radius)
    c = grid.points()[:, :2].reshape(*grid.shape, 2)
    b = c[blocked]
    reach = radius + grid.spacing / math.sqrt(2)
    d = np.linalg.norm(c[:, :, None, :] - b[None, None], axis=-1).min(axis=-1)
    np.testing.assert_array_equal(got, (alpha >= gamma) & free & (d > reach + 1e-9))
    np.testing.assert_array_equal(safe_set(alpha, gamma, grid), alpha >= gamma)


def test_local_waypoints_never_cut_a_corner_and_match_arc_length_spacing_in_the_open():
    grid = GridSpec((0.0, 0.0), 0.1, (31, 31))
    # Dense 4-connected path along the bottom row, then up the right column (an L).
    path = np.array([[0.1 * i, 0.0] for i in range(31)] + [[3.0, 0.1 * j] for j in range(1, 31)])
    passable = np.ones(grid.shape, bool)
    np.testing.assert_allclose(local_waypoints(path, passable, grid, 1.0),
                               extract_waypoints(path, 1.0))
    # Only the L itself is passable: no chord may leave it, so the corner must be a waypoint.
    passable = np.zeros(grid.shape, bool)
    passable[:, 0] = True
    passable[30, :] = True
    wps = local_waypoints(path, passable, grid, 1.0)
    chords = np.vstack([path[:1], wps])
    for a, b in itertools.pairwise(chords):
        pts = a + np.linspace(0, 1, 200)[:, None] * (b - a)
        idx = grid.world_to_index(pts)
        assert passable[idx[:, 0], idx[:, 1]].all(), (a, b)
    assert any(np.allclose(w, [3.0, 0.0]) for w in wps) and np.allclose(wps[-1], [3.0, 3.0])
    # The arc length between consecutive waypoints never exceeds the spacing.
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = [arc[np.flatnonzero(np.all(np.isclose(path, w), axis=1))[0]] for w in wps]
    assert np.all(np.diff(np.concatenate([[0], at])) <= 1.0 + 1e-9)


def test_obstacle_mask_drops_faint_splats_and_in_ground_mode_the_floor():
    cfg = RiskConfig(min_opacity=0.1, ground_ignore_below=0.05)
    means = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 0.01], [0, 0, 0.05]])
    opac = np.array([0.5, 0.05, 0.5, 0.1])
    scales = np.full((4, 1), 0.01)
    assert obstacle_mask(means, scales, opac, cfg, ground=True).tolist() == [True, False, False, True]
    assert obstacle_mask(means, scales, opac, cfg, ground=False).tolist() == [True, False, True, True]


def test_frustum_mask_agrees_with_pixel_projection():
    cam = PinholeCamera.from_fov(16, 12, math.radians(60.0), 0.1, 10.0)
    X_WC = torch.as_tensor(make_X(np.eye(3), np.zeros(3)))
    rng = np.random.default_rng(0)
    p = rng.uniform([-3, -3, -1], [3, 3, 4], (4000, 3))
    u = cam.fx * p[:, 0] / p[:, 2] + cam.cx
    v = cam.fy * p[:, 1] / p[:, 2] + cam.cy
    for pad in (0.0, 0.5):
        lo_u, hi_u = -0.5 - pad, cam.width - 0.5 + pad  # the image edge, widened by pad pixels
        lo_v, hi_v = -0.5 - pad, cam.height - 0.5 + pad
        want = (p[:, 2] > cam.near) & (u >= lo_u) & (u <= hi_u) & (v >= lo_v) & (v <= hi_v)
        got = frustum_mask(torch.as_tensor(p), cam, X_WC, 1.0, pad_px=pad).numpy()
        np.testing.assert_array_equal(got, want)


def test_wrap_angle_range_is_half_open_at_minus_pi():
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == math.pi
    a = np.random.default_rng(1).uniform(-50, 50, 200)
    w = np.array([wrap_angle(x) for x in a])
    assert np.all((w > -math.pi) & (w <= math.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


def test_evaluation_metrics_and_cores_import_no_drake_systems():
    code = ("import sys; import drake_riskview.evaluation.benchmark, drake_riskview.metrics, "
            "drake_riskview.report, drake_riskview.cores, drake_riskview.supervisor, "
            "drake_riskview.base_motion; "
            "bad = sorted(m for m in sys.modules if m.startswith('pydrake.systems')); "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_handshake_rules_of_the_loop_protocol():
    handle = MapHandle(core=object())
    assert not capture_due(0, handle) and capture_due(1, handle)
    # The risk field: only for a new map version, only while the base is IDLE.
    assert not risk_update_due(handle, None, None)  # version 0: no map yet
    handle.version = handle.capture_count = 2
    assert risk_update_due(handle, None, None) and risk_update_due(handle, _snapshot(1), Progress())
    assert not risk_update_due(handle, _snapshot(2), Progress())
    assert not risk_update_due(handle, _snapshot(1), Progress(mode=BaseMode.DRIVE))
    assert not risk_update_due(MapHandle(), None, None)  # the placeholder
    # NBV: the requested waypoint of the current PATH plan, once the map has the captures.
    plan = PlanSnapshot(plan_id=7, kind=PlanKind.PATH, path=np.array([[0.0, 0.0], [1.0, 0.0]]))
    ask = Progress(plan_id=7, nbv_request=(7, 1, 3))
    assert nbv_request_due(Progress(), plan, 3, None) is None
    assert nbv_request_due(ask, plan, 2, None) is None
    assert nbv_request_due(ask, None, 3, None) is None
    assert nbv_request_due(Progress(nbv_request=(6, 1, 3)), plan, 3, None) is None
    assert nbv_request_due(ask, plan, 3, None) == 1
    rec = NbvRecord(plan_id=7, k=1, time=0.0, p_WB=(1.0, 0.0), yaw=0.5, nominal_yaw=0.0, eig=2.0,
                    nominal_eig=1.0, seconds=0.0)
    chosen = with_nbv_choice(None, plan, rec)
    assert np.isnan(chosen.yaws[0]) and chosen.yaws[1] == 0.5 and chosen.history == (rec,)
    assert nbv_request_due(ask, plan, 3, chosen) is None  # answered once
    plan8 = PlanSnapshot(plan_id=8, kind=PlanKind.PATH, path=np.zeros((3, 2)))
    nxt = with_nbv_choice(chosen, plan8, dataclasses.replace(rec, plan_id=8, k=0))
    assert nxt.plan_id == 8 and len(nxt.yaws) == 3 and len(nxt.history) == 2


def test_risk_region_is_the_pursued_segment_with_its_margin():
    """The box from the pose to the waypoint the supervisor would pursue now, widened by the
    region margin of the current retries plus loop.risk_region_margin_m; it moves on to the next
    waypoint once the pose reaches the current one."""
    loop, planning = LoopConfig(risk_region_margin_m=0.5), PlanningConfig()
    plan = PlanSnapshot(plan_id=1, kind=PlanKind.PATH, path=np.zeros((1, 2)))
    s = SupervisorState(plan=plan)
    m = planning.region_margin + 0.5
    r = risk_region(s, pose=np.array([0.5, -0.2, 0.0]), reference=REFERENCE, loop=loop, planning=planning)
    np.testing.assert_allclose(r.lower, [0.5 - m, -0.2 - m])
    np.testing.assert_allclose(r.upper, [2.0 + m, 0.0 + m])
    r = risk_region(s, pose=np.array([2.0, 0.1, 0.0]), reference=REFERENCE, loop=loop, planning=planning)
    np.testing.assert_allclose(r.upper, [2.0 + m, 2.0 + m])  # waypoint 1 reached: towards 2
    wide = risk_region(dataclasses.replace(s, retries=2), pose=np.array([0.5, -0.2, 0.0]),
                       reference=REFERENCE, loop=loop, planning=planning)
    assert wide.covers(risk_region(s, pose=np.array([0.5, -0.2, 0.0]), reference=REFERENCE,
                                   loop=loop, planning=planning))
    grow = region_margin_for_retry(planning, 2) + 0.5
    np.testing.assert_allclose(wide.lower, [0.5 - grow, -0.2 - grow])
    assert s.segment == 1 and s.events == []  # not mutated


def test_risk_is_updated_and_planned_on_only_where_it_covers_the_region():
    region = RiskRegion((0.0, 0.0), (2.0, 2.0))
    snap = dataclasses.replace(_snapshot(3), region=RiskRegion((-1.0, -1.0), (2.0, 2.5)))
    handle = MapHandle(core=object())
    handle.version = 3
    assert risk_covers(snap, region) and not risk_covers(snap, RiskRegion((0.0, 0.0), (2.1, 2.0)))
    assert not risk_covers(snap, None) and not risk_covers(None, region)
    assert risk_covers(_snapshot(3), None) and risk_covers(_snapshot(3), region)  # whole grid
    assert not risk_update_due(handle, snap, Progress(), region)
    assert risk_update_due(handle, snap, Progress(), RiskRegion((0.0, 0.0), (3.0, 2.0)))
    assert not risk_update_due(handle, snap, Progress(mode=BaseMode.DRIVE), RiskRegion((0.0, 0.0), (3.0, 2.0)))


def test_thin_reference_keeps_start_goal_and_waypoints_the_planner_resolves():
    """Greedy from the start: a waypoint closer than the spacing to the last one kept is
    dropped, and the last kept one when it lies that close to the goal."""
    w = np.array([[0, 0], [0.3, 0], [0.6, 0], [1.0, 0], [1.2, 0], [2.0, 0], [2.5, 0]])
    np.testing.assert_array_equal(thin_reference(w, 1.0), [[0, 0], [1.0, 0], [2.5, 0]])
    np.testing.assert_array_equal(thin_reference(w, 0.15), w)  # all farther apart
    np.testing.assert_array_equal(thin_reference(w[[0, 1]], 5.0), w[[0, 1]])  # start and goal stay
    # 1000 waypoints zig-zagging 0.1 m apart across the tiny room, at the default resolution.
    x = np.linspace(0.6, 3.4, 1000)
    zig = np.column_stack([x, 1.0 + 0.6 * (x - 0.6) / 2.8 + np.where(np.arange(1000) % 2, 0.05, -0.05)])
    kept = thin_reference(zig, 1.0)
    steps = np.linalg.norm(np.diff(kept, axis=0), axis=1)
    assert len(kept) == 3 and np.all(steps >= 1.0)  # 2.87 m: start, one at ~1 m, goal
    np.testing.assert_array_equal(kept[[0, -1]], zig[[0, -1]])


def test_reference_resolution_is_the_proxy_radius_or_tolerance_plus_a_cell_diagonal():
    assert reference_resolution(LoopConfig(), PlanningConfig(), 0.1) == 1.0  # δ = 1 m
    assert reference_resolution(LoopConfig(goal_tolerance=0.3), PlanningConfig(proxy_radius=0.2), 0.1) \
        == pytest.approx(0.3 + math.sqrt(2) * 0.1)


def test_shipped_scenarios_keep_every_reference_waypoint():
    """Their waypoints lie farther apart than the resolution: the default runs are unchanged."""
    from drake_riskview.config import SCENARIOS_DIR, load_scenario, shipped_names

    for name in shipped_names(SCENARIOS_DIR):
        sc = load_scenario(name)
        np.testing.assert_array_equal(planner_reference(sc), np.asarray(sc.reference_waypoints)[:, :2])


def test_goal_distance_is_where_the_true_path_ends_and_decides_goal_reached():
    from drake_riskview import metrics as M

    path = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 0.4]])
    m = M.compare_paths(path, None, goal=(3.0, 0.0), goal_tolerance=0.3, robot_radius=0.25)
    assert m["goal_distance_m"] == pytest.approx(0.4) and m["goal_reached"] is False
    m = M.compare_paths(path, None, goal=(3.0, 0.0), goal_tolerance=0.45, robot_radius=0.25)
    assert m["goal_distance_m"] == pytest.approx(0.4) and m["goal_reached"] is True
    assert M.goal_distance(np.zeros((0, 2)), (1.0, 1.0)) is None
    assert M.goal_reached(np.zeros((0, 2)), (1.0, 1.0), 10.0) is False
