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
from drake_riskview.mapping import SplatMapper, add_view_to_prior, frustum_mask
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
    cfg = MappingConfig(iterations_per_keyframe=10, seed_stride=2, prune_opacity=0.0,
                        prune_scale=1e9)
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
    assert frustum_mask(pts, CAM, X, 1.3).tolist() == [True, False, False, False]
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


# ------------------------------------------------------------------------------------------------
# Metrics
# ------------------------------------------------------------------------------------------------
def test_metrics_closed_forms(rng):
    gt = rng.uniform(0.2, 0.8, (20, 30, 3))
    assert MI.psnr(gt, gt) == math.inf
    assert MI.psnr(gt + 0.1, gt) == pytest.approx(20.0, abs=1e-6)  # -20 log10(0.1)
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
    within 0.3 m / 0.5 rad of the path. Measured here: mean PSNR ≈ 22 dB, depth MAE ≈ 0.095 m.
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
