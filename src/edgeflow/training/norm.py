"""How ACT's ResNet backbone normalizes: ``policy.act.backbone_norm`` = ``frozen`` | ``batch`` | ``group``.

LeRobot's ACT builds its ResNet with torchvision's ``FrozenBatchNorm2d``: statistics and affine are
buffers, never trained. With pretrained weights that keeps their statistics; from scratch it is the
identity, and the feature map of a random-init ResNet trained that way can die (every activation of
``layer4`` zero). So:

- ``frozen``: LeRobot's model as built.
- ``batch``: every backbone ``FrozenBatchNorm2d`` becomes a trainable ``BatchNorm2d`` (same statistics
  and affine to start) for training; checkpoints are written with ``FrozenBatchNorm2d`` again, holding
  the learned affine and the running statistics (:func:`frozen_layout`), so the saved folder is a
  stock LeRobot ACT (``ACTPolicy.from_pretrained`` loads it) equal to the BatchNorm model in eval mode,
  and the exported graph is LeRobot's (BatchNorm folds into the convolution before it).
- ``group``: ``GroupNorm`` with ``channels // 16`` groups (LeRobot's Diffusion Policy rule), trained and
  saved as such. Its checkpoint has no running statistics, so LeRobot's own loader refuses it;
  :func:`build_for_checkpoint` (used by edgeflow's loaders) rebuilds the GroupNorm layers first. At
  export GroupNorm does not fold into the convolution: it stays a normalization over each group at
  inference (a reshape + InstanceNormalization, or GroupNormalization at opset 18), and an INT8 engine
  keeps it in float with a quantize/dequantize pair around it.

Host side (torch), imported lazily by the training loop and the loaders.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import Any

log = logging.getLogger(__name__)

# GroupNorm groups = channels // this (LeRobot's Diffusion Policy, use_group_norm).
GROUP_NORM_CHANNELS_PER_GROUP = 16


def _backbone(policy: Any) -> Any:
    """ACT's backbone module (``policy.model.backbone``), or None for a policy without one."""
    model = getattr(policy, "model", None)
    return getattr(model, "backbone", None)


def _norm_slots(module: Any, kind: type) -> list[tuple[Any, str, Any]]:
    """(parent, attribute, child) of every submodule of ``module`` that is a ``kind``."""
    slots = []
    for parent in module.modules():
        for name, child in parent.named_children():
            if type(child) is kind:
                slots.append((parent, name, child))
    return slots


def apply_backbone_norm(policy: Any, norm: str) -> int:
    """Swap ACT's ``FrozenBatchNorm2d`` layers for ``norm``'s; returns how many were swapped.

    Call it before the optimizer is built (the new layers' parameters must be in it) and before the
    policy moves to its device. ``frozen`` (and a policy without an ACT backbone) changes nothing.
    """
    import torch
    from torchvision.ops.misc import FrozenBatchNorm2d

    backbone = _backbone(policy)
    if norm == "frozen" or backbone is None:
        return 0
    if norm not in ("batch", "group"):
        raise ValueError(f"backbone_norm={norm!r} is not valid; valid: frozen, batch, group")
    slots = _norm_slots(backbone, FrozenBatchNorm2d)
    for parent, name, frozen in slots:
        c = frozen.weight.numel()
        if norm == "batch":
            new = torch.nn.BatchNorm2d(c, eps=frozen.eps)
            with torch.no_grad():
                new.weight.copy_(frozen.weight)
                new.bias.copy_(frozen.bias)
                new.running_mean.copy_(frozen.running_mean)
                new.running_var.copy_(frozen.running_var)
        else:
            new = torch.nn.GroupNorm(max(1, c // GROUP_NORM_CHANNELS_PER_GROUP), c, eps=frozen.eps)
            with torch.no_grad():
                new.weight.copy_(frozen.weight)
                new.bias.copy_(frozen.bias)
        setattr(parent, name, new.to(frozen.weight.device))
    log.info("backbone_norm=%s: %d FrozenBatchNorm2d layers replaced", norm, len(slots))
    return len(slots)


def _frozen_from_batch(bn: Any) -> Any:
    """A ``FrozenBatchNorm2d`` equal to ``bn`` in eval mode (learned affine, running statistics)."""
    import torch
    from torchvision.ops.misc import FrozenBatchNorm2d

    frozen = FrozenBatchNorm2d(bn.num_features, eps=bn.eps)
    with torch.no_grad():
        frozen.weight.copy_(bn.weight.detach())
        frozen.bias.copy_(bn.bias.detach())
        frozen.running_mean.copy_(bn.running_mean)
        frozen.running_var.copy_(bn.running_var)
    return frozen.to(bn.weight.device)


@contextlib.contextmanager
def frozen_layout(policy: Any) -> Iterator[int]:
    """Inside the block, the backbone's ``BatchNorm2d`` layers are ``FrozenBatchNorm2d`` holding their
    learned affine and running statistics (what ``save_pretrained`` then writes: LeRobot's layout);
    the trained ``BatchNorm2d`` modules come back afterwards, untouched. Yields how many were swapped."""
    import torch

    backbone = _backbone(policy)
    slots = _norm_slots(backbone, torch.nn.BatchNorm2d) if backbone is not None else []
    for parent, name, bn in slots:
        setattr(parent, name, _frozen_from_batch(bn))
    try:
        yield len(slots)
    finally:
        for parent, name, bn in slots:
            setattr(parent, name, bn)


def checkpoint_backbone_norm(state: dict[str, Any]) -> str:
    """``group`` when a saved ACT backbone's norm layers have no running statistics (GroupNorm), else
    ``frozen`` (LeRobot's layout: what ``frozen`` and ``batch`` both write)."""
    bn1 = "model.backbone.bn1."
    if f"{bn1}weight" in state and f"{bn1}running_mean" not in state:
        return "group"
    return "frozen"


def load_state_for_training(policy: Any, state: dict[str, Any]) -> None:
    """Load a checkpoint written in LeRobot's layout into a policy being trained (``batch``: its
    BatchNorm2d layers take the saved affine and running statistics; their ``num_batches_tracked``
    counters, which the frozen layout does not hold and momentum-based BatchNorm does not read,
    restart). Anything else missing or unexpected fails."""
    from edgeflow.core.errors import DataError

    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise DataError(
            f"checkpoint does not match the policy (missing {missing[:3]}, unexpected {unexpected[:3]}); "
            "delete the run's checkpoints or set train.resume=false"
        )


def build_for_checkpoint(policy_cls: Any, cfg: Any, path: str) -> Any:
    """``policy_cls.from_pretrained(path)`` for a ``pretrained_model`` folder of any backbone_norm: a
    GroupNorm one (which LeRobot's layout cannot hold) gets its GroupNorm layers before its weights
    load, strictly."""
    from pathlib import Path

    from safetensors.torch import load_file

    state = load_file(str(Path(path, "model.safetensors")))
    if checkpoint_backbone_norm(state) != "group":
        return policy_cls.from_pretrained(path, config=cfg)
    policy = policy_cls(config=cfg)
    apply_backbone_norm(policy, "group")
    policy.load_state_dict(state, strict=True)
    policy.eval()
    return policy
