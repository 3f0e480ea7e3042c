"""The scripted expert succeeds on seeded episodes (real simulator, replayed in the joint env)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeflow.core.sections import TaskConfig
from edgeflow.sim import RenderConfig
from edgeflow.sim.expert import interpolate, quat_mul, scripted_episode

pytestmark = pytest.mark.sim


def task(env_id: str, record_fps: int = 10) -> TaskConfig:
    return TaskConfig(
        name="t",
        robot="sim_aloha",
        description="d",
        state_dim=14,
        action_dim=14,
        cameras=["top"],
        image_height_px=24,
        image_width_px=32,
        record_fps=record_fps,
        episode_length_s=8.0,
        env_id=env_id,
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_transfer_cube_expert_succeeds_and_records_consistent_arrays(seed):
    ep = scripted_episode(task("gym_aloha/AlohaTransferCube-v0"), RenderConfig(), seed)
    assert ep.success and ep.reward_max == 4.0
    assert ep.states.shape == (80, 14) and ep.actions.shape == (80, 14) and ep.states.dtype == np.float32
    assert ep.images["top"].shape == (80, 24, 32, 3)
    # The recorded state follows the commanded joints (what a policy learns from).
    assert np.abs(ep.states[1:, :6] - ep.actions[:-1, :6]).mean() < 0.05


def test_insertion_expert_succeeds():
    ep = scripted_episode(task("gym_aloha/AlohaInsertion-v0"), RenderConfig(), 0)
    assert ep.success and ep.reward_max == 4.0


def test_expert_is_deterministic_per_seed():
    t = task("gym_aloha/AlohaTransferCube-v0")
    t = TaskConfig(**{**t.__dict__, "episode_length_s": 1.0})
    a, b = scripted_episode(t, RenderConfig(), 5), scripted_episode(t, RenderConfig(), 5)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.images["top"], b.images["top"])


def test_interpolation_and_quaternions():
    wps = [
        (0.0, np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0),
        (10.0, np.ones(3), np.array([1.0, 0, 0, 0]), 1.0),
    ]
    np.testing.assert_allclose(interpolate(wps, 5.0), [0.5, 0.5, 0.5, 1, 0, 0, 0, 0.5])
    np.testing.assert_allclose(interpolate(wps, 20.0)[:3], [1, 1, 1])  # holds the last waypoint
    q = np.array([np.cos(0.3), np.sin(0.3), 0, 0])
    np.testing.assert_allclose(quat_mul(q, q * [1, -1, -1, -1]), [1, 0, 0, 0], atol=1e-12)
