"""Open-loop replays of a run's captures with the view yaws swapped: the diagnosis's "where it
drove" against "where it looked" (diagnosis.py).

A replay takes a finished run's keyframes (keyframes.npy: each capture's number, kind, true and
estimated base pose, the yaw turned to; plans.json: the plans they served) and maps them again
in their order, with the loop's own pieces: each keyframe is rendered from its true pose by the
scene's RGB-D rig (`robot.RgbdRig`, the sensor the loop renders with), passed through the
run's sensing profile with the run's seed and capture number (`sensing.rgbd_noise`), and
folded into a fresh map (`cores.make_mapping_core`) at the pose the loop's mapper assigns
(the sensor's, or the estimate's when the odometry drifts) by the mapper's one rule
(`cores.add_capture`). Only the views at local waypoints change yaw, by a `YawRule`:

- SOURCE: the run's own yaws; the replay then rebuilds the run's map bit for bit (tests);
- NOMINAL: the nominal heading of the plan's local path (`base_motion.nominal_view_yaw`);
- NBV: the NBV variant's view rule (`cores.choose_view` through `variants.variant_cores`) on
  the replay's map as it is built, as the loop asks it: the plan's forward mask (the run's mask
  centres; radii from the replay's risk field) and the proximity weights on the replay's safe
  set, both from the risk snapshot of the map the plan started on (`cores.compute_risk` over
  the plan's box plus the planner's margins).

A new yaw rotates the true and the estimated pose alike, so the run's odometry error and the
base's turn residual (within ``loop.yaw_tolerance``) are kept; seed and exploration
look-arounds and captures while driving keep their poses. The schedule, the positions and the
pose errors are the run's: no planner, no simulator. What a closed loop would have done
differently after a different view (other plans, other drift) is not replayed; the diagnosis
measures that part as "where it drove".
"""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_riskview.base_motion import nominal_view_yaw
from drake_riskview.camera import X_WC_from_pose, wrap_angle
from drake_riskview.config import Scenario, sensor_model
from drake_riskview.cores import add_capture, default_cores, path_forward_mask, risk_grid
from drake_riskview.errors import InputError
from drake_riskview.evaluation.variants import Variant, variant_cores
from drake_riskview.protocol import CaptureKind, MapHandle, PlanKind, PlanSnapshot, RiskRegion
from drake_riskview.report import KEYFRAME_DTYPE
from drake_riskview.robot import RgbdRig, X_BC_from_config, pinhole_from_config
from drake_riskview.scenes import scene_geometry
from drake_riskview.sensing import odometry_drifts, rgbd_noise
from drake_riskview.threads import set_torch_threads


class YawRule(str, enum.Enum):
    """The yaw of each view at a local waypoint in a replay (module docstring)."""

    SOURCE = "source"
    NOMINAL = "nominal"
    NBV = "nbv"


@dataclass
class Replay:
    """A replay's final map (`handle`: map and observed space) and the keyframes as replayed
    ([N] `report.KEYFRAME_DTYPE`: the yaws rotated, target_yaw_rad the new view yaw)."""

    handle: MapHandle
    keyframes: np.ndarray

    def yaw_change_mean_rad(self, source: np.ndarray) -> float | None:
        """Mean |new − source yaw| (radians) over the waypoint views (None without any)."""
        return yaw_change_mean_rad(self.keyframes, source)


def yaw_change_mean_rad(keyframes: np.ndarray, source: np.ndarray) -> float | None:
    """Mean |yaw − source yaw| (radians) over the waypoint views of two keyframe tables of one
    capture schedule ([N] `KEYFRAME_DTYPE` each; None without a waypoint view)."""
    views = keyframes["kind"] == CaptureKind.WAYPOINT.value
    if not views.any():
        return None
    d = [abs(wrap_angle(a - b)) for a, b in zip(keyframes["yaw_rad"][views], source["yaw_rad"][views])]
    return float(np.mean(d))


_YAW_COLUMNS = ("yaw_rad", "est_yaw_rad", "target_yaw_rad")


def same_schedule(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two runs' keyframes ([N] `KEYFRAME_DTYPE` each) are the same captures, at the
    same times and base positions, differing at most in the yaws of their waypoint views: then
    each run is the other's path and schedule under its own yaw rule, which is what a replay
    with that rule approximates (diagnosis.py takes the runs themselves)."""
    if a.shape != b.shape:
        return False
    if any(not _equal(a[n], b[n]) for n in KEYFRAME_DTYPE.names if n not in _YAW_COLUMNS):
        return False
    fixed = a["kind"] != CaptureKind.WAYPOINT.value
    return all(_equal(a[n][fixed], b[n][fixed]) for n in _YAW_COLUMNS)


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Element-wise equal columns, NaN equal to NaN (a view without a target yaw)."""
    return np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def read_keyframes(run_dir) -> tuple[np.ndarray, dict[int, dict]]:
    """(keyframes [N] `KEYFRAME_DTYPE`, {plan_id: plan record}) of a run folder (report.py's
    keyframes.npy and plans.json); InputError naming what is missing."""
    run = Path(run_dir)
    files = [run / "keyframes.npy", run / "plans.json"]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise InputError(f"run folder {run} has no {' or '.join(missing)}: it was written by an older "
                         "version of drake_riskview; run it again to replay it")
    table = np.load(files[0])
    if table.dtype != KEYFRAME_DTYPE:
        raise InputError(f"{files[0]} holds {table.dtype}, not the keyframes of report.KEYFRAME_DTYPE")
    return table, {int(p["plan_id"]): p for p in json.loads(files[1].read_text())}


def _plan_region(plan: dict, scenario: Scenario) -> RiskRegion:
    """The x-y box where the planner read α for `plan`: its path and mask centres plus the
    planner's margins (planning.region_margin + loop.risk_region_margin_m)."""
    pts = np.asarray(plan["path"], float).reshape(-1, 2)
    if plan.get("mask_centers") is not None:
        pts = np.vstack([pts, np.asarray(plan["mask_centers"], float)[:, :2]])
    m = scenario.planning.region_margin + scenario.loop.risk_region_margin_m
    return RiskRegion(tuple(float(v) for v in pts.min(axis=0) - m), tuple(float(v) for v in pts.max(axis=0) + m))


class _NominalViews:
    """YawRule.NOMINAL: the nominal heading of the plan's local path at waypoint k."""

    def __init__(self, plans: dict[int, dict]):
        self.plans = plans

    def start(self, handle: MapHandle, plan_id: int) -> None:
        """Nothing to prepare: the heading reads the plan's path only."""

    def __call__(self, handle: MapHandle, row) -> float:
        return nominal_view_yaw(np.asarray(self.plans[int(row["plan_id"])]["path"], float), int(row["k"]))


class _NbvViews:
    """YawRule.NBV: the NBV variant's yaw on the replay's map (module docstring); `start`, at
    the first capture of a plan, takes its risk snapshot and builds its `PlanSnapshot`."""

    def __init__(self, scenario: Scenario, cores, plans: dict[int, dict], nbv):
        if nbv is None:
            raise InputError("the scenario's NBV is off (nbv.enabled: false): a replay cannot ask it for views")
        self.scenario, self.cores, self.plans, self.nbv = scenario, cores, plans, nbv
        self.risk, self.plan = None, None

    def start(self, handle: MapHandle, plan_id: int) -> None:
        plan = self.plans[plan_id]
        if PlanKind(plan["kind"]) is not PlanKind.PATH:
            return
        self.risk = self.cores.compute_risk(handle, self.risk, _plan_region(plan, self.scenario))
        centers = plan.get("mask_centers")
        mask = None if centers is None else path_forward_mask(
            np.asarray(centers, float)[:, :2], self.risk.field, self.scenario.planning,
            self.scenario.camera.mount_xyz[2])
        self.plan = PlanSnapshot(plan_id=plan_id, kind=PlanKind.PATH, path=np.asarray(plan["path"], float),
                                 mask=mask)

    def __call__(self, handle: MapHandle, row) -> float:
        k = int(row["k"])
        yaw, _, _ = self.nbv(handle, self.plan, k, self.risk, nominal_view_yaw(self.plan.path, k))
        return float(yaw)


class _Sensor:
    """The loop's sensor for replayed keyframes: the rig renders the true pose, the sensing
    profile corrupts the frame (seed, capture number), the mapper's pose rule places it (the
    sensor's pose, or the estimate's camera pose when the odometry drifts:
    `systems.builder.RiskviewSystems.X_WC_port`)."""

    def __init__(self, scenario: Scenario, camera, X_BC: np.ndarray):
        model = sensor_model(scenario.sensing)
        self.rig, self.camera, self.X_BC = RgbdRig(scenario), camera, X_BC
        self.sense = rgbd_noise(model, camera, scenario.sensing.seed)
        self.drifts = odometry_drifts(model)

    def capture(self, handle: MapHandle, row) -> None:
        """Render, sense and map one keyframe row (`report.KEYFRAME_DTYPE`)."""
        from drake_riskview.systems.mapper import depth_from_image, rgb_from_image  # the mapper's readers

        rgb, depth, X_WC = self.rig.render_images(row["x_m"], row["y_m"], row["yaw_rad"])
        X = X_WC_from_pose(row["est_x_m"], row["est_y_m"], row["est_yaw_rad"], self.X_BC) if self.drifts \
            else X_WC.GetAsMatrix4()
        add_capture(handle, rgb_from_image(rgb), depth_from_image(depth), X, capture=int(row["capture"]),
                    time_s=float(row["t_s"]), camera=self.camera, sense=self.sense)


def replay_keyframes(scenario: Scenario, keyframes: np.ndarray, plans: dict[int, dict], rule: YawRule, *,
                     geometry=None, variant: Variant = Variant.OURS, nbv_scenario: Scenario | None = None) -> Replay:
    """Map `keyframes` ([N] `KEYFRAME_DTYPE` of a run of `scenario`, with the `plans` they
    served, `read_keyframes`) again with the waypoint views' yaws by `rule`; the NBV rule is
    `variant`'s with the NBV settings of `nbv_scenario` (None: `scenario`; the variant's own
    scenario when it differs from the replayed run's, e.g. in its objective). `geometry`: the
    scene's `SceneGeometry` (None: parsed here)."""
    rule = YawRule(rule)
    geometry = geometry if geometry is not None else scene_geometry(scenario)
    camera, X_BC = pinhole_from_config(scenario.camera), X_BC_from_config(scenario.camera)
    cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max, camera=camera, X_BC=X_BC)
    views = _NominalViews(plans) if rule is YawRule.NOMINAL else \
        _NbvViews(scenario, cores, plans, _nbv_rule(nbv_scenario or scenario, variant, geometry)) \
        if rule is YawRule.NBV else None
    sensor, handle, out = _Sensor(scenario, camera, X_BC), MapHandle(*cores.make_mapping_core()), keyframes.copy()
    before = set_torch_threads(scenario.loop.torch_threads)
    try:
        for i in range(len(out)):
            if views is not None and (i == 0 or out[i]["plan_id"] != out[i - 1]["plan_id"]):
                views.start(handle, int(out[i]["plan_id"]))
            if views is not None and out[i]["kind"] == CaptureKind.WAYPOINT.value:
                _turn(out[i], views(handle, out[i]))
            sensor.capture(handle, out[i])
    finally:
        set_torch_threads(before)
    return Replay(handle, out)


def _nbv_rule(scenario: Scenario, variant: Variant, geometry):
    """The loop's NBV core of `variant` for `scenario` (`variants.variant_cores`; None: NBV off)."""
    camera, X_BC = pinhole_from_config(scenario.camera), X_BC_from_config(scenario.camera)
    cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max, camera=camera, X_BC=X_BC)
    grid2 = risk_grid(scenario, geometry.bounds_min, geometry.bounds_max).project_2d()
    return variant_cores(cores, scenario, variant, scenario.nbv.seed, camera=camera, X_BC=X_BC, grid2=grid2).nbv


def _turn(row, target_yaw: float) -> None:
    """A keyframe row turned to view `target_yaw` (radians): its true and estimated yaw rotated
    by the change of the yaw it turned to (nothing when that is 0: the same bits). Mutates row."""
    shift = wrap_angle(target_yaw - float(row["target_yaw_rad"]))
    row["target_yaw_rad"] = target_yaw
    if shift != 0.0:
        row["yaw_rad"] += shift
        row["est_yaw_rad"] += shift


def replay_run(scenario: Scenario, run_dir, rule: YawRule, *, geometry=None, variant: Variant = Variant.OURS,
               nbv_scenario: Scenario | None = None) -> tuple[Replay, np.ndarray]:
    """`replay_keyframes` of the run folder `run_dir` (a run of `scenario`);
    -> (the replay, the run's own keyframes)."""
    keyframes, plans = read_keyframes(run_dir)
    return replay_keyframes(scenario, keyframes, plans, rule, geometry=geometry, variant=variant,
                            nbv_scenario=nbv_scenario), keyframes
