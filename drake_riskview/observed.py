"""Observed space: which cells of a 3-D grid depth rays have passed through (free) or ended in
(occupied). An empty map is not a safe map, so planning only trusts observed-free cells.

Each valid depth pixel gives a segment from the camera centre to its back-projected point; the
cells the segment crosses (exact voxel traversal, compiled) get a "free" vote,
the cell holding the end point an "occupied" vote. Depth conventions (Drake's ImageDepth32F):
+inf means "nothing before z_far", so the ray is free up to ``camera.far`` with no hit; depths
beyond ``far`` are treated the same; 0 (nearer than z_near), NaN and values below ``near`` are
skipped. A cell is OCCUPIED when it has at least one hit and hits ≥
``RiskConfig.occupied_hit_fraction`` × (hits + passes) — by default any hit, because rays that
graze a wall-face cell on their way to the wall further on would otherwise out-vote the hits and
open the wall —, FREE when it has passes otherwise, UNKNOWN when no ray touched it.

2-D projection (ground robots): a column over the robot's body heights is OCCUPIED if any of
its layers is, FREE if none is occupied and at least ``RiskConfig.column_free_fraction`` of its
layers are free, UNKNOWN otherwise (low layers right in front of a forward camera are never seen,
so requiring every layer would leave no free space near the robot).
"""

from __future__ import annotations

import numba
import numpy as np

from drake_riskview.atomic import atomic_path
from drake_riskview.camera import PinholeCamera
from drake_riskview.config import RiskConfig
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.grid import GridSpec

UNKNOWN, FREE, OCCUPIED = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def _walk(o, e, i0, i1, lower, h, buf):
    """Cells crossed by the segment o → e [3] metres (exact voxel traversal: face crossings in
    order of their parameter t), written into buf [K, 3] int64 from the start cell i0 to the
    end cell i1 (vertex indices); a cell the segment spends zero length in (entered and left at
    the same t, e.g. through an edge) is skipped, the end cell never. Returns the count."""
    n, s = np.abs(i1 - i0), np.sign(i1 - i0)
    j = np.zeros(3, np.int64)
    c = i0.copy()
    t_in, k = 0.0, 0
    while True:
        best, tb = -1, np.inf
        for a in range(3):
            if j[a] < n[a]:
                t = (lower[a] + h * (i0[a] + s[a] * (j[a] + 0.5)) - o[a]) / (e[a] - o[a])
                if t < tb:
                    best, tb = a, t
        if best < 0:
            break
        if tb > t_in:
            buf[k] = c
            k += 1
        c[best] += s[best]
        j[best] += 1
        t_in = tb
    buf[k] = c
    return k + 1


@numba.njit(cache=True, nogil=True)
def _carve_kernel(o, E, i0, I1, is_hit, lower, h, free_count, hit_count):
    """free_count / hit_count [grid.shape] += the cells rays o → E[r] cross (start cell i0 [3],
    end cells I1 [R, 3]; the end cell is a hit where is_hit[r]); cells outside the grid are
    skipped."""
    shape = free_count.shape
    buf = np.empty((int(np.abs(I1 - i0).sum(axis=1).max()) + 1 if E.shape[0] else 1, 3), np.int64)
    for r in range(E.shape[0]):
        m = _walk(o, E[r], i0, I1[r], lower, h, buf)
        for k in range(m):
            x, y, z = buf[k, 0], buf[k, 1], buf[k, 2]
            if 0 <= x < shape[0] and 0 <= y < shape[1] and 0 <= z < shape[2]:
                if k == m - 1 and is_hit[r]:
                    hit_count[x, y, z] += 1
                else:
                    free_count[x, y, z] += 1


@numba.njit(cache=True, nogil=True)
def _traverse_kernel(o, E, i0, I1, lower, h):
    total = np.abs(I1 - i0).sum(axis=1) + 1  # an upper bound per ray
    cells = np.empty((int(total.sum()), 3), np.int64)
    ray = np.empty(cells.shape[0], np.int64)
    last = np.zeros(cells.shape[0], np.bool_)
    at = 0
    for r in range(E.shape[0]):
        m = _walk(o, E[r], i0, I1[r], lower, h, cells[at:])
        ray[at:at + m] = r
        last[at + m - 1] = True
        at += m
    return ray[:at], cells[:at], last[:at]


def _segment_args(grid: GridSpec, p_WO, p_WE) -> tuple:
    """(o [3], E [R, 3], i0 [3], I1 [R, 3], lower [3], h) for the walk kernels: the segments'
    start and ends in metres and their vertex indices (`GridSpec.world_to_index`)."""
    o = np.ascontiguousarray(np.asarray(p_WO, dtype=float).reshape(3))
    E = np.ascontiguousarray(np.asarray(p_WE, dtype=float).reshape(-1, 3))
    return (o, E, grid.world_to_index(o), np.ascontiguousarray(grid.world_to_index(E)),
            np.asarray(grid.lower, float), float(grid.spacing))


def traverse_segments(grid: GridSpec, p_WO: np.ndarray, p_WE: np.ndarray):
    """Cells crossed by the segments p_WO → p_WE[r] (exact voxel traversal, `_walk`).

    Args:
      grid: 3-D grid; cells are the cubes of side h centred on the vertices.
      p_WO: [3] metres, common start (the camera centre).
      p_WE: [R, 3] metres, segment ends.
    Returns:
      ray: [T] ray id of each visited cell, in order along each ray (rays grouped, ascending);
      cell: [T, 3] vertex indices (may lie outside the grid);
      last: [T] bool, True for the cell holding each segment's end point.
    """
    return _traverse_kernel(*_segment_args(grid, p_WO, p_WE))


class ObservedSpace:
    """Per-cell unknown / free / occupied state on a 3-D GridSpec, updated from depth images."""

    def __init__(self, grid: GridSpec, cfg: RiskConfig | None = None):
        if grid.ndim != 3:
            raise InputError(f"ObservedSpace needs a 3-D GridSpec, got {grid.ndim}-D")
        self.grid = grid
        self.cfg = cfg if cfg is not None else RiskConfig()
        if not 0.0 <= self.cfg.column_free_fraction <= 1.0:
            raise ConfigError(f"risk.column_free_fraction must be in [0, 1], got {self.cfg.column_free_fraction}")
        if not 0.0 <= self.cfg.occupied_hit_fraction <= 1.0:
            raise ConfigError(f"risk.occupied_hit_fraction must be in [0, 1], got "
                              f"{self.cfg.occupied_hit_fraction}")
        if self.cfg.observe_stride < 1:
            raise ConfigError(f"risk.observe_stride must be >= 1, got {self.cfg.observe_stride}")
        self.free_count = np.zeros(grid.shape, dtype=np.int32)  # rays that passed through
        self.hit_count = np.zeros(grid.shape, dtype=np.int32)  # rays that ended inside

    def save_npz(self, path) -> None:
        """The ray counts and the grid (origin, spacing, shape) into the .npz file `path`
        (compressed, atomic); `load_npz` rebuilds the object from it."""
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, free_count=self.free_count, hit_count=self.hit_count,
                                origin=np.asarray(self.grid.origin, float), spacing=float(self.grid.spacing),
                                shape=np.asarray(self.grid.shape, np.int64))

    @classmethod
    def load_npz(cls, path, grid: GridSpec, cfg: RiskConfig | None = None) -> ObservedSpace:
        """The observed space `save_npz` wrote into `path`, on `grid` (the run's 3-D risk grid,
        `cores.risk_grid`); InputError when the file was saved on another grid."""
        with np.load(path) as f:
            saved = GridSpec(tuple(f["origin"]), float(f["spacing"]), tuple(int(n) for n in f["shape"]))
            free, hit = f["free_count"], f["hit_count"]
        if saved.shape != grid.shape or not (np.allclose(saved.origin, grid.origin)
                                              and np.isclose(saved.spacing, grid.spacing)):
            raise InputError(f"{path} holds an observed space on the grid {saved}, not on {grid}; "
                             "load it with the scenario of the run that saved it")
        out = cls(grid, cfg)
        out.free_count, out.hit_count = free.astype(np.int32), hit.astype(np.int32)
        return out

    @property
    def state(self) -> np.ndarray:
        """[grid.shape] uint8: UNKNOWN (0), FREE (1), OCCUPIED (2)."""
        return self._cell_state(self.hit_count, self.free_count)

    def state_at(self, idx: np.ndarray) -> np.ndarray:
        """[M] uint8 state of the cells at vertex indices idx [M, 3] (inside the grid), without
        the whole grid's `state`."""
        i, j, k = np.asarray(idx, dtype=np.int64).reshape(-1, 3).T
        return self._cell_state(self.hit_count[i, j, k], self.free_count[i, j, k])

    def _cell_state(self, hits: np.ndarray, passes: np.ndarray) -> np.ndarray:
        """UNKNOWN / FREE / OCCUPIED (uint8) per cell from its ray counts (same shapes)."""
        out = np.where(passes > 0, FREE, UNKNOWN).astype(np.uint8)
        out[(hits > 0) & (hits >= self.cfg.occupied_hit_fraction * (hits + passes))] = OCCUPIED
        return out

    def integrate(self, depth: np.ndarray, camera: PinholeCamera, X_WC: np.ndarray) -> int:
        """Carve one depth image (depth [H, W] metres along the optical axis; X_WC [4, 4] camera
        pose in W), every RiskConfig.observe_stride-th pixel. Returns the number of rays used."""
        depth = np.asarray(depth, dtype=float)
        if depth.shape != (camera.height, camera.width):
            raise InputError(f"depth image is {depth.shape}, the camera is "
                             f"{camera.height}x{camera.width} (rows x cols)")
        X_WC = np.asarray(X_WC, dtype=float)
        if X_WC.shape != (4, 4) or not np.all(np.isfinite(X_WC)):
            raise InputError("X_WC must be a finite 4x4 homogeneous transform (camera pose in W)")
        stride = max(1, int(self.cfg.observe_stride))
        keep_px = np.zeros(depth.shape, dtype=bool)
        keep_px[::stride, ::stride] = True
        z = np.where(keep_px, depth, np.nan).reshape(-1)
        beyond = (z == np.inf) | (np.isfinite(z) & (z > camera.far))
        hit = np.isfinite(z) & (z >= camera.near) & (z <= camera.far)
        use = hit | beyond
        zz = np.where(beyond, camera.far, z)[use]
        rays_C = camera.pixel_rays().reshape(-1, 3)[use] * zz[:, None]
        p_WE = rays_C @ X_WC[:3, :3].T + X_WC[:3, 3]
        o, E, i0, I1, lower, h = _segment_args(self.grid, X_WC[:3, 3], p_WE)
        _carve_kernel(o, E, i0, I1, hit[use], lower, h, self.free_count, self.hit_count)
        return int(use.sum())

    def mark_free_box(self, lower, upper) -> None:
        """Declare the cells whose centres lie in the box [lower, upper] (metres, [3]) free, e.g.
        the robot's own footprint at the start, which its forward camera cannot see."""
        sel = [np.nonzero((ax >= lo) & (ax <= hi))[0]
               for ax, lo, hi in zip(self.grid.axes(), np.asarray(lower, float), np.asarray(upper, float))]
        self.free_count[np.ix_(*sel)] += 1

    def column_state(self, body_z: tuple[float, float], window=None) -> np.ndarray:
        """2-D state [nx, ny] (uint8) on grid.project_2d() over the layers within body_z metres
        (rule in the module docstring). window: None (the whole grid) or (i0 [2], i1 [2]), an
        inclusive x-y vertex box; the result is then that box's [i1 - i0 + 1] columns."""
        z = self.grid.axes()[2]
        tol = 1e-9 * max(1.0, self.grid.spacing)
        layers = (z >= body_z[0] - tol) & (z <= body_z[1] + tol)
        if not layers.any():
            raise InputError(f"no z-layer of the observed grid lies in the body heights {body_z}")
        box = (slice(None), slice(None)) if window is None else tuple(
            slice(int(a), int(b) + 1) for a, b in zip(*window))
        st = self._cell_state(self.hit_count[box][:, :, layers], self.free_count[box][:, :, layers])
        occ = (st == OCCUPIED).any(axis=2)
        frac = (st == FREE).mean(axis=2)
        out = np.where(frac >= self.cfg.column_free_fraction, FREE, UNKNOWN).astype(np.uint8)
        out[occ] = OCCUPIED
        return out

    def free_mask_2d(self, body_z: tuple[float, float], window=None) -> np.ndarray:
        """[nx, ny] bool: columns observed free over the body heights (window: `column_state`)."""
        return self.column_state(body_z, window) == FREE
