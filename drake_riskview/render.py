"""Differentiable RGB-D splat renderer on the CPU (torch autograd), with gsplat as a CUDA option.

Same contract as `render_dense.py` (its docstring states it once: near culling, EWA projection with
``eps2d`` dilation, the k-σ ellipse and ``min_alpha`` rules, front-to-back compositing by camera
depth, un-normalised expected depth), but sparse: instead of every (pixel, splat) pair it lists only
the pairs inside each splat's ellipse:

1. project the splats (``project_gaussians``), sort them by camera depth;
2. per splat, the ellipse dᵀΣ⁻¹d ≤ r² outside which a pair fails a rule, r² = min(k²,
   2 ln(o / min_alpha)); per pixel row of it the exact column interval (plus a tiny slack);
3. sort those row intervals of all splats by image row with a counting sort (the depth order
   survives inside each row, so inside each pixel); pairs that fail the exact rules get α = 0
   and so change nothing;
4. composite front to back, w = α T, T the product of (1 − α) over the pixel's earlier pairs;
   on the CPU the forward and the first-order backward are fused compiled kernels
   (`composite_cpu`, float64 accumulators) that walk each image row's intervals; the torch ops
   read the same pairs grouped by pixel. Per-pair features are kept feature-major
   [FEAT_DIM, M] (contiguous rows). The same closed-form backward is also written in torch ops
   (T = exp of a segmented float64 cumsum of log(1 − α)), so it can itself be differentiated
   (create_graph, for ∂Fisher/∂X_WC); it is the reference the kernels are tested against.

Gradients flow to every splat tensor and to ``X_WC`` (through p_C and the rotation of Σ).
``fisher.py`` uses the internal `PairCapture` hook to get per-(pixel, splat) gradients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from drake_riskview import composite_cpu
from drake_riskview.camera import PinholeCamera
from drake_riskview.config import RENDER_BACKENDS, RenderConfig, one_of
from drake_riskview.errors import InputError
from drake_riskview.render_dense import clamp_to_view, depth_order, quat_to_rotmat, view_clamp_limits

_DEFAULTS = RenderConfig()  # keyword defaults: the same as the config's

# Relative slack on the pixel boxes (box only; the exact rules decide afterwards), so a pair on
# the ellipse boundary is never lost to rounding of the box bounds.
_BOX_SLACK = 1e-6


def compositing_rules(cfg: RenderConfig) -> dict[str, float]:
    """The contract's compositing rules of `cfg` as the keyword arguments the renderers take
    (sigma_extent, min_alpha, max_alpha, min_transmittance), in that order."""
    return {"sigma_extent": cfg.sigma_extent, "min_alpha": cfg.min_alpha,
            "max_alpha": cfg.max_alpha, "min_transmittance": cfg.min_transmittance}


class RenderOutput(NamedTuple):
    rgb: torch.Tensor  # [H, W, 3] in [0, 1] (plus background)
    depth: torch.Tensor  # [H, W] metres, expected depth Σ w z (not normalised by alpha)
    alpha: torch.Tensor  # [H, W] accumulated opacity Σ w


@dataclass
class Projected:
    """Splats projected into one camera, only those in front of the near plane, sorted by depth."""

    index: torch.Tensor  # [n] long, rows of the input arrays, in front-to-back order
    mean2d: torch.Tensor  # [n, 2] pixels (u, v), pixel centres at integers
    cov2d: torch.Tensor  # [n, 3] pixels², (Σxx, Σxy, Σyy) including eps2d
    conic: torch.Tensor  # [n, 3] (A, B, C) of Σ2D⁻¹: maha = A dx² + 2 B dx dy + C dy²
    depth: torch.Tensor  # [n] metres, camera z


@dataclass
class PairCapture:
    """Internal hook for fisher.py: the rasterizer stores its per-(pixel, splat) tensors here.

    With ``detach=True`` each pair gets its own detached leaf copy of its splat's projected
    quantities, so ∂(pixel output)/∂(pair copy) is exactly that pixel's gradient. With
    ``detach=False`` the pair tensors stay in the graph (for create_graph / d/dX_WC uses) and
    gradients can still be taken w.r.t. them as non-leaf inputs.
    """

    detach: bool = True
    pix: torch.Tensor | None = None  # [M] long, flat pixel index v·W + u
    sid: torch.Tensor | None = None  # [M] long, row in the Projected arrays
    feats: torch.Tensor | None = None  # [FEAT_DIM, M] per-pair features (rows: FEAT_* slices)


def _check_inputs(means, scales, quats, opacities, colors, X_WC) -> None:
    n = means.shape[0] if means.ndim == 2 else -1
    if means.ndim != 2 or means.shape[1] != 3:
        raise InputError(f"means must be [N, 3], got {tuple(means.shape)}")
    if scales.ndim != 2 or scales.shape[0] != n or scales.shape[1] not in (1, 3):
        raise InputError(f"scales must be [N, 1] or [N, 3] with N={n}, got {tuple(scales.shape)}")
    if quats is not None and tuple(quats.shape) != (n, 4):
        raise InputError(f"quats must be [N, 4] (w, x, y, z) or None, got {tuple(quats.shape)}")
    if tuple(opacities.shape) != (n,):
        raise InputError(f"opacities must be [N] with N={n}, got {tuple(opacities.shape)}")
    if tuple(colors.shape) != (n, 3):
        raise InputError(f"colors must be [N, 3] with N={n}, got {tuple(colors.shape)}")
    if tuple(X_WC.shape) != (4, 4):
        raise InputError(f"X_WC must be a [4, 4] pose, got {tuple(X_WC.shape)}")


class _ProjectIsotropic(torch.autograd.Function):
    """(mean2d, cov2d, conic) of isotropic splats at camera-frame points p_C [n, 3] with std
    s [n], compiled (`composite_cpu.project_isotropic`, first-order backward); the closed form of
    `project_gaussians`' torch ops for a pose that needs no gradient. cov2d has none (the pairs'
    enumeration reads it detached)."""

    @staticmethod
    def forward(ctx, p_C, s, M, cam):
        out = composite_cpu.project_isotropic(p_C.detach().numpy(), s.detach().numpy(), M, cam)
        ctx.save_for_backward(p_C, s)
        ctx.M, ctx.cam = M, cam
        mean2d, cov2d, conic = (torch.from_numpy(a) for a in out)
        ctx.mark_non_differentiable(cov2d)
        return mean2d, cov2d, conic

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_mean2d, g_cov2d, g_conic):
        p_C, s = ctx.saved_tensors
        g_p, g_s = composite_cpu.project_isotropic_backward(
            p_C.detach().numpy(), s.detach().numpy(), ctx.M, ctx.cam, g_mean2d.numpy(), g_conic.numpy())
        return torch.from_numpy(g_p), torch.from_numpy(g_s), None, None


def _compiled_projection(camera: PinholeCamera, R_CW: torch.Tensor, eps2d: float):
    """(M = R_CW R_CWᵀ [3, 3] float64, cam [9]) constants of `_ProjectIsotropic`."""
    R = R_CW.detach().to(torch.float64).numpy()
    cam = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *view_clamp_limits(camera), eps2d])
    return R @ R.T, cam


def project_gaussians(
    means: torch.Tensor,  # [N, 3] metres, world frame
    scales: torch.Tensor,  # [N, 1] (isotropic) or [N, 3] metres
    quats: torch.Tensor | None,  # [N, 4] (w, x, y, z) or None (isotropic / axis-aligned)
    camera: PinholeCamera,
    X_WC: torch.Tensor,  # [4, 4] camera pose in world
    eps2d: float,
    *,
    compiled: bool = True,
    rows: torch.Tensor | None = None,  # [K] long: project only these splats (e.g. a frustum cull)
) -> Projected:
    """EWA projection of the splats (of `rows`) in front of the near plane, sorted front to back;
    each input is gathered once, by the sorted index.

    Isotropic splats on the CPU under a pose that needs no gradient take the compiled closed
    form (`_ProjectIsotropic`) when ``compiled``; a caller that differentiates the result twice
    or batched (fisher.py's Jacobian) passes ``compiled=False`` for the torch ops."""
    R_CW = X_WC[:3, :3].T
    with torch.no_grad():
        cand = torch.arange(means.shape[0], device=means.device) if rows is None else rows
        z = (means.detach()[cand] - X_WC[:3, 3].detach()) @ R_CW[2].detach()  # [K] camera depth
        front = z > camera.near
        index = cand[front][depth_order(z[front])]
    return project_index(means, scales, quats, camera, X_WC, eps2d, index, compiled=compiled)


def project_index(
    means: torch.Tensor,  # [N, 3] metres, world frame
    scales: torch.Tensor,  # [N, 1] (isotropic) or [N, 3] metres
    quats: torch.Tensor | None,  # [N, 4] (w, x, y, z) or None
    camera: PinholeCamera,
    X_WC: torch.Tensor,  # [4, 4] camera pose in world
    eps2d: float,
    index: torch.Tensor,  # [n] long, the rows to project, in the order wanted (in front)
    *,
    compiled: bool = True,
) -> Projected:
    """`project_gaussians` of the splats `index` in that order (no cull, no sort): each row's
    values are those of the full projection (the ops act row by row), so a caller that needs
    the graph of a few rows only (fisher.py's Jacobian of the scored splats) builds just that."""
    R_CW = X_WC[:3, :3].T
    p_C = (means[index] - X_WC[:3, 3]) @ R_CW.T  # [n, 3]
    s = scales[index]
    if (compiled and quats is None and s.shape[1] == 1 and means.device.type == "cpu"
            and not X_WC.requires_grad):
        M, cam = _compiled_projection(camera, R_CW, eps2d)
        mean2d, cov2d, conic = _ProjectIsotropic.apply(p_C.contiguous(), s[:, 0].contiguous(), M, cam)
        return Projected(index, mean2d, cov2d, conic, p_C[:, 2])
    x, y, z = p_C.unbind(-1)
    # J = [[a, 0, b], [0, c, d]], evaluated at the view-clamped point (see render_dense).
    iz = 1.0 / z
    a, c = camera.fx * iz, camera.fy * iz
    xc, yc = clamp_to_view(x, y, z, camera)
    b, d = -camera.fx * xc * iz * iz, -camera.fy * yc * iz * iz
    zeros = torch.zeros_like(z)
    J = torch.stack([torch.stack([a, zeros, b], -1), torch.stack([zeros, c, d], -1)], -2)  # [n,2,3]
    if quats is None and s.shape[1] == 1:
        # Σ_C = s² R_CW R_CWᵀ (= s² I for a true rotation; kept general so ∂/∂X_WC matches).
        M = R_CW @ R_CW.T
        JM = J @ M  # [n, 2, 3]
        cov = (JM * J).sum(-1)  # diagonal entries [n, 2]
        cxy = (JM[:, 0] * J[:, 1]).sum(-1)
        s2 = s[:, 0] ** 2
        sxx, sxy, syy = s2 * cov[:, 0], s2 * cxy, s2 * cov[:, 1]
    else:
        s3 = s.expand(-1, 3)
        A = R_CW if quats is None else R_CW @ quat_to_rotmat(quats[index])  # [(n,)3, 3]
        Wm = A * s3[:, None, :]  # [n, 3, 3] = R_CW R diag(s)
        T = J @ Wm  # [n, 2, 3]
        sxx, sxy, syy = (T[:, 0] ** 2).sum(-1), (T[:, 0] * T[:, 1]).sum(-1), (T[:, 1] ** 2).sum(-1)
    sxx, syy = sxx + eps2d, syy + eps2d
    det = sxx * syy - sxy * sxy
    conic = torch.stack([syy / det, -sxy / det, sxx / det], -1)
    mean2d = torch.stack([a * x + camera.cx, c * y + camera.cy], -1)
    return Projected(index, mean2d, torch.stack([sxx, sxy, syy], -1), conic, z)


# Column layout of the per-splat / per-pair feature rows the rasterizer gathers in one go.
FEAT_MEAN2D, FEAT_CONIC, FEAT_OPACITY, FEAT_COLOR, FEAT_DEPTH = (
    slice(0, 2), slice(2, 5), slice(5, 6), slice(6, 9), slice(9, 10)
)
FEAT_DIM = 10


def _enumerate_pairs(
    mean2d: torch.Tensor,  # [n, 2] pixels (detached)
    cov2d: torch.Tensor,  # [n, 3] (detached)
    conic: torch.Tensor,  # [n, 3] (detached)
    opac: torch.Tensor,  # [n] (detached)
    H: int,
    W: int,
    sigma_extent: float,
    min_alpha: float,
    max_alpha: float,
) -> "_Pairs":
    """Candidate (pixel, splat) pairs, in splat (= depth) order inside each pixel.

    A superset (by a tiny slack) of the pairs that pass the contract's rules: per splat, per
    pixel row of its ellipse dᵀΣ⁻¹d ≤ r², the exact column interval of that row, sorted by image
    row (`composite_cpu.enumerate_row_pairs`, a counting sort). The caller applies the exact rules.
    """
    n = mean2d.shape[0] if max_alpha >= min_alpha else 0
    cpu = [t[:n].cpu().to(torch.float64).numpy() for t in (mean2d, cov2d[:, 2], conic, opac)]
    rows = composite_cpu.enumerate_row_pairs(*cpu, H, W, sigma_extent, min_alpha, _BOX_SLACK)
    return _Pairs(rows, H, W, mean2d.device)


def _needs_graph(*ts: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in ts)


def _gather_rows(src: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """[K, n] -> [K, M] = src[:, idx], one contiguous 1-D index_select per row (far faster on the
    CPU than a 2-D gather of strided columns). Writes in place when no graph is needed."""
    if _needs_graph(src):
        return torch.stack([r.index_select(0, idx) for r in src.unbind(0)], 0)
    out = src.new_empty(src.shape[0], idx.shape[0])
    for k in range(src.shape[0]):
        torch.index_select(src[k], 0, idx, out=out[k])
    return out


def _scatter_rows(vals: torch.Tensor, idx: torch.Tensor, n: int) -> torch.Tensor:
    """[K, M] -> [K, n] sums of vals over equal idx, one 1-D scatter_add per row."""
    if _needs_graph(vals):
        return torch.stack([vals.new_zeros(n).scatter_add(0, idx, r) for r in vals.unbind(0)], 0)
    out = vals.new_zeros(vals.shape[0], n)
    for k in range(vals.shape[0]):
        out[k].scatter_add_(0, idx, vals[k])
    return out


class _GatherRows(torch.autograd.Function):
    """Differentiable `_gather_rows` whose backward is `_scatter_rows` (itself differentiable)."""

    @staticmethod
    def forward(ctx, src, idx):
        ctx.save_for_backward(idx)
        ctx.n = src.shape[1]
        return _gather_rows(src, idx)

    @staticmethod
    def backward(ctx, g):
        (idx,) = ctx.saved_tensors
        return _scatter_rows(g, idx, ctx.n), None


def _pixel_grid(H: int, W: int, dtype, device) -> torch.Tensor:
    """[2, H·W] (u, v) pixel-centre coordinates in flat order."""
    v, u = torch.meshgrid(
        torch.arange(H, dtype=dtype, device=device), torch.arange(W, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1)], 0)


def splat_features(proj: Projected, opacities: torch.Tensor, colors: torch.Tensor) -> torch.Tensor:
    """[FEAT_DIM, n] feature-major rows (mean2d, conic, opacity, colour, depth) in proj order.

    Feature-major so that each per-pair feature row is contiguous (strided columns made the
    elementwise work several times slower)."""
    return torch.cat([proj.mean2d.T, proj.conic.T, opacities[None], colors.T, proj.depth[None]], 0)


def _pair_alpha(feats, uv, sigma_extent, min_alpha, max_alpha):
    """Per pair (alpha [M], g [M], dx [M], dy [M], live [M] bool): α = min(max_alpha, o g),
    g = exp(−½ dᵀΣ⁻¹d), zero where the contract's rules reject the pair; `live` marks pairs whose
    α has a gradient (valid and not clamped)."""
    f = feats.unbind(0)  # one UnbindBackward instead of a SelectBackward per row (double backward)
    u, v = uv.unbind(0)
    dx = u - f[0]
    dy = v - f[1]
    maha = f[2] * dx * dx + 2.0 * f[3] * dx * dy + f[4] * dy * dy
    g = torch.exp(-0.5 * maha)
    raw = f[5] * g
    alpha = torch.clamp(raw, max=max_alpha)
    valid = (maha <= sigma_extent**2) & (alpha >= min_alpha)
    alpha = torch.where(valid, alpha, torch.zeros_like(raw))
    live = valid & (raw <= max_alpha)
    return alpha, g, dx, dy, live


def _transmittance(alpha, seg_first, min_transmittance):
    """(T [M] before each pair within its pixel, kept [M] bool). T is the exp of a segmented
    exclusive cumsum of log(1−α), accumulated in float64 (pairs of all pixels share one cumsum);
    kept marks the pairs composited before the pixel stops, those with T ≥ min_transmittance (a
    prefix of each pixel's pairs: T only falls)."""
    log1m = torch.log1p(-alpha).to(torch.float64)
    excl = torch.cumsum(log1m, 0) - log1m
    T = torch.exp(excl - excl.index_select(0, seg_first))
    return T.to(alpha.dtype), T.detach() >= min_transmittance


class _Pairs:
    """Candidate pairs (`_enumerate_pairs`) and the image they composite into: by image row for
    the compiled kernels (`rows`), grouped by pixel for the torch ops (`sid`, `offsets`, made on
    first use)."""

    def __init__(self, rows: composite_cpu.RowPairs, H: int, W: int, device, *, gathered: bool = False,
                 grouped: tuple[torch.Tensor, torch.Tensor] | None = None):
        self.rows, self.H, self.W, self.device = rows, H, W, device
        self.gathered = gathered  # True: feats hold one column per pair already (sid = arange(M))
        self._grouped = grouped

    def _by_pixel(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._grouped is None:
            offsets, sid = composite_cpu.pixel_pairs(self.rows)
            self._grouped = (torch.from_numpy(sid).to(self.device), torch.from_numpy(offsets).to(self.device))
        return self._grouped

    @property
    def sid(self) -> torch.Tensor:
        """[M] long, the feature column of each pair, pairs grouped by pixel."""
        return self._by_pixel()[0]

    @property
    def offsets(self) -> torch.Tensor:
        """[P + 1] long, pixel p's pairs are sid[offsets[p]:offsets[p+1]]."""
        return self._by_pixel()[1]

    def pix(self) -> torch.Tensor:
        """[M] long, the flat pixel index v·W + u of each pair grouped by pixel (non-decreasing)."""
        P = self.H * self.W
        return torch.repeat_interleave(torch.arange(P, device=self.device), self.offsets.diff(),
                                       output_size=self.sid.shape[0])

    def per_pair(self) -> "_Pairs":
        """The same pairs reading features already gathered per pair, in pixel order."""
        offsets = self.offsets
        rows = composite_cpu.per_pair_rows(offsets.cpu().numpy(), self.W)
        sid = torch.arange(self.sid.shape[0], device=self.device)
        return _Pairs(rows, self.H, self.W, self.device, gathered=True, grouped=(sid, offsets))


def _pair_terms(feats, pairs: _Pairs, rules):
    """(per-pair feats [FEAT_DIM, M], pix [M], α, g, dx, dy, live [M], T [M]) in torch ops;
    α = 0 and live = False for the pairs after each pixel stops (`_transmittance`)."""
    pix = pairs.pix()
    pf = feats if pairs.gathered else _GatherRows.apply(feats, pairs.sid)
    uv = _gather_rows(_pixel_grid(pairs.H, pairs.W, feats.dtype, feats.device), pix)
    alpha, g, dx, dy, live = _pair_alpha(pf, uv, *rules[:3])
    T, kept = _transmittance(alpha, pairs.offsets.index_select(0, pix), rules[3])
    alpha = torch.where(kept, alpha, torch.zeros_like(alpha))
    return pf, pix, alpha, g, dx, dy, live & kept, T


def _composite_torch(feats, pairs: _Pairs, rules) -> torch.Tensor:
    """[5, P] (Σ w c, Σ w z, Σ w) with torch ops: the reference `composite_cpu` is tested against,
    and the forward on devices other than the CPU."""
    pf, pix, alpha, _, _, _, _, T = _pair_terms(feats, pairs, rules)
    w = alpha * T
    return _scatter_rows(torch.cat([pf[6:10] * w, w[None]], 0), pix, pairs.H * pairs.W)


def _composite_backward_torch(feats, pairs: _Pairs, rules, g_out) -> torch.Tensor:
    """[FEAT_DIM, n] ∂L/∂feats from g_out [5, P], in differentiable torch ops (create_graph)."""
    pf, pix, alpha, g, dx, dy, live, T = _pair_terms(feats, pairs, rules)
    w = alpha * T
    G = _gather_rows(g_out, pix)  # [5, M]
    fr, Gr = pf.unbind(0), G.unbind(0)
    f = fr[6] * Gr[0] + fr[7] * Gr[1] + fr[8] * Gr[2] + fr[9] * Gr[3] + Gr[4]  # ∂L/∂w per pair
    # Σ over later pairs of the same pixel of w f (float64 cumsum, differenced per segment).
    cwf = torch.cumsum((w * f).to(torch.float64), 0)
    after = (cwf.index_select(0, pairs.offsets.index_select(0, pix + 1) - 1) - cwf).to(feats.dtype)
    g_alpha = torch.where(live, T * f - after / (1.0 - alpha), torch.zeros_like(alpha))
    # α = o g, g = exp(−½ maha), maha = A dx² + 2B dx dy + C dy², d = uv − mean2d.
    g_maha = -0.5 * g_alpha * alpha
    t = g_maha * dx
    gA, gB, gC = t * dx, 2.0 * t * dy, g_maha * dy * dy
    g_mx = -2.0 * g_maha * (fr[2] * dx + fr[3] * dy)
    g_my = -2.0 * g_maha * (fr[3] * dx + fr[4] * dy)
    g_o = g_alpha * g
    g_pair = torch.stack([g_mx, g_my, gA, gB, gC, g_o] + [w * Gr[k] for k in range(4)], 0)
    return g_pair if pairs.gathered else _scatter_rows(g_pair, pairs.sid, feats.shape[1])


class _RasterizePairs(torch.autograd.Function):
    """feats [FEAT_DIM, n] and pixel-grouped pairs -> out [5, P] (Σ w c, Σ w z, Σ w). On the CPU
    the forward and the first-order backward are the compiled `composite_cpu` kernels; a
    backward that must itself be differentiated (create_graph=True, used by fisher.py) runs the
    same closed form in torch ops."""

    @staticmethod
    def forward(ctx, feats, pairs: _Pairs, sigma_extent, min_alpha, max_alpha, min_transmittance):
        rules = (sigma_extent, min_alpha, max_alpha, min_transmittance)
        ctx.pairs, ctx.rules, ctx.sums = pairs, rules, None
        ctx.save_for_backward(feats)
        if feats.device.type != "cpu":
            return _composite_torch(feats, pairs, rules)
        ctx.sums = composite_cpu.composite_forward(  # (sums, gauss): what the compiled backward reads
            feats.detach().numpy(), pairs.rows, *rules)
        return torch.from_numpy(ctx.sums[0]).to(feats.dtype)

    @staticmethod
    def backward(ctx, g_out):  # g_out [5, P]
        (feats,) = ctx.saved_tensors
        if torch.is_grad_enabled() or feats.device.type != "cpu":
            g_feats = _composite_backward_torch(feats, ctx.pairs, ctx.rules, g_out)
        else:
            g_feats = torch.from_numpy(composite_cpu.composite_backward(
                feats.detach().numpy(), ctx.pairs.rows, g_out.detach().numpy(), ctx.sums, *ctx.rules))
        return g_feats, None, None, None, None, None


def composite_pairs(
    pairs: _Pairs,  # the candidate pairs (`_enumerate_pairs`)
    feats: torch.Tensor,  # [FEAT_DIM, n] splat features, the columns pairs.sid indexes
    *,
    background: torch.Tensor,  # [3]
    sigma_extent: float,
    min_alpha: float,
    max_alpha: float,
    min_transmittance: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Front-to-back compositing of per-pixel-grouped pairs: flat (rgb [P,3], depth [P], acc [P]).

    Pairs failing the contract's rules, or after their pixel stops, get α = 0 (they then change
    nothing)."""
    out = _RasterizePairs.apply(feats, pairs, sigma_extent, min_alpha, max_alpha, min_transmittance)
    acc = out[4]
    rgb = out[:3].T + (1.0 - acc)[:, None] * background
    return rgb, out[3], acc


def rasterize_projected(
    proj: Projected,
    opacities: torch.Tensor,  # [n] in (0, 1), in proj order
    colors: torch.Tensor,  # [n, 3] in [0, 1], in proj order
    camera: PinholeCamera,
    *,
    background: torch.Tensor,  # [3]
    sigma_extent: float,
    min_alpha: float,
    max_alpha: float,
    min_transmittance: float,
    capture: PairCapture | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Composite projected splats; returns flat (rgb [P, 3], depth [P], alpha [P])."""
    H, W = camera.height, camera.width
    pairs = _enumerate_pairs(
        proj.mean2d.detach(), proj.cov2d.detach(), proj.conic.detach(), opacities.detach(),
        H, W, sigma_extent, min_alpha, max_alpha,
    )
    feats = splat_features(proj, opacities, colors)  # [FEAT_DIM, n]
    if capture is not None:
        feats = _GatherRows.apply(feats, pairs.sid)  # [FEAT_DIM, M], one column per pair
        if capture.detach:
            feats = feats.detach().requires_grad_(True)
        capture.pix, capture.sid, capture.feats = pairs.pix(), pairs.sid, feats
        pairs = pairs.per_pair()
    return composite_pairs(
        pairs, feats, background=background, sigma_extent=sigma_extent,
        min_alpha=min_alpha, max_alpha=max_alpha, min_transmittance=min_transmittance,
    )


def render_gaussians(
    means: torch.Tensor,  # [N, 3] metres, world frame
    scales: torch.Tensor,  # [N, 3] or [N, 1] metres (std per axis)
    quats: torch.Tensor | None,  # [N, 4] (w, x, y, z) or None for axis-aligned / isotropic
    opacities: torch.Tensor,  # [N] in (0, 1)
    colors: torch.Tensor,  # [N, 3] in [0, 1]
    camera: PinholeCamera,
    X_WC: torch.Tensor,  # [4, 4] camera pose in world
    *,
    background=tuple(_DEFAULTS.background),
    sigma_extent: float = _DEFAULTS.sigma_extent,
    eps2d: float = _DEFAULTS.eps2d,
    min_alpha: float = _DEFAULTS.min_alpha,
    max_alpha: float = _DEFAULTS.max_alpha,
    min_transmittance: float = _DEFAULTS.min_transmittance,
    rows: torch.Tensor | None = None,
    capture: PairCapture | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Render (rgb [H, W, 3], depth [H, W] metres, alpha [H, W]) on the CPU; differentiable.

    Same contract and defaults as `render_dense.render_dense`. ``rows`` [K] long renders only
    those splats (the others get no gradient), as if the inputs had been sliced by it.
    ``capture`` is an internal hook for fisher.py (see `PairCapture`).
    """
    dtype = means.dtype
    X_WC = torch.as_tensor(X_WC, dtype=dtype, device=means.device)
    _check_inputs(means, scales, quats, opacities, colors, X_WC)
    proj = project_gaussians(means, scales, quats, camera, X_WC, eps2d, rows=rows)
    bg = torch.as_tensor(background, dtype=dtype, device=means.device)
    rgb, depth, acc = rasterize_projected(
        proj, opacities[proj.index], colors[proj.index], camera, background=bg,
        sigma_extent=sigma_extent, min_alpha=min_alpha, max_alpha=max_alpha,
        min_transmittance=min_transmittance, capture=capture,
    )
    H, W = camera.height, camera.width
    return rgb.reshape(H, W, 3), depth.reshape(H, W), acc.reshape(H, W)


# ------------------------------------------------------------------------------------------------
# Optional gsplat CUDA backend
# ------------------------------------------------------------------------------------------------
def gsplat_available() -> bool:
    """True when gsplat imports and CUDA is present (gsplat has no CPU rasterizer)."""
    if not torch.cuda.is_available():
        return False
    try:
        import gsplat  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means: no gsplat backend
        return False
    return True


def gsplat_camera(camera: PinholeCamera, X_WC: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Drake camera -> gsplat (viewmat [4, 4] world-to-camera, K [3, 3]).

    Both use +z forward, +x right, +y down (OpenCV), so the viewmat is X_CW = X_WC⁻¹ (built
    differentiably from R and p). gsplat puts pixel centres at +0.5, ours at integers, so its
    principal point is ours + 0.5.
    """
    R_CW = X_WC[:3, :3].T
    p_CW = -R_CW @ X_WC[:3, 3]
    top = torch.cat([R_CW, p_CW[:, None]], 1)
    bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=X_WC.dtype, device=X_WC.device)
    viewmat = torch.cat([top, bottom], 0)
    K = torch.tensor(
        [[camera.fx, 0.0, camera.cx + 0.5], [0.0, camera.fy, camera.cy + 0.5], [0.0, 0.0, 1.0]],
        dtype=X_WC.dtype, device=X_WC.device,
    )
    return viewmat, K


def render_gaussians_gsplat(
    means, scales, quats, opacities, colors, camera: PinholeCamera, X_WC, *,
    background=tuple(_DEFAULTS.background), eps2d: float = _DEFAULTS.eps2d,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """gsplat's CUDA rasterizer with our conventions. Same outputs; close to (not bit-equal with)
    the contract: gsplat uses its own 3.33σ tiles and alpha cut-offs. Float32, CUDA tensors."""
    from gsplat import rasterization

    if not gsplat_available():
        raise InputError("the gsplat backend needs CUDA; use RenderConfig.backend='torch' on a CPU")
    dev = means.device
    X_WC = torch.as_tensor(X_WC, dtype=means.dtype, device=dev)
    viewmat, K = gsplat_camera(camera, X_WC)
    s3 = scales.expand(-1, 3) if scales.shape[1] == 1 else scales
    if quats is None:
        quats = torch.zeros(means.shape[0], 4, dtype=means.dtype, device=dev)
        quats[:, 0] = 1.0
    bg = torch.as_tensor(background, dtype=means.dtype, device=dev)
    img, alpha, _ = rasterization(
        means, quats, s3, opacities, colors, viewmat[None], K[None], camera.width, camera.height,
        near_plane=camera.near, eps2d=eps2d, render_mode="RGB+D", backgrounds=bg[None],
    )
    return img[0, ..., :3], img[0, ..., 3], alpha[0, ..., 0]


def map_background(gmap, cfg: RenderConfig):
    """The colour shown where no splat is: the map's own (estimated by the mapper), else the
    RenderConfig's. [3] tensor or a 3-sequence, RGB in [0, 1]."""
    return gmap.background if gmap.background is not None else cfg.background


def render_map(gmap, camera: PinholeCamera, X_WC, cfg: RenderConfig | None = None) -> RenderOutput:
    """Render a `GaussianMap` with the settings of a `RenderConfig` (default: RenderConfig());
    the background is `map_background`."""
    cfg = RenderConfig() if cfg is None else cfg
    background = map_background(gmap, cfg)
    if cfg.backend not in RENDER_BACKENDS:
        raise InputError(f"RenderConfig.backend is {cfg.backend!r}; use {one_of(RENDER_BACKENDS)}")
    use_gsplat = cfg.backend == "gsplat" or (
        cfg.backend == "auto" and gmap.means.is_cuda and gsplat_available()
    )
    args = (gmap.means, gmap.scales(), gmap.quats, gmap.opacities(), gmap.colors(), camera, X_WC)
    if use_gsplat:
        return RenderOutput(*render_gaussians_gsplat(*args, background=background, eps2d=cfg.eps2d))
    return RenderOutput(
        *render_gaussians(
            *args, background=background, eps2d=cfg.eps2d, **compositing_rules(cfg),
        )
    )


__all__ = [
    "PairCapture",
    "Projected",
    "RenderOutput",
    "gsplat_available",
    "gsplat_camera",
    "map_background",
    "project_gaussians",
    "rasterize_projected",
    "render_gaussians",
    "render_gaussians_gsplat",
    "render_map",
]
