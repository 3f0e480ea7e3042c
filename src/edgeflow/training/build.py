"""LeRobot's own parts, wired the way ``lerobot_train.py`` wires them (without accelerate).

Everything a training loop needs — the LeRobot policy config, the dataset with the policy's delta
timestamps, the policy, its pre/post processors with the dataset statistics, the optimizer and
scheduler presets and the episode-aware sampler — built from edgeflow's typed configs. Both
edgeflow's loop (:mod:`edgeflow.training.loop`) and the bare-LeRobot benchmark baseline use it, so
they train the same thing.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import ConfigError, DataError
from edgeflow.core.optional import require
from edgeflow.training.config import ACTPolicyConfig, DiffusionPolicyConfig, PolicyConfig

log = logging.getLogger(__name__)

# Repo id LeRobot needs for a local dataset (never used to reach the Hub).
LOCAL_REPO_ID = "edgeflow/local"


@dataclass
class TrainingParts:
    """What one training run is made of (LeRobot objects)."""

    lerobot_config: Any
    dataset: Any
    policy: Any
    preprocessor: Any
    postprocessor: Any
    optimizer: Any
    scheduler: Any
    grad_clip_norm: float
    sampler: Any
    device: Any


def resolve_device(requested: str) -> str:
    """``auto`` → ``cuda`` when torch sees a GPU, else ``cpu``; asking for CUDA without one fails."""
    import torch

    if requested == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if requested == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device=cuda but torch sees no CUDA device; use train.device=auto or cpu")
    return requested


def open_metadata(dataset_root: str | os.PathLike[str]) -> Any:
    """LeRobot's metadata of the local dataset at ``dataset_root`` (no Hub access)."""
    require("lerobot", "training")
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(dataset_root)
    if not (root / "meta" / "info.json").is_file():
        raise DataError(f"{root}: not a LeRobotDataset (no meta/info.json); run 'dvc repro collect' first")
    return LeRobotDatasetMetadata(LOCAL_REPO_ID, root=root)


def train_episodes(split_path: str | os.PathLike[str] | None, meta: Any) -> list[int]:
    """Episode indices of the train split (``split.json``'s ``train_episodes``); all when no split."""
    if split_path is None:
        return list(range(meta.total_episodes))
    path = Path(split_path)
    if not path.is_file():
        raise DataError(f"{path}: split file not found; run 'dvc repro dataset' first")
    episodes = read_json(path).get("train_episodes")
    if not isinstance(episodes, list) or not episodes:
        raise DataError(f"{path}: 'train_episodes' must be a non-empty list; rerun 'dvc repro dataset'")
    bad = [e for e in episodes if not isinstance(e, int) or not 0 <= e < meta.total_episodes]
    if bad:
        raise DataError(
            f"{path}: episode {bad[0]} is not in the dataset (0..{meta.total_episodes - 1}); "
            "rerun 'dvc repro dataset'"
        )
    return sorted(episodes)


def dataset_stats(meta: Any, stats_path: str | os.PathLike[str] | None) -> dict[str, dict[str, Any]]:
    """LeRobot's stats of the dataset, with state/action replaced by the dataset stage's
    ``stats.json`` (the statistics edgeflow computed on the train split) when given."""
    import numpy as np

    stats = {k: dict(v) for k, v in meta.stats.items()}
    if stats_path is not None and Path(stats_path).is_file():
        for key, entry in read_json(stats_path).items():
            if key in stats and isinstance(entry, dict):
                for stat in ("min", "max", "mean", "std"):
                    if stat in entry:
                        stats[key][stat] = np.asarray(entry[stat], dtype=np.float32)
    return stats


def make_lerobot_config(policy_cfg: PolicyConfig, meta: Any, device: str) -> Any:
    """LeRobot's ``ACTConfig`` / ``DiffusionConfig`` for ``policy_cfg`` and the dataset's features."""
    require("lerobot", "training")
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    image_keys = [k for k in features if k.startswith("observation.images.")]
    if not image_keys:
        raise DataError(
            "the dataset has no camera features (observation.images.*); both policies need images"
        )
    if isinstance(policy_cfg, ACTPolicyConfig):
        from lerobot.policies.act.configuration_act import ACTConfig

        kwargs, cls = policy_cfg.lerobot_kwargs(), ACTConfig
    elif isinstance(policy_cfg, DiffusionPolicyConfig):
        require("diffusers", "Diffusion Policy")
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

        shape = features[image_keys[0]].shape  # (C, H, W)
        kwargs, cls = policy_cfg.lerobot_kwargs((shape[1], shape[2])), DiffusionConfig
    else:  # pragma: no cover - the config types are closed
        raise TypeError(type(policy_cfg))
    try:
        cfg = cls(device=device, push_to_hub=False, **kwargs)
    except (ValueError, NotImplementedError) as exc:
        raise ConfigError(f"policy.{policy_cfg.name}: LeRobot rejects the config: {exc}") from exc
    from lerobot.configs.types import FeatureType

    cfg.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    cfg.input_features = {k: f for k, f in features.items() if k not in cfg.output_features}
    return cfg


def load_backbone_weights(policy: Any, path: str | os.PathLike[str]) -> None:
    """Initialise the ResNet backbone(s) from a local torchvision state-dict file (no download)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"backbone_weights_path: {path} not found; give a local torchvision ResNet "
            "state-dict file or null for random init"
        )
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        state = torch.load(path, map_location="cpu", weights_only=True)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    # ResNet children in order; DP's encoder keeps them as an nn.Sequential (indices), ACT by name.
    order = ["conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4"]
    targets = []
    if hasattr(policy, "model") and hasattr(policy.model, "backbone"):  # ACT
        targets.append((policy.model.backbone, state))
    elif hasattr(policy, "diffusion"):  # Diffusion Policy: one encoder, or one per camera
        enc = policy.diffusion.rgb_encoder
        encoders = list(enc) if isinstance(enc, torch.nn.ModuleList) else [enc]
        renamed = {}
        for k, v in state.items():
            head, _, rest = k.partition(".")
            renamed[f"{order.index(head)}.{rest}"] = v
        targets.extend((e.backbone, renamed) for e in encoders)
    for module, sd in targets:
        missing, unexpected = module.load_state_dict(sd, strict=False)
        if unexpected or [m for m in missing if "num_batches_tracked" not in m]:
            raise ConfigError(
                f"backbone_weights_path: {path} does not match the {module.__class__.__name__} "
                f"backbone (missing {missing[:3]}, unexpected {unexpected[:3]}); "
                "give weights of the configured vision_backbone"
            )
    log.info("backbone initialised from %s", path)


def build_training(
    policy_cfg: PolicyConfig,
    dataset_root: str | os.PathLike[str],
    *,
    split_path: str | os.PathLike[str] | None = None,
    stats_path: str | os.PathLike[str] | None = None,
    device: str = "auto",
    seed: int = 0,
    lr_scale: float = 1.0,
) -> TrainingParts:
    """Build LeRobot's policy, processors, optimizer/scheduler presets, dataset and sampler.

    Args:
        policy_cfg: ``policy.act`` or ``policy.diffusion``.
        dataset_root: the LeRobotDataset root (``artifacts/collect/dataset``).
        split_path: ``split.json``; training uses its ``train_episodes`` only.
        stats_path: ``stats.json`` of the dataset stage (state/action statistics).
        device: ``auto``, ``cuda`` or ``cpu``.
        seed: seeds torch/numpy/random and the sampler's permutation.
        lr_scale: multiplies every learning rate of the optimizer preset (backbone group included),
            before the scheduler captures them (``train.lr_scaling`` for the effective batch).
    """
    require("torch", "training")
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.sampler import EpisodeAwareSampler
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.random_utils import set_seed

    device = resolve_device(device)
    set_seed(seed)
    meta = open_metadata(dataset_root)
    episodes = train_episodes(split_path, meta)
    cfg = make_lerobot_config(policy_cfg, meta, device)
    stats = dataset_stats(meta, stats_path)
    dataset = LeRobotDataset(
        LOCAL_REPO_ID,
        root=dataset_root,
        episodes=episodes,
        delta_timestamps=resolve_delta_timestamps(cfg, meta),
    )
    policy = get_policy_class(cfg.type)(config=cfg, dataset_stats=stats)
    if policy_cfg.backbone_weights_path:
        load_backbone_weights(policy, policy_cfg.backbone_weights_path)
    if isinstance(policy_cfg, ACTPolicyConfig):
        from edgeflow.training.norm import apply_backbone_norm

        # after the weights (their statistics carry over), before the optimizer (it takes the new layers)
        apply_backbone_norm(policy, policy_cfg.backbone_norm)
    policy.to(device)
    preprocessor, postprocessor = make_pre_post_processors(cfg, dataset_stats=stats)
    optim_cfg = cfg.get_optimizer_preset()
    optimizer = optim_cfg.build(policy.get_optim_params())
    if lr_scale != 1.0:
        for group in optimizer.param_groups:
            group["lr"] *= lr_scale
    sched_cfg = cfg.get_scheduler_preset()
    scheduler = sched_cfg.build(optimizer, policy_cfg.steps) if sched_cfg is not None else None
    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"],
        dataset.meta.episodes["dataset_to_index"],
        episode_indices_to_use=dataset.episodes,
        drop_n_last_frames=getattr(cfg, "drop_n_last_frames", 0),
        shuffle=True,
        seed=seed,
        absolute_to_relative_idx=dataset.absolute_to_relative_idx,
    )
    return TrainingParts(
        lerobot_config=cfg,
        dataset=dataset,
        policy=policy,
        preprocessor=preprocessor,
        postprocessor=postprocessor,
        optimizer=optimizer,
        scheduler=scheduler,
        grad_clip_norm=float(optim_cfg.grad_clip_norm),
        sampler=sampler,
        device=torch.device(device),
    )


def prepare_batch(batch: dict[str, Any], parts: TrainingParts) -> dict[str, Any]:
    """uint8 camera frames → float in [0, 1] (as lerobot_train does), then the policy's preprocessor."""
    import torch

    for key in parts.dataset.meta.camera_keys:
        if key in batch and batch[key].dtype == torch.uint8:
            batch[key] = batch[key].to(dtype=torch.float32) / 255.0
    return parts.preprocessor(batch)
