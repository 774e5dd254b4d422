"""EIG score and graph-distance proximity weights against independent references."""

import heapq
import math

import numpy as np
import pytest
import torch

from drake_riskview.eig import AGSLAM, FISHERRF, eig, graph_distances, proximity_weights
from drake_riskview.errors import InputError
from drake_riskview.grid import GridSpec


def brute_dijkstra(free, h, src):
    """Independent reference: textbook heap Dijkstra, 8-connected, no corner cutting."""
    nx, ny = free.shape
    dist = np.full(free.shape, np.inf)
    dist[src] = 0.0
    pq = [(0.0, src)]
    while pq:
        d, (i, j) = heapq.heappop(pq)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di, dj) == (0, 0) or not (0 <= a < nx and 0 <= b < ny) or not free[a, b]:
                    continue
                if di and dj and not (free[i + di, j] and free[i, j + dj]):
                    continue
                nd = d + h * math.hypot(di, dj)
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    heapq.heappush(pq, (nd, (a, b)))
    return dist


@pytest.fixture
def walled():
    grid = GridSpec((0.0, 0.0), 0.1, (40, 30))
    free = np.ones(grid.shape, bool)
    free[20, :25] = False  # a wall at x = 2.0 m from y = 0 to 2.4 m, open above
    return grid, free


def test_graph_distance_matches_brute_force_and_exceeds_euclid_behind_wall(walled, rng):
    grid, free = walled
    p_cam = np.array([1.0, 1.0])
    ref = brute_dijkstra(free, grid.spacing, (10, 10))
    # Splats at free cell centres (zero snap offset): d_g must equal the reference exactly.
    cells = np.argwhere(free)[rng.choice(int(free.sum()), 200, replace=False)]
    means = np.concatenate([grid.index_to_world(cells), np.full((200, 1), 0.7)], 1)
    d, ok = graph_distances(grid, free, p_cam, means)
    assert ok.all()
    np.testing.assert_allclose(d, ref[cells[:, 0], cells[:, 1]], rtol=0, atol=1e-9)
    # Behind the wall the graph distance is much longer than the straight line.
    behind = np.array([[3.0, 1.0, 0.5]])
    d_b, _ = graph_distances(grid, free, p_cam, behind)
    assert d_b[0] > 1.5 * np.linalg.norm(behind[0, :2] - p_cam)
    # Free line of sight along an axis: exact metric length.
    d_a, _ = graph_distances(grid, free, p_cam, np.array([[1.0, 2.0, 0.0]]))
    assert d_a[0] == pytest.approx(1.0, abs=1e-9)


def test_splat_on_wall_snaps_to_nearest_free_cell(walled):
    grid, free = walled
    d, ok = graph_distances(grid, free, [1.0, 1.0], np.array([[2.0, 1.0, 0.5], [2.02, 1.0, 0.5]]))
    ref = brute_dijkstra(free, grid.spacing, (10, 10))
    # (2.0, 1.0) is a wall cell; its nearest free cell is (1.9, 1.0) or (2.1, 1.0) (EDT tie):
    # either way d_g = that cell's graph distance + 0.1 m.
    cands = {ref[19, 10] + 0.1, ref[21, 10] + 0.1}
    assert ok[0] and min(abs(d[0] - c) for c in cands) < 1e-9


def test_unreachable_fallbacks():
    grid = GridSpec((0.0, 0.0), 0.1, (30, 30))
    free = np.ones(grid.shape, bool)
    free[14:20, 14:20] = False
    free[16:18, 16:18] = True  # an enclosed free pocket
    p_cam = np.array([0.5, 0.5])
    pocket = np.array([[1.65, 1.65, 0.3]])
    d_e, ok = graph_distances(grid, free, p_cam, pocket, unreachable_distance=-1.0)
    assert not ok[0] and d_e[0] == pytest.approx(np.linalg.norm(pocket[0, :2] - p_cam))
    d_c, _ = graph_distances(grid, free, p_cam, pocket, unreachable_distance=7.0)
    assert d_c[0] == 7.0
    v = proximity_weights(grid, free, p_cam, pocket, 2.0, 0.5, unreachable_distance=math.inf)
    assert v[0] == 0.0
    outside = proximity_weights(grid, free, p_cam, np.array([[50.0, 50.0, 0.0]]), 1.0, 0.5)
    assert outside[0] == pytest.approx(math.exp(-0.5 * np.linalg.norm([49.5, 49.5])))


def test_weights_formula_and_degenerate_inputs(walled):
    grid, free = walled
    means = np.array([[1.0, 2.0, 0.0], [1.0, 1.0, 0.0]])
    v = proximity_weights(grid, free, [1.0, 1.0], means, 3.0, 0.7)
    np.testing.assert_allclose(v, [3.0 * math.exp(-0.7), 3.0])
    assert proximity_weights(grid, free, [1.0, 1.0], np.zeros((0, 3)), 1.0, 1.0).shape == (0,)
    none_free = np.zeros(grid.shape, bool)
    v0 = proximity_weights(grid, none_free, [1.0, 1.0], means, 1.0, 1.0)
    assert np.all(np.isfinite(v0))
    with pytest.raises(InputError, match="2-D"):
        proximity_weights(GridSpec((0, 0, 0), 0.1, (3, 3, 3)), np.ones((3, 3, 3), bool), [0, 0], means, 1, 1)
    with pytest.raises(InputError, match="bool"):
        proximity_weights(grid, free.astype(int), [1, 1], means, 1, 1)


def _random_H(n, rng, dtype=torch.float64):
    return {
        "means": torch.as_tensor(rng.random((n, 3)), dtype=dtype),
        "opacities": torch.as_tensor(rng.random((n, 1)), dtype=dtype),
    }


def test_eig_closed_form_mask_presets(rng):
    n = 50
    H, P = _random_H(n, rng), _random_H(n, rng)
    w = rng.random(n)
    mask = rng.random(n) < 0.5
    for pre in (FISHERRF, AGSLAM):
        lc = 0.3
        got = float(eig(H, P, w, lc, pre.lambda_p, mask))
        ref = 0.0
        for k in H:
            h, p = H[k].numpy(), P[k].numpy()
            ref += ((w[:, None] * h + lc) / (p + pre.lambda_p))[mask].sum()
        assert got == pytest.approx(ref, rel=1e-12)
    assert FISHERRF.lambda_p == 1e-6 and AGSLAM.lambda_p == 0.1
    # Missing prior = zeros; empty mask = 0; zero weights leave only the λ_c terms.
    assert float(eig(H, None, w, 0.0, 0.1)) == pytest.approx(10.0 * sum(float((torch.as_tensor(w)[:, None] * v).sum()) for v in H.values()))
    assert float(eig(H, P, w, 1.0, 0.1, np.zeros(n, bool))) == 0.0
    z = float(eig(H, P, np.zeros(n), 0.0, 0.1))
    assert z == 0.0 and math.isfinite(z)


def test_eig_rejects_bad_inputs(rng):
    H = _random_H(5, rng)
    with pytest.raises(InputError, match="lambda_p"):
        eig(H, None, None, 0.0, 0.0)
    with pytest.raises(InputError, match="weights"):
        eig(H, None, -np.ones(5), 0.0, 0.1)
    with pytest.raises(InputError, match="mask"):
        eig(H, None, None, 0.0, 0.1, np.ones(4, bool))
    with pytest.raises(InputError, match="H_prior"):
        eig(H, {"means": torch.zeros(4, 3)}, None, 0.0, 0.1)
