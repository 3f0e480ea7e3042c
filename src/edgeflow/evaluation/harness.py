"""Closed-loop evaluation of any :class:`~edgeflow.core.policy.ChunkPolicy` in the simulator.

For each seed: reset the sim to gym-aloha's initial condition for that seed, query the policy for a
chunk, execute ``n_action_steps`` of it (then query again), until the task's success criterion is
met (``info["is_success"]``: the episode reached gym-aloha's max reward) or the episode's length
runs out. Per episode: seed, success, return, max reward, steps, inference count and latency.
Aggregate: success rate with a Wilson 95 % interval.

The episodes run on the control loop itself (:class:`edgeflow.control.loop.ControlLoop`, driving the
sim as the eval stage's :class:`~edgeflow.control.robots.sim.SimRobot`), in lockstep: a simulated
clock on which inference takes no time, so every chunk is used in the tick that asked for it and
the world waits for every inference (LeRobot's synchronous ``select_action``; optionally with its
temporal ensembling). No safety filter applies: checkpoint selection judges the policy's own
actions, bit for bit what it returned (the eval stage runs the same loop in real time, with the
deployment's filter). A fault the real-time loop would stop on (a chunk of the wrong shape, NaN or
Inf in it) raises here, as does the policy's own exception.

Policies come from a *factory* (a picklable zero-argument callable, e.g.
``functools.partial(load_torch_policy, dir)`` or ``partial(load_engine_policy, folder)``), so worker
processes build their own; with ``workers > 1`` episodes run in a spawn-started process pool (one
sim + one policy per worker, the CPU's threads split between them). Policies that need every
observation (Diffusion Policy's history) expose ``observe(obs)``; it is called on each step the
policy is not queried.

Device-safe: numpy only at import (no torch, lerobot, mlflow); MuJoCo when an env is built.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.control.loop import FAULT_REASONS, ControlLoop
from edgeflow.control.robots.sim import SimRobot
from edgeflow.core.errors import ConfigError
from edgeflow.core.policy import ChunkPolicy
from edgeflow.core.sections import TaskConfig
from edgeflow.core.stats import wilson_interval
from edgeflow.core.video import write_video
from edgeflow.sim.config import RenderConfig

log = logging.getLogger(__name__)

PolicyFactory = Callable[[], ChunkPolicy]


@dataclass(frozen=True)
class EpisodeRecord:
    """One closed-loop episode."""

    # Seed of the initial condition (gym-aloha's object pose sampler).
    seed: int
    # Whether the task's success criterion was met.
    success: bool
    # Sum of the per-step rewards.
    episode_return: float
    # Highest reward reached (gym-aloha: 4 = success).
    max_reward: float
    # Control steps executed.
    steps: int
    # Policy queries (chunks predicted).
    inferences: int
    # Mean wall time of one policy query in milliseconds.
    inference_mean_ms: float
    # Wall time of the whole episode in seconds.
    wall_s: float
    # Video of the episode (relative to the video folder), "" when none was recorded.
    video: str = ""


@dataclass
class EvalResult:
    """All episodes of an evaluation and their aggregate."""

    episodes: list[EpisodeRecord]
    # Actions executed per chunk.
    n_action_steps: int
    # Wall time of the whole evaluation in seconds.
    wall_s: float
    # Worker processes used (1 = in process).
    workers: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return self.successes / self.n_episodes if self.episodes else 0.0

    @property
    def success_ci95(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n_episodes)

    @property
    def episodes_per_s(self) -> float:
        return self.n_episodes / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        """JSON-able aggregate (no per-episode rows)."""
        low, high = self.success_ci95
        return {
            "n_episodes": self.n_episodes,
            "successes": self.successes,
            "success_rate": self.success_rate,
            "success_ci95_low": low,
            "success_ci95_high": high,
            "mean_return": float(np.mean([e.episode_return for e in self.episodes]))
            if self.episodes
            else 0.0,
            "mean_steps": float(np.mean([e.steps for e in self.episodes])) if self.episodes else 0.0,
            "inference_mean_ms": float(np.mean([e.inference_mean_ms for e in self.episodes]))
            if self.episodes
            else 0.0,
            "n_action_steps": self.n_action_steps,
            "wall_s": self.wall_s,
            "episodes_per_s": self.episodes_per_s,
            "workers": self.workers,
            "seeds": [e.seed for e in self.episodes],
        }

    def to_dict(self) -> dict[str, Any]:
        return {**self.summary(), "episodes": [asdict(e) for e in self.episodes], **self.extra}


def _executed_steps(
    policy: ChunkPolicy, n_action_steps: int | None, temporal_ensemble_coeff: float | None = None
) -> int:
    if temporal_ensemble_coeff is not None and n_action_steps != 1:
        raise ConfigError(
            f"temporal_ensemble_coeff needs n_action_steps=1 (inference every step), got {n_action_steps}"
        )
    n = (
        n_action_steps
        if n_action_steps is not None
        else int(getattr(policy, "n_action_steps", policy.chunk_size))
    )
    if not 1 <= n <= policy.chunk_size:
        raise ConfigError(f"n_action_steps={n} must be in 1..{policy.chunk_size} (the policy's chunk size)")
    return n


def run_episode(
    env: Any,
    policy: ChunkPolicy,
    seed: int,
    n_action_steps: int | None = None,
    video_path: str | os.PathLike[str] | None = None,
    video_fps: int = 10,
    *,
    temporal_ensemble_coeff: float | None = None,
) -> EpisodeRecord:
    """One closed-loop episode of ``policy`` in ``env`` (a :class:`edgeflow.sim.SimEnv`) from ``seed``.

    ``temporal_ensemble_coeff``: ACT's temporal ensembling (infer every step, average the
    overlapping chunks; needs ``n_action_steps=1``), None: LeRobot's action queue.
    """
    n_exec = _executed_steps(policy, n_action_steps, temporal_ensemble_coeff)
    if int(policy.action_dim) != env.action_dim:
        raise ValueError(f"the policy acts on {policy.action_dim} joints, the simulator on {env.action_dim}")
    t0 = time.perf_counter()
    task = env.task
    robot = SimRobot(task, record_camera=sorted(task.cameras), env=env)
    robot.recording = bool(video_path)
    with ControlLoop.lockstep(
        policy,
        rate_hz=task.record_fps,
        n_action_steps=n_exec,
        temporal_ensemble_coeff=temporal_ensemble_coeff,
    ) as loop:
        res = loop.run_episode(robot, max_steps=env.max_steps, seed=seed)
        compute_s = list(loop.worker.compute_s)
    if res.stop_reason == "interrupted":
        raise KeyboardInterrupt
    if res.stop_reason in FAULT_REASONS:
        raise ValueError(f"episode of seed {seed} stopped: {res.stop_reason}: {res.detail}")
    ret = 0.0
    for r in robot.rewards:  # one addition per step, in order (Python 3.12's sum() would compensate)
        ret += r
    video = ""
    if video_path:
        write_video(video_path, robot.frames, video_fps)
        video = Path(video_path).name
    return EpisodeRecord(
        seed=int(seed),
        success=res.success,
        episode_return=ret,
        max_reward=max([0.0, *robot.rewards]),
        steps=res.n_steps,
        inferences=len(compute_s),
        inference_mean_ms=1000 * sum(compute_s) / max(1, len(compute_s)),
        wall_s=time.perf_counter() - t0,
        video=video,
    )


# -- worker processes -------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_init(factory: PolicyFactory, task: TaskConfig, render: RenderConfig, threads: int) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    from edgeflow.sim import make_sim_env

    _WORKER["policy"] = factory()
    if "torch" in sys.modules:  # a PyTorch policy: share the cores between the workers
        sys.modules["torch"].set_num_threads(threads)
    _WORKER["env"] = make_sim_env(task, render)


def _worker_episode(
    seed: int,
    n_action_steps: int | None,
    video_path: str | None,
    video_fps: int,
    temporal_ensemble_coeff: float | None = None,
) -> tuple[EpisodeRecord, int]:
    policy = _WORKER["policy"]
    n_exec = _executed_steps(policy, n_action_steps, temporal_ensemble_coeff)
    record = run_episode(
        _WORKER["env"],
        policy,
        seed,
        n_exec,
        video_path,
        video_fps,
        temporal_ensemble_coeff=temporal_ensemble_coeff,
    )
    return record, n_exec


def evaluate_policy(
    policy_factory: PolicyFactory,
    task: TaskConfig,
    render: RenderConfig | None,
    seeds: Sequence[int],
    *,
    n_action_steps: int | None = None,
    workers: int = 1,
    video_dir: str | os.PathLike[str] | None = None,
    n_videos: int = 0,
    progress: bool = True,
    temporal_ensemble_coeff: float | None = None,
) -> EvalResult:
    """Run ``len(seeds)`` closed-loop episodes and aggregate them.

    Args:
        policy_factory: zero-argument callable returning a ChunkPolicy (picklable when workers > 1).
        task: the task section (sim task, cameras, image size, rates, episode length).
        render: the simulator's render quality (match what the dataset was recorded with).
        seeds: one episode per seed, in this order in the result.
        n_action_steps: actions executed per chunk; None = the policy's own ``n_action_steps``
            (or its whole chunk).
        workers: episodes in parallel, each worker with its own sim and policy (1 = in process).
        video_dir: where episode videos go (``episode_<seed>.mp4``).
        n_videos: record the first this many episodes.
        progress: tqdm bar over episodes.
        temporal_ensemble_coeff: ACT's temporal ensembling (needs ``n_action_steps=1``); None: the
            action queue. Recorded in the result's extra fields when set.
    """
    from tqdm import tqdm

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("evaluation needs at least one seed")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    render = render or RenderConfig()
    fps = task.record_fps
    videos = (
        {s: str(Path(video_dir) / f"episode_{s}.mp4") for s in seeds[:n_videos]}
        if video_dir and n_videos
        else {}
    )
    workers = min(workers, len(seeds))
    t0 = time.perf_counter()
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(seeds), desc="eval", unit="episode", disable=not progress, dynamic_ncols=True)
    try:
        if workers == 1:
            from edgeflow.sim import make_sim_env

            policy = policy_factory()
            n_exec = _executed_steps(policy, n_action_steps, temporal_ensemble_coeff)
            with make_sim_env(task, render) as env:
                for s in seeds:
                    records.append(
                        run_episode(
                            env,
                            policy,
                            s,
                            n_exec,
                            videos.get(s),
                            fps,
                            temporal_ensemble_coeff=temporal_ensemble_coeff,
                        )
                    )
                    bar.update(1)
                    bar.set_postfix(
                        success=f"{sum(r.success for r in records)}/{len(records)}", refresh=False
                    )
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=get_context("spawn"),
                initializer=_worker_init,
                initargs=(policy_factory, task, render, threads),
            ) as pool:
                futures = [
                    pool.submit(
                        _worker_episode, s, n_action_steps, videos.get(s), fps, temporal_ensemble_coeff
                    )
                    for s in seeds
                ]
                for f in futures:
                    record, n_exec = f.result()
                    records.append(record)
                    bar.update(1)
    finally:
        bar.close()
    result = EvalResult(
        episodes=records, n_action_steps=n_exec, wall_s=time.perf_counter() - t0, workers=workers
    )
    if temporal_ensemble_coeff is not None:
        result.extra["temporal_ensemble_coeff"] = temporal_ensemble_coeff
    low, high = result.success_ci95
    log.info(
        "evaluated %d episodes: success %d/%d (%.0f %%, 95 %% CI %.0f–%.0f %%), %.2f episodes/s",
        result.n_episodes,
        result.successes,
        result.n_episodes,
        100 * result.success_rate,
        100 * low,
        100 * high,
        result.episodes_per_s,
    )
    return result
