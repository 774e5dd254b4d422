"""The sparse CPU renderer against independent references: the brute-force dense compositor
(same contract, float64, agreement to 1e-10), gsplat's pure-torch projection, finite
differences for gradients (splat tensors and camera pose)."""

import math

import numpy as np
import pytest
import torch

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose, X_WC_torch
from drake_riskview.config import RenderConfig
from drake_riskview.errors import InputError
from drake_riskview.render import (
    gsplat_available,
    gsplat_camera,
    project_gaussians,
    render_gaussians,
    render_map,
)
from drake_riskview.render_dense import covariance_3d, render_dense
from drake_riskview.splats import GaussianMap, random_room_map

F64 = torch.float64
CAM = PinholeCamera.from_fov(32, 24, math.radians(60.0))
X_BC = X_BC_from_mount([0.1, 0.0, 0.5])
X0 = torch.tensor(X_WC_from_pose(0.0, 0.0, 0.3, X_BC))
TOL = 1e-10  # float64: same contract, only summation order differs


def scene(n=40, kind="iso", seed=0, spread=0.5, o_max=1.0):
    """Random splats in front of X0 (about 2 m ahead): means, scales, quats, opacities, colors."""
    g = torch.Generator().manual_seed(seed)
    centre = X0[:3, 3] + 2.0 * X0[:3, 2]  # 2 m along the optical axis
    means = centre + spread * torch.randn(n, 3, generator=g, dtype=F64)
    width = 1 if kind == "iso" else 3
    scales = 0.03 + 0.2 * torch.rand(n, width, generator=g, dtype=F64)
    quats = torch.randn(n, 4, generator=g, dtype=F64) if kind == "rot" else None
    opac = o_max * torch.rand(n, generator=g, dtype=F64)
    colors = torch.rand(n, 3, generator=g, dtype=F64)
    return means, scales, quats, opac, colors


def assert_same(a, b, tol=TOL):
    for x, y, name in zip(a, b, ("rgb", "depth", "alpha")):
        assert torch.isfinite(x).all(), name
        err = (x - y).abs().max().item()
        assert err <= tol, f"{name} differs by {err}"


@pytest.mark.parametrize("kind", ["iso", "axis", "rot"])
def test_matches_dense(kind):
    args = scene(kind=kind)
    kw = {"background": (0.1, 0.2, 0.3)}
    out = render_gaussians(*args, CAM, X0, **kw)
    ref = render_dense(*args, CAM, X0, **kw)
    assert ref[2].max() > 0.5  # the scene really covers pixels
    assert_same(out, ref)


def test_matches_dense_other_rules():
    args = scene(n=60, kind="rot", seed=3)
    kw = {"background": (0.5, 0.5, 0.5), "sigma_extent": 2.0, "eps2d": 0.1, "min_alpha": 0.05,
          "max_alpha": 0.9, "min_transmittance": 0.05}
    assert_same(render_gaussians(*args, CAM, X0, **kw), render_dense(*args, CAM, X0, **kw))


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_depth_order_is_a_stable_sort(dtype):
    """Front to back, equal depths in input order, as a stable sort gives (with many ties)."""
    from drake_riskview.render_dense import depth_order

    g = torch.Generator().manual_seed(2)
    z = (0.1 + torch.randint(0, 50, (3000,), generator=g) * 0.25 + torch.rand(3000, generator=g)
         * (torch.rand(3000, generator=g) < 0.5)).to(dtype)
    assert len(torch.unique(z)) < 2000  # ties
    for zs in (z, z[::2]):  # contiguous and strided
        assert torch.equal(depth_order(zs), torch.from_numpy(np.argsort(zs.numpy(), kind="stable")))


def test_rows_render_as_the_sliced_inputs_do():
    """rows=idx renders what the inputs sliced by idx render, with the same gradients on those
    splats and none on the others."""
    leaves = [t.clone().requires_grad_(True) for t in scene(n=40, kind="rot", seed=8) if t is not None]
    means, scales, quats, opac, colors = leaves
    idx = torch.arange(0, 40, 3)
    out = render_gaussians(means, scales, quats, opac, colors, CAM, X0, rows=idx)
    sum(o.sum() for o in out).backward()
    grads = [t.grad.clone() for t in leaves]
    sliced = [t.detach()[idx].clone().requires_grad_(True) for t in leaves]
    ref = render_gaussians(*sliced, CAM, X0)
    sum(o.sum() for o in ref).backward()
    assert_same(out, ref, tol=1e-12)
    rest = torch.ones(40, dtype=torch.bool)
    rest[idx] = False
    for g, t in zip(grads, sliced):
        assert torch.allclose(g[idx], t.grad, rtol=1e-10, atol=1e-12) and g[rest].abs().max() == 0


def test_render_map_composites_with_every_rule_of_its_config():
    """render_map passes all of its RenderConfig's compositing rules (the early stop included)."""
    from drake_riskview.config import RenderConfig
    from drake_riskview.render import render_map
    from drake_riskview.splats import GaussianMap

    means, scales, _, opac, colors = scene(n=80, seed=6)
    gmap = GaussianMap.from_activated(means, scales, 0.5 + 0.49 * opac, colors)
    cfg = RenderConfig(backend="torch", min_transmittance=0.2, min_alpha=0.02, max_alpha=0.9,
                       sigma_extent=2.5)
    got = render_map(gmap, CAM, X0, cfg)
    want = render_gaussians(gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(), CAM, X0,
                            background=cfg.background, eps2d=cfg.eps2d, min_transmittance=0.2,
                            min_alpha=0.02, max_alpha=0.9, sigma_extent=2.5)
    assert_same(got, want, tol=0.0)


def test_the_early_stop_moves_each_output_by_less_than_min_transmittance():
    """The pairs behind a stopped pixel hold less than min_transmittance of its weight: rgb
    (colours and background in [0, 1]) and alpha move by less than that, depth by less than that
    times the farthest splat's depth; and the stop does cut pairs in this scene."""
    means, scales, _, opac, colors = scene(n=80, seed=6)
    opac = 0.5 + 0.5 * opac
    min_t = 0.02
    stop = render_gaussians(means, scales, None, opac, colors, CAM, X0, min_transmittance=min_t)
    full = render_gaussians(means, scales, None, opac, colors, CAM, X0, min_transmittance=0.0)
    z_max = ((means - X0[:3, 3]) @ X0[:3, 2]).max()
    for a, b, bound in zip(stop, full, (min_t, min_t * z_max, min_t)):
        assert (a - b).abs().max() < bound
    assert ((full[2] - stop[2]) > 1e-3 * min_t).float().mean() > 0.05  # about 1 pixel in 10


def test_edge_cases_behind_overlapping_faint():
    means, scales, _quats, opac, colors = scene(n=30, kind="iso", seed=1)
    behind = X0[:3, 3] - 1.5 * X0[:3, 2] + 0.2 * torch.randn(10, 3, dtype=F64)  # behind the camera
    at_near = (X0[:3, 3] + 0.5 * CAM.near * X0[:3, 2])[None]  # between camera and near plane
    same = means[:1].repeat(5, 1)  # five splats at exactly one spot, different sizes
    means = torch.cat([means, behind, at_near, same])
    k = means.shape[0] - scales.shape[0]
    scales = torch.cat([scales, 0.1 + torch.rand(k, 1, dtype=F64)])
    opac = torch.cat([opac, torch.rand(k, dtype=F64)])
    opac[:5] = 1e-3  # below min_alpha everywhere: no contribution
    opac[5] = 1.0  # clamped to max_alpha
    colors = torch.cat([colors, torch.rand(k, 3, dtype=F64)])
    out = render_gaussians(means, scales, None, opac, colors, CAM, X0)
    assert_same(out, render_dense(means, scales, None, opac, colors, CAM, X0))


def test_faint_splats_change_nothing():
    means, scales, _quats, opac, colors = scene(n=30, seed=2)
    base = render_gaussians(means, scales, None, opac, colors, CAM, X0)
    faint = torch.full((5,), 0.5 / 255.0, dtype=F64)
    out = render_gaussians(
        torch.cat([means, means[:5]]), torch.cat([scales, scales[:5]]), None,
        torch.cat([opac, faint]), torch.cat([colors, colors[:5]]), CAM, X0,
    )
    assert_same(out, base, tol=0.0)


def test_empty_and_all_behind():
    bg = (0.2, 0.4, 0.6)
    for n in (0, 7):
        means = X0[:3, 3] - 2.0 * X0[:3, 2] + torch.zeros(n, 3, dtype=F64)
        rgb, depth, alpha = render_gaussians(
            means, torch.ones(n, 1, dtype=F64) * 0.1, None, torch.full((n,), 0.9, dtype=F64),
            torch.rand(n, 3, dtype=F64), CAM, X0, background=bg,
        )
        assert rgb.shape == (CAM.height, CAM.width, 3)
        assert torch.equal(rgb, torch.tensor(bg, dtype=F64).expand_as(rgb))
        assert torch.equal(depth, torch.zeros_like(depth)) and torch.equal(alpha, torch.zeros_like(alpha))


def test_bad_shapes_raise():
    means, scales, _quats, opac, colors = scene(n=5)
    with pytest.raises(InputError, match="opacities"):
        render_gaussians(means, scales, None, opac[:4], colors, CAM, X0)
    with pytest.raises(InputError, match="X_WC"):
        render_gaussians(means, scales, None, opac, colors, CAM, X0[:3])


def test_projection_matches_gsplat_torch_reference():
    """Means, conics and depths against gsplat's pure-torch EWA projection (float64, 1e-9).

    gsplat takes a world-to-camera viewmat and puts pixel centres at +0.5; `gsplat_camera`
    converts. Splats are kept inside the view so gsplat's off-screen Jacobian clamp is inactive.
    """
    from gsplat.cuda._torch_impl import _fully_fused_projection

    means, scales, quats, _, _ = scene(n=50, kind="rot", seed=4, spread=0.3)
    proj = project_gaussians(means, scales, quats, CAM, X0, eps2d=0.3)
    assert proj.index.numel() == 50
    viewmat, K = gsplat_camera(CAM, X0)
    covars = covariance_3d(scales, quats)
    _radii, means2d, depths, conics, _ = _fully_fused_projection(
        means, covars, viewmat[None], K[None], CAM.width, CAM.height, eps2d=0.3,
    )
    i = proj.index
    assert torch.allclose(proj.mean2d, means2d[0, i] - 0.5, atol=1e-9, rtol=0)
    assert torch.allclose(proj.depth, depths[0, i], atol=1e-12, rtol=0)
    assert torch.allclose(proj.conic, conics[0, i], atol=1e-9, rtol=1e-9)


def test_off_axis_near_splats_clamped_like_gsplat():
    """Splats just past the near plane and far off to the side: the Jacobian is evaluated at the
    view-clamped point (3DGS / gsplat rule), so conics match gsplat's and no splat smears across
    the whole image."""
    from gsplat.cuda._torch_impl import _fully_fused_projection

    g = torch.Generator().manual_seed(7)
    n = 40
    z = CAM.near + 0.05 * torch.rand(n, generator=g, dtype=F64)
    side = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).to(F64)
    x = z * side * (2.0 + 4.0 * torch.rand(n, generator=g, dtype=F64))  # |x/z| >= 2: outside the view
    y = z * (torch.rand(n, generator=g, dtype=F64) - 0.5)
    p_C = torch.stack([x, y, z], 1)
    means = p_C @ X0[:3, :3].T + X0[:3, 3]
    scales = torch.full((n, 1), 0.02, dtype=F64)
    proj = project_gaussians(means, scales, None, CAM, X0, eps2d=0.3)
    viewmat, K = gsplat_camera(CAM, X0)
    _, _, _, conics, _ = _fully_fused_projection(
        means, covariance_3d(scales, None), viewmat[None], K[None], CAM.width, CAM.height, eps2d=0.3,
    )
    assert torch.allclose(proj.conic, conics[0, proj.index], atol=1e-9, rtol=1e-9)
    opac, colors = torch.full((n,), 0.9, dtype=F64), torch.rand(n, 3, generator=g, dtype=F64)
    out = render_gaussians(means, scales, None, opac, colors, CAM, X0)
    assert_same(out, render_dense(means, scales, None, opac, colors, CAM, X0))
    assert out[2].mean() < 0.05  # splats outside the view stay (almost) outside the image


def test_float32_close_to_float64():
    gmap = random_room_map(2000, seed=1, dtype=F64)
    cam = PinholeCamera.from_fov(80, 60, math.radians(60.0), near=0.1)
    X = torch.tensor(X_WC_from_pose(3.0, 2.5, 0.4, X_BC_from_mount([0.15, 0.0, 0.6])))
    a = render_map(gmap, cam, X, RenderConfig(backend="torch"))
    b = render_map(gmap.to(dtype=torch.float32), cam, X.float(), RenderConfig(backend="torch"))
    assert a.alpha.mean() > 0.3  # the view is well covered (off-axis clamp: no smeared near splats)
    for x, y in zip(a, b):
        assert (x - y.double()).abs().max() < 2e-4


def _weighted_loss(fn, args, X, seed=5):
    g = torch.Generator().manual_seed(seed)
    rgb, depth, alpha = fn(*args, CAM, X, background=(0.2, 0.3, 0.4), min_alpha=0.0, sigma_extent=8.0)
    w = [torch.randn(t.shape, generator=g, dtype=F64) for t in (rgb, depth, alpha)]
    return (rgb * w[0]).sum() + (depth * w[1]).sum() + (alpha * w[2]).sum()


@pytest.mark.parametrize("kind", ["iso", "rot"])
def test_gradients_match_dense_and_finite_differences(kind):
    """Autograd gradients w.r.t. every splat tensor and X_WC equal the dense renderer's, and
    directional finite differences (float64, central, h = 1e-6) to 1e-6 relative. min_alpha = 0
    and a wide extent make the image smooth in the parameters."""
    args = [t.clone().requires_grad_(True) for t in scene(n=25, kind=kind, seed=6, o_max=0.95) if t is not None]
    if kind == "iso":
        args.insert(2, None)
    leaves = [t for t in args if t is not None]
    X = X0.clone().requires_grad_(True)
    grads = torch.autograd.grad(_weighted_loss(render_gaussians, args, X), leaves + [X])
    ref = torch.autograd.grad(_weighted_loss(render_dense, args, X), leaves + [X])
    for g, r in zip(grads, ref):
        assert (g - r).abs().max() <= 1e-9 * max(1.0, r.abs().max().item())
    gen = torch.Generator().manual_seed(7)
    h = 1e-6
    with torch.no_grad():
        for j, t in enumerate(leaves + [X]):
            v = torch.randn(t.shape, generator=gen, dtype=F64)
            def at(s, j=j, v=v):
                vals = [u + s * v if k == j else u for k, u in enumerate(leaves + [X])]
                it = iter(vals[:-1])
                a = [None if u is None else next(it) for u in args]
                return _weighted_loss(render_gaussians, a, vals[-1])
            fd = (at(h) - at(-h)) / (2 * h)
            an = (grads[j] * v).sum()
            assert abs(fd - an) <= 1e-6 * max(1.0, abs(an.item())), (j, fd.item(), an.item())


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("min_transmittance", [0.0, 0.05])
def test_compiled_compositing_equals_the_torch_ops(dtype, min_transmittance):
    """The compiled forward and first-order backward (composite_cpu) against the same closed
    form in torch ops (render._composite_torch / _composite_backward_torch), on the pairs of a
    random scene with overlapping splats and a random output gradient, with and without pixels
    that stop early."""
    from drake_riskview import composite_cpu
    from drake_riskview.render import _composite_backward_torch, _composite_torch, _enumerate_pairs, splat_features

    means, scales, _, opac, colors = [None if a is None else a.to(dtype) for a in scene(n=60, seed=11)]
    proj = project_gaussians(means, scales, None, CAM, X0.to(dtype), 0.3)
    rules = (3.0, 1.0 / 255.0, 0.99, min_transmittance)
    pairs = _enumerate_pairs(proj.mean2d, proj.cov2d, proj.conic, opac[proj.index],
                             CAM.height, CAM.width, *rules[:3])
    sid = pairs.sid
    feats = splat_features(proj, opac[proj.index], colors[proj.index])
    assert sid.shape[0] > 5 * CAM.height * CAM.width  # pixels hold several pairs each
    tol = 1e-10 if dtype == F64 else 1e-5
    g_out = torch.randn(5, CAM.height * CAM.width, generator=torch.Generator().manual_seed(3), dtype=dtype)
    # Splat features read through sid, and the same features gathered per pair (fisher.py's case).
    for f, prs in ((feats, pairs), (feats[:, sid].contiguous(), pairs.per_pair())):
        forward = composite_cpu.composite_forward(f.numpy(), prs.rows, *rules)
        want = _composite_torch(f, prs, rules)
        assert (torch.from_numpy(forward[0]).to(dtype) - want).abs().max() <= tol * want.abs().max()
        got = composite_cpu.composite_backward(f.numpy(), prs.rows, g_out.numpy(), forward, *rules)
        want = _composite_backward_torch(f, prs, rules, g_out)
        assert tuple(got.shape) == tuple(f.shape) and want.abs().max() > 0
        for k in range(want.shape[0]):  # each feature row against its own scale
            err = (torch.from_numpy(got[k]) - want[k]).abs().max()
            assert err <= tol * max(want[k].abs().max(), 1e-12), (k, err)


def test_compiled_passes_give_the_same_bits_on_any_number_of_threads(monkeypatch):
    """The kernels' parts are fixed (composite_cpu.PIXEL_BANDS), so one thread and four give
    the same pairs, images and gradients, bit for bit."""
    import os

    from drake_riskview import composite_cpu
    from drake_riskview.render import _enumerate_pairs, splat_features

    means, scales, _, opac, colors = scene(n=80, seed=5)
    proj = project_gaussians(means, scales, None, CAM, X0, 0.3)
    rules = (3.0, 1.0 / 255.0, 0.99, 0.05)
    feats = splat_features(proj, opac[proj.index], colors[proj.index]).numpy()
    g_out = torch.randn(5, CAM.height * CAM.width, generator=torch.Generator().manual_seed(1)).numpy()

    def everything():
        pairs = _enumerate_pairs(proj.mean2d, proj.cov2d, proj.conic, opac[proj.index],
                                 CAM.height, CAM.width, *rules[:3])
        sums, gauss = composite_cpu.composite_forward(feats, pairs.rows, *rules)
        g = composite_cpu.composite_backward(feats, pairs.rows, g_out, (sums, gauss), *rules)
        return (pairs.sid.numpy(), pairs.offsets.numpy(), *pairs.rows[:4], sums, g)

    runs = []
    for cores in (1, 4):
        monkeypatch.setattr(os, "cpu_count", lambda c=cores: c)
        runs.append(everything())
    for a, b in zip(*runs):
        assert a.shape == b.shape and (a == b).all()


def test_pairs_are_grouped_by_pixel_in_depth_order_and_hold_every_rule_passing_pair():
    """_enumerate_pairs against brute force over all (pixel, splat) pairs: every pair passing
    the contract's rules is listed, once, at its pixel, in splat (= depth) order."""
    from drake_riskview.render import _enumerate_pairs

    means, scales, _, opac, _ = scene(n=50, seed=12)
    proj = project_gaussians(means, scales, None, CAM, X0, 0.3)
    o = opac[proj.index]
    ext, min_alpha = 3.0, 1.0 / 255.0
    pairs = _enumerate_pairs(proj.mean2d, proj.cov2d, proj.conic, o, CAM.height, CAM.width,
                             ext, min_alpha, 0.99)
    sid, offsets, pix = pairs.sid, pairs.offsets, pairs.pix()
    assert torch.equal(offsets.diff(), torch.bincount(pix, minlength=CAM.height * CAM.width))
    listed = set(zip(pix.tolist(), sid.tolist()))
    assert len(listed) == pix.shape[0]
    for p in range(CAM.height * CAM.width):
        s = sid[offsets[p]:offsets[p + 1]]
        assert torch.all(s.diff() > 0), p
    v, u = torch.meshgrid(torch.arange(CAM.height, dtype=F64), torch.arange(CAM.width, dtype=F64), indexing="ij")
    d = torch.stack([u.reshape(-1), v.reshape(-1)], -1)[:, None, :] - proj.mean2d[None]  # [P, n, 2]
    A, B, C = proj.conic.unbind(-1)
    maha = A * d[..., 0] ** 2 + 2 * B * d[..., 0] * d[..., 1] + C * d[..., 1] ** 2
    passing = (maha <= ext**2) & (o * torch.exp(-0.5 * maha) >= min_alpha)
    assert passing.sum() > 100
    assert set(map(tuple, torch.nonzero(passing).tolist())) <= listed


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_compiled_isotropic_projection_equals_the_torch_ops(dtype):
    """project_gaussians' compiled closed form (isotropic splats, a pose without gradient)
    against its torch ops: values, and the gradients of a random functional of mean2d, conic and
    depth w.r.t. means and scales; off-axis splats exercise the view clamp."""
    g = torch.Generator().manual_seed(21)
    means, scales, _, _, _ = scene(n=80, seed=13, spread=1.5)
    means = torch.cat([means, X0[:3, 3] + torch.tensor([[2.5, 0.4, 0.6], [-2.2, -0.3, 0.7]], dtype=F64)])
    scales = torch.cat([scales, torch.full((2, 1), 0.1, dtype=F64)])
    X = X0.to(dtype)
    out = []
    for compiled in (True, False):
        m, s = means.to(dtype).requires_grad_(True), scales.to(dtype).requires_grad_(True)
        proj = project_gaussians(m, s, None, CAM, X, 0.3, compiled=compiled)
        w = [torch.randn(t.shape, generator=torch.Generator().manual_seed(5 + k), dtype=F64).to(dtype)
             for k, t in enumerate((proj.mean2d, proj.conic, proj.depth))]
        loss = (proj.mean2d * w[0]).sum() + (proj.conic * w[1]).sum() + (proj.depth * w[2]).sum()
        out.append((proj, torch.autograd.grad(loss, [m, s])))
    (pc, gc), (pt, gt) = out
    assert torch.equal(pc.index, pt.index) and pc.index.shape[0] >= 60
    x_over_z = (pt.mean2d[:, 0] - CAM.cx) / CAM.fx
    assert (x_over_z.abs() > 1.0).any()  # some splats lie beyond the clamp
    tol = 1e-10 if dtype == F64 else 2e-4
    for a, b in [(pc.mean2d, pt.mean2d), (pc.cov2d, pt.cov2d), (pc.conic, pt.conic), (pc.depth, pt.depth),
                 *zip(gc, gt)]:
        assert (a - b).abs().max() <= tol * max(1.0, b.abs().max().item()), (a - b).abs().max()


def test_gradient_wrt_yaw_matches_finite_difference():
    means, scales, _, opac, colors = scene(n=40, seed=8)

    def loss(yaw):
        X = X_WC_torch(torch.zeros(2, dtype=F64), yaw, X_BC)
        rgb, depth, _alpha = render_gaussians(means, scales, None, opac, colors, CAM, X, min_alpha=0.0, sigma_extent=8.0)
        return (rgb[..., 0] * torch.linspace(0, 1, CAM.width, dtype=F64)).sum() + depth.sum()

    y = torch.tensor(0.3, dtype=F64, requires_grad=True)
    (g,) = torch.autograd.grad(loss(y), y)
    h = 1e-6
    fd = (loss(torch.tensor(0.3 + h, dtype=F64)) - loss(torch.tensor(0.3 - h, dtype=F64))) / (2 * h)
    assert abs(g.item()) > 1e-3
    assert abs(g.item() - fd.item()) <= 1e-6 * abs(fd.item())


def test_render_map_and_config():
    means, scales, _, opac, colors = scene(n=30, seed=9)
    gmap = GaussianMap.from_activated(means, scales, opac.clamp(1e-4, 1 - 1e-4), colors.clamp(1e-4, 1 - 1e-4))
    cfg = RenderConfig(backend="torch", background=[0.3, 0.3, 0.3], sigma_extent=2.5)
    out = render_map(gmap, CAM, X0, cfg)
    ref = render_dense(gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(), CAM, X0,
                       background=(0.3, 0.3, 0.3), sigma_extent=2.5)
    assert_same(out, ref)
    with pytest.raises(InputError, match="backend"):
        render_map(gmap, CAM, X0, RenderConfig(backend="vulkan"))


@pytest.mark.skipif(gsplat_available(), reason="checks the no-CUDA error path")
def test_gsplat_backend_without_cuda_raises():
    gmap = random_room_map(10, dtype=torch.float32)
    with pytest.raises(InputError, match="CUDA"):
        render_map(gmap, CAM, X0.float(), RenderConfig(backend="gsplat"))
    # "auto" falls back to the CPU renderer.
    out = render_map(gmap, CAM, X0.float(), RenderConfig(backend="auto"))
    assert out.rgb.shape == (CAM.height, CAM.width, 3)


@pytest.mark.skipif(not gsplat_available(), reason="gsplat's rasterizer needs CUDA")
def test_gsplat_backend_close_to_cpu():  # pragma: no cover - needs a GPU
    gmap = random_room_map(3000, seed=2)
    cam = PinholeCamera.from_fov(80, 60, math.radians(60.0), near=0.1)
    X = torch.tensor(X_WC_from_pose(3.0, 2.5, 0.4, X_BC_from_mount([0.15, 0.0, 0.6])), dtype=torch.float32)
    cpu = render_map(gmap, cam, X, RenderConfig(backend="torch"))
    gpu = render_map(gmap.to("cuda"), cam, X.cuda(), RenderConfig(backend="gsplat"))
    # Different cut-offs (gsplat: 3.33σ tiles, early stop at T < 1e-4): close, not equal.
    assert (cpu.rgb - gpu.rgb.cpu()).abs().mean() < 0.02
    assert (cpu.alpha - gpu.alpha.cpu()).abs().mean() < 0.02
