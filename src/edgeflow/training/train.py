"""The ``train@<policy>`` stage: train one LeRobot policy on the train split, write its folder.

Output ``artifacts/train/<policy>/``: ``pretrained_model/`` (LeRobot's save_pretrained layout with
the processors), ``loss.csv`` (the curve for ``dvc plots``), ``train.json`` (device, steps,
throughput, sizes, the checkpoint run it came from), ``metrics.json`` and the manifest.
Resumable checkpoints stay in ``train.checkpoints_dir`` (outside the DVC out; see
:mod:`edgeflow.training.loop`).

On several processes (``train.num_processes``; :mod:`edgeflow.training.distributed`) every rank runs
this stage; only the main one opens the stage frame (output folder, manifest, MLflow run), the others
train beside it and write nothing. ``train.launcher: accelerate`` makes the stage process start the
ranks itself under ``accelerate launch`` and wait for them.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass

from edgeflow.core.artifacts import write_json
from edgeflow.core.config import read_params
from edgeflow.core.entry import launch_argv
from edgeflow.core.errors import EdgeflowError
from edgeflow.core.sections import BaseConfig, PathsConfig
from edgeflow.stage import StageContext, run_stage
from edgeflow.training.config import PolicyConfig, TrainConfig, TrainStageConfig, policy_config
from edgeflow.training.results import TRAIN_JSON, TrainSummary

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


def train_policy_rank(cfg: TrainRunConfig) -> None:
    """A non-main rank of a multi-process run: the same training, no output, no tracking."""
    from edgeflow.training.loop import train_policy

    inputs = dataset_inputs(cfg.paths)
    train_policy(
        cfg.policy,
        cfg.train,
        inputs["dataset"],
        split_path=inputs["split"],
        stats_path=inputs["stats"],
        seed=cfg.base.seed + _SEED_OFFSET[cfg.policy.name],
        progress=False,
    )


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
    health = None
    if result.health:
        from edgeflow.training.health import HEALTH_CSV, health_summary, write_health_csv

        write_health_csv(ctx.out_dir / HEALTH_CSV, result.health)
        health = health_summary(result.health)
        ctx.tracker.log_metrics({"health": {k: v for k, v in health.items() if isinstance(v, (int, float))}})
    final_loss = result.history[-1]["loss"] if result.history else float("nan")
    summary = TrainSummary(
        policy=cfg.policy.name,
        device=result.device,
        steps=result.step,
        budget_steps=cfg.policy.steps,
        stopped_early=result.step < cfg.policy.steps,
        resumed_from_step=result.resumed_from_step,
        final_loss=final_loss,
        steps_per_s=result.steps_per_s,
        samples_per_s=result.samples_per_s,
        train_wall_s=result.train_wall_s,
        n_parameters=result.n_parameters,
        checkpoint_bytes=result.checkpoint_bytes,
        checkpoint_dir=result.checkpoint_dir,
        checkpoint_s=result.checkpoint_s,
        steps_per_s_with_checkpoints=result.steps_per_s_with_checkpoints,
        batch_size=cfg.policy.batch_size,
        # How the samples of one optimizer step came about (several processes: gradients averaged by DDP).
        launcher=cfg.train.launcher,
        num_processes=result.num_processes,
        distributed_type=result.distributed_type,
        backend=result.backend,
        batch_size_per_process=cfg.policy.batch_size,
        effective_batch_size=result.effective_batch_size,
        lr_scaling=cfg.train.lr_scaling,
        lr_scale=result.lr_scale,
        lr=result.lr,
        chunk_size=cfg.policy.chunk_size,
        n_action_steps=cfg.policy.executed_steps,
        backbone_norm=getattr(cfg.policy, "backbone_norm", None),
        health=health,
    )
    write_json(ctx.out_dir / TRAIN_JSON, summary.to_json())
    ctx.tracker.set_tags({"device": result.device, "policy": cfg.policy.name})
    ctx.tracker.log_metrics(
        {"train": {k: v for k, v in summary.to_json().items() if isinstance(v, (int, float))}}
    )
    log.info(
        "train@%s: %d steps on %s, final loss %.4f, %.2f steps/s",
        cfg.policy.name,
        result.step,
        result.device,
        final_loss,
        result.steps_per_s,
    )


class TrainLaunchError(EdgeflowError):
    """The training processes started under ``accelerate launch`` did not all finish."""


def train_stage(cfg: TrainStageConfig, args: argparse.Namespace) -> None:
    """Stage body (``python -m edgeflow.training.stages.train <policy>``): reads ``policy.<policy>`` besides cfg's sections."""
    from edgeflow.training.distributed import check_world, launch_world, needs_relaunch, relaunch

    policy = policy_config(args.policy, read_params(args.params))
    run = TrainRunConfig(base=cfg.base, paths=cfg.paths, train=cfg.train, policy=policy)
    world = launch_world()
    if needs_relaunch(cfg.train.launcher, cfg.train.num_processes, world):
        code = relaunch(
            cfg.train.num_processes,
            cfg.train.device,
            launch_argv(),
            threads_per_process=cfg.train.torch_threads,
            policy=policy.name,
        )
        if code != 0:
            raise TrainLaunchError(
                f"train@{policy.name}: the {cfg.train.num_processes} training processes under accelerate "
                f"launch failed (exit {code}); the failing rank's error is above; fix it and rerun (the run "
                "resumes from its last checkpoint)"
            )
        return
    check_world(cfg.train.num_processes, cfg.train.launcher, world, policy.name)
    if not world.is_main:  # a rank beside the main process: trains, writes nothing
        train_policy_rank(run)
        return
    run_stage(
        f"train@{policy.name}",
        run,
        train_body,
        out_dir=cfg.paths.stage_dir("train", policy.name),
        inputs=dataset_inputs(cfg.paths),
        experiment=cfg.base.experiment,
    )
