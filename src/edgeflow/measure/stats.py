"""Latency statistics and the dispersion of repeated runs (pure numpy)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Two-sided 95 % Student t quantiles, t_{0.975, df}, df = 1..30 (beyond: the normal 1.96).
# fmt: off
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)
# fmt: on


def t_quantile_975(df: int) -> float:
    """t_{0.975} for ``df`` degrees of freedom (table to 30, then 1.96)."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    return _T975[df - 1] if df <= len(_T975) else 1.96


def latency_summary(latencies_ms: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Mean, p50, p95, p99, min, max, std (ms) and throughput (inferences/s) of one sample set."""
    x = np.asarray(latencies_ms, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError("latencies_ms must be a non-empty 1-D sequence")
    if not np.all(np.isfinite(x)) or np.any(x <= 0):
        raise ValueError("latencies_ms must be finite and > 0")
    p50, p95, p99 = np.percentile(x, [50, 95, 99])
    return {
        "mean_ms": float(x.mean()),
        "p50_ms": float(p50),
        "p95_ms": float(p95),
        "p99_ms": float(p99),
        "min_ms": float(x.min()),
        "max_ms": float(x.max()),
        "std_ms": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "n": int(x.size),
        # Sequential, batch 1: one inference after another.
        "throughput_per_s": float(1000.0 / x.mean()),
    }


def interval95(values: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Mean of R repeated-run values with its two-sided 95 % Student t interval.

    With a single run the interval is undefined: ``lo``/``hi`` are NaN and ``half_width`` is NaN.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError("values must be a non-empty 1-D sequence")
    mean = float(x.mean())
    if x.size < 2:
        nan = math.nan
        return {"mean": mean, "lo": nan, "hi": nan, "half_width": nan, "rel_half_width": nan, "runs": 1}
    half = t_quantile_975(x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return {
        "mean": mean,
        "lo": mean - half,
        "hi": mean + half,
        "half_width": half,
        "rel_half_width": half / mean if mean else math.nan,
        "runs": int(x.size),
    }


def ratio_interval95(baseline: Sequence[float], candidate: Sequence[float]) -> dict[str, float]:
    """Speed-up baseline/candidate per paired repeat (run i of both were measured back to back), with
    its 95 % interval: pairing cancels the machine-load drift both runs saw."""
    b = np.asarray(baseline, dtype=np.float64)
    c = np.asarray(candidate, dtype=np.float64)
    if b.shape != c.shape or b.ndim != 1 or b.size == 0:
        raise ValueError("baseline and candidate must be equal-length 1-D sequences")
    return interval95(b / c)
