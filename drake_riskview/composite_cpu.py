"""Compiled (numba) CPU kernels for the rasterizer's pair enumeration and compositing.

The rules are `render.py`'s (and `render_dense.py`'s contract): a (pixel, splat) pair counts
when dᵀΣ⁻¹d ≤ k² and α = min(max_alpha, o·exp(−½ dᵀΣ⁻¹d)) ≥ min_alpha; pairs are composited
front to back, w = α T, and a pixel stops once T has fallen below min_transmittance (the later
pairs add nothing). These kernels compute the same numbers as the torch ops in
`render.py`, fused into one pass per pixel (no per-pair temporaries), with float64 accumulators:

- `enumerate_pairs`: the candidate pairs of every splat's ellipse as a counting sort by pixel
  (stable: the depth order survives inside each pixel);
- `composite_forward`: Σ w c, Σ w z, Σ w per pixel, reading each pair's splat features through
  its splat row (no per-pair copy), and each composited pair's Gaussian value for the backward;
- `composite_backward`: the first-order gradient of a loss w.r.t. the splat features, summed
  over each splat's pairs, in one pass per pixel (the 3DGS backward: ∂L/∂α from the weights
  after each pair, recovered from the pixel's total, which the forward's sums give; α from the
  forward's Gaussian values, so the exp is not evaluated twice).
- `fisher_pairs`: the Fisher diagonal's per-pair chain rule (fisher.py), in one pass;
- `project_isotropic` / `project_isotropic_backward`: `render.project_gaussians`' EWA projection
  of isotropic splats and its first-order backward.

Only first-order: a backward that must itself be differentiated (create_graph) uses the torch ops.
"""

from __future__ import annotations

import math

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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _count_pairs(mean2d, conic, r2, rows, row_start, W, slack, part, counts, spans):
    """Counting pass over the ellipse rows (`_ellipse_kernel`) of the set part = (b, n), the rows
    ≡ b mod n: each row's exact column interval, widened by slack, goes to spans[row_start[s] +
    v − v0] = (u0, u1) (empty when u1 < u0), and counts[pix] += 1 for each of its pixels."""
    b, n = part[0], part[1]
    for s in range(mean2d.shape[0]):
        v0, v1 = rows[s, 0], rows[s, 1]
        if v1 < v0:
            continue
        A, B, C = float(conic[s, 0]), float(conic[s, 1]), float(conic[s, 2])
        mx, my = float(mean2d[s, 0]), float(mean2d[s, 1])
        inv_a = 1.0 / A
        b_a, width = B * inv_a, C - B * B * inv_a  # the centre's shift and the width per row
        for vi in range(v0 + (b - v0) % n, v1 + 1, n):
            dy, k = vi - my, row_start[s] + vi - v0
            disc = (r2[s] - width * dy * dy) * inv_a
            spans[k, 0], spans[k, 1] = 1, 0
            if disc < 0.0:
                continue
            half, centre = math.sqrt(disc) + slack, mx - b_a * dy
            u0, u1 = max(math.ceil(centre - half), 0.0), min(math.floor(centre + half), W - 1.0)
            spans[k, 0], spans[k, 1] = int(u0), int(u1)
            for ui in range(int(u0), int(u1) + 1):
                counts[vi * W + ui] += 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fill_pairs(rows, row_start, spans, W, part, cursor, sid):
    """Filling pass over the rows of the set part (`_count_pairs`' spans), in splat order:
    sid[cursor[pix]++] = splat."""
    b, n = part[0], part[1]
    for s in range(rows.shape[0]):
        v0, v1 = rows[s, 0], rows[s, 1]
        for vi in range(v0 + (b - v0) % n, v1 + 1, n):
            k = row_start[s] + vi - v0
            for ui in range(spans[k, 0], spans[k, 1] + 1):
                p = vi * W + ui
                sid[cursor[p]] = s
                cursor[p] += 1


# Parts each compiled pass is split into, run on threads (threads.py). Fixed, so the results
# never depend on the machine: the backward passes sum per part, in order.
PIXEL_BANDS = 4


def _row_sets() -> list[np.ndarray]:
    """(b, PIXEL_BANDS) for each part b of the pair enumeration: the rows ≡ b mod PIXEL_BANDS
    (interleaved rows: neighbouring rows hold about as many pairs, so the parts balance)."""
    return [np.array([b, PIXEL_BANDS], np.int64) for b in range(PIXEL_BANDS)]


def _pixel_bands(offsets: np.ndarray) -> list[np.ndarray]:
    """[p0, p1) pixel ranges holding about equal numbers of pairs, one per part (the work of
    the compositing passes is per pair)."""
    cuts = np.searchsorted(offsets, np.linspace(0, offsets[-1], PIXEL_BANDS + 1)[1:-1])
    cuts = np.concatenate([[0], np.minimum(cuts, offsets.shape[0] - 1), [offsets.shape[0] - 1]])
    return [cuts[b : b + 2].astype(np.int64) for b in range(PIXEL_BANDS)]


def _band_sums(kernel, args: tuple, offsets: np.ndarray, shape: tuple) -> np.ndarray:
    """Σ over the pixel bands of kernel(*args, band, acc): each band accumulates into its own
    float64 array of `shape` (no two threads write one), added in band order."""
    bands = _pixel_bands(offsets)
    acc = np.zeros((len(bands),) + tuple(shape), np.float64)
    run_threaded(lambda b: kernel(*args, bands[b], acc[b]), list(range(len(bands))))
    return acc.sum(axis=0)


def enumerate_pairs(
    mean2d: np.ndarray,  # [n, 2] pixels (u, v), in depth order
    cov_yy: np.ndarray,  # [n] pixels², Σ2D's yy entry
    conic: np.ndarray,  # [n, 3] (A, B, C) of Σ2D⁻¹
    opac: np.ndarray,  # [n] opacity
    H: int, W: int, sigma_extent: float, min_alpha: float, slack: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [H·W + 1], sid [M]) int64: the pairs of pixel p are sid[offsets[p]:offsets[p+1]],
    in splat (= depth) order: a superset of the rule-passing pairs (the exact column interval
    of each ellipse row, plus `slack`). A counting sort by pixel, each set of rows on a thread."""
    mean2d, conic = np.ascontiguousarray(mean2d), np.ascontiguousarray(conic)
    n = mean2d.shape[0]
    r2, rows = np.zeros(n), np.empty((n, 2), np.int64)
    _ellipse_kernel(mean2d, np.ascontiguousarray(cov_yy), conic, np.ascontiguousarray(opac), int(H),
                    float(sigma_extent) ** 2, float(min_alpha), float(slack), r2, rows)
    row_start = np.zeros(n + 1, np.int64)
    np.cumsum(np.maximum(rows[:, 1] - rows[:, 0] + 1, 0), out=row_start[1:])
    spans = np.empty((row_start[n], 2), np.int32)
    P = int(H) * int(W)
    counts, parts = np.zeros(P, np.int64), _row_sets()
    run_threaded(lambda part: _count_pairs(mean2d, conic, r2, rows, row_start, int(W), float(slack),
                                           part, counts, spans), parts)
    offsets = np.zeros(P + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    sid = np.empty(offsets[P], np.int64)
    cursor = offsets[:P].copy()
    run_threaded(lambda part: _fill_pairs(rows, row_start, spans, int(W), part, cursor, sid), parts)
    return offsets, sid


def _pair_constants(fs: np.ndarray, W: int, P: int, sigma_extent: float, min_alpha: float,
                    max_alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """(rc [4] = (½, k², min_alpha, max_alpha), coords [max(W, H)] = 0, 1, 2, ...) in the dtype of
    the features fs, so `_pair` computes a pair in that precision (a float32 map's exp is float32,
    as torch's is) while the sums over pairs stay float64."""
    rc = np.array([0.5, float(sigma_extent) ** 2, min_alpha, max_alpha], fs.dtype)
    return rc, np.arange(max(int(W), P // max(int(W), 1)), dtype=fs.dtype)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pair(fs, s, u, v, rc):
    """(α, g, dx, dy, live) of splat row s at pixel (u, v) (`_pair_constants`' coordinates); α = 0
    when the pair fails a rule. In the features' precision, the torch ops' order of operations."""
    dx, dy = u - fs[s, 0], v - fs[s, 1]
    cross = fs[s, 3] * dx * dy
    maha = fs[s, 2] * dx * dx + (cross + cross) + fs[s, 4] * dy * dy
    g = math.exp(-(rc[0] * maha))
    raw = fs[s, 5] * g
    alpha = min(raw, rc[3])
    if maha > rc[1] or alpha < rc[2]:
        return 0.0, g, dx, dy, False
    return alpha, g, dx, dy, raw <= rc[3]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _alpha(fs, s, gauss, rc):
    """(α, live) of a pair of splat row s from its rule-checked Gaussian value (0: it fails)."""
    raw = fs[s, 5] * gauss
    return min(raw, rc[3]), gauss > 0.0 and raw <= rc[3]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _forward_kernel(fs, sid, offsets, W, rc, xy, min_t, pixels, out, gs):
    """`composite_forward` over the pixels [pixels[0], pixels[1])."""
    for p in range(pixels[0], pixels[1]):
        u, v = xy[p % W], xy[p // W]
        T, c0, c1, c2, z, acc = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(offsets[p], offsets[p + 1]):
            s = sid[i]
            alpha, gauss = _pair(fs, s, u, v, rc)[:2]
            gs[i] = gauss if alpha > 0.0 else 0.0
            w = alpha * T
            c0 += w * fs[s, 6]
            c1 += w * fs[s, 7]
            c2 += w * fs[s, 8]
            z += w * fs[s, 9]
            acc += w
            T *= 1.0 - alpha
            if T < min_t:
                break
        out[0, p], out[1, p], out[2, p], out[3, p], out[4, p] = c0, c1, c2, z, acc


def composite_forward(
    feats: np.ndarray,  # [FEAT_DIM, n] features of each splat row
    sid: np.ndarray,  # [M] int64, the splat row of each pair, pairs grouped by pixel
    offsets: np.ndarray,  # [P + 1] int64, pixel p's pairs are offsets[p]:offsets[p+1]
    W: int, sigma_extent: float, min_alpha: float, max_alpha: float, min_transmittance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(sums [5, P] float64, gauss [M] the dtype of feats): per pixel Σ w c (3 rows), Σ w z
    (metres), Σ w (the caller casts them to its dtype); per pair exp(−½ dᵀΣ⁻¹d), 0 where the pair
    fails a rule, unset after its pixel stops. `composite_backward` takes both."""
    fs, P = np.ascontiguousarray(feats.T), offsets.shape[0] - 1
    out, gauss = np.empty((5, P), np.float64), np.empty(sid.shape[0], fs.dtype)
    args = (fs, sid, offsets, int(W), *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha),
            float(min_transmittance))
    run_threaded(lambda pixels: _forward_kernel(*args, pixels, out, gauss), _pixel_bands(offsets))
    return out, gauss


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward_kernel(fs, sid, offsets, G, out, gs, W, rc, xy, min_t, pixels, g):
    """g [n, FEAT_DIM] float64 += ∂L/∂(splat features) over the pairs of the pixels
    [pixels[0], pixels[1]), in one front-to-back pass per pixel. ∂L/∂α of a pair needs the sum of
    w ∂L/∂w over the later pairs: the pixel's total Σ w ∂L/∂w = Σ_c out_c G_c (the forward's
    sums against the output gradient) minus the running sum over the pairs so far. α and live
    come from the forward's Gaussian values gs [M], so α and T are the forward's, bit for bit."""
    for p in range(pixels[0], pixels[1]):
        u, v = xy[p % W], xy[p // W]
        # The pixel's output gradient, read once (∂L/∂w of a pair is its colour and depth
        # against it; stores into g could alias G, so the loads would otherwise repeat per pair).
        G0, G1, G2, G3, G4 = G[0, p], G[1, p], G[2, p], G[3, p], G[4, p]
        total = out[4, p] * G4 + out[0, p] * G0 + out[1, p] * G1 + out[2, p] * G2 + out[3, p] * G3
        T, done = 1.0, 0.0
        for i in range(offsets[p], offsets[p + 1]):
            s = sid[i]
            gauss = gs[i]
            alpha, live = _alpha(fs, s, gauss, rc)
            f = fs[s, 6] * G0 + fs[s, 7] * G1 + fs[s, 8] * G2 + fs[s, 9] * G3 + G4
            w = alpha * T
            done += w * f
            g[s, 6] += w * G0
            g[s, 7] += w * G1
            g[s, 8] += w * G2
            g[s, 9] += w * G3
            if live:
                dx, dy = u - fs[s, 0], v - fs[s, 1]
                g_alpha = T * f - (total - done) / (1.0 - alpha)
                g_maha = -0.5 * g_alpha * alpha
                g[s, 0] -= 2.0 * g_maha * (fs[s, 2] * dx + fs[s, 3] * dy)
                g[s, 1] -= 2.0 * g_maha * (fs[s, 3] * dx + fs[s, 4] * dy)
                g[s, 2] += g_maha * dx * dx
                g[s, 3] += 2.0 * g_maha * dx * dy
                g[s, 4] += g_maha * dy * dy
                g[s, 5] += g_alpha * gauss
            T *= 1.0 - alpha
            if T < min_t:
                break


def composite_backward(
    feats: np.ndarray,  # [FEAT_DIM, n] features of each splat row
    sid: np.ndarray,  # [M] int64, the splat row of each pair, pairs grouped by pixel
    offsets: np.ndarray,  # [P + 1] int64
    g_out: np.ndarray,  # [5, P] ∂L/∂(the outputs of composite_forward)
    forward: tuple,  # composite_forward's (sums, gauss) for these feats and pairs
    W: int, sigma_extent: float, min_alpha: float, max_alpha: float, min_transmittance: float,
) -> np.ndarray:
    """[FEAT_DIM, n] ∂L/∂feats summed over each splat row's pairs (float64 sums per pixel band,
    added in band order), the dtype of feats. With sid = arange(M) and per-pair feats, the
    gradient of every pair. The rules are the forward's (its Gaussian values already apply
    sigma_extent and min_alpha)."""
    (sums, gauss), fs, P = forward, np.ascontiguousarray(feats.T), offsets.shape[0] - 1
    args = (fs, sid, offsets, np.ascontiguousarray(g_out), sums, gauss, int(W),
            *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha), float(min_transmittance))
    g = _band_sums(_backward_kernel, args, offsets, (feats.shape[1], feats.shape[0]))
    return np.ascontiguousarray(g.T.astype(feats.dtype))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _channel_dl_dw(fs, s, c, bg):
    """∂(output channel c)/∂w of a pair of splat row s: colour minus background (c < 3), depth."""
    return fs[s, 6 + c] - bg[c] if c < 3 else fs[s, 9]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fisher_kernel(fs, sid, offsets, W, rc, xy, min_t, bg, cw, jac, pixels, Hd):
    """Hd [n, nθ + 4] float64 += Σ_pixels Σ_c cw[c] (∂out_c/∂θ)² per splat row over the pixels
    [pixels[0], pixels[1]), θ = the columns of jac [n, 6, nθ] (∂(u, v, A, B, C, z)/∂θ), then
    opacity and the 3 colours. A pair's gradient in channel c is ∂α-term g_maha_c · E + (depth
    channel) w · ∂z/∂θ, where E = Σ_a ∂maha/∂q_a · ∂q_a/∂θ is the same for every channel."""
    n_theta = jac.shape[2]
    p0, p1 = pixels[0], pixels[1]
    most = int(np.max(offsets[p0 + 1 : p1 + 1] - offsets[p0:p1])) if p1 > p0 else 0
    keep = np.empty((most, 6))  # α, g, dx, dy, T, live
    total, done, E, row = np.empty(4), np.empty(4), np.empty(n_theta), np.empty(n_theta + 4)
    for p in range(p0, p1):
        u, v = xy[p % W], xy[p // W]
        T, first, last = 1.0, offsets[p], offsets[p + 1]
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
) -> np.ndarray:
    """[n, nθ + 4] float64 Fisher diagonal Σ_pixels Σ_c w_c (∂out_pc/∂q)² per splat: for the nθ
    parameters of jac (chained through the projection), the opacity and the 3 colours (summed
    per pixel band, added in band order)."""
    fs, P = np.ascontiguousarray(feats.T), offsets.shape[0] - 1
    args = (fs, sid, offsets, int(W), *_pair_constants(fs, W, P, sigma_extent, min_alpha, max_alpha),
            float(min_transmittance), np.asarray(background, np.float64),
            np.asarray(channel_weights, np.float64), np.ascontiguousarray(jac))
    return _band_sums(_fisher_kernel, args, offsets, (feats.shape[1], jac.shape[2] + 4))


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
