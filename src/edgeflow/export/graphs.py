"""Export-friendly wrappers around LeRobot's networks (same weights, same arithmetic).

ACT's encoder builds its image tokens with ``extend(list(cam_features))``, which the exporter unrolls
into ~1800 Squeeze/Unsqueeze nodes at 480x640 (export ~420 s; shared/MEASURED.md). The wrapper builds
the same tokens with flatten/permute/cat, and precomputes the 2D sinusoidal position embedding of
each camera (a constant for a fixed image size), which also removes the Cast nodes that make the
FP16 converter's output unloadable. The VAE encoder is not part of the inference graph (at inference
LeRobot feeds a zero latent), so it is not exported.
"""

from __future__ import annotations

from typing import Any

from edgeflow.core.optional import require

torch = require("torch", "exporting a policy to ONNX")
nn = torch.nn


class ACTInference(nn.Module):
    """ACT's inference path: normalized state + images → normalized action chunk ``[B, chunk, A]``."""

    def __init__(self, act_model: Any, image_shapes: list[tuple[int, int, int]]) -> None:
        super().__init__()
        cfg = act_model.config
        if cfg.env_state_feature:
            raise NotImplementedError("ACT with environment-state input is not exported by edgeflow")
        self.m = act_model
        self.has_state = bool(cfg.robot_state_feature)
        self.chunk_size = cfg.chunk_size
        self.dim_model = cfg.dim_model
        self.latent_dim = cfg.latent_dim
        pos = []
        with torch.no_grad():
            for c, h, w in image_shapes:
                fmap = act_model.backbone(torch.zeros(1, c, h, w))["feature_map"]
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
            f = m.encoder_img_feat_input_proj(m.backbone(img)["feature_map"])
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
