"""Training on several processes with Hugging Face Accelerate (DDP), the way LeRobot's ``lerobot-train`` does.

One training run is ``train.num_processes`` processes (one per GPU; on a CPU, processes over gloo):

- **Launch.** Either someone else starts the ranks (``accelerate launch --num_processes N -m
  edgeflow.training.stages.train act``, or ``srun``/``torchrun`` on a cluster) and ``train.launcher`` is ``none``, or
  ``train.launcher: accelerate`` and the stage relaunches itself under ``accelerate launch`` on this
  machine (:func:`relaunch`). Either way the launch's world size must equal ``train.num_processes``
  (:func:`check_world`): params.yaml, which DVC tracks, says how the policy was trained.
- **Gradients** are averaged over the processes by Accelerate's DDP wrapper; the loss that is logged is
  the mean over processes (what DDP optimizes), reduced every step together with the stop decision of
  ``train.max_wall_s`` so that every rank stops at the same step.
- **Data.** Every rank builds the same episode-aware, seeded permutation (LeRobot's
  ``EpisodeAwareSampler``: a pure function of seed and epoch) and Accelerate's ``BatchSamplerShard``
  deals its consecutive batches out to the ranks, so one optimizer step consumes the same
  ``batch_size x num_processes`` samples a single process with that batch would (:func:`sampler_state`).
- **Outputs.** Only the main process writes checkpoints, the stage's output and MLflow; the other
  ranks' random states travel to it for the checkpoint (:func:`gather_rng_states`), so a resumed run
  continues every rank's stream where it stopped.

torch and accelerate are imported inside functions: importing this module is cheap.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgeflow.core.errors import ConfigError, DataError
from edgeflow.core.optional import require

log = logging.getLogger(__name__)

# Set in the processes a stage started through `accelerate launch` (no second relaunch).
LAUNCHED_ENV = "EDGEFLOW_TRAIN_LAUNCHED"
# Checkpoint file of rank r's random state (r >= 1; rank 0's is LeRobot's own rng_state.safetensors).
RANK_RNG_FILE = "rng_state_rank{rank}.safetensors"


@dataclass(frozen=True)
class World:
    """The processes of one training run, as the launcher's environment describes them."""

    # Processes of the run on all machines.
    size: int = 1
    # This process's global rank (0 = the main process: the only one that writes).
    rank: int = 0
    # This process's rank on its machine (its GPU index).
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(names: tuple[str, ...], default: int) -> int:
    for name in names:
        value = os.environ.get(name, "")
        if value.strip().lstrip("-").isdigit():
            return int(value)
    return default


def launch_world() -> World:
    """The world this process belongs to, from the launcher's environment (torchrun / ``accelerate
    launch`` set ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``; MPI its own names); no torch import."""
    return World(
        size=_env_int(("WORLD_SIZE", "PMI_SIZE", "OMPI_COMM_WORLD_SIZE"), 1),
        rank=_env_int(("RANK", "PMI_RANK", "OMPI_COMM_WORLD_RANK"), 0),
        local_rank=_env_int(("LOCAL_RANK", "MPI_LOCALRANKID", "OMPI_COMM_WORLD_LOCAL_RANK"), 0),
    )


def check_world(num_processes: int, launcher: str, world: World, policy: str) -> None:
    """Fail in one line unless the launch's world size is ``train.num_processes``."""
    if world.size == num_processes:
        return
    if world.size == 1:
        raise ConfigError(
            f"train.num_processes={num_processes} but train@{policy} runs as a single process; set "
            "train.launcher=accelerate (the stage then starts the processes), or start it with "
            f"'accelerate launch --num_processes {num_processes} -m edgeflow.training.stages.train {policy}'"
        )
    raise ConfigError(
        f"train@{policy} was launched with {world.size} processes but train.num_processes={num_processes}; "
        f"set train.num_processes={world.size} (the effective batch and the run's checkpoints depend on it)"
        + (" and train.launcher=none" if launcher != "none" else "")
    )


def needs_relaunch(launcher: str, num_processes: int, world: World) -> bool:
    """Whether this stage process must start the run's processes itself (``train.launcher: accelerate``)."""
    return (
        launcher == "accelerate"
        and num_processes > 1
        and world.size == 1
        and os.environ.get(LAUNCHED_ENV) != "1"
    )


def accelerate_launch_command(
    num_processes: int, device: str, argv: list[str], config_file: Path, threads_per_process: int = 0
) -> list[str]:
    """``accelerate launch`` of the stage script ``argv`` on this machine with ``num_processes`` ranks.

    ``--multi_gpu`` selects Accelerate's torchrun launcher for any device: its ``--cpu`` flag would start
    one process (multi-CPU there means MPI), while the ranks themselves ask for the CPU
    (``Accelerator(cpu=True)``) and then join over gloo.
    """
    cmd = [
        sys.executable,
        "-m",
        "accelerate.commands.launch",
        "--config_file",
        str(config_file),
        "--multi_gpu",
        "--num_processes",
        str(num_processes),
        "--num_machines",
        "1",
        "--main_process_port",
        "0",  # a free port: two trainings (e.g. two DVC queue workers) never collide
        "--mixed_precision",
        "no",
        "--dynamo_backend",
        "no",
    ]
    if threads_per_process:
        cmd += ["--num_cpu_threads_per_process", str(threads_per_process)]
    if device == "cuda":
        cmd += ["--gpu_ids", "all"]
    return [*cmd, *argv]


def _write_launch_config(path: Path, num_processes: int) -> None:
    """An Accelerate config file that says only what params.yaml says: the user's default ``accelerate
    config`` file (mixed precision, DeepSpeed, GPU ids …) must not change a DVC-tracked training."""
    require("accelerate", "multi-process training")
    from accelerate.commands.config.config_args import ClusterConfig
    from accelerate.utils import ComputeEnvironment, DistributedType

    ClusterConfig(
        compute_environment=ComputeEnvironment.LOCAL_MACHINE,
        distributed_type=DistributedType.MULTI_GPU,
        mixed_precision="no",
        use_cpu=False,
        debug=False,
        num_processes=num_processes,
        num_machines=1,
        machine_rank=0,
        gpu_ids="all",
        main_process_port=0,
        rdzv_backend="static",
        same_network=True,
    ).to_yaml_file(str(path))


def relaunch(
    num_processes: int, device: str, argv: list[str], *, threads_per_process: int = 0, policy: str = ""
) -> int:
    """Run the stage script ``argv`` again as ``num_processes`` ranks under ``accelerate launch``;
    returns the launch's exit status. The launch dies with this process (``PR_SET_PDEATHSIG``), so a
    killed stage never leaves ranks training behind it."""
    from edgeflow.training.build import resolve_device

    resolved = resolve_device(device)
    if resolved == "cuda":
        import torch

        visible = torch.cuda.device_count()
        if visible < num_processes:
            raise ConfigError(
                f"train.num_processes={num_processes} but torch sees {visible} CUDA device(s); "
                f"set train.num_processes<={visible} (one process per GPU) or train.device=cpu"
            )
    with tempfile.TemporaryDirectory(prefix="edgeflow-accelerate-") as tmp:
        config = Path(tmp) / "accelerate.yaml"
        _write_launch_config(config, num_processes)
        cmd = accelerate_launch_command(num_processes, resolved, argv, config, threads_per_process)
        env = {**os.environ, LAUNCHED_ENV: "1"}
        log.info(
            "train@%s: starting %d processes on %s with accelerate launch", policy, num_processes, resolved
        )
        proc = subprocess.Popen(cmd, env=env, preexec_fn=_die_with_parent)
        try:
            return proc.wait()
        except BaseException:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=30)
            if proc.poll() is None:
                proc.kill()
            raise


def _die_with_parent() -> None:
    """In a child: get SIGKILL when the parent dies (Linux ``prctl``; elsewhere nothing)."""
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def die_with_launcher() -> None:
    """A rank started by a launcher ends when its launcher process does, however it ended."""
    if launch_world().size > 1 and sys.platform.startswith("linux"):
        _die_with_parent()


def make_accelerator(device: str) -> Any:
    """Accelerate's ``Accelerator`` for ``device`` (``cpu`` or ``cuda``): DDP across the launch's ranks
    (gloo on CPU, NCCL on GPUs), plain single-process placement otherwise."""
    require("accelerate", "training")
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    return Accelerator(
        cpu=device == "cpu",
        mixed_precision="no",
        # Like lerobot-train: the loop steps the scheduler itself, once per optimizer step.
        step_scheduler_with_optimizer=False,
        # Some policies skip parameters in some forward passes (LeRobot sets it too).
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )


def release_accelerator(accelerator: Any, *, finished: bool = True) -> None:
    """End the run's process group, and forget Accelerate's process-wide state (a later run in the
    same process, e.g. a test, may ask for another device).

    After a failure (``finished=False``) no barrier is entered: the other ranks may be inside another
    collective, and the launcher ends them when this rank exits non-zero."""
    import torch.distributed as dist
    from accelerate.state import AcceleratorState, GradientState, PartialState

    if finished and accelerator.num_processes > 1 and dist.is_available() and dist.is_initialized():
        accelerator.wait_for_everyone()
        dist.destroy_process_group()
    with contextlib.suppress(Exception):
        AcceleratorState._reset_state(reset_partial_state=True)
        GradientState._reset_state()
        PartialState._reset_state()


def sampler_state(step: int, num_frames: int, batch_size: int, num_processes: int) -> dict[str, int]:
    """The sampler position after ``step`` optimizer steps (``EpisodeAwareSampler.load_state_dict``).

    Each epoch is ``num_frames // (batch_size * num_processes)`` full steps (the loader drops the
    remainder, which the epoch's shuffle changes): every step, on any number of processes, consumes
    the next ``batch_size * num_processes`` positions of the permutation, so a resumed run continues at
    the exact sample, and N processes see what one process with the N-times batch would.
    """
    per_epoch = steps_per_epoch(num_frames, batch_size, num_processes)
    epoch, into = divmod(step, per_epoch)
    return {"epoch": epoch, "start_index": into * batch_size * num_processes}


def steps_per_epoch(num_frames: int, batch_size: int, num_processes: int) -> int:
    """Optimizer steps per pass over the sampler's frames at the effective batch."""
    effective = batch_size * num_processes
    if num_frames < effective:
        raise DataError(
            f"the train split has {num_frames} usable frames, fewer than one effective batch "
            f"({batch_size} x {num_processes} processes = {effective}); lower policy batch_size or "
            "train.num_processes, or collect more episodes"
        )
    return num_frames // effective


def reseed_rank(seed: int, rank: int) -> None:
    """Give rank ``rank`` (> 0) its own torch/numpy/random streams (dropout, VAE and diffusion noise),
    derived from the run's seed; rank 0 keeps the stream a single process would have."""
    import random

    import numpy as np
    import torch

    derived = int(np.random.SeedSequence([seed, rank]).generate_state(1, dtype=np.uint32)[0])
    random.seed(derived)
    np.random.seed(derived)
    torch.manual_seed(derived)


def gather_rng_states(accelerator: Any) -> dict[int, dict[str, Any]]:
    """Every rank's random state, on the main process (a collective: all ranks call it); ``{}`` with
    one process, where LeRobot's own checkpoint already holds it."""
    if accelerator.num_processes == 1:
        return {}
    from accelerate.utils import gather_object
    from lerobot.utils.random_utils import serialize_rng_state

    states = gather_object([(accelerator.process_index, serialize_rng_state())])
    return {rank: state for rank, state in states if rank != 0}


def save_rank_rng_states(training_state_dir: Path, states: dict[int, dict[str, Any]]) -> None:
    """Write ranks 1..N-1's random states beside LeRobot's ``rng_state.safetensors`` (rank 0's)."""
    from lerobot.utils.utils import flatten_dict
    from safetensors.torch import save_file

    for rank, state in states.items():
        save_file(flatten_dict(state), str(training_state_dir / RANK_RNG_FILE.format(rank=rank)))


def load_rank_rng_state(training_state_dir: Path, rank: int) -> None:
    """Restore rank ``rank``'s random state from a checkpoint (rank 0's is restored by LeRobot)."""
    from lerobot.utils.random_utils import deserialize_rng_state
    from lerobot.utils.utils import unflatten_dict
    from safetensors.torch import load_file

    path = training_state_dir / RANK_RNG_FILE.format(rank=rank)
    if not path.is_file():
        raise DataError(
            f"{path}: missing, so rank {rank}'s random state cannot be restored; the checkpoint was "
            "written by a run with fewer processes — delete the run's checkpoints or set train.resume=false"
        )
    deserialize_rng_state(unflatten_dict(load_file(str(path))))


def reduce_step(accelerator: Any, loss: Any, stop: bool) -> tuple[float, bool]:
    """The step's loss averaged over the processes, and whether any process asked to stop (one
    all-reduce; every rank gets the same answer, so all of them stop at the same step)."""
    if accelerator.num_processes == 1:
        return float(loss.item()), stop
    import torch

    t = torch.stack([loss.detach().float().reshape(()), torch.tensor(float(stop), device=loss.device)]).to(
        accelerator.device
    )
    t = accelerator.reduce(t, reduction="sum")
    return float(t[0]) / accelerator.num_processes, bool(t[1] > 0)


def broadcast_checkpoint(accelerator: Any, ckpt: Path | None) -> Path | None:
    """The main process's choice of checkpoint to resume from, on every rank."""
    if accelerator.num_processes == 1:
        return ckpt
    from accelerate.utils import broadcast_object_list

    box = [str(ckpt) if ckpt is not None else None]
    broadcast_object_list(box, from_process=0)
    return Path(box[0]) if box[0] else None


def broadcast_message(accelerator: Any, message: str | None) -> str | None:
    """The main process's message (a decision such as a stop), on every rank."""
    if accelerator.num_processes == 1:
        return message
    from accelerate.utils import broadcast_object_list

    box = [message]
    broadcast_object_list(box, from_process=0)
    return box[0]


def distributed_summary(accelerator: Any) -> dict[str, Any]:
    """What train.json says about the processes."""
    backend = ""
    with contextlib.suppress(Exception):
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            backend = str(dist.get_backend())
    return {
        "num_processes": accelerator.num_processes,
        "distributed_type": str(accelerator.distributed_type).split(".")[-1],
        "backend": backend,
    }
