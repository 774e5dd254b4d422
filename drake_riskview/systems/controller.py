"""BaseController: drives the kinematic base along the local path, turns to each NBV yaw and
asks for a capture; a LeafSystem around the pure step function `controller_step`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_riskview.config import LoopConfig, RobotConfig
from drake_riskview.errors import InputError
from drake_riskview.systems.handles import MapHandle, NbvYaws, PlanSnapshot, Progress
from drake_riskview.systems.risk import _Empty


def wrap_angle(a: float) -> float:
    """Angle in radians wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class ControllerState:
    pose: np.ndarray  # [3] x, y (metres), yaw (radians)
    mode: str = "idle"  # idle | drive | wait_nbv | turn | wait_capture
    plan: PlanSnapshot | None = None
    done_plan_id: int = 0
    k: int = 0  # index of the current local waypoint (or look yaw)
    target_yaw: float = 0.0
    captures_requested: int = 0
    last_capture_time: float = 0.0
    nbv_request: tuple | None = None

    def __deepcopy__(self, memo):
        return dataclasses.replace(self, pose=self.pose.copy())


def _turn(yaw: float, target: float, max_step: float) -> float:
    err = wrap_angle(target - yaw)
    return wrap_angle(yaw + float(np.clip(err, -max_step, max_step)))


def controller_step(
    s: ControllerState,
    *,
    time_s: float,
    dt: float,
    plan: PlanSnapshot | None,
    nbv: NbvYaws | None,
    map_captures: int,
    robot: RobotConfig,
    loop: LoopConfig,
    nbv_enabled: bool = True,
) -> ControllerState:
    """One control tick of length dt seconds; returns a new state.

    Path plans: for each local waypoint r^k drive there in a straight line at `robot.speed`
    (turning toward the direction of travel at `robot.yaw_rate`), ask for the NBV yaw of r^k,
    turn to it, ask for a capture and wait until the map has it. Look plans: turn to each yaw
    and capture. When a plan is done, `done_plan_id` reports it and the base waits.
    """
    s = dataclasses.replace(s, pose=s.pose.copy())
    x, y, yaw = (float(v) for v in s.pose)
    if s.mode == "idle":
        if plan is not None and plan.plan_id > s.done_plan_id and (
            s.plan is None or plan.plan_id != s.plan.plan_id
        ):
            s.plan, s.k = plan, 0
            if plan.kind == "look":
                s.mode, s.target_yaw = "turn", float(plan.yaws[0])
            else:
                s.mode = "drive"
        return s
    p = s.plan
    if s.mode == "drive":
        target = p.path[s.k]
        d = np.array([target[0] - x, target[1] - y])
        dist = float(np.linalg.norm(d))
        if dist > loop.waypoint_tolerance:
            step = min(dist, robot.speed * dt)
            x, y = x + d[0] / dist * step, y + d[1] / dist * step
            yaw = _turn(yaw, math.atan2(d[1], d[0]), robot.yaw_rate * dt)
            s.pose = np.array([x, y, yaw])
            if (loop.capture_while_driving and loop.capture_period > 0
                    and time_s - s.last_capture_time >= loop.capture_period
                    and map_captures >= s.captures_requested):
                s.captures_requested += 1
                s.last_capture_time = time_s
        if dist - min(dist, robot.speed * dt) <= loop.waypoint_tolerance:
            s.pose = np.array([target[0], target[1], yaw])
            if nbv_enabled:
                s.mode = "wait_nbv"
                s.nbv_request = (p.plan_id, s.k, s.captures_requested)
            else:
                s.mode, s.target_yaw = "turn", _heading(p.path, s.k, yaw)
        return s
    if s.mode == "wait_nbv":
        if nbv is not None and nbv.plan_id == p.plan_id and s.k < len(nbv.yaws) \
                and np.isfinite(nbv.yaws[s.k]):
            s.mode, s.target_yaw, s.nbv_request = "turn", float(nbv.yaws[s.k]), None
        return s
    if s.mode == "turn":
        s.pose[2] = _turn(yaw, s.target_yaw, robot.yaw_rate * dt)
        if abs(wrap_angle(s.target_yaw - s.pose[2])) <= loop.yaw_tolerance:
            s.captures_requested += 1
            s.last_capture_time = time_s
            s.mode = "wait_capture"
        return s
    if s.mode == "wait_capture":
        if map_captures >= s.captures_requested:
            s.k += 1
            n = len(p.yaws) if p.kind == "look" else len(p.path)
            if s.k >= n:
                s.done_plan_id, s.mode = p.plan_id, "idle"
            elif p.kind == "look":
                s.mode, s.target_yaw = "turn", float(p.yaws[s.k])
            else:
                s.mode = "drive"
        return s
    raise InputError(f"BaseController in unknown mode {s.mode!r}")


def _heading(path: np.ndarray, k: int, yaw: float) -> float:
    """The nominal view: the direction of travel at waypoint k (the previous yaw at the end)."""
    if k + 1 < len(path):
        d = path[k + 1] - path[k]
    elif k > 0:
        d = path[k] - path[k - 1]
    else:
        return yaw
    return math.atan2(d[1], d[0]) if np.linalg.norm(d) > 0 else yaw


class BaseController(LeafSystem):
    """Moves the kinematic base (x, y, yaw) along the planner's commands.

    .. pydrake_system::

        name: BaseController
        input_ports:
        - plan
        - nbv_yaws
        - map
        output_ports:
        - base_pose
        - capture_request
        - progress

    ``plan`` is a `PlanSnapshot`, ``nbv_yaws`` an `NbvYaws`, ``map`` the `MapHandle` (only its
    ``capture_count`` is read, to know a capture has been incorporated). ``base_pose`` is
    [x, y, yaw] (metres, radians) for the robot's pose input, ``capture_request`` a 1-vector
    counter for the mapper, ``progress`` a `Progress` for the planner and the NBV selector.
    """

    def __init__(self, *, start_pose, robot: RobotConfig, loop: LoopConfig,
                 nbv_enabled: bool = True):
        super().__init__()
        start_pose = np.asarray(start_pose, dtype=float)
        if start_pose.shape != (3,) or not np.all(np.isfinite(start_pose)):
            raise InputError(f"start_pose must be finite [x, y, yaw], got {start_pose}")
        if not (robot.speed > 0 and robot.yaw_rate > 0):
            raise InputError("robot.speed and robot.yaw_rate must be positive")
        self._robot, self._loop, self._nbv_enabled = robot, loop, nbv_enabled
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(_Empty()))
        self._nbv = self.DeclareAbstractInputPort("nbv_yaws", AbstractValue.Make(_Empty()))
        self._map = self.DeclareAbstractInputPort("map", AbstractValue.Make(MapHandle()))
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(ControllerState(pose=start_pose.copy())))
        ticket = {self.abstract_state_ticket(self._state)}
        self._pose_port = self.DeclareVectorOutputPort(
            "base_pose", 3, self._calc_pose, prerequisites_of_calc=ticket)
        self._capture_port = self.DeclareVectorOutputPort(
            "capture_request", 1, self._calc_capture, prerequisites_of_calc=ticket)
        self._progress_port = self.DeclareAbstractOutputPort(
            "progress", lambda: AbstractValue.Make(Progress()), self._calc_progress,
            prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(loop.control_period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def controller_state(self, context) -> ControllerState:
        return context.get_abstract_state(self._state).get_value()

    def _calc_pose(self, context, output):
        output.SetFromVector(self.controller_state(context).pose)

    def _calc_capture(self, context, output):
        output.SetFromVector([float(self.controller_state(context).captures_requested)])

    def _calc_progress(self, context, output):
        s = self.controller_state(context)
        output.set_value(Progress(
            plan_id=0 if s.plan is None else s.plan.plan_id, done_plan_id=s.done_plan_id,
            waypoint=s.k, mode=s.mode, nbv_request=s.nbv_request,
            captures_requested=s.captures_requested))

    def _update(self, context, state):
        plan = self._plan.Eval(context)
        nbv = self._nbv.Eval(context)
        handle = self._map.Eval(context)
        new = controller_step(
            self.controller_state(context), time_s=context.get_time(),
            dt=self._loop.control_period,
            plan=None if isinstance(plan, _Empty) else plan,
            nbv=None if isinstance(nbv, _Empty) else nbv,
            map_captures=handle.capture_count, robot=self._robot, loop=self._loop,
            nbv_enabled=self._nbv_enabled,
        )
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()
