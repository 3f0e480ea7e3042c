"""Training LeRobot's ACT and Diffusion Policy (host side), and selecting one.

- :func:`load_torch_policy` — a trained ``pretrained_model/`` folder as a ChunkPolicy.
- :func:`train_policy` — the resumable, tracked training loop (:mod:`edgeflow.training.loop`).
- :mod:`edgeflow.training.select` — the select criterion and stage.

torch and lerobot are imported only when a function needs them, so importing this package is cheap.
"""

from __future__ import annotations

from typing import Any

__all__ = ["load_torch_policy", "train_policy"]


def __getattr__(name: str) -> Any:
    if name == "load_torch_policy":
        from edgeflow.training.policy import load_torch_policy

        return load_torch_policy
    if name == "train_policy":
        from edgeflow.training.loop import train_policy

        return train_policy
    raise AttributeError(f"module 'edgeflow.training' has no attribute {name!r}")
