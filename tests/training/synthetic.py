"""Tiny synthetic LeRobotDatasets, written with LeRobot's own API (for training tests)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

STATE_DIM = 14


def make_synthetic_dataset(
    root: Path,
    *,
    episodes: int = 3,
    frames: int = 24,
    cameras: tuple[str, ...] = ("top",),
    height: int = 24,
    width: int = 32,
    fps: int = 50,
    heldout: int = 1,
    seed: int = 0,
) -> Path:
    """A LeRobotDataset at ``root/dataset`` with ``split.json`` and ``stats.json`` beside it at
    ``root/split`` (the dataset stage's contract). Actions are a smooth function of the state so a
    policy can learn something; images carry a gradient that moves with the state."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    names = [f"j{i}" for i in range(STATE_DIM)]
    features = {
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": names},
        "action": {"dtype": "float32", "shape": (STATE_DIM,), "names": names},
    }
    for cam in cameras:
        features[f"observation.images.{cam}"] = {
            "dtype": "image",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        }
    ds_root = root / "dataset"
    ds = LeRobotDataset.create(
        repo_id="edgeflow/synthetic",
        fps=fps,
        features=features,
        root=ds_root,
        robot_type="sim_aloha",
        use_videos=False,
    )
    actions, states = [], []
    for _ in range(episodes):
        phase = rng.uniform(0, 2 * np.pi, STATE_DIM)
        for t in range(frames):
            state = np.sin(phase + 0.1 * t).astype(np.float32)
            action = np.sin(phase + 0.1 * (t + 1)).astype(np.float32)
            frame = {"observation.state": state, "action": action, "task": "synthetic"}
            level = int(127 + 120 * state[0])
            for cam in cameras:
                img = np.full((height, width, 3), level, dtype=np.uint8)
                img[:, : max(1, (t % width)), 1] = 255
                frame[f"observation.images.{cam}"] = img
            ds.add_frame(frame)
            states.append(state)
            actions.append(action)
        ds.save_episode()
    ds.finalize()
    split_dir = root / "split"
    split_dir.mkdir(parents=True, exist_ok=True)
    ids = list(range(episodes))
    (split_dir / "split.json").write_text(
        json.dumps(
            {"train_episodes": ids[: episodes - heldout], "heldout_episodes": ids[episodes - heldout :]}
        )
    )
    stats = {}
    for key, arr in (("observation.state", np.stack(states)), ("action", np.stack(actions))):
        stats[key] = {
            "min": arr.min(0).tolist(),
            "max": arr.max(0).tolist(),
            "mean": arr.mean(0).tolist(),
            "std": arr.std(0).tolist(),
        }
    (split_dir / "stats.json").write_text(json.dumps(stats))
    return ds_root
