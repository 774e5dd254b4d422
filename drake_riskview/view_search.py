"""The searches on S¹ that `nbv.select_view` runs on a view objective (`nbv.ViewObjective`),
and the importance-sampled minibatch they score views on (nbv.py's docstring states the
algorithm): `bracket_search` (solver "bracket"), `ascend` (solver "gradient", and the pitch at
the bracket's yaw), `multistart` (the ascent or a Drake `MathematicalProgram` solver from the
best starts of the ring, `ring_starts`), `Minibatch` / `make_batch` (Poisson sampling of the
masked splats in view, sampling.py), and `step_gain`, the one early-stop rule of every search.
No Drake import but the solvers', which are imported lazily.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drake_riskview.camera import wrap_angle
from drake_riskview.config import NbvConfig, StopRule
from drake_riskview.errors import ConfigError
from drake_riskview.sampling import inclusion_probabilities, size_for_rse

# A view objective: nbv.ViewObjective (value, estimate, value_and_grad, sampling_bound,
# last_terms, history, best, use_pitch); not imported, nbv.py imports this module.
ViewObjective = Any


def step_gain(f_new: float, f_old: float, nominal: float, rule: StopRule) -> float:
    """The EIG gain of an ascent step from f_old to f_new that the early stop compares with
    ``min_gain``: relative to f_old (RELATIVE_STEP) or in units of the nominal view's EIG
    (NOMINAL_GAIN, the scale of the reported % gain, so the threshold means the same at every
    iterate)."""
    base = f_old if rule is StopRule.RELATIVE_STEP else nominal
    return (f_new - f_old) / max(abs(base), 1e-300)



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


def ascend(obj: ViewObjective, x0: np.ndarray, cfg: NbvConfig, batch: Minibatch | None,
            nominal_eig: float, pitch_only: bool = False) -> np.ndarray:
    """Backtracking normalised-gradient ascent on S¹ (× pitch interval) from x0; returns the end point.

    Trial points are scored without gradients (cheaper); the gradient is computed only at
    accepted points, where the next step starts. Every view is scored on `batch` (exact: None).
    `pitch_only`: the yaw stays (the bracket search's, at a kink where no gradient is defined).
    """
    x = x0.copy()
    f, g = obj.value_and_grad(x[0], x[1], batch=batch, kind="start", pitch_only=pitch_only)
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
            ft = obj.value(xt[0], xt[1], batch=batch, kind="trial")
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
        f, g = obj.value_and_grad(x[0], x[1], batch=batch, kind="grad", pitch_only=pitch_only)
    return x


def ring_starts(nominal_yaw: float, cfg: NbvConfig) -> list[float]:
    n = cfg.seeds + 1
    return [wrap_angle(nominal_yaw + 2.0 * math.pi * k / n) for k in range(n)]


def multistart(obj: ViewObjective, starts: list[float], vals: list[float], cfg: NbvConfig,
                batch: Minibatch | None) -> list[np.ndarray]:
    """The ``cfg.refine_top`` best of the starts (yaws, their EIG `vals`; the nominal first),
    each refined by `ascend` or the MathematicalProgram solver (which scores exactly); -> the
    ascents' end points [yaw, pitch]."""
    nominal_eig = vals[0]
    # Best starts first; ties keep the earlier (nominal first) start.
    order = sorted(range(len(starts)), key=lambda i: (-vals[i], i))[: cfg.refine_top]
    ends = []
    for i in order:
        x0 = np.array([starts[i], 0.0])
        if cfg.solver == "gradient":
            ends.append(ascend(obj, x0, cfg, batch, nominal_eig))
        else:
            _solve_mp(obj, x0, cfg)
    return ends


# ------------------------------------------------------------------------------------------------
# The importance-sampled minibatch
# ------------------------------------------------------------------------------------------------
# The variance of an estimate falls about as 1 / batch size: a view that misses the target is
# scored again on a batch this much larger than that rule asks, so that one regrowth suffices.
GROWTH_MARGIN = 1.25


@dataclass
class Minibatch:
    """The importance sample one search scores its views on (``NbvConfig.minibatch``): Poisson
    sampling (sampling.py) of the masked splats in view, splat i with probability π_i =
    min(1, c b_i), b_i = `ViewObjective.sampling_bound`, c such that a view scores `size` splats
    in expectation. The uniforms u_i are drawn once per search, so nearby views share most of
    their sample (common random numbers): their difference is estimated far better than either."""

    bound: np.ndarray  # [N] b_i >= 0, 0 outside the mask
    u: np.ndarray  # [N] uniform in [0, 1): splat i is scored when u_i < π_i
    size: float  # expected number of splats one view scores
    cap: int  # the most it may score (cfg.minibatch)
    rse: float  # target relative standard error of a view's estimate; 0 = the size stays

    def inclusion(self, rows: np.ndarray) -> np.ndarray:
        """[N] π_i of the splats `rows` [N] bool (the masked ones in view), 0 elsewhere."""
        pi = np.zeros(self.bound.shape[0])
        idx = np.flatnonzero(rows)
        pi[idx] = inclusion_probabilities(self.bound[idx], self.size)
        return pi

    def misses(self, value: float, variance: float) -> bool:
        """True when an estimate's relative standard error exceeds the target and the batch may
        still grow."""
        return self.rse > 0 and self.size < self.cap and value > 0 and variance > (self.rse * value) ** 2


def make_batch(obj: ViewObjective, cfg: NbvConfig, rng: np.random.Generator,
                pilots: list[tuple[np.ndarray, np.ndarray]], vals: list[float]) -> Minibatch | None:
    """The minibatch of a search (None: ``cfg.minibatch`` 0, every view exact), sized on its
    pilots, the ring's views scored exactly (`obj.last_terms` of each, EIG `vals`): the smallest
    batch whose design variance meets ``cfg.minibatch_rse`` at every one (`size_for_rse`; the
    ring looks every way, so a view that sees little does not set it alone), at most
    ``cfg.minibatch`` splats."""
    if cfg.minibatch <= 0:
        return None
    bound = obj.sampling_bound()
    size = 1 if cfg.minibatch_rse > 0 else cfg.minibatch
    for (rows, T), val in zip(pilots, vals):
        if cfg.minibatch_rse > 0 and rows.size:  # the rest of the EIG (λ terms, coverage) is exact
            size = max(size, size_for_rse(T, bound[rows], cfg.minibatch_rse, cfg.minibatch,
                                          offset=val - float(T.sum())))
    return Minibatch(bound, rng.random(bound.shape[0]), float(size), cfg.minibatch, cfg.minibatch_rse)


def _scored(obj: ViewObjective, yaw: float, pitch: float, batch: Minibatch | None, kind: str) -> float:
    """EIG of the view on `batch` (exact without one). A view whose estimate misses the batch's
    target relative standard error is scored again on a batch grown to what its own variance
    estimate asks (× GROWTH_MARGIN, at most ``batch.cap``); later views keep the larger batch."""
    val, var = obj.estimate(yaw, pitch, batch=batch, kind=kind)
    while batch is not None and batch.misses(val, var):
        batch.size = min(float(batch.cap), batch.size * GROWTH_MARGIN * var / (batch.rse * val) ** 2)
        val, var = obj.estimate(yaw, pitch, batch=batch, kind=kind)
    return val


# ------------------------------------------------------------------------------------------------
# The bracketing search on S¹
# ------------------------------------------------------------------------------------------------
GOLDEN = 0.381966  # (3 − √5) / 2: the golden-section point of an interval
RING = -1  # the run label of the ring of starts


class _Circle:
    """The views a search has scored on S¹: yaws sorted within ±π of `centre`, their EIG and the
    run that scored each (RING for the starts), with periodic neighbours."""

    def __init__(self, centre: float):
        self.centre = centre
        self.x: list[float] = []
        self.f: list[float] = []
        self.run: list[int] = []
        self.starts: list[float] = []  # the start yaw of each run

    def unwrap(self, yaw: float) -> float:
        return (yaw - self.centre + math.pi) % (2.0 * math.pi) - math.pi + self.centre

    def add(self, yaw: float, f: float, run: int) -> None:
        x = self.unwrap(yaw)
        j = bisect.bisect_left(self.x, x)
        if any(0 <= i < len(self.x) and abs(self.x[i] - x) < 1e-12 for i in (j - 1, j)):
            return
        self.x.insert(j, x)
        self.f.insert(j, f)
        self.run.insert(j, run)

    def find(self, yaw: float) -> int:
        """Index of the scored view at `yaw`."""
        x = self.unwrap(yaw)
        return min(range(len(self.x)), key=lambda i: abs(self.x[i] - x))

    def near(self, i: int, off: int) -> tuple[float, float, int]:
        """(yaw, EIG, run) of the view `off` places from view i, its yaw unwrapped next to x[i]."""
        j = i + off
        n = len(self.x)
        return self.x[j % n] + 2.0 * math.pi * (j // n), self.f[j % n], self.run[j % n]

    def best_of(self, run: int) -> int:
        """Index of the best view of `run` or at its start yaw (`starts`)."""
        x0 = self.unwrap(self.starts[run])
        own = [i for i in range(len(self.x)) if self.run[i] == run or abs(self.x[i] - x0) < 1e-12]
        return max(own, key=lambda i: self.f[i])

    def earlier_bests(self, run: int) -> set[int]:
        """Indices of the best views of the runs before `run`."""
        return {self.best_of(r) for r in range(run)}


def bracket_search(obj: ViewObjective, ring: list[float], vals: list[float], cfg: NbvConfig,
                    batch: Minibatch | None) -> np.ndarray:
    """The yaw search of the "bracket" solver; -> [yaw, 0] of the best view it scored.

    The ring: the nominal yaw and ``cfg.seeds`` more, evenly spaced (`ring_starts`), their EIG
    `vals`. Each of the ``cfg.refine_top`` best starts then gets a run of at most
    ``cfg.max_iterations`` evaluations: a start higher than its ring neighbours brackets a
    maximum with them already; another first climbs towards its higher neighbour (`_climb`).
    `_refine` then closes in on the maximum. The runs share the views scored, and a run that
    reaches an earlier run's views stops: that maximum is found.
    """
    circle, nominal_eig = _Circle(ring[0]), vals[0]
    for y, v in zip(ring, vals):
        circle.add(y, v, RING)

    def score(yaw: float, run: int) -> float:
        f = _scored(obj, yaw, 0.0, batch, "bracket")
        circle.add(yaw, f, run)
        return f

    n = len(ring)
    order = sorted(range(n), key=lambda i: (-vals[i], i))[: cfg.refine_top]
    for run, i in enumerate(order):
        circle.starts.append(ring[i])
        left, right = vals[i - 1], vals[(i + 1) % n]
        d = 0.0 if max(left, right) <= vals[i] else (1.0 if right > left else -1.0)
        used = _climb(circle, run, ring[i], vals[i], d, score, cfg)
        if used < cfg.max_iterations:
            _refine(circle, run, score, cfg, cfg.max_iterations - used, nominal_eig)
    best = int(np.argmax(circle.f))
    return np.array([wrap_angle(circle.x[best]), 0.0])


def _climb(circle: _Circle, run: int, x0: float, f0: float, d: float, score, cfg: NbvConfig) -> int:
    """From the start x0 (EIG f0) steps of ``cfg.step_size`` in the direction d (±1; 0: none)
    while the EIG rises, within ``cfg.max_iterations`` evaluations and half a turn; stops early
    where the next step would pass an earlier run's best view (that maximum is found).
    -> evaluations spent."""
    b, fb, used = x0, f0, 0
    while d != 0.0 and used < cfg.max_iterations:
        c = b + d * cfg.step_size
        if abs(c - x0) > math.pi or _passes(circle, circle.earlier_bests(run), b, c, d):
            break
        fc = score(c, run)
        used += 1
        if fc < fb:
            break
        b, fb = c, fc
    return used


def _passes(circle: _Circle, views: set[int], b: float, c: float, d: float) -> bool:
    """True when one of the scored `views` (indices) lies in (b, c] (b a scored view, d = ±1
    the direction)."""
    i = circle.find(b)
    c = c - (b - circle.x[i])  # c in the frame of circle.x[i]
    for k in range(1, len(circle.x)):
        x = circle.near(i, k * int(d))[0]
        if (x - c) * d > 1e-12:
            return False
        if (i + k * int(d)) % len(circle.x) in views:
            return True
    return False


def _refine(circle: _Circle, run: int, score, cfg: NbvConfig, budget: int, nominal_eig: float) -> None:
    """Refine the run's local maximum: each step scores the model point (`_refine_step`) of the
    interval beside the run's best view that may hold the most, until that bound gains less
    than ``cfg.min_gain`` over the best view of the search (per ``cfg.stop_rule``), intervals are
    narrower than ``cfg.min_step``, the budget is spent, or the best view lies next to an
    earlier run's best (its maximum is that run's)."""
    rule = StopRule(cfg.stop_rule)
    for _ in range(budget):
        k = circle.best_of(run)
        n_views = len(circle.x)
        if {(k - 1) % n_views, (k + 1) % n_views} & circle.earlier_bests(run):
            return
        step = _refine_step(circle, k, cfg.min_step)
        if step is None or step_gain(step[0], max(circle.f), nominal_eig, rule) < cfg.min_gain:
            return
        score(step[1], run)


def _refine_step(circle: _Circle, k: int, min_step: float) -> tuple[float, float] | None:
    """(bound, yaw) of the next view to score beside the best view k: for each interval next to
    it at least min_step wide, the bound of `_v_bound` and its point (else the vertex of the
    parabola through k and its neighbours, else the golden-section point); the interval with
    the larger bound wins, its point kept a little inside it. None when no interval is left."""
    pts = {o: circle.near(k, o)[:2] for o in (-2, -1, 0, 1, 2)}
    sides = []
    for side in (-1, 1):
        a, b = (pts[-1][0], pts[0][0]) if side < 0 else (pts[0][0], pts[1][0])
        if b - a < min_step:
            continue
        bound, z = _v_bound(pts, side)
        if z is None or not a < z < b:
            z = _parabola_vertex(pts)
        if z is None or not a < z < b:
            z = b - GOLDEN * (b - a) if side < 0 else a + GOLDEN * (b - a)
        sides.append((bound, z, a, b))
    if not sides:
        return None
    bound, z, a, b = max(sides)
    margin = max(0.02 * (b - a), 0.25 * min_step)
    return bound, min(max(z, a + margin), b - margin)


def _v_bound(pts: dict[int, tuple[float, float]], side: int) -> tuple[float, float | None]:
    """(bound, apex yaw) for the interval on `side` (±1) of the best view pts[0] ({offset: (yaw,
    EIG)}, offsets −2..2). EIG peaks on S¹ are kinks (a surface entering or leaving the frustum),
    so the model is a V: the chords of the two view pairs around the interval, the apex where
    they meet (exact for straight sides). Where a chord does not fall away from the interval or
    is longer than half of it (too coarse to stand for a side), the bound is the near chord
    extended over the interval, and no apex."""
    lo = 0 if side > 0 else -1
    (xa0, fa0), (xa1, fa1), (xb0, fb0), (xb1, fb1) = pts[lo - 1], pts[lo], pts[lo + 1], pts[lo + 2]
    sa, sb = (fa1 - fa0) / (xa1 - xa0), (fb1 - fb0) / (xb1 - xb0)
    w = xb0 - xa1
    if not (math.isfinite(sa) and math.isfinite(sb)):  # a view whose EIG was not finite
        return math.inf, None
    if sa > 0 > sb and 2.0 * (xa1 - xa0) <= w and 2.0 * (xb1 - xb0) <= w:
        z = min(max((fb0 - fa1 + sa * xa1 - sb * xb0) / (sa - sb), xa1), xb0)
        return min(fa1 + sa * (z - xa1), fb0 + sb * (z - xb0)), z
    if side > 0:
        return fa1 + max(sa, 0.0) * w, None
    return fb0 - min(sb, 0.0) * w, None


def _parabola_vertex(pts: dict[int, tuple[float, float]]) -> float | None:
    """Yaw of the vertex of the parabola through pts[−1], pts[0], pts[1]; None if degenerate."""
    (a, fa), (b, fb), (c, fc) = pts[-1], pts[0], pts[1]
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    if den == 0.0:
        return None
    return b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / den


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
