"""Next-best view at a fixed position: the camera yaw (and optionally pitch) that maximises EIG.

The objective EIG(ψ[, θ]) (eig.py) renders the Fisher diagonal of the view with the base at
``p_WB`` and yaw ψ (fisher.py, with `candidate_camera`: ``cfg.render_scale`` of the camera
resolution, the camera the map's Fisher prior must be accumulated with too); its chain rule
runs only for the masked splats in view (`ViewObjective`). EIG is multimodal on S¹ and its
peaks are kinks (a surface entering or leaving the frustum), so `select_view`

1. scores a ring of starts: the nominal yaw and ``cfg.seeds`` more, evenly spaced on S¹;
2. searches one local maximum from each of the ``cfg.refine_top`` best starts
   (``cfg.solver``; the searches are in view_search.py):
   - "bracket" (default, `bracket_search`): a start above its ring neighbours brackets a
     peak with them; another climbs towards its higher neighbour in steps of
     ``cfg.step_size`` until the EIG falls. Each step then scores the point of a V model of
     the kink (the chords of the view pairs on either side, `_v_bound`; else a parabola's
     vertex, else the golden-section point) in the interval beside the best view that may hold
     the most, until that bound gains less than ``cfg.min_gain`` (`step_gain`, per
     ``cfg.stop_rule``), intervals are narrower than ``cfg.min_step`` or the run has spent
     ``cfg.max_iterations`` evaluations. No gradient. With ``cfg.optimize_pitch`` the gradient
     ascent below then refines the pitch at the best yaw;
   - "gradient": Riemannian gradient ascent on S¹ (× [−θ_max, θ_max] for pitch):
     ψ ← wrap(ψ + t · g/|g|), g = ∂EIG/∂ψ per ``cfg.yaw_gradient`` (a central difference of two
     compiled evaluations, or autodiff through the renderer), t from backtracking (shrink by
     quadratic interpolation until the step increases EIG; the next trial step is the
     secant-Newton step from the last two gradients, capped at ``cfg.step_size``), stopping
     when a step's EIG gain falls below ``cfg.min_gain`` or t below ``cfg.min_step``;
   - "snopt", "ipopt", "nlopt": Drake's `MathematicalProgram` (the one Drake use here,
     imported lazily) with a torch-backed AutoDiffXd cost, on the angle
     (``cfg.mp_formulation = "angle"``) or on (c, s) with c² + s² = 1 ("circle");
3. returns the best view scored on all masked splats.

``cfg.minibatch > 0`` bounds the splats one view scores: after the nominal view (scored
exactly), every view of the search is scored on an importance sample of the masked splats in
view (`view_search.Minibatch`, sampling.py: Poisson sampling with probability ∝ `sampling_bound`,
Horvitz–Thompson estimate, its variance estimated and held to ``cfg.minibatch_rse``); the
views chosen on estimates are scored exactly at the end.

Baselines for the benchmarks: `nominal_view`, `random_view`, `sweep_view` (discrete argmax over
n yaw bins, FisherRF-style) and `global_fisherrf_view` (sweep of the unmasked, unweighted
FisherRF score).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from drake_riskview import fisher
from drake_riskview.camera import PinholeCamera, X_WC_torch, frustum_mask, wrap_angle
from drake_riskview.config import (
    NBV_MP_FORMULATIONS,
    NBV_SOLVERS,
    EigForm,
    NbvConfig,
    RenderConfig,
    YawGradient,
    one_of,
)
from drake_riskview.coverage import UnseenCells, coverage_gain
from drake_riskview.eig import FISHERRF, eig, eig_terms
from drake_riskview.errors import ConfigError, InputError
from drake_riskview.view_search import (
    Minibatch,
    ascend,
    bracket_search,
    make_batch,
    multistart,
    ring_starts,
)


@dataclass
class NbvResult:
    """The chosen view and how it was found.

    yaw, pitch: radians (yaw wrapped to (−π, π]; pitch 0 unless optimised, positive looks down).
    eig: EIG of the chosen view (masked, weighted, on all masked splats); nominal_eig: of the
    nominal view. evaluations: Fisher/EIG evaluations spent. history: one dict per evaluation
    (yaw, pitch, eig, kind, batch: the expected splats of its sample, 0 = exact, variance: of
    its estimate, 0 when exact); kind is "seed" (the ring of starts), "bracket" (a view of the
    bracketing search), "start" (where an ascent run begins), "step" (an accepted ascent
    point), "grad", "trial" (rejected), "final", "solver" or "sweep".
    """

    yaw: float
    pitch: float
    eig: float
    nominal_eig: float
    evaluations: int
    history: list[dict] = field(default_factory=list)
    method: str = "gradient"

    @property
    def gain_vs_nominal_pct(self) -> float:
        """The reported EIG gain of the chosen view over the nominal one, 100 (eig − nominal_eig) /
        nominal_eig in %; 0 when the nominal EIG is 0 (in the paper's EIG form only when no
        masked splat has a positive weight)."""
        return 100.0 * (self.eig - self.nominal_eig) / self.nominal_eig if self.nominal_eig > 0 else 0.0


def _default_fisher():
    """The Fisher diagonal the views are scored with (`fisher.fisher_diagonal`, read when called)."""
    return fisher.fisher_diagonal


def candidate_camera(camera: PinholeCamera, cfg: NbvConfig) -> PinholeCamera:
    """The camera candidate views are scored with: ``camera`` at ``cfg.render_scale`` of its
    resolution. The Fisher prior must be accumulated with this camera too (mapping.SplatMapper's
    ``prior_camera``), else the ratio H_new / H_prior mixes scales that differ per block."""
    return camera.scaled(cfg.render_scale) if cfg.render_scale != 1.0 else camera



class ViewObjective:
    """EIG of the view from base position ``p_WB`` as a function of (yaw, pitch), with gradients.

    EIG = C + Σ_i T_i: C the terms no view changes (the λ terms of `eig`), T_i the view's term of
    masked splat i (`eig.eig_terms`), 0 outside the guard band. The Fisher is rendered with every
    splat in the guard band (they occlude) but its chain rule runs for the scored ones alone
    (`fisher.fisher_diagonal`'s ``scored``): all masked ones, or the importance sample of a
    `Minibatch`, whose Horvitz–Thompson estimate of Σ T_i is unbiased. Counts evaluations and
    remembers the best view scored exactly (on all masked splats).
    """

    def __init__(
        self,
        gmap,  # GaussianMap (splats.py)
        p_WB,  # [2] metres, base position in W
        camera: PinholeCamera,  # already at the NBV render resolution
        X_BC: np.ndarray,  # [4, 4] camera mount in B
        mask,  # [N] bool, splats that count
        weights,  # [N] proximity weights
        *,
        lambda_c: float,
        lambda_p: float,
        param_set: str = "fast",
        fisher_fn=None,
        render_cfg: RenderConfig | None = None,
        prior: dict | Callable[[np.ndarray], dict] | None = None,  # see `select_view`
        use_pitch: bool = False,
        guard_band: float = 1.3,
        form: EigForm = EigForm.SPLIT,
        depth_weight: float = 1.0,  # weight of the depth channel in the Fisher, as in the prior
        yaw_gradient: YawGradient = YawGradient.AUTOGRAD,
        gradient_step: float = NbvConfig.gradient_step,  # radians, h of the central difference
        coverage: UnseenCells | None = None,  # the coverage term's cells (coverage.py); None = off
    ):
        n = len(gmap)
        self.gmap, self.camera, self.X_BC = gmap, camera, np.asarray(X_BC, dtype=float)
        self.dtype = gmap.means.dtype
        p = np.asarray(p_WB, dtype=float).reshape(-1)
        if p.shape[0] not in (2, 3) or not np.all(np.isfinite(p)):
            raise InputError(f"p_WB must be a finite [2] (x, y) metres, got {p_WB!r}")
        if self.X_BC.shape != (4, 4):
            raise InputError(f"X_BC must be a [4, 4] pose of the camera in the base, got {self.X_BC.shape}")
        self.p_WB = torch.as_tensor(p[:2], dtype=self.dtype)
        m = np.asarray(mask.cpu().numpy() if torch.is_tensor(mask) else mask)
        if m.dtype != bool or m.shape != (n,):
            raise InputError(f"mask must be a bool array of shape [{n}] (one per splat), got {m.shape} {m.dtype}")
        w = np.asarray(weights.detach().cpu().numpy() if torch.is_tensor(weights) else weights, dtype=float)
        if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"weights must be finite, non-negative, shape [{n}]; got shape {w.shape}")
        self.mask = m
        self.weights = torch.as_tensor(w, dtype=self.dtype)
        self.lambda_c, self.lambda_p, self.param_set = float(lambda_c), float(lambda_p), param_set
        self.fisher_fn = fisher_fn or _default_fisher()
        self.render_cfg = render_cfg
        if callable(prior):  # a prior computed when read, for the splats this objective reads
            prior = prior(m)
        self.prior = _prior_blocks(prior if prior is not None else getattr(gmap, "fisher_prior", None),
                                   n, self.dtype)
        self.use_pitch = use_pitch
        self.guard_band = float(guard_band)
        self.form, self.depth_weight = EigForm(form), float(depth_weight)
        self.yaw_gradient, self.gradient_step = YawGradient(yaw_gradient), float(gradient_step)
        if not self.gradient_step > 0:
            raise InputError(f"gradient_step must be a positive number of radians, got {gradient_step}")
        self.evaluations = 0
        self.history: list[dict] = []
        self.best: tuple[float, float, float] | None = None  # (eig, yaw, pitch) on all masked splats
        self.masked_index = np.flatnonzero(m)
        self.coverage = coverage if coverage is not None and len(coverage) else None
        self.constant = self._constant()
        self.last_terms: tuple[np.ndarray, np.ndarray] | None = None  # (rows, T) of the last exact view

    def _constant(self) -> float:
        """C, the EIG of a view that informs no parameter (`eig` with H_new = 0 over the mask)."""
        if self.masked_index.size == 0 or self.lambda_c == 0.0:
            return 0.0
        idx = torch.as_tensor(self.masked_index)
        keys = fisher.PARAM_SETS[self.param_set]
        zeros = {k: torch.zeros(idx.shape[0], self.gmap.fisher_prior[k].shape[1], dtype=self.dtype)
                 for k in keys}
        prior = {k: v[idx] for k, v in self.prior.items()}
        return float(eig(zeros, prior, self.weights[idx], self.lambda_c, self.lambda_p, None, self.form))

    def sampling_bound(self) -> np.ndarray:
        """[N] b_i ≥ 0, about proportional to splat i's view term v_i Σ_k H_new[i,k] / (H_prior[i,k]
        + λ_p) in a view that sees it, 0 outside the mask (the `Minibatch` samples ∝ b_i):
        b_i = v_i Σ_blocks g_i Σ_k 1 / (H_prior[i,k] + λ_p), g_i the candidate Fisher's scale for
        the block: (o_i f / d_i)² for means and log-scales (a pixel's gradient ∝ o f / (d σ_px),
        over ∝ σ_px² pixels), (f s_i / d_i)² for opacity and colour (∝ the footprint's pixel
        area); o opacity, s scale, d the distance from the camera's position, f its focal length
        in pixels."""
        idx = torch.as_tensor(self.masked_index)
        g = self.gmap
        c = torch.tensor([float(self.p_WB[0]), float(self.p_WB[1]), float(self.X_BC[2, 3])], dtype=torch.float64)
        d2 = ((g.means.detach().double()[idx] - c) ** 2).sum(1).clamp_min(self.camera.near ** 2)
        f2 = float(self.camera.fx) ** 2
        geometric = g.opacities().detach().double()[idx] ** 2 * f2 / d2
        area = g.scales().detach().double()[idx].mean(1) ** 2 * f2 / d2
        total = torch.zeros(idx.shape[0], dtype=torch.float64)
        for k in fisher.PARAM_SETS[self.param_set]:
            p = self.prior[k][idx].double() if k in self.prior else \
                torch.zeros(idx.shape[0], g.fisher_prior[k].shape[1], dtype=torch.float64)
            scale = geometric if k in ("means", "log_scales") else area
            total += scale * (1.0 / (p + self.lambda_p)).sum(1)
        b = np.zeros(self.mask.shape[0])
        b[self.masked_index] = (self.weights[idx].double() * total).numpy()
        return b

    def _in_guard_band(self, X_WC: torch.Tensor) -> np.ndarray | None:
        """Splats whose centre lies in front of the near plane and inside ``guard_band`` × the
        view frustum (as 3DGS / gsplat clip), [N] bool; None when the guard band is off (≤ 0).

        Far off-axis splats just past the near plane have their projected covariance stretched
        by (x/z)² and would otherwise dominate the Fisher diagonal with spurious values.
        """
        if self.guard_band <= 0:
            return None
        keep = frustum_mask(self.gmap.means, self.camera, X_WC, self.guard_band)
        return keep.cpu().numpy()

    @property
    def trivial(self) -> bool:
        """True when EIG is identically 0 (no splat counts, or zero weights and λ_c = 0, and no
        unseen cell to cover)."""
        if self.coverage is not None:
            return False
        if self.masked_index.size == 0:
            return True
        return (self.lambda_c == 0.0 or self.form is EigForm.PAPER) and not bool(torch.any(self.weights[torch.as_tensor(self.masked_index)] > 0))

    def _eig(self, yaw: float, pitch: float, grad: bool, batch: Minibatch | None):
        """(EIG tensor, its variance estimate, exact?, [yaw, pitch] leaf tensors) of the view:
        exact (variance 0; `last_terms` then holds its terms) without a batch or with one that
        holds every masked splat in view, else the Horvitz–Thompson estimate; differentiable
        when grad."""
        yaw_t = torch.tensor(float(yaw), dtype=self.dtype, requires_grad=grad)
        pitch_t = torch.tensor(float(pitch), dtype=self.dtype, requires_grad=grad and self.use_pitch)
        with torch.enable_grad():
            X_WC = X_WC_torch(self.p_WB, yaw_t, self.X_BC, pitch_t if (self.use_pitch or pitch != 0.0) else None)
            e, var, exact = self._fisher_eig(X_WC, batch)
            if self.coverage is not None:  # exact: the cells are few
                e = e + coverage_gain(self.coverage, self.camera, X_WC)
        return e, var, exact, (yaw_t, pitch_t)

    def _fisher_eig(self, X_WC: torch.Tensor, batch: Minibatch | None) -> tuple[torch.Tensor, float, bool]:
        """(the Fisher EIG (eig.eig) of the view X_WC [4, 4] over the masked splats, its variance
        estimate, exact?): see `_eig`."""
        keep = self._in_guard_band(X_WC.detach())
        rows = self.mask if keep is None else self.mask & keep  # the masked splats in view
        pi = None if batch is None else batch.inclusion(rows)
        if pi is not None and np.all(pi[rows] == 1.0):  # the batch holds every one: exact
            pi = None
        if pi is not None:
            rows = rows & (batch.u < pi)
        idx = np.flatnonzero(rows)
        if idx.size == 0:  # no scored splat in view: the terms no view changes
            if pi is None:
                self.last_terms = (idx, np.zeros(0))
            return torch.tensor(self.constant, dtype=self.dtype), 0.0, pi is None
        T = self._terms(X_WC, keep, rows, idx)
        if pi is None:
            self.last_terms = (idx, T.detach().double().numpy())
            return self.constant + T.sum(), 0.0, True
        t = T.detach().double().numpy() / pi[idx]
        var = float(np.sum((1.0 - pi[idx]) * t * t))  # unbiased for Poisson sampling
        return self.constant + (T / torch.as_tensor(pi[idx], dtype=T.dtype)).sum(), var, False

    def _terms(self, X_WC: torch.Tensor, keep: np.ndarray | None, rows: np.ndarray, idx: np.ndarray):
        """[len(idx)] the view's EIG term T_i of the scored splats idx (rows [N] bool), with the
        Fisher rendered over the guard band `keep` [N] bool (None: every splat)."""
        kwargs = {"param_set": self.param_set, "create_graph": X_WC.requires_grad,
                  "depth_weight": self.depth_weight}
        if self.render_cfg is not None:
            kwargs["cfg"] = self.render_cfg
        if keep is None:
            H = self.fisher_fn(self.gmap, self.camera, X_WC, scored=rows, **kwargs)
            H = {k: v[torch.as_tensor(idx)] for k, v in H.items()}
        else:
            scored = rows[keep]
            H = self.fisher_fn(self.gmap.select(torch.as_tensor(keep)), self.camera, X_WC,
                               scored=scored, **kwargs)
            H = {k: v[torch.as_tensor(scored)] for k, v in H.items()}  # rows in idx order
        H = {k: _finite(v) for k, v in H.items()}
        it = torch.as_tensor(idx)
        prior = {k: v[it] for k, v in self.prior.items()}
        return eig_terms(H, prior, self.weights[it], 0.0, self.lambda_p, self.form)

    def _gradient(self, e, leaves, yaw: float, pitch: float, batch, pitch_only: bool) -> np.ndarray:
        """[∂EIG/∂yaw, ∂EIG/∂pitch] (pitch 0 unless used; yaw 0 when pitch_only) by
        `self.yaw_gradient`."""
        g = np.zeros(2)
        n = 2 if self.use_pitch else 1
        if self.yaw_gradient is YawGradient.AUTOGRAD:
            if e.requires_grad:
                gs = torch.autograd.grad(e, list(leaves[:n]), allow_unused=True)
                g[:n] = [0.0 if gi is None else float(gi) for gi in gs]
            g[0] = 0.0 if pitch_only else g[0]
            return g
        h = self.gradient_step
        for axis in range(1 if pitch_only else 0, n):
            step = np.eye(2)[axis] * h
            up = float(self._eig(yaw + step[0], pitch + step[1], False, batch)[0])
            down = float(self._eig(yaw - step[0], pitch - step[1], False, batch)[0])
            g[axis] = (up - down) / (2.0 * h)
            self.evaluations += 2
        return g

    def _score(self, yaw: float, pitch: float, grad: bool, batch: Minibatch | None, kind: str,
               pitch_only: bool = False):
        autograd = grad and self.yaw_gradient is YawGradient.AUTOGRAD
        e, var, exact, leaves = self._eig(yaw, pitch, autograd, batch)
        g = self._gradient(e, leaves, yaw, pitch, batch, pitch_only) if grad else np.zeros(2)
        val = float(e.detach())
        if not math.isfinite(val):
            val = -math.inf
        g = np.where(np.isfinite(g), g, 0.0)
        self.evaluations += 1
        self.history.append({"yaw": wrap_angle(yaw), "pitch": float(pitch), "eig": val, "kind": kind,
                             "batch": 0.0 if exact else batch.size, "variance": var})
        if exact and (self.best is None or val > self.best[0]):
            self.best = (val, wrap_angle(yaw), float(pitch))
        return val, var, g

    def value(self, yaw: float, pitch: float = 0.0, *, batch=None, kind: str = "seed") -> float:
        """EIG (float) of the view (yaw, pitch) radians: exact, or estimated on `batch`."""
        return self._score(yaw, pitch, False, batch, kind)[0]

    def estimate(self, yaw: float, pitch: float = 0.0, *, batch=None, kind: str = "seed"):
        """(EIG, the variance estimate of that value) of the view: (exact, 0) without `batch`,
        else the Horvitz–Thompson estimate on the batch's sample and its unbiased variance
        estimate Σ_sampled (1 − π_i) (T_i / π_i)²."""
        val, var, _ = self._score(yaw, pitch, False, batch, kind)
        return val, var

    def value_and_grad(self, yaw: float, pitch: float = 0.0, *, batch=None, kind: str = "step",
                       pitch_only: bool = False):
        """(EIG, [∂EIG/∂yaw, ∂EIG/∂pitch]) at (yaw, pitch); the pitch entry is 0 unless used, the
        yaw entry 0 (and not computed) with `pitch_only`."""
        val, _, g = self._score(yaw, pitch, True, batch, kind, pitch_only)
        return val, g


def _prior_blocks(prior, n: int, dtype) -> dict[str, torch.Tensor]:
    """The prior as {block: [n, d] tensor} (None: {}, every prior 0); InputError when a block
    does not hold one row per splat."""
    out = {}
    for k, v in (prior or {}).items():
        t = torch.as_tensor(v, dtype=dtype).detach()
        if t.ndim == 0 or t.shape[0] != n:
            raise InputError(f"prior[{k!r}] has shape {tuple(t.shape)}, expected [{n}, d] (one row per "
                             "splat); keep map.fisher_prior aligned with the splats (select/remove/add)")
        if n:
            out[k] = t.reshape(n, -1)
    return out


def _finite(t: torch.Tensor) -> torch.Tensor:
    # A degenerate splat (e.g. just past the near plane) must not poison the sum with NaN/inf.
    return torch.where(torch.isfinite(t), t, torch.zeros_like(t))


# ------------------------------------------------------------------------------------------------
# The optimiser
# ------------------------------------------------------------------------------------------------
def _check_cfg(cfg: NbvConfig) -> None:
    if cfg.solver not in NBV_SOLVERS:
        raise ConfigError(f"nbv.solver is {cfg.solver!r}; use one of {', '.join(NBV_SOLVERS)}")
    if cfg.mp_formulation not in NBV_MP_FORMULATIONS:
        raise ConfigError(f"nbv.mp_formulation is {cfg.mp_formulation!r}; use "
                          f"{one_of(NBV_MP_FORMULATIONS)}")
    if cfg.seeds < 0 or cfg.refine_top < 1 or cfg.max_iterations < 0:
        raise ConfigError("nbv.seeds must be >= 0, nbv.refine_top >= 1 and nbv.max_iterations >= 0")
    if not (cfg.step_size > 0 and cfg.min_step > 0 and cfg.min_gain >= 0):
        raise ConfigError("nbv.step_size and nbv.min_step must be positive radians, nbv.min_gain >= 0")
    if cfg.solver == "bracket" and cfg.seeds < 1:
        raise ConfigError("nbv.solver bracket needs nbv.seeds >= 1 (its ring of starts brackets the peaks); "
                          "raise nbv.seeds or use nbv.solver gradient")
    if cfg.minibatch < 0 or not cfg.minibatch_rse >= 0:
        raise ConfigError(f"nbv.minibatch must be >= 0 splats (0 = all) and nbv.minibatch_rse >= 0, got "
                          f"{cfg.minibatch} and {cfg.minibatch_rse}")
    if not 0 <= cfg.pitch_limit < math.pi / 2:
        raise ConfigError(f"nbv.pitch_limit must be in [0, pi/2) radians, got {cfg.pitch_limit}")


def eig_lambdas(cfg: NbvConfig) -> tuple[EigForm, float, float]:
    """(form, λ_c, λ_p) of ``cfg``'s EIG: the paper form uses λ = ``fisher_lambda`` for both."""
    form = EigForm(cfg.eig_form)
    if form is EigForm.PAPER:
        return form, cfg.fisher_lambda, cfg.fisher_lambda
    return form, cfg.lambda_c, cfg.lambda_p


def _make_objective(gmap, p_WB, camera, X_BC, mask, weights, cfg, fisher_fn, render_cfg, prior,
                    depth_weight, lambdas=None, use_pitch=None, coverage=None):
    form, lambda_c, lambda_p = eig_lambdas(cfg) if lambdas is None else lambdas
    return ViewObjective(
        gmap, p_WB, candidate_camera(camera, cfg), X_BC, mask, weights,
        lambda_c=lambda_c, lambda_p=lambda_p, form=form, depth_weight=depth_weight,
        param_set=cfg.param_set, fisher_fn=fisher_fn, render_cfg=render_cfg, prior=prior,
        use_pitch=cfg.optimize_pitch if use_pitch is None else use_pitch,
        guard_band=cfg.guard_band, yaw_gradient=YawGradient(cfg.yaw_gradient),
        gradient_step=cfg.gradient_step, coverage=coverage,
    )


def select_view(
    gmap,  # GaussianMap
    p_WB,  # [2] metres, base position in W
    nominal_yaw: float,  # radians, e.g. the path heading
    camera: PinholeCamera,  # full-resolution camera; rendered at cfg.render_scale
    X_BC: np.ndarray,  # [4, 4] camera mount in B
    mask,  # [N] bool, splats inside the forward mask
    weights,  # [N] proximity weights (eig.proximity_weights)
    cfg: NbvConfig | None = None,
    *,
    fisher_fn=None,  # fisher_diagonal-compatible callable (default drake_riskview.fisher)
    render_cfg: RenderConfig | None = None,
    # Override of gmap.fisher_prior: a dict of blocks [N, d], or a callable rows [N] bool -> such a
    # dict exact in those rows (mapping.SplatMapper.prior_for), called with the splats scored.
    prior: dict | Callable[[np.ndarray], dict] | None = None,
    depth_weight: float = 1.0,  # depth channel weight of the Fisher (the prior's: mapping.depth_weight)
    coverage: UnseenCells | None = None,  # the coverage term's cells (nbv.objective fisher_coverage)
) -> NbvResult:
    """The next-best view at ``p_WB``: a ring of starts, then the bracketing search on S¹, the
    gradient ascent or a MathematicalProgram solver, as configured by ``cfg`` (see the module
    docstring). The result is the best view scored on all masked splats; the nominal view is
    the first one scored, so the result is never worse than it and ties keep it.

    Degenerate inputs (empty map or mask, all weights 0 with λ_c = 0) return the nominal view
    with EIG 0 and no evaluations.
    """
    cfg = cfg or NbvConfig()
    _check_cfg(cfg)
    obj = _make_objective(gmap, p_WB, camera, X_BC, mask, weights, cfg, fisher_fn, render_cfg, prior,
                          depth_weight, coverage=coverage)
    nominal_yaw = wrap_angle(nominal_yaw)
    if obj.trivial:
        return NbvResult(nominal_yaw, 0.0, 0.0, 0.0, 0, [], cfg.solver)
    starts, vals, pilots = ring_starts(nominal_yaw, cfg), [], []
    for y in starts:  # the ring, scored exactly: the nominal view first
        vals.append(obj.value(y, 0.0, kind="seed"))
        pilots.append(obj.last_terms)
    batch = make_batch(obj, cfg, np.random.default_rng(cfg.seed), pilots, vals)
    if cfg.solver == "bracket":
        ends = [bracket_search(obj, starts, vals, cfg, batch)]
        if obj.use_pitch:  # pitch: the gradient ascent at the best yaw
            ends = [ascend(obj, ends[0], cfg, batch, vals[0], pitch_only=True)]
    else:
        ends = multistart(obj, starts, vals, cfg, batch)
    for x in ends:  # the views chosen on estimates, scored on all masked splats
        if not any(h["batch"] == 0.0 and abs(wrap_angle(h["yaw"] - x[0])) < 1e-9 and h["pitch"] == x[1]
                   for h in obj.history):
            obj.value(x[0], x[1], kind="final")
    e, yaw, pitch = obj.best
    return NbvResult(yaw, pitch, e, vals[0], obj.evaluations, obj.history, cfg.solver)


# ------------------------------------------------------------------------------------------------
# Baselines
# ------------------------------------------------------------------------------------------------
def nominal_view(gmap, p_WB, nominal_yaw, camera, X_BC, mask, weights, cfg=None, *, fisher_fn=None,
                 render_cfg=None, prior=None, depth_weight: float = 1.0, coverage=None) -> NbvResult:
    """The nominal view (e.g. heading along the path)."""
    return _fixed_views(gmap, p_WB, [nominal_yaw], nominal_yaw, camera, X_BC, mask, weights, cfg,
                        fisher_fn, render_cfg, prior, depth_weight, "nominal", coverage)


def random_view(gmap, p_WB, nominal_yaw, camera, X_BC, mask, weights, cfg=None, *, seed: int = 0,
                fisher_fn=None, render_cfg=None, prior=None, depth_weight: float = 1.0,
                coverage=None) -> NbvResult:
    """A uniformly random yaw (seeded)."""
    yaw = float(np.random.default_rng(seed).uniform(-math.pi, math.pi))
    return _fixed_views(gmap, p_WB, [yaw], nominal_yaw, camera, X_BC, mask, weights, cfg,
                        fisher_fn, render_cfg, prior, depth_weight, "random", coverage)


def sweep_view(gmap, p_WB, nominal_yaw, camera, X_BC, mask, weights, cfg=None, *, n_bins: int = 36,
               fisher_fn=None, render_cfg=None, prior=None, depth_weight: float = 1.0,
               coverage=None) -> NbvResult:
    """Discrete argmax over ``n_bins`` yaws nominal + 2πk/n (FisherRF-style candidate sweep)."""
    if n_bins < 1:
        raise InputError(f"sweep_view: n_bins must be >= 1, got {n_bins}")
    yaws = [nominal_yaw + 2.0 * math.pi * k / n_bins for k in range(n_bins)]
    return _fixed_views(gmap, p_WB, yaws, nominal_yaw, camera, X_BC, mask, weights, cfg,
                        fisher_fn, render_cfg, prior, depth_weight, f"sweep{n_bins}", coverage)


def global_fisherrf_view(gmap, p_WB, nominal_yaw, camera, X_BC, mask, weights, cfg=None, *,
                         n_bins: int = 36, fisher_fn=None, render_cfg=None, prior=None,
                         depth_weight: float = 1.0, coverage=None) -> NbvResult:
    """FisherRF's global score (all splats, unit weights, λ_c = 0, λ_p = 1e-6) maximised over
    ``n_bins`` yaws; the result's ``eig`` / ``nominal_eig`` are re-scored with *our* objective
    (mask, weights, cfg's λ) so that baselines compare on one scale."""
    cfg = cfg or NbvConfig()
    n = len(gmap)
    glob = _make_objective(gmap, p_WB, camera, X_BC, np.ones(n, bool), np.ones(n), cfg, fisher_fn,
                           render_cfg, prior, depth_weight,
                           (EigForm.SPLIT, FISHERRF.lambda_c, FISHERRF.lambda_p), use_pitch=False)
    yaws = [wrap_angle(nominal_yaw + 2.0 * math.pi * k / n_bins) for k in range(n_bins)]
    best_yaw, best = wrap_angle(nominal_yaw), -math.inf
    if n > 0:
        for y in yaws:
            v = glob.value(y, kind="sweep")
            if v > best:
                best, best_yaw = v, y
    res = _fixed_views(gmap, p_WB, [best_yaw], nominal_yaw, camera, X_BC, mask, weights, cfg,
                       fisher_fn, render_cfg, prior, depth_weight, "global_fisherrf", coverage)
    res.evaluations += glob.evaluations
    res.history = glob.history + res.history
    return res


def _fixed_views(gmap, p_WB, yaws, nominal_yaw, camera, X_BC, mask, weights, cfg, fisher_fn,
                 render_cfg, prior, depth_weight, method, coverage=None) -> NbvResult:
    """Score the nominal view and the candidate ``yaws`` (with the coverage term when
    ``coverage`` holds cells); return the best candidate."""
    cfg = cfg or NbvConfig()
    obj = _make_objective(gmap, p_WB, camera, X_BC, mask, weights, cfg, fisher_fn, render_cfg, prior,
                          depth_weight, use_pitch=False, coverage=coverage)
    nominal_yaw = wrap_angle(nominal_yaw)
    yaws = [wrap_angle(y) for y in yaws]
    if obj.trivial:
        return NbvResult(yaws[0], 0.0, 0.0, 0.0, 0, [], method)
    nominal_eig = obj.value(nominal_yaw, kind="seed")
    best_yaw, best = nominal_yaw, -math.inf
    for y in yaws:
        v = nominal_eig if y == nominal_yaw else obj.value(y, kind="sweep")
        if v > best:
            best, best_yaw = v, y
    return NbvResult(best_yaw, 0.0, best, nominal_eig, obj.evaluations, obj.history, method)
