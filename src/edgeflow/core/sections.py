"""Config sections shared by several stages: ``base``, ``paths`` and ``task``.

Each is one top-level section of ``params.yaml`` (composed from ``conf/``). Stage configs are
dataclasses with one field per section they read; see :func:`edgeflow.core.config.load_stage_config`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from edgeflow.core.config import require_positive

ProfileName = Literal["smoke", "default", "paper", "reference", "reference-cpu", "reference-small"]
RobotKind = Literal["sim_aloha", "so101_bimanual"]


@dataclass(frozen=True)
class BaseConfig:
    # Profile the params were composed with (set by conf/profile/*).
    profile: ProfileName
    # Master seed; each stage derives its own streams from it.
    seed: int = 0
    # MLflow experiment that stage runs are recorded under.
    experiment: str = "edgeflow"


@dataclass(frozen=True)
class PathsConfig:
    # Root folder of all stage outputs (relative to the repo root).
    artifacts: str = "artifacts"

    def stage_dir(self, stage: str, *item: str) -> Path:
        """``artifacts/<stage>[/<item>…]`` (stage in its DVC spelling, e.g. ``build-engine``)."""
        return Path(self.artifacts, stage, *item)


@dataclass(frozen=True)
class TaskConfig:
    # Short name of the task (the conf/task option).
    name: str
    # What produces demonstrations and runs trials: the ALOHA simulator or the SO-101 pair.
    robot: RobotKind
    # Natural-language task description stored with every frame.
    description: str
    # Joint-state dimension (14 in the ALOHA sim, 12 on the SO-101 pair).
    state_dim: int
    # Action dimension (same convention as state_dim).
    action_dim: int
    # Camera names recorded as observation.images.<name>.
    cameras: list[str]
    # Recorded image height and width in pixels.
    image_height_px: int
    image_width_px: int
    # Rate at which frames are recorded and the policy is run (the seed: 10 Hz).
    record_fps: int
    # Length of one episode in seconds.
    episode_length_s: float
    # gym-aloha joint-space env id (sim only), e.g. gym_aloha/AlohaTransferCube-v0.
    env_id: str = ""
    # Simulator physics/control rate (ALOHA sim: 50 Hz); must be a multiple of record_fps.
    sim_fps: int = 50
    # Reward at which an episode counts as a success (gym-aloha's max_reward: 4 for both sim tasks).
    success_reward: float = 4.0
    # Extra task parameters (robot ports, placement zone …) for the real-robot path.
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        require_positive(
            state_dim=self.state_dim,
            action_dim=self.action_dim,
            image_height_px=self.image_height_px,
            image_width_px=self.image_width_px,
            record_fps=self.record_fps,
            episode_length_s=self.episode_length_s,
        )
        if not self.cameras:
            raise ValueError("cameras must name at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras has duplicates: {self.cameras}")
        if self.robot == "sim_aloha":
            if not self.env_id:
                raise ValueError("env_id is required for robot=sim_aloha")
            if self.sim_fps % self.record_fps:
                raise ValueError(
                    f"sim_fps ({self.sim_fps}) must be a multiple of record_fps ({self.record_fps})"
                )

    @property
    def episode_frames(self) -> int:
        """Frames per episode at the recording rate."""
        return round(self.episode_length_s * self.record_fps)

    @property
    def image_keys(self) -> list[str]:
        """LeRobot feature keys of the cameras."""
        return [f"observation.images.{c}" for c in self.cameras]
