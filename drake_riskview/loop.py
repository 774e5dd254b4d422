"""Algorithm 1 as a simulation: build the loop's Diagram for a scenario, simulate it while
keeping status.json current, and read what the run left (the executed path, the map, the
supervisor's state, the NBV decisions) into one `RunResult` for the report.

`run_loop` simulates until the supervisor reaches a terminal phase (goal reached /
unreachable), the simulated-time or wall-time budget runs out, or SIGINT / SIGTERM arrives
(interrupts.py); it never raises for those or for a failing stage: the run's `RunStatus` says
how far it got (state, reason, reference waypoint reached, sim / wall time). run.py wraps it
with the run folder and the report.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drake_riskview import groundtruth as G
from drake_riskview import interrupts, viz
from drake_riskview.atomic import write_text
from drake_riskview.config import Scenario, dump_scenario
from drake_riskview.console import ProgressBar
from drake_riskview.cores import LoopCores, default_cores
from drake_riskview.errors import OutputWriteError, RiskviewError
from drake_riskview.protocol import CaptureRecord, MapHandle, NbvRecord, StageTimer
from drake_riskview.robot import X_BC_from_config, pinhole_from_config
from drake_riskview.runfolder import record_failure, write_status
from drake_riskview.scenes import SceneGeometry, scene_geometry
from drake_riskview.status import Budget, RunState, RunStatus
from drake_riskview.supervisor import SupervisorState, planner_reference, reference_resolution

if TYPE_CHECKING:
    from pydrake.geometry import Meshcat

log = logging.getLogger("drake_riskview")

STATUS_WRITE_PERIOD_S = 5.0  # wall-clock seconds between status.json updates while running


@dataclass
class RunResult:
    """Everything the report reads from a finished (or stopped) run.

    executed: [T, 4] t (s), x, y (metres), yaw (radians) of the base, its true pose; estimated:
    the same rows for the base's pose estimate (None when the odometry is exact); handle: the
    final map (None when the loop never started); supervisor: the planner's final state; nbv_records:
    every NBV decision; captures: every capture request of the base (`CaptureRecord`, the
    report's keyframes.csv); geometry: the scene's geometry (None when it failed); status: the
    run's status, updated by the report."""

    scenario: Scenario
    status: RunStatus
    executed: np.ndarray
    timer: StageTimer
    t_start: float  # perf_counter() at the start of the run
    cpu_start: float  # process_time() at the start of the run
    handle: MapHandle | None = None
    supervisor: SupervisorState | None = None
    nbv_records: tuple[NbvRecord, ...] = ()
    geometry: SceneGeometry | None = None
    sim_time_s: float = 0.0
    drawer: viz.LiveDrawer | None = None
    meshcat: Meshcat | None = None
    estimated: np.ndarray | None = None
    captures: tuple[CaptureRecord, ...] = ()

    @property
    def gmap(self):
        return None if self.handle is None or self.handle.is_placeholder else self.handle.gmap


def new_result(scenario: Scenario, out: Path) -> RunResult:
    """The `RunResult` of a run that is about to start in `out` (state "starting")."""
    ref0 = np.asarray(scenario.reference_waypoints[0], float)
    return RunResult(
        scenario=scenario, timer=StageTimer(), t_start=time.perf_counter(),
        cpu_start=time.process_time(), executed=np.array([[0.0, ref0[0], ref0[1], scenario.start_yaw]]),
        status=RunStatus(scenario=scenario.name, out_dir=str(out),
                         num_waypoints=_pursued_waypoints(scenario)))


def _pursued_waypoints(scenario: Scenario) -> int:
    """How many reference waypoints the supervisor pursues (`supervisor.planner_reference`);
    logs the ones it drops as closer than it can resolve."""
    given, pursued = len(scenario.reference_waypoints), len(planner_reference(scenario))
    if pursued < given:
        log.info("reference path: %d of its %d waypoints lie closer than %.2f m to the one kept before "
                 "them (max(planning.proxy_radius, loop.goal_tolerance + sqrt(2) risk.grid_spacing): "
                 "the planner cannot resolve them); pursuing the other %d", given - pursued, given,
                 reference_resolution(scenario.loop, scenario.planning, scenario.risk.grid_spacing), pursued)
    return pursued


def _live_meshcat(meshcat, port: int | None):
    """The run's Meshcat: None for False, a new server for True (on `port`, default
    `viz.DEFAULT_MESHCAT_PORT`), else the caller's own Meshcat (it serves on after the run)."""
    if meshcat is True:
        return viz.start_meshcat(viz.DEFAULT_MESHCAT_PORT if port is None else port)
    return meshcat or None


def checked_geometry(scenario: Scenario) -> SceneGeometry | None:
    """The scene's geometry with the start and goal checked (groundtruth.scenario_ends_free), for
    a caller that validates a scenario before it takes the run folder: a RiskviewError (a scene
    file that cannot be read, a start or goal inside an obstacle) is bad input raised before
    anything is written. Any other failure gives None: the run parses the scene again and
    reports that stage as failed."""
    try:
        geometry = scene_geometry(scenario)
    except RiskviewError:
        raise
    except Exception:
        return None
    G.scenario_ends_free(scenario, G.GroundTruth.from_geometry(geometry))
    return geometry


def _simulate(sim, parts, scenario: Scenario, out: Path, status: RunStatus, *, t_start: float,
              wall_budget: float, progress: bool) -> None:
    """Run `sim` until a terminal status or a budget (`systems.stop_at_terminal`); fill status."""
    from drake_riskview.systems.monitor import stop_at_terminal

    bar = ProgressBar(status.num_waypoints - 1, desc="waypoints", unit="wp",
                      enabled=progress)
    last_write = [time.perf_counter()]

    def on_step(root_context, st) -> None:
        bar.advance_to(st.segment - 1, f"t={root_context.get_time():.1f}s plans={st.plans}")
        now = time.perf_counter()
        status.segment, status.sim_time_s = int(st.segment) - 1, root_context.get_time()
        status.wall_time_s = now - t_start
        if now - last_write[0] > STATUS_WRITE_PERIOD_S:
            last_write[0] = now
            write_status(out, status)

    monitor = stop_at_terminal(sim, parts.systems, wall_budget_s=wall_budget, t_start=t_start,
                               on_step=on_step)
    try:
        sim.Initialize()
        t0 = time.perf_counter()
        sim.AdvanceTo(scenario.loop.max_sim_time)
        parts.systems.timer.add("simulate", time.perf_counter() - t0)
    finally:
        bar.close()
    st = monitor.status(sim.get_context())
    if st.terminal:
        status.set_state(RunState(st.state.value), st.reason)
    elif monitor.wall_budget_hit:
        status.budget = Budget.WALL_TIME
        status.set_state(RunState.BUDGET_EXHAUSTED, f"wall-time budget of {wall_budget} s used up")
    else:
        status.budget = Budget.SIM_TIME
        status.set_state(RunState.BUDGET_EXHAUSTED,
                         f"simulated time reached loop.max_sim_time = {scenario.loop.max_sim_time} s")


def _read_result(result: RunResult, parts, sim) -> None:
    """Read the executed path, the map, the supervisor's state, the NBV records and the capture
    requests from the finished simulation into `result` (once; the report reads nothing else
    from Drake)."""
    s = parts.systems
    ctx = sim.get_context()
    log = parts.pose_logger.FindLog(ctx)
    if log.num_samples():
        result.executed = np.column_stack([log.sample_times(), log.data().T])
    if parts.estimate_logger is not None:
        est = parts.estimate_logger.FindLog(ctx)
        result.estimated = np.column_stack([est.sample_times(), est.data().T])
    result.handle = s.mapper.handle(s.mapper.GetMyContextFromRoot(ctx))
    result.supervisor = s.planner.planner_state(s.planner.GetMyContextFromRoot(ctx))
    result.nbv_records = s.nbv.history(s.nbv.GetMyContextFromRoot(ctx))
    result.captures = s.controller.controller_state(s.controller.GetMyContextFromRoot(ctx)).capture_log
    result.sim_time_s = float(ctx.get_time())


def _build(result: RunResult, cores, geometry):
    """Parse the scene (unless given), check the start and goal, build the cores (unless given),
    the live view and the Diagram; -> (LoopDiagram, Simulator)."""
    from pydrake.systems.analysis import Simulator

    from drake_riskview.systems.builder import build_loop_diagram

    scenario, timer = result.scenario, result.timer
    t0 = time.perf_counter()
    result.geometry = geometry if geometry is not None else scene_geometry(scenario)
    timer.add("build_scene_geometry", time.perf_counter() - t0)
    # A start or goal inside an obstacle is a broken scenario, not a run; an obstacle-free goal
    # that the loop cannot reach safely ends as "unreachable" instead.
    G.scenario_ends_free(scenario, G.GroundTruth.from_geometry(result.geometry))
    t0 = time.perf_counter()
    camera, X_BC = pinhole_from_config(scenario.camera), X_BC_from_config(scenario.camera)
    if cores is None:
        cores = default_cores(scenario, result.geometry.bounds_min, result.geometry.bounds_max,
                              camera=camera, X_BC=X_BC)
    if result.meshcat is not None:
        result.drawer = viz.LiveDrawer(scenario, camera, X_BC, result.meshcat,
                                       bounds=result.geometry.box)
    parts = build_loop_diagram(scenario, cores, meshcat=result.meshcat, timer=timer,
                               draw_fn=result.drawer, draw_period=scenario.loop.draw_period)
    sim = Simulator(parts.diagram)
    timer.add("build_diagram", time.perf_counter() - t0)
    return parts, sim


def run_loop(result: RunResult, out: Path, *, cores: LoopCores | None = None,
             geometry: SceneGeometry | None = None, meshcat: bool | Meshcat = False,
             meshcat_port: int | None = None, graphviz=None, wall_budget: float = 0.0,
             progress: bool = True) -> None:
    """Simulate `result.scenario` with its outputs in `out` and fill `result` (see the module
    docstring); status.json is written at the start, when it runs and every few seconds.
    `meshcat`: True starts a live view (`meshcat_port`), or the caller's pydrake Meshcat."""
    status, sim = result.status, None
    try:
        write_status(out, status)
        write_text(out / "scenario.yaml", dump_scenario(result.scenario))
        result.meshcat = _live_meshcat(meshcat, meshcat_port)
        parts, sim = _build(result, cores, geometry)
        if graphviz:
            _write_graphviz(graphviz, parts.diagram, status)
        status.state = RunState.RUNNING
        write_status(out, status)
        _simulate(sim, parts, result.scenario, out, status, t_start=result.t_start,
                  wall_budget=wall_budget, progress=progress)
    except KeyboardInterrupt as e:
        status.set_state(RunState.INTERRUPTED, interrupts.describe(e))
    except Exception as e:  # a bad scene, a failing stage or a failed write still leaves a report
        record_failure(status, e, setup=sim is None)
    if sim is not None:  # whatever the simulation got to, also after an interrupt or a failure
        _read_result(result, parts, sim)


def _write_graphviz(path, diagram, status: RunStatus) -> None:
    """The Diagram's Graphviz text into the file `path`; a failed write is recorded (outputs,
    write_failures: exit code 3) and the run goes on."""
    try:
        write_text(path, diagram.GetGraphvizString())
        status.outputs["graphviz"] = str(path)
    except OutputWriteError as e:
        status.outputs["graphviz"] = f"failed: {e}"
        status.write_failures.append(str(e))
        log.warning("drake-riskview: %s; the run goes on", e)


def diagram_graphviz(scenario: Scenario) -> str:
    """The Graphviz text of the Diagram `run_loop` builds for `scenario` (the scene parsed, its
    start and goal checked, the default cores), without simulating it."""
    parts, _ = _build(new_result(scenario, Path(".")), None, None)
    return parts.diagram.GetGraphvizString()
