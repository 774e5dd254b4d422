"""SplatMapperSystem: the online Gaussian-splat map as a Drake LeafSystem (a thin shell over mapping.py)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from drake_riskview.cores import add_capture
from drake_riskview.errors import InputError
from drake_riskview.protocol import MapHandle, capture_due


def rgb_from_image(image) -> np.ndarray:
    """Drake ImageRgba8U -> [H, W, 3] float32 in [0, 1]."""
    data = np.asarray(image.data)
    return data[..., :3].astype(np.float32) / 255.0


def depth_from_image(image) -> np.ndarray:
    """Drake ImageDepth32F -> [H, W] float32 metres (+inf beyond far, 0 nearer than near)."""
    return np.asarray(image.data)[..., 0].astype(np.float32).copy()


class SplatMapperSystem(LeafSystem):
    """Keeps the Gaussian-splat map and its Fisher prior in abstract state; adds a keyframe each
    time the ``capture_request`` counter goes up.

    .. pydrake_system::

        name: SplatMapperSystem
        input_ports:
        - rgb
        - depth
        - X_WC
        - capture_request
        output_ports:
        - map

    ``rgb`` is an ImageRgba8U, ``depth`` an ImageDepth32F (metres), ``X_WC`` a RigidTransform
    (camera pose in world, Drake camera frame), ``capture_request`` a 1-vector counter. The
    ``map`` output is a `MapHandle` shared by reference (see protocol.py for the aliasing).

    Args:
      make_core: callable () -> (mapping core, observed-space object or None). The mapping core
        has ``add_keyframe(rgb [H,W,3] in [0,1], depth [H,W] m, X_WC [4,4]) -> stats`` and
        ``.map``; the observed object has ``integrate(depth, camera, X_WC)``.
      camera: the `PinholeCamera` of the images (for the observed-space update).
      period: seconds between polls of ``capture_request`` (the loop's control period).
      sense: None (the images as rendered) or a callable (rgb, depth, capture number) ->
        (rgb, depth), the frames the sensor reports (`sensing.RgbdNoise`), applied before
        both the mapping core and the observed space see them.
    """

    def __init__(self, *, make_core: Callable, camera, period: float, sense: Callable | None = None):
        super().__init__()
        if not period > 0:
            raise InputError(f"SplatMapperSystem period must be positive seconds, got {period}")
        self._make_core = make_core
        self._camera = camera
        self._sense = sense
        self._rgb = self.DeclareAbstractInputPort("rgb", AbstractValue.Make(ImageRgba8U()))
        self._depth = self.DeclareAbstractInputPort("depth", AbstractValue.Make(ImageDepth32F()))
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._capture = self.DeclareVectorInputPort("capture_request", BasicVector(1))
        self._state = self.DeclareAbstractState(AbstractValue.Make(MapHandle()))
        self._map = self.DeclareStateOutputPort("map", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def get_rgb_input_port(self):
        return self._rgb

    def get_depth_input_port(self):
        return self._depth

    def get_X_WC_input_port(self):
        return self._X_WC

    def get_capture_request_input_port(self):
        return self._capture

    def get_map_output_port(self):
        return self._map

    def handle(self, context) -> MapHandle:
        """The map handle in `context` (shared; do not mutate)."""
        return context.get_abstract_state(self._state).get_value()

    def _update(self, context, state):
        handle = context.get_abstract_state(self._state).get_value()
        fresh = handle.is_placeholder
        if fresh:
            # A fresh handle per context (the model value is shared by every context).
            core, observed = self._make_core()
            handle = MapHandle(core, observed)
            state.get_mutable_abstract_state(self._state).set_value(handle)
        requested = round(self._capture.Eval(context)[0])
        if not capture_due(requested, handle):
            return EventStatus.Succeeded() if fresh else EventStatus.DidNothing()
        add_capture(handle, rgb_from_image(self._rgb.Eval(context)),
                    depth_from_image(self._depth.Eval(context)), self._X_WC.Eval(context).GetAsMatrix4(),
                    capture=requested, time_s=context.get_time(), camera=self._camera, sense=self._sense)
        return EventStatus.Succeeded()
