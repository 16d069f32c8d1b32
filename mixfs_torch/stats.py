"""Summaries over runs: means and percentile-bootstrap confidence intervals."""

from __future__ import annotations

import numpy as np


def bootstrap_ci(values, level: float = 0.95, n_boot: int = 10_000,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Percentile-bootstrap interval of the mean over runs (axis 0).

    ``values`` is ``[R]`` or ``[R, T]`` (a curve per run); the result is ``(lo, hi)`` with the
    shape of one run. Runs are resampled with replacement ``n_boot`` times; the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled means. With a single
    run the interval collapses onto it.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 0 or v.shape[0] == 0:
        raise ValueError("bootstrap_ci needs at least one run along axis 0")
    rng = np.random.default_rng(seed)
    r = v.shape[0]
    idx = rng.integers(0, r, size=(n_boot, r))
    # how often each run is drawn in each resample, so the means are one matrix product
    counts = np.zeros((n_boot, r))
    np.add.at(counts, (np.arange(n_boot)[:, None], idx), 1.0)
    means = (counts @ v.reshape(r, -1) / r).reshape(n_boot, *v.shape[1:])
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha], axis=0)
    return lo, hi
