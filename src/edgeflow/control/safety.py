"""What every command passes through: joint limits from the dataset, a per-step change limit, and
a refusal of anything non-finite.

The limits come from the demonstrations (``artifacts/dataset/stats.json``, key ``action``: per-joint
``min``/``max``), widened by a margin: a policy should never command what no demonstration did.
The per-step limit is LeRobot's ``max_relative_target`` idea (``lerobot/robots/utils.py``,
``ensure_safe_goal_position``), but relative to the previous *command* rather than the measured
position: a gripper squeezing an object never reaches its commanded closure, and capping relative
to the measured position would stop it from ever gripping harder. The first command of an episode
is capped relative to the measured state. On the SO-101 LeRobot's own ``max_relative_target`` is
also passed to the follower, so the hardware keeps its own guard.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from edgeflow.control.config import SafetyConfig
from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError, EdgeflowError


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
    # Largest change per control step per joint (None: no rate limit).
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
                "the per-step change limit must be finite and >= 0 (control.safety.max_step_change_fraction)"
            )

    @property
    def dim(self) -> int:
        return int(self.low.shape[0])


def limits_from_stats(stats: Mapping[str, Any], cfg: SafetyConfig, key: str = "action") -> JointLimits:
    """Joint limits from dataset statistics (``stats[key]["min"|"max"]``) and the safety config."""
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
    max_step = None if cfg.max_step_change_fraction is None else cfg.max_step_change_fraction * span
    return JointLimits(low=lo - margin, high=hi + margin, max_step=max_step)


def load_limits(path: str | os.PathLike[str], cfg: SafetyConfig, key: str = "action") -> JointLimits:
    """:func:`limits_from_stats` of a ``stats.json`` file; a missing file is a one-line DataError."""
    if not os.path.isfile(path):
        raise DataError(f"{path}: dataset statistics not found; run 'dvc repro dataset' or pass --stats PATH")
    return limits_from_stats(read_json(path), cfg, key)


@dataclass
class SafeCommand:
    """A command after the safety filter, with what the filter did."""

    # The command sent to the robot.
    action: np.ndarray
    # Joints clipped to the joint limits.
    clamped_joints: int
    # Joints slowed by the per-step change limit.
    rate_limited_joints: int


class SafetyFilter:
    """Clamp to joint limits, then limit the change from the previous command."""

    def __init__(self, limits: JointLimits) -> None:
        self.limits = limits
        self._last: np.ndarray | None = None

    def reset(self, measured_state: np.ndarray | None) -> None:
        """Start an episode; the first command is limited relative to ``measured_state``.

        Raises UnsafeStateError if the state has a NaN or Inf (a rate limit around NaN would pass NaN
        to every command of the episode).
        """
        self._last = None
        if measured_state is not None:
            state = self._check_dim(measured_state)
            check_finite_state(state)
            self._last = state.astype(np.float64)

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
        Whatever the source, the command returned is finite and inside the joint limits.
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
            limited = np.minimum(np.maximum(clipped, self._last - lim.max_step), self._last + lim.max_step)
            n_rate = int(np.count_nonzero(limited != clipped))
            # Joint limits win over the rate limit (only matters if the robot starts outside them).
            clipped = np.minimum(np.maximum(limited, lim.low), lim.high)
        self._last = clipped
        return SafeCommand(
            action=clipped.astype(np.float32), clamped_joints=n_clamped, rate_limited_joints=n_rate
        )


def check_finite_state(state: np.ndarray) -> None:
    """Raise UnsafeStateError naming the joints whose measured state is NaN or Inf."""
    if not np.all(np.isfinite(state)):
        bad = np.flatnonzero(~np.isfinite(np.asarray(state, dtype=np.float64))).tolist()
        raise UnsafeStateError(f"the robot's measured state is not finite (joints {bad}); check the bus")
