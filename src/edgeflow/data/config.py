"""Typed config of the ``collect`` and ``dataset`` stages (their params.yaml sections)."""

from __future__ import annotations

from dataclasses import dataclass

from edgeflow.core.config import require_positive
from edgeflow.core.sections import BaseConfig, PathsConfig, TaskConfig
from edgeflow.sim.config import RenderConfig


@dataclass(frozen=True)
class CollectConfig:
    # Demonstrations to keep (only successful ones unless keep_failed).
    episodes: int
    # Attempts allowed per kept episode on average before the stage gives up (episodes × this in all).
    max_attempts_per_episode: int = 3
    # Keep episodes the expert failed (off: the dataset holds successes only, as in the ACT recipe).
    keep_failed: bool = False
    # Worker processes rolling out episodes in parallel (each with its own simulator and GL context).
    workers: int = 2
    # Store camera streams as video through LeRobot's encoder (off: PNG frames).
    use_videos: bool = True
    # Render quality of the simulator's cameras (recorded with the dataset).
    render: RenderConfig = RenderConfig()

    def __post_init__(self) -> None:
        require_positive(
            episodes=self.episodes,
            max_attempts_per_episode=self.max_attempts_per_episode,
            workers=self.workers,
        )

    @property
    def max_attempts(self) -> int:
        """Attempts the stage may make in all."""
        return self.episodes * self.max_attempts_per_episode


@dataclass(frozen=True)
class CollectStageConfig:
    base: BaseConfig
    paths: PathsConfig
    task: TaskConfig
    collect: CollectConfig


@dataclass(frozen=True)
class DatasetConfig:
    # Fraction of episodes held out for evaluation and calibration parity checks.
    heldout_fraction: float = 0.2
    # At least this many held-out episodes (when the dataset has more than one).
    min_heldout_episodes: int = 1

    def __post_init__(self) -> None:
        if not 0.0 <= self.heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must be in [0, 1), got {self.heldout_fraction}")
        if self.min_heldout_episodes < 0:
            raise ValueError(f"min_heldout_episodes must be >= 0, got {self.min_heldout_episodes}")


@dataclass(frozen=True)
class DatasetStageConfig:
    base: BaseConfig
    paths: PathsConfig
    task: TaskConfig
    dataset: DatasetConfig
