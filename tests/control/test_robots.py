"""Robot targets by name; the SO-101 pair is built with LeRobot's own classes up to the serial port."""

from __future__ import annotations

import numpy as np
import pytest

from edgeflow.control.robots import ROBOTS, RobotError, make_robot
from edgeflow.core.errors import ConfigError
from edgeflow.core.sections import TaskConfig

from .conftest import small_task


def so101_task(**extra) -> TaskConfig:
    ex = {
        "left_follower_port": "/dev/edgeflow-no-such-port-L",
        "right_follower_port": "/dev/edgeflow-no-such-port-R",
        "head_camera": "/dev/video0",
        "left_wrist_camera": "/dev/video2",
        "right_wrist_camera": "4",
    }
    ex.update(extra)
    return TaskConfig(
        name="so101_beanbag",
        robot="so101_bimanual",
        description="beanbag",
        state_dim=12,
        action_dim=12,
        cameras=["head", "left_wrist", "right_wrist"],
        image_height_px=480,
        image_width_px=640,
        record_fps=10,
        episode_length_s=30.0,
        extra=ex,
    )


def test_registry_names_the_targets_and_rejects_unknown_ones():
    assert ROBOTS.names() == ["sim", "so101"]
    with pytest.raises(ConfigError, match="unknown robot target 'ur5'; known: sim, so101"):
        make_robot("ur5", small_task())


def test_so101_joint_order_is_lerobots_left_then_right():
    from edgeflow.control.robots.so101 import joint_keys, observation_to_vector, vector_to_action

    keys = joint_keys()
    assert keys[:2] == ["left_shoulder_pan.pos", "left_shoulder_lift.pos"] and keys[-1] == "right_gripper.pos"
    vec = np.arange(12, dtype=np.float32)
    action = vector_to_action(vec)
    assert list(action) == keys and action["right_shoulder_pan.pos"] == 6.0
    np.testing.assert_array_equal(observation_to_vector({**action, "head": None}), vec)
    with pytest.raises(RobotError, match="lacks left_shoulder_pan.pos"):
        observation_to_vector({})


def test_so101_builds_lerobots_bimanual_follower_and_stops_at_the_hardware(tmp_path):
    pytest.importorskip("lerobot")
    from lerobot.robots.bi_so_follower import BiSOFollower

    robot = make_robot(
        "so101",
        so101_task(),
        {"calibration_dir": str(tmp_path), "max_relative_target": "8.0", "robot_id": "pair1"},
    )
    assert isinstance(robot.robot, BiSOFollower)
    cfg = robot.config
    assert cfg.left_arm_config.port.endswith("-L") and cfg.right_arm_config.max_relative_target == 8.0
    assert set(cfg.cameras) == {"head"} and set(cfg.left_arm_config.cameras) == {"wrist"}
    assert cfg.right_arm_config.cameras["wrist"].index_or_path == 4
    # LeRobot prefixes the per-arm wrist cameras: the observation keys are the task's camera names.
    assert {"head", "left_wrist", "right_wrist"} <= set(robot.robot.observation_features)
    assert len(robot.robot.action_features) == 12
    with pytest.raises(RobotError, match="cannot connect the SO-101 pair"):
        robot.start_episode(0)


def test_so101_rejects_a_task_that_is_not_the_pair_and_unknown_options():
    pytest.importorskip("lerobot")
    with pytest.raises(ConfigError, match="12 joints"):
        make_robot("so101", small_task())
    with pytest.raises(ConfigError, match="unknown option 'speed'"):
        make_robot("so101", so101_task(), {"speed": "1"})
    with pytest.raises(ConfigError, match="left_follower_port: missing"):
        make_robot("so101", so101_task(left_follower_port=""))


@pytest.mark.sim
def test_sim_target_drives_a_given_env_and_films_cameras_side_by_side():
    """The evaluation harness's use: the target around its own env (left open), all cameras in one frame."""
    from edgeflow.control.robots.sim import SimRobot
    from edgeflow.sim import make_sim_env

    task = small_task(cameras=["top", "left_wrist"], image_height_px=24, image_width_px=32)
    with make_sim_env(task) as env:
        robot = SimRobot(task, record_camera=["left_wrist", "top"], env=env)
        robot.recording = True
        robot.start_episode(1)
        first = robot.observe().obs
        out = robot.act(first["observation.state"])
        assert robot.env is env and not out.done and len(robot.rewards) == 1
        assert len(robot.frames) == 2 and robot.frames[0].shape == (24, 64, 3)
        assert np.array_equal(robot.frames[0][:, :32], first["observation.images.left_wrist"])
        assert np.array_equal(robot.frames[0][:, 32:], first["observation.images.top"])
        robot.close()
        env.step(first["observation.state"])  # still open: its owner closes it
    with pytest.raises(ConfigError, match="video camera 'front'"):
        SimRobot(task, record_camera=["top", "front"], env=None)
