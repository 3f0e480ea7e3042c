"""Open a LeRobot ``pretrained_model/`` folder (policy + processors) and read its normalization.

Host side (torch, lerobot). Also makes random-weight checkpoints in LeRobot's own layout, for tests
and for measuring paper-size engines without a GPU-trained model.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.errors import DataError
from edgeflow.core.optional import require
from edgeflow.core.policy import ACTION_KEY, IMAGE_PREFIX, STATE_KEY

log = logging.getLogger(__name__)

PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


@dataclass
class Checkpoint:
    """A loaded LeRobot checkpoint."""

    # Folder it was read from.
    path: Path
    # The PreTrainedPolicy (eval mode, CPU).
    policy: Any
    # LeRobot's preprocessor / postprocessor pipelines saved with it.
    preprocessor: Any
    postprocessor: Any
    # What was verified when it loaded (:func:`edgeflow.core.integrity.verify_artifact`'s record).
    integrity: dict[str, Any] | None = None

    @property
    def policy_type(self) -> str:
        return self.policy.config.type

    @property
    def image_keys(self) -> list[str]:
        return list(self.policy.config.image_features)

    def normalization(self) -> dict[str, dict[str, Any]]:
        """Per-feature normalization (see :mod:`edgeflow.engines.normalization`) from the processors."""
        out: dict[str, dict[str, Any]] = {}
        for pipeline in (self.preprocessor, self.postprocessor):
            for step in pipeline.steps:
                if not hasattr(step, "norm_map") or not hasattr(step, "_tensor_stats"):
                    continue
                for key, feature in step.features.items():
                    mode = step.norm_map.get(feature.type)
                    mode_name = getattr(mode, "name", "IDENTITY") if mode is not None else "IDENTITY"
                    stats = step._tensor_stats.get(key)
                    if stats is None or mode_name == "IDENTITY":
                        out.setdefault(key, {"mode": "IDENTITY"})
                        continue
                    spec: dict[str, Any] = {"mode": mode_name, "eps": float(step.eps)}
                    for name, t in stats.items():
                        spec[name] = t.detach().cpu().float().numpy().reshape(-1).tolist()
                    out[key] = spec
        return out


def policy_summary(ck: Checkpoint) -> dict[str, Any]:
    """The policy's shape as export.json records it: type, chunk, action/state dims, cameras."""
    cfg = ck.policy.config
    return {
        "type": cfg.type,
        "chunk_size": int(cfg.chunk_size),
        "action_dim": int(cfg.action_feature.shape[0]),
        "n_action_steps": int(cfg.n_action_steps),
        "cameras": list(cfg.image_features),
        "state_dim": int(cfg.robot_state_feature.shape[0]) if cfg.robot_state_feature else 0,
    }


def load_checkpoint(path: str | os.PathLike[str], allow_unverified: bool = False) -> Checkpoint:
    """Load policy and processors from a ``pretrained_model/`` folder (one-line error if it is not one).

    Its files are checked against the train stage's manifest first (like ``load_torch_policy``): a
    changed file is a one-line :class:`~edgeflow.core.integrity.IntegrityError` naming it, unless
    ``allow_unverified`` (or the entry point's ``--allow-unverified``); the record goes into the
    stage's manifest (``loaded``).
    """
    from edgeflow.core.integrity import verify_artifact

    path = Path(path)
    if not (path / "config.json").is_file():
        raise DataError(
            f"{path}: not a LeRobot pretrained_model folder (no config.json); run the train stage"
        )
    record = verify_artifact(path, what="checkpoint", allow_unverified=allow_unverified)
    require("lerobot", "loading the trained policy")
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

    try:
        cfg = PreTrainedConfig.from_pretrained(path)
        cfg.device = "cpu"
        from edgeflow.training.norm import build_for_checkpoint

        policy = build_for_checkpoint(get_policy_class(cfg.type), cfg, str(path))
        # A checkpoint trained on a GPU names "cuda" in its device step; this host loads it on the CPU.
        pre = PolicyProcessorPipeline.from_pretrained(
            path, config_filename=PREPROCESSOR_FILE, overrides={"device_processor": {"device": "cpu"}}
        )
        post = PolicyProcessorPipeline.from_pretrained(
            path,
            config_filename=POSTPROCESSOR_FILE,
            to_transition=policy_action_to_transition,
            to_output=transition_to_policy_action,
        )
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(
            f"{path}: cannot load the checkpoint ({str(exc).splitlines()[0][:200]}); re-run train"
        ) from exc
    policy.eval()
    return Checkpoint(path=path, policy=policy, preprocessor=pre, postprocessor=post, integrity=record)


def synthetic_stats(
    state_dim: int, action_dim: int, cameras: list[str], seed: int = 0
) -> dict[str, dict[str, np.ndarray]]:
    """Plausible per-dimension statistics (LeRobot's stats layout) for random-weight checkpoints."""
    rng = np.random.default_rng(seed)
    stats: dict[str, dict[str, np.ndarray]] = {}
    for key, dim in ((STATE_KEY, state_dim), (ACTION_KEY, action_dim)):
        mean = rng.uniform(-0.5, 0.5, dim).astype(np.float32)
        std = rng.uniform(0.05, 0.4, dim).astype(np.float32)
        stats[key] = {"mean": mean, "std": std, "min": mean - 3 * std, "max": mean + 3 * std}
    for cam in cameras:
        stats[f"{IMAGE_PREFIX}{cam}"] = {
            "mean": np.array([0.485, 0.456, 0.406], np.float32),
            "std": np.array([0.229, 0.224, 0.225], np.float32),
            "min": np.zeros(3, np.float32),
            "max": np.ones(3, np.float32),
        }
    return stats


def make_random_checkpoint(
    out_dir: str | os.PathLike[str],
    *,
    policy_type: str = "act",
    cameras: list[str],
    height_px: int,
    width_px: int,
    state_dim: int,
    action_dim: int,
    seed: int = 0,
    stats: dict[str, dict[str, np.ndarray]] | None = None,
    **config_kwargs: Any,
) -> Path:
    """Write a random-weight LeRobot checkpoint (policy + processors) in ``save_pretrained`` layout.

    ``config_kwargs`` go to ``ACTConfig`` / ``DiffusionConfig`` (e.g. ``dim_model=256``). No weights are
    downloaded (``pretrained_backbone_weights=None``).
    """
    torch = require("torch", "building a random-weight policy")
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.processor import make_default_pre_post_processors

    torch.manual_seed(seed)
    inputs = {STATE_KEY: PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))}
    for cam in cameras:
        inputs[f"{IMAGE_PREFIX}{cam}"] = PolicyFeature(
            type=FeatureType.VISUAL, shape=(3, height_px, width_px)
        )
    outputs = {ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))}
    if policy_type == "act":
        from lerobot.policies.act.configuration_act import ACTConfig
        from lerobot.policies.act.modeling_act import ACTPolicy

        cfg = ACTConfig(
            input_features=inputs,
            output_features=outputs,
            pretrained_backbone_weights=None,
            device="cpu",
            **config_kwargs,
        )
        policy = ACTPolicy(cfg)
    elif policy_type == "diffusion":
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        config_kwargs.setdefault("crop_shape", None)
        cfg = DiffusionConfig(
            input_features=inputs,
            output_features=outputs,
            pretrained_backbone_weights=None,
            device="cpu",
            **config_kwargs,
        )
        policy = DiffusionPolicy(cfg)
    else:
        raise DataError(f"policy type '{policy_type}' has no export; valid: act, diffusion")
    stats = stats or synthetic_stats(state_dim, action_dim, cameras, seed)
    tstats = {k: {s: torch.as_tensor(v) for s, v in d.items()} for k, d in stats.items()}
    pre, post = make_default_pre_post_processors(cfg, tstats)
    out_dir = Path(out_dir)
    policy.save_pretrained(out_dir)
    pre.save_pretrained(out_dir, config_filename=PREPROCESSOR_FILE)
    post.save_pretrained(out_dir, config_filename=POSTPROCESSOR_FILE)
    return out_dir
