"""Real observations from the LeRobotDataset: stratified, seeded frame sampling (host side)."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError
from edgeflow.core.optional import require
from edgeflow.core.policy import IMAGE_PREFIX, Observation

log = logging.getLogger(__name__)


def open_lerobot_dataset(root: str | os.PathLike[str]) -> Any:
    """The LeRobotDataset at ``root`` (through ``edgeflow.data.open_dataset`` when the data area has it)."""
    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise DataError(f"{root}: not a LeRobotDataset (no meta/info.json); run the collect stage")
    try:
        from edgeflow.data import open_dataset  # the data area's contract
    except ImportError:
        open_dataset = None
    if open_dataset is not None:
        return open_dataset(root)
    require("lerobot", "reading the dataset")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id=f"local/{root.name}", root=root)


def read_split(path: str | os.PathLike[str]) -> dict[str, list[int]]:
    """``artifacts/dataset/split.json`` (``train_episodes``, ``heldout_episodes``)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not found; run the dataset stage")
    split = read_json(path)
    for key in ("train_episodes", "heldout_episodes"):
        if key not in split:
            raise DataError(f"{path}: lacks '{key}'; re-run the dataset stage")
    return split


def stratified_indices(episode_of_frame: np.ndarray, episodes: list[int], n: int, seed: int) -> list[int]:
    """``n`` frame indices spread evenly over ``episodes`` and, within each, over time (one random frame
    per equal-length stratum), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    episodes = [e for e in episodes if np.any(episode_of_frame == e)]
    if not episodes:
        raise DataError("none of the requested episodes is in the dataset; re-run the dataset stage")
    per = np.full(len(episodes), n // len(episodes))
    per[rng.permutation(len(episodes))[: n % len(episodes)]] += 1
    out: list[int] = []
    for ep, k in zip(episodes, per, strict=True):
        frames = np.flatnonzero(episode_of_frame == ep)
        k = int(min(k, len(frames)))
        if k == 0:
            continue
        edges = np.linspace(0, len(frames), k + 1).astype(int)
        out.extend(
            int(frames[rng.integers(lo, max(hi, lo + 1))])
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)
        )
    return sorted(out)


def frame_to_observation(item: dict[str, Any], keys: list[str]) -> Observation:
    """A dataset frame → an observation in the policy contract (HWC uint8 images, float32 state)."""
    obs: Observation = {}
    for key in keys:
        if key not in item:
            raise DataError(
                f"dataset frame lacks '{key}' which the policy reads; the dataset and policy disagree"
            )
        v = np.asarray(item[key].numpy() if hasattr(item[key], "numpy") else item[key])
        if key.startswith(IMAGE_PREFIX):
            if v.dtype != np.uint8:  # LeRobot returns CHW float in [0, 1]: undo exactly (frames were uint8)
                v = np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8)
            if v.ndim == 3 and v.shape[0] == 3:
                v = v.transpose(1, 2, 0)
            v = np.ascontiguousarray(v)
        else:
            v = v.astype(np.float32)
        obs[key] = v
    return obs


def sample_observations(
    root: str | os.PathLike[str], episodes: list[int], n: int, seed: int, keys: list[str]
) -> list[tuple[int, int, Observation]]:
    """``(episode, frame_index, observation)`` for ``n`` stratified frames of ``episodes``."""
    ds = open_lerobot_dataset(root)
    cols = ds.hf_dataset.select_columns(["episode_index", "frame_index"]).with_format("numpy")
    ep_of = np.asarray(cols["episode_index"]).reshape(-1)
    frame_of = np.asarray(cols["frame_index"]).reshape(-1)
    out = []
    for idx in stratified_indices(ep_of, episodes, n, seed):
        out.append((int(ep_of[idx]), int(frame_of[idx]), frame_to_observation(ds[idx], keys)))
    return out
