"""The numbers every table is made of, each defined once.

A run's summaries (``auc``, ``last_mean``, ``nearest`` for the RMS at an ``N_smp1``), their mean
over runs with its 95% percentile-bootstrap interval (``mean_ci``), the paired difference of two
agents' runs (``paired_difference``), Spearman's rank correlation (``spearman``), and how the
tables write numbers (``number_format``, ``interval``). Runs are rows (axis 0) throughout.
"""

from __future__ import annotations

import numpy as np

from mixfs_torch.stats import bootstrap_ci


def mean_ci(values, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs and its percentile-bootstrap interval: ``[R, ...] -> 3 x [...]``."""
    values = np.asarray(values, dtype=np.float64)
    lo, hi = bootstrap_ci(values, level=level)
    return values.mean(axis=0), np.asarray(lo), np.asarray(hi)


def auc(returns: np.ndarray) -> np.ndarray:
    """Each run's area under its learning curve, its mean return per episode: ``[R, E] -> [R]``."""
    return np.asarray(returns, dtype=np.float64).mean(axis=1)


def last_mean(returns: np.ndarray, last: int) -> tuple[np.ndarray, int]:
    """Each run's mean return over its last ``last`` episodes (all of them where it has fewer),
    and how many that is: ``[R, E] -> ([R], n)``."""
    n = min(last, returns.shape[1])
    return np.asarray(returns, dtype=np.float64)[:, -n:].mean(axis=1), n


def nearest(at: np.ndarray, n: float) -> int:
    """The index of the value of ``at`` (the ``N_smp1`` a job was evaluated at) closest to
    ``n``."""
    return int(np.argmin(np.abs(np.asarray(at, dtype=np.float64) - n)))


def paired_difference(first: np.ndarray, second: np.ndarray,
                      lower_is_better: bool = False) -> dict:
    """``second - first`` of paired runs (``[P]`` each, row ``p`` of one the same seed and run
    index as row ``p`` of the other): ``mean, lo, hi`` (its bootstrap interval), ``pairs``, and
    how many pairs ``second`` wins (``better``) and ties."""
    diff = np.asarray(second, dtype=np.float64) - np.asarray(first, dtype=np.float64)
    lo, hi = bootstrap_ci(diff)
    return {"mean": float(diff.mean()), "lo": float(lo), "hi": float(hi), "pairs": diff.size,
            "better": int(np.sum(diff < 0 if lower_is_better else diff > 0)),
            "ties": int(np.sum(diff == 0))}


def ranks(x: np.ndarray) -> np.ndarray:
    """The ranks of each row of ``x [..., n]`` from 0, tied values sharing their mean rank."""
    below = (x[..., :, None] > x[..., None, :]).sum(-1)
    ties = (x[..., :, None] == x[..., None, :]).sum(-1)
    return below + (ties - 1) / 2


def spearman(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of each row of ``x, y [..., n]``: Pearson's correlation of the ranks
    (ties: their mean rank); NaN where a row's ranks are all equal."""
    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(-1, keepdims=True), ry - ry.mean(-1, keepdims=True)
    norm = np.sqrt((rx * rx).sum(-1) * (ry * ry).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, (rx * ry).sum(-1) / np.where(norm > 0, norm, 1), np.nan)


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over up to ``n`` episodes along the last axis (shorter at the start)."""
    if n <= 1:
        return x
    c = np.cumsum(x, axis=-1)
    c[..., n:] = c[..., n:] - c[..., :-n]
    return c / np.minimum(np.arange(1, x.shape[-1] + 1), n)


def number_format(values, large: float | None = None) -> str:
    """How a table writes ``values``: four decimals; scientific notation where a nonzero one is
    below 1e-3 in size; two decimals where, given ``large``, one reaches it in size (Mountain
    Car's returns count whole Gymnasium steps, -200 to about -100: four decimals would only add
    noise)."""
    size = np.abs(np.asarray(values, dtype=np.float64)).reshape(-1)
    if large is not None and size.size and size.max() >= large:
        return "{:.2f}"
    nonzero = size[size > 0]
    return "{:.4f}" if nonzero.size == 0 or nonzero.min() >= 1e-3 else "{:.3e}"


def interval(mean: float, lo: float, hi: float, fmt: str = "{:.4f}") -> str:
    """``mean [lo, hi]``, the way the tables write a mean and its interval."""
    return f"{fmt.format(mean)} [{fmt.format(lo)}, {fmt.format(hi)}]"
