"""Session statistics against independent references: exact enumeration of the rank tests'
null distributions, and a plain-numpy bootstrap."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from torchdmp.tasks.statistics import bootstrap_interval, rank_test, summary, trend


def test_summary_by_hand():
    s = summary([1.0, 2.0, 4.0, 5.0])
    assert s["n"] == 4 and s["mean"] == 3.0 and s["median"] == 3.0
    assert s["std"] == pytest.approx(math.sqrt(10 / 3))
    lo, hi = s["interval_95"]
    assert 1.0 <= lo < 3.0 < hi <= 5.0


def test_bootstrap_matches_a_plain_numpy_bootstrap_and_is_repeatable():
    x = np.random.default_rng(3).normal(size=20)
    lo, hi = bootstrap_interval(x)
    rng = np.random.Generator(np.random.PCG64(0))
    idx = rng.integers(0, 20, size=(10_000, 20))
    plain = np.quantile(x[idx].mean(axis=1), [0.025, 0.975])
    assert lo == pytest.approx(plain[0], abs=1e-12) and hi == pytest.approx(plain[1], abs=1e-12)
    assert bootstrap_interval(x) == (lo, hi)
    # about the normal-theory interval for the mean
    half = 1.96 * x.std(ddof=1) / math.sqrt(20)
    assert lo == pytest.approx(x.mean() - half, abs=0.15) and hi == pytest.approx(
        x.mean() + half, abs=0.15
    )
    with pytest.raises(ValueError):
        bootstrap_interval([1.0])


def _exact_mannwhitney(a, b) -> float:
    """Two-sided p by enumerating every split of the pooled values (no ties)."""
    pooled = list(a) + list(b)
    ranks = {v: r + 1 for r, v in enumerate(sorted(pooled))}
    n1 = len(a)
    u = sum(ranks[v] for v in a) - n1 * (n1 + 1) / 2
    mean = n1 * len(b) / 2
    count = total = 0
    for chosen in itertools.combinations(range(len(pooled)), n1):
        ui = sum(ranks[pooled[i]] for i in chosen) - n1 * (n1 + 1) / 2
        total += 1
        count += abs(ui - mean) >= abs(u - mean) - 1e-12
    return count / total


def test_rank_test_is_the_exact_mann_whitney_for_small_samples():
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, b = rng.normal(size=5), rng.normal(0.8, 1.0, size=6)
        assert rank_test(a, b) == pytest.approx(_exact_mannwhitney(a, b), rel=1e-9)


def _exact_signed_rank(x) -> float:
    """Two-sided p of the Wilcoxon signed-rank statistic by enumerating all sign patterns."""
    ranks = np.argsort(np.argsort(np.abs(x))) + 1
    w = ranks[np.asarray(x) > 0].sum()
    mean = ranks.sum() / 2
    count = 0
    for signs in itertools.product((0, 1), repeat=len(x)):
        wi = (ranks * np.array(signs)).sum()
        count += abs(wi - mean) >= abs(w - mean) - 1e-12
    return count / 2 ** len(x)


def test_trend_verdicts_follow_the_exact_signed_rank_test():
    up = [0.5, 1.2, 0.3, 2.0, 0.8, 1.1, 0.25, 0.9]
    result = trend(up, +1)
    assert result["p"] == pytest.approx(_exact_signed_rank(up), rel=1e-9)
    assert result["p"] < 0.05 and result["verdict"] == "holds"
    assert trend(up, -1)["verdict"] == "does not hold"
    mixed = [0.5, -1.2, 0.3, -2.0, 0.8, -1.1, 0.25, 0.9]
    assert trend(mixed, +1)["verdict"] == "undecided"
    assert trend([0.0] * 5, +1)["verdict"] == "undecided"
    with pytest.raises(ValueError):
        trend(up, 0)
