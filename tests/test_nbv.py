"""Next-best view: ∂EIG/∂ψ, optimiser vs a dense sweep, MathematicalProgram path, Theorem 1,
degenerate inputs, baselines."""

import math

import numpy as np
import pytest
import torch

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_torch, wrap_angle
from drake_riskview.config import NbvConfig, RenderConfig
from drake_riskview.errors import InputError
from drake_riskview.fisher import fisher_diagonal
from drake_riskview.nbv import (
    ViewObjective, global_fisherrf_view, nominal_view, random_view, select_view, sweep_view,
)
from drake_riskview.splats import GaussianMap

RC = RenderConfig(backend="torch")
X_BC = X_BC_from_mount([0.15, 0.0, 0.6])
CAM = PinholeCamera.from_fov(24, 18, math.radians(60.0), 0.1, 8.0)
F64 = torch.float64


def _mk(p, s, o, c):
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=F64)  # noqa: E731
    return GaussianMap.from_activated(t(p), t(s)[:, None], t(o), t(c))


def blob_map(n, seed):
    """Six random clusters of splats 2-4 m around the origin."""
    r = np.random.default_rng(seed)
    ang, rad = r.uniform(-np.pi, np.pi, 6), r.uniform(2.0, 4.0, 6)
    centers = np.stack([rad * np.cos(ang), rad * np.sin(ang), r.uniform(0.3, 1.0, 6)], 1)
    p = centers[r.integers(0, 6, n)] + r.normal(0, 0.35, (n, 3))
    return _mk(p, r.uniform(0.06, 0.14, n), r.uniform(0.3, 0.9, n), r.uniform(0, 1, (n, 3)))


def wall_map(n, seed):
    """Splats on the walls of a 6 x 5 m room around the origin (no floor or ceiling), each about
    a mm off its wall: views square to a wall would otherwise see hundreds of splats at one
    depth, whose order (input order) would then decide the images."""
    r = np.random.default_rng(seed)
    side, u = r.integers(0, 4, n), r.uniform(0, 1, n)
    a = np.stack([np.where(side == 0, 0.0, 1.0), u], 1)
    b = np.stack([u, np.where(side == 2, 0.0, 1.0)], 1)
    off = np.random.default_rng(seed + 1).uniform(-2e-4, 2e-4, n)  # ±1.2 / ±1 mm (own stream)
    a[:, 0] += off
    b[:, 1] += off
    xy = np.where(side[:, None] < 2, a, b) * [6.0, 5.0] + [-2.2, -2.0]
    p = np.concatenate([xy, r.uniform(0.0, 1.6, (n, 1))], 1)
    return _mk(p, r.uniform(0.06, 0.14, n), r.uniform(0.5, 0.95, n), r.uniform(0, 1, (n, 3)))


def add_views_to_prior(gmap, yaws, p=(0.0, 0.0)):
    for y in yaws:
        X = X_WC_torch(torch.tensor(p, dtype=F64), torch.tensor(float(y), dtype=F64), X_BC)
        H = fisher_diagonal(gmap, CAM, X, param_set="fast", cfg=RC)
        for k, v in H.items():
            gmap.fisher_prior[k] = gmap.fisher_prior[k] + v.detach()


def objective(gmap, **kw):
    n = len(gmap)
    kw.setdefault("render_cfg", RC)
    return ViewObjective(gmap, [0.0, 0.0], CAM, X_BC, np.ones(n, bool), np.linspace(0.2, 1.0, n),
                         lambda_c=0.0, lambda_p=0.1, fisher_fn=fisher_diagonal, **kw)


def test_deig_dyaw_and_dpitch_match_finite_differences():
    # Smooth render settings (no 3σ / min-alpha cut-offs), so central differences are exact.
    smooth = RenderConfig(backend="torch", min_alpha=0.0, sigma_extent=12.0)
    g = blob_map(300, 2)
    obj = objective(g, render_cfg=smooth, use_pitch=True)
    for yaw, pitch in [(0.4, 0.0), (-2.0, 0.1), (2.9, -0.15)]:
        f, grad = obj.value_and_grad(yaw, pitch)
        assert f > 0
        h = 1e-5
        fd_y = (obj.value(yaw + h, pitch) - obj.value(yaw - h, pitch)) / (2 * h)
        fd_p = (obj.value(yaw, pitch + h) - obj.value(yaw, pitch - h)) / (2 * h)
        scale = abs(fd_y) + abs(fd_p)
        assert grad[0] == pytest.approx(fd_y, rel=1e-4, abs=1e-6 * scale)
        assert grad[1] == pytest.approx(fd_p, rel=1e-4, abs=1e-6 * scale)


@pytest.mark.parametrize("make,seed", [(wall_map, 1), (blob_map, 5)])
def test_optimiser_within_one_percent_of_dense_sweep(make, seed):
    g = make(600, seed)
    add_views_to_prior(g, [0.3, 2.5])  # a non-uniform prior, as after a few keyframes
    n = len(g)
    mask, w = np.ones(n, bool), np.exp(-0.3 * np.linalg.norm(g.means[:, :2].numpy(), axis=1))
    cfg = NbvConfig(render_scale=1.0, solver="gradient")
    dense = sweep_view(g, [0, 0], 0.3, CAM, X_BC, mask, w, cfg, n_bins=360, fisher_fn=fisher_diagonal, render_cfg=RC)
    res = select_view(g, [0, 0], 0.3, CAM, X_BC, mask, w, cfg, fisher_fn=fisher_diagonal, render_cfg=RC)
    assert res.eig >= 0.99 * dense.eig, (res.yaw, dense.yaw)
    # Within 1 % of the 360-bin optimum for under a fifth of its Fisher evaluations (each
    # central-difference gradient costs two).
    assert res.evaluations < 72
    assert res.eig >= res.nominal_eig and math.isfinite(res.eig)
    # Every accepted ascent step increased EIG by the sufficient-increase margin at least.
    runs = _ascent_runs(res.history)
    assert len(runs) == cfg.refine_top and sum(len(r) - 1 for r in runs) > 0
    for r in runs:
        assert np.all(np.diff(r) > 0), r


@pytest.mark.parametrize("make,seed", [(wall_map, 1), (blob_map, 5), (wall_map, 3), (blob_map, 2)])
def test_bracket_search_reaches_the_dense_optimum_within_its_budget(make, seed):
    """The default solver: within 0.5 % of a 360-bin sweep's optimum, in at most the ring plus
    refine_top runs of max_iterations evaluations, and better than the ring's best start."""
    g = make(600, seed)
    add_views_to_prior(g, [0.3, 2.5])
    n = len(g)
    mask, w = np.ones(n, bool), np.exp(-0.3 * np.linalg.norm(g.means[:, :2].numpy(), axis=1))
    cfg = NbvConfig(render_scale=1.0)
    assert cfg.solver == "bracket"
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=RC)
    dense = sweep_view(g, [0, 0], 0.3, CAM, X_BC, mask, w, cfg, n_bins=360, **kw)
    res = select_view(g, [0, 0], 0.3, CAM, X_BC, mask, w, cfg, **kw)
    assert res.eig >= 0.995 * dense.eig, (res.yaw, dense.yaw)
    assert res.evaluations <= cfg.seeds + 1 + cfg.refine_top * cfg.max_iterations
    kinds = [h["kind"] for h in res.history]
    assert kinds[: cfg.seeds + 1] == ["seed"] * (cfg.seeds + 1) and set(kinds[cfg.seeds + 1:]) == {"bracket"}
    ring_best = max(h["eig"] for h in res.history[: cfg.seeds + 1])
    assert res.eig > ring_best and res.eig == max(h["eig"] for h in res.history)
    # The chosen view is one the search scored, at its yaw.
    assert any(h["eig"] == res.eig and h["yaw"] == res.yaw for h in res.history)


def test_v_model_finds_a_kink_exactly_and_the_search_climbs_to_it():
    """On f(ψ) = 10 − 7|ψ − 1| (a kink, straight sides) the V of two chords meets at the
    apex; the search reaches it to min_step from a ring that misses it."""
    from drake_riskview.view_search import _Circle, _v_bound, bracket_search

    f = lambda y: 10.0 - 7.0 * abs(wrap_angle(y - 1.0))  # noqa: E731
    pts = {o: (x, f(x)) for o, x in zip((-2, -1, 0, 1, 2), (0.8, 0.85, 0.9, 1.2, 1.25))}
    bound, apex = _v_bound(pts, +1)  # the peak lies right of the best view (0.9)
    assert apex == pytest.approx(1.0) and bound == pytest.approx(10.0)
    # Left of it the far chord (0.9 to 1.2) is too coarse for the narrow interval: no apex, the
    # near chord extended over the interval.
    left, apex_left = _v_bound(pts, -1)
    assert apex_left is None and left == pytest.approx(f(0.9) + 7.0 / 3.0 * 0.05)
    from drake_riskview.view_search import ring_starts

    obj = _CosineObjective(f)
    cfg = NbvConfig(min_step=1e-4)
    ring = ring_starts(0.0, cfg)
    x = bracket_search(obj, ring, [obj.value(y) for y in ring], cfg, None)
    assert x[0] == pytest.approx(1.0, abs=1e-3) and x[1] == 0.0
    assert len(obj.history) <= cfg.seeds + 1 + cfg.refine_top * cfg.max_iterations
    assert _Circle(0.0).unwrap(2 * math.pi + 0.5) == pytest.approx(0.5)


@pytest.mark.parametrize("solver,form", [("snopt", "angle"), ("ipopt", "angle"), ("nlopt", "angle"),
                                         ("snopt", "circle")])
def test_mathematical_program_path_agrees_with_gradient(solver, form):
    g = wall_map(300, 3)
    add_views_to_prior(g, [1.0])
    n = len(g)
    args = (g, [0, 0], 0.0, CAM, X_BC, np.ones(n, bool), np.ones(n))
    base = dict(render_scale=0.75, seeds=3, refine_top=1, max_iterations=6, solver="gradient")
    ref = select_view(*args, NbvConfig(**base), fisher_fn=fisher_diagonal, render_cfg=RC)
    mp = select_view(*args, NbvConfig(**{**base, "solver": solver}, mp_formulation=form),
                     fisher_fn=fisher_diagonal, render_cfg=RC)
    assert mp.method == solver
    assert mp.eig == pytest.approx(ref.eig, rel=0.01)


def test_pitch_stays_within_limits_and_never_hurts():
    g = blob_map(600, 4)
    n = len(g)
    args = (g, [0, 0], 0.0, CAM, X_BC, np.ones(n, bool), np.ones(n))
    yaw_only = select_view(*args, NbvConfig(render_scale=1.0), fisher_fn=fisher_diagonal, render_cfg=RC)
    cfg = NbvConfig(render_scale=1.0, optimize_pitch=True, pitch_limit=0.3)
    both = select_view(*args, cfg, fisher_fn=fisher_diagonal, render_cfg=RC)
    assert abs(both.pitch) <= 0.3 + 1e-12
    # The same starts at pitch 0, then ascent in a larger space; a local ascent may end on
    # another local maximum, but not a worse one by more than 1 %, and never below the nominal.
    assert both.eig >= yaw_only.eig * 0.99 and both.eig >= both.nominal_eig
    assert both.pitch != 0.0


def test_theorem1_eig_non_increasing_as_views_join_the_prior():
    g = wall_map(800, 7)
    n = len(g)
    yaws = [0.0, 1.2, -2.0, 2.6]
    cand = np.linspace(-np.pi, np.pi, 12, endpoint=False)
    prev = None
    for k in range(len(yaws) + 1):
        obj = objective(g)
        vals = np.array([obj.value(y) for y in cand])
        if prev is not None:
            assert np.all(vals <= prev * (1 + 1e-12))
            assert vals.sum() < prev.sum()
        prev = vals
        if k < len(yaws):
            add_views_to_prior(g, [yaws[k]])
    assert n > 0


def test_degenerate_inputs_are_defined():
    g = blob_map(200, 1)
    n = len(g)
    cfg = NbvConfig(render_scale=1.0)
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=RC)
    empty = select_view(g, [0, 0], 0.5, CAM, X_BC, np.zeros(n, bool), np.ones(n), cfg, **kw)
    assert (empty.yaw, empty.eig, empty.evaluations) == (0.5, 0.0, 0)
    zero_w = select_view(g, [0, 0], 0.5, CAM, X_BC, np.ones(n, bool), np.zeros(n), cfg, **kw)
    assert zero_w.yaw == 0.5 and zero_w.eig == 0.0
    e = GaussianMap.from_activated(torch.zeros(0, 3, dtype=F64), torch.ones(0, 1, dtype=F64),
                                   torch.ones(0, dtype=F64), torch.ones(0, 3, dtype=F64))
    none = select_view(e, [0, 0], -0.2, CAM, X_BC, np.zeros(0, bool), np.zeros(0), cfg, **kw)
    assert none.yaw == pytest.approx(-0.2) and none.eig == 0.0
    # Camera inside a big splat, and a splat right past the near plane.
    p_WC = X_BC[:3, 3]
    inside = _mk(np.stack([p_WC, p_WC + [0.105, 0.0, 0.0], [3.0, 0.5, 0.6]]), [0.5, 0.2, 0.1],
                 [0.9, 0.9, 0.9], np.full((3, 3), 0.5))
    r = select_view(inside, [0, 0], 0.0, CAM, X_BC, np.ones(3, bool), np.ones(3), cfg, **kw)
    assert math.isfinite(r.eig) and math.isfinite(r.yaw) and r.eig >= r.nominal_eig >= 0.0
    assert all(math.isfinite(h["eig"]) for h in r.history)


def test_minibatch_variant_is_close():
    g = wall_map(600, 2)
    add_views_to_prior(g, [0.5])
    n = len(g)
    args = (g, [0, 0], 0.0, CAM, X_BC, np.ones(n, bool), np.ones(n))
    full = select_view(*args, NbvConfig(render_scale=1.0), fisher_fn=fisher_diagonal, render_cfg=RC)
    mb = select_view(*args, NbvConfig(render_scale=1.0, minibatch=60, minibatch_rse=0.0),
                     fisher_fn=fisher_diagonal, render_cfg=RC)
    assert any(h["batch"] for h in mb.history)
    assert mb.eig >= 0.95 * full.eig and mb.eig >= mb.nominal_eig


def test_baselines():
    g = blob_map(600, 3)
    n = len(g)
    mask = np.zeros(n, bool)
    mask[: n // 2] = True
    args = (g, [0, 0], 0.2, CAM, X_BC, mask, np.ones(n), NbvConfig(render_scale=1.0))
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=RC)
    nom = nominal_view(*args, **kw)
    assert nom.yaw == pytest.approx(0.2) and nom.eig == nom.nominal_eig > 0
    r1, r2 = random_view(*args, seed=3, **kw), random_view(*args, seed=3, **kw)
    assert r1.yaw == r2.yaw and -math.pi <= r1.yaw <= math.pi
    sw = sweep_view(*args, n_bins=36, **kw)
    assert sw.evaluations == 36 and sw.eig >= nom.eig
    assert min(abs(wrap_angle(sw.yaw - 0.2 - 2 * math.pi * k / 36)) for k in range(36)) < 1e-9
    gl = global_fisherrf_view(*args, n_bins=36, **kw)
    assert gl.eig <= sw.eig * (1 + 1e-12) and gl.evaluations == 36 + 2
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)


# ------------------------------------------------------------------------------------------------
# One scale for candidate and prior; the paper preset's EIG
# ------------------------------------------------------------------------------------------------
def _paper_nbv():
    from drake_riskview.config import load_scenario

    return load_scenario(preset="paper").nbv


def _pose(p, yaw):
    return X_WC_torch(torch.tensor(p, dtype=F64), torch.tensor(float(yaw), dtype=F64), X_BC)


def test_candidate_and_prior_fisher_agree_on_one_view():
    import dataclasses

    from drake_riskview.mapping import prior_over_views
    from drake_riskview.nbv import candidate_camera

    g = blob_map(400, 6)
    n = len(g)
    cfg = dataclasses.replace(_paper_nbv(), guard_band=0.0)  # no culling: every splat scored
    cam_c = candidate_camera(CAM, cfg)
    assert (cam_c.width, cam_c.height) == (12, 9)  # render_scale 0.5 of 24 x 18
    X = _pose((0.0, 0.0), 0.7)
    H = fisher_diagonal(g, cam_c, X, param_set="full", cfg=RC, depth_weight=0.5)
    g.fisher_prior = prior_over_views(g, [X], cam_c, RC, 0.5, None)
    for k in H:
        assert torch.equal(g.fisher_prior[k], H[k].detach())  # the same numbers
    # The objective scores that view through the same path: every term is (H + λ)/(H + λ) = 1.
    n_params = n * sum(v.shape[1] for v in H.values())
    obj = nbv_objective(g, cfg, CAM, depth_weight=0.5)
    assert obj.value(0.7) == pytest.approx(n_params, rel=1e-12)
    # A prior accumulated at full resolution (the old mismatch) is off by a large factor.
    g.fisher_prior = prior_over_views(g, [X], CAM, RC, 0.5, None)
    assert nbv_objective(g, cfg, CAM, depth_weight=0.5).value(0.7) < 0.9 * n_params


def nbv_objective(g, cfg, camera, depth_weight=1.0, weights=None, p=(0.0, 0.0)):
    from drake_riskview.nbv import _make_objective

    n = len(g)
    w = np.ones(n) if weights is None else weights
    return _make_objective(g, p, camera, X_BC, np.ones(n, bool), w, cfg, fisher_diagonal, RC, None,
                           depth_weight)


def test_paper_gain_is_stable_over_a_decade_of_lambda():
    # Training views all around the origin (every splat has a prior), the candidate 1.1 m off it
    # with a nominal heading that sees the near wall. (Where the nominal view sees little that
    # the prior knows, the gain still grows as λ shrinks: see docs/paper_vs_defaults.md.)
    import dataclasses

    from drake_riskview.mapping import prior_over_views
    from drake_riskview.nbv import candidate_camera

    cam = PinholeCamera.from_fov(48, 36, math.radians(60.0), 0.1, 8.0)
    g = wall_map(800, 1)
    base = _paper_nbv()
    training = [_pose((0.0, 0.0), y) for y in np.linspace(-np.pi, np.pi, 8, endpoint=False)]
    g.fisher_prior = prior_over_views(g, training, candidate_camera(cam, base), RC, 1.0, None)
    p = np.array([1.0, 0.5])
    w = np.exp(-0.5 * np.linalg.norm(g.means[:, :2].numpy() - p, axis=1))
    lam = base.fisher_lambda
    # Stability over lambda is the EIG's property: the exact yaw gradient keeps the ascent's
    # path from depending on the central difference's step as well.
    base = dataclasses.replace(base, yaw_gradient="autograd")
    res = [select_view(g, p, 0.3, cam, X_BC, np.ones(len(g), bool), w,
                       dataclasses.replace(base, fisher_lambda=lam * f), render_cfg=RC)
           for f in (10 ** -0.5, 1.0, 10 ** 0.5)]
    mid = res[1].gain_vs_nominal_pct
    assert mid > 1.0  # the view turns for a real gain
    for r in res:
        # The ascent ends within ~0.01 rad of the same yaw, which moves a gain of a few % by about
        # a fifth of itself; a gain divided by a near-zero prior changes by orders of magnitude.
        assert abs(wrap_angle(r.yaw - res[1].yaw)) < 0.05
        assert r.gain_vs_nominal_pct == pytest.approx(mid, rel=0.25)


def test_paper_preset_values_reach_the_view_objective():
    # EIG by hand: Σ over all four blocks (param_set full) of v (H + λ)/(P + λ), H with the
    # depth weight given, at the candidates' resolution; the objective must give the same.
    from drake_riskview.nbv import candidate_camera

    cfg = _paper_nbv()
    assert (cfg.param_set, cfg.eig_form) == ("full", "paper")
    g = wall_map(500, 4)
    add_views_to_prior(g, [0.0, 2.0])
    n = len(g)
    w = np.linspace(0.1, 1.0, n)
    obj = nbv_objective(g, cfg, CAM, depth_weight=0.5, weights=w)
    yaw = 1.1
    X = _pose((0.0, 0.0), yaw)
    keep = torch.as_tensor(obj._in_guard_band(X))
    H = fisher_diagonal(g.select(keep), candidate_camera(CAM, cfg), X, param_set="full", cfg=RC,
                        depth_weight=0.5)
    lam, wt = cfg.fisher_lambda, torch.as_tensor(w, dtype=F64)
    total = 0.0
    for k, P in g.fisher_prior.items():
        h = torch.zeros_like(P)
        h[keep] = H[k]
        total += float((wt[:, None] * (h + lam) / (P + lam)).sum())
    assert set(H) == {"means", "opacities", "colors", "log_scales"}
    assert obj.value(yaw) == pytest.approx(total, rel=1e-10)
    assert nbv_objective(g, cfg, CAM, depth_weight=1.0, weights=w).value(yaw) != pytest.approx(total, rel=1e-3)


class _CosineObjective:
    """f(ψ) = 100 + 10 cos(ψ − 1) (or `fn`) with its exact derivative, duck-typed as a
    ViewObjective."""

    use_pitch = False

    def __init__(self, fn=None):
        self.history = []
        self.fn = fn or (lambda y: 100.0 + 10.0 * math.cos(y - 1.0))

    def value(self, yaw, pitch=0.0, *, batch=None, kind="trial"):
        f = self.fn(yaw)
        self.history.append({"eig": f, "kind": kind, "yaw": yaw})
        return f

    def estimate(self, yaw, pitch=0.0, *, batch=None, kind="trial"):
        return self.value(yaw, kind=kind), 0.0

    def value_and_grad(self, yaw, pitch=0.0, *, batch=None, kind="step", pitch_only=False):
        return self.value(yaw, kind=kind), np.array([-10.0 * math.sin(yaw - 1.0), 0.0])


def test_paper_stop_rule_gain_in_units_of_the_nominal_eig():
    import dataclasses

    from drake_riskview.config import StopRule
    from drake_riskview.view_search import ascend, step_gain

    assert step_gain(12.0, 10.0, 4.0, StopRule.NOMINAL_GAIN) == pytest.approx(0.5)
    assert step_gain(12.0, 10.0, 4.0, StopRule.RELATIVE_STEP) == pytest.approx(0.2)
    paper = dataclasses.replace(_paper_nbv(), step_size=0.3, max_iterations=50)
    assert (paper.stop_rule, paper.min_gain) == ("nominal_gain", 0.01)
    nominal = 20.0  # the steps' gains / 20 exceed their gains / ~105: the paper rule goes on longer
    runs = {}
    for rule in ("nominal_gain", "relative_step"):
        obj = _CosineObjective()
        ascend(obj, np.array([-1.0, 0.0]), dataclasses.replace(paper, stop_rule=rule), None, nominal)
        (runs[rule],) = _ascent_runs(obj.history)
    r = np.asarray(runs["nominal_gain"])
    gains = np.diff(r) / nominal
    assert np.all(gains[:-1] >= paper.min_gain) and gains[-1] < paper.min_gain
    assert len(runs["relative_step"]) < len(r)
    g_rel = np.diff(runs["relative_step"]) / np.asarray(runs["relative_step"][:-1])
    assert np.all(g_rel[:-1] >= paper.min_gain) and g_rel[-1] < paper.min_gain


def _ascent_runs(history) -> list[list[float]]:
    """EIG at the start and at each accepted step of every ascent run, in order."""
    runs = []
    for h in history:
        if h["kind"] == "start":
            runs.append([h["eig"]])
        elif h["kind"] == "step":
            runs[-1].append(h["eig"])
    return runs


def test_central_difference_gradient_agrees_with_autograd():
    """The default central-difference ∂EIG/∂yaw (YawGradient) against the exact autograd one,
    with the smooth render settings of the test above; it costs two more evaluations."""
    from drake_riskview.config import YawGradient

    smooth = RenderConfig(backend="torch", min_alpha=0.0, sigma_extent=12.0)
    g = blob_map(300, 2)
    grads = []
    for mode in YawGradient:
        obj = objective(g, render_cfg=smooth, yaw_gradient=mode, gradient_step=1e-5)
        f, grad = obj.value_and_grad(0.4)
        grads.append(grad[0])
        assert obj.evaluations == (3 if mode is YawGradient.CENTRAL_DIFFERENCE else 1)
    assert abs(grads[0]) > 1e-3 * abs(f)
    assert grads[1] == pytest.approx(grads[0], rel=1e-4)
    with pytest.raises(InputError, match="gradient_step"):
        objective(g, gradient_step=0.0)


def test_a_prior_computed_when_read_is_asked_for_the_splats_the_objective_scores():
    """select_view with a callable prior (mapping.SplatMapper.prior_for) calls it with its mask
    and chooses exactly as with that prior given as a dict."""
    from drake_riskview.mapping import prior_over_views
    from drake_riskview.nbv import candidate_camera, select_view

    g = blob_map(300, 8)
    cfg = _paper_nbv()
    g.fisher_prior = prior_over_views(g, [_pose((0.0, 0.0), 0.3)], candidate_camera(CAM, cfg), RC, 1.0, None)
    mask = np.zeros(len(g), bool)
    mask[::3] = True
    asked = []

    def prior_for(rows):
        asked.append(np.array(rows))
        return g.fisher_prior

    args = (g, (0.0, 0.0), 0.0, CAM, X_BC, mask, np.ones(len(g)), cfg)
    lazy = select_view(*args, render_cfg=RC, prior=prior_for)
    given = select_view(*args, render_cfg=RC, prior=g.fisher_prior)
    assert asked and all(np.array_equal(r, mask) for r in asked)
    assert (lazy.yaw, lazy.eig, lazy.nominal_eig) == (given.yaw, given.eig, given.nominal_eig)


# ------------------------------------------------------------------------------------------------
# The splat budget: an importance-sampled minibatch on a real map
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_room():
    """The shipped tiny_room map (4758 mapped splats) with its Fisher prior over six of its
    keyframes at the NBV resolution; -> (map, p_WB [2], camera, mask [N], weights [N], yaw)."""
    import json

    from drake_riskview.config import MODELS_DIR, CameraConfig
    from drake_riskview.mapping import prior_over_views
    from drake_riskview.nbv import candidate_camera
    from drake_riskview.splats import load_ply

    g = load_ply(MODELS_DIR / "maps" / "tiny_room.ply")
    kf = json.loads((MODELS_DIR / "maps" / "tiny_room_keyframes.json").read_text())
    c = kf["camera"]
    cam = PinholeCamera.from_fov(c["width"], c["height"], c["fov_y"], c["near"], c["far"])
    poses = [torch.as_tensor(k["X_WC"], dtype=g.dtype) for k in kf["keyframes"][::3]]
    g.fisher_prior = prior_over_views(g, poses, candidate_camera(cam, NbvConfig()), RC, 1.0, None)
    p = np.array([2.0, 1.25])
    d = np.linalg.norm(g.means[:, :2].double().numpy() - p, axis=1)
    assert CameraConfig().mount_xyz is not None
    return g, p, cam, d < 2.5, np.exp(-0.5 * d), 2.6  # the yaw looks at the crate and the drum


def _room_objective(room, fisher_fn=fisher_diagonal):
    from drake_riskview.nbv import _make_objective

    g, p, cam, mask, w, _ = room
    return _make_objective(g, p, cam, X_BC, mask, w, NbvConfig(), fisher_fn, RC, None, 1.0)


def test_exact_objective_is_the_eig_of_the_full_fisher(tiny_room):
    """Without a budget the objective is eig() of the full Fisher diagonal (guard band
    rendered, every masked splat in it scored), and scores exactly those splats."""
    from drake_riskview.eig import eig
    from drake_riskview.nbv import candidate_camera

    g, p, cam, mask, w, yaw = tiny_room
    asked = []

    def spy(*a, scored=None, **kw):
        asked.append(np.asarray(scored))
        return fisher_diagonal(*a, scored=scored, **kw)

    obj = _room_objective(tiny_room, spy)
    val, var = obj.estimate(yaw)
    X = X_WC_torch(torch.as_tensor(p, dtype=g.dtype), torch.tensor(yaw, dtype=g.dtype), X_BC)
    keep = obj._in_guard_band(X)
    H = fisher_diagonal(g.select(torch.as_tensor(keep)), candidate_camera(cam, NbvConfig()), X, cfg=RC)
    full = {k: torch.zeros_like(g.fisher_prior[k][:, :v.shape[1]]).index_put(
        (torch.as_tensor(np.flatnonzero(keep)),), v) for k, v in H.items()}
    ref = float(eig(full, g.fisher_prior, w, 0.0, 0.1, mask))
    assert var == 0.0 and val == pytest.approx(ref, rel=1e-5)
    assert np.array_equal(asked[0], (mask & keep)[keep])  # the masked splats in view, no others


def test_minibatch_estimate_is_unbiased_and_its_variance_estimate_matches(tiny_room):
    """Importance-sampled minibatches of one view: the Horvitz–Thompson estimates average to
    the exact EIG (within 3 standard errors), their spread is the design variance and the
    variance estimate averages to it; each draw renders the Fisher chain rule for its sample
    alone (about `size` splats of the several hundred in view)."""
    from drake_riskview.sampling import ht_variance
    from drake_riskview.view_search import Minibatch

    g, p, cam, mask, w, yaw = tiny_room
    counts = []

    def spy(*a, scored=None, **kw):
        counts.append(int(np.sum(scored)))
        return fisher_diagonal(*a, scored=scored, **kw)

    obj = _room_objective(tiny_room, spy)
    exact = obj.value(yaw)
    rows, T = obj.last_terms
    assert rows.size > 300
    bound, size, draws = obj.sampling_bound(), 60.0, 300
    rng = np.random.default_rng(0)
    est, var = np.empty(draws), np.empty(draws)
    for k in range(draws):
        batch = Minibatch(bound, rng.random(len(g)), size, cap=60, rse=0.0)
        est[k], var[k] = obj.estimate(yaw, batch=batch)
    design = ht_variance(T, Minibatch(bound, np.zeros(len(g)), size, 60, 0.0).inclusion(np.isin(
        np.arange(len(g)), rows))[rows])
    se = est.std(ddof=1) / np.sqrt(draws)
    assert abs(est.mean() - exact) < 3.0 * se and se > 0
    assert est.var(ddof=1) == pytest.approx(design, rel=0.25)  # ~ 8 % sampling error at 300 draws
    assert abs(var.mean() - design) < 3.0 * var.std(ddof=1) / np.sqrt(draws)
    assert abs(np.mean(counts[1:]) - size) < 3.0 * np.sqrt(size / draws) + 1.0
    assert counts[0] == rows.size


def test_a_budget_holding_every_splat_is_the_exact_search_and_a_small_one_stays_safe(tiny_room):
    """Budget off, or one no smaller than the masked splats (every π = 1, so every view is
    exact): the same views and EIG. A small budget (a third of the masked splats in view): views are scored on samples,
    the chosen one exactly, never worse than the nominal view."""
    g, p, cam, mask, w, yaw = tiny_room
    args = (g, p, yaw - 1.0, cam, X_BC, mask, w)
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=RC)
    off = select_view(*args, NbvConfig(), **kw)
    assert all(h["batch"] == 0.0 and h["variance"] == 0.0 for h in off.history)
    whole = select_view(*args, NbvConfig(minibatch=len(g), minibatch_rse=0.0), **kw)
    assert (whole.eig, whole.nominal_eig) == (off.eig, off.nominal_eig)
    assert whole.yaw == pytest.approx(off.yaw, abs=1e-12)
    # Every view of the search held all its masked splats: scored exactly, no re-score at the end.
    assert [(h["eig"], h["batch"]) for h in whole.history] == [(h["eig"], 0.0) for h in off.history]
    small = select_view(*args, NbvConfig(minibatch=400, minibatch_rse=0.05), **kw)
    batched = [h for h in small.history if h["batch"] > 0]
    assert batched and small.history[-1]["kind"] == "final" and small.history[-1]["batch"] == 0.0
    assert small.eig >= small.nominal_eig == off.nominal_eig
    assert small.eig == max(h["eig"] for h in small.history if h["batch"] == 0.0)
    assert small.eig >= 0.95 * off.eig  # the samples are common to all views: their ranking holds
    assert all(h["batch"] <= 400 for h in batched)
