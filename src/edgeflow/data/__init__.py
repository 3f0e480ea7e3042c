"""Demonstrations and the dataset built from them.

- ``collect`` (:mod:`edgeflow.data.collect`): the scripted expert in the simulator (or SO-101
  teleoperation) → a LeRobotDataset in ``artifacts/collect/dataset``.
- ``dataset`` (:mod:`edgeflow.data.dataset`): validation, a seeded train / held-out split by
  episode, per-dimension statistics and a dataset card in ``artifacts/dataset``.
- :func:`open_dataset` opens the collected LeRobotDataset for training, calibration and export.

LeRobot (and torch) are imported only when a function needs them.
"""

from __future__ import annotations

from typing import Any

__all__ = ["open_dataset"]


def open_dataset(root: Any, episodes: list[int] | None = None, **kwargs: Any) -> Any:
    """Open the LeRobotDataset at ``root`` (e.g. ``artifacts/collect/dataset``), optionally only
    ``episodes``; validated first, so a broken dataset is a one-line DataError. See
    :func:`edgeflow.data.dataset.open_dataset`."""
    from edgeflow.data.dataset import open_dataset as _open

    return _open(root, episodes=episodes, **kwargs)
