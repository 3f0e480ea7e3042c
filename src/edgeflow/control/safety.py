"""What every command passes through: joint limits from the dataset, a joint speed limit, and a
refusal of anything non-finite.

The limits come from the demonstrations (``artifacts/dataset/stats.json``, key ``action``: per-joint
``min``/``max``), widened by a margin: a policy should never command what no demonstration did.
The speed limit is per second (``control.safety.max_joint_speed_fraction_per_s``, a fraction of each
joint's range): each tick may change a command by that divided by ``control.rate_hz``, so a faster
loop does not move the arm faster. A tick is one period whatever the clock says: a late tick does
not earn a larger step. The per-tick cap is LeRobot's ``max_relative_target`` idea
(``lerobot/robots/utils.py``, ``ensure_safe_goal_position``), but relative to the previous *command*
rather than the measured position: a gripper squeezing an object never reaches its commanded
closure, and capping relative to the measured position would stop it from ever gripping harder. The
first command of an episode is capped relative to the measured state.

A robot that starts (or holds at tick 0) outside the joint limits is moved toward them at the speed
limit, never put at the limit in one tick: the arm is physically where it was measured, and the
smallest motion that makes the command safe is one step toward the range per tick (each such
command lies between the arm and the range). Refusing to start instead would leave the operator to
move a powered arm by hand; the start outside the range is logged, naming the joints. With the
speed limit off (null) the joint limits alone apply, and a start outside them jumps to the limit.
On the SO-101 LeRobot's own ``max_relative_target`` is also passed to the follower, so the hardware
keeps its own guard.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from edgeflow.control.config import SafetyConfig
from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError, EdgeflowError

log = logging.getLogger(__name__)


class UnsafeActionError(EdgeflowError):
    """A policy produced an action the loop refuses to send (NaN or Inf)."""


class UnsafeStateError(UnsafeActionError):
    """The robot's measured state is not finite (a bad encoder read, a bus error turned into NaN):
    nothing derived from it may be sent."""


@dataclass(frozen=True)
class JointLimits:
    """Per-joint command bounds in robot units."""

    # Lowest allowed command per joint.
    low: np.ndarray
    # Highest allowed command per joint.
    high: np.ndarray
    # Largest change of a command per control tick per joint, robot units (the speed limit divided by
    # control.rate_hz; None: no speed limit).
    max_step: np.ndarray | None

    def __post_init__(self) -> None:
        # Checked once here, so the per-tick filter needs no check of its own output: finite inputs
        # through finite bounds give a finite command.
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise DataError("joint limits must be finite; rerun the dataset stage (dvc repro dataset)")
        if self.max_step is not None and not (
            np.all(np.isfinite(self.max_step)) and np.all(self.max_step >= 0)
        ):
            raise DataError(
                "the per-tick change limit must be finite and >= 0 "
                "(control.safety.max_joint_speed_fraction_per_s / control.rate_hz)"
            )

    @property
    def dim(self) -> int:
        return int(self.low.shape[0])


def limits_from_stats(
    stats: Mapping[str, Any], cfg: SafetyConfig, *, rate_hz: float, key: str = "action"
) -> JointLimits:
    """Joint limits from dataset statistics (``stats[key]["min"|"max"]``) and the safety config.

    Args:
        stats: the dataset statistics (``artifacts/dataset/stats.json``).
        cfg: the safety config (margin, speed limit per second).
        rate_hz: the control rate the limits are for (``control.rate_hz``): the per-tick step is the
            speed limit divided by it.
        key: the statistics' key whose min/max bound the commands.
    """
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise DataError(f"rate_hz must be a positive finite number (control.rate_hz), got {rate_hz!r}")
    if key not in stats or "min" not in stats[key] or "max" not in stats[key]:
        raise DataError(
            f"dataset statistics lack '{key}' min/max; rerun the dataset stage (dvc repro dataset)"
        )
    lo = np.asarray(stats[key]["min"], dtype=np.float64).reshape(-1)
    hi = np.asarray(stats[key]["max"], dtype=np.float64).reshape(-1)
    if lo.shape != hi.shape or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) or np.any(hi < lo):
        raise DataError(
            f"dataset statistics of '{key}' have inconsistent or non-finite min/max; rerun the dataset stage"
        )
    span = hi - lo
    margin = cfg.joint_margin_fraction * span
    speed = cfg.max_joint_speed_fraction_per_s
    max_step = None if speed is None else speed * span / float(rate_hz)
    return JointLimits(low=lo - margin, high=hi + margin, max_step=max_step)


def load_limits(
    path: str | os.PathLike[str], cfg: SafetyConfig, *, rate_hz: float, key: str = "action"
) -> JointLimits:
    """:func:`limits_from_stats` of a ``stats.json`` file; a missing file is a one-line DataError."""
    if not os.path.isfile(path):
        raise DataError(f"{path}: dataset statistics not found; run 'dvc repro dataset' or pass --stats PATH")
    return limits_from_stats(read_json(path), cfg, rate_hz=rate_hz, key=key)


@dataclass
class SafeCommand:
    """A command after the safety filter, with what the filter did."""

    # The command sent to the robot.
    action: np.ndarray
    # Joints clipped to the joint limits.
    clamped_joints: int
    # Joints slowed by the speed limit (per-tick change).
    rate_limited_joints: int


class SafetyFilter:
    """Clamp to joint limits, then limit the change from the previous command (the speed limit)."""

    def __init__(self, limits: JointLimits) -> None:
        self.limits = limits
        self._last: np.ndarray | None = None

    def reset(self, measured_state: np.ndarray | None) -> None:
        """Start an episode; the first command is limited relative to ``measured_state``.

        Raises UnsafeStateError if the state has a NaN or Inf (a rate limit around NaN would pass NaN
        to every command of the episode). A state outside the joint limits is logged: the commands
        then move it toward them at the speed limit (the module docstring says why).
        """
        self._last = None
        if measured_state is not None:
            state = self._check_dim(measured_state)
            check_finite_state(state)
            self._last = state.astype(np.float64)
            outside = np.flatnonzero((self._last < self.limits.low) | (self._last > self.limits.high))
            if outside.size:
                how = "one speed-limited step per tick" if self.limits.max_step is not None else "at once"
                log.warning(
                    "the robot starts outside the demonstrations' joint range (+ margin) at joints %s; "
                    "the commands move it toward the range %s",
                    outside.tolist(),
                    how,
                )

    @property
    def last_command(self) -> np.ndarray | None:
        return None if self._last is None else self._last.copy()

    def _check_dim(self, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        if a.shape[0] != self.limits.dim:
            raise DataError(
                f"action has {a.shape[0]} joints but the dataset limits have {self.limits.dim}; "
                "the policy and the dataset statistics do not belong together"
            )
        return a

    def apply(self, action: np.ndarray, source: str = "policy") -> SafeCommand:
        """The command to send for ``action``; raises UnsafeActionError on NaN/Inf (nothing is sent).

        ``source`` names where the action came from (policy, ensemble, hold, state) for the message.
        Whatever the source, the command returned is finite, and inside the joint limits or (a robot
        that started outside them) one speed-limited step closer to them than the previous command.
        """
        a = self._check_dim(action)
        if not math.isfinite(a.sum()):  # NaN/Inf in any joint (cheaper per tick than isfinite().all())
            raise UnsafeActionError(
                f"{source} produced a non-finite action (joints {np.flatnonzero(~np.isfinite(a)).tolist()})"
            )
        # np.minimum(np.maximum(…)) is np.clip's arithmetic at a third of its call overhead on
        # vectors this small (this runs every tick).
        lim = self.limits
        clipped = np.minimum(np.maximum(a, lim.low), lim.high)
        n_clamped = int(np.count_nonzero(clipped != a))
        n_rate = 0
        if lim.max_step is not None and self._last is not None:
            # No clamp after this one: when the previous command (the measured state at tick 0) lies
            # outside the joint limits, clamping again would put the command at the limit in one tick.
            # The step toward the clamped target brings it closer to the range by max_step instead.
            limited = np.minimum(np.maximum(clipped, self._last - lim.max_step), self._last + lim.max_step)
            n_rate = int(np.count_nonzero(limited != clipped))
            clipped = limited
        self._last = clipped
        return SafeCommand(
            action=clipped.astype(np.float32), clamped_joints=n_clamped, rate_limited_joints=n_rate
        )


def check_finite_state(state: np.ndarray) -> None:
    """Raise UnsafeStateError naming the joints whose measured state is NaN or Inf."""
    if not np.all(np.isfinite(state)):
        bad = np.flatnonzero(~np.isfinite(np.asarray(state, dtype=np.float64))).tolist()
        raise UnsafeStateError(f"the robot's measured state is not finite (joints {bad}); check the bus")
