"""policy.act.backbone_norm: frozen | batch | group, trained a few real steps on a synthetic dataset.

``batch`` trains BatchNorm2d and saves LeRobot's FrozenBatchNorm2d layout: LeRobot's own
``ACTPolicy.from_pretrained`` loads it, and in eval mode it is the BatchNorm model.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from edgeflow.params.compose import compose_params
from edgeflow.training.config import ACTPolicyConfig, TrainConfig, policy_config

REPO = Path(__file__).resolve().parents[2]


def tiny_act(**kw) -> ACTPolicyConfig:
    base = dict(
        name="act",
        steps=4,
        batch_size=2,
        chunk_size=10,
        n_action_steps=10,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        lr=1e-3,
        lr_backbone=1e-3,
    )
    return ACTPolicyConfig(**{**base, **kw})


def test_backbone_norm_defaults_to_batch_from_scratch_and_frozen_with_weights():
    assert tiny_act().backbone_norm == "batch"
    assert tiny_act(backbone_weights_path="r18.pth").backbone_norm == "frozen"
    assert tiny_act(backbone_norm="group").backbone_norm == "group"
    with pytest.raises(
        ValueError, match="backbone_norm='instance' is not valid; valid: frozen, batch, group"
    ):
        tiny_act(backbone_norm="instance")


@pytest.mark.parametrize(
    ("profile", "norm"), [("reference", "batch"), ("reference-small", "frozen"), ("smoke", "batch")]
)
def test_profiles_name_their_backbone_norm(profile, norm):
    params = yaml.safe_load(compose_params([f"profile={profile}"], conf_dir=REPO / "conf"))
    assert policy_config("act", params).backbone_norm == norm


def _batch(smoke_project: Path, parts, n: int = 2):
    import torch

    from edgeflow.training.build import prepare_batch

    samples = [parts.dataset[i] for i in range(n)]
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if torch.is_tensor(samples[0][k])}
    return prepare_batch(batch, parts)


@pytest.mark.slow
def test_batch_norm_checkpoint_is_stock_lerobot_act_equal_to_the_batchnorm_model(
    smoke_project: Path, tmp_path
):
    import torch
    from lerobot.policies.act.modeling_act import ACTPolicy
    from torchvision.ops.misc import FrozenBatchNorm2d

    from edgeflow.training.build import build_training
    from edgeflow.training.norm import frozen_layout

    torch.set_num_threads(1)
    art = smoke_project / "artifacts"
    parts = build_training(
        tiny_act(),
        art / "collect" / "dataset",
        split_path=art / "dataset" / "split.json",
        stats_path=art / "dataset" / "stats.json",
        device="cpu",
        seed=3,
    )
    policy = parts.policy
    bns = [m for m in policy.model.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(bns) == 20 and not any(
        isinstance(m, FrozenBatchNorm2d) for m in policy.model.backbone.modules()
    )
    # the BatchNorm parameters are trained (in the backbone's optimizer group)
    opt_ids = {id(p) for g in parts.optimizer.param_groups for p in g["params"]}
    assert all(id(m.weight) in opt_ids and id(m.bias) in opt_ids for m in bns)
    policy.train()
    for _ in range(3):
        loss, _ = policy.forward(_batch(smoke_project, parts))
        loss.backward()
        parts.optimizer.step()
        parts.optimizer.zero_grad()
    # trained: affine moved off the identity, running statistics moved off (0, 1)
    assert float((bns[0].weight.detach() - 1).abs().max()) > 0 and float(bns[0].running_mean.abs().max()) > 0
    with frozen_layout(policy) as swapped:
        assert swapped == 20
        policy.save_pretrained(tmp_path / "pm")
    assert bns[0] is policy.model.backbone.bn1  # the trained modules are back
    loaded = ACTPolicy.from_pretrained(str(tmp_path / "pm"))  # LeRobot's own loader, strict
    assert isinstance(loaded.model.backbone.bn1, FrozenBatchNorm2d)
    policy.eval()
    loaded.eval()
    obs = {k: v for k, v in _batch(smoke_project, parts, 2).items() if k.startswith("observation.")}
    with torch.no_grad():
        ref = policy.predict_action_chunk(dict(obs))
        got = loaded.predict_action_chunk(dict(obs))
        f_ref = policy.model.backbone(obs["observation.images.top"])["feature_map"]
        f_got = loaded.model.backbone(obs["observation.images.top"])["feature_map"]
    assert float((f_ref - f_got).abs().max()) <= 1e-6
    assert float((ref - got).abs().max()) <= 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("norm", ["frozen", "batch", "group"])
def test_each_backbone_norm_trains_resumes_and_loads(smoke_project: Path, tmp_path: Path, norm: str):
    import torch

    from edgeflow.training.loop import train_policy
    from edgeflow.training.policy import load_torch_policy

    art = smoke_project / "artifacts"
    tc = TrainConfig(
        checkpoint_every_steps=2, log_every_steps=2, checkpoints_dir=str(tmp_path / "ck"), torch_threads=1
    )
    kw = dict(split_path=art / "dataset" / "split.json", stats_path=art / "dataset" / "stats.json", seed=1)
    cfg = tiny_act(backbone_norm=norm)
    first = train_policy(cfg, tc, art / "collect" / "dataset", progress=False, **kw)
    # drop the step-4 checkpoint: the rerun resumes from step 2 (the saved layout loads back into training)
    (run_dir,) = (tmp_path / "ck" / "act").iterdir()
    shutil.rmtree(run_dir / "000000004")
    (run_dir / "last.json").write_text(json.dumps({"step": 2, "dir": "000000002"}))
    r = train_policy(cfg, tc, art / "collect" / "dataset", out_dir=tmp_path / "out", progress=False, **kw)
    assert first.step == 4 and (r.resumed_from_step, r.step) == (2, 4)
    policy = load_torch_policy(tmp_path / "out" / "pretrained_model", allow_unverified=True)
    kinds = {type(m).__name__ for m in policy.policy.model.backbone.modules()}
    assert {"frozen": "FrozenBatchNorm2d", "batch": "FrozenBatchNorm2d", "group": "GroupNorm"}[norm] in kinds
    assert "BatchNorm2d" not in kinds
    obs = {
        "observation.state": np.full(14, 0.3, np.float32),
        "observation.images.top": np.full((32, 32, 3), 90, np.uint8),
    }
    a = policy.predict_chunk(obs)
    assert a.shape == (10, 14) and np.isfinite(a).all()
    torch.set_num_threads(1)
