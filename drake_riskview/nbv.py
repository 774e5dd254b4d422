"""Next-best view at a fixed position: the camera yaw (and optionally pitch) that maximises EIG.

The objective EIG(ψ[, θ]) (eig.py) renders the Fisher diagonal of the view with the base at
``p_WB`` and yaw ψ (fisher.py, with `candidate_camera`: ``cfg.render_scale`` of the camera
resolution, the camera the map's Fisher prior must be accumulated with too) and is
multimodal on S¹, so `select_view`

1. evaluates a few starts: the nominal yaw and ``cfg.seeds`` more, evenly spaced on S¹ with it;
2. refines the ``cfg.refine_top`` best by Riemannian gradient ascent on S¹ (× [−θ_max, θ_max]
   for pitch): ψ ← wrap(ψ + t · g/|g|), the gradient g = ∂EIG/∂ψ per ``cfg.yaw_gradient``: a
   central difference of two compiled evaluations (default), or autodiff through the renderer
   (``create_graph=True``), t from backtracking (shrink by quadratic interpolation until
   the step increases EIG, so every accepted step is an ascent step; the next trial step is the
   secant-Newton step from the last two gradients, capped at ``cfg.step_size``), stopping when
   a step's EIG gain (`step_gain`, per ``cfg.stop_rule``) falls below ``cfg.min_gain`` or t
   below ``cfg.min_step``;
3. returns the best view evaluated.

``cfg.minibatch > 0`` makes the ascent stochastic: each iteration scores a fresh random subset of
the masked splats (scaled to the full count); the starts and each run's end point are scored on
all masked splats. ``cfg.solver`` in {"snopt", "ipopt", "nlopt"} replaces step 2 by Drake's
`MathematicalProgram` (the one Drake use here, imported lazily) with a torch-backed AutoDiffXd
cost, on the angle (``cfg.mp_formulation = "angle"``) or on (c, s) with c² + s² = 1 ("circle").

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
    StopRule,
    YawGradient,
    one_of,
)
from drake_riskview.coverage import UnseenCells, coverage_gain
from drake_riskview.eig import FISHERRF, eig
from drake_riskview.errors import ConfigError, InputError


@dataclass
class NbvResult:
    """The chosen view and how it was found.

    yaw, pitch: radians (yaw wrapped to (−π, π]; pitch 0 unless optimised, positive looks down).
    eig: EIG of the chosen view (masked, weighted, on all masked splats); nominal_eig: of the
    nominal view. evaluations: Fisher/EIG evaluations spent. history: one dict per evaluation
    (yaw, pitch, eig, kind, batch); kind is "seed", "start" (where an ascent run begins), "step"
    (an accepted ascent point), "grad", "trial" (rejected), "final", "solver" or "sweep".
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


def step_gain(f_new: float, f_old: float, nominal: float, rule: StopRule) -> float:
    """The EIG gain of an ascent step from f_old to f_new that the early stop compares with
    ``min_gain``: relative to f_old (RELATIVE_STEP) or in units of the nominal view's EIG
    (NOMINAL_GAIN, the scale of the reported % gain, so the threshold means the same at every
    iterate)."""
    base = f_old if rule is StopRule.RELATIVE_STEP else nominal
    return (f_new - f_old) / max(abs(base), 1e-300)


class ViewObjective:
    """EIG of the view from base position ``p_WB`` as a function of (yaw, pitch), with gradients.

    Counts evaluations and remembers the best view scored on all masked splats.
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
        self.prior = prior if prior is not None else getattr(gmap, "fisher_prior", None)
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

    def _eig(self, yaw: float, pitch: float, grad: bool, subset: np.ndarray | None):
        """(EIG tensor, [yaw, pitch] leaf tensors) of the view; differentiable when grad."""
        yaw_t = torch.tensor(float(yaw), dtype=self.dtype, requires_grad=grad)
        pitch_t = torch.tensor(float(pitch), dtype=self.dtype, requires_grad=grad and self.use_pitch)
        with torch.enable_grad():
            X_WC = X_WC_torch(self.p_WB, yaw_t, self.X_BC, pitch_t if (self.use_pitch or pitch != 0.0) else None)
            e = torch.zeros((), dtype=self.dtype) if self.masked_index.size == 0 else \
                self._fisher_eig(X_WC, grad, subset)
            if self.coverage is not None:
                e = e + coverage_gain(self.coverage, self.camera, X_WC)
        return e, (yaw_t, pitch_t)

    def _fisher_eig(self, X_WC: torch.Tensor, grad: bool, subset: np.ndarray | None) -> torch.Tensor:
        """The Fisher EIG (eig.eig) of the view X_WC [4, 4] over the masked splats (or `subset`)."""
        kwargs = {"param_set": self.param_set, "create_graph": grad, "depth_weight": self.depth_weight}
        if self.render_cfg is not None:
            kwargs["cfg"] = self.render_cfg
        keep = self._in_guard_band(X_WC.detach())
        if keep is not None and not keep.any():  # nothing in view: keep one splat so the
            # Fisher backend never sees an empty map (EIG is then ~ the λ_c terms alone)
            keep[0] = True
        if keep is None:
            H = self.fisher_fn(self.gmap, self.camera, X_WC, **kwargs)
        else:
            H_sub = self.fisher_fn(self.gmap.select(torch.as_tensor(keep)), self.camera, X_WC, **kwargs)
            n = len(self.gmap)
            H = {}
            for k, v in H_sub.items():
                full = v.new_zeros((n,) + tuple(v.shape[1:]))
                H[k] = full.index_put((torch.as_tensor(np.flatnonzero(keep)),), v)
        H = {k: _finite(v) for k, v in H.items()}
        if subset is None:
            mask, scale = self.mask, 1.0
        else:
            mask = np.zeros_like(self.mask)
            mask[subset] = True
            scale = self.masked_index.size / max(1, subset.size)
        return eig(H, self.prior, self.weights, self.lambda_c, self.lambda_p, mask, self.form) * scale

    def _gradient(self, e, leaves, yaw: float, pitch: float, subset) -> np.ndarray:
        """[∂EIG/∂yaw, ∂EIG/∂pitch] (pitch 0 unless used) by `self.yaw_gradient`."""
        g = np.zeros(2)
        n = 2 if self.use_pitch else 1
        if self.yaw_gradient is YawGradient.AUTOGRAD:
            if e.requires_grad:
                gs = torch.autograd.grad(e, list(leaves[:n]), allow_unused=True)
                g[:n] = [0.0 if gi is None else float(gi) for gi in gs]
            return g
        h = self.gradient_step
        for axis in range(n):
            step = np.eye(2)[axis] * h
            up = float(self._eig(yaw + step[0], pitch + step[1], False, subset)[0])
            down = float(self._eig(yaw - step[0], pitch - step[1], False, subset)[0])
            g[axis] = (up - down) / (2.0 * h)
            self.evaluations += 2
        return g

    def _score(self, yaw: float, pitch: float, grad: bool, subset: np.ndarray | None, kind: str):
        autograd = grad and self.yaw_gradient is YawGradient.AUTOGRAD
        e, leaves = self._eig(yaw, pitch, autograd, subset)
        g = self._gradient(e, leaves, yaw, pitch, subset) if grad else np.zeros(2)
        val = float(e.detach())
        if not math.isfinite(val):
            val = -math.inf
        g = np.where(np.isfinite(g), g, 0.0)
        self.evaluations += 1
        self.history.append(
            {"yaw": wrap_angle(yaw), "pitch": float(pitch), "eig": val, "kind": kind, "batch": subset is not None}
        )
        if subset is None and (self.best is None or val > self.best[0]):
            self.best = (val, wrap_angle(yaw), float(pitch))
        return val, g

    def value(self, yaw: float, pitch: float = 0.0, *, subset=None, kind: str = "seed") -> float:
        """EIG (float) of the view (yaw, pitch) radians."""
        return self._score(yaw, pitch, False, subset, kind)[0]

    def value_and_grad(self, yaw: float, pitch: float = 0.0, *, subset=None, kind: str = "step"):
        """(EIG, [∂EIG/∂yaw, ∂EIG/∂pitch]) at (yaw, pitch); the pitch entry is 0 unless used."""
        return self._score(yaw, pitch, True, subset, kind)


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


def _retract(x: np.ndarray, cfg: NbvConfig) -> np.ndarray:
    """Back onto S¹ (× [−θ, θ]): wrap the yaw, clip the pitch."""
    y = x.copy()
    y[0] = wrap_angle(y[0])
    y[1] = float(np.clip(y[1], -cfg.pitch_limit, cfg.pitch_limit))
    return y


def _project_grad(x: np.ndarray, g: np.ndarray, cfg: NbvConfig, use_pitch: bool) -> np.ndarray:
    """Tangent-space gradient: pitch component 0 when unused or pushing out of its bounds."""
    g = g.copy()
    if not use_pitch or (x[1] >= cfg.pitch_limit and g[1] > 0) or (x[1] <= -cfg.pitch_limit and g[1] < 0):
        g[1] = 0.0
    return g


def _ascend(obj: ViewObjective, x0: np.ndarray, cfg: NbvConfig, rng: np.random.Generator,
            nominal_eig: float) -> np.ndarray:
    """Backtracking normalised-gradient ascent on S¹ (× pitch interval) from x0; returns the end point.

    Trial points are scored without gradients (cheaper); the gradient is computed only at
    accepted points, where the next step starts.
    """
    subset = _draw_subset(obj, cfg, rng)
    x = x0.copy()
    f, g = obj.value_and_grad(x[0], x[1], subset=subset, kind="start")
    t = cfg.step_size
    prev = None  # (direction, slope along it, step) of the last accepted step
    for _ in range(cfg.max_iterations):
        g = _project_grad(x, g, cfg, obj.use_pitch)
        gn = float(np.linalg.norm(g))
        if gn == 0.0 or not math.isfinite(f):
            break
        d = g / gn
        if prev is not None:
            # Secant curvature along the last step; where it is concave, the next trial is the
            # secant-Newton step |g| / |f''| (superlinear near a maximum), else twice the last.
            d0, slope0, t0 = prev
            curv = (float(g @ d0) - slope0) / t0
            t = min(cfg.step_size, gn / -curv) if curv < 0 else min(2.0 * t0, cfg.step_size)
            t = max(t, cfg.min_step)
        accepted = False
        while t >= cfg.min_step:
            xt = _retract(x + t * d, cfg)
            ft = obj.value(xt[0], xt[1], subset=subset, kind="trial")
            if ft > f + cfg.armijo * t * gn:
                accepted = True
                break
            # Rejected: the maximiser of the quadratic through f, the slope gn and ft (safeguarded
            # to [0.1 t, 0.5 t]) is the next trial — far fewer evaluations than plain halving.
            c = (ft - f - gn * t) / (t * t)
            t = float(np.clip(-gn / (2.0 * c), 0.1 * t, 0.5 * t)) if c < 0 else 0.5 * t
        if not accepted:
            break
        obj.history[-1]["kind"] = "step"
        gain = step_gain(ft, f, nominal_eig, StopRule(cfg.stop_rule))
        x, f = xt, ft
        prev = (d, gn, t)
        if gain < cfg.min_gain:  # the last step gained too little
            break
        if subset is not None:  # a fresh batch for the next iteration
            subset = _draw_subset(obj, cfg, rng)
        f, g = obj.value_and_grad(x[0], x[1], subset=subset, kind="grad")
    return x


def _draw_subset(obj: ViewObjective, cfg: NbvConfig, rng: np.random.Generator):
    k = cfg.minibatch
    if k <= 0 or k >= obj.masked_index.size:
        return None
    return rng.choice(obj.masked_index, size=k, replace=False)


def _starts(nominal_yaw: float, cfg: NbvConfig) -> list[float]:
    n = cfg.seeds + 1
    return [wrap_angle(nominal_yaw + 2.0 * math.pi * k / n) for k in range(n)]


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
    """The next-best view at ``p_WB``: multi-start, then gradient ascent on S¹ (or a
    MathematicalProgram solver), as configured by ``cfg`` (see the module docstring). The
    result is the best view scored on all masked splats; the nominal view is the first one
    scored, so the result is never worse than it and ties keep it.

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
    rng = np.random.default_rng(cfg.seed)
    starts = _starts(nominal_yaw, cfg)
    vals = [obj.value(y, 0.0, kind="seed") for y in starts]
    nominal_eig = vals[0]
    # Best starts first; ties keep the earlier (nominal first) start.
    order = sorted(range(len(starts)), key=lambda i: (-vals[i], i))[: cfg.refine_top]
    for i in order:
        x0 = np.array([starts[i], 0.0])
        if cfg.solver == "gradient":
            x = _ascend(obj, x0, cfg, rng, nominal_eig)
            if cfg.minibatch > 0:
                obj.value(x[0], x[1], kind="final")
        else:
            _solve_mp(obj, x0, cfg)
    e, yaw, pitch = obj.best
    return NbvResult(yaw, pitch, e, nominal_eig, obj.evaluations, obj.history, cfg.solver)


# ------------------------------------------------------------------------------------------------
# MathematicalProgram path
# ------------------------------------------------------------------------------------------------
def _solve_mp(obj: ViewObjective, x0: np.ndarray, cfg: NbvConfig) -> None:
    """Maximise EIG from x0 with SNOPT / IPOPT / NLopt; the views it scores update ``obj.best``."""
    circle = cfg.mp_formulation == "circle"
    prog, guess = _mp_program(_mp_cost(obj, circle), obj.use_pitch, circle, x0, cfg.pitch_limit)
    solver, opts = _mp_solver(cfg)
    solver.Solve(prog, np.array(guess), opts)  # the best scored view is kept in obj.best


def _mp_cost(obj: ViewObjective, circle: bool) -> Callable:
    """The program's cost of z = [yaw(, pitch)] or [c, s(, pitch)] (`circle`): −EIG scaled to order
    1 at the start, for floats and for AutoDiffXd (the chain rule through ψ = atan2(s, c))."""
    from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue

    scale = 1.0 / max(abs(obj.best[0]) if obj.best else 1.0, 1e-12)  # cost of order 1 at the start
    cache: dict[tuple, tuple[float, np.ndarray]] = {}

    def eval_at(yaw: float, pitch: float):
        key = (round(yaw, 12), round(pitch, 12))
        if key not in cache:
            cache[key] = obj.value_and_grad(yaw, pitch, kind="solver")
        return cache[key]

    def unpack(z):
        # z = [yaw(, pitch)] or [c, s(, pitch)] -> (yaw, pitch, d(yaw, pitch)/dz [2, len(z)])
        J = np.zeros((2, len(z)))
        if circle:
            c, s = z[0], z[1]
            r2 = max(c * c + s * s, 1e-12)
            yaw = math.atan2(s, c)
            J[0, 0], J[0, 1] = -s / r2, c / r2
            k = 2
        else:
            yaw, k = z[0], 1
            J[0, 0] = 1.0
        pitch = z[k] if obj.use_pitch else 0.0
        if obj.use_pitch:
            J[1, k] = 1.0
        return float(yaw), float(pitch), J

    def cost(z):
        if z.dtype == object:
            zv = ExtractValue(z).reshape(-1)
            dz = ExtractGradient(z)  # [len(z), n_derivatives]
            yaw, pitch, J = unpack(zv)
            f, g = eval_at(yaw, pitch)
            grad = -scale * (g @ J) @ dz
            return AutoDiffXd(-scale * f, grad)
        yaw, pitch, _ = unpack(np.asarray(z, dtype=float))
        return -scale * eval_at(yaw, pitch)[0]

    return cost


def _mp_program(cost: Callable, use_pitch: bool, circle: bool, x0: np.ndarray, pitch_limit: float):
    """(MathematicalProgram over z with `cost`, the initial guess [len(z)]): yaw within ±π of
    x0[0] (or (c, s) on the unit circle), pitch within ±pitch_limit radians."""
    from pydrake.solvers import MathematicalProgram

    prog = MathematicalProgram()
    nz = (2 if circle else 1) + (1 if use_pitch else 0)
    z = prog.NewContinuousVariables(nz, "z")
    prog.AddCost(cost, vars=z)
    guess = []
    if circle:
        prog.AddConstraint(lambda v: np.array([v[0] * v[0] + v[1] * v[1]]), [1.0], [1.0], z[:2])
        prog.AddBoundingBoxConstraint(-1.0, 1.0, z[:2])
        guess += [math.cos(x0[0]), math.sin(x0[0])]
    else:
        prog.AddBoundingBoxConstraint(x0[0] - math.pi, x0[0] + math.pi, z[0])
        guess += [x0[0]]
    if use_pitch:
        prog.AddBoundingBoxConstraint(-pitch_limit, pitch_limit, z[-1])
        guess += [x0[1]]
    return prog, guess


def _mp_solver(cfg: NbvConfig):
    """(solver, SolverOptions) for ``cfg.solver`` with its iteration limit and tolerance;
    ConfigError when this Drake build lacks it."""
    from pydrake.solvers import IpoptSolver, NloptSolver, SnoptSolver, SolverOptions

    solver = {"snopt": SnoptSolver, "ipopt": IpoptSolver, "nlopt": NloptSolver}[cfg.solver]()
    if not solver.available() or not solver.enabled():
        raise ConfigError(f"nbv.solver {cfg.solver!r} is not available in this Drake build; use gradient")
    opts = SolverOptions()
    sid = solver.solver_id()
    iters = max(1, cfg.max_iterations)
    if cfg.solver == "snopt":
        opts.SetOption(sid, "Major iterations limit", iters)
        opts.SetOption(sid, "Major optimality tolerance", cfg.min_gain)
    elif cfg.solver == "ipopt":
        opts.SetOption(sid, "max_iter", iters)
        opts.SetOption(sid, "tol", cfg.min_gain)
        opts.SetOption(sid, "print_level", 0)
    else:
        opts.SetOption(sid, NloptSolver.MaxEvalName(), 2 * iters)
        opts.SetOption(sid, NloptSolver.XAbsoluteToleranceName(), cfg.min_step)
    return solver, opts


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
