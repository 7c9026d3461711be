"""Seed-level confidence intervals: a percentile bootstrap with a fixed generator seed.

Every claim and effort-matched number carries an interval over seeds. The unit resampled is
the seed: each group (a policy, or an ablation value) has one number per seed, and the
groups are resampled independently (seeds of different groups are different runs; groups
may have different seeds). A statistic is any vectorised function of the groups' means.

With few seeds the percentile bootstrap is narrow: with 2 seeds the 95% interval of a
mean is [min, max] of the two, and its coverage is below 95% for fewer than about 5
seeds. The intervals say how far the seeds spread, not more; the claims report says so.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

CONFIDENCE = 0.95
N_RESAMPLES = 10_000
SEED = 20261216  # fixed: the same data give the same interval, byte for byte


@dataclass(frozen=True)
class Interval:
    """A point estimate (the statistic of the observed means) and its percentile interval."""

    estimate: float
    low: float
    high: float

    def as_dict(self) -> dict[str, float]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high}


def bootstrap(groups: Mapping[str, np.ndarray],
              statistic: Callable[[dict[str, np.ndarray]], np.ndarray],
              n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
              seed: int = SEED) -> Interval:
    """Percentile bootstrap of `statistic` over seeds.

    `groups` maps a name to its per-seed values (1-D, at least one each). `statistic`
    receives {name: means} where each value is an array of shape (n_resamples,) (or
    shape () for the point estimate) and returns an array of the same shape. Groups are
    resampled in sorted-name order from one generator, so the result depends only on the
    data, the seed and `n_resamples`."""
    if not groups:
        raise ValueError("bootstrap needs at least one group")
    rng = np.random.default_rng(seed)
    observed, resampled = {}, {}
    for name in sorted(groups):
        values = np.asarray(groups[name], dtype=np.float64)
        if values.ndim != 1 or values.size == 0:
            raise ValueError(f"group {name!r}: expected a non-empty 1-D array of per-seed values")
        observed[name] = np.asarray(values.mean())
        index = rng.integers(0, values.size, size=(n_resamples, values.size))
        resampled[name] = values[index].mean(axis=1)
    estimate = float(statistic(observed))
    draws = np.asarray(statistic(resampled), dtype=np.float64)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(draws, [tail, 100.0 - tail])
    return Interval(estimate, float(low), float(high))


def mean_interval(values: np.ndarray, **kwargs) -> Interval:
    """The bootstrap interval of one group's mean."""
    return bootstrap({"x": np.asarray(values)}, lambda m: m["x"], **kwargs)


def log2_slope(x: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """A function of group means y (..., k) giving the least-squares slope of y against
    log2(x): the change per doubling of x (x > 0; x (k,) fixed)."""
    z = np.log2(np.asarray(x, dtype=np.float64))
    centred = z - z.mean()
    denom = float(centred @ centred)
    if denom == 0.0:
        raise ValueError("a slope needs at least two distinct values")

    def slope(y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        return (y - y.mean(axis=-1, keepdims=True)) @ centred / denom

    return slope
