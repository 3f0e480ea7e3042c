"""The interleaved schedule of paired closed-loop trials.

The Wilson interval and the exact McNemar test are edgeflow.core.stats' (one home for both).
Pure Python, device side.
"""

from __future__ import annotations

import random
from collections.abc import Mapping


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
