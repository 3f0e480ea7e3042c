"""The FP32 PyTorch reference as a ChunkPolicy (host side: torch and lerobot, imported lazily).

LeRobot's own path — the checkpoint's frozen preprocessor, ``predict_action_chunk``, its
postprocessor — through :mod:`edgeflow.export.checkpoint`, the same code export-onnx's parity uses.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from edgeflow.core.policy import Observation


class TorchReferencePolicy:
    """A LeRobot checkpoint behind the ChunkPolicy contract (FP32, eager)."""

    def __init__(self, checkpoint: Any, device: str = "cpu") -> None:
        self._ck = checkpoint
        self.device = device
        if device != "cpu":
            checkpoint.policy.to(device)
        cfg = checkpoint.policy.config
        self.chunk_size = int(getattr(cfg, "chunk_size", 0) or getattr(cfg, "horizon", 0))
        self.action_dim = int(cfg.action_feature.shape[0])
        # What was verified when the checkpoint loaded.
        self.integrity = getattr(checkpoint, "integrity", None)

    def reset(self) -> None:
        self._ck.policy.reset()

    def predict_chunk(self, obs: Observation) -> np.ndarray:
        from edgeflow.export.onnx_export import torch_reference_chunk

        return torch_reference_chunk(self._ck, obs)


def load_torch_reference(
    checkpoint_dir: str | os.PathLike[str], device: str = "cpu", allow_unverified: bool = False
) -> TorchReferencePolicy:
    """Open ``artifacts/train/<policy>/pretrained_model`` as the FP32 eager reference (checked against
    the train stage's manifest first, see :func:`edgeflow.export.checkpoint.load_checkpoint`)."""
    from edgeflow.core.optional import require
    from edgeflow.export.checkpoint import load_checkpoint

    torch = require("torch", "the PyTorch eager baseline")
    if device == "cuda" and not torch.cuda.is_available():
        from edgeflow.core.errors import ConfigError

        raise ConfigError("benchmark.torch_device=cuda but torch sees no CUDA device; use cpu")
    return TorchReferencePolicy(load_checkpoint(checkpoint_dir, allow_unverified=allow_unverified), device)
