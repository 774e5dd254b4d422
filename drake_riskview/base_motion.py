"""The kinematic base's motion as a pure step function: drive the local path in straight lines,
turn to each view yaw, ask for a capture and wait until the map has it (Algorithm 1's "drive,
capture, update"). `systems.controller.BaseController` calls `base_motion_step` on every tick;
no Drake imports."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from drake_riskview.camera import wrap_angle
from drake_riskview.config import LoopConfig, RobotConfig
from drake_riskview.protocol import (
    SEED_REASON,
    BaseMode,
    CaptureKind,
    CaptureRecord,
    NbvYaws,
    PlanKind,
    PlanSnapshot,
)


@dataclass
class BaseMotionState:
    """The base's memory; `captures_requested` and `nbv_request` are its requests to the mapper
    and the NBV selector, `done_plan_id` its answer to the supervisor; `capture_log` one
    `CaptureRecord` per capture request (the report's keyframes.csv)."""

    pose: np.ndarray  # [3] x, y (metres), yaw (radians)
    mode: BaseMode = BaseMode.IDLE
    plan: PlanSnapshot | None = None
    done_plan_id: int = 0
    k: int = 0  # index of the current local waypoint (or look yaw)
    target_yaw: float = 0.0  # radians
    captures_requested: int = 0
    last_capture_time: float = 0.0  # seconds
    nbv_request: tuple | None = None  # (plan_id, k, captures_requested) while WAIT_NBV
    forward_taken: bool = False  # loop.capture_forward: waypoint k's forward view is done
    capture_log: tuple = ()

    def __deepcopy__(self, memo):
        return dataclasses.replace(self, pose=self.pose.copy())


def turn_toward(yaw: float, target: float, max_step: float) -> float:
    """The yaw after turning from `yaw` toward `target` by at most `max_step` (radians)."""
    err = wrap_angle(target - yaw)
    return wrap_angle(yaw + float(np.clip(err, -max_step, max_step)))


def nominal_heading(path: np.ndarray, k: int, yaw: float) -> float:
    """The nominal view at waypoint k of path [K, 2] metres: the direction of travel (the
    previous segment's at the end; `yaw` for a single point)."""
    if k + 1 < len(path):
        d = path[k + 1] - path[k]
    elif k > 0:
        d = path[k] - path[k - 1]
    else:
        return yaw
    return math.atan2(d[1], d[0]) if np.linalg.norm(d) > 0 else yaw


def incoming_yaw(path: np.ndarray, k: int) -> float:
    """The direction (radians) of the segment that arrives at waypoint k of path [K, 2]; 0 at k=0."""
    if k > 0:
        d = path[k] - path[k - 1]
        return math.atan2(d[1], d[0])
    return 0.0


def nominal_view_yaw(path: np.ndarray, k: int) -> float:
    """The nominal view at local waypoint k (radians): heading along the path, the arriving
    direction where the path gives none. The baseline the NBV is compared with."""
    return nominal_heading(path, k, incoming_yaw(path, k))


def _request_capture(s: BaseMotionState, time_s: float, kind: CaptureKind, target_yaw: float) -> None:
    """Ask the mapper for one more keyframe (`captures_requested` + 1) and log why. Mutates s."""
    s.captures_requested += 1
    s.last_capture_time = time_s
    s.capture_log = s.capture_log + (CaptureRecord(s.captures_requested, kind, s.plan, s.k, float(target_yaw)),)


def _view_kind(s: BaseMotionState) -> CaptureKind:
    """The kind of the capture at the end of a turn: a local waypoint's view (its NBV view, or
    the forward view after it), or a yaw of a look-around (the seed one at the start, or an
    exploration's)."""
    if s.plan.kind == PlanKind.PATH:
        return CaptureKind.FORWARD if s.forward_taken else CaptureKind.WAYPOINT
    return CaptureKind.SEED if s.plan.reason == SEED_REASON else CaptureKind.LOOK


def _start_plan(s: BaseMotionState, plan: PlanSnapshot | None) -> None:
    """IDLE: take a plan newer than the last one done."""
    if plan is None or plan.plan_id <= s.done_plan_id or (
            s.plan is not None and plan.plan_id == s.plan.plan_id):
        return
    s.plan, s.k = plan, 0
    if plan.kind == PlanKind.LOOK:
        s.mode, s.target_yaw = BaseMode.TURN, float(plan.yaws[0])
    else:
        s.mode = BaseMode.DRIVE


def _drive(s: BaseMotionState, time_s: float, dt: float, map_captures: int, robot: RobotConfig,
           loop: LoopConfig) -> None:
    """DRIVE: a straight step toward waypoint k (turning toward the travel direction); at the
    waypoint, ask for its view yaw."""
    x, y, yaw = (float(v) for v in s.pose)
    target = s.plan.path[s.k]
    d = np.array([target[0] - x, target[1] - y])
    dist = float(np.linalg.norm(d))
    if dist > loop.waypoint_tolerance:
        step = min(dist, robot.speed * dt)
        x, y = x + d[0] / dist * step, y + d[1] / dist * step
        yaw = turn_toward(yaw, math.atan2(d[1], d[0]), robot.yaw_rate * dt)
        s.pose = np.array([x, y, yaw])
        if (loop.capture_while_driving and loop.capture_period > 0
                and time_s - s.last_capture_time >= loop.capture_period
                and map_captures >= s.captures_requested):
            _request_capture(s, time_s, CaptureKind.DRIVE, math.nan)
    if dist - min(dist, robot.speed * dt) <= loop.waypoint_tolerance:
        s.pose = np.array([target[0], target[1], yaw])
        s.mode = BaseMode.WAIT_NBV
        s.nbv_request = (s.plan.plan_id, s.k, s.captures_requested)


def _forward_view(s: BaseMotionState, loop: LoopConfig) -> bool:
    """After waypoint k's NBV capture with ``loop.capture_forward``: turn to the forward view
    (its nominal heading) unless the base already looks there; True when a turn is started."""
    if not loop.capture_forward or s.plan.kind != PlanKind.PATH or s.forward_taken:
        return False
    s.forward_taken = True
    yaw = nominal_view_yaw(s.plan.path, s.k)
    if abs(wrap_angle(yaw - float(s.pose[2]))) <= loop.yaw_tolerance:
        return False
    s.mode, s.target_yaw = BaseMode.TURN, yaw
    return True


def _next_waypoint(s: BaseMotionState, map_captures: int, loop: LoopConfig) -> None:
    """WAIT_CAPTURE: once the map holds every capture, take the forward view if due, else go on
    to the next waypoint / yaw, or report the plan done and go IDLE."""
    if map_captures < s.captures_requested or _forward_view(s, loop):
        return
    p = s.plan
    s.forward_taken = False
    s.k += 1
    n = len(p.yaws) if p.kind == PlanKind.LOOK else len(p.path)
    if s.k >= n:
        s.done_plan_id, s.mode = p.plan_id, BaseMode.IDLE
    elif p.kind == PlanKind.LOOK:
        s.mode, s.target_yaw = BaseMode.TURN, float(p.yaws[s.k])
    else:
        s.mode = BaseMode.DRIVE


def base_motion_step(
    s: BaseMotionState,
    *,
    time_s: float,
    dt: float,  # seconds, the tick length
    plan: PlanSnapshot | None,
    nbv: NbvYaws | None,
    map_captures: int,  # captures the map has incorporated (MapHandle.capture_count)
    robot: RobotConfig,
    loop: LoopConfig,
) -> BaseMotionState:
    """One control tick; returns a new state (never mutates `s`).

    PATH plans: for each local waypoint r^k drive there in a straight line at `robot.speed`
    (turning toward the direction of travel at `robot.yaw_rate`), ask for the NBV yaw of r^k,
    turn to it, ask for a capture and wait until the map has it (with ``loop.capture_forward``
    then turn to the forward view and capture it too). LOOK plans: turn to each yaw
    and capture. When a plan is done, `done_plan_id` reports it and the base waits IDLE. The
    view yaw always comes from the NBV selector (the nominal-view baseline answers with
    `nominal_view_yaw`)."""
    s = dataclasses.replace(s, pose=s.pose.copy())
    if s.mode == BaseMode.IDLE:
        _start_plan(s, plan)
    elif s.mode == BaseMode.DRIVE:
        _drive(s, time_s, dt, map_captures, robot, loop)
    elif s.mode == BaseMode.WAIT_NBV:
        if nbv is not None and nbv.plan_id == s.plan.plan_id and s.k < len(nbv.yaws) \
                and np.isfinite(nbv.yaws[s.k]):
            s.mode, s.target_yaw, s.nbv_request = BaseMode.TURN, float(nbv.yaws[s.k]), None
    elif s.mode == BaseMode.TURN:
        s.pose[2] = turn_toward(float(s.pose[2]), s.target_yaw, robot.yaw_rate * dt)
        if abs(wrap_angle(s.target_yaw - s.pose[2])) <= loop.yaw_tolerance:
            _request_capture(s, time_s, _view_kind(s), s.target_yaw)
            s.mode = BaseMode.WAIT_CAPTURE
    else:
        _next_waypoint(s, map_captures, loop)
    return s
