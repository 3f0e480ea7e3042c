"""LeRobotDataset features of a task: what every frame holds (nothing assumes 14 or 12 joints)."""

from __future__ import annotations

from typing import Any

from edgeflow.core.policy import ACTION_KEY, STATE_KEY
from edgeflow.core.sections import TaskConfig


def joint_names(task: TaskConfig, dim: int) -> list[str]:
    """Names of the state/action dimensions: gym-aloha's joint names in the sim, generic otherwise."""
    if task.robot == "sim_aloha":
        from gym_aloha.constants import JOINTS

        if len(JOINTS) == dim:
            return list(JOINTS)
    names = task.extra.get("joint_names")
    if names:
        parts = [n.strip() for n in names.split(",")]
        if len(parts) == dim:
            return parts
    return [f"joint_{i}" for i in range(dim)]


def dataset_features(task: TaskConfig, use_videos: bool) -> dict[str, dict[str, Any]]:
    """The ``features`` argument of ``LeRobotDataset.create`` for ``task``."""
    features: dict[str, dict[str, Any]] = {
        STATE_KEY: {
            "dtype": "float32",
            "shape": (task.state_dim,),
            "names": joint_names(task, task.state_dim),
        },
        ACTION_KEY: {
            "dtype": "float32",
            "shape": (task.action_dim,),
            "names": joint_names(task, task.action_dim),
        },
    }
    for key in task.image_keys:
        features[key] = {
            "dtype": "video" if use_videos else "image",
            "shape": (task.image_height_px, task.image_width_px, 3),
            "names": ["height", "width", "channels"],
        }
    return features
