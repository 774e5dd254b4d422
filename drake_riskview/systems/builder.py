"""The closed loop as one Drake Diagram: scene + robot + RGB-D sensor -> SplatMapper -> RiskField
-> LocalPlanner -> NbvSelector -> BaseController -> robot pose (Algorithm 1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, LogVectorOutput

from drake_riskview.config import Scenario
from drake_riskview.systems.controller import BaseController
from drake_riskview.systems.handles import StageTimer
from drake_riskview.systems.mapper import SplatMapper
from drake_riskview.systems.nbv import NbvSelector
from drake_riskview.systems.planner import LocalPlanner
from drake_riskview.systems.risk import RiskField


@dataclass
class LoopCores:
    """The functional cores the systems wrap (see each system's docstring for the signatures).

    make_mapping_core: () -> (mapping core, observed space or None)
    compute_risk: (MapHandle) -> RiskSnapshot
    plan: (start [2], goal [2], risk, delta, margin) -> LocalPlanResult
    nbv: (MapHandle, PlanSnapshot, k, risk, nominal_yaw) -> (yaw, eig, nominal_eig), or None
      for the nominal-view baseline.
    """

    make_mapping_core: object
    compute_risk: object
    plan: object
    nbv: object = None
    extra: dict = field(default_factory=dict)


@dataclass
class LoopDiagram:
    """The built loop: the Diagram, its systems (for reading their state from a context) and the
    logger of the executed base pose."""

    diagram: object
    robot: object  # robot.RobotHandles
    mapper: SplatMapper
    risk: RiskField
    planner: LocalPlanner
    nbv: NbvSelector
    controller: BaseController
    pose_logger: object
    timer: StageTimer
    meshcat: object = None
    live_view: object = None


class LiveView(LeafSystem):
    """Draws the loop's state (map, risk field, paths, subgoal, mask) in Meshcat under
    /riskview at a fixed period, and records frames for the static HTML (viz.py does the drawing).

    .. pydrake_system::

        name: LiveView
        input_ports:
        - map
        - risk
        - plan
        - base_pose
    """

    def __init__(self, *, meshcat, period: float, draw_fn):
        super().__init__()
        self._meshcat, self._draw = meshcat, draw_fn
        from drake_riskview.systems.handles import MapHandle
        from drake_riskview.systems.risk import _Empty

        self._map = self.DeclareAbstractInputPort("map", AbstractValue.Make(MapHandle()))
        self._risk = self.DeclareAbstractInputPort("risk", AbstractValue.Make(_Empty()))
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(_Empty()))
        self._pose = self.DeclareVectorInputPort("base_pose", 3)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        from drake_riskview.systems.risk import _Empty

        risk = self._risk.Eval(context)
        plan = self._plan.Eval(context)
        self._draw(
            self._meshcat, time=context.get_time(), handle=self._map.Eval(context),
            risk=None if isinstance(risk, _Empty) else risk,
            plan=None if isinstance(plan, _Empty) else plan,
            pose=np.asarray(self._pose.Eval(context)),
        )
        return EventStatus.Succeeded()


def build_loop_diagram(scenario: Scenario, cores: LoopCores, *, meshcat=None, draw_fn=None,
                       draw_period: float = 1.0, timer: StageTimer | None = None) -> LoopDiagram:
    """Wire the closed loop for `scenario` around `cores`.

    Exported ports: ``base_pose`` (the executed pose [x, y, yaw]), ``map``, ``risk``,
    ``safe_grid``, ``plan``, ``local_path``, ``subgoal``, ``status``, ``nbv_yaws``,
    ``progress``, ``rgb``, ``depth``. With a `meshcat`, the scene geometry is shown through
    MeshcatVisualizer and (with `draw_fn`) the loop's state by a `LiveView` under /riskview.
    """
    from drake_riskview.robot import add_robot_and_scene

    timer = timer or StageTimer()
    loop = scenario.loop
    period = loop.control_period
    builder = DiagramBuilder()
    robot = add_robot_and_scene(builder, scenario)
    reference = np.asarray(scenario.reference_waypoints, dtype=float)[:, :2]
    start = np.array([reference[0, 0], reference[0, 1], scenario.start_yaw])

    mapper = builder.AddNamedSystem("splat_mapper", SplatMapper(
        make_core=cores.make_mapping_core, camera=robot.camera, period=period))
    risk = builder.AddNamedSystem("risk_field", RiskField(
        compute=cores.compute_risk, period=period, timer=timer))
    planner = builder.AddNamedSystem("local_planner", LocalPlanner(
        plan_fn=cores.plan, loop=loop, planning=scenario.planning, timer=timer))
    nbv = builder.AddNamedSystem("nbv_selector", NbvSelector(
        nbv_fn=cores.nbv, period=period, timer=timer))
    controller = builder.AddNamedSystem("base_controller", BaseController(
        start_pose=start, robot=scenario.robot, loop=loop, nbv_enabled=True))
    ref_source = builder.AddNamedSystem(
        "reference_path", ConstantValueSource(AbstractValue.Make(reference)))

    C = builder.Connect
    C(robot.rgb_output, mapper.GetInputPort("rgb"))
    C(robot.depth_output, mapper.GetInputPort("depth"))
    C(robot.X_WC_output, mapper.GetInputPort("X_WC"))
    C(controller.GetOutputPort("capture_request"), mapper.GetInputPort("capture_request"))
    C(mapper.GetOutputPort("map"), risk.GetInputPort("map"))
    C(controller.GetOutputPort("progress"), risk.GetInputPort("progress"))
    C(ref_source.get_output_port(), planner.GetInputPort("reference_path"))
    C(controller.GetOutputPort("base_pose"), planner.GetInputPort("pose"))
    C(risk.GetOutputPort("risk"), planner.GetInputPort("risk"))
    C(controller.GetOutputPort("progress"), planner.GetInputPort("progress"))
    C(mapper.GetOutputPort("map"), nbv.GetInputPort("map"))
    C(planner.GetOutputPort("plan"), nbv.GetInputPort("plan"))
    C(risk.GetOutputPort("risk"), nbv.GetInputPort("risk"))
    C(controller.GetOutputPort("progress"), nbv.GetInputPort("progress"))
    C(planner.GetOutputPort("plan"), controller.GetInputPort("plan"))
    C(nbv.GetOutputPort("nbv_yaws"), controller.GetInputPort("nbv_yaws"))
    C(mapper.GetOutputPort("map"), controller.GetInputPort("map"))
    C(controller.GetOutputPort("base_pose"), robot.base_pose_input)

    pose_logger = LogVectorOutput(controller.GetOutputPort("base_pose"), builder, period)
    pose_logger.set_name("pose_logger")

    live = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

        MeshcatVisualizer.AddToBuilder(
            builder, robot.scene_graph, meshcat,
            MeshcatVisualizerParams(role=Role.kIllustration, prefix="drake/visualizer"))
        if draw_fn is not None:
            live = builder.AddNamedSystem("live_view", LiveView(
                meshcat=meshcat, period=draw_period, draw_fn=draw_fn))
            C(mapper.GetOutputPort("map"), live.GetInputPort("map"))
            C(risk.GetOutputPort("risk"), live.GetInputPort("risk"))
            C(planner.GetOutputPort("plan"), live.GetInputPort("plan"))
            C(controller.GetOutputPort("base_pose"), live.GetInputPort("base_pose"))

    E = builder.ExportOutput
    E(controller.GetOutputPort("base_pose"), "base_pose")
    E(controller.GetOutputPort("progress"), "progress")
    E(mapper.GetOutputPort("map"), "map")
    E(risk.GetOutputPort("risk"), "risk")
    E(risk.GetOutputPort("safe_grid"), "safe_grid")
    E(planner.GetOutputPort("plan"), "plan")
    E(planner.GetOutputPort("local_path"), "local_path")
    E(planner.GetOutputPort("subgoal"), "subgoal")
    E(planner.GetOutputPort("status"), "status")
    E(nbv.GetOutputPort("nbv_yaws"), "nbv_yaws")
    E(robot.rgb_output, "rgb")
    E(robot.depth_output, "depth")
    diagram = builder.Build()
    diagram.set_name("riskview_loop")
    return LoopDiagram(diagram=diagram, robot=robot, mapper=mapper, risk=risk, planner=planner,
                       nbv=nbv, controller=controller, pose_logger=pose_logger, timer=timer,
                       meshcat=meshcat, live_view=live)
