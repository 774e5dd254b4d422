"""Each loop system as a `dut`: FixValue its inputs, ExecuteForcedEvents, check its outputs.

The functional cores are replaced by small recording fakes whose expected effect is known in
closed form (straight-line motion at the configured speed, counters, argmax yaws), so these
tests check the Drake shells and the Algorithm-1 supervisor logic, not the algorithms."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from drake_riskview.camera import PinholeCamera
from drake_riskview.config import LoopConfig, PlanningConfig, RobotConfig
from drake_riskview.grid import GridSpec
from drake_riskview.protocol import (
    BaseMode,
    LocalPlanResult,
    MapHandle,
    NbvYaws,
    PlanKind,
    PlanSnapshot,
    Progress,
    RiskRegion,
    RiskSnapshot,
    SupervisorPhase,
)
from drake_riskview.systems import (
    BaseController,
    LocalPlanner,
    NbvSelector,
    RiskFieldSystem,
    SplatMapperSystem,
)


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

    dut = SplatMapperSystem(make_core=make, camera=PinholeCamera.from_fov(8, 6, 1.0), period=0.1)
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
    dut = SplatMapperSystem(make_core=lambda: (MapCore(cam, MappingConfig(), RenderConfig()), observed),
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
    return RiskSnapshot(grid=grid, alpha=alpha, safe=alpha >= 1.0, threshold=1.0, observed_free=None,
                        map_version=version,
                        capture_count=version if captures is None else captures)


def test_risk_field_recomputes_only_on_new_map_version():
    calls = []

    def compute(handle, previous, region):
        calls.append(handle.version)
        return _snapshot(handle.version)

    dut = RiskFieldSystem(compute=compute, period=0.1)
    ctx = dut.CreateDefaultContext()
    handle = MapHandle(FakeCore(), None)
    dut.GetInputPort("map").FixValue(ctx, handle)
    dut.ExecuteForcedEvents(ctx)
    assert calls == [] and dut.GetOutputPort("risk").Eval(ctx) is None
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


def test_risk_field_follows_the_region_and_passes_the_previous_snapshot():
    calls = []

    def compute(handle, previous, region):
        calls.append((handle.version, previous, region))
        return dataclasses.replace(_snapshot(handle.version), region=region)

    dut = RiskFieldSystem(compute=compute, period=0.1)
    ctx = dut.CreateDefaultContext()
    handle = MapHandle(FakeCore(), None)
    handle.version = handle.capture_count = 1
    dut.GetInputPort("map").FixValue(ctx, handle)
    near = RiskRegion((0.0, 0.0), (2.0, 2.0))
    dut.GetInputPort("risk_region").FixValue(ctx, near)
    dut.ExecuteForcedEvents(ctx)
    first = dut.GetOutputPort("risk").Eval(ctx)
    assert calls == [(1, None, near)] and first.region == near
    dut.GetInputPort("risk_region").FixValue(ctx, RiskRegion((0.5, 0.5), (1.5, 2.0)))
    dut.ExecuteForcedEvents(ctx)
    assert len(calls) == 1  # covered: nothing to do
    far = RiskRegion((1.0, 0.0), (4.0, 2.0))
    dut.GetInputPort("risk_region").FixValue(ctx, far)
    dut.ExecuteForcedEvents(ctx)
    assert calls[-1] == (1, first, far) and dut.GetOutputPort("risk").Eval(ctx).region == far


def test_local_planner_waits_for_a_risk_snapshot_over_its_region():
    def plan_fn(start, goal, risk, delta, margin):
        return LocalPlanResult(ok=True, path=np.linspace(start, goal, 3), subgoal=goal)

    dut, ctx, _, _ = _planner(plan_fn)
    dut.GetInputPort("base_pose").FixValue(ctx, [0.0, 0.0, 0.0])
    dut.GetInputPort("risk").FixValue(ctx, None)
    dut.GetInputPort("progress").FixValue(ctx, Progress())
    dut.ExecuteForcedEvents(ctx)
    seed = dut.GetOutputPort("plan").Eval(ctx)
    region = dut.GetOutputPort("risk_region").Eval(ctx)
    assert region.lower[0] < 0.0 < 2.0 < region.upper[0]  # pose (0, 0) to waypoint (2, 0)
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=seed.plan_id, captures_requested=4))
    small = RiskRegion((-0.5, -0.5), (1.0, 0.5))
    dut.GetInputPort("risk").FixValue(ctx, dataclasses.replace(_snapshot(4), region=small))
    dut.ExecuteForcedEvents(ctx)
    assert dut.GetOutputPort("plan").Eval(ctx).plan_id == seed.plan_id  # waits
    dut.GetInputPort("risk").FixValue(ctx, dataclasses.replace(_snapshot(4), region=region))
    dut.ExecuteForcedEvents(ctx)
    assert dut.GetOutputPort("plan").Eval(ctx).kind == PlanKind.PATH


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
    dut.GetInputPort("base_pose").FixValue(ctx, [0.0, 0.0, 0.3])
    dut.GetInputPort("risk").FixValue(ctx, None)
    dut.GetInputPort("progress").FixValue(ctx, Progress())
    dut.ExecuteForcedEvents(ctx)
    seed = port("plan")
    assert seed.kind == PlanKind.LOOK and len(seed.yaws) == 4
    np.testing.assert_allclose(np.diff(seed.yaws), math.pi / 2) and seed.yaws[0] == 0.3
    # Done looking, but the risk field does not include the 4 captures yet: wait.
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=seed.plan_id, captures_requested=4))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(3))
    dut.ExecuteForcedEvents(ctx)
    assert port("plan").plan_id == seed.plan_id and requests == []
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(4))
    dut.ExecuteForcedEvents(ctx)
    plan = port("plan")
    assert plan.kind == PlanKind.PATH and plan.segment == 1 and len(plan.path) == 5
    np.testing.assert_allclose(requests[0][1], [2.0, 0.0])
    np.testing.assert_allclose(port("local_path"), plan.path)
    np.testing.assert_allclose(port("subgoal"), [2.0, 0.0, 0.0])
    # Executed: at waypoint 1 -> plans towards waypoint 2.
    dut.GetInputPort("base_pose").FixValue(ctx, [2.0, 0.05, 0.0])
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=plan.plan_id, captures_requested=9))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(9))
    dut.ExecuteForcedEvents(ctx)
    plan2 = port("plan")
    assert plan2.segment == 2 and plan2.plan_id > plan.plan_id
    np.testing.assert_allclose(requests[-1][1], [2.0, 2.0])
    dut.GetInputPort("base_pose").FixValue(ctx, [2.0, 1.9, 0.0])
    dut.GetInputPort("progress").FixValue(ctx, Progress(done_plan_id=plan2.plan_id, captures_requested=12))
    dut.GetInputPort("risk").FixValue(ctx, _snapshot(12))
    dut.ExecuteForcedEvents(ctx)
    status = port("status")
    assert status.state == SupervisorPhase.GOAL_REACHED and status.terminal and status.plans == 2


def test_local_planner_reports_unreachable_with_no_reachable_frontier():
    deltas = []

    def plan_fn(start, goal, risk, delta, margin):
        deltas.append((delta, margin))
        return LocalPlanResult(ok=False, reason="no safe cell within delta of the goal")

    dut, ctx, _, planning = _planner(plan_fn)
    dut.GetInputPort("base_pose").FixValue(ctx, [0.0, 0.0, 0.0])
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
    assert status.state == SupervisorPhase.UNREACHABLE and "no safe cell" in status.reason
    assert "no reachable frontier" in status.reason
    assert status.explorations == planning.max_explore_retries  # looks that refine the map
    g = planning.proxy_radius_growth
    np.testing.assert_allclose([d for d, _ in deltas], [planning.proxy_radius * g**i for i in range(3)])
    assert dut.GetOutputPort("plan").Eval(ctx).kind == PlanKind.LOOK


def test_nbv_selector_answers_requests_on_a_fresh_map():
    calls = []

    def nbv_fn(handle, plan, k, risk, nominal):
        calls.append((k, nominal))
        return 0.1 * (k + 1), 2.0, 1.0

    dut = NbvSelector(nbv_fn=nbv_fn, period=0.1)
    ctx = dut.CreateDefaultContext()
    plan = PlanSnapshot(plan_id=7, kind=PlanKind.PATH, path=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    handle = MapHandle(FakeCore(), None)
    handle.capture_count = 2
    dut.GetInputPort("map").FixValue(ctx, handle)
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("risk").FixValue(ctx, None)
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
    plan8 = PlanSnapshot(plan_id=8, kind=PlanKind.PATH, path=np.array([[2.0, 0.0], [3.0, 0.0]]))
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
    plan = PlanSnapshot(plan_id=3, kind=PlanKind.PATH, path=np.array([[0.0, 0.0], [1.0, 0.0]]))
    handle = MapHandle(FakeCore(), None)
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("nbv_yaws").FixValue(ctx, None)
    dut.GetInputPort("map").FixValue(ctx, handle)
    pose = lambda: dut.GetOutputPort("base_pose").Eval(ctx)
    progress = lambda: dut.GetOutputPort("progress").Eval(ctx)
    dut.ExecuteForcedEvents(ctx)  # adopt the plan
    dut.ExecuteForcedEvents(ctx)  # at r^0 already: ask for its view
    assert progress().mode == BaseMode.WAIT_NBV and progress().nbv_request == (3, 0, 0)
    yaws = np.array([0.25, np.nan])
    dut.GetInputPort("nbv_yaws").FixValue(ctx, NbvYaws(3, yaws, yaws, yaws))
    for _ in range(4):  # take the yaw, then 0.25 rad at 1 rad/s: 3 ticks
        dut.ExecuteForcedEvents(ctx)
    assert pose()[2] == pytest.approx(0.25)
    assert dut.GetOutputPort("capture_request").Eval(ctx)[0] == 1.0
    assert progress().mode == BaseMode.WAIT_CAPTURE
    dut.ExecuteForcedEvents(ctx)
    assert progress().mode == BaseMode.WAIT_CAPTURE  # until the map has the capture
    handle.capture_count = 1
    dut.ExecuteForcedEvents(ctx)
    assert progress().mode == BaseMode.DRIVE
    dut.ExecuteForcedEvents(ctx)
    np.testing.assert_allclose(pose()[:2], [0.05, 0.0])  # speed × dt along the path
    assert pose()[2] == pytest.approx(0.15)  # turning toward the heading at yaw_rate
    for _ in range(20):
        dut.ExecuteForcedEvents(ctx)
    np.testing.assert_allclose(pose()[:2], [1.0, 0.0])
    assert progress().mode == BaseMode.WAIT_NBV and progress().nbv_request == (3, 1, 1)
    yaws = np.array([0.25, -0.5])
    dut.GetInputPort("nbv_yaws").FixValue(ctx, NbvYaws(3, yaws, yaws, yaws))
    for _ in range(8):
        dut.ExecuteForcedEvents(ctx)
    assert pose()[2] == pytest.approx(-0.5)
    handle.capture_count = 2
    dut.ExecuteForcedEvents(ctx)
    assert progress().done_plan_id == 3 and progress().mode == BaseMode.IDLE
