"""Adapters from the algorithm modules (mapping, risk_field, observed, planning, eig, nbv) to the
callables the loop's systems wrap (`LoopCores`). Kept here so each system stays a thin shell
and the algorithm modules keep their own APIs."""

from __future__ import annotations

import math

import numpy as np

from drake_riskview.config import Scenario
from drake_riskview.grid import GridSpec
from drake_riskview.systems.builder import LoopCores
from drake_riskview.systems.handles import MapHandle, RiskSnapshot
from drake_riskview.systems.planner import LocalPlanResult


def splat_arrays_np(gmap):
    """(means [N,3], scales [N,1|3], opacities [N], quats [N,4] | None) as float64 numpy."""
    import torch

    with torch.no_grad():
        means = gmap.means.detach().double().cpu().numpy()
        scales = gmap.scales().detach().double().cpu().numpy()
        opac = gmap.opacities().detach().double().cpu().numpy()
        quats = None if gmap.quats is None else gmap.quats.detach().double().cpu().numpy()
    return means, scales, opac, quats


def risk_grid(scenario: Scenario, bounds_min, bounds_max) -> GridSpec:
    """The 3-D risk grid over the scene's x-y bounds (plus `loop.risk_margin_m`) and the
    robot's body heights."""
    from drake_riskview.risk_field import ground_grid

    m = scenario.loop.risk_margin_m
    lo = np.asarray(bounds_min, float)[:2] - m
    hi = np.asarray(bounds_max, float)[:2] + m
    return ground_grid(lo, hi, scenario.risk, (scenario.robot.body_z_min, scenario.robot.body_z_max))


def risk_from_map(gmap, scenario: Scenario, grid3: GridSpec):
    """A `risk_field.RiskField` computed from a GaussianMap on grid3 (full recomputation)."""
    from drake_riskview.risk_field import RiskField as RiskFieldCore

    rf = RiskFieldCore(grid3, scenario.risk,
                       body_z=(scenario.robot.body_z_min, scenario.robot.body_z_max))
    means, scales, opac, quats = splat_arrays_np(gmap)
    if len(means):
        rf.compute(means, scales, opac, quats if scenario.risk.anisotropic else None)
    return rf


def observed_free_2d(observed, grid2: GridSpec, body_z) -> np.ndarray | None:
    """The observed-free mask of `observed` on the 2-D planning grid, or None if unknown."""
    if observed is None:
        return None
    free = np.asarray(observed.free_mask_2d(body_z), dtype=bool)
    return free if free.shape == tuple(grid2.shape) else None


def known_clear(free: np.ndarray, observed, grid2: GridSpec, body_z, radius: float) -> np.ndarray:
    """Observed-free cells whose robot footprint (a disk of `radius` metres) holds neither a
    never-observed nor an observed-occupied cell, [grid2.shape] bool.

    The risk field only knows the surfaces the map has splats for: next to an unseen face of an
    obstacle (its cells are UNKNOWN) or a surface whose splats are missing or were pruned (its
    cells are OCCUPIED: depth rays ended there) α is large although the obstacle is close.
    Requiring the robot's whole footprint to be observed free closes both gaps; the depth
    measurements are an independent witness next to the splat map."""
    from scipy import ndimage

    from drake_riskview.observed import FREE

    col = np.asarray(observed.column_state(body_z))
    blocked = (col != FREE) & ~free if col.shape == free.shape else ~free
    # Conservative in the cell size: a blocked cell whose square can reach into the footprint,
    # i.e. whose centre lies within radius + h/√2 (half the cell diagonal), blocks the cell.
    reach = radius + grid2.spacing * math.sqrt(0.5)
    n = int(np.ceil(reach / grid2.spacing))
    ii, jj = np.mgrid[-n:n + 1, -n:n + 1]
    disk = (ii**2 + jj**2) * grid2.spacing**2 <= reach**2 + 1e-12
    near_blocked = ndimage.binary_dilation(blocked, structure=disk)
    return free & ~near_blocked


def safe_waypoints(
    path: np.ndarray,  # [K, 2] metres, the dense A* cell path (start first)
    passable: np.ndarray,  # [grid.shape] bool, cells the robot may cross
    grid: GridSpec,  # the 2-D planning grid
    spacing: float,  # metres, the target arc length between waypoints
) -> np.ndarray:
    """Local waypoints from an A* path, start excluded, end included, [M, 2] metres.

    Like `planning.extract_waypoints` (a waypoint every `spacing` metres of arc length), but the
    base drives in straight lines between waypoints, and a chord between two path cells can cut a
    corner of an unsafe region that the path itself goes around. So a waypoint is also placed
    wherever the chord from the previous one to the next path cell would leave the passable
    cells (checked every half grid spacing): every segment the robot drives stays in cells
    that are passable or on the A* path.
    """
    path = np.asarray(path, dtype=float)[:, :2]
    if len(path) < 2:
        return path.copy()
    ok = np.asarray(passable, dtype=bool).copy()
    cells = np.clip(grid.world_to_index(path), 0, np.asarray(grid.shape) - 1)
    ok[cells[:, 0], cells[:, 1]] = True  # the path's own cells (the start may be unsafe)
    step = 0.5 * grid.spacing

    def chord_ok(a, b) -> bool:
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts = a + (np.arange(n + 1)[:, None] / n) * (b - a)
        idx = grid.world_to_index(pts)
        inside = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
        return bool(np.all(inside) and np.all(ok[idx[:, 0], idx[:, 1]]))

    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    picks, last, arc = [], 0, 0.0
    for i in range(1, len(path)):
        arc += seg[i - 1]
        if i == len(path) - 1:
            break
        if arc >= spacing - 1e-9 or not chord_ok(path[last], path[i + 1]):
            picks.append(i)
            last, arc = i, 0.0
    picks.append(len(path) - 1)
    return path[picks].copy()


def default_cores(scenario: Scenario, bounds_min, bounds_max, *, camera, X_BC) -> LoopCores:
    """The real cores for `scenario`: mapping.SplatMapper + observed space, the AV@R risk field,
    planning.plan_segment + forward_mask, and nbv.select_view with proximity weights (or the
    nominal view when ``scenario.nbv.enabled`` is false)."""
    from drake_riskview import mapping

    grid3 = risk_grid(scenario, bounds_min, bounds_max)
    grid2 = grid3.project_2d()
    gamma = scenario.planning.gamma

    body_z = (scenario.robot.body_z_min, scenario.robot.body_z_max)
    ref0 = np.asarray(scenario.reference_waypoints[0], float)[:2]

    def make_mapping_core():
        from drake_riskview.observed import ObservedSpace

        core = mapping.SplatMapper(camera, scenario.mapping, scenario.render)
        observed = ObservedSpace(grid3, scenario.risk)
        # The robot stands on its own footprint, which its forward camera cannot see.
        r = max(scenario.robot.radius, scenario.loop.start_free_half_size)
        observed.mark_free_box([ref0[0] - r, ref0[1] - r, body_z[0]], [ref0[0] + r, ref0[1] + r, body_z[1]])
        return core, observed

    def compute_risk(handle: MapHandle) -> RiskSnapshot:
        rf = risk_from_map(handle.gmap, scenario, grid3)
        alpha = rf.values
        free = observed_free_2d(handle.observed, grid2, body_z)
        safe = alpha >= gamma
        if free is not None and scenario.risk.unknown_is_unsafe:
            safe = safe & known_clear(free, handle.observed, grid2, body_z,
                                      scenario.robot.radius)
        return RiskSnapshot(grid=grid2, alpha=alpha, safe=safe, observed_free=free,
                            map_version=handle.version, capture_count=handle.capture_count,
                            field=rf)

    def plan(start, goal, risk: RiskSnapshot, delta: float, margin: float) -> LocalPlanResult:
        import dataclasses

        from drake_riskview import planning

        cfg = dataclasses.replace(scenario.planning, region_margin=float(margin))
        free = risk.observed_free if scenario.risk.unknown_is_unsafe else None
        lp = planning.plan_segment(risk.alpha, risk.grid, np.asarray(start, float)[:2],
                                   np.asarray(goal, float)[:2], cfg, observed_free=free,
                                   proxy_radius=float(delta))
        if not lp.ok or len(lp.waypoints) == 0:
            return LocalPlanResult(ok=bool(lp.ok), path=np.asarray(start, float)[None, :2],
                                   subgoal=lp.subgoal, is_proxy=bool(lp.is_proxy),
                                   reason=f"{lp.status.value}: {lp.reason}") if lp.ok else \
                LocalPlanResult(ok=False, reason=f"{lp.status.value}: {lp.reason}")
        # Start excluded, last = subgoal; straight chords between them stay safe.
        passable = risk.safe if risk.safe is not None else np.ones(risk.grid.shape, bool)
        path = safe_waypoints(np.asarray(lp.path, dtype=float)[:, :2], passable, risk.grid,
                              scenario.planning.waypoint_spacing)
        a_path = risk.field.at(path) if risk.field is not None else np.full(len(path), np.inf)
        a_path = np.where(np.isfinite(a_path), a_path, np.where(a_path > 0, a_path, 0.0))
        mask = planning.forward_mask(path, a_path, scenario.planning.mask_beta1,
                                     scenario.planning.mask_beta2)
        return LocalPlanResult(ok=True, path=path, subgoal=np.asarray(lp.subgoal, float)[:2],
                               is_proxy=bool(lp.is_proxy), reason=lp.reason, mask=mask,
                               mask_centers=np.asarray(mask.centers), mask_radii=np.asarray(mask.radii))

    def nbv(handle: MapHandle, plan_snap, k: int, risk, nominal_yaw: float):
        from drake_riskview import eig as eig_mod
        from drake_riskview import nbv as nbv_mod

        gmap = handle.gmap
        if gmap is None or len(gmap) == 0:
            return nominal_yaw, 0.0, 0.0
        p = np.asarray(plan_snap.path[k], dtype=float)
        means = gmap.means.detach().double().numpy()
        if plan_snap.mask is not None:
            mask = np.asarray(plan_snap.mask.contains(means), dtype=bool)
        else:
            mask = np.ones(len(means), dtype=bool)
        free = risk.safe if risk is not None else np.ones(grid2.shape, dtype=bool)
        c = scenario.nbv
        weights = eig_mod.proximity_weights(grid2, free, p, means, c.weight_a, c.weight_b,
                                            c.unreachable_distance)
        res = nbv_mod.select_view(gmap, p, nominal_yaw, camera, X_BC, mask, weights, c,
                                  render_cfg=scenario.render)
        return float(res.yaw), float(res.eig), float(res.nominal_eig)

    return LoopCores(make_mapping_core=make_mapping_core, compute_risk=compute_risk, plan=plan,
                     nbv=nbv if scenario.nbv.enabled else None,
                     extra={"grid3": grid3, "grid2": grid2})
