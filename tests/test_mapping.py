"""Online splat mapping (mapping.py) and image metrics (metrics_image.py).

References: closed-form back-projection for seeding, planted geometry for densification and
pruning, fisher_diagonal recomputed on the final map for the prior bookkeeping, Monte Carlo for
the pose-noise statistics, and held-out Drake renders of tiny_room for reconstruction quality.
"""

import math

import numpy as np
import pytest
import torch

from drake_riskview.camera import PinholeCamera, X_WC_from_pose, X_BC_from_mount, backproject_depth
from drake_riskview.config import MappingConfig, RenderConfig
from drake_riskview.errors import InputError
from drake_riskview import metrics_image as MI
from drake_riskview.camera import frustum_mask
from drake_riskview.mapping import FRUSTUM_PAD_PX, SplatMapper, add_view_to_prior
from drake_riskview.splats import GaussianMap



@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Mapping runs many small ops; on a loaded 2-core machine two intra-op threads made it ~15x
    slower (measured), so these tests run single-threaded and restore the setting afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


CAM = PinholeCamera.from_fov(32, 24, math.radians(60.0), 0.1, 8.0)
X_BC = X_BC_from_mount([0.0, 0.0, 1.0])


def plane_frame(cam=CAM, z=2.0, seed=0):
    """A fronto-parallel wall at depth z with a smooth colour pattern: (rgb [H,W,3], depth [H,W])."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    rgb = np.stack([0.2 + 0.6 * u / cam.width, 0.3 + 0.4 * v / cam.height,
                    0.5 + 0.0 * u], -1).astype(np.float32)
    return rgb, np.full((cam.height, cam.width), z, np.float32)


def test_seeding_matches_closed_form():
    cfg = MappingConfig(iterations_per_keyframe=0, seed_stride=4, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    X = X_WC_from_pose(0.5, -0.2, 0.3, X_BC)
    st = m.add_keyframe(rgb, depth, X)
    p_ref, pix = backproject_depth(depth, CAM, X, stride=4)
    assert st.added == len(p_ref) == len(m.map) and st.pruned == 0
    np.testing.assert_allclose(m.map.means.numpy(), p_ref, atol=1e-5)
    sigma = cfg.init_scale_factor * 4 * 2.0 / CAM.fx
    np.testing.assert_allclose(m.map.scales().numpy().ravel(), sigma, rtol=1e-5)
    np.testing.assert_allclose(m.map.colors().numpy(), rgb[pix[:, 0], pix[:, 1]], atol=1e-5)
    np.testing.assert_allclose(m.map.opacities().numpy(), cfg.init_opacity, rtol=1e-5)
    # Zero prior for fresh splats.
    assert all(float(v.abs().sum()) == 0.0 for v in m.map.fisher_prior.values())


def test_invalid_depth_is_masked_and_uint8_accepted():
    cfg = MappingConfig(iterations_per_keyframe=5, seed_stride=2)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    depth[:, :8] = np.nan
    depth[:6, :] = np.inf
    depth[-4:, :] = 0.0
    depth[10, 20] = 50.0  # beyond far
    st = m.add_keyframe((rgb * 255).astype(np.uint8), depth, X_WC_from_pose(0, 0, 0, X_BC))
    ok = np.isfinite(depth) & (depth >= CAM.near) & (depth <= CAM.far)
    assert st.added == int(ok[::2, ::2].sum())
    assert math.isfinite(st.loss_initial) and math.isfinite(st.loss_final)
    assert torch.isfinite(m.map.means).all()


def test_optimisation_reduces_loss_and_fits_the_frame():
    m = SplatMapper(CAM, MappingConfig(iterations_per_keyframe=40), RenderConfig())
    rgb, depth = plane_frame()
    X = X_WC_from_pose(0, 0, 0, X_BC)
    st = m.add_keyframe(rgb, depth, X)
    assert st.loss_final < 0.6 * st.loss_initial
    r, d, a = m.render(X)
    inner = (slice(3, -3), slice(3, -3))
    assert MI.psnr(r.numpy()[inner], rgb[inner]) > 25.0
    assert MI.depth_mae(d.numpy()[inner], depth[inner]) < 0.1


def test_densify_adds_only_where_the_map_is_wrong():
    # Geometry only here (the colour criterion has its own test below).
    cfg = MappingConfig(iterations_per_keyframe=10, seed_stride=2, prune_opacity=0.0,
                        prune_scale=1e9, densify_color_error=0.0)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    X = X_WC_from_pose(0, 0, 0, X_BC)
    m.add_keyframe(rgb, depth, X)
    n1 = len(m.map)
    # A box appears in front of the wall in a block of pixels.
    rgb2, depth2 = rgb.copy(), depth.copy()
    rows, cols = slice(8, 16), slice(10, 20)
    depth2[rows, cols] = 1.0
    rgb2[rows, cols] = [0.9, 0.1, 0.1]
    st = m.add_keyframe(rgb2, depth2, X)
    assert st.pruned == 0 and st.added >= 0.8 * (8 * 10 / 4)  # most of the box's lattice pixels
    # The new splats were born on the box face (the optimiser moves them a little).
    p_C = (m.map.means[n1:].double().numpy() - X[:3, 3]) @ X[:3, :3]
    assert np.all(np.abs(p_C[:, 2] - 1.0) < 0.05), "new splats must sit on the box face"
    u = CAM.fx * p_C[:, 0] / p_C[:, 2] + CAM.cx
    v = CAM.fy * p_C[:, 1] / p_C[:, 2] + CAM.cy
    assert np.all((u > 9.0) & (u < 20.0) & (v > 7.0) & (v < 16.0))
    # The same frame again: the map now explains it; only a few edge pixels may still be off.
    st3 = m.add_keyframe(rgb2, depth2, X)
    assert st3.added <= 0.05 * (CAM.height // 2) * (CAM.width // 2)


@pytest.mark.parametrize("threshold", [0.0, 0.2])
def test_densify_on_colour_error(threshold):
    """Same wall, same depth, but a block of the second frame changed colour: only with
    densify_color_error on do splats get added, and then on the block's lattice pixels."""
    cfg = MappingConfig(iterations_per_keyframe=10, seed_stride=2, prune_opacity=0.0, prune_scale=1e9,
                        densify_color_error=threshold, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    X = X_WC_from_pose(0, 0, 0, X_BC)
    m.add_keyframe(rgb, depth, X)
    n1 = len(m.map)
    rgb2 = rgb.copy()
    rgb2[8:16, 10:20] = [0.9, 0.1, 0.1]
    st = m.add_keyframe(rgb2, depth, X)
    if threshold <= 0:
        assert st.added <= 2
        return
    assert st.added >= 0.8 * (8 * 10 / 4)
    p_C = (m.map.means[n1:].double().numpy() - X[:3, 3]) @ X[:3, :3]
    u = CAM.fx * p_C[:, 0] / p_C[:, 2] + CAM.cx
    v = CAM.fy * p_C[:, 1] / p_C[:, 2] + CAM.cy
    assert np.all((u > 8.5) & (u < 20.5) & (v > 6.5) & (v < 16.5))


def test_prune_transparent_huge_and_keeps_good():
    rgb, depth = plane_frame()
    X = X_WC_from_pose(0, 0, 0, X_BC)
    p = torch.tensor([[2.0, 0.0, 1.0], [2.0, 0.1, 1.1], [2.0, -0.2, 0.9]], dtype=torch.float32)
    init = GaussianMap.from_activated(
        p, torch.tensor([[0.05], [2.0], [0.05]]), torch.tensor([0.5, 0.5, 1e-4]),
        torch.full((3, 3), 0.5),
    )
    cfg = MappingConfig(iterations_per_keyframe=1, lr_opacities=0.0, lr_scales=0.0,
                        lr_means=0.0, lr_colors=0.0, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig(), initial_map=init)
    st = m.add_keyframe(rgb, depth, X)
    # The huge (2 m) and the transparent (1e-4) splats go; the good one stays.
    assert st.pruned >= 2
    assert any(torch.allclose(q, p[0]) for q in m.map.means)
    assert not any(torch.allclose(q, p[1]) or torch.allclose(q, p[2]) for q in m.map.means)


def test_window_prefers_overlapping_keyframes():
    cfg = MappingConfig(iterations_per_keyframe=2, window=2, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    m.add_keyframe(rgb, depth, X_WC_from_pose(0, 0, 0.0, X_BC))  # 0: looks along +x
    m.add_keyframe(rgb, depth, X_WC_from_pose(0, 0, math.pi, X_BC))  # 1: looks along -x
    st = m.add_keyframe(rgb, depth, X_WC_from_pose(0.05, 0, 0.05, X_BC))  # 2: like 0
    assert st.window == [2, 0]
    st = m.add_keyframe(rgb, depth, X_WC_from_pose(-0.05, 0, math.pi - 0.05, X_BC))  # 3: like 1
    assert st.window == [3, 1]


def test_determinism_and_seed_dependence():
    rgb, depth = plane_frame()
    poses = [X_WC_from_pose(0, 0, 0, X_BC), X_WC_from_pose(0.1, 0.05, 0.1, X_BC)]

    def run(seed):
        cfg = MappingConfig(iterations_per_keyframe=5, pose_noise_xyz=0.02, pose_noise_rot=0.01,
                            seed=seed)
        m = SplatMapper(CAM, cfg, RenderConfig())
        for X in poses:
            m.add_keyframe(rgb, depth, X)
        return m.map

    a, b, c = run(3), run(3), run(4)
    for k in ("means", "log_scales", "opacity_logits", "sh0"):
        assert torch.equal(getattr(a, k), getattr(b, k))
    for k in a.fisher_prior:
        assert torch.equal(a.fisher_prior[k], b.fisher_prior[k])
    assert len(a) != len(c) or not torch.equal(a.means, c.means)


def test_pose_noise_statistics_monte_carlo():
    sx, sr = 0.05, 0.02
    m = SplatMapper(CAM, MappingConfig(pose_noise_xyz=sx, pose_noise_rot=sr, seed=1), RenderConfig())
    X = X_WC_from_pose(1.0, 2.0, 0.7, X_BC)
    dp, ang = [], []
    for _ in range(3000):
        Y = m._noisy_pose(X)
        R = Y[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
        dp.append(Y[:3, 3] - X[:3, 3])
        ang.append(math.acos(np.clip((np.trace(X[:3, :3].T @ R) - 1) / 2, -1, 1)))
    dp = np.array(dp)
    np.testing.assert_allclose(dp.std(0), sx, rtol=0.08)
    np.testing.assert_allclose(np.abs(dp.mean(0)), 0, atol=4 * sx / math.sqrt(3000))
    # |w| of an isotropic 3-D normal with std σ has mean 2σ√(2/π) (Maxwell distribution).
    np.testing.assert_allclose(np.mean(ang), 2 * sr * math.sqrt(2 / math.pi), rtol=0.05)
    # No noise configured: the pose is used exactly.
    m0 = SplatMapper(CAM, MappingConfig(), RenderConfig())
    assert np.array_equal(m0._noisy_pose(X), X)


def test_fisher_prior_is_running_sum_of_training_views():
    from drake_riskview.fisher import fisher_diagonal

    rgb, depth = plane_frame()
    X1, X2 = X_WC_from_pose(0, 0, 0, X_BC), X_WC_from_pose(0.0, 0.3, -0.4, X_BC)
    # Pruning by opacity / size off, so rows stay aligned: old splats first, then the new ones.
    cfg = MappingConfig(iterations_per_keyframe=3, seed_stride=3, prune_opacity=0.0,
                        prune_scale=1e9, frustum_margin=0.0)
    m = SplatMapper(CAM, cfg, RenderConfig())
    m.add_keyframe(rgb, depth, X1)
    prior1 = {k: v.clone() for k, v in m.map.fisher_prior.items()}
    n1 = len(m.map)
    assert float(prior1["means"].sum()) > 0
    st = m.add_keyframe(rgb, depth, X2)
    assert st.added > 0 and st.pruned == 0
    g = m.map
    # Independent recomputation of view 2's information on the final map (culling off).
    H2 = fisher_diagonal(g, CAM, torch.as_tensor(X2, dtype=g.dtype), param_set="full",
                         depth_weight=cfg.depth_weight)
    for k in ("means", "opacities", "colors", "log_scales"):
        expect = H2[k].clone()
        expect[:n1] += prior1[k]
        tol = 1e-5 * float(expect.abs().max())
        np.testing.assert_allclose(g.fisher_prior[k].numpy(), expect.numpy(), rtol=1e-4, atol=tol)
    # New splats started with zero prior: theirs is exactly view 2's information.
    np.testing.assert_allclose(g.fisher_prior["means"][n1:].numpy(), H2["means"][n1:].numpy(),
                               rtol=1e-4, atol=1e-5 * float(H2["means"].abs().max()))


def test_frustum_mask_and_prior_helper():
    X = torch.as_tensor(X_WC_from_pose(0, 0, 0, X_BC), dtype=torch.float32)
    pts = torch.tensor([[2.0, 0.0, 1.0], [-2.0, 0.0, 1.0], [2.0, 5.0, 1.0], [0.05, 0.0, 1.0]])
    assert frustum_mask(pts, CAM, X, 1.3, pad_px=FRUSTUM_PAD_PX).tolist() == [True, False, False, False]
    g = GaussianMap.from_activated(pts, torch.full((4, 1), 0.05), torch.full((4,), 0.8),
                                   torch.full((4, 3), 0.5))
    prior = add_view_to_prior(g, CAM, X, RenderConfig(), 1.0, 1.3)
    assert float(prior["means"][0].sum()) > 0 and float(prior["means"][1:].abs().sum()) == 0


@pytest.mark.parametrize(
    "rgb_shape, depth_shape, X, needle",
    [
        ((24, 32), (24, 32), None, "rgb must be"),
        ((24, 32, 4), (24, 32), None, "RGBA"),
        ((24, 32, 3), (32, 24), None, "depth must be"),
        ((24, 32, 3), (24, 32), np.eye(3), "X_WC must be"),
        ((24, 32, 3), (24, 32), np.diag([1.0, 1.0, 2.0, 1.0]), "rigid"),
        ((24, 32, 3), (24, 32), np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_bad_input_raises(rgb_shape, depth_shape, X, needle):
    m = SplatMapper(CAM, MappingConfig(), RenderConfig())
    with pytest.raises(InputError, match=needle):
        m.add_keyframe(np.zeros(rgb_shape, np.float32), np.ones(depth_shape, np.float32),
                       np.eye(4) if X is None else X)


def test_bad_values_raise():
    m = SplatMapper(CAM, MappingConfig(), RenderConfig())
    rgb, depth = plane_frame()
    X = np.eye(4)
    for bad in (np.full_like(depth, np.nan), np.zeros_like(depth), np.full_like(depth, np.inf)):
        with pytest.raises(InputError, match="no valid pixel"):
            m.add_keyframe(rgb, bad, X)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        m.add_keyframe(rgb * 255.0, depth, X)
    with pytest.raises(InputError, match="positive"):
        SplatMapper(CAM, MappingConfig(seed_stride=0))
    assert m.num_keyframes == 0 and len(m.map) == 0


def test_background_is_the_median_sky_colour():
    """Pixels with depth beyond far (Drake: +inf) set the background to their per-channel median
    (one outlier among the subsampled sky pixels does not move it); the map renders it where
    it is empty. fit_background off: the renderer's background, sky pixels ignored."""
    rgb, depth = plane_frame()
    sky = np.array([0.8, 0.9, 1.0], np.float32)
    rgb[:10], depth[:10] = sky, np.inf
    rgb[0, 0] = 0.0  # an outlier on the subsampling lattice
    X = X_WC_from_pose(0, 0, 0, X_BC)
    cfg = MappingConfig(iterations_per_keyframe=10, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig())
    m.add_keyframe(rgb, depth, X)
    assert torch.equal(m.background, torch.as_tensor(sky))
    assert torch.equal(m.map.background, m.background)  # the map carries it (render_map, .ply)
    again = SplatMapper(CAM, cfg, RenderConfig(), initial_map=m.map.clone())
    assert torch.equal(again.background, m.background)
    r, _, a = m.render(X)
    empty = a.numpy() < 0.01
    assert empty[:4].mean() > 0.9
    np.testing.assert_allclose(r.numpy()[empty], np.broadcast_to(sky, r.numpy()[empty].shape), atol=0.01)
    m0 = SplatMapper(CAM, MappingConfig(iterations_per_keyframe=10, update_fisher_prior=False,
                                        fit_background=False), RenderConfig(background=[0.0, 0.0, 0.0]))
    m0.add_keyframe(rgb, depth, X)
    assert float(m0.background.abs().sum()) == 0.0 and m0.map.background is None
    assert float(m0.render(X)[0][:4].max()) < 0.1


@pytest.mark.parametrize("fit_background", [True, False])
def test_keyframe_loss_is_the_two_masked_means(fit_background):
    """The keyframe loss against its definition with boolean masks: the mean L1 colour over the
    valid pixels (and the sky ones with fit_background) and channels + depth_weight × the mean
    L1 depth over the valid ones; NaN, 0 and +inf depth pixels change nothing."""
    rgb, depth = plane_frame()
    rgb[:6], depth[:6] = 0.9, np.inf  # sky
    depth[:, :5], depth[-3:] = np.nan, 0.0
    cfg = MappingConfig(iterations_per_keyframe=3, update_fisher_prior=False, depth_weight=0.7,
                        fit_background=fit_background)
    m = SplatMapper(CAM, cfg, RenderConfig())
    m.add_keyframe(rgb, depth, X_WC_from_pose(0, 0, 0, X_BC))
    kf = m._keyframes[0]
    with torch.no_grad():
        got = float(m._window_loss(kf))
        r, d, _ = m.render(kf.X_WC.numpy())
    valid = np.isfinite(depth) & (depth >= CAM.near) & (depth <= CAM.far)
    colour = (valid | np.isinf(depth)) if fit_background else valid
    err = np.abs(r.numpy() - rgb)
    want = err[colour].mean() + 0.7 * np.abs(d.numpy() - depth)[valid].mean()
    assert got == pytest.approx(want, rel=1e-5)


def _consistent_frames(cam, poses, seed=0):
    """RGB-D frames [(rgb [H,W,3], depth [H,W] m)] of one fixed random splat room, rendered at
    `poses` [4, 4] with the map's own renderer (so all frames agree with one scene)."""
    from drake_riskview.splats import random_room_map

    gt = random_room_map(3000, room_size=(4.0, 4.0, 2.0), seed=seed)
    out = []
    for X in poses:
        with torch.no_grad():
            r, d, a = SplatMapper(cam, MappingConfig(), RenderConfig(), initial_map=gt).render(X)
        dn = (d / a.clamp_min(1e-6)).numpy()
        out.append((r.numpy().clip(0, 1), np.where(a.numpy() > 0.5, dn, np.inf).astype(np.float32)))
    return out


def test_refine_lowers_the_loss_on_its_keyframes_and_is_deterministic():
    Xs = [X_WC_from_pose(2.0, 2.0, yaw, X_BC) for yaw in (0.0, 0.5, 1.0, 1.5)]
    frames = _consistent_frames(CAM, Xs)

    def run(epochs):
        cfg = MappingConfig(iterations_per_keyframe=2, window=2, refine_epochs=epochs, update_fisher_prior=False)
        m = SplatMapper(CAM, cfg, RenderConfig())
        for (rgb, d), X in zip(frames, Xs):
            m.add_keyframe(rgb, d, X)
        before = [m.keyframe_loss([i]) for i in range(len(Xs))]
        st = m.refine()
        return m, before, st

    m, before, st = run(8)
    after = [m.keyframe_loss([i]) for i in range(len(Xs))]
    assert st.keyframes == 4 and st.iterations == 8 * 4 and st.num_splats == len(m.map)
    assert np.mean(after) < 0.8 * np.mean(before), (before, after)
    assert all(a < b for a, b in zip(after, before)), (before, after)
    # keyframe_loss is the mapping loss, recomputed here from plain renders.
    rgb, d = frames[1]
    r, dh, _ = m.render(Xs[1])
    ok, sky = np.isfinite(d), np.isinf(d)
    l_c = np.abs(r.numpy() - rgb).mean(-1)[ok | sky].mean()
    l_d = np.abs(dh.numpy() - d)[ok].mean()
    assert m.keyframe_loss([1]) == pytest.approx(l_c + m.cfg.depth_weight * l_d, rel=1e-4)
    m2, _, _ = run(8)
    for k in ("means", "log_scales", "opacity_logits", "sh0"):
        assert torch.equal(getattr(m.map, k), getattr(m2.map, k))
    m0, before0, st0 = run(0)
    assert st0.iterations == 0 and st0.pruned == 0
    assert [m0.keyframe_loss([i]) for i in range(len(Xs))] == before0


def test_points_seen_by_depth_test_and_frustum():
    """A wall at z = 2 m seen head-on: points on it inside the image are seen; points behind it
    (occluded), in front of it (free space), outside the image or behind the camera are not;
    an invalid pixel sees nothing. seen_by_keyframes is the OR over keyframes."""
    from drake_riskview.mapping import points_seen_by

    rgb, depth = plane_frame()
    valid = np.ones_like(depth, bool)
    valid[:, :4] = False
    X = X_WC_from_pose(0, 0, 0, X_BC)

    def at(u, v, z):  # world point on the ray through pixel (u, v) at camera depth z
        p_C = np.array([(u - CAM.cx) / CAM.fx * z, (v - CAM.cy) / CAM.fy * z, z])
        return X[:3, :3] @ p_C + X[:3, 3]

    pts = np.array([at(10, 10, 2.0), at(10, 10, 2.05), at(10, 10, 3.0), at(10, 10, 1.0),
                    at(40, 10, 2.0), at(2, 10, 2.0), at(10, 10, -2.0)])
    got = points_seen_by(pts, depth, valid, X, CAM, 0.1)
    assert got.tolist() == [True, True, False, False, False, False, False]
    m = SplatMapper(CAM, MappingConfig(iterations_per_keyframe=0, update_fisher_prior=False), RenderConfig())
    m.add_keyframe(rgb, depth, X)
    X2 = X_WC_from_pose(0, 0, math.pi, X_BC)  # looks the other way: sees its own wall only
    m.add_keyframe(rgb, depth, X2)
    behind = X2[:3, :3] @ np.array([0.0, 0.0, 2.0]) + X2[:3, 3]
    assert m.seen_by_keyframes(np.vstack([pts[:3], behind]), 0.1).tolist() == [True, True, False, True]


def test_bad_mapping_config_raises():
    for kw, needle in [({"refine_epochs": -1}, "refine_epochs"), ({"refine_lr_factor": 0.0}, "refine_lr_factor"),
                       ({"iterations_per_keyframe": -1}, "iterations_per_keyframe"),
                       ({"window": 0}, "window")]:
        with pytest.raises(InputError, match=needle):
            SplatMapper(CAM, MappingConfig(**kw), RenderConfig())


# ------------------------------------------------------------------------------------------------
# Metrics
# ------------------------------------------------------------------------------------------------
def test_metrics_closed_forms(rng):
    gt = rng.uniform(0.2, 0.8, (20, 30, 3))
    assert MI.psnr(gt, gt) == math.inf
    assert MI.psnr(gt + 0.1, gt) == pytest.approx(20.0, abs=1e-6)  # -20 log10(0.1)
    half = np.zeros(gt.shape[:2], dtype=bool)
    half[:10] = True
    off = gt + np.where(half[..., None], 0.1, 0.15)  # masked pixels 0.1 off, the others 0.15
    assert MI.psnr(off, gt, mask=half) == pytest.approx(20.0, abs=1e-6)
    with pytest.raises(InputError, match="mask"):
        MI.psnr(off, gt, mask=np.zeros(gt.shape[:2], dtype=bool))
    assert MI.ssim(gt, gt) == pytest.approx(1.0)
    assert MI.ssim(rng.uniform(0, 1, gt.shape), gt) < 0.5
    u8 = (gt * 255).round().astype(np.uint8)
    assert MI.psnr(u8, u8.astype(float) / 255.0) == math.inf
    d_gt = np.full((4, 5), 2.0)
    d_gt[0, 0], d_gt[0, 1], d_gt[0, 2] = np.nan, np.inf, 0.0
    pred = d_gt.copy()
    pred[~np.isfinite(pred)] = 7.0
    pred[1:, :] += 0.25
    pred[0, 3:] -= 0.5
    # Valid gt pixels: 17 of 20 (3 invalid); errors: 15 × 0.25 + 2 × 0.5.
    assert MI.depth_mae(pred, d_gt) == pytest.approx((15 * 0.25 + 2 * 0.5) / 17)
    assert math.isnan(MI.depth_mae(pred, np.zeros((4, 5))))
    with pytest.raises(InputError):
        MI.psnr(gt[..., :2], gt[..., :2])
    with pytest.raises(InputError):
        MI.depth_mae(pred[:2], d_gt)


def test_lpips_is_skipped_without_local_weights(rng):
    gt = rng.uniform(0, 1, (16, 16, 3))
    ok, why = MI.lpips_status()
    val, note = MI.lpips_distance(gt, gt)
    if ok:
        assert val == pytest.approx(0.0, abs=1e-6) and note == "ok"
    else:
        assert val is None and note.startswith("skipped: ") and note == why
    met = MI.image_metrics(gt, gt, np.ones((16, 16)), np.ones((16, 16)))
    assert met.psnr == math.inf and met.depth_mae == 0.0


# ------------------------------------------------------------------------------------------------
# End to end: Drake frames of tiny_room
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_mapping_tiny_room_heldout_quality():
    """Map 10 keyframes along tiny_room's reference path (80×60), then render 8 held-out views
    within 0.3 m / 0.5 rad of the path. Measured here: mean PSNR ≈ 23 dB, depth MAE ≈ 0.088 m.
    Bounds: mean PSNR ≥ 19 dB, mean depth MAE ≤ 0.15 m."""
    from drake_riskview.config import SCENARIOS_DIR, load_scenario
    from drake_riskview.robot import RgbdRig

    s = load_scenario(SCENARIOS_DIR / "tiny_room.yaml")
    s.camera.width, s.camera.height = 80, 60
    rig = RgbdRig(s)
    cam = rig.camera
    m = SplatMapper(cam, MappingConfig(), RenderConfig())
    wp = np.array(s.reference_waypoints)
    poses = []
    for a, b in zip(wp[:-1], wp[1:]):
        h = math.atan2(b[1] - a[1], b[0] - a[0])
        poses += [(*(a + f * (b - a)), h) for f in np.linspace(0, 1, 5, endpoint=False)]
    for k, (x, y, h) in enumerate(poses):
        rgb, dep, X = rig.render(x, y, h + 0.6 * math.sin(1.7 * k))
        st = m.add_keyframe(rgb, dep, X)
        assert math.isfinite(st.loss_final)
    r = np.random.default_rng(1)
    ps, ds = [], []
    for _ in range(8):
        x, y, h = poses[r.integers(len(poses))]
        x, y, h = x + r.uniform(-0.3, 0.3), y + r.uniform(-0.3, 0.3), h + r.uniform(-0.5, 0.5)
        rgb, dep, X = rig.render(x, y, h)
        pr, pd, _ = m.render(X)
        ps.append(MI.psnr(pr.numpy(), rgb))
        ds.append(MI.depth_mae(pd.numpy(), dep, near=cam.near, far=cam.far))
    assert np.mean(ps) >= 19.0, ps
    assert np.mean(ds) <= 0.15, ds


def test_current_prior_is_every_keyframe_at_the_current_parameters_and_candidate_resolution():
    import dataclasses

    from drake_riskview.config import load_scenario
    from drake_riskview.fisher import fisher_diagonal
    from drake_riskview.nbv import candidate_camera

    paper = load_scenario(preset="paper")
    assert paper.mapping.prior_views == "current"
    cfg = dataclasses.replace(paper.mapping, iterations_per_keyframe=3, seed_stride=3, prune_opacity=0.0,
                              prune_scale=1e9, frustum_margin=0.0)
    cam_c = candidate_camera(CAM, paper.nbv)
    rgb, depth = plane_frame()
    poses = [X_WC_from_pose(0, 0, 0, X_BC), X_WC_from_pose(0.0, 0.3, -0.4, X_BC)]
    m = SplatMapper(CAM, cfg, RenderConfig(), prior_camera=cam_c)
    run = SplatMapper(CAM, dataclasses.replace(cfg, prior_views="running"), RenderConfig(), prior_camera=cam_c)
    for X in poses:
        m.add_keyframe(rgb, depth, X)
        run.add_keyframe(rgb, depth, X)
    g = m.map
    assert all(float(v.abs().sum()) == 0.0 for v in g.fisher_prior.values())  # computed when read
    prior = m.prior_for()
    expect = None
    for X in poses:  # independently: each keyframe's diagonal on the final map, candidate camera
        H = fisher_diagonal(g, cam_c, torch.as_tensor(X, dtype=g.dtype), param_set="full",
                            depth_weight=cfg.depth_weight)
        expect = H if expect is None else {k: expect[k] + H[k] for k in H}
    for k in expect:
        tol = 1e-6 * float(expect[k].abs().max())
        np.testing.assert_allclose(prior[k].numpy(), expect[k].numpy(), rtol=1e-6, atol=tol)
    # The running prior keeps keyframe 1 at the parameters it had then: not the same numbers.
    assert not torch.allclose(run.map.fisher_prior["means"], prior["means"], rtol=1e-3)
    assert m.map_with_prior() is g and all(torch.equal(g.fisher_prior[k], prior[k]) for k in prior)


def test_current_prior_for_some_splats_reads_only_the_keyframes_that_see_them(monkeypatch):
    """prior_for(rows) equals the prior over every keyframe in those rows, bit for bit (0 in the
    others), and evaluates only the keyframes whose widened frustum holds one of them; under
    "current" a keyframe computes no Fisher at all."""
    import dataclasses

    from drake_riskview import fisher
    from drake_riskview.config import load_scenario

    cfg = dataclasses.replace(load_scenario(preset="paper").mapping, iterations_per_keyframe=2,
                              seed_stride=4, prune_opacity=0.0, prune_scale=1e9)
    assert cfg.frustum_margin > 0
    calls = []
    real = fisher.fisher_diagonal
    monkeypatch.setattr(fisher, "fisher_diagonal", lambda *a, **k: calls.append(1) or real(*a, **k))
    rgb, depth = plane_frame()
    m = SplatMapper(CAM, cfg, RenderConfig())
    first_added = m.add_keyframe(rgb, depth, X_WC_from_pose(0.0, 0.0, 0.0, X_BC)).added
    for yaw in (0.0, 3.0):  # the last keyframe looks back, away from the first one's splats
        m.add_keyframe(rgb, depth, X_WC_from_pose(0.0, 0.0, yaw, X_BC))
    assert not calls
    full = m.prior_for()
    assert len(calls) == 3
    first = torch.zeros(len(m.map), dtype=torch.bool)
    first[:first_added] = True  # the first keyframe's seeds
    sees = [bool((first & frustum_mask(m.map.means, CAM, kf.X_WC, cfg.frustum_margin, pad_px=FRUSTUM_PAD_PX)).any())
            for kf in m._keyframes]
    assert sees[0] and not all(sees)
    calls.clear()
    part = m.prior_for(first.numpy())
    assert len(calls) == sum(sees)
    for k in full:
        assert torch.equal(part[k][first], full[k][first]), k
        assert float(part[k][~first].abs().sum()) < float(full[k][~first].abs().sum())
    calls.clear()
    none = m.prior_for(np.zeros(len(m.map), bool))
    assert not calls and all(float(v.abs().sum()) == 0.0 for v in none.values())


def test_optimisation_over_the_window_splats_equals_the_whole_map(monkeypatch):
    """Adam over only the splats the window's frusta reach gives the same map as Adam over every
    splat (the others get no gradient), while the subset is smaller than the map."""
    Xs = [X_WC_from_pose(2.0, 2.0, yaw, X_BC) for yaw in (0.0, 0.4, 2.0, 3.5, 0.2)]
    frames = _consistent_frames(CAM, Xs)
    cfg = MappingConfig(iterations_per_keyframe=3, window=2, update_fisher_prior=False)
    sizes = []

    def run():
        m = SplatMapper(CAM, cfg, RenderConfig())
        for (rgb, d), X in zip(frames, Xs):
            m.add_keyframe(rgb, d, X)
        return m

    window = run()
    original = SplatMapper._window_splats

    def every_splat(self, schedule):
        sizes.append((len(original(self, schedule)), len(self.map)))
        return torch.arange(len(self.map))

    monkeypatch.setattr(SplatMapper, "_window_splats", every_splat)
    whole = run()
    assert any(m < n for m, n in sizes), sizes
    assert len(window.map) == len(whole.map)
    for k in ("means", "log_scales", "opacity_logits", "sh0"):
        torch.testing.assert_close(getattr(window.map, k), getattr(whole.map, k), rtol=0, atol=1e-6)


def test_window_candidates_skip_only_keyframes_that_cannot_overlap():
    """Past keyframes beyond the camera's reach are skipped, and each skipped one sees none of
    the current keyframe's points (the brute-force overlap test)."""
    from drake_riskview.mapping import points_seen_by

    cfg = MappingConfig(iterations_per_keyframe=1, window=3, update_fisher_prior=False)
    m = SplatMapper(CAM, cfg, RenderConfig())
    rgb, depth = plane_frame()
    for x in (0.0, 40.0, 1.0, 90.0, 0.5):
        m.add_keyframe(rgb, depth, X_WC_from_pose(x, 0.0, 0.0, X_BC))
    kf = m._keyframes[-1]
    reach = m._keyframes_in_reach(kf)
    assert reach == [0, 2, 4]
    for j in set(range(5)) - set(reach):
        past = m._keyframes[j]
        assert not points_seen_by(kf.p_WQ, past.depth.numpy(), past.valid.numpy(),
                                  past.X_WC.numpy().astype(np.float64), CAM, cfg.overlap_depth_tolerance).any()
