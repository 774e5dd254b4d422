"""Exact Fisher diagonal against a brute-force Jacobian of the dense renderer, the naive
squared-sum against its own definition, and ∂(Fisher)/∂yaw against finite differences."""

import math

import pytest
import torch

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose, X_WC_torch
from drake_riskview.config import RenderConfig
from drake_riskview.errors import InputError
from drake_riskview.fisher import fisher_diagonal, naive_squared_sum
from drake_riskview.render import compositing_rules
from drake_riskview.render_dense import render_dense
from drake_riskview.splats import GaussianMap

F64 = torch.float64
CAM = PinholeCamera.from_fov(20, 16, math.radians(60.0))
X_BC = X_BC_from_mount([0.1, 0.0, 0.5])
X0 = torch.tensor(X_WC_from_pose(0.0, 0.0, 0.3, X_BC))
NAMES = ("means", "opacities", "colors", "log_scales")


def tiny_map(kind="iso", n=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = X0[:3, 3] + 2.0 * X0[:3, 2] + 0.4 * torch.randn(n, 3, generator=g, dtype=F64)
    width = 1 if kind == "iso" else 3
    log_scales = torch.log(0.05 + 0.2 * torch.rand(n, width, generator=g, dtype=F64))
    quats = torch.randn(n, 4, generator=g, dtype=F64) if kind == "rot" else None
    return GaussianMap(means, log_scales, torch.randn(n, generator=g, dtype=F64),
                       0.5 * torch.randn(n, 3, generator=g, dtype=F64), quats=quats)


def brute_jacobians(gmap, depth_weight, cfg=None):
    """Jacobians [P·3 + P, N, d] of (rgb, √w·depth) w.r.t. each block, by autograd on render_dense."""
    cfg = RenderConfig() if cfg is None else cfg

    def f(m, o, c, ls):
        rgb, d, _ = render_dense(m, torch.exp(ls), gmap.quats, o[:, 0], c, CAM, X0,
                                 background=cfg.background, eps2d=cfg.eps2d, **compositing_rules(cfg))
        return torch.cat([rgb.reshape(-1), math.sqrt(depth_weight) * d.reshape(-1)])

    inputs = (gmap.means, gmap.opacities()[:, None].detach(), gmap.colors().detach(), gmap.log_scales)
    return dict(zip(NAMES, torch.autograd.functional.jacobian(f, inputs, vectorize=True, strategy="forward-mode")))


@pytest.mark.parametrize("kind", ["iso", "axis", "rot"])
@pytest.mark.parametrize("depth_weight", [1.0, 0.3])
@pytest.mark.parametrize("create_graph", [False, True])  # compiled chain rule / torch ops
def test_matches_brute_force_jacobian(kind, depth_weight, create_graph):
    _check_against_brute_force(tiny_map(kind), RenderConfig(), depth_weight, create_graph)


@pytest.mark.parametrize("create_graph", [False, True])
def test_matches_brute_force_jacobian_where_pixels_stop_early(create_graph):
    """An early stop that cuts pairs in most covered pixels: the compiled pass and the torch ops
    stop where the dense renderer does."""
    gmap = tiny_map("iso", n=40, seed=4)
    gmap.opacity_logits.data += 3.0
    cfg = RenderConfig(min_transmittance=0.3)
    _, _, acc = render_dense(gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(), CAM, X0,
                             **compositing_rules(cfg))
    _, _, acc_all = render_dense(gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(), CAM, X0,
                                 **(compositing_rules(cfg) | {"min_transmittance": 0.0}))
    covered = acc_all > 0.5
    assert ((acc_all - acc) > 1e-3)[covered].float().mean() > 0.3  # the stop cuts pairs in many pixels
    _check_against_brute_force(gmap, cfg, 1.0, create_graph)


def _check_against_brute_force(gmap, cfg, depth_weight, create_graph):
    J = brute_jacobians(gmap, depth_weight, cfg)
    kw = {"depth_weight": depth_weight, "create_graph": create_graph, "cfg": cfg}
    full = {k: v.detach() for k, v in fisher_diagonal(gmap, CAM, X0, param_set="full", **kw).items()}
    fast = {k: v.detach() for k, v in fisher_diagonal(gmap, CAM, X0, param_set="fast", **kw).items()}
    assert set(full) == set(NAMES) and set(fast) == {"means", "opacities"}
    for k in NAMES:
        ref = (J[k] ** 2).sum(0)  # Σ over pixels and channels of squared per-pixel gradients
        assert full[k].shape == gmap.fisher_prior[k].shape == ref.shape
        assert ref.abs().max() > 0
        rel = ((full[k] - ref).abs().max() / ref.abs().max()).item()
        assert rel <= 1e-5, (k, rel)
        if k in fast:
            assert torch.allclose(fast[k], full[k], rtol=1e-12, atol=0)


def test_differs_from_naive_squared_sum_which_matches_its_definition():
    gmap = tiny_map("iso", seed=1)
    J = brute_jacobians(gmap, 1.0)
    P = CAM.width * CAM.height
    naive = naive_squared_sum(gmap, CAM, X0, param_set="full")
    exact = fisher_diagonal(gmap, CAM, X0, param_set="full")
    for k in NAMES:
        # rows: rgb pixel-major [P, 3] flattened, then depth [P]; sum over pixels per channel.
        per_channel = torch.cat([J[k][: 3 * P].reshape(P, 3, *J[k].shape[1:]).sum(0),
                                 J[k][3 * P:].sum(0, keepdim=True)])
        ref = (per_channel ** 2).sum(0)
        assert torch.allclose(naive[k], ref, rtol=1e-9, atol=1e-12), k
    rel = (naive["means"] - exact["means"]).abs().max() / exact["means"].abs().max()
    assert rel > 0.5  # badly wrong for means


def test_create_graph_gives_yaw_derivative():
    gmap = tiny_map("iso", seed=2)
    w = torch.rand(len(gmap), 3, generator=torch.Generator().manual_seed(3), dtype=F64)

    def objective(yaw, create_graph):
        X = X_WC_torch(torch.zeros(2, dtype=F64), yaw, X_BC)
        H = fisher_diagonal(gmap, CAM, X, param_set="full", create_graph=create_graph)
        return (H["means"] * w).sum() + H["opacities"].sum() + H["log_scales"].sum() + H["colors"].sum()

    y = torch.tensor(0.3, dtype=F64, requires_grad=True)
    val = objective(y, True)
    (g,) = torch.autograd.grad(val, y)
    with torch.no_grad():
        assert torch.allclose(objective(torch.tensor(0.3, dtype=F64), False), val.detach(), rtol=1e-12)
    h = 1e-6
    fd = (objective(torch.tensor(0.3 + h, dtype=F64), False) - objective(torch.tensor(0.3 - h, dtype=F64), False)) / (2 * h)
    assert abs(g.item()) > 1.0
    assert abs(g.item() - fd.item()) <= 1e-5 * abs(fd.item())


def test_degenerate_inputs_are_zero_not_nan():
    empty = GaussianMap.empty(dtype=F64)
    H = fisher_diagonal(empty, CAM, X0, param_set="full")
    assert all(v.shape[0] == 0 for v in H.values())
    behind = tiny_map("iso", seed=4)
    behind.means = X0[:3, 3] - 2.0 * X0[:3, 2] + 0.1 * torch.randn(len(behind), 3, dtype=F64)
    for fn in (fisher_diagonal, naive_squared_sum):
        H = fn(behind, CAM, X0, param_set="full")
        assert all(torch.equal(v, torch.zeros_like(v)) for v in H.values())
    # A camera inside a splat: finite.
    inside = tiny_map("iso", seed=5)
    inside.means[0] = X0[:3, 3] + 0.2 * X0[:3, 2]
    inside.log_scales[0] = math.log(0.5)
    H = fisher_diagonal(inside, CAM, X0, param_set="full")
    assert all(torch.isfinite(v).all() for v in H.values())


def test_bad_arguments():
    gmap = tiny_map()
    with pytest.raises(InputError, match="param_set"):
        fisher_diagonal(gmap, CAM, X0, param_set="everything")
    with pytest.raises(InputError, match="depth_weight"):
        fisher_diagonal(gmap, CAM, X0, depth_weight=-1.0)


def test_float32_matches_float64():
    gmap = tiny_map("iso", n=40, seed=6)
    a = fisher_diagonal(gmap, CAM, X0, param_set="full")
    b = fisher_diagonal(gmap.to(dtype=torch.float32), CAM, X0.float(), param_set="full")
    for k in NAMES:
        assert ((a[k] - b[k].double()).abs().max() / a[k].abs().max()) < 1e-3, k


@pytest.mark.parametrize("kind", ["iso", "axis", "rot"])
@pytest.mark.parametrize("create_graph", [False, True])  # compiled chain rule / torch ops
def test_scored_splats_get_the_full_values_the_others_zero(kind, create_graph):
    """`scored`: the chain rule for some splats only. Every splat still renders (occludes), so
    the scored rows equal the full call's bit for bit; leaving the others out of the map
    instead changes them (they were occluded)."""
    gmap = tiny_map(kind, n=60, seed=3)
    gmap.opacity_logits.data += 2.0  # opaque enough that splats hide each other
    scored = torch.zeros(len(gmap), dtype=torch.bool)
    scored[::3] = True
    full = fisher_diagonal(gmap, CAM, X0, param_set="full", create_graph=create_graph)
    part = fisher_diagonal(gmap, CAM, X0, param_set="full", create_graph=create_graph, scored=scored)
    alone = fisher_diagonal(gmap.select(scored), CAM, X0, param_set="full")
    for k in NAMES:
        assert torch.equal(part[k][scored], full[k][scored]), k
        assert not part[k][~scored].any(), k
        assert full[k][scored].abs().sum() > 0, k
    assert not torch.allclose(alone["means"], full["means"][scored], rtol=1e-3)
    none = fisher_diagonal(gmap, CAM, X0, scored=torch.zeros(len(gmap), dtype=torch.bool))
    assert all(not v.any() for v in none.values())
    with pytest.raises(InputError, match="scored must be a bool array"):
        fisher_diagonal(gmap, CAM, X0, scored=torch.ones(3, dtype=torch.bool))
