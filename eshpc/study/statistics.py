"""The intervals every study reports: a bootstrap interval of a mean, the Wilson interval of a
rate, and the paired bootstrap interval of an RMSE reduction (Table I, the rounding twins)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["BOOTSTRAP_RESAMPLES", "mean_interval", "wilson_interval", "reduction_interval"]

#: bootstrap resamples for the interval on the RMSE reduction
BOOTSTRAP_RESAMPLES = 2000


def mean_interval(values: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> list[float]:
    """Bootstrap 95 % interval [low, high] of the mean of ``values`` (percentile interval of the
    means of ``resamples`` seeded resamples with replacement; non-finite values dropped);
    [nan, nan] with fewer than two values. With a handful of trials it is wide, as it should be."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return [math.nan, math.nan]
    m = v[np.random.default_rng(seed).integers(0, len(v), size=(resamples, len(v)))].mean(axis=1)
    return [float(np.percentile(m, 2.5)), float(np.percentile(m, 97.5))]


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> list[float]:
    """Wilson score 95 % interval [low, high] of a rate of ``k`` events in ``n`` trials (it stays
    inside [0, 1] and is not empty at k = 0 or k = n, unlike the normal approximation);
    [nan, nan] for n = 0."""
    if n <= 0:
        return [math.nan, math.nan]
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs 0 <= k <= n, got k = {k}, n = {n}")
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # at k = 0 (k = n) the bound is 0 (1) exactly; the formula leaves round-off there
    return [0.0 if k == 0 else max(0.0, mid - half), 1.0 if k == n else min(1.0, mid + half)]


def reduction_interval(ours: Sequence[dict], baseline: Sequence[dict], resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = 0) -> list[float]:
    """Paired bootstrap 95 % interval [low, high] of the RMSE reduction 100 (1 - mean_ES /
    mean_baseline) [%]: trials are paired by (speed index, seed), the pairs resampled with
    replacement (percentile interval, seeded). Pairs where either flight failed are dropped;
    [nan, nan] with fewer than two pairs."""
    if any("index" not in r for r in (*ours, *baseline)):
        return [math.nan, math.nan]  # results without a speed index cannot be paired

    def key(r):
        return r["index"], r.get("seed")

    b = {key(r): r["payload_rmse_m"] for r in baseline}
    pairs = np.array([(r["payload_rmse_m"], b[key(r)]) for r in ours if key(r) in b], float).reshape(-1, 2)
    pairs = pairs[np.isfinite(pairs).all(axis=1)]
    if len(pairs) < 2:
        return [math.nan, math.nan]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(pairs), size=(resamples, len(pairs)))
    red = 100.0 * (1.0 - pairs[idx, 0].mean(axis=1) / pairs[idx, 1].mean(axis=1))
    return [float(np.percentile(red, 2.5)), float(np.percentile(red, 97.5))]
