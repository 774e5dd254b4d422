"""The coverage term of the NBV objective: the information a view would gain from space it has
never observed.

The Fisher EIG (eig.py) sums over existing splats, so a view into unseen space scores nothing:
no splat lives there yet. The coverage term values that space the way the EIG would value it
once seen. Its cells are the never-observed cells (``observed.UNKNOWN``) of the observed-space
grid inside the forward mask, within the sensor's range and not hidden behind a cell known
occupied. Each counts as one newly seeded splat:

  C(ψ) = d · Σ_u v_u · f_u(ψ)

- Scale rule: a splat seeded from a view has that view's Fisher diagonal as its prior, so a
  view of the same Fisher adds, per parameter, v (H + λ)/(H + λ) = v in the paper form of the
  EIG, and (v H + λ_c)/(H + λ_p) → v in the split form once H ≫ λ_p. The cell adds v per
  parameter, d parameters per splat (the map's blocks in ``nbv.param_set``). No tuned constant.
- v_u is the proximity weight, on the same graph as the splats' weights (eig.proximity_weights).
- f_u(ψ) ∈ [0, 1] is the fraction of the cell's image footprint inside the image. The
  footprint is a square of side f·h/z pixels around the cell centre's projection, h the grid
  spacing and z its depth. f is 0 behind the near plane. Per image axis it is the exact overlap
  of an interval with the image, so f is continuous and piecewise smooth in the yaw. Its
  gradient comes through the camera pose (torch), as the Fisher term's does.

Occlusion and range are tested once per position, from the camera's height on the base's axis
(the point the yaw turns about). A cell is hidden when the segment to its centre crosses an
OCCUPIED cell before it. Unknown cells do not hide others: nothing is known to be there. No
Drake imports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from drake_riskview.camera import PinholeCamera
from drake_riskview.errors import InputError
from drake_riskview.grid import GridSpec
from drake_riskview.observed import OCCUPIED, UNKNOWN, traverse_segments


@dataclass(frozen=True)
class UnseenCells:
    """The never-observed cells one position could see, with what each is worth.

    p_WU: [M, 3] metres, cell centres in W; value: [M] d · v_u (information per fully seen cell);
    half_width: metres, half the cell's side (h / 2)."""

    p_WU: np.ndarray
    value: np.ndarray
    half_width: float

    def __len__(self) -> int:
        return len(self.p_WU)


def candidate_cells(grid: GridSpec, contains, p_WO: np.ndarray, max_range: float,
                    box=None) -> np.ndarray:
    """Vertex indices [M, 3] of the cells of the 3-D `grid` whose centres lie within `max_range`
    metres (x-y) of p_WO [3] metres and inside the region `contains` (points [N, 3] -> [N] bool,
    e.g. `planning.ForwardMask.contains`), which lies in the x-y `box` (lo [2], hi [2] metres;
    None: anywhere)."""
    if grid.ndim != 3:
        raise InputError(f"the coverage term needs the 3-D observed grid, got a {grid.ndim}-D grid")
    if not max_range > 0:
        raise InputError(f"max_range must be a positive number of metres, got {max_range}")
    lo_xy, hi_xy = p_WO[:2] - max_range, p_WO[:2] + max_range
    if box is not None:
        lo_xy, hi_xy = np.maximum(lo_xy, box[0]), np.minimum(hi_xy, box[1])
    lo = grid.world_to_index(np.r_[lo_xy, grid.lower[2]])
    hi = grid.world_to_index(np.r_[hi_xy, grid.upper[2]])
    lo, hi = np.maximum(lo, 0), np.minimum(hi, np.asarray(grid.shape) - 1)
    if np.any(hi < lo):
        return np.zeros((0, 3), np.int64)
    axes = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
    idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    p = grid.index_to_world(idx)
    near = np.linalg.norm(p[:, :2] - p_WO[None, :2], axis=1) <= max_range
    idx, p = idx[near], p[near]
    return idx[np.asarray(contains(p), dtype=bool)] if len(idx) else idx


def unoccluded(observed, p_WO: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """[M] bool: whether the segment from p_WO [3] metres to each cell centre idx [M, 3] crosses
    no OCCUPIED cell of `observed` (an `observed.ObservedSpace`) before the cell itself."""
    if len(idx) == 0:
        return np.zeros(0, dtype=bool)
    grid = observed.grid
    ray, cells, last = traverse_segments(grid, p_WO, grid.index_to_world(idx))
    before = grid.contains_index(cells) & ~last
    blocked = np.zeros(len(cells), dtype=bool)
    blocked[before] = observed.state_at(cells[before]) == OCCUPIED
    hidden = np.zeros(len(idx), dtype=bool)
    hidden[ray[blocked]] = True
    return ~hidden


def unseen_cells(observed, contains, p_WO: np.ndarray, max_range: float, weight_fn,
                 params_per_splat: int, box=None) -> UnseenCells:
    """The UNKNOWN cells of `observed` (an `observed.ObservedSpace` on a 3-D grid) inside
    `contains` (in the x-y `box`, see `candidate_cells`), within `max_range` metres (x-y) of the
    camera point p_WO [3] metres and not hidden behind an OCCUPIED cell, valued d · v (module
    docstring). weight_fn: centres [M, 3] metres -> [M] proximity weights v >= 0; d =
    `params_per_splat`."""
    p_WO = np.asarray(p_WO, dtype=float).reshape(3)
    grid = observed.grid
    idx = candidate_cells(grid, contains, p_WO, max_range, box)
    if len(idx):
        idx = idx[observed.state_at(idx) == UNKNOWN]
        idx = idx[unoccluded(observed, p_WO, idx)]
    p = grid.index_to_world(idx).reshape(-1, 3)
    v = np.asarray(weight_fn(p), dtype=float).reshape(-1) if len(p) else np.zeros(0)
    if v.shape != (len(p),) or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise InputError("weight_fn must give one finite, non-negative proximity weight per cell")
    keep = v > 0
    return UnseenCells(p[keep], float(params_per_splat) * v[keep], 0.5 * grid.spacing)


def _overlap(centre: torch.Tensor, half: torch.Tensor, size: int) -> torch.Tensor:
    """Fraction of the pixel intervals [centre − half, centre + half] inside [−0.5, size − 0.5]."""
    inside = torch.minimum(centre + half, torch.full_like(centre, size - 0.5)) - \
        torch.maximum(centre - half, torch.full_like(centre, -0.5))
    return (inside / (2.0 * half)).clamp(0.0, 1.0)


def visible_fraction(p_WU: torch.Tensor, half_width: float, camera: PinholeCamera,
                     X_WC: torch.Tensor) -> torch.Tensor:
    """[M] fraction of each cell's image footprint inside the image (module docstring): p_WU
    [M, 3] metres, cells of side 2·half_width metres, X_WC [4, 4] the camera pose in W (Drake's
    camera frame: z forward, x right, y down). Differentiable in X_WC."""
    p_CU = (p_WU - X_WC[:3, 3]) @ X_WC[:3, :3]
    x, y, z = p_CU.unbind(-1)
    front = z > camera.near
    zs = torch.where(front, z, torch.ones_like(z))
    u, v = camera.fx * x / zs + camera.cx, camera.fy * y / zs + camera.cy
    fu = _overlap(u, camera.fx * half_width / zs, camera.width)
    fv = _overlap(v, camera.fy * half_width / zs, camera.height)
    return torch.where(front, fu * fv, torch.zeros_like(z))


def coverage_gain(cells: UnseenCells, camera: PinholeCamera, X_WC: torch.Tensor) -> torch.Tensor:
    """C = Σ_u value_u · f_u for the view X_WC [4, 4] (0-d tensor, keeps X_WC's graph)."""
    if len(cells) == 0:
        return torch.zeros((), dtype=X_WC.dtype)
    p = torch.as_tensor(cells.p_WU, dtype=X_WC.dtype)
    w = torch.as_tensor(cells.value, dtype=X_WC.dtype)
    return (w * visible_fraction(p, cells.half_width, camera, X_WC)).sum()
