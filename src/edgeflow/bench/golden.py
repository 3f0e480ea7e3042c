"""The host half of fidelity: FP32 PyTorch reference outputs on real held-out frames, saved.

Frames are spread evenly over the held-out episodes of the recorded dataset and stored as the
camera and the robot deliver them (HWC uint8 images, float32 state), so every backend — the
reference here, each engine on the device — starts from the same bytes.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.bench.config import FidelityGoldenStageConfig
from edgeflow.bench.fidelity import save_golden
from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError
from edgeflow.core.policy import ACTION_KEY, IMAGE_PREFIX, STATE_KEY, Observation

log = logging.getLogger(__name__)


def to_observation(item: dict[str, Any], keys: list[str]) -> Observation:
    """A LeRobotDataset item (torch tensors, CHW float images in [0, 1]) → a contract observation."""
    obs: Observation = {}
    for k in keys:
        v = item[k]
        arr = v.numpy() if hasattr(v, "numpy") else np.asarray(v)
        if k.startswith(IMAGE_PREFIX):
            if arr.ndim == 3 and arr.shape[0] == 3 and arr.dtype != np.uint8:
                # Stored frames are 8-bit: x * 255 recovers them exactly.
                arr = np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8).transpose(1, 2, 0)
            obs[k] = np.ascontiguousarray(arr, dtype=np.uint8)
        else:
            obs[k] = np.asarray(arr, dtype=np.float32)
    return obs


def frame_indices(n_available: int, frames: int) -> np.ndarray:
    """``frames`` indices spread evenly over ``n_available`` (all of them when there are fewer)."""
    if n_available < 1:
        raise DataError("the held-out episodes hold no frames; re-run dataset with held-out episodes")
    n = min(frames, n_available)
    return np.unique(np.linspace(0, n_available - 1, n).round().astype(int))


def heldout_observations(
    dataset_root: str | os.PathLike[str], split_path: str | os.PathLike[str], keys: list[str], frames: int
) -> tuple[list[Observation], list[dict[str, int]]]:
    """Observations of ``frames`` held-out frames and where each came from (episode, frame)."""
    from edgeflow.data import open_dataset

    split = read_json(split_path)
    episodes = list(split.get("heldout_episodes") or [])
    if not episodes:
        raise DataError(f"{split_path}: no held-out episodes; set dataset.min_heldout_episodes >= 1")
    ds = open_dataset(dataset_root, episodes=episodes)
    idx = frame_indices(len(ds), frames)
    obs, where = [], []
    for i in idx:
        item = ds[int(i)]
        obs.append(to_observation(item, keys))
        where.append({"episode_index": int(item["episode_index"]), "frame_index": int(item["frame_index"])})
    return obs, where


def golden_stage(cfg: FidelityGoldenStageConfig, args: Any) -> None:
    """``fidelity-golden``: write artifacts/fidelity-golden/{golden.npz, golden.json}."""
    from edgeflow.core.stage import run_stage

    paths = cfg.paths
    checkpoint = paths.stage_dir("train", cfg.fidelity_golden.policy, "pretrained_model")
    dataset_root = paths.stage_dir("collect", "dataset")
    split, stats = paths.stage_dir("dataset", "split.json"), paths.stage_dir("dataset", "stats.json")
    for p in (checkpoint, dataset_root, split, stats):
        if not Path(p).exists():
            raise DataError(f"{p}: missing; run the upstream stages first (dvc repro fidelity-golden)")

    def body(cfg: FidelityGoldenStageConfig, ctx: Any) -> None:
        from tqdm import tqdm

        from edgeflow.bench.torch_ref import load_torch_reference

        ref = load_torch_reference(checkpoint)
        keys = [STATE_KEY, *sorted(ref._ck.image_keys)]
        obs, where = heldout_observations(dataset_root, split, keys, cfg.fidelity_golden.frames)
        st = read_json(stats)[ACTION_KEY]
        chunks = np.stack([ref.predict_chunk(o) for o in tqdm(obs, desc="golden", unit="frame", leave=False)])
        meta = {
            "checkpoint": str(checkpoint),
            "policy": cfg.fidelity_golden.policy,
            "frames_from": where,
            "reference": "pytorch eager fp32 (LeRobot preprocessor → predict_action_chunk → postprocessor)",
        }
        save_golden(ctx.out_dir, obs, chunks, st["min"], st["max"], meta)
        ctx.tracker.log_metrics(
            {
                "fidelity_golden": {
                    "frames": len(obs),
                    "chunk_size": chunks.shape[1],
                    "action_dim": chunks.shape[2],
                }
            }
        )
        log.info("golden: %d frames, reference chunks %s", len(obs), list(chunks.shape))

    run_stage(
        "fidelity-golden",
        cfg,
        body,
        out_dir=paths.stage_dir("fidelity-golden"),
        inputs={"checkpoint": checkpoint, "split": split, "stats": stats},
        experiment=cfg.base.experiment,
    )
