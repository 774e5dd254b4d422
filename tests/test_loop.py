"""Closed-loop runs of Algorithm 1 on the tiny room (real mapping, risk field, observed space,
planning and, in the first test, NBV) at test-speed settings (80x60 camera, few iterations).

The reference's straight line runs through a crate, so the ground-truth shortest path grazes
it; the executed path must keep the robot radius from every true surface (exact triangle
distances from groundtruth.py), reach the goal, and be longer but safer than the shortest path.
"""

import json
import os

import numpy as np
import pytest

from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.run import run_scenario


def _fast(scenario, nbv: bool = False):
    """Test-speed settings (the loop's logic is unchanged): a 80x60 camera, few mapping
    iterations, few look-around views; NBV, when on, with one cheap ascent."""
    scenario.camera.width, scenario.camera.height = 80, 60
    scenario.mapping.iterations_per_keyframe = 4
    scenario.mapping.window = 2
    scenario.mapping.seed_stride = 2
    scenario.loop.seed_views = 3
    scenario.planning.waypoint_spacing = 1.0
    scenario.nbv.enabled = nbv
    scenario.nbv.seeds, scenario.nbv.refine_top, scenario.nbv.max_iterations = 1, 1, 1
    return scenario


# Start and goal level with the crate's middle: the straight line runs through the crate, so the
# ground-truth shortest path hugs its corners at exactly the robot radius.
CUTS_CLOSE = [[0.6, 1.6], [2.0, 1.3], [3.4, 1.6]]


@pytest.mark.slow
def test_closed_loop_reaches_goal_safely(tmp_path):
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"), nbv=True)
    sc.reference_waypoints = CUTS_CLOSE
    m = run_scenario(sc, tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["state"] == "goal_reached" and status["finished"], status
    assert m["goal_reached"] is True
    assert m["collisions"] == 0 and m["min_clearance_m"] > sc.robot.radius
    # Safer than the ground-truth shortest path on the same final map and the same truth.
    assert m["safety_avar_mean_m"] > m["shortest_safety_avar_mean_m"]
    assert m["safety_avar_min_m"] > m["shortest_safety_avar_min_m"]
    assert m["min_clearance_m"] > m["shortest_min_clearance_m"]
    # Longer than the shortest path, which is the grid path shortcut to an any-angle path (so
    # both are any-angle polylines; the 8-connected grid path itself is longer still).
    assert m["shortest_path_length_m"] < m["shortest_grid_path_length_m"]
    assert m["path_length_m"] > m["shortest_path_length_m"]
    # NBV ran at every local waypoint of the path plans, never worse than the nominal view (the
    # best view scored, the nominal one among them) and better than it at some waypoint.
    assert m["nbv_views"] >= 2 and len(m["eig_optimized"]) == m["nbv_views"]
    eig_opt, eig_nom = np.asarray(m["eig_optimized"]), np.asarray(m["eig_nominal"])
    assert np.all(eig_opt >= eig_nom) and np.any(eig_opt > eig_nom * (1 + 1e-6))
    assert m["eig_gain_pct"] is not None and m["eig_gain_pct"] > 0
    assert (tmp_path / "eig.png").is_file() and (tmp_path / "nbv.csv").is_file()
    for name in ("metrics.json", "executed_path.csv", "executed_path.npy", "map.ply",
                 "topdown.png", "risk.png", "scenario.yaml"):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("goal_reached", "collisions", "min_clearance_m", "path_length_m",
                "shortest_path_length_m", "safety_avar_mean_m", "shortest_safety_avar_mean_m",
                "wall_time_s", "timings"):
        assert key in saved, key
    for stage, t in saved["timings"].items():  # each stage's slowest call bounds its mean
        assert t["mean_s"] <= t["max_s"] + 1e-4 and t["max_s"] <= t["total_s"] + 1e-4, stage
    assert saved["timings"]["nbv"]["calls"] == m["nbv_views"]
    path = np.load(tmp_path / "executed_path.npy")
    assert np.linalg.norm(path[-1, 1:3] - np.asarray(CUTS_CLOSE[-1])) <= sc.loop.goal_tolerance


@pytest.mark.slow
def test_the_coverage_objective_with_the_forward_view_reaches_the_goal(tmp_path):
    """nbv.objective fisher_coverage with loop.capture_forward through the whole loop: the goal,
    no collision, and a forward keyframe besides the NBV's at each waypoint where it looked away
    from the path."""
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"), nbv=True)
    sc.reference_waypoints = CUTS_CLOSE
    sc.nbv.objective, sc.loop.capture_forward = "fisher_coverage", True
    m = run_scenario(sc, tmp_path, progress=False)
    assert m["goal_reached"] is True and m["collisions"] == 0
    rows = np.genfromtxt(tmp_path / "nbv.csv", delimiter=",", names=True)
    away = np.abs(np.angle(np.exp(1j * (rows["yaw_rad"] - rows["nominal_yaw_rad"])))) > sc.loop.yaw_tolerance
    kinds = np.genfromtxt(tmp_path / "keyframes.csv", delimiter=",", names=True, dtype=None,
                          encoding="utf-8")["kind"]
    assert away.sum() >= 1
    assert (kinds == "waypoint").sum() == m["nbv_views"] and (kinds == "forward").sum() == away.sum()


@pytest.mark.slow
def test_unreachable_goal_ends_with_status_and_report(tmp_path):
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    # The goal is free, but no cell within the proxy radius of it is safe at this gamma.
    sc.reference_waypoints = [[0.6, 1.0], [3.4, 1.6]]
    sc.planning.gamma = 0.8
    sc.loop.explore_views = 2
    sc.loop.max_explorations = 2  # a short run: two explorations, then the named budget stops it
    env = os.environ.get("DRAKE_ALLOW_NETWORK")
    m = run_scenario(sc, tmp_path, progress=False, meshcat=True)  # also the Meshcat recording
    assert os.environ.get("DRAKE_ALLOW_NETWORK") == env  # allowed for Meshcat only while starting
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["outputs"]["meshcat_html"]["frames"] >= 2, status["outputs"]
    assert (tmp_path / "meshcat.html").stat().st_size > 100_000
    assert status["state"] == "unreachable" and "waypoint 1" in status["reason"]
    assert status["finished"] and m["goal_reached"] is False and m["collisions"] == 0
    for name in ("metrics.json", "executed_path.csv", "map.ply", "topdown.png"):
        assert (tmp_path / name).is_file(), name


def test_a_dense_zig_zag_reference_is_thinned_and_reaches_the_goal(tmp_path):
    """1000 waypoints zig-zagging 0.1 m apart along the tiny room's start-goal line: the ones
    closer than the supervisor resolves are dropped (supervisor.thin_reference), where pursuing
    each ended the run unreachable at one beside the crate."""
    sc = load_scenario(SCENARIOS_DIR / "tiny_room.yaml")
    sc.camera.width, sc.camera.height, sc.nbv.enabled = 64, 48, False
    x = np.linspace(0.6, 3.4, 1000)
    y = 1.0 + 0.6 * (x - 0.6) / 2.8 + np.where(np.arange(1000) % 2, 0.05, -0.05)
    y[0], y[-1] = 1.0, 1.6
    sc.reference_waypoints = np.column_stack([x, y]).round(4).tolist()
    m = run_scenario(sc, tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert m["status"] == "goal_reached" and m["collisions"] == 0, status["reason"]
    assert status["num_waypoints"] == 3 and status["segment"] == 2


def test_a_signal_that_compiled_code_hands_back_wrapped_is_an_interrupt(tmp_path, monkeypatch):
    """A SIGTERM landing while a numba kernel returns comes back as "SystemError: ... returned a
    result with an exception set" caused by the interrupt: the run ends interrupted (exit 130
    at the command line), with its report, not failed."""
    from drake_riskview import composite_cpu
    from drake_riskview.interrupts import Interrupted

    calls = []
    forward = composite_cpu.composite_forward

    def wrapped(*args, **kwargs):
        calls.append(1)
        if len(calls) == 30:  # mid-run
            try:
                raise Interrupted("SIGTERM")
            except Interrupted as e:
                raise SystemError("CPUDispatcher returned a result with an exception set") from e
        return forward(*args, **kwargs)

    monkeypatch.setattr(composite_cpu, "composite_forward", wrapped)
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    m = run_scenario(sc, tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert len(calls) >= 30
    assert status["state"] == "interrupted" and status["reason"] == "stopped by SIGTERM", status
    assert m["status"] == "interrupted" and (tmp_path / "map.ply").is_file()


@pytest.mark.slow
def test_a_user_built_diagram_through_add_riskview_systems_reaches_the_goal_and_stops_there():
    """The five loop systems in the caller's own DiagramBuilder (scene, robot and default cores
    added by the helper), with only the ports the caller exports; the helper sets the
    scenario's torch threads and `stop_at_terminal` ends the simulation at the goal: the tiny
    room to the goal, and not a control step further."""
    import torch
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from drake_riskview.protocol import SupervisorPhase
    from drake_riskview.systems import add_riskview_systems, stop_at_terminal

    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    sc.loop.torch_threads = 1
    torch.set_num_threads(2)
    builder = DiagramBuilder()
    loop = add_riskview_systems(builder, sc)
    assert torch.get_num_threads() == 1 and loop.torch_threads_before == 2
    builder.ExportOutput(loop.controller.get_base_pose_output_port(), "pose")
    diagram = builder.Build()
    sim = Simulator(diagram)
    seen = []  # (time, phase) at every step the monitor saw
    monitor = stop_at_terminal(sim, loop, on_step=lambda c, st: seen.append((c.get_time(), st.state)))
    sim.AdvanceTo(sc.loop.max_sim_time)
    ctx = sim.get_context()
    st = monitor.status(ctx)
    assert st.state == SupervisorPhase.GOAL_REACHED, st.reason
    assert not monitor.wall_budget_hit and ctx.get_time() < sc.loop.max_sim_time
    pose = diagram.GetOutputPort("pose").Eval(ctx)
    goal = np.asarray(sc.reference_waypoints[-1])
    assert np.linalg.norm(pose[:2] - goal) <= sc.loop.goal_tolerance
    # It stopped at the first step that saw the goal reached: every step before was running.
    assert seen[-1] == (ctx.get_time(), SupervisorPhase.GOAL_REACHED)
    assert all(phase == SupervisorPhase.RUNNING for _, phase in seen[:-1]) and len(seen) > 10


def test_stop_at_terminal_stops_at_the_wall_time_budget():
    """A wall-time budget already spent stops the simulation at its first step, not at the
    simulated-time budget, and says so (`wall_budget_hit`)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from drake_riskview.systems import add_riskview_systems, stop_at_terminal

    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    builder = DiagramBuilder()
    loop = add_riskview_systems(builder, sc)
    sim = Simulator(builder.Build())
    seen = []
    monitor = stop_at_terminal(sim, loop.planner, wall_budget_s=1e-6, t_start=0.0,
                               on_step=lambda ctx, st: seen.append(st.state))
    sim.AdvanceTo(sc.loop.max_sim_time)
    assert monitor.wall_budget_hit and seen
    assert sim.get_context().get_time() <= sc.loop.control_period
    assert not monitor.status(sim.get_context()).terminal


def _run_diagram(sc, record):
    """The tiny-room loop in a user-built Diagram with the default cores, every risk update's
    snapshot appended to `record`; -> the logged base poses [T, 4] (time, x, y, yaw)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from drake_riskview.cores import default_cores
    from drake_riskview.robot import X_BC_from_config, pinhole_from_config
    from drake_riskview.scenes import scene_geometry
    from drake_riskview.systems import add_riskview_systems, stop_at_terminal

    geometry = scene_geometry(sc)
    cores = default_cores(sc, geometry.bounds_min, geometry.bounds_max,
                          camera=pinhole_from_config(sc.camera), X_BC=X_BC_from_config(sc.camera))
    compute = cores.compute_risk

    def recorded(*args):
        record.append(compute(*args))
        return record[-1]

    cores.compute_risk = recorded
    builder = DiagramBuilder()
    loop = add_riskview_systems(builder, sc, cores=cores)
    logger = LogVectorOutput(loop.controller.get_base_pose_output_port(), builder, sc.loop.control_period)
    diagram = builder.Build()
    sim = Simulator(diagram)
    stop_at_terminal(sim, loop)
    sim.AdvanceTo(sc.loop.max_sim_time)
    log = logger.FindLog(sim.get_context())
    return np.column_stack([log.sample_times(), log.data().T])


@pytest.mark.slow
def test_same_inputs_give_the_same_executed_path_and_risk_updates_stay_local():
    """No decision of the loop reads the wall clock: two runs of the tiny room (NBV on) give
    the executed path bit for bit. Every risk update evaluates at most the vertices of its
    region's box (the local region plus margin), and the snapshot is that box, not the scene."""
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"), nbv=True)
    first, second = [], []
    a, b = _run_diagram(sc, first), _run_diagram(sc, second)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert len(first) == len(second) >= 2
    for snap in first:
        assert snap.region is not None and snap.local is not None
        layers = snap.local.grid3.shape[2]  # the body layers
        h = snap.grid.spacing
        extent = np.asarray(snap.region.upper) - np.asarray(snap.region.lower)
        box_vertices = np.prod(np.floor(extent / h + 1e-9) + 1) * layers
        assert snap.evaluated <= box_vertices
        assert np.all(np.asarray(snap.grid.shape) <= np.floor(extent / h + 1e-9) + 1)
    assert [s.evaluated for s in first] == [s.evaluated for s in second]
