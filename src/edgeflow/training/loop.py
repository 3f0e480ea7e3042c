"""edgeflow's training loop around LeRobot's policies: resumable, tracked, with a progress bar.

One step is exactly ``lerobot_train.update_policy`` without accelerate: forward, backward, gradient
clipping at the preset's norm, optimizer step, zero-grad, scheduler step. Around it:

- **Checkpoints** every ``train.checkpoint_every_steps`` (and at the last step) in LeRobot's
  checkpoint layout (``pretrained_model/`` + ``training_state/``, safetensors), each written into a
  temporary folder and renamed into place, then ``last.json`` replaced atomically, so a ``kill -9``
  at any instant leaves the previous checkpoint intact. They live under
  ``train.checkpoints_dir/<policy>/<run key>/`` — outside the stage's DVC out, which DVC deletes
  before a run — and the run key hashes the policy config, seed and dataset, so only a run of the
  same thing is resumed.
- **Resume** restores weights, optimizer, scheduler, RNG state and the sampler's position
  (``compute_sampler_state``), so an interrupted and resumed run ends at the same step with the same
  weights as an uninterrupted one (DataLoader with ``num_workers=0``; with workers the data order
  is still sample-exact).
- **Loss curve** (mean loss over each log interval) and **throughput** (steps/s, samples/s) go to
  MLflow and into the returned history (the stage writes it as ``loss.csv`` for ``dvc plots``).
- **Several processes** (``train.num_processes``, Hugging Face Accelerate's DDP): the same loop on
  every rank; gradients averaged, the data sharded, only the main process writes (see
  :mod:`edgeflow.training.distributed`). One process is the same loop on a world of one.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from edgeflow.core.artifacts import read_json, sha256_file, write_json
from edgeflow.core.errors import DataError
from edgeflow.training.build import TrainingParts, build_training, prepare_batch
from edgeflow.training.config import PolicyConfig, TrainConfig

log = logging.getLogger(__name__)

LAST = "last.json"
HISTORY = "history.csv"
PRETRAINED = "pretrained_model"
HISTORY_FIELDS = ("step", "loss", "lr", "grad_norm", "steps_per_s", "samples_per_s", "wall_s")


@dataclass
class TrainResult:
    """What a finished training run reports."""

    # Final optimizer step reached.
    step: int
    # Step the run resumed from (0 = fresh start).
    resumed_from_step: int
    # Device the run trained on ("cpu", "cuda").
    device: str
    # Logged curve: one dict per log interval (HISTORY_FIELDS).
    history: list[dict[str, float]] = field(default_factory=list)
    # Mean steps/s and samples/s of this process's steps (excluding resumed ones).
    steps_per_s: float = 0.0
    samples_per_s: float = 0.0
    # Wall time of this process's training steps, seconds.
    train_wall_s: float = 0.0
    # Parameters of the trained policy (all, and trainable).
    n_parameters: int = 0
    # Bytes of the newest checkpoint folder (weights + optimizer + RNG state).
    checkpoint_bytes: int = 0
    # Folder of the newest checkpoint.
    checkpoint_dir: str = ""
    # Seconds this process spent writing checkpoints (excluded from train_wall_s).
    checkpoint_s: float = 0.0
    # Training processes (DDP ranks) of the run, Accelerate's distributed type and the process-group backend.
    num_processes: int = 1
    distributed_type: str = "NO"
    backend: str = ""
    # Samples per optimizer step over all processes (policy batch_size x num_processes).
    effective_batch_size: int = 0
    # Factor applied to the policy's learning rates (train.lr_scaling) and the resulting main lr.
    lr_scale: float = 1.0
    lr: float = 0.0
    # The training-health curve: one check per checkpoint (edgeflow.training.health; ACT only).
    health: list = field(default_factory=list)

    @property
    def steps_per_s_with_checkpoints(self) -> float:
        """Steps/s counting checkpoint writes as part of training."""
        done = self.step - self.resumed_from_step
        wall = self.train_wall_s + self.checkpoint_s
        return done / wall if done and wall > 0 else 0.0


def run_key(
    policy_cfg: PolicyConfig,
    seed: int,
    dataset_root: str | os.PathLike[str],
    split_path: str | os.PathLike[str] | None,
    stats_path: str | os.PathLike[str] | None,
    num_processes: int = 1,
    lr_scale: float = 1.0,
) -> str:
    """A short hash naming one training run: policy config, seed and dataset (metadata + split + stats),
    and the process count and learning-rate scale when they are not 1 (a run on N processes is another
    run: its effective batch differs; a single-process run keeps the key it always had)."""
    ident: dict = {"policy": asdict(policy_cfg), "seed": seed}
    if num_processes != 1 or lr_scale != 1.0:
        ident.update(num_processes=num_processes, lr_scale=lr_scale)
    h = hashlib.sha256(json.dumps(ident, sort_keys=True).encode())
    meta = Path(dataset_root, "meta")
    for p in sorted(meta.rglob("*")) if meta.is_dir() else []:
        if p.is_file():
            h.update(f"{p.relative_to(meta)}:{sha256_file(p)}".encode())
    for p in (split_path, stats_path):
        if p is not None and Path(p).is_file():
            h.update(sha256_file(p).encode())
    return h.hexdigest()[:16]


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def save_checkpoint(
    run_dir: Path,
    step: int,
    parts: TrainingParts,
    history: list[dict[str, float]],
    batch_size: int,
    keep: int,
    num_processes: int = 1,
    rank_rng_states: dict | None = None,
    health: list | None = None,
) -> Path:
    """Write LeRobot's checkpoint layout for ``step`` atomically; update ``last.json``; prune old ones.

    Pruning keeps the ``keep`` most recently *written* checkpoints: a fresh run (``train.resume=false``)
    next to higher-step leftovers of an earlier one must not delete its own new checkpoints. A policy
    with a non-finite weight is never written.
    """
    import torch
    from lerobot.common.train_utils import save_training_state

    bad = [
        n
        for n, t in parts.policy.state_dict().items()
        if t.is_floating_point() and not torch.isfinite(t).all()
    ]
    if bad:
        raise DataError(
            f"the policy has non-finite weights at step {step} ({bad[0]} …); no checkpoint was written — "
            "lower the learning rate or check the dataset statistics"
        )
    name = f"{step:09d}"
    final = run_dir / name
    tmp = run_dir / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    from edgeflow.training.norm import frozen_layout

    with frozen_layout(parts.policy):  # backbone_norm=batch: saved as LeRobot's FrozenBatchNorm2d
        parts.policy.save_pretrained(tmp / PRETRAINED)
    parts.preprocessor.save_pretrained(tmp / PRETRAINED)
    parts.postprocessor.save_pretrained(tmp / PRETRAINED)
    save_training_state(
        tmp, step, parts.optimizer, parts.scheduler, num_processes=num_processes, batch_size=batch_size
    )
    if rank_rng_states:
        from edgeflow.training.distributed import save_rank_rng_states

        save_rank_rng_states(tmp / "training_state", rank_rng_states)
    _write_history(tmp / HISTORY, history)
    if health is not None:
        from edgeflow.training.health import HEALTH_CSV, write_health_csv

        write_health_csv(tmp / HEALTH_CSV, health)
    for p in tmp.rglob("*"):  # make the bytes durable before the rename publishes them
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    os.utime(final)  # its time is when it was published: the pruning order below
    write_json(run_dir / LAST, {"step": step, "dir": name})
    done = sorted(
        (p for p in run_dir.iterdir() if p.is_dir() and p.name.isdigit() and p != final),
        key=lambda p: p.stat().st_mtime_ns,
    )
    for old in done[: max(0, len(done) - (keep - 1))]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def last_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint of a run (named by ``last.json``), or None."""
    last = run_dir / LAST
    if not last.is_file():
        return None
    try:
        data = read_json(last)
    except (ValueError, UnicodeDecodeError):
        data = None
    name = data.get("dir") if isinstance(data, dict) else None
    # Only a checkpoint folder of this run (digits): never a path that leaves it.
    if not isinstance(name, str) or not name.isdigit():
        complete = sorted(
            p for p in run_dir.iterdir() if p.name.isdigit() and (p / "training_state").is_dir()
        )
        log.warning(
            "%s is not a valid checkpoint record (%s); %s",
            last,
            type(data).__name__ if not isinstance(data, dict) else "no checkpoint folder named",
            f"resuming from the newest complete checkpoint, {complete[-1].name}"
            if complete
            else "starting fresh",
        )
        return complete[-1] if complete else None
    ckpt = run_dir / name
    return ckpt if (ckpt / "training_state").is_dir() else None


def _write_history(path: Path, history: list[dict[str, float]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_FIELDS)
        w.writeheader()
        for row in history:
            # the step as an integer whether the row was just measured or read back on resume
            w.writerow(
                {k: int(row[k]) if k == "step" and k in row else row.get(k, "") for k in HISTORY_FIELDS}
            )


def read_history(path: str | os.PathLike[str]) -> list[dict[str, float]]:
    """A loss curve written by the loop (``history.csv`` / the stage's ``loss.csv``)."""
    with open(path, encoding="utf-8") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def _resume(
    ckpt: Path, parts: TrainingParts, batch_size: int, num_processes: int = 1, rank: int = 0
) -> tuple[int, list[dict[str, float]]]:
    from lerobot.common.train_utils import (
        load_training_batch_size,
        load_training_num_processes,
        load_training_state,
    )
    from safetensors.torch import load_file

    from edgeflow.training.distributed import load_rank_rng_state, sampler_state
    from edgeflow.training.norm import load_state_for_training

    state = load_file(str(ckpt / PRETRAINED / "model.safetensors"), device=str(parts.device))
    load_state_for_training(parts.policy, state)
    step, parts.optimizer, parts.scheduler = load_training_state(ckpt, parts.optimizer, parts.scheduler)
    saved_batch = load_training_batch_size(ckpt) or batch_size
    if saved_batch != batch_size:
        raise DataError(
            f"{ckpt}: written with batch_size={saved_batch}, not {batch_size}; "
            "delete the run's checkpoints or set train.resume=false"
        )
    saved_procs = load_training_num_processes(ckpt) or 1
    if saved_procs != num_processes:
        raise DataError(
            f"{ckpt}: written by {saved_procs} training process(es), not {num_processes}; "
            "delete the run's checkpoints or set train.resume=false"
        )
    if rank > 0:
        load_rank_rng_state(ckpt / "training_state", rank)
    parts.sampler.load_state_dict(sampler_state(step, len(parts.sampler), batch_size, num_processes))
    history = read_history(ckpt / HISTORY) if (ckpt / HISTORY).is_file() else []
    return step, history


def train_policy(
    policy_cfg: PolicyConfig,
    train_cfg: TrainConfig,
    dataset_root: str | os.PathLike[str],
    *,
    split_path: str | os.PathLike[str] | None = None,
    stats_path: str | os.PathLike[str] | None = None,
    seed: int = 0,
    out_dir: str | os.PathLike[str] | None = None,
    log_metrics: Callable[[dict[str, float], int], None] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train ``policy_cfg`` on the train split for ``policy_cfg.steps`` steps, resuming if possible.

    Args:
        policy_cfg: ``policy.act`` / ``policy.diffusion``.
        train_cfg: the ``train`` section (checkpoints, logging, device).
        dataset_root: the LeRobotDataset root.
        split_path: ``split.json`` (train episodes); None = all episodes.
        stats_path: ``stats.json`` of the dataset stage.
        seed: master seed of the run.
        out_dir: where the final ``pretrained_model/`` (LeRobot's save_pretrained layout) goes.
        log_metrics: ``(metrics, step)`` callback for curves (the stage passes MLflow's).
        progress: show a tqdm bar (step, loss, ETA).
    """
    import torch

    from edgeflow.training.build import resolve_device
    from edgeflow.training.distributed import (
        check_world,
        die_with_launcher,
        launch_world,
        make_accelerator,
        release_accelerator,
    )

    if train_cfg.torch_threads:
        torch.set_num_threads(train_cfg.torch_threads)
    world = launch_world()
    check_world(train_cfg.num_processes, train_cfg.launcher, world, policy_cfg.name)
    die_with_launcher()
    accelerator = make_accelerator(resolve_device(train_cfg.device))
    finished = False
    try:
        result = _train(
            accelerator,
            policy_cfg,
            train_cfg,
            dataset_root,
            split_path=split_path,
            stats_path=stats_path,
            seed=seed,
            out_dir=out_dir,
            log_metrics=log_metrics,
            progress=progress,
        )
        finished = True
        return result
    finally:
        release_accelerator(accelerator, finished=finished)


def _train(
    accelerator,
    policy_cfg: PolicyConfig,
    train_cfg: TrainConfig,
    dataset_root: str | os.PathLike[str],
    *,
    split_path: str | os.PathLike[str] | None,
    stats_path: str | os.PathLike[str] | None,
    seed: int,
    out_dir: str | os.PathLike[str] | None,
    log_metrics: Callable[[dict[str, float], int], None] | None,
    progress: bool,
) -> TrainResult:
    """:func:`train_policy` on one rank of ``accelerator``'s world (a world of one: the plain loop)."""
    import torch
    from tqdm import tqdm

    from edgeflow.training.distributed import (
        broadcast_checkpoint,
        broadcast_message,
        distributed_summary,
        gather_rng_states,
        reduce_step,
        reseed_rank,
        steps_per_epoch,
    )

    n_procs = accelerator.num_processes
    main = accelerator.is_main_process
    parts = build_training(
        policy_cfg,
        dataset_root,
        split_path=split_path,
        stats_path=stats_path,
        device=accelerator.device.type,
        seed=seed,
        lr_scale=train_cfg.lr_scale,
    )
    key = run_key(policy_cfg, seed, dataset_root, split_path, stats_path, n_procs, train_cfg.lr_scale)
    run_dir = train_cfg.checkpoint_root(policy_cfg.name) / key
    ckpt = None
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        for stale in run_dir.glob(".tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        ckpt = last_checkpoint(run_dir) if train_cfg.resume else None
    # Every rank resumes from the checkpoint the main process chose (it is the only writer).
    ckpt = broadcast_checkpoint(accelerator, ckpt)
    step, history = 0, []
    if ckpt is not None:
        step, history = _resume(ckpt, parts, policy_cfg.batch_size, n_procs, accelerator.process_index)
        if main:
            log.info("resumed %s from step %d (%s)", policy_cfg.name, step, ckpt)
    elif accelerator.process_index > 0:
        reseed_rank(seed, accelerator.process_index)
    resumed_from = step
    probe, health = _health_probe(parts, train_cfg, dataset_root, split_path, ckpt) if main else (None, [])
    total = policy_cfg.steps
    if step > total:
        raise DataError(
            f"{ckpt}: checkpoint is at step {step}, past the budget of {total}; "
            "delete the run's checkpoints or set train.resume=false"
        )
    steps_per_epoch(len(parts.sampler), policy_cfg.batch_size, n_procs)  # fails when no full batch
    loader = torch.utils.data.DataLoader(
        parts.dataset,
        batch_size=policy_cfg.batch_size,
        sampler=parts.sampler,
        num_workers=train_cfg.num_workers,
        pin_memory=parts.device.type == "cuda",
        # Full effective batches only: every step, on any number of processes, is the next
        # batch_size x num_processes positions of the epoch's permutation (the remainder changes
        # with each epoch's shuffle), so N processes match one with the N-times batch, and a resumed
        # run continues at the exact sample (edgeflow.training.distributed.sampler_state).
        drop_last=True,
        persistent_workers=train_cfg.num_workers > 0,
        # Each iter(loader) draws the workers' base seed from this generator. Without it the draw comes
        # from the global RNG, and a resumed run (RNG restored from the checkpoint, then a fresh iter)
        # would draw once more than the uninterrupted run: every later dropout mask would shift.
        generator=torch.Generator().manual_seed(seed),
    )
    # DDP around the policy (gradients averaged over the ranks); the loader's batches dealt out to them.
    model, parts.optimizer, loader = accelerator.prepare(parts.policy, parts.optimizer, loader)
    # Accelerate's loader sets the sampler's epoch to its own pass count at every pass: start that count
    # at the sampler's (resumed) epoch, or a run resumed after its first epoch would replay epoch 0's order.
    loader.set_epoch(parts.sampler.state_dict()["epoch"])
    n_params = sum(p.numel() for p in parts.policy.parameters())
    effective_batch = policy_cfg.batch_size * n_procs
    if main:
        log.info(
            "training %s on %s: %d parameters, %d frames of %d episodes, steps %d→%d, batch %d x %d "
            "process(es) = %d, lr x %.3g",
            policy_cfg.name,
            parts.device,
            n_params,
            parts.dataset.num_frames,
            parts.dataset.num_episodes,
            step,
            total,
            policy_cfg.batch_size,
            n_procs,
            effective_batch,
            train_cfg.lr_scale,
        )

    def batches():
        while True:
            yield from loader

    it = batches()
    policy = parts.policy  # the module itself (saved, updated); model is its DDP wrapper when n_procs > 1
    model.train()
    window_loss, window_grad, window_n = 0.0, 0.0, 0
    window_t0 = time.perf_counter()
    run_t0 = time.perf_counter()
    last_ckpt = ckpt
    ckpt_s = 0.0
    bar = tqdm(
        total=total,
        initial=step,
        desc=f"train {policy_cfg.name}",
        unit="step",
        disable=not progress or not main,
        dynamic_ncols=True,
    )
    try:
        while step < total:
            batch = prepare_batch(next(it), parts)
            loss, _ = model.forward(batch)
            accelerator.backward(loss)
            grad_norm = accelerator.clip_grad_norm_(model.parameters(), parts.grad_clip_norm)
            grad_v = float(grad_norm) if grad_norm is not None else 0.0
            if not math.isfinite(grad_v):
                # Clipping a NaN/Inf norm scales every gradient by NaN: stepping would make every weight
                # NaN, and the next checkpoint (and export) would carry them. Stop before the step (the
                # norm is of the averaged gradients, so every process stops here alike).
                raise DataError(
                    f"{policy_cfg.name}: gradient norm became {grad_v} at step {step + 1} (loss "
                    f"{float(loss.item()):.4g}); the weights were not updated and the last checkpoint is "
                    f"intact; lower policy.{policy_cfg.name}.lr or check the dataset statistics"
                )
            parts.optimizer.step()
            parts.optimizer.zero_grad()
            if parts.scheduler is not None:
                parts.scheduler.step()
            if hasattr(policy, "update"):
                policy.update()
            step += 1
            # The main process's clock decides train.max_wall_s; the reduce hands its decision to all.
            wants_stop = (
                main and train_cfg.max_wall_s > 0 and time.perf_counter() - run_t0 >= train_cfg.max_wall_s
            )
            loss_v, out_of_time = reduce_step(accelerator, loss, wants_stop)
            if not math.isfinite(loss_v):
                raise DataError(
                    f"{policy_cfg.name}: loss became {loss_v} at step {step}; lower policy."
                    f"{policy_cfg.name}.lr or check the dataset statistics"
                )
            window_loss += loss_v
            window_grad += grad_v
            window_n += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss_v:.4f}", refresh=False)
            if out_of_time and step < total and main:
                log.warning(
                    "%s: train.max_wall_s=%.0f reached at step %d of %d; stopping with a checkpoint",
                    policy_cfg.name,
                    train_cfg.max_wall_s,
                    step,
                    total,
                )
            if step % train_cfg.log_every_steps == 0 or step == total or out_of_time:
                dt = time.perf_counter() - window_t0
                row = {
                    "step": step,
                    "loss": window_loss / window_n,
                    "lr": float(parts.optimizer.param_groups[0]["lr"]),
                    "grad_norm": window_grad / window_n,
                    "steps_per_s": window_n / dt,
                    "samples_per_s": window_n * effective_batch / dt,
                    "wall_s": time.perf_counter() - run_t0,
                }
                history.append(row)
                if log_metrics is not None and main:
                    log_metrics({f"train.{k}": v for k, v in row.items() if k != "step"}, step)
                window_loss, window_grad, window_n = 0.0, 0.0, 0
                window_t0 = time.perf_counter()
            if step % train_cfg.checkpoint_every_steps == 0 or step == total or out_of_time:
                t_pause = time.perf_counter()
                rank_states = gather_rng_states(accelerator)  # a collective: every rank takes part
                blind_stop = None
                if main:
                    if probe is not None:
                        blind_stop = _check_health(
                            probe, step, health, policy_cfg.name, train_cfg, log_metrics
                        )
                    last_ckpt = save_checkpoint(
                        run_dir,
                        step,
                        parts,
                        history,
                        policy_cfg.batch_size,
                        train_cfg.keep_checkpoints,
                        num_processes=n_procs,
                        rank_rng_states=rank_states,
                        health=health if probe is not None else None,
                    )
                accelerator.wait_for_everyone()
                blind_stop = broadcast_message(accelerator, blind_stop)
                if blind_stop:
                    raise BlindPolicyError(blind_stop)
                paused = time.perf_counter() - t_pause
                window_t0 += paused  # checkpoint I/O is not step time
                run_t0 += paused
                ckpt_s += paused
            if out_of_time:
                break
    finally:
        bar.close()
    wall = time.perf_counter() - run_t0
    done = step - resumed_from
    if out_dir is not None and main:
        dest = Path(out_dir) / PRETRAINED
        if last_ckpt is not None and (last_ckpt / PRETRAINED).is_dir():
            shutil.copytree(last_ckpt / PRETRAINED, dest, dirs_exist_ok=True)
        else:  # zero-step budget left and no checkpoint: save what we have
            from edgeflow.training.norm import frozen_layout

            with frozen_layout(policy):
                policy.save_pretrained(dest)
            parts.preprocessor.save_pretrained(dest)
            parts.postprocessor.save_pretrained(dest)
    dist = distributed_summary(accelerator)
    return TrainResult(
        step=step,
        resumed_from_step=resumed_from,
        device=parts.device.type,
        history=history,
        steps_per_s=done / wall if done and wall > 0 else 0.0,
        samples_per_s=done * effective_batch / wall if done and wall > 0 else 0.0,
        train_wall_s=wall,
        n_parameters=n_params,
        checkpoint_bytes=_dir_bytes(last_ckpt) if last_ckpt is not None and main else 0,
        checkpoint_dir=str(last_ckpt or ""),
        checkpoint_s=ckpt_s,
        num_processes=n_procs,
        distributed_type=dist["distributed_type"],
        backend=dist["backend"],
        effective_batch_size=effective_batch,
        lr_scale=train_cfg.lr_scale,
        lr=float(policy_cfg.lr) * train_cfg.lr_scale,
        health=health,
    )


class BlindPolicyError(DataError):
    """``train.blind_checkpoints`` checkpoints in a row did not see (edgeflow.training.health)."""


def _health_probe(parts: TrainingParts, train_cfg: TrainConfig, dataset_root, split_path, ckpt) -> tuple:
    """The run's health probe (None when off or not an ACT) and its curve so far (resumed)."""
    from edgeflow.training.health import HEALTH_CSV, HealthBounds, HealthProbe, read_health_csv

    if train_cfg.health_frames == 0 or not hasattr(getattr(parts.policy, "model", None), "backbone"):
        return None, []
    held: list[int] = []
    if split_path is not None and Path(split_path).is_file():
        held = [e for e in read_json(split_path).get("heldout_episodes", []) if isinstance(e, int)]
    episodes = sorted(held)[: train_cfg.health_frames]
    if len(episodes) < train_cfg.health_frames:  # top up from the train split (still first frames)
        episodes += list(parts.dataset.episodes or [])[: train_cfg.health_frames - len(episodes)]
    if len(episodes) < 2:
        log.warning("training health not checked: fewer than 2 episodes to take first frames from")
        return None, []
    bounds = HealthBounds(
        min_positive_fraction=train_cfg.health_min_positive_fraction,
        min_feature_spread=train_cfg.health_min_feature_spread,
        min_chunk_spread_ratio=train_cfg.health_min_chunk_spread_ratio,
    )
    import random

    import numpy as np
    import torch

    # building the probe must draw from no random stream: a resumed run continues from the restored state
    states = random.getstate(), np.random.get_state()
    with torch.random.fork_rng(devices=[]):
        probe = HealthProbe(parts, dataset_root, episodes, bounds)
    random.setstate(states[0])
    np.random.set_state(states[1])
    log.info(
        "training health: first frames of episodes %s (held-out: %s)",
        probe.episodes,
        sorted(held)[: len(episodes)],
    )
    health = []
    if ckpt is not None and (ckpt / HEALTH_CSV).is_file():
        health = read_health_csv(ckpt / HEALTH_CSV)
    return probe, health


def _check_health(
    probe, step: int, health: list, name: str, train_cfg: TrainConfig, log_metrics
) -> str | None:
    """Run the probe at ``step``, append to ``health``, log; the one-line stop message when the run
    has been blind for ``train.blind_checkpoints`` checkpoints in a row, else None."""
    from edgeflow.training.health import consecutive_blind

    check = probe.check(step)
    health.append(check)
    if log_metrics is not None:
        log_metrics(
            {
                "health.positive_fraction": check.positive_fraction,
                "health.feature_spread": check.feature_spread,
                "health.chunk_spread": check.chunk_spread,
                "health.chunk_spread_ratio": check.chunk_spread_ratio,
                "health.blind": float(check.blind),
            },
            step,
        )
    n = consecutive_blind(health)
    if not check.blind:
        log.info("%s step %d sees: %s", name, step, check.summary())
        return None
    log.warning("%s step %d is BLIND (%s): %s", name, step, ", ".join(check.reasons), check.summary())
    if train_cfg.blind_checkpoints and n >= train_cfg.blind_checkpoints:
        return (
            f"train@{name}: blind at {n} checkpoints in a row (steps {health[-n].step}-{step}: "
            f"{', '.join(check.reasons)}; {check.summary()}); the policy ignores the image — change the recipe "
            f"(policy.{name}.backbone_norm, lr, kl_weight) or set train.blind_checkpoints=0 to go on"
        )
    return None


def write_loss_csv(path: str | os.PathLike[str], history: list[dict[str, float]]) -> None:
    """The loss curve as CSV (``dvc plots`` reads ``step`` and ``loss``)."""
    _write_history(Path(path), history)
