"""The ``train@<policy>`` stage: train one LeRobot policy on the train split, write its folder.

Output ``artifacts/train/<policy>/``: ``pretrained_model/`` (LeRobot's save_pretrained layout with
the processors), ``loss.csv`` (the curve for ``dvc plots``), ``train.json`` (device, steps,
throughput, sizes, the checkpoint run it came from), ``metrics.json`` and the manifest.
Resumable checkpoints stay in ``train.checkpoints_dir`` (outside the DVC out; see
:mod:`edgeflow.training.loop`).
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass

from edgeflow.core.artifacts import write_json
from edgeflow.core.config import read_params
from edgeflow.core.sections import BaseConfig, PathsConfig
from edgeflow.core.stage import StageContext, run_stage
from edgeflow.training.config import PolicyConfig, TrainConfig, TrainStageConfig, policy_config

log = logging.getLogger(__name__)

# Seed offsets so the two policies never share a random stream.
_SEED_OFFSET = {"act": 1000, "diffusion": 2000}


@dataclass(frozen=True)
class TrainRunConfig:
    """Everything one ``train@<policy>`` run reads (recorded in the manifest and MLflow)."""

    base: BaseConfig
    paths: PathsConfig
    train: TrainConfig
    policy: PolicyConfig


def dataset_inputs(paths: PathsConfig) -> dict[str, str]:
    """The dataset stage's outputs that training reads."""
    return {
        "dataset": str(paths.stage_dir("collect", "dataset")),
        "split": str(paths.stage_dir("dataset", "split.json")),
        "stats": str(paths.stage_dir("dataset", "stats.json")),
    }


def train_body(cfg: TrainRunConfig, ctx: StageContext) -> None:
    from edgeflow.training.loop import train_policy, write_loss_csv

    inputs = dataset_inputs(cfg.paths)
    result = train_policy(
        cfg.policy,
        cfg.train,
        inputs["dataset"],
        split_path=inputs["split"],
        stats_path=inputs["stats"],
        seed=cfg.base.seed + _SEED_OFFSET[cfg.policy.name],
        out_dir=ctx.out_dir,
        log_metrics=lambda m, step: ctx.tracker.log_metrics(m, step=step),
    )
    write_loss_csv(ctx.out_dir / "loss.csv", result.history)
    final_loss = result.history[-1]["loss"] if result.history else float("nan")
    summary = {
        "policy": cfg.policy.name,
        "device": result.device,
        "steps": result.step,
        "budget_steps": cfg.policy.steps,
        "stopped_early": result.step < cfg.policy.steps,
        "resumed_from_step": result.resumed_from_step,
        "final_loss": final_loss,
        "steps_per_s": result.steps_per_s,
        "samples_per_s": result.samples_per_s,
        "train_wall_s": result.train_wall_s,
        "n_parameters": result.n_parameters,
        "checkpoint_bytes": result.checkpoint_bytes,
        "checkpoint_dir": result.checkpoint_dir,
        "checkpoint_s": result.checkpoint_s,
        "steps_per_s_with_checkpoints": result.steps_per_s_with_checkpoints,
        "batch_size": cfg.policy.batch_size,
        "chunk_size": cfg.policy.chunk_size,
        "n_action_steps": cfg.policy.executed_steps,
    }
    write_json(ctx.out_dir / "train.json", summary)
    ctx.tracker.set_tags({"device": result.device, "policy": cfg.policy.name})
    ctx.tracker.log_metrics({"train": {k: v for k, v in summary.items() if isinstance(v, (int, float))}})
    log.info(
        "train@%s: %d steps on %s, final loss %.4f, %.2f steps/s",
        cfg.policy.name,
        result.step,
        result.device,
        final_loss,
        result.steps_per_s,
    )


def train_stage(cfg: TrainStageConfig, args: argparse.Namespace) -> None:
    """Stage entry (``python stages/train.py <policy>``): reads ``policy.<policy>`` besides cfg's sections."""
    policy = policy_config(args.policy, read_params(args.params))
    run = TrainRunConfig(base=cfg.base, paths=cfg.paths, train=cfg.train, policy=policy)
    run_stage(
        f"train@{policy.name}",
        run,
        train_body,
        out_dir=cfg.paths.stage_dir("train", policy.name),
        inputs=dataset_inputs(cfg.paths),
        experiment=cfg.base.experiment,
    )
