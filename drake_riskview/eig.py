"""Expected information gain (EIG) of a view and the graph-distance proximity weights.

EIG(T) is summed over every scalar parameter k of the splats in the forward mask,
in one of two forms (`EigForm`):

  split  Σ_k (v_k · H_new[k] + λ_c) / (H_prior[k] + λ_p)   (the tuned default)
  paper  Σ_k v_k · (H_new[k] + λ) / (H_prior[k] + λ)       (H = diag(JᵀJ) + λI in both, eq. 15)

H_new is the Fisher diagonal of the candidate view (fisher.py), H_prior the sum of the training
views' diagonals (kept with the map), v_k the proximity weight of the splat that owns parameter
k. In the paper form every denominator is at least λ and every term of a positive weight is
positive (a parameter no view informs contributes v_k, a ratio of 1), so the nominal EIG that
the % gain divides by is never near zero while a masked weight is not.

Proximity weight v = a · exp(−b · d_g), with d_g the *graph* distance on the free grid: one
Dijkstra from the camera's cell over 8-connected free cells (edge lengths h and h√2; a diagonal
move needs both side cells free, so it never cuts a wall's corner). No Drake imports.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.csgraph
import torch

from drake_riskview.config import EigForm
from drake_riskview.errors import InputError
from drake_riskview.grid import GridSpec


# ------------------------------------------------------------------------------------------------
# EIG presets and the score
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EigPreset:
    """λ_c (added to each numerator term) and λ_p (added to the prior) of a published planner."""

    lambda_c: float
    lambda_p: float


FISHERRF = EigPreset(lambda_c=0.0, lambda_p=1e-6)  # FisherRF (Jiang et al.)
AGSLAM = EigPreset(lambda_c=0.0, lambda_p=0.1)  # AG-SLAM's planner


def eig(
    H_new: dict[str, torch.Tensor],  # block -> [N, d_block], Fisher diagonal of the candidate view
    H_prior: dict[str, torch.Tensor] | None,  # block -> [N, d_block], prior diagonal (missing = 0)
    weights,  # [N] proximity weights v ≥ 0 (tensor or array); None = all ones
    lambda_c: float,
    lambda_p: float,
    mask=None,  # [N] bool, the splats that count (forward mask); None = all
    form: EigForm = EigForm.SPLIT,
) -> torch.Tensor:
    """EIG = Σ over masked splats i and their parameters k of (v_i H_new[i,k] + λ_c)/(H_prior[i,k] + λ_p)
    (``form`` SPLIT) or of v_i (H_new[i,k] + λ_c)/(H_prior[i,k] + λ_p) (PAPER, with λ_c = λ_p = λ).

    Returns a 0-d tensor that keeps the autograd graph of ``H_new`` (for ∂EIG/∂yaw). An empty
    mask gives exactly 0. Raises InputError for mismatched shapes, λ_p ≤ 0 with zero prior, or
    negative / non-finite weights.
    """
    if not H_new:
        raise InputError("eig: H_new is empty; pass the dict returned by fisher.fisher_diagonal")
    if not lambda_p > 0.0:
        raise InputError(
            f"eig: lambda_p must be positive (it keeps the ratio finite where the prior is 0), got "
            f"{lambda_p}; use the FISHERRF (1e-6) or AGSLAM (0.1) preset"
        )
    first = next(iter(H_new.values()))
    n = first.shape[0]
    dtype, device = first.dtype, first.device
    w = _as_vector(weights, n, "weights", dtype, device, default=1.0)
    if not bool(torch.all(torch.isfinite(w))) or bool(torch.any(w < 0)):
        raise InputError("eig: weights must be finite and non-negative (v = a exp(-b d) with a >= 0)")
    if mask is not None:
        m = torch.as_tensor(np.asarray(mask) if not torch.is_tensor(mask) else mask, device=device)
        if m.dtype != torch.bool or m.shape != (n,):
            raise InputError(f"eig: mask must be a bool array of shape [{n}], got {tuple(m.shape)} {m.dtype}")
    else:
        m = None
    total = torch.zeros((), dtype=dtype, device=device)
    for key, h in H_new.items():
        if h.shape[0] != n:
            raise InputError(f"eig: H_new[{key!r}] has {h.shape[0]} rows, expected {n} (one per splat)")
        h2 = h.reshape(n, -1)
        prior = None if H_prior is None else H_prior.get(key)
        if prior is None:
            p2 = torch.zeros_like(h2)
        else:
            prior_t = torch.as_tensor(prior, dtype=dtype, device=device)
            if prior_t.numel() != h2.numel():
                raise InputError(
                    f"eig: H_prior[{key!r}] has shape {tuple(prior_t.shape)}, H_new[{key!r}] "
                    f"{tuple(h.shape)}; keep map.fisher_prior aligned with the splats (select/remove/add)"
                )
            p2 = prior_t.reshape(n, -1).detach()
        terms = _terms(h2, p2, w, lambda_c, lambda_p, form)
        if m is not None:
            terms = terms[m]
        total = total + terms.sum()
    return total


def eig_terms(
    H_new: dict[str, torch.Tensor],  # block -> [n, d_block], Fisher diagonal of the candidate view
    H_prior: dict[str, torch.Tensor],  # block -> [n, d_block], the same rows' prior diagonal
    weights: torch.Tensor,  # [n] proximity weights v ≥ 0 of those rows
    lambda_c: float,
    lambda_p: float,
    form: EigForm = EigForm.SPLIT,
) -> torch.Tensor:
    """[n] the EIG of `eig` per splat row, Σ over its parameters k of the same term, so that
    Σ_i eig_terms[i] = eig over those rows (to rounding). For estimates from a sample of the
    splats (nbv.py's minibatch), which need each sampled splat's own term. Inputs as `eig`'s,
    already checked by the caller (the rows it scores); keeps the autograd graph of H_new."""
    total = None
    for key, h in H_new.items():
        n = h.shape[0]
        h2 = h.reshape(n, -1)
        prior = H_prior.get(key)
        p2 = torch.zeros_like(h2) if prior is None else prior.reshape(n, -1).to(h2.dtype).detach()
        t = _terms(h2, p2, weights.to(h2.dtype), lambda_c, lambda_p, form).sum(1)
        total = t if total is None else total + t
    return total


def _terms(h2: torch.Tensor, p2: torch.Tensor, w: torch.Tensor, lambda_c: float, lambda_p: float,
           form: EigForm) -> torch.Tensor:
    """[n, d] the EIG term of each parameter (module docstring): (v H + λ_c)/(P + λ_p) ("split")
    or v (H + λ_c)/(P + λ_p) ("paper", λ_c = λ_p = λ); h2, p2 [n, d], w [n]."""
    if form is EigForm.PAPER:
        return w[:, None] * (h2 + lambda_c) / (p2 + lambda_p)
    return (w[:, None] * h2 + lambda_c) / (p2 + lambda_p)


def _as_vector(x, n: int, name: str, dtype, device, default: float) -> torch.Tensor:
    if x is None:
        return torch.full((n,), default, dtype=dtype, device=device)
    t = torch.as_tensor(x if torch.is_tensor(x) else np.asarray(x, dtype=float), dtype=dtype, device=device)
    if t.shape != (n,):
        raise InputError(f"eig: {name} must have shape [{n}] (one per splat), got {tuple(t.shape)}")
    return t


# ------------------------------------------------------------------------------------------------
# Graph distance on the free grid and proximity weights
# ------------------------------------------------------------------------------------------------
class FreeGraph:
    """The 8-connected graph over the free cells of a 2-D grid, built once per free grid.

    Edges join free cells that are axis neighbours (length h) or diagonal neighbours whose two
    side cells are also free (length h√2). Also holds, for every cell, the index of its nearest
    free cell (Euclidean distance transform) for snapping splats onto the graph.
    """

    def __init__(self, grid: GridSpec, free: np.ndarray):  # free: [grid.shape] bool
        self.grid = grid
        self.free = free
        nx, ny = grid.shape
        h = grid.spacing
        rows, cols, vals = [], [], []
        flat = np.arange(nx * ny).reshape(nx, ny)
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = (slice(0, nx - dx), slice(max(0, -dy), ny - max(0, dy)))
            b = (slice(dx, nx), slice(max(0, dy), ny + min(0, dy)))
            ok = free[a] & free[b]
            if dx and dy:  # diagonal: both side cells free (no corner cutting)
                side1 = free[(slice(dx, nx), a[1])]  # (i+dx, j)
                side2 = free[(a[0], b[1])]  # (i, j+dy)
                ok = ok & side1 & side2
            rows.append(flat[a][ok])
            cols.append(flat[b][ok])
            vals.append(np.full(int(ok.sum()), h * math.hypot(dx, dy)))
        r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
        self.csgraph = scipy.sparse.csr_matrix((v, (r, c)), shape=(nx * ny, nx * ny))
        if free.any():
            _, nearest = scipy.ndimage.distance_transform_edt(~free, return_indices=True)
            self.nearest_free = nearest  # [2, nx, ny] indices of the nearest free cell
        else:
            self.nearest_free = None

    def distances_from(self, cell: tuple[int, int]) -> np.ndarray:
        """Graph distance (metres) from free cell ``cell`` to every cell, [nx, ny] (inf = no path)."""
        src = int(np.ravel_multi_index(cell, self.grid.shape))
        d = scipy.sparse.csgraph.dijkstra(self.csgraph, directed=False, indices=src)
        return d.reshape(self.grid.shape)


_GRAPH_CACHE: "OrderedDict[tuple, FreeGraph]" = OrderedDict()
_GRAPH_CACHE_SIZE = 4  # free grids kept (one per planning region is typical)


def free_graph(grid: GridSpec, free: np.ndarray) -> FreeGraph:
    """The cached `FreeGraph` for (grid, free); rebuilt only when the free grid changes."""
    key = (grid, hashlib.sha1(np.packbits(free).tobytes()).hexdigest())
    g = _GRAPH_CACHE.get(key)
    if g is None:
        g = FreeGraph(grid, free.copy())
        _GRAPH_CACHE[key] = g
        while len(_GRAPH_CACHE) > _GRAPH_CACHE_SIZE:
            _GRAPH_CACHE.popitem(last=False)
    else:
        _GRAPH_CACHE.move_to_end(key)
    return g


def graph_distances(
    grid: GridSpec,
    free: np.ndarray,  # [grid.shape] bool, True = traversable cell
    p_camera,  # [2] (or [3], z ignored) metres, world frame
    means,  # [N, 3] (or [N, 2]) metres, splat means in W
    unreachable_distance: float = -1.0,  # metres for splats with no path; < 0 = planar Euclidean
    snap_radius: float = math.inf,  # metres: a splat farther than this from any free cell is unreachable
) -> tuple[np.ndarray, np.ndarray]:
    """Graph distance d_g (metres) from the camera to each splat, and whether a path was found.

    Rule: the camera starts from the free cell nearest to its (x, y) (plus that snap offset);
    a splat's d_g = graph distance of the free cell nearest to its (x, y) + the planar offset
    from that cell to the splat. Splats whose nearest free cell is unreachable, farther than
    ``snap_radius``, or that lie outside the grid get ``unreachable_distance`` (or, when it is
    negative, the planar Euclidean distance to the camera). Returns (d [N], reachable [N] bool).
    """
    grid, free, p_cam, xy = _check_weight_inputs(grid, free, p_camera, means)
    n = xy.shape[0]
    euclid = np.linalg.norm(xy - p_cam[None, :], axis=1)
    fallback = euclid if unreachable_distance < 0 else np.full(n, float(unreachable_distance))
    if n == 0 or not free.any():
        return fallback.copy(), np.zeros(n, dtype=bool)
    g = free_graph(grid, free)
    # Camera cell: nearest free cell to the camera (clipped into the grid first).
    cam_idx = np.clip(grid.world_to_index(p_cam), 0, np.asarray(grid.shape) - 1)
    cam_free = tuple(int(v) for v in g.nearest_free[:, cam_idx[0], cam_idx[1]])
    cam_offset = float(np.linalg.norm(grid.index_to_world(cam_free) - p_cam))
    D = g.distances_from(cam_free) + cam_offset
    # Splats: nearest free cell of their own cell.
    idx = grid.world_to_index(xy)
    inside = grid.contains_index(idx)
    idx_c = np.clip(idx, 0, np.asarray(grid.shape) - 1)
    nf = g.nearest_free[:, idx_c[:, 0], idx_c[:, 1]].T  # [N, 2]
    offset = np.linalg.norm(grid.index_to_world(nf) - xy, axis=1)
    d = D[nf[:, 0], nf[:, 1]] + offset
    reachable = inside & np.isfinite(d) & (offset <= snap_radius)
    return np.where(reachable, d, fallback), reachable


def proximity_weights(
    grid: GridSpec,
    free: np.ndarray,  # [grid.shape] bool, True = traversable cell (2-D grid)
    p_camera,  # [2] metres, the camera's (x, y) in W
    means,  # [N, 3] metres, splat means in W
    a: float,
    b: float,  # 1 / metres
    unreachable_distance: float = -1.0,  # metres; < 0 = planar Euclidean distance
    snap_radius: float = math.inf,  # metres, see graph_distances
) -> np.ndarray:
    """v_i = a · exp(−b · d_g(camera, μ_i)), [N] float64 (one Dijkstra per call).

    With ``unreachable_distance = inf`` splats that cannot be reached get weight 0.
    """
    if not (math.isfinite(a) and a >= 0 and math.isfinite(b) and b >= 0):
        raise InputError(f"proximity_weights: need finite a >= 0 and b >= 0, got a={a}, b={b}")
    d, _ = graph_distances(grid, free, p_camera, means, unreachable_distance, snap_radius)
    with np.errstate(over="ignore", invalid="ignore"):
        v = a * np.exp(-b * d)
    return np.where(np.isfinite(d), v, 0.0) if b > 0 else np.full_like(d, a)


def _check_weight_inputs(grid, free, p_camera, means):
    if not isinstance(grid, GridSpec):
        raise InputError(f"expected a GridSpec, got {type(grid).__name__}")
    if grid.ndim != 2:
        raise InputError(
            f"proximity weights need a 2-D grid, got {grid.ndim}-D; pass grid.project_2d() and a "
            "2-D free grid (e.g. free.all(axis=2) over the body heights)"
        )
    free = np.asarray(free)
    if free.dtype != bool or free.shape != grid.shape:
        raise InputError(f"free must be a bool array of shape {grid.shape}, got {free.shape} {free.dtype}")
    p = np.asarray(p_camera, dtype=float).reshape(-1)
    if p.shape[0] not in (2, 3) or not np.all(np.isfinite(p)):
        raise InputError(f"p_camera must be a finite [2] (x, y) metres, got {p_camera!r}")
    m = np.asarray(means.detach().cpu().numpy() if torch.is_tensor(means) else means, dtype=float)
    if m.ndim != 2 or m.shape[1] not in (2, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"means must be a finite [N, 3] array of metres, got shape {m.shape}")
    return grid, free, p[:2], m[:, :2]
