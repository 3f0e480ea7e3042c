"""edgeflow.sim's env contract, on the real MuJoCo simulator (headless EGL)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edgeflow.core.errors import ConfigError
from edgeflow.core.policy import IMAGE_PREFIX, STATE_KEY
from edgeflow.core.sections import TaskConfig
from edgeflow.sim import RenderConfig, make_sim_env
from tests.conftest import sim_task_config

pytestmark = pytest.mark.sim


def sim_task(**kw) -> TaskConfig:
    return sim_task_config(**kw)


@pytest.fixture(scope="module")
def env():
    e = make_sim_env(sim_task(), RenderConfig())
    yield e
    e.close()


def test_observation_has_exactly_the_tasks_cameras_at_its_size(env):
    obs = env.reset(seed=0)
    assert sorted(obs) == sorted(
        [STATE_KEY] + [IMAGE_PREFIX + c for c in ("top", "left_wrist", "right_wrist")]
    )
    assert obs[STATE_KEY].dtype == np.float32 and obs[STATE_KEY].shape == (14,)
    for cam in ("top", "left_wrist", "right_wrist"):
        img = obs[IMAGE_PREFIX + cam]
        assert img.dtype == np.uint8 and img.shape == (24, 32, 3)
        assert img.std() > 0  # something was rendered
    assert env.max_reward == 4.0


def test_reset_is_deterministic_per_seed_and_seeds_differ(env):
    a = env.reset(seed=3)
    pose_a = env.initial_object_pose
    b = env.reset(seed=3)
    np.testing.assert_array_equal(pose_a, env.initial_object_pose)
    np.testing.assert_array_equal(a[STATE_KEY], b[STATE_KEY])
    np.testing.assert_array_equal(a[IMAGE_PREFIX + "top"], b[IMAGE_PREFIX + "top"])
    env.reset(seed=4)
    assert not np.allclose(pose_a, env.initial_object_pose)


def test_reset_with_given_object_pose(env):
    pose = np.array([0.05, 0.45, 0.05, 1.0, 0.0, 0.0, 0.0])
    env.reset(object_pose=pose)
    np.testing.assert_array_equal(env.initial_object_pose, pose)
    np.testing.assert_allclose(env.object_pose()[:3], pose[:3])
    with pytest.raises(ValueError, match=r"object_pose must have shape \(7,\)"):
        env.reset(object_pose=np.zeros(3))


def test_step_returns_the_gym_tuple_and_truncates_at_episode_length(env):
    obs = env.reset(seed=0)
    frames = env.task.episode_frames  # 0.2 s at 50 fps = 10
    for i in range(frames):
        obs, reward, terminated, truncated, info = env.step(obs[STATE_KEY])
        assert isinstance(reward, float) and not terminated and info["is_success"] is False
        assert truncated == (i == frames - 1)
    with pytest.raises(ValueError, match=r"action must have shape \(14,\)"):
        env.step(np.zeros(12))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(14, np.nan))


def test_record_fps_below_sim_fps_holds_the_action_for_several_physics_steps():
    with make_sim_env(sim_task(record_fps=10, cameras=["top"]), RenderConfig()) as env:
        env.reset(seed=0)
        t0 = env.physics.data.time
        env.step(env.joint_state())
        assert env.physics.data.time - t0 == pytest.approx(0.1)  # 5 control steps of 20 ms


def test_render_quality_changes_the_pixels_and_is_applied_to_the_model():
    task = sim_task(cameras=["top"], image_height_px=48, image_width_px=64)
    with make_sim_env(task, RenderConfig()) as plain:
        a = plain.reset(seed=0)[IMAGE_PREFIX + "top"]
        assert plain.physics.model.ptr.vis.quality.offsamples == 0
    with make_sim_env(task, RenderConfig(shadows=True, multisample=True, shadow_size_px=2048)) as fancy:
        b = fancy.reset(seed=0)[IMAGE_PREFIX + "top"]
        assert fancy.physics.model.ptr.vis.quality.offsamples == 4
        assert fancy.physics.model.ptr.vis.quality.shadowsize == 2048
    assert not np.array_equal(a, b)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"cameras": ["top", "nose"]}, "camera 'nose' is not in the simulator's model; available: "),
        ({"state_dim": 12, "action_dim": 12}, "the ALOHA sim has 14 joints"),
        ({"env_id": "gym_aloha/AlohaNope-v0"}, "unknown simulator task 'gym_aloha/AlohaNope-v0'; known: "),
    ],
)
def test_bad_task_is_a_one_line_config_error(change, message):
    with pytest.raises(ConfigError) as exc:
        make_sim_env(dataclasses.replace(sim_task(), **change), RenderConfig())
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_render_config_validation():
    with pytest.raises(ValueError, match="power of two"):
        RenderConfig(shadow_size_px=1000)
