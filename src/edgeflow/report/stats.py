"""Success-rate statistics the report recomputes from counts and paired trials (pure Python).

The eval stage reports its own intervals and tests; the report recomputes them from the raw counts
so that a table built from partial inputs (or an older eval) is still right, and says when the
stage's numbers disagree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def _z(alpha: float) -> float:
    """Two-sided normal quantile z_{1-alpha/2} (inverse error function by bisection)."""
    target = 1.0 - alpha / 2.0
    lo, hi = 0.0, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def wilson_interval(successes: int, trials: int, alpha: float = 0.05) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; (0, 1) with no trials."""
    if trials <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= trials:
        raise ValueError(f"successes ({successes}) must be within 0..trials ({trials})")
    z = _z(alpha)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts.

    Args:
        b: pairs where the reference succeeded and the candidate failed.
        c: pairs where the candidate succeeded and the reference failed.
    """
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def paired_counts(reference: Sequence[bool], candidate: Sequence[bool]) -> tuple[int, int]:
    """Discordant counts (b, c) of two equally long, paired outcome sequences."""
    if len(reference) != len(candidate):
        raise ValueError("paired outcomes must have equal length")
    b = sum(1 for r, c in zip(reference, candidate, strict=True) if r and not c)
    c = sum(1 for r, c in zip(reference, candidate, strict=True) if c and not r)
    return b, c
