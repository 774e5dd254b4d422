"""Exact Fisher-information diagonal of a rendered view: diag(JᵀJ) per splat parameter.

H[θ] = Σ_pixels [ Σ_{c ∈ R,G,B} (∂C_pc/∂θ)² + depth_weight · (∂D_p/∂θ)² ]

— the sum over pixels of *squared per-pixel* gradients, not the square of the summed gradient
(`naive_squared_sum`, which plain ``backward()`` gives and which is badly wrong for means).

How: a pixel depends on splat i only through its one (pixel, splat) pair, so the gradient
of pixel p w.r.t. splat i is the gradient w.r.t. that pair's copy of the splat's projected
features q = (mean2d, conic, opacity, colour, depth). Colour and opacity are features
themselves; for means and log-scales the pair gradient is chained through the per-splat
projection Jacobian ∂q_i/∂θ_i (one batched backward pass through the projection), then squared
and summed per splat. On the CPU without a graph this runs as one compiled pass over the pairs
(`composite_cpu.fisher_pairs`); with ``create_graph`` (∂Fisher/∂X_WC) it runs in torch ops: the
renderer's `PairCapture` hook gives each pair its own feature copy and one backward pass per
output channel yields ∂C_p/∂q_pair for every pair at once.

Parameter blocks (keys as `GaussianMap.fisher_prior`): ``means`` [N, 3] (metres),
``opacities`` [N, 1] (w.r.t. the activated opacity in (0, 1)), ``colors`` [N, 3] (activated
RGB), ``log_scales`` [N, 1 | 3]. Sets: "fast" = means + opacities; "full" = all four.
Splats not in view get zeros.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from drake_riskview import composite_cpu
from drake_riskview.camera import PinholeCamera
from drake_riskview.config import RenderConfig
from drake_riskview.errors import InputError
from drake_riskview.render import (
    FEAT_COLOR,
    FEAT_CONIC,
    FEAT_DEPTH,
    FEAT_MEAN2D,
    FEAT_OPACITY,
    PairCapture,
    compositing_rules,
    _enumerate_pairs,
    _gather_rows,
    _scatter_rows,
    map_background,
    project_gaussians,
    project_index,
    rasterize_projected,
    render_gaussians,
    splat_features,
)
from drake_riskview.splats import GaussianMap

PARAM_SETS = {"fast": ("means", "opacities"), "full": ("means", "opacities", "colors", "log_scales")}
# Geometric feature columns (mean2d, conic, depth) that means / log-scales act through.
_GEO_COLS = [FEAT_MEAN2D.start, FEAT_MEAN2D.start + 1, *range(FEAT_CONIC.start, FEAT_CONIC.stop), FEAT_DEPTH.start]


def _keys(param_set: str) -> tuple[str, ...]:
    if param_set not in PARAM_SETS:
        raise InputError(f"param_set is {param_set!r}; use 'fast' (means + opacity) or 'full'")
    return PARAM_SETS[param_set]


def _channel_weights(depth_weight: float) -> list[float]:
    if not depth_weight >= 0.0:
        raise InputError(f"depth_weight must be >= 0, got {depth_weight}")
    return [1.0, 1.0, 1.0, float(depth_weight)]


def _grad_outputs(rgb: torch.Tensor, depth: torch.Tensor, ch: int):
    """Seeds selecting channel ch (0..2 colour, 3 depth) of the flat outputs."""
    g_rgb = torch.zeros_like(rgb)
    g_depth = torch.zeros_like(depth)
    if ch < 3:
        g_rgb[:, ch] = 1.0
    else:
        g_depth.fill_(1.0)
    return g_rgb, g_depth


def fisher_diagonal(
    gmap: GaussianMap,
    camera: PinholeCamera,
    X_WC,  # [4, 4] camera pose in world (tensor; may require grad with create_graph=True)
    *,
    param_set: str = "fast",
    cfg: RenderConfig | None = None,
    depth_weight: float = 1.0,
    create_graph: bool = False,
    scored=None,  # [N] bool (tensor or array): the splats whose Fisher is wanted; None = all
) -> dict[str, torch.Tensor]:
    """diag(JᵀJ) of the view from X_WC per splat and parameter block (see module docstring).

    Returns {key: [N, d]} for the keys of `param_set`. With ``create_graph=True`` the result is
    differentiable w.r.t. ``X_WC`` (for ∂EIG/∂yaw); the map's own tensors are constants here.
    Without it, on the CPU, the per-pair chain rule runs in one compiled pass
    (`composite_cpu.fisher_pairs`); with it, in torch ops (`_per_splat_torch`). With `scored`,
    every splat is rendered (it occludes the others) but only the scored ones get their Fisher
    (the rows of the others are 0): the chain rule, the costly part, runs for those alone, and
    their values are those of the full call.
    """
    keys = _keys(param_set)
    cw = _channel_weights(depth_weight)
    cfg = RenderConfig() if cfg is None else cfg
    dtype, dev, N = gmap.dtype, gmap.device, len(gmap)
    X_WC = torch.as_tensor(X_WC, dtype=dtype, device=dev)
    out = {k: torch.zeros(N, gmap.fisher_prior[k].shape[1], dtype=dtype, device=dev) for k in keys}
    scored = _scored_rows(scored, N, dev)
    if N == 0 or (scored is not None and not bool(scored.any())):
        return out
    found = _per_splat_fisher(gmap, camera, X_WC, keys, cfg, cw, create_graph, scored)
    if found is None:
        return out
    index, per_splat, n_theta = found
    acc = {"means": per_splat[:, :3], "opacities": per_splat[:, n_theta: n_theta + 1],
           "colors": per_splat[:, n_theta + 1:], "log_scales": per_splat[:, 3:n_theta]}
    for k in keys:
        out[k] = out[k].index_add(0, index, acc[k])
    return out


def _per_splat_fisher(gmap, camera, X_WC, keys, cfg, cw, create_graph, scored):
    """(projected splat indices [n], their Fisher columns [n, n_theta + 1 + 3], n_theta) of the
    view, or None when no splat projects or none has a Fisher; the columns are the geometric
    parameters (means, log-scales), opacity and colour."""
    dtype, dev = gmap.dtype, gmap.device
    means = gmap.means.detach().requires_grad_(True)
    log_scales = gmap.log_scales.detach().requires_grad_("log_scales" in keys)
    quats = None if gmap.quats is None else gmap.quats.detach()
    opac, colors = gmap.opacities().detach(), gmap.colors().detach()
    bg = torch.as_tensor(map_background(gmap, cfg), dtype=dtype, device=dev)
    thetas = [means] + ([log_scales] if "log_scales" in keys else [])
    torch_ops = create_graph or dev.type != "cpu"
    with torch.enable_grad():
        # With only some splats scored (compiled path), the projection that renders needs no
        # graph; the Jacobian comes from a projection of the scored splats alone.
        few = scored is not None and not torch_ops
        with torch.no_grad() if few else contextlib.nullcontext():
            proj = project_gaussians(means, torch.exp(log_scales), quats, camera, X_WC, cfg.eps2d,
                                     compiled=False)
        if proj.index.shape[0] == 0:
            return None
        want = None if scored is None else scored[proj.index]  # [n] per projected splat
        jac = (_scored_jacobian(proj, want, means, log_scales, quats, camera, X_WC, cfg.eps2d) if few
               else _projection_jacobian(proj, thetas, create_graph))
        o, c = opac[proj.index], colors[proj.index]
        if torch_ops:
            per_splat = _per_splat_torch(proj, o, c, jac, camera, bg, cw, cfg, create_graph)
            if per_splat is not None and want is not None:
                per_splat = per_splat * want[:, None].to(per_splat.dtype)
        else:
            per_splat = _per_splat_compiled(proj, o, c, jac, camera, bg, cw, cfg, want)
    return None if per_splat is None else (proj.index, per_splat, jac.shape[2])


def _scored_rows(scored, n: int, device) -> torch.Tensor | None:
    """`fisher_diagonal`'s ``scored`` as a [n] bool tensor (None stays None); InputError else."""
    if scored is None:
        return None
    t = torch.as_tensor(scored if torch.is_tensor(scored) else np.asarray(scored), device=device)
    if t.dtype != torch.bool or t.shape != (n,):
        raise InputError(f"scored must be a bool array of shape [{n}] (one per splat), got "
                         f"{tuple(t.shape)} {t.dtype}; pass None to score every splat")
    return t


def _scored_jacobian(proj, want: torch.Tensor, means, log_scales, quats, camera, X_WC,
                     eps2d: float) -> torch.Tensor:
    """`_projection_jacobian` [n, 6, nθ] of the splats `want` [n] bool of `proj` (the other rows
    0), from a projection of those splats alone (`render.project_index`: row by row the same),
    θ = means and, when ``log_scales`` requires grad, log-scales."""
    idx = proj.index[want]
    leaves = [means.detach()[idx].requires_grad_(True)]
    if log_scales.requires_grad:
        leaves.append(log_scales.detach()[idx].requires_grad_(True))
    ls = leaves[1] if len(leaves) > 1 else log_scales.detach()[idx]
    q = None if quats is None else quats[idx]
    rows = torch.arange(idx.shape[0], device=idx.device)
    sub = project_index(leaves[0], torch.exp(ls), q, camera, X_WC, eps2d, rows, compiled=False)
    jac_sub = _projection_jacobian(sub, leaves, False)
    jac = jac_sub.new_zeros((proj.index.shape[0],) + tuple(jac_sub.shape[1:]))
    jac[want] = jac_sub
    return jac


def _projection_jacobian(proj, thetas: list[torch.Tensor], create_graph: bool) -> torch.Tensor:
    """[n, 6, nθ] ∂(mean2d, conic, depth)/∂θ per projected splat, θ the columns of `thetas`
    (means [N, 3], then log-scales [N, S] when given): one batched backward pass through the
    projection per geometric feature (each splat's features depend on its own θ only)."""
    geo = torch.cat([proj.mean2d, proj.conic, proj.depth[:, None]], 1)  # [n, 6]
    seeds = torch.eye(6, dtype=geo.dtype, device=geo.device)[:, None, :].expand(6, *geo.shape)
    gs = torch.autograd.grad(geo, thetas, grad_outputs=(seeds,), retain_graph=True,
                             create_graph=create_graph, allow_unused=True, is_grads_batched=True)
    gs = [torch.zeros((6, *t.shape), dtype=t.dtype, device=t.device) if g is None else g
          for g, t in zip(gs, thetas)]
    return torch.cat([g[:, proj.index] for g in gs], 2).permute(1, 0, 2)  # [n, 6, nθ]


def _per_splat_compiled(proj, opac, colors, jac, camera, bg, cw, cfg, want=None) -> torch.Tensor:
    """[n, nθ + 4] (θ..., opacity, colour) Fisher per projected splat, compiled (no graph);
    only the rows of `want` [n] bool (None: all), the others 0."""
    rules = tuple(compositing_rules(cfg).values())
    pairs = _enumerate_pairs(proj.mean2d.detach(), proj.cov2d.detach(), proj.conic.detach(),
                             opac, camera.height, camera.width, *rules[:3])
    feats = splat_features(proj, opac, colors).detach()
    H = composite_cpu.fisher_pairs(feats.numpy(), pairs.sid.numpy(), pairs.offsets.numpy(),
                                   jac.detach().numpy(), bg.detach().numpy(), cw, camera.width, *rules,
                                   want=None if want is None else want.cpu().numpy())
    return torch.from_numpy(H).to(feats.dtype)


def _per_splat_torch(proj, opac, colors, jac, camera, bg, cw, cfg, create_graph) -> torch.Tensor | None:
    """[n, nθ + 4] the same Fisher per projected splat in torch ops (differentiable w.r.t. X_WC
    with create_graph): per-pair pixel gradients from `PairCapture`, one backward per channel;
    None when no pair is in view."""
    cap = PairCapture(detach=not create_graph)
    rgb, depth, _ = rasterize_projected(
        proj, opac, colors, camera, background=bg, **compositing_rules(cfg), capture=cap,
    )
    if cap.sid.shape[0] == 0:
        return None
    # Per-pair chain rule, feature-major: g_θk = Σ_a g_a J[sid, a, k], with the Jacobian
    # entries gathered per pair once (1-D gathers, reused for all channels).
    n, n_theta = jac.shape[0], jac.shape[2]
    jac_rows_p = _gather_rows(jac.reshape(n, -1).T.contiguous(), cap.sid).unbind(0)  # 6·nθ × [M]
    rows = None  # per pair: squared gradients of (θ..., opacity, colour) summed over channels
    for ch, weight in enumerate(cw):
        if weight == 0.0:
            continue
        (gp,) = torch.autograd.grad(
            (rgb, depth), cap.feats, grad_outputs=_grad_outputs(rgb, depth, ch),
            retain_graph=True, create_graph=create_graph,
        )  # [FEAT_DIM, M]: pixel gradient of channel ch w.r.t. each pair's features
        gp_rows = gp.unbind(0)  # one UnbindBackward, not a SelectBackward per row
        g_theta = []
        for k in range(n_theta):
            t = None
            for a, c in enumerate(_GEO_COLS):
                term = gp_rows[c] * jac_rows_p[a * n_theta + k]
                t = term if t is None else t + term
            g_theta.append(t)
        sq = torch.stack(g_theta + [gp_rows[FEAT_OPACITY.start]] + [gp_rows[FEAT_COLOR.start + i] for i in range(3)], 0)
        sq = sq * sq if weight == 1.0 else weight * sq * sq
        rows = sq if rows is None else rows + sq
    return _scatter_rows(rows, cap.sid, n).T


def naive_squared_sum(
    gmap: GaussianMap,
    camera: PinholeCamera,
    X_WC,
    *,
    param_set: str = "fast",
    cfg: RenderConfig | None = None,
    depth_weight: float = 1.0,
) -> dict[str, torch.Tensor]:
    """The (wrong) square of the summed gradient, Σ_c w_c (∂(Σ_p C_pc)/∂θ)², same keys/shapes as
    `fisher_diagonal`; for tests and comparisons only."""
    keys = _keys(param_set)
    cw = _channel_weights(depth_weight)
    cfg = RenderConfig() if cfg is None else cfg
    X_WC = torch.as_tensor(X_WC, dtype=gmap.dtype, device=gmap.device).detach()
    leaves = {
        "means": gmap.means.detach().requires_grad_(True),
        "opacities": gmap.opacities().detach().requires_grad_(True),
        "colors": gmap.colors().detach().requires_grad_(True),
        "log_scales": gmap.log_scales.detach().requires_grad_(True),
    }
    quats = None if gmap.quats is None else gmap.quats.detach()
    out = {k: torch.zeros(len(gmap), gmap.fisher_prior[k].shape[1], dtype=gmap.dtype, device=gmap.device) for k in keys}
    if len(gmap) == 0:
        return out
    with torch.enable_grad():
        rgb, depth, _ = render_gaussians(
            leaves["means"], torch.exp(leaves["log_scales"]), quats, leaves["opacities"],
            leaves["colors"], camera, X_WC, background=map_background(gmap, cfg), eps2d=cfg.eps2d,
            **compositing_rules(cfg),
        )
        sums = [rgb[..., 0].sum(), rgb[..., 1].sum(), rgb[..., 2].sum(), depth.sum()]
        for s, weight in zip(sums, cw):
            if weight == 0.0 or not s.requires_grad:
                continue
            gs = torch.autograd.grad(s, [leaves[k] for k in keys], retain_graph=True, allow_unused=True)
            for k, g in zip(keys, gs):
                if g is not None:
                    out[k] = out[k] + weight * g.reshape(out[k].shape) ** 2
    return out


__all__ = ["PARAM_SETS", "fisher_diagonal", "naive_squared_sum"]
