"""LocalPlanner: the Algorithm-1 supervisor (safe grid -> proxy subgoal -> A* -> mask) as a
LeafSystem, around a pure step function `planner_step` that tests can drive directly."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from drake_riskview.config import LoopConfig, PlanningConfig
from drake_riskview.errors import InputError
from drake_riskview.systems.handles import PlannerStatus, PlanSnapshot, Progress, StageTimer
from drake_riskview.systems.risk import _Empty, snapshot_or_none


@dataclass(frozen=True)
class LocalPlanResult:
    """What a planning core returns for one segment (adapter over planning.LocalPlan).

    ok: a path exists; path [K, 2] metres (first point at the start); subgoal [2] metres;
    is_proxy: the subgoal replaces an unsafe goal; reason: why planning failed (when not ok).
    mask: the forward-mask object (or None); mask_centers [K, 2|3], mask_radii [K] metres.
    """

    ok: bool
    path: np.ndarray | None = None
    subgoal: np.ndarray | None = None
    is_proxy: bool = False
    reason: str = ""
    mask: object = None
    mask_centers: np.ndarray | None = None
    mask_radii: np.ndarray | None = None


# plan_fn(start [2] m, goal [2] m, risk: RiskSnapshot, delta m, margin m) -> LocalPlanResult
PlanFn = Callable[..., LocalPlanResult]


@dataclass
class PlannerState:
    """The supervisor's memory (small; copied by Drake at every update)."""

    segment: int = 1  # index of the reference waypoint pursued (0 is the start)
    plan: PlanSnapshot | None = None
    next_id: int = 1
    state: str = "running"
    reason: str = ""
    retries: int = 0  # exploration retries since the last progress
    plans_this_segment: int = 0
    best_distance: float = math.inf  # closest approach (metres) to the pursued waypoint so far
    plans: int = 0
    proxies: int = 0
    explorations: int = 0
    events: list = field(default_factory=list)  # (time, text) log for the report
    # Every proxy subgoal planned to, (x, y) metres, for the report's top-down figure.
    proxy_subgoals: tuple = ()


def look_plan(plan_id: int, yaw0: float, views: int, segment: int, reason: str) -> PlanSnapshot:
    """Turn in place through `views` yaws evenly spread over a full turn, starting at yaw0."""
    yaws = yaw0 + 2.0 * math.pi * np.arange(max(1, views)) / max(1, views)
    return PlanSnapshot(plan_id=plan_id, kind="look", path=np.zeros((0, 2)), yaws=yaws,
                        segment=segment, reason=reason)


def frontier_goal(risk, p: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """The safe cell connected to the robot's cell that lies closest to `goal` ([2] metres),
    or None when the robot's cell is not safe. Exploration drives there when no proxy subgoal
    exists within δ of the goal: it is the edge of the known safe space facing the goal."""
    from scipy import ndimage

    grid, safe = risk.grid, np.asarray(risk.safe, dtype=bool)
    idx = grid.world_to_index(p)
    if not grid.contains_index(idx) or not safe[tuple(idx)]:
        return None
    labels, _ = ndimage.label(safe, structure=np.ones((3, 3), dtype=int))
    comp = np.argwhere(labels == labels[tuple(idx)])
    pts = grid.index_to_world(comp)
    return pts[int(np.argmin(np.linalg.norm(pts - goal, axis=1)))]


def planner_step(
    s: PlannerState,
    *,
    time_s: float,
    reference: np.ndarray,  # [M, 2] metres
    pose: np.ndarray,  # [3] x, y (metres), yaw (radians)
    risk,  # RiskSnapshot or None
    progress: Progress,
    plan_fn: PlanFn,
    loop: LoopConfig,
    planning: PlanningConfig,
) -> PlannerState:
    """One supervisor tick; returns the new state (never mutates `s`).

    Waits while a plan executes; once it is done and the map/risk include every capture, it
    advances along the reference, then plans the next local path. No path or no progress
    triggers exploration (a look-around with a wider proxy radius δ and region); after
    `planning.max_explore_retries` retries (or `loop.max_plans_per_waypoint` plans) it stops
    with state "unreachable" and a reason.
    """
    if s.state != "running":
        return s
    if s.plan is not None:
        if progress.done_plan_id < s.plan.plan_id:
            return s  # still executing
        if risk is None or risk.capture_count < progress.captures_requested:
            return s  # wait for the map and the risk field to include every capture
    s = dataclasses.replace(s, events=list(s.events))
    M = len(reference)
    if s.plan is None:  # seed the map: look around at the start
        s.plan = look_plan(s.next_id, float(pose[2]), loop.seed_views, s.segment, "seed")
        s.next_id += 1
        s.events.append((time_s, "seed look-around"))
        return s
    p = np.asarray(pose[:2], dtype=float)
    last = s.plan
    # Advance along the reference.
    while s.segment < M:
        goal = np.asarray(reference[s.segment][:2], dtype=float)
        final = s.segment == M - 1
        at_goal = np.linalg.norm(p - goal) <= loop.goal_tolerance
        finished_proxy = (
            last.kind == "path" and last.is_proxy and not last.explore
            and last.segment == s.segment and not final
            and last.subgoal is not None and np.linalg.norm(p - last.subgoal) <= loop.goal_tolerance
        )
        if not (at_goal or finished_proxy):
            break
        s.events.append((time_s, f"reached waypoint {s.segment}" + (" (proxy)" if not at_goal else "")))
        s.segment += 1
        s.retries = 0
        s.plans_this_segment = 0
        s.best_distance = math.inf
        last = PlanSnapshot(plan_id=0, kind="none", path=np.zeros((0, 2)))
    if s.segment >= M:
        s.state = "goal_reached"
        s.reason = "reached the final reference waypoint"
        return s
    if s.plans_this_segment >= loop.max_plans_per_waypoint:
        s.state = "unreachable"
        s.reason = (f"waypoint {s.segment} {reference[s.segment]} not reached after "
                    f"{s.plans_this_segment} local plans")
        return s
    goal = np.asarray(reference[s.segment][:2], dtype=float)
    dist = float(np.linalg.norm(p - goal))
    if dist < s.best_distance - loop.goal_tolerance:
        s.retries = 0  # real progress towards the waypoint: exploration starts afresh
    s.best_distance = min(s.best_distance, dist)
    growth = planning.proxy_radius_growth ** s.retries
    result = plan_fn(p, goal, risk, planning.proxy_radius * growth, planning.region_margin * growth)
    s.plans += 1
    s.plans_this_segment += 1
    moves = (
        result.ok and result.path is not None and len(result.path) >= 1
        and np.linalg.norm(np.asarray(result.path)[-1, :2] - p) > loop.goal_tolerance
    )
    at_final_goal = (result.ok and not result.is_proxy and result.subgoal is not None
                     and np.linalg.norm(p - np.asarray(result.subgoal)) <= loop.goal_tolerance)
    if moves or at_final_goal:
        if result.is_proxy:
            s.proxies += 1
            if result.subgoal is not None:
                s.proxy_subgoals = s.proxy_subgoals + (
                    tuple(float(v) for v in np.asarray(result.subgoal, dtype=float)[:2]),)
        s.plan = PlanSnapshot(
            plan_id=s.next_id, kind="path", path=np.asarray(result.path, dtype=float)[:, :2],
            subgoal=None if result.subgoal is None else np.asarray(result.subgoal, dtype=float)[:2],
            is_proxy=bool(result.is_proxy), segment=s.segment, reason=result.reason,
            mask=result.mask, mask_centers=result.mask_centers, mask_radii=result.mask_radii,
        )
        s.next_id += 1
        s.events.append((time_s, f"plan {s.plan.plan_id}: {len(result.path)} waypoints to "
                                 f"{'proxy' if result.is_proxy else 'waypoint'} {s.segment}"))
        if last.kind == "path" and not result.is_proxy:
            s.retries = 0
        return s
    # No path, or a proxy where we already stand: explore.
    why = result.reason if not result.ok else "proxy subgoal at the current pose (no progress)"
    if s.retries >= planning.max_explore_retries:
        s.state = "unreachable"
        s.reason = (f"waypoint {s.segment} {[round(float(v), 3) for v in goal]}: {why} after "
                    f"{s.retries} explorations")
        s.events.append((time_s, s.reason))
        return s
    s.retries += 1
    s.explorations += 1
    # First try to move to the edge of the known safe space facing the goal; else look around.
    f = frontier_goal(risk, p, goal)
    if f is not None and np.linalg.norm(f - goal) < dist - loop.goal_tolerance:
        fr = plan_fn(p, f, risk, planning.proxy_radius, planning.region_margin * growth)
        if fr.ok and fr.path is not None and np.linalg.norm(np.asarray(fr.path)[-1, :2] - p) > loop.goal_tolerance:
            s.plan = PlanSnapshot(
                plan_id=s.next_id, kind="path", path=np.asarray(fr.path, dtype=float)[:, :2],
                subgoal=np.asarray(fr.path, dtype=float)[-1, :2], is_proxy=True,
                segment=s.segment, reason=f"explore (frontier): {why}", mask=fr.mask,
                mask_centers=fr.mask_centers, mask_radii=fr.mask_radii, explore=True)
            s.next_id += 1
            s.events.append((time_s, f"explore #{s.retries} at waypoint {s.segment}: frontier "
                                     f"move to {np.round(f, 2).tolist()} ({why})"))
            return s
    s.plan = look_plan(s.next_id, float(pose[2]) + math.pi / max(1, loop.explore_views),
                       loop.explore_views, s.segment, f"explore: {why}")
    s.next_id += 1
    s.events.append((time_s, f"explore #{s.retries} at waypoint {s.segment}: look around ({why})"))
    return s


class LocalPlanner(LeafSystem):
    """Algorithm 1's supervisor: per reference waypoint, safe grid -> proxy subgoal if needed ->
    A* -> forward mask; exploration when there is no proxy; a terminal status at the end.

    .. pydrake_system::

        name: LocalPlanner
        input_ports:
        - reference_path
        - pose
        - risk
        - progress
        output_ports:
        - plan
        - local_path
        - subgoal
        - mask
        - status

    ``reference_path`` is an [M, 2] array (metres; M >= 2, the first is the start),
    ``pose`` the base pose [x, y, yaw], ``risk`` a `RiskSnapshot`, ``progress`` the controller's
    `Progress`. ``plan`` is the current `PlanSnapshot` (path or look-around), ``local_path``
    its [K, 2] waypoints, ``subgoal`` a 3-vector [x, y, is_proxy], ``mask`` the forward-mask
    object (or None), ``status`` a `PlannerStatus`.

    Args:
      plan_fn: (start [2], goal [2], risk, delta, margin) -> LocalPlanResult (the core).
      loop, planning: config sections.
    """

    def __init__(self, *, plan_fn: PlanFn, loop: LoopConfig, planning: PlanningConfig,
                 timer: StageTimer | None = None):
        super().__init__()
        if not loop.control_period > 0:
            raise InputError(f"loop.control_period must be positive, got {loop.control_period}")
        self._plan_fn = plan_fn
        self._loop = loop
        self._planning = planning
        self._timer = timer
        self._reference = self.DeclareAbstractInputPort(
            "reference_path", AbstractValue.Make(np.zeros((2, 2))))
        self._pose = self.DeclareVectorInputPort("pose", BasicVector(3))
        self._risk = self.DeclareAbstractInputPort("risk", AbstractValue.Make(_Empty()))
        self._progress = self.DeclareAbstractInputPort("progress", AbstractValue.Make(Progress()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(PlannerState()))
        ticket = {self.abstract_state_ticket(self._state)}
        self._plan_port = self.DeclareAbstractOutputPort(
            "plan", lambda: AbstractValue.Make(_Empty()), self._calc_plan,
            prerequisites_of_calc=ticket)
        self._path_port = self.DeclareAbstractOutputPort(
            "local_path", lambda: AbstractValue.Make(np.zeros((0, 2))), self._calc_path,
            prerequisites_of_calc=ticket)
        self._subgoal_port = self.DeclareVectorOutputPort(
            "subgoal", 3, self._calc_subgoal, prerequisites_of_calc=ticket)
        self._mask_port = self.DeclareAbstractOutputPort(
            "mask", lambda: AbstractValue.Make(_Empty()), self._calc_mask,
            prerequisites_of_calc=ticket)
        self._status_port = self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(PlannerStatus()), self._calc_status,
            prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(loop.control_period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def planner_state(self, context) -> PlannerState:
        return context.get_abstract_state(self._state).get_value()

    def _calc_plan(self, context, output):
        plan = self.planner_state(context).plan
        output.set_value(_Empty() if plan is None else plan)

    def _calc_path(self, context, output):
        plan = self.planner_state(context).plan
        output.set_value(np.zeros((0, 2)) if plan is None else plan.path)

    def _calc_subgoal(self, context, output):
        plan = self.planner_state(context).plan
        if plan is None or plan.subgoal is None:
            output.SetFromVector([np.nan, np.nan, 0.0])
        else:
            output.SetFromVector([plan.subgoal[0], plan.subgoal[1], float(plan.is_proxy)])

    def _calc_mask(self, context, output):
        plan = self.planner_state(context).plan
        output.set_value(_Empty() if plan is None or plan.mask is None else plan.mask)

    def _calc_status(self, context, output):
        s = self.planner_state(context)
        output.set_value(PlannerStatus(state=s.state, segment=s.segment, reason=s.reason,
                                       plans=s.plans, proxies=s.proxies,
                                       explorations=s.explorations))

    def _update(self, context, state):
        s = self.planner_state(context)
        if s.state != "running":
            return EventStatus.DidNothing()
        reference = np.asarray(self._reference.Eval(context), dtype=float)
        if reference.ndim != 2 or reference.shape[0] < 2 or reference.shape[1] < 2:
            raise InputError(f"reference_path must be [M >= 2, 2] metres, got {reference.shape}")
        t0 = time.perf_counter()
        new = planner_step(
            s, time_s=context.get_time(), reference=reference,
            pose=np.asarray(self._pose.Eval(context)),
            risk=snapshot_or_none(self._risk.Eval(context)),
            progress=self._progress.Eval(context), plan_fn=self._plan_fn,
            loop=self._loop, planning=self._planning,
        )
        if new is s:
            return EventStatus.DidNothing()
        if self._timer is not None and new.plans > s.plans:
            self._timer.add("planning", time.perf_counter() - t0)
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()
