"""train@<policy> on several processes: Hugging Face Accelerate's DDP over gloo, on this CPU.

Real processes through the real stage script and the real ``accelerate launch``; the dataset is the
session's synthetic LeRobotDataset (2 train episodes x 30 frames, 32x32, one camera).

What is asserted, and why the tolerances are what they are:

- **1 process vs 2 at the same global batch** (4 = 4 x 1 = 2 x 2): the loss curves agree to a relative
  5e-2 after step 1, equal to float rounding at step 1. The model is made deterministic for this
  comparison (dropout 0, no VAE): with random draws the two runs draw different masks and noise (rank
  1 has its own stream), and the curves could only agree in distribution. And the chunk is one step
  long: LeRobot's ACT loss is the L1 error summed over the valid (unpadded) chunk entries divided by
  their count, so with chunks that run past an episode's end, two shards with different padding are
  averaged by DDP with equal weights while one process weights every valid entry alike (measured
  2026-12-15 on this dataset: 2.15 % apart at step 1, chunk 10, on the same four samples and weights).
  With no padding the mean of two shard means is the mean of the batch. What is left is float
  summation order, then DDP's average of two gradients.
- **kill -9 of a 2-process run, then a rerun**: the resumed run ends with the same weights as the
  uninterrupted one, bit for bit, with dropout and the VAE on (every rank's random state, the
  optimizer, the scheduler and the sampler position are restored), across an epoch boundary.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from edgeflow.training.distributed import (
    World,
    accelerate_launch_command,
    check_world,
    needs_relaunch,
    sampler_state,
    steps_per_epoch,
)
from tests.conftest import REPO, VENV_BIN

STAGE_MODULE = "edgeflow.training.stages.train"


# ---------------------------------------------------------------- sampler sharding (no processes)


def _episode_sampler(seed: int = 5):
    from lerobot.datasets.sampler import EpisodeAwareSampler

    # Three episodes of 10, 9 and 11 frames; the last 2 frames of each are never sampled.
    return EpisodeAwareSampler([0, 10, 19], [10, 19, 30], drop_n_last_frames=2, shuffle=True, seed=seed)


def _batches(batch_sampler, n: int) -> list[list[int]]:
    out: list[list[int]] = []
    while len(out) < n:
        out.extend(list(b) for b in batch_sampler)
    return out[:n]


def test_two_shards_deal_out_exactly_the_single_process_batches_and_stay_episode_aware():
    from accelerate.data_loader import BatchSamplerShard
    from torch.utils.data import BatchSampler

    single = _batches(BatchSampler(_episode_sampler(), 4, drop_last=True), 12)  # 2 epochs of 6 steps
    shards = [
        _batches(BatchSamplerShard(BatchSampler(_episode_sampler(), 2, drop_last=True), 2, rank), 12)
        for rank in (0, 1)
    ]
    # Step k: rank 0's batch then rank 1's is the single process's batch of 4, in order.
    assert [a + b for a, b in zip(*shards, strict=True)] == single
    assert all(not set(a) & set(b) for a, b in zip(*shards, strict=True))
    never = {8, 9, 17, 18, 28, 29}  # the dropped last frames of each episode
    assert not never & {i for b in single for i in b}
    assert steps_per_epoch(len(_episode_sampler()), 2, 2) == 6  # 24 usable frames // 4
    assert single[:6] != single[6:], "each epoch has its own permutation"


def test_resumed_sampler_continues_the_exact_order_across_an_epoch_boundary():
    import torch
    from torch.utils.data import DataLoader

    from edgeflow.training.distributed import make_accelerator, release_accelerator

    data = list(range(30))

    def loader_order(resume_step: int, steps: int) -> list[list[int]]:
        sampler = _episode_sampler()
        sampler.load_state_dict(sampler_state(resume_step, len(sampler), 4, 1))
        acc = make_accelerator("cpu")
        try:
            dl = acc.prepare(DataLoader(data, batch_size=4, sampler=sampler, drop_last=True))
            dl.set_epoch(sampler.state_dict()["epoch"])  # what the training loop does after prepare
            out: list[list[int]] = []
            while len(out) < steps:
                out.extend(b.tolist() for b in dl)
            return out[:steps]
        finally:
            release_accelerator(acc)

    whole = loader_order(0, 14)
    assert loader_order(8, 6) == whole[8:14]  # resumed in epoch 1 (6 steps per epoch)
    assert isinstance(whole[0][0], int) and torch.is_tensor(torch.tensor(whole))


def test_world_size_must_match_train_num_processes_in_one_line():
    from edgeflow.core.errors import ConfigError

    check_world(2, "none", World(size=2, rank=1), "act")
    with pytest.raises(ConfigError) as one:
        check_world(2, "none", World(), "act")
    msg = str(one.value)
    assert "train.launcher=accelerate" in msg and "accelerate launch --num_processes 2" in msg
    assert "\n" not in msg
    with pytest.raises(ConfigError, match=r"launched with 4 processes but train.num_processes=2; set train"):
        check_world(2, "accelerate", World(size=4), "act")
    assert needs_relaunch("accelerate", 2, World())
    assert not needs_relaunch("accelerate", 1, World())  # one process: no launcher needed
    assert not needs_relaunch("accelerate", 2, World(size=2))  # already a rank
    assert not needs_relaunch("none", 2, World())
    cmd = accelerate_launch_command(
        3, "cpu", ["-m", "edgeflow.training.stages.train", "act"], Path("/tmp/a.yaml")
    )
    assert cmd[1:3] == ["-m", "accelerate.commands.launch"] and cmd[-3:] == [
        "-m",
        "edgeflow.training.stages.train",
        "act",
    ]
    assert cmd[cmd.index("--num_processes") + 1] == "3" and "--cpu" not in cmd


def test_train_config_validates_the_scaling_keys():
    from edgeflow.training.config import TrainConfig

    assert TrainConfig(num_processes=4, lr_scaling="linear").lr_scale == 4.0
    assert TrainConfig(num_processes=4, lr_scaling="sqrt").lr_scale == 2.0
    assert TrainConfig(num_processes=4).lr_scale == 1.0
    assert TrainConfig(num_processes=4).effective_batch_size(8) == 32
    with pytest.raises(ValueError, match="lr_scaling='cubic' is not valid; valid: none, linear, sqrt"):
        TrainConfig(lr_scaling="cubic")
    with pytest.raises(ValueError, match="launcher='slurm' is not valid; valid: none, accelerate"):
        TrainConfig(launcher="slurm")
    with pytest.raises(ValueError, match="num_processes must be > 0"):
        TrainConfig(num_processes=0)


# ---------------------------------------------------------------- real processes


def _project(smoke_project: Path, root: Path, *, policy: dict, train: dict) -> Path:
    """A params file whose artifacts folder is ``root``; collect/ and dataset/ link to the session's."""
    art = root / "artifacts"
    art.mkdir(parents=True)
    for name in ("collect", "dataset"):
        (art / name).symlink_to(smoke_project / "artifacts" / name, target_is_directory=True)
    params = yaml.safe_load((smoke_project / "params.yaml").read_text())
    params["paths"] = {**params["paths"], "artifacts": str(art)}
    params["policy"]["act"] = {**params["policy"]["act"], **policy}
    params["train"] = {
        **params["train"],
        "checkpoints_dir": str(root / "ckpt"),
        "torch_threads": 1,
        "device": "cpu",
        **train,
    }
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def _stage(params: Path, **kw) -> subprocess.Popen | subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PATH": f"{VENV_BIN}:{os.environ.get('PATH', '')}",
        "PYTHONPATH": str(REPO / "src"),
        "OMP_NUM_THREADS": "1",
    }
    argv = [sys.executable, "-m", STAGE_MODULE, "act", "--params", str(params)]
    if kw.pop("popen", False):
        return subprocess.Popen(
            argv,
            cwd=params.parent,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return subprocess.run(argv, cwd=params.parent, env=env, capture_output=True, text=True, timeout=2400)


def _ok(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-4000:]


def _out(params: Path) -> Path:
    return params.parent / "artifacts" / "train" / "act"


# One-step chunks: no padded entries, so the loss of the batch is the mean of its shards' losses (above).
DETERMINISTIC = {
    "chunk_size": 1,
    "n_action_steps": 1,
    "dropout": 0.0,
    "use_vae": False,
    "steps": 6,
    "lr": 1e-3,
    "lr_backbone": 1e-3,
    # BatchNorm's batch statistics differ per shard (README: ACT's backbone_norm=batch under DDP)
    "backbone_norm": "frozen",
}


@pytest.mark.slow
def test_two_processes_give_the_single_process_loss_curve_at_the_same_global_batch(
    smoke_project: Path, tmp_path: Path
):
    from edgeflow.training.loop import read_history

    one = _project(
        smoke_project,
        tmp_path / "one",
        policy={**DETERMINISTIC, "batch_size": 4},
        train={"log_every_steps": 1, "checkpoint_every_steps": 3},
    )
    two = _project(
        smoke_project,
        tmp_path / "two",
        policy={**DETERMINISTIC, "batch_size": 2},
        train={
            "log_every_steps": 1,
            "checkpoint_every_steps": 3,
            "launcher": "accelerate",
            "num_processes": 2,
        },
    )
    _ok(_stage(one))
    started = time.monotonic()
    proc = _stage(two)
    _ok(proc)
    took = time.monotonic() - started

    a, b = read_history(_out(one) / "loss.csv"), read_history(_out(two) / "loss.csv")
    assert [r["step"] for r in a] == [r["step"] for r in b] == list(range(1, 7))
    rels = [abs(x["loss"] - y["loss"]) / abs(x["loss"]) for x, y in zip(a, b, strict=True)]
    # Step 1 is the same forward pass on the same 4 samples (the shards make up the single process's
    # batch): equal to float rounding. Later steps differ by the gloo all-reduce's summation order, which
    # Adam's per-element normalisation amplifies for near-zero gradients (measured: up to 2.2 % by step 6);
    # unsynchronised or wrongly sharded ranks differ by far more from step 1 on.
    assert rels[0] < 1e-5, f"step 1 differs by {rels[0]:.2e}: the two shards are not the single batch"
    assert max(rels) < 0.05, f"loss curves differ by up to {max(rels):.2e} (relative): {rels}"
    # The curve must move for the comparison to mean anything (measured: 0.861 -> 0.808 in 6 steps).
    assert a[0]["loss"] > 1.04 * a[-1]["loss"], f"the loss did not move: {a[0]['loss']} -> {a[-1]['loss']}"

    info = json.loads((_out(two) / "train.json").read_text())
    assert info["num_processes"] == 2 and info["launcher"] == "accelerate"
    assert info["batch_size_per_process"] == 2 and info["effective_batch_size"] == 4
    assert info["distributed_type"] == "MULTI_CPU" and info["backend"] == "gloo"
    assert info["lr_scaling"] == "none" and info["lr_scale"] == 1.0 and info["lr"] == pytest.approx(1e-3)
    single = json.loads((_out(one) / "train.json").read_text())
    assert single["num_processes"] == 1 and single["effective_batch_size"] == 4

    # Only the main process wrote: one output folder (no rank's leftovers), one checkpoint run holding
    # rank 1's random state beside LeRobot's rank-0 file.
    assert sorted(p.name for p in _out(two).parent.iterdir()) == ["act"]
    runs = list((tmp_path / "two" / "ckpt" / "act").iterdir())
    assert len(runs) == 1
    state = runs[0] / "000000006" / "training_state"
    assert (state / "rng_state.safetensors").is_file() and (state / "rng_state_rank1.safetensors").is_file()
    assert json.loads((state / "training_step.json").read_text())["num_processes"] == 2
    print(f"2-process stage: {took:.1f} s; loss curves agree to {max(rels):.2e} relative")


def _wait_for_checkpoint(run_root: Path, at_least: int, proc: subprocess.Popen, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        for last in run_root.glob("*/last.json"):
            try:
                step = json.loads(last.read_text())["step"]
            except (ValueError, OSError):
                continue
            if step >= at_least:
                return step
        time.sleep(0.02)
    out = proc.stdout.read().decode() if proc.poll() is not None else ""
    raise AssertionError(f"no checkpoint at step >= {at_least} while the run was alive: {out[-3000:]}")


def _kill_tree(proc: subprocess.Popen) -> int:
    """SIGKILL the stage, accelerate launch and every rank at once (a machine that goes away)."""
    import psutil

    procs = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    for p in procs:
        p.send_signal(signal.SIGKILL)
    proc.wait()
    psutil.wait_procs(procs, timeout=10)
    return len(procs)


@pytest.mark.slow
def test_killed_two_process_run_resumes_to_the_uninterrupted_weights(smoke_project: Path, tmp_path: Path):
    from safetensors.torch import load_file

    # Dropout and the VAE on (the smoke ACT): every rank draws random numbers each step. 7 steps per
    # epoch (60 frames // (4 x 2)); the kill comes after the step-8 checkpoint, in the second epoch.
    policy = {"steps": 14, "batch_size": 4}
    train = {"log_every_steps": 2, "checkpoint_every_steps": 2, "launcher": "accelerate", "num_processes": 2}
    whole = _project(smoke_project, tmp_path / "whole", policy=policy, train=train)
    cut = _project(smoke_project, tmp_path / "cut", policy=policy, train=train)
    _ok(_stage(whole))

    proc = _stage(cut, popen=True)
    killed_at = _wait_for_checkpoint(tmp_path / "cut" / "ckpt" / "act", 8, proc, timeout_s=1800)
    n = _kill_tree(proc)
    assert n >= 4, "the stage, accelerate launch and two ranks"
    assert 8 <= killed_at < 14
    assert not (_out(cut) / "train.json").exists()

    _ok(_stage(cut))
    info = json.loads((_out(cut) / "train.json").read_text())
    assert info["steps"] == 14 and info["resumed_from_step"] >= killed_at and info["num_processes"] == 2

    a = load_file(str(_out(whole) / "pretrained_model" / "model.safetensors"))
    b = load_file(str(_out(cut) / "pretrained_model" / "model.safetensors"))
    assert a.keys() == b.keys()
    worst = max(float((a[k].float() - b[k].float()).abs().max()) for k in a)
    assert worst == 0.0, f"resumed 2-process weights differ from the uninterrupted run by up to {worst}"
    la = (_out(whole) / "loss.csv").read_text().splitlines()
    lb = (_out(cut) / "loss.csv").read_text().splitlines()
    # Same losses at every logged step (throughput columns differ).
    assert [r.split(",")[:2] for r in la] == [r.split(",")[:2] for r in lb]
