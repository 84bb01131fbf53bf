"""Means over seeds with their 95 % BCa bootstrap intervals, as every table gives them."""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats

BOOTSTRAP_RESAMPLES = 10_000


def finite(values) -> np.ndarray:
    v = np.asarray([np.nan if x is None else x for x in values], float)
    return v[np.isfinite(v)]


def mean_ci(values, resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float, float] | None:
    """The mean over seeds and its 95 % BCa bootstrap interval, leaving out
    seeds without a value (None, NaN); None when no seed has one. BCa corrects
    the percentile interval for the bootstrap distribution's bias and skew, yet
    at 10 seeds it too holds the mean less often than 95 % (docs/results.md,
    "Intervals"); where it is undefined (every value equal, or too few
    distinct ones) the percentile interval stands in. The resampling is
    seeded, so a table is the same each time it is made."""
    v = finite(values)
    if not v.size:
        return None
    mean = float(v.mean())
    if np.all(v == v[0]):
        return mean, mean, mean
    return (mean, *_interval((v,), np.mean, resamples))


def _interval(samples, statistic, resamples: int) -> tuple[float, float]:
    """The 95 % BCa bootstrap interval of ``statistic(*samples, axis=-1)``,
    the seeds resampled together (as pairs where there are several samples),
    seeded; the percentile interval where BCa is undefined."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        low, high = stats.bootstrap(
            samples, statistic, paired=len(samples) > 1, n_resamples=resamples, method="BCa",
            vectorized=True, random_state=np.random.default_rng(0),
        ).confidence_interval  # fmt: skip
    if not (np.isfinite(low) and np.isfinite(high)):
        rng = np.random.default_rng(0)
        n = samples[0].size
        idx = rng.integers(0, n, (resamples, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            resampled = statistic(*(s[idx] for s in samples), axis=-1)
        low, high = np.nanpercentile(resampled, (2.5, 97.5))
    return float(low), float(high)


def mean_std(values) -> str:
    """Mean ± std over seeds, leaving out seeds without a value (None, NaN)."""
    v = finite(values)
    return f"{v.mean():.4f} ± {v.std():.4f}" if v.size else "n/a"


def fmt_ci(values, digits: int = 4) -> str:
    stats = mean_ci(values)
    if stats is None:
        return "n/a"
    mean, low, high = stats
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def ratio_ci(numerator, denominator, resamples: int = BOOTSTRAP_RESAMPLES):
    """mean(numerator) / mean(denominator) over paired seeds, and its 95 %
    interval from resampling the seeds as pairs (BCa; the percentile where
    BCa is undefined); None when no seed has both values or the
    denominator's mean is 0."""
    a = np.asarray([np.nan if x is None else x for x in numerator], float)
    b = np.asarray([np.nan if x is None else x for x in denominator], float)
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if not a.size or b.mean() == 0:
        return None

    def ratio(x, y, axis=-1):
        return x.mean(axis) / y.mean(axis)

    return (float(ratio(a, b)), *_interval((a, b), ratio, resamples))
