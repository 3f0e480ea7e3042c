"""The closed-loop harness on the real simulator, with ChunkPolicies that need no torch."""

from __future__ import annotations

import functools
import subprocess
import sys

import numpy as np
import pytest

from edgeflow.core.errors import ConfigError
from edgeflow.core.sections import TaskConfig
from edgeflow.core.stats import wilson_interval
from edgeflow.evaluation import evaluate_policy
from edgeflow.sim.config import RenderConfig
from tests.conftest import sim_task_config


def _task(**kw) -> TaskConfig:
    return sim_task_config(
        **{"cameras": ["top"], "image_height_px": 32, "image_width_px": 48, "episode_length_s": 0.4, **kw}
    )


class HoldPolicy:
    """Holds the current joint state for a whole chunk; counts its queries."""

    chunk_size = 8
    action_dim = 14
    n_action_steps = 5

    def __init__(self) -> None:
        self.queries = 0
        self.observed = 0

    def reset(self) -> None:
        self.queries = self.observed = 0

    def predict_chunk(self, obs):
        self.queries += 1
        return np.tile(obs["observation.state"], (self.chunk_size, 1)).astype(np.float32)

    def observe(self, obs) -> None:
        self.observed += 1


class ReplayPolicy:
    """Replays a recorded joint-action trajectory chunk by chunk (the scripted expert's)."""

    action_dim = 14

    def __init__(self, actions: np.ndarray, chunk_size: int = 25) -> None:
        self.actions, self.chunk_size, self.t = actions, chunk_size, 0

    def reset(self) -> None:
        self.t = 0

    def predict_chunk(self, obs):
        chunk = self.actions[self.t : self.t + self.chunk_size]
        if len(chunk) < self.chunk_size:
            chunk = np.concatenate([chunk, np.repeat(self.actions[-1:], self.chunk_size - len(chunk), 0)])
        self.t += self.chunk_size
        return chunk.astype(np.float32)


class ObservingPolicy:
    """Chunks that depend on the state, the image and every observation fed to ``observe`` (a
    history, like Diffusion Policy's), so any change in when it is queried or fed shows in the actions."""

    chunk_size = 6
    action_dim = 14
    n_action_steps = 4

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.memory, self.queries, self.observed = 0.0, 0, 0

    def predict_chunk(self, obs):
        self.queries += 1
        img = float(obs["observation.images.top"].mean()) / 255.0
        phase = np.arange(1, self.chunk_size + 1)[:, None] * (img + self.memory + np.arange(self.action_dim))
        return (obs["observation.state"].astype(np.float64) + 0.05 * np.sin(phase)).astype(np.float32)

    def observe(self, obs) -> None:
        self.observed += 1
        self.memory += 0.01 * float(obs["observation.state"].sum())


class RecordingEnv:
    """A SimEnv that keeps every action it is stepped with (as the float64 it applies)."""

    def __init__(self, env) -> None:
        self.env, self.actions = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action):
        self.actions.append(np.asarray(action, dtype=np.float64).copy())
        return self.env.step(action)


def _pre_loop_run_episode(env, policy, seed, n_exec):
    """The harness's own per-step loop before it ran on the control loop (commit 18bdc0b), kept as
    the reference the lockstep loop must reproduce bit for bit."""
    observe = getattr(policy, "observe", None)
    obs = env.reset(seed=seed)
    policy.reset()
    queue: list[np.ndarray] = []
    ret, max_reward, steps, inferences = 0.0, 0.0, 0, 0
    success = False
    while True:
        if not queue:
            chunk = np.asarray(policy.predict_chunk(obs), dtype=np.float32)
            inferences += 1
            queue = list(chunk[:n_exec])
        elif observe is not None:
            observe(obs)
        obs, reward, terminated, truncated, info = env.step(queue.pop(0))
        steps += 1
        ret += float(reward)
        max_reward = max(max_reward, float(reward))
        success = success or bool(info.get("is_success", False))
        if terminated or truncated or success:
            break
    return success, ret, max_reward, steps, inferences


@pytest.mark.sim
@pytest.mark.parametrize("n_exec", [1, 4, 6])
def test_lockstep_loop_reproduces_the_pre_loop_harness_bit_for_bit(n_exec):
    from edgeflow.evaluation import run_episode
    from edgeflow.sim import make_sim_env

    policy = ObservingPolicy()
    with make_sim_env(_task(), RenderConfig()) as sim:
        env = RecordingEnv(sim)
        for seed in (0, 5):
            env.actions = []
            old = _pre_loop_run_episode(env, policy, seed, n_exec)
            old_actions, old_observed = np.stack(env.actions), policy.observed
            env.actions = []
            rec = run_episode(env, policy, seed, n_exec)
            assert (rec.success, rec.episode_return, rec.max_reward, rec.steps, rec.inferences) == old
            assert policy.observed == old_observed == rec.steps - rec.inferences
            assert np.array_equal(np.stack(env.actions), old_actions)  # bitwise
    assert len(old_actions) == 20 and np.ptp(old_actions, axis=0).max() > 0.01  # the arms moved


@pytest.mark.sim
def test_temporal_ensembling_sends_lerobots_ensembled_actions():
    from edgeflow.evaluation import run_episode
    from edgeflow.sim import make_sim_env
    from tests.control.test_ensemble import lerobot_ensemble

    class Recorded(ObservingPolicy):
        def predict_chunk(self, obs):
            chunk = super().predict_chunk(obs)
            self.chunks.append(chunk)
            return chunk

    policy = Recorded()
    policy.chunks = []
    with make_sim_env(_task(), RenderConfig()) as sim:
        env = RecordingEnv(sim)
        rec = run_episode(env, policy, 2, 1, temporal_ensemble_coeff=0.01)
    assert rec.steps == rec.inferences == len(policy.chunks) == 20 and policy.observed == 0
    expected = lerobot_ensemble(policy.chunks, 0.01).astype(np.float64)
    np.testing.assert_allclose(np.stack(env.actions), expected, rtol=1e-6, atol=1e-6)
    with pytest.raises(ConfigError, match="needs n_action_steps=1"):
        evaluate_policy(HoldPolicy, _task(), None, [0], temporal_ensemble_coeff=0.01, progress=False)


def test_importing_the_harness_does_not_import_torch():
    code = (
        "import sys, edgeflow.evaluation; assert 'torch' not in sys.modules and 'lerobot' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.sim
def test_episodes_are_seeded_recorded_and_filmed(tmp_path):
    import imageio.v2 as imageio

    task = _task()
    res = evaluate_policy(
        HoldPolicy, task, RenderConfig(), [3, 4, 3], video_dir=tmp_path, n_videos=1, progress=False
    )
    assert [e.seed for e in res.episodes] == [3, 4, 3]
    assert all(e.steps == task.episode_frames == 20 for e in res.episodes)
    # n_action_steps=5 of each 8-action chunk: 20 steps -> 4 queries
    assert all(e.inferences == 4 for e in res.episodes) and res.n_action_steps == 5
    assert res.successes == 0 and res.success_ci95 == wilson_interval(0, 3)
    assert res.episodes[0].episode_return == res.episodes[2].episode_return  # same seed, same episode
    assert res.episodes[0].video == "episode_3.mp4" and res.episodes[1].video == ""
    frames = imageio.mimread(tmp_path / "episode_3.mp4")
    assert len(frames) == 21 and frames[0].shape[:2] == (32, 48)
    summary = res.summary()
    assert summary["seeds"] == [3, 4, 3] and summary["success_rate"] == 0.0 and summary["episodes_per_s"] > 0


@pytest.mark.sim
def test_n_action_steps_override_and_bad_value():
    task = _task(episode_length_s=0.2)
    res = evaluate_policy(HoldPolicy, task, None, [0], n_action_steps=2, progress=False)
    assert res.episodes[0].inferences == 5 and res.n_action_steps == 2
    with pytest.raises(ConfigError, match="n_action_steps=9 must be in 1..8"):
        evaluate_policy(HoldPolicy, task, None, [0], n_action_steps=9, progress=False)


@pytest.mark.sim
def test_process_pool_gives_the_same_episodes_as_in_process():
    task = _task(episode_length_s=0.2)
    seeds = [11, 12, 13]
    serial = evaluate_policy(HoldPolicy, task, None, seeds, progress=False)
    pooled = evaluate_policy(HoldPolicy, task, None, seeds, workers=2, progress=False)
    assert pooled.workers == 2
    assert [(e.seed, e.steps, e.episode_return) for e in pooled.episodes] == [
        (e.seed, e.steps, e.episode_return) for e in serial.episodes
    ]


def _expert_replay(actions):
    return ReplayPolicy(actions)


@pytest.mark.sim
@pytest.mark.slow
def test_success_criterion_met_by_replaying_the_scripted_expert():
    from edgeflow.sim.expert import scripted_episode

    task = _task(episode_length_s=8.0)
    for seed in range(3):
        ep = scripted_episode(task, RenderConfig(), seed)
        if ep.success:
            break
    else:
        pytest.skip("the scripted expert failed on seeds 0-2")
    res = evaluate_policy(functools.partial(_expert_replay, ep.actions), task, None, [seed], progress=False)
    rec = res.episodes[0]
    assert rec.success and rec.max_reward == 4.0 and rec.steps < task.episode_frames  # stops at success
    assert res.success_rate == 1.0 and res.success_ci95[1] == 1.0
