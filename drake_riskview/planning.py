"""Safe local planning on the risk field: local region, safe set, proxy subgoal, A*, forward mask.

Per reference segment z_j → z_{j+1}:
  Q_j    grid cells in the box around the segment, widened by ``PlanningConfig.region_margin``;
  Q_j^f  cells of Q_j with α ≥ the safe threshold (`config.safe_threshold`: γ, or robot radius + γ when
         γ is a margin beyond the body) and, when an observed-free mask is given, observed free
         (or the caller's Q^f itself: the loop passes `safe_set`'s footprint-aware set);
  proxy  when z_{j+1} ∉ Q_j^f: argmax α over Q_j^f ∩ B(z_{j+1}, δ) (ties: nearest the goal);
         by default only among cells connected to the start (``proxy_reachable_only``);
  A*     over Q_j^f, 4/8-connected (2-D) or 6/26-connected (3-D), cost = length × (1 + λ γ/α_v)
         (λ = ``risk_penalty``, α_v the field at the cell entered), octile-type heuristic
         (admissible and consistent since the multiplier is ≥ 1).
The start cell itself is allowed even when it is unsafe (the robot is already there and the
plan is how it leaves); every other path cell satisfies α ≥ γ. Diagonal steps between two safe
cells are allowed even when the cells beside them are not (α is ~1-Lipschitz, so the step's
midpoint keeps α ≥ γ − h/√2 at worst).

Ordinary outcomes (no proxy, unreachable, outside the grid) are typed results, never exceptions.
"""

from __future__ import annotations

import enum
import itertools
import math
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix

from drake_riskview.checks import float_array, nonnegative, positive
from drake_riskview.config import MaskShape, PlanningConfig, safe_threshold, section_problem
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import GridSpec, connectivity_problem, diagonal_steps, footprint_reach


class PlanStatus(enum.Enum):
    OK = "ok"  # path to the reference waypoint itself
    PROXY = "proxy"  # path to a proxy subgoal near an unsafe reference waypoint
    NO_PROXY = "no_proxy"  # the waypoint is unsafe and no safe cell lies within δ: explore
    UNREACHABLE = "unreachable"  # (proxy) goal is safe but not connected to the start in Q_j^f
    START_OUTSIDE = "start_outside"  # the start is outside the grid
    GOAL_OUTSIDE = "goal_outside"  # the reference waypoint is outside the grid
    BUDGET = "budget"  # A* hit PlanningConfig.max_expansions


@dataclass
class LocalPlan:
    """Result of `plan_segment`. path: [K, D] metres (cell centres, start first; empty when no
    plan); waypoints: [M, D] metres taken from the path at the waypoint spacing (start excluded,
    last = subgoal); subgoal: [D] metres or None; cost: path cost (metres × risk multiplier)."""

    status: PlanStatus
    path: np.ndarray
    subgoal: np.ndarray | None
    is_proxy: bool
    reason: str
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cost: float = math.inf
    expansions: int = 0
    region: tuple[np.ndarray, np.ndarray] | None = None  # (lo, hi) vertex indices, inclusive

    @property
    def ok(self) -> bool:
        return self.status in (PlanStatus.OK, PlanStatus.PROXY)


# ------------------------------------------------------------------------------------------------
# A* on a boolean grid
# ------------------------------------------------------------------------------------------------
def neighbour_offsets(ndim: int, connectivity: int) -> np.ndarray:
    """Neighbour steps [C, ndim] (ints) for 4/8 (2-D) or 6/26 (3-D) connectivity
    (`grid.diagonal_steps`)."""
    steps = [d for d in itertools.product((-1, 0, 1), repeat=ndim) if any(d)]
    if not diagonal_steps(ndim, connectivity):
        steps = [d for d in steps if sum(map(abs, d)) == 1]
    return np.array(steps, dtype=np.int64)


_SQRT2_M1 = math.sqrt(2.0) - 1.0
_SQRT3_M_SQRT2 = math.sqrt(3.0) - math.sqrt(2.0)


@numba.njit(cache=True, nogil=True, inline="always")
def _heuristic(v, t_coord, pstrides, spacing, octile):
    """Obstacle-free shortest-path length (metres) from flat cell v to the goal: Manhattan for 4/6
    connectivity, octile for 8, its 3-D analogue for 26 (admissible and consistent)."""
    d0 = d1 = d2 = 0.0  # |coordinate differences|, unused axes 0
    r = v
    for a in range(len(pstrides)):
        c = r // pstrides[a]
        r -= c * pstrides[a]
        x = float(abs(c - t_coord[a]))
        if a == 0:
            d0 = x
        elif a == 1:
            d1 = x
        else:
            d2 = x
    if not octile:
        return spacing * (d0 + d1 + d2)
    hi = max(d0, d1, d2)
    lo = min(d0, d1, d2)
    mid = d0 + d1 + d2 - hi - lo
    return spacing * (hi + _SQRT2_M1 * mid + _SQRT3_M_SQRT2 * lo)


@numba.njit(cache=True, nogil=True, inline="always")
def _heap_put(kf, kh, kv, pos, i, f, h, v):
    """Store entry (f, h, v) at heap slot i."""
    kf[i] = f
    kh[i] = h
    kv[i] = v
    pos[v] = i


@numba.njit(cache=True, nogil=True, inline="always")
def _sift_up(kf, kh, kv, pos, i, f, h, v):
    """Place entry (f, h, v) at slot i or above: order is lower f first, then lower h (closer to
    the goal, which expands fewer cells on the many ties of grid metrics)."""
    while i > 0:
        p = (i - 1) >> 1
        if f < kf[p] or (f == kf[p] and h < kh[p]):
            _heap_put(kf, kh, kv, pos, i, kf[p], kh[p], kv[p])
            i = p
        else:
            break
    _heap_put(kf, kh, kv, pos, i, f, h, v)


@numba.njit(cache=True, nogil=True, inline="always")
def _sift_down(kf, kh, kv, pos, size, f, h, v):
    """Place entry (f, h, v) at the root or below, in a heap of `size` slots."""
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and (kf[c + 1] < kf[c] or (kf[c + 1] == kf[c] and kh[c + 1] < kh[c])):
            c += 1
        if kf[c] < f or (kf[c] == f and kh[c] < h):
            _heap_put(kf, kh, kv, pos, i, kf[c], kh[c], kv[c])
            i = c
        else:
            break
    _heap_put(kf, kh, kv, pos, i, f, h, v)


@numba.njit(cache=True, nogil=True)
def _astar_kernel(free, mult, offsets, lengths, src, dst, t_coord, pstrides, spacing, octile, limit):
    """A* over the flat padded grid `free` [n] uint8 (1 = passable; the border is 0 so offsets
    never wrap), step cost lengths[k] × mult[v] on entering v. An indexed binary heap with
    decrease-key holds each open cell once, keys stored in heap order. Returns (g [n],
    parent [n], expansions, found)."""
    n = len(free)
    g = np.full(n, np.inf)
    hc = np.full(n, -1.0)  # heuristic per cell, -1 until computed
    parent = np.full(n, -1, dtype=np.int64)
    pos = np.full(n, -1, dtype=np.int64)  # heap slot, -1 when not in the heap
    closed = free == 0  # blocked or already expanded
    kf = np.empty(n)
    kh = np.empty(n)
    kv = np.empty(n, dtype=np.int64)
    g[src] = 0.0
    hc[src] = _heuristic(src, t_coord, pstrides, spacing, octile)
    _heap_put(kf, kh, kv, pos, 0, hc[src], hc[src], src)
    size = 1
    expansions = 0
    while size > 0:
        u = kv[0]
        pos[u] = -1
        size -= 1
        if size > 0:
            _sift_down(kf, kh, kv, pos, size, kf[size], kh[size], kv[size])
        if u == dst:
            return g, parent, expansions, True
        closed[u] = True
        expansions += 1
        if expansions > limit:
            break
        gu = g[u]
        for k in range(len(offsets)):
            v = u + offsets[k]
            if closed[v]:
                continue
            nv = gu + lengths[k] * mult[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                if hc[v] < 0.0:
                    hc[v] = _heuristic(v, t_coord, pstrides, spacing, octile)
                if pos[v] < 0:
                    size += 1
                    _sift_up(kf, kh, kv, pos, size - 1, nv + hc[v], hc[v], v)
                else:
                    _sift_up(kf, kh, kv, pos, pos[v], nv + hc[v], hc[v], v)
    return g, parent, expansions, False


def astar(passable: np.ndarray, start, goal, spacing: float, connectivity: int, *,
          multiplier: np.ndarray | None = None, max_expansions: int = 0):
    """Shortest path on a boolean grid by A* (compiled with numba: binary heap, flat indices on a
    grid padded by one blocked cell, so neighbour offsets never wrap).

    Args:
      passable: [shape] bool (2-D or 3-D); the start is treated as passable.
      start, goal: vertex indices (D ints) inside the grid.
      spacing: metres per cell.
      multiplier: optional [shape] float >= 1, cost factor of entering a cell.
      max_expansions: stop after this many expansions (0 = no limit).
    Returns (path [K, D] int indices or None, cost metres, expansions, hit_budget).
    """
    passable = np.asarray(passable, dtype=bool)
    shape = passable.shape
    nd = len(shape)
    steps = neighbour_offsets(nd, connectivity)
    spacing = positive("A* spacing (metres per cell)", spacing)
    for name, c in (("start", start), ("goal", goal)):
        c = np.asarray(c).reshape(-1)
        if c.shape != (nd,) or np.any(c < 0) or np.any(c >= np.array(shape)):
            raise InputError(f"A* {name} {c.tolist()} is not a cell of the {shape} grid")
    if multiplier is not None:
        multiplier = np.asarray(multiplier, dtype=float)
        if multiplier.shape != shape or not np.all(multiplier >= 1.0) or not np.all(np.isfinite(multiplier)):
            raise InputError(f"A* multiplier must be finite, >= 1 (the heuristic stays admissible) and "
                             f"of the grid's shape {shape}, got shape {multiplier.shape}")
    pshape = tuple(n + 2 for n in shape)
    inner = tuple(slice(1, -1) for _ in shape)
    free_p = np.zeros(pshape, dtype=np.uint8)
    free_p[inner] = passable
    s = tuple(int(i) + 1 for i in start)
    t = tuple(int(i) + 1 for i in goal)
    free_p[s] = 1
    mult_p = np.ones(pshape)
    if multiplier is not None:
        mult_p[inner] = multiplier
    strides = np.array([int(np.prod(pshape[a + 1:])) for a in range(nd)], dtype=np.int64)
    offsets = steps @ strides
    lengths = spacing * np.sqrt((steps * steps).sum(axis=1).astype(float))
    src, dst = int(np.dot(s, strides)), int(np.dot(t, strides))
    limit = max_expansions if max_expansions > 0 else free_p.size + 1
    g, parent, expansions, found = _astar_kernel(
        free_p.ravel(), mult_p.ravel(), offsets, lengths, src, dst, np.array(t, dtype=np.int64),
        strides, float(spacing), diagonal_steps(nd, connectivity), int(limit))
    if not found:
        return None, math.inf, int(expansions), expansions > limit
    chain = [dst]
    while chain[-1] != src:
        chain.append(int(parent[chain[-1]]))
    flat = np.array(chain[::-1], dtype=np.int64)
    idx = np.stack(np.unravel_index(flat, pshape), axis=-1) - 1
    return idx, float(g[dst]), int(expansions), False


def grid_graph(passable: np.ndarray, spacing: float, connectivity: int, *, start=None,
               multiplier: np.ndarray | None = None):
    """The same graph as `astar` searches, as a scipy CSR matrix over flat (C-order) indices
    (for independent checks with scipy.sparse.csgraph and for benchmarks)."""
    spacing = positive("grid_graph spacing (metres per cell)", spacing)
    free = np.array(passable, dtype=bool)
    if start is not None:
        free[tuple(start)] = True
    shape = free.shape
    mult = np.ones(shape) if multiplier is None else np.asarray(multiplier, dtype=float)
    rows, cols, w = [], [], []
    idx = np.indices(shape).reshape(len(shape), -1).T
    for d in neighbour_offsets(len(shape), connectivity):
        nb = idx + d
        ok = np.all((nb >= 0) & (nb < np.array(shape)), axis=1)
        a, b = idx[ok], nb[ok]
        keep = free[tuple(a.T)] & free[tuple(b.T)]
        a, b = a[keep], b[keep]
        rows.append(np.ravel_multi_index(tuple(a.T), shape))
        cols.append(np.ravel_multi_index(tuple(b.T), shape))
        w.append(spacing * math.sqrt(float((d * d).sum())) * mult[tuple(b.T)])
    n = free.size
    return csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


# ------------------------------------------------------------------------------------------------
# Segment planning
# ------------------------------------------------------------------------------------------------
def segment_region(grid: GridSpec, z_a, z_b, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Inclusive vertex-index box (lo [D], hi [D]) of the region Q_j around z_a → z_b (metres)
    widened by `margin` metres, clipped to the grid."""
    z_a = float_array("z_a (metres)", z_a, shape=(grid.ndim,))
    z_b = float_array("z_b (metres)", z_b, shape=(grid.ndim,))
    margin = nonnegative("margin (metres)", margin)
    lo = np.ceil((np.minimum(z_a, z_b) - margin - grid.lower) / grid.spacing - 1e-9).astype(np.int64)
    hi = np.floor((np.maximum(z_a, z_b) + margin - grid.lower) / grid.spacing + 1e-9).astype(np.int64)
    top = np.asarray(grid.shape) - 1
    return np.clip(lo, 0, top), np.clip(hi, 0, top)


def extract_waypoints(path: np.ndarray, spacing: float) -> np.ndarray:
    """Path vertices (path [K, D] metres) at arc-length multiples of `spacing`, start excluded,
    end always included (a one-cell path gives that cell). [M, D] metres (every waypoint is a
    path cell, hence safe)."""
    path = float_array("path [K, D] metres", path, shape=(None, None))
    spacing = positive("waypoint spacing (metres)", spacing)
    if len(path) < 2:  # already at the subgoal: it is the only waypoint
        return path.copy()
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    picks, nxt = [], spacing
    for i in range(1, len(path)):
        if arc[i] >= nxt - 1e-9:
            picks.append(i)
            nxt = arc[i] + spacing
    if not picks or picks[-1] != len(path) - 1:
        picks.append(len(path) - 1)
    return path[picks].copy()


def _connectivity_structure(ndim: int, connectivity: int) -> np.ndarray:
    """The scipy.ndimage structure [3]*ndim bool of the grid's neighbourhood (`neighbour_offsets`)."""
    return ndimage.generate_binary_structure(ndim, ndim if diagonal_steps(ndim, connectivity) else 1)


def check_planning_config(cfg: PlanningConfig, ndim: int) -> None:
    """ConfigError naming the PlanningConfig field whose value cannot work (the scenario's
    rules for the planning section, and a connectivity that fits the grid)."""
    problem = section_problem(cfg, "planning")
    if problem:
        raise ConfigError(problem)
    problem = connectivity_problem(ndim, cfg.connectivity)
    if problem:
        raise ConfigError(f"planning.{problem}")


def plan_segment(
    alpha: np.ndarray,  # [grid.shape] metres, the planning field (low = risky)
    grid: GridSpec,  # 2-D (ground) or 3-D (aerial) planning grid
    z_start,  # [D] metres, where the robot is
    z_goal,  # [D] metres, the next reference waypoint
    cfg: PlanningConfig,
    *,
    observed_free: np.ndarray | None = None,  # [grid.shape] bool; None = everything observed
    proxy_radius: float | None = None,  # δ, metres; default cfg.proxy_radius
    robot_radius: float | None = None,  # metres; needed when γ is a margin beyond the body
    safe: np.ndarray | None = None,  # [grid.shape] bool, the loop's Q^f (`safe_set`); None = α rule
) -> LocalPlan:
    """Plan z_start → z_goal over the safe set of the local region (see module docstring):
    the checks, the region, the target (the goal or its proxy subgoal), the risk multiplier and
    the A* search. With `safe` (the loop's Q^f, which keeps the robot's footprint observed free)
    the plan, the proxy and the goal test use exactly the set that exploration reads, so a
    subgoal the planner picks is one exploration can continue from."""
    check_planning_config(cfg, grid.ndim)
    threshold = safe_threshold(cfg, robot_radius)
    alpha, z_start, z_goal = _check_segment_inputs(alpha, grid, z_start, z_goal, observed_free, safe)
    delta = cfg.proxy_radius if proxy_radius is None else nonnegative("proxy_radius (metres)", proxy_radius)
    for name, z, status in (("start", z_start, PlanStatus.START_OUTSIDE), ("goal", z_goal, PlanStatus.GOAL_OUTSIDE)):
        if not grid.contains(z):
            return _failed(status, f"{name} {z} is outside the grid [{grid.lower}, {grid.upper}]", grid.ndim)
    region = _local_region(alpha, grid, z_start, z_goal, cfg, threshold, observed_free, safe)
    target = _segment_target(region, grid, z_goal, delta, cfg, threshold, alpha, observed_free)
    if isinstance(target, LocalPlan):
        return target
    return _search(region, target, grid, cfg, threshold, alpha)


@dataclass
class _Region:
    """The local region Q_j of one segment: its inclusive vertex box lo..hi [D] of the grid, the
    field alpha [box] metres and safe set safe [box] bool inside it, the start's and goal's
    cells [D] (box indices), the cells A* may enter (passable: safe, and the start) and the
    start's connected component of them (reach [box] bool)."""

    lo: np.ndarray
    hi: np.ndarray
    alpha: np.ndarray
    safe: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    passable: np.ndarray
    reach: np.ndarray

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lo, self.hi

    @property
    def goal_unsafe(self) -> bool:
        return not self.safe[tuple(self.goal)]


def _check_segment_inputs(alpha, grid: GridSpec, z_start, z_goal, observed_free, safe):
    """(alpha [grid.shape] float, z_start [D], z_goal [D]) metres, or InputError naming the
    input that does not fit the grid (shape, NaN, non-finite coordinates)."""
    alpha = np.asarray(alpha, dtype=float)
    if alpha.shape != grid.shape:
        raise InputError(f"alpha has shape {alpha.shape}, the grid {grid.shape}")
    if np.any(np.isnan(alpha)):
        raise InputError("alpha contains NaN; recompute the risk field (inf is allowed: no obstacle)")
    for name, mask in (("observed_free", observed_free), ("safe", safe)):
        if mask is not None and np.shape(mask) != grid.shape:
            raise InputError(f"{name} has shape {np.shape(mask)}, the grid {grid.shape}")
    D = grid.ndim
    z_start = np.asarray(z_start, dtype=float).reshape(-1)
    z_goal = np.asarray(z_goal, dtype=float).reshape(-1)
    for name, z in (("z_start", z_start), ("z_goal", z_goal)):
        if z.shape != (D,) or not np.all(np.isfinite(z)):
            raise InputError(f"{name} must be {D} finite coordinates (metres) for a {D}-D grid, got {z}")
    return alpha, z_start, z_goal


def _failed(status: PlanStatus, reason: str, ndim: int, *, subgoal=None, is_proxy: bool = False,
            **kw) -> LocalPlan:
    """A LocalPlan without a path (no path, no waypoints)."""
    empty = np.zeros((0, ndim))
    return LocalPlan(status, empty, subgoal, is_proxy, reason, waypoints=empty, **kw)


def _local_region(alpha, grid: GridSpec, z_start, z_goal, cfg: PlanningConfig, threshold: float,
                  observed_free, safe) -> _Region:
    """The local region of z_start → z_goal (`segment_region`, ``cfg.region_margin``), its safe set
    (`safe`, or α ≥ threshold and observed free) and the start's connected component in it (cheap,
    C: settles reachability before any search)."""
    lo, hi = segment_region(grid, z_start, z_goal, cfg.region_margin)
    sl = tuple(slice(int(a), int(b) + 1) for a, b in zip(lo, hi))
    if safe is None:
        safe = alpha >= threshold if observed_free is None else (alpha >= threshold) & observed_free
    safe = np.asarray(safe, dtype=bool)[sl]
    s_loc = grid.world_to_index(z_start) - lo
    passable = safe.copy()
    passable[tuple(s_loc)] = True
    labels, _ = ndimage.label(passable, structure=_connectivity_structure(grid.ndim, cfg.connectivity))
    reach = labels == labels[tuple(s_loc)]
    return _Region(lo, hi, alpha[sl], safe, s_loc, grid.world_to_index(z_goal) - lo, passable, reach)


def _segment_target(r: _Region, grid: GridSpec, z_goal, delta: float, cfg: PlanningConfig,
                    threshold: float, alpha, observed_free) -> np.ndarray | LocalPlan:
    """The cell [D] (box indices) A* heads for: the goal's when it is safe, else the proxy
    subgoal, argmax α over the safe cells of the region within δ metres of the goal (ties: nearest
    the goal, then the lowest index; only cells reachable from the start with
    ``cfg.proxy_reachable_only``). A LocalPlan (UNREACHABLE, NO_PROXY) when there is none."""
    if not r.goal_unsafe:
        if not r.reach[tuple(r.goal)]:
            return _failed(PlanStatus.UNREACHABLE, "the goal cell is safe but not connected to the start "
                           "inside the local region's safe set", grid.ndim, subgoal=z_goal.copy(), region=r.box)
        return r.goal
    pts = grid.index_to_world(np.indices(r.alpha.shape).reshape(grid.ndim, -1).T + r.lo)
    dist = np.linalg.norm(pts - z_goal, axis=1)
    cand = r.safe.ravel() & (dist <= delta)
    if cfg.proxy_reachable_only:
        cand &= r.reach.ravel()
    if not cand.any():
        why = "reachable " if cfg.proxy_reachable_only else ""
        cell = tuple(r.goal + r.lo)
        unsafe = _unsafe_why(float(alpha[cell]), threshold, observed_free, cell)
        return _failed(PlanStatus.NO_PROXY, f"goal cell is unsafe ({unsafe}) and no {why}safe cell "
                       f"lies within delta={delta} m of it; explore (look around, widen delta)",
                       grid.ndim, is_proxy=True, region=r.box)
    ci = np.nonzero(cand)[0]
    order = np.lexsort((ci, dist[ci], -r.alpha.ravel()[ci]))  # max alpha, then nearest, then index
    target = np.array(np.unravel_index(ci[order[0]], r.alpha.shape))
    if not r.reach[tuple(target)]:
        return _failed(PlanStatus.UNREACHABLE, "the proxy subgoal (argmax alpha in the ball) is not "
                       "connected to the start inside the local region's safe set", grid.ndim,
                       subgoal=grid.index_to_world(target + r.lo), is_proxy=True, region=r.box)
    return target


def _risk_multiplier(alpha: np.ndarray, risk_penalty: float, threshold: float) -> np.ndarray | None:
    """A*'s cost factor of entering a cell, 1 + λ γ / α ([alpha.shape], >= 1), or None for λ = 0."""
    if risk_penalty <= 0:
        return None
    with np.errstate(divide="ignore"):
        mult = 1.0 + risk_penalty * threshold / np.maximum(alpha, 1e-12)
    # unsafe cells are never entered anyway; >= 1 keeps the heuristic admissible (threshold <= 0)
    return np.maximum(np.where(np.isfinite(mult), mult, 1.0), 1.0)


def _search(r: _Region, target: np.ndarray, grid: GridSpec, cfg: PlanningConfig, threshold: float,
            alpha) -> LocalPlan:
    """A* from the region's start to `target` (box indices) and the LocalPlan it gives."""
    is_proxy = r.goal_unsafe
    idx, cost, expansions, budget = astar(r.passable, r.start, target, grid.spacing, cfg.connectivity,
                                          multiplier=_risk_multiplier(r.alpha, cfg.risk_penalty, threshold),
                                          max_expansions=cfg.max_expansions)
    subgoal = grid.index_to_world(target + r.lo)
    if idx is None:
        if budget:
            return _failed(PlanStatus.BUDGET, f"A* stopped after {expansions} expansions "
                           f"(PlanningConfig.max_expansions)", grid.ndim, subgoal=subgoal, is_proxy=is_proxy,
                           expansions=expansions, region=r.box)
        return _failed(PlanStatus.UNREACHABLE, "no path inside the local region's safe set", grid.ndim,
                       subgoal=subgoal, is_proxy=is_proxy, expansions=expansions, region=r.box)
    path = grid.index_to_world(idx + r.lo)
    status = PlanStatus.PROXY if is_proxy else PlanStatus.OK
    reason = "path to the goal" if not is_proxy else (
        f"goal unsafe (alpha={alpha[tuple(r.goal + r.lo)]:.3f} < threshold={threshold}); path to the proxy "
        f"subgoal with alpha={r.alpha[tuple(target)]:.3f}")
    return LocalPlan(status, path, subgoal, is_proxy, reason,
                     waypoints=extract_waypoints(path, cfg.waypoint_spacing), cost=float(cost),
                     expansions=expansions, region=r.box)


def _unsafe_why(a_goal: float, threshold: float, observed_free: np.ndarray | None, cell) -> str:
    """Why the goal cell (α = a_goal metres) is outside the safe set, for the NO_PROXY reason."""
    if a_goal < threshold:
        return f"alpha={a_goal:.3f} < threshold={threshold}"
    if observed_free is not None and not np.asarray(observed_free, bool)[cell]:
        return "not observed free yet"
    return "the robot's footprint there is not observed free yet"


def proxy_radius_for_retry(cfg: PlanningConfig, retry: int) -> float:
    """δ for the `retry`-th exploration retry (0 = first try): δ · growth^retry, metres."""
    if int(retry) != retry or retry < 0:
        raise InputError(f"retry must be a count >= 0, got {retry}")
    return cfg.proxy_radius * cfg.proxy_radius_growth ** int(retry)


def region_margin_for_retry(cfg: PlanningConfig, retry: int) -> float:
    """The local region's margin for the `retry`-th exploration retry: it widens with δ,
    region_margin · growth^retry, metres."""
    return cfg.region_margin * cfg.proxy_radius_growth ** int(retry)


def safe_set(
    alpha: np.ndarray,  # [grid.shape] metres, the risk field α
    gamma: float,  # metres, the safety threshold γ
    grid: GridSpec,  # the planning grid
    *,
    observed_free: np.ndarray | None = None,  # [grid.shape] bool, observed-free cells
    blocked: np.ndarray | None = None,  # [grid.shape] bool, never-observed / occupied cells
    radius: float = 0.0,  # metres, the robot's footprint radius
) -> np.ndarray:
    """Q^f, [grid.shape] bool: α ≥ γ and, with `observed_free` (unknown space is unsafe), the
    robot's whole footprint observed free (`footprint_clear`)."""
    safe = np.asarray(alpha) >= gamma
    if observed_free is not None:
        safe = safe & footprint_clear(observed_free, blocked, grid, radius)
    return safe


def footprint_clear(free: np.ndarray, blocked: np.ndarray | None, grid: GridSpec,
                    radius: float) -> np.ndarray:
    """Observed-free cells whose robot footprint (a disk of `radius` metres) holds no `blocked`
    cell (never observed, or observed occupied), [grid.shape] bool; `blocked` None (or of
    another shape): every cell that is not free blocks.

    The risk field only knows the surfaces the map has splats for: next to an unseen face of an
    obstacle (its cells are UNKNOWN) or a surface whose splats are missing or were pruned (its
    cells are OCCUPIED: depth rays ended there) α is large although the obstacle is close.
    Requiring the robot's whole footprint to be observed free closes both gaps; the depth
    measurements are an independent witness next to the splat map."""
    free = np.asarray(free, dtype=bool)
    if blocked is None or np.shape(blocked) != free.shape:
        blocked = ~free
    reach = footprint_reach(radius, grid.spacing)
    n = int(np.ceil(reach / grid.spacing))
    ii, jj = np.mgrid[-n:n + 1, -n:n + 1]
    disk = (ii**2 + jj**2) * grid.spacing**2 <= reach**2 + 1e-12
    return free & ~ndimage.binary_dilation(blocked, structure=disk)


def _chord_inside(a: np.ndarray, b: np.ndarray, ok: np.ndarray, grid: GridSpec) -> bool:
    """The straight segment a -> b ([2] metres), sampled every half grid spacing, stays in
    cells where `ok` [grid.shape] is True."""
    step = 0.5 * grid.spacing
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
    pts = a + (np.arange(n + 1)[:, None] / n) * (b - a)
    idx = grid.world_to_index(pts)
    inside = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
    return bool(np.all(inside) and np.all(ok[idx[:, 0], idx[:, 1]]))


def local_waypoints(
    path: np.ndarray,  # [K, 2] metres, the dense A* cell path (start first)
    passable: np.ndarray,  # [grid.shape] bool, cells the robot may cross
    grid: GridSpec,  # the 2-D planning grid
    spacing: float,  # metres, the target arc length between waypoints
) -> np.ndarray:
    """Local waypoints Z_j^s from an A* path, start excluded, end included, [M, 2] metres.

    Like `extract_waypoints` (a waypoint every `spacing` metres of arc length), but the base
    drives in straight lines between waypoints, and a chord between two path cells can cut a
    corner of an unsafe region that the path itself goes around. So a waypoint is also placed
    wherever the chord from the previous one to the next path cell would leave the passable
    cells (checked every half grid spacing): every segment the robot drives stays in cells
    that are passable or on the A* path.
    """
    path = np.asarray(path, dtype=float)[:, :2]
    if len(path) < 2:
        return path.copy()
    ok = np.asarray(passable, dtype=bool).copy()
    cells = np.clip(grid.world_to_index(path), 0, np.asarray(grid.shape) - 1)
    ok[cells[:, 0], cells[:, 1]] = True  # the path's own cells (the start may be unsafe)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    picks, last, arc = [], 0, 0.0
    for i in range(1, len(path) - 1):
        arc += seg[i - 1]
        if arc >= spacing - 1e-9 or not _chord_inside(path[last], path[i + 1], ok, grid):
            picks.append(i)
            last, arc = i, 0.0
    picks.append(len(path) - 1)
    return path[picks].copy()


# ------------------------------------------------------------------------------------------------
# Forward mask
# ------------------------------------------------------------------------------------------------
@dataclass
class ForwardMask:
    """Π_Z = ∪_k B(centers[k], radii[k]). centers [K, D] metres (D = 2: vertical cylinders over
    x-y, the ground-planning case; D = 3: balls); radii [K] metres."""

    centers: np.ndarray
    radii: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether points [N, 3] (or [N, D]) metres lie in the mask, [N] bool."""
        points = float_array("points [N, 3] metres", points, shape=(None, None))
        if points.shape[1] < self.centers.shape[1]:
            raise InputError(f"points must be [N, 3] metres, got {list(points.shape)}")
        p = points[:, : self.centers.shape[1]]
        inside = np.zeros(len(p), dtype=bool)
        for c, r in zip(self.centers, self.radii):
            if r > 0:
                inside |= np.einsum("ni,ni->n", p - c, p - c) <= r * r
        return inside

    def select(self, means: np.ndarray) -> np.ndarray:
        """Indices [M] of the splat means [N, 3] inside the mask."""
        return np.nonzero(self.contains(means))[0]

    def xy_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo [2], hi [2]) metres: the x-y box that holds the whole mask."""
        c, r = np.asarray(self.centers, float)[:, :2], np.asarray(self.radii, float)[:, None]
        return (c - r).min(0), (c + r).max(0)


def forward_mask(path: np.ndarray, alpha_at_path: np.ndarray, beta1: float, beta2: float) -> ForwardMask:
    """r_mask(z_k) = β₁ exp(−β₂ α(z_k)) around each path point. path [K, D] metres,
    alpha_at_path [K] metres (+inf → radius 0); β₁ > 0 metres, β₂ >= 0 per metre (radii >= 0)."""
    path = float_array("forward_mask path [K, 2|3] metres", path, shape=(None, None))
    a = float_array("forward_mask alpha_at_path [K] metres", np.asarray(alpha_at_path, dtype=float).reshape(-1),
                    shape=(len(path),), allow_inf=True)
    if path.shape[1] not in (2, 3):
        raise InputError(f"forward_mask needs path [K, 2|3], got {list(path.shape)}")
    beta1, beta2 = positive("mask beta1 (metres)", beta1), nonnegative("mask beta2 (1/metres)", beta2)
    return ForwardMask(path.copy(), beta1 * np.exp(-beta2 * a))


def path_mask(path: np.ndarray, alpha_at_path: np.ndarray, cfg: PlanningConfig,
              camera_height: float) -> ForwardMask:
    """The forward mask of a local path as ``cfg.mask_shape`` says: vertical cylinders over the
    x-y of each waypoint, or 3-D balls around each waypoint lifted to the camera's height
    (metres above the floor; 3-D paths keep their own z). path [K, 2|3] metres, alpha_at_path
    [K] metres; radii r_mask = β₁ exp(−β₂ α) from ``cfg.mask_beta1/2``."""
    path = float_array("path_mask path [K, 2|3] metres", path, shape=(None, None))
    if MaskShape(cfg.mask_shape) is MaskShape.CYLINDER:
        centers = path[:, :2]
    elif path.shape[1] == 3:
        centers = path
    else:
        centers = np.column_stack([path[:, :2], np.full(len(path), float(camera_height))])
    return forward_mask(centers, alpha_at_path, cfg.mask_beta1, cfg.mask_beta2)
