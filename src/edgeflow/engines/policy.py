"""An engine folder as a :class:`~edgeflow.core.policy.ChunkPolicy` (numpy + a backend runtime)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from edgeflow.core.errors import DataError
from edgeflow.core.policy import ACTION_KEY, Observation
from edgeflow.engines.normalization import image_to_chw_float, normalize, unnormalize

Runner = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]


def preprocess(
    obs: Observation, inputs: list[Mapping[str, Any]], norm: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """Observation (contract units, no batch dim) → the graph's feeds (normalized, batch of 1).

    Images may be HWC uint8 (the camera contract) or CHW float in [0, 1] (a LeRobotDataset frame).
    """
    feeds: dict[str, np.ndarray] = {}
    for spec in inputs:
        name, shape = spec["name"], list(spec["shape"])
        if name not in obs:
            raise DataError(
                f"observation lacks '{name}'; the engine needs {', '.join(i['name'] for i in inputs)}"
            )
        x = np.asarray(obs[name])
        if spec.get("kind") == "image" and not (x.ndim == 3 and x.shape[0] == 3 and x.dtype != np.uint8):
            x = image_to_chw_float(x)
        x = normalize(x.astype(np.float32, copy=False), name, norm.get(name))[None]
        if list(x.shape) != shape:
            raise DataError(
                f"'{name}' has shape {list(x.shape[1:])} but the engine was built for {shape[1:]}; "
                "rebuild the engine for this camera/robot configuration"
            )
        feeds[name] = np.ascontiguousarray(x, dtype=np.float32)
    return feeds


class EnginePolicy:
    """Runs one engine folder: normalize the observation, run the graph, unnormalize the chunk."""

    def __init__(self, manifest: Mapping[str, Any], runner: Runner) -> None:
        self.manifest = dict(manifest)
        self._run = runner
        self._inputs = list(manifest["inputs"])
        self._norm = dict(manifest["normalization"])
        self._out = manifest["outputs"][0]["name"]
        self.chunk_size = int(manifest["policy"]["chunk_size"])
        self.action_dim = int(manifest["policy"]["action_dim"])
        self.backend = manifest["backend"]
        self.precision = manifest["precision"]

    def reset(self) -> None:
        """ACT keeps no state between calls."""

    def feeds(self, obs: Observation) -> dict[str, np.ndarray]:
        """The exact graph inputs for ``obs`` (what calibration and benchmarks feed)."""
        return preprocess(obs, self._inputs, self._norm)

    def run_normalized(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        """Graph output ``[1, chunk, action_dim]`` in normalized units."""
        return self._run(feeds)[self._out]

    def predict_chunk(self, obs: Observation) -> np.ndarray:
        """Action chunk ``[chunk_size, action_dim]`` float32 in robot units."""
        y = self.run_normalized(self.feeds(obs))[0]
        return unnormalize(y, ACTION_KEY, self._norm.get(ACTION_KEY))
