"""Statistics of learning sessions: intervals, rank tests and trend verdicts.

Every figure is the same on every machine: means are exactly rounded sums
(:func:`math.fsum`), the bootstrap draws its resamples from a seeded PCG64 generator, and the
rank tests (SciPy's) depend only on the order of the values.

* :func:`summary`: mean with a 95 % percentile-bootstrap interval, median, sample std
  (ddof = 1) of the sessions' final costs;
* :func:`rank_test`: two-sided Mann–Whitney U test of two strategies' final costs (exact
  distribution where SciPy can, without ties and for up to 8 per side; the normal
  approximation with tie correction otherwise);
* :func:`trend`: a paired test over sessions of a feature's change from the initial policy
  (Wilcoxon signed-rank), and its verdict against the direction the paper predicts:
  "holds" (p < 0.05, the predicted sign), "does not hold" (p < 0.05, the other sign) or
  "undecided".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["ALPHA", "bootstrap_interval", "rank_test", "summary", "trend"]

#: significance level of every verdict
ALPHA = 0.05
#: bootstrap resamples, and the generator's seed
RESAMPLES, BOOTSTRAP_SEED = 10_000, 0


def _mean(values: Sequence[float]) -> float:
    return math.fsum(values) / len(values)


def bootstrap_interval(
    values: Sequence[float], level: float = 0.95, resamples: int = RESAMPLES
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean: the (1 − level)/2 and (1 + level)/2
    quantiles (numpy's default, linear interpolation) of the means of ``resamples``
    resamples with replacement, each mean an exactly rounded sum over n."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"bootstrap_interval needs at least 2 values, got {x.shape}")
    rng = np.random.Generator(np.random.PCG64(BOOTSTRAP_SEED))
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    means = np.array([math.fsum(row) / x.size for row in x[idx]])
    lo, hi = np.quantile(np.sort(means), [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def summary(values: Sequence[float]) -> dict[str, float | int | list[float]]:
    """n, mean, its 95 % bootstrap interval, median and sample std (ddof = 1)."""
    x = [float(v) for v in values]
    n = len(x)
    mean = _mean(x)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in x) / (n - 1)) if n > 1 else math.nan
    interval = list(bootstrap_interval(x)) if n > 1 else [math.nan, math.nan]
    return {
        "n": n,
        "mean": mean,
        "interval_95": interval,
        "median": float(np.median(x)),
        "std": std,
    }


def rank_test(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided p-value of the Mann–Whitney U test that ``a`` and ``b`` come from one
    distribution (see the module docstring for the method)."""
    from scipy.stats import mannwhitneyu

    return float(mannwhitneyu(list(a), list(b), alternative="two-sided").pvalue)


def trend(changes: Sequence[float], predicted: int) -> dict[str, float | str]:
    """Wilcoxon signed-rank test of per-session changes against 0, and the verdict for the
    ``predicted`` sign (+1: increases, −1: decreases)."""
    from scipy.stats import wilcoxon

    if predicted not in (-1, 1):
        raise ValueError(f"predicted must be +1 or -1, got {predicted!r}")
    x = [float(v) for v in changes]
    median = float(np.median(x))
    if all(v == 0.0 for v in x):
        return {"median_change": 0.0, "p": 1.0, "verdict": "undecided"}
    p = float(wilcoxon(x, alternative="two-sided").pvalue)
    if p < ALPHA:
        verdict = "holds" if median * predicted > 0 else "does not hold"
    else:
        verdict = "undecided"
    return {"median_change": median, "p": p, "verdict": verdict}
