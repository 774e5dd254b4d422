"""Poisson sampling with unequal probabilities and the Horvitz–Thompson estimator (sampling.py):
the design against its definition, the estimator's mean and variance against Monte Carlo draws,
the batch size search against brute force."""

import numpy as np
import pytest

from drake_riskview.errors import InputError
from drake_riskview.sampling import ht_estimate, ht_variance, inclusion_probabilities, size_for_rse


def test_inclusion_probabilities_are_capped_proportional_sizes_summing_to_m():
    rng = np.random.default_rng(0)
    b = np.concatenate([rng.lognormal(0.0, 1.5, 200), [0.0, 0.0, 50.0, 80.0]])
    for m in (1.0, 7.5, 40.0, 150.0):
        pi = inclusion_probabilities(b, m)
        assert pi.sum() == pytest.approx(m, rel=1e-12)
        assert np.all((pi >= 0) & (pi <= 1)) and np.all(pi[b == 0] == 0)
        certain = pi == 1.0
        c = pi[~certain & (b > 0)] / b[~certain & (b > 0)]
        assert np.allclose(c, c[0], rtol=1e-12)  # the same c for every unit not taken for certain
        assert np.all(c[0] * b[certain] >= 1.0 - 1e-12)  # those taken for certain would exceed 1
        assert not certain.any() or b[certain].min() >= b[~certain].max()
    assert np.array_equal(inclusion_probabilities(b, 1e6), (b > 0).astype(float))
    assert inclusion_probabilities(np.ones(4), 2.0) == pytest.approx([0.5] * 4)
    with pytest.raises(InputError, match="finite sizes >= 0"):
        inclusion_probabilities(np.array([1.0, -1.0]), 1.0)
    with pytest.raises(InputError, match="sample size"):
        inclusion_probabilities(np.ones(3), float("nan"))


def test_estimate_is_unbiased_and_its_variance_matches_the_design_and_the_estimate():
    """Monte Carlo over Poisson samples: the mean estimate is the total (within 3 standard
    errors), the empirical variance is the design variance and the mean variance estimate is
    it too (within the draws' sampling error)."""
    rng = np.random.default_rng(1)
    y = rng.gamma(0.5, 2.0, 300)
    b = y * rng.uniform(0.3, 3.0, y.shape)  # a rough size measure, as the NBV's bound is
    pi = inclusion_probabilities(b, 40.0)
    V = ht_variance(y, pi)
    draws = 4000
    est, var = np.empty(draws), np.empty(draws)
    for k in range(draws):
        s = rng.random(y.shape) < pi
        est[k], var[k] = ht_estimate(y[s], pi[s])
    se = est.std(ddof=1) / np.sqrt(draws)
    assert abs(est.mean() - y.sum()) < 3.0 * se
    assert est.var(ddof=1) == pytest.approx(V, rel=0.1)  # ~ sqrt(2 / draws) = 2 % sampling error
    assert abs(var.mean() - V) < 3.0 * var.std(ddof=1) / np.sqrt(draws)
    # A unit with a value but no chance to be drawn makes the design biased: no finite variance.
    assert ht_variance(np.array([1.0, 2.0]), np.array([1.0, 0.0])) == float("inf")
    assert ht_variance(np.array([1.0, 0.0]), np.array([1.0, 0.0])) == 0.0
    with pytest.raises(InputError, match="every pi in"):
        ht_estimate(np.ones(2), np.array([0.5, 0.0]))


def test_size_for_rse_is_the_smallest_size_meeting_the_target():
    rng = np.random.default_rng(2)
    y = rng.gamma(0.7, 1.0, 500)
    b = y + 0.5
    for rse, offset in ((0.05, 0.0), (0.02, 10.0), (0.2, 0.0)):
        m = size_for_rse(y, b, rse, 400, offset=offset)
        target = (rse * (offset + y.sum())) ** 2
        assert ht_variance(y, inclusion_probabilities(b, m)) <= target
        assert m == 1 or ht_variance(y, inclusion_probabilities(b, m - 1)) > target
    assert size_for_rse(y, b, 1e-9, 60) == 60  # unreachable: the cap
    with pytest.raises(InputError, match="rse > 0"):
        size_for_rse(y, b, 0.0, 10)
