"""The main job: run Algorithm 1 on a scenario under Drake's Simulator and write a report.

`run_scenario(scenario, out_dir)` builds the loop Diagram (systems/builder.py), simulates until
the supervisor reaches a terminal status (goal reached / unreachable), the simulated-time or
wall-time budget runs out, or the user presses Ctrl-C, and then ALWAYS writes a consistent
output folder (each file atomically):

  status.json     how far it got: state, reason, reference waypoint reached, sim/wall time,
                  which outputs were written (and why any failed); written first and updated
  metrics.json    goal_reached, collisions, min_clearance_m, path_length_m, shortest_path_...,
                  safety_avar_mean_m, shortest_safety_avar_mean_m, wall_time_s, timings,
                  eig_optimized / eig_nominal (per NBV waypoint), eig_gain_pct, ...
  executed_path.csv / .npy   t, x, y, yaw of the base (one row per control tick)
  nbv.csv         one row per NBV decision: position, chosen and nominal yaw, their EIG
  map.ply         the final Gaussian-splat map (standard 3DGS layout)
  topdown.png     ground truth over the final risk heat map, reference / shortest / executed
                  paths, proxy subgoals; risk.png, eig.png (figures.py)
  scenario.yaml   the scenario as run
  meshcat.html    the recorded run (with meshcat=True; viz.RunRecorder)

The "shortest" baseline is the ground-truth 8-connected grid shortest path, shortcut to an
any-angle path (metrics.shortcut_path) so that its length is comparable with the executed
any-angle path; the grid path's length is kept as ``shortest_grid_path_length_m``. Both paths'
AV@R safety is measured on the same final map.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from pathlib import Path

import numpy as np

from drake_riskview import metrics as M
from drake_riskview.atomic import atomic_path, write_json, write_text
from drake_riskview.config import Scenario, dump_scenario
from drake_riskview.errors import SceneError

TERMINAL_OK = "goal_reached"
# Occupied cells over the risk heat map: near-black, so they do not read as mid-range α in the
# (grey-centred) cividis colour map.
OCCUPIED_OVER_RISK_RGB = (0.08, 0.08, 0.08)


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


class LiveDrawer:
    """The LiveView's draw function: the loop's state in Meshcat under /riskview (map, risk field,
    executed and local paths, subgoal, forward mask, camera frustum), and the same state as frames
    of a `viz.RunRecorder` for the static meshcat.html.

    The map (the costly drawing) is redrawn only when its version changes; a recorded map
    snapshot is added at most every ``loop.record_map_every`` map versions."""

    def __init__(self, scenario: Scenario, camera, X_BC: np.ndarray, meshcat):
        from drake_riskview import viz

        self.scenario, self.camera, self.X_BC, self.meshcat = scenario, camera, X_BC, meshcat
        self.recorder = viz.RunRecorder(meshcat, camera=camera)
        self.executed: list = []
        self._map_version = self._risk_version = -1
        self._recorded_version = -10**9
        self._last_time = 0.0

    def __call__(self, mc, *, time, handle, risk, plan, pose):
        from drake_riskview import viz
        from drake_riskview.camera import X_WB_from_pose, X_WC_from_pose

        x, y, yaw = (float(v) for v in pose)
        self._last_time = max(self._last_time, float(time))
        self.executed.append((x, y))
        X_WB = X_WB_from_pose(x, y, yaw)
        X_WC = X_WC_from_pose(x, y, yaw, self.X_BC)
        gmap = None if handle is None or handle.is_placeholder else handle.gmap
        new_map = gmap is not None and len(gmap) > 0 and handle.version != self._map_version
        if new_map:
            viz.draw_splats(mc, gmap)
            self._map_version = handle.version
        if risk is not None and risk.map_version != self._risk_version:
            viz.draw_risk_field(mc, risk.grid, risk.alpha, gamma=self.scenario.planning.gamma)
            self._risk_version = risk.map_version
        paths = {"executed": np.asarray(self.executed)}
        subgoal = mask = None
        is_proxy = False
        if plan is not None and plan.kind == "path" and len(plan.path):
            paths["local"] = np.vstack([[x, y], plan.path])
            if plan.subgoal is not None:
                subgoal, is_proxy = np.asarray(plan.subgoal, float), bool(plan.is_proxy)
            if plan.mask_centers is not None and len(plan.mask_centers):
                mask = (self._lift(plan.mask_centers), np.asarray(plan.mask_radii, float))
        for name, p in paths.items():
            if len(p) >= 1:
                viz.draw_path(mc, name, p)
        if subgoal is not None:
            viz.draw_subgoal(mc, subgoal, is_proxy=is_proxy)
        if mask is not None:
            viz.draw_mask(mc, *mask)
        viz.draw_frustum(mc, "camera", X_WC, self.camera)
        viz.draw_robot(mc, X_WB)
        every = max(1, self.scenario.loop.record_map_every)
        snap = None
        if new_map and handle.version - self._recorded_version >= every:
            snap, self._recorded_version = gmap, handle.version
        self.recorder.frame(time, X_WB=X_WB, X_WC=X_WC, paths=paths, splats=snap,
                            subgoal=subgoal, is_proxy=is_proxy, mask=mask)

    def final(self, executed: np.ndarray, shortest: np.ndarray) -> None:
        """A last recorded frame with the whole executed path and the ground-truth shortest one."""
        t = max(self._last_time, float(executed[-1, 0]) if len(executed) else 0.0)
        self.recorder.frame(t, paths={"executed": executed[:, 1:3], "shortest": shortest})

    @staticmethod
    def _lift(c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, float)
        return c if c.shape[1] == 3 else np.column_stack([c, np.zeros(len(c))])


def _check_waypoints_free(scenario: Scenario, geometry) -> None:
    """Raise SceneError (groundtruth.check_scenario's message) when the start or the goal lies
    inside an obstacle (or within the robot radius of one): a broken scenario, not a run.
    An obstacle-free goal that the loop cannot reach safely ends as "unreachable" instead."""
    from drake_riskview import groundtruth as gt_mod

    gt = gt_mod.GroundTruth.from_geometry(geometry)
    r = scenario.robot
    ends = [scenario.reference_waypoints[0], scenario.reference_waypoints[-1]]
    c = gt.body_clearance(np.asarray(ends, float)[:, :2], r.body_z_min, r.body_z_max,
                          scenario.scene.gt_height_step)
    if np.any(c <= r.radius):
        gt_mod.scenario_ground_truth(scenario, gt)  # raises SceneError with the full message
        raise SceneError(f"start or goal {ends} is within the robot radius {r.radius} m of an "
                         "obstacle; move it into free space")


def _scene_ground_truth(scenario: Scenario, geometry):
    """(clearance_fn [N,2] -> [N], occupancy (grid2, occupied), shortest path [L,2] (the
    any-angle shortcut of the grid path), the 8-connected grid path [L',2], errors): each None
    where groundtruth.py cannot provide it (e.g. no path to the goal)."""
    errors = []
    clearance_fn = occupancy = shortest = None
    shortest_grid = [None]
    try:
        from drake_riskview import groundtruth as gt_mod
    except ImportError as e:
        return None, None, None, None, [f"groundtruth unavailable: {e}"]
    r, sc = scenario.robot, scenario.scene
    try:
        gt = gt_mod.GroundTruth.from_geometry(geometry)

        def clearance_fn(p_xy):
            return gt.body_clearance(p_xy, r.body_z_min, r.body_z_max, sc.gt_height_step)
    except Exception as e:
        return None, None, None, None, [f"ground truth: {type(e).__name__}: {e}"]
    try:
        sgt = gt_mod.scenario_ground_truth(scenario, gt)
        occupancy = (sgt.grid, sgt.occupied)
        shortest = np.asarray(sgt.shortest.path, float)[:, :2]
        try:  # any-angle shortcut of the 8-connected grid path (see metrics.shortcut_path),
            # checked against the exact clearance of the true geometry.
            from drake_riskview.metrics import shortcut_path

            def free_fn(p_xy):
                return clearance_fn(np.asarray(p_xy, float)) > r.radius

            grid_path = shortest
            shortest = shortcut_path(grid_path, free_fn, step=0.5 * sc.gt_grid_spacing)
            shortest_grid[0] = grid_path
        except Exception as e:
            errors.append(f"shortest-path shortcut: {type(e).__name__}: {e}")
    except Exception as e:  # e.g. the goal is unreachable: still draw the occupancy
        errors.append(f"ground-truth shortest path: {type(e).__name__}: {e}")
        try:
            grid = gt_mod.grid_for_bounds(gt.bounds_min, gt.bounds_max, sc.gt_grid_spacing)
            occupancy = (grid, gt.occupancy(grid, r.radius, r.body_z_min, r.body_z_max,
                                            sc.gt_height_step))
        except Exception as e2:
            errors.append(f"ground-truth occupancy: {type(e2).__name__}: {e2}")
    return clearance_fn, occupancy, shortest, shortest_grid[0], errors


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
    cpu_start = time.process_time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    status = {"state": "starting", "reason": "", "scenario": scenario.name, "out_dir": str(out),
              "segment": 0, "num_waypoints": len(scenario.reference_waypoints),
              "sim_time_s": 0.0, "wall_time_s": 0.0, "outputs": {}, "errors": []}
    write_json(out / "status.json", status)
    write_text(out / "scenario.yaml", dump_scenario(scenario))
    wall_budget = scenario.loop.max_wall_time if max_wall_time is None else max_wall_time
    timer = StageTimer()
    threads_before = _set_torch_threads(scenario.loop.torch_threads)
    loop_parts = sim = None
    mc = draw = None
    bar = _Progress(len(scenario.reference_waypoints) - 1, progress)
    try:
        t0 = time.perf_counter()
        if meshcat:
            from drake_riskview import viz

            # Meshcat is a local web server, which DRAKE_ALLOW_NETWORK=none forbids; the scripts
            # set "none" to keep package:// downloads off. Allow only Meshcat for this process
            # (package downloads stay forbidden) when the user asked for the live view.
            allow = env_before = os.environ.get("DRAKE_ALLOW_NETWORK")
            if allow is not None and "meshcat" not in allow.split(":"):
                os.environ["DRAKE_ALLOW_NETWORK"] = "meshcat" if allow in ("", "none") \
                    else f"{allow}:meshcat"
            try:
                mc = viz.start_meshcat(0)
            finally:  # the server is up (or failed): give the process its setting back
                if env_before is not None:
                    os.environ["DRAKE_ALLOW_NETWORK"] = env_before
        from drake_riskview.robot import add_robot_and_scene  # noqa: F401  (import check)
        from drake_riskview.scenes import scene_geometry

        geometry = scene_geometry(scenario)
        timer.add("build_scene_geometry", time.perf_counter() - t0)
        _check_waypoints_free(scenario, geometry)
        t0 = time.perf_counter()
        if cores is None:
            from drake_riskview.robot import X_BC_from_config, pinhole_from_config

            cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max,
                                  camera=pinhole_from_config(scenario.camera),
                                  X_BC=X_BC_from_config(scenario.camera))
        draw = None
        if mc is not None:
            from drake_riskview.robot import X_BC_from_config, pinhole_from_config

            draw = LiveDrawer(scenario, pinhole_from_config(scenario.camera),
                              X_BC_from_config(scenario.camera), mc)
        loop_parts = build_loop_diagram(scenario, cores, meshcat=mc, timer=timer,
                                        draw_fn=draw, draw_period=scenario.loop.draw_period)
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
    except SceneError as e:  # a start or goal inside an obstacle: a scenario error, no run
        status["state"], status["reason"] = "failed", str(e)
    except Exception as e:  # a failing stage still leaves a report
        status["state"] = "failed"
        status["reason"] = f"{type(e).__name__}: {e}"
        status["errors"].append(traceback.format_exc())
    finally:
        bar.close()
    try:
        metrics = _write_report(scenario, out, status, loop_parts, sim, timer, mc, t_start, draw,
                                cpu_start=cpu_start)
    finally:
        _set_torch_threads(threads_before)
    return metrics


def _set_torch_threads(n: int | None) -> int | None:
    """Set torch's intra-op thread count to n (> 0); return the previous count (None: unchanged)."""
    if not n or n <= 0:
        return None
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    return before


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


def _write_report(scenario, out: Path, status, parts, sim, timer, mc, t_start, draw=None, *,
                  cpu_start: float | None = None) -> dict:
    """Write everything that exists; the order puts the cheap, essential files first."""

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
    clearance_fn = occupancy = shortest = shortest_grid = None
    if "geometry" in final:
        clearance_fn, occupancy, shortest, shortest_grid, errs = _scene_ground_truth(
            scenario, final["geometry"])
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
        if shortest_grid is not None:
            metrics["shortest_grid_path_length_m"] = M.path_length(shortest_grid)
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

    # NBV: optimised vs nominal EIG at every local waypoint where a view was chosen.
    records = ()
    if parts is not None and ctx is not None:
        records = parts.nbv.history(parts.nbv.GetMyContextFromRoot(ctx))
    eig_pair = None

    def nbv_report():
        nonlocal eig_pair
        metrics.update(_nbv_metrics(records, scenario.nbv.enabled))
        if not records:
            return "no NBV views" if scenario.nbv.enabled else "NBV disabled"
        lines = ["plan_id,k,t_s,x_m,y_m,yaw_rad,nominal_yaw_rad,eig,nominal_eig,seconds"]
        for r in records:
            lines.append(",".join(str(v) for v in (
                r.plan_id, r.k, f"{r.time:.3f}", f"{r.p_WB[0]:.4f}", f"{r.p_WB[1]:.4f}",
                f"{r.yaw:.5f}", f"{r.nominal_yaw:.5f}", f"{r.eig:.6g}", f"{r.nominal_eig:.6g}",
                f"{r.seconds:.3f}")))
        write_text(out / "nbv.csv", "\n".join(lines) + "\n")
        opt = np.array([r.eig for r in records], float)
        nom = np.array([r.nominal_eig for r in records], float)
        ok = np.isfinite(opt) & np.isfinite(nom)
        if ok.any():
            eig_pair = (opt[ok], nom[ok])
        return {"file": "nbv.csv", "views": len(records)}

    _try(status, "nbv", nbv_report)
    proxies = np.zeros((0, 2))
    if parts is not None and ctx is not None:
        ps_ = parts.planner.planner_state(parts.planner.GetMyContextFromRoot(ctx))
        if ps_.proxy_subgoals:
            proxies = np.asarray(ps_.proxy_subgoals, float).reshape(-1, 2)

    def figures():
        from drake_riskview import figures as F

        paths = {"reference": ref, "executed": executed[:, 1:3]}
        if shortest is not None:
            paths["shortest"] = shortest
        risk = None if rf is None else (rf.planning_grid, rf.values)
        written = F.save_run_figures(out, paths=paths, risk=risk, subgoals=proxies,
                                     gamma=scenario.planning.gamma, eig=eig_pair)
        if occupancy is not None:
            written["topdown"] = _topdown_with_risk(out / "topdown.png", occupancy, risk, paths,
                                                    proxies, scenario.planning.gamma)
        return sorted(str(Path(p).name) for p in written.values())

    _try(status, "figures", figures)
    if mc is not None:
        def html():
            from drake_riskview import viz

            if draw is not None and draw.recorder is not None:
                if shortest is not None:  # the final frame shows the comparison
                    draw.final(executed, shortest)
                draw.recorder.save_html(out / "meshcat.html")
                return {"file": "meshcat.html", "frames": draw.recorder.num_frames}
            viz.save_static_html(mc, out / "meshcat.html")
            return "meshcat.html"

        _try(status, "meshcat_html", html)
    metrics["wall_time_s"] = time.perf_counter() - t_start
    # CPU seconds of this process (all its threads): on a shared machine, a better guide than
    # wall time to how long the run takes on an idle one.
    if cpu_start is not None:
        metrics["cpu_time_s"] = time.process_time() - cpu_start
    status["wall_time_s"] = metrics["wall_time_s"]
    write_json(out / "metrics.json", _jsonable(metrics))
    status["outputs"]["metrics_json"] = "ok"
    status["finished"] = True
    write_json(out / "status.json", _jsonable(status))
    return metrics


def _nbv_metrics(records, enabled: bool) -> dict:
    """Per-waypoint optimised and nominal EIG and the % gain of the optimised views.

    ``eig_gain_pct`` is the gain of the summed EIG (100 (Σ opt − Σ nom) / Σ nom), robust to
    waypoints whose nominal EIG is ~0; ``eig_gain_mean_pct`` the mean of the per-waypoint gains
    over waypoints with a positive nominal EIG (the paper's table reports per-view gains)."""
    opt = np.array([r.eig for r in records], float)
    nom = np.array([r.nominal_eig for r in records], float)
    m = {"nbv_enabled": bool(enabled), "nbv_views": len(records),
         "eig_optimized": opt.tolist(), "eig_nominal": nom.tolist(),
         "eig_gain_pct": None, "eig_gain_mean_pct": None, "eig_gain_median_pct": None,
         "nbv_yaw_change_mean_rad": None}
    m["eig_gain_pct"] = M.eig_gain_pct(opt, nom)
    g = M.eig_gain_per_view_pct(opt, nom)
    if m["eig_gain_pct"] is not None and np.isfinite(g).any():
        m["eig_gain_mean_pct"] = float(np.nanmean(g))
        m["eig_gain_median_pct"] = float(np.nanmedian(g))
    if len(records):
        d = [abs((r.yaw - r.nominal_yaw + math.pi) % (2 * math.pi) - math.pi) for r in records]
        m["nbv_yaw_change_mean_rad"] = float(np.mean(d))
    return m


def _topdown_with_risk(path, occupancy, risk, paths, proxies, gamma):
    """The paper-style top-down figure: the final map's AV@R heat map (with the α = γ contour)
    under the ground-truth occupancy (occupied cells opaque grey, free cells transparent), the
    reference / shortest (red) / executed (green) paths, proxy subgoals, start and goal."""
    from drake_riskview import figures as F

    cfg = F.FigureConfig()
    fig = F.new_figure(cfg)
    ax = fig.add_subplot(1, 1, 1)
    if risk is not None:
        im = F.plot_risk(ax, risk[0], risk[1], gamma=gamma, cfg=cfg)
        fig.colorbar(im, ax=ax, label="α [m] (low = risky)", shrink=0.8)
    grid, occ = occupancy
    grid2, occ2 = F._layer_2d(grid, np.asarray(occ, bool), None if grid.ndim == 2 else
                              (grid.lower[2], grid.upper[2]), np.any, "occupancy")
    rgba = np.zeros(occ2.shape + (4,))
    rgba[occ2] = (*OCCUPIED_OVER_RISK_RGB, 1.0)
    ax.imshow(np.transpose(rgba, (1, 0, 2)), origin="lower", extent=F.grid_extent(grid2),
              interpolation="nearest")
    F.plot_paths(ax, paths, cfg=cfg)
    if len(proxies):
        F.plot_subgoals(ax, proxies, cfg=cfg)
    ref = np.asarray(paths["reference"], float)
    F.plot_start_goal(ax, ref[0], ref[-1], cfg=cfg)
    lo, hi = grid2.lower[:2], grid2.upper[:2]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(f"top-down: ground truth, paths, risk α (γ = {gamma:g} m)")
    ax.legend(loc="best", fontsize="x-small", framealpha=0.85)
    return F.save_figure(fig, path)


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
