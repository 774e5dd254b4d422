"""The report of one closed-loop run: small steps over one `RunResult` (read once from the
simulation by loop.py), each writing one output file or one group of metrics. No Drake imports.

Output folder (each file atomically; status.json says which step wrote what, or why it failed;
a file that could not be written is listed in ``write_failures`` and makes the exit code 3):

  executed_path.csv / .npy   t, x, y, yaw of the base (one row per control tick), its true pose
  estimated_path.csv / .npy  the same for the pose estimate, when the odometry drifts
  map.ply         the final Gaussian-splat map (standard 3DGS layout)
  metrics.json    goal_reached, collisions, min_clearance_m, path_length_m, shortest_path_...,
                  safety_avar_mean_m, shortest_safety_avar_mean_m, wall_time_s, timings,
                  eig_optimized / eig_nominal (per NBV waypoint), eig_gain_pct, ...,
                  the ground-truth ruler's gt_* / oracle_* keys (ruler.py; None with
                  gt_missing_reason saying why where a scene, a map or the truth is missing)
  nbv.csv         one row per NBV decision: position, chosen and nominal yaw, their EIG
  keyframes.csv / .npy   one row per keyframe mapped: capture number, time, kind (seed,
                  look, waypoint, forward, drive), plan and index, true and estimated base pose, the yaw
                  turned to; plans.json the plans those keyframes served (path, yaws, mask
                  centres); observed.npz the observed space's ray counts (evaluation/replay.py
                  and the diagnosis read them)
  topdown.png     ground truth over the final risk heat map, reference / shortest / executed
                  paths, proxy subgoals; risk.png, eig.png (figures.py)
  meshcat.html    the recorded run (with a live view; viz.RunRecorder)

The "shortest" baseline is the ground-truth 8-connected grid shortest path, shortcut to an
any-angle path (groundtruth.shortest_any_angle) so that its length is comparable with the
executed any-angle path; the grid path's length is kept as ``shortest_grid_path_length_m``.
Both paths' AV@R safety is measured on the same final map.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_riskview import figures as F
from drake_riskview import groundtruth as G
from drake_riskview import interrupts, viz
from drake_riskview import metrics as M
from drake_riskview.atomic import atomic_path, json_safe, write_json, write_text
from drake_riskview.camera import wrap_angle
from drake_riskview.config import Scenario, safe_threshold
from drake_riskview.cores import risk_from_map, risk_grid, safety_alpha_fn
from drake_riskview.errors import OutputWriteError
from drake_riskview.paths import path_length
from drake_riskview.splats import VIEWER_SH_DEGREE, save_ply
from drake_riskview.loop import RunResult
from drake_riskview.ruler import RULER_KEYS, ruler_metrics
from drake_riskview.runfolder import finish_status
from drake_riskview.status import RunState, RunStatus

NBV_CSV_HEADER = "plan_id,k,t_s,x_m,y_m,yaw_rad,nominal_yaw_rad,eig,nominal_eig,seconds"
# keyframes.npy's fields (a structured array; keyframes.csv the same columns): the base's true
# pose (x_m, y_m, yaw_rad: what the camera rendered) and its estimate (est_*: where the mapper
# put the frame), metres and radians; target_yaw_rad the yaw it turned to (NaN while driving).
KEYFRAME_DTYPE = np.dtype([
    ("capture", "i8"), ("t_s", "f8"), ("kind", "U16"), ("plan_id", "i8"), ("k", "i8"),
    ("x_m", "f8"), ("y_m", "f8"), ("yaw_rad", "f8"),
    ("est_x_m", "f8"), ("est_y_m", "f8"), ("est_yaw_rad", "f8"), ("target_yaw_rad", "f8")])
LOG_TIME_TOLERANCE_S = 1e-6  # a keyframe's time matches a pose log sample within this


@dataclass
class SceneTruth:
    """Ground truth for the report: gt (the scene's `groundtruth.GroundTruth`), clearance_fn
    (p_xy [N, 2] -> [N] metres), occupancy (grid, occupied [grid.shape] bool), the any-angle
    shortest path [L, 2] and its grid path; each None where it could not be computed (errors
    say why)."""

    gt: object = None
    clearance_fn: object = None
    occupancy: tuple | None = None
    shortest: np.ndarray | None = None
    shortest_grid: np.ndarray | None = None
    errors: list = field(default_factory=list)


STEP_INTERRUPTED = "interrupted"  # status.outputs of a report step a signal cut short


def run_step(status: RunStatus, name: str, fn):
    """Run one report step; record its summary (or its error) in status.outputs, never raise."""
    try:
        r = fn()
        status.outputs[name] = "ok" if r is None else r
        return r
    except KeyboardInterrupt as e:  # the run had ended, its report is cut short: exit 130
        _step_interrupted(status, name, e)
    except OutputWriteError as e:  # disk full, read-only: the run's exit code says so
        status.outputs[name] = f"failed: {e}"
        status.write_failures.append(str(e))
    except Exception as e:
        stop = interrupts.interrupt_in(e)  # a signal that compiled code handed back wrapped
        if stop is not None:
            _step_interrupted(status, name, stop)
        else:
            status.outputs[name] = f"failed: {type(e).__name__}: {e}"
            status.errors.append(f"{name}: {traceback.format_exc()}")
    return None


def _step_interrupted(status: RunStatus, name: str, e: KeyboardInterrupt) -> None:
    status.outputs[name] = STEP_INTERRUPTED
    status.set_state(RunState.INTERRUPTED,
                     f"{interrupts.describe(e)} while writing the report ({name}) of a run "
                     f"that ended {status.state.value}: {status.reason}")


def derive_step(status: RunStatus, name: str, fn):
    """`run_step` for a step that computes a value (recorded as "ok"); None when it fails, and
    None without running once a signal has cut the report short: a stopped report writes what
    it has instead of starting another computation (the ground truth takes a minute at a fine
    scene.gt_grid_spacing)."""
    if STEP_INTERRUPTED in status.outputs.values():
        status.outputs[name] = "skipped: the report was interrupted"
        return None
    box = []
    run_step(status, name, lambda: box.append(fn()))
    return box[0] if box else None


def save_executed_path(executed: np.ndarray, out: Path, name: str = "executed_path") -> dict:
    """<name>.npy and .csv from executed [T, 4] (t s, x m, y m, yaw rad)."""
    with atomic_path(out / f"{name}.npy") as tmp:
        np.save(tmp, executed)
    lines = ["t_s,x_m,y_m,yaw_rad"] + [",".join(f"{v:.6f}" for v in row) for row in executed]
    write_text(out / f"{name}.csv", "\n".join(lines) + "\n")
    return {"files": [f"{name}.csv", f"{name}.npy"], "samples": len(executed)}


def odometry_metrics(executed: np.ndarray, estimated: np.ndarray) -> dict:
    """How far the pose estimate was from the truth: the final and the largest x-y distance
    (metres) and the final |yaw error| (radians), over the rows both logs have."""
    n = min(len(executed), len(estimated))
    if n == 0:
        return {}
    err = np.linalg.norm(executed[:n, 1:3] - estimated[:n, 1:3], axis=1)
    return {"odometry_error_final_m": float(err[-1]), "odometry_error_max_m": float(err.max()),
            "odometry_yaw_error_final_rad": abs(wrap_angle(executed[n - 1, 3] - estimated[n - 1, 3]))}


def pose_at(log: np.ndarray, t: float) -> np.ndarray:
    """The pose [3] (x, y metres, yaw radians) of a pose log [T, 4] (t s, x, y, yaw) at its
    sample of time `t` s: the loggers sample every control tick, when the mapper captures."""
    i = int(np.argmin(np.abs(log[:, 0] - t)))
    if abs(log[i, 0] - t) > LOG_TIME_TOLERANCE_S:
        raise ValueError(f"the pose log has no sample at t = {t} s (nearest {log[i, 0]} s)")
    return log[i, 1:4]


def keyframe_table(r: RunResult) -> np.ndarray:
    """[N] `KEYFRAME_DTYPE`: one row per keyframe the map holds (`MapHandle.keyframes`), with
    its capture request (`RunResult.captures`) and the true and estimated poses logged then."""
    requests = {c.capture: c for c in r.captures}
    estimated = r.executed if r.estimated is None else r.estimated
    rows = []
    for kf in [] if r.handle is None else r.handle.keyframes:
        c = requests[kf["capture"]]
        rows.append((c.capture, kf["time"], c.kind.value, c.plan.plan_id, c.k,
                     *pose_at(r.executed, kf["time"]), *pose_at(estimated, kf["time"]), c.target_yaw))
    return np.array(rows, dtype=KEYFRAME_DTYPE)


def plan_record(plan) -> dict:
    """A `PlanSnapshot` as JSON: what a replay of its captures reads (evaluation/replay.py)."""
    return json_safe({"plan_id": plan.plan_id, "kind": plan.kind, "reason": plan.reason,
                      "segment": plan.segment, "path": plan.path, "yaws": plan.yaws,
                      "subgoal": plan.subgoal, "is_proxy": plan.is_proxy, "explore": plan.explore,
                      "mask_centers": plan.mask_centers, "mask_radii": plan.mask_radii})


def save_keyframe_table(table: np.ndarray, out: Path, name: str = "keyframes") -> list[str]:
    """<name>.npy (the exact values) and <name>.csv from table [N] `KEYFRAME_DTYPE`."""
    with atomic_path(out / f"{name}.npy") as tmp:
        np.save(tmp, table)
    lines = [",".join(KEYFRAME_DTYPE.names)]
    lines += [",".join(str(v) if isinstance(v, (str, int)) else f"{v:.6f}" for v in row)
              for row in table.tolist()]
    write_text(out / f"{name}.csv", "\n".join(lines) + "\n")
    return [f"{name}.csv", f"{name}.npy"]


def save_keyframes(r: RunResult, out: Path) -> dict:
    """keyframes.npy / .csv (`keyframe_table`) and plans.json (the plans they served)."""
    table = keyframe_table(r)
    files = save_keyframe_table(table, out)
    mapped = set(table["capture"].tolist())
    plans = {c.plan.plan_id: c.plan for c in r.captures if c.capture in mapped}
    write_json(out / "plans.json", [plan_record(p) for _, p in sorted(plans.items())])
    return {"files": files + ["plans.json"], "keyframes": len(table)}


def save_observed(r: RunResult, out: Path):
    """observed.npz: the final observed space (`observed.ObservedSpace.save_npz`)."""
    if r.handle is None or r.handle.observed is None:
        return "no observed space"
    r.handle.observed.save_npz(out / "observed.npz")
    return "observed.npz"


def save_map(gmap, out: Path):
    """map.ply, or a note that there is no map."""
    if gmap is None:
        return "no map (no keyframe was captured)"
    save_ply(gmap, out / "map.ply", sh_degree=VIEWER_SH_DEGREE)
    return {"file": "map.ply", "splats": len(gmap)}


def final_risk_field(r: RunResult):
    """The risk field of the final map on the loop's grid (None without a map)."""
    if r.gmap is None or len(r.gmap) == 0:
        return None
    grid3 = risk_grid(r.scenario, r.geometry.bounds_min, r.geometry.bounds_max)
    return risk_from_map(r.gmap, r.scenario, grid3)


def scene_truth(scenario: Scenario, geometry) -> SceneTruth:
    """Clearance, occupancy and the shortest path on the true geometry; a goal that cannot be
    reached still gives the occupancy for the figure."""
    truth = SceneTruth()
    try:
        gt = G.GroundTruth.from_geometry(geometry)
        truth.gt, truth.clearance_fn = gt, G.body_clearance_fn(gt, scenario)
    except Exception as e:
        truth.errors.append(f"ground truth: {type(e).__name__}: {e}")
        return truth
    r, sc = scenario.robot, scenario.scene
    try:
        sgt = G.scenario_ground_truth(scenario, gt)
    except Exception as e:  # e.g. the goal is unreachable: still draw the occupancy
        truth.errors.append(f"ground-truth shortest path: {type(e).__name__}: {e}")
        try:
            grid = G.grid_for_bounds(gt.bounds_min, gt.bounds_max, sc.gt_grid_spacing)
            truth.occupancy = (grid, gt.occupancy(grid, r.radius, r.body_z_min, r.body_z_max,
                                                  sc.gt_height_step))
        except Exception as e2:
            truth.errors.append(f"ground-truth occupancy: {type(e2).__name__}: {e2}")
        return truth
    truth.occupancy = (sgt.grid, sgt.occupied)
    truth.shortest_grid = np.asarray(sgt.shortest.path, float)[:, :2]
    try:
        truth.shortest = G.shortest_any_angle(sgt, scenario)
    except Exception as e:
        truth.errors.append(f"shortest-path shortcut: {type(e).__name__}: {e}")
        truth.shortest = truth.shortest_grid
    return truth


def path_metrics(r: RunResult, rf, truth: SceneTruth) -> dict:
    """Executed vs shortest path: length, goal, collisions, clearance, AV@R on the final map
    (uncapped, `cores.safety_alpha_fn`, on the grid of the final risk field `rf`)."""
    ref = np.asarray(r.scenario.reference_waypoints, float)[:, :2]
    alpha_fn = None if rf is None else safety_alpha_fn(r.gmap, r.scenario, rf.grid3)
    m = M.compare_paths(r.executed[:, 1:3], truth.shortest, goal=ref[-1],
                        goal_tolerance=r.scenario.loop.goal_tolerance,
                        robot_radius=r.scenario.robot.radius,
                        alpha_fn=alpha_fn, clearance_fn=truth.clearance_fn)
    if truth.shortest_grid is not None:
        m["shortest_grid_path_length_m"] = path_length(truth.shortest_grid)
    return m


PATH_METRIC_KEYS = ("goal_reached", "goal_distance_m", "collisions", "min_clearance_m", "path_length_m",
                    "shortest_path_length_m", "safety_avar_mean_m", "shortest_safety_avar_mean_m")


def ruler_step(r: RunResult, rf, truth: SceneTruth) -> dict:
    """The ground-truth ruler's keys (`ruler.RULER_KEYS`, `ruler.ruler_metrics`) of a run with a
    scene, a map and its ground truth, timed as the "ruler" stage; else every key None and
    ``gt_missing_reason`` saying why."""
    missing = ("no scene geometry" if r.geometry is None else "no map" if rf is None
               else "risk.mode is aerial: the ruler measures a ground robot" if r.scenario.risk.mode != "ground"
               else "no executed path" if len(r.executed) == 0
               else "no ground-truth clearance (status.json errors say why)" if truth.clearance_fn is None
               else None)
    if missing:
        return {**dict.fromkeys(RULER_KEYS), "gt_missing_reason": missing}
    t0 = time.perf_counter()
    observed = None if r.handle is None else r.handle.observed
    m = ruler_metrics(r.scenario, r.executed[:, 1:3], truth, rf, observed, r.gmap)
    r.timer.add("ruler", time.perf_counter() - t0)
    return m


def run_metrics(r: RunResult) -> dict:
    """The supervisor's counts, the map's size, per-stage timings and the final status."""
    m = {}
    if r.supervisor is not None:
        s = r.supervisor
        m.update(plans=s.plans, proxies=s.proxies, explorations=s.explorations,
                 segments_reached=int(s.segment) - 1)
    timings = r.timer.as_dict()
    if r.handle is not None and not r.handle.is_placeholder:
        m["keyframes"] = r.handle.capture_count
        m["splats"] = 0 if r.gmap is None else len(r.gmap)
        timings = {**timings, **r.handle.timer.as_dict()}
    m.update(timings=timings, status=r.status.state.value, reason=r.status.reason,
             sim_time_s=float(r.sim_time_s))
    return m


def nbv_metrics(records, enabled: bool) -> dict:
    """Per-waypoint optimised and nominal EIG and the % gain of the optimised views.

    ``eig_gain_pct`` is the gain of the summed EIG (100 (Σ opt − Σ nom) / Σ nom), robust to
    waypoints whose nominal EIG is ~0; ``eig_gain_mean_pct`` the mean of the per-waypoint gains
    over waypoints with a positive nominal EIG (the paper's table reports per-view gains)."""
    opt = np.array([r.eig for r in records], float)
    nom = np.array([r.nominal_eig for r in records], float)
    m = {"nbv_enabled": bool(enabled), "nbv_views": len(records),
         "eig_optimized": opt.tolist(), "eig_nominal": nom.tolist(),
         "eig_gain_pct": M.eig_gain_pct(opt, nom), "eig_gain_mean_pct": None,
         "eig_gain_median_pct": None, "nbv_yaw_change_mean_rad": None}
    g = M.eig_gain_per_view_pct(opt, nom)
    if m["eig_gain_pct"] is not None and np.isfinite(g).any():
        m["eig_gain_mean_pct"] = float(np.nanmean(g))
        m["eig_gain_median_pct"] = float(np.nanmedian(g))
    if len(records):
        m["nbv_yaw_change_mean_rad"] = float(np.mean(
            [abs(wrap_angle(r.yaw - r.nominal_yaw)) for r in records]))
    return m


def save_nbv_csv(records, out: Path) -> dict:
    """nbv.csv: one row per NBV decision."""
    lines = [NBV_CSV_HEADER]
    for r in records:
        lines.append(",".join(str(v) for v in (
            r.plan_id, r.k, f"{r.time:.3f}", f"{r.p_WB[0]:.4f}", f"{r.p_WB[1]:.4f}",
            f"{r.yaw:.5f}", f"{r.nominal_yaw:.5f}", f"{r.eig:.6g}", f"{r.nominal_eig:.6g}",
            f"{r.seconds:.3f}")))
    write_text(out / "nbv.csv", "\n".join(lines) + "\n")
    return {"file": "nbv.csv", "views": len(records)}


def eig_pairs(records) -> tuple | None:
    """(optimised [K], nominal [K]) EIG of the views where both are finite, or None."""
    opt = np.array([r.eig for r in records], float)
    nom = np.array([r.nominal_eig for r in records], float)
    ok = np.isfinite(opt) & np.isfinite(nom)
    return (opt[ok], nom[ok]) if ok.any() else None


def save_figures(r: RunResult, rf, truth: SceneTruth, out: Path) -> list[str]:
    """topdown.png (paper style, over the final risk field), risk.png, eig.png."""
    paths = {"reference": np.asarray(r.scenario.reference_waypoints, float)[:, :2],
             "executed": r.executed[:, 1:3]}
    if truth.shortest is not None:
        paths["shortest"] = truth.shortest
    proxies = np.zeros((0, 2))
    if r.supervisor is not None and r.supervisor.proxy_subgoals:
        proxies = np.asarray(r.supervisor.proxy_subgoals, float).reshape(-1, 2)
    risk = None if rf is None else (rf.planning_grid, rf.values)
    written = F.save_run_figures(out, paths=paths, risk=risk, subgoals=proxies,
                                 grid=None if truth.occupancy is None else truth.occupancy[0],
                                 occupied=None if truth.occupancy is None else truth.occupancy[1],
                                 gamma=safe_threshold(r.scenario.planning, r.scenario.robot.radius),
                                 eig=eig_pairs(r.nbv_records))
    return sorted(str(Path(p).name) for p in written.values())


def save_meshcat_html(r: RunResult, truth: SceneTruth, out: Path):
    """meshcat.html: the recorded run (ending on the executed vs shortest path), or a snapshot."""
    if r.drawer is None:
        viz.save_static_html(r.meshcat, out / "meshcat.html")
        return "meshcat.html"
    if truth.shortest is not None:
        r.drawer.final(r.executed, truth.shortest)
    r.drawer.recorder.save_html(out / "meshcat.html")
    return {"file": "meshcat.html", "frames": r.drawer.recorder.num_frames}


def write_report(r: RunResult, out: Path) -> dict:
    """Write everything that exists (the cheap, essential files first); return the metrics."""
    status, sc = r.status, r.scenario
    run_step(status, "executed_path", lambda: save_executed_path(r.executed, out))
    if r.estimated is not None:
        run_step(status, "estimated_path",
                 lambda: save_executed_path(r.estimated, out, "estimated_path"))
    run_step(status, "map", lambda: save_map(r.gmap, out))
    run_step(status, "keyframes", lambda: save_keyframes(r, out))
    run_step(status, "observed", lambda: save_observed(r, out))
    rf = derive_step(status, "final_risk_field", lambda: final_risk_field(r)) \
        if r.geometry is not None else None
    truth = (derive_step(status, "ground_truth", lambda: scene_truth(sc, r.geometry))
             if r.geometry is not None else None) or SceneTruth()
    status.errors.extend(truth.errors)
    metrics = dict.fromkeys(PATH_METRIC_KEYS)
    run_step(status, "metrics", lambda: metrics.update(path_metrics(r, rf, truth)))
    if status.state is not RunState.GOAL_REACHED:
        metrics["goal_reached"] = False
    metrics.update(dict.fromkeys(RULER_KEYS), gt_missing_reason="the ruler failed (status.json errors)")
    metrics.update(derive_step(status, "ruler", lambda: ruler_step(r, rf, truth)) or {})
    metrics.update(run_metrics(r))
    if r.estimated is not None:
        metrics.update(odometry_metrics(r.executed, r.estimated))
    if r.supervisor is not None:
        status.events = [[round(t, 2), e] for t, e in r.supervisor.events][-200:]

    def nbv_step():
        metrics.update(nbv_metrics(r.nbv_records, sc.nbv.enabled))
        if not r.nbv_records:
            return "no NBV views" if sc.nbv.enabled else "NBV disabled"
        return save_nbv_csv(r.nbv_records, out)

    run_step(status, "nbv", nbv_step)
    run_step(status, "figures", lambda: save_figures(r, rf, truth, out))
    if r.meshcat is not None:
        run_step(status, "meshcat_html", lambda: save_meshcat_html(r, truth, out))
    return finish(r, metrics, out)


def finish(r: RunResult, metrics: dict, out: Path) -> dict:
    """Wall and CPU time (CPU seconds of this process, all threads: on a shared machine a
    better guide than wall time), then metrics.json and the final status.json. The returned
    metrics add ``exit_code`` (runfolder.exit_code) and ``write_failures``, the files that
    could not be written (metrics.json and status.json included)."""
    metrics["wall_time_s"] = time.perf_counter() - r.t_start
    metrics["cpu_time_s"] = time.process_time() - r.cpu_start
    r.status.wall_time_s = metrics["wall_time_s"]
    metrics["write_failures"] = r.status.write_failures
    run_step(r.status, "metrics_json", lambda: write_json(out / "metrics.json", json_safe(metrics)))
    metrics["exit_code"] = int(finish_status(out, r.status))
    return metrics

