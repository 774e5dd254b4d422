"""RiskField: the AV@R risk field and safe grid of the current map, as a Drake LeafSystem."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_riskview.errors import InputError
from drake_riskview.systems.handles import MapHandle, Progress, RiskSnapshot, StageTimer


class RiskField(LeafSystem):
    """Recomputes the risk field α and the safe grid only when the map's version changes.

    .. pydrake_system::

        name: RiskField
        input_ports:
        - map
        - progress (optional)
        output_ports:
        - risk
        - safe_grid

    ``map`` is a `MapHandle`; ``risk`` a `RiskSnapshot` (None until the first map version
    arrives); ``safe_grid`` its [grid.shape] bool array. The cache key is the map version kept
    in the snapshot in this system's abstract state (never in ``self``), so clones of a context
    stay consistent and Drake's output caching sees every change. When the optional
    ``progress`` input (the controller's `Progress`) is connected, the field is recomputed only
    while the controller is idle, i.e. when the planner needs it, not after every keyframe of a
    look-around (the planner waits until the field includes every capture anyway).

    Args:
      compute: callable (MapHandle) -> RiskSnapshot (the functional core).
      period: seconds between polls of the map version.
      timer: optional `StageTimer` that accumulates the time spent in `compute`.
    """

    def __init__(self, *, compute: Callable[[MapHandle], RiskSnapshot], period: float,
                 timer: StageTimer | None = None):
        super().__init__()
        if not period > 0:
            raise InputError(f"RiskField period must be positive seconds, got {period}")
        self._compute = compute
        self._timer = timer
        self._map = self.DeclareAbstractInputPort("map", AbstractValue.Make(MapHandle()))
        self._progress = self.DeclareAbstractInputPort("progress", AbstractValue.Make(Progress()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Empty()))
        ticket = {self.abstract_state_ticket(self._state)}
        self._risk = self.DeclareAbstractOutputPort(
            "risk", lambda: AbstractValue.Make(_Empty()), self._calc_risk,
            prerequisites_of_calc=ticket,
        )
        self._safe = self.DeclareAbstractOutputPort(
            "safe_grid", lambda: AbstractValue.Make(np.zeros((0, 0), dtype=bool)),
            self._calc_safe, prerequisites_of_calc=ticket,
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def _snapshot(self, context):
        v = context.get_abstract_state(self._state).get_value()
        return None if isinstance(v, _Empty) else v

    def _calc_risk(self, context, output):
        snap = self._snapshot(context)
        output.set_value(_Empty() if snap is None else snap)

    def _calc_safe(self, context, output):
        snap = self._snapshot(context)
        output.set_value(np.zeros((0, 0), dtype=bool) if snap is None else snap.safe)

    def _update(self, context, state):
        handle = self._map.Eval(context)
        if handle.is_placeholder or handle.version == 0:
            return EventStatus.DidNothing()
        snap = self._snapshot(context)
        if snap is not None and snap.map_version == handle.version:
            return EventStatus.DidNothing()
        if self._progress.HasValue(context) and self._progress.Eval(context).mode != "idle":
            return EventStatus.DidNothing()  # nobody needs the new field yet
        t0 = time.perf_counter()
        new = self._compute(handle)
        if self._timer is not None:
            self._timer.add("risk_field", time.perf_counter() - t0)
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()


class _Empty:
    """Placeholder value before the first computation (None cannot sit in an AbstractValue)."""

    def __deepcopy__(self, memo):
        return self

    def __bool__(self):
        return False


def snapshot_or_none(value):
    """A RiskSnapshot from a port value, or None for the placeholder."""
    return None if isinstance(value, _Empty) else value
