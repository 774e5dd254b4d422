"""Compiled (numba) CPU kernels for the rasterizer's pair enumeration and compositing.

The rules are `render.py`'s (and `render_dense.py`'s contract): a (pixel, splat) pair counts
when dᵀΣ⁻¹d ≤ k² and α = min(max_alpha, o·exp(−½ dᵀΣ⁻¹d)) ≥ min_alpha; pairs are composited
front to back, w = α T, and a pixel stops once T has fallen below min_transmittance (the later
pairs add nothing). These kernels compute the same numbers as the torch ops in
`render.py`, fused into one pass per pixel (no per-pair temporaries), with float64 accumulators:

- `enumerate_row_pairs`: the candidate pairs of every splat's ellipse as `RowPairs`, each
  ellipse row's column interval sorted by image row with a counting sort (stable: the depth
  order survives inside each row, so inside each pixel); `pixel_pairs` groups them by pixel for
  the torch ops and the Fisher kernel;
- `composite_forward`: Σ w c, Σ w z, Σ w per pixel, walking each image row's intervals in depth
  order with the pixels' state in row buffers (a splat's features are read once per row it
  covers, no per-pair copy), and each composited pair's Gaussian value for the backward;
- `composite_backward`: the first-order gradient of a loss w.r.t. the splat features, walked
  as the forward walks (the 3DGS backward: ∂L/∂α from the weights after each pair, recovered
  from the pixel's total, which the forward's sums give; α from the forward's Gaussian values,
  so the exp is not evaluated twice), summed over each interval before it is added.
- `fisher_pairs`: the Fisher diagonal's per-pair chain rule (fisher.py), in one pass;
- `project_isotropic` / `project_isotropic_backward`: `render.project_gaussians`' EWA projection
  of isotropic splats and its first-order backward.

Only first-order: a backward that must itself be differentiated (create_graph) uses the torch ops.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from drake_riskview.threads import run_threaded

# Feature rows (render.FEAT_*): 0-1 mean2d (u, v) pixels, 2-4 conic (A, B, C), 5 opacity,
# 6-8 colour, 9 depth metres.


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_bounds(my, cyy, r2, H):
    """(v0, v1) the pixel rows of an ellipse of variance cyy around my (empty when v1 < v0)."""
    ry = math.sqrt(r2 * cyy)
    return max(math.ceil(my - ry), 0.0), min(math.floor(my + ry), H - 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ellipse_kernel(mean2d, cov_yy, conic, opac, H, ext2, min_alpha, slack, r2, rows):
    """Per splat: r2 [n], the squared radius its pairs are enumerated to, and rows [n, 2] its
    first and last pixel row (last < first when it reaches no pixel)."""
    for s in range(mean2d.shape[0]):
        o, A, C = float(opac[s]), float(conic[s, 0]), float(conic[s, 2])
        mx, my = float(mean2d[s, 0]), float(mean2d[s, 1])
        rows[s, 0], rows[s, 1] = 1, 0
        if not (o >= min_alpha and math.isfinite(mx) and math.isfinite(my) and A > 0.0 and C > 0.0):
            continue
        r2[s] = min(2.0 * math.log(max(o / min_alpha, 1.0)), ext2) * (1.0 + slack) + slack
        v0, v1 = _row_bounds(my, float(cov_yy[s]), r2[s], H)
        rows[s, 0], rows[s, 1] = int(v0), int(v1)


# Parts each compiled pass is split into, run on threads (threads.py). Fixed, so the results
# never depend on the machine: the backward passes sum per part, in order.
PIXEL_BANDS = 4


def _row_sets() -> list[np.ndarray]:
    """(b, PIXEL_BANDS) for each part b of the passes over image rows: the rows ≡ b mod
    PIXEL_BANDS (interleaved rows: neighbouring rows hold about as many pairs, so the parts
    balance)."""
    return [np.array([b, PIXEL_BANDS], np.int64) for b in range(PIXEL_BANDS)]


def _pixel_bands(offsets: np.ndarray) -> list[np.ndarray]:
    """[p0, p1) pixel ranges holding about equal numbers of pairs, one per part (the work of
    the compositing passes is per pair)."""
    cuts = np.searchsorted(offsets, np.linspace(0, offsets[-1], PIXEL_BANDS + 1)[1:-1])
    cuts = np.concatenate([[0], np.minimum(cuts, offsets.shape[0] - 1), [offsets.shape[0] - 1]])
    return [cuts[b : b + 2].astype(np.int64) for b in range(PIXEL_BANDS)]


def _part_sums(kernel, args: tuple, parts: list[np.ndarray], shape: tuple) -> np.ndarray:
    """Σ over the parts of kernel(*args, part, acc): each part accumulates into its own float64
    array of `shape` (no two threads write one), added in part order."""
    acc = np.zeros((len(parts),) + tuple(shape), np.float64)
    run_threaded(lambda b: kernel(*args, parts[b], acc[b]), list(range(len(parts))))
    return acc.sum(axis=0)


class RowPairs(NamedTuple):
    """Candidate pairs by image row, the layout the compositing kernels walk. Entry j of image
    row v (rows[v] <= j < rows[v + 1]; a row's entries in depth order) pairs the feature column
    col[j] with the pixels span[j, 0]..span[j, 1] of row v (none when span[j, 1] < span[j, 0]);
    those pairs are pair_start[j] + u − span[j, 0] in the per-pair arrays. So each pixel's pairs
    are in depth order, and a splat's features are read once per row it covers."""

    rows: np.ndarray  # [H + 1] int64
    col: np.ndarray  # [J] int64
    span: np.ndarray  # [J, 2] int64, pixel columns (u0, u1)
    pair_start: np.ndarray  # [J + 1] int64; pair_start[J] = M, the number of pairs
    W: int

    @property
    def num_pairs(self) -> int:
        return int(self.pair_start[-1])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _splat_spans(mean2d, conic, r2, rows, row_start, W, slack, splats, spans):
    """For the splats [splats[0], splats[1]) and each of their ellipse rows v (`_ellipse_kernel`):
    spans[row_start[s] + v − v0] = the row's exact column interval widened by slack (u1 < u0:
    the row misses the ellipse)."""
    for s in range(splats[0], splats[1]):
        v0, v1 = rows[s, 0], rows[s, 1]
        if v1 < v0:
            continue
        A, B, C = conic[s, 0], conic[s, 1], conic[s, 2]
        mx, my = mean2d[s, 0], mean2d[s, 1]
        inv_a = 1.0 / A
        b_a, width = B * inv_a, C - B * B * inv_a  # the centre's shift and the width per row
        for vi in range(v0, v1 + 1):
            dy, k = vi - my, row_start[s] + vi - v0
            disc = (r2[s] - width * dy * dy) * inv_a
            spans[k, 0], spans[k, 1] = 1, 0
            if disc < 0.0:
                continue
            half, centre = math.sqrt(disc) + slack, mx - b_a * dy
            spans[k, 0] = int(max(math.ceil(centre - half), 0.0))
            spans[k, 1] = int(min(math.floor(centre + half), W - 1.0))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sort_by_row(rows, row_start, spans, H, first, col, span, pair_start):
    """Counting sort of the splats' ellipse rows by image row, splat (= depth) order kept inside
    each: first [H + 1] the rows' first entries, col/span/pair_start the `RowPairs` entries."""
    counts = np.zeros(H + 1, np.int64)
    for s in range(rows.shape[0]):
        if rows[s, 1] >= rows[s, 0]:
            counts[rows[s, 0]] += 1
            counts[rows[s, 1] + 1] -= 1
    live = 0
    for v in range(H):
        live += counts[v]
        first[v + 1] = first[v] + live
    cursor = first[:H].copy()
    for s in range(rows.shape[0]):
        for vi in range(rows[s, 0], rows[s, 1] + 1):
            j, k = cursor[vi], row_start[s] + vi - rows[s, 0]
            col[j], span[j, 0], span[j, 1] = s, spans[k, 0], spans[k, 1]
            cursor[vi] += 1
    pair_start[0] = 0
    for j in range(col.shape[0]):
        pair_start[j + 1] = pair_start[j] + max(span[j, 1] - span[j, 0] + 1, 0)


def _splat_parts(n: int) -> list[np.ndarray]:
    """[s0, s1) splat ranges, one per part."""
    cuts = np.linspace(0, n, PIXEL_BANDS + 1).astype(np.int64)
    return [cuts[b : b + 2] for b in range(PIXEL_BANDS)]


def enumerate_row_pairs(
    mean2d: np.ndarray,  # [n, 2] pixels (u, v), in depth order
    cov_yy: np.ndarray,  # [n] pixels², Σ2D's yy entry
    conic: np.ndarray,  # [n, 3] (A, B, C) of Σ2D⁻¹
    opac: np.ndarray,  # [n] opacity
    H: int, W: int, sigma_extent: float, min_alpha: float, slack: float,
) -> RowPairs:
    """The candidate pairs as `RowPairs` (col = the splat row): a superset of the rule-passing
    pairs (the exact column interval of each ellipse row, plus `slack`), in depth order in each
    image row. The spans are computed on threads, per set of splats."""
    mean2d, conic = np.ascontiguousarray(mean2d), np.ascontiguousarray(conic)
    n = mean2d.shape[0]
    r2, rows = np.zeros(n), np.empty((n, 2), np.int64)
    _ellipse_kernel(mean2d, np.ascontiguousarray(cov_yy), conic, np.ascontiguousarray(opac), int(H),
                    float(sigma_extent) ** 2, float(min_alpha), float(slack), r2, rows)
    row_start = np.zeros(n + 1, np.int64)
    np.cumsum(np.maximum(rows[:, 1] - rows[:, 0] + 1, 0), out=row_start[1:])
    J = int(row_start[n])
    spans = np.empty((J, 2), np.int64)
    run_threaded(lambda splats: _splat_spans(mean2d, conic, r2, rows, row_start, int(W), float(slack),
                                             splats, spans), _splat_parts(n))
    first, col = np.zeros(int(H) + 1, np.int64), np.empty(J, np.int64)
    span, pair_start = np.empty((J, 2), np.int64), np.empty(J + 1, np.int64)
    _sort_by_row(rows, row_start, spans, int(H), first, col, span, pair_start)
    return RowPairs(first, col, span, pair_start, int(W))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _count_pixels(first, span, W, part, counts):
    """counts[pix] = the pairs of each pixel of the image rows ≡ part[0] mod part[1]."""
    for vi in range(part[0], first.shape[0] - 1, part[1]):
        for j in range(first[vi], first[vi + 1]):
            for ui in range(span[j, 0], span[j, 1] + 1):
                counts[vi * W + ui] += 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fill_pixels(first, col, span, W, offsets, part, sid):
    """sid[offsets[pix] + k] = the column of pixel pix's k-th pair (the rows of `part`)."""
    cursor = np.empty(W, np.int64)
    for vi in range(part[0], first.shape[0] - 1, part[1]):
        cursor[:] = offsets[vi * W : (vi + 1) * W]
        for j in range(first[vi], first[vi + 1]):
            for ui in range(span[j, 0], span[j, 1] + 1):
                sid[cursor[ui]] = col[j]
                cursor[ui] += 1


def pixel_pairs(rp: RowPairs) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [H·W + 1], sid [M]) int64: the same pairs grouped by pixel, pixel p's are
    sid[offsets[p]:offsets[p+1]] in depth order (what the torch ops and the Fisher kernel read)."""
    H, W = rp.rows.shape[0] - 1, rp.W
    counts, parts = np.zeros(H * W, np.int64), _row_sets()
    run_threaded(lambda part: _count_pixels(rp.rows, rp.span, W, part, counts), parts)
    offsets = np.zeros(H * W + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    sid = np.empty(offsets[-1], np.int64)
    run_threaded(lambda part: _fill_pixels(rp.rows, rp.col, rp.span, W, offsets, part, sid), parts)
    return offsets, sid


def per_pair_rows(offsets: np.ndarray, W: int) -> RowPairs:
    """Pixel-grouped pairs (offsets [H·W + 1]) as `RowPairs` whose feature columns are the pairs
    themselves (features gathered per pair, in pixel order): one entry, one pixel, per pair."""
    M, P = int(offsets[-1]), offsets.shape[0] - 1
    u = np.repeat(np.arange(P, dtype=np.int64), np.diff(offsets)) % int(W)
    arange = np.arange(M + 1, dtype=np.int64)
    return RowPairs(np.ascontiguousarray(offsets[:: int(W)]), arange[:M], np.stack([u, u], 1), arange,
                    int(W))


def _pair_constants(fs: np.ndarray, W: int, P: int, sigma_extent: float, min_alpha: float,
                    max_alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """(rc [4] = (½, k², min_alpha, max_alpha), coords [max(W, H)] = 0, 1, 2, ...) in the dtype of
    the features fs, so `_pair` computes a pair in that precision (a float32 map's exp is float32,
    as torch's is) while the sums over pairs stay float64."""
    rc = np.array([0.5, float(sigma_extent) ** 2, min_alpha, max_alpha], fs.dtype)
    return rc, np.arange(max(int(W), P // max(int(W), 1)), dtype=fs.dtype)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pair_at(dx, dy, A, B, C, o, rc):
    """(α, g, live) of a pair at pixel offset (dx, dy) from a splat of conic (A, B, C) and opacity
    o; α = 0 when the pair fails a rule. In the features' precision (`_pair_constants`), the
    torch ops' order of operations."""
    cross = B * dx * dy
    maha = A * dx * dx + (cross + cross) + C * dy * dy
    g = math.exp(-(rc[0] * maha))
    raw = o * g
    alpha = min(raw, rc[3])
    if maha > rc[1] or alpha < rc[2]:
        return 0.0, g, False
    return alpha, g, raw <= rc[3]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pair(fs, s, u, v, rc):
    """(α, g, dx, dy, live) of splat row s at pixel (u, v) (`_pair_at`)."""
    dx, dy = u - fs[s, 0], v - fs[s, 1]
    alpha, g, live = _pair_at(dx, dy, fs[s, 2], fs[s, 3], fs[s, 4], fs[s, 5], rc)
    return alpha, g, dx, dy, live


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _alpha(o, gauss, rc):
    """(α, live) of a pair of a splat of opacity o from its rule-checked Gaussian value (0: it
    fails)."""
    raw = o * gauss
    return min(raw, rc[3]), gauss > 0.0 and raw <= rc[3]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _forward_kernel(fs, first, col, span, pair_start, W, rc, xy, min_t, part, out, gs):
    """`composite_forward` over the image rows ≡ part[0] mod part[1]. A row's entries are walked
    in depth order and each pixel's state (T, Σ w c, Σ w z, Σ w) is kept in row buffers, so every
    pixel composites its pairs in the same order and with the same operations as a pass per
    pixel would; a stopped pixel (T < min_t) skips the later ones."""
    T, c0, c1, c2, z, acc = np.empty(W), np.empty(W), np.empty(W), np.empty(W), np.empty(W), np.empty(W)
    for vi in range(part[0], first.shape[0] - 1, part[1]):
        v = xy[vi]
        T[:], c0[:], c1[:], c2[:], z[:], acc[:] = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for j in range(first[vi], first[vi + 1]):
            s, u0 = col[j], span[j, 0]
            mx, dy, A, B, C, o = fs[s, 0], v - fs[s, 1], fs[s, 2], fs[s, 3], fs[s, 4], fs[s, 5]
            r, gr, b, d = fs[s, 6], fs[s, 7], fs[s, 8], fs[s, 9]
            base = pair_start[j] - u0
            for ui in range(u0, span[j, 1] + 1):
                t = T[ui]
                if t < min_t:
                    continue
                alpha, gauss = _pair_at(xy[ui] - mx, dy, A, B, C, o, rc)[:2]
                gs[base + ui] = gauss if alpha > 0.0 else 0.0
                w = alpha * t
                c0[ui] += w * r
                c1[ui] += w * gr
                c2[ui] += w * b
                z[ui] += w * d
                acc[ui] += w
                T[ui] = t * (1.0 - alpha)
        p = vi * W
        out[0, p : p + W], out[1, p : p + W], out[2, p : p + W] = c0, c1, c2
        out[3, p : p + W], out[4, p : p + W] = z, acc


def composite_forward(
    feats: np.ndarray,  # [FEAT_DIM, n] features of each column RowPairs.col names
    pairs: RowPairs,  # the candidate pairs (`enumerate_row_pairs` / `per_pair_rows`)
    sigma_extent: float, min_alpha: float, max_alpha: float, min_transmittance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(sums [5, P] float64, gauss [M] the dtype of feats): per pixel Σ w c (3 rows), Σ w z
    (metres), Σ w (the caller casts them to its dtype); per pair exp(−½ dᵀΣ⁻¹d), 0 where the pair
    fails a rule, unset after its pixel stops. `composite_backward` takes both."""
    fs, W = np.ascontiguousarray(feats.T), pairs.W
    P = (pairs.rows.shape[0] - 1) * W
    out, gauss = np.empty((5, P), np.float64), np.empty(pairs.num_pairs, fs.dtype)
    args = (fs, *pairs[:4], W, *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha),
            float(min_transmittance))
    run_threaded(lambda part: _forward_kernel(*args, part, out, gauss), _row_sets())
    return out, gauss


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward_kernel(fs, first, col, span, pair_start, G, out, gs, W, rc, xy, min_t, part, g):
    """g [n, FEAT_DIM] float64 += ∂L/∂(features) over the pairs of the image rows ≡ part[0] mod
    part[1], walked as the forward walks them. ∂L/∂α of a pair needs the sum of w ∂L/∂w over the
    later pairs: the pixel's total Σ w ∂L/∂w = Σ_c out_c G_c (the forward's sums against the
    output gradient) minus the running sum over the pairs so far. α and live come from the
    forward's Gaussian values gs [M], so α and T are the forward's, bit for bit. An entry's
    gradient is summed over its pixels before it is added to its column's row of g."""
    T, done, total = np.empty(W), np.empty(W), np.empty(W)  # per pixel of the row
    for vi in range(part[0], first.shape[0] - 1, part[1]):
        v, row = xy[vi], vi * W
        for ui in range(W):
            p = row + ui
            T[ui], done[ui] = 1.0, 0.0
            total[ui] = out[4, p] * G[4, p] + out[0, p] * G[0, p] + out[1, p] * G[1, p] + out[2, p] * G[2, p] + out[3, p] * G[3, p]
        for j in range(first[vi], first[vi + 1]):
            s, u0 = col[j], span[j, 0]
            mx, dy, A, B, C, o = fs[s, 0], v - fs[s, 1], fs[s, 2], fs[s, 3], fs[s, 4], fs[s, 5]
            r, gr, b, d = fs[s, 6], fs[s, 7], fs[s, 8], fs[s, 9]
            base = pair_start[j] - u0
            a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = 0.0
            for ui in range(u0, span[j, 1] + 1):
                t = T[ui]
                if t < min_t:
                    continue
                p = row + ui
                gauss = gs[base + ui]
                alpha, live = _alpha(o, gauss, rc)
                G0, G1, G2, G3 = G[0, p], G[1, p], G[2, p], G[3, p]
                f = r * G0 + gr * G1 + b * G2 + d * G3 + G[4, p]
                w = alpha * t
                dn = done[ui] + w * f
                done[ui] = dn
                a6 += w * G0
                a7 += w * G1
                a8 += w * G2
                a9 += w * G3
                if live:
                    dx = xy[ui] - mx
                    g_alpha = t * f - (total[ui] - dn) / (1.0 - alpha)
                    g_maha = -0.5 * g_alpha * alpha
                    a0 -= 2.0 * g_maha * (A * dx + B * dy)
                    a1 -= 2.0 * g_maha * (B * dx + C * dy)
                    a2 += g_maha * dx * dx
                    a3 += 2.0 * g_maha * dx * dy
                    a4 += g_maha * dy * dy
                    a5 += g_alpha * gauss
                T[ui] = t * (1.0 - alpha)
            g[s, 0] += a0
            g[s, 1] += a1
            g[s, 2] += a2
            g[s, 3] += a3
            g[s, 4] += a4
            g[s, 5] += a5
            g[s, 6] += a6
            g[s, 7] += a7
            g[s, 8] += a8
            g[s, 9] += a9


def composite_backward(
    feats: np.ndarray,  # [FEAT_DIM, n] features of each column RowPairs.col names
    pairs: RowPairs,
    g_out: np.ndarray,  # [5, P] ∂L/∂(the outputs of composite_forward)
    forward: tuple,  # composite_forward's (sums, gauss) for these feats and pairs
    sigma_extent: float, min_alpha: float, max_alpha: float, min_transmittance: float,
) -> np.ndarray:
    """[FEAT_DIM, n] ∂L/∂feats summed over each column's pairs (float64 sums per part, added in
    part order), the dtype of feats. With `per_pair_rows` and per-pair feats, the gradient of
    every pair. The rules are the forward's (its Gaussian values already apply sigma_extent and
    min_alpha)."""
    (sums, gauss), fs, W = forward, np.ascontiguousarray(feats.T), pairs.W
    P = (pairs.rows.shape[0] - 1) * W
    args = (fs, *pairs[:4], np.ascontiguousarray(g_out), sums, gauss, W,
            *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha), float(min_transmittance))
    g = _part_sums(_backward_kernel, args, _row_sets(), (feats.shape[1], feats.shape[0]))
    return np.ascontiguousarray(g.T.astype(feats.dtype))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _channel_dl_dw(fs, s, c, bg):
    """∂(output channel c)/∂w of a pair of splat row s: colour minus background (c < 3), depth."""
    return fs[s, 6 + c] - bg[c] if c < 3 else fs[s, 9]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fisher_kernel(fs, sid, offsets, W, rc, xy, min_t, bg, cw, jac, want, pixels, Hd):
    """Hd [n, nθ + 4] float64 += Σ_pixels Σ_c cw[c] (∂out_c/∂θ)² per splat row over the pixels
    [pixels[0], pixels[1]), θ = the columns of jac [n, 6, nθ] (∂(u, v, A, B, C, z)/∂θ), then
    opacity and the 3 colours. A pair's gradient in channel c is ∂α-term g_maha_c · E + (depth
    channel) w · ∂z/∂θ, where E = Σ_a ∂maha/∂q_a · ∂q_a/∂θ is the same for every channel.
    Rows s with want[s] false composite (they occlude) but get no Fisher (their jac is unread);
    a pixel without a wanted pair is skipped."""
    n_theta = jac.shape[2]
    p0, p1 = pixels[0], pixels[1]
    most = int(np.max(offsets[p0 + 1 : p1 + 1] - offsets[p0:p1])) if p1 > p0 else 0
    keep = np.empty((most, 6))  # α, g, dx, dy, T, live
    total, done, E, row = np.empty(4), np.empty(4), np.empty(n_theta), np.empty(n_theta + 4)
    for p in range(p0, p1):
        u, v = xy[p % W], xy[p // W]
        T, first, last = 1.0, offsets[p], offsets[p + 1]
        wanted = False
        for i in range(first, last):
            if want[sid[i]]:
                wanted = True
                break
        if not wanted:  # no wanted splat here: nothing to add (its pairs are skipped unread)
            continue
        total[:] = 0.0
        for i in range(first, last):
            alpha, gauss, dx, dy, live = _pair(fs, sid[i], u, v, rc)
            j = i - first
            keep[j, 0], keep[j, 1], keep[j, 2] = alpha, gauss, dx
            keep[j, 3], keep[j, 4], keep[j, 5] = dy, T, 1.0 if live else 0.0
            for c in range(4):
                total[c] += alpha * T * _channel_dl_dw(fs, sid[i], c, bg)
            T *= 1.0 - alpha
            if T < min_t:
                last = i + 1  # the pixel stops here: the later pairs add nothing
                break
        done[:] = 0.0
        for i in range(first, last):
            s, j = sid[i], i - first
            alpha, gauss, dx, dy, T = keep[j, 0], keep[j, 1], keep[j, 2], keep[j, 3], keep[j, 4]
            w = alpha * T
            if not want[s]:
                for c in range(4):
                    done[c] += w * _channel_dl_dw(fs, s, c, bg)
                continue
            # ∂maha/∂(u, v, A, B, C) chained to θ (g_maha multiplies it per channel).
            e0 = -2.0 * (fs[s, 2] * dx + fs[s, 3] * dy)
            e1 = -2.0 * (fs[s, 3] * dx + fs[s, 4] * dy)
            for t in range(n_theta):
                E[t] = (e0 * jac[s, 0, t] + e1 * jac[s, 1, t] + dx * dx * jac[s, 2, t]
                        + 2.0 * dx * dy * jac[s, 3, t] + dy * dy * jac[s, 4, t])
            row[:] = 0.0
            for c in range(4):
                f = _channel_dl_dw(fs, s, c, bg)
                done[c] += w * f
                if cw[c] == 0.0:
                    continue
                g_alpha = T * f - (total[c] - done[c]) / (1.0 - alpha) if keep[j, 5] > 0.0 else 0.0
                g_maha = -0.5 * g_alpha * alpha
                for t in range(n_theta):
                    d = g_maha * E[t] + (w * jac[s, 5, t] if c == 3 else 0.0)
                    row[t] += cw[c] * d * d
                row[n_theta] += cw[c] * (g_alpha * gauss) ** 2
                if c < 3:
                    row[n_theta + 1 + c] += cw[c] * w * w
            for t in range(n_theta + 4):
                Hd[s, t] += row[t]


def fisher_pairs(
    feats: np.ndarray,  # [FEAT_DIM, n] features of each projected splat
    sid: np.ndarray,  # [M] int64, the splat row of each pair, pairs grouped by pixel
    offsets: np.ndarray,  # [P + 1] int64
    jac: np.ndarray,  # [n, 6, nθ] ∂(mean2d, conic, depth)/∂θ per splat
    background: np.ndarray,  # [3] RGB the image composites over
    channel_weights: np.ndarray,  # [4] weights of R, G, B and depth
    W: int, sigma_extent: float, min_alpha: float, max_alpha: float, min_transmittance: float,
    want: np.ndarray | None = None,  # [n] bool, the rows whose Fisher is wanted; None = all
) -> np.ndarray:
    """[n, nθ + 4] float64 Fisher diagonal Σ_pixels Σ_c w_c (∂out_pc/∂q)² per splat: for the nθ
    parameters of jac (chained through the projection), the opacity and the 3 colours (summed
    per pixel band, added in band order). Rows outside `want` are 0 (they still occlude: the
    wanted rows' values are those of the full pass, bit for bit)."""
    fs, P = np.ascontiguousarray(feats.T), offsets.shape[0] - 1
    want = np.ones(fs.shape[0], np.bool_) if want is None else np.ascontiguousarray(want, np.bool_)
    args = (fs, sid, offsets, int(W), *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha),
            float(min_transmittance), np.asarray(background, np.float64),
            np.asarray(channel_weights, np.float64), np.ascontiguousarray(jac), want)
    return _part_sums(_fisher_kernel, args, _pixel_bands(offsets), (feats.shape[1], jac.shape[2] + 4))


# ------------------------------------------------------------------------------------------------
# EWA projection of isotropic splats (render.project_gaussians' closed form, first order)
# ------------------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clamped(x, z, lim_neg, lim_pos):
    """(z · clamp(x/z, −lim_neg, lim_pos), clamped?) as `render_dense.clamp_to_view`."""
    r = x / z
    if r < -lim_neg:
        return -lim_neg * z, True
    if r > lim_pos:
        return lim_pos * z, True
    return x, False


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _iso_terms(x, y, z, M, cam):
    """The projection's terms at the camera-frame point (x, y, z): J = [[a, 0, b], [0, c, d]] at
    the view-clamped point, the rows m0, m1 of J M and q = (J M Jᵀ)_{00, 01, 11};
    -> (a, b, c, d, xc, x clamped?, yc, y clamped?, m0, m1, q00, q01, q11)."""
    fx, fy = cam[0], cam[1]
    xc, x_clamped = _clamped(x, z, cam[4], cam[5])
    yc, y_clamped = _clamped(y, z, cam[6], cam[7])
    a, c = fx / z, fy / z
    b, d = -fx * xc / (z * z), -fy * yc / (z * z)
    m0 = (a * M[0, 0] + b * M[2, 0], a * M[0, 1] + b * M[2, 1], a * M[0, 2] + b * M[2, 2])
    m1 = (c * M[1, 0] + d * M[2, 0], c * M[1, 1] + d * M[2, 1], c * M[1, 2] + d * M[2, 2])
    q00, q01, q11 = m0[0] * a + m0[2] * b, m0[1] * c + m0[2] * d, m1[1] * c + m1[2] * d
    return a, b, c, d, xc, x_clamped, yc, y_clamped, m0, m1, q00, q01, q11


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _cov2d(q00, q01, q11, s2, eps2d):
    """(Σxx, Σxy, Σyy, det Σ) of Σ = s² (J M Jᵀ) + eps I from q = (J M Jᵀ)_{00, 01, 11}."""
    sxx, sxy, syy = s2 * q00 + eps2d, s2 * q01, s2 * q11 + eps2d
    return sxx, sxy, syy, sxx * syy - sxy * sxy


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _project_iso_kernel(p_C, s, M, cam, mean2d, cov2d, conic):
    """Per splat: Σ = s² J M Jᵀ + eps I (`_iso_terms`), its inverse, and the projected mean."""
    for i in range(p_C.shape[0]):
        x, y, z = p_C[i, 0], p_C[i, 1], p_C[i, 2]
        a, _, c, _, _, _, _, _, _, _, q00, q01, q11 = _iso_terms(x, y, z, M, cam)
        s2 = s[i] * s[i]
        sxx, sxy, syy, det = _cov2d(q00, q01, q11, s2, cam[8])
        mean2d[i, 0], mean2d[i, 1] = a * x + cam[2], c * y + cam[3]
        cov2d[i, 0], cov2d[i, 1], cov2d[i, 2] = sxx, sxy, syy
        conic[i, 0], conic[i, 1], conic[i, 2] = syy / det, -sxy / det, sxx / det


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _project_iso_backward_kernel(p_C, s, M, cam, g_mean2d, g_conic, g_p, g_s):
    """g_p [n, 3] = ∂L/∂p_C and g_s [n] = ∂L/∂s of `_project_iso_kernel`'s mean2d and conic
    (cov2d carries no gradient: the pairs' enumeration reads it detached; the depth z is p_C's
    own column, differentiated by the caller)."""
    fx, fy = cam[0], cam[1]
    for i in range(p_C.shape[0]):
        x, y, z = p_C[i, 0], p_C[i, 1], p_C[i, 2]
        a, b, c, d, xc, x_clamped, yc, y_clamped, m0, m1, q00, q01, q11 = _iso_terms(x, y, z, M, cam)
        s2 = s[i] * s[i]
        sxx, sxy, syy, det = _cov2d(q00, q01, q11, s2, cam[8])
        A, B, C = syy / det, -sxy / det, sxx / det
        gA, gB, gC = g_conic[i, 0], 0.5 * g_conic[i, 1], g_conic[i, 2]
        # ∂L/∂Σ = −Q G Q with Q = Σ⁻¹ and G the conic's gradient as a symmetric matrix.
        t00, t01, t10, t11 = A * gA + B * gB, A * gB + B * gC, B * gA + C * gB, B * gB + C * gC
        G00, G01 = -(t00 * A + t01 * B), -(t00 * B + t01 * C)
        G10, G11 = -(t10 * A + t11 * B), -(t10 * B + t11 * C)
        Gs01 = 0.5 * (G01 + G10)
        g_s[i] = 2.0 * s[i] * (G00 * q00 + 2.0 * Gs01 * q01 + G11 * q11)
        # ∂L/∂J = 2 s² G J M (G symmetric, M = R Rᵀ symmetric); J's free entries a, b, c, d.
        g_a = 2.0 * s2 * (G00 * m0[0] + Gs01 * m1[0])
        g_b = 2.0 * s2 * (G00 * m0[2] + Gs01 * m1[2])
        g_c = 2.0 * s2 * (Gs01 * m0[1] + G11 * m1[1])
        g_d = 2.0 * s2 * (Gs01 * m0[2] + G11 * m1[2])
        gu, gv = g_mean2d[i, 0], g_mean2d[i, 1]
        iz = 1.0 / z
        g_xc, g_yc = -g_b * fx * iz * iz, -g_d * fy * iz * iz
        gz = -(g_a + gu * x) * fx * iz * iz - (g_c + gv * y) * fy * iz * iz
        gz += 2.0 * (g_b * fx * xc + g_d * fy * yc) * iz * iz * iz
        gx, gy = gu * fx * iz, gv * fy * iz
        if x_clamped:
            gz += g_xc * xc * iz  # xc = z · (the limit)
        else:
            gx += g_xc
        if y_clamped:
            gz += g_yc * yc * iz
        else:
            gy += g_yc
        g_p[i, 0], g_p[i, 1], g_p[i, 2] = gx, gy, gz


def project_isotropic(p_C: np.ndarray, s: np.ndarray, M: np.ndarray, cam: np.ndarray):
    """(mean2d [n, 2], cov2d [n, 3], conic [n, 3]) of isotropic splats at camera-frame points
    p_C [n, 3] metres (in front of the near plane) with std s [n] metres; M [3, 3] = R_CW R_CWᵀ;
    cam [9] = (fx, fy, cx, cy, the four view-clamp limits, eps2d)."""
    n = p_C.shape[0]
    mean2d, cov2d, conic = (np.empty((n, k), p_C.dtype) for k in (2, 3, 3))
    _project_iso_kernel(p_C, s, M, cam, mean2d, cov2d, conic)
    return mean2d, cov2d, conic


def project_isotropic_backward(p_C, s, M, cam, g_mean2d, g_conic):
    """(∂L/∂p_C [n, 3], ∂L/∂s [n]) of `project_isotropic` from the gradients of its mean2d
    [n, 2] and conic [n, 3]."""
    g_p, g_s = np.empty_like(p_C), np.empty_like(s)
    _project_iso_backward_kernel(p_C, s, M, cam, np.ascontiguousarray(g_mean2d),
                                 np.ascontiguousarray(g_conic), g_p, g_s)
    return g_p, g_s
