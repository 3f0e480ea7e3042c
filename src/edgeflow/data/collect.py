"""The ``collect`` stage: demonstrations → a LeRobotDataset (LeRobot's own format and API).

Simulated default (``task.robot: sim_aloha``): the scripted expert of :mod:`edgeflow.sim.expert`
rolls out episodes in ``collect.workers`` processes, each with its own simulator; the parent
writes the kept episodes, in seed order, with ``LeRobotDataset.create`` / ``add_frame`` /
``save_episode`` / ``finalize``. Real robot (``task.robot: so101_bimanual``): teleoperation through
LeRobot's own classes, see :mod:`edgeflow.data.teleop`.

Outputs (``artifacts/collect/``): ``dataset/`` (the LeRobotDataset root), ``attempts.json`` (every
attempt: seed, success, rewards, kept as which episode), ``metrics.json``, ``manifest.json``.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import logging
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import write_json
from edgeflow.core.config import to_dict
from edgeflow.core.errors import DataError
from edgeflow.core.policy import ACTION_KEY, IMAGE_PREFIX, STATE_KEY
from edgeflow.core.sections import TaskConfig
from edgeflow.data.config import CollectStageConfig
from edgeflow.data.features import dataset_features
from edgeflow.sim.config import RenderConfig
from edgeflow.stage import StageContext, run_stage

log = logging.getLogger(__name__)

STAGE = "collect"
DATASET_DIR = "dataset"
ATTEMPTS_FILE = "attempts.json"


def attempt_seed(base_seed: int, attempt: int) -> int:
    """Seed of the ``attempt``-th expert rollout (independent streams per master seed)."""
    return int(np.random.SeedSequence([base_seed, attempt]).generate_state(1)[0])


@dataclass
class Attempt:
    """What a worker reports about one expert rollout (arrays stay on disk in ``path``)."""

    # Position in the attempt sequence.
    index: int
    # Seed of the object pose.
    seed: int
    # Replay reached the task's success reward.
    success: bool
    # Best reward of the replay and of the end-effector plan.
    reward_max: float
    plan_reward_max: float
    # Frames recorded.
    frames: int
    # Seconds the worker spent on it (wall clock, and CPU time of the worker process and its threads).
    duration_s: float
    cpu_s: float
    # Folder with states.npy, actions.npy, <camera>.npy (None when not kept).
    path: str | None


# -- worker side ---------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(task: TaskConfig, render: RenderConfig, keep_failed: bool, scratch: str) -> None:
    from edgeflow.sim.env import make_sim_env

    _WORKER.update(
        task=task,
        render=render,
        keep_failed=keep_failed,
        scratch=Path(scratch),
        env=make_sim_env(task, render),
    )


def _run_attempt(job: tuple[int, int]) -> Attempt:
    from edgeflow.sim.expert import scripted_episode

    index, seed = job
    t0, c0 = time.perf_counter(), time.process_time()
    ep = scripted_episode(_WORKER["task"], _WORKER["render"], seed, env=_WORKER["env"])
    path = None
    if ep.success or _WORKER["keep_failed"]:
        folder = _WORKER["scratch"] / f"attempt_{index:06d}"
        folder.mkdir()
        np.save(folder / "states.npy", ep.states)
        np.save(folder / "actions.npy", ep.actions)
        for cam, frames in ep.images.items():
            np.save(folder / f"{cam}.npy", frames)
        path = str(folder)
    return Attempt(
        index=index,
        seed=seed,
        success=ep.success,
        reward_max=ep.reward_max,
        plan_reward_max=ep.plan_reward_max,
        frames=ep.frames,
        duration_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        path=path,
    )


def _attempts(
    task: TaskConfig, render: RenderConfig, keep_failed: bool, workers: int, seeds: list[int], scratch: Path
) -> Iterator[Attempt]:
    """Attempts in seed order (results of a pool of ``workers`` simulator processes)."""
    jobs = list(enumerate(seeds))
    init = (task, render, keep_failed, str(scratch))
    if workers == 1:
        _init_worker(*init)
        try:
            for job in jobs:
                yield _run_attempt(job)
        finally:
            _WORKER.pop("env").close()
        return
    # spawn: each worker gets a fresh interpreter and its own EGL context (fork would share GL state).
    # At most workers + 1 attempts are in flight, so finished episodes waiting on disk for the
    # parent's writer stay few (an episode at 3x480x640, 400 frames, is 1.1 GB).
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=init) as pool:
        todo = iter(jobs)
        pending = collections.deque(
            pool.apply_async(_run_attempt, (job,)) for job in itertools.islice(todo, workers + 1)
        )
        while pending:
            result = pending.popleft().get()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append(pool.apply_async(_run_attempt, (nxt,)))
            yield result
        # Leaving the with-block terminates workers still busy on attempts no longer needed.


# -- parent side ---------------------------------------------------------------------------------


def collect_sim(cfg: CollectStageConfig, out_dir: Path) -> dict[str, Any]:
    """Roll out the expert until ``collect.episodes`` are kept; write the LeRobotDataset.

    Returns the metrics (``collect.*``). Raises DataError when too few attempts succeed.
    """
    from tqdm import tqdm

    from edgeflow.core.optional import require
    from edgeflow.sim.env import validate_sim_task

    task, c = cfg.task, cfg.collect
    validate_sim_task(task)  # before anything is written or a worker started
    require("lerobot", "writing the LeRobotDataset")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # SVT-AV1 (LeRobot's default codec) prints a dozen info lines per video; keep its warnings.
    os.environ.setdefault("SVT_LOG", "2")

    seeds = [attempt_seed(cfg.base.seed, i) for i in range(c.max_attempts)]
    features = dataset_features(task, c.use_videos)
    root = out_dir / DATASET_DIR
    # Videos are encoded as frames arrive (LeRobot's streaming encoder), not via temporary PNGs:
    # measured ~1.7x less wall time per episode on this CPU. That encoder drops frames when its
    # queue is full (it is made for live cameras); a queue of a whole episode never fills.
    dataset = LeRobotDataset.create(
        repo_id=f"edgeflow/{task.name}",
        root=root,
        fps=task.record_fps,
        features=features,
        robot_type=task.robot,
        use_videos=c.use_videos,
        streaming_encoding=c.use_videos,
        encoder_queue_maxsize=task.episode_frames + 1,
    )
    records: list[dict[str, Any]] = []
    kept = successes = 0
    t0 = time.perf_counter()
    write_s = 0.0
    scratch = Path(tempfile.mkdtemp(prefix="edgeflow-collect-"))
    bar = tqdm(total=c.episodes, desc=f"collect {task.name}", unit="episode")
    try:
        attempts = _attempts(task, c.render, c.keep_failed, c.workers, seeds, scratch)
        for att in attempts:
            successes += att.success
            rec = {k: v for k, v in att.__dict__.items() if k != "path"}
            rec["episode_index"] = None
            if att.path is not None and kept < c.episodes:
                tw = time.perf_counter()
                _write_episode(dataset, task, Path(att.path))
                write_s += time.perf_counter() - tw
                rec["episode_index"] = kept
                kept += 1
                bar.update(1)
            if att.path is not None:
                shutil.rmtree(att.path, ignore_errors=True)
            records.append(rec)
            bar.set_postfix(attempts=len(records), success=f"{successes / len(records):.0%}")
            if kept >= c.episodes:
                break
        attempts.close()  # stop the workers still busy on attempts no longer needed
        dataset.finalize()
    finally:
        bar.close()
        shutil.rmtree(scratch, ignore_errors=True)
    elapsed = time.perf_counter() - t0
    if kept:  # never publish a dataset the dataset stage would refuse (e.g. frames lost in encoding)
        from edgeflow.data.dataset import validate_dataset

        validate_dataset(root, task)
    write_json(
        out_dir / ATTEMPTS_FILE,
        {"attempts": records, "render": to_dict(c.render), "keep_failed": c.keep_failed},
    )
    if kept < c.episodes:
        raise DataError(
            f"collect: only {kept} of {c.episodes} episodes succeeded in {len(records)} attempts "
            f"(expert success {successes}/{len(records)}); raise collect.max_attempts_per_episode "
            "or set collect.keep_failed=true"
        )
    frames = kept * task.episode_frames
    return {
        "expert_success_rate": successes / len(records),
        "attempts": len(records),
        "episodes": kept,
        "frames": frames,
        "duration_s": elapsed,
        "frames_per_s": frames / elapsed,
        "episodes_per_s": kept / elapsed,
        "s_per_episode": elapsed / kept,
        "write_s": write_s,
        # CPU seconds per episode of the expert (plan + replay + rendering): load-independent cost.
        "expert_cpu_s_per_episode": sum(r["cpu_s"] for r in records) / len(records),
        "image_height_px": task.image_height_px,
        "image_width_px": task.image_width_px,
        "cameras": len(task.cameras),
        "workers": c.workers,
    }


def _write_episode(dataset: Any, task: TaskConfig, folder: Path) -> None:
    states = np.load(folder / "states.npy")
    actions = np.load(folder / "actions.npy")
    images = {cam: np.load(folder / f"{cam}.npy", mmap_mode="r") for cam in task.cameras}
    for f in range(len(actions)):
        frame = {STATE_KEY: states[f], ACTION_KEY: actions[f], "task": task.description}
        for cam, frames in images.items():
            frame[IMAGE_PREFIX + cam] = np.ascontiguousarray(frames[f])
        dataset.add_frame(frame)
    dataset.save_episode()


def collect_stage(cfg: CollectStageConfig, args: argparse.Namespace | None = None) -> Path:
    """DVC stage ``collect``: write ``artifacts/collect/`` atomically and record the MLflow run."""

    def body(cfg: CollectStageConfig, ctx: StageContext) -> None:
        ctx.tracker.set_tags({"task": cfg.task.name, "robot": cfg.task.robot, "profile": cfg.base.profile})
        if cfg.task.robot == "sim_aloha":
            metrics = collect_sim(cfg, ctx.out_dir)
        else:
            from edgeflow.data.teleop import collect_teleop

            metrics = collect_teleop(cfg, ctx.out_dir)
        ctx.tracker.log_metrics({STAGE: metrics})
        r = cfg.collect.render
        ctx.tracker.set_tags(
            {
                "render.shadows": str(r.shadows),
                "render.multisample": str(r.multisample),
                "render.shadow_size_px": str(r.shadow_size_px),
            }
        )
        log.info(
            "collect: %d episodes, expert success %.0f%%, %.1f frames/s",
            metrics["episodes"],
            100 * metrics.get("expert_success_rate", 1.0),
            metrics["frames_per_s"],
        )

    return run_stage(STAGE, cfg, body, out_dir=cfg.paths.stage_dir(STAGE), experiment=cfg.base.experiment)
