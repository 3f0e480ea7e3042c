"""Why a closed-loop trial failed, read from the simulator's privileged state.

A trial's outcome is one of :data:`FAILURE_MODES`, decided in this order:

- ``success``: the task's success criterion was met.
- ``safety_stop``: the loop stopped on a fault before the episode's end (stale camera, a
  non-finite action, a stop request): the safe hold ended it, not the policy.
- ``stale_inference``: for at least :data:`STALE_HELD_FRACTION` of the commands no fresh action
  existed (the loop held the last command while a chunk was late): the policy's latency, not its
  skill, decided the trial.
- ``never_grasped``: the object never left the table in a gripper (gym-aloha's reward never reached
  the "lifted" level: for the transfer cube, reward 2 = held by the right gripper off the table).
- ``dropped``: it was lifted, and at the end it is back at table height.
- ``timeout``: it was lifted and is still off the table at the end: the task was under way when
  the episode's time ran out (for the transfer cube: held, never handed over in time).

The rewards are gym-aloha's own per-step rewards, computed from the physics' contacts; the object's
height is its free joint's z. Device-safe: the standard library and numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

FAILURE_MODES = ("success", "safety_stop", "stale_inference", "never_grasped", "dropped", "timeout")
# Share of held commands (no fresh action) from which a failed trial counts as stale inference.
STALE_HELD_FRACTION = 0.1
# Stop reasons that mean the loop's safety path ended the episode.
SAFETY_STOP_REASONS = ("camera_stale", "non_finite_action", "stop_requested")
# Height above its lowest height of the episode (resting on the table), in metres, from which the
# object counts as off the table.
LIFT_MARGIN_M = 0.01


@dataclass(frozen=True)
class Outcome:
    """One trial's classified outcome."""

    # One of FAILURE_MODES.
    mode: str
    # The evidence, in words (max reward, held share, final height).
    detail: str
    # Highest per-step reward of the episode.
    max_reward: float
    # Object height at the end above its lowest of the episode, metres (None: not recorded).
    final_lift_m: float | None


def classify_trial(
    *,
    success: bool,
    stop_reason: str,
    steps: int,
    held_steps: int,
    rewards: Sequence[float],
    object_z_m: Sequence[float] | None = None,
    lifted_reward: float = 2.0,
) -> Outcome:
    """Classify one trial (see the module docstring for the order of the rules).

    Args:
        success: the task's criterion was met.
        stop_reason: the control loop's stop reason.
        steps: commands sent.
        held_steps: commands that repeated the last one because no fresh action existed.
        rewards: the task's reward after each command.
        object_z_m: the object's height after each command, starting with its height at reset.
            Its final height above the episode's lowest is the "still lifted" evidence.
        lifted_reward: the task's reward level that means "lifted off the table in a gripper".
    """
    r = np.asarray(rewards, dtype=np.float64)
    max_reward = float(r.max()) if r.size else 0.0
    lift = None
    if object_z_m is not None and len(object_z_m) > 1:
        # above its lowest height of the episode: resting on the table (it may spawn a little above it)
        lift = float(object_z_m[-1] - min(object_z_m))
    held_share = held_steps / steps if steps else 0.0
    evidence = f"max reward {max_reward:g}, held {held_steps}/{steps}"
    if lift is not None:
        evidence += f", final lift {lift * 100:.1f} cm"
    if success:
        mode = "success"
    elif stop_reason in SAFETY_STOP_REASONS:
        mode = "safety_stop"
        evidence = f"stopped: {stop_reason}; {evidence}"
    elif held_share >= STALE_HELD_FRACTION:
        mode = "stale_inference"
    elif max_reward < lifted_reward:
        mode = "never_grasped"
    elif lift is not None and lift > LIFT_MARGIN_M or lift is None and r.size and r[-1] >= lifted_reward:
        mode = "timeout"
    else:
        mode = "dropped"
    return Outcome(mode=mode, detail=evidence, max_reward=max_reward, final_lift_m=lift)


def failure_counts(modes: Sequence[str]) -> dict[str, int]:
    """Trials per outcome, every mode listed (0 where none)."""
    return {m: sum(1 for x in modes if x == m) for m in FAILURE_MODES}
