"""Export-friendly wrappers around LeRobot's networks (same weights, same arithmetic).

ACT's encoder builds its image tokens with ``extend(list(cam_features))``, which the exporter unrolls
into ~1800 Squeeze/Unsqueeze nodes at 480x640 (export ~420 s; shared/MEASURED.md). The wrapper builds
the same tokens with flatten/permute/cat, and precomputes the 2D sinusoidal position embedding of
each camera (a constant for a fixed image size), which also removes the Cast nodes that make the
FP16 converter's output unloadable. The VAE encoder is not part of the inference graph (at inference
LeRobot feeds a zero latent), so it is not exported.

The backbone's frozen batch norms are folded into the convolutions before them (a copy of the
backbone; the policy is untouched). Unfolded, each exports as a Mul and an Add after its Conv, and
in an INT8 QDQ graph the Q/DQ pairs between them keep ONNX Runtime from fusing: a third of the int8
engine's nodes were those DequantizeLinear/Mul/Add.
"""

from __future__ import annotations

import copy
from typing import Any

from edgeflow.core.optional import require

torch = require("torch", "exporting a policy to ONNX")
nn = torch.nn


def _is_batch_norm(mod: Any) -> bool:
    # torchvision's FrozenBatchNorm2d (LeRobot's ResNet) or an eval-mode BatchNorm2d
    return type(mod).__name__ in ("FrozenBatchNorm2d", "BatchNorm2d") and hasattr(mod, "running_var")


def _fold_into(conv: Any, bn: Any) -> None:
    eps = float(getattr(bn, "eps", 1e-5))
    with torch.no_grad():
        scale = bn.weight / torch.sqrt(bn.running_var + eps)
        conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
        bias = bn.bias - bn.running_mean * scale
        if conv.bias is not None:
            bias = bias + conv.bias * scale
        conv.bias = nn.Parameter(bias)


def fold_batch_norms(module: Any) -> int:
    """Fold every batch norm that directly follows a Conv2d into that conv, in place; returns the count.

    A pair is ``convN``/``bnN`` children of one module (torchvision's ResNet and its blocks) or two
    neighbours in an ``nn.Sequential`` (a ResNet downsample). The batch norm becomes ``nn.Identity``.
    """
    folded = 0
    for parent in list(module.modules()):
        children = list(parent.named_children())
        for i, (name, child) in enumerate(children):
            if not _is_batch_norm(child):
                continue
            conv = None
            if name.startswith("bn") and isinstance(getattr(parent, "conv" + name[2:], None), nn.Conv2d):
                conv = getattr(parent, "conv" + name[2:])
            elif isinstance(parent, nn.Sequential) and i > 0 and isinstance(children[i - 1][1], nn.Conv2d):
                conv = children[i - 1][1]
            if conv is None or conv.out_channels != child.weight.numel():
                continue
            _fold_into(conv, child)
            setattr(parent, name, nn.Identity())
            folded += 1
    return folded


class ACTInference(nn.Module):
    """ACT's inference path: normalized state + images → normalized action chunk ``[B, chunk, A]``."""

    def __init__(self, act_model: Any, image_shapes: list[tuple[int, int, int]]) -> None:
        super().__init__()
        cfg = act_model.config
        if cfg.env_state_feature:
            raise NotImplementedError("ACT with environment-state input is not exported by edgeflow")
        self.m = act_model
        self.backbone = copy.deepcopy(act_model.backbone).eval()
        self.folded_batch_norms = fold_batch_norms(self.backbone)
        self.has_state = bool(cfg.robot_state_feature)
        self.chunk_size = cfg.chunk_size
        self.dim_model = cfg.dim_model
        self.latent_dim = cfg.latent_dim
        pos = []
        with torch.no_grad():
            for c, h, w in image_shapes:
                fmap = self.backbone(torch.zeros(1, c, h, w))["feature_map"]
                pe = act_model.encoder_cam_feat_pos_embed(fmap)  # (1, D, h', w')
                pos.append(pe.flatten(2).permute(2, 0, 1))  # (h'w', 1, D)
        self.register_buffer(
            "cam_pos", torch.cat(pos, 0) if pos else torch.zeros(0, 1, cfg.dim_model), persistent=False
        )

    def forward(self, *inputs: Any) -> Any:
        m = self.m
        if self.has_state:
            state, images = inputs[0], inputs[1:]
        else:
            state, images = None, inputs
        bsz = images[0].shape[0] if images else state.shape[0]
        w = m.encoder_latent_input_proj.weight
        latent = torch.zeros(bsz, self.latent_dim, dtype=w.dtype, device=w.device)
        tokens = [m.encoder_latent_input_proj(latent)[None]]
        if state is not None:
            tokens.append(m.encoder_robot_state_input_proj(state)[None])
        pos = [m.encoder_1d_feature_pos_embed.weight.unsqueeze(1)]
        for img in images:
            f = m.encoder_img_feat_input_proj(self.backbone(img)["feature_map"])
            tokens.append(f.flatten(2).permute(2, 0, 1))  # (h'w', B, D) == rearrange "b c h w -> (h w) b c"
        enc_in = torch.cat(tokens, 0)
        pos_embed = torch.cat(pos + ([self.cam_pos] if images else []), 0)
        enc_out = m.encoder(enc_in, pos_embed=pos_embed)
        dec_in = torch.zeros(self.chunk_size, bsz, self.dim_model, dtype=enc_in.dtype, device=enc_in.device)
        dec_out = m.decoder(
            dec_in,
            enc_out,
            encoder_pos_embed=pos_embed,
            decoder_pos_embed=m.decoder_pos_embed.weight.unsqueeze(1),
        )
        return m.action_head(dec_out.transpose(0, 1))


class DiffusionDenoiseStep(nn.Module):
    """One denoising step of Diffusion Policy's U-Net: (noisy chunk, timestep, global cond) → prediction.

    The scheduler loop (DDPM/DDIM, ``num_inference_steps`` iterations) runs outside the graph.
    """

    def __init__(self, diffusion_model: Any) -> None:
        super().__init__()
        self.unet = diffusion_model.unet

    def forward(self, sample: Any, timestep: Any, global_cond: Any) -> Any:
        return self.unet(sample, timestep, global_cond=global_cond)
