"""The Algorithm-1 supervisor as a pure step function: per reference waypoint, safe grid -> proxy
subgoal if needed -> A* -> forward mask; frontier exploration when no proxy subgoal exists (look
around, drive to the best reachable frontier of `exploration.select_frontier`, look around
there, replan with a wider δ and region); a terminal `SupervisorPhase` at the end.

`supervisor_step(state, ...) -> state` never mutates its input and has no Drake imports;
`systems.planner.LocalPlanner` calls it on every tick. The planning core is passed in as
`plan_fn(start [2] m, goal [2] m, risk: RiskSnapshot, delta m, margin m) -> LocalPlanResult`
(cores.py builds the real one)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drake_riskview.config import LoopConfig, PlanningConfig, Scenario
from drake_riskview.exploration import escape_path, nearest_to_goal, select_frontier
from drake_riskview.planning import (
    local_waypoints,
    proxy_radius_for_retry,
    region_margin_for_retry,
)
from drake_riskview.protocol import (
    SEED_REASON,
    LocalPlanResult,
    PlanKind,
    PlanSnapshot,
    Progress,
    RiskRegion,
    RiskSnapshot,
    SupervisorPhase,
)

PlanFn = Callable[..., LocalPlanResult]
NO_PLAN = PlanSnapshot(plan_id=0, kind=PlanKind.NONE, path=np.zeros((0, 2)))


@dataclass
class SupervisorState:
    """The supervisor's memory (small; Drake copies it at every update)."""

    segment: int = 1  # index of the reference waypoint pursued (0 is the start)
    plan: PlanSnapshot | None = None
    next_id: int = 1
    phase: SupervisorPhase = SupervisorPhase.RUNNING
    reason: str = ""
    retries: int = 0  # exploration retries since the last progress (δ and the region grow)
    segment_explorations: int = 0  # look-arounds + frontier moves for the pursued waypoint
    # Places explored for the pursued waypoint, (x, y) metres: where the robot looked around and
    # frontiers the planner could not reach; frontiers near them are not chosen again.
    visited: tuple = ()
    approached: tuple = ()  # approach targets (x, y) metres for the pursued waypoint, each once
    plans_this_segment: int = 0
    best_distance: float = math.inf  # closest approach (metres) to the pursued waypoint so far
    plans: int = 0
    proxies: int = 0
    explorations: int = 0
    events: list = field(default_factory=list)  # (time, text) log for the report
    # Every proxy subgoal planned to, (x, y) metres, for the report's top-down figure.
    proxy_subgoals: tuple = ()


def reference_resolution(loop: LoopConfig, planning: PlanningConfig, grid_spacing: float) -> float:
    """How close (metres) two reference waypoints may lie for the supervisor to pursue each:
    a waypoint within `loop.goal_tolerance` plus a planning cell's diagonal (`grid_spacing`
    metres, risk.grid_spacing) of the one before is reached by the same move, or its plan ends
    inside the tolerance (no progress); an unsafe waypoint is pursued through a proxy subgoal
    anywhere within `planning.proxy_radius` of it, so for two waypoints closer than that the
    progress test (a proxy closer to the waypoint than the robot) cannot tell them apart."""
    return max(planning.proxy_radius, loop.goal_tolerance + math.sqrt(2.0) * grid_spacing)


def thin_reference(reference: np.ndarray, min_spacing: float) -> np.ndarray:
    """The reference waypoints (reference [M, D] metres, the first the start, the last the goal)
    the supervisor can resolve: each intermediate waypoint closer than `min_spacing` metres to
    the last one kept is dropped, and so is the last kept intermediate one when it lies that
    close to the goal; start and goal always stay. -> [M', D], M' >= 2."""
    w = np.asarray(reference, dtype=float)
    kept = [0]
    for k in range(1, len(w) - 1):
        if np.linalg.norm(w[k] - w[kept[-1]]) >= min_spacing:
            kept.append(k)
    if len(kept) > 1 and np.linalg.norm(w[-1] - w[kept[-1]]) < min_spacing:
        kept.pop()
    return w[kept + [len(w) - 1]]


def planner_reference(scenario: Scenario) -> np.ndarray:
    """The reference path [M', 2] (x, y metres) the loop's supervisor pursues: the scenario's
    waypoints thinned to its resolution (`thin_reference`, `reference_resolution`)."""
    reference = np.asarray(scenario.reference_waypoints, dtype=float)[:, :2]
    return thin_reference(reference, reference_resolution(scenario.loop, scenario.planning,
                                                          scenario.risk.grid_spacing))


def look_plan(plan_id: int, yaw0: float, views: int, segment: int, reason: str) -> PlanSnapshot:
    """Turn in place through `views` yaws evenly spread over a full turn, starting at yaw0."""
    yaws = yaw0 + 2.0 * math.pi * np.arange(max(1, views)) / max(1, views)
    return PlanSnapshot(plan_id=plan_id, kind=PlanKind.LOOK, path=np.zeros((0, 2)), yaws=yaws,
                        segment=segment, reason=reason)


def path_plan(plan_id: int, result: LocalPlanResult, segment: int, *, subgoal, is_proxy: bool,
              reason: str, explore: bool = False) -> PlanSnapshot:
    """The PATH command for a planning result (its path and forward mask)."""
    return PlanSnapshot(
        plan_id=plan_id, kind=PlanKind.PATH, path=np.asarray(result.path, dtype=float)[:, :2],
        subgoal=None if subgoal is None else np.asarray(subgoal, dtype=float)[:2],
        is_proxy=bool(is_proxy), segment=segment, reason=reason, mask=result.mask,
        mask_centers=result.mask_centers, mask_radii=result.mask_radii, explore=explore)


def ready_to_plan(s: SupervisorState, risk: RiskSnapshot | None, progress: Progress) -> bool:
    """The handshake: the current plan is done (``progress.done_plan_id``) and the risk field
    includes every capture the controller asked for (``risk.capture_count``)."""
    if s.phase != SupervisorPhase.RUNNING:
        return False
    if s.plan is None:
        return True
    if progress.done_plan_id < s.plan.plan_id:
        return False
    return risk is not None and risk.capture_count >= progress.captures_requested


def _moves(result: LocalPlanResult, p: np.ndarray, tolerance: float) -> bool:
    """The result is a path whose end lies farther than `tolerance` metres from p."""
    return (result.ok and result.path is not None and len(result.path) >= 1
            and np.linalg.norm(np.asarray(result.path)[-1, :2] - p) > tolerance)


def _recedes(result: LocalPlanResult, p: np.ndarray, goal: np.ndarray) -> bool:
    """The result leads to a proxy subgoal no closer to the goal ([2] m) than the robot at p
    ([2] m): a δ widened by retries makes argmax α pick safer cells ever farther from it."""
    return (result.is_proxy and result.subgoal is not None
            and np.linalg.norm(np.asarray(result.subgoal, float)[:2] - goal) >= np.linalg.norm(p - goal))


def _advance(s: SupervisorState, time_s: float, reference: np.ndarray, p: np.ndarray,
             loop: LoopConfig) -> None:
    """Step `s.segment` past every reference waypoint reached (or whose proxy was reached by the
    plan just finished; an exploration move's end does not count). Mutates s."""
    last = s.plan
    while s.segment < len(reference):
        goal = np.asarray(reference[s.segment][:2], dtype=float)
        final = s.segment == len(reference) - 1
        at_goal = np.linalg.norm(p - goal) <= loop.goal_tolerance
        finished_proxy = (
            last.kind == PlanKind.PATH and last.is_proxy and not last.explore
            and last.segment == s.segment and not final
            and last.subgoal is not None and np.linalg.norm(p - last.subgoal) <= loop.goal_tolerance
        )
        if not (at_goal or finished_proxy):
            return
        s.events.append((time_s, f"reached waypoint {s.segment}{'' if at_goal else ' (proxy)'}"))
        s.segment += 1
        s.retries = 0
        s.segment_explorations = 0
        s.visited = ()
        s.approached = ()
        s.plans_this_segment = 0
        s.best_distance = math.inf
        last = NO_PLAN


def _stop(s: SupervisorState, phase: SupervisorPhase, reason: str) -> SupervisorState:
    s.phase, s.reason = phase, reason
    return s


def _command(s: SupervisorState, time_s: float, plan: PlanSnapshot, event: str) -> SupervisorState:
    """Send `plan` (the next plan id) and log `event`. Mutates s."""
    s.plan = plan
    s.next_id += 1
    s.events.append((time_s, event))
    return s


def _accept(s: SupervisorState, time_s: float, result: LocalPlanResult,
            last: PlanSnapshot) -> SupervisorState:
    """Command the planned path to the (proxy) subgoal of the current segment. Mutates s."""
    if result.is_proxy:
        s.proxies += 1
        if result.subgoal is not None:
            s.proxy_subgoals = s.proxy_subgoals + (
                tuple(float(v) for v in np.asarray(result.subgoal, dtype=float)[:2]),)
    if last.kind == PlanKind.PATH and not result.is_proxy:
        s.retries = 0
    target = "proxy" if result.is_proxy else "waypoint"
    return _command(s, time_s, path_plan(s.next_id, result, s.segment, subgoal=result.subgoal,
                                         is_proxy=result.is_proxy, reason=result.reason),
                    f"plan {s.next_id}: {len(result.path)} waypoints to {target} {s.segment}")


def _give_up(s: SupervisorState, time_s: float, goal: np.ndarray, why: str) -> SupervisorState:
    """Stop UNREACHABLE at the current waypoint with `why` (and the exploration count)."""
    where = [round(float(v), 3) for v in goal]
    why = f"waypoint {s.segment} {where}: {why} after {s.segment_explorations} explorations"
    s.events.append((time_s, why))
    return _stop(s, SupervisorPhase.UNREACHABLE, why)


def _approach(s: SupervisorState, p, goal, risk: RiskSnapshot, plan_fn: PlanFn,
              loop: LoopConfig, planning: PlanningConfig):
    """(target [2] m, planning result) of a move to the reachable safe cell nearest the goal
    (`exploration.nearest_to_goal`) when it reaches the goal (lies within `loop.goal_tolerance`
    of it) or lies more than the tolerance closer to it than the robot, and is not within
    `loop.explore_visited_radius` of an earlier approach target; else None. Places merely
    looked around at do not block it: the cell nearest the goal may lie beside one."""
    near = nearest_to_goal(risk.safe, risk.grid, p, goal, planning.connectivity)
    if near is None:
        return None
    target, cost = near
    to_goal, tol = np.linalg.norm(target - goal), loop.goal_tolerance
    if not (to_goal <= tol < np.linalg.norm(p - goal) or to_goal < np.linalg.norm(p - goal) - tol):
        return None
    if any(np.linalg.norm(target - np.asarray(v)) <= loop.explore_visited_radius for v in s.approached):
        return None
    result = plan_fn(p, target, risk, planning.proxy_radius, max(planning.region_margin, cost))
    # Any move: a short one may be the last step into the goal's tolerance (the base stops on
    # the path's end), and a gain beyond the tolerance is longer than it anyway.
    return (target, result) if _moves(result, p, 0.0) else None


def _frontier_move(s: SupervisorState, *, p, goal, risk: RiskSnapshot, plan_fn: PlanFn,
                   loop: LoopConfig, planning: PlanningConfig):
    """(frontier, planning result) of the best reachable frontier that a local path reaches
    (`exploration.select_frontier` on the snapshot's safe set), or None when none remains.
    A frontier the planner cannot reach joins `s.visited`. Mutates s."""
    while True:
        f = select_frontier(risk.safe, _observed(risk), risk.alpha, risk.grid, p, goal,
                            gamma=risk.threshold, connectivity=planning.connectivity,
                            reach=loop.frontier_reach, visited=s.visited,
                            visited_radius=loop.explore_visited_radius)
        if f is None:
            return None
        # A box around start -> frontier widened by the path cost holds the whole safe path.
        result = plan_fn(p, f.point, risk, planning.proxy_radius,
                         max(planning.region_margin, f.path_cost))
        if _moves(result, p, loop.goal_tolerance):
            return f, result
        s.visited = s.visited + (tuple(float(v) for v in f.point),)


def _observed(risk: RiskSnapshot) -> np.ndarray:
    """The snapshot's observed-free mask (everything when unknown space is not tracked)."""
    return risk.observed_free if risk.observed_free is not None else np.ones(risk.grid.shape, bool)


def _escape(risk: RiskSnapshot, p: np.ndarray, planning: PlanningConfig) -> LocalPlanResult | None:
    """The path out of the unsafe set when the robot stands in it (`exploration.escape_path`),
    as local waypoints; None when the planner can start from the robot's cell or no way out
    exists."""
    cells = escape_path(risk.safe, _observed(risk), risk.alpha, risk.grid, p, planning.connectivity,
                        risk.threshold)
    if cells is None or len(cells) < 2:
        return None
    path = local_waypoints(cells, risk.safe, risk.grid, planning.waypoint_spacing)
    return LocalPlanResult(ok=True, path=path, subgoal=path[-1], is_proxy=True,
                           reason="escape the unsafe set")


def _look_toward(s: SupervisorState, time_s: float, p, goal, loop: LoopConfig,
                 why: str) -> SupervisorState:
    """An exploration look-around of `loop.explore_views` yaws starting toward the waypoint.
    Mutates s."""
    s.retries += 1
    s.explorations += 1
    s.segment_explorations += 1
    toward = math.atan2(goal[1] - p[1], goal[0] - p[0])
    plan = look_plan(s.next_id, toward, loop.explore_views, s.segment, f"explore: {why}")
    return _command(s, time_s, plan, f"explore #{s.segment_explorations} at waypoint "
                                     f"{s.segment}: look around ({why})")


def _explore(s: SupervisorState, time_s: float, *, p, goal, why: str, last: PlanSnapshot,
             risk: RiskSnapshot, plan_fn: PlanFn, loop: LoopConfig,
             planning: PlanningConfig) -> SupervisorState:
    """No path (or no progress): leave the unsafe set if the robot stands in it; else look
    around here (starting toward the goal) unless the last plan just did; else approach the
    goal (the reachable safe cell nearest it) if that gains more than the goal tolerance; else
    drive to the best reachable frontier not chosen before (the loop looks around at the end of every
    exploration move). UNREACHABLE when no reachable frontier remains (after looks that refine
    the map, up to `planning.max_explore_retries` retries) or `loop.max_explorations`
    explorations of this waypoint are used up. Mutates s."""
    if s.segment_explorations >= loop.max_explorations:
        return _give_up(s, time_s, goal, f"exploration budget used up "
                                         f"(loop.max_explorations={loop.max_explorations}); {why}")
    head = f"explore #{s.segment_explorations + 1} at waypoint {s.segment}"
    escape = _escape(risk, p, planning)
    if escape is not None:
        plan = path_plan(s.next_id, escape, s.segment, subgoal=escape.subgoal, is_proxy=True,
                         reason=f"explore (escape): {why}", explore=True)
        event = f"{head}: escape the unsafe set to {np.round(escape.subgoal, 2).tolist()} ({why})"
    elif last.kind != PlanKind.LOOK:
        return _look_toward(s, time_s, p, goal, loop, why)
    elif (approach := _approach(s, p, goal, risk, plan_fn, loop, planning)) is not None:
        target, result = approach
        s.visited = s.visited + (tuple(float(v) for v in target),)
        s.approached = s.approached + (tuple(float(v) for v in target),)
        plan = path_plan(s.next_id, result, s.segment, subgoal=np.asarray(result.path)[-1],
                         is_proxy=True, reason=f"explore (approach): {why}", explore=True)
        event = f"{head}: approach the goal to {np.round(target, 2).tolist()} ({why})"
    else:
        s.visited = s.visited + (tuple(float(v) for v in p),)
        move = _frontier_move(s, p=p, goal=goal, risk=risk, plan_fn=plan_fn, loop=loop,
                              planning=planning)
        if move is None and s.retries < planning.max_explore_retries:
            # Nothing left to explore, but more views refine the map here (α near the goal
            # rises as its splats shrink): look again, with a wider δ, a few times.
            return _look_toward(s, time_s, p, goal, loop, f"refine the map; {why}")
        if move is None:
            return _give_up(s, time_s, goal, f"no reachable frontier; {why}")
        f, result = move
        s.visited = s.visited + (tuple(float(v) for v in f.point),)
        plan = path_plan(s.next_id, result, s.segment, subgoal=np.asarray(result.path)[-1],
                         is_proxy=True, reason=f"explore (frontier): {why}", explore=True)
        event = (f"{head}: frontier move to {np.round(f.point, 2).tolist()} "
                 f"(score {f.score:.2f} m; {why})")
    s.retries += 1
    s.explorations += 1
    s.segment_explorations += 1
    return _command(s, time_s, plan, event)


def risk_region(s: SupervisorState, *, pose: np.ndarray, reference: np.ndarray,
                loop: LoopConfig, planning: PlanningConfig) -> RiskRegion:
    """The x-y box where the next plan reads α: the local region (`planning.segment_region`)
    from the pose [3] to the reference waypoint that `supervisor_step` would pursue now, with
    the widest margin of the current retries, plus `loop.risk_region_margin_m`."""
    t = dataclasses.replace(s, events=[])
    p = np.asarray(pose[:2], dtype=float)
    if t.plan is not None:
        _advance(t, 0.0, reference, p, loop)
    goal = np.asarray(reference[min(t.segment, len(reference) - 1)][:2], dtype=float)
    m = region_margin_for_retry(planning, s.retries) + loop.risk_region_margin_m
    return RiskRegion(tuple(float(v) for v in np.minimum(p, goal) - m),
                      tuple(float(v) for v in np.maximum(p, goal) + m))


def supervisor_step(
    s: SupervisorState,
    *,
    time_s: float,
    reference: np.ndarray,  # [M, 2] metres, reference waypoints (the first is the start)
    pose: np.ndarray,  # [3] x, y (metres), yaw (radians)
    risk: RiskSnapshot | None,
    progress: Progress,
    plan_fn: PlanFn,
    loop: LoopConfig,
    planning: PlanningConfig,
) -> SupervisorState:
    """One supervisor tick; returns the new state (`s` itself when there is nothing to do).

    Waits while a plan executes; once it is done and the risk field includes every capture, it
    advances along the reference, then plans the next local path. No path or no progress
    triggers exploration (δ and the region grow over the first `planning.max_explore_retries`
    retries). It stops UNREACHABLE, with the reason, when no reachable frontier remains or a
    budget runs out (`loop.max_explorations`, `loop.max_plans_per_waypoint`)."""
    if not ready_to_plan(s, risk, progress):
        return s
    s = dataclasses.replace(s, events=list(s.events))
    if s.plan is None:  # seed the map: look around at the start
        return _command(s, time_s, look_plan(s.next_id, float(pose[2]), loop.seed_views,
                                             s.segment, SEED_REASON), "seed look-around")
    p = np.asarray(pose[:2], dtype=float)
    segment_before = s.segment
    _advance(s, time_s, reference, p, loop)
    last = s.plan if s.segment == segment_before else NO_PLAN
    if s.segment >= len(reference):
        return _stop(s, SupervisorPhase.GOAL_REACHED, "reached the final reference waypoint")
    if s.plans_this_segment >= loop.max_plans_per_waypoint:
        return _stop(s, SupervisorPhase.UNREACHABLE,
                     f"waypoint {s.segment} {reference[s.segment]} not reached after "
                     f"{s.plans_this_segment} local plans (budget loop.max_plans_per_waypoint)")
    goal = np.asarray(reference[s.segment][:2], dtype=float)
    if last.kind == PlanKind.PATH and last.explore and s.segment_explorations < loop.max_explorations:
        return _look_toward(s, time_s, p, goal, loop, "observe at the end of an exploration move")
    dist = float(np.linalg.norm(p - goal))
    if dist < s.best_distance - loop.goal_tolerance:
        s.retries = 0  # real progress towards the waypoint: exploration starts afresh
    s.best_distance = min(s.best_distance, dist)
    retry = min(s.retries, planning.max_explore_retries)
    result = plan_fn(p, goal, risk, proxy_radius_for_retry(planning, retry),
                     region_margin_for_retry(planning, retry))
    s.plans += 1
    s.plans_this_segment += 1
    at_final_goal = (result.ok and not result.is_proxy and result.subgoal is not None
                     and np.linalg.norm(p - np.asarray(result.subgoal)) <= loop.goal_tolerance)
    if (_moves(result, p, loop.goal_tolerance) and not _recedes(result, p, goal)) or at_final_goal:
        return _accept(s, time_s, result, last)
    why = result.reason if not result.ok else (
        "proxy subgoal at the current pose (no progress)" if not _moves(result, p, loop.goal_tolerance)
        else "proxy subgoal no closer to the waypoint than the robot (no progress)")
    return _explore(s, time_s, p=p, goal=goal, why=why, last=last, risk=risk, plan_fn=plan_fn,
                    loop=loop, planning=planning)
