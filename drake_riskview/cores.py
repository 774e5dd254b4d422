"""Adapters from the algorithm modules (mapping, risk_field, observed, planning, eig, nbv) to the
callables the loop's systems wrap (`LoopCores`), and the scenario-level rules the loop, the
report and the evaluation share: the risk grid, the risk field of a map, the safe set. No Drake
imports."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from drake_riskview.config import MaskOn, NbvObjective, Scenario, safe_threshold, sensor_model
from drake_riskview.coverage import UnseenCells, unseen_cells
from drake_riskview.eig import proximity_weights
from drake_riskview.errors import EmptyFrameError
from drake_riskview.fisher import PARAM_SETS
from drake_riskview.grid import GridSpec
from drake_riskview.mapping import SplatMapper
from drake_riskview.nbv import candidate_camera, select_view
from drake_riskview.observed import FREE, ObservedSpace
from drake_riskview.planning import (
    local_waypoints,
    path_mask,
    plan_segment,
    proxy_radius_for_retry,
    region_margin_for_retry,
    safe_set,
)
from drake_riskview.protocol import LocalPlanResult, MapHandle, PlanSnapshot, RiskRegion, RiskSnapshot
from drake_riskview.risk_field import RiskField, RiskLattice, SplatSet, alpha_cap, ground_grid
from drake_riskview.risk_local import LocalRiskField


@dataclass
class LoopCores:
    """The functional cores the loop's systems wrap.

    make_mapping_core: () -> (mapping core, observed space or None)
    compute_risk: (MapHandle, previous RiskSnapshot | None, RiskRegion | None) -> RiskSnapshot
    plan: (start [2] m, goal [2] m, risk: RiskSnapshot, delta m, margin m) -> LocalPlanResult
    nbv: (MapHandle, PlanSnapshot, k, risk, nominal_yaw) -> (yaw, eig, nominal_eig), or None
      for the nominal-view baseline.
    """

    make_mapping_core: Callable
    compute_risk: Callable
    plan: Callable
    nbv: Callable | None = None


def splat_arrays_np(gmap):
    """(means [N,3], scales [N,1|3], opacities [N], quats [N,4] | None) as float64 numpy."""
    with torch.no_grad():
        means = gmap.means.detach().double().cpu().numpy()
        scales = gmap.scales().detach().double().cpu().numpy()
        opac = gmap.opacities().detach().double().cpu().numpy()
        quats = None if gmap.quats is None else gmap.quats.detach().double().cpu().numpy()
    return means, scales, opac, quats


def risk_grid(scenario: Scenario, bounds_min, bounds_max) -> GridSpec:
    """The 3-D risk grid over the scene's x-y bounds (plus `loop.risk_margin_m`) and the
    robot's body heights."""
    m = scenario.loop.risk_margin_m
    lo = np.asarray(bounds_min, float)[:2] - m
    hi = np.asarray(bounds_max, float)[:2] + m
    return ground_grid(lo, hi, scenario.risk, (scenario.robot.body_z_min, scenario.robot.body_z_max))


def risk_from_map(gmap, scenario: Scenario, grid3: GridSpec):
    """A `risk_field.RiskField` computed from a GaussianMap on grid3 (full recomputation)."""
    rf = RiskField(grid3, scenario.risk,
                       body_z=(scenario.robot.body_z_min, scenario.robot.body_z_max))
    means, scales, opac, quats = splat_arrays_np(gmap)
    if len(means):
        rf.compute(means, scales, opac, quats if scenario.risk.anisotropic else None)
    return rf


def safety_alpha_fn(gmap, scenario: Scenario, grid3: GridSpec):
    """points [M, D] metres -> [M]: the uncapped α of the map (the paper's safety: AV@R along a
    path, `metrics.evaluate_path`) at the nearest vertex of grid3's planning grid, the min over
    the body layers in ground mode; -inf outside the grid (`RiskLattice.exact_alpha`). Evaluated
    only at the columns asked for: a whole-scene uncapped field would search every vertex out
    to its empty distance."""
    cfg = dataclasses.replace(scenario.risk, alpha_cap=0.0)
    lattice = RiskLattice.of(grid3, cfg.mode, (scenario.robot.body_z_min, scenario.robot.body_z_max))
    means, scales, opac, quats = splat_arrays_np(gmap)
    splats = SplatSet(means, scales, opac, quats if cfg.anisotropic else None, cfg, ground=lattice.ground)
    return functools.partial(lattice.exact_alpha, splats=splats)


def observed_window(observed, grid2: GridSpec):
    """(i0 [2], i1 [2]), the inclusive x-y vertex box of grid2 inside the column grid of
    `observed` (an `observed.ObservedSpace`), or None when grid2 is not a sub-grid of it."""
    full = observed.grid.project_2d()
    if grid2.ndim != 2 or not np.isclose(grid2.spacing, full.spacing):
        return None
    off = (np.asarray(grid2.lower) - np.asarray(full.lower)) / full.spacing
    i0 = np.rint(off).astype(np.int64)
    i1 = i0 + np.asarray(grid2.shape) - 1
    aligned = np.allclose(off, i0, atol=1e-6)
    if not aligned or np.any(i0 < 0) or np.any(i1 >= np.asarray(full.shape)):
        return None
    return i0, i1


def observed_free_2d(observed, grid2: GridSpec, body_z) -> np.ndarray | None:
    """The observed-free mask of `observed` on the 2-D grid2 (the planning grid or a sub-grid of
    it, [grid2.shape] bool), or None if unknown."""
    window = None if observed is None else observed_window(observed, grid2)
    if window is None:
        return None
    return np.asarray(observed.free_mask_2d(body_z, window), dtype=bool)


def blocked_cells(observed, grid2: GridSpec, free: np.ndarray, body_z) -> np.ndarray:
    """[grid2.shape] bool: cells that are not observed free and whose column is not FREE (never
    observed, or occupied) in `observed` (an `observed.ObservedSpace`); grid2 and `free` as
    returned with `observed_free_2d`."""
    col = np.asarray(observed.column_state(body_z, observed_window(observed, grid2)))
    return (col != FREE) & ~free


def safe_grid(alpha: np.ndarray, observed, scenario: Scenario, grid2: GridSpec) -> np.ndarray:
    """The loop's safe set Q^f on grid2 ([grid2.shape] bool, `planning.safe_set`): α at least
    `config.safe_threshold` and,
    when ``risk.unknown_is_unsafe`` and `observed` is known, the robot's footprint observed free.
    alpha [grid2.shape] metres; grid2 the planning grid or a sub-grid of it; observed an
    `observed.ObservedSpace` or None."""
    body_z = (scenario.robot.body_z_min, scenario.robot.body_z_max)
    free = observed_free_2d(observed, grid2, body_z)
    gamma = safe_threshold(scenario.planning, scenario.robot.radius)
    if free is None or not scenario.risk.unknown_is_unsafe:
        return safe_set(alpha, gamma, grid2)
    return safe_set(alpha, gamma, grid2, observed_free=free,
                    blocked=blocked_cells(observed, grid2, free, body_z), radius=scenario.robot.radius)


def path_forward_mask(path: np.ndarray, field, cfg, camera_height: float):
    """The forward mask Π_Z of local waypoints path [K, 2] metres (`planning.path_mask`, its
    shape from cfg: `PlanningConfig`; balls sit at `camera_height` metres) with α read from
    `field` (anything with `.at_uncapped(points)`: a `risk_local.BoxField`, a
    `risk_field.RiskField`; the radius reads the exact α above the cap too; None: α = +inf).
    Where α is -inf (outside the grid) the mask gets the widest radius, α = 0."""
    a = field.at_uncapped(path) if field is not None else np.full(len(path), np.inf)
    a = np.where(np.isfinite(a), a, np.where(a > 0, a, 0.0))
    return path_mask(path, a, cfg, camera_height)


def mask_waypoints(path: np.ndarray, start, goal, cfg) -> np.ndarray:
    """The waypoints [K, 2] metres the forward mask is built on (``cfg.mask_on``, `MaskOn`): the
    local waypoints path [K, 2], or the segment's reference waypoints, start and goal ([2]
    metres; the goal as given, safe or not)."""
    if MaskOn(cfg.mask_on) is MaskOn.REFERENCE:
        return np.vstack([np.asarray(start, float)[:2], np.asarray(goal, float)[:2]])
    return np.asarray(path, float)


def make_mapping_core(scenario: Scenario, camera, grid3: GridSpec):
    """(mapping.SplatMapper, observed.ObservedSpace on grid3) for a fresh map; the start's
    footprint is marked free (the robot stands there and its forward camera cannot see it)."""
    observed = ObservedSpace(grid3, scenario.risk)
    x, y = np.asarray(scenario.reference_waypoints[0], float)[:2]
    r = max(scenario.robot.radius, scenario.loop.start_free_half_size)
    observed.mark_free_box([x - r, y - r, scenario.robot.body_z_min],
                           [x + r, y + r, scenario.robot.body_z_max])
    prior_camera = candidate_camera(camera, scenario.nbv)  # the prior at the candidates' resolution
    return SplatMapper(camera, scenario.mapping, scenario.render, prior_camera=prior_camera), observed


def add_capture(handle: MapHandle, rgb: np.ndarray, depth: np.ndarray, X_WC: np.ndarray, *,
                capture: int, time_s: float, camera, sense=None) -> None:
    """Fold capture number `capture` into the map of `handle` (the mapper's one rule, also the
    replay's, evaluation/replay.py): the frames the sensor reports (`sense`: None, or
    (rgb, depth, capture) -> (rgb, depth), `sensing.RgbdNoise`) go to the mapping core and the
    observed space at X_WC [4, 4] (the pose the mapper assigns to the frame; camera the
    images' `PinholeCamera`), a keyframe record is kept and the counters advance. A frame with
    no valid depth (facing open space beyond z_far) maps nothing but still counts.
    rgb [H, W, 3] in [0, 1]; depth [H, W] metres; time_s the simulated time (s)."""
    if sense is not None:
        rgb, depth = sense(rgb, depth, capture)
    t0 = time.perf_counter()
    try:
        stats = handle.core.add_keyframe(rgb, depth, X_WC)
    except EmptyFrameError as e:
        stats = {"skipped": str(e)}
    handle.timer.add("mapping", time.perf_counter() - t0)
    if handle.observed is not None:
        t0 = time.perf_counter()
        handle.observed.integrate(depth, camera, X_WC)
        handle.timer.add("observed_space", time.perf_counter() - t0)
    handle.keyframes.append({"time": float(time_s), "capture": int(capture), "X_WC": X_WC, "stats": stats})
    handle.capture_count = int(capture)
    handle.version += 1


def compute_risk(handle: MapHandle, previous: RiskSnapshot | None = None,
                 region: RiskRegion | None = None, *, scenario: Scenario,
                 grid3: GridSpec) -> RiskSnapshot:
    """The risk field and the safe grid of the handle's map over `region` (None: the whole
    grid), continuing the incremental field of `previous` (`risk_local.LocalRiskField`: only
    vertices in the region that hold no value or that the map's changes can alter are
    evaluated). Without a finite cap (``risk.alpha_cap`` = 0) the whole grid is recomputed."""
    body_z = (scenario.robot.body_z_min, scenario.robot.body_z_max)
    if not np.isfinite(alpha_cap(scenario.risk)):
        rf = risk_from_map(handle.gmap, scenario, grid3)
        return _snapshot(handle, scenario, rf.planning_grid, rf.values, rf, None, None,
                         int(np.prod(rf.grid3.shape)))
    local = previous.local if previous is not None and previous.local is not None else \
        LocalRiskField(grid3, scenario.risk, body_z=body_z)
    whole = local.planning_grid
    lo, hi = (whole.lower, whole.upper) if region is None else (region.lower, region.upper)
    means, scales, opac, quats = splat_arrays_np(handle.gmap)
    n = local.update(lo, hi, means, scales, opac, quats if scenario.risk.anisotropic else None)
    box = local.box(lo, hi)
    return _snapshot(handle, scenario, box.grid, box.values, box, region, local, n)


def _snapshot(handle: MapHandle, scenario: Scenario, grid2: GridSpec, alpha: np.ndarray, field,
              region, local, evaluated: int) -> RiskSnapshot:
    """The RiskSnapshot of α [grid2.shape] metres: its safe set and observed-free mask."""
    body_z = (scenario.robot.body_z_min, scenario.robot.body_z_max)
    return RiskSnapshot(grid=grid2, alpha=alpha, safe=safe_grid(alpha, handle.observed, scenario, grid2),
                        threshold=safe_threshold(scenario.planning, scenario.robot.radius),
                        observed_free=observed_free_2d(handle.observed, grid2, body_z),
                        map_version=handle.version, capture_count=handle.capture_count,
                        field=field, region=region, local=local, evaluated=int(evaluated))


def plan_local_path(start, goal, risk: RiskSnapshot, delta: float, margin: float, *,
                    scenario: Scenario) -> LocalPlanResult:
    """One segment: `planning.plan_segment` from start to goal ([2] metres) with proxy radius δ
    and region margin (metres), its local waypoints (start excluded, the last = the subgoal;
    straight chords between them stay safe) and their forward mask."""
    cfg = dataclasses.replace(scenario.planning, region_margin=float(margin))
    free = risk.observed_free if scenario.risk.unknown_is_unsafe else None
    lp = plan_segment(risk.alpha, risk.grid, np.asarray(start, float)[:2],
                      np.asarray(goal, float)[:2], cfg, observed_free=free,
                      proxy_radius=float(delta), robot_radius=scenario.robot.radius, safe=risk.safe)
    why = f"{lp.status.value}: {lp.reason}"
    if not lp.ok:
        return LocalPlanResult(ok=False, reason=why)
    if len(lp.waypoints) == 0:
        return LocalPlanResult(ok=True, path=np.asarray(start, float)[None, :2],
                               subgoal=lp.subgoal, is_proxy=bool(lp.is_proxy), reason=why)
    passable = risk.safe if risk.safe is not None else np.ones(risk.grid.shape, bool)
    path = local_waypoints(np.asarray(lp.path, dtype=float)[:, :2], passable, risk.grid,
                           scenario.planning.waypoint_spacing)
    centers = mask_waypoints(path, start, goal, scenario.planning)
    mask = path_forward_mask(centers, risk.field, scenario.planning, scenario.camera.mount_xyz[2])
    return LocalPlanResult(ok=True, path=path, subgoal=np.asarray(lp.subgoal, float)[:2],
                           is_proxy=bool(lp.is_proxy), reason=lp.reason, mask=mask,
                           mask_centers=np.asarray(mask.centers), mask_radii=np.asarray(mask.radii))


@dataclass
class ReferencePlan:
    """A whole reference path planned segment by segment (`plan_reference`). path [K, 2] metres
    (start first, then the local waypoints of every segment); subgoals [S, 2] metres (proxy
    subgoals used); segments: one `LocalPlanResult` per planned segment; ok: every segment
    planned; reason: why not."""

    path: np.ndarray
    subgoals: np.ndarray
    segments: list
    ok: bool
    reason: str


def reference_names(n: int) -> list[str]:
    """The names of n >= 2 points of a reference path in messages: start, waypoint k, goal."""
    return ["start"] + [f"waypoint {i + 1}" for i in range(n - 2)] + ["goal"]


def plan_reference(risk: RiskSnapshot, targets, names, *, scenario: Scenario) -> ReferencePlan:
    """The loop's local plan (`plan_local_path`) through targets [M, 2] metres (start first) on
    one snapshot, segment by segment, each from where the last one ended, with the loop's
    retries (δ and the region grow, `planning.proxy_radius_for_retry`, up to
    `planning.max_explore_retries`). A segment with no plan ends the path there (ok False; the
    reason names it by `names` [M], one per target). Used by ``drake-riskview plan`` on a given
    map and by the ground-truth oracle (ruler.py) on the true clearance."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    cfg = scenario.planning
    path, subgoals, segments = [targets[0]], [], []
    for j, target in enumerate(targets[1:], start=1):
        for retry in range(cfg.max_explore_retries + 1):
            res = plan_local_path(path[-1], target, risk, proxy_radius_for_retry(cfg, retry),
                                  region_margin_for_retry(cfg, retry), scenario=scenario)
            if res.ok:
                break
        segments.append(res)
        if not res.ok:
            return ReferencePlan(np.asarray(path), np.asarray(subgoals).reshape(-1, 2), segments, False,
                                 f"segment {j} ({names[j - 1]} -> {names[j]}): {res.reason}")
        path.extend(res.path[1:] if len(res.path) and np.allclose(res.path[0], path[-1]) else res.path)
        if res.is_proxy:
            subgoals.append(res.subgoal)
    return ReferencePlan(np.asarray(path), np.asarray(subgoals).reshape(-1, 2), segments, True,
                         "every segment planned")


def choose_view(handle: MapHandle, plan: PlanSnapshot, k: int, risk: RiskSnapshot | None,
                nominal_yaw: float, *, scenario: Scenario, camera, X_BC, grid2: GridSpec,
                select=None):
    """The NBV yaw at local waypoint k of `plan`: `select` (default `nbv.select_view`; the
    ablations pass nbv's other view rules, same signature) over the splats in the plan's forward
    mask, weighted by proximity on the snapshot's safe grid (the risk region; grid2, all free,
    before the first snapshot). -> (yaw, eig, nominal_eig)."""
    gmap = handle.gmap
    if gmap is None or len(gmap) == 0:
        return nominal_yaw, 0.0, 0.0
    p = np.asarray(plan.path[k], dtype=float)
    means = gmap.means.detach().double().numpy()
    if plan.mask is not None:
        mask = np.asarray(plan.mask.contains(means), dtype=bool)
    else:
        mask = np.ones(len(means), dtype=bool)
    grid, free = (risk.grid, risk.safe) if risk is not None else (grid2, np.ones(grid2.shape, dtype=bool))
    c = scenario.nbv
    sel = np.nonzero(mask)[0]  # the objective reads only the masked splats' weights
    weights = np.zeros(len(means))
    weights[sel] = proximity_weights(grid, free, p, means[sel], c.weight_a, c.weight_b, c.unreachable_distance)
    select = select_view if select is None else select
    coverage = coverage_cells(handle, plan, p, grid, free, scenario=scenario, camera=camera, X_BC=X_BC)
    res = select(gmap, p, nominal_yaw, camera, X_BC, mask, weights, c, render_cfg=scenario.render,
                 prior=getattr(handle.core, "prior_for", None),  # a prior computed when read
                 depth_weight=scenario.mapping.depth_weight, coverage=coverage)
    return float(res.yaw), float(res.eig), float(res.nominal_eig)


def sensed_range(scenario: Scenario, camera) -> float:
    """Metres: the farthest depth the camera returns (its far plane, or the sensing profile's
    range limit when nearer)."""
    limit = sensor_model(scenario.sensing).depth_max_range
    return min(float(camera.far), limit) if limit > 0 else float(camera.far)


def coverage_cells(handle: MapHandle, plan: PlanSnapshot, p_WB: np.ndarray, grid: GridSpec,
                   free: np.ndarray, *, scenario: Scenario, camera, X_BC) -> UnseenCells | None:
    """The coverage term's cells at base position p_WB [2] metres (`coverage.unseen_cells`): the
    never-observed cells of the plan's forward mask (the whole grid without a mask) that a
    camera there could see, weighted on the NBV's proximity graph (grid, free); None unless
    ``nbv.objective`` is fisher_coverage and the handle has an observed space."""
    c = scenario.nbv
    if NbvObjective(c.objective) is not NbvObjective.FISHER_COVERAGE or handle.observed is None:
        return None
    if plan.mask is None:
        region, box = (lambda q: np.ones(len(q), bool)), None
    else:
        region, box = plan.mask.contains, plan.mask.xy_bounds()
    p_WO = np.r_[np.asarray(p_WB, float)[:2], float(np.asarray(X_BC)[2, 3])]

    def weights(q):
        return proximity_weights(grid, free, p_WB, q, c.weight_a, c.weight_b, c.unreachable_distance)

    d = handle.gmap.parameters_per_splat(PARAM_SETS[c.param_set])
    return unseen_cells(handle.observed, region, p_WO, sensed_range(scenario, camera), weights, d, box)


def default_cores(scenario: Scenario, bounds_min, bounds_max, *, camera, X_BC) -> LoopCores:
    """The real cores for `scenario`: mapping.SplatMapper + observed space, the AV@R risk field,
    planning.plan_segment + forward_mask, and nbv.select_view with proximity weights (or the
    nominal view when ``scenario.nbv.enabled`` is false)."""
    grid3 = risk_grid(scenario, bounds_min, bounds_max)
    nbv = functools.partial(choose_view, scenario=scenario, camera=camera, X_BC=X_BC,
                            grid2=grid3.project_2d())
    return LoopCores(
        make_mapping_core=functools.partial(make_mapping_core, scenario, camera, grid3),
        compute_risk=functools.partial(compute_risk, scenario=scenario, grid3=grid3),
        plan=functools.partial(plan_local_path, scenario=scenario),
        nbv=nbv if scenario.nbv.enabled else None)
