"""Statistics of paired closed-loop trials: the exact McNemar test and the interleaved schedule.

The Wilson interval is edgeflow.evaluation.stats.wilson_interval (shared with the evaluation harness).
Pure Python (math only), device side.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float | int]:
    """Exact (binomial) McNemar test of two paired success sequences (same seeds, same order).

    Returns the 2×2 counts (``both``, ``only_a``, ``only_b``, ``neither``) and the two-sided
    p-value ``min(1, 2·P[X <= min(only_a, only_b)])``, ``X ~ Binomial(only_a + only_b, 1/2)``.
    """
    if len(a) != len(b):
        raise ValueError(f"paired sequences differ in length: {len(a)} vs {len(b)}")
    both = sum(1 for x, y in zip(a, b, strict=True) if x and y)
    only_a = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    only_b = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    neither = len(a) - both - only_a - only_b
    n = only_a + only_b
    k = min(only_a, only_b)
    p = 1.0 if n == 0 else min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)
    return {
        "pairs": len(a),
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": neither,
        "p_value": p,
    }


def interleaved_schedule(trials: Mapping[str, int], seed: int) -> list[tuple[str, int]]:
    """The order trials run in: ``(condition, trial index)``, randomized blocks.

    Block ``i`` holds trial ``i`` of every condition that has that many trials, in an order drawn
    from ``seed``; so conditions alternate throughout the run (slow drift — a warming CPU, a
    loaded machine, on the robot a wearing gripper — hits them alike), trial ``i`` of every
    condition starts from the same initial state, and the same seed gives the same schedule.
    """
    rng = random.Random(seed)
    out: list[tuple[str, int]] = []
    for i in range(max(trials.values(), default=0)):
        block = [c for c in trials if trials[c] > i]
        rng.shuffle(block)
        out += [(c, i) for c in block]
    return out
