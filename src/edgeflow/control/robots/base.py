"""The interface every robot target implements, and the registry that names them."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from edgeflow.core.errors import EdgeflowError
from edgeflow.core.policy import Observation
from edgeflow.core.registry import Registry
from edgeflow.core.sections import TaskConfig

# The one clock the loop and the robots stamp with (monotonic, sub-microsecond).
now_s = time.perf_counter


class RobotError(EdgeflowError):
    """A robot target cannot be reached or used (ports, cameras, calibration)."""


class CameraStaleError(RobotError):
    """A camera stopped delivering frames (its newest frame is older than the timeout)."""


@dataclass
class RobotObservation:
    """One observation and when each camera's frame was captured."""

    # LeRobot-keyed observation (edgeflow.core.policy): state float32, images uint8 HWC.
    obs: Observation
    # Capture time of each camera's newest frame, on :data:`now_s`'s clock, by camera name.
    frame_time_s: dict[str, float] = field(default_factory=dict)


@dataclass
class ActResult:
    """What the robot reports after one command."""

    # The task's success criterion is met (sim: gym-aloha's max reward reached).
    success: bool = False
    # The target ended the episode (sim: success or its length reached).
    done: bool = False
    # Anything else the target reports (reward, step).
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """A robot the control loop drives: observe, command a joint target, hold, close."""

    # Registry name of the target ("sim", "so101").
    name: str
    # Joint-state and action dimensions.
    state_dim: int
    action_dim: int
    # Camera names (observation.images.<name>).
    cameras: list[str]

    def start_episode(self, seed: int | None) -> None:
        """Bring the robot to an episode's initial state (sim: reset with ``seed``)."""
        ...

    def observe(self) -> RobotObservation:
        """The newest observation, without blocking longer than a camera timeout."""
        ...

    def act(self, action: np.ndarray) -> ActResult:
        """Send one joint-target command (already safety-filtered)."""
        ...

    def hold(self) -> None:
        """Keep the current position (safe stop): no new motion, torque kept."""
        ...

    def close(self) -> None:
        """Release the hardware or simulator."""
        ...


# name → factory(task, options) → Robot. Factories import their heavy packages lazily.
RobotFactory = Callable[[TaskConfig, Mapping[str, Any]], Robot]
ROBOTS: Registry[RobotFactory] = Registry("robot target")


def make_robot(name: str, task: TaskConfig, options: Mapping[str, Any] | None = None) -> Robot:
    """Build robot target ``name`` (see :data:`ROBOTS`); unknown names fail with the known ones."""
    return ROBOTS.get(name)(task, dict(options or {}))
