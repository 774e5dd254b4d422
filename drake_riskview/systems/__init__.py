"""Drake LeafSystems of the closed loop (thin shells over the algorithm modules) and the builder
of the whole Diagram. See handles.py for the values on the abstract ports and the map aliasing."""

from drake_riskview.systems.controller import BaseController, ControllerState, controller_step
from drake_riskview.systems.handles import (
    MapHandle,
    NbvRecord,
    NbvYaws,
    PlannerStatus,
    PlanSnapshot,
    Progress,
    RiskSnapshot,
    StageTimer,
)
from drake_riskview.systems.mapper import SplatMapper
from drake_riskview.systems.nbv import NbvSelector
from drake_riskview.systems.planner import LocalPlanner, LocalPlanResult, PlannerState, planner_step
from drake_riskview.systems.risk import RiskField

__all__ = [
    "BaseController",
    "ControllerState",
    "LocalPlanResult",
    "LocalPlanner",
    "MapHandle",
    "NbvSelector",
    "NbvRecord",
    "NbvYaws",
    "PlanSnapshot",
    "PlannerState",
    "PlannerStatus",
    "Progress",
    "RiskField",
    "RiskSnapshot",
    "SplatMapper",
    "StageTimer",
    "controller_step",
    "planner_step",
]
