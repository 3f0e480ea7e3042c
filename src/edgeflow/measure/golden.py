"""The host half of fidelity: FP32 PyTorch reference outputs on real held-out frames, saved.

Frames are drawn stratified over the held-out episodes of the recorded dataset (seeded; the same
sampler as export-onnx's parity) and stored as the camera and the robot deliver them (HWC uint8 images, float32 state), so every backend — the
reference here, each engine on the device — starts from the same bytes.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError
from edgeflow.core.policy import ACTION_KEY
from edgeflow.measure.config import FidelityGoldenStageConfig
from edgeflow.measure.fidelity import save_golden

log = logging.getLogger(__name__)


def golden_stage(cfg: FidelityGoldenStageConfig, args: Any) -> None:
    """``fidelity-golden``: write artifacts/fidelity-golden/{golden.npz, golden.json}."""
    from edgeflow.stage import run_stage

    paths = cfg.paths
    export_json = paths.stage_dir("export-onnx", "export.json")
    dataset_root = paths.stage_dir("collect", "dataset")
    split, stats = paths.stage_dir("dataset", "split.json"), paths.stage_dir("dataset", "stats.json")
    for p in (export_json, dataset_root, split, stats):
        if not Path(p).exists():
            raise DataError(f"{p}: missing; run the upstream stages first (dvc repro fidelity-golden)")
    export = read_json(export_json)
    # The reference is the checkpoint the engines were exported from.
    checkpoint = Path(export.get("checkpoint", ""))
    if not (checkpoint / "config.json").is_file():
        raise DataError(
            f"{export_json}: names checkpoint '{checkpoint}', which is not a LeRobot checkpoint; "
            "re-run export-onnx"
        )

    def body(cfg: FidelityGoldenStageConfig, ctx: Any) -> None:
        from tqdm import tqdm

        from edgeflow.export.frames import read_split, sample_observations
        from edgeflow.measure.torch_ref import load_torch_reference

        ref = load_torch_reference(checkpoint)
        keys = [i["name"] for i in export["inputs"]]
        heldout = read_split(split)["heldout_episodes"]
        if not heldout:
            raise DataError(f"{split}: no held-out episodes; set dataset.min_heldout_episodes >= 1")
        drawn = sample_observations(
            dataset_root, heldout, cfg.fidelity_golden.frames, cfg.base.seed + 31, keys
        )
        obs = [o for _, _, o in drawn]
        where = [{"episode_index": e, "frame_index": f} for e, f, _ in drawn]
        st = read_json(stats)[ACTION_KEY]
        chunks = np.stack([ref.predict_chunk(o) for o in tqdm(obs, desc="golden", unit="frame", leave=False)])
        meta = {
            "checkpoint": str(checkpoint),
            "policy": export.get("policy", {}).get("type"),
            "source_onnx_sha256": export.get("onnx_sha256"),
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
        inputs={"export": export_json, "checkpoint": checkpoint, "split": split, "stats": stats},
        experiment=cfg.base.experiment,
    )
