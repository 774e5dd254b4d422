"""Each loop system as a `dut`: FixValue its inputs, ExecuteForcedEvents, check its outputs.

The functional cores are replaced by small recording fakes whose expected effect is known in
closed form (straight-line motion at the configured speed, counters, argmax yaws), so these
tests check the Drake shells and the Algorithm-1 supervisor logic, not the algorithms."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from drake_riskview.camera import PinholeCamera
from drake_riskview.config import LoopConfig, PlanningConfig, RobotConfig
from drake_riskview.grid import GridSpec
from drake_riskview.systems import (
    BaseController,
    LocalPlanner,
    LocalPlanResult,
    MapHandle,
    NbvSelector,
    NbvYaws,
    PlanSnapshot,
    Progress,
    RiskField,
    RiskSnapshot,
    SplatMapper,
)
from drake_riskview.systems.risk import _Empty


class FakeCore:
    def __init__(self):
        self.frames = []
        self.map = "gmap"

    def add_keyframe(self, rgb, depth, X_WC):
        self.frames.append((rgb, depth, X_WC))
        return {"n": len(self.frames)}


class FakeObserved:
    def __init__(self):
        self.calls = 0

    def integrate(self, depth, camera, X_WC):
        self.calls += 1


def _images(W=8, H=6):
    rgb = ImageRgba8U(W, H)
    rgb.mutable_data[:] = 0
    rgb.mutable_data[..., 0] = 255
    rgb.mutable_data[..., 3] = 255
    rgb.mutable_data[0, 0, 1] = 51
    depth = ImageDepth32F(W, H)
    depth.mutable_data[:] = 2.0
    depth.mutable_data[1, 2, 0] = np.inf
    return rgb, depth


def test_splat_mapper_captures_once_per_request():
    cores = []

    def make():
        cores.append((FakeCore(), FakeObserved()))
        return cores[-1]

    dut = SplatMapper(make_core=make, camera=PinholeCamera.from_fov(8, 6, 1.0), period=0.1)
    ctx = dut.CreateDefaultContext()
    rgb, depth = _images()
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [1.0, 2.0, 0.5])
    dut.GetInputPort("rgb").FixValue(ctx, rgb)
    dut.GetInputPort("depth").FixValue(ctx, depth)
    dut.GetInputPort("X_WC").FixValue(ctx, X)
    dut.GetInputPort("capture_request").FixValue(ctx, [0.0])
    dut.ExecuteForcedEvents(ctx)
    handle = dut.GetOutputPort("map").Eval(ctx)
    assert isinstance(handle, MapHandle) and not handle.is_placeholder
    assert handle.version == 0 and cores[0][0].frames == []
    dut.GetInputPort("capture_request").FixValue(ctx, [1.0])
    dut.ExecuteForcedEvents(ctx)
    dut.ExecuteForcedEvents(ctx)  # same request again: no second keyframe
    handle = dut.GetOutputPort("map").Eval(ctx)
    assert (handle.version, handle.capture_count) == (1, 1)
    core, observed = cores[0]
    assert len(core.frames) == 1 and observed.calls == 1
    got_rgb, got_depth, got_X = core.frames[0]
    assert got_rgb.shape == (6, 8, 3) and got_rgb.dtype == np.float32
    np.testing.assert_allclose(got_rgb[0, 0], [1.0, 0.2, 0.0], atol=1e-6)
    assert got_depth.shape == (6, 8) and got_depth[0, 0] == 2.0 and np.isinf(got_depth[1, 2])
    np.testing.assert_allclose(got_X, X.GetAsMatrix4())
    # A second context gets its own map (the handle aliasing does not leak across contexts).
    ctx2 = dut.CreateDefaultContext()
    for name, v in [("rgb", rgb), ("depth", depth), ("X_WC", X), ("capture_request", [0.0])]:
        dut.GetInputPort(name).FixValue(ctx2, v)
    dut.ExecuteForcedEvents(ctx2)
    assert dut.GetOutputPort("map").Eval(ctx2) is not handle
    assert len(cores) == 2


def test_splat_mapper_skips_a_frame_with_nothing_to_map():
    """A frame without valid depth (e.g. facing open space beyond z_far) is skipped by the map,
    still carved into observed space, and the run goes on."""
    from drake_riskview.config import MappingConfig, RenderConfig
    from drake_riskview.mapping import SplatMapper as MapCore

    cam = PinholeCamera.from_fov(8, 6, 1.0)
    observed = FakeObserved()
    dut = SplatMapper(make_core=lambda: (MapCore(cam, MappingConfig(), RenderConfig()), observed),
                      camera=cam, period=0.1)
    ctx = dut.CreateDefaultContext()
    rgb, depth = _images()
    far = ImageDepth32F(8, 6)
    far.mutable_data[:] = np.inf
    for name, v in [("rgb", rgb), ("depth", far), ("X_WC", RigidTransform()), ("capture_request", [1.0])]:
        dut.GetInputPort(name).FixValue(ctx, v)
    dut.ExecuteForcedEvents(ctx)
    handle = dut.GetOutputPort("map").Eval(ctx)
    assert handle.capture_count == 1 and observed.calls == 1
    assert "no valid pixel" in handle.keyframes[0]["stats"]["skipped"]
    assert len(handle.core.map) == 0


def _snapshot(version, captures=None, shape=(5, 4)):
    grid = GridSpec((0.0, 0.0), 0.5, shape)
    alpha = np.full(shape, float(version))
    return RiskSnapshot(grid=grid, alpha=alpha, safe=alpha >= 1.0, observed_free=None,
                        map_version=version,
                        capture_count=version if captures is None else captures)


def test_risk_field_recomputes_only_on_new_map_version():
    calls = []

    def compute(handle):
        calls.append(handle.version)
        return _snapshot(handle.version)

    dut = RiskField(compute=compute, period=0.1)
    ctx = dut.CreateDefaultContext()
    handle = MapHandle(FakeCore(), None)
    dut.GetInputPort("map").FixValue(ctx, handle)
    dut.ExecuteForcedEvents(ctx)
    assert calls == [] and isinstance(dut.GetOutputPort("risk").Eval(ctx), _Empty)
    handle.version = handle.capture_count = 1
    dut.ExecuteForcedEvents(ctx)
    dut.ExecuteForcedEvents(ctx)
    assert calls == [1]
    snap = dut.GetOutputPort("risk").Eval(ctx)
    assert snap.map_version == 1
    np.testing.assert_array_equal(dut.GetOutputPort("safe_grid").Eval(ctx), snap.safe)
    handle.version = handle.capture_count = 2
    dut.ExecuteForcedEvents(ctx)
    assert calls == [1, 2] and dut.GetOutputPort("risk").Eval(ctx).map_version == 2


def _planner(plan_fn, **loop_kw):
    loop = LoopConfig(seed_views=4, explore_views=3, **loop_kw)
    planning = PlanningConfig(max_explore_retries=2)
    dut = LocalPlanner(plan_fn=plan_fn, loop=loop, planning=planning)
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("reference_path").FixValue(ctx, np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]))
    return dut, ctx, loop, planning


def test_local_planner_seeds_plans_and_reaches_goal():
    requests = []

    def plan_fn(start, goal, risk, delta, margin):
        requests.append((start.copy(), goal.copy(), delta))
        return LocalPlanResult(ok=True, path=np.linspace(start, goal, 5), subgoal=goal)

    dut, ctx, loop, _ = _planner(plan_fn)
    port = lambda n: dut.GetOutputPort(n).Eval(ctx)
    dut.GetInputPort("pose").FixValue(ctx, [0.0, 0.0, 0.3])
    dut.GetInputPort("risk").FixValue(ctx, _Empty())
    dut.GetInputPort("progress").FixValue(ctx, Progress())
    dut.ExecuteForcedEvents(ctx)
    seed = port("plan")
    assert seed.kind == "look" and len(seed.yaws) == 4
    np.testing.assert_allclose(np.diff(seed.yaws), math.pi / 2) and seed.yaws[0] == 0.3
    # Done looking, but the risk field does not include the 4 captures yet: wait.
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=seed.plan_id, captures_requested=4))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(3))
    dut.ExecuteForcedEvents(ctx)
    assert port("plan").plan_id == seed.plan_id and requests == []
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(4))
    dut.ExecuteForcedEvents(ctx)
    plan = port("plan")
    assert plan.kind == "path" and plan.segment == 1 and len(plan.path) == 5
    np.testing.assert_allclose(requests[0][1], [2.0, 0.0])
    np.testing.assert_allclose(port("local_path"), plan.path)
    np.testing.assert_allclose(port("subgoal"), [2.0, 0.0, 0.0])
    # Executed: at waypoint 1 -> plans towards waypoint 2.
    dut.GetInputPort("pose").FixValue(ctx, [2.0, 0.05, 0.0])
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=plan.plan_id, captures_requested=9))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(9))
    dut.ExecuteForcedEvents(ctx)
    plan2 = port("plan")
    assert plan2.segment == 2 and plan2.plan_id > plan.plan_id
    np.testing.assert_allclose(requests[-1][1], [2.0, 2.0])
    dut.GetInputPort("pose").FixValue(ctx, [2.0, 1.9, 0.0])
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=plan2.plan_id, captures_requested=12))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(12))
    dut.ExecuteForcedEvents(ctx)
    status = port("status")
    assert status.state == "goal_reached" and status.terminal and status.plans == 2


def test_local_planner_explores_then_reports_unreachable():
    deltas = []

    def plan_fn(start, goal, risk, delta, margin):
        deltas.append((delta, margin))
        return LocalPlanResult(ok=False, reason="no safe cell within delta of the goal")

    dut, ctx, loop, planning = _planner(plan_fn)
    dut.GetInputPort("pose").FixValue(ctx, [0.0, 0.0, 0.0])
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(0))  # nothing safe: no frontier either
    dut.GetInputPort("progress").FixValue(ctx, Progress())
    dut.ExecuteForcedEvents(ctx)
    for _ in range(10):
        plan = dut.GetOutputPort("plan").Eval(ctx)
        dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=plan.plan_id))
        dut.ExecuteForcedEvents(ctx)
        if dut.GetOutputPort("status").Eval(ctx).terminal:
            break
    status = dut.GetOutputPort("status").Eval(ctx)
    assert status.state == "unreachable" and "no safe cell" in status.reason
    assert status.explorations == planning.max_explore_retries
    g = planning.proxy_radius_growth
    np.testing.assert_allclose([d for d, _ in deltas],
                               [planning.proxy_radius * g**i for i in range(3)])
    assert all(p.kind == "look" for p in [dut.GetOutputPort("plan").Eval(ctx)])


def test_nbv_selector_answers_requests_on_a_fresh_map():
    calls = []

    def nbv_fn(handle, plan, k, risk, nominal):
        calls.append((k, nominal))
        return 0.1 * (k + 1), 2.0, 1.0

    dut = NbvSelector(nbv_fn=nbv_fn, period=0.1)
    ctx = dut.CreateDefaultContext()
    plan = PlanSnapshot(plan_id=7, kind="path", path=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    handle = MapHandle(FakeCore(), None)
    handle.capture_count = 2
    dut.GetInputPort("map").FixValue(ctx, handle)
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("risk").FixValue(ctx, _Empty())
    dut.GetInputPort("progress").FixValue(ctx, Progress(plan_id=7, nbv_request=(7, 1, 3)))
    dut.ExecuteForcedEvents(ctx)
    assert calls == []  # the map has not incorporated capture 3 yet
    handle.capture_count = 3
    dut.ExecuteForcedEvents(ctx)
    dut.ExecuteForcedEvents(ctx)
    out = dut.GetOutputPort("nbv_yaws").Eval(ctx)
    assert isinstance(out, NbvYaws) and out.plan_id == 7
    assert np.isnan(out.yaws[0]) and out.yaws[1] == pytest.approx(0.2) and np.isnan(out.yaws[2])
    assert len(calls) == 1 and calls[0][1] == pytest.approx(math.pi / 2)  # heading r1 -> r2
    # Every decision is kept for the report, and survives the next plan.
    (rec,) = dut.history(ctx)
    assert (rec.plan_id, rec.k, rec.p_WB, rec.eig, rec.nominal_eig) == (7, 1, (1.0, 0.0), 2.0, 1.0)
    assert rec.yaw == pytest.approx(0.2) and rec.nominal_yaw == pytest.approx(math.pi / 2)
    plan8 = PlanSnapshot(plan_id=8, kind="path", path=np.array([[2.0, 0.0], [3.0, 0.0]]))
    dut.GetInputPort("plan").FixValue(ctx, plan8)
    dut.GetInputPort("progress").FixValue(ctx, Progress(plan_id=8, nbv_request=(8, 0, 3)))
    dut.ExecuteForcedEvents(ctx)
    out = dut.GetOutputPort("nbv_yaws").Eval(ctx)
    assert out.plan_id == 8 and out.yaws[0] == pytest.approx(0.1) and np.isnan(out.yaws[1])
    assert [(r.plan_id, r.k) for r in dut.history(ctx)] == [(7, 1), (8, 0)]


def test_base_controller_drives_turns_and_captures():
    robot = RobotConfig(speed=0.5, yaw_rate=1.0)
    loop = LoopConfig(control_period=0.1)
    dut = BaseController(start_pose=[0.0, 0.0, 0.0], robot=robot, loop=loop)
    ctx = dut.CreateDefaultContext()
    plan = PlanSnapshot(plan_id=3, kind="path", path=np.array([[0.0, 0.0], [1.0, 0.0]]))
    handle = MapHandle(FakeCore(), None)
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("nbv_yaws").FixValue(ctx, _Empty())
    dut.GetInputPort("map").FixValue(ctx, handle)
    pose = lambda: dut.GetOutputPort("base_pose").Eval(ctx)
    progress = lambda: dut.GetOutputPort("progress").Eval(ctx)
    dut.ExecuteForcedEvents(ctx)  # adopt the plan
    dut.ExecuteForcedEvents(ctx)  # at r^0 already: ask for its view
    assert progress().mode == "wait_nbv" and progress().nbv_request == (3, 0, 0)
    yaws = np.array([0.25, np.nan])
    dut.GetInputPort("nbv_yaws").FixValue(ctx, NbvYaws(3, yaws, yaws, yaws))
    for _ in range(4):  # take the yaw, then 0.25 rad at 1 rad/s: 3 ticks
        dut.ExecuteForcedEvents(ctx)
    assert pose()[2] == pytest.approx(0.25)
    assert dut.GetOutputPort("capture_request").Eval(ctx)[0] == 1.0
    assert progress().mode == "wait_capture"
    dut.ExecuteForcedEvents(ctx)
    assert progress().mode == "wait_capture"  # until the map has the capture
    handle.capture_count = 1
    dut.ExecuteForcedEvents(ctx)
    assert progress().mode == "drive"
    dut.ExecuteForcedEvents(ctx)
    np.testing.assert_allclose(pose()[:2], [0.05, 0.0])  # speed × dt along the path
    assert pose()[2] == pytest.approx(0.15)  # turning toward the heading at yaw_rate
    for _ in range(20):
        dut.ExecuteForcedEvents(ctx)
    np.testing.assert_allclose(pose()[:2], [1.0, 0.0])
    assert progress().mode == "wait_nbv" and progress().nbv_request == (3, 1, 1)
    yaws = np.array([0.25, -0.5])
    dut.GetInputPort("nbv_yaws").FixValue(ctx, NbvYaws(3, yaws, yaws, yaws))
    for _ in range(8):
        dut.ExecuteForcedEvents(ctx)
    assert pose()[2] == pytest.approx(-0.5)
    handle.capture_count = 2
    dut.ExecuteForcedEvents(ctx)
    assert progress().done_plan_id == 3 and progress().mode == "idle"


@pytest.mark.parametrize("explore", [False, True])
def test_planner_step_proxy_counts_as_reached_but_a_frontier_move_does_not(explore):
    from drake_riskview.systems.planner import PlannerState, planner_step

    goals = []

    def plan_fn(start, goal, risk, delta, margin):
        goals.append(np.asarray(goal).copy())
        return LocalPlanResult(ok=True, path=np.linspace(start, goal, 3)[1:], subgoal=goal)

    reference = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    last = PlanSnapshot(plan_id=5, kind="path", path=np.array([[1.0, 0.0]]),
                        subgoal=np.array([1.0, 0.0]), is_proxy=True, segment=1, explore=explore)
    s = PlannerState(segment=1, plan=last, next_id=6)
    new = planner_step(s, time_s=1.0, reference=reference, pose=np.array([1.0, 0.0, 0.0]),
                       risk=_snapshot(2), progress=Progress(done_plan_id=5, captures_requested=2),
                       plan_fn=plan_fn, loop=LoopConfig(), planning=PlanningConfig())
    # A proxy of waypoint 1 reached -> on to waypoint 2; a frontier move's end -> still waypoint 1.
    assert new.segment == (1 if explore else 2)
    np.testing.assert_allclose(goals[-1], reference[new.segment])


def test_safe_waypoints_never_cut_a_corner_and_match_arc_length_spacing_in_the_open():
    from drake_riskview.planning import extract_waypoints
    from drake_riskview.systems.cores import safe_waypoints

    grid = GridSpec((0.0, 0.0), 0.1, (31, 31))
    # Dense 4-connected path along the bottom row, then up the right column (an L).
    path = np.array([[0.1 * i, 0.0] for i in range(31)] + [[3.0, 0.1 * j] for j in range(1, 31)])
    passable = np.ones(grid.shape, bool)
    np.testing.assert_allclose(safe_waypoints(path, passable, grid, 1.0),
                               extract_waypoints(path, 1.0))
    # Only the L itself is passable: no chord may leave it, so the corner must be a waypoint.
    passable = np.zeros(grid.shape, bool)
    passable[:, 0] = True
    passable[30, :] = True
    wps = safe_waypoints(path, passable, grid, 1.0)
    chords = np.vstack([path[:1], wps])
    for a, b in zip(chords[:-1], chords[1:]):
        pts = a + np.linspace(0, 1, 200)[:, None] * (b - a)
        idx = grid.world_to_index(pts)
        assert passable[idx[:, 0], idx[:, 1]].all(), (a, b)
    assert any(np.allclose(w, [3.0, 0.0]) for w in wps) and np.allclose(wps[-1], [3.0, 3.0])
    # The arc length between consecutive waypoints never exceeds the spacing.
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = [arc[np.flatnonzero(np.all(np.isclose(path, w), axis=1))[0]] for w in wps]
    assert np.all(np.diff(np.concatenate([[0], at])) <= 1.0 + 1e-9)
