"""The contract between policies, engines, the control loop and the evaluation harness.

An observation is a flat dict in LeRobot's naming, host memory, no batch dimension:

- ``"observation.state"``: float32 ``[state_dim]`` joint positions (robot units, radians / gripper);
- ``"observation.images.<camera>"``: uint8 ``[H, W, 3]`` RGB, HWC, as the camera delivers it.

A policy maps an observation to an action chunk in robot units (normalization is the policy's own
business: a PyTorch policy applies LeRobot's processors, an engine the statistics carried in its
folder). Everything that runs a policy (``edgeflow.evaluation``, ``edgeflow.control``, ``deploy``)
accepts any object with this shape, so the same harness runs PyTorch, ONNX Runtime and TensorRT.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

Observation = dict[str, np.ndarray]

STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."
ACTION_KEY = "action"


@runtime_checkable
class ChunkPolicy(Protocol):
    """Anything that predicts an action chunk from one observation."""

    # Number of actions one inference returns (ACT's chunk_size; Diffusion Policy's horizon slice).
    chunk_size: int
    # Dimension of one action.
    action_dim: int

    def reset(self) -> None:
        """Forget any state between episodes (observation history, queues)."""
        ...

    def predict_chunk(self, obs: Observation) -> np.ndarray:
        """Action chunk ``[chunk_size, action_dim]`` float32, in robot units."""
        ...


def image_keys(obs: Observation) -> list[str]:
    """The camera keys of an observation, sorted."""
    return sorted(k for k in obs if k.startswith(IMAGE_PREFIX))
