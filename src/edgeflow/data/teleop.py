"""Real-robot demonstrations: bimanual SO-101 teleoperation recorded with LeRobot's own classes.

Two SO-101 leader arms drive two followers (LeRobot's ``bi_so_leader`` / ``bi_so_follower``), the
task's cameras are OpenCV cameras on the follower side, and LeRobot's ``lerobot_record.record``
runs the loop (keyboard: → next episode, ← re-record, Esc stop) and writes the LeRobotDataset.
The ports and camera devices come from ``task.extra`` (conf/task/so101_beanbag.yaml)::

    dvc exp run -S task=so101_beanbag -S profile=paper \\
        -S task.extra.left_follower_port=/dev/ttyACM0 ...

Run ``lerobot-calibrate`` for each arm first (LeRobot keeps calibrations in its cache, keyed by
the arm ``id``: ``edgeflow_left`` / ``edgeflow_right``). Everything up to opening the serial ports
is tested here; the loop itself needs the hardware.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from edgeflow.core.errors import ConfigError, EdgeflowError
from edgeflow.core.optional import require
from edgeflow.data.config import CollectStageConfig

log = logging.getLogger(__name__)

# task.extra keys naming the four arms' serial ports.
PORT_KEYS = ("left_follower_port", "right_follower_port", "left_leader_port", "right_leader_port")


class HardwareMissingError(EdgeflowError):
    """A serial port or camera the real-robot path needs is not there."""


def _extra(cfg: CollectStageConfig, key: str) -> str:
    value = cfg.task.extra.get(key, "")
    if not value:
        raise ConfigError(
            f"task.extra.{key}: missing; set it in conf/task/{cfg.task.name}.yaml or with "
            f"-S task.extra.{key}=…"
        )
    return value


def camera_devices(cfg: CollectStageConfig) -> dict[str, str]:
    """Camera name → device path (``task.extra.<camera>_camera``)."""
    return {cam: _extra(cfg, f"{cam}_camera") for cam in cfg.task.cameras}


def build_record_config(cfg: CollectStageConfig, root: Path) -> Any:
    """LeRobot's ``RecordConfig`` for this task: bimanual SO-101 pair, cameras, dataset at ``root``."""
    require("lerobot", "recording SO-101 teleoperation")
    from lerobot.cameras.opencv.configuration_opencv import OpenCVCameraConfig
    from lerobot.configs.dataset import DatasetRecordConfig
    from lerobot.robots.bi_so_follower import BiSOFollowerConfig
    from lerobot.robots.so_follower import SOFollowerConfig
    from lerobot.scripts.lerobot_record import RecordConfig
    from lerobot.teleoperators.bi_so_leader import BiSOLeaderConfig
    from lerobot.teleoperators.so_leader import SOLeaderConfig

    task = cfg.task
    cameras = {
        cam: OpenCVCameraConfig(
            index_or_path=Path(dev),
            fps=task.record_fps,
            width=task.image_width_px,
            height=task.image_height_px,
        )
        for cam, dev in camera_devices(cfg).items()
    }
    robot = BiSOFollowerConfig(
        id="edgeflow",
        left_arm_config=SOFollowerConfig(port=_extra(cfg, "left_follower_port")),
        right_arm_config=SOFollowerConfig(port=_extra(cfg, "right_follower_port")),
        cameras=cameras,
    )
    teleop = BiSOLeaderConfig(
        id="edgeflow",
        left_arm_config=SOLeaderConfig(port=_extra(cfg, "left_leader_port")),
        right_arm_config=SOLeaderConfig(port=_extra(cfg, "right_leader_port")),
    )
    dataset = DatasetRecordConfig(
        repo_id=f"edgeflow/{task.name}",
        single_task=task.description,
        root=root,
        fps=task.record_fps,
        episode_time_s=task.episode_length_s,
        num_episodes=cfg.collect.episodes,
        video=cfg.collect.use_videos,
        push_to_hub=False,
    )
    return RecordConfig(robot=robot, dataset=dataset, teleop=teleop, play_sounds=False)


def check_hardware(cfg: CollectStageConfig) -> None:
    """Fail with one line when a port or camera device is absent (before LeRobot opens anything)."""
    for key in PORT_KEYS:
        port = _extra(cfg, key)
        if not Path(port).exists():
            raise HardwareMissingError(
                f"task.extra.{key}={port}: no such serial port; connect the SO-101 arm "
                f"or set -S task.extra.{key}=<port> (lerobot-find-port lists them)"
            )
    for cam, dev in camera_devices(cfg).items():
        if not Path(dev).exists():
            raise HardwareMissingError(
                f"task.extra.{cam}_camera={dev}: no such camera device; plug it in or set "
                f"-S task.extra.{cam}_camera=<device> (lerobot-find-cameras lists them)"
            )


def collect_teleop(cfg: CollectStageConfig, out_dir: Path) -> dict[str, Any]:
    """Record ``collect.episodes`` teleoperated episodes into ``out_dir/dataset`` with LeRobot."""
    check_hardware(cfg)
    record_cfg = build_record_config(cfg, out_dir / "dataset")
    from lerobot.scripts.lerobot_record import record

    t0 = time.perf_counter()
    dataset = record(record_cfg)
    elapsed = time.perf_counter() - t0
    frames = int(dataset.meta.total_frames)
    return {
        "episodes": int(dataset.meta.total_episodes),
        "frames": frames,
        "duration_s": elapsed,
        "frames_per_s": frames / elapsed if elapsed else 0.0,
    }
