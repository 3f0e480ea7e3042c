"""LeRobot as a client: a checkpoint edgeflow trained, evaluated by LeRobot's own code on gym-aloha's env.

Loads ``artifacts/train/<policy>/pretrained_model`` with LeRobot's own policy class and processors
(``get_policy_class(...).from_pretrained``, ``make_pre_post_processors``) and runs LeRobot's own
``lerobot.scripts.lerobot_eval.eval_policy`` (its rollout, batching, seeding and success accounting)
on gym-aloha's own ``AlohaTransferCube-v0`` env (its physics, initial-state sampler and reward),
built the way LeRobot's ``AlohaEnv`` config builds it. One thing differs, and it is what the policy
was trained on: gym-aloha's task always renders its observation at 480x640 with shadows and
multisampling, so an observation wrapper replaces the ``top`` image with one rendered by the same
physics at the task's size and the dataset's render quality (``eval.render``: no shadows, no
multisampling). With ``--first-seed`` equal to ``eval.first_seed`` the episodes start from the same
initial states as the ``eval`` stage's trials (both seed gym-aloha's ``sample_box_pose``).

``python -m edgeflow.control.lerobot_eval --checkpoint artifacts/train/act/pretrained_model
--episodes 50 --first-seed 100000 --out results/reference/lerobot_eval.json``
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from edgeflow.core.errors import ConfigError, EdgeflowError
from edgeflow.core.sections import TaskConfig
from edgeflow.sim.config import RenderConfig

log = logging.getLogger(__name__)


def _trained_view_wrapper(env: Any, camera: str, height_px: int, width_px: int, render: RenderConfig) -> Any:
    """gym-aloha env → the same env whose ``pixels/<camera>`` is rendered at the trained size and quality."""
    import gymnasium as gym
    import numpy as np

    class TrainedView(gym.ObservationWrapper):
        def __init__(self, env: Any) -> None:
            super().__init__(env)
            physics = env.unwrapped._env.physics
            # Set before the first render: dm_control makes its GL context (and MSAA buffers) lazily.
            physics.model.vis.quality.offsamples = render.offscreen_samples
            physics.model.vis.quality.shadowsize = render.shadow_size_px
            if not render.shadows:
                physics.model.light_castshadow[:] = 0
            self._physics = physics
            space = copy.deepcopy(env.observation_space)
            space["pixels"][camera] = gym.spaces.Box(0, 255, (height_px, width_px, 3), dtype=np.uint8)
            self.observation_space = space

        def observation(self, observation: dict) -> dict:
            observation["pixels"][camera] = self._physics.render(
                height=height_px, width=width_px, camera_id=camera
            )
            return observation

    return TrainedView(env)


def make_vector_env(task: TaskConfig, render: RenderConfig, n_envs: int = 1) -> Any:
    """gym-aloha's env as LeRobot's ``AlohaEnv`` config builds it (SyncVectorEnv, same-step autoreset),
    each env wrapped by the trained-view renderer."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode
    from lerobot.envs.configs import AlohaEnv

    if task.robot != "sim_aloha" or task.cameras != ["top"]:
        raise ConfigError(
            "the LeRobot client check runs gym-aloha's env, whose observation is the top camera: "
            f"needs a sim task with cameras [top], got robot={task.robot} cameras={task.cameras}"
        )
    env_cfg = AlohaEnv(
        task=task.env_id.split("/")[-1],
        episode_length=task.episode_frames,
        observation_height=task.image_height_px,
        observation_width=task.image_width_px,
    )
    import gym_aloha  # noqa: F401  (registers the gym ids)

    def make_one() -> Any:
        env = gym.make(
            env_cfg.gym_id,
            disable_env_checker=env_cfg.disable_env_checker,
            **env_cfg.gym_kwargs,
            observation_width=task.image_width_px,
            observation_height=task.image_height_px,
        )
        return _trained_view_wrapper(env, "top", task.image_height_px, task.image_width_px, render)

    return env_cfg, gym.vector.SyncVectorEnv(
        [make_one for _ in range(n_envs)], autoreset_mode=AutoresetMode.SAME_STEP
    )


def lerobot_evaluate(
    checkpoint: str | Path, task: TaskConfig, render: RenderConfig, episodes: int, first_seed: int
) -> dict[str, Any]:
    """Run LeRobot's ``eval_policy`` on ``episodes`` seeds from ``first_seed``; per-episode results."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    from edgeflow.core.stats import wilson_interval

    path = Path(checkpoint)
    if not (path / "config.json").is_file():
        raise ConfigError(f"{path}: not a LeRobot pretrained_model folder (no config.json); run train first")
    cfg = PreTrainedConfig.from_pretrained(str(path))
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(str(path), config=cfg)
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    env_cfg, env = make_vector_env(task, render)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
    started = time.perf_counter()
    try:
        with torch.no_grad():
            info = eval_policy(
                env, policy, env_pre, env_post, pre, post, n_episodes=episodes, start_seed=first_seed
            )
    finally:
        env.close()
    per = info["per_episode"]
    successes = [bool(e["success"]) for e in per]
    k, n = sum(successes), len(successes)
    lo, hi = wilson_interval(k, n)
    return {
        "checkpoint": str(path),
        "policy_type": cfg.type,
        "n_action_steps": getattr(cfg, "n_action_steps", None),
        "temporal_ensemble_coeff": getattr(cfg, "temporal_ensemble_coeff", None),
        "env": f"{task.env_id} (gym-aloha's env built as LeRobot's AlohaEnv config does; top camera "
        f"re-rendered at {task.image_height_px}x{task.image_width_px}, shadows={render.shadows}, "
        f"multisample={render.multisample})",
        "evaluator": "lerobot.scripts.lerobot_eval.eval_policy",
        "seeds": [e.get("seed") for e in per],
        "first_seed": first_seed,
        "episodes": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "ci95_low": lo,
        "ci95_high": hi,
        "per_episode": [
            {"seed": e.get("seed"), "success": bool(e["success"]), "max_reward": float(e["max_reward"])}
            for e in per
        ],
        "wall_s": time.perf_counter() - started,
    }


def main(argv: list[str] | None = None) -> int:
    from edgeflow.control.trials import EvalStageConfig
    from edgeflow.core.config import load_stage_config
    from edgeflow.core.logging import setup_logging

    p = argparse.ArgumentParser(
        prog="python -m edgeflow.control.lerobot_eval", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "--checkpoint", default="artifacts/train/act/pretrained_model", help="pretrained_model folder"
    )
    p.add_argument("--params", default="params.yaml", help="task and eval.render come from here")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=None, help="default: eval.first_seed (paired with eval)")
    p.add_argument("--out", required=True, help="JSON result")
    a = p.parse_args(argv)
    setup_logging()
    try:
        cfg = load_stage_config(EvalStageConfig, a.params)
        first = cfg.eval.first_seed if a.first_seed is None else a.first_seed
        res = lerobot_evaluate(a.checkpoint, cfg.task, cfg.eval.render, a.episodes, first)
    except EdgeflowError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(
        f"LeRobot eval_policy: {res['successes']}/{res['episodes']} "
        f"[{res['ci95_low']:.2f}, {res['ci95_high']:.2f}] -> {out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
