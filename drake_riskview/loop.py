"""The main job: run Algorithm 1 on a scenario under Drake's Simulator and write a report.

`run_scenario(scenario, out_dir)` builds the loop Diagram (systems/builder.py), simulates until
the supervisor reaches a terminal status (goal reached / unreachable), the simulated-time or
wall-time budget runs out, or the user presses Ctrl-C, and then ALWAYS writes a consistent
output folder (each file atomically):

  status.json     how far it got: state, reason, reference waypoint reached, sim/wall time,
                  which outputs were written (and why any failed); written first and updated
  metrics.json    goal_reached, collisions, min_clearance_m, path_length_m, shortest_path_...,
                  safety_avar_mean_m, shortest_safety_avar_mean_m, wall_time_s, timings, ...
  executed_path.csv / .npy   t, x, y, yaw of the base (one row per control tick)
  map.ply         the final Gaussian-splat map (standard 3DGS layout)
  topdown.png, risk.png, eig.png   figures (figures.py)
  scenario.yaml   the scenario as run
  meshcat.html    the recorded run (with meshcat=True)
"""

from __future__ import annotations

import math
import time
import traceback
from pathlib import Path

import numpy as np

from drake_riskview.atomic import atomic_path, write_json, write_text
from drake_riskview.config import Scenario, dump_scenario

TERMINAL_OK = "goal_reached"


class _Progress:
    """tqdm bar over reference waypoints (a no-op when disabled or tqdm is missing)."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc="waypoints", unit="wp", dynamic_ncols=True)
            except ImportError:
                self.bar = None
        self.n = 0

    def update(self, n: int, postfix: str = ""):
        if self.bar is not None:
            if n > self.n:
                self.bar.update(n - self.n)
            if postfix:
                self.bar.set_postfix_str(postfix, refresh=False)
        self.n = max(self.n, n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _scene_ground_truth(scenario: Scenario, geometry):
    """(clearance_fn [N,2] -> [N], occupancy (grid2, occupied), shortest path [L,2] | None,
    errors): each None where groundtruth.py cannot provide it (e.g. no path to the goal)."""
    errors = []
    clearance_fn = occupancy = shortest = None
    try:
        from drake_riskview import groundtruth as gt_mod
    except ImportError as e:
        return None, None, None, [f"groundtruth unavailable: {e}"]
    r, sc = scenario.robot, scenario.scene
    try:
        gt = gt_mod.GroundTruth.from_geometry(geometry)

        def clearance_fn(p_xy):
            return gt.body_clearance(p_xy, r.body_z_min, r.body_z_max, sc.gt_height_step)
    except Exception as e:
        return None, None, None, [f"ground truth: {type(e).__name__}: {e}"]
    try:
        sgt = gt_mod.scenario_ground_truth(scenario, gt)
        occupancy = (sgt.grid, sgt.occupied)
        shortest = np.asarray(sgt.shortest.path, float)[:, :2]
    except Exception as e:  # e.g. the goal is unreachable: still draw the occupancy
        errors.append(f"ground-truth shortest path: {type(e).__name__}: {e}")
        try:
            grid = gt_mod.grid_for_bounds(gt.bounds_min, gt.bounds_max, sc.gt_grid_spacing)
            occupancy = (grid, gt.occupancy(grid, r.radius, r.body_z_min, r.body_z_max,
                                            sc.gt_height_step))
        except Exception as e2:
            errors.append(f"ground-truth occupancy: {type(e2).__name__}: {e2}")
    return clearance_fn, occupancy, shortest, errors


def run_scenario(scenario: Scenario, out_dir, *, meshcat: bool = False, progress: bool = True,
                 cores=None, max_wall_time: float | None = None) -> dict:
    """Run Algorithm 1 on `scenario`, write the report into `out_dir`, return the metrics.

    Never raises for ordinary outcomes (unreachable goal, budget exhausted, Ctrl-C, a failing
    stage): the returned metrics and status.json say what happened. `cores` overrides the
    algorithm cores (tests); `max_wall_time` overrides ``scenario.loop.max_wall_time``.
    """
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from drake_riskview.systems.builder import build_loop_diagram
    from drake_riskview.systems.cores import default_cores
    from drake_riskview.systems.handles import StageTimer

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    status = {"state": "starting", "reason": "", "scenario": scenario.name, "out_dir": str(out),
              "segment": 0, "num_waypoints": len(scenario.reference_waypoints),
              "sim_time_s": 0.0, "wall_time_s": 0.0, "outputs": {}, "errors": []}
    write_json(out / "status.json", status)
    write_text(out / "scenario.yaml", dump_scenario(scenario))
    wall_budget = scenario.loop.max_wall_time if max_wall_time is None else max_wall_time
    timer = StageTimer()
    loop_parts = sim = None
    mc = None
    bar = _Progress(len(scenario.reference_waypoints) - 1, progress)
    try:
        t0 = time.perf_counter()
        if meshcat:
            from drake_riskview import viz

            mc = viz.start_meshcat(0)
        from drake_riskview.robot import add_robot_and_scene  # noqa: F401  (import check)
        from drake_riskview.scenes import scene_geometry

        geometry = scene_geometry(scenario)
        timer.add("build_scene_geometry", time.perf_counter() - t0)
        t0 = time.perf_counter()
        if cores is None:
            from drake_riskview.robot import X_BC_from_config, pinhole_from_config

            cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max,
                                  camera=pinhole_from_config(scenario.camera),
                                  X_BC=X_BC_from_config(scenario.camera))
        loop_parts = build_loop_diagram(scenario, cores, meshcat=mc, timer=timer)
        sim = Simulator(loop_parts.diagram)
        ctx = sim.get_mutable_context()
        timer.add("build_diagram", time.perf_counter() - t0)
        status_port = loop_parts.diagram.GetOutputPort("status")
        status["state"] = "running"
        write_json(out / "status.json", status)
        last_write = [time.perf_counter()]

        def monitor(root_context):
            st = status_port.Eval(root_context)
            bar.update(st.segment - 1, f"t={root_context.get_time():.1f}s plans={st.plans}")
            now = time.perf_counter()
            status.update(segment=int(st.segment) - 1, sim_time_s=root_context.get_time(),
                          wall_time_s=now - t_start)
            if now - last_write[0] > 5.0:
                last_write[0] = now
                write_json(out / "status.json", status)
            if st.terminal:
                return EventStatus.ReachedTermination(loop_parts.diagram, st.state)
            if wall_budget and now - t_start > wall_budget:
                status["budget"] = "wall_time"
                return EventStatus.ReachedTermination(loop_parts.diagram, "wall-time budget")
            return EventStatus.Succeeded()

        sim.set_monitor(monitor)
        sim.Initialize()
        t0 = time.perf_counter()
        sim.AdvanceTo(scenario.loop.max_sim_time)
        timer.add("simulate", time.perf_counter() - t0)
        st = status_port.Eval(ctx)
        if st.terminal:
            status["state"], status["reason"] = st.state, st.reason
        elif status.get("budget") == "wall_time":
            status["state"] = "budget_exhausted"
            status["reason"] = f"wall-time budget of {wall_budget} s used up"
        else:
            status["state"] = "budget_exhausted"
            status["reason"] = f"simulated time reached loop.max_sim_time = {scenario.loop.max_sim_time} s"
    except KeyboardInterrupt:
        status["state"], status["reason"] = "interrupted", "stopped by the user (Ctrl-C)"
    except Exception as e:  # a failing stage still leaves a report
        status["state"] = "failed"
        status["reason"] = f"{type(e).__name__}: {e}"
        status["errors"].append(traceback.format_exc())
    finally:
        bar.close()
    metrics = _write_report(scenario, out, status, loop_parts, sim, timer, mc, t_start)
    return metrics


def _try(status, name, fn):
    """Run one report step; record success or the error in status, never raise."""
    try:
        r = fn()
        status["outputs"][name] = "ok" if r is None else r
        return r
    except KeyboardInterrupt:
        status["errors"].append(f"{name}: interrupted")
    except Exception as e:
        status["outputs"][name] = f"failed: {type(e).__name__}: {e}"
        status["errors"].append(f"{name}: {traceback.format_exc()}")
    return None


def _write_report(scenario, out: Path, status, parts, sim, timer, mc, t_start) -> dict:
    """Write everything that exists; the order puts the cheap, essential files first."""
    from drake_riskview import metrics as M

    ref = np.asarray(scenario.reference_waypoints, float)[:, :2]
    ctx = sim.get_context() if sim is not None else None
    log = None
    executed = np.zeros((0, 4))
    if parts is not None and ctx is not None:
        log = parts.pose_logger.FindLog(ctx)
        if log.num_samples():
            executed = np.column_stack([log.sample_times(), log.data().T])
    if len(executed) == 0:
        executed = np.array([[0.0, ref[0, 0], ref[0, 1], scenario.start_yaw]])

    def save_path():
        with atomic_path(out / "executed_path.npy") as tmp:
            np.save(tmp, executed)
        lines = ["t_s,x_m,y_m,yaw_rad"] + [",".join(f"{v:.6f}" for v in row) for row in executed]
        write_text(out / "executed_path.csv", "\n".join(lines) + "\n")
        return {"files": ["executed_path.csv", "executed_path.npy"], "samples": len(executed)}

    _try(status, "executed_path", save_path)
    handle = parts.mapper.handle(parts.mapper.GetMyContextFromRoot(ctx)) if parts and ctx else None
    gmap = None if handle is None or handle.is_placeholder else handle.gmap

    def save_map():
        from drake_riskview.splats import save_ply

        if gmap is None:
            return "no map (no keyframe was captured)"
        save_ply(gmap, out / "map.ply")
        return {"file": "map.ply", "splats": len(gmap)}

    _try(status, "map", save_map)

    # Final risk field on the final map, ground truth, metrics.
    final = {}

    def final_risk():
        from drake_riskview.scenes import scene_geometry
        from drake_riskview.systems.cores import risk_from_map, risk_grid

        geometry = scene_geometry(scenario)
        final["geometry"] = geometry
        grid3 = risk_grid(scenario, geometry.bounds_min, geometry.bounds_max)
        if gmap is not None and len(gmap):
            final["rf"] = risk_from_map(gmap, scenario, grid3)
        return "ok"

    _try(status, "final_risk_field", final_risk)
    clearance_fn = occupancy = shortest = None
    if "geometry" in final:
        clearance_fn, occupancy, shortest, errs = _scene_ground_truth(scenario, final["geometry"])
        status["errors"].extend(errs)
    rf = final.get("rf")
    alpha_fn = None if rf is None else rf.at

    metrics = {}

    def compute_metrics():
        m = M.compare_paths(executed[:, 1:3], shortest, goal=ref[-1],
                            goal_tolerance=scenario.loop.goal_tolerance,
                            robot_radius=scenario.robot.radius, alpha_fn=alpha_fn,
                            clearance_fn=clearance_fn)
        metrics.update(m)
        return "ok"

    _try(status, "metrics", compute_metrics)
    for key in ("goal_reached", "collisions", "min_clearance_m", "path_length_m",
                "shortest_path_length_m", "safety_avar_mean_m", "shortest_safety_avar_mean_m"):
        metrics.setdefault(key, None)
    if status["state"] != TERMINAL_OK:
        metrics["goal_reached"] = bool(metrics.get("goal_reached")) and status["state"] == TERMINAL_OK
    if parts is not None and ctx is not None:
        ps = parts.planner.planner_state(parts.planner.GetMyContextFromRoot(ctx))
        metrics.update(plans=ps.plans, proxies=ps.proxies, explorations=ps.explorations,
                       segments_reached=int(ps.segment) - 1)
        status["events"] = [[round(t, 2), e] for t, e in ps.events][-200:]
    if handle is not None and not handle.is_placeholder:
        metrics["keyframes"] = handle.capture_count
        metrics["splats"] = 0 if gmap is None else len(gmap)
        timings = {**timer.as_dict(), **handle.timer.as_dict()}
    else:
        timings = timer.as_dict()
    metrics["timings"] = timings
    metrics["status"] = status["state"]
    metrics["reason"] = status["reason"]
    metrics["sim_time_s"] = float(ctx.get_time()) if ctx is not None else 0.0

    def figures():
        from drake_riskview import figures as F

        paths = {"reference": ref, "executed": executed[:, 1:3]}
        if shortest is not None:
            paths["shortest"] = shortest
        risk = None if rf is None else (rf.planning_grid, rf.values)
        grid = occ = None
        if occupancy is not None:
            grid, occ = occupancy
        eig = None
        written = F.save_run_figures(out, grid=grid, occupied=occ, paths=paths, risk=risk,
                                     gamma=scenario.planning.gamma, eig=eig)
        return sorted(str(Path(p).name) for p in written.values())

    _try(status, "figures", figures)
    if mc is not None:
        def html():
            from drake_riskview import viz

            viz.save_static_html(mc, out / "meshcat.html")
            return "meshcat.html"

        _try(status, "meshcat_html", html)
    metrics["wall_time_s"] = time.perf_counter() - t_start
    status["wall_time_s"] = metrics["wall_time_s"]
    write_json(out / "metrics.json", _jsonable(metrics))
    status["outputs"]["metrics_json"] = "ok"
    status["finished"] = True
    write_json(out / "status.json", _jsonable(status))
    return metrics


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x
