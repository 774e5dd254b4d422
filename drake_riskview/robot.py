"""The simulated robot: a kinematic mobile base (x, y, yaw) carrying a forward-facing RGB-D camera.

The base is a body on a planar joint in a ``MultibodyPlant(0.0)`` registered with a SceneGraph but
never simulated: ``MultibodyPositionToGeometryPose`` turns the base pose [x, y, yaw] on an input
port into geometry poses, so a trajectory source now, and the planner later, can drive it. The
``RgbdSensor`` is rendered by ``RenderEngineVtk`` through headless EGL, with intrinsics from
`CameraConfig` (the same as `camera.PinholeCamera.from_fov`) and the mount pose
`camera.X_BC_from_mount(mount_xyz, mount_pitch)`.

`add_robot_and_scene(builder, scenario)` adds everything to a caller's DiagramBuilder and returns
handles; `build_rig_diagram` wraps it in a Diagram with exported ports; `RgbdRig` renders frames
for a given base pose, reusing one context.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drake_riskview.camera import PinholeCamera, X_BC_from_mount
from drake_riskview.config import CameraConfig, Scenario
from drake_riskview.scenes import SceneGeometry, add_scene, extract_geometry

RENDERER_NAME = "riskview_vtk"
ROBOT_MODEL = "riskview_robot"
BASE_BODY = "base"
# Lights of the VTK renderer: (frame, direction, intensity). Drake's default is one directional
# light along the optical axis, which leaves the floor and side walls black; four world-frame
# lights from above (from the four diagonals) keep every upward or vertical face lit.
LIGHTS = (
    ("camera", (0.0, 0.0, 1.0), 0.4),
    ("world", (0.6, 0.6, -0.5), 0.4),
    ("world", (-0.6, 0.6, -0.5), 0.4),
    ("world", (0.6, -0.6, -0.5), 0.4),
    ("world", (-0.6, -0.6, -0.5), 0.4),
)


def pinhole_from_config(cfg: CameraConfig) -> PinholeCamera:
    """The camera's intrinsics (pixels) and depth range (metres) from its config."""
    return PinholeCamera.from_fov(cfg.width, cfg.height, cfg.fov_y, cfg.near, cfg.far)


def X_BC_from_config(cfg: CameraConfig) -> np.ndarray:
    """Camera pose in the base frame B, [4, 4]."""
    return X_BC_from_mount(cfg.mount_xyz, cfg.mount_pitch)


@dataclass
class RobotHandles:
    """What `add_robot_and_scene` added. Ports belong to systems inside the caller's builder.

    base_pose_input: vector input [x, y, yaw] (metres, radians) of MultibodyPositionToGeometryPose.
    rgb_output: ImageRgba8U [H, W, 4]; depth_output: ImageDepth32F [H, W, 1] metres;
    X_WC_output: abstract RigidTransform, the camera pose in W.
    """

    plant: object
    scene_graph: object
    to_pose: object
    sensor: object
    scene_instances: list
    robot_instance: object
    base_pose_input: object
    rgb_output: object
    depth_output: object
    X_WC_output: object
    camera: PinholeCamera
    X_BC: np.ndarray

    def geometry(self, scenario: Scenario | None = None) -> SceneGeometry:
        """Ground-truth triangles of the scene (not the robot)."""
        return extract_geometry(self.plant, self.scene_graph, self.scene_instances, scenario)


def add_robot_and_scene(builder, scenario: Scenario, *, renderer_name: str = RENDERER_NAME,
                        scene_graph=None) -> RobotHandles:
    """Add a SceneGraph (unless given) with a VTK renderer, the scene, the kinematic base and its
    RGB-D sensor to `builder`, and return the handles (ports are not exported)."""
    from pydrake.geometry import SceneGraph

    cfg = scenario.camera
    camera = pinhole_from_config(cfg)
    X_BC = X_BC_from_config(cfg)
    if scene_graph is None:
        scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("scene_graph")
    _add_renderer(scene_graph, renderer_name)
    plant, scene_instances, robot, base = _add_plant(scene_graph, scenario)
    to_pose = _add_base_pose_to_geometry(builder, plant, scene_graph)
    sensor = _add_sensor(builder, plant, base, scene_graph, cfg, X_BC, renderer_name)
    return RobotHandles(
        plant=plant, scene_graph=scene_graph, to_pose=to_pose, sensor=sensor,
        scene_instances=scene_instances, robot_instance=robot,
        base_pose_input=to_pose.get_input_port(),
        rgb_output=sensor.color_image_output_port(),
        depth_output=sensor.depth_image_32F_output_port(),
        X_WC_output=sensor.body_pose_in_world_output_port(),
        camera=camera, X_BC=X_BC,
    )


def _add_renderer(scene_graph, renderer_name: str) -> None:
    """A headless (EGL) VTK renderer lit by `LIGHTS`, unless `scene_graph` has one of that name."""
    from pydrake.geometry import (
        LightParameter,
        MakeRenderEngineVtk,
        RenderEngineVtkParams,
    )

    if scene_graph.HasRenderer(renderer_name):
        return
    lights = [LightParameter(type="directional", frame=f, direction=np.asarray(d) / np.linalg.norm(d),
                             intensity=i) for f, d, i in LIGHTS]
    params = RenderEngineVtkParams(backend="EGL", lights=lights)
    scene_graph.AddRenderer(renderer_name, MakeRenderEngineVtk(params))


def _add_plant(scene_graph, scenario: Scenario):
    """(plant, scene instances, robot instance, base body): a finalized MultibodyPlant(0.0) with
    the scene and the base on a planar joint (x, y, yaw), registered with `scene_graph`."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import PlanarJoint, SpatialInertia

    plant = MultibodyPlant(0.0)
    plant.set_name("riskview_plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    scene_instances = add_scene(plant, scenario)
    robot = plant.AddModelInstance(ROBOT_MODEL)
    base = plant.AddRigidBody(BASE_BODY, robot, SpatialInertia.SolidBoxWithMass(1.0, 0.3, 0.3, 0.3))
    plant.AddJoint(PlanarJoint("base_planar", plant.world_frame(), base.body_frame()))
    plant.Finalize()
    if plant.num_positions() != 3:
        raise RuntimeError(
            f"the scene adds {plant.num_positions() - 3} free degrees of freedom; scene models "
            f"must be static or welded to the world"
        )
    return plant, scene_instances, robot, base


def _add_base_pose_to_geometry(builder, plant, scene_graph):
    """MultibodyPositionToGeometryPose from the base pose [x, y, yaw] into the SceneGraph."""
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose

    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant, input_multibody_state=False))
    to_pose.set_name("base_pose_to_geometry_pose")
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return to_pose


def _add_sensor(builder, plant, base, scene_graph, cfg: CameraConfig, X_BC: np.ndarray, renderer_name: str):
    """The RgbdSensor on `base` at X_BC [4, 4] with `cfg`'s intrinsics and depth range."""
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        RenderCameraCore,
    )
    from pydrake.math import RigidTransform
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    info = CameraInfo(cfg.width, cfg.height, cfg.fov_y)
    core = RenderCameraCore(renderer_name, info, ClippingRange(cfg.near, cfg.far), RigidTransform())
    sensor = builder.AddSystem(RgbdSensor(
        parent_id=plant.GetBodyFrameIdOrThrow(base.index()),
        X_PB=RigidTransform(X_BC),
        color_camera=ColorRenderCamera(core, show_window=False),
        depth_camera=DepthRenderCamera(core, DepthRange(cfg.near, cfg.far)),
    ))
    sensor.set_name("rgbd_sensor")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def build_rig_diagram(scenario: Scenario):
    """A Diagram with exported ports ``base_pose`` (in, [x, y, yaw]), ``rgb``, ``depth`` and
    ``X_WC`` (out). Returns (diagram, handles)."""
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    h = add_robot_and_scene(builder, scenario)
    builder.ExportInput(h.base_pose_input, "base_pose")
    builder.ExportOutput(h.rgb_output, "rgb")
    builder.ExportOutput(h.depth_output, "depth")
    builder.ExportOutput(h.X_WC_output, "X_WC")
    diagram = builder.Build()
    diagram.set_name("riskview_rgbd_rig")
    return diagram, h


class RgbdRig:
    """Build the scene + robot once, then render RGB-D frames for base poses.

    ``render(x, y, yaw)`` returns (rgb [H, W, 3] uint8, depth [H, W] float32 metres with +inf
    beyond `far` and 0 nearer than `near`, X_WC [4, 4]); ``render_images(x, y, yaw)`` the
    sensor's own values (ImageRgba8U, ImageDepth32F, RigidTransform), as the loop's mapper
    reads them. One context is reused across calls.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.diagram, self.handles = build_rig_diagram(scenario)
        self.context = self.diagram.CreateDefaultContext()
        self._in = self.diagram.GetInputPort("base_pose")
        self._rgb = self.diagram.GetOutputPort("rgb")
        self._depth = self.diagram.GetOutputPort("depth")
        self._X_WC = self.diagram.GetOutputPort("X_WC")
        self.camera = self.handles.camera
        self.X_BC = self.handles.X_BC
        self._geometry = None

    def geometry(self) -> SceneGeometry:
        if self._geometry is None:
            self._geometry = self.handles.geometry(self.scenario)
        return self._geometry

    def render_images(self, x: float, y: float, yaw: float):
        self._in.FixValue(self.context, np.array([x, y, yaw], dtype=float))
        return (self._rgb.Eval(self.context), self._depth.Eval(self.context),
                self._X_WC.Eval(self.context))

    def render(self, x: float, y: float, yaw: float):
        rgb_image, depth_image, X_WC = self.render_images(x, y, yaw)
        rgb = np.array(rgb_image.data[:, :, :3], copy=True)
        depth = np.array(depth_image.data[:, :, 0], dtype=np.float32, copy=True)
        return rgb, depth, X_WC.GetAsMatrix4()
