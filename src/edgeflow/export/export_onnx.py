"""The ``export-onnx`` stage: its config and body (host side); the export itself is ``onnx_export``.

``artifacts/export-onnx/``: ``model.onnx`` (the selected policy's inference graph), ``export.json``
(I/O specs, normalization, policy shape, hashes, sizes: what build-engine copies into engine.json),
``parity.json`` (ORT fp32 against LeRobot's own PyTorch path on held-out observations) and, when a
Diffusion Policy checkpoint exists, ``diffusion_denoiser.onnx`` (one U-Net step).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from edgeflow.core.artifacts import read_json, sha256_file, write_json
from edgeflow.core.config import require_positive
from edgeflow.core.errors import DataError
from edgeflow.core.policy import ACTION_KEY
from edgeflow.core.sections import BaseConfig, PathsConfig
from edgeflow.engines.inputs import EXPORT_JSON, MODEL_ONNX
from edgeflow.stage import StageContext, run_stage

DENOISER_ONNX = "diffusion_denoiser.onnx"


@dataclass(frozen=True)
class ExportOnnxConfig:
    # Policy to export: "" = the one artifacts/select/selected.json names; else act | diffusion.
    policy: str = ""
    # ONNX opset (>= 17 keeps LayerNormalization one op).
    opset: int = 17
    # torch.onnx exporter: legacy (TorchScript; node names keep module scopes for the layer report) or dynamo.
    exporter: Literal["legacy", "dynamo"] = "legacy"
    # Held-out observations compared between ORT fp32 and PyTorch.
    parity_frames: int = 16
    # Largest allowed |ORT - PyTorch| per action dimension, as a fraction of that dimension's dataset range.
    max_parity_dev_of_range: float = 1e-4
    # Also export Diffusion Policy's denoising step when artifacts/train/diffusion has a checkpoint.
    diffusion_denoiser: bool = True

    def __post_init__(self) -> None:
        if self.policy not in ("", "act", "diffusion"):
            raise ValueError(f"policy={self.policy!r} is not valid; valid: '' (selected), act, diffusion")
        if self.opset < 17:
            raise ValueError(f"opset must be >= 17 (LayerNormalization as one op), got {self.opset}")
        require_positive(
            parity_frames=self.parity_frames, max_parity_dev_of_range=self.max_parity_dev_of_range
        )


@dataclass(frozen=True)
class ExportOnnxStageConfig:
    # Seed and MLflow experiment.
    base: BaseConfig
    # Where stage outputs live.
    paths: PathsConfig
    # This stage's settings.
    export_onnx: ExportOnnxConfig


def selected_policy(paths: PathsConfig, explicit: str = "") -> str:
    """The policy name to export: ``explicit`` or what ``artifacts/select/selected.json`` names."""
    if explicit:
        return explicit
    from edgeflow.training.results import SELECTED_JSON, SelectResult

    path = paths.stage_dir("select") / SELECTED_JSON
    if not path.is_file():
        raise DataError(f"{path}: not found; run the select stage or set -S export_onnx.policy=act")
    sel = SelectResult.from_json(read_json(path), str(path))
    if sel.policy is None:
        raise DataError(f"{path}: names no policy ({sel.message}); re-run the select stage")
    return sel.policy


def action_range(paths: PathsConfig, normalization: dict[str, Any]) -> np.ndarray:
    """Per-dimension action range (max - min) from artifacts/dataset/stats.json, else the checkpoint's stats."""
    stats_path = paths.stage_dir("dataset") / "stats.json"
    src = (
        read_json(stats_path).get(ACTION_KEY, {})
        if stats_path.is_file()
        else normalization.get(ACTION_KEY, {})
    )
    if "min" not in src or "max" not in src:
        raise DataError(f"no action min/max in {stats_path} or the checkpoint; re-run the dataset stage")
    return np.asarray(src["max"], np.float64) - np.asarray(src["min"], np.float64)


def run_parity(
    ck: Any, onnx_path: Path, spec: dict[str, Any], observations: list, rng_range: np.ndarray
) -> dict[str, Any]:
    """ORT fp32 engine vs LeRobot's PyTorch path on the same observations (robot units)."""
    from edgeflow.engines.ort import OrtRunner
    from edgeflow.engines.policy import EnginePolicy
    from edgeflow.export.onnx_export import deviation_metrics, torch_reference_chunk

    engine = EnginePolicy({**spec, "backend": "onnxruntime", "precision": "fp32"}, OrtRunner(onnx_path))
    refs = np.stack([torch_reference_chunk(ck, obs) for _, _, obs in observations])
    gots = np.stack([engine.predict_chunk(obs) for _, _, obs in observations])
    return deviation_metrics(refs, gots, rng_range)


def export_onnx_stage(cfg: ExportOnnxStageConfig, args: argparse.Namespace | None = None) -> Path:
    """``export-onnx``: export the selected policy, check it, record its sizes and parity."""
    paths = cfg.paths
    policy = selected_policy(paths, cfg.export_onnx.policy)
    ck_dir = paths.stage_dir("train", policy, "pretrained_model")
    inputs = {
        "checkpoint": ck_dir,
        "split": paths.stage_dir("dataset") / "split.json",
        "stats": paths.stage_dir("dataset") / "stats.json",
    }
    if not ck_dir.is_dir():
        raise DataError(f"{ck_dir}: no trained checkpoint for '{policy}'; run train@{policy}")

    def body(c: ExportOnnxStageConfig, ctx: StageContext) -> None:
        from edgeflow.export.checkpoint import load_checkpoint, policy_summary
        from edgeflow.export.frames import read_split, sample_observations
        from edgeflow.export.onnx_export import export_act, export_diffusion_denoiser

        ec = c.export_onnx
        ck = load_checkpoint(ck_dir)
        onnx_path = ctx.out_dir / MODEL_ONNX
        info = export_act(ck, onnx_path, opset=ec.opset, exporter=ec.exporter)
        ckpt_bytes = sum(p.stat().st_size for p in ck_dir.glob("*.safetensors"))
        spec = {
            "policy": policy_summary(ck),
            "inputs": info["inputs"],
            "outputs": info["outputs"],
            "normalization": ck.normalization(),
        }
        split = read_split(paths.stage_dir("dataset") / "split.json")
        keys = [i["name"] for i in info["inputs"]]
        obs = sample_observations(
            paths.stage_dir("collect") / "dataset",
            split["heldout_episodes"],
            ec.parity_frames,
            c.base.seed + 17,
            keys,
        )
        parity = run_parity(ck, onnx_path, spec, obs, action_range(paths, spec["normalization"]))
        parity["frames_used"] = [{"episode": e, "frame_index": f} for e, f, _ in obs]
        write_json(ctx.out_dir / "parity.json", parity)
        summary = {
            **spec,
            "onnx_file": MODEL_ONNX,
            "onnx_sha256": sha256_file(onnx_path),
            "opset": info["opset"],
            "exporter": info["exporter"],
            "nodes": info["nodes"],
            "onnx_bytes": info["onnx_bytes"],
            "checkpoint_bytes": ckpt_bytes,
            "params": info["params"],
            "export_s": info["export_s"],
            "checkpoint": str(ck_dir),
        }
        den_dir = paths.stage_dir("train", "diffusion", "pretrained_model")
        if ec.diffusion_denoiser and policy != "diffusion" and (den_dir / "config.json").is_file():
            summary["diffusion_denoiser"] = export_diffusion_denoiser(
                load_checkpoint(den_dir), ctx.out_dir / DENOISER_ONNX, opset=ec.opset, exporter=ec.exporter
            )
        write_json(ctx.out_dir / EXPORT_JSON, summary)
        p = info["params"]
        ctx.tracker.log_metrics(
            {
                "export_onnx": {
                    "onnx_mb": info["onnx_bytes"] / 1e6,
                    "checkpoint_mb": ckpt_bytes / 1e6,
                    "nodes": info["nodes"],
                    "params_inference": p["inference"],
                    "params_vae_encoder": p["vae_encoder"],
                    "params_total": p["total"],
                    "export_s": info["export_s"],
                    "parity_max_abs": parity["max_abs"],
                    "parity_mean_abs": parity["mean_abs"],
                    "parity_max_dev_of_range": parity["max_dev_of_range"],
                    "parity_cosine_min": parity["cosine_min"],
                }
            }
        )
        if parity["max_dev_of_range"] > ec.max_parity_dev_of_range:
            raise DataError(
                f"ORT fp32 deviates {parity['max_dev_of_range']:.2e} of range from PyTorch "
                f"(limit {ec.max_parity_dev_of_range:.0e}); the export is wrong, see parity.json"
            )

    return run_stage(
        "export-onnx",
        cfg,
        body,
        out_dir=paths.stage_dir("export-onnx"),
        inputs=inputs,
        experiment=cfg.base.experiment,
    )
