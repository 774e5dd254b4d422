"""Typed configuration: one dataclass per part, nested in a `Scenario`.

Read and written with Drake's ``yaml_load_typed`` / ``yaml_dump_typed``; unknown keys are
errors. Every tunable number of the algorithms lives here, with its unit, never as a literal in
the code. Each section is owned by one module (named in its docstring); add fields there.
"""

# No `from __future__ import annotations`: Drake's yaml loader needs real (not string) types.
import dataclasses
import enum
import importlib.resources
import math
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from drake_riskview.checks import positive
from drake_riskview.errors import ConfigError, InputError, cut, shown
from drake_riskview.grid import connectivity_problem, footprint_reach
from drake_riskview.resources import memory_problem

PACKAGE_ROOT = Path(__file__).resolve().parent
# Scenarios, scenes, maps and benchmark specs ship inside the package (package data), so an
# installed wheel and a Ray worker on another node find them exactly like a source checkout.
MODELS_DIR = Path(str(importlib.resources.files("drake_riskview") / "models"))
SCENARIOS_DIR = MODELS_DIR / "scenarios"
DEFAULT_SCENARIO = SCENARIOS_DIR / "default_apartment.yaml"
PRESETS_DIR = MODELS_DIR / "presets"


# ------------------------------------------------------------------------------------------------
# Modes (config fields hold their values as strings; the code compares the Enums)
# ------------------------------------------------------------------------------------------------
class Preset(enum.Enum):
    """A named overlay of settings (`apply_preset`): "default" = the scenario as written (the
    tuned values); "paper" = the shipped models/presets/paper.yaml, the source paper's values and
    definitions (docs/paper_vs_defaults.md lists every difference)."""

    DEFAULT = "default"
    PAPER = "paper"
    # The paper's values read for its own agent (γ a plain α threshold at the body's edge, the
    # mask on the reference waypoints) and scaled to our body (`scale_to_body`).
    PAPER_SCALED = "paper_scaled"


class RiskMode(enum.Enum):
    """Where α is evaluated and planned on (risk_field.RiskLattice)."""

    GROUND = "ground"  # the 3-D grid's body-height layers; planned on their min over x-y (2-D)
    AERIAL = "aerial"  # the whole 3-D grid, planned in 3-D

    @property
    def planning_ndim(self) -> int:
        """The dimension of the grid the planner searches (2 ground, 3 aerial)."""
        return 2 if self is RiskMode.GROUND else 3


class GammaReference(enum.Enum):
    """What the safe-set threshold γ is measured from (`safe_threshold`)."""

    ALPHA = "alpha"  # α ≥ γ
    BODY = "body"  # α ≥ robot.radius + γ: γ is a margin beyond the robot's body


class MaskOn(enum.Enum):
    """The waypoints the forward mask is built on (cores.plan_local_path)."""

    LOCAL_PATH = "local_path"  # the segment's local waypoints (the safe path planned)
    REFERENCE = "reference"  # the segment's reference waypoints z_j, z_{j+1}, an unsafe goal included


class MaskShape(enum.Enum):
    """Shape of the forward mask around each local waypoint (planning.path_mask)."""

    CYLINDER = "cylinder"  # vertical cylinder of radius r_mask over x-y
    BALL = "ball"  # 3-D ball of radius r_mask around the waypoint at the camera's height


class EigForm(enum.Enum):
    """How λ enters the EIG (eig.eig)."""

    SPLIT = "split"  # Σ (v H_new + λ_c) / (H_prior + λ_p)
    PAPER = "paper"  # Σ v (H_new + λ) / (H_prior + λ)


class NbvObjective(enum.Enum):
    """What the NBV maximises (nbv.ViewObjective)."""

    FISHER = "fisher"  # the EIG over the masked splats (eig.py)
    FISHER_COVERAGE = "fisher_coverage"  # + the never-observed cells it would see (coverage.py)


class StopRule(enum.Enum):
    """Early stop of the NBV ascent (view_search.step_gain): what a step's EIG gain is divided by."""

    RELATIVE_STEP = "relative_step"  # the EIG before the step
    NOMINAL_GAIN = "nominal_gain"  # the nominal view's EIG


class YawGradient(enum.Enum):
    """How the NBV ascent gets ∂EIG/∂(yaw, pitch) (nbv.ViewObjective)."""

    AUTOGRAD = "autograd"  # exact: torch autograd through the Fisher (create_graph; slower)
    CENTRAL_DIFFERENCE = "central_difference"  # (EIG(x + h) − EIG(x − h)) / 2h, h = gradient_step


class PriorViews(enum.Enum):
    """Which parameters the Fisher prior is evaluated at (mapping.SplatMapper)."""

    RUNNING = "running"  # each keyframe's at the parameters when it was added
    CURRENT = "current"  # all keyframes' at the current parameters


class SensingProfile(enum.Enum):
    """Which sensor and odometry errors the loop simulates (SensingConfig, sensing.py)."""

    IDEAL = "ideal"  # the renderer's exact images and the true pose
    RGBD_REALISTIC = "rgbd_realistic"  # a Kinect-v1-class RGB-D camera on drifting odometry

# The choices of the string-valued settings: the one list that validate_scenario and the modules
# reading each setting check against (`one_of` words the error message).
SCENE_KINDS = ("apartment", "office", "procedural", "house", "yard", "mesh", "sdf")
FILE_SCENE_KINDS = ("mesh", "sdf")  # scene kinds read from scene.file
NBV_PARAM_SETS = ("fast", "full")
NBV_SOLVERS = ("bracket", "gradient", "snopt", "ipopt", "nlopt")
NBV_MP_FORMULATIONS = ("angle", "circle")
RENDER_BACKENDS = ("auto", "torch", "gsplat")


def one_of(choices) -> str:
    """"a, b or c": the choices for an error message."""
    return ", ".join(choices[:-1]) + f" or {choices[-1]}" if len(choices) > 1 else choices[0]


# ------------------------------------------------------------------------------------------------
# Scene, robot and camera (owned by scenes.py / robot.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class SceneConfig:
    """Which world to load (scenes.py).

    kind: "apartment" (the embedded default), "office" (Drake's quadrotor office + floor),
      "procedural" (generated from `seed`), "house" (rooms around an open hall), "yard" (an open
      walled yard with obstacles scattered from `seed`), "mesh" (a triangle-mesh file), or "sdf"
      (any SDFormat/URDF/.dmd.yaml file through Drake's parser).
    file: model or mesh file for kinds "mesh" and "sdf": a path (relative to the scenario file)
      or a ``package://drake_riskview/...`` URL.
    """

    kind: str = "apartment"
    file: str = ""
    seed: int = 0
    # Pose of a mesh scene in W: x, y, z (metres), roll, pitch, yaw (radians); and its scale.
    mesh_pose: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    mesh_scale: float = 1.0
    # Procedural generator: overall footprint (metres) and number of rooms.
    procedural_size: list[float] = field(default_factory=lambda: [10.0, 8.0])
    procedural_rooms: int = 4
    # House generator (kind "house", scenes.house_layout): side of the square house and of its
    # open central hall (metres).
    house_size: float = 32.0
    house_hall: float = 12.0
    # Yard generator (kind "yard", scenes.yard_boxes): side of the square yard and the pitch of
    # the lattice its obstacles are scattered on (metres).
    yard_size: float = 30.0
    yard_pitch: float = 6.0
    # Evaluation / planning bounds of the world, x-y (metres). Empty = taken from the scene.
    bounds_min: list[float] = field(default_factory=list)
    bounds_max: list[float] = field(default_factory=list)
    # Ground truth (groundtruth.py): occupancy-grid spacing for the "Shortest" baseline and the
    # height step at which the robot's body slab is sampled (metres).
    gt_grid_spacing: float = 0.05
    gt_height_step: float = 0.05


@dataclass
class RobotConfig:
    """The kinematic mobile base (robot.py)."""

    radius: float = 0.25  # metres, footprint for clearance and occupancy
    body_z_min: float = 0.1  # metres above the floor: the lowest obstacle height that matters
    body_z_max: float = 1.2  # metres: the top of the robot's body
    speed: float = 0.5  # metres / second along the local path
    yaw_rate: float = 1.5  # radians / second when turning to a view


@dataclass
class CameraConfig:
    """The forward-facing RGB-D camera (robot.py / camera.py)."""

    width: int = 160
    height: int = 120
    fov_y: float = math.radians(60.0)  # radians
    near: float = 0.1  # metres
    far: float = 8.0  # metres
    # Mount on the base: x, y, z (metres) in B, and pitch (radians, positive looks down).
    mount_xyz: list[float] = field(default_factory=lambda: [0.15, 0.0, 0.6])
    mount_pitch: float = 0.0


# ------------------------------------------------------------------------------------------------
# Mapping and rendering (owned by mapping.py / render.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class RenderConfig:
    """The differentiable splat renderer (render.py)."""

    backend: str = "auto"  # "torch" (CPU), "gsplat" (CUDA), or "auto" (gsplat when CUDA is present)
    background: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # RGB in [0, 1]
    min_alpha: float = 1.0 / 255.0  # contributions below this are dropped
    max_alpha: float = 0.99  # per-splat alpha clamp
    # A pixel stops compositing once its transmittance has fallen below this (the early stop of
    # 3DGS and gsplat, their value): the splats behind it would change it by less; 0: never stop.
    min_transmittance: float = 1e-4
    sigma_extent: float = 3.0  # splat footprint half-width in 2-D standard deviations
    eps2d: float = 0.3  # pixels², low-pass dilation of projected covariances (as 3DGS)


@dataclass
class MappingConfig:
    """Online Gaussian-splat mapping from RGB-D keyframes (mapping.py)."""

    seed_stride: int = 3  # pixels: back-project every stride-th pixel to seed splats
    init_scale_factor: float = 0.6  # initial σ as a fraction of the seed spacing (stride pixels at depth)
    depth_weight: float = 1.0  # ψ in L = L1(C) + ψ L1(D)
    iterations_per_keyframe: int = 20
    window: int = 4  # keyframes optimised together (current + overlapping past ones)
    views_per_step: int = 1  # views rendered per Adam step: the current one on every other step, then past ones in turn
    overlap_stride: int = 8  # pixels: subsampling of a keyframe's points for the overlap test
    overlap_depth_tolerance: float = 0.2  # metres: a point counts as seen by a past keyframe within this depth
    frustum_margin: float = 1.3  # mapping renders skip splats outside this × the image half-angles (<= 0: off)
    min_overlap: float = 0.05  # past keyframes seeing less than this fraction of the current points are skipped
    lr_means: float = 1e-3
    lr_scales: float = 5e-3
    lr_opacities: float = 5e-2
    lr_colors: float = 5e-3  # 5e-2 made colours random-walk: more iterations then fitted worse
    init_opacity: float = 0.9
    densify_alpha: float = 0.5  # add splats where rendered alpha is below this
    densify_depth_error: float = 0.1  # metres: or where depth is off by more than this
    densify_color_error: float = 0.1  # or where the mean |colour error| over RGB exceeds this (<= 0: off)
    prune_opacity: float = 0.005
    prune_scale: float = 0.5  # metres: splats larger than this are pruned
    # Estimate the background colour from the pixels with depth beyond far (the sky of a roofless
    # scene) and fit those pixels as background; off = the renderer's fixed background, ignored.
    fit_background: bool = True
    # SplatMapper.refine (after the path; the loop does not call it): passes over all keyframes.
    refine_epochs: int = 3
    refine_lr_factor: float = 1.0  # refinement learning rates = the ones above × this
    pose_noise_xyz: float = 0.0  # metres, std of simulated pose noise (robustness studies)
    pose_noise_rot: float = 0.0  # radians
    max_splats: int = 200_000
    update_fisher_prior: bool = True  # add each keyframe's full Fisher diagonal to map.fisher_prior
    # Which Fisher prior (PriorViews): "running" = each keyframe's diagonal at the parameters when
    # it was added, summed; "current" = the sum over all keyframes at the current parameters (the
    # paper's H_prior), computed when read (SplatMapper.prior_for) over the keyframes that see the
    # splats read (cost grows with those keyframes).
    prior_views: str = "running"
    seed: int = 0


# ------------------------------------------------------------------------------------------------
# Risk and planning (owned by avar.py / risk_field.py / observed.py / planning.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class RiskConfig:
    """AV@R risk field and observed space (risk_field.py, observed.py)."""

    epsilon: float = 0.05  # AV@R tail probability in (0, 1)
    grid_spacing: float = 0.1  # metres
    mode: str = "ground"  # RiskMode: "ground" (2-D over body heights) or "aerial" (3-D)
    min_opacity: float = 0.1  # splats below this opacity are not obstacles
    anisotropic: bool = False
    unknown_is_unsafe: bool = True  # never plan through cells no depth ray has observed
    # Ground mode: splats whose mean lies below this height (metres) are the floor, not obstacles.
    ground_ignore_below: float = 0.05
    # Ground mode: a splat whose mean lies below floor_max_z (metres) and whose extent,
    # floor_sigmas times its largest std, reaches the floor plane z = 0 is floor, not an
    # obstacle (a floor splat drifted up; its k·σ would make a phantom obstacle). See
    # risk_field.obstacle_mask.
    floor_max_z: float = 0.15
    floor_sigmas: float = 2.0
    # Risk field search: edge of the buckets (cubes) splats and grid points are sorted into, metres.
    bucket_size: float = 0.3
    prune_dominated: bool = True  # risk field: drop splats that can never be the minimiser (exact)
    # Risk field values above this (metres) are reported as this value, which bounds the search
    # (faster far from obstacles) and the reach of a map change (risk_local.py). Derived from what
    # reads the loop's capped α (risk_local.alpha_cap_lower_bound): the safe set (gamma 0.45)
    # and the live view's colour range (VizConfig.risk_vmax 1.0 m); 1.0 m meets both. The
    # forward mask reads the exact α above the cap; figures and the evaluation use the uncapped
    # whole field. 0 or less = no cap (exact everywhere, +inf on empty maps; the local field
    # needs a cap).
    alpha_cap: float = 1.0
    # Local risk field (risk_local.py): edge of its storage tiles, in grid vertices per axis.
    tile_cells: int = 16
    # Observed space (2-D projection over body heights): a column is free when none of its
    # layers is occupied and at least this fraction of them has been observed free.
    column_free_fraction: float = 0.5
    # A cell is OCCUPIED when it holds a ray end point and hits >= this fraction of all rays that
    # touched it. 0 = any hit (the default: a measured surface is an obstacle, however many rays
    # grazed the cell on their way to a wall further on); 0.5 = a majority vote.
    occupied_hit_fraction: float = 0.0
    observe_stride: int = 1  # observed space: carve every stride-th pixel (rows and columns)


@dataclass
class PlanningConfig:
    """Safe local planning: safe set, proxy subgoal, A*, forward mask (planning.py)."""

    gamma: float = 0.45  # metres: safe set Q^f = {α ≥ threshold}, see gamma_reference
    # What γ is measured from (GammaReference): "alpha" = the threshold is γ itself; "body" = γ
    # is a margin beyond the robot's body, threshold robot.radius + γ (the paper preset).
    gamma_reference: str = "alpha"
    region_margin: float = 1.5  # metres around each reference segment
    proxy_radius: float = 1.0  # δ, metres
    proxy_radius_growth: float = 1.5  # δ multiplier per exploration retry
    max_explore_retries: int = 4  # exploration retries over which δ and the region grow
    connectivity: int = 8  # 4 / 8 in 2-D, 6 / 26 in 3-D
    risk_penalty: float = 0.0  # extra cost per metre × (γ / α) on top of length
    waypoint_spacing: float = 0.5  # metres between local waypoints taken from the A* path
    mask_beta1: float = 1.5  # metres: r_mask = β₁ exp(−β₂ α)
    mask_beta2: float = 1.0  # 1 / metres
    # Shape of the forward mask (MaskShape): "cylinder" = vertical cylinders of radius r_mask over
    # x-y (every height); "ball" = 3-D balls of radius r_mask around each waypoint at the
    # camera's height (the paper's B(z_k, r_mask(z_k))).
    mask_shape: str = "cylinder"
    # Which waypoints the mask is built on (MaskOn): "local_path" = the planned local waypoints;
    # "reference" = the segment's start and reference goal, the paper's Π over Z (an unsafe
    # subgoal, whose small α gives the largest ball, included).
    mask_on: str = "local_path"
    # Proxy subgoal only among safe cells connected to the start (else the paper's plain argmax
    # over the safe set in the ball, which may be unreachable).
    proxy_reachable_only: bool = True
    max_expansions: int = 0  # A* node expansions before giving up; 0 = no limit (the region bounds it)


def safe_threshold(cfg: PlanningConfig, robot_radius: float | None = None) -> float:
    """The α (metres) a cell needs to be safe: γ when ``cfg.gamma_reference`` is "alpha"; the
    robot's radius (metres) + γ when it is "body" (γ a margin beyond the body, the paper's
    reading). Every reader of γ calls this, so the rule lives here alone."""
    if GammaReference(cfg.gamma_reference) is GammaReference.ALPHA:
        return float(cfg.gamma)
    if robot_radius is None:
        raise InputError("planning.gamma_reference is 'body' (gamma is a margin beyond the robot's body): "
                         "pass robot_radius (metres, scenario.robot.radius)")
    return float(positive("robot_radius (metres)", robot_radius)) + float(cfg.gamma)


# ------------------------------------------------------------------------------------------------
# Next-best view (owned by fisher.py / eig.py / nbv.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class NbvConfig:
    """Fisher-information next-best-view on S¹ (fisher.py, eig.py, nbv.py)."""

    enabled: bool = True
    param_set: str = "fast"  # "fast" = means + opacity; "full" = + colour + log-scale
    # EIG rule (EigForm): "split" = Σ (v H_new + λ_c) / (H_prior + λ_p) with the two λ below;
    # "paper" = Σ v (H_new + λ) / (H_prior + λ), H = diag(JᵀJ) + λI in candidate and prior alike,
    # λ = fisher_lambda (denominators >= λ; a ratio of 1 where no view informs a parameter).
    eig_form: str = "split"
    # NbvObjective: "fisher" = the EIG alone (the paper's; presets/paper.yaml keeps it);
    # "fisher_coverage" adds the never-observed cells of the forward mask the view would see, each
    # valued as one newly seeded splat (coverage.py). The default since the selection sweep
    # (docs/ablation.md, "The selection").
    objective: str = "fisher_coverage"
    lambda_c: float = 0.0  # λ_c added to each numerator term ("split")
    lambda_p: float = 0.1  # λ_p added to the prior (0.1 AG-SLAM preset, 1e-6 FisherRF preset; "split")
    fisher_lambda: float = 0.01  # λ of H = diag(JᵀJ) + λI ("paper"), in squared pixel-value units
    weight_a: float = 1.0  # v = a exp(−b d_g)
    weight_b: float = 0.5  # 1 / metres
    unreachable_distance: float = -1.0  # metres for splats with no graph path; < 0 = Euclidean
    render_scale: float = 0.5  # NBV renders at this fraction of the camera resolution
    # One of NBV_SOLVERS. "bracket" (view_search.bracket_search): from the best starts, a climb to a
    # bracket of the peak and a kink (V) model of it, no gradient. It replaced "gradient"
    # (Riemannian gradient ascent, the paper's; presets/paper.yaml keeps it) as the default: on
    # the NBV benchmark it reaches the dense sweep's optimum in about a third of the
    # evaluations, under half a 36-bin sweep's time (scripts/bench.sh nbv).
    solver: str = "bracket"
    seeds: int = 4  # multi-start yaws
    refine_top: int = 2  # how many of the best starts are refined
    step_size: float = 0.5  # radians: η of the gradient ascent; the bracket's climbing step
    # Radians: the gradient ascent's backtracking gives up below this step; the bracket search
    # splits no interval narrower.
    min_step: float = 2e-3
    armijo: float = 1e-4  # sufficient-increase constant of the backtracking line search
    max_iterations: int = 10  # iterations of a gradient ascent run; evaluations of a bracket run
    # ∂EIG/∂yaw of the ascent (YawGradient): "central_difference" costs two compiled Fisher
    # evaluations, a few times cheaper than "autograd" (exact, through torch's create_graph);
    # they agree to O(h²) where the EIG is smooth (a step of h moves a pixel by h·f ≪ 1 px).
    yaw_gradient: str = "central_difference"
    gradient_step: float = 0.02  # radians, h of the central difference
    # Early stop of the ascent (StopRule) once a step's EIG gain falls below min_gain:
    # "relative_step" = gain relative to the EIG before the step; "nominal_gain" = gain in units
    # of the nominal view's EIG (the scale of the reported % gain; the paper preset).
    stop_rule: str = "relative_step"
    min_gain: float = 1e-3
    mp_formulation: str = "angle"  # MathematicalProgram solvers: "angle" (ψ) or "circle" ((c, s), c²+s²=1)
    # Splats outside this multiple of the view frustum (centre direction, as gsplat's 1.3) are
    # left out of the NBV Fisher; <= 0 keeps every splat in front of the near plane.
    guard_band: float = 1.3
    # The splat budget of one view (view_search.Minibatch): 0 = every masked splat in view (the exact
    # sum); else the search scores its views on an importance sample of them (Poisson sampling,
    # probability ∝ nbv.ViewObjective.sampling_bound, Horvitz–Thompson estimate) of at most this
    # many, the smallest whose relative standard error meets minibatch_rse at every start of the
    # ring (scored exactly, as is the chosen view; 0: always minibatch). Off by default: the
    # Fisher's chain rule already runs for the masked splats in view alone, and rendering the
    # splats in view (which the sample cannot skip: they occlude) is where a view's time goes, so
    # a sample saves little and its noise costs search steps (scripts/bench.sh nbv: budget_*,
    # per-scene times without it within 0.25 s a view).
    minibatch: int = 0
    minibatch_rse: float = 0.02
    optimize_pitch: bool = False
    pitch_limit: float = math.radians(20.0)  # radians
    seed: int = 0


# ------------------------------------------------------------------------------------------------
# The loop and its outputs (owned by systems/ and loop.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class LoopConfig:
    """Algorithm 1 under Drake's Simulator (systems/)."""

    control_period: float = 0.1  # seconds between controller updates
    capture_period: float = 0.5  # seconds between keyframes while driving
    max_sim_time: float = 600.0  # seconds of simulated time before giving up
    goal_tolerance: float = 0.3  # metres
    # Extra keyframes while driving between local waypoints, every capture_period (costs mapping
    # time; the loop always captures at each local waypoint after turning to its NBV yaw). Off:
    # they take house_large below real time (docs/ablation.md, "The selection").
    capture_while_driving: bool = False
    # At each local waypoint, after the NBV view, also turn to the forward view (the nominal
    # heading along the path, `base_motion.nominal_view_yaw`) and capture it, unless the NBV view
    # already is it (within yaw_tolerance): the NBV's view plus the one nominal heading takes.
    capture_forward: bool = False
    waypoint_tolerance: float = 0.05  # metres: a local waypoint counts as reached
    yaw_tolerance: float = 0.02  # radians: a view yaw counts as reached
    seed_views: int = 6  # look-around yaws captured at the start so the safe set is not empty
    explore_views: int = 6  # look-around yaws when no proxy subgoal exists ("no proxy" case)
    max_plans_per_waypoint: int = 60  # local plans for one reference waypoint before giving up
    # Frontier exploration (exploration.py): look-arounds + frontier moves for one reference
    # waypoint before stopping UNREACHABLE, and the radius (metres) around each place explored
    # (looked around at, or a frontier the planner could not reach) whose frontiers are skipped.
    max_explorations: int = 24
    explore_visited_radius: float = 0.6
    # Metres: a frontier is a safe cell this close to never-observed space. The safe set keeps
    # robot.radius + risk.grid_spacing/√2 (0.32 m at the defaults) from it, so this must exceed
    # that margin. The default covers the camera's blind floor: the forward camera (0.6 m up,
    # 60° vertical field of view) leaves the floor within about 1 m of the robot unseen at the
    # low body layers, so a look-around from a cell closer to an unknown patch (one just past a
    # door) never observes it, and the patch cuts the footprint-aware safe set at the door.
    frontier_reach: float = 1.2
    # Seconds of wall-clock time before the run ends as budget_exhausted; 0 = no limit. The only
    # wall-clock read that affects a run: it may end it, but no decision of the loop (plans,
    # views, captures, map updates) reads the clock, so the same inputs give the same path.
    max_wall_time: float = 0.0
    risk_margin_m: float = 1.0  # metres: the risk grid extends this far beyond the scene bounds
    # metres: the risk field is evaluated over the planner's local region widened by this much
    # (supervisor.risk_region), beyond the robot's footprint at the region's edge.
    risk_region_margin_m: float = 1.0
    # Half-size (metres) of the square around the start assumed free in the observed space: the
    # robot stands there and its forward camera cannot see the low layers right next to it.
    start_free_half_size: float = 0.6
    # --meshcat: seconds of simulated time between live drawings / recorded frames, and a map
    # snapshot in the recording every this many map versions (each one adds to meshcat.html).
    draw_period: float = 1.0
    record_map_every: int = 4
    # torch intra-op threads during a run (restored afterwards); 0 = leave torch's default.
    # The loop's tensors are small (<= 160x120 images): on 2 shared cores more threads mostly
    # spin and contend (measured 5x slower wall time with torch's default than with 1).
    torch_threads: int = 1


# ------------------------------------------------------------------------------------------------
# Sensing (owned by sensing.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class SensorModel:
    """The values of a sensing profile, every one concrete (sensing.py applies them; the
    sources of the rgbd_realistic values are in docs/sensing.md). A zero turns its effect off.

    Depth (metres along the optical axis, θ the incidence angle between the surface normal and
    the pixel's ray): axial noise σ_z(z, θ) = axial_base + axial_quadratic (z − axial_z0)² +
    axial_angle θ² / (√z (π/2 − θ)²), the total standard deviation of the output, quantisation
    included; lateral noise: the pixel reads the depth at a point displaced by N(0, σ_L²) pixels
    per image axis, σ_L = (lateral_px + lateral_angle_px θ / (π/2 − θ)) · f / lateral_focal_px
    (pixel values of a camera of focal length lateral_focal_px, rescaled to this camera's f;
    0 = this camera's own pixels). Odometry: random walks whose variance grows with the distance
    driven and the angle turned (std after 1 m or 1 rad: the values below)."""

    depth_axial_base: float = 0.0  # metres
    depth_axial_quadratic: float = 0.0  # 1 / metre
    depth_axial_z0: float = 0.0  # metres
    depth_axial_angle: float = 0.0  # metres^1.5
    depth_lateral_px: float = 0.0  # pixels (of a camera with focal length depth_lateral_focal_px)
    depth_lateral_angle_px: float = 0.0  # pixels
    depth_lateral_focal_px: float = 0.0  # pixels; 0 = the stds are in this camera's pixels
    # 1/metre: the disparity 1/z is rounded to multiples of this, depth steps ≈ step · z².
    depth_disparity_step: float = 0.0
    depth_min_range: float = 0.0  # metres: nearer returns are missing (0 = none)
    depth_max_range: float = 0.0  # metres: farther returns (and +inf) are missing (0 = no limit)
    depth_max_incidence: float = 0.0  # radians: returns at θ beyond this are missing (0 = no limit)
    depth_dropout: float = 0.0  # probability that a pixel's depth is missing, independently
    # Colour (values in [0, 1]): σ² = rgb_read_std² + rgb_shot · I, then rounded to 8 bits.
    rgb_read_std: float = 0.0
    rgb_shot: float = 0.0  # variance per unit intensity
    odometry_xy_std: float = 0.0  # metres per √metre driven, each horizontal axis
    odometry_yaw_std_per_m: float = 0.0  # radians per √metre driven
    odometry_yaw_std_per_rad: float = 0.0  # radians per √radian turned


# The profiles' values; docs/sensing.md gives each one's source or reason.
SENSING_PROFILES = {
    SensingProfile.IDEAL: SensorModel(),
    SensingProfile.RGBD_REALISTIC: SensorModel(
        # Nguyen, Izadi & Lovell (3DIMPVT 2012), Kinect v1: σ_z = 0.0012 + 0.0019 (z − 0.4)²
        # + 0.0001 θ² / (√z (π/2 − θ)²) m; σ_L = 0.8 + 0.035 θ / (π/2 − θ) px at 640x480,
        # whose focal length is 575.8 px (the OpenNI / ROS default Kinect depth intrinsics).
        depth_axial_base=0.0012, depth_axial_quadratic=0.0019, depth_axial_z0=0.4,
        depth_axial_angle=0.0001, depth_lateral_px=0.8, depth_lateral_angle_px=0.035,
        depth_lateral_focal_px=575.8,
        # Khoshelham & Oude Elberink (Sensors 2012): depth resolution ≈ 2.85e-3 z² m.
        depth_disparity_step=2.85e-3,
        # The axial model's lower end (0.4 m); Kinect v1's practical upper range (4 m).
        depth_min_range=0.4, depth_max_range=4.0,
        # 75°: inside the 70-80° band where structured-light returns drop out.
        depth_max_incidence=math.radians(75.0),
        depth_dropout=0.02,  # a few per cent of pixels with no return
        rgb_read_std=0.01, rgb_shot=1e-4,  # about 3/255 at mid grey, an 8-bit webcam-class sensor
        # Wheel + gyro odometry without loop closure: 1 cm after 1 m, 0.11° per √m, 0.29° per √rad.
        odometry_xy_std=0.01, odometry_yaw_std_per_m=0.002, odometry_yaw_std_per_rad=0.005,
    ),
}


@dataclass
class SensingConfig:
    """Simulated sensor and odometry errors (sensing.py). `profile` (SensingProfile) gives
    every value left empty (null); a value set here replaces the profile's (same meaning and
    units as `SensorModel`'s field of that name). "ideal", the default, simulates none: the
    mapper gets the renderer's images and everything reads the true pose. `seed` drives every
    noise source (the benchmark sets it to the job seed)."""

    profile: str = "ideal"
    seed: int = 0
    depth_axial_base: typing.Optional[float] = None
    depth_axial_quadratic: typing.Optional[float] = None
    depth_axial_z0: typing.Optional[float] = None
    depth_axial_angle: typing.Optional[float] = None
    depth_lateral_px: typing.Optional[float] = None
    depth_lateral_angle_px: typing.Optional[float] = None
    depth_lateral_focal_px: typing.Optional[float] = None
    depth_disparity_step: typing.Optional[float] = None
    depth_min_range: typing.Optional[float] = None
    depth_max_range: typing.Optional[float] = None
    depth_max_incidence: typing.Optional[float] = None
    depth_dropout: typing.Optional[float] = None
    rgb_read_std: typing.Optional[float] = None
    rgb_shot: typing.Optional[float] = None
    odometry_xy_std: typing.Optional[float] = None
    odometry_yaw_std_per_m: typing.Optional[float] = None
    odometry_yaw_std_per_rad: typing.Optional[float] = None


def sensor_model(cfg: SensingConfig) -> SensorModel:
    """The profile's values with every value `cfg` sets in their place."""
    try:
        base = SENSING_PROFILES[SensingProfile(cfg.profile)]
    except ValueError:
        raise ConfigError(f"sensing.profile is {cfg.profile!r}; use "
                          f"{one_of([p.value for p in SensingProfile])}") from None
    given = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(SensorModel)}
    return dataclasses.replace(base, **{k: float(v) for k, v in given.items() if v is not None})


# ------------------------------------------------------------------------------------------------
# Resource limits (checked by resources.py before a run starts)
# ------------------------------------------------------------------------------------------------
@dataclass
class ResourceConfig:
    """Limits on the memory a scenario may need, estimated from its settings before any work
    (resources.py): a scenario whose image, grid or map estimate exceeds the limit is refused
    with a message naming the field. Raise the limit on a machine with more memory."""

    max_memory_gib: float = 8.0  # GiB per estimate (renderer pair lists, grids, map)


# ------------------------------------------------------------------------------------------------
# The ground-truth ruler of a run's report (owned by ruler.py)
# ------------------------------------------------------------------------------------------------
@dataclass
class RulerConfig:
    """How a run's map and path are measured against the scene's true geometry near the
    executed path (ruler.py; the gt_* and oracle keys of metrics.json)."""

    corridor_m: float = 1.0  # metres (x-y) around the executed path: where the errors are measured
    # Metres: a true-surface sample this close to an obstacle splat's mean is covered; a splat
    # this close to a true surface is no floater.
    surface_tolerance_m: float = 0.1
    surface_samples_per_m2: float = 400.0  # area-weighted samples of the true surface (5 cm apart)
    max_surface_samples: int = 50000  # cap on the samples of one scene (bounds the cost)
    seed: int = 0  # of the surface sampling


@dataclass
class MapFrameConfig:
    """The floor check of a splat map given to ``drake-riskview plan`` (plan_map.check_floor)
    and the up axis it suggests (plan_map.suggest_up_axis). Fractions are of the map's splats
    opaque enough to be obstacles (risk.min_opacity)."""

    floor_tolerance: float = 0.15  # metres: splat means within this of z = 0 (aligned) are the floor
    min_floor_fraction: float = 0.02  # a floor at z = 0 holds at least this fraction
    max_below_fraction: float = 0.05  # at most this fraction lies more than floor_tolerance below z = 0
    # Extents run from this quantile to 1 minus it along each axis (floaters do not count).
    extent_quantile: float = 0.01
    # An axis is bottom-heavy when at least this fraction lies in one half of its extent.
    min_bottom_fraction: float = 0.6
    max_samples: int = 200_000  # the check reads an evenly strided subset of at most this many


@dataclass
class Scenario:
    """A whole experiment: the world, the reference path, the robot and every algorithm setting."""

    name: str = "unnamed"
    scene: SceneConfig = field(default_factory=SceneConfig)
    # Coarse reference path z_0 (start) … z_M (goal): x, y in metres (z for aerial mode).
    reference_waypoints: list[list[float]] = field(default_factory=list)
    start_yaw: float = 0.0  # radians
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    risk: RiskConfig = field(default_factory=RiskConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    nbv: NbvConfig = field(default_factory=NbvConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    resources: ResourceConfig = field(default_factory=ResourceConfig)
    ruler: RulerConfig = field(default_factory=RulerConfig)
    map_frame: MapFrameConfig = field(default_factory=MapFrameConfig)
    # Directory of the file this scenario was read from (set by load_scenario; not in YAML).
    source_dir: str = ""


def shipped_names(folder: Path) -> list[str]:
    """The names of the shipped YAML files in `folder` (scenarios, benchmark specs)."""
    return sorted(p.stem for p in folder.glob("*.yaml"))


def shipped_file(name_or_path: str | os.PathLike | None, folder: Path, default: Path) -> Path:
    """A YAML file: None -> `default`; an existing file as given; a bare name (no directory,
    no suffix) such as ``tiny_room`` -> the file of that name shipped in `folder`."""
    if name_or_path is None:
        return default
    p = Path(name_or_path)
    if not p.is_file() and p.name == str(name_or_path) and not p.suffix:
        shipped = folder / f"{p.name}.yaml"
        if shipped.is_file():
            return shipped
    return p


def load_scenario(path: str | os.PathLike | None = None, *, data: str | None = None,
                  overrides: typing.Sequence[tuple[str, str]] = (),
                  preset: "Preset | str" = Preset.DEFAULT) -> Scenario:
    """Read a `Scenario` from a YAML file or a shipped scenario's name (`shipped_file`), or
    from a YAML string, rejecting unknown keys, with
    `preset` layered over it last (`apply_preset`).

    `overrides`: (where, YAML text) pairs layered on top in order through
    ``yaml_load_typed(defaults=...)`` (Drake's hardware_sim habit; the command line's
    ``--scenario-text`` and ``--set``), each with the same strict checks as the file. Raises
    ConfigError naming the file (or override), the dotted field and the problem (missing file,
    malformed YAML, duplicate or unknown key, wrong type, invalid value, memory estimate above
    `resources.max_memory_gib`); the values are validated once, after the last override.
    """
    where, from_file = "<string>", data is None
    if from_file:
        path = shipped_file(path, SCENARIOS_DIR, DEFAULT_SCENARIO)
        if not path.is_file():
            raise ConfigError(
                f"scenario file {path} does not exist; give a YAML file or a shipped scenario's "
                f"name ({one_of(shipped_names(SCENARIOS_DIR))})"
            )
        where = str(path)
        try:
            data = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"cannot read scenario {where}: {e}") from None
    scenario = None
    for layer_where, text in ((where, data), *overrides):
        scenario = _load_layer(text, layer_where, scenario)
    if from_file:
        scenario.source_dir = str(Path(path).resolve().parent)
    if overrides:
        where += " with " + ", ".join(w for w, _ in overrides)
    validate_scenario(scenario, where)
    return apply_preset(scenario, preset)


def _load_layer(text: str, where: str, defaults: "Scenario | None") -> Scenario:
    """`text` read as a Scenario over `defaults` (None: the dataclass defaults) after the strict
    checks (duplicate keys, malformed YAML, unknown keys, types), each naming `where`."""
    from pydrake.common.yaml import yaml_load_typed

    problem = schema_problem(parse_yaml_strict(text, where), Scenario, "")
    if problem:
        raise ConfigError(f"{where}: {problem}")
    try:
        if defaults is None:
            return yaml_load_typed(schema=Scenario, data=text)
        return yaml_load_typed(schema=Scenario, data=text, defaults=defaults)
    except Exception as e:  # Drake raises RuntimeError / yaml errors with useful text
        raise ConfigError(
            f"cannot read scenario {where}: {cut(str(e))}\n(check the key names and value types against "
            f"drake_riskview/config.py; unknown keys are rejected)"
        ) from None


def as_preset(preset: "Preset | str") -> Preset:
    """The Preset named by `preset` (an Enum or its value); ConfigError naming the choices."""
    try:
        return Preset(preset.value if isinstance(preset, Preset) else preset)
    except ValueError:
        raise ConfigError(f"preset is {shown(preset)}; use {' or '.join(p.value for p in Preset)}") from None


def apply_preset(scenario: Scenario, preset: "Preset | str") -> Scenario:
    """`scenario` with the preset's file (models/presets/<name>.yaml) layered over it through
    Drake's ``yaml_load_typed(defaults=...)``: fields the preset names take its values, all
    others keep the scenario's. Preset.DEFAULT returns the scenario unchanged (a copy)."""
    from pydrake.common.yaml import yaml_load_typed

    preset = as_preset(preset)
    if preset is Preset.DEFAULT:
        return dataclasses.replace(scenario)
    layered = scenario
    for name in PRESET_FILES[preset]:
        path = PRESETS_DIR / f"{name}.yaml"
        data = path.read_text()
        problem = schema_problem(parse_yaml_strict(data, str(path)), Scenario, "")
        if problem:
            raise ConfigError(f"{path}: {problem}")
        layered = yaml_load_typed(schema=Scenario, data=data, defaults=layered)
    if preset is Preset.PAPER_SCALED:
        layered.planning = scale_to_body(layered.planning, layered.robot.radius)
    layered.source_dir = scenario.source_dir
    validate_scenario(layered, f"preset {preset.value} over scenario {scenario.name!r}")
    return layered


# The preset files each preset layers, in order (models/presets/<name>.yaml).
PRESET_FILES = {Preset.PAPER: ("paper",), Preset.PAPER_SCALED: ("paper", "paper_scaled")}
PAPER_AGENT_RADIUS_M = 0.1  # the paper's simulated agent (Habitat's default cylinder)


def scale_to_body(planning: PlanningConfig, radius: float) -> PlanningConfig:
    """The paper's lengths read for its 0.1 m agent and scaled to a body of `radius` metres:
    γ and β₁ times radius / 0.1, β₂ times 0.1 / radius (so β₂ α is unchanged under the
    scaling), γ a plain α threshold (with the paper's agent, γ = 0.10 m is its body's edge)."""
    f = float(radius) / PAPER_AGENT_RADIUS_M
    return dataclasses.replace(planning, gamma=planning.gamma * f, gamma_reference=GammaReference.ALPHA.value,
                               mask_beta1=planning.mask_beta1 * f, mask_beta2=planning.mask_beta2 / f)


def parse_yaml_strict(text: str, where: str):
    """The plain YAML data of `text`; ConfigError on malformed YAML, on a key repeated in one
    mapping (naming the key and both lines), which YAML loaders otherwise resolve silently, and
    on anchors and aliases (``&a`` / ``*a``): a few hundred bytes of nested aliases expand to
    billions of values in every reader after the parse, so the data stays as long as the text."""

    class _Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                raise ConfigError(f"{where}: YAML anchors and aliases (&name, *name) are not accepted "
                                  f"(line {event.start_mark.line + 1}); write the values out")
            return super().compose_node(parent, index)

    def mapping(loader, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise ConfigError(f"{where}: duplicate key {shown(key)} at line {line} (first at line "
                                  f"{seen[key]}); keep one of them")
            seen[key] = line
        return loader.construct_mapping(node, deep=deep)

    _Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        raise ConfigError(f"cannot read {where}: malformed YAML: {e}") from None


def _scalar_problem(value, tp, name: str) -> str | None:
    """Why `value` cannot be read as the scalar type `tp` (float, int, bool, str), or None."""
    if tp is bool:
        return None if isinstance(value, bool) else f"{name} must be true or false, got {shown(value)}"
    if tp is str:
        return None if isinstance(value, str) else f"{name} must be a string, got {shown(value)}"
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        return f"{name} must be a number ({tp.__name__}), got {shown(value)}"
    if tp is int and isinstance(value, float):
        return f"{name} must be a whole number (int), got {shown(value)}"
    try:
        tp(value)
    except (TypeError, ValueError):
        return f"{name} must be a number ({tp.__name__}), got {shown(value)}"
    return None


def schema_problem(value, tp, name: str) -> str | None:
    """The first place where the plain YAML data `value` does not fit the type `tp` (a config
    dataclass, list[...] or a scalar), as "dotted.field must be ..., got ...", or None."""
    if dataclasses.is_dataclass(tp):
        if value is None:
            return None
        if not isinstance(value, dict):
            return f"{name or 'the scenario'} must be a mapping of {tp.__name__} fields, got {shown(value)}"
        hints = typing.get_type_hints(tp)
        for key, v in value.items():
            dotted = f"{name}.{key}" if name else str(key)
            if key not in hints:
                return (f"{dotted} is not a field of {tp.__name__}; known fields: "
                        f"{', '.join(f.name for f in dataclasses.fields(tp))}")
            problem = schema_problem(v, hints[key], dotted)
            if problem:
                return problem
        return None
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            return f"{name} must be a list, got {shown(value)}"
        (elem,) = typing.get_args(tp)
        for i, v in enumerate(value):
            problem = schema_problem(v, elem, f"{name}[{i}]")
            if problem:
                return problem
        return None
    if tp in (float, int, bool, str):
        return _scalar_problem(value, tp, name)
    args = typing.get_args(tp)
    if typing.get_origin(tp) is typing.Union and len(args) == 2 and type(None) in args:
        return None if value is None else schema_problem(
            value, next(a for a in args if a is not type(None)), name)  # Optional[...]
    return None  # other types (Enums, ...) are left to Drake's loader


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML (without the derived `source_dir`)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(dataclasses.replace(scenario, source_dir=""))


# Fields by the range their values must lie in (dotted names into a Scenario); every float
# field is also checked for NaN/inf by `_nonfinite_field`.
POSITIVE_FIELDS = (
    "scene.mesh_scale", "scene.gt_grid_spacing", "scene.gt_height_step",
    "robot.radius", "robot.speed", "robot.yaw_rate", "camera.near", "camera.far",
    "render.sigma_extent", "mapping.seed_stride", "mapping.init_scale_factor", "mapping.window",
    "mapping.views_per_step", "mapping.overlap_stride", "mapping.prune_scale", "mapping.max_splats",
    "risk.grid_spacing", "risk.bucket_size", "risk.observe_stride", "planning.waypoint_spacing",
    "planning.mask_beta1", "nbv.render_scale", "nbv.fisher_lambda", "nbv.seeds", "nbv.step_size", "nbv.gradient_step",
    "loop.control_period", "loop.capture_period", "loop.max_sim_time", "loop.goal_tolerance",
    "loop.waypoint_tolerance", "loop.yaw_tolerance", "loop.draw_period", "loop.record_map_every",
    "resources.max_memory_gib", "risk.tile_cells", "scene.house_size", "scene.house_hall",
    "scene.yard_size", "scene.yard_pitch",
    "ruler.corridor_m", "ruler.surface_tolerance_m", "ruler.surface_samples_per_m2",
    "ruler.max_surface_samples",
    "map_frame.floor_tolerance", "map_frame.max_samples",
)
NONNEGATIVE_FIELDS = (
    "scene.procedural_rooms", "render.eps2d", "mapping.depth_weight", "mapping.iterations_per_keyframe",
    "mapping.lr_means", "mapping.lr_scales", "mapping.lr_opacities", "mapping.lr_colors",
    "mapping.densify_depth_error", "mapping.refine_epochs", "mapping.refine_lr_factor",
    "mapping.pose_noise_xyz", "mapping.pose_noise_rot", "planning.region_margin", "planning.proxy_radius",
    "planning.max_explore_retries", "planning.risk_penalty", "planning.mask_beta2", "planning.max_expansions",
    "nbv.lambda_c", "nbv.lambda_p", "nbv.weight_a", "nbv.weight_b", "nbv.refine_top", "nbv.min_step",
    "nbv.armijo", "nbv.max_iterations", "nbv.min_gain", "nbv.minibatch", "nbv.minibatch_rse", "nbv.pitch_limit",
    "loop.max_wall_time", "loop.seed_views", "loop.explore_views", "loop.max_plans_per_waypoint",
    "loop.max_explorations", "loop.explore_visited_radius", "loop.frontier_reach",
    "loop.risk_margin_m", "loop.risk_region_margin_m", "loop.start_free_half_size", "loop.torch_threads",
    "risk.alpha_cap", "risk.floor_max_z", "risk.floor_sigmas",
    "sensing.seed",
    *(f"sensing.{f.name}" for f in dataclasses.fields(SensorModel) if f.name != "depth_dropout"),
)
UNIT_FIELDS = (  # in [0, 1]
    "render.min_alpha", "render.max_alpha", "render.min_transmittance", "mapping.min_overlap",
    "mapping.init_opacity",
    "mapping.densify_alpha", "mapping.prune_opacity", "risk.min_opacity", "risk.column_free_fraction",
    "risk.occupied_hit_fraction", "map_frame.min_floor_fraction", "map_frame.max_below_fraction",
    "map_frame.extent_quantile", "map_frame.min_bottom_fraction", "sensing.depth_dropout",
)
AT_LEAST_ONE_FIELDS = ("planning.proxy_radius_growth",)  # growth factors (δ never shrinks)
CHOICE_FIELDS = (  # string fields holding an Enum's value
    ("risk.mode", RiskMode), ("mapping.prior_views", PriorViews), ("planning.gamma_reference", GammaReference),
    ("planning.mask_shape", MaskShape), ("planning.mask_on", MaskOn), ("nbv.eig_form", EigForm), ("nbv.stop_rule", StopRule),
    ("nbv.yaw_gradient", YawGradient), ("nbv.objective", NbvObjective), ("sensing.profile", SensingProfile),
)
RANGE_RULES = (
    ("> 0", lambda v: v > 0, POSITIVE_FIELDS),
    (">= 0", lambda v: v >= 0, NONNEGATIVE_FIELDS),
    ("in [0, 1]", lambda v: 0 <= v <= 1, UNIT_FIELDS),
    (">= 1", lambda v: v >= 1, AT_LEAST_ONE_FIELDS),
)


def field_value(s, dotted: str):
    """The value of a dotted field name ("camera.fov_y") of a config dataclass."""
    for part in dotted.split("."):
        s = getattr(s, part)
    return s


def _nonfinite_field(obj, name: str) -> tuple[str, float] | None:
    """(dotted name with list indices, value) of the first NaN/inf float anywhere in the config
    dataclass `obj`, or None."""
    if dataclasses.is_dataclass(obj):
        children = [(f"{name}.{f.name}" if name else f.name, getattr(obj, f.name))
                    for f in dataclasses.fields(obj)]
    elif isinstance(obj, list):
        children = [(f"{name}[{i}]", v) for i, v in enumerate(obj)]
    else:
        return (name, obj) if isinstance(obj, float) and not math.isfinite(obj) else None
    for child_name, v in children:
        hit = _nonfinite_field(v, child_name)
        if hit:
            return hit
    return None


def section_problem(obj, name: str = "") -> str | None:
    """"field must be ..." for the first NaN/inf float, the first field outside its range
    (RANGE_RULES) or the first string field that is not one of its Enum's values (CHOICE_FIELDS)
    of `obj`: the Scenario (name "") or one section named by its field ("planning",
    for direct callers of an algorithm that take a section), or None."""
    hit = _nonfinite_field(obj, name)
    if hit:
        return f"{hit[0]} must be a finite number, got {hit[1]}"
    prefix = f"{name}." if name else ""
    for rule, ok, fields in RANGE_RULES:
        for dotted in fields:
            if dotted.startswith(prefix):
                v = field_value(obj, dotted[len(prefix):])
                if v is not None and not ok(v):  # None: an optional value left to its profile
                    return f"{dotted} must be {rule}, got {v}"
    for dotted, choices in CHOICE_FIELDS:
        if dotted.startswith(prefix):
            v = field_value(obj, dotted[len(prefix):])
            if v not in {c.value for c in choices}:
                return f"{dotted} is {shown(v)}; use {' or '.join(c.value for c in choices)}"
    return None


def _bounds_problem(s: Scenario) -> str | None:
    """Why scene.bounds_min/max (when given) are not an x-y box holding every reference
    waypoint, or None."""
    lo, hi = s.scene.bounds_min, s.scene.bounds_max
    if not lo and not hi:
        return None
    if len(lo) != 2 or len(hi) != 2:
        return f"scene.bounds_min and scene.bounds_max must both be [x, y] metres, got {shown(lo)} and {shown(hi)}"
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        return f"scene.bounds_max {hi} must exceed scene.bounds_min {lo} in x and y"
    return waypoint_outside(s.reference_waypoints, lo, hi)


def waypoint_outside(waypoints, lo, hi) -> str | None:
    """Why a reference waypoint ([x, y] or [x, y, z] metres) lies outside the x-y box [lo, hi]
    (metres), naming the first one, or None."""
    for k, w in enumerate(waypoints):
        if not (lo[0] <= w[0] <= hi[0] and lo[1] <= w[1] <= hi[1]):
            return (f"reference waypoint {k} {[float(v) for v in w[:2]]} lies outside the scene bounds "
                    f"x in [{lo[0]:g}, {hi[0]:g}], y in [{lo[1]:g}, {hi[1]:g}]; move it inside (or set "
                    f"scene.bounds_min/bounds_max)")
    return None


def _camera_problem(s: Scenario) -> str | None:
    """Why the camera and the renderer's background cannot make an image, or None."""
    c = s.camera
    if c.width < 1 or c.height < 1:
        return "camera.width/height must be positive"
    if not 0.0 < c.fov_y < math.pi:
        return f"camera.fov_y must be in (0, pi) radians, got {c.fov_y}"
    if not 0.0 < c.near < c.far:
        return "camera.near must satisfy 0 < near < far"
    if len(c.mount_xyz) != 3:
        return "camera.mount_xyz must be [x, y, z] metres"
    if len(s.render.background) != 3 or not all(0.0 <= v <= 1.0 for v in s.render.background):
        return f"render.background must be 3 RGB values in [0, 1], got {shown(s.render.background)}"
    return None


def _planning_problem(s: Scenario) -> str | None:
    """Why the safe set and the planner's grid cannot work together (no safe cell outside the
    footprint's margin from unknown space could be a frontier; a connectivity the risk mode's
    planning grid does not have), or None."""
    margin = footprint_reach(s.robot.radius, s.risk.grid_spacing)
    if s.risk.unknown_is_unsafe and s.loop.frontier_reach <= margin:
        return (f"loop.frontier_reach is {s.loop.frontier_reach} m but the safe set keeps robot.radius "
                f"+ risk.grid_spacing/sqrt(2) = {margin:.3f} m from unknown space, so no safe cell "
                f"would be a frontier; raise it above {margin:.3f} m")
    ndim = RiskMode(s.risk.mode).planning_ndim
    problem = connectivity_problem(ndim, s.planning.connectivity)
    return f"planning.{problem} (risk.mode {s.risk.mode!r} plans on a {ndim}-D grid)" if problem else None


def validate_scenario(s: Scenario, where: str = "<scenario>") -> None:
    """Check everything types cannot express before any work starts; raise ConfigError naming
    the field: non-finite floats and ranges (`section_problem`), choices, waypoints inside the given
    scene bounds, and the memory estimates of resources.py."""

    def bad(field_name: str, msg: str):
        raise ConfigError(f"{where}: {field_name} {msg}")

    problem = name_problem(s.name, "name")
    if problem:
        raise ConfigError(f"{where}: {problem}")
    if len(s.reference_waypoints) < 2:
        bad("reference_waypoints", "needs at least a start and a goal ([[x, y], [x, y], ...])")
    dims = {len(w) for w in s.reference_waypoints}
    if not dims <= {2, 3} or len(dims) != 1:
        bad("reference_waypoints", f"entries must all be [x, y] or all [x, y, z], got {shown(s.reference_waypoints)}")
    if s.scene.kind not in SCENE_KINDS:
        bad("scene.kind", f"is {shown(s.scene.kind)}; use {one_of(SCENE_KINDS)}")
    if s.scene.kind in FILE_SCENE_KINDS and not s.scene.file:
        bad("scene.file", f"is required for scene.kind {shown(s.scene.kind)}")
    if len(s.scene.mesh_pose) != 6:
        bad("scene.mesh_pose", "must be [x, y, z, roll, pitch, yaw]")
    if len(s.scene.procedural_size) != 2:
        bad("scene.procedural_size", f"must be [x, y] metres, got {shown(s.scene.procedural_size)}")
    for problem in (section_problem(s), _bounds_problem(s)):
        if problem:
            raise ConfigError(f"{where}: {problem}")
    if not s.robot.body_z_min < s.robot.body_z_max:
        bad("robot.body_z_min", "must be below robot.body_z_max")
    if not s.map_frame.extent_quantile < 0.5:
        bad("map_frame.extent_quantile", f"must be below 0.5 (the extent runs from it to 1 minus it), "
            f"got {s.map_frame.extent_quantile}")
    problem = _camera_problem(s)
    if problem:
        raise ConfigError(f"{where}: {problem}")
    if not 0.0 < s.risk.epsilon < 1.0:
        bad("risk.epsilon", f"must be in (0, 1), got {s.risk.epsilon}")
    problem = _planning_problem(s)
    if problem:
        raise ConfigError(f"{where}: {problem}")
    if s.nbv.param_set not in NBV_PARAM_SETS:
        bad("nbv.param_set", f"is {shown(s.nbv.param_set)}; use {one_of(NBV_PARAM_SETS)}")
    if s.nbv.solver not in NBV_SOLVERS:
        bad("nbv.solver", f"is {shown(s.nbv.solver)}; use {one_of(NBV_SOLVERS)}")
    if s.render.backend not in RENDER_BACKENDS:
        bad("render.backend", f"is {shown(s.render.backend)}; use {one_of(RENDER_BACKENDS)}")
    if s.scene.kind in FILE_SCENE_KINDS and s.scene.file.startswith(PACKAGE_PREFIX):
        try:
            resolve_path(s, s.scene.file)
        except ConfigError as e:
            bad("scene.file", str(e))
    problem = sensing_problem(sensor_model(s.sensing))
    if problem:
        raise ConfigError(f"{where}: {problem}")
    problem = memory_problem(s)
    if problem:
        raise ConfigError(f"{where}: {problem}")


def name_problem(name, field_name: str) -> str | None:
    """Why `name` cannot be the name of one file or folder of its own (a run's folder
    runs/<name>, a benchmark's <out>/runs/<scene>_s<seed>): not a string, empty, "." or "..",
    or holding a path separator or NUL, any of which would put the files elsewhere; or None."""
    separators = {"/", "\\", "\0", os.sep, os.altsep} - {None}
    if isinstance(name, str) and name not in ("", ".", "..") and not separators & set(name):
        return None
    return (f"{field_name} is {shown(name)}; use a plain name (no '/', '\\' or '..': it names a "
            f"folder of its own)")


PACKAGE_PREFIX = "package://drake_riskview/"


def sensing_problem(model: SensorModel) -> str | None:
    """Why the sensing values (the profile's with the scenario's in their place) do not fit
    together, or None; the range of each value is in the tables above."""
    if model.depth_max_incidence > math.pi / 2:
        return (f"sensing.depth_max_incidence must be at most pi/2 radians (0 = no limit), got "
                f"{model.depth_max_incidence}")
    if 0 < model.depth_max_range <= model.depth_min_range:
        return (f"sensing.depth_max_range ({model.depth_max_range} m) must exceed "
                f"sensing.depth_min_range ({model.depth_min_range} m), or be 0 for no limit")
    return None


def resolve_path(scenario: Scenario, file: str) -> Path:
    """A file named in a scenario: ``package://drake_riskview/...`` maps into models/ (and must
    stay inside it: ConfigError otherwise); relative paths are relative to the scenario file's
    directory (or the working directory)."""
    if file.startswith(PACKAGE_PREFIX):
        path = Path(os.path.normpath(MODELS_DIR / file[len(PACKAGE_PREFIX):]))
        if not path.is_relative_to(os.path.normpath(MODELS_DIR)):
            raise ConfigError(f"{shown(file)} resolves to {path}, outside the package's models/ "
                              f"folder {MODELS_DIR}; name a file inside it (no '..')")
        return path
    p = Path(file)
    if not p.is_absolute() and scenario.source_dir:
        p = Path(scenario.source_dir) / p
    return p


# ------------------------------------------------------------------------------------------------
# Evaluation and benchmark sweeps (owned by evaluation/; not part of a Scenario)
# ------------------------------------------------------------------------------------------------
@dataclass
class EvalConfig:
    """How a finished run is evaluated for the benchmark tables (evaluation/evaluate.py, metrics.py)."""

    corridor_radii: list[float] = field(default_factory=lambda: [1.0, 2.0, 3.0])  # metres
    # Held-out views per corridor radius, sampled by corridor.sample_true_corridor_poses.
    views_per_radius: int = 8
    lpips: bool = True  # LPIPS when the package and its weights are on disk (else reported skipped)
    # 1σ-ellipsoid audit: splats below this opacity are ignored; < 0 = the scenario's risk.min_opacity.
    audit_min_opacity: float = -1.0
    audit_iterations: int = 60  # golden-section steps of the audit's 1-D search
    # NBV variants re-scored on the final map at the executed NBV waypoints (evaluation/rescore.py).
    nbv_variants: list[str] = field(
        default_factory=lambda: ["ours", "nominal", "random", "sweep36", "global_fisherrf"])
    nbv_max_views: int = 6  # waypoints (evenly spaced) re-scored per run; 0 = none
    distance_only_astar: bool = True  # the "no AV@R" baseline: A* on splat-mean clearance >= radius
    torch_threads: int = 1  # torch threads per job (equal for serial and Ray runs: determinism)
    seed: int = 0  # added to the job seed for the held-out view sampling


@dataclass
class BenchmarkScene:
    """One scene of a benchmark: a scenario file and YAML overrides of its fields."""

    name: str = ""
    scenario: str = ""  # path (relative to the spec file) or package://drake_riskview/...
    overrides: str = ""  # YAML merged over the scenario, e.g. "{scene: {seed: 7}}"


@dataclass
class BenchmarkSpec:
    """A benchmark: scenes × seeds, each job one closed-loop run plus its evaluation.

    A job's seed s sets mapping.seed, nbv.seed and sensing.seed (and the held-out view
    sampling) of its scenario; `quick_overrides` is merged over every scenario with
    ``--quick``."""

    name: str = "benchmark"
    scenes: list[BenchmarkScene] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    # Presets (config.Preset values) each job is run under, applied by apply_preset after the
    # overrides, and the closed-loop variants (ablation.Variant values) of every scene.
    presets: list[str] = field(default_factory=lambda: ["default"])
    variants: list[str] = field(default_factory=lambda: ["ours"])
    # Variant -> how many of `seeds` (the first ones) it runs; a variant not named runs all.
    variant_seeds: dict[str, int] = field(default_factory=dict)
    overrides: str = ""  # YAML merged over every scenario (after its own overrides)
    quick_overrides: str = ""
    quick_eval: str = ""  # YAML merged over `eval` with --quick
    quick_scenes: list[str] = field(default_factory=list)  # scene names run with --quick; empty = all
    max_wall_time_per_run: float = 0.0  # seconds per closed-loop run; 0 = the scenario's own budget
    eval: EvalConfig = field(default_factory=EvalConfig)
    # After the closed loops, diagnose each seed whose NBV run and its baseline's (ours and
    # nominal, ...) both finished: cross-map scoring and the yaw-swapped replays
    # (evaluation/diagnosis.py); needs such a pair among the variants.
    diagnosis: bool = False
    diagnosis_seeds: int = 0  # how many of `seeds` (the first ones) are diagnosed; 0 = all


def validate_spec(spec: BenchmarkSpec, where: str) -> None:
    """Check a benchmark spec before any job is made; raise ConfigError naming `where` and the
    field: at least one scene, unique plain scene names and a plain spec name (`name_problem`:
    they name the benchmark's folders), package URLs inside the package, and YAML override
    texts that parse (`parse_yaml_strict`: no aliases, no duplicate keys)."""
    if not spec.scenes:
        raise ConfigError(f"benchmark spec {where} lists no scenes; add entries under 'scenes:'")
    names = [s.name for s in spec.scenes]
    if any(not n for n in names) or len(set(names)) != len(names):
        raise ConfigError(f"benchmark spec {where}: every scene needs a unique, non-empty name, "
                          f"got {shown(names)}")
    fields = [("name", spec.name)] + [(f"scenes[{i}].name", s.name) for i, s in enumerate(spec.scenes)]
    for field_name, name in fields:
        problem = name_problem(name, field_name)
        if problem:
            raise ConfigError(f"benchmark spec {where}: {problem}")
    texts = [("overrides", spec.overrides), ("quick_overrides", spec.quick_overrides),
             ("quick_eval", spec.quick_eval)]
    texts += [(f"scenes[{i}].overrides", s.overrides) for i, s in enumerate(spec.scenes)]
    for field_name, text in texts:
        parse_yaml_strict(text, f"benchmark spec {where}: {field_name}")
    for s in spec.scenes:
        if s.scenario.startswith(PACKAGE_PREFIX):
            resolve_path(Scenario(), s.scenario)
