"""Observed space: the compiled voxel traversal and carving equal a brute-force per-ray slab reference."""

import dataclasses

import numpy as np
import pytest

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose
from drake_riskview.config import RiskConfig
from drake_riskview.errors import InputError
from drake_riskview.grid import GridSpec
from drake_riskview.observed import FREE, OCCUPIED, UNKNOWN, ObservedSpace, traverse_segments


def cells_on_segment_reference(grid, o, e):
    """Flat indices of the grid cells (cubes of side h about each vertex) that the segment o → e
    meets, ordered by entry parameter: a slab test against every cell."""
    lo = grid.points() - grid.spacing / 2
    hi = lo + grid.spacing
    d = e - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    idx = np.nonzero((tmin < tmax) & (tmax > 0) & (tmin < 1))[0]
    return list(idx[np.argsort(tmin[idx])])


GRID = GridSpec.from_bounds([-1.03, -2.01, -0.47], [4.0, 2.0, 1.5], 0.2)


@pytest.mark.parametrize("o", [[0.13, 0.07, 0.61], [-0.71, 1.33, 0.02]])
def test_traversal_matches_slab_reference(rng, o):
    # Generic origins: on an exact cell face the two methods may round to either side.
    o = np.array(o)
    E = o + rng.normal(size=(60, 3)) * 2.0
    ray, cell, last = traverse_segments(GRID, o, E)
    for r in range(len(E)):
        mine = cell[ray == r]
        assert np.array_equal(mine[-1], GRID.world_to_index(E[r])) and last[ray == r][-1]
        assert last[ray == r].sum() == 1
        steps = np.abs(np.diff(mine, axis=0)).sum(axis=1)
        assert np.all(steps == 1)  # face-connected walk
        inside = GRID.contains_index(mine)
        assert list(GRID.flat(mine[inside])) == cells_on_segment_reference(GRID, o, E[r])


def carve_reference(grid, depth, cam, X_WC):
    free = np.zeros(grid.size, dtype=int)
    hit = np.zeros(grid.size, dtype=int)
    rays = cam.pixel_rays()
    o = X_WC[:3, 3]
    for v in range(cam.height):
        for u in range(cam.width):
            z = depth[v, u]
            if np.isnan(z) or z < cam.near:
                continue
            is_hit = z <= cam.far
            e = X_WC[:3, :3] @ (rays[v, u] * min(z, cam.far)) + o
            cells = cells_on_segment_reference(grid, o, e)
            end = grid.world_to_index(e)
            end_flat = grid.flat(end) if grid.contains_index(end) else -1
            for c in cells:
                if c == end_flat and is_hit:
                    hit[c] += 1
                else:
                    free[c] += 1
    return free.reshape(grid.shape), hit.reshape(grid.shape)


def test_integrate_matches_per_ray_reference(rng):
    cam = PinholeCamera.from_fov(16, 12, 1.0, near=0.1, far=3.0)
    X_WC = X_WC_from_pose(0.1, -0.05, 0.3, X_BC_from_mount([0.1, 0.0, 0.6], 0.1))
    depth = rng.uniform(0.5, 4.0, size=(12, 16))  # some beyond far: free to far, no hit
    depth[0, :3] = [0.0, np.nan, np.inf]
    depth[5, 5] = 0.05  # nearer than near: skipped
    obs = ObservedSpace(GRID)
    n = obs.integrate(depth, cam, X_WC)
    assert n == 16 * 12 - 3
    free, hit = carve_reference(GRID, depth, cam, X_WC)
    assert np.array_equal(obs.free_count, free) and np.array_equal(obs.hit_count, hit)
    st = obs.state
    assert np.array_equal(st == OCCUPIED, hit > 0)  # default: any hit is a surface
    majority = ObservedSpace(GRID, dataclasses.replace(obs.cfg, occupied_hit_fraction=0.5))
    majority.free_count, majority.hit_count = obs.free_count, obs.hit_count
    assert np.array_equal(majority.state == OCCUPIED, (hit > 0) & (hit >= free))
    assert np.array_equal(st == UNKNOWN, (hit == 0) & (free == 0))


def test_invalid_depth_changes_nothing_and_inf_is_free_to_far():
    cam = PinholeCamera.from_fov(4, 3, 1.0, near=0.1, far=2.0)
    X_WC = X_WC_from_pose(0.0, 0.0, 0.0, X_BC_from_mount([0.0, 0.0, 0.6]))
    obs = ObservedSpace(GRID)
    obs.integrate(np.where(np.eye(3, 4) > 0, 0.0, np.nan), cam, X_WC)
    assert obs.free_count.sum() == 0 and obs.hit_count.sum() == 0
    obs.integrate(np.full((3, 4), np.inf), cam, X_WC)
    assert obs.hit_count.sum() == 0
    # Cells along a pixel's ray up to ~far are free.
    for t in (0.5, 1.9):
        p = X_WC[:3, :3] @ (cam.pixel_rays()[1, 1] * t) + X_WC[:3, 3]
        assert obs.state[tuple(GRID.world_to_index(p))] == FREE


def test_column_rule_and_mark_free():
    g = GridSpec((0.0, 0.0, 0.0), 0.5, (2, 2, 4))  # z = 0, 0.5, 1.0, 1.5
    obs = ObservedSpace(g, RiskConfig(column_free_fraction=0.5))
    obs.free_count[0, 0, 1:3] = 1  # both body layers free
    obs.free_count[1, 0, 1] = 1  # half the body layers free
    obs.free_count[0, 1, 1] = 1
    obs.hit_count[0, 1, 2] = 1  # an occupied body layer
    obs.free_count[1, 1, 0] = 1  # only a layer below the body
    col = obs.column_state((0.4, 1.1))
    assert col.tolist() == [[FREE, OCCUPIED], [FREE, UNKNOWN]]
    strict = ObservedSpace(g, RiskConfig(column_free_fraction=1.0))
    strict.free_count[:] = obs.free_count
    assert strict.free_mask_2d((0.4, 1.1)).tolist() == [[True, False], [False, False]]
    obs.mark_free_box([0.4, 0.4, 0.0], [0.6, 0.6, 2.0])
    assert obs.column_state((0.4, 1.1))[1, 1] == FREE


def test_bad_inputs_raise():
    cam = PinholeCamera.from_fov(4, 3, 1.0)
    obs = ObservedSpace(GRID)
    with pytest.raises(InputError, match="depth image"):
        obs.integrate(np.ones((4, 3)), cam, np.eye(4))
    with pytest.raises(InputError, match="X_WC"):
        obs.integrate(np.ones((3, 4)), cam, np.full((4, 4), np.nan))
    with pytest.raises(InputError, match="3-D"):
        ObservedSpace(GridSpec((0.0, 0.0), 0.1, (3, 3)))


def test_stride_uses_every_other_pixel(rng):
    cam = PinholeCamera.from_fov(16, 12, 1.0, near=0.1, far=3.0)
    X_WC = X_WC_from_pose(0.1, -0.05, 0.3, X_BC_from_mount([0.1, 0.0, 0.6], 0.1))
    depth = rng.uniform(0.5, 2.5, size=(12, 16))
    sub = np.full_like(depth, np.nan)
    sub[::2, ::2] = depth[::2, ::2]
    a, b = ObservedSpace(GRID, RiskConfig(observe_stride=2)), ObservedSpace(GRID)
    assert a.integrate(depth, cam, X_WC) == 48 == b.integrate(sub, cam, X_WC)
    assert np.array_equal(a.free_count, b.free_count) and np.array_equal(a.hit_count, b.hit_count)
