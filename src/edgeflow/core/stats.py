"""Success-rate statistics (pure functions, no numpy needed): edgeflow's one home for them.

The evaluation harness, the eval stage (``edgeflow.control.trials``), checkpoint selection and the
report all use these; nothing else computes a Wilson interval or a McNemar test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

# Two-sided 95 % standard-normal quantile.
Z95 = 1.959963984540054


def two_sided_z(alpha: float) -> float:
    """Two-sided standard-normal quantile ``z_{1 - alpha/2}`` (inverse error function by bisection).

    Args:
        alpha: significance level in (0, 1); the interval covers ``1 - alpha``.
    """
    target = 1.0 - alpha / 2.0
    lo, hi = 0.0, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %).

    Unlike the normal approximation it stays inside [0, 1] and is informative at 0/n and n/n,
    which is where small closed-loop evaluations live (the seed's 19/20 and 0/10).

    Args:
        successes: number of successful trials (0 ≤ successes ≤ trials).
        trials: number of trials (> 0).
        z: standard-normal quantile of the two-sided level (``two_sided_z(alpha)`` for another).

    Returns:
        ``(low, high)`` bounds of the success probability.
    """
    if trials <= 0:
        raise ValueError(f"trials must be > 0, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in 0..{trials}, got {successes}")
    p = successes / trials
    z2 = z * z
    denom = 1 + z2 / trials
    center = (p + z2 / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / denom
    low, high = center - half, center + half
    # Exact at the boundaries (the formula gives them up to rounding).
    if successes == 0:
        low = 0.0
    if successes == trials:
        high = 1.0
    return max(0.0, low), min(1.0, high)


def paired_table(a: Sequence[bool], b: Sequence[bool]) -> dict[str, int]:
    """The 2×2 table of two paired success sequences (same seeds, same order).

    Returns:
        ``pairs``, ``both``, ``only_a`` (a succeeded, b failed), ``only_b`` and ``neither``.
    """
    if len(a) != len(b):
        raise ValueError(f"paired sequences differ in length: {len(a)} vs {len(b)}")
    both = sum(1 for x, y in zip(a, b, strict=True) if x and y)
    only_a = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    only_b = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    return {
        "pairs": len(a),
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": len(a) - both - only_a - only_b,
    }


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact (binomial) McNemar p-value from the discordant pair counts.

    ``min(1, 2·P[X <= min(only_a, only_b)])``, ``X ~ Binomial(only_a + only_b, 1/2)``; 1 with no
    discordant pairs.

    Args:
        only_a: pairs where a succeeded and b failed (``paired_table(a, b)["only_a"]``).
        only_b: pairs where b succeeded and a failed.
    """
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)
