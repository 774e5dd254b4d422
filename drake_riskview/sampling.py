"""Poisson sampling with unequal probabilities and the Horvitz–Thompson estimator: the
importance-sampled minibatch the NBV scores a view's splats on (view_search.Minibatch).

Unit i (a splat) enters the sample on its own with probability π_i = min(1, c b_i), b_i ≥ 0 a
size measure about proportional to the unit's value y_i, c chosen so that the expected sample
size Σ π_i is m (the units with c b_i ≥ 1 are always taken). The Horvitz–Thompson estimate
Ŷ = Σ_S y_i / π_i of the total Y = Σ y_i is unbiased whenever every unit with y_i ≠ 0 has
π_i > 0; under Poisson sampling its variance is Σ (1 − π_i) y_i² / π_i, of which
V̂ = Σ_S (1 − π_i) y_i² / π_i² is an unbiased estimate (Särndal, Swensson and Wretman, Model
Assisted Survey Sampling, 1992, sections 2.8 and 3.2). No torch, no Drake.
"""

from __future__ import annotations

import math

import numpy as np

from drake_riskview.errors import InputError


def inclusion_probabilities(
    b: np.ndarray,  # [n] size measures b_i >= 0
    m: float,  # expected sample size
) -> np.ndarray:
    """[n] π_i = min(1, c b_i) with Σ π_i = min(m, number of b_i > 0): the j largest units are
    taken for certain, the others with c = (m − j) / Σ_rest b, j the fewest for which every
    remaining unit has c b_i < 1. Units with b_i = 0 are never taken."""
    b = np.asarray(b, dtype=float)
    if b.ndim != 1 or not np.all(np.isfinite(b)) or np.any(b < 0):
        raise InputError("inclusion_probabilities: b must be a 1-D array of finite sizes >= 0")
    if not (math.isfinite(m) and m >= 0):
        raise InputError(f"inclusion_probabilities: the sample size must be finite and >= 0, got {m}")
    positive = b > 0
    k = int(positive.sum())
    if m >= k:
        return positive.astype(float)
    order = np.argsort(-b, kind="stable")
    bs = b[order]
    tail = np.cumsum(bs[::-1])[::-1]  # tail[j] = Σ_{i >= j} bs[i]
    j = np.arange(k)
    # With the j largest certain, unit j fits when c_j bs[j] < 1, c_j = (m − j) / tail[j]; some
    # j < k fits (at j = ceil(m) − 1, m − j <= 1 and bs[j] < tail[j]).
    j0 = int(np.argmax((m - j) * bs[:k] < tail[:k]))
    pi = np.minimum(1.0, (m - j0) / tail[j0] * b)
    pi[order[:j0]] = 1.0
    return pi


def ht_estimate(
    y: np.ndarray,  # [s] values of the sampled units
    pi: np.ndarray,  # [s] their inclusion probabilities, > 0
) -> tuple[float, float]:
    """(Ŷ, V̂): the Horvitz–Thompson estimate Σ y_i / π_i of the population total and the
    unbiased estimate Σ (1 − π_i) (y_i / π_i)² of its variance under Poisson sampling."""
    y, pi = np.asarray(y, dtype=float), np.asarray(pi, dtype=float)
    if y.shape != pi.shape or np.any(~(pi > 0)) or np.any(pi > 1):
        raise InputError("ht_estimate: y and pi must have one shape, with every pi in (0, 1]")
    t = y / pi
    return float(t.sum()), float(np.sum((1.0 - pi) * t * t))


def ht_variance(
    y: np.ndarray,  # [n] values of every unit
    pi: np.ndarray,  # [n] inclusion probabilities
) -> float:
    """The design variance Σ (1 − π_i) y_i² / π_i of the Horvitz–Thompson estimate under Poisson
    sampling (inf when a unit with y_i ≠ 0 has π_i = 0: the estimate is then biased)."""
    y, pi = np.asarray(y, dtype=float), np.asarray(pi, dtype=float)
    if np.any((pi <= 0) & (y != 0)):
        return math.inf
    live = pi > 0
    return float(np.sum((1.0 - pi[live]) * y[live] ** 2 / pi[live]))


def size_for_rse(
    y: np.ndarray,  # [n] values of the units of a pilot population (a view's splat terms)
    b: np.ndarray,  # [n] their size measures
    rse: float,  # target relative standard error, > 0
    m_max: int,  # the largest sample size allowed
    offset: float = 0.0,  # added to the total the error is relative to (terms not sampled)
) -> int:
    """The smallest expected sample size m in [1, m_max] whose design variance on the pilot,
    `ht_variance(y, inclusion_probabilities(b, m))`, is at most (rse · (offset + Σ y))²; m_max
    when none is (the variance only falls as m grows, so bisection finds it)."""
    if not rse > 0 or m_max < 1:
        raise InputError(f"size_for_rse: need rse > 0 and m_max >= 1, got {rse}, {m_max}")
    y = np.asarray(y, dtype=float)
    target = (rse * (offset + float(y.sum()))) ** 2
    hi = min(int(m_max), max(1, int(np.count_nonzero(np.asarray(b) > 0))))
    if ht_variance(y, inclusion_probabilities(b, hi)) > target:
        return int(m_max)
    lo = 1
    while lo < hi:
        mid = (lo + hi) // 2
        if ht_variance(y, inclusion_probabilities(b, mid)) <= target:
            hi = mid
        else:
            lo = mid + 1
    return lo


__all__ = ["ht_estimate", "ht_variance", "inclusion_probabilities", "size_for_rse"]
