"""The AV@R risk field α(q) = min_i AV@R_ε(d(q, x_i)) on a grid, exact, with a KD-tree bound.

Exact search (never the |Q|·N brute force): splat i is lifted to the 4-D point
(μ_i, k (S − s_i)) with s_i its largest std and S = max_i s_i; a grid point q is lifted to (q, 0).
The lifted Euclidean distance D_i = sqrt(a_i² + b_i²) (a_i = ‖μ_i − q‖, b_i = k(S − s_i)) obeys
D_i ≤ a_i + b_i ≤ AV@R_i(q) + kS (also for the anisotropic σ² = nᵀΣn ≤ s_i²). So after fetching
the K lifted nearest neighbours, every other splat has AV@R ≥ D_K − kS; when the best exact value
among the K is ≤ that bound the point is done, otherwise K grows (×4) for the remaining points.
This ranks splats by distance *and* spread together, so on dense walls with mixed σ a handful of
neighbours settles almost every point. Before that, splats that can never be the minimiser
(‖μ_i − μ_j‖ ≤ k(σ_j − σ_i) for some neighbour j, see `dominated`) are dropped exactly; on
dense walls this removes about two thirds of them. Final values are recomputed from the
minimiser's mean, so they are bit-identical however the minimiser was found.
An optional cap (RiskConfig.alpha_cap > 0) clamps α from above and bounds the search radius.

Values are metres; low = risky. Where no splat counts (empty map) α = +inf: "no known obstacle",
which planning still filters through the observed space (an empty map is not a safe map).

Ground mode: the 3-D field is evaluated only on the grid's z-layers inside the robot's body
heights [z_min, z_max] and the 2-D field is the min over those layers (on ``grid.project_2d()``);
splats whose mean lies below ``RiskConfig.ground_ignore_below`` (the floor) are ignored.
Aerial mode keeps the full 3-D grid.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

from drake_riskview.avar import avar_point_splats, covariance_np, directional_sigma, k_factor
from drake_riskview.config import RiskConfig
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import GridSpec


def _check_splats(means, scales, opacities, quats):
    means = np.asarray(means, dtype=float)
    if means.ndim != 2 or means.shape[1] != 3:
        raise InputError(f"splat means must be [N, 3] metres, got shape {means.shape}")
    n = len(means)
    scales = np.asarray(scales, dtype=float)
    if scales.ndim == 1:
        scales = scales[:, None]
    if scales.shape not in ((n, 1), (n, 3)):
        raise InputError(f"splat scales must be [N, 1] or [N, 3] metres for N={n}, got {scales.shape}")
    opacities = np.asarray(opacities, dtype=float).reshape(-1)
    if opacities.shape != (n,):
        raise InputError(f"splat opacities must be [N] for N={n}, got {opacities.shape}")
    if quats is not None:
        quats = np.asarray(quats, dtype=float)
        if quats.shape != (n, 4):
            raise InputError(f"splat quats must be [N, 4] (w, x, y, z) or None, got {quats.shape}")
        if not np.all(np.isfinite(quats)):
            raise InputError("splat quats contain NaN/inf; clean the map before computing the risk field")
    for name, a in (("means", means), ("scales", scales), ("opacities", opacities)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"splat {name} contain NaN/inf; clean the map before computing the risk field")
    if np.any(scales < 0):
        raise InputError("splat scales must be non-negative standard deviations (metres), not log-scales")
    return means, scales, opacities, quats


def alpha_cap(cfg: RiskConfig) -> float:
    """The clamp on α in metres: RiskConfig.alpha_cap, or +inf when that is <= 0 (no cap)."""
    return float(cfg.alpha_cap) if cfg.alpha_cap > 0 else np.inf


def dominated(means: np.ndarray, sigma_lo: np.ndarray, sigma_hi: np.ndarray, k: float,
              neighbours: int) -> np.ndarray:
    """Splats that can never be the minimiser anywhere, [N] bool (exact, never a false positive).

    Splat i is dominated by j when ‖μ_i − μ_j‖ ≤ k (σlo_j − σhi_i): then by the triangle inequality
    ‖q − μ_j‖ − kσ_j ≤ ‖q − μ_i‖ − kσ_i for every q (σlo/σhi bound the directional σ; both equal
    the isotropic σ). Only the `neighbours` nearest splats are tried as dominators; exact
    duplicates keep the lowest index. Dropping them leaves α unchanged and shrinks the search.
    """
    n = len(means)
    K = min(int(neighbours) + 1, n)
    tree = cKDTree(means)
    d, j = tree.query(means, k=K, workers=-1)  # includes i itself, which never dominates i
    i = np.arange(n)[:, None]
    margin = k * (sigma_lo[j] - sigma_hi[:, None])
    strict = d < margin
    tie = (d == margin) & ((d > 0) | (j < i))
    return np.any(strict | tie, axis=1)


class SplatSet:
    """The splats that count as obstacles, with the lifted KD-tree used by the exact search.

    Built from raw arrays: means [N, 3] m, scales [N, 1|3] m (activated std, not log), opacities
    [N] in [0, 1], quats [N, 4] (w, x, y, z) or None. Splats with opacity < cfg.min_opacity (and
    in ground mode those below cfg.ground_ignore_below) are dropped.
    """

    def __init__(self, means, scales, opacities, quats, cfg: RiskConfig, *, ground: bool):
        means, scales, opacities, quats = _check_splats(means, scales, opacities, quats)
        keep = opacities >= cfg.min_opacity
        if ground:
            keep &= means[:, 2] >= cfg.ground_ignore_below
        self.k = k_factor(cfg.epsilon)
        self.anisotropic = bool(cfg.anisotropic)
        self.means = means[keep]
        scales = scales[keep]
        self.sigma = scales.max(axis=1)  # [n] largest std: the isotropic σ and the aniso bound
        self.cov = None
        if self.anisotropic:
            self.cov = covariance_np(scales, None if quats is None else quats[keep])
        self.n_kept = len(self.means)
        if len(self.means) > 1 and cfg.dominance_neighbours > 0:
            smin = scales.min(axis=1) if self.anisotropic else self.sigma
            live = ~dominated(self.means, smin, self.sigma, self.k, cfg.dominance_neighbours)
            self.means, self.sigma = self.means[live], self.sigma[live]
            if self.cov is not None:
                self.cov = self.cov[live]
        self.S = float(self.sigma.max()) if len(self.sigma) else 0.0
        self.tree = None
        self.lift_b = self.k * (self.S - self.sigma)  # [n] 4th lifted coordinate, metres
        self._exact_below2 = 1e-6  # m²: pairs closer than 1 mm are recomputed from the means
        if len(self.means):
            lifted = np.concatenate([self.means, self.lift_b[:, None]], axis=1)
            self.tree = cKDTree(lifted)

    def __len__(self) -> int:
        return len(self.means)

    def avar_from_lifted(self, p: np.ndarray, idx: np.ndarray, D: np.ndarray) -> np.ndarray:
        """As `avar_pairs`, reusing the lifted distances D [m, K] of the KD query (isotropic):
        a² = D² − b², exact to ~1e-12 m except for a ≈ 0, where the pairs are recomputed."""
        if self.anisotropic:
            return self.avar_pairs(p, idx)
        b = self.lift_b[idx]
        a2 = D * D - b * b
        out = np.sqrt(np.maximum(a2, 0.0)) - self.k * self.sigma[idx]
        close = a2 < self._exact_below2
        if np.any(close):
            out[close] = self.avar_pairs(p, idx, mask=close)
        return out

    def avar_pairs(self, p: np.ndarray, idx: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Exact AV@R for points p [m, 3] against splats idx [m, K], -> [m, K] metres."""
        if mask is not None:  # only the pairs where mask [m, K] is set -> [count]
            rows = np.nonzero(mask)[0]
            mu, idx, p = self.means[idx[mask]], idx[mask], p[rows]
            v = mu - p
            a = np.sqrt(np.einsum("mi,mi->m", v, v))
            if not self.anisotropic:
                return a - self.k * self.sigma[idx]
            return a - self.k * directional_sigma(p, mu, self.cov[idx])
        mu = self.means[idx]
        a = np.sqrt(np.einsum("mki,mki->mk", mu - p[:, None, :], mu - p[:, None, :]))
        if not self.anisotropic:
            return a - self.k * self.sigma[idx]
        return a - self.k * directional_sigma(p[:, None, :], mu, self.cov[idx])


def min_avar(p_WQ: np.ndarray, splats: SplatSet, *, knn_start: int = 12, chunk: int = 32768,
             cap: float = np.inf, workers: int = -1) -> np.ndarray:
    """α at points p_WQ [M, 3] metres: the exact min over `splats` of AV@R, clamped to `cap`
    metres (default +inf: no clamp; +inf also where there are no splats), [M] metres. A finite
    cap bounds the search radius, which makes points far from every splat cheap. See the module
    docstring for the bound."""
    p_WQ = np.asarray(p_WQ, dtype=float)
    M, n = len(p_WQ), len(splats)
    best = np.full(M, np.inf)
    arg = np.full(M, -1, dtype=np.int64)
    if n == 0 or M == 0:
        return np.minimum(best, cap)
    kS = splats.k * splats.S
    ub = cap + kS if np.isfinite(cap) else np.inf  # lifted radius beyond which α ≥ cap
    todo = np.arange(M)
    K = max(1, min(int(knn_start), n))
    threads = (os.cpu_count() or 1) if workers == -1 else max(1, int(workers))

    def run(sel, K):
        q = p_WQ[sel]
        D, I = splats.tree.query(np.concatenate([q, np.zeros((len(q), 1))], axis=1), k=K,
                                 distance_upper_bound=ub, workers=1)
        if K == 1:
            D, I = D[:, None], I[:, None]
        missing = I >= n  # beyond the cap radius
        w = splats.avar_from_lifted(q, np.where(missing, 0, I), np.where(missing, 0.0, D))
        w[missing] = np.inf
        j = w.argmin(axis=1)
        rows = np.arange(len(q))
        b = w[rows, j]
        if K >= n:
            done = np.ones(len(q), dtype=bool)
        else:
            done = b <= D[:, -1] - kS  # D = inf (fewer than K within ub): all candidates seen
        ok = done & np.isfinite(b)
        best[sel[ok]] = b[ok]
        arg[sel[ok]] = I[rows[ok], j[ok]]
        return sel[~done]

    # Chunks run in threads (the KD query and most numpy kernels release the GIL).
    with ThreadPoolExecutor(max_workers=threads) as pool:
        while todo.size:
            step = max(1, min(int(chunk) * 16 // K, -(-todo.size // (4 * threads))))
            parts = [todo[s : s + step] for s in range(0, todo.size, step)]
            left = list(pool.map(lambda sel, K=K: run(sel, K), parts))
            todo = np.concatenate(left) if left else np.zeros(0, dtype=int)
            K = min(4 * K, n)
    # Final values straight from the minimisers' means (not the lifted distances), so that they do
    # not depend on the lifting (S) and a local update reproduces a full recomputation bit for bit.
    found = np.nonzero(arg >= 0)[0]
    for s in range(0, len(found), int(chunk)):
        f = found[s : s + chunk]
        best[f] = splats.avar_pairs(p_WQ[f], arg[f, None])[:, 0]
    return np.minimum(best, cap)


def alpha_bruteforce(p_WQ: np.ndarray, means, scales, opacities, cfg: RiskConfig, *, quats=None,
                     ground: bool = False, chunk_pairs: int = 4_000_000) -> np.ndarray:
    """Reference α at points [M, 3]: the min over *all* kept splats (chunked dense numpy, no
    index, no pruning), clamped to alpha_cap(cfg). [M] metres."""
    means, scales, opacities, quats = _check_splats(means, scales, opacities, quats)
    keep = opacities >= cfg.min_opacity
    if ground:
        keep &= means[:, 2] >= cfg.ground_ignore_below
    means, scales = means[keep], scales[keep]
    quats = None if quats is None else quats[keep]
    p_WQ = np.asarray(p_WQ, dtype=float)
    out = np.full(len(p_WQ), np.inf)
    if len(means) == 0:
        return np.minimum(out, alpha_cap(cfg))
    step = max(1, chunk_pairs // len(means))
    for s in range(0, len(p_WQ), step):
        out[s : s + step] = avar_point_splats(p_WQ[s : s + step], means, scales, cfg.epsilon,
                                              quats=quats, anisotropic=cfg.anisotropic).min(axis=1)
    return np.minimum(out, alpha_cap(cfg))


def ground_grid(lower_xy, upper_xy, cfg: RiskConfig, body_z: tuple[float, float]) -> GridSpec:
    """A 3-D grid over the box [lower_xy, upper_xy] (metres) whose z-layers span the body heights."""
    lo = [float(lower_xy[0]), float(lower_xy[1]), float(body_z[0])]
    hi = [float(upper_xy[0]), float(upper_xy[1]), float(body_z[1])]
    return GridSpec.from_bounds(lo, hi, cfg.grid_spacing)


class RiskField:
    """α on a 3-D GridSpec, kept up to date as the map changes.

    Args:
      grid: 3-D grid (metres, world frame).
      cfg: RiskConfig (epsilon, mode, opacity threshold, anisotropic, ...).
      body_z: (z_min, z_max) metres, the robot's body heights; required in ground mode, where only
        the grid's z-layers inside this range are evaluated.

    After `compute(...)`: `alpha3` [shape3] is the 3-D field on `grid3` (the evaluated layers);
    `planning_grid` / `values` are the planning field (2-D min over layers in ground mode, the
    3-D field in aerial mode).
    """

    def __init__(self, grid: GridSpec, cfg: RiskConfig, *, body_z: tuple[float, float] | None = None):
        if grid.ndim != 3:
            raise InputError(f"RiskField needs a 3-D GridSpec, got {grid.ndim}-D; use ground_grid() "
                             f"for ground robots")
        if cfg.mode not in ("ground", "aerial"):
            raise InputError(f"RiskConfig.mode is {cfg.mode!r}; use 'ground' or 'aerial'")
        k_factor(cfg.epsilon)  # validates epsilon
        if cfg.knn_start < 1 or cfg.chunk_points < 1 or cfg.dominance_neighbours < 0:
            raise ConfigError("risk.knn_start and risk.chunk_points must be >= 1 and "
                              "risk.dominance_neighbours >= 0")
        if not (np.isfinite(cfg.min_opacity) and np.isfinite(cfg.ground_ignore_below)):
            raise ConfigError("risk.min_opacity and risk.ground_ignore_below must be finite")
        self.cfg = cfg
        self.ground = cfg.mode == "ground"
        if self.ground:
            if body_z is None or not body_z[0] <= body_z[1]:
                raise InputError(f"ground mode needs body_z=(z_min, z_max) metres, got {body_z}")
            z = grid.axes()[2]
            tol = 1e-9 * max(1.0, grid.spacing)
            layers = np.nonzero((z >= body_z[0] - tol) & (z <= body_z[1] + tol))[0]
            if layers.size == 0:
                raise InputError(f"no z-layer of the grid (z = {z[0]:.3f}..{z[-1]:.3f} m) lies in the "
                                 f"body heights {body_z}; extend the grid or use ground_grid()")
            self.grid3 = GridSpec((grid.origin[0], grid.origin[1], float(z[layers[0]])), grid.spacing,
                                  (grid.shape[0], grid.shape[1], int(layers.size)))
            self.planning_grid = grid.project_2d()
        else:
            self.grid3 = grid
            self.planning_grid = grid
        self._points = self.grid3.points()
        self.alpha3 = np.full(self.grid3.shape, np.inf)
        self.splats: SplatSet | None = None

    @property
    def values(self) -> np.ndarray:
        """The planning field: [nx, ny] (ground, min over body layers) or [nx, ny, nz] metres."""
        return self.alpha3.min(axis=2) if self.ground else self.alpha3

    def _set_splats(self, means, scales, opacities, quats) -> SplatSet:
        return SplatSet(means, scales, opacities, quats, self.cfg, ground=self.ground)

    def compute(self, means, scales, opacities, quats=None) -> np.ndarray:
        """Full recomputation from the map (means [N,3] m, scales [N,1|3] m, opacities [N],
        quats [N,4] or None). Returns `values`."""
        self.splats = self._set_splats(means, scales, opacities, quats)
        self.alpha3 = min_avar(self._points, self.splats, knn_start=self.cfg.knn_start,
                               chunk=self.cfg.chunk_points, cap=alpha_cap(self.cfg)).reshape(self.grid3.shape)
        return self.values

    def update_region(self, lower, upper, means, scales, opacities, quats=None) -> int:
        """Recompute after the map changed only inside the box [lower, upper] (metres, [3] each).

        `means`, ... are the *new* full map. Every splat added, removed, moved or re-weighted
        must lie (before and after the change) inside the box. A grid point can change only if a
        splat in the box could be its minimiser, i.e. dist(q, box) − k·S ≤ α_old(q) (S the larger
        of the old and new max std); only those points are recomputed, so the result equals a full
        recomputation exactly. Returns the number of points recomputed.
        """
        lower = np.asarray(lower, dtype=float).reshape(3)
        upper = np.asarray(upper, dtype=float).reshape(3)
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower <= upper)):
            raise InputError(f"update box needs finite lower <= upper, got {lower} and {upper}")
        old_S = self.splats.S if self.splats is not None else 0.0
        new = self._set_splats(means, scales, opacities, quats)
        kS = new.k * max(old_S, new.S)
        gap = np.maximum(np.maximum(lower - self._points, self._points - upper), 0.0)
        dist_box = np.linalg.norm(gap, axis=1)
        flat_alpha = self.alpha3.reshape(-1)
        redo = np.nonzero(dist_box - kS <= flat_alpha)[0]
        self.splats = new
        flat_alpha = flat_alpha.copy()
        flat_alpha[redo] = min_avar(self._points[redo], new, knn_start=self.cfg.knn_start,
                                    chunk=self.cfg.chunk_points, cap=alpha_cap(self.cfg))
        self.alpha3 = flat_alpha.reshape(self.grid3.shape)
        return int(redo.size)

    def at(self, points: np.ndarray) -> np.ndarray:
        """The planning field at world points [M, D] (D = planning grid's ndim), nearest vertex;
        points outside the grid get -inf (unknown = risky). [M] metres."""
        points = np.asarray(points, dtype=float)
        g = self.planning_grid
        if points.ndim != 2 or points.shape[1] != g.ndim:
            raise InputError(f"points must be [M, {g.ndim}] metres, got {points.shape}")
        idx = g.world_to_index(points)
        inside = g.contains_index(idx)
        out = np.full(len(points), -np.inf)
        vals = self.values
        out[inside] = vals[tuple(idx[inside].T)]
        return out
