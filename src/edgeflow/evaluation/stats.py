"""Success-rate statistics (pure functions, no numpy needed)."""

from __future__ import annotations

import math

# Two-sided 95 % standard-normal quantile.
Z95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %).

    Unlike the normal approximation it stays inside [0, 1] and is informative at 0/n and n/n,
    which is where small closed-loop evaluations live (the seed's 19/20 and 0/10).

    Args:
        successes: number of successful trials (0 ≤ successes ≤ trials).
        trials: number of trials (> 0).
        z: standard-normal quantile of the two-sided level.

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
