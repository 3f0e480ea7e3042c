"""The ``so101`` robot target: a bimanual SO-101 follower pair through LeRobot's ``BiSOFollower``.

Cannot run without the arms; everything up to the serial ports is built and tested here
(tests/control/test_robots.py): the LeRobot config (ports, cameras, calibration id, LeRobot's own
``max_relative_target``), and the mapping between edgeflow's 12-joint vectors and LeRobot's
``left_<motor>.pos`` / ``right_<motor>.pos`` dicts, in the order LeRobot records them.

On the robot (the ports and cameras come from the task, ``conf/task/so101_beanbag.yaml``'s
``extra``)::

    lerobot-calibrate --robot.type=bi_so_follower --robot.id=edgeflow_bi_so101 \\
        --robot.left_arm_config.port=/dev/ttyACM0 --robot.right_arm_config.port=/dev/ttyACM1
    edgeflow config compose task=so101_beanbag -o params-so101.yaml
    edgeflow deploy --engine artifacts/build-engine/int8 --robot so101 --params params-so101.yaml

Calibrate first: ``connect`` never starts LeRobot's interactive calibration; it refuses an
uncalibrated arm. A safe stop holds the present position with torque on (an arm whose reading is
not finite gets no goal: it keeps its last one, logged). After a normal end torque
is released on close when ``disable_torque_on_disconnect`` is set (LeRobot's default: the arms go
limp); after a fault (stale camera, robot error, NaN) or the operator's stop (Ctrl-C) the arms keep
holding their pose with torque on (:meth:`SO101Robot.close_holding`, chosen by
:func:`edgeflow.control.deploy.close_mode`) unless ``release_torque_on_fault=true`` (or, for Ctrl-C,
deploy's ``--release-on-stop``) is given.

Cameras are read here, not through LeRobot's ``get_observation``: each frame keeps the capture time
LeRobot's reader thread stamped it with (on the loop's clock, ``time.perf_counter``), so the loop's
``control.camera_timeout_s`` check sees a camera that stopped; a camera whose reader thread ended
(unplugged) is a stale camera, never a traceback.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.control.robots.base import CameraStaleError, RobotError, RobotObservation, now_s
from edgeflow.core.errors import ConfigError
from edgeflow.core.optional import require
from edgeflow.core.policy import IMAGE_PREFIX, STATE_KEY
from edgeflow.core.sections import TaskConfig

log = logging.getLogger(__name__)

# LeRobot's SO follower motors, in the order its bus (and so its datasets) lists them.
SO_MOTORS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
ARMS = ("left", "right")
# Options the target accepts (deploy's --robot-option KEY=VALUE), beside the task's extra.
_OPTIONS = (
    "robot_id",
    "calibration_dir",
    "max_relative_target",
    "disable_torque_on_disconnect",
    "camera_fps",
    "camera_timeout_s",
    "release_torque_on_fault",
)
_TRUE = ("1", "true", "yes")
# Valid ranges of the numeric options (checked when the target is built, one line naming the option):
# max_relative_target is LeRobot's per-command cap on each motor's move, in its units (degrees, with
# SOFollowerConfig's default use_degrees): > 0 (with a negative cap LeRobot's ensure_safe_goal_position
# moves every motor by |cap| the same way whatever the goal), at most 180 (half a turn caps nothing).
# camera_timeout_s matches control.camera_timeout_s; camera_fps is what a USB camera can deliver.
OPTION_RANGES = {
    "max_relative_target": (0.0, 180.0),
    "camera_timeout_s": (0.001, 10.0),
    "camera_fps": (1, 240),
}


def number_option(options: Mapping[str, Any], key: str, default: float | None) -> float | None:
    """``options[key]`` as a finite number in :data:`OPTION_RANGES` (``max_relative_target``: > 0,
    or none), ``default`` when absent; a one-line ConfigError naming the option and its range otherwise."""
    import math

    raw = options.get(key)
    if raw is None:
        return default
    if key == "max_relative_target" and str(raw).strip().lower() in ("", "none", "null"):
        return None
    low, high = OPTION_RANGES[key]
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = math.nan
    if key == "max_relative_target":
        ok, valid = low < value <= high, f"a number in ({low:g}, {high:g}] (LeRobot's units: degrees) or none"
    elif key == "camera_fps":
        ok, valid = low <= value <= high and value == int(value), f"a whole number in [{low}, {high}]"
    else:
        ok, valid = low <= value <= high, f"a number in [{low:g}, {high:g}]"
    if not (ok and math.isfinite(value)):
        raise ConfigError(f"so101 robot: --robot-option {key}={raw} is refused; valid: {valid}")
    return int(value) if key == "camera_fps" else value


def _finite(value: Any) -> bool:
    import math

    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def joint_keys() -> list[str]:
    """LeRobot's action/state keys of the pair, in vector order (left arm, then right)."""
    return [f"{arm}_{m}.pos" for arm in ARMS for m in SO_MOTORS]


def vector_to_action(vec: np.ndarray) -> dict[str, float]:
    """edgeflow's ``[12]`` command → LeRobot's action dict."""
    vec = np.asarray(vec, dtype=np.float64).reshape(-1)
    keys = joint_keys()
    if vec.shape[0] != len(keys):
        raise ValueError(f"SO-101 pair takes {len(keys)} joints, got {vec.shape[0]}")
    return {k: float(v) for k, v in zip(keys, vec, strict=True)}


def observation_to_vector(obs: Mapping[str, Any]) -> np.ndarray:
    """LeRobot's observation dict → edgeflow's ``[12]`` state (float32)."""
    missing = [k for k in joint_keys() if k not in obs]
    if missing:
        raise RobotError(f"SO-101 observation lacks {missing[0]}; is the robot the bimanual follower pair?")
    return np.asarray([obs[k] for k in joint_keys()], dtype=np.float32)


# How a user gets the SO-101 task into deploy: a params file composed for it, passed with --params.
PARAMS_HINT = (
    "compose params for the robot (edgeflow config compose task=so101_beanbag -o params-so101.yaml) "
    "and pass them to deploy with --params params-so101.yaml"
)


def build_lerobot_config(task: TaskConfig, options: Mapping[str, Any]) -> Any:
    """LeRobot's ``BiSOFollowerConfig`` for ``task`` (ports and cameras from ``task.extra``)."""
    unknown = set(options) - set(_OPTIONS)
    if unknown:
        raise ConfigError(f"so101 robot: unknown option '{sorted(unknown)[0]}'; valid: {', '.join(_OPTIONS)}")
    for key in OPTION_RANGES:  # every number checked before anything is built
        number_option(options, key, None)
    require("lerobot", "the SO-101 robot target")
    from lerobot.cameras.opencv.configuration_opencv import OpenCVCameraConfig
    from lerobot.robots.bi_so_follower import BiSOFollowerConfig
    from lerobot.robots.so_follower import SOFollowerConfig

    extra = task.extra
    for key in ("left_follower_port", "right_follower_port"):
        if not extra.get(key):
            raise ConfigError(
                f"task.extra.{key}: missing; the so101 target needs both follower ports: {PARAMS_HINT}"
            )
    fps = int(number_option(options, "camera_fps", task.record_fps))

    def cam(name: str) -> Any:
        path = extra.get(f"{name}_camera")
        if not path:
            raise ConfigError(
                f"task.extra.{name}_camera: missing; give the device of camera '{name}' (e.g. /dev/video0)"
            )
        source: int | Path = int(path) if str(path).isdigit() else Path(path)
        return OpenCVCameraConfig(
            index_or_path=source, fps=fps, width=task.image_width_px, height=task.image_height_px
        )

    mrt = number_option(options, "max_relative_target", None)
    torque_off = str(options.get("disable_torque_on_disconnect", "true")).lower() in ("1", "true", "yes")
    # Per-arm "wrist" cameras come back from LeRobot as left_wrist / right_wrist; the rest are top-level.
    top = {c: cam(c) for c in task.cameras if c not in ("left_wrist", "right_wrist")}
    arms = {}
    for arm in ARMS:
        arm_cams = {"wrist": cam(f"{arm}_wrist")} if f"{arm}_wrist" in task.cameras else {}
        arms[arm] = SOFollowerConfig(
            port=extra[f"{arm}_follower_port"],
            max_relative_target=mrt,
            disable_torque_on_disconnect=torque_off,
            cameras=arm_cams,
        )
    cal = options.get("calibration_dir")
    return BiSOFollowerConfig(
        id=str(options.get("robot_id", "edgeflow_bi_so101")),
        calibration_dir=Path(cal) if cal else None,
        left_arm_config=arms["left"],
        right_arm_config=arms["right"],
        cameras=top,
    )


class SO101Robot:
    """LeRobot's bimanual SO follower as an edgeflow robot target."""

    name = "so101"

    def __init__(self, task: TaskConfig, options: Mapping[str, Any]) -> None:
        if task.state_dim != 12 or task.action_dim != 12:
            raise ConfigError(
                f"so101 robot: the pair has 12 joints; task {task.name} has "
                f"{task.state_dim}/{task.action_dim}: {PARAMS_HINT}"
            )
        self.task = task
        self.state_dim = self.action_dim = 12
        self.cameras = list(task.cameras)
        self.config = build_lerobot_config(task, options)  # checks every option first
        self.camera_timeout_s = float(number_option(options, "camera_timeout_s", 0.5))
        self.release_torque_on_fault = str(options.get("release_torque_on_fault", "false")).lower() in _TRUE
        from lerobot.robots.bi_so_follower import BiSOFollower

        self.robot = BiSOFollower(self.config)
        self._connected = False
        # edgeflow camera name → (arm, the arm's camera key): top-level cameras live on the left arm.
        self._camera_of = {
            c: (
                ("right", "wrist")
                if c == "right_wrist"
                else ("left", "wrist")
                if c == "left_wrist"
                else ("left", c)
            )
            for c in self.cameras
        }

    @classmethod
    def from_options(cls, task: TaskConfig, options: Mapping[str, Any]) -> SO101Robot:
        return cls(task, options)

    def connect(self) -> None:
        """Open both buses and the cameras; an uncalibrated arm is an error, never a prompt."""
        if self._connected:
            return
        try:
            self.robot.connect(calibrate=False)
        except Exception as exc:  # serial/camera errors from LeRobot and pyserial, many types
            raise RobotError(
                f"cannot connect the SO-101 pair ({self.config.left_arm_config.port}, "
                f"{self.config.right_arm_config.port}): {exc}; check the cables and ports "
                "in task.extra"
            ) from exc
        if not self.robot.is_calibrated:
            self.robot.disconnect()
            raise RobotError(
                f"SO-101 pair '{self.config.id}' is not calibrated; run lerobot-calibrate "
                "--robot.type=bi_so_follower first (see edgeflow.control.robots.so101)"
            )
        self._connected = True

    def start_episode(self, seed: int | None) -> None:
        # The real scene is reset by the operator; the seed only labels the trial.
        self.connect()

    def _arm(self, side: str) -> Any:
        return self.robot.left_arm if side == "left" else self.robot.right_arm

    def _read_camera(self, name: str) -> tuple[np.ndarray, float]:
        """The camera's newest frame and its capture time (LeRobot's reader thread's stamp)."""
        side, key = self._camera_of[name]
        cam = self._arm(side).cameras[key]
        thread = getattr(cam, "thread", None)
        if hasattr(cam, "latest_timestamp") and hasattr(cam, "frame_lock"):
            if thread is None or not thread.is_alive():
                raise CameraStaleError(
                    f"camera '{name}' stopped delivering (its capture thread is not running: unplugged?)"
                )
            with cam.frame_lock:
                frame, stamp = cam.latest_frame, cam.latest_timestamp
            if frame is None or stamp is None:
                raise CameraStaleError(f"camera '{name}' has delivered no frame yet")
            return frame, float(stamp)
        try:  # another camera class: LeRobot's own age check, with edgeflow's timeout
            return cam.read_latest(max_age_ms=int(self.camera_timeout_s * 1000)), now_s()
        except TimeoutError as exc:
            raise CameraStaleError(f"camera '{name}' stopped delivering: {exc}") from exc
        except Exception as exc:
            raise CameraStaleError(f"camera '{name}' cannot be read ({type(exc).__name__}: {exc})") from exc

    def observe(self) -> RobotObservation:
        state: dict[str, Any] = {}
        try:
            for side in ARMS:
                arm = self._arm(side)
                pos = arm.bus.sync_read("Present_Position", num_retry=arm.config.num_read_retries)
                state.update({f"{side}_{motor}.pos": v for motor, v in pos.items()})
        except Exception as exc:  # serial errors of many types
            raise RobotError(
                f"reading the SO-101 joints failed ({type(exc).__name__}: {exc}); check cables and power"
            ) from exc
        obs = {STATE_KEY: observation_to_vector(state)}
        stamps = {}
        for c in self.cameras:
            frame, stamps[c] = self._read_camera(c)
            obs[IMAGE_PREFIX + c] = np.asarray(frame)
        return RobotObservation(obs=obs, frame_time_s=stamps)

    def act(self, action: np.ndarray) -> Any:
        from edgeflow.control.robots.base import ActResult

        self.robot.send_action(vector_to_action(action))
        # Success on the real cell is judged by the operator (recorded with the trial).
        return ActResult()

    def hold(self) -> None:
        if not self._connected:
            return
        # Straight to the buses: a stale camera must not prevent the hold. A reading that is not a
        # finite number (a bus glitch) is never written as a goal: that arm keeps its last goal and
        # its torque as they are, and the log says so (no exception: a hold runs while another
        # error is on its way up, and must not replace it).
        for side in ARMS:
            arm = self._arm(side)
            present = arm.bus.sync_read("Present_Position", num_retry=arm.config.num_read_retries)
            bad = {m: v for m, v in present.items() if not _finite(v)}
            if bad or not present:
                log.error(
                    "SO-101 hold: the %s arm's present position is not finite (%s); no goal written to "
                    "it, it keeps its last goal and its torque as they were",
                    side,
                    ", ".join(f"{m}={v}" for m, v in bad.items()) or "no motors read",
                )
                continue
            arm.bus.sync_write("Goal_Position", present)

    def close(self) -> None:
        if self._connected:
            self.robot.disconnect()
            self._connected = False

    def close_holding(self) -> None:
        """Close after a fault or the operator's stop: the buses disconnect with torque ON, so the arms
        keep the pose the loop's hold commanded instead of dropping (unless ``release_torque_on_fault``
        was given)."""
        if not self._connected:
            return
        if self.release_torque_on_fault:
            self.close()
            return
        for side in ARMS:
            arm = self._arm(side)
            try:
                arm.bus.disconnect(disable_torque=False)
            except Exception as exc:  # keep closing the rest; say what could not be closed
                log.error("disconnecting the %s arm's bus failed: %s", side, exc)
            for cam in arm.cameras.values():
                with contextlib.suppress(Exception):
                    cam.disconnect()
        self._connected = False
        log.warning(
            "the SO-101 arms keep holding their pose with torque on after the stop; support them "
            "before powering down (--release-on-stop after Ctrl-C, or --robot-option "
            "release_torque_on_fault=true, releases torque instead)"
        )
