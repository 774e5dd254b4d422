"""The main job: build Algorithm 1's Diagram for a scenario, simulate it, keep status.json current,
and hand one `report.RunResult` to the report (report.py lists the output folder).

`run_scenario(scenario, out_dir)` locks the output folder (runfolder.py: one run per folder, the
previous run archived), simulates until the supervisor reaches a terminal phase (goal reached /
unreachable), the simulated-time or wall-time budget runs out, or SIGINT / SIGTERM arrives
(interrupts.py), and then ALWAYS writes a consistent output folder. status.json (written first,
updated every few seconds with a heartbeat) says how far it got: state, reason, reference
waypoint reached, sim / wall time, which outputs were written (and why any failed), the exit
code.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from drake_riskview import interrupts
from drake_riskview.atomic import write_text
from drake_riskview.config import Scenario, dump_scenario
from drake_riskview.errors import SceneError
from drake_riskview.protocol import RunState, StageTimer
from drake_riskview.report import RunResult, write_report
from drake_riskview.runfolder import (
    RunFolder,
    initial_status,
    open_run_folder,
    record_failure,
    write_status,
)

STATUS_WRITE_PERIOD_S = 5.0  # wall-clock seconds between status.json updates while running


def _start_meshcat(port: int | None):
    from drake_riskview import viz

    return viz.start_meshcat(viz.DEFAULT_MESHCAT_PORT if port is None else port)


def _check_waypoints_free(scenario: Scenario, geometry) -> None:
    """Raise SceneError (groundtruth.check_scenario's message) when the start or the goal lies
    inside an obstacle (or within the robot radius of one): a broken scenario, not a run.
    An obstacle-free goal that the loop cannot reach safely ends as "unreachable" instead."""
    from drake_riskview import groundtruth as G

    gt = G.GroundTruth.from_geometry(geometry)
    ends = np.asarray([scenario.reference_waypoints[0], scenario.reference_waypoints[-1]], float)
    if np.any(G.body_clearance_fn(gt, scenario)(ends[:, :2]) <= scenario.robot.radius):
        G.scenario_ground_truth(scenario, gt)  # raises SceneError with the full message
        raise SceneError(f"start or goal {ends.tolist()} is within the robot radius "
                         f"{scenario.robot.radius} m of an obstacle; move it into free space")


def _simulate(sim, parts, scenario: Scenario, out: Path, status: dict, *, t_start: float,
              wall_budget: float, progress: bool) -> None:
    """Run `sim` until a terminal status or a budget; fill status."""
    from pydrake.systems.framework import EventStatus

    from drake_riskview.console import ProgressBar

    status_port = parts.systems.planner.get_status_output_port()
    bar = ProgressBar(len(scenario.reference_waypoints) - 1, desc="waypoints", unit="wp",
                      enabled=progress)
    last_write = [time.perf_counter()]

    def monitor(root_context):
        st = status_port.Eval(parts.systems.planner.GetMyContextFromRoot(root_context))
        bar.advance_to(st.segment - 1, f"t={root_context.get_time():.1f}s plans={st.plans}")
        now = time.perf_counter()
        status.update(segment=int(st.segment) - 1, sim_time_s=root_context.get_time(),
                      wall_time_s=now - t_start)
        if now - last_write[0] > STATUS_WRITE_PERIOD_S:
            last_write[0] = now
            write_status(out, status)
        if st.terminal:
            return EventStatus.ReachedTermination(parts.diagram, st.state.value)
        if wall_budget and now - t_start > wall_budget:
            status["budget"] = "wall_time"
            return EventStatus.ReachedTermination(parts.diagram, "wall-time budget")
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    try:
        sim.Initialize()
        t0 = time.perf_counter()
        sim.AdvanceTo(scenario.loop.max_sim_time)
        parts.systems.timer.add("simulate", time.perf_counter() - t0)
    finally:
        bar.close()
    st = status_port.Eval(parts.systems.planner.GetMyContextFromRoot(sim.get_context()))
    if st.terminal:
        _set_state(status, RunState(st.state.value), st.reason)
    elif status.get("budget") == "wall_time":
        _set_state(status, RunState.BUDGET_EXHAUSTED, f"wall-time budget of {wall_budget} s used up")
    else:
        _set_state(status, RunState.BUDGET_EXHAUSTED,
                   f"simulated time reached loop.max_sim_time = {scenario.loop.max_sim_time} s")


def _set_state(status: dict, state: RunState, reason: str) -> None:
    status["state"], status["reason"] = state.value, reason


def _read_result(result: RunResult, parts, sim) -> None:
    """Read the executed path, the map, the supervisor's state and the NBV records from the
    finished simulation into `result` (once; the report reads nothing else from Drake)."""
    s = parts.systems
    ctx = sim.get_context()
    log = parts.pose_logger.FindLog(ctx)
    if log.num_samples():
        result.executed = np.column_stack([log.sample_times(), log.data().T])
    result.handle = s.mapper.handle(s.mapper.GetMyContextFromRoot(ctx))
    result.supervisor = s.planner.planner_state(s.planner.GetMyContextFromRoot(ctx))
    result.nbv_records = s.nbv.history(s.nbv.GetMyContextFromRoot(ctx))
    result.sim_time_s = float(ctx.get_time())


def _build(result: RunResult, cores, geometry):
    """Parse the scene (unless given), check the start and goal, build the cores (unless given),
    the live view and the Diagram; -> (LoopDiagram, Simulator)."""
    from pydrake.systems.analysis import Simulator

    from drake_riskview.cores import default_cores
    from drake_riskview.robot import X_BC_from_config, pinhole_from_config
    from drake_riskview.scenes import scene_geometry
    from drake_riskview.systems.builder import build_loop_diagram
    from drake_riskview.viz import LiveDrawer

    scenario, timer = result.scenario, result.timer
    t0 = time.perf_counter()
    result.geometry = geometry if geometry is not None else scene_geometry(scenario)
    timer.add("build_scene_geometry", time.perf_counter() - t0)
    _check_waypoints_free(scenario, result.geometry)
    t0 = time.perf_counter()
    camera, X_BC = pinhole_from_config(scenario.camera), X_BC_from_config(scenario.camera)
    if cores is None:
        cores = default_cores(scenario, result.geometry.bounds_min, result.geometry.bounds_max,
                              camera=camera, X_BC=X_BC)
    if result.meshcat is not None:
        result.drawer = LiveDrawer(scenario, camera, X_BC, result.meshcat,
                                   bounds=(result.geometry.bounds_min, result.geometry.bounds_max))
    parts = build_loop_diagram(scenario, cores, meshcat=result.meshcat, timer=timer,
                               draw_fn=result.drawer, draw_period=scenario.loop.draw_period)
    sim = Simulator(parts.diagram)
    timer.add("build_diagram", time.perf_counter() - t0)
    return parts, sim


def run_scenario(scenario: Scenario, out_dir, *, meshcat: bool = False, progress: bool = True,
                 cores=None, geometry=None, max_wall_time: float | None = None,
                 graphviz=None, meshcat_port: int | None = None) -> dict:
    """Run Algorithm 1 on `scenario`, write the report into `out_dir`, return the metrics.

    `out_dir` is a folder (locked and cleared for this run by runfolder.open_run_folder, which
    raises RunFolderError when another run holds it) or a `RunFolder` the caller opened.
    Never raises for ordinary outcomes (unreachable goal, budget exhausted, SIGINT / SIGTERM, a
    failing stage, a failed write): the returned metrics (``status``, ``exit_code``,
    ``write_failures``) and status.json say what happened. `cores` overrides the algorithm
    cores (tests, the benchmark); `geometry` the scene's `SceneGeometry` when the caller has
    parsed it already; `max_wall_time` overrides ``scenario.loop.max_wall_time``; `graphviz` a
    file for the Diagram's Graphviz text; `meshcat_port` the live view's port (None:
    `viz.DEFAULT_MESHCAT_PORT`; taken: a free one).
    """
    if isinstance(out_dir, RunFolder):
        return _run_in(scenario, out_dir.path, meshcat=meshcat, progress=progress, cores=cores,
                       geometry=geometry, max_wall_time=max_wall_time, graphviz=graphviz,
                       meshcat_port=meshcat_port)
    with open_run_folder(out_dir) as folder:
        return _run_in(scenario, folder.path, meshcat=meshcat, progress=progress, cores=cores,
                       geometry=geometry, max_wall_time=max_wall_time, graphviz=graphviz,
                       meshcat_port=meshcat_port)


def _run_in(scenario: Scenario, out: Path, *, meshcat, progress, cores, geometry, max_wall_time,
            graphviz, meshcat_port) -> dict:
    """run_scenario inside its locked folder `out`."""
    ref0 = np.asarray(scenario.reference_waypoints[0], float)
    result = RunResult(
        scenario=scenario, timer=StageTimer(), t_start=time.perf_counter(),
        cpu_start=time.process_time(), executed=np.array([[0.0, ref0[0], ref0[1], scenario.start_yaw]]),
        status=initial_status(scenario.name, out, segment=0, sim_time_s=0.0, wall_time_s=0.0,
                              num_waypoints=len(scenario.reference_waypoints)))
    status = result.status
    wall_budget = scenario.loop.max_wall_time if max_wall_time is None else max_wall_time
    threads_before = _set_torch_threads(scenario.loop.torch_threads)
    parts = sim = None
    try:
        write_status(out, status)
        write_text(out / "scenario.yaml", dump_scenario(scenario))
        result.meshcat = _start_meshcat(meshcat_port) if meshcat else None
        parts, sim = _build(result, cores, geometry)
        if graphviz:
            write_text(graphviz, parts.diagram.GetGraphvizString())
        status["state"] = RunState.RUNNING.value
        write_status(out, status)
        _simulate(sim, parts, scenario, out, status, t_start=result.t_start,
                  wall_budget=wall_budget, progress=progress)
    except KeyboardInterrupt as e:
        _set_state(status, RunState.INTERRUPTED, interrupts.describe(e))
    except Exception as e:  # a bad scene, a failing stage or a failed write still leaves a report
        record_failure(status, e, setup=sim is None)
    try:
        if sim is not None:  # whatever the simulation got to, also after an interrupt or a failure
            _read_result(result, parts, sim)
        return write_report(result, out)
    finally:
        _set_torch_threads(threads_before)


def _set_torch_threads(n: int | None) -> int | None:
    """Set torch's intra-op thread count to n (> 0); return the previous count (None: unchanged)."""
    if not n or n <= 0:
        return None
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    return before
