"""Memory estimates of a scenario, made from its settings alone (nothing is allocated), so that a
run that cannot fit is refused before any work with a message naming the field.

Three estimates, each compared with ``resources.max_memory_gib``:

* image: the renderer lists every (pixel, splat) pair inside each splat's footprint box
  (render.py), so its memory grows with pixels × splats per pixel. Seeded splats (one every
  ``mapping.seed_stride`` pixels, σ = ``init_scale_factor`` · stride pixels) cover a pixel at the
  image centre with (2 · ``sigma_extent`` · ``init_scale_factor``)² boxes; off-axis a pinhole
  stretches a footprint's area by (1 + u² + v²)² (u, v tangent-plane coordinates), which the
  estimate averages over the image: this is what makes a wide ``camera.fov_y`` expensive.
* grid: the risk grid (``risk.grid_spacing`` over the scene's x-y bounds plus
  ``loop.risk_margin_m``, one layer per spacing over the robot's body heights) and the
  ground-truth occupancy grid (``scene.gt_grid_spacing``, layers every ``gt_height_step``).
  Before the scene is loaded its bounds are the given ``scene.bounds_min/max`` or the
  procedural footprint, else the reference waypoints' box (a lower bound: they lie inside).
* map: ``mapping.max_splats`` splats with their optimiser state.
"""

from __future__ import annotations

import math

import numpy as np

from drake_riskview.errors import ConfigError

GIB = float(2**30)
# Per (pixel, splat) pair in one forward + backward render: pixel and splat indices (int64),
# the float64 pair features and their gradients, alpha, transmittance and weights.
BYTES_PER_PAIR = 256
# Per 3-D risk-grid vertex: its position (3 float64), α, bucket-sort keys and order, and the
# observed-space state of its cell.
BYTES_PER_RISK_CELL = 96
# Per ground-truth occupancy sample (one x-y cell at one body height): clearance (float64) and flags.
BYTES_PER_GT_CELL = 16
# Per splat: raw parameters, gradients, two Adam moments, the Fisher prior and float64 risk copies.
BYTES_PER_SPLAT = 512


def footprint_stretch(width: int, height: int, fov_y: float) -> float:
    """Mean over the image of the pinhole's footprint-area stretch (1 + u² + v²)², with u, v
    uniform over the tangent-plane rectangle [−tan(fov_x/2), tan(fov_x/2)] × [−tan(fov_y/2),
    tan(fov_y/2)] (fov_y radians). 1 for a narrow view, 1.75 at 60° (4:3), 2.1·10⁴ at 170°."""
    ty = math.tan(0.5 * fov_y)
    tx = ty * width / height
    u2, v2 = tx * tx / 3.0, ty * ty / 3.0  # E[u²], E[v²]
    u4, v4 = tx**4 / 5.0, ty**4 / 5.0  # E[u⁴], E[v⁴]
    return 1.0 + 2.0 * (u2 + v2) + u4 + v4 + 2.0 * u2 * v2


def image_bytes(s) -> float:
    """Estimated renderer memory of one camera-resolution render of scenario `s`, bytes."""
    per_pixel = (2.0 * s.render.sigma_extent * s.mapping.init_scale_factor) ** 2
    stretch = footprint_stretch(s.camera.width, s.camera.height, s.camera.fov_y)
    return float(s.camera.width) * s.camera.height * per_pixel * stretch * BYTES_PER_PAIR


def planning_extent(s) -> tuple[np.ndarray, np.ndarray]:
    """(lower [2], upper [2]) metres: the scene's x-y box as far as the scenario tells it
    (given bounds or procedural / house / yard footprint, always including the reference waypoints)."""
    pts = [np.asarray(w, float)[:2] for w in s.reference_waypoints]
    if s.scene.bounds_min and s.scene.bounds_max:
        pts += [np.asarray(s.scene.bounds_min, float), np.asarray(s.scene.bounds_max, float)]
    elif s.scene.kind == "procedural":
        pts += [np.zeros(2), np.asarray(s.scene.procedural_size, float)]
    elif s.scene.kind == "house":
        pts += [np.zeros(2), np.full(2, float(s.scene.house_size))]
    elif s.scene.kind == "yard":
        pts += [np.zeros(2), np.full(2, float(s.scene.yard_size))]
    pts = np.array(pts)
    return pts.min(axis=0), pts.max(axis=0)


def _cells(extent_m: np.ndarray, spacing: float) -> float:
    """Vertices of a grid over the x-y extent [2] metres at `spacing` metres (float: no overflow)."""
    return float(np.prod(np.floor(extent_m / spacing) + 1.0))


def grid_bytes(s, lower, upper) -> tuple[float, float]:
    """(risk grid, ground-truth grid) estimated memory in bytes over the x-y box [lower, upper]
    metres (see the module docstring)."""
    ext = np.asarray(upper, float) - np.asarray(lower, float)
    body = s.robot.body_z_max - s.robot.body_z_min
    risk_layers = math.floor(body / s.risk.grid_spacing) + 1.0
    risk = _cells(ext + 2.0 * s.loop.risk_margin_m, s.risk.grid_spacing) * risk_layers * BYTES_PER_RISK_CELL
    gt_layers = math.floor(body / s.scene.gt_height_step) + 1.0
    gt = _cells(ext, s.scene.gt_grid_spacing) * gt_layers * BYTES_PER_GT_CELL
    return risk, gt


def map_bytes(s) -> float:
    """Estimated memory of a full map (mapping.max_splats splats), bytes."""
    return float(s.mapping.max_splats) * BYTES_PER_SPLAT


def _over(what: str, fields: str, need: float, s) -> str | None:
    limit = s.resources.max_memory_gib
    if need <= limit * GIB:
        return None
    return (f"{fields}: {what} would need an estimated {need / GIB:.3g} GiB, above "
            f"resources.max_memory_gib = {limit:g}; lower {fields.split(' ')[0]} (or raise the limit "
            f"on a machine with more memory)")


def memory_problem(s, lower=None, upper=None) -> str | None:
    """The first estimate of scenario `s` above resources.max_memory_gib, as a message naming
    the field and the estimate, or None. lower/upper [2] metres: the scene's x-y bounds when
    known (default: `planning_extent`)."""
    if lower is None:
        lower, upper = planning_extent(s)
    c, w = s.camera, f"{s.camera.width}x{s.camera.height}"
    risk, gt = grid_bytes(s, lower, upper)
    ext = "x".join(f"{v:g}" for v in np.asarray(upper, float) - np.asarray(lower, float))
    checks = (
        ("the renderer's pair lists", f"camera.width/height ({w}, fov_y {c.fov_y:.3g} rad)", image_bytes(s)),
        ("the risk grid", f"risk.grid_spacing ({s.risk.grid_spacing:g} m over an x-y extent of {ext} m)", risk),
        ("the ground-truth grid", f"scene.gt_grid_spacing ({s.scene.gt_grid_spacing:g} m over {ext} m)", gt),
        ("the splat map", f"mapping.max_splats ({s.mapping.max_splats})", map_bytes(s)),
    )
    for what, fields, need in checks:
        problem = _over(what, fields, need, s)
        if problem:
            return problem
    return None


def check_scene_memory(s, lower, upper) -> None:
    """ConfigError when the grids over the scene's actual x-y bounds [lower, upper] (metres,
    known once the scene is loaded) exceed resources.max_memory_gib."""
    problem = memory_problem(s, lower, upper)
    if problem:
        raise ConfigError(f"scenario {s.name!r}: {problem}")
